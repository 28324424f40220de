//! `ptbd family`: the hybrid family check of a member recording against its parent's
//! (report ch. 8) — the pure check is [`ptbd_core::family`]; here the recordings are read, each
//! engine's maximum torque found, and `family.json` and the scatter page `family.html` written.
//!
//! **Maximum torque.** Each engine's torque is normalised by that engine's maximum torque. A
//! real bed's powertrain declares it in its run configuration (`bed.engine_max_torque_nm`, the
//! peak of the engine's full-load curve), which every recording keeps (metadata `ptbd.run`,
//! `config`); the command line may give it instead (`--parent-max-torque-nm`,
//! `--member-max-torque-nm`, e.g. for a recording made before the field existed). Neither:
//! the check is refused, naming the recording and both ways to declare it.
//!
//! **Time.** Both runs on the cycle's test time: in lock-step and in-process recordings the
//! telemetry's `bed_time_s` is the test time (from 0 at step 0); in real-time recordings it is
//! the bed's own clock, so it is counted from the first telemetry recorded, which is the run's
//! start to within one telemetry period.

use std::borrow::Cow;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use ptb_protocol::PowertrainTelemetry;
use serde::Serialize;

use crate::report::summarize;
use crate::{PlotError, ReportError};

/// Why the family check of two recordings was refused: an engine's maximum torque is not
/// known (its recorded configuration does not parse or does not declare it), or the check
/// itself refused the duty cycles.
#[derive(Debug, thiserror::Error)]
pub enum CheckError {
    /// The configuration recorded in a recording does not parse.
    #[error("{}: the recorded configuration: {source}", path.display())]
    RecordedConfig {
        /// The recording.
        path: PathBuf,
        /// The parse error.
        #[source]
        source: toml::de::Error,
    },
    /// Neither the recording's configuration nor the command line gives an engine's maximum
    /// torque.
    #[error(
        "{}: the engine's maximum torque is unknown: its run configuration declares no \
         `bed.engine_max_torque_nm`; declare it there (the peak of the engine's \
         full-load curve, N·m) or give --{who}-max-torque-nm",
        path.display()
    )]
    UnknownMaxTorque {
        /// The recording.
        path: PathBuf,
        /// Which side: `parent` or `member` (the command line's option).
        who: &'static str,
    },
    /// The check refused the duty cycles.
    #[error(transparent)]
    Family(#[from] FamilyError),
}
use ptbd_core::comparison::component_work;
use ptbd_core::family::{check, DutyCycle, FamilyConfig, FamilyError, FamilyResult, Point};
use ptbd_core::units::j_to_kwh;
use ptbd_record::reader::Recording;

/// Points per series on the scatter plot at most (thinned evenly, for drawing only).
const MAX_POINTS: usize = 5000;

/// One recording of the check.
pub struct Input<'a> {
    /// Its path (named in `family.json` and in errors).
    pub path: &'a Path,
    /// The decoded recording.
    pub recording: &'a Recording,
    /// A maximum torque given on the command line, N·m, over the recorded declaration.
    pub max_torque_override_nm: Option<f64>,
}

/// What `family.json` says of one recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Side {
    /// The recording.
    pub recording: String,
    /// Its run id.
    pub run_id: u64,
    /// Its schedule.
    pub schedule: String,
    /// Its clock (`lockstep`, `inproc`, `realtime`).
    pub mode: String,
    /// The engine's maximum torque used to normalise, N·m.
    pub engine_max_torque_nm: f64,
    /// Where it came from: `bed.engine_max_torque_nm` or the command-line option.
    pub engine_max_torque_source: String,
    /// System work of the run (eq. 10), kWh.
    pub system_work_kwh: f64,
    /// Positive engine work at the crankshaft (telemetry, every sample), kWh.
    pub engine_positive_work_kwh: Option<f64>,
    /// Positive engine work / system work.
    pub engine_share_of_system_work: Option<f64>,
    /// Net change of the storage's energy over the run, kWh.
    pub storage_energy_change_kwh: Option<f64>,
}

/// `family.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FamilyReport {
    /// The parent.
    pub parent: Side,
    /// The member.
    pub member: Side,
    /// The regression and its verdict.
    #[serde(flatten)]
    pub result: FamilyResult,
}

/// The engine's maximum torque of `input` and where it came from.
fn max_torque(input: &Input<'_>, who: &'static str) -> Result<(f64, String), CheckError> {
    if let Some(t) = input.max_torque_override_nm {
        return Ok((t, format!("--{who}-max-torque-nm")));
    }
    let config: toml::Table =
        input
            .recording
            .meta
            .config
            .parse()
            .map_err(|source| CheckError::RecordedConfig {
                path: input.path.to_path_buf(),
                source,
            })?;
    let declared = config
        .get("bed")
        .and_then(|bed| bed.get("engine_max_torque_nm"))
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
    declared
        .map(|t| (t, "bed.engine_max_torque_nm".to_owned()))
        .ok_or_else(|| CheckError::UnknownMaxTorque {
            path: input.path.to_path_buf(),
            who,
        })
}

/// The recording's telemetry on the cycle's test time (see the module doc).
fn on_test_time(rec: &Recording) -> Cow<'_, [PowertrainTelemetry]> {
    match rec.telemetry.first() {
        Some(first) if rec.meta.mode == "realtime" => {
            let start_s = first.bed_time_s;
            rec.telemetry
                .iter()
                .map(|t| PowertrainTelemetry {
                    bed_time_s: t.bed_time_s - start_s,
                    ..*t
                })
                .collect()
        }
        _ => Cow::Borrowed(&rec.telemetry),
    }
}

fn side(input: &Input<'_>, engine_max_torque_nm: f64, source: String) -> Side {
    let rec = input.recording;
    let summary = summarize(rec);
    let engine_positive_work_kwh = component_work(&rec.telemetry)
        .engine
        .map(|w| j_to_kwh(w.positive_j));
    Side {
        recording: input.path.display().to_string(),
        run_id: rec.meta.run_id,
        schedule: rec.meta.schedule.clone(),
        mode: rec.meta.mode.clone(),
        engine_max_torque_nm,
        engine_max_torque_source: source,
        system_work_kwh: summary.system_work_kwh,
        engine_positive_work_kwh,
        engine_share_of_system_work: engine_positive_work_kwh
            .filter(|_| summary.system_work_kwh > 0.0)
            .map(|w| w / summary.system_work_kwh),
        storage_energy_change_kwh: summary.storage_energy_change_kwh,
    }
}

/// The family check of `member` against `parent`, with the points for the plot.
pub fn family(
    parent: &Input<'_>,
    member: &Input<'_>,
    config: &FamilyConfig,
) -> Result<(FamilyReport, Vec<Point>), CheckError> {
    let (parent_max, parent_source) = max_torque(parent, "parent")?;
    let (member_max, member_source) = max_torque(member, "member")?;
    let (parent_telemetry, member_telemetry) = (
        on_test_time(parent.recording),
        on_test_time(member.recording),
    );
    let (result, points) = check(
        DutyCycle {
            telemetry: &parent_telemetry,
            max_torque_nm: parent_max,
        },
        DutyCycle {
            telemetry: &member_telemetry,
            max_torque_nm: member_max,
        },
        config,
    )?;
    Ok((
        FamilyReport {
            parent: side(parent, parent_max, parent_source),
            member: side(member, member_max, member_source),
            result,
        },
        points,
    ))
}

/// Writes `family.json` and `family.html` into `out`; returns their paths.
pub fn write(
    report: &FamilyReport,
    points: &[Point],
    out: &Path,
) -> Result<(PathBuf, PathBuf), ReportError> {
    crate::file::create_dir(out)?;
    let json_path = out.join("family.json");
    crate::file::write_json(&json_path, report)?;
    let html_path = out.join("family.html");
    crate::file::write(&html_path, &page(report, points)?)?;
    Ok((json_path, html_path))
}

/// Every `n`-th item, so that at most [`MAX_POINTS`] remain.
fn thin<'a>(items: impl ExactSizeIterator<Item = &'a Point>) -> impl Iterator<Item = &'a Point> {
    let step = items.len().div_ceil(MAX_POINTS).max(1);
    items.step_by(step)
}

/// The scatter plot: member over parent normalised torque, the regression line, the 1:1 line.
fn scatter_svg(report: &FamilyReport, points: &[Point]) -> Result<String, PlotError> {
    let (used, excluded): (Vec<&Point>, Vec<&Point>) = points.iter().partition(|p| !p.excluded);
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for p in points {
        lo = lo.min(p.parent).min(p.member);
        hi = hi.max(p.parent).max(p.member);
    }
    let pad = 0.03 * (hi - lo);
    let range = (lo - pad)..(hi + pad);
    let r = &report.result;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (760, 760)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Engine torque, member over parent (each / its maximum torque)",
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(range.clone(), range.clone())?;
        chart
            .configure_mesh()
            .x_desc("parent torque / parent maximum torque")
            .y_desc("member torque / member maximum torque")
            .draw()?;
        let grey = RGBColor(190, 190, 190);
        chart
            .draw_series(
                thin(excluded.into_iter())
                    .map(|p| Circle::new((p.parent, p.member), 2, grey.filled())),
            )?
            .label(format!("excluded: gear shifts ± {} s", r.shift_margin_s))
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
        let blue = RGBColor(30, 90, 200).mix(0.5);
        chart
            .draw_series(
                thin(used.into_iter()).map(|p| Circle::new((p.parent, p.member), 2, blue.filled())),
            )?
            .label(format!("in the regression ({} points)", r.points))
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, blue.filled()));
        let ends = [range.start, range.end];
        chart
            .draw_series(LineSeries::new(ends.map(|x| (x, x)), BLACK.stroke_width(1)))?
            .label("1:1")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        chart
            .draw_series(LineSeries::new(
                ends.map(|x| (x, r.intercept + r.slope * x)),
                RED.stroke_width(2),
            ))?
            .label(format!(
                "regression: y = {:.4}·x {:+.4}, R² {:.4}",
                r.slope, r.intercept, r.r2
            ))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
    }
    Ok(out)
}

/// The self-contained page: verdict, criteria, both runs, the scatter plot.
fn page(report: &FamilyReport, points: &[Point]) -> Result<String, PlotError> {
    use crate::html::escape;
    let r = &report.result;
    let limit = |v: Option<f64>| v.map_or("–".to_owned(), |v| format!("{v:.4}"));
    let mut html = String::new();
    let _ = write!(
        html,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>ptbd family check</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}\
         td{{border:1px solid #ccc;padding:2px 8px}}</style></head><body>\
         <h1>Hybrid family check: {}</h1><p>Engine torque of the member's duty cycle against \
         the parent's, each normalised by its engine's maximum torque, linear regression \
         (report ch. 8; gtr No. 4 regression tolerances for torque). {} of {} member samples \
         in the regression; {} excluded as gear-shift periods (± {} s), {} without engine \
         torque.</p><table><tr><td>criterion</td><td>value</td><td>min</td><td>max</td>\
         <td></td></tr>",
        if r.pass { "PASS" } else { "FAIL" },
        r.points,
        r.samples,
        r.excluded_points,
        r.shift_margin_s,
        r.without_engine_points
    );
    for c in &r.criteria {
        let _ = write!(
            html,
            "<tr><td>{}</td><td>{:.4}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&c.name),
            c.value,
            limit(c.min),
            limit(c.max),
            if c.pass { "ok" } else { "FAIL" }
        );
    }
    html.push_str(
        "</table><h2>Runs</h2><table><tr><td></td><td>recording</td><td>schedule</td>\
         <td>max torque N·m</td><td>system work kWh</td><td>engine positive kWh</td>\
         <td>engine share</td><td>storage ΔE kWh</td></tr>",
    );
    let opt = |v: Option<f64>| v.map_or("–".to_owned(), |v| format!("{v:.4}"));
    for (name, s) in [("parent", &report.parent), ("member", &report.member)] {
        let _ = write!(
            html,
            "<tr><td>{name}</td><td>{}</td><td>{}</td><td>{} ({})</td><td>{:.4}</td><td>{}</td>\
             <td>{}</td><td>{}</td></tr>",
            escape(&s.recording),
            escape(&s.schedule),
            s.engine_max_torque_nm,
            escape(&s.engine_max_torque_source),
            s.system_work_kwh,
            opt(s.engine_positive_work_kwh),
            opt(s.engine_share_of_system_work),
            opt(s.storage_energy_change_kwh)
        );
    }
    let _ = write!(
        html,
        "</table><p>Positive engine work, member / parent: {}</p><div>{}</div>\
         <p>The regression uses every point; the plot draws at most {MAX_POINTS} of each \
         series (every n-th).</p>\
         </body></html>",
        opt(r.engine_positive_work_ratio),
        scatter_svg(report, points)?
    );
    Ok(html)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_engine_maximum_torque_neither_recorded_nor_given_refuses_the_check() {
        fn input(recording: &Recording) -> Input<'_> {
            Input {
                path: Path::new("member.mcap"),
                recording,
                max_torque_override_nm: None,
            }
        }
        let mut rec = crate::html::tests::crafted();
        let path = Path::new("member.mcap");
        assert!(matches!(
            max_torque(&input(&rec), "member"),
            Err(CheckError::UnknownMaxTorque { who: "member", .. })
        ));
        rec.meta.config = "bed = [".into();
        assert!(matches!(
            max_torque(&input(&rec), "parent"),
            Err(CheckError::RecordedConfig { path: p, .. }) if p == path
        ));
    }
}

//! `ptbd report`: the results recomputed from a recording alone — the same evaluation code
//! over the recorded steps, never the daemon's memory — so the report agrees with the run's
//! own summary.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::file::{self, FileError};
use crate::mdf4::ExportError;
use crate::summary::{summarize_state, Summary, SummaryInputs};
use crate::ReportError;
use ptbd_core::comparison::{
    compare, component_work, Comparison, ComponentWork, MIN_ENGINE_WORK_RATIO,
};
use ptbd_core::driver::{PedalActivity, Pedals};
use ptbd_core::evaluation::Evaluation;
use ptbd_core::outcome::Facts;
use ptbd_core::realtime::stats::LoopStats;
use ptbd_core::sequence::DEFAULT_MAX_ENERGY_RATIO;
use ptbd_record::reader::{read, Recording};
use ptbd_record::{RunInfo, StepRow};

/// The report's file.
pub const REPORT_JSON: &str = "report.json";
/// The report's page.
pub const REPORT_HTML: &str = "report.html";

/// The summary of a run that failed after it began (its loop panicked, its session was lost),
/// from what its finalised recording holds: never valid, the failure its first reason.
pub fn summary_of_failed_run(recording: &Path, error: &str) -> Result<Summary, ReportError> {
    let bytes = std::fs::read(recording).map_err(ReportError::Unreadable)?;
    Ok(summarize_judged(&read(&bytes)?, Some(error)))
}

/// Recomputes the run's results from the recording.
pub fn summarize(rec: &Recording) -> Summary {
    summarize_judged(rec, None)
}

/// The run's results from the recording, judged as the run judged them, `failed` (why the
/// run failed after it began) added.
fn summarize_judged(rec: &Recording, failed: Option<&str>) -> Summary {
    let mut evaluation = Evaluation::new(rec.meta.tolerance);
    let mut activity = PedalActivity::with_cruise(rec.schedule.steady_cruise());
    for row in &rec.steps {
        evaluation.record(
            &rec.schedule,
            row.time_s,
            row.dt_s,
            row.speed_mps,
            row.accelerator,
            row.wheel_work_j,
        );
        activity.record(
            Pedals {
                accelerator: row.accelerator,
                brake: row.brake,
            },
            row.time_s,
            row.dt_s,
        );
    }
    let state = SummaryInputs {
        schedule: &rec.schedule,
        rated_power_kw: rec.meta.rated_power_kw,
        evaluation: &evaluation,
        pedal_activity: &activity,
        steps: rec.steps.len() as u64,
        dt_s: rec.meta.dt_s,
    };
    let info = RunInfo {
        mode: rec.meta.mode.clone(),
        bed: rec.meta.bed.clone(),
        rate_hz: rec.meta.rate_hz,
        run_id: rec.meta.run_id,
    };
    let mut s = summarize_state(
        &state,
        &info,
        rec.telemetry.first().copied(),
        rec.telemetry.last().copied(),
        0,
        0.0,
    );
    s.schedule = rec.meta.schedule.clone();
    if !rec.timing.is_empty() {
        let mut stats = LoopStats::default();
        for t in &rec.timing {
            stats.add(t);
        }
        s.loop_stats = Some(stats.summary(rec.meta.rate_hz));
    }
    s.fault = rec.fault.clone();
    s.add_warnings(&rec.warnings);
    // Judged as the run judged it: the charge balance against the recorded configuration's
    // limit, for certification as decided before the run began.
    let limit = ptbd_config::run::RunConfig::parse(&rec.meta.config, "the recorded configuration")
        .map_or(DEFAULT_MAX_ENERGY_RATIO, |c| {
            c.charge_balance.max_energy_ratio
        });
    s.certification = rec.meta.certification.unwrap_or(true);
    // The reason as recorded; a recording without one says only what its flag says.
    s.not_for_certification = rec
        .meta
        .not_for_certification
        .clone()
        .or_else(|| ptbd_core::outcome::not_for_certification(s.certification, &[]));
    s.judge(&Facts {
        failed: failed.map(str::to_owned),
        max_energy_ratio: Some(limit),
        missing_steps: missing_steps(&rec.steps),
        recoveries: rec.recoveries.iter().map(ToString::to_string).collect(),
        ..s.facts()
    });
    s
}

/// The gaps in the step numbers of `steps` (which count from 0), if any: `"1200..1599, 4000"`.
fn missing_steps(steps: &[StepRow]) -> Option<String> {
    let mut gaps = Vec::new();
    let mut next = 0;
    for row in steps {
        if row.step > next {
            gaps.push(match row.step - next {
                1 => next.to_string(),
                _ => format!("{next}..{}", row.step - 1),
            });
        }
        next = next.max(row.step + 1);
    }
    (!gaps.is_empty()).then(|| gaps.join(", "))
}

/// `report.json`: the summary's keys (recomputed) plus what only the recording can tell.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The results, recomputed: the same keys as `summary.json`.
    #[serde(flatten)]
    pub summary: Summary,
    /// Work of each powertrain component from the bed's telemetry (where it reports any).
    pub components: Option<ComponentWork>,
    /// The regressions against a reference run, when one was given.
    pub comparison: Option<ReferenceComparison>,
}

/// A comparison with a reference recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReferenceComparison {
    /// The reference recording.
    pub reference: String,
    /// Its schedule.
    pub reference_schedule: String,
    /// The numbers.
    #[serde(flatten)]
    pub comparison: Comparison,
}

/// The report of `rec`, compared with `reference` (named `reference_name`) if given.
pub fn report(
    rec: &Recording,
    reference: Option<(&str, &Recording)>,
    shift_margin_s: f64,
) -> Report {
    Report {
        summary: summarize(rec),
        components: (!rec.telemetry.is_empty()).then(|| component_work(&rec.telemetry)),
        comparison: reference.map(|(name, r)| ReferenceComparison {
            reference: name.to_owned(),
            reference_schedule: r.meta.schedule.clone(),
            comparison: compare(&rec.telemetry, &r.telemetry, shift_margin_s),
        }),
    }
}

impl std::fmt::Display for ReferenceComparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.comparison;
        writeln!(
            f,
            "against {} ({}): {} samples, {} excluded as gear shifts (± {} s)",
            self.reference,
            self.reference_schedule,
            c.samples,
            c.excluded_samples,
            c.shift_margin_s
        )?;
        for r in &c.regressions {
            writeln!(
                f,
                "  {:<20} R² {:.4} (>= {})  slope {:.4}  intercept {:.3}  {}",
                r.signal.name(),
                r.fit.r2,
                r.min_r2,
                r.fit.slope,
                r.fit.intercept,
                if r.pass { "ok" } else { "FAIL" }
            )?;
        }
        if let Some(ratio) = c.engine_positive_work_ratio {
            writeln!(
                f,
                "  positive engine work ratio {ratio:.4} (>= {MIN_ENGINE_WORK_RATIO})"
            )?;
        }
        write!(
            f,
            "  comparison {}",
            if c.pass { "PASSES" } else { "FAILS" }
        )
    }
}

/// Reads the recording at `path` and writes its report (no reference run) into `dir`.
pub fn write_for_file(path: &Path, dir: &Path) -> Result<(), ReportError> {
    let bytes = std::fs::read(path).map_err(FileError::read(path))?;
    write(
        &read(&bytes)?,
        None,
        ptbd_core::comparison::DEFAULT_SHIFT_MARGIN_S,
        dir,
    )
    .map(|_| ())
}

/// Writes `report.json` and the self-contained `report.html` of `recording` into `out` (see
/// [`report`]); returns the report and the path of `report.json`.
pub fn write(
    recording: &Recording,
    reference: Option<(&str, &Recording)>,
    shift_margin_s: f64,
    out: &Path,
) -> Result<(Report, PathBuf), ReportError> {
    let report = report(recording, reference, shift_margin_s);
    file::create_dir(out)?;
    let path = out.join(REPORT_JSON);
    file::write_json(&path, &report)?;
    let html = crate::html::report_html(recording, &report).map_err(ReportError::ReportPage)?;
    file::write(&out.join(REPORT_HTML), &html)?;
    Ok((report, path))
}

/// Writes one CSV per topic into `dir`: `step.csv` (every field of `ptbd::Step`, units in the
/// column names) and, when present, `telemetry.csv`. Returns the files written.
pub fn export_csv(rec: &Recording, dir: &Path) -> Result<Vec<PathBuf>, ExportError> {
    std::fs::create_dir_all(dir).map_err(|source| ExportError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let steps = dir.join("step.csv");
    write_csv(&steps, |w| {
        rec.steps.iter().try_for_each(|row| w.serialize(row))
    })?;
    let mut files = vec![steps];
    if !rec.timing.is_empty() {
        let path = dir.join("timing.csv");
        write_csv(&path, |w| {
            rec.timing.iter().try_for_each(|t| w.serialize(t))
        })?;
        files.push(path);
    }
    if !rec.telemetry.is_empty() {
        let path = dir.join("telemetry.csv");
        write_csv(&path, |w| {
            w.write_record([
                "bed_time_s",
                "present",
                "storage_soc",
                "storage_voltage_v",
                "storage_current_a",
                "storage_energy_j",
                "engine_speed_rad_s",
                "engine_torque_nm",
                "emachine_speed_rad_s",
                "emachine_torque_nm",
                "gear",
                "shifting",
            ])?;
            for t in &rec.telemetry {
                let f = |v: f64| format!("{v:?}");
                w.write_record([
                    f(t.bed_time_s),
                    t.present.to_string(),
                    f(t.storage_soc),
                    f(t.storage_voltage_v),
                    f(t.storage_current_a),
                    f(t.storage_energy_j),
                    f(t.engine_speed_rad_s),
                    f(t.engine_torque_nm),
                    f(t.emachine_speed_rad_s),
                    f(t.emachine_torque_nm),
                    t.gear.to_string(),
                    u8::from(t.shifting).to_string(),
                ])?;
            }
            Ok(())
        })?;
        files.push(path);
    }
    Ok(files)
}

/// Writes `path` as CSV with what `rows` writes, flushed; a failure names the file.
fn write_csv(
    path: &Path,
    rows: impl FnOnce(&mut csv::Writer<std::fs::File>) -> csv::Result<()>,
) -> Result<(), ExportError> {
    let csv = |source| ExportError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(csv)?;
    rows(&mut w).map_err(csv)?;
    w.flush().map_err(|e| csv(e.into()))
}

//! The self-contained `report.html`: the report's numbers and SVG plots (made with plotters,
//! inlined; no scripts, no downloads — it opens offline).

use std::fmt::Write;

use plotters::prelude::*;

use crate::report::Report;
use crate::PlotError;
use ptbd_core::reference::ReferenceWhtc;
use ptbd_core::units::{j_to_kwh, mps_to_kmh};
use ptbd_record::reader::Recording;

/// Points per plotted curve at most (the recording is thinned evenly for drawing only).
const MAX_POINTS: usize = 4000;

/// One line of a plot.
pub(crate) struct Line {
    pub(crate) label: &'static str,
    pub(crate) color: RGBColor,
    pub(crate) points: Vec<(f64, f64)>,
}

fn thin<T>(items: &[T]) -> impl Iterator<Item = &T> {
    let step = items.len().div_ceil(MAX_POINTS).max(1);
    items.iter().step_by(step)
}

/// One SVG plot of `lines` over test time (also drawn by the rated-power page).
pub(crate) fn svg(title: &str, y_label: &str, lines: &[Line]) -> Result<String, PlotError> {
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (1000, 320)).into_drawing_area();
        root.fill(&WHITE)?;
        let all = lines.iter().flat_map(|l| l.points.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in all {
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        if x0 >= x1 {
            x1 = x0 + 1.0;
        }
        if y0 >= y1 {
            y1 = y0 + 1.0;
        }
        let pad = 0.05 * (y1 - y0);
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
        chart
            .configure_mesh()
            .x_desc("test time, s")
            .y_desc(y_label)
            .draw()?;
        for l in lines {
            let color = l.color;
            chart
                .draw_series(LineSeries::new(
                    l.points.iter().copied(),
                    color.stroke_width(1),
                ))?
                .label(l.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
    }
    Ok(out)
}

/// Bins of a histogram plot.
const BINS: usize = 60;

/// A histogram of `values_us` (log count axis): `BINS` equal bins up to the 99.9th
/// percentile, the last bin also holding everything above it.
fn histogram_svg(title: &str, x_label: &str, values_us: &[f64]) -> Result<String, PlotError> {
    let mut sorted = values_us.to_vec();
    sorted.sort_by(f64::total_cmp);
    let p999 = sorted
        .get((sorted.len().saturating_sub(1) as f64 * 0.999) as usize)
        .copied()
        .unwrap_or(1.0);
    let top_us = p999.max(1.0);
    let width_us = top_us / BINS as f64;
    let mut counts = [0u64; BINS];
    for &v in &sorted {
        counts[((v / width_us) as usize).min(BINS - 1)] += 1;
    }
    let peak = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (1000, 320)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..top_us, (0.5..(peak as f64 * 2.0)).log_scale())?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("ticks")
            .draw()?;
        chart.draw_series(
            counts
                .iter()
                .enumerate()
                .filter(|(_, &c)| c > 0)
                .map(|(i, &c)| {
                    let x0 = i as f64 * width_us;
                    Rectangle::new([(x0, 0.5), (x0 + width_us, c as f64)], BLUE.filled())
                }),
        )?;
        root.present()?;
    }
    Ok(out)
}

/// The real-time loop's histograms, when the recording has its timing.
fn loop_plots(rec: &Recording) -> Result<Vec<String>, PlotError> {
    if rec.timing.is_empty() {
        return Ok(Vec::new());
    }
    let us = |ns: u64| ns as f64 / 1e3;
    let jitter: Vec<_> = rec.timing.iter().map(|t| us(t.jitter_ns)).collect();
    let rtt: Vec<_> = rec
        .timing
        .iter()
        .filter(|t| t.rtt_ns > 0)
        .map(|t| us(t.rtt_ns))
        .collect();
    Ok(vec![
        histogram_svg(
            "Loop period jitter (wake-up minus deadline), last bin: above p99.9",
            "jitter, µs",
            &jitter,
        )?,
        histogram_svg(
            "Round trip set-point to echoing measurement, last bin: above p99.9",
            "round trip, µs",
            &rtt,
        )?,
    ])
}

/// The report page for a recording and its recomputed summary.
pub fn report_html(rec: &Recording, report: &Report) -> Result<String, PlotError> {
    let summary = &report.summary;
    let series = |f: fn(&ptbd_record::StepRow) -> f64| {
        thin(&rec.steps)
            .map(|r| (r.time_s, f(r)))
            .collect::<Vec<_>>()
    };
    let band = rec.meta.tolerance;
    let (lo, hi): (Vec<_>, Vec<_>) = thin(&rec.steps)
        .map(|r| {
            let (lo, hi) = band.envelope_mps(&rec.schedule, r.time_s);
            ((r.time_s, mps_to_kmh(lo)), (r.time_s, mps_to_kmh(hi)))
        })
        .unzip();
    let mut cumulative = Vec::new();
    let mut work = 0.0;
    let thin_every = rec.steps.len().div_ceil(MAX_POINTS).max(1);
    for (i, r) in rec.steps.iter().enumerate() {
        work += r.wheel_work_j.max(0.0);
        if i % thin_every == 0 {
            cumulative.push((r.time_s, j_to_kwh(work)));
        }
    }
    let reference = ReferenceWhtc::embedded();
    let start = rec.schedule.start_time_s().ceil() as usize;
    // The reference covers the WHTC's seconds and the schedule its own: a recording's last
    // time (whatever it says) never makes the curve longer than both.
    let end = rec
        .steps
        .last()
        .map_or(start, |r| r.time_s.floor() as usize)
        .min(rec.schedule.end_time_s().ceil() as usize)
        .min(reference.end_s());
    let reference_curve: Vec<_> = (start..=end)
        .map(|t| {
            (
                t as f64,
                j_to_kwh(reference.positive_wheel_hub_work_j(rec.meta.rated_power_kw, start, t)),
            )
        })
        .collect();
    let mut plots = vec![
        svg(
            "Vehicle speed and tolerance envelope",
            "km/h",
            &[
                Line {
                    label: "lower limit",
                    color: RGBColor(200, 200, 200),
                    points: lo,
                },
                Line {
                    label: "upper limit",
                    color: RGBColor(200, 200, 200),
                    points: hi,
                },
                Line {
                    label: "target",
                    color: BLUE,
                    points: series(|r| mps_to_kmh(r.target_speed_mps)),
                },
                Line {
                    label: "actual",
                    color: RED,
                    points: series(|r| mps_to_kmh(r.speed_mps)),
                },
            ],
        )?,
        svg(
            "Road gradient",
            "%",
            &[Line {
                label: "gradient",
                color: GREEN,
                points: series(|r| r.gradient_percent),
            }],
        )?,
        svg(
            "Wheel-hub power",
            "kW",
            &[Line {
                label: "wheel-hub power",
                color: MAGENTA,
                points: series(|r| r.wheel_power_w / 1e3),
            }],
        )?,
        svg(
            "Cumulative positive wheel-hub work vs reference WHTC x 0.95²",
            "kWh",
            &[
                Line {
                    label: "reference",
                    color: BLUE,
                    points: reference_curve,
                },
                Line {
                    label: "actual",
                    color: RED,
                    points: cumulative,
                },
            ],
        )?,
        svg(
            "Pedals",
            "0..1",
            &[
                Line {
                    label: "accelerator",
                    color: GREEN,
                    points: series(|r| r.accelerator),
                },
                Line {
                    label: "brake",
                    color: RED,
                    points: series(|r| r.brake),
                },
            ],
        )?,
    ];
    let soc: Vec<_> = thin(&rec.telemetry)
        .filter(|t| t.present & ptb_protocol::present::STORAGE != 0)
        .map(|t| (t.bed_time_s, t.storage_soc))
        .collect();
    if soc.len() > 1 {
        plots.push(svg(
            "Storage state of charge",
            "SOC",
            &[Line {
                label: "SOC",
                color: BLUE,
                points: soc,
            }],
        )?);
    }
    plots.extend(loop_plots(rec)?);
    let mut html = String::new();
    let _ = write!(
        html,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>ptbd report</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}\
         td{{border:1px solid #ccc;padding:2px 8px}}</style></head><body>\
         <h1>ptbd test report</h1><p>Recomputed from the recording alone (gtr No. 4 Annex 10, \
         powertrain method). ptbd {}</p><pre>{}</pre><h2>Plots</h2>",
        escape(&rec.meta.version),
        escape(&summary.to_string())
    );
    for p in plots {
        let _ = write!(html, "<div>{p}</div>");
    }
    let _ = write!(
        html,
        "<h2>Violations</h2><table><tr><td>start s</td><td>end s</td><td>max excess km/h</td></tr>"
    );
    for v in &summary.violations {
        let _ = write!(
            html,
            "<tr><td>{:.2}</td><td>{:.2}</td><td>{:.3}</td></tr>",
            v.start_s, v.end_s, v.max_excess_kmh
        );
    }
    html.push_str("</table>");
    component_tables(&mut html, report);
    let _ = writeln!(
        html,
        "<h2>Configuration</h2><pre>{}</pre></body></html>",
        escape(&rec.meta.config)
    );
    Ok(html)
}

/// The component work and, with a reference run, the regressions.
fn component_tables(html: &mut String, report: &Report) {
    if let Some(c) = &report.components {
        let _ = write!(
            html,
            "<h2>Powertrain components (telemetry, {} samples, {:.1} s shifting)</h2><table>\
             <tr><td>component</td><td>positive kWh</td><td>negative kWh</td></tr>",
            c.samples, c.shifting_s
        );
        for (name, w) in [
            ("engine", c.engine),
            ("e-machine", c.emachine),
            ("storage", c.storage),
        ] {
            if let Some(w) = w {
                let _ = write!(
                    html,
                    "<tr><td>{name}</td><td>{:.4}</td><td>{:.4}</td></tr>",
                    j_to_kwh(w.positive_j),
                    j_to_kwh(w.negative_j)
                );
            }
        }
        html.push_str("</table>");
    }
    if let Some(r) = &report.comparison {
        let c = &r.comparison;
        let _ = write!(
            html,
            "<h2>Regressions against {}</h2><p>{} samples, {} excluded as gear-shift periods \
             (± {} s; excluded from regressions only, never from work).</p><table>\
             <tr><td>signal</td><td>slope</td><td>intercept</td><td>R²</td><td>limit</td>\
             <td></td></tr>",
            escape(&r.reference),
            c.samples,
            c.excluded_samples,
            c.shift_margin_s
        );
        for g in &c.regressions {
            let _ = write!(
                html,
                "<tr><td>{}</td><td>{:.4}</td><td>{:.3}</td><td>{:.4}</td><td>{}</td><td>{}</td></tr>",
                g.signal.name(),
                g.fit.slope,
                g.fit.intercept,
                g.fit.r2,
                g.min_r2,
                if g.pass { "ok" } else { "FAIL" }
            );
        }
        if let Some(ratio) = c.engine_positive_work_ratio {
            let _ = write!(
                html,
                "<tr><td>positive engine work ratio</td><td colspan=\"3\">{ratio:.4}</td>\
                 <td>{}</td><td>{}</td></tr>",
                ptbd_core::comparison::MIN_ENGINE_WORK_RATIO,
                if ratio >= ptbd_core::comparison::MIN_ENGINE_WORK_RATIO {
                    "ok"
                } else {
                    "FAIL"
                }
            );
        }
        html.push_str("</table>");
    }
}

/// `s` with HTML's special characters escaped.
pub(crate) fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use ptbd_core::evaluation::Tolerance;
    use ptbd_core::schedule::Schedule;
    use ptbd_record::{RunMeta, StepRow};

    /// A crafted recording: markup in its version, an absurd last time.
    pub(crate) fn crafted() -> Recording {
        Recording {
            meta: RunMeta {
                schedule: "s".into(),
                rate_hz: 100.0,
                rated_power_kw: 200.0,
                dt_s: 0.01,
                tolerance: Tolerance::default(),
                bed: "b".into(),
                mode: "inproc".into(),
                version: "<script>alert('x')</script>".into(),
                config: String::new(),
                drivetrain: None,
                driver: None,
                run_id: 0,
                certification: None,
                not_for_certification: None,
                config_sha256: None,
                schedule_sha256: None,
            },
            schedule: Schedule::new("s", vec![0.0, 10.0], vec![0.0, 0.0], vec![0.0, 0.0]).unwrap(),
            steps: vec![StepRow {
                step: 0,
                time_s: 1e18,
                dt_s: 0.01,
                ..StepRow::default()
            }],
            telemetry: vec![],
            timing: vec![],
            states: vec![],
            loop_statistics: vec![],
            fault: None,
            warnings: Vec::new(),
            recoveries: vec![],
            schedule_sha256: String::new(),
            transitions: vec![],
        }
    }

    #[test]
    fn a_crafted_recording_injects_no_markup_and_bounds_the_plots() {
        let rec = crafted();
        let report = crate::report::report(&rec, None, 1.0);
        // With the range unbounded this would build 10^18 points.
        let html = report_html(&rec, &report).unwrap();
        assert!(!html.contains("<script>"), "the version is escaped");
        assert!(html.contains("&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt;"));
    }
}

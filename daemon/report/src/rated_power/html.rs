//! `rated_power.html`: the result table and, per test of the last iteration, the raw 100 Hz
//! `P_sys_raw`, the 5 Hz means with their ±σ band (the spread the COV divides by the mean), and
//! the candidate; drawn like the run report (`crate::html`, plotters SVG, no scripts).

use std::fmt::Write;

use plotters::style::{RGBColor, BLACK, BLUE, RED};

use super::{Outcome, RatedPowerFile};
use crate::html::{escape, svg, Line};
use crate::PlotError;

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".into(), |v| format!("{v:.digits$}"))
}

/// The page of an outcome and its file's numbers.
pub fn page(outcome: &Outcome, file: &RatedPowerFile) -> Result<String, PlotError> {
    let mut html = String::new();
    let _ = write!(
        html,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>ptbd rated power</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}\
         td,th{{border:1px solid #ccc;padding:2px 8px;text-align:right}}</style></head><body>\
         <h1>Rated power of the hybrid system</h1>\
         <p>gtr No. 4 Annex 10, report ch. 7: nine full-load accelerations (Table 7.1), \
         P<sub>sys,raw</sub> = P<sub>wheel hub</sub> / 0.95² at 100 Hz, 5 Hz means of 20 samples, \
         rated power = the highest 5 Hz mean with COV below 2 %. Bed <b>{}</b> ({}).</p>\
         <p>Declared {:.2} kW, determined <b>{:.2} kW</b> ({}, tolerance {} %).</p>\
         <h2>Iterations</h2><table><tr><th>#</th><th>declared kW</th><th>determined kW</th>\
         <th>difference %</th></tr>",
        escape(&file.bed),
        escape(&file.mode),
        file.declared_kw,
        file.determined_kw,
        if file.converged {
            "converged"
        } else {
            "not converged"
        },
        file.tolerance_percent
    );
    for (i, s) in file.iterations.iter().enumerate() {
        let _ = write!(
            html,
            "<tr><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{:+.2}</td></tr>",
            i + 1,
            s.declared_kw,
            s.determined_kw,
            100.0 * (s.determined_kw - s.declared_kw) / s.declared_kw
        );
    }
    html.push_str(
        "</table><h2>Tests of the last iteration</h2><table><tr><th>test</th><th>v0 km/h</th>\
         <th>gradient %</th><th>start km/h</th><th>peak raw kW</th><th>candidate kW</th>\
         <th>at s</th><th>COV there</th><th>max COV</th><th>full load s</th><th>end</th></tr>",
    );
    for (i, t) in file.tests.iter().enumerate() {
        let _ = write!(
            html,
            "<tr><td>#{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.2}</td><td>{}</td>\
             <td>{}</td><td>{}</td><td>{}</td><td>{:.1}</td><td>{}</td></tr>",
            i + 1,
            t.initial_speed_kmh,
            t.gradient_percent,
            cell(t.start_speed_kmh, 1),
            t.peak_raw_kw,
            cell(t.rated_candidate_kw, 2),
            cell(t.time_s, 1),
            cell(t.candidate_cov, 4),
            cell(t.max_cov, 4),
            t.full_load_s,
            t.end.map_or("–".into(), |e| format!("{e:?}"))
        );
    }
    html.push_str("</table><h2>Power per test</h2>");
    let last = outcome.iterations.last().expect("at least one iteration");
    for (i, test) in last.tests.iter().enumerate() {
        let trace = &test.result.trace;
        let raw = trace
            .raw_w()
            .iter()
            .enumerate()
            .map(|(k, p)| ((k + 1) as f64 * 0.01, p / 1e3))
            .collect();
        // Each 5 Hz value drawn over its 0.2 s window.
        let steps = |f: &dyn Fn(&ptbd_core::rated_power::PowerBlock) -> f64| {
            trace
                .blocks()
                .iter()
                .flat_map(|b| [(b.time_s - 0.2, f(b) / 1e3), (b.time_s, f(b) / 1e3)])
                .collect::<Vec<_>>()
        };
        let mut lines = vec![
            Line {
                label: "P_sys_raw, 100 Hz",
                color: RGBColor(170, 170, 170),
                points: raw,
            },
            Line {
                label: "P_µ + σ",
                color: RGBColor(150, 190, 240),
                points: steps(&|b| b.mean_w + b.sigma_w),
            },
            Line {
                label: "P_µ − σ",
                color: RGBColor(150, 190, 240),
                points: steps(&|b| b.mean_w - b.sigma_w),
            },
            Line {
                label: "P_µ, 5 Hz",
                color: BLUE,
                points: steps(&|b| b.mean_w),
            },
        ];
        if let Some(c) = test.result.candidate() {
            let end = trace.blocks().last().map_or(c.time_s, |b| b.time_s);
            lines.push(Line {
                label: "candidate (COV < 2 %)",
                color: RED,
                points: vec![(0.0, c.mean_w / 1e3), (end, c.mean_w / 1e3)],
            });
        }
        let cov = trace
            .blocks()
            .iter()
            .filter(|b| b.cov.is_finite())
            .flat_map(|b| [(b.time_s - 0.2, 100.0 * b.cov), (b.time_s, 100.0 * b.cov)])
            .map(|(t, c)| (t, c.min(10.0)))
            .collect();
        let end = trace.blocks().last().map_or(1.0, |b| b.time_s);
        let c = test.result.condition;
        let _ = write!(
            html,
            "<h3>Test #{}: {} km/h, {} %</h3><div>{}</div><div>{}</div>",
            i + 1,
            c.initial_speed_kmh,
            c.gradient_percent,
            svg(
                &format!(
                    "Test #{}: system power from full accelerator ({} km/h, {} %)",
                    i + 1,
                    c.initial_speed_kmh,
                    c.gradient_percent
                ),
                "kW",
                &lines
            )?,
            svg(
                &format!("Test #{}: COV of each 5 Hz value (shown up to 10 %)", i + 1),
                "%",
                &[
                    Line {
                        label: "COV",
                        color: BLACK,
                        points: cov,
                    },
                    Line {
                        label: "2 % limit",
                        color: RED,
                        points: vec![(0.0, 2.0), (end, 2.0)],
                    },
                ],
            )?
        );
    }
    let _ = writeln!(
        html,
        "<h2>Settings</h2><pre>{}</pre></body></html>",
        escape(&toml::to_string(&file.settings).unwrap_or_default())
    );
    Ok(html)
}

//! `ptbd cycle`: a schedule at 1 Hz and its work against the reference WHTC per minicycle.

use std::io::Write;

use anyhow::Result;
use ptbd_config::catalog::{self, Purpose};
use ptbd_core::cycle_work;
use ptbd_core::reference::ReferenceWhtc;
use ptbd_core::schedule::MINICYCLE_BOUNDARIES_S;
use ptbd_core::units::{j_to_kwh, mps_to_kmh};

/// Arguments of `ptbd cycle`.
#[derive(clap::Args)]
pub struct Args {
    /// Rated power of the hybrid system, kW (20-1000).
    #[arg(long)]
    rated_power_kw: f64,
    /// Schedule name (default, cwtvc, whvc, whvc-931-1800) or CSV file.
    #[arg(long, default_value = "default")]
    schedule: String,
    /// Print the schedule at 1 Hz as CSV on stdout (the summary goes to stderr).
    #[arg(long)]
    csv: bool,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let vehicle = super::vehicle_for(args.rated_power_kw)?;
    let resolved = catalog::resolve(&args.schedule, args.rated_power_kw, Purpose::Evaluate)?;
    let s = &resolved.schedule;
    let mut summary: Box<dyn Write> = if args.csv {
        Box::new(std::io::stderr())
    } else {
        Box::new(std::io::stdout())
    };
    if args.csv {
        let mut out = std::io::stdout().lock();
        writeln!(out, "time_s,speed_kmh,gradient_percent")?;
        let (a, b) = (
            s.start_time_s().ceil() as u64,
            s.end_time_s().floor() as u64,
        );
        for t in a..=b {
            let x = s.target(t as f64);
            writeln!(
                out,
                "{t},{:.4},{:.4}",
                mps_to_kmh(x.speed_mps),
                x.gradient_percent
            )?;
        }
    }
    let w = summary.as_mut();
    writeln!(w, "schedule   {}", s.name())?;
    if resolved.partial {
        writeln!(
            w,
            "           (part of a cycle: for evaluation only, cannot be driven as a test)"
        )?;
    }
    writeln!(
        w,
        "length     {:.0} s ({:.0}-{:.0} s)",
        s.duration_s(),
        s.start_time_s(),
        s.end_time_s()
    )?;
    writeln!(w, "distance   {:.3} km", s.distance_m() / 1e3)?;
    let windows = cycle_work::by_window(
        s,
        &vehicle,
        &ReferenceWhtc::embedded(),
        &MINICYCLE_BOUNDARIES_S,
    );
    writeln!(
        w,
        "\npositive wheel-hub work of the generic vehicle vs reference WHTC x 0.95² (eq. 7/8):"
    )?;
    writeln!(
        w,
        "{:>11} {:>10} {:>10} {:>7} {:>11} {:>11} {:>9}",
        "window s", "work kWh", "ref kWh", "ratio", "cum kWh", "cum ref", "cum err %"
    )?;
    let total_ref = windows.last().map_or(0.0, |x| x.cumulative_reference_j);
    for x in &windows {
        let ratio = if x.reference_j > 0.0 {
            format!("{:.3}", x.positive_j / x.reference_j)
        } else {
            "-".into()
        };
        writeln!(
            w,
            "{:>5}-{:<5} {:>10.3} {:>10.3} {:>7} {:>11.3} {:>11.3} {:>9.2}",
            x.start_s,
            x.end_s,
            j_to_kwh(x.positive_j),
            j_to_kwh(x.reference_j),
            ratio,
            j_to_kwh(x.cumulative_positive_j),
            j_to_kwh(x.cumulative_reference_j),
            100.0 * (x.cumulative_positive_j - x.cumulative_reference_j) / total_ref
        )?;
    }
    if let Some(last) = windows.last() {
        writeln!(
            w,
            "total      {:>10.3} {:>10.3} {:>7.4}   (negative work {:.3} kWh)",
            j_to_kwh(last.cumulative_positive_j),
            j_to_kwh(last.cumulative_reference_j),
            last.cumulative_positive_j / last.cumulative_reference_j,
            j_to_kwh(windows.iter().map(|x| x.negative_j).sum())
        )?;
    }
    if let Some(solved) = &resolved.minicycle {
        writeln!(
            w,
            "\nMinicycle gradients (basic method, report ch. 5.2; inverted in decelerations):"
        )?;
        for x in solved {
            let merged = if x.minicycles > 1 {
                format!("  ({} minicycles merged)", x.minicycles)
            } else {
                String::new()
            };
            let residual = if x.matched {
                String::new()
            } else {
                format!(
                    "  residual {:+.3} kWh",
                    j_to_kwh(x.positive_j - x.reference_j)
                )
            };
            writeln!(
                w,
                "{:>5}-{:<5} {:>+7.3} %{merged}{residual}",
                x.start_s, x.end_s, x.gradient_percent
            )?;
        }
    }
    Ok(())
}

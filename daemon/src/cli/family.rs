//! `ptbd family`: the hybrid family check of a member's recording against its parent's
//! (report ch. 8).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use ptbd_core::family::FamilyConfig;
use ptbd_report::family::{family, write, Input};

/// Arguments of `ptbd family` (writes family.json and family.html).
#[derive(clap::Args)]
pub struct Args {
    /// The parent powertrain's recording (MCAP).
    parent: PathBuf,
    /// The member powertrain's recording (MCAP).
    member: PathBuf,
    /// Output directory.
    #[arg(long, default_value = "out/family")]
    out: PathBuf,
    /// Tolerances and shift margin (TOML, see configs/family/gtr4.toml); default: gtr No. 4's.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The parent engine's maximum torque, N·m, instead of its recorded
    /// `bed.engine_max_torque_nm`.
    #[arg(long)]
    parent_max_torque_nm: Option<f64>,
    /// The member engine's maximum torque, N·m, instead of its recorded
    /// `bed.engine_max_torque_nm`.
    #[arg(long)]
    member_max_torque_nm: Option<f64>,
}

/// Reads and checks a family-check configuration; the error names the file and every rule
/// broken.
fn load_config(path: &Path) -> Result<FamilyConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let config: FamilyConfig =
        toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let errors = config.errors();
    if errors.is_empty() {
        Ok(config)
    } else {
        Err(anyhow!("{}: {}", path.display(), errors.join("; ")))
    }
}

/// Runs the command: exit 0 when the member passes, 1 when it fails a criterion; unreadable
/// recordings, an unknown maximum torque or a bad configuration are errors (exit 2).
pub fn run(args: &Args) -> Result<ExitCode> {
    let config = args
        .config
        .as_deref()
        .map(load_config)
        .transpose()?
        .unwrap_or_default();
    let parent = super::report::read_recording(&args.parent)?;
    let member = super::report::read_recording(&args.member)?;
    let (report, points) = family(
        &Input {
            path: &args.parent,
            recording: &parent,
            max_torque_override_nm: args.parent_max_torque_nm,
        },
        &Input {
            path: &args.member,
            recording: &member,
            max_torque_override_nm: args.member_max_torque_nm,
        },
        &config,
    )
    .map_err(|e| anyhow!(e))?;
    let (json, html) = write(&report, &points, &args.out).map_err(|e| anyhow!(e))?;
    let r = &report.result;
    println!(
        "{} of {} member samples in the regression ({} excluded as gear shifts ± {} s, {} \
         without engine torque)",
        r.points, r.samples, r.excluded_points, r.shift_margin_s, r.without_engine_points
    );
    for c in &r.criteria {
        let bound = |b: Option<f64>, op: &str| b.map(|v| format!(" {op} {v:.4}"));
        println!(
            "  {:<10} {:>9.4}{}{}  {}",
            c.name,
            c.value,
            bound(c.min, ">=").unwrap_or_default(),
            bound(c.max, "<=").unwrap_or_default(),
            if c.pass { "ok" } else { "FAIL" }
        );
    }
    if let Some(ratio) = r.engine_positive_work_ratio {
        println!("  positive engine work, member / parent: {ratio:.4}");
    }
    println!(
        "family check {}; written to {} and {}",
        if r.pass { "PASSES" } else { "FAILS" },
        json.display(),
        html.display()
    );
    Ok(if r.pass {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

//! `ptbd replay`: a recording re-simulated through the controller, compared bit for bit.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use ptbd_report::replay::{replay, Verdict};

/// Arguments of `ptbd replay`.
#[derive(clap::Args)]
pub struct Args {
    /// The recording (MCAP) of any run: lock-step, in process or real time.
    recording: PathBuf,
    /// Also write the verdict to `<out>/replay.json`.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Runs the command: exit 0 when every step is identical, 1 at a divergence (printed with its
/// step and field); an unreadable or unreplayable recording is an error (exit 2).
pub fn run(args: &Args) -> Result<ExitCode> {
    let recording = super::report::read_recording(&args.recording)?;
    let verdict =
        replay(&recording).map_err(|e| anyhow::anyhow!("{}: {e}", args.recording.display()))?;
    let (json, code) = match &verdict {
        Verdict::Identical { steps } => {
            println!(
                "identical: {steps} steps of {} replayed bit for bit",
                args.recording.display()
            );
            (
                serde_json::json!({"verdict": "identical", "steps": steps, "divergence": null}),
                ExitCode::SUCCESS,
            )
        }
        Verdict::Diverged(d) => {
            println!("diverged at {d}");
            (
                serde_json::json!({"verdict": "diverged", "steps": d.step, "divergence": {
                    "step": d.step, "field": d.field, "recorded": d.recorded, "replayed": d.replayed
                }}),
                ExitCode::from(1),
            )
        }
    };
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let path = out.join("replay.json");
        ptbd_report::summary::write_atomic(&path, &(serde_json::to_string_pretty(&json)? + "\n"))
            .map_err(anyhow::Error::msg)?;
    }
    Ok(code)
}

//! `ptbd report` and `ptbd recover`: results from a recording alone, and rescue of a
//! recording that lost its end.

use std::path::PathBuf;

use anyhow::{anyhow, Context, Result};
use ptbd::record::{self, report};

/// Arguments of `ptbd report` (writes report.json and a self-contained report.html).
#[derive(clap::Args)]
pub struct Args {
    /// The recording (MCAP).
    recording: PathBuf,
    /// Output directory for report.json.
    #[arg(long, default_value = "out/report")]
    out: PathBuf,
}

/// Arguments of `ptbd recover`.
#[derive(clap::Args)]
pub struct RecoverArgs {
    /// The damaged recording (MCAP, e.g. from a killed process).
    recording: PathBuf,
    /// Where to write the readable copy.
    #[arg(long)]
    out: PathBuf,
}

/// Export formats.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// One CSV file per topic, units in the column names.
    Csv,
    /// One ASAM MDF 4 file (`recording.mf4`), a channel group per topic, units on every channel.
    Mdf4,
}

/// Arguments of `ptbd export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// The recording (MCAP).
    recording: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value = "csv")]
    format: Format,
    /// Output directory.
    #[arg(long, default_value = "out/export")]
    out: PathBuf,
}

/// Runs `ptbd export`.
pub fn export(args: &ExportArgs) -> Result<()> {
    let bytes = std::fs::read(&args.recording)
        .with_context(|| format!("cannot read {}", args.recording.display()))?;
    let recording =
        report::read(&bytes).map_err(|e| anyhow!("{}: {e}", args.recording.display()))?;
    let files = match args.format {
        Format::Csv => report::export_csv(&recording, &args.out).map_err(|e| anyhow!(e))?,
        Format::Mdf4 => vec![record::mdf4::export(&recording, &args.out).map_err(|e| anyhow!(e))?],
    };
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}

/// Runs `ptbd report`.
pub fn run(args: &Args) -> Result<()> {
    let bytes = std::fs::read(&args.recording)
        .with_context(|| format!("cannot read {}", args.recording.display()))?;
    let recording =
        report::read(&bytes).map_err(|e| anyhow!("{}: {e}", args.recording.display()))?;
    let summary = report::summarize(&recording);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let path = args.out.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    let html =
        record::html::report_html(&recording, &summary).map_err(|e| anyhow!("report.html: {e}"))?;
    std::fs::write(args.out.join("report.html"), html)
        .with_context(|| format!("cannot write report.html in {}", args.out.display()))?;
    println!("{summary}");
    println!(
        "recomputed from {} ({} steps, {} telemetry messages); report written to {}",
        args.recording.display(),
        recording.steps.len(),
        recording.telemetry.len(),
        path.display()
    );
    Ok(())
}

/// Runs `ptbd recover`.
pub fn recover(args: &RecoverArgs) -> Result<()> {
    let n = record::recover(&args.recording, &args.out).map_err(|e| anyhow!(e))?;
    println!("recovered {n} messages into {}", args.out.display());
    Ok(())
}

//! `ptbd report` and `ptbd recover`: results from a recording alone, and rescue of a
//! recording that lost its end or has damaged chunks.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use ptbd_record::reader;
use ptbd_report::report;

/// Arguments of `ptbd report` (writes report.json and a self-contained report.html).
#[derive(clap::Args)]
pub struct Args {
    /// The recording (MCAP).
    recording: PathBuf,
    /// Output directory for report.json.
    #[arg(long, default_value = "out/report")]
    out: PathBuf,
    /// A reference run (MCAP) of the same schedule: engine, e-machine and storage torque and
    /// power of this run are regressed against it (report Table 9.1).
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Time excluded from those regressions before and after each gear shift, s.
    #[arg(long, default_value_t = ptbd_core::comparison::DEFAULT_SHIFT_MARGIN_S)]
    shift_margin_s: f64,
}

/// Arguments of `ptbd recover`.
#[derive(clap::Args)]
pub struct RecoverArgs {
    /// The damaged recording (MCAP, e.g. from a killed process, or with damaged chunks).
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
    let recording = read_recording(&args.recording)?;
    let files = match args.format {
        Format::Csv => report::export_csv(&recording, &args.out).map_err(|e| anyhow!(e))?,
        Format::Mdf4 => {
            vec![ptbd_report::mdf4::export(&recording, &args.out).map_err(|e| anyhow!(e))?]
        }
    };
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}

/// Reads and decodes a recording; the error names the file.
pub fn read_recording(path: &std::path::Path) -> Result<reader::Recording> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    reader::read(&bytes).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Runs `ptbd report`.
pub fn run(args: &Args) -> Result<()> {
    if !(args.shift_margin_s.is_finite() && (0.0..=10.0).contains(&args.shift_margin_s)) {
        bail!(
            "--shift-margin-s {}: must be between 0 and 10 s",
            args.shift_margin_s
        );
    }
    let recording = read_recording(&args.recording)?;
    let reference = args.reference.as_deref().map(read_recording).transpose()?;
    let name = args.reference.as_ref().map(|p| p.display().to_string());
    let (report, path) = report::write(
        &recording,
        name.as_deref().zip(reference.as_ref()),
        args.shift_margin_s,
        &args.out,
    )
    .map_err(|e| anyhow!(e))?;
    println!("{}", report.summary);
    if let Some(c) = &report.comparison {
        println!("{c}");
    }
    println!(
        "recomputed from {} ({} steps, {} telemetry messages); report written to {}",
        args.recording.display(),
        recording.steps.len(),
        recording.telemetry.len(),
        path.display()
    );
    Ok(())
}

/// Runs `ptbd recover`: each part skipped on stderr, what was recovered on stdout.
pub fn recover(args: &RecoverArgs) -> Result<()> {
    let recovery = ptbd_record::recover(&args.recording, &args.out).map_err(|e| anyhow!(e))?;
    for skipped in &recovery.skipped {
        eprintln!("skipped {skipped}");
    }
    println!("{recovery}");
    println!(
        "written to {}, marked as recovered: its report is never VALID",
        args.out.display()
    );
    Ok(())
}

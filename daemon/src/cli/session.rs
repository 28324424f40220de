//! Running a configured controller against a bed with a progress bar, and writing the summary.

use std::path::Path;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use ptbd::controller::Controller;
use ptbd::link::BedLink;
use ptbd::runner::{self, RunInfo};
use ptbd::summary::Summary;

/// Runs to the end with a progress bar on stderr, writes `out/summary.json`, prints the summary.
pub fn execute(
    controller: &mut Controller,
    link: &mut dyn BedLink,
    info: &RunInfo,
    out: &Path,
) -> Result<Summary> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let total = controller.total_steps();
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} {msg:>12} [{bar:40}] {pos}/{len} steps ({per_sec}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let every = (total / 200).max(1);
    let summary = runner::run(controller, link, info, |r| {
        if r.command.step % every == 0 {
            bar.set_position(r.command.step);
            bar.set_message(format!("t={:.0} s", r.time_s));
        }
    })?;
    bar.finish_and_clear();
    write_summary(&summary, out)?;
    Ok(summary)
}

/// Writes `out/summary.json` and prints the summary.
pub fn write_summary(summary: &Summary, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let path = out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(summary)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    println!("{summary}");
    println!("summary written to {}", path.display());
    Ok(())
}

//! Running a configured controller against a bed with a progress bar, and writing the summary.

use std::path::Path;

use anyhow::{anyhow, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use ptbd::cycle::{self, CycleEnd, Judge};
use ptbd::link::BedLink;
use ptbd::runner;
use ptbd_core::controller::Controller;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_record::RunInfo;
use ptbd_record::RunMeta;
use ptbd_report::summary::Summary;

/// Runs to the end with a progress bar on stderr, records the run to `out/recording.mcap`,
/// writes `out/summary.json` (and with `report` the report), prints the summary.
#[allow(clippy::too_many_arguments)]
pub fn execute(
    controller: &mut Controller,
    link: &mut dyn BedLink,
    info: &RunInfo,
    options: &RealtimeOptions,
    out: &Path,
    meta: RunMeta,
    judge: Judge,
    report: bool,
) -> Result<Summary> {
    // The signals are handled before the recording exists: a SIGINT from then on is a stop.
    let stop = ptbd::stop::StopFlags::with_signal(
        runner::stop_on_signals().context("cannot handle SIGINT/SIGTERM")?,
    );
    let recorder =
        cycle::recorder(out, meta, controller.schedule().clone()).map_err(anyhow::Error::msg)?;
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
    let end = cycle::run_cycle(
        out,
        recorder,
        judge,
        report,
        |sink| {
            runner::run(controller, link, info, options, &stop, sink.as_ref(), |t| {
                if let Some(r) = t.step.filter(|r| r.command.step % every == 0) {
                    bar.set_position(r.command.step);
                    bar.set_message(format!("t={:.0} s", r.time_s));
                }
            })
        },
        |_, _| bar.finish_and_clear(),
    );
    report_end(end, out)
}

/// Prints a cycle's summary and where it was written; the cycle's error, if it had one.
pub fn report_end(end: CycleEnd, out: &Path) -> Result<Summary> {
    if let Some(summary) = &end.summary {
        println!("{summary}");
        println!("summary written to {}", out.join(cycle::SUMMARY).display());
    }
    match (end.error, end.summary) {
        (None, Some(summary)) => Ok(summary),
        (error, _) => Err(anyhow!(error.unwrap_or_else(|| end.reasons.join("; ")))),
    }
}

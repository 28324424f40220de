//! Running a configured controller against a bed with a progress bar, and writing the summary.

use std::path::Path;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use ptbd::link::BedLink;
use ptbd::record::{Recorder, RunMeta};
use ptbd::runner::{self, RunInfo};
use ptbd::summary::{RecordingInfo, Summary};
use ptbd_core::controller::Controller;
use ptbd_core::realtime::RealtimeOptions;

/// How a finished run is judged beyond its evaluation.
#[derive(Debug, Clone, Copy)]
pub struct Judge {
    /// Largest |ΔE_storage| / W_sys of a balanced cycle (`charge_balance.max_energy_ratio`).
    pub max_energy_ratio: f64,
    /// Whether the run is for certification (a certification test whose pre-test checks
    /// passed).
    pub certification: bool,
}

impl Judge {
    /// The judgement a configuration asks for, before any pre-test check.
    pub fn of(config: &ptbd::config::RunConfig) -> Self {
        Self {
            max_energy_ratio: config.charge_balance.max_energy_ratio,
            certification: config.certification,
        }
    }
}

/// Runs to the end with a progress bar on stderr, records the run to `out/recording.mcap`,
/// writes `out/summary.json`, prints the summary.
pub fn execute(
    controller: &mut Controller,
    link: &mut dyn BedLink,
    info: &RunInfo,
    options: &RealtimeOptions,
    out: &Path,
    meta: RunMeta,
    judge: Judge,
) -> Result<Summary> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let recording = out.join("recording.mcap");
    // An old summary never stands beside a new recording.
    let _ = std::fs::remove_file(out.join("summary.json"));
    let recorder = Recorder::start(&recording, meta, controller.schedule().clone());
    let stop = ptbd::stop::StopFlags::with_signal(
        runner::stop_on_signals().context("cannot handle SIGINT/SIGTERM")?,
    );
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
    let sink = recorder.sink();
    let result = runner::run(controller, link, info, options, &stop, sink.as_ref(), |t| {
        if let Some(r) = t.step.filter(|r| r.command.step % every == 0) {
            bar.set_position(r.command.step);
            bar.set_message(format!("t={:.0} s", r.time_s));
        }
    });
    drop(sink);
    bar.finish_and_clear();
    match result {
        Ok(summary) => finish(recorder, &recording, Ok(summary), out, judge),
        // A run that failed after it began still gets its (invalid) summary.
        Err(e) => {
            if let Some(summary) = e.summary {
                finish(recorder, &recording, Ok(*summary), out, judge)?;
            }
            Err(e.error.into())
        }
    }
}

/// Finalises the recording, adds it to the summary of `result`, judges it, writes and prints
/// it.
pub fn finish(
    recorder: Recorder,
    recording: &Path,
    result: Result<Summary>,
    out: &Path,
    judge: Judge,
) -> Result<Summary> {
    let finished = recorder.finish();
    let mut summary = match result {
        Ok(mut summary) => {
            summary.judge_charge_balance(judge.max_energy_ratio);
            summary.certification = judge.certification;
            summary
        }
        Err(e) => {
            // A run that failed after it began (a panic of the loop, a lost session): its
            // summary from what the recording holds, invalid with the reason.
            if finished.is_ok() {
                if let Ok(summary) =
                    ptbd::record::report::summary_of_failed_run(recording, &format!("{e:#}"))
                {
                    write_summary(&summary, out)?;
                }
            }
            return Err(e);
        }
    };
    match &finished {
        Ok((records, dropped)) => {
            summary.recording = Some(RecordingInfo {
                path: recording.display().to_string(),
                records: *records,
                dropped: *dropped,
            });
            if *dropped > 0 {
                summary.valid = false;
                summary
                    .invalid_reasons
                    .push(format!("{dropped} records dropped by the recording"));
            }
        }
        // The summary is written when the recording failed too: it says so.
        Err(e) => {
            summary.valid = false;
            summary.invalid_reasons.push(format!("recording: {e}"));
        }
    }
    write_summary(&summary, out)?;
    finished.map_err(|e| anyhow::anyhow!("recording: {e}"))?;
    Ok(summary)
}

/// Writes `out/summary.json` and prints the summary.
pub fn write_summary(summary: &Summary, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let path = out.join("summary.json");
    ptbd::summary::write_atomic(&path, &(serde_json::to_string_pretty(summary)? + "\n"))
        .map_err(anyhow::Error::msg)?;
    println!("{summary}");
    println!("summary written to {}", path.display());
    Ok(())
}

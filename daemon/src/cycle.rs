//! Edge: one cycle, recorded and judged — the one path of `ptbd run` (both clocks), `ptbd
//! serve` and the procedures' cycles. The recorder is started ([`recorder`]), the loop drives
//! the run (lock-step [`crate::runner::run`] or real-time [`crate::realtime::run`], given as a
//! closure), the recording is finalised, a run that failed after it began is summed up from
//! its recording ([`report::summary_of_failed_run`]), the core decides the outcome
//! ([`ptbd_core::outcome`]), `summary.json` is written, then the report.

use std::path::Path;

use ptbd_core::outcome::{self, End, Facts};
use ptbd_core::schedule::Schedule;

use crate::runner::RunError;
use ptbd_record::{RecordSink, Recorder, RunMeta};
use ptbd_report::file::FileError;
use ptbd_report::report;
use ptbd_report::summary::{RecordingInfo, Summary};

/// The recording's file in a cycle's directory.
pub const RECORDING: &str = "recording.mcap";
/// The summary's file in a cycle's directory.
pub const SUMMARY: &str = "summary.json";

/// How a cycle is judged beyond its evaluation.
#[derive(Debug, Clone)]
pub struct Judge {
    /// Largest |ΔE_storage| / W_sys of a balanced cycle (`charge_balance.max_energy_ratio`).
    pub max_energy_ratio: f64,
    /// Why the run is not for certification (`certification = false`, or the pre-test check
    /// that failed); `None`: a certification run.
    pub not_for_certification: Option<String>,
}

impl Judge {
    /// The judgement a configuration asks for, before any pre-test check.
    pub fn of(config: &ptbd_config::run::RunConfig) -> Self {
        Self {
            max_energy_ratio: config.charge_balance.max_energy_ratio,
            not_for_certification: outcome::not_for_certification(config.certification, &[]),
        }
    }
}

/// How a cycle ended.
#[derive(Debug, Clone)]
pub struct CycleEnd {
    /// Why it ended (the core's [`End`]).
    pub end: End,
    /// Its summary, judged and written to `summary.json`, if there is one (a run that failed
    /// before it began, or whose recording is lost too, has none).
    pub summary: Option<Summary>,
    /// Why it is invalid: the summary's reasons and what failed around it.
    pub reasons: Vec<String>,
    /// What went wrong beyond the run's verdict — the run's failure, the recording's, writing
    /// the summary or the report — for a command's exit status.
    pub error: Option<String>,
}

/// Creates `dir` and starts its recording (an old summary never stands beside a new
/// recording).
pub fn recorder(dir: &Path, meta: RunMeta, schedule: Schedule) -> Result<Recorder, FileError> {
    ptbd_report::file::create_dir(dir)?;
    let _ = std::fs::remove_file(dir.join(SUMMARY));
    Ok(Recorder::start(&dir.join(RECORDING), meta, schedule))
}

/// Drives one cycle recorded by `recorder` into `dir`: `drive` runs the loop with the
/// recorder's sink; `ended` sees the end before the recording is finalised (the service
/// records its last transition there). Then the outcome, `summary.json`, and with `report`
/// the report (`report.json`, `report.html`).
pub fn run_cycle(
    dir: &Path,
    recorder: Recorder,
    judge: Judge,
    report: bool,
    drive: impl FnOnce(Option<RecordSink>) -> Result<Summary, RunError>,
    ended: impl FnOnce(&End, Option<&Summary>),
) -> CycleEnd {
    let path = dir.join(RECORDING);
    let (summary, failed) = match drive(recorder.sink()) {
        Ok(summary) => (Some(summary), None),
        Err(e) => (e.summary.map(|s| *s), Some(e.error.to_string())),
    };
    let end = match &summary {
        Some(s) => End::of(&Facts {
            failed: failed.clone(),
            ..s.facts()
        }),
        None => End::Failed(failed.clone().unwrap_or_default()),
    };
    ended(&end, summary.as_ref());
    let finished = recorder.finish();
    // Each error, and whether the judge sees it as a fact of the run (then a summary's reasons
    // name it already).
    let mut errors: Vec<(String, bool)> = failed.iter().map(|e| (e.clone(), true)).collect();
    let summary = match (summary, &finished) {
        (Some(s), _) => Some(s),
        // A run that failed after it began (its loop panicked): its summary from what the
        // recording holds.
        (None, Ok(_)) => {
            let error = failed.clone().unwrap_or_default();
            report::summary_of_failed_run(&path, &error)
                .map_err(|r| errors.push((format!("its recording: {r}"), false)))
                .ok()
        }
        (None, Err(_)) => None,
    };
    let recording = match &finished {
        Ok((_, dropped)) => outcome::Recording::Written { dropped: *dropped },
        Err(e) => {
            errors.push((format!("recording: {e}"), true));
            outcome::Recording::Failed(e.to_string())
        }
    };
    let summary = summary.map(|mut s| {
        if let Ok((records, dropped)) = &finished {
            s.recording = Some(RecordingInfo {
                path: path.display().to_string(),
                records: *records,
                dropped: *dropped,
            });
        }
        s.certification = judge.not_for_certification.is_none();
        s.not_for_certification = judge.not_for_certification.clone();
        s.judge(&Facts {
            failed: failed.clone(),
            max_energy_ratio: Some(judge.max_energy_ratio),
            recording: recording.clone(),
            ..s.facts()
        });
        s
    });
    if let Some(s) = &summary {
        if let Err(e) = ptbd_report::file::write_json(&dir.join(SUMMARY), s) {
            errors.push((e.to_string(), false));
        }
    }
    if report {
        if let Err(e) = report::write_for_file(&path, dir) {
            errors.push((format!("report: {e}"), false));
        }
    }
    // A judged summary names the run's failure and the recording's among its reasons; what
    // came after the judgement (writing the summary, the report) is added.
    let reasons = match &summary {
        Some(s) => s
            .invalid_reasons
            .iter()
            .cloned()
            .chain(
                errors
                    .iter()
                    .filter(|(_, judged)| !judged)
                    .map(|(e, _)| e.clone()),
            )
            .collect(),
        None => errors.iter().map(|(e, _)| e.clone()).collect(),
    };
    CycleEnd {
        end,
        summary,
        reasons,
        error: (!errors.is_empty()).then(|| {
            errors
                .iter()
                .map(|(e, _)| e.as_str())
                .collect::<Vec<_>>()
                .join("; ")
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ptbd_config::run::RunConfig;
    use ptbd_record::RunInfo;

    #[test]
    fn a_run_directory_under_a_regular_file_is_not_created() {
        let base = std::env::temp_dir().join(format!("ptbd-cycle-dir-{}", std::process::id()));
        std::fs::create_dir_all(&base).unwrap();
        let plain = base.join("plain");
        std::fs::write(&plain, "x").unwrap();
        let config = RunConfig::new(200.0);
        let controller = config.build().unwrap().controller;
        let info = RunInfo {
            mode: "inproc".into(),
            bed: "bed1".into(),
            rate_hz: 100.0,
            run_id: 1,
        };
        let meta = RunMeta::new(&controller, &info, &config, false);
        let dir = plain.join("run");
        let Err(e) = recorder(&dir, meta, controller.schedule().clone()) else {
            panic!("a directory under a regular file was created");
        };
        assert!(
            matches!(&e, FileError::CreateDir { path, .. } if *path == dir),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with(&format!("cannot create {}: ", dir.display())),
            "{e}"
        );
        std::fs::remove_dir_all(&base).unwrap();
    }
}

//! One run of `ptbd serve` on a thread of its own: the loop (real time or lock-step), the
//! recording, the summary and the report of each cycle, and the procedures (a `[sequence]`
//! test's cold and hot cycles, the rated-power procedure). It hands back how the run ended;
//! the service thread decides nothing from what the run broadcasts.

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptb_protocol::{DaemonState, DaemonView};
use ptb_zenoh::Publisher;
use ptbd_core::outcome::{self, End, ProcedureFacts, Scope};
use ptbd_core::service::{end_state, RunEnd, RunState, StopCause};
use zenoh::Session;

use super::api::LastResult;
use crate::cycle;
use crate::integrity;
use crate::link::lockstep::ZenohLockstep;
use crate::live::LiveFeed;
use crate::procedure::{self, TestBed, TestBedError, TestOptions};
use crate::rated_power;
use crate::runner;
use crate::stop::StopFlags;
use ptbd_config::run::{Built, Procedure, RunConfig};
use ptbd_config::serve::{ServeClock, ServeConfig};
use ptbd_record::RunInfo;
use ptbd_record::{Event, RecordSink, Recorder, RunMeta, Tap, Transition};
use ptbd_report::summary::Summary;

/// What a run's thread hands back.
pub(super) struct RunOutcome {
    pub(super) end: RunEnd,
    pub(super) result: LastResult,
}

/// What the service and a run's thread share.
pub(super) struct RunShared {
    /// The run's recording, until its thread closes it (the service records its transitions).
    pub(super) recording: Mutex<Option<RecordSink>>,
    /// Why a stop is in progress, if one is.
    pub(super) stopping: Mutex<Option<StopCause>>,
    /// The live view, if the service has one.
    pub(super) live: Option<LiveFeed>,
    /// Where the run's loop sends its faults, warnings and states (never waited for).
    pub(super) events: SyncSender<Event>,
}

impl RunShared {
    /// Records a transition of the run, and shows it live.
    pub(super) fn record(&self, t: Transition) {
        let event = Event::Transition(t);
        if let Some(live) = &self.live {
            live.offer(&event);
        }
        if let Some(sink) = self.recording.lock().ok().as_ref().and_then(|s| s.as_ref()) {
            sink.send(event);
        }
    }
}

/// The service's own view of its run: each fault, warning and daemon state the loop records
/// (the service hears its run from the run itself, never through its own broadcasts); a full
/// queue drops it here (it is recorded anyway), the loop never waits.
pub(super) struct RunEvents(pub(super) SyncSender<Event>);

impl Tap for RunEvents {
    fn offer(&self, event: &Event) {
        if matches!(event, Event::Warning(_) | Event::Fault(_) | Event::State(_)) {
            let _ = self.0.try_send(event.clone());
        }
    }
}

/// One run, on its thread: the loop, the recording, the summary and the report of each of
/// its cycles (one, or the cold and hot cycles of a `[sequence]` test).
pub(super) struct RunJob {
    pub(super) config: RunConfig,
    pub(super) controller: ptbd_core::controller::Controller,
    /// The loaded schedule is the complete official WHVC (for the pre-test checks).
    pub(super) official: bool,
    pub(super) info: RunInfo,
    pub(super) dir: PathBuf,
    /// The first cycle's recorder, started before the run (it records the start).
    pub(super) first_recorder: Cell<Option<Recorder>>,
    pub(super) clock: ServeClock,
    pub(super) serve: ServeConfig,
    pub(super) session: Session,
    pub(super) stop: Arc<StopFlags>,
    pub(super) shared: Arc<RunShared>,
}

/// How one cycle of a run ended.
struct CycleEnd {
    /// The state the cycle's last transition went to.
    last: RunState,
    /// The cycle's end, summary and reasons.
    run: cycle::CycleEnd,
}

/// The bed of a `[sequence]` test in `ptbd serve`: each cycle through [`RunJob::cycle`], the
/// preconditioning commands and the soak over the bed's queryable (lock-step: in bed time).
struct JobBed<'a> {
    job: &'a RunJob,
    /// How each cycle driven so far ended.
    cycles: Vec<CycleEnd>,
}

impl TestBed for JobBed<'_> {
    fn precondition(
        &mut self,
        command: &PreconditionCommand,
    ) -> Result<BedConditions, TestBedError> {
        let bed = &self.job.serve.bed;
        Ok(crate::link::precondition_over_zenoh(
            &self.job.session,
            &bed.id,
            command,
            crate::link::lockstep::PRECONDITION_REPLY.max(Duration::from_millis(bed.timeout_ms)),
            crate::link::PRECONDITION_DONE_TIMEOUT,
        )?)
    }

    fn run_cycle(&mut self, dir: &Path, why_not: Option<&str>) -> Result<Summary, TestBedError> {
        // The first cycle (cold) is followed by the hot one.
        let cycle = self
            .job
            .cycle(dir, self.cycles.is_empty(), why_not.map(str::to_owned));
        let summary = cycle.run.summary.clone();
        let reasons = cycle.run.reasons.clone();
        self.cycles.push(cycle);
        summary.ok_or(TestBedError::NoSummary { reasons })
    }

    fn soak(&mut self, duration_s: f64) -> Result<bool, TestBedError> {
        if self.job.stop.any() {
            return Ok(false);
        }
        self.precondition(&PreconditionCommand::Soak { duration_s })
            .map(|_| !self.job.stop.any())
    }
}

impl RunJob {
    /// The run, then its directory's manifest (signed with the service's key).
    pub(super) fn run(self) -> RunOutcome {
        let outcome = self.drive();
        let run = integrity::Run {
            config: &self.config,
            bed: &self.info.bed,
            run_id: self.info.run_id,
            schedule: (self.config.procedure == Procedure::Cycle)
                .then(|| self.controller.schedule()),
        };
        let key = self.serve.integrity.signing_key.as_deref();
        if let Err(e) = integrity::seal(&self.dir, &run, key) {
            tracing::error!(
                run_id = self.info.run_id,
                "manifest of {}: {e}",
                self.dir.display()
            );
        }
        outcome
    }

    fn drive(&self) -> RunOutcome {
        if self.config.procedure == Procedure::RatedPower {
            return self.rated_power();
        }
        if self.config.sequence.is_some() {
            return self.sequence();
        }
        let cycle = self.cycle(
            &self.dir,
            false,
            ptbd_core::outcome::not_for_certification(self.config.certification, &[]),
        );
        let summary = cycle.run.summary.as_ref();
        RunOutcome {
            end: cycle.run.end.run_end(),
            result: LastResult {
                run_id: self.info.run_id.to_string(),
                state: cycle.last.name().to_owned(),
                valid: summary.is_some_and(|s| s.valid && s.completed),
                completed: summary.is_some_and(|s| s.completed),
                directory: self.dir.display().to_string(),
                system_work_kwh: summary.map(|s| s.system_work_kwh),
                work_ratio: summary.map(|s| s.work_ratio),
                invalid_reasons: cycle.run.reasons,
                certification: self.config.certification,
            },
        }
    }

    /// A `[sequence]` test ([`procedure::run_test`]): cold soak, cold cycle, soak, hot cycle,
    /// each cycle in its directory under the run's, the combined result in `test.json`.
    fn sequence(&self) -> RunOutcome {
        let built = Built {
            controller: self.controller.clone(),
            official: self.official,
        };
        let mut bed = JobBed {
            job: self,
            cycles: Vec::new(),
        };
        let test = procedure::run_test(
            &self.config,
            &built,
            &mut bed,
            &self.dir,
            self.info.run_id,
            TestOptions::default(),
        );
        let cycles = bed.cycles;
        let last = cycles.last();
        let stopping = self.stopping();
        let (end, state, reasons) = match (&test, last) {
            (Ok(t), Some(c)) if c.last != RunState::Running => {
                (c.run.end.run_end(), c.last, t.invalid_reasons.clone())
            }
            // The test ended between cycles (a stop during the soak, a soak refused, the bed
            // silent): the vehicle stands after the last cycle's controlled stop.
            _ => {
                let why = match &test {
                    Err(e) => vec![e.to_string()],
                    Ok(t) => t.invalid_reasons.clone(),
                };
                let end = if self.stop.any() {
                    RunEnd::Stopped
                } else {
                    RunEnd::Faulted
                };
                (end, end_state(stopping, end), why)
            }
        };
        if last.is_none_or(|c| c.last != state) {
            self.record_end(stopping, state, reasons.join("; "), 0.0);
        }
        let test = test.ok();
        let weighted = test
            .as_ref()
            .and_then(|t| t.sequence.as_ref())
            .and_then(|s| s.weighted_system_work_kwh);
        RunOutcome {
            end,
            result: LastResult {
                run_id: self.info.run_id.to_string(),
                state: state.name().to_owned(),
                valid: test.as_ref().is_some_and(|t| t.valid),
                completed: test.as_ref().is_some_and(|t| t.completed),
                directory: self.dir.display().to_string(),
                system_work_kwh: weighted,
                work_ratio: None,
                invalid_reasons: reasons,
                certification: test.as_ref().is_some_and(|t| t.certification),
            },
        }
    }

    /// The rated-power procedure with `rated_power_kw` as the declared value
    /// ([`rated_power::determine`], lock-step): `rated_power.json` and `rated_power.html` in the
    /// run's directory, as `ptbd rated-power` writes them, and the procedure's `summary.json`
    /// (the core's [`outcome::procedure_verdict`]); the run's recording holds the service's
    /// transitions.
    fn rated_power(&self) -> RunOutcome {
        let recorder = self.first_recorder.take();
        let bed = &self.serve.bed;
        let declared_kw = self.config.rated_power_kw;
        // The service's loop settings; of the two sets of limits, the stricter (as in a cycle).
        let options = self.serve.test_options(&self.config);
        let config = RunConfig {
            limits: options.limits,
            realtime: options,
            ..self.config.clone()
        };
        let procedure = ZenohLockstep::connect(
            &self.session,
            &bed.id,
            Duration::from_millis(bed.timeout_ms),
        )
        .map_err(|e| e.to_string())
        .and_then(|mut link| {
            rated_power::determine(
                &config,
                declared_kw,
                &mut link,
                &self.info,
                &self.stop,
                |p| {
                    if let rated_power::Progress::Iteration { iteration, step } = p {
                        tracing::info!(
                            run_id = self.info.run_id,
                            "rated power, iteration {iteration}: declared {:.2} kW -> determined {:.2} kW",
                            step.declared_kw,
                            step.determined_kw
                        );
                    }
                },
            )
            .map_err(|e| e.to_string())
        });
        let write_error = procedure
            .as_ref()
            .ok()
            .and_then(|o| ptbd_report::rated_power::write(o, &config, &self.info, &self.dir).err())
            .map(|e| e.to_string());
        let mut facts = ProcedureFacts {
            error: procedure.as_ref().err().cloned(),
            stop_requested: self.stop.any(),
            converged: procedure.as_ref().is_ok_and(|o| o.converged),
            write_error,
            recording: outcome::Recording::None,
        };
        let end = facts.end();
        let stopping = self.stopping();
        let (state, cause) = end.transition(stopping, Scope::RatedPower);
        self.record_end(stopping, state, cause, 0.0);
        if let Ok(mut recording) = self.shared.recording.lock() {
            *recording = None;
        }
        let finished = recorder.map(Recorder::finish);
        facts.recording = match &finished {
            Some(Ok((_, dropped))) => outcome::Recording::Written { dropped: *dropped },
            Some(Err(e)) => outcome::Recording::Failed(e.to_string()),
            None => outcome::Recording::None,
        };
        let verdict = outcome::procedure_verdict(&facts);
        let determined = procedure
            .as_ref()
            .ok()
            .and_then(|o| o.iterations.last())
            .map(|i| i.determined_kw);
        if let Some(kw) = determined {
            tracing::info!(run_id = self.info.run_id, "rated power {kw:.2} kW");
        }
        let summary = ptbd_report::rated_power::ProcedureSummary {
            procedure: "rated_power".into(),
            run_id: self.info.run_id.to_string(),
            declared_kw,
            determined_kw: determined,
            converged: facts.converged,
            completed: verdict.completed,
            valid: verdict.valid,
            invalid_reasons: verdict.invalid_reasons,
            recording: match finished {
                Some(Ok((records, dropped))) => Some(ptbd_report::summary::RecordingInfo {
                    path: self.dir.join(cycle::RECORDING).display().to_string(),
                    records,
                    dropped,
                }),
                _ => None,
            },
        };
        let mut reasons = summary.invalid_reasons.clone();
        if let Err(e) = ptbd_report::file::write_json(&self.dir.join(cycle::SUMMARY), &summary) {
            reasons.push(e.to_string());
        }
        RunOutcome {
            end: end.run_end(),
            result: LastResult {
                run_id: self.info.run_id.to_string(),
                state: state.name().to_owned(),
                valid: reasons.is_empty(),
                completed: summary.completed,
                directory: self.dir.display().to_string(),
                system_work_kwh: None,
                work_ratio: None,
                invalid_reasons: reasons,
                certification: false,
            },
        }
    }

    /// Why a stop is in progress, if one is.
    fn stopping(&self) -> Option<StopCause> {
        self.shared.stopping.lock().ok().and_then(|s| *s)
    }

    /// Records the run's transition from RUNNING (STOPPING while a stop is in progress) to
    /// `to`, at test time `test_time_s`.
    fn record_end(
        &self,
        stopping: Option<StopCause>,
        to: RunState,
        cause: String,
        test_time_s: f64,
    ) {
        self.shared.record(Transition {
            from: if stopping.is_some() {
                "STOPPING"
            } else {
                "RUNNING"
            }
            .to_owned(),
            to: to.name().to_owned(),
            cause,
            test_time_s,
            run_id: self.info.run_id,
        });
    }

    /// One cycle recorded into `dir` ([`cycle::run_cycle`]: recording, summary.json, report);
    /// `more_follow`: a completed cycle is not the run's end (its transition stays in RUNNING).
    fn cycle(&self, dir: &Path, more_follow: bool, why_not: Option<String>) -> CycleEnd {
        let bed = self.serve.bed.id.clone();
        let info = self.info.clone();
        let started = self.first_recorder.take().map(Ok).unwrap_or_else(|| {
            let meta = RunMeta {
                certification: Some(why_not.is_none()),
                not_for_certification: why_not.clone(),
                ..RunMeta::new(&self.controller, &info, &self.config, false)
            };
            let recorder = cycle::recorder(dir, meta, self.controller.schedule().clone())
                .map_err(|e| e.to_string())?;
            if let Ok(mut recording) = self.shared.recording.lock() {
                *recording = recorder.sink();
            }
            Ok::<_, String>(recorder)
        });
        let recorder = match started {
            Ok(recorder) => recorder,
            Err(e) => {
                return CycleEnd {
                    last: RunState::Faulted,
                    run: cycle::CycleEnd {
                        end: End::Failed(e.clone()),
                        summary: None,
                        reasons: vec![e.clone()],
                        error: Some(e),
                    },
                }
            }
        };
        // The service's loop settings; of the two sets of limits, the stricter.
        let options = self.serve.test_options(&self.config);
        let judge = cycle::Judge {
            not_for_certification: why_not,
            ..cycle::Judge::of(&self.config)
        };
        let scope = if more_follow {
            Scope::CycleOfMany
        } else {
            Scope::LastCycle
        };
        let mut last = RunState::Faulted;
        let run = cycle::run_cycle(
            dir,
            recorder,
            judge,
            true,
            |sink| {
                // The loop's records are offered to the live view too (never waited for).
                let sink = sink.map(|s| {
                    let s = match self.shared.live.clone() {
                        Some(live) => s.with_tap(Arc::new(live)),
                        None => s,
                    };
                    s.with_tap(Arc::new(RunEvents(self.shared.events.clone())))
                });
                match self.clock {
                    ServeClock::Realtime => crate::realtime::run(
                        self.controller.clone(),
                        &self.session,
                        &bed,
                        &options,
                        &info,
                        self.stop.clone(),
                        sink,
                    )
                    .map_err(runner::RunError::from),
                    ServeClock::Lockstep => self.lockstep(&info, &options, sink),
                }
            },
            |end, summary| {
                // The last transition, as the service's state machine will make it, recorded
                // before the recording is closed.
                let stopping = self.stopping();
                let (to, cause) = end.transition(stopping, scope);
                last = to;
                self.record_end(stopping, to, cause, summary.map_or(0.0, |s| s.duration_s));
                if let Ok(mut recording) = self.shared.recording.lock() {
                    *recording = None;
                }
            },
        );
        CycleEnd { last, run }
    }

    /// A lock-step run; the loop's states go out at the service's rate (in wall time).
    fn lockstep(
        &self,
        info: &RunInfo,
        options: &ptbd_core::realtime::RealtimeOptions,
        sink: Option<ptbd_record::RecordSink>,
    ) -> Result<Summary, runner::RunError> {
        let bed = &self.serve.bed;
        let timeout = Duration::from_millis(bed.timeout_ms);
        // A sequence's hot cycle continues the run the bed followed a moment ago.
        let mut link = ZenohLockstep::connect_for(&self.session, &bed.id, timeout, info.run_id)?;
        let mut states: Publisher<DaemonState> = ptb_zenoh::publisher(&self.session, &bed.id)
            .map_err(crate::link::LinkError::zenoh(&bed.id))?;
        let mut views: Publisher<DaemonView> = ptb_zenoh::publisher(&self.session, &bed.id)
            .map_err(crate::link::LinkError::zenoh(&bed.id))?;
        let every = Duration::from_secs_f64(1.0 / self.serve.run.state_rate_hz);
        let mut next = Instant::now();
        let mut controller = self.controller.clone();
        runner::run(
            &mut controller,
            &mut link,
            info,
            options,
            &self.stop,
            sink.as_ref(),
            |t| {
                if let (Some(state), Some(view)) = (&t.state, &t.view) {
                    if Instant::now() >= next {
                        let _ = states.put(state);
                        let _ = views.put(view);
                        // The service hears its run from the run, never from the broadcast.
                        let _ = self.shared.events.try_send(Event::State(*state));
                        next = Instant::now() + every;
                    }
                }
            },
        )
    }
}

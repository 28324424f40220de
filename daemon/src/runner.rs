//! Edge: drives a [`Controller`] against a [`BedLink`] to the end of the schedule in virtual
//! time and sums it up. The only clock read is the wall time for the summary.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use crate::link::{BedLink, LinkError};
use crate::stop::StopFlags;
use ptb_protocol::Stamped;
use ptb_zenoh::header_time_ns;
use ptbd_core::controller::Controller;
use ptbd_core::fault::Fault;
use ptbd_core::outcome::Facts;
use ptbd_core::realtime::limits::Storage;
use ptbd_core::realtime::{LoopCore, LoopPolicy, RealtimeOptions, TickInput, TickOutput};
use ptbd_record::{Event, RecordSink, RunInfo, StepRow};
use ptbd_report::summary::{summarize_state, Summary, SummaryInputs};

/// The flag SIGINT and SIGTERM set.
fn interrupt_flag() -> &'static Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(Arc::default)
}

/// A flag that SIGINT and SIGTERM set (signal-hook: the handler only sets it), so that a run
/// given it as its stop ends early and cleanly — the controlled stop, the recording finalised,
/// the summary saying the run was interrupted — instead of the process being killed.
pub fn stop_on_signals() -> std::io::Result<Arc<AtomicBool>> {
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(interrupt_flag()))?;
    }
    Ok(Arc::clone(interrupt_flag()))
}

/// A new run id: the wall-clock time in ms since the UNIX epoch (unique per bed, increasing).
pub fn new_run_id() -> u64 {
    header_time_ns() / 1_000_000
}

/// Runs the controller to the end of its schedule in virtual time (lock-step or in process):
/// the same tick state machine as in real time ([`LoopCore`]), one tick per step at
/// `k·dt`, each set-point answered by the bed before the next tick. `stop`'s requests, and an
/// E-stop the link hears, go to the core as in real time (the controlled stop in virtual time;
/// a requested one leaves the run incomplete). `observe` sees every tick's output.
pub fn run(
    controller: &mut Controller,
    link: &mut dyn BedLink,
    info: &RunInfo,
    options: &RealtimeOptions,
    stop: &StopFlags,
    record: Option<&RecordSink>,
    mut observe: impl FnMut(&TickOutput),
) -> Result<Summary, RunError> {
    let started = Instant::now();
    let options = RealtimeOptions {
        rate_hz: 1.0 / controller.dt_s(),
        duration_s: None,
        ..options.clone()
    };
    let policy = LoopPolicy {
        run_id: info.run_id,
        ..LoopPolicy::new(&options, controller).map_err(LinkError::from)?
    };
    let period_ns = policy.period_ns;
    let mut core = LoopCore::new(controller.clone(), policy);
    let (mut first_telemetry, mut newest, mut failed) = (None, None, None);
    let mut now_ns = 0;
    for index in 0.. {
        now_ns = index * period_ns;
        let out = core.tick(&TickInput {
            index,
            deadline_ns: now_ns,
            woke_ns: now_ns,
            wall_time_ns: header_time_ns(),
            newest,
            bed_alive: true,
            shell_rejected: link.rejected_messages(),
            stop: stop.request(),
            estop: stop.estop_requested() || link.estop(),
            gateway_lost: stop.gateway_is_lost(),
            recording_failed: record.is_some_and(RecordSink::failed),
            storage: link.telemetry().as_ref().and_then(Storage::of),
        });
        if let (Some(sink), Some(fired)) = (record, &out.fault) {
            sink.send_waiting(Event::Fault(fired.clone()));
        }
        for warning in &out.warnings {
            tracing::warn!(
                code = warning.code,
                "warning at {:.3} s: {}",
                warning.time_s,
                warning.message
            );
            if let Some(sink) = record {
                sink.send_waiting(Event::Warning(warning.clone()));
            }
        }
        if let (Some(sink), Some(step)) = (record, &out.step) {
            sink.send_waiting(Event::Step(StepRow::new(step, controller.dt_s())));
            link.drain_telemetry(&mut |t| sink.send_waiting(Event::Telemetry(t)));
        }
        if out.step.as_ref().is_some_and(|s| s.command.step == 0) {
            first_telemetry = link.telemetry();
        }
        observe(&out);
        if out.done {
            break;
        }
        if let Some((pedals, setpoint)) = &out.command {
            // A DYNO_FAULT is the core's alarm: it ramps the bed down, the run ends FAULTED.
            core.sent(setpoint.header.sequence_number, now_ns);
            let m = link.exchange(pedals, setpoint);
            let m = match m {
                Ok(m) => m,
                Err(e) => {
                    failed = Some(e);
                    break;
                }
            };
            newest = Some(Stamped {
                msg: m,
                received_ns: now_ns,
            });
        }
        core.end_tick(now_ns);
    }
    let end = core.finish(header_time_ns(), now_ns);
    let last_telemetry = link.telemetry();
    if let Some(sink) = record {
        link.drain_telemetry(&mut |t| sink.send_waiting(Event::Telemetry(t)));
    }
    let wall_time_s = started.elapsed().as_secs_f64();
    let mut summary = summarize(
        &end.controller,
        info,
        first_telemetry,
        last_telemetry,
        link.rejected_messages() + end.refused.total(),
        wall_time_s,
    );
    summary.record_loop(&end);
    // The bed did not answer: the run's fault, where no other came first.
    if failed.is_some() && summary.fault.is_none() {
        let c = &end.controller;
        summary.fault = Some(Fault::BedLost.alert(c.time_s(), c.steps()));
    }
    summary.judge(&Facts {
        failed: failed.as_ref().map(ToString::to_string),
        ..summary.facts()
    });
    *controller = end.controller;
    match failed {
        None => Ok(summary),
        Some(error) => Err(RunError {
            error,
            summary: Some(Box::new(summary)),
        }),
    }
}

/// Why a run failed, and its summary up to then when it had begun (so it is written on this
/// path too).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{error}")]
pub struct RunError {
    /// What went wrong.
    pub error: LinkError,
    /// The run so far: never valid.
    pub summary: Option<Box<Summary>>,
}

impl From<LinkError> for RunError {
    fn from(error: LinkError) -> Self {
        Self {
            error,
            summary: None,
        }
    }
}

/// The summary of a finished (or stopped) run.
pub(crate) fn summarize(
    c: &Controller,
    info: &RunInfo,
    first: Option<ptb_protocol::PowertrainTelemetry>,
    last: Option<ptb_protocol::PowertrainTelemetry>,
    rejected_messages: u64,
    wall_time_s: f64,
) -> Summary {
    let run = SummaryInputs {
        schedule: c.schedule(),
        rated_power_kw: c.vehicle().rated_power_kw,
        evaluation: c.evaluation(),
        pedal_activity: c.pedal_activity(),
        steps: c.steps(),
        dt_s: c.dt_s(),
    };
    summarize_state(&run, info, first, last, rejected_messages, wall_time_s)
}

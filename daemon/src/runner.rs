//! Edge: drives a [`Controller`] against a [`BedLink`] to the end of the schedule in virtual
//! time and sums it up. The only clock read is the wall time for the summary.

use std::sync::atomic::AtomicBool;
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use crate::link::{BedLink, LinkError};
use crate::record::{Event, RecordSink, StepRow};
use crate::stop::StopFlags;
use crate::summary::{SpeedR2Rule, Summary};
use ptb_protocol::Stamped;
use ptb_zenoh::header_time_ns;
use ptbd_core::controller::Controller;
use ptbd_core::fault::Fault;
use ptbd_core::outcome::Facts;
use ptbd_core::realtime::limits::Storage;
use ptbd_core::realtime::{LoopCore, LoopPolicy, RealtimeOptions, TickInput, TickOutput};
use ptbd_core::reference::ReferenceWhtc;
use ptbd_core::units::{j_to_kwh, mps_to_kmh};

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

/// Which bed transport ran, for the summary.
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// `lockstep` or `inproc`.
    pub mode: String,
    /// Bed id.
    pub bed: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// The run's id ([`new_run_id`]; 0: none).
    pub run_id: u64,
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
        ..LoopPolicy::new(&options, controller)
            .map_err(|e| RunError::from(LinkError::Transport(e)))?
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
    let run = RunState {
        schedule: c.schedule(),
        rated_power_kw: c.vehicle().rated_power_kw,
        evaluation: c.evaluation(),
        pedal_activity: c.pedal_activity(),
        steps: c.steps(),
        dt_s: c.dt_s(),
    };
    summarize_state(&run, info, first, last, rejected_messages, wall_time_s)
}

/// What a summary is computed from: the live controller, or a recording replayed.
pub(crate) struct RunState<'a> {
    pub schedule: &'a ptbd_core::schedule::Schedule,
    pub rated_power_kw: f64,
    pub evaluation: &'a ptbd_core::evaluation::Evaluation,
    pub pedal_activity: &'a ptbd_core::driver::PedalActivity,
    pub steps: u64,
    pub dt_s: f64,
}

/// The summary of a run state.
pub(crate) fn summarize_state(
    c: &RunState<'_>,
    info: &RunInfo,
    first: Option<ptb_protocol::PowertrainTelemetry>,
    last: Option<ptb_protocol::PowertrainTelemetry>,
    rejected_messages: u64,
    wall_time_s: f64,
) -> Summary {
    let e = c.evaluation;
    let s = c.schedule;
    let fit = e.speed_regression();
    // The reference over the part of the schedule driven (a real-time run may stop early).
    let start_s = s.start_time_s().ceil() as usize;
    let end_s =
        (s.end_time_s().floor() as usize).min(start_s + (c.steps as f64 * c.dt_s).round() as usize);
    let reference_j = ReferenceWhtc::embedded().positive_work_j(c.rated_power_kw, start_s, end_s);
    let storage = |t: &Option<ptb_protocol::PowertrainTelemetry>| {
        t.filter(|t| t.present & ptb_protocol::present::STORAGE != 0)
    };
    let (storage_first, storage_last) = (storage(&first), storage(&last));
    let violations = e.violations();
    let duration_s = c.steps as f64 * c.dt_s;
    let mut summary = Summary {
        schedule: s.name().to_owned(),
        rated_power_kw: c.rated_power_kw,
        duration_s,
        schedule_duration_s: s.duration_s(),
        interrupted_at_s: None,
        system_work_kwh: j_to_kwh(e.system_work_j()),
        wheel_hub_positive_work_kwh: j_to_kwh(e.wheel_hub_positive_j()),
        wheel_hub_negative_work_kwh: j_to_kwh(e.wheel_hub_negative_j()),
        reference_work_kwh: j_to_kwh(reference_j),
        work_ratio: e.system_work_j() / reference_j,
        speed_r2: fit.map_or(0.0, |f| f.r2),
        speed_r2_not_excused: e.speed_regression_not_excused().map_or(0.0, |f| f.r2),
        speed_r2_rule: SpeedR2Rule::of(e.tolerance()),
        speed_slope: fit.map_or(0.0, |f| f.slope),
        speed_intercept_kmh: fit.map_or(0.0, |f| mps_to_kmh(f.intercept)),
        max_speed_deviation_kmh: mps_to_kmh(e.max_deviation_mps()),
        max_speed_deviation_not_excused_kmh: mps_to_kmh(e.max_deviation_not_excused_mps()),
        tolerance_violations: violations.len(),
        violations,
        excused_s: e.excused_s(),
        steps: c.steps,
        rate_hz: info.rate_hz,
        mode: info.mode.clone(),
        bed: info.bed.clone(),
        storage_soc_start: storage_first.map(|t| t.storage_soc),
        storage_soc_end: storage_last.map(|t| t.storage_soc),
        storage_energy_change_kwh: storage_first
            .zip(storage_last)
            .map(|(a, b)| j_to_kwh(b.storage_energy_j - a.storage_energy_j)),
        charge_balance: None,
        pedal_activity: c.pedal_activity.clone(),
        rejected_messages,
        clamped_setpoints: 0,
        limit_warnings: 0,
        // Decided below.
        completed: false,
        valid: false,
        invalid_reasons: Vec::new(),
        wall_time_s,
        real_time_factor: duration_s / wall_time_s.max(1e-9),
        loop_stats: None,
        fault: None,
        estop: None,
        warnings: Vec::new(),
        stop_category: None,
        run_id: (info.run_id != 0).then(|| info.run_id.to_string()),
        certification: true,
        not_for_certification: None,
        recording: None,
    };
    summary.judge(&summary.facts());
    summary
}

//! The bed on Zenoh, lock-step (virtual time): a thin shell around the pure state machine
//! [`bed_sim::lockstep::LockstepBed`], which holds the policy (read its module doc): one step
//! per set-point by its `hold_s` with the pedals of the same step, a run begun at step 0 on a
//! fresh plant, another run's set-points and pedals refused while one goes on (a step of it
//! handled within [`bed_sim::lockstep::RUN_QUIET_NS`]), no resume of a run the bed did not begin, repeated steps
//! answered from a cache, probes (`hold_s` = 0, mode `IDLE`) answered at once without
//! advancing time, the run's id in every measurement. This module only moves messages, reads
//! the monotonic clock for each one, publishes the telemetry and then the measurement of each
//! answer, and applies the injected faults (see [`crate::faults`]).
//!
//! A preconditioning query (`ptb/v1/<bed>/precondition`) is carried out between steps, to its
//! end in bed time, before the reply ([`LockstepBed::precondition`]); the next run then begins
//! on the preconditioned plant (its time going on), not on a fresh one.
//!
//! Messages that do not decode, fail validation or belong to no step are dropped and counted
//! (never printed one by one: a flood of bad messages must not flood the log).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

use bed_sim::lockstep::{Counters, Decision, Input, LockstepBed, Now};
use bed_sim::BedConfig;
use ptb_protocol::{DecodeError, DriverPedals, DynoSetpoint};
use zenoh::query::Query;
use zenoh::Session;

use crate::error::ServeError;
use crate::faults::{FaultEdge, Faults};
use crate::outputs::BedOutputs;
use crate::precondition;

/// What the node did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeStats {
    /// Steps simulated and answered.
    pub steps: u64,
    /// Messages dropped (malformed, implausible, out of order).
    pub rejected: u64,
    /// Repeated steps answered from the cache.
    pub repeated: u64,
    /// Probes answered.
    pub probes: u64,
    /// Runs begun (step 0 seen).
    pub runs: u64,
    /// Set-points and pedals of another run refused during a run, and later steps of a run the
    /// bed did not begin.
    pub other_run: u64,
    /// Measurements changed, dropped or garbled by injected faults.
    pub faulted: u64,
}

impl NodeStats {
    /// The state machine's counters, with the measurements the faults changed.
    fn new(c: Counters, faulted: u64) -> Self {
        let r = c.refused;
        Self {
            steps: c.steps,
            rejected: r.malformed + r.no_hold + r.superseded + r.stale,
            repeated: c.repeated,
            probes: c.probes,
            runs: c.runs,
            other_run: r.other_run + r.not_begun_here,
            faulted,
        }
    }
}

enum Incoming {
    Setpoint(Result<DynoSetpoint, DecodeError>),
    Pedals(Result<DriverPedals, DecodeError>),
    Precondition(Query),
}

/// Serves the bed of `config` as bed `bed_id` on `session` until `stop` is set; `not_ready`:
/// it reports NOT_READY (a bed a daemon must refuse to arm on). The faults of
/// `config.faults` and those of the run-time key are injected (see [`crate::faults`]); `crash`
/// ends the process at a crash fault (none: a crash fault is refused).
///
/// # Errors
/// An invalid configuration or fault (naming the field), a crash fault without a crash, or a
/// Zenoh declaration that fails.
pub fn serve_lockstep(
    session: &Session,
    bed_id: &str,
    config: &BedConfig,
    not_ready: bool,
    faults: &Faults,
    stop: &AtomicBool,
) -> Result<NodeStats, ServeError> {
    let faults = Arc::new(FaultEdge::new(faults, bed_id)?);
    let _fault_key = faults.declare(session).map_err(ServeError::Declare)?;
    let mut bed = LockstepBed::new(config, not_ready)?;
    let (tx, rx) = mpsc::channel();
    let tx2 = tx.clone();
    let tx3 = tx.clone();
    let _precondition = ptb_zenoh::query::queryable(
        session,
        &ptb_protocol::keys::bed_precondition(bed_id),
        move |query| {
            let _ = tx3.send(Incoming::Precondition(query));
        },
    )
    .map_err(ServeError::Declare)?;
    let _setpoints = ptb_zenoh::subscribe::<DynoSetpoint>(session, bed_id, move |m| {
        let _ = tx.send(Incoming::Setpoint(m));
    })
    .map_err(ServeError::Declare)?;
    let _pedals = ptb_zenoh::subscribe::<DriverPedals>(session, bed_id, move |m| {
        let _ = tx2.send(Incoming::Pedals(m));
    })
    .map_err(ServeError::Declare)?;
    let outputs = BedOutputs::declare(session, bed_id).map_err(ServeError::Declare)?;
    let mut buf = Vec::with_capacity(256);

    while !stop.load(Ordering::Relaxed) {
        faults.flush(&outputs, &mut buf);
        let wait = if faults.delaying() { 5 } else { 50 };
        let msg = match rx.recv_timeout(Duration::from_millis(wait)) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let input = match msg {
            Incoming::Setpoint(m) => m.map_or_else(Input::Malformed, Input::Setpoint),
            Incoming::Pedals(m) => m.map_or_else(Input::Malformed, Input::Pedals),
            Incoming::Precondition(query) => {
                // Between steps, also of a run (a test sequence's soak); bed-sim refuses what
                // needs standstill while the output turns.
                let reply = match precondition::parse(&query) {
                    Err(refused) => refused,
                    Ok(command) => precondition::logged(&command, bed.precondition(&command)),
                };
                precondition::reply(&query, &reply);
                continue;
            }
        };
        let now = Now {
            monotonic_ns: ptbd_rt::monotonic_ns(),
            publish_time_ns: ptb_zenoh::header_time_ns(),
        };
        let decision = bed.handle(input, now, |plant, begun| {
            // A new run after another: every fault from bed time 0 again.
            if begun.is_some_and(|b| b.previous_run.is_some()) {
                faults.restart();
            }
            faults.before_step(plant);
        });
        if let Decision::Step { begun: Some(b), .. } = decision {
            if let Some(ended) = b.previous_run.filter(|&id| id != b.run_id) {
                tracing::info!(
                    run_id = b.run_id,
                    "run {} begins (run {ended} over)",
                    b.run_id
                );
            }
        }
        match decision {
            Decision::Step { answer, .. } | Decision::Repeat(answer) => {
                // Telemetry first: the daemon waits for the measurement.
                outputs.telemetry(&answer.telemetry, &mut buf);
                faults.publish(&answer.measurement, &outputs, &mut buf);
            }
            Decision::Probe(m) => faults.publish(&m, &outputs, &mut buf),
            Decision::Held | Decision::Refused(_) => {}
        }
    }
    Ok(NodeStats::new(bed.counters(), faults.applied()))
}

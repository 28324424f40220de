//! Edge: how the control step reaches the bed. One trait, several transports:
//! - `inproc::InProcess` (feature `sim`): bed-sim linked as a library (no network; the
//!   fastest runs);
//! - [`lockstep::ZenohLockstep`]: any bed on Zenoh, in virtual time: publish pedals and
//!   set-point for a step, wait for the measurement that echoes it.
//!
//! Preconditioning commands (storage SOC, warm-up, soak) go over the same link
//! ([`BedLink::precondition`]); [`precondition_over_zenoh`] is their Zenoh side, also for a
//! real-time run's procedures.
//!
//! The link carries the protocol's messages as the loop's core made them, so a lock-step run
//! and a real-time run send the same bytes.

#[cfg(feature = "sim")]
pub mod inproc;
pub mod lockstep;

use std::time::{Duration, Instant};

use ptb_protocol::precondition::{
    BedConditions, PreconditionCommand, PreconditionReply, PreconditionState,
};
use ptb_protocol::{keys, DriverPedals, DynoMeasurement, DynoSetpoint, PowertrainTelemetry};
use ptb_zenoh::liveliness::SoleToken;
use zenoh::Session;

/// How long a claim on a bed watches for another daemon's token or claim.
const CLAIM_WINDOW: Duration = Duration::from_millis(500);

/// The daemon's claim on bed `bed_id`: its liveliness token, held for as long as the daemon
/// drives the bed (the bed stops on its own when it goes). One daemon per bed: refused when
/// another daemon's token is alive, and of two daemons claiming at once only one wins
/// ([`ptb_zenoh::liveliness::claim_sole`]).
pub fn claim_bed(session: &Session, bed_id: &str) -> Result<SoleToken, LinkError> {
    ptb_zenoh::liveliness::claim_sole(
        session,
        &keys::daemon_liveliness(bed_id),
        &keys::daemon_claims(bed_id),
        CLAIM_WINDOW,
    )
    .map_err(|e| LinkError::Transport(format!("bed `{bed_id}`: {e} (a second daemon?)")))
}

/// How long a preconditioning command may take on a bed that answers `running` (a real bed's
/// cycler or a soak in real time): 4 h.
pub const PRECONDITION_DONE_TIMEOUT: Duration = Duration::from_secs(4 * 3600);

/// Interval of the `status` queries while a bed reports a command `running`.
const PRECONDITION_POLL: Duration = Duration::from_millis(200);

/// Has bed `bed_id` carry out `command` over its queryable `ptb/v1/<bed>/precondition`
/// (docs/protocol.md, section 10): each query waits up to `reply_timeout` for the reply (a
/// lock-step bed replies once done); while the bed reports `running`, asks for its status until
/// it reports `done` or `done_timeout` has passed. Returns the conditions of the `done` reply.
pub fn precondition_over_zenoh(
    session: &Session,
    bed_id: &str,
    command: &PreconditionCommand,
    reply_timeout: Duration,
    done_timeout: Duration,
) -> Result<BedConditions, LinkError> {
    command
        .validate()
        .map_err(|e| LinkError::Refused(e.to_string()))?;
    let key = keys::bed_precondition(bed_id);
    let ask =
        |command: &PreconditionCommand| -> Result<(PreconditionState, BedConditions), LinkError> {
            let query =
                serde_json::to_string(command).map_err(|e| LinkError::Transport(e.to_string()))?;
            let text = ptb_zenoh::query::ask(session, &key, &query, reply_timeout)
                .map_err(|e| LinkError::Transport(e.to_string()))?
                .ok_or_else(|| {
                    LinkError::Transport(format!(
                    "bed `{bed_id}` did not answer the precondition query on `{key}` within {} s",
                    reply_timeout.as_secs_f64()
                ))
                })?;
            let reply: PreconditionReply = serde_json::from_str(&text).map_err(|e| {
                LinkError::Transport(format!("bed `{bed_id}`: malformed precondition reply: {e}"))
            })?;
            reply
                .into_result()
                .map_err(|e| LinkError::Refused(format!("bed `{bed_id}` refused {command:?}: {e}")))
        };
    let deadline = Instant::now() + done_timeout;
    let (mut state, mut conditions) = ask(command)?;
    while state != PreconditionState::Done && *command != PreconditionCommand::Status {
        if Instant::now() >= deadline {
            return Err(LinkError::Transport(format!(
                "bed `{bed_id}` did not report {command:?} done within {} s (last: {state:?}, {conditions:?})",
                done_timeout.as_secs()
            )));
        }
        std::thread::sleep(PRECONDITION_POLL);
        (state, conditions) = ask(&PreconditionCommand::Status)?;
    }
    Ok(conditions)
}

/// Why a step could not be completed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    /// No answer in time.
    #[error("bed `{bed}` did not answer step {step} within {timeout_ms} ms (is the bed running and reachable on the configured Zenoh endpoints?)")]
    Timeout {
        /// Bed id.
        bed: String,
        /// Step number.
        step: u64,
        /// Timeout, ms.
        timeout_ms: u64,
    },
    /// The bed reported a fault.
    #[error("bed reported status {status:#x} at step {step}")]
    Fault {
        /// Step number.
        step: u64,
        /// Status flags.
        status: u32,
    },
    /// The transport failed.
    #[error("transport: {0}")]
    Transport(String),
    /// A stop or a signal came before the run began, with what was not done.
    #[error("{0}")]
    Stopped(String),
    /// The bed refused a command (a preconditioning command it cannot carry out), with its
    /// reason.
    #[error("{0}")]
    Refused(String),
}

/// A bed the controller can drive step by step.
pub trait BedLink {
    /// Hands the bed the pedals and the set-point of a step (which lasts `setpoint.hold_s`) and
    /// returns the measurement that echoes the set-point, at the step's end.
    fn exchange(
        &mut self,
        pedals: &DriverPedals,
        setpoint: &DynoSetpoint,
    ) -> Result<DynoMeasurement, LinkError>;
    /// Powertrain telemetry of the last completed step, if the bed has any (a lock-step link
    /// waits for it, so call it at the steps that need it, not every step).
    fn telemetry(&mut self) -> Option<PowertrainTelemetry>;
    /// Hands `each` every telemetry message received since the last call, oldest first, once
    /// each, without waiting (for the recording).
    fn drain_telemetry(&mut self, each: &mut dyn FnMut(PowertrainTelemetry));
    /// Messages received and rejected (malformed, implausible, stale).
    fn rejected_messages(&self) -> u64;
    /// Whether an E-stop arrived on the bed's `safety/estop` key (links that hear it; in
    /// process there is none).
    fn estop(&self) -> bool {
        false
    }
    /// Has the bed carry out `command` at standstill (drive off) and returns the bed's
    /// conditions once the bed reports it done; [`LinkError::Refused`] with the bed's reason if
    /// it cannot (no storage, no thermal state, not at standstill), another error if it does
    /// not report it done in time. `Status` only asks for the conditions.
    fn precondition(&mut self, command: &PreconditionCommand) -> Result<BedConditions, LinkError>;
}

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
    BedConditions, CommandError, PreconditionCommand, PreconditionReply, PreconditionState,
    ReplyError,
};
use ptb_protocol::{keys, DriverPedals, DynoMeasurement, DynoSetpoint, PowertrainTelemetry};
use ptb_zenoh::liveliness::{LivelinessError, SoleToken};
use ptb_zenoh::query::AskError;
use ptbd_core::realtime::PolicyError;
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
    .map_err(|source| LinkError::Claim {
        bed: bed_id.to_owned(),
        source,
    })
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
    command.validate()?;
    let key = keys::bed_precondition(bed_id);
    let ask =
        |command: &PreconditionCommand| -> Result<(PreconditionState, BedConditions), LinkError> {
            let query = serde_json::to_string(command).map_err(|e| LinkError::Encode {
                command: *command,
                reason: e.to_string(),
            })?;
            let text = ptb_zenoh::query::ask(session, &key, &query, reply_timeout)
                .map_err(|e| match e {
                    AskError::Send(e) => LinkError::Query {
                        bed: bed_id.to_owned(),
                        key: key.clone(),
                        reason: e.to_string(),
                    },
                    AskError::Refused { key, reason } => LinkError::QueryRefused {
                        bed: bed_id.to_owned(),
                        key,
                        reason,
                    },
                })?
                .ok_or_else(|| LinkError::NoReply {
                    bed: bed_id.to_owned(),
                    key: key.clone(),
                    timeout_s: reply_timeout.as_secs_f64(),
                })?;
            let reply: PreconditionReply =
                serde_json::from_str(&text).map_err(|e| LinkError::MalformedReply {
                    bed: bed_id.to_owned(),
                    reason: e.to_string(),
                })?;
            reply.into_result().map_err(|reason| LinkError::Refused {
                bed: bed_id.to_owned(),
                command: *command,
                reason,
            })
        };
    let deadline = Instant::now() + done_timeout;
    let (mut state, mut conditions) = ask(command)?;
    while state != PreconditionState::Done && *command != PreconditionCommand::Status {
        if Instant::now() >= deadline {
            return Err(LinkError::NotDone {
                bed: bed_id.to_owned(),
                command: *command,
                timeout_s: done_timeout.as_secs(),
                state,
                conditions: Box::new(conditions),
            });
        }
        std::thread::sleep(PRECONDITION_POLL);
        (state, conditions) = ask(&PreconditionCommand::Status)?;
    }
    Ok(conditions)
}

/// Why a step, a run's start or a preconditioning command could not be completed. The
/// messages of a transport's failure begin with `transport: `.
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
    /// The daemon's claim on the bed failed ([`claim_bed`]): another daemon holds the bed
    /// ([`LivelinessError::Held`]) or claims it at the same time and wins
    /// ([`LivelinessError::Outclaimed`]), or Zenoh failed.
    #[error("transport: bed `{bed}`: {source} (a second daemon?)")]
    Claim {
        /// Bed id.
        bed: String,
        /// Why the claim failed.
        source: LivelinessError,
    },
    /// The bed follows another daemon's run: refused before anything was sent to it.
    #[error(
        "transport: bed `{bed}` follows run {run} of another daemon: refused (one daemon per bed)"
    )]
    OtherRun {
        /// Bed id.
        bed: String,
        /// The other daemon's run.
        run: u64,
    },
    /// The bed's liveliness token was not seen in time (or Zenoh failed while waiting for it).
    #[error("transport: {0}")]
    Liveliness(#[from] LivelinessError),
    /// A real-time bed was not alive and measuring within the start's timeout.
    #[error("transport: bed `{bed}` is not alive and measuring after {timeout_s} s (is it running in real time on the configured endpoints?)")]
    NotMeasuring {
        /// Bed id.
        bed: String,
        /// The start's timeout, s.
        timeout_s: f64,
    },
    /// Zenoh failed on the bed's keys (declaring a subscriber or a publisher, a put, a
    /// receive).
    #[error("transport: {reason}")]
    Zenoh {
        /// Bed id.
        bed: String,
        /// Zenoh's error (its type is not `Clone`).
        reason: String,
    },
    /// The loop's options and the controller make no loop policy.
    #[error("transport: {0}")]
    Policy(#[from] PolicyError),
    /// The real-time loop's thread could not be started.
    #[error("transport: {reason}")]
    Spawn {
        /// The system's error.
        reason: String,
    },
    /// The real-time loop panicked; the controlled stop went out from the last set-point.
    #[error("transport: the real-time loop panicked; the controlled stop (category 1) was sent from the last set-point")]
    LoopPanicked,
    /// The real-time loop's thread ended without a result.
    #[error("transport: the real-time loop's thread failed")]
    LoopThread,
    /// A stop or a signal came while the start waited for the bed: the run never began, no
    /// set-point was sent.
    #[error(
        "stopped while waiting for bed `{bed}` to be alive and measuring: no set-point was sent"
    )]
    Stopped {
        /// Bed id.
        bed: String,
    },
    /// A preconditioning command's numbers break their rule: not sent.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// A preconditioning command could not be encoded as a query.
    #[error("transport: {reason}")]
    Encode {
        /// The command.
        command: PreconditionCommand,
        /// The encoder's error.
        reason: String,
    },
    /// The preconditioning query could not be sent.
    #[error("transport: {reason}")]
    Query {
        /// Bed id.
        bed: String,
        /// The queryable's key.
        key: String,
        /// Zenoh's error.
        reason: String,
    },
    /// The bed's queryable refused the query with an error reply (a payload too large, busy).
    #[error("transport: {key} refused the query: {reason}")]
    QueryRefused {
        /// Bed id.
        bed: String,
        /// The queryable's key.
        key: String,
        /// The queryable's reason.
        reason: String,
    },
    /// No reply to a preconditioning query in time.
    #[error("transport: bed `{bed}` did not answer the precondition query on `{key}` within {timeout_s} s")]
    NoReply {
        /// Bed id.
        bed: String,
        /// The queryable's key.
        key: String,
        /// How long the query waited, s.
        timeout_s: f64,
    },
    /// The bed's preconditioning reply is not a [`PreconditionReply`].
    #[error("transport: bed `{bed}`: malformed precondition reply: {reason}")]
    MalformedReply {
        /// Bed id.
        bed: String,
        /// The decoder's error.
        reason: String,
    },
    /// The bed refused a preconditioning command (it cannot carry it out), with its reason, or
    /// accepted it without its state and conditions.
    #[error("bed `{bed}` refused {command:?}: {reason}")]
    Refused {
        /// Bed id.
        bed: String,
        /// The command.
        command: PreconditionCommand,
        /// The bed's reason.
        reason: ReplyError,
    },
    /// The bed did not report the command done in time.
    #[error("transport: bed `{bed}` did not report {command:?} done within {timeout_s} s (last: {state:?}, {conditions:?})")]
    NotDone {
        /// Bed id.
        bed: String,
        /// The command.
        command: PreconditionCommand,
        /// How long it was waited for, s.
        timeout_s: u64,
        /// The state of the last reply.
        state: PreconditionState,
        /// The conditions of the last reply (boxed: the error stays small).
        conditions: Box<BedConditions>,
    },
    /// The bed in process could not carry out a preconditioning command.
    #[cfg(feature = "sim")]
    #[error(transparent)]
    Procedure(#[from] bed_sim::procedure::ProcedureError),
}

impl LinkError {
    /// A Zenoh failure on the keys of bed `bed`, for `map_err`.
    pub(crate) fn zenoh<E: std::fmt::Display>(bed: &str) -> impl Fn(E) -> Self + '_ {
        move |e| Self::Zenoh {
            bed: bed.to_owned(),
            reason: e.to_string(),
        }
    }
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
    /// conditions once the bed reports it done; [`LinkError::Refused`] (in process
    /// `LinkError::Procedure`) with the bed's reason if it cannot (no storage, no thermal
    /// state, not at standstill), another error if it does not report it done in time. `Status` only asks for the conditions.
    fn precondition(&mut self, command: &PreconditionCommand) -> Result<BedConditions, LinkError>;
}

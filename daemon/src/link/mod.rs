//! Edge: how the control step reaches the bed. One trait, several transports:
//! - `inproc::InProcess` (feature `sim`): bed-sim linked as a library (no network; the
//!   fastest runs);
//! - [`lockstep::ZenohLockstep`]: any bed on Zenoh, in virtual time: publish pedals and
//!   set-point for a step, wait for the measurement that echoes it.
//!
//! The link carries the protocol's messages as the loop's core made them, so a lock-step run
//! and a real-time run send the same bytes.

#[cfg(feature = "sim")]
pub mod inproc;
pub mod lockstep;

use ptb_protocol::{keys, DriverPedals, DynoMeasurement, DynoSetpoint, PowertrainTelemetry};
use zenoh::liveliness::LivelinessToken;
use zenoh::Session;

/// The daemon's claim on bed `bed_id`: its liveliness token, held for as long as the daemon
/// drives the bed (the bed stops on its own when it goes). One daemon per bed: refused when
/// another daemon's token is alive.
pub fn claim_bed(session: &Session, bed_id: &str) -> Result<LivelinessToken, LinkError> {
    ptb_zenoh::liveliness::declare_sole(session, &keys::daemon_liveliness(bed_id))
        .map_err(|e| LinkError::Transport(format!("bed `{bed_id}`: {e} (a second daemon?)")))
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
}

//! Edge: how the control step reaches the bed. One trait, several transports:
//! - `inproc::InProcess` (feature `sim`): bed-sim linked as a library (no network; the
//!   fastest runs);
//! - [`lockstep::ZenohLockstep`]: any bed on Zenoh, in virtual time: publish pedals and
//!   set-point for a step, wait for the measurement that echoes it.

#[cfg(feature = "sim")]
pub mod inproc;
pub mod lockstep;

use ptb_protocol::PowertrainTelemetry;

use ptbd_core::controller::Command;

/// The bed's answer to one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BedReply {
    /// Load-cell torque at the end of the step, N·m.
    pub shaft_torque_nm: f64,
    /// Dyno speed at the end of the step, rad/s.
    pub speed_rad_s: f64,
    /// Status flags (`ptb_protocol::status`).
    pub status: u32,
    /// Bed time at the end of the step, s.
    pub bed_time_s: f64,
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
    /// Hands the bed the command for a step of `dt_s` and returns its answer at the step's end.
    fn exchange(&mut self, command: &Command, dt_s: f64) -> Result<BedReply, LinkError>;
    /// Powertrain telemetry of the last completed step, if the bed has any (a lock-step link
    /// waits for it, so call it at the steps that need it, not every step).
    fn telemetry(&mut self) -> Option<PowertrainTelemetry>;
    /// Hands `each` every telemetry message received since the last call, oldest first, once
    /// each, without waiting (for the recording).
    fn drain_telemetry(&mut self, each: &mut dyn FnMut(PowertrainTelemetry));
    /// Messages received and rejected (malformed, implausible, stale).
    fn rejected_messages(&self) -> u64;
}

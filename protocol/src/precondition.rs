//! Preconditioning commands of the test procedures (docs/protocol.md, section 10): JSON queries
//! to the bed's queryable [`keys::bed_precondition`](crate::keys::bed_precondition), carried out
//! with the powertrain at standstill and drive off, and the bed's conditions in every reply.
//!
//! ```
//! use ptb_protocol::precondition::PreconditionCommand;
//!
//! let soc: PreconditionCommand =
//!     serde_json::from_str(r#"{"command": "soc", "target": 0.9, "power_w": 50000}"#).unwrap();
//! assert_eq!(soc, PreconditionCommand::Soc { target: 0.9, power_w: 50_000.0 });
//! ```

use serde::{Deserialize, Serialize};

/// What the bed is asked to do before a test.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "command", rename_all = "snake_case", deny_unknown_fields)]
pub enum PreconditionCommand {
    /// Bring the storage to `target` SOC (fraction 0..1) with the lab's cycler at up to
    /// `power_w` (> 0) at the storage terminals. Takes bed time.
    Soc {
        /// Target state of charge (fraction, within the storage's window).
        target: f64,
        /// Cycler power in W at the terminals (a magnitude).
        power_w: f64,
    },
    /// Bring the engine (coolant, after-treatment) to its warm state.
    WarmUp,
    /// Leave the engine off and the powertrain standing for `duration_s` (a lock-step bed cools
    /// its thermal state over that time at once; a real bed waits it out).
    Soak {
        /// Soak time in s (>= 0).
        duration_s: f64,
    },
    /// Only report the conditions and the state of the last command.
    Status,
}

/// A preconditioning command whose numbers break their rule
/// ([`PreconditionCommand::validate`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// `soc.target` outside [0, 1].
    #[error("soc.target must be within [0, 1], got {0}")]
    SocTarget(f64),
    /// `soc.power_w` not finite and positive.
    #[error("soc.power_w must be finite and > 0, got {0}")]
    SocPower(f64),
    /// `soak.duration_s` not finite and non-negative.
    #[error("soak.duration_s must be finite and >= 0, got {0}")]
    SoakDuration(f64),
}

/// Why a preconditioning reply carries no result ([`PreconditionReply::into_result`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplyError {
    /// The bed accepted but said neither its state nor its conditions.
    #[error("the bed's reply lacks `state` or `conditions`")]
    Incomplete,
    /// The bed refused, with its reason (or without one).
    #[error("{}", reason.as_deref().unwrap_or("refused without a reason"))]
    Refused {
        /// The bed's reason, if it gave one.
        reason: Option<String>,
    },
}

impl PreconditionCommand {
    /// Checks the command's numbers; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), CommandError> {
        match *self {
            Self::Soc { target, power_w } => {
                if !(0.0..=1.0).contains(&target) {
                    return Err(CommandError::SocTarget(target));
                }
                if !(power_w.is_finite() && power_w > 0.0) {
                    return Err(CommandError::SocPower(power_w));
                }
                Ok(())
            }
            Self::Soak { duration_s } if !(duration_s.is_finite() && duration_s >= 0.0) => {
                Err(CommandError::SoakDuration(duration_s))
            }
            Self::WarmUp | Self::Soak { .. } | Self::Status => Ok(()),
        }
    }
}

/// Where the bed's last preconditioning command is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PreconditionState {
    /// No command given since the bed started.
    Idle,
    /// Being carried out (a real-time bed answers at once; ask again with `status`).
    Running,
    /// Done.
    Done,
}

/// The bed's conditions that the procedures check (absent: the bed has no such part).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BedConditions {
    /// The bed's time in s.
    pub bed_time_s: f64,
    /// State of charge of the storage (fraction 0..1).
    pub storage_soc: Option<f64>,
    /// Engine coolant temperature in °C.
    pub coolant_temperature_degc: Option<f64>,
    /// After-treatment temperature in °C.
    pub aftertreatment_temperature_degc: Option<f64>,
}

/// The bed's reply to a [`PreconditionCommand`]: `{"ok": true, "state": ..., "conditions": {...}}`
/// or `{"ok": false, "error": "..."}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PreconditionReply {
    /// Whether the command was accepted (for `status`: answered).
    pub ok: bool,
    /// Where the command is (accepted only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<PreconditionState>,
    /// The conditions as the reply was made (accepted only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub conditions: Option<BedConditions>,
    /// Why it was refused: the command is invalid or the bed cannot carry it out (no storage,
    /// no thermal state, not at standstill, ...), naming the field or the missing part.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl PreconditionReply {
    /// An accepted command.
    pub fn accepted(state: PreconditionState, conditions: BedConditions) -> Self {
        Self {
            ok: true,
            state: Some(state),
            conditions: Some(conditions),
            error: None,
        }
    }

    /// A refused command.
    pub fn refused(error: impl Into<String>) -> Self {
        Self {
            ok: false,
            state: None,
            conditions: None,
            error: Some(error.into()),
        }
    }

    /// The state and conditions of an accepted command, or the bed's reason (also for a reply
    /// that says neither).
    pub fn into_result(self) -> Result<(PreconditionState, BedConditions), ReplyError> {
        match (self.ok, self.state, self.conditions) {
            (true, Some(state), Some(conditions)) => Ok((state, conditions)),
            (true, ..) => Err(ReplyError::Incomplete),
            (false, ..) => Err(ReplyError::Refused { reason: self.error }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_command_and_a_reply_without_result_say_why() {
        let soc = PreconditionCommand::Soc {
            target: 1.5,
            power_w: 1000.0,
        };
        assert_eq!(soc.validate(), Err(CommandError::SocTarget(1.5)));
        assert_eq!(
            soc.validate().unwrap_err().to_string(),
            "soc.target must be within [0, 1], got 1.5"
        );
        let soak = PreconditionCommand::Soak { duration_s: -1.0 };
        assert_eq!(soak.validate(), Err(CommandError::SoakDuration(-1.0)));
        let refused = PreconditionReply::refused("no storage");
        assert_eq!(
            refused.into_result(),
            Err(ReplyError::Refused {
                reason: Some("no storage".into())
            })
        );
        let silent = PreconditionReply {
            error: None,
            ..PreconditionReply::refused("")
        };
        assert_eq!(
            silent.into_result().unwrap_err().to_string(),
            "refused without a reason"
        );
    }
}

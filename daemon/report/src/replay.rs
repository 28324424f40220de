//! Re-simulation of a recording (`ptbd replay`): the controller rebuilt from the recording's
//! run metadata (rated power, step, tolerance, drivetrain, driver) and its schedule attachment,
//! fed the recorded measured torque step by step, every step record compared bit for bit with
//! the recorded one. The controller is pure and deterministic, so a recording of any clock —
//! lock-step, in process, real time — replays identically unless the code changed (a
//! controller change checked against real recordings) or the recording was altered.

use ptbd_core::controller::{Controller, ControllerError};
use ptbd_core::vehicle::{GenericVehicle, RatedPowerError};

use crate::mdf4::step_fields;
use ptbd_record::reader::Recording;
use ptbd_record::StepRow;

/// Why the recording cannot be replayed: its metadata lacks what rebuilds the controller
/// (recordings older than `ptbd replay`, runs on recorded pedals), the controller cannot be
/// built from it, or records were dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    /// The metadata has no drivetrain.
    #[error("metadata has no `drivetrain`: {OLD}")]
    NoDrivetrain,
    /// The metadata has no driver.
    #[error(
        "metadata has no `driver`: the run replayed recorded pedals (--replay-pedals), or {OLD}"
    )]
    NoDriver,
    /// The recorded rated power is out of range.
    #[error(transparent)]
    RatedPower(#[from] RatedPowerError),
    /// The controller cannot be built from the recorded metadata.
    #[error(transparent)]
    Controller(#[from] ControllerError),
    /// A step is missing from the recording (records were dropped).
    #[error(
        "the recording lacks step {expected} (next recorded: {next}); a recording with \
         dropped records cannot be replayed"
    )]
    MissingStep {
        /// The step expected.
        expected: u64,
        /// The next step recorded instead.
        next: u64,
    },
}

/// Why a recording lacks what a replay needs, when it is old.
const OLD: &str = "the recording was made before `ptbd replay` existed";

/// The first difference between the replay and the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Divergence {
    /// Step number.
    pub step: u64,
    /// The step record's field.
    pub field: &'static str,
    /// What the recording holds.
    pub recorded: f64,
    /// What the replay computed.
    pub replayed: f64,
}

impl std::fmt::Display for Divergence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "step {} field `{}`: recorded {:?}, replayed {:?}",
            self.step, self.field, self.recorded, self.replayed
        )
    }
}

/// What a replay found.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// Every step record identical, bit for bit.
    Identical {
        /// Steps replayed.
        steps: u64,
    },
    /// The first divergent step and field.
    Diverged(Divergence),
}

/// Replays `recording`. An error (the recording cannot be replayed) says why.
pub fn replay(recording: &Recording) -> Result<Verdict, ReplayError> {
    let meta = &recording.meta;
    let drivetrain = meta.drivetrain.ok_or(ReplayError::NoDrivetrain)?;
    let driver = meta.driver.clone().ok_or(ReplayError::NoDriver)?;
    let vehicle = GenericVehicle::from_rated_power_kw(meta.rated_power_kw)?;
    let mut controller = Controller::new(
        recording.schedule.clone(),
        vehicle,
        drivetrain,
        &driver,
        meta.tolerance,
        meta.dt_s,
    )?;
    for (expected, recorded) in recording.steps.iter().enumerate() {
        if recorded.step != expected as u64 {
            return Err(ReplayError::MissingStep {
                expected: expected as u64,
                next: recorded.step,
            });
        }
        let replayed = StepRow::new(&controller.advance(recorded.shaft_torque_nm), meta.dt_s);
        let differs = step_fields(recorded)
            .zip(step_fields(&replayed))
            .find(|((_, a), (_, b))| a.to_bits() != b.to_bits());
        if let Some(((field, recorded), (_, replayed))) = differs {
            return Ok(Verdict::Diverged(Divergence {
                step: expected as u64,
                field,
                recorded,
                replayed,
            }));
        }
    }
    Ok(Verdict::Identical {
        steps: recording.steps.len() as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_without_drivetrain_or_driver_cannot_be_replayed() {
        let mut rec = crate::html::tests::crafted();
        assert!(matches!(replay(&rec), Err(ReplayError::NoDrivetrain)));
        rec.meta.drivetrain = Some(ptbd_core::chassis::Drivetrain::default());
        assert!(matches!(replay(&rec), Err(ReplayError::NoDriver)));
    }
}

//! Re-simulation of a recording (`ptbd replay`): the controller rebuilt from the recording's
//! run metadata (rated power, step, tolerance, drivetrain, driver) and its schedule attachment,
//! fed the recorded measured torque step by step, every step record compared bit for bit with
//! the recorded one. The controller is pure and deterministic, so a recording of any clock —
//! lock-step, in process, real time — replays identically unless the code changed (a
//! controller change checked against real recordings) or the recording was altered.

use ptbd_core::controller::Controller;
use ptbd_core::vehicle::GenericVehicle;

use crate::mdf4::step_fields;
use ptbd_record::reader::Recording;
use ptbd_record::StepRow;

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
pub fn replay(recording: &Recording) -> Result<Verdict, String> {
    let meta = &recording.meta;
    let old = "the recording was made before `ptbd replay` existed";
    let drivetrain = meta
        .drivetrain
        .ok_or_else(|| format!("metadata has no `drivetrain`: {old}"))?;
    let driver = meta.driver.clone().ok_or_else(|| {
        format!(
            "metadata has no `driver`: the run replayed recorded pedals (--replay-pedals), or {old}"
        )
    })?;
    let vehicle =
        GenericVehicle::from_rated_power_kw(meta.rated_power_kw).map_err(|e| e.to_string())?;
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
            return Err(format!(
                "the recording lacks step {expected} (next recorded: {}); a recording with \
                 dropped records cannot be replayed",
                recorded.step
            ));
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

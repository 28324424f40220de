//! The bed's side of the protocol's preconditioning commands
//! ([`ptb_protocol::precondition`]): a command carried out on a [`Bed`] at standstill, and the
//! conditions a reply carries. Used by the lock-step and real-time servers of bed-sim and by a
//! daemon that links the bed in process.

use ptb_protocol::precondition::{
    BedConditions, CommandError, PreconditionCommand, PreconditionState,
};

use crate::{Bed, BedInput, PreconditionError, PreconditionStatus, Telemetry};

/// Bed time a SOC precondition may take before it counts as failed, s (a day: the slowest
/// cycler the configs allow fills any storage well within it).
pub const MAX_PRECONDITION_S: f64 = 86_400.0;

/// Step of bed time while a SOC precondition runs, s.
const STEP_S: f64 = 0.1;

/// Longest bed time the dyno is given to bring a shaft that still turns (a run's controlled
/// stop just ended, a vehicle held on a gradient) to rest before a command starts, s.
pub const SETTLE_MAX_S: f64 = 10.0;

/// Speed (dyno and powertrain output) below which the shaft is taken as at rest for a
/// command, rad/s (below the powertrains' standstill rule of 0.1 rad/s).
const AT_REST_RAD_S: f64 = 0.01;

/// Step of bed time while the shaft comes to rest, s.
const SETTLE_STEP_S: f64 = 0.01;

/// The protocol's name of a preconditioning status.
pub fn state(status: PreconditionStatus) -> PreconditionState {
    match status {
        PreconditionStatus::Idle => PreconditionState::Idle,
        PreconditionStatus::Running => PreconditionState::Running,
        PreconditionStatus::Done => PreconditionState::Done,
    }
}

/// The bed's conditions now (the storage's SOC from the last step's telemetry).
pub fn conditions(bed: &Bed) -> BedConditions {
    let telemetry = bed.output().telemetry;
    let c = bed.conditions();
    BedConditions {
        bed_time_s: bed.time_s(),
        storage_soc: (telemetry.present & Telemetry::STORAGE != 0).then_some(telemetry.storage_soc),
        coolant_temperature_degc: c.coolant_temperature_degc,
        aftertreatment_temperature_degc: c.aftertreatment_temperature_degc,
    }
}

/// The input of a bed standing still with drive off (the dyno holds zero speed).
pub const STANDSTILL: BedInput = BedInput {
    setpoint_speed_rad_s: 0.0,
    setpoint_acceleration_rad_s2: 0.0,
    accelerator: 0.0,
    brake: 0.0,
    drive: false,
};

/// Why a preconditioning command was not carried out ([`carry_out`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProcedureError {
    /// The command's numbers break their rule.
    #[error(transparent)]
    Command(#[from] CommandError),
    /// The bed cannot carry it out (no storage, no thermal state, not at standstill, …).
    #[error(transparent)]
    Refused(#[from] PreconditionError),
    /// The command was still running after [`MAX_PRECONDITION_S`] of bed time.
    #[error("not done after {MAX_PRECONDITION_S} s of bed time (SOC {soc:?})")]
    NotDone {
        /// The storage's SOC then, if it has one.
        soc: Option<f64>,
    },
}

/// Carries out `command` to its end in bed time, as a lock-step bed does: lets the dyno bring
/// a shaft that still turns to rest (at most [`SETTLE_MAX_S`]), starts the command and, while
/// it runs (a SOC precondition), steps the bed at standstill; at most [`MAX_PRECONDITION_S`].
pub fn carry_out(
    bed: &mut Bed,
    command: &PreconditionCommand,
) -> Result<BedConditions, ProcedureError> {
    command.validate()?;
    if *command != PreconditionCommand::Status {
        let settle_from_s = bed.time_s();
        let turning = |bed: &Bed| {
            bed.output()
                .dyno_speed_rad_s
                .abs()
                .max(bed.output_speed_rad_s().abs())
                > AT_REST_RAD_S
        };
        while turning(bed) && bed.time_s() - settle_from_s < SETTLE_MAX_S {
            bed.step(&STANDSTILL, SETTLE_STEP_S);
        }
        bed.precondition(*command)?;
        let start_s = bed.time_s();
        while bed.precondition_status() == PreconditionStatus::Running {
            if bed.time_s() - start_s > MAX_PRECONDITION_S {
                return Err(ProcedureError::NotDone {
                    soc: conditions(bed).storage_soc,
                });
            }
            bed.step(&STANDSTILL, STEP_S);
        }
    }
    Ok(conditions(bed))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BedConfig;

    fn bed(toml: &str) -> Bed {
        let config: BedConfig = toml::from_str(toml).unwrap();
        Bed::new(&config).unwrap()
    }

    #[test]
    fn soc_precondition_steps_bed_time_until_the_target() {
        let mut bed = bed(include_str!("../../configs/bed-sim/parallel-hybrid.toml"));
        bed.step(&STANDSTILL, 0.01);
        let before = conditions(&bed).storage_soc.unwrap();
        let target = before + 0.2;
        let power_w = 50_000.0;
        let c = carry_out(&mut bed, &PreconditionCommand::Soc { target, power_w }).unwrap();
        let soc = c.storage_soc.unwrap();
        assert!((soc - target).abs() <= 0.001, "{soc} vs {target}");
        // At most the cycler's power: the bed time at least the energy over the power.
        assert!(c.bed_time_s > 1.0, "{}", c.bed_time_s);
        assert_eq!(bed.precondition_status(), PreconditionStatus::Done);
    }

    #[test]
    fn a_turning_shaft_is_brought_to_rest_before_the_command() {
        let mut bed = bed(include_str!("../../configs/bed-sim/parallel-hybrid.toml"));
        let turning = BedInput {
            setpoint_speed_rad_s: 3.0,
            ..STANDSTILL
        };
        for _ in 0..100 {
            bed.step(&turning, 0.01);
        }
        assert!(bed.output().dyno_speed_rad_s > 1.0);
        let soc = conditions(&bed).storage_soc.unwrap();
        let before_s = bed.time_s();
        let c = carry_out(
            &mut bed,
            &PreconditionCommand::Soc {
                target: soc,
                power_w: 1e4,
            },
        )
        .unwrap();
        assert!(bed.output().dyno_speed_rad_s.abs() <= AT_REST_RAD_S);
        assert!(bed.output_speed_rad_s().abs() <= AT_REST_RAD_S);
        assert!(
            c.bed_time_s - before_s < SETTLE_MAX_S + 1.0,
            "{}",
            c.bed_time_s
        );
    }

    #[test]
    fn refusals_name_what_is_missing_or_wrong() {
        let mut conventional = bed(include_str!("../../configs/bed-sim/conventional.toml"));
        let soc = PreconditionCommand::Soc {
            target: 0.9,
            power_w: 1e4,
        };
        let e = carry_out(&mut conventional, &soc).unwrap_err();
        assert!(matches!(e, ProcedureError::Refused(_)), "{e:?}");
        assert!(e.to_string().contains("no storage"), "{e}");
        let e = carry_out(
            &mut conventional,
            &PreconditionCommand::Soak { duration_s: -1.0 },
        )
        .unwrap_err();
        assert!(matches!(e, ProcedureError::Command(_)), "{e:?}");
        assert!(e.to_string().contains("soak.duration_s"), "{e}");
        let status = carry_out(&mut conventional, &PreconditionCommand::Status).unwrap();
        assert_eq!(status.storage_soc, None);
        assert_eq!(status.bed_time_s, 0.0);
    }
}

//! The control step of the Annex 10 loop (spec section 1), sans I/O: the driver reads the
//! schedule and the simulated speed and sets the pedals; the caller hands the pedals and the
//! dyno set-point to the bed and returns the measured shaft torque; the chassis integrates the
//! vehicle over the step; the evaluation records it.
//!
//! ```text
//! command() ──► pedals + set-point for [t, t+dt] ──► bed ──► measured torque ──► advance()
//! ```
//! The controller never sees a clock or a socket: the same code runs lock-step in virtual time,
//! in process, and in real time against a dyno.

use crate::chassis::{Chassis, ChassisInput, ChassisOutput, Drivetrain};
use crate::driver::{
    Driver, DriverConfig, DriverInput, DriverInternals, PedalActivity, Pedals, VehicleModel,
};
use crate::evaluation::{EnvelopeState, Evaluation, Tolerance};
use crate::reference::REFERENCE_EFFICIENCY;
use crate::schedule::{Schedule, Target};
use crate::vehicle::GenericVehicle;
use crate::Invalid;

/// Speed below which the driver's model takes the propulsion force as constant, m/s.
const CORNER_SPEED_MPS: f64 = 5.0;

/// What the bed must do during the coming step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Step number, from 0.
    pub step: u64,
    /// Test time at the start of the step, s.
    pub time_s: f64,
    /// Pedals for the powertrain.
    pub pedals: Pedals,
    /// Dyno speed set-point at the connection, rad/s.
    pub setpoint_speed_rad_s: f64,
    /// Its time derivative (for the dyno's feed-forward), rad/s².
    pub setpoint_acceleration_rad_s2: f64,
    /// What the driver worked out on its way to the pedals (for the record).
    pub driver: DriverInternals,
}

/// Everything one step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    /// The command of the step.
    pub command: Command,
    /// Test time at the end of the step, s.
    pub time_s: f64,
    /// Schedule target at the end of the step.
    pub target: Target,
    /// Measured torque used, N·m.
    pub shaft_torque_nm: f64,
    /// Chassis results.
    pub chassis: ChassisOutput,
    /// Where the speed lies relative to the tolerance envelope.
    pub envelope: EnvelopeState,
}

/// The loop's state: schedule, driver, chassis, evaluation.
#[derive(Debug, Clone)]
pub struct Controller {
    schedule: Schedule,
    vehicle: GenericVehicle,
    chassis: Chassis,
    driver: Driver,
    evaluation: Evaluation,
    activity: PedalActivity,
    dt_s: f64,
    step: u64,
    pending: Option<Command>,
    last_acceleration_mps2: f64,
}

/// Why a controller could not be built ([`Controller::new`]): its step is out of range, or a
/// parameter (tolerance, drivetrain, driver) breaks its rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControllerError {
    /// The loop step is not in (0, 0.1] s.
    #[error("loop step {dt_s} s must be in (0, 0.1] s")]
    Step {
        /// The step, s.
        dt_s: f64,
    },
    /// A parameter breaks its rule.
    #[error(transparent)]
    Invalid(#[from] Invalid),
}

impl Controller {
    /// A controller at the start of `schedule` with a fixed step `dt_s`.
    pub fn new(
        schedule: Schedule,
        vehicle: GenericVehicle,
        drivetrain: Drivetrain,
        driver: &DriverConfig,
        tolerance: Tolerance,
        dt_s: f64,
    ) -> Result<Self, ControllerError> {
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.1) {
            return Err(ControllerError::Step { dt_s });
        }
        tolerance.validate()?;
        let chassis = Chassis::new(vehicle, drivetrain)?;
        let driver =
            Driver::from_config(driver, Self::vehicle_model(&vehicle, &chassis), tolerance)?;
        let activity = PedalActivity::with_cruise(schedule.steady_cruise());
        Ok(Self {
            schedule,
            vehicle,
            chassis,
            driver,
            evaluation: Evaluation::new(tolerance),
            activity,
            dt_s,
            step: 0,
            pending: None,
            last_acceleration_mps2: 0.0,
        })
    }

    /// The driver's model of the vehicle: the chassis mass, the generic road load, the rated
    /// power at the wheel hub (x 0.95², the regulation's generic efficiencies).
    pub fn vehicle_model(vehicle: &GenericVehicle, chassis: &Chassis) -> VehicleModel {
        VehicleModel {
            vehicle: *vehicle,
            mass_kg: chassis.mass_kg(),
            max_wheel_power_w: vehicle.rated_power_w()
                * REFERENCE_EFFICIENCY
                * REFERENCE_EFFICIENCY,
            corner_speed_mps: CORNER_SPEED_MPS,
            max_brake_force_n: chassis.max_brake_force_n(),
        }
    }

    /// Replaces the closed-loop driver (e.g. with a replay).
    pub fn set_driver(&mut self, driver: Driver) {
        self.driver = driver;
    }

    /// Test time at the start of the next step, s.
    pub fn time_s(&self) -> f64 {
        self.schedule.start_time_s() + self.step as f64 * self.dt_s
    }

    /// Whether the schedule has been driven to its end.
    pub fn finished(&self) -> bool {
        self.time_s() >= self.schedule.end_time_s() - 1e-9
    }

    /// Number of steps completed.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Total number of steps of the schedule.
    pub fn total_steps(&self) -> u64 {
        (self.schedule.duration_s() / self.dt_s - 1e-9).ceil() as u64
    }

    /// The loop step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The command for the coming step; asking again before [`Self::advance`] returns the same.
    pub fn command(&mut self) -> Command {
        if let Some(c) = self.pending {
            return c;
        }
        let time_s = self.time_s();
        let speed_mps = self.chassis.speed_mps();
        let input = DriverInput {
            time_s,
            speed_mps,
            schedule: &self.schedule,
        };
        let pedals = self.driver.step(&input, self.dt_s);
        let k = self.chassis.drivetrain().shaft_per_vehicle();
        let c = Command {
            step: self.step,
            time_s,
            pedals,
            setpoint_speed_rad_s: speed_mps * k,
            setpoint_acceleration_rad_s2: self.last_acceleration_mps2 * k,
            driver: self.driver.internals(),
        };
        self.pending = Some(c);
        c
    }

    /// Completes the step with the torque the bed measured during it.
    pub fn advance(&mut self, shaft_torque_nm: f64) -> StepRecord {
        let command = self.command();
        self.pending = None;
        let gradient_percent = self.schedule.target(command.time_s).gradient_percent;
        let input = ChassisInput {
            shaft_torque_nm,
            brake: command.pedals.brake,
            gradient_percent,
        };
        let chassis = self.chassis.step(&input, self.dt_s);
        self.last_acceleration_mps2 = chassis.acceleration_mps2;
        self.step += 1;
        let time_s = self.time_s();
        let envelope = self.evaluation.record(
            &self.schedule,
            time_s,
            self.dt_s,
            chassis.speed_mps,
            command.pedals.accelerator,
            chassis.wheel_work_j,
        );
        self.activity.record(command.pedals, time_s, self.dt_s);
        StepRecord {
            command,
            time_s,
            target: self.schedule.target(time_s),
            shaft_torque_nm,
            chassis,
            envelope,
        }
    }

    /// The schedule being driven.
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// The generic vehicle.
    pub fn vehicle(&self) -> &GenericVehicle {
        &self.vehicle
    }

    /// The chassis (speed, energy ledger).
    pub fn chassis(&self) -> &Chassis {
        &self.chassis
    }

    /// The evaluation so far.
    pub fn evaluation(&self) -> &Evaluation {
        &self.evaluation
    }

    /// Pedal activity so far.
    pub fn pedal_activity(&self) -> &PedalActivity {
        &self.activity
    }
}

//! The test bed: dyno, shaft, load cell and powertrain, integrated together
//! at the physics rate.
//!
//! Per physics sub-step of length `h` (semi-implicit Euler):
//!
//! 1. the powertrain advances with the output speed `ω_o` and returns its
//!    output torque `T_p` and reflected inertia `J_o`;
//! 2. shaft torque `T_s = k·θ + c·(ω_o − ω_d)`; the dyno controller gives
//!    `T_d` for the reference `ω_ref(t) = sp + acc·(t − t_step)`;
//! 3. `ω_o += h·(T_p − T_s)/J_o`, `ω_d += h·(T_s + T_d)/J_dyno`;
//! 4. `θ += h·(ω_o − ω_d)` with the new speeds; the load cell filters the
//!    new shaft torque.
//!
//! The load-cell noise is drawn once per [`Bed::step`] call, so the same
//! configuration, seed and sequence of calls give bit-identical outputs.

use crate::config::{BedConfig, ConfigError};
use crate::dyno::Dyno;
use crate::fault::PlantFaults;
use crate::load_cell::LoadCell;
use crate::powertrain::{
    self, Conditions, Powertrain, PowertrainCommand, Precondition, PreconditionError,
    PreconditionStatus,
};
use crate::shaft::Shaft;
use crate::telemetry::Telemetry;
use crate::units::rpm_to_rad_s;

/// Tolerance on `dt_s · physics_rate_hz` before rounding up, so that a step
/// of exactly N physics periods is not split into N + 1 by rounding.
const SUBSTEP_ROUNDING: f64 = 1e-9;

/// What the controller sends to the bed each loop step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BedInput {
    /// Dyno speed set-point in rad/s at the start of the step (held; a
    /// non-finite value keeps the previous set-point).
    pub setpoint_speed_rad_s: f64,
    /// Set-point acceleration in rad/s², used to extrapolate the set-point
    /// within the step and as the controller's feed-forward (non-finite: 0).
    pub setpoint_acceleration_rad_s2: f64,
    /// Accelerator pedal, 0..1 (clamped; NaN is 0).
    pub accelerator: f64,
    /// Brake pedal, 0..1 (clamped; NaN is 0).
    pub brake: f64,
    /// False: powertrain in neutral, engine idling.
    pub drive: bool,
}

/// What the bed reports after each step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BedOutput {
    /// Load-cell reading in N·m: low-pass filtered, with noise, saturated at
    /// the range.
    pub shaft_torque_nm: f64,
    /// True shaft torque in N·m at the end of the step.
    pub shaft_torque_true_nm: f64,
    /// Dyno speed in rad/s at the end of the step.
    pub dyno_speed_rad_s: f64,
    /// Status bit flags: [`BedOutput::DYNO_FAULT`],
    /// [`BedOutput::TORQUE_OVERRANGE`], [`BedOutput::SPEED_OVERRANGE`],
    /// [`BedOutput::NOT_READY`].
    pub status: u32,
    /// Powertrain telemetry at the end of the step.
    pub telemetry: Telemetry,
}

impl BedOutput {
    /// The speed tracking error has exceeded `dyno.fault_speed_error_rpm`
    /// for longer than `dyno.fault_delay_s` (raised while it persists).
    pub const DYNO_FAULT: u32 = 1;
    /// The true shaft torque exceeded the load-cell range during the step.
    pub const TORQUE_OVERRANGE: u32 = 2;
    /// The dyno speed exceeded `dyno.max_speed_rpm` during the step.
    pub const SPEED_OVERRANGE: u32 = 4;
    /// The bed is not ready to follow set-points (set with [`Bed::set_not_ready`]: a
    /// dyno not enabled, a bed still being prepared); a daemon refuses to arm on it. A
    /// powertrain still engaging its first gear is not the bed's readiness: see
    /// `Telemetry::gear`.
    pub const NOT_READY: u32 = 8;
}

/// The simulated test bed.
pub struct Bed {
    physics_rate_hz: f64,
    max_speed_rad_s: f64,
    fault_speed_error_rad_s: f64,
    fault_delay_s: f64,
    min_output_inertia_kgm2: f64,
    dyno: Dyno,
    shaft: Shaft,
    load_cell: LoadCell,
    powertrain: Box<dyn Powertrain + Send>,
    output_speed_rad_s: f64,
    setpoint_rad_s: f64,
    time_s: f64,
    fault_time_s: f64,
    not_ready: bool,
    /// Fault injection (see [`Bed::set_faults`]): the dyno's torque limit and the factor on
    /// the powertrain's driving torque.
    faults: PlantFaults,
    output: BedOutput,
}

impl Bed {
    /// A bed at rest with the powertrain the configuration describes, in
    /// neutral with the engine idling.
    ///
    /// # Errors
    /// A [`ConfigError`] if the configuration breaks a rule.
    pub fn new(config: &BedConfig) -> Result<Bed, ConfigError> {
        config.validate()?;
        Self::with_powertrain(config, powertrain::build(&config.powertrain)?)
    }

    /// A bed at rest with a powertrain model of the caller's; the
    /// configuration's `powertrain` section is not used.
    ///
    /// # Errors
    /// A [`ConfigError`] if the bed sections break a rule or the integration
    /// would not be stable with the powertrain's smallest output inertia.
    pub fn with_powertrain(
        config: &BedConfig,
        powertrain: Box<dyn Powertrain + Send>,
    ) -> Result<Bed, ConfigError> {
        config.validate_bed()?;
        let min_output_inertia_kgm2 = powertrain.min_output_inertia_kgm2();
        crate::config::rules::positive("powertrain.output_inertia_kgm2", min_output_inertia_kgm2)?;
        config.check_integration_stability(min_output_inertia_kgm2)?;
        let mut bed = Bed {
            physics_rate_hz: config.physics_rate_hz,
            max_speed_rad_s: rpm_to_rad_s(config.dyno.max_speed_rpm),
            fault_speed_error_rad_s: rpm_to_rad_s(config.dyno.fault_speed_error_rpm),
            fault_delay_s: config.dyno.fault_delay_s,
            min_output_inertia_kgm2,
            dyno: Dyno::new(&config.dyno),
            shaft: Shaft::new(&config.shaft),
            load_cell: LoadCell::new(&config.load_cell),
            powertrain,
            output_speed_rad_s: 0.0,
            setpoint_rad_s: 0.0,
            time_s: 0.0,
            fault_time_s: 0.0,
            not_ready: false,
            faults: PlantFaults::NONE,
            output: BedOutput::default(),
        };
        bed.output.telemetry = bed.powertrain.telemetry();
        Ok(bed)
    }

    /// Advances the bed by `dt_s` (any positive duration; 1e-4 .. 0.05 s is
    /// the intended range), in `ceil(dt_s · physics_rate_hz)` equal
    /// sub-steps; the cost is proportional to `dt_s`. The set-point is
    /// extrapolated within the step with the set-point acceleration. A
    /// `dt_s` that is not a positive finite number does not advance the bed
    /// and returns the last output.
    pub fn step(&mut self, input: &BedInput, dt_s: f64) -> BedOutput {
        let substeps = (dt_s * self.physics_rate_hz - SUBSTEP_ROUNDING)
            .ceil()
            .max(1.0);
        if !(dt_s > 0.0 && substeps.is_finite()) {
            return self.output;
        }
        let h = dt_s / substeps;
        if input.setpoint_speed_rad_s.is_finite() {
            self.setpoint_rad_s = input.setpoint_speed_rad_s;
        }
        let acceleration = if input.setpoint_acceleration_rad_s2.is_finite() {
            input.setpoint_acceleration_rad_s2
        } else {
            0.0
        };
        let command = PowertrainCommand {
            accelerator: pedal(input.accelerator),
            brake: pedal(input.brake),
            drive: input.drive,
        };
        let coefficient = self.load_cell.coefficient(h);
        let mut status = 0;
        let mut shaft_torque_nm = self
            .shaft
            .torque_nm(self.output_speed_rad_s, self.dyno.speed_rad_s());
        let mut substep = 0.0;
        while substep < substeps {
            let (reference, reference_acceleration) = self.reference(acceleration, substep * h);
            let state = self.powertrain.step(&command, self.output_speed_rad_s, h);
            let dyno_speed = self.dyno.speed_rad_s();
            let shaft_nm = self.shaft.torque_nm(self.output_speed_rad_s, dyno_speed);
            let dyno_nm =
                self.faults
                    .dyno_torque_nm(self.dyno.control(reference, reference_acceleration, h));
            let inertia = state.output_inertia_kgm2.max(self.min_output_inertia_kgm2);
            let output_torque_nm = self.faults.powertrain_torque_nm(state.output_torque_nm);
            self.output_speed_rad_s += h * (output_torque_nm - shaft_nm) / inertia;
            self.dyno.accelerate(shaft_nm, dyno_nm, h);
            self.shaft
                .advance(self.output_speed_rad_s, self.dyno.speed_rad_s(), h);
            shaft_torque_nm = self
                .shaft
                .torque_nm(self.output_speed_rad_s, self.dyno.speed_rad_s());
            self.load_cell.filter(shaft_torque_nm, coefficient);

            if self.load_cell.overrange(shaft_torque_nm) {
                status |= BedOutput::TORQUE_OVERRANGE;
            }
            if self.dyno.speed_rad_s().abs() > self.max_speed_rad_s {
                status |= BedOutput::SPEED_OVERRANGE;
            }
            substep += 1.0;
            let (next_reference, _) = self.reference(acceleration, substep * h);
            if (next_reference - self.dyno.speed_rad_s()).abs() > self.fault_speed_error_rad_s {
                self.fault_time_s += h;
            } else {
                self.fault_time_s = 0.0;
            }
        }
        if self.fault_time_s > self.fault_delay_s {
            status |= BedOutput::DYNO_FAULT;
        }
        if self.not_ready {
            status |= BedOutput::NOT_READY;
        }
        self.time_s += dt_s;
        self.output = BedOutput {
            shaft_torque_nm: self.load_cell.read(),
            shaft_torque_true_nm: shaft_torque_nm,
            dyno_speed_rad_s: self.dyno.speed_rad_s(),
            status,
            telemetry: self.powertrain.telemetry(),
        };
        self.output
    }

    /// Simulated time in s: the sum of the `dt_s` of all steps.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Makes the bed report [`BedOutput::NOT_READY`] (from its next step on) or stop reporting
    /// it.
    pub fn set_not_ready(&mut self, not_ready: bool) {
        self.not_ready = not_ready;
        if not_ready {
            self.output.status |= BedOutput::NOT_READY;
        } else {
            self.output.status &= !BedOutput::NOT_READY;
        }
    }

    /// Injects plant faults from the next step on: the dyno's torque limited, the
    /// powertrain's driving torque derated ([`PlantFaults::NONE`]: none).
    pub fn set_faults(&mut self, faults: PlantFaults) {
        self.faults = faults;
    }

    /// The outputs of the last step (before the first: the initial state).
    pub fn output(&self) -> &BedOutput {
        &self.output
    }

    /// Rated power in W of the powertrain (the engine's maximum power, or
    /// the hybrid system's: engine full load plus the boost the strategy
    /// allows).
    pub fn rated_power_w(&self) -> f64 {
        self.powertrain.rated_power_w()
    }

    /// Starts a preconditioning command on the powertrain (see
    /// [`Precondition`]); drive the bed until [`Bed::precondition_status`]
    /// is `Done`.
    ///
    /// # Errors
    /// A [`PreconditionError`] if the powertrain cannot run the command now.
    pub fn precondition(&mut self, command: Precondition) -> Result<(), PreconditionError> {
        self.powertrain.precondition(command)
    }

    /// Where the last preconditioning command is.
    pub fn precondition_status(&self) -> PreconditionStatus {
        self.powertrain.precondition_status()
    }

    /// The powertrain's state beyond the telemetry (thermal state, fuel).
    pub fn conditions(&self) -> Conditions {
        self.powertrain.conditions()
    }

    /// The set-point at `elapsed_s` into the step and its acceleration,
    /// clamped to the dyno's speed range (no acceleration at the clamp).
    fn reference(&self, acceleration: f64, elapsed_s: f64) -> (f64, f64) {
        let reference = self.setpoint_rad_s + acceleration * elapsed_s;
        if reference.abs() > self.max_speed_rad_s {
            (
                reference.clamp(-self.max_speed_rad_s, self.max_speed_rad_s),
                0.0,
            )
        } else {
            (reference, acceleration)
        }
    }
}

/// A pedal position within 0..1 (NaN is 0).
fn pedal(position: f64) -> f64 {
    if position.is_nan() {
        0.0
    } else {
        position.clamp(0.0, 1.0)
    }
}

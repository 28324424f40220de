//! Shared helpers of the integration tests: the shipped configurations and a
//! simple longitudinal vehicle model closing the loop the way the daemon
//! does (measured shaft torque in, dyno speed set-point out).

#![allow(dead_code)] // each test binary uses a different part of it

use bed_sim::{Bed, BedConfig, BedInput, BedOutput};

/// Physics sub-step in s of [`drive_substeps`].
pub const SUBSTEP_S: f64 = 1e-4;

/// The shipped conventional configuration.
pub const CONVENTIONAL: &str = include_str!("../../../configs/bed-sim/conventional.toml");
/// The shipped parallel-hybrid configuration.
pub const HYBRID: &str = include_str!("../../../configs/bed-sim/parallel-hybrid.toml");

/// The shipped 130 kW parallel-hybrid truck configuration.
pub const HYBRID_TRUCK: &str = include_str!("../../../configs/bed-sim/parallel-hybrid-truck.toml");
/// The shipped 193 kW parallel-hybrid bus configuration.
pub const HYBRID_BUS: &str = include_str!("../../../configs/bed-sim/parallel-hybrid-bus.toml");
/// The shipped serial-hybrid bus configuration.
pub const SERIAL_BUS: &str = include_str!("../../../configs/bed-sim/serial-hybrid-bus.toml");

/// Final drive ratio of the daemon's drivetrain.
pub const FINAL_DRIVE: f64 = 3.5;
/// Tyre radius of the daemon's drivetrain in m.
pub const TYRE_RADIUS_M: f64 = 0.5;
/// Loop period in s.
pub const LOOP_DT_S: f64 = 0.01;

/// A parsed shipped configuration.
pub fn config(text: &str) -> BedConfig {
    BedConfig::from_toml_str(text).expect("shipped configuration is valid")
}

/// A bed built from a shipped configuration.
pub fn bed(text: &str) -> Bed {
    Bed::new(&config(text)).expect("shipped configuration builds")
}

/// Gearbox output speed in rad/s at a vehicle speed in km/h.
pub fn output_speed_rad_s(speed_kmh: f64) -> f64 {
    speed_kmh / 3.6 / TYRE_RADIUS_M * FINAL_DRIVE
}

/// Checks every number of an output is finite and the engine speed >= 0.
pub fn assert_sane(output: &BedOutput) {
    let t = &output.telemetry;
    for (name, value) in [
        ("shaft_torque_nm", output.shaft_torque_nm),
        ("shaft_torque_true_nm", output.shaft_torque_true_nm),
        ("dyno_speed_rad_s", output.dyno_speed_rad_s),
        ("storage_soc", t.storage_soc),
        ("storage_voltage_v", t.storage_voltage_v),
        ("storage_current_a", t.storage_current_a),
        ("storage_energy_j", t.storage_energy_j),
        ("engine_speed_rad_s", t.engine_speed_rad_s),
        ("engine_torque_nm", t.engine_torque_nm),
        ("emachine_speed_rad_s", t.emachine_speed_rad_s),
        ("emachine_torque_nm", t.emachine_torque_nm),
    ] {
        assert!(value.is_finite(), "{name} = {value}");
    }
    assert!(
        t.engine_speed_rad_s >= 0.0,
        "engine speed {}",
        t.engine_speed_rad_s
    );
}

/// A truck on a flat road: the daemon's part of the loop.
pub struct Vehicle {
    /// Mass in kg (rotating masses included).
    pub mass_kg: f64,
    /// Speed in m/s.
    pub speed_m_s: f64,
}

impl Vehicle {
    /// A vehicle of `mass_kg` at rest.
    pub fn new(mass_kg: f64) -> Self {
        Self {
            mass_kg,
            speed_m_s: 0.0,
        }
    }

    /// The bed input for the next loop step given the last measured shaft
    /// torque, and the vehicle state advanced over the step.
    pub fn input(&mut self, shaft_torque_nm: f64, accelerator: f64, brake: f64) -> BedInput {
        let rolling_n = if self.speed_m_s > 0.0 {
            0.006 * self.mass_kg * 9.81
        } else {
            0.0
        };
        let aero_n = 0.5 * 1.2 * 6.0 * self.speed_m_s * self.speed_m_s;
        let brake_n = brake * 0.5 * self.mass_kg * 9.81;
        let drive_n = shaft_torque_nm * FINAL_DRIVE / TYRE_RADIUS_M;
        let mut acceleration = (drive_n - rolling_n - aero_n - brake_n) / self.mass_kg;
        if self.speed_m_s <= 0.0 && acceleration < 0.0 {
            acceleration = 0.0;
        }
        let to_output = FINAL_DRIVE / TYRE_RADIUS_M;
        let input = BedInput {
            setpoint_speed_rad_s: self.speed_m_s * to_output,
            setpoint_acceleration_rad_s2: acceleration * to_output,
            accelerator,
            brake,
            drive: true,
        };
        self.speed_m_s = (self.speed_m_s + acceleration * LOOP_DT_S).max(0.0);
        input
    }
}

/// Drives `bed` with one physics sub-step (1e-4 s) per call for `steps` sub-steps, `vehicle`
/// closing the loop at 100 Hz (its set-point extrapolated over the 100 sub-steps in between)
/// with the pedals `profile(time_s)` gives; `each` sees every output, so that each holds the
/// values the plant integrated over its sub-step.
pub fn drive_substeps(
    bed: &mut Bed,
    vehicle: &mut Vehicle,
    steps: usize,
    profile: impl Fn(f64) -> (f64, f64),
    mut each: impl FnMut(&BedOutput),
) {
    let (mut torque, mut held) = (0.0, BedInput::default());
    for step in 0..steps {
        let sub = step % 100;
        if sub == 0 {
            let (accelerator, brake) = profile(step as f64 * SUBSTEP_S);
            held = vehicle.input(torque, accelerator, brake);
        }
        let input = BedInput {
            setpoint_speed_rad_s: held.setpoint_speed_rad_s
                + held.setpoint_acceleration_rad_s2 * sub as f64 * SUBSTEP_S,
            ..held
        };
        let output = bed.step(&input, SUBSTEP_S);
        if sub == 99 {
            torque = output.shaft_torque_nm;
        }
        each(&output);
    }
}

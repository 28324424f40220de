//! A bed-sim configuration (`configs/bed-sim/*.toml`) as `bed-sim` and `ptbd run --bed inproc`
//! read it: `BedConfig::from_toml_str` (TOML and every rule), `Bed::new`, then 50 ms of a
//! launch at full accelerator. A configuration the rules accept must give a bed whose
//! measurements are finite (a receiver rejects any other).
#![no_main]

use bed_sim::{Bed, BedConfig, BedInput};
use libfuzzer_sys::fuzz_target;

/// Loop steps driven, each `STEP_S` long.
const STEPS: usize = 50;
const STEP_S: f64 = 1e-3;

fuzz_target!(|data: &[u8]| {
    let Some(text) = ptbd_fuzz::text(data) else {
        return;
    };
    let Ok(config) = BedConfig::from_toml_str(text) else {
        return;
    };
    let mut bed = Bed::new(&config).expect("a configuration that validates builds a bed");
    let input = BedInput {
        setpoint_speed_rad_s: 10.0,
        setpoint_acceleration_rad_s2: 10.0,
        accelerator: 1.0,
        brake: 0.0,
        drive: true,
    };
    for step in 0..STEPS {
        let out = bed.step(&input, STEP_S);
        assert!(
            out.shaft_torque_nm.is_finite() && out.dyno_speed_rad_s.is_finite(),
            "step {step}: torque {} N·m, speed {} rad/s",
            out.shaft_torque_nm,
            out.dyno_speed_rad_s
        );
    }
});

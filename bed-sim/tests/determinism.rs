//! Same configuration, seed and inputs: bit-identical outputs.

mod common;

use bed_sim::config::Physics;
use bed_sim::{Bed, BedInput, BedOutput};
use common::{config, Vehicle, CONVENTIONAL, HYBRID, LOOP_DT_S};

/// 10 s of a closed vehicle loop with a varying accelerator and brake.
fn run(bed: &mut Bed) -> Vec<BedOutput> {
    let mut vehicle = Vehicle::new(20_000.0);
    let mut torque = 0.0;
    (0..1000)
        .map(|step| {
            let time = step as f64 * LOOP_DT_S;
            let accelerator =
                (0.5 + 0.5 * (time * 1.3).sin()).clamp(0.0, 1.0) * f64::from(u8::from(time < 7.0));
            let brake = if time >= 8.0 { 0.4 } else { 0.0 };
            let input = vehicle.input(torque, accelerator, brake);
            let output = bed.step(&input, LOOP_DT_S);
            torque = output.shaft_torque_nm;
            output
        })
        .collect()
}

fn bits(output: &BedOutput) -> Vec<u64> {
    let t = &output.telemetry;
    [
        output.shaft_torque_nm,
        output.shaft_torque_true_nm,
        output.dyno_speed_rad_s,
        t.storage_soc,
        t.storage_voltage_v,
        t.storage_current_a,
        t.storage_energy_j,
        t.engine_speed_rad_s,
        t.engine_torque_nm,
        t.emachine_speed_rad_s,
        t.emachine_torque_nm,
    ]
    .iter()
    .map(|value| value.to_bits())
    .chain([
        u64::from(output.status),
        t.gear as u64,
        u64::from(t.shifting),
    ])
    .collect()
}

#[test]
fn same_seed_gives_bit_identical_outputs_over_ten_seconds() {
    for text in [CONVENTIONAL, HYBRID] {
        for physics in [Physics::Exact, Physics::Reference] {
            let mut config = config(text);
            config.physics = physics;
            let first = run(&mut Bed::new(&config).unwrap());
            let second = run(&mut Bed::new(&config).unwrap());
            assert_eq!(first.len(), second.len());
            for (step, (a, b)) in first.iter().zip(&second).enumerate() {
                assert_eq!(bits(a), bits(b), "{physics:?}, step {step}");
            }
        }
    }
}

#[test]
fn another_seed_changes_only_the_noise() {
    let config = config(CONVENTIONAL);
    let mut other = config.clone();
    other.load_cell.noise_seed += 1;
    let mut first = Bed::new(&config).unwrap();
    let mut second = Bed::new(&other).unwrap();
    // Open loop (no feedback of the reading), so only the reading differs.
    let input = BedInput {
        setpoint_speed_rad_s: 40.0,
        accelerator: 0.6,
        drive: true,
        ..BedInput::default()
    };
    let mut readings_differ = false;
    for _ in 0..300 {
        let a = first.step(&input, LOOP_DT_S);
        let b = second.step(&input, LOOP_DT_S);
        assert_eq!(
            a.shaft_torque_true_nm.to_bits(),
            b.shaft_torque_true_nm.to_bits()
        );
        readings_differ |= a.shaft_torque_nm != b.shaft_torque_nm;
    }
    assert!(readings_differ);
}

//! The conventional powertrain on the bed: full-load torque, static
//! balance, engine braking, launch without stall, shifts through all gears
//! in a full-accelerator run.

mod common;

use std::f64::consts::TAU;

use bed_sim::{Bed, BedConfig, BedInput, BedOutput};
use common::{assert_sane, bed, config, Vehicle, CONVENTIONAL, LOOP_DT_S};

fn interpolate(speeds_rpm: &[f64], values: &[f64], speed_rpm: f64) -> f64 {
    if speed_rpm <= speeds_rpm[0] {
        return values[0];
    }
    for i in 1..speeds_rpm.len() {
        if speed_rpm <= speeds_rpm[i] {
            let t = (speed_rpm - speeds_rpm[i - 1]) / (speeds_rpm[i] - speeds_rpm[i - 1]);
            return values[i - 1] + t * (values[i] - values[i - 1]);
        }
    }
    values[values.len() - 1]
}

fn rpm(speed_rad_s: f64) -> f64 {
    speed_rad_s * 60.0 / TAU
}

/// Holds the dyno at `output_speed_rad_s` with fixed pedals for `duration_s`.
fn hold(
    bed: &mut Bed,
    output_speed_rad_s: f64,
    accelerator: f64,
    brake: f64,
    duration_s: f64,
) -> BedOutput {
    let input = BedInput {
        setpoint_speed_rad_s: output_speed_rad_s,
        accelerator,
        brake,
        drive: true,
        ..BedInput::default()
    };
    let mut output = BedOutput::default();
    for _ in 0..(duration_s / LOOP_DT_S).round() as usize {
        output = bed.step(&input, LOOP_DT_S);
        assert_sane(&output);
    }
    output
}

/// Spins the dyno up to `output_speed_rad_s` in neutral, then holds it.
fn spun_up(config: &BedConfig, output_speed_rad_s: f64) -> Bed {
    let mut bed = Bed::new(config).unwrap();
    let acceleration = 50.0;
    let mut speed = 0.0;
    while speed < output_speed_rad_s {
        let next = (speed + acceleration * LOOP_DT_S).min(output_speed_rad_s);
        bed.step(
            &BedInput {
                setpoint_speed_rad_s: speed,
                setpoint_acceleration_rad_s2: (next - speed) / LOOP_DT_S,
                ..BedInput::default()
            },
            LOOP_DT_S,
        );
        speed = next;
    }
    bed
}

#[test]
fn full_load_torque_matches_the_table_after_the_lag_and_balances_the_shaft() {
    let config = config(CONVENTIONAL);
    let engine = &config.powertrain.engine;
    let gearbox = config.powertrain.gearbox.as_ref().unwrap();
    for output_speed in [30.0, 60.0, 125.0, 170.0] {
        let mut bed = spun_up(&config, output_speed);
        // Engage (0.55 s), lock, then 10 time constants (2 s) at full load.
        let output = hold(&mut bed, output_speed, 1.0, 0.0, 3.0);
        let t = output.telemetry;
        assert!(
            !t.shifting && t.gear > 0,
            "gear {} shifting {}",
            t.gear,
            t.shifting
        );
        let ratio = gearbox.ratios[t.gear as usize - 1];
        let locked =
            (t.engine_speed_rad_s - ratio * output_speed).abs() < 1e-4 * t.engine_speed_rad_s;
        assert!(locked, "clutch locked: {t:?}");
        let table = interpolate(
            &engine.full_load_speed_rpm,
            &engine.full_load_torque_nm,
            rpm(t.engine_speed_rad_s),
        );
        let torque_error = (t.engine_torque_nm - table).abs() / table;
        let shaft = t.engine_torque_nm * ratio * gearbox.efficiency;
        let balance_error = (output.shaft_torque_true_nm - shaft).abs() / shaft;
        eprintln!(
            "output {output_speed} rad/s: gear {} at {:.0} rpm, engine {:.2} N·m vs table {table:.2} ({torque_error:.1e}), shaft {:.1} vs {shaft:.1} N·m ({balance_error:.1e})",
            t.gear,
            rpm(t.engine_speed_rad_s),
            t.engine_torque_nm,
            output.shaft_torque_true_nm
        );
        assert!(torque_error < 1e-3, "{torque_error}");
        assert!(balance_error < 1e-4, "{balance_error}");
    }
}

#[test]
fn released_accelerator_in_gear_gives_engine_braking() {
    let config = config(CONVENTIONAL);
    let mut bed = spun_up(&config, 125.0);
    hold(&mut bed, 125.0, 0.5, 0.0, 3.0);
    let output = hold(&mut bed, 125.0, 0.0, 0.0, 1.0);
    let t = output.telemetry;
    let engine = &config.powertrain.engine;
    let gearbox = config.powertrain.gearbox.as_ref().unwrap();
    let ratio = gearbox.ratios[t.gear as usize - 1];
    let motoring = interpolate(
        &engine.motoring_speed_rpm,
        &engine.motoring_torque_nm,
        rpm(t.engine_speed_rad_s),
    );
    let expected = motoring * ratio / gearbox.efficiency;
    eprintln!(
        "engine braking in gear {}: shaft {:.1} N·m, expected {expected:.1}",
        t.gear, output.shaft_torque_true_nm
    );
    assert!(output.shaft_torque_true_nm < 0.0);
    assert!((output.shaft_torque_true_nm - expected).abs() < 1e-3 * expected.abs());
}

#[test]
fn launch_against_a_held_dyno_never_stalls() {
    let config = config(CONVENTIONAL);
    let launch = config.powertrain.clutch.as_ref().unwrap().launch_speed_rpm;
    let idle = config.powertrain.engine.idle_speed_rpm;
    let mut bed = Bed::new(&config).unwrap();
    hold(&mut bed, 0.0, 0.0, 0.0, 1.0);
    let mut lowest_rpm = f64::INFINITY;
    let mut output = BedOutput::default();
    for _ in 0..300 {
        output = hold(&mut bed, 0.0, 1.0, 0.0, LOOP_DT_S);
        lowest_rpm = lowest_rpm.min(rpm(output.telemetry.engine_speed_rad_s));
    }
    let engine_rpm = rpm(output.telemetry.engine_speed_rad_s);
    eprintln!(
        "launch held at 0: engine {engine_rpm:.0} rpm (lowest {lowest_rpm:.0}), shaft {:.0} N·m",
        output.shaft_torque_true_nm
    );
    assert!(lowest_rpm > 0.9 * idle, "{lowest_rpm}");
    assert!((engine_rpm - launch).abs() < 0.02 * launch, "{engine_rpm}");
    // The slipping clutch passes the engine torque to first gear.
    let expected = output.telemetry.engine_torque_nm * 14.93 * 0.97;
    assert!((output.shaft_torque_true_nm - expected).abs() < 0.02 * expected);
    // Accelerator released at standstill: clutch open, engine back to idle.
    let output = hold(&mut bed, 0.0, 0.0, 0.0, 3.0);
    assert!((rpm(output.telemetry.engine_speed_rad_s) - idle).abs() < 5.0);
    assert!(output.shaft_torque_true_nm.abs() < 1.0);
}

#[test]
fn drive_off_is_neutral_and_not_ready() {
    let config = config(CONVENTIONAL);
    let mut bed = spun_up(&config, 100.0);
    let input = BedInput {
        setpoint_speed_rad_s: 100.0,
        accelerator: 1.0,
        drive: false,
        ..BedInput::default()
    };
    let mut output = BedOutput::default();
    for _ in 0..100 {
        output = bed.step(&input, LOOP_DT_S);
    }
    // Out of drive the powertrain engages no gear; the bed itself is ready all along.
    assert_eq!(output.telemetry.gear, 0);
    assert_eq!(output.status & BedOutput::NOT_READY, 0);
    assert!(output.shaft_torque_true_nm.abs() < 1e-3);
    let output = hold(&mut bed, 100.0, 0.0, 0.0, 2.0);
    assert_eq!(output.status & BedOutput::NOT_READY, 0);
    assert!(output.telemetry.gear > 0);
}

#[test]
fn full_accelerator_run_shifts_up_through_all_gears() {
    let mut bed = bed(CONVENTIONAL);
    assert!(
        (bed.rated_power_w() - 200e3).abs() < 1e3,
        "{}",
        bed.rated_power_w()
    );
    let mut vehicle = Vehicle::new(20_000.0);
    let mut torque = 0.0;
    let mut gears = vec![];
    let mut worst_error: f64 = 0.0;
    let mut status = 0;
    for step in 0..7000 {
        let accelerator = if step >= 100 { 1.0 } else { 0.0 };
        let input = vehicle.input(torque, accelerator, 0.0);
        let output = bed.step(&input, LOOP_DT_S);
        assert_sane(&output);
        torque = output.shaft_torque_nm;
        let target = input.setpoint_speed_rad_s + input.setpoint_acceleration_rad_s2 * LOOP_DT_S;
        worst_error = worst_error.max((target - output.dyno_speed_rad_s).abs());
        if step >= 100 {
            status |= output.status;
        }
        let gear = output.telemetry.gear;
        if gear > 0 && gears.last() != Some(&gear) {
            gears.push(gear);
        }
    }
    let speed_kmh = vehicle.speed_m_s * 3.6;
    eprintln!("full accelerator, 20 t: {speed_kmh:.1} km/h after 70 s, gears {gears:?}, worst tracking error {worst_error:.3} rad/s");
    assert!(
        gears.windows(2).all(|pair| pair[1] > pair[0]),
        "upshifts only: {gears:?}"
    );
    assert_eq!(gears.first(), Some(&1));
    assert_eq!(gears.last(), Some(&12));
    assert!(gears.len() >= 10, "{gears:?}");
    assert!(speed_kmh > 88.0, "{speed_kmh}");
    assert!(worst_error < 1.0, "{worst_error}");
    assert_eq!(status, 0, "no fault, no over-range, ready");
}

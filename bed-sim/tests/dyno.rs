//! The dyno, the shaft and the load cell: tracking of a speed ramp, static
//! balance of the shaft torque, load-cell filter and noise.

mod common;

use bed_sim::config::Physics;
use bed_sim::{
    Bed, BedInput, BedOutput, Powertrain, PowertrainCommand, PowertrainState, Telemetry,
};
use common::{bed, config, CONVENTIONAL};

/// A powertrain with a constant torque and inertia at its output.
struct ConstantTorque {
    torque_nm: f64,
    inertia_kgm2: f64,
}

impl Powertrain for ConstantTorque {
    fn step(&mut self, _: &PowertrainCommand, _: f64, _: f64) -> PowertrainState {
        PowertrainState {
            output_torque_nm: self.torque_nm,
            output_inertia_kgm2: self.inertia_kgm2,
        }
    }
    fn min_output_inertia_kgm2(&self) -> f64 {
        self.inertia_kgm2
    }
    fn telemetry(&self) -> Telemetry {
        Telemetry::default()
    }
    fn rated_power_w(&self) -> f64 {
        0.0
    }
    fn ready(&self) -> bool {
        true
    }
}

fn constant_torque_bed(torque_nm: f64, inertia_kgm2: f64, noise_std_nm: f64) -> Bed {
    let mut config = config(CONVENTIONAL);
    config.load_cell.noise_std_nm = noise_std_nm;
    Bed::with_powertrain(
        &config,
        Box::new(ConstantTorque {
            torque_nm,
            inertia_kgm2,
        }),
    )
    .unwrap()
}

/// Runs a set-point ramp at `rate_hz`; returns the largest tracking error
/// at the step ends after the first second.
fn ramp_error(bed: &mut Bed, rate_hz: f64, acceleration_rad_s2: f64, duration_s: f64) -> f64 {
    let dt = 1.0 / rate_hz;
    let mut worst: f64 = 0.0;
    for step in 0..(duration_s * rate_hz).round() as usize {
        let start = step as f64 * dt;
        let input = BedInput {
            setpoint_speed_rad_s: acceleration_rad_s2 * start,
            setpoint_acceleration_rad_s2: acceleration_rad_s2,
            ..BedInput::default()
        };
        let output = bed.step(&input, dt);
        if start >= 1.0 {
            let error = acceleration_rad_s2 * (start + dt) - output.dyno_speed_rad_s;
            worst = worst.max(error.abs());
        }
    }
    worst
}

#[test]
fn dyno_tracks_a_ramp_without_lag() {
    // 20 rad/s² (about 10 km/h per s at the wheels) for 8 s, powertrain in
    // neutral, at 100 Hz and at 1 kHz loop rate.
    let mut at_100_hz = bed(CONVENTIONAL);
    let error_100 = ramp_error(&mut at_100_hz, 100.0, 20.0, 8.0);
    let mut at_1_khz = bed(CONVENTIONAL);
    let error_1k = ramp_error(&mut at_1_khz, 1000.0, 20.0, 8.0);
    eprintln!("ramp tracking error after 1 s: {error_100:.2e} rad/s at 100 Hz, {error_1k:.2e} rad/s at 1 kHz");
    assert!(error_100 < 1e-3, "{error_100}");
    assert!(error_1k < 1e-3, "{error_1k}");
}

#[test]
fn dyno_tracks_a_ramp_against_a_driving_powertrain() {
    // 2000 N·m pushing an output inertia of 50 kg·m² while the dyno ramps.
    let mut bed = constant_torque_bed(2000.0, 50.0, 0.0);
    let error = ramp_error(&mut bed, 100.0, 10.0, 8.0);
    eprintln!("ramp tracking error against 2 kN·m after 1 s: {error:.2e} rad/s");
    assert!(error < 1e-3, "{error}");
}

#[test]
fn shaft_torque_balances_the_powertrain_torque_at_constant_speed() {
    let mut bed = constant_torque_bed(1500.0, 5.0, 0.0);
    let input = BedInput {
        setpoint_speed_rad_s: 100.0,
        ..BedInput::default()
    };
    // Spin up first (the set-point is a step), then settle.
    let mut output = bed.step(&input, 0.01);
    for _ in 0..300 {
        output = bed.step(&input, 0.01);
    }
    let error = (output.shaft_torque_true_nm - 1500.0).abs();
    eprintln!(
        "static balance error: {error:.2e} N·m of 1500, dyno at {:.6} rad/s",
        output.dyno_speed_rad_s
    );
    assert!(error < 1e-6 * 1500.0, "{error}");
    assert!((output.dyno_speed_rad_s - 100.0).abs() < 1e-6);
    assert!((output.shaft_torque_nm - output.shaft_torque_true_nm).abs() < 1e-6);
}

#[test]
fn load_cell_noise_has_the_configured_spread() {
    let mut bed = constant_torque_bed(1000.0, 5.0, 5.0);
    let input = BedInput {
        setpoint_speed_rad_s: 50.0,
        ..BedInput::default()
    };
    for _ in 0..300 {
        bed.step(&input, 0.01);
    }
    let errors: Vec<f64> = (0..2000)
        .map(|_| {
            let output = bed.step(&input, 0.01);
            output.shaft_torque_nm - output.shaft_torque_true_nm
        })
        .collect();
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / errors.len() as f64).sqrt();
    eprintln!("load-cell noise: mean {mean:.3} N·m, std {std:.3} N·m (configured 5)");
    assert!(mean.abs() < 0.5, "{mean}");
    assert!((std - 5.0).abs() < 0.4, "{std}");
}

#[test]
fn load_cell_low_pass_lags_a_torque_step() {
    // A 1000 N·m step from the powertrain with the dyno holding speed: the
    // true torque follows within the shaft dynamics, the reading follows
    // through the 200 Hz low-pass (time constant 0.8 ms).
    let mut bed = constant_torque_bed(1000.0, 5.0, 0.0);
    let hold = BedInput::default();
    let first = bed.step(&hold, 1e-4);
    assert!(first.shaft_torque_nm.abs() < first.shaft_torque_true_nm.abs());
    let mut output = first;
    for _ in 0..50 {
        output = bed.step(&hold, 1e-3);
    }
    assert!((output.shaft_torque_nm - output.shaft_torque_true_nm).abs() < 5.0);
}

#[test]
fn a_step_is_split_into_equal_sub_steps() {
    // One 10 ms step and steps of one sub-step each (0.1 ms at the reference
    // rate, 1 ms at the exact physics' powertrain rate) with the same
    // extrapolated set-point give the same state (no noise).
    for (physics, sub_steps) in [(Physics::Reference, 100), (Physics::Exact, 10)] {
        let mut config = config(CONVENTIONAL);
        config.load_cell.noise_std_nm = 0.0;
        config.physics = physics;
        let mut coarse = Bed::new(&config).unwrap();
        let mut fine = Bed::new(&config).unwrap();
        let input = |start: f64| BedInput {
            setpoint_speed_rad_s: 30.0 + 5.0 * start,
            setpoint_acceleration_rad_s2: 5.0,
            accelerator: 0.4,
            drive: true,
            ..BedInput::default()
        };
        let sub_step_s = 0.01 / f64::from(sub_steps);
        let mut coarse_output = coarse.step(&input(0.0), 0.0);
        let mut fine_output = coarse_output;
        for step in 0..200 {
            let start = step as f64 * 0.01;
            coarse_output = coarse.step(&input(start), 0.01);
            for sub in 0..sub_steps {
                fine_output = fine.step(&input(start + f64::from(sub) * sub_step_s), sub_step_s);
            }
        }
        let difference =
            (coarse_output.shaft_torque_true_nm - fine_output.shaft_torque_true_nm).abs();
        assert!(
            difference < 1e-6 * coarse_output.shaft_torque_true_nm.abs().max(1.0),
            "{physics:?}: {difference}"
        );
        assert!(
            (coarse_output.dyno_speed_rad_s - fine_output.dyno_speed_rad_s).abs() < 1e-9,
            "{physics:?}"
        );
        assert!((coarse.time_s() - fine.time_s()).abs() < 1e-9);
    }
}

#[test]
fn invalid_durations_do_not_advance_the_bed() {
    let mut bed = bed(CONVENTIONAL);
    let input = BedInput {
        setpoint_speed_rad_s: 10.0,
        ..BedInput::default()
    };
    let output = bed.step(&input, 0.01);
    for dt in [0.0, -0.01, f64::NAN, f64::INFINITY] {
        assert_eq!(bed.step(&input, dt), output);
    }
    assert!((bed.time_s() - 0.01).abs() < 1e-15);
}

#[test]
fn status_flags_report_overrange_and_tracking_faults() {
    // A powertrain of 5 kN·m against a dyno limited to 1 kN·m: the dyno
    // cannot hold the set-point, the speed runs away past the maximum, and
    // the torque exceeds a 2 kN·m load cell.
    let mut config = config(CONVENTIONAL);
    config.dyno.max_torque_nm = 1000.0;
    config.load_cell.range_nm = 2000.0;
    let mut bed = Bed::with_powertrain(
        &config,
        Box::new(ConstantTorque {
            torque_nm: 5000.0,
            inertia_kgm2: 5.0,
        }),
    )
    .unwrap();
    let hold = BedInput {
        setpoint_speed_rad_s: 50.0,
        ..BedInput::default()
    };
    let first = bed.step(&hold, 0.01);
    assert_eq!(
        first.status & BedOutput::DYNO_FAULT,
        0,
        "not before fault_delay_s"
    );
    let mut status = 0;
    let mut output = first;
    for _ in 0..200 {
        output = bed.step(&hold, 0.01);
        status |= output.status;
    }
    assert_ne!(status & BedOutput::DYNO_FAULT, 0);
    assert_ne!(status & BedOutput::SPEED_OVERRANGE, 0);
    assert_ne!(status & BedOutput::TORQUE_OVERRANGE, 0);
    assert_eq!(
        output.shaft_torque_nm, 2000.0,
        "the reading saturates at the range"
    );
    assert!(output.shaft_torque_true_nm > 2000.0);
}

#[test]
fn exact_physics_follows_the_reference_at_the_torque_limit() {
    // 35 kN·m against a dyno limited to 30 kN·m: the dyno saturates and the
    // exact physics integrates with the reference integrator there.
    let outputs: Vec<BedOutput> = [Physics::Reference, Physics::Exact]
        .into_iter()
        .map(|physics| {
            let mut config = config(CONVENTIONAL);
            config.load_cell.noise_std_nm = 0.0;
            config.physics = physics;
            let powertrain = ConstantTorque {
                torque_nm: 35_000.0,
                inertia_kgm2: 50.0,
            };
            let mut bed = Bed::with_powertrain(&config, Box::new(powertrain)).unwrap();
            let hold = BedInput::default();
            (0..50).fold(bed.step(&hold, 0.0), |_, _| bed.step(&hold, 0.01))
        })
        .collect();
    let (reference, exact) = (&outputs[0], &outputs[1]);
    // (35 − 30) kN·m over 54 kg·m² for 0.5 s: about 46 rad/s.
    assert!(reference.dyno_speed_rad_s > 40.0, "{reference:?}");
    let speed_error = (exact.dyno_speed_rad_s - reference.dyno_speed_rad_s).abs();
    assert!(
        speed_error < 1e-3 * reference.dyno_speed_rad_s,
        "{exact:?} {reference:?}"
    );
    let torque_error = (exact.shaft_torque_nm - reference.shaft_torque_nm).abs();
    assert!(
        torque_error < 1e-3 * reference.shaft_torque_nm,
        "{exact:?} {reference:?}"
    );
}

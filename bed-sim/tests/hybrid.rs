//! The P2 parallel hybrid on the bed: rated power, battery energy balance,
//! electric launch, recuperation on the brake pedal, charge sustaining.

mod common;

use bed_sim::{Bed, BedConfig, BedInput, BedOutput};
use common::{
    assert_sane, config, drive_substeps, output_speed_rad_s, Vehicle, HYBRID, LOOP_DT_S, SUBSTEP_S,
};

fn hybrid_config(initial_soc: f64) -> BedConfig {
    let mut config = config(HYBRID);
    config
        .powertrain
        .hybrid
        .as_mut()
        .expect("hybrid section")
        .battery
        .initial_soc = initial_soc;
    config
}

/// Spins the dyno up to `output_speed_rad_s` in neutral.
fn spun_up(config: &BedConfig, output_speed_rad_s: f64) -> Bed {
    let mut bed = Bed::new(config).unwrap();
    let mut speed = 0.0;
    while speed < output_speed_rad_s {
        let next = (speed + 50.0 * LOOP_DT_S).min(output_speed_rad_s);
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

/// Holds the dyno at `output_speed_rad_s` with fixed pedals; returns the
/// outputs of every loop step.
fn hold(
    bed: &mut Bed,
    output_speed_rad_s: f64,
    accelerator: f64,
    brake: f64,
    duration_s: f64,
) -> Vec<BedOutput> {
    let input = BedInput {
        setpoint_speed_rad_s: output_speed_rad_s,
        accelerator,
        brake,
        drive: true,
        ..BedInput::default()
    };
    (0..(duration_s / LOOP_DT_S).round() as usize)
        .map(|_| {
            let output = bed.step(&input, LOOP_DT_S);
            assert_sane(&output);
            output
        })
        .collect()
}

fn mean(outputs: &[BedOutput], value: impl Fn(&BedOutput) -> f64) -> f64 {
    outputs.iter().map(value).sum::<f64>() / outputs.len() as f64
}

#[test]
fn system_rated_power_is_engine_plus_boost() {
    let bed = Bed::new(&config(HYBRID)).unwrap();
    // 160 kW engine + 40 kW boost.
    assert!(
        (bed.rated_power_w() - 200e3).abs() < 1e3,
        "{}",
        bed.rated_power_w()
    );
}

#[test]
fn battery_energy_change_equals_the_integral_of_terminal_power_and_losses() {
    let config = config(HYBRID);
    let resistance = config
        .powertrain
        .hybrid
        .as_ref()
        .unwrap()
        .battery
        .internal_resistance_ohm;
    let mut bed = Bed::new(&config).unwrap();
    let mut vehicle = Vehicle::new(20_000.0);
    // One physics sub-step per call, so each output holds the V and I the
    // battery integrated over that sub-step.
    let dt = SUBSTEP_S;
    let profile = |time_s: f64| match time_s {
        t if t < 1.0 => (0.0, 0.0),
        t if t < 8.0 => (0.3, 0.0),
        t if t < 16.0 => (1.0, 0.0),
        t if t < 20.0 => (0.0, 0.0),
        _ => (0.0, 0.6),
    };
    let mut start_j = None;
    let (mut terminal_j, mut loss_j, mut throughput_j) = (0.0, 0.0, 0.0);
    let mut last = BedOutput::default();
    drive_substeps(&mut bed, &mut vehicle, 240_000, profile, |output| {
        last = *output;
        let t = last.telemetry;
        match start_j {
            None => start_j = Some(t.storage_energy_j),
            Some(_) => {
                terminal_j += t.storage_voltage_v * t.storage_current_a * dt;
                loss_j += resistance * t.storage_current_a * t.storage_current_a * dt;
                throughput_j += (t.storage_voltage_v * t.storage_current_a).abs() * dt;
            }
        }
    });
    let change_j = last.telemetry.storage_energy_j - start_j.unwrap_or_default();
    let relative = (change_j + terminal_j + loss_j).abs() / change_j.abs();
    eprintln!(
        "energy balance over 24 s: ΔE = {:.1} kJ, ∫V·I dt = {:.1} kJ, ∫R·I² dt = {:.2} kJ, throughput {:.0} kJ, relative error {relative:.1e}",
        change_j / 1e3,
        terminal_j / 1e3,
        loss_j / 1e3,
        throughput_j / 1e3
    );
    assert!(relative < 1e-6, "{relative}");
    assert!(throughput_j > 3e5, "the profile must exercise the battery");
}

#[test]
fn launches_electrically_with_the_engine_decoupled() {
    let mut bed = Bed::new(&config(HYBRID)).unwrap();
    let mut vehicle = Vehicle::new(20_000.0);
    let mut torque = 0.0;
    let idle = 600.0 * std::f64::consts::TAU / 60.0;
    for step in 0..400 {
        let accelerator = if step >= 100 { 0.3 } else { 0.0 };
        let input = vehicle.input(torque, accelerator, 0.0);
        let output = bed.step(&input, LOOP_DT_S);
        torque = output.shaft_torque_nm;
        if step >= 110 {
            let t = output.telemetry;
            assert!(
                (t.engine_speed_rad_s - idle).abs() < 0.02 * idle,
                "engine idles decoupled"
            );
            assert!(
                t.storage_current_a > 0.0 || t.shifting,
                "battery discharges"
            );
        }
    }
    let speed_kmh = vehicle.speed_m_s * 3.6;
    eprintln!("electric launch at 30 % accelerator: {speed_kmh:.1} km/h after 3 s");
    assert!(speed_kmh > 5.0, "{speed_kmh}");
}

#[test]
fn brake_pedal_recuperates() {
    let config = hybrid_config(0.5);
    let speed = output_speed_rad_s(60.0);
    let mut bed = spun_up(&config, speed);
    hold(&mut bed, speed, 0.3, 0.0, 4.0);
    let overrun = hold(&mut bed, speed, 0.0, 0.0, 3.0);
    let braking = hold(&mut bed, speed, 0.0, 0.5, 4.0);
    let overrun = &overrun[100..];
    let braking = &braking[100..];
    let shaft_overrun = mean(overrun, |o| o.shaft_torque_true_nm);
    let shaft_braking = mean(braking, |o| o.shaft_torque_true_nm);
    let emachine_overrun = mean(overrun, |o| o.telemetry.emachine_torque_nm);
    let emachine_braking = mean(braking, |o| o.telemetry.emachine_torque_nm);
    let soc_rise = braking.last().unwrap().telemetry.storage_soc - braking[0].telemetry.storage_soc;
    eprintln!(
        "60 km/h, gear {}: overrun shaft {shaft_overrun:.0} N·m (e-machine {emachine_overrun:.1}), brake 0.5 shaft {shaft_braking:.0} N·m (e-machine {emachine_braking:.1}), SOC +{soc_rise:.2e} in 3 s",
        braking[0].telemetry.gear
    );
    assert!(shaft_overrun < 0.0 && shaft_braking < shaft_overrun);
    // Half pedal adds half of regen_torque_at_full_brake_nm (800 N·m).
    assert!((emachine_braking - emachine_overrun + 400.0).abs() < 1.0);
    assert!(soc_rise > 0.0);
    assert!(braking.iter().all(|o| o.telemetry.storage_current_a < 0.0));
}

#[test]
fn load_point_shift_sustains_the_charge() {
    let speed = output_speed_rad_s(70.0);
    for (initial_soc, direction) in [(0.40, 1.0), (0.60, -1.0)] {
        let config = hybrid_config(initial_soc);
        let mut bed = spun_up(&config, speed);
        let cruise = hold(&mut bed, speed, 0.3, 0.0, 30.0);
        let early = cruise[200].telemetry.storage_soc;
        let late = cruise.last().unwrap().telemetry.storage_soc;
        let shaft = mean(&cruise[200..], |o| o.shaft_torque_true_nm);
        eprintln!(
            "cruise at 70 km/h from SOC {initial_soc}: SOC {early:.4} -> {late:.4} in 28 s, shaft {shaft:.0} N·m"
        );
        assert!(direction * (late - early) > 0.004, "toward the 0.5 target");
        assert!(shaft > 0.0);
    }
}

#[test]
fn full_accelerator_run_boosts_and_shifts_up() {
    let mut bed = Bed::new(&config(HYBRID)).unwrap();
    let mut vehicle = Vehicle::new(20_000.0);
    let mut torque = 0.0;
    let mut gears = vec![];
    let mut boost_j = 0.0;
    let mut status = 0;
    let mut first = None;
    let mut last = BedOutput::default();
    for step in 0..7000 {
        let accelerator = if step >= 100 { 1.0 } else { 0.0 };
        let input = vehicle.input(torque, accelerator, 0.0);
        last = bed.step(&input, LOOP_DT_S);
        assert_sane(&last);
        torque = last.shaft_torque_nm;
        let t = last.telemetry;
        first.get_or_insert(t.storage_soc);
        boost_j += t.emachine_torque_nm * t.emachine_speed_rad_s * LOOP_DT_S;
        if step >= 100 {
            status |= last.status;
        }
        if t.gear > 0 && gears.last() != Some(&t.gear) {
            gears.push(t.gear);
        }
    }
    let speed_kmh = vehicle.speed_m_s * 3.6;
    let soc_drop = first.unwrap_or_default() - last.telemetry.storage_soc;
    eprintln!(
        "hybrid full accelerator, 20 t: {speed_kmh:.1} km/h after 70 s, gears {gears:?}, e-machine work {:.1} MJ, SOC -{soc_drop:.3}",
        boost_j / 1e6
    );
    assert!(gears.windows(2).all(|pair| pair[1] > pair[0]), "{gears:?}");
    assert_eq!(gears.last(), Some(&12));
    assert!(speed_kmh > 88.0);
    assert!(boost_j > 1e6 && soc_drop > 0.0, "the e-machine boosts");
    assert_eq!(status, 0);
}

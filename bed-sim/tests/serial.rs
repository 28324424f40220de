//! The serial-hybrid bus against physics: rated power, the power balance of
//! the electric bus, the speed limit.

mod common;

use bed_sim::{Bed, BedOutput};
use common::{config, drive_substeps, output_speed_rad_s, Vehicle, SERIAL_BUS, SUBSTEP_S};

#[test]
fn rated_power_is_the_traction_motor_peak_through_the_gear() {
    let bed = Bed::new(&config(SERIAL_BUS)).unwrap();
    // 150 kW peak motor power · 0.97 gear (report 9.2.3: 145 kW).
    assert!(
        (bed.rated_power_w() - 145_500.0).abs() < 10.0,
        "{}",
        bed.rated_power_w()
    );
}

/// Integrals over a run of the bus in J (or km/h for the top speed).
#[derive(Debug, Default)]
struct Balance {
    /// ∫ V·I dt at the storage terminals.
    storage_j: f64,
    /// The generator's electric work: the engine's work less the genset's
    /// kinetic energy change, times the generator's efficiency.
    generator_j: f64,
    /// Positive and negative traction-motor shaft work.
    motor_positive_j: f64,
    motor_negative_j: f64,
    /// The engine's work.
    engine_j: f64,
    top_speed_kmh: f64,
}

/// Drives a bus built from `config` through a launch at full accelerator,
/// part load, coasting and braking (60 s), integrating from the telemetry
/// of each physics sub-step only.
fn balance(config: &bed_sim::BedConfig) -> Balance {
    let serial = config.powertrain.serial.clone().unwrap();
    let genset_inertia = config.powertrain.engine.inertia_kgm2 + serial.generator.inertia_kgm2;
    let generator_efficiency = serial.generator.efficiency.unwrap();
    let mut bed = Bed::new(config).unwrap();
    let profile = |t: f64| match t {
        t if t < 1.0 => (0.0, 0.0),
        t if t < 25.0 => (1.0, 0.0),
        t if t < 40.0 => (0.35, 0.0),
        t if t < 50.0 => (0.0, 0.0),
        _ => (0.0, 0.5),
    };
    let dt = SUBSTEP_S;
    let mut last: Option<BedOutput> = None;
    let mut b = Balance::default();
    let mut vehicle = Vehicle::new(10_240.0);
    drive_substeps(&mut bed, &mut vehicle, 600_000, profile, |output| {
        let t = output.telemetry;
        if let Some(previous) = last {
            let p = previous.telemetry;
            b.storage_j += t.storage_voltage_v * t.storage_current_a * dt;
            let engine_j = t.engine_torque_nm * p.engine_speed_rad_s * dt;
            let kinetic_j = 0.5
                * genset_inertia
                * (t.engine_speed_rad_s.powi(2) - p.engine_speed_rad_s.powi(2));
            let mechanical_j = engine_j - kinetic_j;
            b.generator_j += if mechanical_j >= 0.0 {
                mechanical_j * generator_efficiency
            } else {
                mechanical_j / generator_efficiency
            };
            b.engine_j += engine_j;
            let shaft_j = t.emachine_torque_nm * t.emachine_speed_rad_s * dt;
            if shaft_j > 0.0 {
                b.motor_positive_j += shaft_j;
            } else {
                b.motor_negative_j -= shaft_j;
            }
        }
        b.top_speed_kmh = b
            .top_speed_kmh
            .max(output.dyno_speed_rad_s / output_speed_rad_s(1.0));
        last = Some(*output);
    });
    eprintln!(
        "60 s: storage {:.0} kJ + genset {:.0} kJ = bus {:.0} kJ; motor shaft +{:.0}/−{:.0} kJ; engine {:.0} kJ; top {:.1} km/h",
        b.storage_j / 1e3,
        b.generator_j / 1e3,
        (b.storage_j + b.generator_j) / 1e3,
        b.motor_positive_j / 1e3,
        b.motor_negative_j / 1e3,
        b.engine_j / 1e3,
        b.top_speed_kmh,
    );
    assert!(
        b.generator_j > 1e6 && b.motor_positive_j > 2e6 && b.motor_negative_j > 2e5,
        "the profile must load the genset and the motor both ways"
    );
    b
}

#[test]
fn genset_and_storage_power_the_traction_motor_exactly_with_its_losses() {
    // A constant motor efficiency, so that the motor's electric power is
    // known from its shaft power: P_el = P/η motoring, P·η generating.
    let mut config = config(SERIAL_BUS);
    let serial = config.powertrain.serial.as_mut().unwrap();
    serial.traction_motor.efficiency = Some(0.93);
    serial.traction_motor.efficiency_map = None;
    let b = balance(&config);
    let motor_electric_j = b.motor_positive_j / 0.93 - b.motor_negative_j * 0.93;
    let bus_j = b.storage_j + b.generator_j;
    let throughput_j = b.motor_positive_j + b.motor_negative_j;
    let residual_j = bus_j - motor_electric_j;
    eprintln!(
        "bus {:.1} kJ vs motor electric {:.1} kJ: residual {residual_j:.1} J of {:.0} kJ throughput",
        bus_j / 1e3,
        motor_electric_j / 1e3,
        throughput_j / 1e3
    );
    assert!(residual_j.abs() < 1e-5 * throughput_j, "{residual_j} J");
    // The genset's electric work is the engine's less the generator's 6 %.
    assert!((b.generator_j / b.engine_j - 0.94).abs() < 0.01);
    // The speed limiter holds the bus below 64 km/h (report 9.2.3).
    assert!(
        b.top_speed_kmh < 64.0 && b.top_speed_kmh > 62.0,
        "{}",
        b.top_speed_kmh
    );
}

#[test]
fn the_efficiency_map_loses_what_the_map_says() {
    // The shipped map: 0.86 … 0.95 where the motor works hard, poorer at
    // low speed and torque.
    let b = balance(&config(SERIAL_BUS));
    let losses_j = b.storage_j + b.generator_j - (b.motor_positive_j - b.motor_negative_j);
    let throughput_j = b.motor_positive_j + b.motor_negative_j;
    let share = losses_j / throughput_j;
    eprintln!(
        "map: motor losses {:.0} kJ = {:.1} % of the throughput",
        losses_j / 1e3,
        100.0 * share
    );
    assert!(share > 0.05 && share < 0.14, "{share}");
}

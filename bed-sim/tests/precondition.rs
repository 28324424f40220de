//! The procedures' preconditioning commands on the shipped configurations: the storage brought
//! to a SOC by the lab's cycler, the engine soaked and warmed up; a cold start differs from a
//! hot one.

mod common;

use bed_sim::{Bed, BedInput, PreconditionCommand, PreconditionStatus};
use common::{bed, Vehicle, CONVENTIONAL, HYBRID_TRUCK, SERIAL_BUS};

/// Steps the bed in neutral at standstill (loop steps of 10 ms) until the command is done or
/// `limit_s` has passed; returns the time it took and the terminal energy drawn (J).
fn stand_until_done(bed: &mut Bed, limit_s: f64) -> (f64, f64) {
    let (mut time_s, mut terminal_j) = (0.0, 0.0);
    while bed.precondition_status() == PreconditionStatus::Running && time_s < limit_s {
        let output = bed.step(&BedInput::default(), 0.01);
        let t = output.telemetry;
        terminal_j += t.storage_voltage_v * t.storage_current_a * 0.01;
        time_s += 0.01;
    }
    (time_s, terminal_j)
}

#[test]
fn soc_precondition_charges_and_discharges_to_the_target_in_virtual_time() {
    // The serial bus ships with its store full (its charge-balanced start); the cycler is
    // tested from the middle of its window, 580 V.
    let serial_mid = SERIAL_BUS.replace("initial_voltage_v = 750.0", "initial_voltage_v = 580.0");
    assert_ne!(serial_mid, SERIAL_BUS);
    for text in [HYBRID_TRUCK, serial_mid.as_str()] {
        let mut bed = bed(text);
        let start = bed.output().telemetry;
        let target = start.storage_soc + 0.1;
        bed.precondition(PreconditionCommand::Soc {
            target,
            power_w: 20_000.0,
        })
        .unwrap();
        assert_eq!(bed.precondition_status(), PreconditionStatus::Running);
        let (time_s, terminal_j) = stand_until_done(&mut bed, 3600.0);
        let end = bed.output().telemetry;
        assert_eq!(bed.precondition_status(), PreconditionStatus::Done);
        assert!(
            (end.storage_soc - target).abs() < 0.001,
            "{}",
            end.storage_soc
        );
        // The stored energy rose by what the cycler fed in, less the storage's losses; at
        // 20 kW the time is at least the energy over the power.
        let stored_j = end.storage_energy_j - start.storage_energy_j;
        let fed_j = -terminal_j;
        eprintln!(
            "SOC {:.3} -> {:.4} in {time_s:.0} s: fed {:.1} kJ, stored {:.1} kJ",
            start.storage_soc,
            end.storage_soc,
            fed_j / 1e3,
            stored_j / 1e3
        );
        assert!(stored_j > 0.0 && stored_j < fed_j && stored_j > 0.9 * fed_j);
        assert!(time_s >= fed_j / 20_000.0);
        // And back down.
        bed.precondition(PreconditionCommand::Soc {
            target: start.storage_soc,
            power_w: 20_000.0,
        })
        .unwrap();
        stand_until_done(&mut bed, 3600.0);
        assert_eq!(bed.precondition_status(), PreconditionStatus::Done);
        assert!((bed.output().telemetry.storage_soc - start.storage_soc).abs() < 0.001);
    }
}

#[test]
fn preconditioning_refuses_what_the_powertrain_cannot_do() {
    let mut conventional = bed(CONVENTIONAL);
    let error = conventional
        .precondition(PreconditionCommand::Soc {
            target: 0.5,
            power_w: 1e4,
        })
        .unwrap_err();
    assert!(error.to_string().contains("no storage"), "{error}");
    let error = conventional
        .precondition(PreconditionCommand::WarmUp)
        .unwrap_err();
    assert!(error.to_string().contains("no thermal state"), "{error}");
    let mut truck = bed(HYBRID_TRUCK);
    let error = truck
        .precondition(PreconditionCommand::Soc {
            target: 0.95,
            power_w: 1e4,
        })
        .unwrap_err();
    assert!(error.to_string().contains("window"), "{error}");
    assert_eq!(truck.precondition_status(), PreconditionStatus::Idle);
    // Moving: no soak.
    let mut vehicle = Vehicle::new(8_880.0);
    let mut torque = 0.0;
    for _ in 0..500 {
        let input = vehicle.input(torque, 0.5, 0.0);
        torque = truck.step(&input, 0.01).shaft_torque_nm;
    }
    let error = truck
        .precondition(PreconditionCommand::Soak { duration_s: 3600.0 })
        .unwrap_err();
    assert!(error.to_string().contains("standstill"), "{error}");
}

/// Speed in km/h after 20 s at full accelerator from rest, and the engine's coolant temperature.
fn launch(bed: &mut Bed) -> f64 {
    let mut vehicle = Vehicle::new(8_880.0);
    let mut torque = 0.0;
    for _ in 0..2000 {
        let input = vehicle.input(torque, 1.0, 0.0);
        torque = bed.step(&input, 0.01).shaft_torque_nm;
    }
    vehicle.speed_m_s * 3.6
}

#[test]
fn a_soaked_engine_starts_cold_and_a_warm_up_makes_it_hot_again() {
    let mut hot = bed(HYBRID_TRUCK);
    let mut cold = bed(HYBRID_TRUCK);
    let coolant = |bed: &Bed| bed.conditions().coolant_temperature_degc.unwrap();
    let aftertreatment = |bed: &Bed| bed.conditions().aftertreatment_temperature_degc.unwrap();
    assert_eq!(coolant(&cold), 88.0);
    cold.precondition(PreconditionCommand::Soak {
        duration_s: 12.0 * 3600.0,
    })
    .unwrap();
    assert_eq!(cold.precondition_status(), PreconditionStatus::Done);
    // 12 h with τ = 3 h (coolant) and 40 min (after-treatment) toward 23 °C.
    let expected = 23.0 + 65.0 * (-4.0f64).exp();
    assert!(
        (coolant(&cold) - expected).abs() < 1e-9,
        "{}",
        coolant(&cold)
    );
    assert!((aftertreatment(&cold) - 23.0).abs() < 1e-3);
    let (hot_kmh, cold_kmh) = (launch(&mut hot), launch(&mut cold));
    let (hot_fuel, cold_fuel) = (
        hot.conditions().fuel_mass_g.unwrap(),
        cold.conditions().fuel_mass_g.unwrap(),
    );
    eprintln!(
        "20 s at full accelerator: hot {hot_kmh:.2} km/h, {hot_fuel:.0} g; cold {cold_kmh:.2} km/h, {cold_fuel:.0} g, coolant {:.1} °C, after-treatment {:.0} °C",
        coolant(&cold),
        aftertreatment(&cold)
    );
    // Cold: more friction, the full load limited: slower.
    assert!(cold_kmh < hot_kmh - 0.5, "{cold_kmh} vs {hot_kmh}");
    let mut warmed = bed(HYBRID_TRUCK);
    warmed
        .precondition(PreconditionCommand::Soak {
            duration_s: 12.0 * 3600.0,
        })
        .unwrap();
    warmed.precondition(PreconditionCommand::WarmUp).unwrap();
    assert_eq!(coolant(&warmed), 88.0);
    let warmed_kmh = launch(&mut warmed);
    assert!(
        (warmed_kmh - hot_kmh).abs() < 0.3,
        "{warmed_kmh} vs {hot_kmh}"
    );
}

//! The pure core in closed loop with an ideal powertrain over the whole embedded cycle:
//! driver quality, the tolerance envelope and the chassis energy balance.

use ptbd_config::catalog::{self, Purpose};
use ptbd_core::chassis::Drivetrain;
use ptbd_core::controller::Controller;
use ptbd_core::driver::{Driver, DriverConfig, PidParams, ReplayDriver};
use ptbd_core::evaluation::Tolerance;
use ptbd_core::ideal;
use ptbd_core::vehicle::GenericVehicle;

struct Run {
    controller: Controller,
    shaft_work_j: f64,
    road_load_check_j: f64,
}

fn run(rated_power_kw: f64, driver: DriverConfig, dt_s: f64) -> Run {
    let schedule = catalog::resolve("cwtvc", rated_power_kw, Purpose::Drive)
        .unwrap()
        .schedule;
    let vehicle = GenericVehicle::from_rated_power_kw(rated_power_kw).unwrap();
    let drivetrain = Drivetrain::default();
    let mut c = Controller::new(
        schedule,
        vehicle,
        drivetrain,
        &driver,
        Tolerance::default(),
        dt_s,
    )
    .unwrap();
    let model = Controller::vehicle_model(&vehicle, c.chassis());
    let (mut shaft_work_j, mut road_load_check_j) = (0.0, 0.0);
    while !c.finished() {
        let cmd = c.command();
        let v0 = c.chassis().speed_mps();
        let torque = ideal::shaft_torque_nm(&model, &drivetrain, cmd.pedals, v0);
        let rec = c.advance(torque);
        let v1 = rec.chassis.speed_mps;
        // Independent integrals: shaft power T·ω by the trapezoid; road load on the mean speed.
        let k = drivetrain.shaft_per_vehicle();
        shaft_work_j += torque * 0.5 * (v0 + v1) * k * dt_s;
        let g = rec.command.time_s;
        let grade = c.schedule().target(g).gradient_percent;
        road_load_check_j += vehicle.road_load_n(0.5 * (v0 + v1), grade) * 0.5 * (v0 + v1) * dt_s;
    }
    Run {
        controller: c,
        shaft_work_j,
        road_load_check_j,
    }
}

#[test]
fn look_ahead_driver_holds_the_tolerance_over_the_whole_cycle() {
    for p in [100.0, 200.0, 400.0] {
        let r = run(p, DriverConfig::default(), 0.01);
        let e = r.controller.evaluation();
        let violations = e.violations();
        assert!(violations.is_empty(), "{p} kW: {violations:?}");
        let fit = e.speed_regression().unwrap();
        assert!(fit.r2 > 0.999, "{p} kW: R² {}", fit.r2);
        let a = r.controller.pedal_activity();
        eprintln!(
            "{p} kW look-ahead: max deviation {:.3} km/h, excused {:.1} s, R² {:.5}, pedal travel acc {:.1} brake {:.1}, reversals {}",
            e.max_deviation_mps() * 3.6,
            e.excused_s(),
            fit.r2,
            a.accelerator_travel,
            a.brake_travel,
            a.reversals
        );
    }
}

#[test]
fn look_ahead_pedals_are_calmer_than_a_plain_pid() {
    let la = run(200.0, DriverConfig::default(), 0.01);
    let pid = run(200.0, DriverConfig::Pid(PidParams::default()), 0.01);
    let (a, b) = (
        la.controller.pedal_activity(),
        pid.controller.pedal_activity(),
    );
    eprintln!(
        "pedal travel look-ahead {:.1} vs PID {:.1} (ratio {:.3}); reversals {} vs {}; max deviation {:.3} vs {:.3} km/h",
        a.total_travel(),
        b.total_travel(),
        a.total_travel() / b.total_travel(),
        a.reversals,
        b.reversals,
        la.controller.evaluation().max_deviation_mps() * 3.6,
        pid.controller.evaluation().max_deviation_mps() * 3.6,
    );
    assert!(a.total_travel() < 0.75 * b.total_travel());
    assert!(a.reversals < b.reversals);
    let (dev_la, dev_pid) = (
        la.controller.evaluation().max_deviation_mps(),
        pid.controller.evaluation().max_deviation_mps(),
    );
    assert!(
        dev_la < dev_pid,
        "calmer must not mean sloppier: {dev_la} vs {dev_pid} m/s"
    );
}

#[test]
fn energy_balance_closes_over_the_cycle() {
    let r = run(200.0, DriverConfig::default(), 0.01);
    let c = &r.controller;
    let l = c.chassis().ledger();
    // Wheel work = shaft work x final-drive efficiency (ideal powertrain only drives).
    let eta = Drivetrain::default().final_drive_efficiency;
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    assert!(
        rel(l.wheel_j, r.shaft_work_j * eta) < 1e-3,
        "{} vs {}",
        l.wheel_j,
        r.shaft_work_j * eta
    );
    assert!(
        rel(l.road_load_j, r.road_load_check_j) < 1e-3,
        "{} vs {}",
        l.road_load_j,
        r.road_load_check_j
    );
    // Wheel work = road load + brake + kinetic energy left, to 0.1 % of the wheel work.
    let balance = l.wheel_j - l.road_load_j - l.friction_brake_j - c.chassis().kinetic_energy_j();
    assert!(
        balance.abs() < 1e-3 * l.wheel_j,
        "balance {balance} J of {} J",
        l.wheel_j
    );
    // The run's positive wheel-hub work is the ledger's (the ideal powertrain never recuperates).
    assert!(rel(c.evaluation().wheel_hub_positive_j(), l.wheel_j) < 1e-9);
}

#[test]
fn replayed_pedals_reproduce_the_run() {
    // Record the look-ahead driver's pedals, replay them against the same plant: the vehicle
    // must follow the identical trajectory (the core is deterministic, the replay exact at the
    // recorded step times).
    let schedule = catalog::resolve("cwtvc", 200.0, Purpose::Drive)
        .unwrap()
        .schedule;
    let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
    let drivetrain = Drivetrain::default();
    let new = || {
        Controller::new(
            schedule.clone(),
            vehicle,
            drivetrain,
            &DriverConfig::default(),
            Tolerance::default(),
            0.01,
        )
        .unwrap()
    };
    let mut recorded = new();
    let model = Controller::vehicle_model(&vehicle, recorded.chassis());
    let mut csv = String::from("time_s,accelerator,brake\n");
    let mut speeds = Vec::new();
    while !recorded.finished() {
        let cmd = recorded.command();
        csv.push_str(&format!(
            "{:?},{:?},{:?}\n",
            cmd.time_s, cmd.pedals.accelerator, cmd.pedals.brake
        ));
        let torque = ideal::shaft_torque_nm(
            &model,
            &drivetrain,
            cmd.pedals,
            recorded.chassis().speed_mps(),
        );
        speeds.push(recorded.advance(torque).chassis.speed_mps);
    }
    let mut replayed = new();
    replayed.set_driver(Driver::Replay(
        ReplayDriver::parse(&csv, "recorded").unwrap(),
    ));
    for &want in &speeds {
        let cmd = replayed.command();
        let torque = ideal::shaft_torque_nm(
            &model,
            &drivetrain,
            cmd.pedals,
            replayed.chassis().speed_mps(),
        );
        assert_eq!(replayed.advance(torque).chassis.speed_mps, want);
    }
    assert!(replayed.finished());
    assert_eq!(
        replayed.evaluation().wheel_hub_positive_j(),
        recorded.evaluation().wheel_hub_positive_j()
    );
}

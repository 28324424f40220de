//! Shared parts of the integration tests: the shipped bed configurations, the C-WTVC
//! controller the tests drive, its recording metadata, and [`pair`], the harness that runs
//! both real-time tick state machines over a simulated link on a mock clock; [`lockstep_pair`],
//! the lock-step bed's state machine against simulated daemons, alike; [`clock`], their mock
//! clock; [`runs`], the short runs of the fault-injection tests.

pub mod clock;
pub mod lockstep_pair;
pub mod pair;
pub mod runs;

use bed_sim::{Bed, BedConfig};
use ptbd_config::catalog::{self, Purpose};
use ptbd_core::chassis::Drivetrain;
use ptbd_core::controller::Controller;
use ptbd_core::driver::DriverConfig;
use ptbd_core::evaluation::Tolerance;
use ptbd_core::schedule::Schedule;
use ptbd_core::vehicle::GenericVehicle;
use ptbd_record::RunMeta;

/// The shipped conventional bed.
pub const CONVENTIONAL: &str = include_str!("../../configs/bed-sim/conventional.toml");
/// The shipped parallel-hybrid bed.
pub const HYBRID: &str = include_str!("../../configs/bed-sim/parallel-hybrid.toml");

/// The shipped 130 kW parallel-hybrid truck (report 9.2.2).
pub const HYBRID_TRUCK: &str = include_str!("../../configs/bed-sim/parallel-hybrid-truck.toml");
/// The shipped 193 kW parallel-hybrid bus (report 9.2.1).
pub const HYBRID_BUS: &str = include_str!("../../configs/bed-sim/parallel-hybrid-bus.toml");
/// The shipped 145 kW serial-hybrid bus limited to 64 km/h (report 9.2.3).
pub const SERIAL_BUS: &str = include_str!("../../configs/bed-sim/serial-hybrid-bus.toml");

/// A shipped bed configuration, parsed.
pub fn bed_config(text: &str) -> BedConfig {
    BedConfig::from_toml_str(text).expect("shipped configuration")
}

/// The rated power of a bed configuration, kW.
pub fn rated_power_kw(config: &BedConfig) -> f64 {
    Bed::new(config)
        .expect("shipped configuration")
        .rated_power_w()
        / 1e3
}

/// The C-WTVC with Minicycle gradients for `rated_power_kw`, up to `until_s` if given.
pub fn cwtvc(rated_power_kw: f64, until_s: Option<f64>) -> Schedule {
    let full = catalog::resolve("cwtvc", rated_power_kw, Purpose::Drive)
        .expect("embedded schedule")
        .schedule;
    let Some(until_s) = until_s else {
        return full;
    };
    let (mut t, mut v, mut g) = (vec![], vec![], vec![]);
    for (time_s, speed_mps, gradient_percent) in full.points().filter(|p| p.0 <= until_s) {
        t.push(time_s);
        v.push(speed_mps);
        g.push(gradient_percent);
    }
    Schedule::new(full.name(), t, v, g).expect("a part of a valid schedule")
}

/// The controller the tests drive: `schedule` with the generic vehicle of `rated_power_kw`,
/// the default drivetrain, driver and tolerance, step `dt_s`.
pub fn controller(schedule: Schedule, rated_power_kw: f64, dt_s: f64) -> Controller {
    Controller::new(
        schedule,
        GenericVehicle::from_rated_power_kw(rated_power_kw).expect("valid rated power"),
        Drivetrain::default(),
        &DriverConfig::default(),
        Tolerance::default(),
        dt_s,
    )
    .expect("valid controller")
}

/// Runs `controller` to its end against `link` in virtual time (lock-step: the daemon's
/// runner and `LoopCore`, default loop options, no recording), as `mode` on bed `bed`.
pub fn run_lockstep(
    controller: &mut Controller,
    link: &mut dyn ptbd::link::BedLink,
    mode: &str,
    bed: &str,
) -> ptbd_report::summary::Summary {
    let info = ptbd_record::RunInfo {
        mode: mode.into(),
        bed: bed.into(),
        rate_hz: 1.0 / controller.dt_s(),
        run_id: ptbd::runner::new_run_id(),
    };
    let stop = ptbd::stop::StopFlags::default();
    ptbd::runner::run(
        controller,
        link,
        &info,
        &ptbd_core::realtime::RealtimeOptions::default(),
        &stop,
        None,
        |_| {},
    )
    .expect("the run ends")
}

/// The recording metadata of a run of [`controller`] (replayable).
pub fn run_meta(controller: &Controller, mode: &str, bed: &str) -> RunMeta {
    RunMeta {
        schedule: controller.schedule().name().to_owned(),
        rate_hz: 1.0 / controller.dt_s(),
        rated_power_kw: controller.vehicle().rated_power_kw,
        dt_s: controller.dt_s(),
        tolerance: Tolerance::default(),
        bed: bed.into(),
        mode: mode.into(),
        version: "test".into(),
        config: String::new(),
        drivetrain: Some(Drivetrain::default()),
        driver: Some(DriverConfig::default()),
        run_id: ptbd::runner::new_run_id(),
        certification: None,
        not_for_certification: None,
        config_sha256: None,
        schedule_sha256: None,
    }
}

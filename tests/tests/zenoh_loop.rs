//! The Annex 10 loop end to end: the ptbd controller against bed-sim over real Zenoh sessions
//! on 127.0.0.1 (each test on its own port, multicast scouting off), lock-step, the full
//! 1800 s embedded schedule, for the conventional and the parallel-hybrid bed.

use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use ptbd::catalog::{self, Purpose};
use ptbd::chassis::Drivetrain;
use ptbd::controller::Controller;
use ptbd::driver::DriverConfig;
use ptbd::evaluation::Tolerance;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::runner::{self, RunInfo};
use ptbd::summary::Summary;
use ptbd::vehicle::GenericVehicle;

const CONVENTIONAL: &str = include_str!("../../configs/bed-sim/conventional.toml");
const HYBRID: &str = include_str!("../../configs/bed-sim/parallel-hybrid.toml");

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Runs the embedded default schedule at 100 Hz against a bed-sim node on its own session.
fn run_over_zenoh(bed_toml: &'static str) -> Summary {
    let bed_config = bed_sim::BedConfig::from_toml_str(bed_toml).unwrap();
    let rated_power_kw = bed_sim::Bed::new(&bed_config).unwrap().rated_power_w() / 1e3;
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let daemon = bed_sim::net::open(std::slice::from_ref(&endpoint), &[]).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let bed = {
        let stop = stop.clone();
        let endpoint = endpoint.clone();
        std::thread::spawn(move || {
            let session = bed_sim::net::open(&[], &[endpoint]).unwrap();
            bed_sim::node::serve_lockstep(
                &session,
                "it",
                bed_sim::Bed::new(&bed_config).unwrap(),
                &stop,
            )
            .unwrap()
        })
    };
    let schedule = catalog::resolve("cwtvc", rated_power_kw, Purpose::Drive)
        .unwrap()
        .schedule;
    let vehicle = GenericVehicle::from_rated_power_kw(rated_power_kw).unwrap();
    let mut controller = Controller::new(
        schedule,
        vehicle,
        Drivetrain::default(),
        &DriverConfig::default(),
        Tolerance::default(),
        0.01,
    )
    .unwrap();
    let mut link = ZenohLockstep::connect(&daemon, "it", Duration::from_secs(10)).unwrap();
    let info = RunInfo {
        mode: "lockstep".into(),
        bed: "it".into(),
        rate_hz: 100.0,
    };
    let summary = runner::run(&mut controller, &mut link, &info, None, |_| {}).unwrap();
    stop.store(true, Ordering::Relaxed);
    let stats = bed.join().unwrap();
    assert_eq!(stats.steps, summary.steps);
    summary
}

fn check_valid(s: &Summary) {
    eprintln!("{s}");
    assert_eq!(s.steps, 180_000);
    assert!(
        s.tolerance_violations == 0,
        "violations: {:?}",
        s.violations
    );
    assert!(s.speed_r2 >= 0.99, "R² {}", s.speed_r2);
    assert!(
        (s.work_ratio - 1.0).abs() < 0.03,
        "system work {} vs reference {}",
        s.system_work_kwh,
        s.reference_work_kwh
    );
    assert_eq!(s.rejected_messages, 0);
}

#[test]
fn conventional_bed_over_zenoh_is_a_valid_test() {
    check_valid(&run_over_zenoh(CONVENTIONAL));
}

#[test]
fn hybrid_bed_over_zenoh_is_valid_and_bit_identical_when_repeated() {
    let a = run_over_zenoh(HYBRID);
    check_valid(&a);
    assert!(
        a.storage_energy_change_kwh.is_some(),
        "hybrid reports its storage"
    );
    let b = run_over_zenoh(HYBRID);
    let strip = |s: &Summary| Summary {
        wall_time_s: 0.0,
        real_time_factor: 0.0,
        ..s.clone()
    };
    assert_eq!(strip(&a), strip(&b));
}

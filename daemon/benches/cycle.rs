//! The in-process full cycle: the C-WTVC at 100 Hz through `runner::run` against the shipped
//! parallel-hybrid and conventional beds linked in (no recording), with the exact physics and
//! with the 10 kHz reference, side by side. The time of one iteration is the wall time of a
//! 1800 s cycle: 1800 s divided by it is the real-time factor.

use bed_sim::config::Physics;
use bed_sim::{Bed, BedConfig};
use criterion::{criterion_group, criterion_main, Criterion};
use ptbd::link::inproc::InProcess;
use ptbd::runner;
use ptbd_config::catalog::{self, Purpose};
use ptbd_core::chassis::Drivetrain;
use ptbd_core::controller::Controller;
use ptbd_core::driver::DriverConfig;
use ptbd_core::evaluation::Tolerance;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_core::vehicle::GenericVehicle;
use ptbd_record::RunInfo;

const BEDS: [(&str, &str); 2] = [
    (
        "conventional",
        include_str!("../../configs/bed-sim/conventional.toml"),
    ),
    (
        "parallel hybrid",
        include_str!("../../configs/bed-sim/parallel-hybrid.toml"),
    ),
];

/// The C-WTVC controller at 100 Hz for the bed's rated power.
fn controller(bed: &Bed) -> Controller {
    let rated_power_kw = bed.rated_power_w() / 1e3;
    let schedule = catalog::resolve("cwtvc", rated_power_kw, Purpose::Drive)
        .unwrap()
        .schedule;
    Controller::new(
        schedule,
        GenericVehicle::from_rated_power_kw(rated_power_kw).unwrap(),
        Drivetrain::default(),
        &DriverConfig::default(),
        Tolerance::default(),
        0.01,
    )
    .unwrap()
}

fn full_cycle(config: &BedConfig) {
    let bed = Bed::new(config).unwrap();
    let mut controller = controller(&bed);
    let info = RunInfo {
        mode: "inproc".into(),
        bed: "bench".into(),
        rate_hz: 100.0,
        run_id: 1,
    };
    let summary = runner::run(
        &mut controller,
        &mut InProcess::new(bed),
        &info,
        &RealtimeOptions::default(),
        &ptbd::stop::StopFlags::default(),
        None,
        |_| {},
    )
    .unwrap();
    assert!(summary.completed);
}

fn cycle(c: &mut Criterion) {
    let mut group = c.benchmark_group("in-process full cycle (C-WTVC, 100 Hz)");
    group.sample_size(10);
    for (name, text) in BEDS {
        for (physics_name, physics) in
            [("exact", Physics::Exact), ("reference", Physics::Reference)]
        {
            let mut config = BedConfig::from_toml_str(text).unwrap();
            config.physics = physics;
            group.bench_function(format!("{name}, {physics_name}"), |b| {
                b.iter(|| full_cycle(&config))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, cycle);
criterion_main!(benches);

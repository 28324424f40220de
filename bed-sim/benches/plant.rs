//! One plant step (10 ms, the 100 Hz loop's) of the shipped conventional bed cruising in gear
//! and while it shifts, with the exact physics and with the 10 kHz reference, side by side.

use bed_sim::config::Physics;
use bed_sim::{Bed, BedConfig, BedInput};
use criterion::{criterion_group, criterion_main, Criterion};

const CONVENTIONAL: &str = include_str!("../../configs/bed-sim/conventional.toml");
const DT_S: f64 = 0.01;

/// A bed with `physics` after 20 s at a constant set-point, in top gear, locked.
fn cruising(physics: Physics) -> (Bed, BedInput) {
    let mut config = BedConfig::from_toml_str(CONVENTIONAL).unwrap();
    config.physics = physics;
    let mut bed = Bed::new(&config).unwrap();
    let input = BedInput {
        setpoint_speed_rad_s: 150.0,
        accelerator: 0.3,
        drive: true,
        ..BedInput::default()
    };
    for _ in 0..2000 {
        bed.step(&input, DT_S);
    }
    assert_eq!(bed.output().telemetry.gear, 12, "in top gear");
    (bed, input)
}

fn plant_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("plant step (10 ms, conventional)");
    for (name, physics) in [("exact", Physics::Exact), ("reference", Physics::Reference)] {
        let (mut bed, input) = cruising(physics);
        group.bench_function(format!("{name}, cruising in gear"), |b| {
            b.iter(|| std::hint::black_box(bed.step(&input, DT_S)))
        });
        // Set-points sweeping 60..150 rad/s at ±50 rad/s²: shifts down and up all the time.
        let (mut bed, mut input) = cruising(physics);
        let mut acceleration: f64 = -50.0;
        group.bench_function(format!("{name}, sweeping through the gears"), |b| {
            b.iter(|| {
                if input.setpoint_speed_rad_s < 60.0 || input.setpoint_speed_rad_s > 150.0 {
                    acceleration = -acceleration;
                }
                input.setpoint_acceleration_rad_s2 = acceleration;
                input.setpoint_speed_rad_s += acceleration * DT_S;
                std::hint::black_box(bed.step(&input, DT_S))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, plant_step);
criterion_main!(benches);

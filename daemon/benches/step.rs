//! One control step of the pure core: driver + chassis + evaluation with an ideal powertrain.

use criterion::{criterion_group, criterion_main, Criterion};
use ptbd::catalog::{self, Purpose};
use ptbd::chassis::Drivetrain;
use ptbd::controller::Controller;
use ptbd::driver::DriverConfig;
use ptbd::evaluation::Tolerance;
use ptbd::ideal;
use ptbd::vehicle::GenericVehicle;

fn step(c: &mut Criterion) {
    let schedule = catalog::resolve("cwtvc", 200.0, Purpose::Drive)
        .unwrap()
        .schedule;
    let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
    let drivetrain = Drivetrain::default();
    let fresh = Controller::new(
        schedule,
        vehicle,
        drivetrain,
        &DriverConfig::default(),
        Tolerance::default(),
        0.001,
    )
    .unwrap();
    let model = Controller::vehicle_model(&vehicle, fresh.chassis());
    let mut ctl = fresh.clone();
    c.bench_function("controller step (driver + chassis + evaluation)", |b| {
        b.iter(|| {
            if ctl.finished() {
                ctl = fresh.clone();
            }
            let cmd = ctl.command();
            let torque =
                ideal::shaft_torque_nm(&model, &drivetrain, cmd.pedals, ctl.chassis().speed_mps());
            std::hint::black_box(ctl.advance(torque));
        })
    });
}

criterion_group!(benches, step);
criterion_main!(benches);

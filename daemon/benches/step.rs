//! One control step of the pure core: driver + chassis + evaluation with an ideal powertrain.

use criterion::{criterion_group, criterion_main, Criterion};
use ptbd_config::catalog::{self, Purpose};
use ptbd_core::chassis::Drivetrain;
use ptbd_core::controller::Controller;
use ptbd_core::driver::{DriverConfig, VehicleModel};
use ptbd_core::evaluation::Tolerance;
use ptbd_core::ideal;
use ptbd_core::vehicle::GenericVehicle;

/// A controller at 1 kHz on the C-WTVC at 200 kW, and the ideal powertrain's vehicle model.
fn controller() -> (Controller, VehicleModel, Drivetrain) {
    let schedule = catalog::resolve("cwtvc", 200.0, Purpose::Drive)
        .unwrap()
        .schedule;
    let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
    let drivetrain = Drivetrain::default();
    let ctl = Controller::new(
        schedule,
        vehicle,
        drivetrain,
        &DriverConfig::default(),
        Tolerance::default(),
        0.001,
    )
    .unwrap();
    let model = Controller::vehicle_model(&vehicle, ctl.chassis());
    (ctl, model, drivetrain)
}

fn step(c: &mut Criterion) {
    let (fresh, model, drivetrain) = controller();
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

/// Recorder throughput: 100 000 step records through the queue into a finished MCAP file.
fn recorder(c: &mut Criterion) {
    use ptbd_core::realtime::stats::TickTiming;
    use ptbd_record::{Event, Recorder, RunMeta, StepRow};
    let (mut ctl, model, drivetrain) = controller();
    let schedule = ctl.schedule().clone();
    let rows: Vec<StepRow> = (0..100_000)
        .map(|_| {
            let cmd = ctl.command();
            let torque =
                ideal::shaft_torque_nm(&model, &drivetrain, cmd.pedals, ctl.chassis().speed_mps());
            StepRow::new(&ctl.advance(torque), 0.001)
        })
        .collect();
    let path = std::env::temp_dir().join(format!("ptbd-bench-{}.mcap", std::process::id()));
    let mut group = c.benchmark_group("recorder");
    group.sample_size(10);
    group.throughput(criterion::Throughput::Elements(rows.len() as u64));
    // What a real-time run records per tick: its step and its timing, telemetry at 100 Hz.
    let telemetry = |i: usize| ptb_protocol::PowertrainTelemetry {
        header: ptb_protocol::Header::new(i as u64, 0),
        bed_time_s: i as f64 * 0.001,
        present: ptb_protocol::present::STORAGE
            | ptb_protocol::present::ENGINE
            | ptb_protocol::present::EMACHINE
            | ptb_protocol::present::GEAR,
        storage_soc: 0.5,
        storage_voltage_v: 600.0,
        storage_current_a: 10.0,
        storage_energy_j: 5e7,
        engine_speed_rad_s: 150.0,
        engine_torque_nm: 500.0,
        emachine_speed_rad_s: 150.0,
        emachine_torque_nm: 100.0,
        gear: 4,
        shifting: false,
        run_id: 0,
    };
    let send = |sink: &ptbd_record::RecordSink, event: Event| {
        // As fast as the writer takes them (a real-time producer would drop instead).
        while !sink.try_send(event.clone()) {
            std::thread::yield_now();
        }
    };
    group.bench_function(
        "100k real-time ticks to MCAP (step + timing, telemetry at 100 Hz)",
        |b| {
            b.iter(|| {
                let meta = RunMeta {
                    schedule: "bench".into(),
                    rate_hz: 1000.0,
                    rated_power_kw: 200.0,
                    dt_s: 0.001,
                    tolerance: Tolerance::default(),
                    bed: "bench".into(),
                    mode: "bench".into(),
                    version: "bench".into(),
                    config: String::new(),
                    drivetrain: None,
                    driver: None,
                    run_id: 0,
                    certification: None,
                    not_for_certification: None,
                    config_sha256: None,
                    schedule_sha256: None,
                };
                let recorder = Recorder::start(&path, meta, schedule.clone());
                let sink = recorder.sink().unwrap();
                for (i, &row) in rows.iter().enumerate() {
                    send(&sink, Event::Step(row));
                    send(
                        &sink,
                        Event::Timing(TickTiming {
                            tick: i as u64,
                            time_ns: i as u64 * 1_000_000,
                            jitter_ns: 1_000 + (i as u64 * 7919) % 50_000,
                            compute_ns: 20_000 + (i as u64 * 104_729) % 30_000,
                            measurement_age_ns: 500_000,
                            rtt_ns: 600_000,
                            missed: 0,
                        }),
                    );
                    if i % 10 == 0 {
                        send(&sink, Event::Telemetry(telemetry(i)));
                    }
                }
                drop(sink);
                let (written, dropped) = recorder.finish().unwrap();
                assert_eq!(written, 210_000, "dropped {dropped}");
            })
        },
    );
    group.finish();
    if let Ok(m) = std::fs::metadata(&path) {
        eprintln!(
            "100k real-time ticks at 1 kHz (100 s of cycle): {} bytes, {:.0} bytes per second of cycle",
            m.len(),
            m.len() as f64 / 100.0
        );
    }
    let _ = std::fs::remove_file(&path);
}

criterion_group!(benches, step, recorder);
criterion_main!(benches);

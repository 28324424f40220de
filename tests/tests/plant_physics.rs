//! The exact physics against the 10 kHz reference integrator: the whole C-WTVC in process at
//! 100 Hz for each shipped powertrain, once with each, gives the same system work, speed
//! regression R² and maximum speed deviation within 0.1 %.

use bed_sim::config::Physics;
use ptbd::link::inproc::InProcess;
use ptbd::runner;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_integration::{bed_config, controller, cwtvc, rated_power_kw, CONVENTIONAL, HYBRID};
use ptbd_record::RunInfo;
use ptbd_report::summary::Summary;

/// Largest relative difference accepted (issue #14: 0.1 %).
const TOLERANCE: f64 = 1e-3;

fn full_cycle(text: &str, physics: Physics) -> Summary {
    let mut config = bed_config(text);
    config.physics = physics;
    let rated = rated_power_kw(&config);
    let mut controller = controller(cwtvc(rated, None), rated, 0.01);
    let mut link = InProcess::new(bed_sim::Bed::new(&config).unwrap());
    let info = RunInfo {
        mode: "inproc".into(),
        bed: "physics".into(),
        rate_hz: 100.0,
        run_id: 1,
    };
    runner::run(
        &mut controller,
        &mut link,
        &info,
        &RealtimeOptions::default(),
        &ptbd::stop::StopFlags::default(),
        None,
        |_| {},
    )
    .unwrap()
}

#[test]
fn exact_physics_agrees_with_the_reference_over_the_full_cycle() {
    for (name, text) in [("conventional", CONVENTIONAL), ("hybrid", HYBRID)] {
        let reference = full_cycle(text, Physics::Reference);
        let exact = full_cycle(text, Physics::Exact);
        assert!(
            reference.completed && reference.valid,
            "{name}: {reference:?}"
        );
        assert!(exact.completed && exact.valid, "{name}: {exact:?}");
        for (quantity, exact, reference) in [
            (
                "system work",
                exact.system_work_kwh,
                reference.system_work_kwh,
            ),
            ("R²", exact.speed_r2, reference.speed_r2),
            (
                "max speed deviation",
                exact.max_speed_deviation_kmh,
                reference.max_speed_deviation_kmh,
            ),
        ] {
            let difference = (exact - reference).abs() / reference.abs();
            eprintln!(
                "{name} {quantity}: exact {exact:.6}, reference {reference:.6}, {:.4} %",
                100.0 * difference
            );
            assert!(
                difference < TOLERANCE,
                "{name} {quantity}: {exact} vs {reference}"
            );
        }
    }
}

//! The Annex 10 loop end to end: the ptbd controller against bed-sim over real Zenoh sessions
//! on 127.0.0.1 (each test on its own port, multicast scouting off), lock-step. One full
//! 1800 s cycle per powertrain (the conventional and the parallel-hybrid bed); determinism
//! over Zenoh on the first 300 s, run twice; the hybrid's full cycle recorded and replayed.

use ptb_zenoh::loopback::Role;
use ptb_zenoh::ZenohConfig;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::runner;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_integration::{
    bed_config, controller, cwtvc, rated_power_kw, run_meta, CONVENTIONAL, HYBRID,
};
use ptbd_record::RunInfo;
use ptbd_record::{reader, Recorder};
use ptbd_report::replay::{replay, Verdict};
use ptbd_report::summary::Summary;

/// Runs the C-WTVC (up to `until_s`) at 100 Hz against a lock-step bed-sim on its own session;
/// records it to `record` if given.
fn run_over_zenoh(
    bed_toml: &str,
    until_s: Option<f64>,
    record: Option<&std::path::Path>,
) -> Summary {
    let bed = bed_config(bed_toml);
    let rated = rated_power_kw(&bed);
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let node = bed_sim_node::spawn::lockstep(&bed, &ZenohConfig::connecting(vec![endpoint]), "it")
        .unwrap();
    let mut controller = controller(cwtvc(rated, until_s), rated, 0.01);
    let mut link =
        ZenohLockstep::connect(&daemon, "it", std::time::Duration::from_secs(10)).unwrap();
    let info = RunInfo {
        mode: "lockstep".into(),
        bed: "it".into(),
        rate_hz: 100.0,
        run_id: ptbd::runner::new_run_id(),
    };
    let recorder = record.map(|path| {
        Recorder::start(
            path,
            run_meta(&controller, "lockstep", "it"),
            controller.schedule().clone(),
        )
    });
    let sink = recorder.as_ref().and_then(Recorder::sink);
    let stop = ptbd::stop::StopFlags::default();
    let options = RealtimeOptions::default();
    let summary = runner::run(
        &mut controller,
        &mut link,
        &info,
        &options,
        &stop,
        sink.as_ref(),
        |_| {},
    )
    .unwrap();
    drop(sink);
    if let Some(recorder) = recorder {
        assert_eq!(recorder.finish().unwrap().1, 0, "nothing dropped");
    }
    let stats = node.finish().unwrap();
    assert_eq!(stats.steps, summary.steps);
    summary
}

fn check_valid(s: &Summary, steps: u64) {
    eprintln!("{s}");
    assert_eq!(s.steps, steps);
    assert!(
        s.tolerance_violations == 0,
        "violations: {:?}",
        s.violations
    );
    assert!(s.speed_r2 >= 0.99, "R² {}", s.speed_r2);
    assert_eq!(s.rejected_messages, 0);
}

fn check_work(s: &Summary) {
    assert!(
        (s.work_ratio - 1.0).abs() < 0.03,
        "system work {} vs reference {}",
        s.system_work_kwh,
        s.reference_work_kwh
    );
}

#[test]
fn conventional_bed_over_zenoh_is_a_valid_test() {
    let s = run_over_zenoh(CONVENTIONAL, None, None);
    check_valid(&s, 180_000);
    check_work(&s);
}

#[test]
fn hybrid_bed_over_zenoh_is_a_valid_test_and_its_recording_replays_identically() {
    let path = std::env::temp_dir().join(format!("ptbd-lockstep-{}.mcap", std::process::id()));
    let s = run_over_zenoh(HYBRID, None, Some(&path));
    check_valid(&s, 180_000);
    check_work(&s);
    assert!(
        s.storage_energy_change_kwh.is_some(),
        "hybrid reports its storage"
    );
    let recording = reader::read(&std::fs::read(&path).unwrap()).unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(
        replay(&recording),
        Ok(Verdict::Identical { steps: 180_000 })
    );
}

#[test]
fn a_run_over_zenoh_is_bit_identical_when_repeated() {
    let a = run_over_zenoh(HYBRID, Some(300.0), None);
    check_valid(&a, 30_000);
    let b = run_over_zenoh(HYBRID, Some(300.0), None);
    let strip = |s: &Summary| Summary {
        wall_time_s: 0.0,
        real_time_factor: 0.0,
        // Each run has its own id.
        run_id: None,
        ..s.clone()
    };
    assert_eq!(strip(&a), strip(&b));
}

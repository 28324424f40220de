//! The real-time loop against bed-sim in real time over Zenoh on 127.0.0.1: both on their own
//! clocks, nothing waits for anybody. Only robust facts are asserted (every step executed,
//! tolerance held, watchdog silent, no missed-deadline storm, the recording replays bit for
//! bit); timings are reported, not asserted. The reactions themselves are checked exactly on
//! the Pair harness (tests/pair.rs); this is the end-to-end proof over real sockets.

use ptb_zenoh::loopback::Role;
use std::sync::atomic::Ordering;
use std::sync::Mutex;
use std::time::Duration;

use bed_sim::realtime::BedOptions;
use ptb_zenoh::ZenohConfig;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_integration::{bed_config, controller, cwtvc, run_meta, HYBRID};
use ptbd_record::reader::{self, Recording};
use ptbd_record::Recorder;
use ptbd_record::RunInfo;
use ptbd_report::replay::{replay, Verdict};
use ptbd_report::report;
use ptbd_report::summary::Summary;

/// One real-time test at a time: they measure the machine.
static SERIAL: Mutex<()> = Mutex::new(());

/// Runs `duration_s` of the schedule at 1 kHz, recorded; the bed stops after `bed_lifetime`
/// if given. Returns the summary, the recording and the recording's report.
fn run(duration_s: f64, bed_lifetime: Option<Duration>) -> (Summary, Recording, Summary) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let bed = bed_sim_node::spawn::realtime(
        &bed_config(HYBRID),
        &ZenohConfig::connecting(vec![endpoint]),
        "rt",
        &BedOptions {
            // A stall of this VM (60-170 ms seen) must not end the run on the bed: its own
            // timeout is tested exactly on the Pair harness.
            setpoint_timeout_s: 0.5,
            ..BedOptions::default()
        },
    )
    .unwrap();
    let killer = bed_lifetime.map(|t| {
        let stop = bed.stop_flag();
        std::thread::spawn(move || {
            std::thread::sleep(t);
            stop.store(true, Ordering::Relaxed);
        })
    });
    let controller = controller(cwtvc(200.0, None), 200.0, 0.001);
    // The watchdog's own reactions are checked exactly on the Pair harness; here a stall of
    // this VM (60-90 ms seen) must not end the run, and a lost bed must.
    let options = RealtimeOptions {
        rate_hz: 1000.0,
        duration_s: Some(duration_s),
        max_measurement_age_ms: 500.0,
        ..RealtimeOptions::default()
    };
    let info = RunInfo {
        mode: "realtime".into(),
        bed: "rt".into(),
        rate_hz: 1000.0,
        run_id: ptbd::runner::new_run_id(),
    };
    let path =
        std::env::temp_dir().join(format!("ptbd-rt-{}-{duration_s}.mcap", std::process::id()));
    let meta = run_meta(&controller, "realtime", "rt");
    let recorder = Recorder::start(&path, meta, controller.schedule().clone());
    let stop = std::sync::Arc::new(ptbd::stop::StopFlags::default());
    let _claim = ptbd::link::claim_bed(&daemon, "rt").unwrap();
    let summary = ptbd::realtime::run(
        controller,
        &daemon,
        "rt",
        &options,
        &info,
        stop,
        recorder.sink(),
    )
    .unwrap();
    let (records, dropped) = recorder.finish().unwrap();
    assert_eq!(dropped, 0, "the recorder keeps up at 1 kHz");
    assert!(records >= summary.steps);
    let recording = reader::read(&std::fs::read(&path).unwrap()).unwrap();
    let report = report::summarize(&recording);
    let _ = std::fs::remove_file(&path);
    drop(bed);
    if let Some(k) = killer {
        k.join().unwrap();
    }
    eprintln!("{summary}");
    (summary, recording, report)
}

#[test]
fn twenty_seconds_in_real_time_hold_the_tolerance() {
    let (s, recording, report) = run(20.0, None);
    assert_eq!(report.steps, s.steps);
    // The loop's timing is recorded tick by tick: the report rebuilds the same histograms.
    assert_eq!(report.loop_stats, s.loop_stats);
    assert_eq!(recording.timing.len() as u64, s.loop_stats.unwrap().steps);
    // 20 000 steps, then the ramp from the 18.4 km/h at which these 20 s end.
    let ticks = s.loop_stats.unwrap().steps;
    assert!(ticks > 20_000, "{ticks} ticks");
    // State at 20 Hz and statistics at 1 Hz, every message the monitors got.
    assert_eq!(
        recording.states.len() as u64,
        ticks.div_ceil(50) + 1,
        "and 1 at the end"
    );
    assert_eq!(recording.loop_statistics.len() as u64, (ticks - 1) / 1000);
    assert_eq!(
        recording.states.last().unwrap().phase,
        ptb_protocol::RunPhase::Stopped
    );
    assert!(recording
        .states
        .iter()
        .any(|m| m.phase == ptb_protocol::RunPhase::Stopping));
    assert!(recording.fault.is_none());
    let html =
        ptbd_report::html::report_html(&recording, &report::report(&recording, None, 1.0)).unwrap();
    assert!(html.contains("Loop period jitter") && html.contains("Round trip set-point"));
    // Exports carry the timing topic too: one CSV row per tick, and an MDF4 group.
    let dir = std::env::temp_dir().join(format!("ptbd-rt-export-{}", std::process::id()));
    let files = report::export_csv(&recording, &dir).unwrap();
    let timing = std::fs::read_to_string(dir.join("timing.csv")).unwrap();
    assert!(files.contains(&dir.join("timing.csv")));
    assert_eq!(timing.lines().count() - 1, recording.timing.len());
    assert!(
        timing.starts_with("tick,time_ns,jitter_ns,compute_ns,measurement_age_ns,rtt_ns,missed")
    );
    ptbd_report::mdf4::export(&recording, &dir).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!((report.system_work_kwh - s.system_work_kwh).abs() <= 1e-6 * s.system_work_kwh);
    assert_eq!(report.tolerance_violations, s.tolerance_violations);
    let l = s.loop_stats.unwrap();
    assert_eq!(s.steps, 20_000, "every step executed: duration x rate");
    assert!(s.fault.is_none(), "{:?}", s.fault);
    assert_eq!(s.tolerance_violations, 0, "{:?}", s.violations);
    // Valid but for being 20 s of the 1800 s schedule: an incomplete run is never valid.
    assert_eq!(
        s.invalid_reasons,
        ["incomplete: 20.00 s of the schedule's 1800.00 s driven"]
    );
    assert!(!s.valid && !s.completed);
    // No storm: a busy machine misses deadlines (12 % seen here with two builds running beside
    // the test and 18 % VM steal); a loop that cannot keep up at all misses most of them.
    assert!(
        l.missed_deadlines < l.steps / 4,
        "{} missed of {}",
        l.missed_deadlines,
        l.steps
    );
    assert!(l.rtt_us.p50 > 0.0 && l.measurement_age_us.p50 > 0.0);
    // Re-simulated from the recording: every step record bit for bit.
    assert_eq!(replay(&recording), Ok(Verdict::Identical { steps: 20_000 }));
}

#[test]
fn lost_bed_stops_safely_and_invalidates_the_test() {
    let (s, recording, report) = run(30.0, Some(Duration::from_secs(3)));
    let w = s.fault.as_ref().expect("watchdog fired");
    // The recording holds the event: the report comes to the same verdict on its own.
    assert_eq!(recording.fault.as_ref(), Some(w));
    assert_eq!(report.fault, s.fault);
    assert_eq!(report.invalid_reasons, s.invalid_reasons);
    assert!(recording
        .states
        .iter()
        .any(|m| m.phase == ptb_protocol::RunPhase::Stopping));
    assert!(
        ["bed_token_lost", "stale_measurement"].contains(&w.code.as_str()),
        "{w:?}"
    );
    assert!(w.time_s > 1.0 && w.time_s < 10.0, "fired at {} s", w.time_s);
    assert!(!s.valid);
    assert!(s.invalid_reasons.iter().any(|r| r.contains("fault at")));
    assert!(s.steps < 30_000, "the run ended early");
}

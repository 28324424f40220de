//! Fault injection (issue #14) in real time: the real-time loop of ptbd against an embedded
//! real-time bed-sim over real Zenoh on 127.0.0.1, each fault injected through the run-time
//! key `ptb/v1/<bed>/sim/fault` while the run goes on (from the bed's time at the query).
//! Wall-clock runs on a shared machine: the reactions are asserted with generous windows
//! (measurement max age 500 ms, the bed's set-point timeout 0.5 s); their exact steps are the
//! lock-step tests' (faults.rs).

use ptb_zenoh::loopback::Role;
use std::sync::Mutex;
use std::time::Duration;

use bed_sim::realtime::BedOptions;
use ptb_protocol::DynoMeasurement;
use ptb_zenoh::ZenohConfig;
use ptbd_core::schedule::Schedule;
use ptbd_integration::runs::{realtime_run, Wire};
use ptbd_integration::{bed_config, controller, CONVENTIONAL};
use ptbd_report::summary::Summary;

/// One real-time test at a time: they measure the machine.
static SERIAL: Mutex<()> = Mutex::new(());

/// What a real-time run with faults did.
struct Outcome {
    summary: Summary,
    /// The bed's replies to the faults.
    replies: Vec<serde_json::Value>,
    /// The measurements on the wire that decoded, and how many did not.
    seen: Vec<DynoMeasurement>,
    undecodable: u64,
}

/// 5 s of a speed ramp at 1 kHz; each of `faults` (JSON) is sent through the key 2 s after
/// the run began.
fn run(faults: &[&str]) -> Outcome {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let bed = bed_sim_node::spawn::realtime(
        &bed_config(CONVENTIONAL),
        &ZenohConfig::connecting(vec![endpoint]),
        "rtf",
        &BedOptions {
            setpoint_timeout_s: 0.5,
            ..BedOptions::default()
        },
    )
    .unwrap();
    let wire = Wire::watch(&daemon, "rtf");
    let injector = {
        let faults: Vec<String> = faults.iter().map(|f| (*f).to_owned()).collect();
        let daemon = daemon.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs(2));
            faults
                .iter()
                .map(|f| {
                    let key = bed_sim_node::faults::fault_key("rtf");
                    let reply = ptb_zenoh::query::ask(&daemon, &key, f, Duration::from_secs(2))
                        .unwrap()
                        .expect("a reply");
                    serde_json::from_str(&reply).unwrap()
                })
                .collect::<Vec<serde_json::Value>>()
        })
    };
    // From standstill to 18 km/h in 5 s: moving when the faults come.
    let ramp = Schedule::new(
        "ramp",
        vec![0.0, 5.0, 10.0],
        vec![0.0, 5.0, 5.0],
        vec![0.0; 3],
    )
    .unwrap();
    let controller = controller(ramp, 200.0, 0.001);
    let summary = realtime_run(controller, &daemon, "rtf", 5.0);
    let replies = injector.join().unwrap();
    drop(bed);
    let (seen, undecodable) = wire.take();
    Outcome {
        summary,
        replies,
        seen,
        undecodable,
    }
}

/// The bed time from which the fault of reply `i` applies.
fn applied_at(o: &Outcome, i: usize) -> f64 {
    let r = &o.replies[i];
    assert_eq!(r["ok"], true, "{r}");
    r["applied"]["at_s"].as_f64().unwrap()
}

/// The first alarm when no measurement echoes the set-points any more (1 kHz, 200 ms).
const ECHO_LAG: &str = "limit_echo_lag";

/// The run ended by the watchdog for the fault `code`, ramped down: the last measurement on
/// the wire at standstill.
fn stopped(o: &Outcome, code: &str) {
    let s = &o.summary;
    let w = s.fault.as_ref().unwrap_or_else(|| panic!("a stop: {s}"));
    assert_eq!(w.code, code, "{w:?}");
    assert!(!s.valid && !s.completed);
    // The newest measurement (delayed ones may arrive after it).
    let last = o
        .seen
        .iter()
        .max_by(|a, b| a.bed_time_s.total_cmp(&b.bed_time_s))
        .expect("measurements");
    assert!(
        last.speed_rad_s.abs() < 0.5,
        "standstill at the end: {last:?}"
    );
}

#[test]
fn duplicated_reordered_and_garbled_measurements_are_refused_and_counted() {
    let o = run(&[
        r#"{"fault": "duplicate", "duration_s": 0.5}"#,
        r#"{"fault": "reorder", "duration_s": 0.5}"#,
        r#"{"fault": "garbage", "payload": "bytes", "fraction": 0.1, "duration_s": 0.5}"#,
    ]);
    let s = &o.summary;
    assert!(s.fault.is_none(), "{s}");
    let t0 = applied_at(&o, 0);
    let in_window = |m: &&DynoMeasurement| (t0..t0 + 0.5).contains(&m.bed_time_s);
    let copies = o
        .seen
        .windows(2)
        .filter(|w| w[0] == w[1] && in_window(&&w[0]))
        .count();
    let back = o
        .seen
        .windows(2)
        .filter(|w| w[1].header.sequence_number < w[0].header.sequence_number && in_window(&&w[1]))
        .count();
    // 500 periods of 1 ms: every measurement twice, swapped in pairs, a tenth garbage (each
    // garbled one sent twice too: about 100 on the wire).
    assert!(copies >= 100 && back >= 100, "{copies} copies, {back} back");
    assert!(
        (30..=250).contains(&o.undecodable),
        "{} garbage",
        o.undecodable
    );
    // Every garbage message refused and counted by the shell; duplicates and reordered ones
    // by the core's fresh-data filter (those a tick saw).
    assert!(
        s.rejected_messages >= o.undecodable,
        "{} rejected",
        s.rejected_messages
    );
}

#[test]
fn lost_measurements_are_an_echo_lag_alarm_and_a_controlled_stop() {
    // All measurements lost for 0.6 s: no set-point echoed, the echo lag's alarm (200
    // set-points) before the watchdog's 500 ms; the measurements are back for the end of the
    // stop's ramp (about 0.6 s from 8-9 rad/s) and its 0.5 s at zero.
    let o = run(&[r#"{"fault": "loss", "duration_s": 0.6}"#]);
    stopped(&o, ECHO_LAG);
    let t0 = applied_at(&o, 0);
    assert!(
        !o.seen
            .iter()
            // (The one of the period the query came in may have gone out before it.)
            .any(|m| (t0 + 0.0015..t0 + 0.6).contains(&m.bed_time_s)),
        "none published in the window"
    );
}

#[test]
fn measurements_delayed_by_800_ms_are_an_echo_lag_alarm() {
    // 800 ms late: the newest echo 800 set-points behind, the echo lag's alarm first.
    let o = run(&[r#"{"fault": "delay", "delay_s": 0.8, "duration_s": 1.0}"#]);
    stopped(&o, ECHO_LAG);
}

#[test]
fn a_fault_flag_in_real_time_stops_the_run() {
    let o = run(&[r#"{"fault": "status", "flags": ["DYNO_FAULT"], "duration_s": 1.5}"#]);
    stopped(&o, "bed_dyno_fault");
    let w = o.summary.fault.as_ref().unwrap();
    // Injected 2 s after the thread began, the run a moment later; the stop at once.
    assert!((1.0..4.0).contains(&w.time_s), "{w:?}");
}

#[test]
fn a_frozen_bed_in_real_time_is_the_frozen_bed_alarm() {
    // The measurements still echo every set-point (no echo lag): only their bed time stands.
    let o = run(&[r#"{"fault": "freeze", "duration_s": 0.5}"#]);
    stopped(&o, "bed_frozen");
    // The alarm needs `frozen_bed_ms` (200 ms) of one bed time: at 1 kHz at least 200
    // measurements of it on the wire (the exact hold is tested on the Pair harness).
    let mut same_time = std::collections::BTreeMap::<u64, usize>::new();
    for m in &o.seen {
        *same_time.entry(m.bed_time_s.to_bits()).or_default() += 1;
    }
    let frozen = same_time.values().max().copied().unwrap_or(0);
    assert!(frozen >= 200, "{frozen} measurements of one bed time");
}

#[test]
fn a_huge_torque_in_real_time_is_the_torque_alarm() {
    let o = run(&[r#"{"fault": "huge_torque", "duration_s": 0.2}"#]);
    stopped(&o, "limit_measured_torque");
}

#[test]
fn a_derate_in_real_time_takes_the_driving_torque_away() {
    // No driving torque at all for 1 s of the ramp: the plant's fault applied by the real-time
    // loop. The shaft torque falls from driving to dragging; no alarm of the daemon (the
    // vehicle falls behind its schedule).
    let o = run(&[r#"{"fault": "derate", "factor": 0, "duration_s": 1.0}"#]);
    let s = &o.summary;
    assert!(s.fault.is_none(), "{s}");
    let t0 = applied_at(&o, 0);
    let torque = |from: f64, to: f64| -> Vec<f64> {
        o.seen
            .iter()
            .filter(|m| (from..to).contains(&m.bed_time_s))
            .map(|m| m.shaft_torque_nm)
            .collect()
    };
    let before = torque(t0 - 0.5, t0);
    let during = torque(t0 + 0.2, t0 + 1.0);
    assert!(
        before.iter().all(|t| *t > 200.0),
        "driving before: {before:?}"
    );
    // (The powertrain's own inertia may still push the shaft for a moment as the dyno slows
    // it; on average it drags.)
    let mean = during.iter().sum::<f64>() / during.len() as f64;
    assert!(
        during.len() > 500 && mean < 0.0,
        "{mean} N·m on average of {}",
        during.len()
    );
}

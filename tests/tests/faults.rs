//! Fault injection (issue #14): each fault of bed-sim against ptbd, and the daemon's reaction
//! as docs/safety.md documents it. Lock-step over real Zenoh on 127.0.0.1 (each test on its
//! own port; the bed embedded on a session of its own), so the step at which a fault acts and
//! the step at which the daemon reacts are exact: a fault's window is bed time, and bed time
//! is `k·dt`. The first 12 s of the C-WTVC at 100 Hz on the conventional bed; the vehicle
//! moves from 6 s on, the faults begin at 8.005 s (the answer to step 800 is the first in the
//! window: its bed time is 8.01 s).

use ptb_zenoh::loopback::Role;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use bed_sim_node::lockstep::NodeStats;
use ptb_protocol::DynoMeasurement;
use ptb_zenoh::ZenohConfig;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::link::LinkError;
use ptbd::runner::RunError;
use ptbd_integration::runs::{virtual_run, Wire};
use ptbd_integration::{bed_config, controller, cwtvc, rated_power_kw, CONVENTIONAL};
use ptbd_report::summary::Summary;
use zenoh::Session;

/// What a lock-step run with faults did.
struct Outcome {
    /// The run's result.
    result: Result<Summary, RunError>,
    /// Steps the daemon had to publish again.
    resent: u64,
    /// The bed's counts.
    bed: NodeStats,
    /// Every measurement on the wire that decodes, in arrival order, and how many did not.
    seen: Vec<DynoMeasurement>,
    undecodable: u64,
}

impl Outcome {
    /// The summary, the run having ended by itself (finished or stopped by the daemon).
    fn summary(&self) -> &Summary {
        self.result
            .as_ref()
            .expect("the run ends without a link error")
    }

    /// The last measured dyno speed, rad/s.
    fn final_speed_rad_s(&self) -> f64 {
        self.seen.last().expect("measurements").speed_rad_s
    }
}

/// The C-WTVC up to `until_s` at 100 Hz against a lock-step bed-sim whose configuration ends
/// with `faults` (TOML: `[faults]`), the daemon waiting `timeout` for an answer; `before` gets
/// the daemon's session before the run (to inject faults through the key).
fn lockstep(
    faults: &str,
    until_s: f64,
    timeout: Duration,
    before: impl FnOnce(&Session),
) -> Outcome {
    let bed = bed_config(&format!("{CONVENTIONAL}\n{faults}"));
    let rated = rated_power_kw(&bed);
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let node =
        bed_sim_node::spawn::lockstep(&bed, &ZenohConfig::connecting(vec![endpoint]), "f").unwrap();
    let wire = Wire::watch(&daemon, "f");
    let mut controller = controller(cwtvc(rated, Some(until_s)), rated, 0.01);
    let mut link = ZenohLockstep::connect(&daemon, "f", timeout).unwrap();
    before(&daemon);
    let result = virtual_run(&mut controller, &mut link, "lockstep", "f");
    let resent = link.resent();
    drop(link);
    // The answers still on their way (a delayed one, a duplicate) arrive within this.
    std::thread::sleep(Duration::from_millis(100));
    let bed = node.finish().unwrap();
    let (seen, undecodable) = wire.take();
    Outcome {
        result,
        resent,
        bed,
        seen,
        undecodable,
    }
}

const UNTIL_S: f64 = 12.0;
/// The daemon's wait for an answer (and for the bed's token).
const SHORT: Duration = Duration::from_secs(2);

/// The same run without faults (its summary and the bed's counts), once per test process.
fn baseline() -> &'static (Summary, NodeStats) {
    static BASELINE: OnceLock<(Summary, NodeStats)> = OnceLock::new();
    BASELINE.get_or_init(|| {
        let o = lockstep("", UNTIL_S, SHORT, |_| {});
        let s = o.summary().clone();
        assert!(s.fault.is_none() && s.completed, "{s}");
        assert_eq!(s.steps, 1200);
        (s, o.bed)
    })
}

/// Runs with `fault` (one `[[faults.inject]]` table's fields) from 8.005 s on.
fn with_fault(fault: &str) -> Outcome {
    lockstep(
        &format!("[faults]\nseed = 3\n[[faults.inject]]\nat_s = 8.005\n{fault}"),
        UNTIL_S,
        SHORT,
        |_| {},
    )
}

/// The daemon's results equal the baseline's bit for bit: it waited, refused and counted, and
/// never used a faulty measurement.
fn same_results_as_baseline(s: &Summary) {
    let b = &baseline().0;
    assert_eq!(s.steps, b.steps);
    assert_eq!(
        s.system_work_kwh.to_bits(),
        b.system_work_kwh.to_bits(),
        "{s}"
    );
    assert_eq!(s.speed_r2.to_bits(), b.speed_r2.to_bits());
    assert!(s.fault.is_none());
}

/// The run was stopped by the daemon at `step` for the fault `code`, ramped down to standstill.
fn stopped(o: &Outcome, step: u64, code: &str) {
    let s = o.summary();
    let w = s.fault.as_ref().unwrap_or_else(|| panic!("a stop: {s}"));
    assert_eq!((w.step, w.code.as_str()), (step, code), "{w:?}");
    assert!(!s.valid && !s.completed);
    assert!(
        o.final_speed_rad_s().abs() < 0.5,
        "the dyno at standstill at the end: {} rad/s",
        o.final_speed_rad_s()
    );
}

/// The daemon gave up on the bed at `step`: no answer it could use within the timeout.
fn timed_out(o: &Outcome, step: u64) {
    match &o.result {
        Err(RunError {
            error: LinkError::Timeout { step: s, bed, .. },
            summary: Some(summary),
        }) => {
            assert_eq!((*s, bed.as_str()), (step, "f"));
            assert!(!summary.valid);
            assert_eq!(summary.steps, step);
        }
        other => panic!(
            "a timeout at step {step} expected: {:?}",
            other.as_ref().map(|s| s.to_string())
        ),
    }
}

#[test]
fn loss_of_a_fraction_is_resent_and_loss_of_all_is_a_lost_bed() {
    // 30 % of the answers of one second lost: the daemon publishes the step again after 100
    // ms; the bed answers from its cache (each answer drawn again).
    let o = with_fault("fault = \"loss\"\nfraction = 0.3\nduration_s = 1");
    same_results_as_baseline(o.summary());
    assert!((15..=90).contains(&o.resent), "{} resent", o.resent);
    assert_eq!(o.summary().rejected_messages, 0);
    // Each step (the schedule's 1200 and the stop's ramp after its end) simulated once, each
    // step published again answered from the cache.
    assert_eq!(o.bed.steps, baseline().1.steps);
    assert_eq!(o.bed.repeated, o.resent);
    // All lost: the daemon waits its timeout for step 800, then fails the run.
    let o = with_fault("fault = \"loss\"");
    timed_out(&o, 800);
    assert!(o.resent >= 5, "resent {} times within 2 s", o.resent);
}

#[test]
fn a_delay_below_the_resend_is_waited_for_and_one_beyond_the_timeout_loses_the_bed() {
    let o = with_fault("fault = \"delay\"\ndelay_s = 0.04\njitter_s = 0.04\nduration_s = 0.2");
    same_results_as_baseline(o.summary());
    // 20 answers 40-80 ms late: each arrived before the daemon's resend (100 ms).
    let late = o
        .seen
        .iter()
        .filter(|m| (8.005..8.205).contains(&m.bed_time_s))
        .count();
    assert!(late >= 20, "{late}");
    let o = with_fault("fault = \"delay\"\ndelay_s = 3");
    timed_out(&o, 800);
}

#[test]
fn a_frozen_bed_is_an_alarm_after_frozen_bed_ms() {
    // Frozen for 1 s: the stop's ramp outlasts it, so the last measurements are true again.
    let o = with_fault("fault = \"freeze\"\nduration_s = 1");
    // Bed time stands at that of the answer to step 800 (8.01 s, summed step by step) from
    // then on; 200 ms (20 steps) later the alarm, at step 820.
    stopped(&o, 820, "bed_frozen");
}

#[test]
fn duplicates_and_reordered_answers_are_never_used() {
    // Every answer of 2 s twice: the second copy is an earlier step's by the time it arrives.
    let o = with_fault("fault = \"duplicate\"\nduration_s = 2");
    same_results_as_baseline(o.summary());
    let copies = o.seen.windows(2).filter(|w| w[0] == w[1]).count();
    assert!(copies >= 200, "{copies} duplicated on the wire");
    // Answers swapped in pairs for 0.1 s: each held back until the daemon's resend.
    let o = with_fault("fault = \"reorder\"\nduration_s = 0.1");
    same_results_as_baseline(o.summary());
    assert!((10..=20).contains(&o.resent), "{} resent", o.resent);
    // The held answer goes out after the next one, the answer to the resend (the same step).
    let back = o
        .seen
        .windows(2)
        .filter(|w| w[0] == w[1] && (8.005..8.105).contains(&w[0].bed_time_s))
        .count();
    assert!(back >= 10, "{back} held back on the wire");
}

#[test]
fn a_torque_spike_over_the_alarm_level_stops_and_one_over_the_warning_is_counted() {
    // +28 000 N·m for 5 answers: the daemon takes the torque as measured (it is plausible),
    // so its vehicle speeds up and the true shaft torque falls under the spike, as fast as the
    // set-point's acceleration limit lets the dyno follow (the vehicle's, 60.9 rad/s²): above
    // the warning level (25 000 N·m) for the first 4 answers (30 ms), never above the alarm's.
    let o = with_fault("fault = \"torque_spike\"\ntorque_nm = 28000\nduration_s = 0.05");
    let s = o.summary();
    let spiked: Vec<f64> = o
        .seen
        .iter()
        .filter(|m| (8.005..8.055).contains(&m.bed_time_s))
        .map(|m| m.shaft_torque_nm)
        .collect();
    assert_eq!(
        spiked.iter().filter(|t| **t > 25_000.0).count(),
        4,
        "{spiked:?}"
    );
    assert!(spiked.iter().all(|t| *t < 30_000.0), "{spiked:?}");
    assert!(s.fault.is_none() && s.completed, "{s}");
    assert_eq!(s.limit_warnings, 1, "one warning for the spike");
    let o = with_fault("fault = \"torque_spike\"\ntorque_nm = 40000\nduration_s = 0.05");
    // Above 30 000 N·m from the answer to step 800 on: held 20 ms, the alarm at step 802.
    // The torque measured while it was held: above 30 000 N·m, the spike on a true torque
    // under 2 kN·m (the 28 kN·m spike above stays under 30 kN·m).
    let held: Vec<f64> = o
        .seen
        .iter()
        .filter(|m| (8.005..8.025).contains(&m.bed_time_s))
        .map(|m| m.shaft_torque_nm)
        .collect();
    assert!(
        !held.is_empty() && held.iter().all(|t| (30_000.0..42_000.0).contains(t)),
        "{held:?}"
    );
    stopped(&o, 802, "limit_measured_torque");
}

#[test]
fn a_huge_finite_torque_stops_the_run_and_no_setpoint_leaves_the_limits() {
    let o = with_fault("fault = \"huge_torque\"");
    stopped(&o, 802, "limit_measured_torque");
}

#[test]
fn garbage_and_wrong_versions_are_refused_and_counted() {
    for (fault, what) in [
        ("fault = \"garbage\"\npayload = \"nan\"", "NaN"),
        ("fault = \"garbage\"\npayload = \"bytes\"", "bytes"),
        ("fault = \"wrong_version\"\nversion = 2", "version 2"),
    ] {
        // A part of the answers of 1 s: refused and counted, the step published again.
        let o = with_fault(&format!("{fault}\nfraction = 0.3\nduration_s = 1"));
        let s = o.summary();
        same_results_as_baseline(s);
        assert!(
            s.rejected_messages >= 15,
            "{what}: {} rejected",
            s.rejected_messages
        );
        assert_eq!(
            s.rejected_messages, o.undecodable,
            "{what}: each one on the wire counted"
        );
        assert!(o.resent >= s.rejected_messages, "{what}");
        // All of them: nothing usable, the bed is lost at step 800.
        let o = with_fault(fault);
        timed_out(&o, 800);
        assert!(o.undecodable >= 5, "{what}");
    }
}

#[test]
fn fault_flags_stop_the_run_and_not_ready_does_not_during_a_run() {
    for flag in ["DYNO_FAULT", "TORQUE_OVERRANGE", "SPEED_OVERRANGE"] {
        let o = with_fault(&format!("fault = \"status\"\nflags = [\"{flag}\"]"));
        stopped(&o, 800, &format!("bed_{}", flag.to_lowercase()));
    }
    // NOT_READY refuses `arm` (daemon/tests/serve.rs); during a run it is no alarm.
    let o = with_fault("fault = \"status\"\nflags = [\"NOT_READY\"]");
    let s = o.summary();
    assert!(s.fault.is_none() && s.completed, "{s}");
    assert!(o
        .seen
        .iter()
        .filter(|m| m.bed_time_s > 8.0)
        .all(|m| m.status == 8));
}

#[test]
fn a_saturated_dyno_is_a_dyno_fault() {
    // The dyno holds at most 50 N·m for 2 s from 8 s on: the powertrain drives it away from the
    // set-point; the bed's own tracking check (50 rpm for `fault_delay_s` = 1 s) raises
    // DYNO_FAULT and the daemon stops at once. The saturation over, the dyno follows the
    // stop's ramp to standstill.
    let o = with_fault("fault = \"torque_saturation\"\nmax_torque_nm = 50\nduration_s = 2");
    let w = o.summary().fault.clone().expect("a stop");
    // More than the fault delay after the saturation began (the error must build up first).
    assert!((901..1000).contains(&w.step), "{w:?}");
    stopped(&o, w.step, "bed_dyno_fault");
    let b = &baseline().0;
    assert!(o.summary().max_speed_deviation_kmh > b.max_speed_deviation_kmh);
}

#[test]
fn a_derated_powertrain_delivers_less_and_is_no_alarm() {
    // The driving torque at a fifth from 8 s on: no limit of the daemon is touched (the
    // run completes); the evaluation shows the powertrain behind its schedule.
    let o = with_fault("fault = \"derate\"\nfactor = 0.2");
    let s = o.summary();
    let b = &baseline().0;
    assert!(s.fault.is_none() && s.completed, "{s}");
    assert!(
        s.system_work_kwh < 0.8 * b.system_work_kwh,
        "{} vs {} kWh",
        s.system_work_kwh,
        b.system_work_kwh
    );
    assert!(
        s.speed_slope < b.speed_slope - 0.1,
        "{} vs {}",
        s.speed_slope,
        b.speed_slope
    );
    assert!(s.max_speed_deviation_kmh > b.max_speed_deviation_kmh, "{s}");
    assert!(o.final_speed_rad_s().abs() < 0.5);
}

#[test]
fn a_fault_through_the_key_is_applied_and_replied() {
    let reply: Arc<Mutex<String>> = Arc::default();
    let r = Arc::clone(&reply);
    let o = lockstep("", UNTIL_S, SHORT, move |session| {
        let key = bed_sim_node::faults::fault_key("f");
        let bad = ptb_zenoh::query::ask(
            session,
            &key,
            r#"{"fault": "status", "flags": ["HOT"]}"#,
            SHORT,
        )
        .unwrap()
        .unwrap();
        assert_eq!(
            bad,
            r#"{"error":"fault.flags must be a non-empty array of DYNO_FAULT, TORQUE_OVERRANGE, SPEED_OVERRANGE, NOT_READY, got \"HOT\"","ok":false}"#
        );
        let good = r#"{"fault": "status", "flags": ["SPEED_OVERRANGE"], "at_s": 8.005}"#;
        *r.lock().unwrap() = ptb_zenoh::query::ask(session, &key, good, SHORT)
            .unwrap()
            .unwrap();
    });
    assert_eq!(
        *reply.lock().unwrap(),
        r#"{"applied":{"at_s":8.005,"fault":"status","flags":["SPEED_OVERRANGE"]},"bed_time_s":0.0,"ok":true}"#
    );
    stopped(&o, 800, "bed_speed_overrange");
}

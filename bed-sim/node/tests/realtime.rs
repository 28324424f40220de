//! The real-time bed over real Zenoh sessions on 127.0.0.1, the end-to-end proof of its shell:
//! its own rate without set-points, following a set-point ramp, and in `setpoint` mode an
//! answer to every set-point. Its safe stops (set-point timeout, daemon token lost) are
//! checked exactly, tick by tick, on the Pair harness (tests/tests/pair.rs).
//!
//! Timing is checked only in broad bands; rates are measured against the bed's own time
//! (`bed_time_s`), which advances by exactly one period per measurement.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use bed_sim::realtime::{BedOptions, Publish, MIN_RATE_HZ};
use bed_sim_node::faults::Faults;
use bed_sim_node::realtime::{serve_realtime, RealtimeStats};
use bed_sim_node::ServeError;
use ptb_protocol::{decode, keys, status, DynoMeasurement, DynoSetpoint, Header};
use ptb_protocol::{Message, SetpointMode};
use ptb_zenoh::{Publisher, ZenohConfig};
use ptbd_rt::PeriodTimer;
use zenoh::{Session, Wait};

const CONVENTIONAL: &str = include_str!("../../../configs/bed-sim/conventional.toml");

/// The tests run one at a time: each runs a 1 kHz loop and a 1 kHz publisher, and the machine
/// may have two cores only.
static SERIAL: Mutex<()> = Mutex::new(());

type Received = Arc<Mutex<Vec<(Instant, DynoMeasurement)>>>;

/// A real-time bed in its own thread and session, and a client session watching it.
struct Rig {
    _serial: MutexGuard<'static, ()>,
    bed_id: &'static str,
    client: Session,
    stop: Arc<AtomicBool>,
    node: JoinHandle<Result<RealtimeStats, ServeError>>,
    received: Received,
    _measurements: zenoh::pubsub::Subscriber<()>,
}

impl Rig {
    fn start(bed_id: &'static str, options: BedOptions) -> Rig {
        let serial = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
        let (bed_session, endpoint) =
            ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).unwrap();
        let client = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint])).unwrap();
        let received: Received = Arc::default();
        let sink = Arc::clone(&received);
        let measurements = client
            .declare_subscriber(keys::key::<DynoMeasurement>(bed_id))
            .callback(move |s| {
                let m = decode::<DynoMeasurement>(&s.payload().to_bytes()).expect("valid");
                sink.lock().unwrap().push((Instant::now(), m));
            })
            .wait()
            .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let node_stop = Arc::clone(&stop);
        let bed =
            bed_sim::Bed::new(&bed_sim::BedConfig::from_toml_str(CONVENTIONAL).unwrap()).unwrap();
        let node = thread::spawn(move || {
            serve_realtime(
                &bed_session,
                bed_id,
                bed,
                &options,
                &Faults::default(),
                &node_stop,
            )
        });
        let rig = Rig {
            _serial: serial,
            bed_id,
            client,
            stop,
            node,
            received,
            _measurements: measurements,
        };
        let t0 = Instant::now();
        while rig.received.lock().unwrap().is_empty() {
            assert!(
                t0.elapsed() < Duration::from_secs(2),
                "no measurement within 2 s"
            );
            thread::sleep(Duration::from_millis(5));
        }
        rig
    }

    /// Measurements received since `since`.
    fn since(&self, since: Instant) -> Vec<DynoMeasurement> {
        let received = self.received.lock().unwrap();
        received
            .iter()
            .filter(|(t, _)| *t >= since)
            .map(|(_, m)| *m)
            .collect()
    }

    fn latest(&self) -> DynoMeasurement {
        self.received.lock().unwrap().last().unwrap().1
    }

    fn finish(self) -> RealtimeStats {
        self.stop.store(true, Ordering::Relaxed);
        self.node.join().unwrap().unwrap()
    }

    fn setpoint_publisher(&self) -> Publisher<DynoSetpoint> {
        ptb_zenoh::publisher(&self.client, self.bed_id).unwrap()
    }
}

/// The test's set-point profile: a ramp from 0 to `target` over `ramp_s`, then constant.
fn profile(target: f64, ramp_s: f64, t: f64) -> (f64, f64) {
    if t < ramp_s {
        (target * t / ramp_s, target / ramp_s)
    } else {
        (target, 0.0)
    }
}

/// Options whose set-point timeout a stall of this VM (60-170 ms seen) does not reach, where
/// the timeout is not what a test checks.
fn stall_tolerant() -> BedOptions {
    BedOptions {
        setpoint_timeout_s: 0.5,
        ..BedOptions::default()
    }
}

/// The run id of the test's set-points.
const RUN: u64 = 1_765_000_000_042;

/// Publishes set-points of [`profile`] of run `run_id` at 1 kHz for `duration_s`, sequences
/// from `first_seq`; `during` runs after each publication with the sequence. Returns the next
/// sequence.
fn publish(
    publisher: &mut Publisher<DynoSetpoint>,
    run_id: u64,
    first_seq: u64,
    duration_s: f64,
    (target, ramp_s): (f64, f64),
    mut during: impl FnMut(u64),
) -> u64 {
    let mut timer = PeriodTimer::new(Duration::from_millis(1), Duration::from_micros(50));
    let mut seq = first_seq;
    loop {
        let tick = timer.wait();
        let t = tick.index as f64 * 1e-3;
        if t >= duration_s {
            return seq;
        }
        let (speed_rad_s, acceleration_rad_s2) = profile(target, ramp_s, t);
        let sp = DynoSetpoint {
            header: Header::new(seq, 0),
            test_time_s: t,
            speed_rad_s,
            acceleration_rad_s2,
            hold_s: 1e-3,
            mode: SetpointMode::Speed,
            run_id,
        };
        sp.validate().unwrap();
        publisher.put(&sp).unwrap();
        during(seq);
        seq += 1;
    }
}

#[test]
fn without_setpoints_the_bed_holds_still_at_its_own_rate() {
    let rig = Rig::start("rt_idle", BedOptions::default());
    // Malformed payloads are counted and do not count as set-points.
    for junk in [&b"junk"[..], &[0u8; 61][..], &[0u8; 5000][..]] {
        rig.client
            .put(keys::key::<DynoSetpoint>(rig.bed_id), junk)
            .wait()
            .unwrap();
    }
    let t0 = Instant::now();
    thread::sleep(Duration::from_secs(1));
    let window = rig.since(t0);
    let stats = rig.finish();

    let rate_hz = window.len() as f64 / 1.0;
    println!(
        "measurements in 1 s: {} (nominal 1000); stats {stats:?}",
        window.len()
    );
    assert!((500.0..=1500.0).contains(&rate_hz), "{rate_hz} Hz");
    for pair in window.windows(2) {
        assert!(pair[1].header.sequence_number > pair[0].header.sequence_number);
    }
    for m in &window {
        assert!(m.speed_rad_s.abs() < 0.05, "{m:?}");
        assert_eq!(m.setpoint_sequence, 0);
        assert_eq!(m.status & status::NOT_READY, 0, "ready, waiting: {m:?}");
        // One period of bed time per step.
        assert!((m.bed_time_s - m.header.sequence_number as f64 * 1e-3).abs() < 1e-6);
    }
    assert_eq!(stats.setpoints_received, 0);
    assert_eq!(stats.safe_stops, 0);
    assert!((1..=3).contains(&stats.rejected), "{stats:?}");
    assert!(stats.steps >= window.len() as u64);
}

#[test]
fn the_dyno_follows_a_setpoint_ramp() {
    let (target, ramp_s) = (40.0, 0.4);
    let rig = Rig::start("rt_follow", stall_tolerant());
    let mut publisher = rig.setpoint_publisher();
    let t0 = Instant::now();
    let mut steady_since = None;
    let next = publish(&mut publisher, RUN, 1, 1.0, (target, ramp_s), |seq| {
        if seq == 800 {
            steady_since = Some(Instant::now());
        }
    });
    let last_seq = next - 1;
    let all = rig.since(t0);
    let steady = rig.since(steady_since.unwrap());
    let latest = rig.latest();
    let stats = rig.finish();

    // Tracking: the speed against the set-point the bed says it applied.
    let mut worst: f64 = 0.0;
    for m in all.iter().filter(|m| m.setpoint_sequence > 50) {
        let t = (m.setpoint_sequence - 1) as f64 * 1e-3;
        let error = m.speed_rad_s - profile(target, ramp_s, t).0;
        worst = worst.max(error.abs());
    }
    let mean = steady.iter().map(|m| m.speed_rad_s).sum::<f64>() / steady.len() as f64;
    println!(
        "{} measurements; worst tracking error {worst:.3} rad/s; steady mean {mean:.3} rad/s; \
         last set-point {last_seq}, last echoed {}; stats {stats:?}",
        all.len(),
        latest.setpoint_sequence
    );
    assert!(worst < 3.0, "worst tracking error {worst} rad/s");
    assert!(!steady.is_empty());
    assert!((mean - target).abs() < 1.0, "steady mean {mean}");
    for m in &steady {
        assert!((m.speed_rad_s - target).abs() < 3.0, "{m:?}");
        assert_eq!(m.status & status::DYNO_FAULT, 0, "{m:?}");
    }
    // The echo names recent set-points and never goes backwards.
    assert!(latest.setpoint_sequence <= last_seq);
    assert!(
        latest.setpoint_sequence + 50 >= last_seq,
        "echo {} vs last {last_seq}",
        latest.setpoint_sequence
    );
    for pair in all.windows(2) {
        assert!(pair[1].setpoint_sequence >= pair[0].setpoint_sequence);
    }
    assert!(stats.setpoints_received >= last_seq / 2, "{stats:?}");
    assert_eq!(stats.safe_stops, 0);
    assert_eq!(stats.rejected, 0);
    // Bound to the run from its first set-point on.
    assert!(steady.iter().all(|m| m.run_id == RUN));
}

/// A second daemon that starts publishing during a run (another run id, 40 rad/s more) is
/// refused: the dyno keeps following the bound run, and every refusal is counted.
#[test]
fn setpoints_of_another_run_are_refused_while_the_bed_is_bound() {
    let (target, ramp_s) = (30.0, 0.3);
    let rig = Rig::start("rt_foreign", stall_tolerant());
    let mut publisher = rig.setpoint_publisher();
    let mut second = rig.setpoint_publisher();
    let mut steady_since = None;
    let mut foreign_sent = 0u64;
    let own_sent = publish(&mut publisher, RUN, 1, 1.0, (target, ramp_s), |seq| {
        if seq > 100 {
            let sp = DynoSetpoint {
                header: Header::new(seq + 5, 0),
                test_time_s: seq as f64 * 1e-3,
                speed_rad_s: target + 40.0,
                acceleration_rad_s2: 0.0,
                hold_s: 1e-3,
                mode: SetpointMode::Speed,
                run_id: RUN + 1,
            };
            second.put(&sp).unwrap();
            foreign_sent += 1;
        }
        if seq == 800 {
            steady_since = Some(Instant::now());
        }
    });
    let steady = rig.since(steady_since.unwrap());
    let stats = rig.finish();
    let mean = steady.iter().map(|m| m.speed_rad_s).sum::<f64>() / steady.len() as f64;
    println!("steady mean {mean:.3} rad/s, {foreign_sent} foreign sent; {stats:?}");
    assert!((mean - target).abs() < 1.0, "steady mean {mean}");
    assert!(steady.iter().all(|m| m.run_id == RUN));
    // Every foreign set-point that arrived was refused. Under load Zenoh drops (or the bed
    // finds stale) some of both publishers' set-points alike (one session, one rate; measured
    // beside a build: 81 % of the bound run's accepted, 79 % of the foreign refused): the
    // share refused is at least 0.9 of the share accepted.
    let (own_sent, foreign_sent) = ((own_sent - 1) as f64, foreign_sent as f64);
    let accepted_share = stats.setpoints_received as f64 / own_sent;
    let refused_share = stats.other_run as f64 / foreign_sent;
    assert!(stats.other_run as f64 <= foreign_sent, "{stats:?}");
    assert!(
        refused_share >= 0.9 * accepted_share,
        "{refused_share:.3} of {foreign_sent} foreign refused, {accepted_share:.3} of {own_sent} accepted: {stats:?}"
    );
    assert_eq!(stats.rejected, stats.other_run, "{stats:?}");
}

/// After a safe stop of its own (no set-point for its 100 ms timeout) the bed ends the run: the
/// same run's set-points, when they come back, are refused and the dyno goes on ramping down;
/// only a new run moves it again.
#[test]
fn after_its_own_safe_stop_the_bed_does_not_resume_the_run_but_takes_a_new_one() {
    let rig = Rig::start("rt_no_resume", BedOptions::default());
    let mut publisher = rig.setpoint_publisher();
    let first = publish(&mut publisher, RUN, 1, 0.5, (20.0, 0.2), |_| {});
    thread::sleep(Duration::from_millis(300));
    let back = Instant::now();
    let next = publish(&mut publisher, RUN, first, 0.5, (20.0, 0.0), |_| {});
    let again = rig.since(back);
    let new_run = Instant::now();
    let new_next = publish(&mut publisher, RUN + 1, 1, 0.6, (20.0, 0.2), |_| {});
    let new = rig.since(new_run);
    let stats = rig.finish();
    println!("{stats:?}");
    assert_eq!(stats.safe_stops, 1, "{stats:?}");
    // While the ended run's set-points came back: no run, none applied, still ramping down.
    assert!(again.iter().all(|m| m.run_id == 0), "not bound");
    assert!(again.iter().all(|m| m.setpoint_sequence < first));
    let (v0, v1) = (again[0].speed_rad_s, again.last().unwrap().speed_rad_s);
    assert!(v1 < v0 - 5.0 && v0 < 20.0, "{v0} -> {v1} rad/s");
    // Every one of them that arrived was refused. Under load Zenoh drops (or the bed finds
    // stale) some set-points of both runs alike (measured beside two builds: 91 % of the bound
    // runs' accepted, 88 % of the ended run's refused): the share refused is at least 0.9 of
    // the share accepted.
    let (ended, bound) = ((next - first) as f64, (first - 1 + new_next - 1) as f64);
    let refused_share = stats.other_run as f64 / ended;
    let accepted_share = stats.setpoints_received as f64 / bound;
    assert!(
        refused_share >= 0.9 * accepted_share,
        "{refused_share:.3} of {ended} refused, {accepted_share:.3} of {bound} accepted: {stats:?}"
    );
    // A new run is bound and followed.
    let tail = &new[new.len() - 100..];
    assert!(tail.iter().all(|m| m.run_id == RUN + 1));
    assert!(tail.iter().all(|m| (m.speed_rad_s - 20.0).abs() < 3.0));
}

/// In `setpoint` mode every set-point is answered with a measurement echoing it, and the
/// measurements stay in order although two threads publish them. Each set-point is sent once
/// the previous one was echoed, so no two of them are ever pending at once. The bed runs at
/// its slowest rate: on its clock alone the 200 echoes would take 10 s.
#[test]
fn in_setpoint_mode_every_setpoint_gets_a_measurement_echoing_it() {
    const SETPOINTS: u64 = 200;
    let options = BedOptions {
        rate_hz: MIN_RATE_HZ,
        telemetry_rate_hz: MIN_RATE_HZ,
        publish: Publish::Setpoint,
        ..Default::default()
    };
    let rig = Rig::start("rt_answer", options);
    let mut publisher = rig.setpoint_publisher();
    while !publisher.has_subscribers() {
        thread::sleep(Duration::from_millis(5));
    }
    let timeout = Instant::now() + Duration::from_secs(10);
    for sequence in 1..=SETPOINTS {
        let sp = DynoSetpoint {
            header: Header::new(sequence, 0),
            test_time_s: sequence as f64 * 1e-3,
            speed_rad_s: 0.0,
            acceleration_rad_s2: 0.0,
            hold_s: 1e-3,
            mode: SetpointMode::Speed,
            run_id: RUN,
        };
        publisher.put(&sp).unwrap();
        while rig.latest().setpoint_sequence < sequence {
            assert!(Instant::now() < timeout, "no answer to {sequence}");
            thread::sleep(Duration::from_micros(200));
        }
    }
    let received: Vec<DynoMeasurement> = rig
        .received
        .lock()
        .unwrap()
        .iter()
        .map(|(_, m)| *m)
        .collect();
    let stats = rig.finish();

    let echoed: std::collections::BTreeSet<u64> =
        received.iter().map(|m| m.setpoint_sequence).collect();
    assert_eq!(echoed, (0..=SETPOINTS).collect(), "{stats:?}");
    assert_eq!(stats.setpoints_received, SETPOINTS, "{stats:?}");
    assert_eq!(stats.rejected, 0, "{stats:?}");
    assert!(stats.measurements >= received.len() as u64, "{stats:?}");
    // Answers: more measurements than periods (on the clock alone they are equal).
    assert!(stats.measurements > stats.steps, "{stats:?}");
    for pair in received.windows(2) {
        assert!(
            pair[1].header.sequence_number > pair[0].header.sequence_number,
            "{pair:?}"
        );
        assert!(
            pair[1].setpoint_sequence >= pair[0].setpoint_sequence,
            "{pair:?}"
        );
        assert!(pair[1].bed_time_s >= pair[0].bed_time_s, "{pair:?}");
    }
}

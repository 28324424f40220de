//! The real-time bed over real Zenoh sessions on 127.0.0.1: its own rate without set-points,
//! following a set-point ramp, and the safe stop when the set-points stop or the daemon's
//! liveliness token disappears.
//!
//! Timing is checked only in broad bands; rates and decelerations are measured against the
//! bed's own time (`bed_time_s`), which advances by exactly one period per measurement.

mod common;

use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use bed_sim::realtime::{serve_realtime, RealtimeOptions, RealtimeStats};
use bed_sim::rt::PeriodTimer;
use ptb_protocol::{decode, encode, keys, status, DynoMeasurement, DynoSetpoint, Header};
use ptb_protocol::{Message, SetpointMode};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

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
    node: JoinHandle<Result<RealtimeStats, String>>,
    received: Received,
    _measurements: zenoh::pubsub::Subscriber<()>,
}

impl Rig {
    fn start(bed_id: &'static str, options: RealtimeOptions) -> Rig {
        let serial = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let endpoint = vec![format!("tcp/127.0.0.1:{port}")];
        let bed_session = bed_sim::net::open(&endpoint, &[]).unwrap();
        let client = bed_sim::net::open(&[], &endpoint).unwrap();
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
        let bed = common::bed(common::CONVENTIONAL);
        let node =
            thread::spawn(move || serve_realtime(&bed_session, bed_id, bed, &options, &node_stop));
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

    fn setpoint_publisher(&self) -> zenoh::pubsub::Publisher<'static> {
        self.client
            .declare_publisher(keys::key::<DynoSetpoint>(self.bed_id))
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .unwrap()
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

/// Publishes set-points of [`profile`] at 1 kHz for `duration_s`, sequences from `first_seq`;
/// `during` runs after each publication with the sequence. Returns the next sequence.
fn publish(
    publisher: &zenoh::pubsub::Publisher<'_>,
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
        };
        sp.validate().unwrap();
        publisher.put(encode(&sp)).wait().unwrap();
        during(seq);
        seq += 1;
    }
}

/// Bed time at which the measured speed first falls below `speed_rad_s`.
fn time_below(measurements: &[DynoMeasurement], speed_rad_s: f64) -> f64 {
    measurements
        .iter()
        .find(|m| m.speed_rad_s < speed_rad_s)
        .unwrap_or_else(|| panic!("speed never fell below {speed_rad_s} rad/s"))
        .bed_time_s
}

#[test]
fn without_setpoints_the_bed_holds_still_at_its_own_rate() {
    let rig = Rig::start("rt_idle", RealtimeOptions::default());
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
        assert_ne!(m.status & status::NOT_READY, 0, "{m:?}");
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
    let rig = Rig::start("rt_follow", RealtimeOptions::default());
    let publisher = rig.setpoint_publisher();
    let t0 = Instant::now();
    let mut steady_since = None;
    let next = publish(&publisher, 1, 1.0, (target, ramp_s), |seq| {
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
}

#[test]
fn lost_setpoints_ramp_the_dyno_to_a_stop() {
    let (target, decel) = (40.0, 100.0);
    let options = RealtimeOptions {
        safe_stop_decel_rad_s2: decel,
        ..RealtimeOptions::default()
    };
    let rig = Rig::start("rt_timeout", options);
    let publisher = rig.setpoint_publisher();
    publish(&publisher, 1, 0.6, (target, 0.3), |_| {});
    let stopped = Instant::now();
    let before = rig.latest().speed_rad_s;
    thread::sleep(Duration::from_millis(500));
    let after_500ms = rig.latest().speed_rad_s;
    thread::sleep(Duration::from_millis(300));
    let end = rig.latest().speed_rad_s;
    let ramp = rig.since(stopped);
    let stats = rig.finish();

    // Deceleration in bed time between 30 and 10 rad/s.
    let measured = 20.0 / (time_below(&ramp, 10.0) - time_below(&ramp, 30.0));
    println!(
        "speed {before:.2} rad/s when the set-points stopped, {after_500ms:.2} after 0.5 s, \
         {end:.3} after 0.8 s; deceleration {measured:.1} rad/s² (set {decel}); stats {stats:?}"
    );
    assert!((before - target).abs() < 3.0, "{before}");
    // Timeout 0.1 s, then 0.4 s at 100 rad/s² brings 40 rad/s to 0; allow for slow machines.
    assert!(after_500ms < 25.0, "{after_500ms}");
    assert!(end.abs() < 1.0, "{end}");
    assert!(
        (0.7 * decel..=1.3 * decel).contains(&measured),
        "deceleration {measured}"
    );
    assert_eq!(stats.safe_stops, 1);
}

#[test]
fn losing_the_daemon_token_stops_the_dyno_until_it_returns() {
    let (target, decel) = (20.0, 100.0);
    let options = RealtimeOptions {
        safe_stop_decel_rad_s2: decel,
        ..RealtimeOptions::default()
    };
    let rig = Rig::start("rt_daemon", options);
    let daemon_token = |rig: &Rig| {
        rig.client
            .liveliness()
            .declare_token(keys::daemon_liveliness(rig.bed_id))
            .wait()
            .unwrap()
    };
    let token = daemon_token(&rig);
    let publisher = rig.setpoint_publisher();
    let mut seq = publish(&publisher, 1, 0.4, (target, 0.2), |_| {});
    let before = rig.latest();
    drop(token);
    // Set-points keep coming, but without the daemon's token the bed stops.
    seq = publish(&publisher, seq, 0.4, (target, 0.0), |_| {});
    let stopped = rig.latest();
    let _token = daemon_token(&rig);
    thread::sleep(Duration::from_millis(50));
    let last = publish(&publisher, seq, 0.3, (target, 0.0), |_| {}) - 1;
    let resumed = rig.latest();
    let stats = rig.finish();

    println!(
        "speed {:.2} with the daemon, {:.2} 0.4 s after losing it (echo {} of {seq}), \
         {:.2} after it returned (echo {} of {last}); stats {stats:?}",
        before.speed_rad_s,
        stopped.speed_rad_s,
        stopped.setpoint_sequence,
        resumed.speed_rad_s,
        resumed.setpoint_sequence
    );
    assert!((before.speed_rad_s - target).abs() < 3.0, "{before:?}");
    assert!(stopped.speed_rad_s < 5.0, "{stopped:?}");
    // While stopped, the echo stays at the last set-point applied.
    assert!(stopped.setpoint_sequence + 100 < seq, "{stopped:?}");
    assert!(resumed.setpoint_sequence + 50 >= last, "{resumed:?}");
    assert!(resumed.speed_rad_s > 10.0, "{resumed:?}");
    assert_eq!(stats.safe_stops, 1);
}

//! The bed on Zenoh in real time, as a real dynamometer runs: its own clock and loop rate,
//! following whatever set-points arrive.
//!
//! The Zenoh callbacks decode the set-points and pedals and keep only the newest of each (by
//! `header.sequence_number`) with its monotonic receive time in an [`AtomicCell`]; the loop thread
//! never waits for the network. Each period (absolute deadlines, [`PeriodTimer`]) the loop
//! reads the newest set-point and pedals (zero-order hold), steps the bed by exactly one
//! period, and publishes a [`DynoMeasurement`] as [`RealtimeOptions::publish`] says (and
//! [`PowertrainTelemetry`] at its own rate).
//!
//! When measurements are published ([`Publish`]; the physics is the same in both modes):
//! - `clock` (default): once per period, after the step, echoing the set-point applied in that
//!   period. A new set-point waits for the bed's next tick: half a period on average.
//! - `setpoint`: as a dyno controller whose fieldbus cycle the automation system triggers. The
//!   set-point callback answers every newly accepted set-point at once with the newest
//!   period's measurement, echoing that set-point; the loop still steps on its own clock and
//!   publishes on it only in periods in which no measurement went out (before the first
//!   set-point, after they stop), so a bed nobody triggers still reports at its rate, and
//!   one that is triggered does not follow the answer with a second, later measurement of the
//!   same set-point (the daemon samples the newest measurement it has). Measurements may come
//!   faster than the bed's rate, and `setpoint_sequence` names the newest set-point received,
//!   also one a safe stop ignores.
//!
//! Neither side waits for the other. After each step the loop writes the period's measured
//! values into a [`seqlock`] (wait-free for the writer), and every measurement publishes them
//! from there, so it always shows one period's state. The loop's publication and the answers
//! go through a [`HandOff`]: a thread that finds the other one publishing leaves its job to it
//! (at most one `put` later) instead of waiting, which also keeps `header.sequence_number`,
//! `bed_time_s` and `setpoint_sequence` in publication order. The answer is put from Zenoh's
//! callback itself, without a thread switch, as in a raw ping-pong: waking the loop thread to
//! publish would add a wake-up and depend on that thread being scheduled at once.
//!
//! Safe reaction, on the bed's own authority:
//! - before the first set-point the dyno holds 0 rad/s with the pedals released and the
//!   powertrain in neutral;
//! - a set-point older than [`RealtimeOptions::setpoint_timeout_s`], a `SAFE_STOP` set-point,
//!   or the loss of the daemon's liveliness token (once it has been seen alive) starts a safe
//!   stop: pedals released, neutral, and the dyno's speed set-point ramps from the current dyno
//!   speed to standstill at [`RealtimeOptions::safe_stop_decel_rad_s2`], then holds 0;
//! - a fresh `SPEED` set-point received after the safe stop began, with the daemon alive,
//!   resumes normal operation.
//!
//! An `IDLE` set-point (dyno unpowered) cannot be simulated by the bed's speed-controlled dyno:
//! the bed ramps to standstill as in a safe stop and holds there (not counted as a safe stop).

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crossbeam_utils::atomic::AtomicCell;
use ptb_protocol::{
    decode, encode_into, keys, DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, Header,
    Message, SetpointMode,
};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::node::{telemetry_message, BedOutputs};
use crate::rt::{
    monotonic_ns, seqlock, setup_current_thread, HandOff, PeriodTimer, SeqReader, Turn,
};
use crate::{Bed, BedInput};

/// Highest accepted loop rate, Hz (the bed's shortest intended step is 0.1 ms).
const MAX_RATE_HZ: f64 = 10_000.0;
/// Lowest accepted loop rate, Hz (the bed's longest intended step is 50 ms).
const MIN_RATE_HZ: f64 = 20.0;

/// When the real-time bed publishes its measurements (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Publish {
    /// Once per period of the bed's clock.
    #[default]
    Clock,
    /// At once in answer to every newly arrived set-point, and on the clock in periods without
    /// one.
    Setpoint,
}

impl FromStr for Publish {
    type Err = String;

    /// `clock` or `setpoint`; the error names the field, the value and the rule.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "clock" => Ok(Self::Clock),
            "setpoint" => Ok(Self::Setpoint),
            _ => Err(format!("publish = {s:?}: must be `clock` or `setpoint`")),
        }
    }
}

impl fmt::Display for Publish {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Clock => "clock",
            Self::Setpoint => "setpoint",
        })
    }
}

/// Settings of the real-time loop.
#[derive(Debug, Clone, PartialEq)]
pub struct RealtimeOptions {
    /// Loop (and measurement) rate, Hz; the bed advances by exactly `1 / rate_hz` per period.
    pub rate_hz: f64,
    /// Telemetry rate, Hz (at most `rate_hz`; published every `round(rate_hz /
    /// telemetry_rate_hz)` periods).
    pub telemetry_rate_hz: f64,
    /// A set-point (or pedals) older than this is stale, s: stale set-points start a safe stop,
    /// stale pedals are released.
    pub setpoint_timeout_s: f64,
    /// Deceleration of the safe-stop ramp, rad/s².
    pub safe_stop_decel_rad_s2: f64,
    /// SCHED_FIFO priority of the loop thread, 1-99; 0 keeps normal scheduling.
    pub rt_priority: i32,
    /// CPU to pin the loop thread to.
    pub cpu: Option<usize>,
    /// Busy-wait before each deadline, µs.
    pub spin_us: u64,
    /// When measurements are published. Every value of the enum is valid; text is checked
    /// where it is parsed ([`Publish::from_str`]).
    pub publish: Publish,
}

impl Default for RealtimeOptions {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            telemetry_rate_hz: 100.0,
            setpoint_timeout_s: 0.1,
            safe_stop_decel_rad_s2: 20.0,
            rt_priority: 0,
            cpu: None,
            spin_us: 50,
            publish: Publish::Clock,
        }
    }
}

impl RealtimeOptions {
    /// Checks every field; the error names the field, its value and the rule.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate_hz.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&self.rate_hz)) {
            return Err(format!(
                "rate_hz = {}: must be in {MIN_RATE_HZ}..={MAX_RATE_HZ} Hz",
                self.rate_hz
            ));
        }
        if !(self.telemetry_rate_hz.is_finite()
            && self.telemetry_rate_hz > 0.0
            && self.telemetry_rate_hz <= self.rate_hz)
        {
            return Err(format!(
                "telemetry_rate_hz = {}: must be > 0 and at most rate_hz ({} Hz)",
                self.telemetry_rate_hz, self.rate_hz
            ));
        }
        if !(self.setpoint_timeout_s.is_finite()
            && self.setpoint_timeout_s > 0.0
            && self.setpoint_timeout_s <= 10.0)
        {
            return Err(format!(
                "setpoint_timeout_s = {}: must be > 0 and at most 10 s",
                self.setpoint_timeout_s
            ));
        }
        if !(self.safe_stop_decel_rad_s2.is_finite() && self.safe_stop_decel_rad_s2 > 0.0) {
            return Err(format!(
                "safe_stop_decel_rad_s2 = {}: must be a positive finite number",
                self.safe_stop_decel_rad_s2
            ));
        }
        if !(0..=99).contains(&self.rt_priority) {
            return Err(format!(
                "rt_priority = {}: must be 0 (normal scheduling) or a SCHED_FIFO priority 1-99",
                self.rt_priority
            ));
        }
        let period_us = 1e6 / self.rate_hz;
        if self.spin_us as f64 > period_us {
            return Err(format!(
                "spin_us = {}: must be at most the period ({period_us} µs at rate_hz {})",
                self.spin_us, self.rate_hz
            ));
        }
        Ok(())
    }
}

/// What the real-time loop did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RealtimeStats {
    /// Periods simulated.
    pub steps: u64,
    /// Measurements published (or attempted): one per period in `clock` mode; in `setpoint`
    /// mode one per answer plus one per period without an answer.
    pub measurements: u64,
    /// Messages dropped: not decodable, failing validation, or older than the newest one.
    pub rejected: u64,
    /// Safe stops entered.
    pub safe_stops: u64,
    /// Set-points accepted.
    pub setpoints_received: u64,
}

/// A message with its monotonic receive time.
#[derive(Debug, Clone, Copy)]
struct Stamped<M> {
    msg: M,
    received_ns: u64,
}

/// Daemon liveliness as the loop sees it.
const DAEMON_UNSEEN: u8 = 0;
const DAEMON_ALIVE: u8 = 1;
const DAEMON_LOST: u8 = 2;

/// Words of a [`Snapshot`] in the seqlock.
const SNAPSHOT_WORDS: usize = 5;

/// The loop's newest period, as every measurement publishes it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Snapshot {
    /// Periods simulated so far (0: nothing measured yet).
    steps: u64,
    bed_time_s: f64,
    shaft_torque_nm: f64,
    speed_rad_s: f64,
    status: u32,
}

impl Snapshot {
    fn to_words(self) -> [u64; SNAPSHOT_WORDS] {
        [
            self.steps,
            self.bed_time_s.to_bits(),
            self.shaft_torque_nm.to_bits(),
            self.speed_rad_s.to_bits(),
            u64::from(self.status),
        ]
    }

    fn from_words(w: [u64; SNAPSHOT_WORDS]) -> Self {
        Self {
            steps: w[0],
            bed_time_s: f64::from_bits(w[1]),
            shaft_torque_nm: f64::from_bits(w[2]),
            speed_rad_s: f64::from_bits(w[3]),
            status: w[4] as u32,
        }
    }
}

/// What a measurement's `setpoint_sequence` names.
#[derive(Debug, Clone, Copy)]
enum Echo {
    /// The set-point the loop applied in the period (`clock` mode).
    Applied(u64),
    /// The newest set-point received (`setpoint` mode).
    Newest,
}

/// What the Zenoh callbacks and the loop share.
struct Shared {
    bed_id: String,
    setpoint: AtomicCell<Option<Stamped<DynoSetpoint>>>,
    pedals: AtomicCell<Option<Stamped<DriverPedals>>>,
    rejected: AtomicU64,
    setpoints_received: AtomicU64,
    daemon: AtomicU8,
    /// The publishers and the bed's liveliness token.
    outputs: BedOutputs,
    /// The newest period, written by the loop.
    snapshot: SeqReader<SNAPSHOT_WORDS>,
    /// Lets one thread at a time publish measurements.
    hand_off: HandOff,
    /// Measurements published (or attempted) = the newest `header.sequence_number`.
    measurements: AtomicU64,
    publish_failed: AtomicBool,
}

impl Shared {
    /// Decodes `bytes` and keeps it in `cell` if it is newer than what the cell holds (or what
    /// the cell holds is stale, so a restarted publisher counting from 0 again is heard).
    fn offer<M: Message + Copy>(
        &self,
        cell: &AtomicCell<Option<Stamped<M>>>,
        bytes: &[u8],
        stale_ns: u64,
    ) -> bool {
        let msg = match decode::<M>(bytes) {
            Ok(m) => m,
            Err(_) => {
                self.rejected.fetch_add(1, Ordering::Relaxed);
                return false;
            }
        };
        let received_ns = monotonic_ns();
        // One callback at a time per subscriber, and the loop only reads: load + store is safe.
        if let Some(old) = cell.load() {
            let fresh = received_ns.saturating_sub(old.received_ns) <= stale_ns;
            if fresh && msg.header().sequence_number <= old.msg.header().sequence_number {
                self.rejected.fetch_add(1, Ordering::Relaxed);
                return false;
            }
        }
        cell.store(Some(Stamped { msg, received_ns }));
        true
    }

    /// Publishes the newest period echoing `echo` (nothing before the first period). Runs only
    /// in the holder of `hand_off`, so measurements go out in the order of their sequences.
    fn publish(&self, echo: Echo, buf: &mut Vec<u8>) {
        let s = Snapshot::from_words(self.snapshot.read());
        if s.steps == 0 {
            return;
        }
        let setpoint_sequence = match echo {
            Echo::Applied(sequence) => sequence,
            Echo::Newest => self
                .setpoint
                .load()
                .map_or(0, |sp| sp.msg.header.sequence_number),
        };
        let sequence = self.measurements.fetch_add(1, Ordering::Relaxed) + 1;
        let m = DynoMeasurement {
            header: Header::new(sequence, wall_time_ns()),
            setpoint_sequence,
            bed_time_s: s.bed_time_s,
            shaft_torque_nm: s.shaft_torque_nm,
            speed_rad_s: s.speed_rad_s,
            status: s.status,
        };
        encode_into(&m, buf);
        self.report(self.outputs.measurement.put(buf.as_slice()).wait());
    }

    /// The loop's measurement of a period, unless an answer is going out right now (then that
    /// one is the period's); then the answers requested meanwhile.
    fn publish_period(&self, echo: Echo, buf: &mut Vec<u8>) {
        self.hand_off.try_run(|turn| {
            let echo = match turn {
                Turn::Own => echo,
                Turn::Request => Echo::Newest,
            };
            self.publish(echo, buf);
        });
    }

    /// Answers a newly accepted set-point: now, or through the thread publishing right now,
    /// right after its own measurement (never waiting for it).
    fn answer(&self) {
        let mut buf = Vec::new();
        self.hand_off
            .request(|_| self.publish(Echo::Newest, &mut buf));
    }

    /// Logs the first failed publication; the dyno keeps control without the network.
    fn report(&self, result: zenoh::Result<()>) {
        if let Err(e) = result {
            if !self.publish_failed.swap(true, Ordering::Relaxed) {
                tracing::warn!(
                    bed_id = self.bed_id,
                    "publishing failed (further failures not logged): {e}"
                );
            }
        }
    }
}

/// Why a safe stop began.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StopReason {
    Timeout,
    Commanded,
    DaemonLost,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StopReason::Timeout => "no fresh set-point",
            StopReason::Commanded => "SAFE_STOP set-point",
            StopReason::DaemonLost => "daemon liveliness lost",
        })
    }
}

/// The loop's operating state.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// No set-point yet: hold 0 rad/s, pedals released, neutral.
    Waiting,
    /// Following the newest set-point.
    Following,
    /// IDLE set-point: ramp to standstill and hold.
    Idle,
    /// Safe stop since the given monotonic time.
    SafeStop { since_ns: u64 },
}

fn wall_time_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Speed and acceleration for one step of the ramp from `speed_rad_s` to 0 at `decel`, and the
/// ramp speed at the end of the step.
fn ramp_step(speed_rad_s: f64, decel: f64, dt_s: f64) -> (f64, f64) {
    let delta = decel * dt_s;
    if speed_rad_s.abs() <= delta {
        (-speed_rad_s / dt_s, 0.0)
    } else {
        let sign = speed_rad_s.signum();
        (-sign * decel, speed_rad_s - sign * delta)
    }
}

/// Serves `bed` as bed `bed_id` on `session` in real time until `stop` is set; the loop runs
/// on the calling thread (which it sets up with [`setup_current_thread`]).
///
/// # Errors
/// Invalid options (naming the field) or a Zenoh declaration that fails. Failed publications
/// are logged once and do not stop the loop: the dyno must keep control without the network.
pub fn serve_realtime(
    session: &Session,
    bed_id: &str,
    mut bed: Bed,
    options: &RealtimeOptions,
    stop: &AtomicBool,
) -> Result<RealtimeStats, String> {
    options.validate()?;
    let z = |e: zenoh::Error| e.to_string();
    let stale_ns = (options.setpoint_timeout_s * 1e9) as u64;
    let (mut snapshot, snapshot_reader) = seqlock([0; SNAPSHOT_WORDS]);
    let shared = Arc::new(Shared {
        bed_id: bed_id.to_owned(),
        setpoint: AtomicCell::new(None),
        pedals: AtomicCell::new(None),
        rejected: AtomicU64::new(0),
        setpoints_received: AtomicU64::new(0),
        daemon: AtomicU8::new(DAEMON_UNSEEN),
        outputs: BedOutputs::declare(session, bed_id)?,
        snapshot: snapshot_reader,
        hand_off: HandOff::default(),
        measurements: AtomicU64::new(0),
        publish_failed: AtomicBool::new(false),
    });

    let sh = Arc::clone(&shared);
    let answer = options.publish == Publish::Setpoint;
    let setpoints = session
        .declare_subscriber(keys::key::<DynoSetpoint>(bed_id))
        .callback(move |s| {
            if sh.offer(&sh.setpoint, &s.payload().to_bytes(), stale_ns) {
                sh.setpoints_received.fetch_add(1, Ordering::Relaxed);
                if answer {
                    sh.answer();
                }
            }
        })
        .wait()
        .map_err(z)?;
    let sh = Arc::clone(&shared);
    let _pedals = session
        .declare_subscriber(keys::key::<DriverPedals>(bed_id))
        .callback(move |s| {
            sh.offer(&sh.pedals, &s.payload().to_bytes(), stale_ns);
        })
        .wait()
        .map_err(z)?;
    let sh = Arc::clone(&shared);
    let _daemon = session
        .liveliness()
        .declare_subscriber(keys::daemon_liveliness(bed_id))
        .history(true)
        .callback(move |s| match s.kind() {
            SampleKind::Put => sh.daemon.store(DAEMON_ALIVE, Ordering::Relaxed),
            SampleKind::Delete => {
                // Only a daemon seen alive can be lost.
                let _ = sh.daemon.compare_exchange(
                    DAEMON_ALIVE,
                    DAEMON_LOST,
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                );
            }
        })
        .wait()
        .map_err(z)?;
    let rt = setup_current_thread(options.rt_priority, options.cpu);
    tracing::info!(bed_id, rate_hz = options.rate_hz, "real-time loop: {rt}");

    let dt_s = 1.0 / options.rate_hz;
    let telemetry_every = (options.rate_hz / options.telemetry_rate_hz)
        .round()
        .max(1.0) as u64;
    let decel = options.safe_stop_decel_rad_s2;
    let released = |drive: bool| BedInput {
        setpoint_speed_rad_s: 0.0,
        setpoint_acceleration_rad_s2: 0.0,
        accelerator: 0.0,
        brake: 0.0,
        drive,
    };

    let mut stats = RealtimeStats::default();
    let mut mode = Mode::Waiting;
    let mut ramp_rad_s = 0.0;
    let mut applied_sequence = 0u64;
    let mut dyno_speed_rad_s = 0.0;
    let mut telemetry_sequence = 0u64;
    // Measurements published when the previous period's own publication was done.
    let mut published_before = 0u64;
    let mut max_jitter_ns = 0u64;
    let (mut measurement_buf, mut telemetry_buf) =
        (Vec::with_capacity(128), Vec::with_capacity(128));

    let mut timer = PeriodTimer::new(
        Duration::from_secs_f64(dt_s),
        Duration::from_micros(options.spin_us),
    );
    while !stop.load(Ordering::Relaxed) {
        let tick = timer.wait();
        max_jitter_ns = max_jitter_ns.max(tick.jitter_ns());
        let now_ns = tick.woke_ns;
        let setpoint = shared.setpoint.load();
        let pedals = shared.pedals.load();
        let daemon_lost = shared.daemon.load(Ordering::Relaxed) == DAEMON_LOST;
        let is_fresh = |received_ns: u64| now_ns.saturating_sub(received_ns) <= stale_ns;

        // The state transitions of this period.
        let previous = mode;
        mode = match (mode, setpoint) {
            (Mode::Waiting, None) => Mode::Waiting,
            (Mode::SafeStop { since_ns }, Some(sp)) => {
                let resume = sp.received_ns > since_ns
                    && is_fresh(sp.received_ns)
                    && sp.msg.mode == SetpointMode::Speed
                    && !daemon_lost;
                if resume {
                    tracing::info!(
                        bed_id,
                        sequence = sp.msg.header.sequence_number,
                        "safe stop left"
                    );
                    Mode::Following
                } else {
                    mode
                }
            }
            (Mode::SafeStop { .. }, None) => mode,
            (_, None) => Mode::Waiting, // unreachable: set-points are never cleared
            (_, Some(sp)) => {
                let reason = if daemon_lost {
                    Some(StopReason::DaemonLost)
                } else if !is_fresh(sp.received_ns) {
                    Some(StopReason::Timeout)
                } else if sp.msg.mode == SetpointMode::SafeStop {
                    Some(StopReason::Commanded)
                } else {
                    None
                };
                match (reason, sp.msg.mode) {
                    (Some(reason), _) => {
                        stats.safe_stops += 1;
                        tracing::warn!(
                            bed_id,
                            dyno_speed_rad_s,
                            setpoint_sequence = sp.msg.header.sequence_number,
                            "safe stop: {reason}; ramping the dyno to standstill at {decel} rad/s²"
                        );
                        Mode::SafeStop { since_ns: now_ns }
                    }
                    (None, SetpointMode::Idle) => Mode::Idle,
                    (None, _) => Mode::Following,
                }
            }
        };
        let ramping = |m: Mode| matches!(m, Mode::Idle | Mode::SafeStop { .. });
        if ramping(mode) && !ramping(previous) {
            ramp_rad_s = dyno_speed_rad_s;
        }

        let input = match (mode, setpoint) {
            (Mode::Following, Some(sp)) => {
                applied_sequence = sp.msg.header.sequence_number;
                let age_s = now_ns.saturating_sub(sp.received_ns) as f64 * 1e-9;
                let (accelerator, brake, drive) = match pedals {
                    Some(p) if is_fresh(p.received_ns) => (
                        p.msg.accelerator,
                        p.msg.brake,
                        p.msg.drive_mode == DriveMode::Drive,
                    ),
                    _ => (0.0, 0.0, false),
                };
                BedInput {
                    setpoint_speed_rad_s: sp.msg.speed_rad_s + sp.msg.acceleration_rad_s2 * age_s,
                    setpoint_acceleration_rad_s2: sp.msg.acceleration_rad_s2,
                    accelerator,
                    brake,
                    drive,
                }
            }
            (Mode::Idle | Mode::SafeStop { .. }, _) => {
                if let Some(sp) = setpoint {
                    // A SAFE_STOP or IDLE set-point is being obeyed.
                    if is_fresh(sp.received_ns) && sp.msg.mode != SetpointMode::Speed {
                        applied_sequence = sp.msg.header.sequence_number;
                    }
                }
                let (acceleration, next) = ramp_step(ramp_rad_s, decel, dt_s);
                let input = BedInput {
                    setpoint_speed_rad_s: ramp_rad_s,
                    setpoint_acceleration_rad_s2: acceleration,
                    ..released(false)
                };
                ramp_rad_s = next;
                input
            }
            _ => released(false),
        };

        let out = bed.step(&input, dt_s);
        dyno_speed_rad_s = out.dyno_speed_rad_s;
        stats.steps += 1;
        snapshot.write(
            Snapshot {
                steps: stats.steps,
                bed_time_s: bed.time_s(),
                shaft_torque_nm: out.shaft_torque_nm,
                speed_rad_s: out.dyno_speed_rad_s,
                status: out.status,
            }
            .to_words(),
        );
        let echo = match options.publish {
            Publish::Clock => Some(Echo::Applied(applied_sequence)),
            Publish::Setpoint => (shared.measurements.load(Ordering::Relaxed) == published_before)
                .then_some(Echo::Newest),
        };
        if let Some(echo) = echo {
            shared.publish_period(echo, &mut measurement_buf);
        }
        published_before = shared.measurements.load(Ordering::Relaxed);
        if stats.steps % telemetry_every == 0 {
            telemetry_sequence += 1;
            encode_into(
                &telemetry_message(
                    &out.telemetry,
                    telemetry_sequence,
                    bed.time_s(),
                    wall_time_ns(),
                ),
                &mut telemetry_buf,
            );
            shared.report(
                shared
                    .outputs
                    .telemetry
                    .put(telemetry_buf.as_slice())
                    .wait(),
            );
        }
    }
    // No more set-points, so no more answers: the counts are final.
    drop(setpoints);
    stats.rejected = shared.rejected.load(Ordering::Relaxed);
    stats.setpoints_received = shared.setpoints_received.load(Ordering::Relaxed);
    stats.measurements = shared.measurements.load(Ordering::Relaxed);
    tracing::info!(
        bed_id,
        steps = stats.steps,
        measurements = stats.measurements,
        max_jitter_us = max_jitter_ns as f64 * 1e-3,
        "real-time loop stopped"
    );
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_errors_name_the_field() {
        assert_eq!(RealtimeOptions::default().validate(), Ok(()));
        let bad = [
            RealtimeOptions {
                rate_hz: 0.0,
                ..Default::default()
            },
            RealtimeOptions {
                telemetry_rate_hz: 2000.0,
                ..Default::default()
            },
            RealtimeOptions {
                setpoint_timeout_s: f64::NAN,
                ..Default::default()
            },
            RealtimeOptions {
                safe_stop_decel_rad_s2: -1.0,
                ..Default::default()
            },
            RealtimeOptions {
                rt_priority: 100,
                ..Default::default()
            },
            RealtimeOptions {
                spin_us: 2000,
                ..Default::default()
            },
        ];
        let fields = [
            "rate_hz",
            "telemetry_rate_hz",
            "setpoint_timeout_s",
            "safe_stop_decel_rad_s2",
            "rt_priority",
            "spin_us",
        ];
        for (options, field) in bad.iter().zip(fields) {
            let e = options.validate().unwrap_err();
            assert!(e.starts_with(&format!("{field} = ")), "{e}");
        }
    }

    #[test]
    fn publish_parses_its_two_names_and_rejects_others_naming_the_field() {
        for publish in [Publish::Clock, Publish::Setpoint] {
            assert_eq!(publish.to_string().parse::<Publish>(), Ok(publish));
            let options = RealtimeOptions {
                publish,
                ..Default::default()
            };
            assert_eq!(options.validate(), Ok(()));
        }
        for bad in ["", "Clock", "set-point", "both"] {
            let e = bad.parse::<Publish>().unwrap_err();
            assert!(e.starts_with("publish = "), "{e}");
        }
    }

    /// In `setpoint` mode every set-point is answered with a measurement echoing it, and the
    /// measurements stay in order although two threads publish them. Each set-point is sent
    /// once the previous one was echoed, so no two of them are ever pending at once. The bed
    /// runs at its slowest rate: on its clock alone the 200 echoes would take 10 s.
    #[test]
    fn in_setpoint_mode_every_setpoint_gets_a_measurement_echoing_it() {
        use std::sync::mpsc;
        use zenoh::qos::{CongestionControl, Priority};

        const BED: &str = "rt_answer";
        const SETPOINTS: u64 = 200;
        let timeout = Duration::from_secs(10);
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .unwrap()
            .port();
        let endpoint = vec![format!("tcp/127.0.0.1:{port}")];
        let bed_session = crate::net::open(&endpoint, &[]).unwrap();
        let client = crate::net::open(&[], &endpoint).unwrap();
        let (tx, rx) = mpsc::channel();
        let _measurements = client
            .declare_subscriber(keys::key::<DynoMeasurement>(BED))
            .callback(move |s| {
                let _ = tx.send(decode::<DynoMeasurement>(&s.payload().to_bytes()).unwrap());
            })
            .wait()
            .unwrap();
        let config = crate::BedConfig::from_toml_str(include_str!(
            "../../configs/bed-sim/conventional.toml"
        ))
        .unwrap();
        let bed = Bed::new(&config).unwrap();
        let options = RealtimeOptions {
            rate_hz: MIN_RATE_HZ,
            telemetry_rate_hz: MIN_RATE_HZ,
            publish: Publish::Setpoint,
            ..Default::default()
        };
        let stop = Arc::new(AtomicBool::new(false));
        let node = {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || serve_realtime(&bed_session, BED, bed, &options, &stop))
        };
        let setpoints = client
            .declare_publisher(keys::key::<DynoSetpoint>(BED))
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .unwrap();
        // The bed is up and hears the set-points.
        let mut received = vec![rx.recv_timeout(timeout).expect("the bed measures")];
        while !setpoints.matching_status().wait().unwrap().matching() {
            std::thread::sleep(Duration::from_millis(5));
        }

        for sequence in 1..=SETPOINTS {
            let sp = DynoSetpoint {
                header: Header::new(sequence, 0),
                test_time_s: sequence as f64 * 1e-3,
                speed_rad_s: 0.0,
                acceleration_rad_s2: 0.0,
                hold_s: 1e-3,
                mode: SetpointMode::Speed,
            };
            setpoints.put(ptb_protocol::encode(&sp)).wait().unwrap();
            loop {
                let m = rx.recv_timeout(timeout).expect("an answer");
                received.push(m);
                if m.setpoint_sequence == sequence {
                    break;
                }
                assert!(
                    m.setpoint_sequence < sequence,
                    "{m:?} before {sequence} was sent"
                );
            }
        }
        stop.store(true, Ordering::Relaxed);
        let stats = node.join().unwrap().unwrap();
        received.extend(rx.try_iter());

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

    #[test]
    fn ramp_reaches_zero_without_overshoot() {
        let (a, next) = ramp_step(1.0, 20.0, 0.001);
        assert_eq!(a, -20.0);
        assert!((next - 0.98).abs() < 1e-12);
        let (a, next) = ramp_step(0.01, 20.0, 0.001);
        assert!((a + 10.0).abs() < 1e-9);
        assert_eq!(next, 0.0);
        let (a, next) = ramp_step(-1.0, 20.0, 0.001);
        assert_eq!(a, 20.0);
        assert!((next + 0.98).abs() < 1e-12);
        assert_eq!(ramp_step(0.0, 20.0, 0.001), (0.0, 0.0));
    }
}

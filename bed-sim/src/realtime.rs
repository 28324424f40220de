//! The bed on Zenoh in real time, as a real dynamometer runs: its own clock and loop rate,
//! following whatever set-points arrive.
//!
//! The Zenoh callbacks decode the set-points and pedals and keep only the newest of each (by
//! `header.sequence`) with its monotonic receive time in an [`AtomicCell`]; the loop thread
//! never waits for the network. Each period (absolute deadlines, [`PeriodTimer`]) the loop
//! reads the newest set-point and pedals (zero-order hold), steps the bed by exactly one
//! period, and publishes a [`DynoMeasurement`] (and [`PowertrainTelemetry`] at its own rate).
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
use crate::rt::{monotonic_ns, setup_current_thread, PeriodTimer};
use crate::{Bed, BedInput};

/// Highest accepted loop rate, Hz (the bed's shortest intended step is 0.1 ms).
const MAX_RATE_HZ: f64 = 10_000.0;
/// Lowest accepted loop rate, Hz (the bed's longest intended step is 50 ms).
const MIN_RATE_HZ: f64 = 20.0;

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
    /// Periods simulated (= measurements published, or attempted).
    pub steps: u64,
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

/// What the Zenoh callbacks hand to the loop.
struct Shared {
    setpoint: AtomicCell<Option<Stamped<DynoSetpoint>>>,
    pedals: AtomicCell<Option<Stamped<DriverPedals>>>,
    rejected: AtomicU64,
    setpoints_received: AtomicU64,
    daemon: AtomicU8,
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
            if fresh && msg.header().sequence <= old.msg.header().sequence {
                self.rejected.fetch_add(1, Ordering::Relaxed);
                return false;
            }
        }
        cell.store(Some(Stamped { msg, received_ns }));
        true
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
    let shared = Arc::new(Shared {
        setpoint: AtomicCell::new(None),
        pedals: AtomicCell::new(None),
        rejected: AtomicU64::new(0),
        setpoints_received: AtomicU64::new(0),
        daemon: AtomicU8::new(DAEMON_UNSEEN),
    });

    let sh = Arc::clone(&shared);
    let _setpoints = session
        .declare_subscriber(keys::key::<DynoSetpoint>(bed_id))
        .callback(move |s| {
            if sh.offer(&sh.setpoint, &s.payload().to_bytes(), stale_ns) {
                sh.setpoints_received.fetch_add(1, Ordering::Relaxed);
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
    let outputs = BedOutputs::declare(session, bed_id)?;
    let (measurement, telemetry) = (&outputs.measurement, &outputs.telemetry);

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
    let mut publish_failed = false;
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
                    tracing::info!(bed_id, sequence = sp.msg.header.sequence, "safe stop left");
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
                            setpoint_sequence = sp.msg.header.sequence,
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
                applied_sequence = sp.msg.header.sequence;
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
                        applied_sequence = sp.msg.header.sequence;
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
        let publish_time_ns = wall_time_ns();
        let m = DynoMeasurement {
            header: Header::new(stats.steps, publish_time_ns),
            setpoint_sequence: applied_sequence,
            bed_time_s: bed.time_s(),
            shaft_torque_nm: out.shaft_torque_nm,
            speed_rad_s: out.dyno_speed_rad_s,
            status: out.status,
        };
        encode_into(&m, &mut measurement_buf);
        let mut result = measurement.put(measurement_buf.as_slice()).wait();
        if stats.steps % telemetry_every == 0 {
            telemetry_sequence += 1;
            encode_into(
                &telemetry_message(
                    &out.telemetry,
                    telemetry_sequence,
                    bed.time_s(),
                    publish_time_ns,
                ),
                &mut telemetry_buf,
            );
            result = result.and(telemetry.put(telemetry_buf.as_slice()).wait());
        }
        if let Err(e) = result {
            if !publish_failed {
                publish_failed = true;
                tracing::warn!(
                    bed_id,
                    "publishing failed (further failures not logged): {e}"
                );
            }
        }
    }
    stats.rejected = shared.rejected.load(Ordering::Relaxed);
    stats.setpoints_received = shared.setpoints_received.load(Ordering::Relaxed);
    tracing::info!(
        bed_id,
        steps = stats.steps,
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

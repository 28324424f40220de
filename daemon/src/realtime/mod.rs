//! Edge: the real-time loop, as ptbd runs in a lab. The control step runs on a thread of its
//! own at a fixed rate with absolute deadlines ([`bed_sim::rt::PeriodTimer`]); it uses the
//! newest measurement it has (zero-order hold, with its age) and never waits for the network:
//! Zenoh callbacks store the newest measurement in a lock-free cell, and the loop publishes
//! with the protocol's real-time QoS (priority RealTime, express, CongestionControl::Drop, so
//! a congested link drops a set-point instead of blocking the loop).
//!
//! Per tick `k`: the measured torque completes step `k − 1` in the controller, the command
//! for step `k` is published. The loop measures itself always (see [`stats`]) and stops
//! safely when the [`watchdog`] fires.

pub mod stats;
pub mod watchdog;

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use bed_sim::rt::{self, PeriodTimer};
use crossbeam_utils::atomic::AtomicCell;
use ptb_protocol::{
    decode, encode_into, keys, DaemonState, DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint,
    Header, LoopStatistics, PowertrainTelemetry, RunPhase, SetpointMode,
};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use self::stats::{LoopStats, TickTiming};
use self::watchdog::{SafeStopRamp, Watchdog, WatchdogEvent};
use crate::controller::{Command, Controller, StepRecord};
use crate::link::lockstep::{control_publisher, wall_time_ns};
use crate::link::LinkError;
use crate::record::{Event, RecordSink, StepRow};
use crate::runner::{summarize, RunInfo};
use crate::summary::Summary;

/// Settings of a real-time run (`[realtime]` in the run configuration; rate and duration come
/// from `[loop]` and the command line).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeOptions {
    /// Control rate, Hz.
    #[serde(skip)]
    pub rate_hz: f64,
    /// Stop after this much test time, s (default: the whole schedule).
    #[serde(skip)]
    pub duration_s: Option<f64>,
    /// SCHED_FIFO priority of the loop thread (0: normal scheduling).
    pub rt_priority: i32,
    /// CPU to pin the loop thread to.
    pub cpu: Option<usize>,
    /// Busy-wait before each deadline, µs.
    pub spin_us: u64,
    /// Watchdog: oldest measurement accepted, ms.
    pub max_measurement_age_ms: f64,
    /// Safe stop: vehicle deceleration of the set-point ramp, m/s².
    pub safe_stop_decel_mps2: f64,
    /// How often the daemon state is published for monitors, Hz.
    pub state_rate_hz: f64,
    /// How long to wait for the bed before the run, s.
    pub startup_timeout_s: f64,
}

impl Default for RealtimeOptions {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            duration_s: None,
            rt_priority: 0,
            cpu: None,
            spin_us: 50,
            max_measurement_age_ms: 50.0,
            safe_stop_decel_mps2: 2.0,
            state_rate_hz: 20.0,
            startup_timeout_s: 10.0,
        }
    }
}

impl RealtimeOptions {
    /// Checks every setting; the error names it and the rule.
    pub fn validate(&self) -> Result<(), String> {
        if !(100.0..=10_000.0).contains(&self.rate_hz) {
            return Err(format!(
                "loop rate {} Hz must be in 100-10000",
                self.rate_hz
            ));
        }
        if self.duration_s.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
            return Err("duration_s must be > 0".into());
        }
        if !(0..=99).contains(&self.rt_priority) {
            return Err(format!(
                "realtime.rt_priority = {} must be in 0-99",
                self.rt_priority
            ));
        }
        let positive = [
            ("max_measurement_age_ms", self.max_measurement_age_ms),
            ("safe_stop_decel_mps2", self.safe_stop_decel_mps2),
            ("state_rate_hz", self.state_rate_hz),
            ("startup_timeout_s", self.startup_timeout_s),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("realtime.{name} = {v} must be > 0"));
            }
        }
        Ok(())
    }
}

/// The newest measurement and when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Received {
    measurement: DynoMeasurement,
    received_ns: u64,
}

/// Shared between the Zenoh callbacks and the loop thread; never locked by the loop.
#[derive(Default)]
struct Inbox {
    measurement: AtomicCell<Option<Received>>,
    telemetry: AtomicCell<Option<PowertrainTelemetry>>,
    bed_alive: AtomicBool,
    rejected: AtomicU64,
}

/// Publication times of recent set-points by sequence, for the round trip.
struct SentRing {
    slots: Vec<(u64, u64)>,
}

impl SentRing {
    const SIZE: usize = 16384;

    fn new() -> Self {
        Self {
            slots: vec![(u64::MAX, 0); Self::SIZE],
        }
    }

    fn record(&mut self, sequence: u64, ns: u64) {
        self.slots[sequence as usize % Self::SIZE] = (sequence, ns);
    }

    fn sent_ns(&self, sequence: u64) -> Option<u64> {
        let (s, ns) = self.slots[sequence as usize % Self::SIZE];
        (s == sequence).then_some(ns)
    }
}

/// The loop's publishers and encode buffer.
struct Outbox {
    setpoint: Publisher<'static>,
    pedals: Publisher<'static>,
    state: Publisher<'static>,
    loop_stats: Publisher<'static>,
    buf: Vec<u8>,
    /// The recording, if any: every state and statistics message published goes to it too.
    record: Option<RecordSink>,
}

impl Outbox {
    /// Hands `event` to the recording, if any (never waits).
    fn record(&self, event: Event) {
        if let Some(sink) = &self.record {
            sink.send(event);
        }
    }

    fn publish_command(
        &mut self,
        step: u64,
        time_s: f64,
        sp: (f64, f64, SetpointMode),
        pedals: (f64, f64),
        hold_s: f64,
    ) -> u64 {
        let now_ns = wall_time_ns();
        let p = DriverPedals {
            header: Header::new(step, now_ns),
            test_time_s: time_s,
            accelerator: pedals.0,
            brake: pedals.1,
            drive_mode: DriveMode::Drive,
        };
        encode_into(&p, &mut self.buf);
        // Drop under congestion: a failed put is a lost set-point, never a blocked loop.
        let _ = self.pedals.put(self.buf.as_slice()).wait();
        let s = DynoSetpoint {
            header: Header::new(step, now_ns),
            test_time_s: time_s,
            speed_rad_s: sp.0,
            acceleration_rad_s2: sp.1,
            hold_s,
            mode: sp.2,
        };
        encode_into(&s, &mut self.buf);
        let sent = rt::monotonic_ns();
        let _ = self.setpoint.put(self.buf.as_slice()).wait();
        sent
    }

    fn publish_state(&mut self, state: DaemonState) {
        encode_into(&state, &mut self.buf);
        let _ = self.state.put(self.buf.as_slice()).wait();
        self.record(Event::State(state));
    }

    fn publish_loop_stats(&mut self, stats: LoopStatistics) {
        encode_into(&stats, &mut self.buf);
        let _ = self.loop_stats.put(self.buf.as_slice()).wait();
        self.record(Event::LoopStatistics(stats));
    }
}

fn transport(e: impl std::fmt::Display) -> LinkError {
    LinkError::Transport(e.to_string())
}

/// What the loop thread hands back.
struct LoopResult {
    controller: Controller,
    stats: LoopStats,
    watchdog: Option<WatchdogEvent>,
    setup: String,
}

/// Runs `controller` in real time against whatever bed answers on `bed_id`.
pub fn run(
    controller: Controller,
    session: &Session,
    bed_id: &str,
    options: &RealtimeOptions,
    info: &RunInfo,
    record: Option<RecordSink>,
) -> Result<Summary, LinkError> {
    options.validate().map_err(LinkError::Transport)?;
    let inbox = Arc::new(Inbox::default());
    let _measurements = {
        let inbox = inbox.clone();
        session
            .declare_subscriber(keys::key::<DynoMeasurement>(bed_id))
            .callback(
                move |s| match decode::<DynoMeasurement>(&s.payload().to_bytes()) {
                    Ok(measurement) => inbox.measurement.store(Some(Received {
                        measurement,
                        received_ns: rt::monotonic_ns(),
                    })),
                    Err(_) => {
                        inbox.rejected.fetch_add(1, Ordering::Relaxed);
                    }
                },
            )
            .wait()
            .map_err(transport)?
    };
    let _telemetry = {
        let inbox = inbox.clone();
        let record = record.clone();
        session
            .declare_subscriber(keys::key::<PowertrainTelemetry>(bed_id))
            .callback(
                move |s| match decode::<PowertrainTelemetry>(&s.payload().to_bytes()) {
                    Ok(t) => {
                        inbox.telemetry.store(Some(t));
                        if let Some(sink) = &record {
                            sink.send(Event::Telemetry(t));
                        }
                    }
                    Err(_) => {
                        inbox.rejected.fetch_add(1, Ordering::Relaxed);
                    }
                },
            )
            .wait()
            .map_err(transport)?
    };
    let _bed_token = {
        let inbox = inbox.clone();
        session
            .liveliness()
            .declare_subscriber(keys::bed_liveliness(bed_id))
            .history(true)
            .callback(move |s| {
                inbox
                    .bed_alive
                    .store(s.kind() == SampleKind::Put, Ordering::Relaxed)
            })
            .wait()
            .map_err(transport)?
    };
    let _daemon_token = session
        .liveliness()
        .declare_token(keys::daemon_liveliness(bed_id))
        .wait()
        .map_err(transport)?;
    let mut outbox = Outbox {
        setpoint: control_publisher::<DynoSetpoint>(session, bed_id)?,
        pedals: control_publisher::<DriverPedals>(session, bed_id)?,
        state: session
            .declare_publisher(keys::key::<DaemonState>(bed_id))
            .priority(Priority::Data)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(transport)?,
        loop_stats: session
            .declare_publisher(keys::key::<LoopStatistics>(bed_id))
            .priority(Priority::Data)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(transport)?,
        buf: Vec::with_capacity(256),
        record: record.clone(),
    };

    // Start only once the bed is alive and measuring.
    let deadline = rt::monotonic_ns() + (options.startup_timeout_s * 1e9) as u64;
    while !(inbox.bed_alive.load(Ordering::Relaxed) && inbox.measurement.load().is_some()) {
        if rt::monotonic_ns() > deadline {
            return Err(LinkError::Transport(format!(
                "bed `{bed_id}` is not alive and measuring after {} s (is it running in real time on the configured endpoints?)",
                options.startup_timeout_s
            )));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let first_telemetry = inbox.telemetry.load();
    let started_ns = rt::monotonic_ns();
    let result = {
        let inbox = inbox.clone();
        let options = options.clone();
        std::thread::Builder::new()
            .name("ptbd-rt".into())
            .spawn(move || control_loop(controller, &inbox, &mut outbox, &options))
            .map_err(transport)?
            .join()
            .map_err(|_| LinkError::Transport("the real-time loop panicked".into()))?
    };
    let wall_time_s = (rt::monotonic_ns() - started_ns) as f64 / 1e9;
    tracing::info!("real-time loop: {}", result.setup);
    let last_telemetry = inbox.telemetry.load();
    let mut summary = summarize(
        &result.controller,
        info,
        first_telemetry,
        last_telemetry,
        inbox.rejected.load(Ordering::Relaxed),
        wall_time_s,
    );
    summary.loop_stats = Some(result.stats.summary(options.rate_hz));
    summary.set_watchdog(result.watchdog);
    Ok(summary)
}

fn state_message(
    step: u64,
    phase: RunPhase,
    controller: &Controller,
    last: Option<&StepRecord>,
    rejected: u64,
) -> DaemonState {
    DaemonState {
        header: Header::new(step, wall_time_ns()),
        phase,
        test_time_s: controller.time_s(),
        target_speed_mps: last.map_or(0.0, |r| r.target.speed_mps),
        vehicle_speed_mps: controller.chassis().speed_mps(),
        gradient_percent: last.map_or(0.0, |r| r.target.gradient_percent),
        wheel_force_n: last.map_or(0.0, |r| r.chassis.wheel_force_n),
        wheel_power_w: last.map_or(0.0, |r| r.chassis.wheel_power_w),
        system_work_j: controller.evaluation().system_work_j(),
        steps: controller.steps(),
        rejected_messages: rejected,
    }
}

/// The loop thread. Allocates nothing per step on ptbd's side (histograms, ring and buffer
/// are sized before the first tick).
fn control_loop(
    mut controller: Controller,
    inbox: &Inbox,
    outbox: &mut Outbox,
    options: &RealtimeOptions,
) -> LoopResult {
    let setup = rt::setup_current_thread(options.rt_priority, options.cpu).to_string();
    let dt_s = controller.dt_s();
    let period_ns = (dt_s * 1e9).round() as u64;
    let total_steps = options.duration_s.map_or(controller.total_steps(), |d| {
        ((d / dt_s).round() as u64).min(controller.total_steps())
    });
    let watchdog = Watchdog {
        max_measurement_age_ns: (options.max_measurement_age_ms * 1e6) as u64,
    };
    let decel_rad_s2 =
        options.safe_stop_decel_mps2 * controller.chassis().drivetrain().shaft_per_vehicle();
    let state_every = ((options.rate_hz / options.state_rate_hz).round() as u64).max(1);
    // Loop statistics for monitors once a second (reading four histograms costs some µs).
    let stats_every = options.rate_hz.round() as u64;
    let mut stats = LoopStats::default();
    let mut sent = SentRing::new();
    let mut last_received_ns = 0;
    // The newest set-point whose round trip is recorded: a later measurement echoing the same
    // set-point again (a bed on its own clock re-echoes until the next one arrives) is not its
    // round trip.
    let mut last_echoed: Option<u64> = None;
    let mut issued: Option<Command> = None;
    let mut last_record: Option<StepRecord> = None;
    let mut safe_stop: Option<(SafeStopRamp, u64)> = None;
    let mut event = None;
    let mut timer = PeriodTimer::new(
        Duration::from_nanos(period_ns),
        Duration::from_micros(options.spin_us),
    );
    loop {
        let tick = timer.wait();
        let mut timing = TickTiming {
            tick: tick.index,
            time_ns: (controller.time_s() * 1e9).round() as u64,
            jitter_ns: tick.jitter_ns(),
            ..TickTiming::default()
        };
        let newest = inbox.measurement.load();
        let (torque_nm, age_ns) = match newest {
            Some(r) => (
                r.measurement.shaft_torque_nm,
                tick.woke_ns.saturating_sub(r.received_ns),
            ),
            None => (0.0, u64::MAX),
        };
        if let Some(r) = newest.filter(|r| r.received_ns != last_received_ns) {
            last_received_ns = r.received_ns;
            let echoed = r.measurement.setpoint_sequence;
            if last_echoed.is_none_or(|e| echoed > e) {
                if let Some(t) = sent.sent_ns(echoed).filter(|&t| t <= r.received_ns) {
                    timing.rtt_ns = r.received_ns - t;
                    last_echoed = Some(echoed);
                }
            }
        }
        timing.measurement_age_ns = age_ns;
        if safe_stop.is_none() {
            if let Some(reason) = watchdog.check(age_ns, inbox.bed_alive.load(Ordering::Relaxed)) {
                tracing::warn!(
                    "watchdog at {:.3} s: {reason}; safe stop",
                    controller.time_s()
                );
                let fired = WatchdogEvent {
                    time_s: controller.time_s(),
                    step: controller.steps(),
                    reason,
                };
                outbox.record(Event::Watchdog(fired.clone()));
                event = Some(fired);
                let from = issued.map_or(0.0, |c| c.setpoint_speed_rad_s);
                safe_stop = Some((
                    SafeStopRamp {
                        start_speed_rad_s: from,
                        decel_rad_s2,
                    },
                    tick.index,
                ));
            }
        }
        let phase = match safe_stop {
            None => {
                if issued.take().is_some() {
                    let step = controller.advance(torque_nm);
                    outbox.record(Event::Step(StepRow::new(&step, dt_s)));
                    last_record = Some(step);
                }
                if controller.steps() >= total_steps {
                    break;
                }
                let c = controller.command();
                let sp = (
                    c.setpoint_speed_rad_s,
                    c.setpoint_acceleration_rad_s2,
                    SetpointMode::Speed,
                );
                let t = outbox.publish_command(
                    c.step,
                    c.time_s,
                    sp,
                    (c.pedals.accelerator, c.pedals.brake),
                    dt_s,
                );
                sent.record(c.step, t);
                issued = Some(c);
                RunPhase::Running
            }
            Some((ramp, from_tick)) => {
                let elapsed_s = (tick.index - from_tick) as f64 * dt_s;
                let speed = ramp.speed_rad_s(elapsed_s);
                // Hold zero for half a second once the ramp is down, then end the run.
                if speed <= 0.0 && elapsed_s > ramp.start_speed_rad_s / ramp.decel_rad_s2 + 0.5 {
                    break;
                }
                let seq = controller.steps() + (tick.index - from_tick);
                let sp = (
                    speed,
                    ramp.acceleration_rad_s2(elapsed_s),
                    SetpointMode::SafeStop,
                );
                let t = outbox.publish_command(seq, controller.time_s(), sp, (0.0, 0.0), dt_s);
                sent.record(seq, t);
                RunPhase::SafeStop
            }
        };
        if tick.index % stats_every == 0 && tick.index > 0 {
            let l = stats.summary(options.rate_hz);
            let message = LoopStatistics {
                header: Header::new(tick.index, wall_time_ns()),
                test_time_s: controller.time_s(),
                rate_hz: l.rate_hz,
                steps: l.steps,
                missed_deadlines: l.missed_deadlines,
                jitter_us: l.jitter_us,
                compute_us: l.compute_us,
                measurement_age_us: l.measurement_age_us,
                rtt_us: l.rtt_us,
            };
            outbox.publish_loop_stats(message);
        }
        if tick.index % state_every == 0 {
            let rejected = inbox.rejected.load(Ordering::Relaxed);
            outbox.publish_state(state_message(
                tick.index,
                phase,
                &controller,
                last_record.as_ref(),
                rejected,
            ));
        }
        let done_ns = rt::monotonic_ns();
        timing.compute_ns = done_ns - tick.woke_ns;
        timing.missed = u8::from(done_ns > tick.deadline_ns + period_ns);
        stats.add(&timing);
        outbox.record(Event::Timing(timing));
    }
    let phase = if event.is_some() {
        RunPhase::Failed
    } else {
        RunPhase::Finished
    };
    let rejected = inbox.rejected.load(Ordering::Relaxed);
    outbox.publish_state(state_message(
        stats.steps,
        phase,
        &controller,
        last_record.as_ref(),
        rejected,
    ));
    LoopResult {
        controller,
        stats,
        watchdog: event,
        setup,
    }
}

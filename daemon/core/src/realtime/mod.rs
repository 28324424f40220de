//! The real-time loop's policies as a tick state machine: [`LoopCore::tick`] takes the tick's
//! times and the newest measurement the shell holds, and returns what to publish. No clock, no
//! socket, no thread: the shell in `ptbd` (Zenoh, `ptbd_rt::PeriodTimer`) and the test harness
//! (a simulated link on a mock clock) drive the same code.
//!
//! Per tick `k` (period `dt`, absolute deadline `start + k·dt`):
//! 1. **Fresh data only.** The newest measurement the shell holds is used if it is new (not the
//!    one seen at the last tick), its `header.sequence_number` is higher than the one held and
//!    its `bed_time_s` did not go back; a duplicate or a reordered one is refused and counted
//!    ([`Refused`]), and the loop keeps the one it held (zero-order hold, with its age).
//!    A measurement of another daemon's run (its `run_id` neither this run's nor 0) is
//!    refused too; once the bed has echoed this run's id, a measurement of any other run
//!    (0: the bed ended the run on its own) is a fault.
//! 2. **Round trip**: a new measurement that echoes a set-point for the first time gives the
//!    set-point's round trip (a bed on its own clock re-echoes; those do not count).
//! 3. **The E-stop first**, in every phase (running, any stop's ramp, the hold): the E-stop's
//!    ramp from the set-point last sent when it is faster than the one under way, category 1
//!    ([`stop`]). Then, while running, the faults: the bed left the run, the **watchdog**
//!    ([`watchdog::Watchdog`]: the held measurement older than the limit — before the first
//!    one, the time since the first tick — or the bed's token gone), the limits, a failed
//!    recording → the controlled stop, test invalid. A requested stop (`stop`, a signal:
//!    category 2; `abort`: category 1, also during a stop, which it makes stricter) → the run
//!    incomplete.
//! 4. **Running**: the held torque completes step `k − 1` in the controller, then the command
//!    for step `k` goes out. **Controlled stop** ([`stop::ControlledStop`]): pedals zero with
//!    drive mode READY, set-point `SAFE_STOP` on the ramp from the measured shaft speed
//!    (within a step of the set-point last sent), zero held for [`LoopPolicy::stop_hold_s`],
//!    then, in category 1, `IDLE` set-points with drive mode OFF ([`stop::POWER_OFF_TICKS`]
//!    ticks in a row, so that one lost on a congested link does not leave the power on); then
//!    the loop ends.
//! 5. Loop statistics every second, the daemon state at its rate.
//!
//! The end of the run (of the schedule, or of a configured duration) is the end at rest, or,
//! with the set-point still above 0.1 rad/s, the controlled stop first.
//!
//! **Catch-up policy** (a late tick, e.g. after a VM pause): deadlines stay absolute, so the
//! ticks whose deadlines passed run at once, back to back. While running, each is one control
//! step with the held measurement (test time stays `k·dt`, so the run has exactly duration ×
//! rate steps and the schedule is not stretched). The safe-stop ramp is computed from the
//! monotonic time since the stop began, never from the tick count: ticks that catch up after
//! a stall all command the ramp's value at their wake-up, so a stall neither compresses the
//! ramp into a burst nor delays its end.

pub mod limits;
pub mod stats;
pub mod stop;
pub mod stream;
pub mod watchdog;

use ptb_protocol::{
    DaemonState, DaemonView, DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, Header,
    LoopStatistics, RunPhase, SetpointMode, Stamped,
};
use serde::{Deserialize, Serialize};

use self::limits::{
    AccelerationLimitError, LimitState, Limits, LimitsInForce, Measured, Storage,
    VehicleAccelerations,
};
use self::stats::{LoopStats, TickTiming};
use self::stop::{stop_command, ControlledStop, StopCategory, StopDemand, StopStep};
use self::stream::{StreamCheck, Verdict};
use self::watchdog::Watchdog;
use crate::controller::{Command, Controller, StepRecord};
use crate::fault::{Alert, Fault};
use crate::Invalid;

/// Warnings a run keeps for its summary (all are counted).
pub const MAX_WARNINGS: usize = 100;

/// Below this set-point speed a run that ends is at rest (no ramp needed), rad/s.
const END_AT_REST_RAD_S: f64 = 0.1;

/// Settings of a real-time run (`[realtime]` in the run configuration; rate and duration come
/// from `[loop]` and the command line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// How long the set-point stays at zero after a stop's ramp, s (0.1-60).
    pub stop_hold_s: f64,
    /// The stop category after the hold (IEC 60204-1): 2 keeps power on (drive mode READY,
    /// the dyno holding 0), 1 removes it (`IDLE` set-points, drive mode OFF).
    pub stop_category: u8,
    /// The limits (`[limits]` of the configuration, set where the options are built).
    #[serde(skip)]
    pub limits: Limits,
    /// The dyno's rated acceleration, rad/s² (`[dyno]` of the service configuration, set where
    /// the options are built; `None`: not declared): how far a configuration may loosen the
    /// set-point acceleration limit ([`Limits::in_force`]).
    #[serde(skip)]
    pub dyno_acceleration_max_rad_s2: Option<f64>,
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
            stop_hold_s: 0.5,
            stop_category: 2,
            limits: Limits::default(),
            dyno_acceleration_max_rad_s2: None,
        }
    }
}

/// A real-time setting that breaks its rule ([`RealtimeOptions::validate`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptionsError {
    /// The loop rate is outside 100-10000 Hz.
    #[error("loop rate {0} Hz must be in 100-10000")]
    Rate(f64),
    /// The run's duration is not positive.
    #[error("duration_s must be > 0")]
    Duration,
    /// A `[realtime]` or `[limits]` field breaks its rule.
    #[error(transparent)]
    Invalid(#[from] Invalid),
}

/// Why the loop's policy could not be made ([`LoopPolicy::new`]): its options break a rule,
/// its acceleration limit cannot be had, or a stop ramp is faster than that limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyError {
    /// A setting breaks its rule.
    #[error(transparent)]
    Options(#[from] OptionsError),
    /// The configured set-point acceleration limit loosens the derived one beyond the dyno's
    /// rating.
    #[error(transparent)]
    Acceleration(#[from] AccelerationLimitError),
    /// A stop ramp (safe stop or E-stop) is faster at the dyno than the acceleration limit.
    #[error(
        "{field} = {decel_mps2} m/s² is {decel_rad_s2} rad/s² at the dyno, above \
         limits.setpoint_acceleration_max_rad_s2 = {limit_rad_s2}: the ramp could not keep it"
    )]
    Ramp {
        /// `realtime.safe_stop_decel_mps2` or `limits.estop_decel_mps2`.
        field: &'static str,
        /// Its value, m/s².
        decel_mps2: f64,
        /// That at the dyno, rad/s².
        decel_rad_s2: f64,
        /// The acceleration limit in force, rad/s².
        limit_rad_s2: f64,
    },
    /// `realtime.stop_category` names no stop category.
    #[error("realtime.stop_category must be 1 or 2")]
    StopCategory(u8),
}

impl RealtimeOptions {
    /// Checks every setting; the error names it and the rule.
    pub fn validate(&self) -> Result<(), OptionsError> {
        if !(100.0..=10_000.0).contains(&self.rate_hz) {
            return Err(OptionsError::Rate(self.rate_hz));
        }
        if self.duration_s.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
            return Err(OptionsError::Duration);
        }
        if !(0..=99).contains(&self.rt_priority) {
            return Err(
                Invalid::new("realtime.rt_priority", self.rt_priority, "must be in 0-99").into(),
            );
        }
        // Upper bounds: the watchdog cannot be switched off by a huge age, a start-up wait
        // cannot overflow the clock, a ramp stays a ramp.
        let bounded = [
            (
                "max_measurement_age_ms",
                self.max_measurement_age_ms,
                1000.0,
                "ms",
            ),
            (
                "safe_stop_decel_mps2",
                self.safe_stop_decel_mps2,
                10.0,
                "m/s²",
            ),
            ("state_rate_hz", self.state_rate_hz, 1000.0, "Hz"),
            ("startup_timeout_s", self.startup_timeout_s, 3600.0, "s"),
            ("stop_hold_s", self.stop_hold_s, 60.0, "s"),
        ];
        for (name, v, max, unit) in bounded {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return Err(Invalid::new(
                    format!("realtime.{name}"),
                    v,
                    format!("must be > 0 and at most {max} {unit}"),
                )
                .into());
            }
        }
        if self.stop_hold_s < 0.1 {
            return Err(Invalid::new(
                "realtime.stop_hold_s",
                self.stop_hold_s,
                "must be at least 0.1 s",
            )
            .into());
        }
        if !matches!(self.stop_category, 1 | 2) {
            return Err(Invalid::new(
                "realtime.stop_category",
                self.stop_category,
                "must be 1 (power off after the stop) or 2 (power kept on)",
            )
            .into());
        }
        Ok(self.limits.validate()?)
    }

    /// The longest the controlled stop takes, s: the ramp from `limits.setpoint_speed_max_rad_s`
    /// at the slowest deceleration, `safe_stop_decel_mps2` (the E-stop's is at least as fast),
    /// converted to the dyno shaft by `shaft_per_vehicle_rad_per_m`, then the hold at zero.
    pub fn longest_stop_s(&self, shaft_per_vehicle_rad_per_m: f64) -> f64 {
        self.limits.setpoint_speed_max_rad_s
            / (self.safe_stop_decel_mps2 * shaft_per_vehicle_rad_per_m)
            + self.stop_hold_s
    }

    /// The limits in force for `controller`'s vehicle: the set-point acceleration limit
    /// derived from it (with the loop's fastest stop ramp) unless configured, within the
    /// dyno's rating ([`Limits::in_force`]).
    pub fn limits_in_force(
        &self,
        controller: &Controller,
    ) -> Result<LimitsInForce, AccelerationLimitError> {
        let chassis = controller.chassis();
        let vehicle = VehicleAccelerations::of(
            &Controller::vehicle_model(controller.vehicle(), chassis),
            chassis.drivetrain(),
            self.limits.estop_decel_mps2.max(self.safe_stop_decel_mps2),
        );
        self.limits
            .in_force(&vehicle, self.dyno_acceleration_max_rad_s2)
    }
}

/// The loop's settings in the units it counts in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopPolicy {
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Period, ns.
    pub period_ns: u64,
    /// Control steps to run (the schedule, or the configured duration).
    pub total_steps: u64,
    /// When the loop stops on its own.
    pub watchdog: Watchdog,
    /// Deceleration of the safe-stop ramp at the dyno connection, rad/s².
    pub decel_rad_s2: f64,
    /// Deceleration of the E-stop ramp at the dyno connection, rad/s² (the fastest).
    pub estop_decel_rad_s2: f64,
    /// What ptbd commands and accepts.
    pub limits: Limits,
    /// How long the set-point stays at zero after the ramp before the loop ends, s.
    pub stop_hold_s: f64,
    /// How a stop after a fault or at the end of a run ends (`realtime.stop_category`); `stop`
    /// is always category 2, `abort` and the E-stop category 1 ([`stop`]).
    pub fault_category: StopCategory,
    /// The daemon state goes out every this many ticks.
    pub state_every: u64,
    /// Loop statistics go out every this many ticks (once a second).
    pub stats_every: u64,
    /// The run's id, in every message the loop sends (0: none, no run checks).
    pub run_id: u64,
}

impl LoopPolicy {
    /// The policy of `options` for `controller`'s schedule and step.
    pub fn new(options: &RealtimeOptions, controller: &Controller) -> Result<Self, PolicyError> {
        options.validate()?;
        let dt_s = controller.dt_s();
        let per_vehicle = controller.chassis().drivetrain().shaft_per_vehicle();
        let limits = options.limits_in_force(controller)?.limits;
        let a_max = limits.setpoint_acceleration_rad_s2();
        for (name, decel_mps2) in [
            (
                "realtime.safe_stop_decel_mps2",
                options.safe_stop_decel_mps2,
            ),
            ("limits.estop_decel_mps2", options.limits.estop_decel_mps2),
        ] {
            if decel_mps2 * per_vehicle > a_max {
                return Err(PolicyError::Ramp {
                    field: name,
                    decel_mps2,
                    decel_rad_s2: decel_mps2 * per_vehicle,
                    limit_rad_s2: a_max,
                });
            }
        }
        Ok(Self {
            rate_hz: options.rate_hz,
            period_ns: (dt_s * 1e9).round() as u64,
            total_steps: options.duration_s.map_or(controller.total_steps(), |d| {
                ((d / dt_s).round() as u64).min(controller.total_steps())
            }),
            watchdog: Watchdog {
                max_measurement_age_ns: (options.max_measurement_age_ms * 1e6) as u64,
            },
            decel_rad_s2: options.safe_stop_decel_mps2
                * controller.chassis().drivetrain().shaft_per_vehicle(),
            estop_decel_rad_s2: options
                .limits
                .estop_decel_mps2
                .max(options.safe_stop_decel_mps2)
                * controller.chassis().drivetrain().shaft_per_vehicle(),
            limits,
            stop_hold_s: options.stop_hold_s,
            fault_category: StopCategory::from_number(options.stop_category)
                .ok_or(PolicyError::StopCategory(options.stop_category))?,
            state_every: ((options.rate_hz / options.state_rate_hz).round() as u64).max(1),
            stats_every: (options.rate_hz.round() as u64).max(1),
            run_id: 0,
        })
    }
}

/// What asks for a controlled stop (the table of [`stop`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopKind {
    /// The operator's `stop`, a signal: category 2.
    Stop,
    /// The operator's `abort`: the E-stop's ramp, category 1.
    Abort,
    /// The software E-stop (or the safety gateway lost): the E-stop's ramp, category 1.
    Estop,
    /// A fault, the end of a run at speed: the safe-stop ramp, `realtime.stop_category`.
    Fault,
}

impl LoopPolicy {
    /// The ramp and the end of a stop asked for by `kind`.
    pub fn demand(&self, kind: StopKind) -> StopDemand {
        let (decel_rad_s2, category) = match kind {
            StopKind::Stop => (self.decel_rad_s2, StopCategory::Two),
            StopKind::Abort | StopKind::Estop => (self.estop_decel_rad_s2, StopCategory::One),
            StopKind::Fault => (self.decel_rad_s2, self.fault_category),
        };
        StopDemand {
            decel_rad_s2,
            category,
        }
    }
}

/// A stop the operator (or a signal) asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StopRequest {
    /// None.
    #[default]
    None,
    /// `stop`, SIGINT/SIGTERM: category 2.
    Stop,
    /// `abort`: category 1 at the E-stop's deceleration.
    Abort,
}

/// What the shell holds at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// Tick number from 0.
    pub index: u64,
    /// The tick's absolute deadline, monotonic ns.
    pub deadline_ns: u64,
    /// When the tick began (at or after the deadline), monotonic ns.
    pub woke_ns: u64,
    /// Wall-clock time for the headers of what goes out, ns since the UNIX epoch.
    pub wall_time_ns: u64,
    /// The newest measurement received, with its receive time (monotonic ns).
    pub newest: Option<Stamped<DynoMeasurement>>,
    /// Whether the bed's liveliness token is alive.
    pub bed_alive: bool,
    /// Messages the shell could not decode so far.
    pub shell_rejected: u64,
    /// The operator or a signal asks the loop to stop (the controlled stop begins; an
    /// `abort` during a `stop` makes it stricter).
    pub stop: StopRequest,
    /// The lab's safety gateway sent an E-stop: in every phase, the E-stop's ramp at once when
    /// it is faster than the one under way, category 1.
    pub estop: bool,
    /// The safety gateway is required and its token is gone: an E-stop.
    pub gateway_lost: bool,
    /// The run's recording failed (a full disk, an I/O error): a fault, the test invalid.
    pub recording_failed: bool,
    /// The storage as the bed's newest telemetry reports it (`None`: no storage reported).
    pub storage: Option<Storage>,
}

/// What the shell sends for a tick, in this order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TickOutput {
    /// Pedals and set-point of this tick; the shell reports the set-point's publication with
    /// [`LoopCore::sent`].
    pub command: Option<(DriverPedals, DynoSetpoint)>,
    /// The control step completed at this tick, for the recording (also at the last tick,
    /// the one that is `done`).
    pub step: Option<StepRecord>,
    /// A fault raised at this tick (the first that stops the run, or an E-stop during a stop
    /// already under way), for the record and the log.
    pub fault: Option<Alert>,
    /// Limit warnings raised at this tick (each once, when raised), for the record and the log.
    pub warnings: Vec<Alert>,
    /// Loop statistics for monitors.
    pub loop_statistics: Option<LoopStatistics>,
    /// The daemon's state for monitors.
    pub state: Option<DaemonState>,
    /// The daemon's view for monitors (with each state).
    pub view: Option<DaemonView>,
    /// The run is over: no command went out; call [`LoopCore::finish`].
    pub done: bool,
}

/// Measurements the loop refused, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Refused {
    /// The same `header.sequence_number` as the one held.
    pub duplicate: u64,
    /// A lower `header.sequence_number`, or a `bed_time_s` earlier than the one held.
    pub reordered: u64,
    /// A measurement of a bed bound to another daemon's run (its `run_id` neither this run's
    /// nor 0).
    #[serde(default)]
    pub foreign_run: u64,
}

impl Refused {
    /// All refused measurements.
    pub fn total(&self) -> u64 {
        self.duplicate + self.reordered + self.foreign_run
    }
}

/// Publication times of recent set-points by sequence, for the round trip.
#[derive(Debug, Clone)]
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

/// How a run ended.
#[derive(Debug, Clone)]
pub struct LoopEnd {
    /// The controller as the run left it.
    pub controller: Controller,
    /// Every tick's timing, summed up.
    pub stats: LoopStats,
    /// The fault that stopped the run, if one did.
    pub fault: Option<Alert>,
    /// An E-stop (or the gateway lost) during the run, also one that came during a stop
    /// already under way.
    pub estop: Option<Alert>,
    /// Measurements refused.
    pub refused: Refused,
    /// Test time at which a requested stop began, s, if one was requested.
    pub interrupted_at_s: Option<f64>,
    /// Set-points clamped to the limits.
    pub clamped_setpoints: u64,
    /// Where the ramp of the controlled stop began, rad/s, if there was one.
    pub stop_from_rad_s: Option<f64>,
    /// How the controlled stop ended, if there was one.
    pub stop_category: Option<StopCategory>,
    /// Limit warnings raised.
    pub limit_warnings: u64,
    /// The first [`MAX_WARNINGS`] warnings raised, for the summary (all are counted).
    pub warnings: Vec<Alert>,
    /// The last daemon state (phase `FINISHED`, `STOPPED` or `FAULTED`).
    pub state: DaemonState,
    /// The last view, of the same phase.
    pub view: DaemonView,
}

/// The real-time loop without its clock and sockets.
#[derive(Debug, Clone)]
pub struct LoopCore {
    controller: Controller,
    policy: LoopPolicy,
    stats: LoopStats,
    sent: SentRing,
    /// The measurement in use, with its receive time.
    held: Option<Stamped<DynoMeasurement>>,
    /// Receive time of the measurement seen at the last tick (used or refused).
    seen_ns: Option<u64>,
    refused: Refused,
    shell_rejected: u64,
    /// The newest set-point whose round trip is recorded.
    last_echoed: Option<u64>,
    issued: Option<Command>,
    last_record: Option<StepRecord>,
    stop: Option<ControlledStop>,
    /// Where the stop's first ramp began, rad/s.
    stop_from_rad_s: Option<f64>,
    fault: Option<Alert>,
    estop: Option<Alert>,
    /// The first [`MAX_WARNINGS`] warnings.
    warnings: Vec<Alert>,
    interrupted_at_s: Option<f64>,
    timing: TickTiming,
    deadline_ns: u64,
    /// When the first tick began.
    started_ns: Option<u64>,
    limit_state: LimitState,
    last_sent_sequence: Option<u64>,
    rejections: RejectionRate,
    /// Pedals and set-point speed last commanded, for the view.
    commanded: Option<(f64, f64, f64)>,
    /// The bed's token and storage at the last tick, for the view.
    bed_alive: bool,
    storage: Option<Storage>,
    /// The run and order of the measurements.
    measurements: StreamCheck,
    /// The run id of a measurement after the bed had been bound (it left the run).
    left_run: Option<u64>,
}

/// Rejected messages per second, measured over one-second windows.
#[derive(Debug, Clone, Copy, Default)]
struct RejectionRate {
    window_start_ns: Option<u64>,
    count_at_start: u64,
    rate_per_s: f64,
}

impl RejectionRate {
    fn update(&mut self, count: u64, now_ns: u64) {
        let start = *self.window_start_ns.get_or_insert(now_ns);
        let elapsed_ns = now_ns.saturating_sub(start);
        if elapsed_ns >= 1_000_000_000 {
            self.rate_per_s =
                count.saturating_sub(self.count_at_start) as f64 * 1e9 / elapsed_ns as f64;
            self.window_start_ns = Some(now_ns);
            self.count_at_start = count;
        }
    }
}

impl LoopCore {
    /// A loop that will run `controller` under `policy`.
    pub fn new(controller: Controller, policy: LoopPolicy) -> Self {
        Self {
            controller,
            policy,
            stats: LoopStats::default(),
            sent: SentRing::new(),
            held: None,
            seen_ns: None,
            refused: Refused::default(),
            shell_rejected: 0,
            last_echoed: None,
            issued: None,
            last_record: None,
            stop: None,
            stop_from_rad_s: None,
            fault: None,
            estop: None,
            warnings: Vec::new(),
            interrupted_at_s: None,
            timing: TickTiming::default(),
            deadline_ns: 0,
            started_ns: None,
            limit_state: LimitState::default(),
            last_sent_sequence: None,
            rejections: RejectionRate::default(),
            commanded: None,
            bed_alive: false,
            storage: None,
            measurements: StreamCheck::new(policy.run_id),
            left_run: None,
        }
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The policy.
    pub fn policy(&self) -> &LoopPolicy {
        &self.policy
    }

    /// The measurement in use (zero-order hold), with its receive time.
    pub fn held(&self) -> Option<Stamped<DynoMeasurement>> {
        self.held
    }

    /// Measurements refused so far.
    pub fn refused(&self) -> Refused {
        self.refused
    }

    /// The run's phase now.
    pub fn phase(&self) -> RunPhase {
        if self.stop.is_some() {
            RunPhase::Stopping
        } else {
            RunPhase::Running
        }
    }

    /// Takes the newest measurement if it is new and fresh (step 1 of the module doc); returns
    /// it when it was taken.
    fn take(
        &mut self,
        newest: Option<Stamped<DynoMeasurement>>,
    ) -> Option<Stamped<DynoMeasurement>> {
        let candidate = newest.filter(|c| self.seen_ns != Some(c.received_ns))?;
        self.seen_ns = Some(candidate.received_ns);
        let m = &candidate.msg;
        match self
            .measurements
            .check(m.run_id, m.header.sequence_number, m.bed_time_s)
        {
            Verdict::Taken => {}
            // Bound once, the bed answers for another run (0: it ended ours on its own).
            Verdict::LeftRun(theirs) => {
                self.left_run.get_or_insert(theirs);
                return None;
            }
            refused => {
                self.refused.count(refused);
                return None;
            }
        }
        self.held = Some(candidate);
        Some(candidate)
    }

    fn rejected(&self) -> u64 {
        self.shell_rejected + self.refused.total()
    }

    /// Where the ramp of a stop begins: the measured shaft speed (when it is a plausible one:
    /// finite, within the set-point limit), else the set-point last sent.
    /// Within one step's change of the set-point last sent, so that the first set-point of the
    /// stop keeps the acceleration limit too.
    fn stop_from_rad_s(&self) -> f64 {
        let sent = self.limit_state.last_setpoint_rad_s().unwrap_or(0.0);
        let limits = &self.policy.limits;
        let reach = limits.setpoint_acceleration_rad_s2() * self.policy.period_ns as f64 * 1e-9;
        self.held
            .map(|h| h.msg.speed_rad_s)
            .filter(|v| v.is_finite() && v.abs() <= limits.setpoint_speed_max_rad_s)
            .map_or(sent, |v| v.clamp(sent - reach, sent + reach))
    }

    /// The daemon state for monitors.
    fn state(&self, sequence: u64, phase: RunPhase, wall_time_ns: u64) -> DaemonState {
        let last = self.last_record.as_ref();
        let c = &self.controller;
        DaemonState {
            header: Header::new(sequence, wall_time_ns),
            phase,
            test_time_s: c.time_s(),
            target_speed_mps: last.map_or(0.0, |r| r.target.speed_mps),
            vehicle_speed_mps: c.chassis().speed_mps(),
            gradient_percent: last.map_or(0.0, |r| r.target.gradient_percent),
            wheel_force_n: last.map_or(0.0, |r| r.chassis.wheel_force_n),
            wheel_power_w: last.map_or(0.0, |r| r.chassis.wheel_power_w),
            system_work_j: c.evaluation().system_work_j(),
            steps: c.steps(),
            rejected_messages: self.rejected(),
            run_id: self.policy.run_id,
        }
    }

    /// The view for monitors of `state`, at `now_ns` (monotonic): the newest measurement held
    /// and its age, what was last commanded, the storage and the bed's token of the last tick.
    fn view(&self, state: &DaemonState, now_ns: u64) -> DaemonView {
        let (accelerator, brake, setpoint_speed_rad_s) = self.commanded.unwrap_or_default();
        let measured = self.held.map(|h| {
            (
                h.msg.shaft_torque_nm,
                h.msg.speed_rad_s,
                now_ns.saturating_sub(h.received_ns) as f64 * 1e-9,
            )
        });
        let (shaft_torque_nm, shaft_speed_rad_s, measurement_age_s) = measured.unwrap_or_default();
        DaemonView {
            accelerator,
            brake,
            setpoint_speed_rad_s,
            shaft_torque_nm,
            shaft_speed_rad_s,
            measurement_age_s,
            storage_soc: self.storage.map_or(0.0, |s| s.soc),
            missed_deadlines: self.stats.missed_deadlines,
            bed_alive: self.bed_alive,
            measurement_present: measured.is_some(),
            storage_present: self.storage.is_some(),
            ..DaemonView::of_state(state)
        }
    }

    /// The pedals and the `SPEED` set-point of a running step.
    fn command(
        &self,
        sequence: u64,
        time_s: f64,
        setpoint: (f64, f64),
        pedals: (f64, f64),
        wall_time_ns: u64,
    ) -> (DriverPedals, DynoSetpoint) {
        let header = Header::new(sequence, wall_time_ns);
        (
            DriverPedals {
                header,
                test_time_s: time_s,
                accelerator: pedals.0,
                brake: pedals.1,
                drive_mode: DriveMode::Drive,
                run_id: self.policy.run_id,
            },
            DynoSetpoint {
                header,
                test_time_s: time_s,
                speed_rad_s: setpoint.0,
                acceleration_rad_s2: setpoint.1,
                hold_s: self.controller.dt_s(),
                mode: SetpointMode::Speed,
                run_id: self.policy.run_id,
            },
        )
    }

    /// A stop of `kind` from `now_ns`: it begins (from [`Self::stop_from_rad_s`]), or the one
    /// under way takes what is stricter in it (from the set-point last sent).
    fn demand(&mut self, kind: StopKind, now_ns: u64) {
        let demand = self.policy.demand(kind);
        match self.stop.as_mut() {
            Some(stop) => {
                let sent = self.limit_state.last_setpoint_rad_s().unwrap_or(0.0);
                stop.escalate(demand, sent, now_ns);
            }
            None => {
                let from = self.stop_from_rad_s();
                self.stop_from_rad_s = Some(from);
                self.stop = Some(ControlledStop::begin(
                    from,
                    demand,
                    self.policy.stop_hold_s,
                    now_ns,
                ));
            }
        }
    }

    /// A fault of the running loop, other than the E-stop: the bed's own word first (it ended
    /// the run: its measurements then look stale), the watchdog, the limits, the recording.
    fn detect(
        &mut self,
        new: Option<Stamped<DynoMeasurement>>,
        age_ns: u64,
        input: &TickInput,
    ) -> Option<Fault> {
        if let Some(theirs) = self.left_run {
            return Some(Fault::BedLeftRun {
                run_id: self.policy.run_id,
                theirs,
            });
        }
        if let Some(f) = self.policy.watchdog.check(age_ns, input.bed_alive) {
            return Some(f);
        }
        if let Some(m) = self.held.map(|h| h.msg) {
            let measured = Measured {
                speed_rad_s: m.speed_rad_s,
                torque_nm: m.shaft_torque_nm,
                status: m.status,
                new_bed_time_s: new.map(|n| n.msg.bed_time_s),
                echo_lag: self
                    .last_sent_sequence
                    .map_or(0.0, |s| s.saturating_sub(m.setpoint_sequence) as f64),
                rejections_per_s: self.rejections.rate_per_s,
                storage: input.storage,
            };
            let limits = self.policy.limits;
            if let Some(f) = self.limit_state.check(&limits, &measured, input.woke_ns) {
                return Some(f);
            }
        }
        input.recording_failed.then_some(Fault::RecordingFailed)
    }

    /// One tick (see the module doc). After publishing the command the shell calls
    /// [`Self::sent`], after all the tick's work [`Self::end_tick`] — unless `done`.
    pub fn tick(&mut self, input: &TickInput) -> TickOutput {
        self.shell_rejected = input.shell_rejected;
        self.rejections.update(self.rejected(), input.woke_ns);
        self.deadline_ns = input.deadline_ns;
        self.timing = TickTiming {
            tick: input.index,
            time_ns: (self.controller.time_s() * 1e9).round() as u64,
            jitter_ns: input.woke_ns.saturating_sub(input.deadline_ns),
            ..TickTiming::default()
        };
        let new = self.take(input.newest);
        if let Some(m) = new {
            let echoed = m.msg.setpoint_sequence;
            if self.last_echoed.is_none_or(|e| echoed > e) {
                if let Some(t) = self.sent.sent_ns(echoed).filter(|&t| t <= m.received_ns) {
                    self.timing.rtt_ns = m.received_ns - t;
                    self.last_echoed = Some(echoed);
                }
            }
        }
        // Before the first measurement the age counts from the first tick.
        let started_ns = *self.started_ns.get_or_insert(input.woke_ns);
        let (torque_nm, since_ns) = self.held.map_or((0.0, started_ns), |h| {
            (h.msg.shaft_torque_nm, h.received_ns)
        });
        let age_ns = input.woke_ns.saturating_sub(since_ns);
        self.timing.measurement_age_ns = age_ns;
        let mut out = TickOutput::default();
        let (time_s, step) = (self.controller.time_s(), self.controller.steps());
        // The E-stop first, in every phase: it wins over every other stop.
        if self.estop.is_none() {
            let estop = if input.estop {
                Some(Fault::Estop)
            } else if input.gateway_lost {
                Some(Fault::SafetyGatewayLost)
            } else {
                None
            };
            if let Some(fault) = estop {
                let alert = fault.alert(time_s, step);
                out.fault = Some(alert.clone());
                self.estop = Some(alert.clone());
                self.fault.get_or_insert(alert);
                self.demand(StopKind::Estop, input.woke_ns);
            }
        }
        if self.stop.is_none() {
            if let Some(fault) = self.detect(new, age_ns, input) {
                let alert = fault.alert(time_s, step);
                out.fault = Some(alert.clone());
                self.fault = Some(alert);
                self.demand(StopKind::Fault, input.woke_ns);
            }
        }
        // The operator's stop: a run in motion becomes incomplete; an `abort` during any stop
        // makes it stricter.
        let requested = match input.stop {
            StopRequest::None => None,
            StopRequest::Stop => Some(StopKind::Stop),
            StopRequest::Abort => Some(StopKind::Abort),
        };
        if let Some(kind) = requested {
            if self.stop.is_none() {
                self.interrupted_at_s = Some(time_s);
            }
            if self.stop.is_none() || kind == StopKind::Abort {
                self.demand(kind, input.woke_ns);
            }
        }
        // Before any early return: a warning raised at the last tick is reported too.
        out.warnings = self
            .limit_state
            .take_warnings()
            .into_iter()
            .map(|w| w.alert(time_s, step))
            .collect();
        let room = MAX_WARNINGS.saturating_sub(self.warnings.len());
        self.warnings
            .extend(out.warnings.iter().take(room).cloned());
        if self.stop.is_none() {
            if self.issued.take().is_some() {
                out.step = Some(self.controller.advance(torque_nm));
                self.last_record = out.step;
            }
            if self.controller.steps() >= self.policy.total_steps {
                // The end of the run: at rest it is over; moving (a schedule or a duration that
                // ends at speed), the controlled stop first.
                let moving = self
                    .limit_state
                    .last_setpoint_rad_s()
                    .is_some_and(|v| v.abs() > END_AT_REST_RAD_S);
                if !moving {
                    out.done = true;
                    return out;
                }
                self.demand(StopKind::Fault, input.woke_ns);
            }
        }
        match self.stop.as_mut() {
            None => {
                if self.limit_state.last_setpoint_rad_s().is_none() {
                    // The first set-point ramps from the shaft as measured (plausible values
                    // only; none: at rest), one period's reach of the acceleration limit.
                    let limits = &self.policy.limits;
                    let measured = self
                        .held
                        .map(|h| h.msg.speed_rad_s)
                        .filter(|v| v.is_finite() && v.abs() <= limits.setpoint_speed_max_rad_s)
                        .unwrap_or(0.0);
                    let at_ns = input.woke_ns.saturating_sub(self.policy.period_ns);
                    self.limit_state.start_from(measured, at_ns);
                }
                let c = self.controller.command();
                // Never outside the limits, whatever the model computed.
                let (speed, accel) = self.limit_state.clamp(
                    &self.policy.limits,
                    c.setpoint_speed_rad_s,
                    c.setpoint_acceleration_rad_s2,
                    input.woke_ns,
                );
                out.command = Some(self.command(
                    c.step,
                    c.time_s,
                    (speed, accel),
                    (c.pedals.accelerator, c.pedals.brake),
                    input.wall_time_ns,
                ));
                self.issued = Some(c);
            }
            Some(stop) => {
                let sent_zero = self.limit_state.last_setpoint_rad_s() == Some(0.0);
                let step = stop.step(input.woke_ns, sent_zero);
                // Strictly after the set-point last sent: a bed takes only newer ones.
                let sequence = self.last_sent_sequence.map_or(0, |s| s + 1);
                let stamp = (
                    Header::new(sequence, input.wall_time_ns),
                    self.controller.time_s(),
                    self.controller.dt_s(),
                    self.policy.run_id,
                );
                out.command = stop_command(
                    step,
                    &self.policy.limits,
                    &mut self.limit_state,
                    input.woke_ns,
                    stamp,
                );
                match step {
                    StopStep::Done => {
                        out.done = true;
                        return out;
                    }
                    // The power-off is the last command: nothing else goes out with it (it goes
                    // out POWER_OFF_TICKS times, then the stop is done).
                    StopStep::PowerOff => return out,
                    StopStep::Ramp { .. } => {}
                }
            }
        }
        if input.index % self.policy.stats_every == 0 && input.index > 0 {
            let l = self.stats.summary(self.policy.rate_hz);
            out.loop_statistics = Some(LoopStatistics {
                header: Header::new(input.index, input.wall_time_ns),
                test_time_s: self.controller.time_s(),
                rate_hz: l.rate_hz,
                steps: l.steps,
                missed_deadlines: l.missed_deadlines,
                jitter_us: l.jitter_us,
                compute_us: l.compute_us,
                measurement_age_us: l.measurement_age_us,
                rtt_us: l.rtt_us,
                run_id: self.policy.run_id,
            });
        }
        if let Some((pedals, setpoint)) = &out.command {
            self.commanded = Some((pedals.accelerator, pedals.brake, setpoint.speed_rad_s));
        }
        self.bed_alive = input.bed_alive;
        self.storage = input.storage;
        if input.index % self.policy.state_every == 0 {
            let state = self.state(input.index, self.phase(), input.wall_time_ns);
            out.view = Some(self.view(&state, input.woke_ns));
            out.state = Some(state);
        }
        out
    }

    /// The shell published the set-point `sequence` at `sent_ns` (monotonic).
    pub fn sent(&mut self, sequence: u64, sent_ns: u64) {
        self.sent.record(sequence, sent_ns);
        self.last_sent_sequence = Some(sequence);
    }

    /// The tick's work ended at `done_ns` (monotonic): its timing, added to the statistics.
    pub fn end_tick(&mut self, done_ns: u64) -> TickTiming {
        let woke_ns = self.deadline_ns + self.timing.jitter_ns;
        self.timing.compute_ns = done_ns.saturating_sub(woke_ns);
        self.timing.missed = u8::from(done_ns > self.deadline_ns + self.policy.period_ns);
        self.stats.add(&self.timing);
        self.timing
    }

    /// The end of the run at `now_ns` (monotonic): the controller, the statistics and the last
    /// state and view.
    pub fn finish(self, wall_time_ns: u64, now_ns: u64) -> LoopEnd {
        // FINISHED only for a schedule driven to its end.
        let phase = match (&self.fault, self.interrupted_at_s) {
            (Some(_), _) => RunPhase::Faulted,
            (None, Some(_)) => RunPhase::Stopped,
            (None, None) if self.controller.finished() => RunPhase::Finished,
            // A run limited by its duration: stopped before the schedule's end.
            (None, None) => RunPhase::Stopped,
        };
        let state = self.state(self.stats.steps, phase, wall_time_ns);
        LoopEnd {
            view: self.view(&state, now_ns),
            state,
            refused: self.refused,
            interrupted_at_s: self.interrupted_at_s,
            clamped_setpoints: self.limit_state.clamped,
            stop_from_rad_s: self.stop_from_rad_s,
            stop_category: self.stop.map(|s| s.category()),
            limit_warnings: self.limit_state.warnings,
            warnings: self.warnings,
            fault: self.fault,
            estop: self.estop,
            stats: self.stats,
            controller: self.controller,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chassis::Drivetrain;
    use crate::driver::DriverConfig;
    use crate::evaluation::Tolerance;
    use crate::schedule::Schedule;
    use crate::vehicle::GenericVehicle;

    fn controller() -> Controller {
        let schedule = Schedule::new("s", vec![0.0, 10.0], vec![0.0, 5.0], vec![0.0, 0.0]).unwrap();
        let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
        let d = DriverConfig::default();
        Controller::new(
            schedule,
            vehicle,
            Drivetrain::default(),
            &d,
            Tolerance::default(),
            0.001,
        )
        .unwrap()
    }

    #[test]
    fn a_bad_step_rate_or_field_is_its_own_error() {
        let schedule = Schedule::new("s", vec![0.0, 10.0], vec![0.0, 5.0], vec![0.0, 0.0]).unwrap();
        let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
        let build = |dt_s, tolerance| {
            Controller::new(
                schedule.clone(),
                vehicle,
                Drivetrain::default(),
                &DriverConfig::default(),
                tolerance,
                dt_s,
            )
        };
        assert!(matches!(
            build(0.5, Tolerance::default()),
            Err(crate::controller::ControllerError::Step { dt_s }) if dt_s == 0.5
        ));
        let loose = Tolerance {
            speed_kmh: 0.0,
            ..Tolerance::default()
        };
        assert!(matches!(
            build(0.01, loose),
            Err(crate::controller::ControllerError::Invalid(Invalid { field, .. }))
                if field == "tolerance.speed_kmh"
        ));
        let slow = RealtimeOptions {
            rate_hz: 10.0,
            ..RealtimeOptions::default()
        };
        assert_eq!(slow.validate(), Err(OptionsError::Rate(10.0)));
        let endless = RealtimeOptions {
            duration_s: Some(0.0),
            ..RealtimeOptions::default()
        };
        assert_eq!(endless.validate(), Err(OptionsError::Duration));
        assert!(matches!(
            LoopPolicy::new(&slow, &controller()),
            Err(PolicyError::Options(OptionsError::Rate(_)))
        ));
    }

    #[test]
    fn a_ramp_steeper_than_the_acceleration_limit_is_refused() {
        let c = controller();
        assert!(LoopPolicy::new(&RealtimeOptions::default(), &c).is_ok());
        // 2 m/s² is 14 rad/s² at the shaft (3.5 / 0.5 m): a 10 rad/s² limit cannot keep it.
        let tight = |limits: Limits| RealtimeOptions {
            limits,
            ..RealtimeOptions::default()
        };
        let e = LoopPolicy::new(
            &tight(Limits {
                setpoint_acceleration_max_rad_s2: Some(10.0),
                ..Limits::default()
            }),
            &c,
        )
        .unwrap_err();
        assert!(matches!(
            e,
            PolicyError::Ramp {
                field: "realtime.safe_stop_decel_mps2",
                ..
            }
        ));
        let e = e.to_string();
        assert!(e.starts_with("realtime.safe_stop_decel_mps2 = 2 m/s² is 14 rad/s² at the dyno, above limits.setpoint_acceleration_max_rad_s2 = 10"), "{e}");
        // The E-stop's 5 m/s² (35 rad/s²) against a 20 rad/s² limit.
        let e = LoopPolicy::new(
            &tight(Limits {
                setpoint_acceleration_max_rad_s2: Some(20.0),
                ..Limits::default()
            }),
            &c,
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("limits.estop_decel_mps2 = 5 m/s²"), "{e}");
    }

    /// After a panic of the loop ([`stop::StopAfterPanic`]): from the set-point last
    /// published, at the safe stop's deceleration, or at the E-stop's from the tick one is
    /// pending (from the start, or 1 s into the ramp, on from the set-point last sent); every
    /// way it ends in category 1 (IDLE, drive mode OFF) with the run's id and ever newer
    /// sequence numbers.
    #[test]
    fn the_stop_after_a_panic_ramps_from_the_last_setpoint_and_takes_a_pending_estop() {
        const MS: u64 = 1_000_000;
        let policy = LoopPolicy::new(&RealtimeOptions::default(), &controller()).unwrap();
        let (slow, fast) = (policy.decel_rad_s2, policy.estop_decel_rad_s2);
        assert!(fast > slow);
        let last = DynoSetpoint {
            header: Header::new(41, 0),
            test_time_s: 30.0,
            speed_rad_s: 50.0,
            acceleration_rad_s2: 0.0,
            hold_s: 0.0,
            mode: SetpointMode::Speed,
            run_id: 7,
        };
        for estop_at in [None, Some(0), Some(1000)] {
            let mut after = stop::StopAfterPanic::new(last, &policy, estop_at == Some(0), 0);
            let mut sent = Vec::new();
            for tick in 0..20_000u64 {
                let estop = estop_at.is_some_and(|at| tick >= at);
                match after.tick(tick * MS, 0, estop) {
                    Some(out) => sent.push((tick, out)),
                    None => break,
                }
            }
            let what = format!("E-stop from tick {estop_at:?}");
            let mut previous = last.speed_rad_s;
            for (tick, (pedals, s)) in &sent {
                assert_eq!((s.run_id, pedals.run_id), (7, 7), "{what}");
                assert_eq!(s.header.sequence_number, 42 + tick, "{what}");
                if s.mode != SetpointMode::SafeStop {
                    continue;
                }
                let decel = if estop_at.is_some_and(|at| *tick >= at) {
                    fast
                } else {
                    slow
                };
                assert!(
                    s.speed_rad_s <= previous && previous - s.speed_rad_s <= decel * 1e-3 + 1e-9,
                    "{what}: tick {tick}: {previous} -> {}",
                    s.speed_rad_s
                );
                if s.speed_rad_s > 0.0 {
                    assert_eq!(s.acceleration_rad_s2, -decel, "{what}: tick {tick}");
                }
                assert_eq!(pedals.drive_mode, DriveMode::Ready, "{what}");
                previous = s.speed_rad_s;
            }
            let (_, (pedals, end)) = sent.last().expect("set-points");
            assert_eq!(
                (end.mode, end.speed_rad_s, pedals.drive_mode),
                (SetpointMode::Idle, 0.0, DriveMode::Off),
                "{what}: category 1"
            );
            // At rest after the ramp at its deceleration, then held `stop_hold_s`.
            let at_rest = sent
                .iter()
                .find(|(_, (_, s))| s.speed_rad_s == 0.0)
                .map(|(t, _)| *t)
                .unwrap();
            let expected_ms = match estop_at {
                None => 50.0 / slow * 1e3,
                Some(0) => 50.0 / fast * 1e3,
                Some(at) => at as f64 + (50.0 - slow * at as f64 * 1e-3) / fast * 1e3,
            };
            assert!(
                (at_rest as f64 - expected_ms).abs() <= 2.0,
                "{what}: at rest at tick {at_rest}, expected {expected_ms:.1}"
            );
        }
    }

    #[test]
    fn the_first_setpoint_ramps_from_the_measured_shaft_speed() {
        let c = controller();
        let policy = LoopPolicy::new(&RealtimeOptions::default(), &c).unwrap();
        let reach = policy.limits.setpoint_acceleration_rad_s2() * 1e-3;
        let mut core = LoopCore::new(c, policy);
        // The shaft still turns at 20 rad/s; the schedule asks for standstill.
        let m = DynoMeasurement {
            header: Header::new(1, 0),
            setpoint_sequence: 0,
            bed_time_s: 0.0,
            shaft_torque_nm: 0.0,
            speed_rad_s: 20.0,
            status: 0,
            run_id: 0,
        };
        let out = core.tick(&TickInput {
            index: 0,
            deadline_ns: 1_000_000,
            woke_ns: 1_000_000,
            wall_time_ns: 0,
            newest: Some(Stamped {
                msg: m,
                received_ns: 900_000,
            }),
            bed_alive: true,
            shell_rejected: 0,
            stop: StopRequest::None,
            estop: false,
            gateway_lost: false,
            recording_failed: false,
            storage: None,
        });
        let (_, setpoint) = out.command.unwrap();
        assert_eq!(setpoint.mode, SetpointMode::Speed);
        // One period's reach of the acceleration limit from 20 rad/s, not a jump to 0.
        assert!(
            (setpoint.speed_rad_s - (20.0 - reach)).abs() < 1e-9,
            "{}",
            setpoint.speed_rad_s
        );
    }
}

//! The real-time bed's policy as a tick state machine (pure: time is an input): what a dyno
//! controller does each period with the newest set-point and pedals it holds, and when it
//! stops on its own authority. The Zenoh shell (`bed-sim-node`) reads its clock, hands the
//! newest messages in, steps [`BedLoop::tick`] once per period and publishes what comes out;
//! the test harness does the same on a mock clock.
//!
//! Per period (zero-order hold on the newest set-point and pedals):
//! - before the first set-point the dyno holds 0 rad/s with the pedals released and the
//!   powertrain in neutral ([`Mode::Waiting`]);
//! - a fresh `SPEED` set-point is followed: its speed extrapolated by its acceleration over its
//!   age, with the pedals if they are fresh (else released, neutral);
//! - a set-point older than [`BedOptions::setpoint_timeout_s`], a `SAFE_STOP` set-point,
//!   or the loss of the daemon's liveliness token (once seen alive) starts a safe stop: pedals
//!   released, neutral, the speed set-point ramps from the current dyno speed to standstill at
//!   [`BedOptions::safe_stop_decel_rad_s2`] one period at a time (bed time, never
//!   compressed: the bed steps its physics by exactly one period per tick), then holds 0;
//! - run binding ([`Binding`]): the bed follows one daemon run at a time. The first set-point
//!   of a run (a `run_id` other than 0) binds the bed to it; set-points and pedals of another
//!   run are refused while it is bound. A safe stop of the bed's own (timeout, daemon lost)
//!   ends the run: it is never resumed; only a new run (another run id, with the daemon's
//!   token present, so after a lost token a fresh one) moves the dyno again. A commanded stop
//!   (`SAFE_STOP`) keeps the run bound while the daemon ramps down, and is not left either;
//!   set-points of run 0 (a daemon's probe between runs) only ever ask for `IDLE`;
//! - an `IDLE` set-point (dyno unpowered) cannot be simulated by a speed-controlled dyno: the
//!   bed ramps to standstill as in a safe stop and holds there (not counted as a safe stop).
//!
//! [`accept`] is the filter the shell applies to every arriving message before it becomes the
//! newest: of the bound run (or, when none is bound, of any run but the one that ended), and a
//! higher `header.sequence_number` than the one held, or another run than the held one's, or
//! the held one is stale (so a restarted publisher counting from 0 again is heard).

use std::fmt;
use std::str::FromStr;

use ptb_protocol::{DriveMode, DriverPedals, DynoSetpoint, Message, SetpointMode, Stamped};

use crate::{Bed, BedInput, BedOutput};

/// Highest accepted loop rate, Hz (the bed's shortest intended step is 0.1 ms).
pub const MAX_RATE_HZ: f64 = 10_000.0;
/// Lowest accepted loop rate, Hz (the bed's longest intended step is 50 ms).
pub const MIN_RATE_HZ: f64 = 20.0;

/// When the real-time bed publishes its measurements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Publish {
    /// Once per period of the bed's clock, echoing the set-point applied in that period. A new
    /// set-point waits for the bed's next tick: half a period on average.
    #[default]
    Clock,
    /// As a dyno controller whose fieldbus cycle the automation system triggers: at once in
    /// answer to every newly accepted set-point (echoing it, with the newest period's values),
    /// and on the clock only in periods in which no answer went out.
    Setpoint,
}

/// A `publish` that names neither way ([`Publish::from_str`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("publish = {value:?}: must be `clock` or `setpoint`")]
pub struct UnknownPublish {
    /// The value given.
    pub value: String,
}

impl FromStr for Publish {
    type Err = UnknownPublish;

    /// `clock` or `setpoint`; the error names the field, the value and the rule.
    fn from_str(s: &str) -> Result<Self, UnknownPublish> {
        match s {
            "clock" => Ok(Self::Clock),
            "setpoint" => Ok(Self::Setpoint),
            _ => Err(UnknownPublish {
                value: s.to_owned(),
            }),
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

/// Settings of the real-time bed.
#[derive(Debug, Clone, PartialEq)]
pub struct BedOptions {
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

impl Default for BedOptions {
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

/// A [`BedOptions`] field outside its rule: `<field> = <value>: <rule>`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: {rule}")]
pub struct InvalidOption {
    /// The field's name (`rate_hz`); a command line's flag is it with dashes.
    pub field: &'static str,
    /// The value given.
    pub value: String,
    /// The rule it breaks.
    pub rule: String,
}

impl BedOptions {
    /// Checks every field; the error names the field, its value and the rule.
    pub fn validate(&self) -> Result<(), InvalidOption> {
        if !(self.rate_hz.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&self.rate_hz)) {
            return Err(InvalidOption {
                field: "rate_hz",
                value: self.rate_hz.to_string(),
                rule: format!("must be in {MIN_RATE_HZ}..={MAX_RATE_HZ} Hz"),
            });
        }
        if !(self.telemetry_rate_hz.is_finite()
            && self.telemetry_rate_hz > 0.0
            && self.telemetry_rate_hz <= self.rate_hz)
        {
            return Err(InvalidOption {
                field: "telemetry_rate_hz",
                value: self.telemetry_rate_hz.to_string(),
                rule: format!("must be > 0 and at most rate_hz ({} Hz)", self.rate_hz),
            });
        }
        if !(self.setpoint_timeout_s.is_finite()
            && self.setpoint_timeout_s > 0.0
            && self.setpoint_timeout_s <= 10.0)
        {
            return Err(InvalidOption {
                field: "setpoint_timeout_s",
                value: self.setpoint_timeout_s.to_string(),
                rule: "must be > 0 and at most 10 s".into(),
            });
        }
        if !(self.safe_stop_decel_rad_s2.is_finite()
            && self.safe_stop_decel_rad_s2 > 0.0
            && self.safe_stop_decel_rad_s2 <= 1000.0)
        {
            return Err(InvalidOption {
                field: "safe_stop_decel_rad_s2",
                value: self.safe_stop_decel_rad_s2.to_string(),
                rule: "must be > 0 and at most 1000 rad/s²".into(),
            });
        }
        if !(0..=99).contains(&self.rt_priority) {
            return Err(InvalidOption {
                field: "rt_priority",
                value: self.rt_priority.to_string(),
                rule: "must be 0 (normal scheduling) or a SCHED_FIFO priority 1-99".into(),
            });
        }
        let period_us = 1e6 / self.rate_hz;
        if self.spin_us as f64 > period_us {
            return Err(InvalidOption {
                field: "spin_us",
                value: self.spin_us.to_string(),
                rule: format!(
                    "must be at most the period ({period_us} µs at rate_hz {})",
                    self.rate_hz
                ),
            });
        }
        Ok(())
    }

    /// The age at which a set-point or pedals are stale, ns.
    pub fn stale_ns(&self) -> u64 {
        (self.setpoint_timeout_s * 1e9) as u64
    }
}

/// A message that belongs to a daemon run.
pub trait OfRun: Message {
    /// The run's id (0: none).
    fn run_id(&self) -> u64;
}

impl OfRun for DynoSetpoint {
    fn run_id(&self) -> u64 {
        self.run_id
    }
}

impl OfRun for DriverPedals {
    fn run_id(&self) -> u64 {
        self.run_id
    }
}

/// Which daemon run the bed follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Binding {
    /// No run: the next set-point of a new run binds the bed.
    Open {
        /// The run the bed ended on its own (0: none); it never binds again.
        ended: u64,
    },
    /// Following this run's set-points only.
    Bound {
        /// The run's id.
        run: u64,
    },
}

impl Default for Binding {
    fn default() -> Self {
        Self::Open { ended: 0 }
    }
}

impl Binding {
    /// The bound run, 0 when none (what the bed's measurements carry).
    pub fn run(&self) -> u64 {
        match *self {
            Self::Bound { run } => run,
            Self::Open { .. } => 0,
        }
    }
}

/// What [`accept`] says of an arriving message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// The newest message now.
    Accepted,
    /// Not newer than the one held (a duplicate or reordered).
    Older,
    /// Of another run than the bound one.
    ForeignRun,
    /// Of the run the bed ended on its own.
    EndedRun,
}

/// Whether `candidate`, arriving at `now_ns`, replaces `held` as the newest message under
/// `binding`: it is of the bound run (or of any run but the ended one when none is bound),
/// and its sequence is higher, or it is of another run than the held one (a new run counts
/// from 0), or what is held is older than `stale_ns` (a restarted publisher).
pub fn accept<M: OfRun>(
    held: Option<&Stamped<M>>,
    candidate: &M,
    now_ns: u64,
    stale_ns: u64,
    binding: Binding,
) -> Admission {
    let run = candidate.run_id();
    match binding {
        Binding::Bound { run: bound } if run != bound => return Admission::ForeignRun,
        Binding::Open { ended } if ended != 0 && run == ended => return Admission::EndedRun,
        _ => {}
    }
    let newer = held.is_none_or(|old| {
        now_ns.saturating_sub(old.received_ns) > stale_ns
            || old.msg.run_id() != run
            || candidate.header().sequence_number > old.msg.header().sequence_number
    });
    if newer {
        Admission::Accepted
    } else {
        Admission::Older
    }
}

/// The daemon's liveliness token as the bed sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DaemonToken {
    /// Never seen.
    #[default]
    Unseen,
    /// Alive.
    Alive,
    /// Seen alive, then gone.
    Lost,
}

/// Why a safe stop began.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The newest set-point is older than the timeout.
    Timeout,
    /// A `SAFE_STOP` set-point.
    Commanded,
    /// The daemon's liveliness token disappeared.
    DaemonLost,
}

impl fmt::Display for StopReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            StopReason::Timeout => "no fresh set-point",
            StopReason::Commanded => "SAFE_STOP set-point",
            StopReason::DaemonLost => "daemon liveliness lost",
        })
    }
}

/// The bed's operating state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// No set-point yet: hold 0 rad/s, pedals released, neutral.
    Waiting,
    /// Following the newest set-point.
    Following,
    /// IDLE set-point: ramp to standstill and hold.
    Idle,
    /// Safe stop since the given monotonic time, ns.
    SafeStop {
        /// When it began.
        since_ns: u64,
    },
}

/// What the bed holds at a tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct BedTickInput {
    /// The tick's time, monotonic ns.
    pub now_ns: u64,
    /// The newest accepted set-point.
    pub setpoint: Option<Stamped<DynoSetpoint>>,
    /// The newest accepted pedals.
    pub pedals: Option<Stamped<DriverPedals>>,
    /// The daemon's token.
    pub daemon: DaemonToken,
}

/// What one period did.
#[derive(Debug, Clone, Copy)]
pub struct BedTick {
    /// The input applied to the plant.
    pub input: BedInput,
    /// The plant's outputs at the end of the period.
    pub output: BedOutput,
    /// Periods simulated so far, this one included.
    pub steps: u64,
    /// Bed time at the end of the period, s.
    pub bed_time_s: f64,
    /// The set-point this period obeyed (0: none yet); a clock measurement echoes it.
    pub applied_sequence: u64,
    /// The mode after this period's transitions.
    pub mode: Mode,
    /// A safe stop began this period, and why.
    pub stopped: Option<StopReason>,
    /// The run bound this period.
    pub bound: Option<u64>,
    /// The bed ended this run on its own this period (it is never resumed).
    pub ended: Option<u64>,
    /// Telemetry is due this period.
    pub telemetry_due: bool,
}

/// The real-time bed: a [`Bed`] and its policy, stepped once per period.
pub struct BedLoop {
    bed: Bed,
    options: BedOptions,
    mode: Mode,
    ramp_rad_s: f64,
    applied_sequence: u64,
    dyno_speed_rad_s: f64,
    steps: u64,
    safe_stops: u64,
    binding: Binding,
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

const RELEASED: BedInput = BedInput {
    setpoint_speed_rad_s: 0.0,
    setpoint_acceleration_rad_s2: 0.0,
    accelerator: 0.0,
    brake: 0.0,
    drive: false,
};

impl BedLoop {
    /// The bed at standstill, waiting for set-points.
    pub fn new(bed: Bed, options: BedOptions) -> Result<Self, InvalidOption> {
        options.validate()?;
        Ok(Self {
            bed,
            options,
            mode: Mode::Waiting,
            ramp_rad_s: 0.0,
            applied_sequence: 0,
            dyno_speed_rad_s: 0.0,
            steps: 0,
            safe_stops: 0,
            binding: Binding::default(),
        })
    }

    /// The run the bed follows.
    pub fn binding(&self) -> Binding {
        self.binding
    }

    /// The settings.
    pub fn options(&self) -> &BedOptions {
        &self.options
    }

    /// The plant.
    pub fn bed(&self) -> &Bed {
        &self.bed
    }

    /// The plant, to inject its faults ([`Bed::set_faults`]).
    pub fn bed_mut(&mut self) -> &mut Bed {
        &mut self.bed
    }

    /// Periods simulated so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Safe stops entered so far.
    pub fn safe_stops(&self) -> u64 {
        self.safe_stops
    }

    /// The period, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.options.rate_hz
    }

    /// This period's binding (a new run binds an open bed, see the module doc); the run bound.
    fn bind(&mut self, input: &BedTickInput) -> Option<u64> {
        let sp = input.setpoint?;
        let run = sp.msg.run_id;
        let fresh = input.now_ns.saturating_sub(sp.received_ns) <= self.options.stale_ns();
        match self.binding {
            Binding::Open { ended }
                if run != 0 && run != ended && fresh && input.daemon != DaemonToken::Lost =>
            {
                self.binding = Binding::Bound { run };
                Some(run)
            }
            _ => None,
        }
    }

    /// This period's transition of the mode; the reason when a safe stop begins.
    fn transition(&self, input: &BedTickInput, bound_now: bool) -> (Mode, Option<StopReason>) {
        let stale_ns = self.options.stale_ns();
        let is_fresh = |received_ns: u64| input.now_ns.saturating_sub(received_ns) <= stale_ns;
        let daemon_lost = input.daemon == DaemonToken::Lost;
        let Some(sp) = input.setpoint else {
            // Set-points are never cleared: without one the bed is still waiting.
            return (self.mode, None);
        };
        let bound = self.binding.run();
        if matches!(self.mode, Mode::SafeStop { .. }) && !bound_now {
            // A stop is never left by its run: only a new run moves the dyno again. Its run may
            // switch the dyno off at standstill (stop category 1).
            let off = sp.msg.mode == SetpointMode::Idle
                && sp.msg.run_id == bound
                && is_fresh(sp.received_ns);
            return (if off { Mode::Idle } else { self.mode }, None);
        }
        if bound == 0 {
            // No run: only a probe's IDLE is obeyed.
            let idle = sp.msg.mode == SetpointMode::Idle && is_fresh(sp.received_ns);
            return (if idle { Mode::Idle } else { self.mode }, None);
        }
        // A set-point of another run (in the slot for a moment, when the bed was bound) is no
        // fresh set-point of the bound run.
        let own_fresh = sp.msg.run_id == bound && is_fresh(sp.received_ns);
        let reason = if daemon_lost {
            Some(StopReason::DaemonLost)
        } else if !own_fresh {
            Some(StopReason::Timeout)
        } else if sp.msg.mode == SetpointMode::SafeStop {
            Some(StopReason::Commanded)
        } else {
            None
        };
        match (reason, sp.msg.mode) {
            (Some(reason), _) => (
                Mode::SafeStop {
                    since_ns: input.now_ns,
                },
                Some(reason),
            ),
            (None, SetpointMode::Idle) => (Mode::Idle, None),
            (None, _) => (Mode::Following, None),
        }
    }

    /// One period: the mode's transition, the plant input, one period of physics.
    pub fn tick(&mut self, input: &BedTickInput) -> BedTick {
        let dt_s = self.dt_s();
        let stale_ns = self.options.stale_ns();
        let is_fresh = |received_ns: u64| input.now_ns.saturating_sub(received_ns) <= stale_ns;
        let previous = self.mode;
        let bound = self.bind(input);
        let (mode, stopped) = self.transition(input, bound.is_some());
        self.mode = mode;
        self.safe_stops += u64::from(stopped.is_some());
        // A stop of the bed's own ends the run; so does a timeout or a lost daemon during a
        // commanded stop.
        let bound_run = self.binding.run();
        let own_stop = matches!(mode, Mode::SafeStop { .. })
            && (input.daemon == DaemonToken::Lost
                || input.setpoint.is_none_or(|sp| {
                    sp.msg.run_id != bound_run
                        || input.now_ns.saturating_sub(sp.received_ns) > stale_ns
                }));
        let ended = match self.binding {
            Binding::Bound { run } if own_stop => {
                self.binding = Binding::Open { ended: run };
                Some(run)
            }
            _ => None,
        };
        let ramping = |m: Mode| matches!(m, Mode::Idle | Mode::SafeStop { .. });
        if ramping(mode) && !ramping(previous) {
            self.ramp_rad_s = self.dyno_speed_rad_s;
        }
        let plant_input = match (mode, input.setpoint) {
            (Mode::Following, Some(sp)) => {
                self.applied_sequence = sp.msg.header.sequence_number;
                let age_s = input.now_ns.saturating_sub(sp.received_ns) as f64 * 1e-9;
                let (accelerator, brake, drive) = match input.pedals {
                    // Fresh pedals of the run followed; any others are released.
                    Some(p) if is_fresh(p.received_ns) && p.msg.run_id == sp.msg.run_id => (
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
            (Mode::Idle | Mode::SafeStop { .. }, setpoint) => {
                // A SAFE_STOP or IDLE set-point being obeyed is the one applied.
                if let Some(sp) = setpoint
                    .filter(|sp| is_fresh(sp.received_ns) && sp.msg.mode != SetpointMode::Speed)
                {
                    self.applied_sequence = sp.msg.header.sequence_number;
                }
                let (acceleration, next) =
                    ramp_step(self.ramp_rad_s, self.options.safe_stop_decel_rad_s2, dt_s);
                let plant_input = BedInput {
                    setpoint_speed_rad_s: self.ramp_rad_s,
                    setpoint_acceleration_rad_s2: acceleration,
                    ..RELEASED
                };
                self.ramp_rad_s = next;
                plant_input
            }
            _ => RELEASED,
        };
        let output = self.bed.step(&plant_input, dt_s);
        self.dyno_speed_rad_s = output.dyno_speed_rad_s;
        self.steps += 1;
        let telemetry_every = (self.options.rate_hz / self.options.telemetry_rate_hz)
            .round()
            .max(1.0) as u64;
        BedTick {
            input: plant_input,
            output,
            steps: self.steps,
            bed_time_s: self.bed.time_s(),
            applied_sequence: self.applied_sequence,
            mode,
            stopped,
            bound,
            ended,
            telemetry_due: self.steps % telemetry_every == 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_errors_name_the_field() {
        assert_eq!(BedOptions::default().validate(), Ok(()));
        let bad = [
            BedOptions {
                rate_hz: 0.0,
                ..Default::default()
            },
            BedOptions {
                telemetry_rate_hz: 2000.0,
                ..Default::default()
            },
            BedOptions {
                setpoint_timeout_s: f64::NAN,
                ..Default::default()
            },
            BedOptions {
                safe_stop_decel_rad_s2: -1.0,
                ..Default::default()
            },
            BedOptions {
                rt_priority: 100,
                ..Default::default()
            },
            BedOptions {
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
            assert_eq!(e.field, field, "{e}");
            assert!(e.to_string().starts_with(&format!("{field} = ")), "{e}");
        }
    }

    #[test]
    fn publish_parses_its_two_names_and_rejects_others_naming_the_field() {
        for publish in [Publish::Clock, Publish::Setpoint] {
            assert_eq!(publish.to_string().parse::<Publish>(), Ok(publish));
        }
        for bad in ["", "Clock", "set-point", "both"] {
            let e = bad.parse::<Publish>().unwrap_err();
            assert_eq!(e.value, bad);
            assert!(e.to_string().starts_with("publish = "), "{e}");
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

    #[test]
    fn newer_or_after_a_stale_one_or_of_a_new_run_is_accepted() {
        let sp = |seq: u64, run_id: u64| DynoSetpoint {
            header: ptb_protocol::Header::new(seq, 0),
            test_time_s: 0.0,
            speed_rad_s: 0.0,
            acceleration_rad_s2: 0.0,
            hold_s: 0.0,
            mode: SetpointMode::Speed,
            run_id,
        };
        let held = Stamped {
            msg: sp(5, 7),
            received_ns: 1_000,
        };
        let bound = Binding::Bound { run: 7 };
        let open = Binding::default();
        use Admission::*;
        assert_eq!(accept(None, &sp(0, 7), 0, 100, open), Accepted);
        assert_eq!(accept(Some(&held), &sp(6, 7), 1_050, 100, bound), Accepted);
        assert_eq!(accept(Some(&held), &sp(5, 7), 1_050, 100, bound), Older);
        assert_eq!(accept(Some(&held), &sp(4, 7), 1_050, 100, bound), Older);
        // A restart after a stale one.
        assert_eq!(accept(Some(&held), &sp(1, 7), 1_101, 100, bound), Accepted);
        // Another run while bound, fresh or not, whatever its sequence.
        assert_eq!(
            accept(Some(&held), &sp(9, 8), 1_050, 100, bound),
            ForeignRun
        );
        assert_eq!(
            accept(Some(&held), &sp(9, 8), 9_000, 100, bound),
            ForeignRun
        );
        assert_eq!(accept(None, &sp(0, 0), 0, 100, bound), ForeignRun);
        // Open: a new run counts from 0 again; the ended run is refused.
        assert_eq!(accept(Some(&held), &sp(0, 8), 1_050, 100, open), Accepted);
        let ended = Binding::Open { ended: 7 };
        assert_eq!(accept(Some(&held), &sp(6, 7), 1_050, 100, ended), EndedRun);
        assert_eq!(accept(Some(&held), &sp(0, 8), 1_050, 100, ended), Accepted);
    }
}

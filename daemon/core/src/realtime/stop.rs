//! The controlled stop (pure): one policy for every way out of a run — the operator's `stop`
//! and `abort`, a signal, an alarm, the watchdog, the software E-stop, the end of a run at
//! speed, and the shell's stop after a panic of the loop ([`StopAfterPanic`]).
//!
//! Stop categories (IEC 60204-1; category 0, the removal of power at once, is the hard-wired
//! E-stop chain's, never ptbd's):
//!
//! | what asks | deceleration | end |
//! |---|---|---|
//! | `stop`, a signal | `safe_stop_decel_mps2` | category 2: speed 0 held, `SAFE_STOP`, drive READY |
//! | `abort` | the E-stop's | category 1: after the hold `IDLE` set-points, drive OFF |
//! | software E-stop, the safety gateway lost | the E-stop's | category 1 |
//! | a fault, the end of a run at speed | `safe_stop_decel_mps2` | `realtime.stop_category` |
//! | a panic of the loop | the safe stop's (the E-stop's if one is pending) | category 1 |
//!
//! A stop in progress only ever gets stricter ([`ControlledStop::escalate`]): a faster
//! deceleration ramps on from the set-point last sent (never slower, never a jump), and
//! category 1 replaces category 2. So an E-stop during a `stop` ramp, or an `abort` during
//! it, switches to the E-stop's ramp at once and ends with the power off.
//!
//! The ramp is computed from the monotonic time since it (re)began, never from ticks: a stall
//! neither compresses nor delays it (see the catch-up policy of [`super`]).

use ptb_protocol::{DriveMode, DriverPedals, DynoSetpoint, Header, SetpointMode};

use super::limits::{LimitState, Limits};
use super::watchdog::SafeStopRamp;

/// How a controlled stop ends (IEC 60204-1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCategory {
    /// Category 1: to standstill under control, then the power off (`IDLE`, drive mode OFF).
    One,
    /// Category 2: to standstill under control, power kept on (speed 0 held, drive READY).
    Two,
}

impl StopCategory {
    /// The category of its number (1 or 2; 0 is the hard-wired chain's).
    pub fn from_number(n: u8) -> Option<Self> {
        match n {
            1 => Some(StopCategory::One),
            2 => Some(StopCategory::Two),
            _ => None,
        }
    }

    /// Its number.
    pub fn number(self) -> u8 {
        match self {
            StopCategory::One => 1,
            StopCategory::Two => 2,
        }
    }
}

/// What a stop asks for: how fast, and how it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopDemand {
    /// Deceleration at the dyno connection, rad/s² (> 0).
    pub decel_rad_s2: f64,
    /// How it ends.
    pub category: StopCategory,
}

/// What the stop sends at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopStep {
    /// A `SAFE_STOP` set-point (pedals released, drive READY).
    Ramp {
        /// Speed, rad/s.
        speed_rad_s: f64,
        /// Acceleration, rad/s².
        acceleration_rad_s2: f64,
    },
    /// Category 1 at its end: an `IDLE` set-point at 0 with drive mode OFF, at
    /// [`POWER_OFF_TICKS`] ticks in a row.
    PowerOff,
    /// The stop is complete: nothing more goes out.
    Done,
}

/// How many ticks in a row category 1's end goes out (`IDLE` at 0, drive mode OFF), each with
/// a newer sequence number: control messages are dropped rather than delayed on a congested
/// link, so one lost message must not leave the powertrain powered.
pub const POWER_OFF_TICKS: u32 = 10;

/// A controlled stop in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlledStop {
    ramp: SafeStopRamp,
    /// When the ramp (re)began, monotonic ns.
    since_ns: u64,
    category: StopCategory,
    /// How long zero is held before the end, s.
    hold_s: f64,
    /// Power-off commands sent so far (category 1).
    power_offs: u32,
}

impl ControlledStop {
    /// A stop from `from_rad_s` at `now_ns` (monotonic) as `demand` asks; zero is held for
    /// `hold_s` after the ramp.
    pub fn begin(from_rad_s: f64, demand: StopDemand, hold_s: f64, now_ns: u64) -> Self {
        Self {
            ramp: SafeStopRamp {
                start_speed_rad_s: from_rad_s,
                decel_rad_s2: demand.decel_rad_s2,
            },
            since_ns: now_ns,
            category: demand.category,
            hold_s,
            power_offs: 0,
        }
    }

    /// A demand during the stop: it takes what is stricter, never what is softer. A faster
    /// deceleration ramps on from `sent_rad_s` (the set-point last sent) from `now_ns`;
    /// category 1 replaces category 2. Whether anything changed.
    pub fn escalate(&mut self, demand: StopDemand, sent_rad_s: f64, now_ns: u64) -> bool {
        let mut changed = false;
        // At rest already the hold goes on as it is: only the end may change.
        if demand.decel_rad_s2 > self.ramp.decel_rad_s2 && sent_rad_s > 0.0 {
            changed = true;
            self.ramp = SafeStopRamp {
                start_speed_rad_s: sent_rad_s,
                decel_rad_s2: demand.decel_rad_s2,
            };
            self.since_ns = now_ns;
        }
        if demand.category == StopCategory::One && self.category == StopCategory::Two {
            self.category = StopCategory::One;
            changed = true;
        }
        changed
    }

    /// The ramp's deceleration now, rad/s².
    pub fn decel_rad_s2(&self) -> f64 {
        self.ramp.decel_rad_s2
    }

    /// How the stop ends.
    pub fn category(&self) -> StopCategory {
        self.category
    }

    /// What goes out at `now_ns` (monotonic); `sent_zero`: the set-point last sent was 0.
    pub fn step(&mut self, now_ns: u64, sent_zero: bool) -> StopStep {
        let elapsed_s = now_ns.saturating_sub(self.since_ns) as f64 * 1e-9;
        let speed_rad_s = self.ramp.speed_rad_s(elapsed_s);
        let ramp_s = self.ramp.start_speed_rad_s.max(0.0) / self.ramp.decel_rad_s2;
        if speed_rad_s <= 0.0 && sent_zero && elapsed_s > ramp_s + self.hold_s {
            if self.category == StopCategory::One && self.power_offs < POWER_OFF_TICKS {
                self.power_offs += 1;
                return StopStep::PowerOff;
            }
            return StopStep::Done;
        }
        StopStep::Ramp {
            speed_rad_s,
            acceleration_rad_s2: self.ramp.acceleration_rad_s2(elapsed_s),
        }
    }
}

/// The set-point and pedals of a stop's step (`StopStep::Done` sends nothing), clamped to the
/// limits as every set-point: `header` and `test_time_s` stamp both, `hold_s` is the
/// set-point's hold.
pub(crate) fn stop_command(
    step: StopStep,
    limits: &Limits,
    limit_state: &mut LimitState,
    now_ns: u64,
    stamp: (Header, f64, f64, u64),
) -> Option<(DriverPedals, DynoSetpoint)> {
    let (header, test_time_s, hold_s, run_id) = stamp;
    let (speed_rad_s, acceleration_rad_s2, mode, drive_mode) = match step {
        StopStep::Done => return None,
        // The ramp keeps the limits by construction; the clamp makes it certain.
        StopStep::Ramp {
            speed_rad_s,
            acceleration_rad_s2,
        } => {
            let (v, a) = limit_state.clamp(limits, speed_rad_s, acceleration_rad_s2, now_ns);
            (v, a, SetpointMode::SafeStop, DriveMode::Ready)
        }
        StopStep::PowerOff => (0.0, 0.0, SetpointMode::Idle, DriveMode::Off),
    };
    Some((
        DriverPedals {
            header,
            test_time_s,
            accelerator: 0.0,
            brake: 0.0,
            drive_mode,
            run_id,
        },
        DynoSetpoint {
            header,
            test_time_s,
            speed_rad_s,
            acceleration_rad_s2,
            hold_s,
            mode,
            run_id,
        },
    ))
}

/// The controlled stop when the loop's state is lost (its thread panicked): the same policy,
/// from the last set-point the shell published. The panic is a fault: category 1, at the
/// safe-stop deceleration, or at the E-stop's from the tick an E-stop is pending.
#[derive(Debug, Clone)]
pub struct StopAfterPanic {
    stop: ControlledStop,
    last: DynoSetpoint,
    limits: Limits,
    limit_state: LimitState,
    estop: StopDemand,
}

impl StopAfterPanic {
    /// The stop from `last` (the set-point last published) at `now_ns`: `decel_rad_s2` and
    /// `estop_decel_rad_s2` as the loop's policy has them, `estop` whether one is pending.
    pub fn new(last: DynoSetpoint, policy: &super::LoopPolicy, estop: bool, now_ns: u64) -> Self {
        let mut limit_state = LimitState::default();
        limit_state.clamp(&policy.limits, last.speed_rad_s, 0.0, now_ns);
        let estop_demand = policy.demand(super::StopKind::Estop);
        let demand = if estop {
            estop_demand
        } else {
            StopDemand {
                decel_rad_s2: policy.decel_rad_s2,
                category: StopCategory::One,
            }
        };
        Self {
            stop: ControlledStop::begin(last.speed_rad_s, demand, policy.stop_hold_s, now_ns),
            last,
            limits: policy.limits,
            limit_state,
            estop: estop_demand,
        }
    }

    /// What goes out at `now_ns` (monotonic; `wall_time_ns` for the header), `estop` whether
    /// an E-stop is pending; `None`: the stop is complete.
    pub fn tick(
        &mut self,
        now_ns: u64,
        wall_time_ns: u64,
        estop: bool,
    ) -> Option<(DriverPedals, DynoSetpoint)> {
        if estop {
            let sent = self.limit_state.last_setpoint_rad_s().unwrap_or(0.0);
            self.stop.escalate(self.estop, sent, now_ns);
        }
        let sent_zero = self.limit_state.last_setpoint_rad_s() == Some(0.0);
        let step = self.stop.step(now_ns, sent_zero);
        let sequence = self.last.header.sequence_number + 1;
        let out = stop_command(
            step,
            &self.limits,
            &mut self.limit_state,
            now_ns,
            (
                Header::new(sequence, wall_time_ns),
                self.last.test_time_s,
                self.last.hold_s,
                self.last.run_id,
            ),
        )?;
        self.last = out.1;
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn demand(decel_rad_s2: f64, category: StopCategory) -> StopDemand {
        StopDemand {
            decel_rad_s2,
            category,
        }
    }

    /// Steps the stop every millisecond from `from_ns` to `to_ns`, as a loop that sends each
    /// ramp value: the speeds sent.
    fn drive(stop: &mut ControlledStop, from_ns: u64, to_ns: u64) -> Vec<StopStep> {
        let mut last = f64::NAN;
        (from_ns..to_ns)
            .step_by(MS as usize)
            .map(|t| {
                let s = stop.step(t, last == 0.0);
                if let StopStep::Ramp { speed_rad_s, .. } = s {
                    last = speed_rad_s;
                }
                s
            })
            .collect()
    }

    #[test]
    fn category_2_holds_zero_then_ends_with_the_power_on() {
        let mut s = ControlledStop::begin(10.0, demand(10.0, StopCategory::Two), 0.5, 0);
        let steps = drive(&mut s, 0, 2000 * MS);
        assert_eq!(
            steps[0],
            StopStep::Ramp {
                speed_rad_s: 10.0,
                acceleration_rad_s2: -10.0
            }
        );
        // 1 s of ramp, 0.5 s held at 0, then done (ticks at 0, 1, … ms: the last one strictly
        // after 1.5 s is at 1501 ms).
        let done = steps.iter().position(|s| *s == StopStep::Done).unwrap();
        assert_eq!(done, 1501);
        assert!(!steps.contains(&StopStep::PowerOff));
        assert!(steps[1000..1501].iter().all(|s| matches!(
            s,
            StopStep::Ramp {
                speed_rad_s: 0.0,
                ..
            }
        )));
    }

    #[test]
    fn a_faster_demand_ramps_on_from_the_set_point_last_sent_and_a_softer_one_changes_nothing() {
        let mut s = ControlledStop::begin(20.0, demand(10.0, StopCategory::Two), 0.5, 0);
        // 1 s in: 10 rad/s. A softer demand is ignored.
        assert!(!s.escalate(demand(5.0, StopCategory::Two), 10.0, 1000 * MS));
        assert!(s.escalate(demand(40.0, StopCategory::One), 10.0, 1000 * MS));
        assert_eq!(s.category(), StopCategory::One);
        assert_eq!(
            s.step(1000 * MS, false),
            StopStep::Ramp {
                speed_rad_s: 10.0,
                acceleration_rad_s2: -40.0
            }
        );
        let StopStep::Ramp { speed_rad_s, .. } = s.step(1100 * MS, false) else {
            panic!("on the ramp");
        };
        assert!((speed_rad_s - 6.0).abs() < 1e-12, "{speed_rad_s}");
        // 0.25 s of the faster ramp, 0.5 s held, then the power off at POWER_OFF_TICKS ticks
        // in a row, then done.
        let steps = drive(&mut s, 1000 * MS, 3000 * MS);
        let off = steps.iter().position(|s| *s == StopStep::PowerOff).unwrap();
        assert_eq!(off, 751);
        let n = POWER_OFF_TICKS as usize;
        assert!(steps[off..off + n].iter().all(|s| *s == StopStep::PowerOff));
        assert_eq!(steps[off + n], StopStep::Done);
        // The slower one never comes back.
        assert!(!s.escalate(demand(10.0, StopCategory::Two), 5.0, 3000 * MS));
        assert_eq!(s.decel_rad_s2(), 40.0);
    }

    #[test]
    fn an_escalation_at_rest_only_changes_the_end() {
        let mut s = ControlledStop::begin(1.0, demand(10.0, StopCategory::Two), 0.5, 0);
        let _ = drive(&mut s, 0, 300 * MS);
        assert!(s.escalate(demand(40.0, StopCategory::One), 0.0, 300 * MS));
        let steps = drive(&mut s, 300 * MS, 1000 * MS);
        // Held from 0.1 s, the end still at 0.6 s (the tick at 600 or 601 ms, as the
        // rounding of 0.6 falls): the hold was not restarted.
        let off = steps.iter().position(|s| *s == StopStep::PowerOff).unwrap();
        assert!((300..=301).contains(&off), "{off}");
    }
}

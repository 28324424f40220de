//! Driver models (spec section 5): they read the schedule and the simulated vehicle speed
//! and send accelerator and brake pedal positions (0..1) to the powertrain.
//!
//! - [`LookAheadDriver`]: the default. Feed-forward from the road-load model towards the
//!   target a look-ahead time ahead (so it anticipates instead of reacting), an integral term
//!   for what the model does not know, anti-windup, and pedal rate limits.
//! - [`PidDriver`]: a plain PID on the speed error, the baseline the report criticises
//!   (ch. 10.2); kept selectable so pedal activity can be compared on the same bed.
//! - [`ReplayDriver`]: feeds recorded pedal positions.

use serde::{Deserialize, Serialize};

use crate::schedule::{trace::Table, Schedule, ScheduleError};
use crate::vehicle::GenericVehicle;

/// Pedal positions, each 0..1.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Pedals {
    /// Accelerator pedal, 0..1.
    pub accelerator: f64,
    /// Brake pedal, 0..1.
    pub brake: f64,
}

/// What the driver worked out on its way to the pedals; recorded with every step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriverInternals {
    /// Target minus actual speed, m/s.
    pub speed_error_mps: f64,
    /// Feed-forward acceleration from the schedule around now, m/s² (look-ahead only).
    pub feed_forward_mps2: f64,
    /// Integral of the speed error, m.
    pub error_integral_m: f64,
    /// Acceleration demanded, m/s².
    pub demand_acceleration_mps2: f64,
    /// Wheel force demanded, N.
    pub demand_force_n: f64,
}
/// What a driver sees in one step.
#[derive(Debug, Clone, Copy)]
pub struct DriverInput<'a> {
    /// Test time at the start of the step, s.
    pub time_s: f64,
    /// Simulated vehicle speed, m/s.
    pub speed_mps: f64,
    /// The schedule being driven.
    pub schedule: &'a Schedule,
}

/// The driver's model of the vehicle it drives: masses and road load from the generic vehicle,
/// propulsion force from the rated power, and the friction brake.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleModel {
    /// Road-load parameters.
    pub vehicle: GenericVehicle,
    /// Mass the chassis accelerates, kg.
    pub mass_kg: f64,
    /// Largest wheel-hub power expected from the powertrain, W.
    pub max_wheel_power_w: f64,
    /// Below this speed the propulsion force is taken as constant (traction limit), m/s.
    pub corner_speed_mps: f64,
    /// Friction brake force at full pedal, N.
    pub max_brake_force_n: f64,
}

impl VehicleModel {
    /// Expected propulsion force at full accelerator, N.
    pub fn max_drive_force_n(&self, speed_mps: f64) -> f64 {
        self.max_wheel_power_w / speed_mps.max(self.corner_speed_mps)
    }
}

/// Parameters of the look-ahead driver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LookAheadParams {
    /// Width of the feed-forward window, s: the feed-forward acceleration is the target's mean
    /// acceleration over [t − w/2, t + w/2], so the driver starts to act on a change w/2 before
    /// it comes and smooths the 1 Hz kinks of the schedule without lagging behind it.
    pub look_ahead_s: f64,
    /// Proportional gain on the speed error, 1/s.
    pub kp_per_s: f64,
    /// Integral gain on the speed error, 1/s².
    pub ki_per_s2: f64,
    /// Largest integral correction as an acceleration, m/s².
    pub integral_limit_mps2: f64,
    /// Largest accelerator pedal speed, 1/s.
    pub accelerator_rate_per_s: f64,
    /// Largest brake pedal speed, 1/s.
    pub brake_rate_per_s: f64,
}

impl Default for LookAheadParams {
    /// Tuned on the C-WTVC with the ideal powertrain: against the default PID, 0.74x the
    /// pedal travel, fewer reversals and 0.38x the largest speed deviation.
    fn default() -> Self {
        Self {
            look_ahead_s: 3.0,
            kp_per_s: 0.6,
            ki_per_s2: 0.2,
            integral_limit_mps2: 0.5,
            accelerator_rate_per_s: 2.5,
            brake_rate_per_s: 3.0,
        }
    }
}

impl LookAheadParams {
    /// Checks every parameter; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), String> {
        check_positive("driver.look_ahead_s", self.look_ahead_s)?;
        check_non_negative("driver.kp_per_s", self.kp_per_s)?;
        check_non_negative("driver.ki_per_s2", self.ki_per_s2)?;
        check_non_negative("driver.integral_limit_mps2", self.integral_limit_mps2)?;
        check_positive("driver.accelerator_rate_per_s", self.accelerator_rate_per_s)?;
        check_positive("driver.brake_rate_per_s", self.brake_rate_per_s)
    }
}

/// Parameters of the plain PID driver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidParams {
    /// Proportional gain, 1/s (acceleration per speed error).
    pub kp_per_s: f64,
    /// Integral gain, 1/s².
    pub ki_per_s2: f64,
    /// Derivative gain (acceleration per rate of speed error), dimensionless.
    pub kd: f64,
}

impl Default for PidParams {
    fn default() -> Self {
        Self {
            kp_per_s: 2.0,
            ki_per_s2: 0.5,
            kd: 0.1,
        }
    }
}

impl PidParams {
    /// Checks every parameter; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), String> {
        check_positive("driver.kp_per_s", self.kp_per_s)?;
        check_non_negative("driver.ki_per_s2", self.ki_per_s2)?;
        check_non_negative("driver.kd", self.kd)
    }
}

fn check_positive(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("{name} = {v} must be a finite number > 0"))
    }
}

fn check_non_negative(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(format!("{name} = {v} must be a finite number >= 0"))
    }
}

/// Splits a demanded wheel force into pedals through the vehicle model.
fn pedals_for_force(model: &VehicleModel, force_n: f64, speed_mps: f64) -> Pedals {
    if force_n >= 0.0 {
        Pedals {
            accelerator: (force_n / model.max_drive_force_n(speed_mps)).min(1.0),
            brake: 0.0,
        }
    } else {
        Pedals {
            accelerator: 0.0,
            brake: (-force_n / model.max_brake_force_n).min(1.0),
        }
    }
}

/// Moves `from` towards `to` by at most `max_step`.
fn rate_limit(from: f64, to: f64, max_step: f64) -> f64 {
    from + (to - from).clamp(-max_step, max_step)
}

/// The default driver: look-ahead feed-forward plus integral action.
#[derive(Debug, Clone)]
pub struct LookAheadDriver {
    params: LookAheadParams,
    model: VehicleModel,
    integral_mps: f64,
    pedals: Pedals,
    internals: DriverInternals,
}

impl LookAheadDriver {
    /// A driver with its parameters and vehicle model.
    pub fn new(params: LookAheadParams, model: VehicleModel) -> Self {
        Self {
            params,
            model,
            integral_mps: 0.0,
            pedals: Pedals::default(),
            internals: DriverInternals::default(),
        }
    }

    /// One step: the pedals for the coming `dt_s`.
    pub fn step(&mut self, input: &DriverInput<'_>, dt_s: f64) -> Pedals {
        let p = &self.params;
        let v = input.speed_mps;
        let now = input.schedule.target(input.time_s);
        let ahead = input.schedule.target(input.time_s + 0.5 * p.look_ahead_s);
        let behind = input.schedule.target(input.time_s - 0.5 * p.look_ahead_s);
        let error_mps = now.speed_mps - v;
        // Anti-windup: integrate only while the pedal that would act on the error is free.
        let saturated = (error_mps > 0.0 && self.pedals.accelerator >= 1.0)
            || (error_mps < 0.0 && self.pedals.brake >= 1.0);
        // Standing still with a standing target there is nothing to learn.
        let at_rest = now.speed_mps <= 0.0 && v <= 0.0;
        if !saturated && !at_rest {
            let limit = p.integral_limit_mps2 / p.ki_per_s2.max(f64::MIN_POSITIVE);
            self.integral_mps = (self.integral_mps + error_mps * dt_s).clamp(-limit, limit);
        }
        let feed_forward_mps2 = (ahead.speed_mps - behind.speed_mps) / p.look_ahead_s;
        let accel_mps2 =
            feed_forward_mps2 + p.kp_per_s * error_mps + p.ki_per_s2 * self.integral_mps;
        let force_n = self.model.mass_kg * accel_mps2
            + self.model.vehicle.road_load_n(v, now.gradient_percent);
        self.internals = DriverInternals {
            speed_error_mps: error_mps,
            feed_forward_mps2,
            error_integral_m: self.integral_mps,
            demand_acceleration_mps2: accel_mps2,
            demand_force_n: force_n,
        };
        let mut want = pedals_for_force(&self.model, force_n, v);
        if at_rest && ahead.speed_mps <= 0.0 {
            // Hold the vehicle at a standstill.
            want = Pedals {
                accelerator: 0.0,
                brake: want.brake.max(0.3),
            };
        }
        self.pedals = Pedals {
            accelerator: rate_limit(
                self.pedals.accelerator,
                want.accelerator,
                p.accelerator_rate_per_s * dt_s,
            ),
            brake: rate_limit(self.pedals.brake, want.brake, p.brake_rate_per_s * dt_s),
        };
        self.pedals
    }
}

/// The plain PID baseline: no model, no look-ahead, no rate limits.
#[derive(Debug, Clone)]
pub struct PidDriver {
    params: PidParams,
    model: VehicleModel,
    integral_mps: f64,
    last_error_mps: Option<f64>,
    internals: DriverInternals,
}

impl PidDriver {
    /// A PID driver; the vehicle model only scales its output to pedal units.
    pub fn new(params: PidParams, model: VehicleModel) -> Self {
        Self {
            params,
            model,
            integral_mps: 0.0,
            last_error_mps: None,
            internals: DriverInternals::default(),
        }
    }

    /// One step: the pedals for the coming `dt_s`.
    pub fn step(&mut self, input: &DriverInput<'_>, dt_s: f64) -> Pedals {
        let p = &self.params;
        let error_mps = input.schedule.target(input.time_s).speed_mps - input.speed_mps;
        self.integral_mps += error_mps * dt_s;
        let derivative = self
            .last_error_mps
            .map_or(0.0, |last| (error_mps - last) / dt_s);
        self.last_error_mps = Some(error_mps);
        let accel_mps2 =
            p.kp_per_s * error_mps + p.ki_per_s2 * self.integral_mps + p.kd * derivative;
        let force_n = self.model.mass_kg * accel_mps2;
        self.internals = DriverInternals {
            speed_error_mps: error_mps,
            feed_forward_mps2: 0.0,
            error_integral_m: self.integral_mps,
            demand_acceleration_mps2: accel_mps2,
            demand_force_n: force_n,
        };
        pedals_for_force(&self.model, force_n, input.speed_mps)
    }
}

/// Replays recorded pedal positions, linearly interpolated.
#[derive(Debug, Clone)]
pub struct ReplayDriver {
    time_s: Vec<f64>,
    pedals: Vec<Pedals>,
    speed_error_mps: f64,
}

impl ReplayDriver {
    /// Parses CSV `time_s,accelerator,brake` (times increasing, pedals 0..1).
    pub fn parse(text: &str, source: &str) -> Result<Self, ScheduleError> {
        let table = Table::parse(text, source)?;
        let time_s = table.required("time_s")?;
        let acc = table.required("accelerator")?;
        let brake = table.required("brake")?;
        for i in 0..time_s.len() {
            if i > 0 && time_s[i] <= time_s[i - 1] {
                return Err(ScheduleError::new(format!(
                    "{source} line {}: time_s does not increase",
                    table.line(i)
                )));
            }
            for (name, v) in [("accelerator", acc[i]), ("brake", brake[i])] {
                if !(0.0..=1.0).contains(&v) {
                    return Err(ScheduleError::new(format!(
                        "{source} line {}: {name} = {v} is outside 0..1",
                        table.line(i)
                    )));
                }
            }
        }
        let pedals = acc
            .iter()
            .zip(&brake)
            .map(|(&accelerator, &brake)| Pedals { accelerator, brake })
            .collect();
        Ok(Self {
            time_s,
            pedals,
            speed_error_mps: 0.0,
        })
    }

    /// The recorded pedals at `time_s` (the ends hold).
    pub fn pedals_at(&self, time_s: f64) -> Pedals {
        let n = self.time_s.len();
        let i = self.time_s.partition_point(|&t| t <= time_s);
        if i == 0 {
            return self.pedals[0];
        }
        if i >= n {
            return self.pedals[n - 1];
        }
        let (t0, t1) = (self.time_s[i - 1], self.time_s[i]);
        let f = (time_s - t0) / (t1 - t0);
        let (a, b) = (self.pedals[i - 1], self.pedals[i]);
        Pedals {
            accelerator: a.accelerator + (b.accelerator - a.accelerator) * f,
            brake: a.brake + (b.brake - a.brake) * f,
        }
    }
}

/// Driver selection and parameters, as configured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DriverConfig {
    /// The look-ahead driver.
    LookAhead(LookAheadParams),
    /// The plain PID baseline.
    Pid(PidParams),
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self::LookAhead(LookAheadParams::default())
    }
}

/// Any driver.
#[derive(Debug, Clone)]
pub enum Driver {
    /// See [`LookAheadDriver`].
    LookAhead(LookAheadDriver),
    /// See [`PidDriver`].
    Pid(PidDriver),
    /// See [`ReplayDriver`].
    Replay(ReplayDriver),
}

impl Driver {
    /// The configured closed-loop driver.
    pub fn from_config(config: &DriverConfig, model: VehicleModel) -> Result<Self, String> {
        Ok(match config {
            DriverConfig::LookAhead(p) => {
                p.validate()?;
                Self::LookAhead(LookAheadDriver::new(*p, model))
            }
            DriverConfig::Pid(p) => {
                p.validate()?;
                Self::Pid(PidDriver::new(*p, model))
            }
        })
    }

    /// One step: the pedals for the coming `dt_s`.
    pub fn step(&mut self, input: &DriverInput<'_>, dt_s: f64) -> Pedals {
        match self {
            Self::LookAhead(d) => d.step(input, dt_s),
            Self::Pid(d) => d.step(input, dt_s),
            Self::Replay(d) => {
                d.speed_error_mps = input.schedule.target(input.time_s).speed_mps - input.speed_mps;
                d.pedals_at(input.time_s)
            }
        }
    }

    /// What the last [`Driver::step`] worked out (a replay computes only the speed error).
    pub fn internals(&self) -> DriverInternals {
        match self {
            Self::LookAhead(d) => d.internals,
            Self::Pid(d) => d.internals,
            Self::Replay(d) => DriverInternals {
                speed_error_mps: d.speed_error_mps,
                ..DriverInternals::default()
            },
        }
    }
}

/// How busy the pedals were: total travel and direction reversals.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PedalActivity {
    /// Sum of |Δaccelerator| over the run.
    pub accelerator_travel: f64,
    /// Sum of |Δbrake| over the run.
    pub brake_travel: f64,
    /// How often a pedal changed direction (by more than 1 %).
    pub reversals: u64,
    #[serde(skip)]
    last: Option<Pedals>,
    #[serde(skip)]
    trend: [f64; 2],
    #[serde(skip)]
    anchor: [f64; 2],
}

impl PedalActivity {
    /// Adds one step's pedals.
    pub fn record(&mut self, pedals: Pedals) {
        let now = [pedals.accelerator, pedals.brake];
        if let Some(last) = self.last {
            self.accelerator_travel += (pedals.accelerator - last.accelerator).abs();
            self.brake_travel += (pedals.brake - last.brake).abs();
        } else {
            self.anchor = now;
        }
        for ((&value, anchor), trend) in now.iter().zip(&mut self.anchor).zip(&mut self.trend) {
            let delta = value - *anchor;
            if delta.abs() > 0.01 {
                if *trend != 0.0 && delta.signum() != *trend {
                    self.reversals += 1;
                }
                *trend = delta.signum();
                *anchor = value;
            }
        }
        self.last = Some(pedals);
    }

    /// Total pedal travel (both pedals).
    pub fn total_travel(&self) -> f64 {
        self.accelerator_travel + self.brake_travel
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replay_interpolates_and_validates() {
        let r =
            ReplayDriver::parse("time_s,accelerator,brake\n0,0,0\n2,1,0\n3,0,0.5\n", "r").unwrap();
        assert_eq!(
            r.pedals_at(1.0),
            Pedals {
                accelerator: 0.5,
                brake: 0.0
            }
        );
        assert_eq!(
            r.pedals_at(9.0),
            Pedals {
                accelerator: 0.0,
                brake: 0.5
            }
        );
        let e = ReplayDriver::parse("time_s,accelerator,brake\n0,1.2,0\n", "r").unwrap_err();
        assert!(e.0.contains("accelerator = 1.2 is outside 0..1"), "{e}");
    }

    #[test]
    fn internals_are_the_terms_of_the_pedal_demand() {
        let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
        let model = VehicleModel {
            vehicle,
            mass_kg: 15_000.0,
            max_wheel_power_w: 200e3,
            corner_speed_mps: 5.0,
            max_brake_force_n: 90e3,
        };
        // A ramp 0 -> 20 m/s over 0..20 s, then 20 m/s, 2 % uphill.
        let schedule = Schedule::new(
            "ramp",
            vec![0.0, 20.0, 60.0],
            vec![0.0, 20.0, 20.0],
            vec![2.0, 2.0, 2.0],
        )
        .unwrap();
        let params = LookAheadParams::default();
        let mut d = Driver::LookAhead(LookAheadDriver::new(params, model));
        let input = DriverInput {
            time_s: 10.0,
            speed_mps: 9.0,
            schedule: &schedule,
        };
        d.step(&input, 0.01);
        let i = d.internals();
        assert!((i.speed_error_mps - 1.0).abs() < 1e-12, "{i:?}");
        // The window lies inside the ramp: its mean slope is the ramp's 1 m/s².
        assert!((i.feed_forward_mps2 - 1.0).abs() < 1e-12, "{i:?}");
        assert!((i.error_integral_m - 0.01).abs() < 1e-12, "{i:?}");
        let accel =
            i.feed_forward_mps2 + params.kp_per_s * 1.0 + params.ki_per_s2 * i.error_integral_m;
        assert!((i.demand_acceleration_mps2 - accel).abs() < 1e-12, "{i:?}");
        let force = 15_000.0 * accel + vehicle.road_load_n(9.0, 2.0);
        assert!((i.demand_force_n - force).abs() < 1e-9, "{i:?}");

        let mut replay = Driver::Replay(
            ReplayDriver::parse("time_s,accelerator,brake\n0,0.2,0\n", "r").unwrap(),
        );
        replay.step(&input, 0.01);
        assert_eq!(
            replay.internals(),
            DriverInternals {
                speed_error_mps: 1.0,
                ..DriverInternals::default()
            }
        );
    }

    #[test]
    fn pedal_activity_counts_travel_and_reversals() {
        let mut a = PedalActivity::default();
        for acc in [0.0, 0.5, 1.0, 0.5, 0.5, 0.8] {
            a.record(Pedals {
                accelerator: acc,
                brake: 0.0,
            });
        }
        assert!((a.accelerator_travel - 1.8).abs() < 1e-12);
        assert_eq!(a.reversals, 2);
    }

    #[test]
    fn rate_limit_bounds_the_step() {
        assert_eq!(rate_limit(0.0, 1.0, 0.1), 0.1);
        assert_eq!(rate_limit(0.5, 0.45, 0.1), 0.45);
    }

    #[test]
    fn parameter_errors_name_the_field() {
        let e = LookAheadParams {
            look_ahead_s: 0.0,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("driver.look_ahead_s"), "{e}");
        let e = PidParams {
            kd: -1.0,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("driver.kd"), "{e}");
    }
}

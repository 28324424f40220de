//! Driver models (spec section 5): they read the schedule and the simulated vehicle speed
//! and send accelerator and brake pedal positions (0..1) to the powertrain.
//!
//! - [`LookAheadDriver`]: the default. Feed-forward from the road-load model towards the
//!   target a look-ahead time ahead (so it anticipates instead of reacting), an integral term
//!   for what the model does not know, anti-windup, and pedal rate limits.
//! - [`PidDriver`]: a plain PID on the speed error, the baseline the report criticises
//!   (ch. 10.2); kept selectable so pedal activity can be compared on the same bed.
//! - [`ReplayDriver`]: feeds recorded pedal positions.
//! - [`FullLoadDriver`]: a closed-loop driver, then full accelerator (the rated-power test).

mod activity;
mod full_load;
mod full_load_hold;
mod look_ahead;
mod pid;
mod replay;

use serde::{Deserialize, Serialize};

pub use activity::PedalActivity;
pub use full_load::FullLoadDriver;
pub use full_load_hold::FullLoadHold;
pub use look_ahead::{LookAheadDriver, LookAheadParams};
pub use pid::{PidDriver, PidParams};
pub use replay::ReplayDriver;

use crate::evaluation::Tolerance;
use crate::schedule::Schedule;
use crate::vehicle::GenericVehicle;
use crate::Invalid;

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
    /// The speed the driver follows (the target; at cruise the look-ahead driver its mean)
    /// minus the actual speed, m/s.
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

fn check_positive(name: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(name, v, "must be a finite number > 0"))
    }
}

fn check_non_negative(name: &str, v: f64) -> Result<(), Invalid> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Invalid::new(name, v, "must be a finite number >= 0"))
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

/// Driver selection and parameters, as configured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum DriverConfig {
    /// The look-ahead driver.
    LookAhead(LookAheadParams),
    /// The plain PID baseline.
    Pid(PidParams),
}

impl DriverConfig {
    /// The same driver without the look-ahead driver's gentle cruise mode: one that must
    /// hold a speed exactly (the rated-power test's initial speed, report 7.1).
    pub fn without_cruise(&self) -> Self {
        match self {
            Self::LookAhead(p) => Self::LookAhead(LookAheadParams {
                cruise_window_s: 0.0,
                ..*p
            }),
            Self::Pid(p) => Self::Pid(*p),
        }
    }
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
    /// See [`FullLoadDriver`].
    FullLoad(FullLoadDriver),
}

impl Driver {
    /// The configured closed-loop driver, holding full accelerator below the band of
    /// `tolerance` ([`FullLoadHold`]).
    pub fn from_config(
        config: &DriverConfig,
        model: VehicleModel,
        tolerance: Tolerance,
    ) -> Result<Self, Invalid> {
        let hold = FullLoadHold::new(tolerance);
        Ok(match config {
            DriverConfig::LookAhead(p) => {
                p.validate()?;
                Self::LookAhead(LookAheadDriver::new(*p, model, hold))
            }
            DriverConfig::Pid(p) => {
                p.validate()?;
                Self::Pid(PidDriver::new(*p, model, hold))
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
            Self::FullLoad(d) => d.step(input, dt_s),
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
            Self::FullLoad(d) => d.internals(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let hold = FullLoadHold::new(Tolerance::default());
        let mut d = Driver::LookAhead(LookAheadDriver::new(params, model, hold));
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
        assert_eq!(e.field, "driver.look_ahead_s");
        assert!(e.to_string().contains("driver.look_ahead_s"), "{e}");
        let e = PidParams {
            kd: -1.0,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("driver.kd"), "{e}");
    }
}

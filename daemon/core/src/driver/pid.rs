//! The plain PID baseline the report criticises (ch. 10.2): no model, no look-ahead, no rate
//! limits; kept selectable so pedal activity can be compared on the same bed.

use serde::{Deserialize, Serialize};

use super::{check_non_negative, check_positive, pedals_for_force};
use super::{DriverInput, DriverInternals, FullLoadHold, Pedals, VehicleModel};
use crate::Invalid;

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
    pub fn validate(&self) -> Result<(), Invalid> {
        check_positive("driver.kp_per_s", self.kp_per_s)?;
        check_non_negative("driver.ki_per_s2", self.ki_per_s2)?;
        check_non_negative("driver.kd", self.kd)
    }
}

/// The plain PID baseline: no model, no look-ahead, no rate limits.
#[derive(Debug, Clone)]
pub struct PidDriver {
    params: PidParams,
    model: VehicleModel,
    hold: FullLoadHold,
    integral_mps: f64,
    last_error_mps: Option<f64>,
    accelerator: f64,
    pub(super) internals: DriverInternals,
}

impl PidDriver {
    /// A PID driver; the vehicle model only scales its output to pedal units.
    pub fn new(params: PidParams, model: VehicleModel, hold: FullLoadHold) -> Self {
        Self {
            params,
            model,
            hold,
            integral_mps: 0.0,
            last_error_mps: None,
            accelerator: 0.0,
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
        let want = pedals_for_force(&self.model, force_n, input.speed_mps);
        let pedals = self.hold.apply(input, dt_s, self.accelerator, want);
        self.accelerator = pedals.accelerator;
        pedals
    }
}

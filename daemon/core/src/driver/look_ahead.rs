//! The look-ahead driver (spec section 5), the default: feed-forward from the road-load model
//! towards the target a look-ahead time ahead (so it anticipates instead of reacting), an
//! integral term for what the model does not know, anti-windup, and pedal rate limits.

use serde::{Deserialize, Serialize};

use crate::schedule::Schedule;
use crate::units::kmh_to_mps;
use crate::Invalid;

use super::{check_non_negative, check_positive, pedals_for_force, rate_limit};
use super::{DriverInput, DriverInternals, FullLoadHold, Pedals, VehicleModel};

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
    /// Width of the cruise window, s (0: none). Where the target stays within
    /// `cruise_range_kmh` over [t − w/2, t + w/2], the driver follows the target's mean over
    /// that window and its mean slope instead of the 1 Hz points, which jitter by a few tenths
    /// of a km/h at steady cruise: a person holds the pedal there (report ch. 10.2). The mean
    /// lies within the target's range over the window, a fraction of the band.
    pub cruise_window_s: f64,
    /// Range of the target over the cruise window up to which the driver is at cruise alone,
    /// km/h; from there to twice it, it blends back to following the target itself.
    pub cruise_range_kmh: f64,
    /// At cruise, the share of the speed error the driver acts on (and integrates), 0..1: a
    /// person at cruise corrects gently, and the pedal stays nearly put where the road load
    /// does not change.
    pub cruise_gain: f64,
    /// The speed error up to which the gentle cruise gain applies, km/h; beyond 1.5 times it
    /// the driver acts on the whole error again (a vehicle that falls behind, say at its speed
    /// limit, is driven as anywhere else).
    pub cruise_error_kmh: f64,
}

/// What the driver follows at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reference {
    /// Speed, m/s.
    speed_mps: f64,
    /// Feed-forward acceleration, m/s².
    feed_forward_mps2: f64,
    /// How much of a cruise this is, 0..1.
    cruise: f64,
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
            cruise_window_s: 10.0,
            cruise_range_kmh: 1.8,
            cruise_gain: 0.2,
            cruise_error_kmh: 1.0,
        }
    }
}

impl LookAheadParams {
    /// Checks every parameter; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), Invalid> {
        check_positive("driver.look_ahead_s", self.look_ahead_s)?;
        check_non_negative("driver.kp_per_s", self.kp_per_s)?;
        check_non_negative("driver.ki_per_s2", self.ki_per_s2)?;
        check_non_negative("driver.integral_limit_mps2", self.integral_limit_mps2)?;
        check_positive("driver.accelerator_rate_per_s", self.accelerator_rate_per_s)?;
        check_positive("driver.brake_rate_per_s", self.brake_rate_per_s)?;
        check_non_negative("driver.cruise_window_s", self.cruise_window_s)?;
        check_positive("driver.cruise_range_kmh", self.cruise_range_kmh)?;
        check_positive("driver.cruise_error_kmh", self.cruise_error_kmh)?;
        if !(0.0..=1.0).contains(&self.cruise_gain) {
            return Err(Invalid::new(
                "driver.cruise_gain",
                self.cruise_gain,
                "must be in 0..1",
            ));
        }
        Ok(())
    }

    /// What the driver follows at `time_s`: the target (`target_mps`) and the look-ahead's
    /// feed-forward (`feed_forward_mps2`); at cruise the target's mean over the cruise window
    /// and no feed-forward, blended in as the target's range over the window shrinks from
    /// twice `cruise_range_kmh` to it.
    fn reference(
        &self,
        schedule: &Schedule,
        time_s: f64,
        target_mps: f64,
        feed_forward_mps2: f64,
    ) -> Reference {
        let w = self.cruise_window_s;
        let (t0, t1) = (time_s - 0.5 * w, time_s + 0.5 * w);
        let cruise = if w > 0.0 {
            let (lo, hi) = schedule.speed_range_mps(t0, t1);
            let range = kmh_to_mps(self.cruise_range_kmh);
            ((2.0 * range - (hi - lo)) / range).clamp(0.0, 1.0)
        } else {
            0.0
        };
        if cruise == 0.0 {
            return Reference {
                speed_mps: target_mps,
                feed_forward_mps2,
                cruise,
            };
        }
        Reference {
            speed_mps: cruise * schedule.mean_speed_mps(t0, t1) + (1.0 - cruise) * target_mps,
            feed_forward_mps2: (1.0 - cruise) * feed_forward_mps2,
            cruise,
        }
    }

    /// The share of the speed error the driver acts on, 0..1: at cruise `cruise_gain` while
    /// the error `error_mps` is within `cruise_error_kmh`, fading back to all of it at 1.5
    /// times that. The proportional term takes this share, the integral its square, so the
    /// gentle loop keeps the damping of the full one at a lower bandwidth (ζ ∝ kp / √ki).
    fn gain(&self, error_mps: f64, cruise: f64) -> f64 {
        let small = kmh_to_mps(self.cruise_error_kmh);
        let gentle = cruise * ((1.5 * small - error_mps.abs()) / (0.5 * small)).clamp(0.0, 1.0);
        1.0 - gentle * (1.0 - self.cruise_gain)
    }
}

/// The default driver: look-ahead feed-forward plus integral action.
#[derive(Debug, Clone)]
pub struct LookAheadDriver {
    params: LookAheadParams,
    model: VehicleModel,
    hold: FullLoadHold,
    integral_mps: f64,
    pedals: Pedals,
    pub(super) internals: DriverInternals,
}

impl LookAheadDriver {
    /// A driver with its parameters, vehicle model and full-load hold.
    pub fn new(params: LookAheadParams, model: VehicleModel, hold: FullLoadHold) -> Self {
        Self {
            params,
            model,
            hold,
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
        let reference = p.reference(
            input.schedule,
            input.time_s,
            now.speed_mps,
            (ahead.speed_mps - behind.speed_mps) / p.look_ahead_s,
        );
        let feed_forward_mps2 = reference.feed_forward_mps2;
        let error_mps = reference.speed_mps - v;
        let gain = p.gain(error_mps, reference.cruise);
        // Anti-windup: integrate only while the pedal that would act on the error is free.
        let saturated = (error_mps > 0.0 && self.pedals.accelerator >= 1.0)
            || (error_mps < 0.0 && self.pedals.brake >= 1.0);
        // Standing still with a standing target there is nothing to learn.
        let at_rest = now.speed_mps <= 0.0 && v <= 0.0;
        if !saturated && !at_rest {
            let limit = p.integral_limit_mps2 / p.ki_per_s2.max(f64::MIN_POSITIVE);
            self.integral_mps =
                (self.integral_mps + gain * gain * error_mps * dt_s).clamp(-limit, limit);
        }
        let accel_mps2 =
            feed_forward_mps2 + p.kp_per_s * gain * error_mps + p.ki_per_s2 * self.integral_mps;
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
        let want = self.hold.apply(input, dt_s, self.pedals.accelerator, want);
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

//! The dynamometer: rotor inertia driven by the shaft and by its own
//! torque, and the speed controller that sets that torque.
//!
//! Controller: `T = kp·e + ki·∫e dt + J_dyno·a_ref`, with `e = ω_ref − ω`,
//! the torque limit and then the torque rate limit applied. The integral
//! stops while the output is saturated in the direction of the error
//! (conditional integration) and is bounded by the torque limit.

use crate::config::DynoConfig;

/// The dyno rotor and its speed controller.
#[derive(Clone, Debug)]
pub(crate) struct Dyno {
    inertia_kgm2: f64,
    kp_nm_s_per_rad: f64,
    ki_nm_per_rad: f64,
    max_torque_nm: f64,
    torque_rate_limit_nm_per_s: f64,
    speed_rad_s: f64,
    integral_nm: f64,
    torque_nm: f64,
}

impl Dyno {
    /// A dyno at rest.
    pub(crate) fn new(config: &DynoConfig) -> Self {
        Self {
            inertia_kgm2: config.inertia_kgm2,
            kp_nm_s_per_rad: config.speed_kp_nm_s_per_rad,
            ki_nm_per_rad: config.speed_ki_nm_per_rad,
            max_torque_nm: config.max_torque_nm,
            torque_rate_limit_nm_per_s: config.torque_rate_limit_nm_per_s,
            speed_rad_s: 0.0,
            integral_nm: 0.0,
            torque_nm: 0.0,
        }
    }

    /// Rotor speed in rad/s.
    pub(crate) fn speed_rad_s(&self) -> f64 {
        self.speed_rad_s
    }

    /// The controller's integral in N·m.
    pub(crate) fn integral_nm(&self) -> f64 {
        self.integral_nm
    }

    /// The torque in N·m applied in the last sub-step.
    pub(crate) fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// The maximum torque in N·m (both directions).
    pub(crate) fn max_torque_nm(&self) -> f64 {
        self.max_torque_nm
    }

    /// The largest torque change in N·m over `dt_s`.
    pub(crate) fn max_torque_change_nm(&self, dt_s: f64) -> f64 {
        self.torque_rate_limit_nm_per_s * dt_s
    }

    /// Sets the state after a sub-step integrated outside (by the exact
    /// discretisation, module `linear`): rotor speed, controller integral
    /// and the torque applied.
    pub(crate) fn set_state(&mut self, speed_rad_s: f64, integral_nm: f64, torque_nm: f64) {
        self.speed_rad_s = speed_rad_s;
        self.integral_nm = integral_nm;
        self.torque_nm = torque_nm;
    }

    /// Runs the speed controller for a sub-step toward `reference_rad_s`
    /// ramping at `reference_acceleration_rad_s2`; returns the dyno torque in
    /// N·m acting on the rotor (positive accelerates it).
    pub(crate) fn control(
        &mut self,
        reference_rad_s: f64,
        reference_acceleration_rad_s2: f64,
        dt_s: f64,
    ) -> f64 {
        let error = reference_rad_s - self.speed_rad_s;
        let feed_forward = self.inertia_kgm2 * reference_acceleration_rad_s2;
        let candidate = (self.integral_nm + self.ki_nm_per_rad * error * dt_s)
            .clamp(-self.max_torque_nm, self.max_torque_nm);
        let unsaturated = self.kp_nm_s_per_rad * error + candidate + feed_forward;
        let winding_up = unsaturated.abs() > self.max_torque_nm && unsaturated * error > 0.0;
        if !winding_up {
            self.integral_nm = candidate;
        }
        let command = (self.kp_nm_s_per_rad * error + self.integral_nm + feed_forward)
            .clamp(-self.max_torque_nm, self.max_torque_nm);
        let max_change = self.max_torque_change_nm(dt_s);
        self.torque_nm += (command - self.torque_nm).clamp(-max_change, max_change);
        self.torque_nm
    }

    /// Integrates the rotor speed under the shaft torque and the dyno torque.
    pub(crate) fn accelerate(&mut self, shaft_torque_nm: f64, dyno_torque_nm: f64, dt_s: f64) {
        self.speed_rad_s += dt_s * (shaft_torque_nm + dyno_torque_nm) / self.inertia_kgm2;
    }
}

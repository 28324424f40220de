//! The combustion engine: full-load and motoring curves, a first-order
//! torque response, an idle governor, and its own speed state for when the
//! clutch is not locked.
//!
//! The torque is the net (brake) torque at the crankshaft: between the
//! motoring curve (fuel cut, negative) and the full-load curve. Net torque 0
//! therefore holds a decoupled engine at constant speed.
//!
//! The governors (idle, and speed matching before the clutch engages) are
//! proportional with gain `G = J_engine / τ_rise`: with the torque lag in the
//! loop, `τ·J·s² + J·s + G = 0` gives a damping ratio of 0.5 and a natural
//! frequency of `1/τ_rise` for the free engine; locked to the vehicle the
//! inertia is larger and the loop slower and better damped.

use crate::config::EngineConfig;
use crate::units::rpm_to_rad_s;

use super::curve::{peak_power_w, Table};

/// A combustion engine with its speed and torque state.
#[derive(Clone, Debug)]
pub(crate) struct Engine {
    inertia_kgm2: f64,
    idle_speed_rad_s: f64,
    cutoff_speed_rad_s: f64,
    full_load: Table,
    motoring: Table,
    rise_time_constant_s: f64,
    fall_time_constant_s: f64,
    governor_gain_nm_s_per_rad: f64,
    speed_rad_s: f64,
    torque_nm: f64,
}

impl Engine {
    /// An engine idling with zero net torque.
    pub(crate) fn new(config: &EngineConfig) -> Self {
        let idle_speed_rad_s = rpm_to_rad_s(config.idle_speed_rpm);
        Self {
            inertia_kgm2: config.inertia_kgm2,
            idle_speed_rad_s,
            cutoff_speed_rad_s: rpm_to_rad_s(config.cutoff_speed_rpm()),
            full_load: config.full_load_table(),
            motoring: config.motoring_table(),
            rise_time_constant_s: config.torque_rise_time_constant_s,
            fall_time_constant_s: config.torque_fall_time_constant_s,
            governor_gain_nm_s_per_rad: config.inertia_kgm2 / config.torque_rise_time_constant_s,
            speed_rad_s: idle_speed_rad_s,
            torque_nm: 0.0,
        }
    }

    /// Crankshaft speed in rad/s (never negative).
    pub(crate) fn speed_rad_s(&self) -> f64 {
        self.speed_rad_s
    }

    /// Actual net torque in N·m.
    pub(crate) fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Inertia in kg·m².
    pub(crate) fn inertia_kgm2(&self) -> f64 {
        self.inertia_kgm2
    }

    /// Idle speed in rad/s.
    pub(crate) fn idle_speed_rad_s(&self) -> f64 {
        self.idle_speed_rad_s
    }

    /// Full-load torque in N·m at `speed_rad_s` (0 beyond the cut-off).
    pub(crate) fn full_load_nm(&self, speed_rad_s: f64) -> f64 {
        self.full_load.eval(speed_rad_s)
    }

    /// Motoring (drag) torque in N·m at `speed_rad_s` (<= 0).
    pub(crate) fn motoring_nm(&self, speed_rad_s: f64) -> f64 {
        self.motoring.eval(speed_rad_s)
    }

    /// Torque demanded by an accelerator position (0..1) at the current
    /// speed: linear between the motoring and the full-load curve.
    pub(crate) fn pedal_torque_nm(&self, accelerator: f64) -> f64 {
        let motoring = self.motoring_nm(self.speed_rad_s);
        motoring + accelerator * (self.full_load_nm(self.speed_rad_s) - motoring)
    }

    /// Torque demanded by the speed governor steering to `target_rad_s`,
    /// within the curves at the current speed.
    pub(crate) fn governor_torque_nm(&self, target_rad_s: f64) -> f64 {
        let demand = self.governor_gain_nm_s_per_rad * (target_rad_s - self.speed_rad_s);
        self.clamp_to_curves(demand)
    }

    /// Moves the actual torque toward `demand_nm` over `dt_s` (first-order
    /// lag, rise and fall time constants). The idle governor sets a floor
    /// under the demand, and the torque always stays within the curves at
    /// the current speed.
    pub(crate) fn update_torque(&mut self, demand_nm: f64, dt_s: f64) {
        let floor = self.governor_torque_nm(self.idle_speed_rad_s);
        let target = self.clamp_to_curves(demand_nm.max(floor));
        let time_constant = if target > self.torque_nm {
            self.rise_time_constant_s
        } else {
            self.fall_time_constant_s
        };
        let lagged = self.torque_nm + (target - self.torque_nm) * dt_s / (time_constant + dt_s);
        self.torque_nm = self.clamp_to_curves(lagged);
    }

    /// Integrates the speed of the free engine (clutch not locked) against
    /// `load_torque_nm` taken off by the clutch; the speed never goes below 0.
    pub(crate) fn accelerate(&mut self, load_torque_nm: f64, dt_s: f64) {
        let speed = self.speed_rad_s + dt_s * (self.torque_nm - load_torque_nm) / self.inertia_kgm2;
        self.speed_rad_s = speed.max(0.0);
    }

    /// Sets the speed when the engine is locked to the driveline.
    pub(crate) fn set_speed(&mut self, speed_rad_s: f64) {
        self.speed_rad_s = speed_rad_s.max(0.0);
    }

    /// Maximum power in W of the full-load curve.
    pub(crate) fn max_power_w(&self) -> f64 {
        peak_power_w(|speed| self.full_load_nm(speed), self.cutoff_speed_rad_s)
    }

    /// The cut-off speed in rad/s (last full-load point).
    pub(crate) fn cutoff_speed_rad_s(&self) -> f64 {
        self.cutoff_speed_rad_s
    }

    fn clamp_to_curves(&self, torque_nm: f64) -> f64 {
        let low = self.motoring_nm(self.speed_rad_s);
        let high = self.full_load_nm(self.speed_rad_s);
        if torque_nm.is_nan() {
            low
        } else {
            torque_nm.clamp(low, high)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn engine_config() -> EngineConfig {
        EngineConfig {
            inertia_kgm2: 3.0,
            idle_speed_rpm: 600.0,
            rated_speed_rpm: 1900.0,
            torque_rise_time_constant_s: 0.2,
            torque_fall_time_constant_s: 0.05,
            full_load_speed_rpm: vec![500.0, 1000.0, 1400.0, 1900.0, 2200.0],
            full_load_torque_nm: vec![600.0, 1200.0, 1200.0, 1000.0, 0.0],
            motoring_speed_rpm: vec![500.0, 2200.0],
            motoring_torque_nm: vec![-60.0, -160.0],
        }
    }

    #[test]
    fn free_engine_holds_idle() {
        let mut engine = Engine::new(&engine_config());
        engine.set_speed(0.0);
        for _ in 0..50_000 {
            engine.update_torque(-1e9, 1e-4);
            engine.accelerate(0.0, 1e-4);
        }
        let idle = engine.idle_speed_rad_s();
        assert!((engine.speed_rad_s() - idle).abs() < 0.01 * idle);
        assert!(engine.torque_nm().abs() < 1.0);
    }

    #[test]
    fn torque_reaches_full_load_after_five_time_constants() {
        let mut engine = Engine::new(&engine_config());
        let speed = rpm_to_rad_s(1200.0);
        engine.set_speed(speed);
        for _ in 0..10_000 {
            engine.update_torque(1e9, 1e-4);
        }
        let full_load = engine.full_load_nm(speed);
        assert!((full_load - 1200.0).abs() < 1e-9);
        let error = full_load - engine.torque_nm();
        assert!(error >= 0.0 && error < 0.01 * full_load, "error {error}");
    }

    #[test]
    fn curves_are_finite_everywhere_and_zero_above_cutoff() {
        let engine = Engine::new(&engine_config());
        for speed in [0.0, 1.0, 100.0, 230.0, 1e6, f64::INFINITY] {
            assert!(engine.full_load_nm(speed).is_finite());
            assert!(engine.motoring_nm(speed).is_finite());
        }
        assert_eq!(engine.full_load_nm(rpm_to_rad_s(2300.0)), 0.0);
        // Peak power of this curve: 1000 N·m at 1900 rpm = 199 kW.
        let expected = 1000.0 * rpm_to_rad_s(1900.0);
        assert!((engine.max_power_w() - expected).abs() < 1e-3 * expected);
    }
}

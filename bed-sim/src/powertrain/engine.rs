//! The combustion engine: full-load and motoring curves, a first-order
//! torque response (or two first-order parts, fast and boost, report
//! 2.3.1), an idle governor, its own speed state for when the clutch is not
//! locked, and optionally a fuel rate map and a thermal state (module
//! `thermal`).
//!
//! Two-part build-up: the demand is split into the fast part, up to the
//! instant torque `T_i(ω)`, and the boost part, the rest. Each follows its
//! target as a first-order lag: the fast part with the rise time constant,
//! the boost part with `τ_b(ω)`; both fall with the fall time constant. A
//! step from 0 to `T ≥ T_i` at constant speed thus gives
//! `T_i·(1 − e^(−t/τ_rise)) + (T − T_i)·(1 − e^(−t/τ_b))`.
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

use super::curve::{peak_power_w, Map, Table};
use super::thermal::Thermal;

/// Torque in N·m above the motoring curve below which the engine is in
/// fuel cut.
const FUEL_CUT_MARGIN_NM: f64 = 1.0;

/// The boost part of the torque build-up.
#[derive(Clone, Debug)]
struct Boost {
    instant_torque: Table,
    time_constant: Table,
}

/// The fuel rate map.
#[derive(Clone, Debug)]
struct FuelMap {
    rate_g_per_s: Map,
    lower_heating_value_j_per_g: f64,
}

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
    boost: Option<Boost>,
    fuel_map: Option<FuelMap>,
    thermal: Option<Thermal>,
    speed_rad_s: f64,
    torque_nm: f64,
    boost_torque_nm: f64,
    fuel_rate_g_per_s: f64,
    fuel_mass_g: f64,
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
            boost: config.boost.as_ref().map(|boost| Boost {
                instant_torque: Table::from_rpm(
                    &boost.instant_torque_speed_rpm,
                    &boost.instant_torque_nm,
                ),
                time_constant: Table::from_rpm(
                    &boost.time_constant_speed_rpm,
                    &boost.time_constant_s,
                ),
            }),
            fuel_map: config.fuel_map.as_ref().map(|map| FuelMap {
                rate_g_per_s: Map::new(
                    map.speed_rpm.iter().copied().map(rpm_to_rad_s).collect(),
                    map.torque_nm.clone(),
                    map.fuel_g_per_s.clone(),
                ),
                lower_heating_value_j_per_g: map.lower_heating_value_j_per_g,
            }),
            thermal: config.thermal.as_ref().map(Thermal::new),
            speed_rad_s: idle_speed_rad_s,
            torque_nm: 0.0,
            boost_torque_nm: 0.0,
            fuel_rate_g_per_s: 0.0,
            fuel_mass_g: 0.0,
        }
    }

    /// Fuel rate in g/s of the last step (0 without a fuel map).
    pub(crate) fn fuel_rate_g_per_s(&self) -> f64 {
        self.fuel_rate_g_per_s
    }

    /// True when the engine has a fuel map.
    pub(crate) fn has_fuel_map(&self) -> bool {
        self.fuel_map.is_some()
    }

    /// Fuel burnt in g since the start.
    pub(crate) fn fuel_mass_g(&self) -> f64 {
        self.fuel_mass_g
    }

    /// The thermal state, if the engine has one.
    pub(crate) fn thermal(&self) -> Option<&Thermal> {
        self.thermal.as_ref()
    }

    /// The thermal state to command (soak, warm-up), if the engine has one.
    pub(crate) fn thermal_mut(&mut self) -> Option<&mut Thermal> {
        self.thermal.as_mut()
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

    /// Full-load torque in N·m at `speed_rad_s` in the present thermal
    /// state (hot: the full-load curve, 0 beyond the cut-off).
    pub(crate) fn full_load_nm(&self, speed_rad_s: f64) -> f64 {
        let hot = self.full_load.eval(speed_rad_s);
        match &self.thermal {
            None => hot,
            Some(thermal) => {
                let extra_friction =
                    (thermal.friction_factor() - 1.0) * self.motoring.eval(speed_rad_s).abs();
                hot * thermal.full_load_fraction() - extra_friction
            }
        }
    }

    /// Full-load torque in N·m at `speed_rad_s` of the hot engine (the
    /// full-load curve, what the rated power is taken from).
    pub(crate) fn hot_full_load_nm(&self, speed_rad_s: f64) -> f64 {
        self.full_load.eval(speed_rad_s)
    }

    /// Motoring (drag) torque in N·m at `speed_rad_s` (<= 0) in the present
    /// thermal state.
    pub(crate) fn motoring_nm(&self, speed_rad_s: f64) -> f64 {
        let hot = self.motoring.eval(speed_rad_s);
        match &self.thermal {
            None => hot,
            Some(thermal) => hot * thermal.friction_factor(),
        }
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
    /// lag, rise and fall time constants; or the fast and boost parts, see
    /// the module doc). The idle governor sets a floor under the demand,
    /// and the torque always stays within the curves at the current speed.
    /// Then the fuel rate and the thermal state advance by `dt_s`.
    pub(crate) fn update_torque(&mut self, demand_nm: f64, dt_s: f64) {
        let floor = self.governor_torque_nm(self.idle_speed_rad_s);
        let target = self.clamp_to_curves(demand_nm.max(floor));
        let lag = |state: f64, target: f64, rise_s: f64, fall_s: f64| {
            let time_constant = if target > state { rise_s } else { fall_s };
            state + (target - state) * dt_s / (time_constant + dt_s)
        };
        let (rise_s, fall_s) = (self.rise_time_constant_s, self.fall_time_constant_s);
        match &self.boost {
            None => {
                let lagged = lag(self.torque_nm, target, rise_s, fall_s);
                self.torque_nm = self.clamp_to_curves(lagged);
            }
            Some(boost) => {
                let instant = boost.instant_torque.eval(self.speed_rad_s).max(0.0);
                let fast_target = target.min(instant);
                let boost_target = target - fast_target;
                let fast = lag(
                    self.torque_nm - self.boost_torque_nm,
                    fast_target,
                    rise_s,
                    fall_s,
                );
                let boost_s = boost.time_constant.eval(self.speed_rad_s);
                let boosted = lag(self.boost_torque_nm, boost_target, boost_s, fall_s);
                self.torque_nm = self.clamp_to_curves(fast + boosted);
                self.boost_torque_nm = boosted.clamp(0.0, self.torque_nm.max(0.0));
            }
        }
        self.update_fuel_and_heat(dt_s);
    }

    fn update_fuel_and_heat(&mut self, dt_s: f64) {
        let Some(map) = &self.fuel_map else {
            return;
        };
        let speed = self.speed_rad_s;
        let fuel_cut = self.torque_nm <= self.motoring_nm(speed) + FUEL_CUT_MARGIN_NM;
        self.fuel_rate_g_per_s = if fuel_cut {
            0.0
        } else {
            map.rate_g_per_s.eval(speed, self.torque_nm).max(0.0)
        };
        self.fuel_mass_g += self.fuel_rate_g_per_s * dt_s;
        let fuel_power_w = self.fuel_rate_g_per_s * map.lower_heating_value_j_per_g;
        let hot_full_load = self.full_load.eval(speed);
        let load = (!fuel_cut).then(|| {
            if hot_full_load > 0.0 {
                self.torque_nm / hot_full_load
            } else {
                0.0
            }
        });
        if let Some(thermal) = &mut self.thermal {
            thermal.run(fuel_power_w, load, dt_s);
        }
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
        peak_power_w(
            |speed| self.hot_full_load_nm(speed),
            self.cutoff_speed_rad_s,
        )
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
            boost: None,
            fuel_map: None,
            thermal: None,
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

    /// The test engine with a boost part: instant torque 40 % of the
    /// 1200 N·m plateau, boost time constant 1.2 s at 1000 rpm falling to
    /// 0.6 s at 1600 rpm (engineering values of a turbo diesel).
    fn boosted_config() -> EngineConfig {
        EngineConfig {
            boost: Some(crate::config::EngineBoostConfig {
                instant_torque_speed_rpm: vec![500.0, 2200.0],
                instant_torque_nm: vec![480.0, 480.0],
                time_constant_speed_rpm: vec![1000.0, 1600.0],
                time_constant_s: vec![1.2, 0.6],
            }),
            ..engine_config()
        }
    }

    /// Torque after a load step from 0 to full load, held at `speed_rpm`
    /// for `time_s` (step 1e-4 s).
    fn step_response(config: &EngineConfig, speed_rpm: f64, time_s: f64) -> f64 {
        let mut engine = Engine::new(config);
        engine.set_speed(rpm_to_rad_s(speed_rpm));
        let dt = 1e-4;
        for _ in 0..(time_s / dt).round() as usize {
            engine.update_torque(1e9, dt);
        }
        engine.torque_nm()
    }

    #[test]
    fn two_part_build_up_reaches_63_percent_of_each_part_at_its_time_constant() {
        let config = boosted_config();
        let instant = 480.0;
        let fraction = 1.0 - (-1.0f64).exp();
        let hot = Engine::new(&config);
        for (speed_rpm, boost_s) in [(1000.0, 1.2), (1300.0, 0.9), (1600.0, 0.6)] {
            // 1200 N·m to 1400 rpm, 1120 N·m at 1600 rpm.
            let full = hot.full_load_nm(rpm_to_rad_s(speed_rpm));
            // At the boost time constant the fast part (τ 0.2 s) is complete
            // to e^(−τ_b/0.2) and the boost part at 63.2 %.
            let fast_done = 1.0 - (-boost_s / 0.2f64).exp();
            let expected = instant * fast_done + (full - instant) * fraction;
            let torque = step_response(&config, speed_rpm, boost_s);
            let boost_fraction = (torque - instant * fast_done) / (full - instant);
            eprintln!(
                "{speed_rpm} rpm: {torque:.1} N·m after τ_b = {boost_s} s (expected {expected:.1}), boost part at {:.2} %",
                100.0 * boost_fraction
            );
            assert!(
                (torque - expected).abs() < 0.002 * full,
                "{speed_rpm} rpm: {torque} vs {expected}"
            );
            // After the fast time constant only: the fast part at 63.2 %.
            let early = step_response(&config, speed_rpm, 0.2);
            let boost_early = (full - instant) * (1.0 - (-0.2 / boost_s).exp());
            let fast_fraction = (early - boost_early) / instant;
            assert!(
                (fast_fraction - fraction).abs() < 0.005,
                "{speed_rpm} rpm: {fast_fraction}"
            );
        }
        // Without the boost part the same step is one lag of 0.2 s.
        let single = step_response(&engine_config(), 1000.0, 0.2);
        assert!((single / 1200.0 - fraction).abs() < 0.005, "{single}");
    }

    fn thermal_config() -> EngineConfig {
        EngineConfig {
            fuel_map: Some(crate::config::FuelMapConfig {
                speed_rpm: vec![500.0, 2200.0],
                torque_nm: vec![0.0, 1200.0],
                fuel_g_per_s: vec![vec![0.3, 5.0], vec![1.2, 20.0]],
                lower_heating_value_j_per_g: 42_700.0,
            }),
            thermal: Some(crate::config::EngineThermalConfig {
                ambient_temperature_degc: 20.0,
                initial_coolant_temperature_degc: 20.0,
                initial_aftertreatment_temperature_degc: 20.0,
                coolant_heat_capacity_j_per_k: 60_000.0,
                coolant_heat_fraction: 0.3,
                thermostat_temperature_degc: 85.0,
                coolant_soak_time_constant_s: 7200.0,
                cold_friction_factor: 1.6,
                exhaust_temperature_idle_degc: 180.0,
                exhaust_temperature_full_load_degc: 500.0,
                aftertreatment_time_constant_s: 120.0,
                aftertreatment_soak_time_constant_s: 1800.0,
                light_off_temperature_degc: 250.0,
                cold_full_load_fraction: 0.8,
            }),
            ..engine_config()
        }
    }

    #[test]
    fn a_cold_engine_has_more_friction_and_less_full_load_until_warm() {
        let mut engine = Engine::new(&thermal_config());
        let speed = rpm_to_rad_s(1200.0);
        engine.set_speed(speed);
        // Cold: friction × 1.6, full load × 0.8 less the extra friction.
        let hot_motoring = Engine::new(&engine_config()).motoring_nm(speed);
        assert!((engine.motoring_nm(speed) - 1.6 * hot_motoring).abs() < 1e-9);
        let cold_full = 0.8 * 1200.0 + 0.6 * hot_motoring;
        assert!((engine.full_load_nm(speed) - cold_full).abs() < 1e-9);
        // Full load at 1200 rpm heats the coolant with 30 % of the fuel's heat.
        let dt = 1e-3;
        let mut heat_j = 0.0;
        for _ in 0..20_000 {
            engine.update_torque(1e9, dt);
            heat_j += 0.3 * engine.fuel_rate_g_per_s() * 42_700.0 * dt;
        }
        let thermal = engine.thermal().unwrap();
        let rise = thermal.coolant_degc() - 20.0;
        // Below the thermostat the rise is the heat over the capacity, less
        // the small loss to ambient (τ 2 h: under 1 % in 20 s).
        let adiabatic = heat_j / 60_000.0;
        eprintln!("20 s at full load: coolant +{rise:.1} K (adiabatic {adiabatic:.1} K), after-treatment {:.0} °C, fuel {:.0} g", thermal.aftertreatment_degc(), engine.fuel_mass_g());
        assert!(
            rise < adiabatic && rise > 0.99 * adiabatic,
            "{rise} vs {adiabatic}"
        );
        // After-treatment toward the exhaust temperature of the cold full
        // load (load fraction cold_full / 1200) with τ 120 s, to a few kelvin
        // (the torque builds up over the first second, the limit rises).
        let exhaust = 180.0 + 320.0 * cold_full / 1200.0;
        let expected = 20.0 + (exhaust - 20.0) * (1.0 - (-20.0 / 120.0f64).exp());
        let aftertreatment = thermal.aftertreatment_degc();
        assert!(
            (aftertreatment - expected).abs() < 3.0,
            "{aftertreatment} vs {expected}"
        );
        assert!(engine.full_load_nm(speed) > cold_full);
        // Warm: the hot curves.
        engine.thermal_mut().unwrap().warm_up();
        assert!((engine.full_load_nm(speed) - 1200.0).abs() < 1e-9);
        assert!((engine.motoring_nm(speed) - hot_motoring).abs() < 1e-9);
        // A soak of one coolant time constant: 63.2 % of the way to ambient.
        engine.thermal_mut().unwrap().soak(7200.0);
        let coolant = engine.thermal().unwrap().coolant_degc();
        assert!(
            (coolant - (20.0 + 65.0 * (-1.0f64).exp())).abs() < 1e-9,
            "{coolant}"
        );
        assert!(engine.full_load_nm(speed) < 1200.0);
    }
}

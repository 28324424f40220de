//! The engine's coarse thermal state: two heat stores, the coolant (engine
//! block) and the after-treatment, in °C.
//!
//! * Coolant: `C·dT/dt = f·ṁ·H_u − C·(T − T_amb)/τ_soak`, capped at the
//!   thermostat temperature (the radiator takes the rest).
//! * After-treatment: a first-order lag (`τ_at`) toward the exhaust
//!   temperature, linear in the load fraction between idle and full load
//!   (the coolant temperature in fuel cut: air through the engine).
//! * Soak (engine off): both decay to ambient, exactly
//!   `T_amb + (T − T_amb)·e^(−t/τ)` with their soak time constants.
//!
//! Effects: the friction (motoring torque) is `k(T)` times the hot one,
//! `k` linear from `cold_friction_factor` at ambient to 1 at the thermostat
//! temperature, and the full-load torque loses the same extra friction; the
//! full-load torque is further limited to a fraction rising linearly from
//! `cold_full_load_fraction` at ambient after-treatment temperature to 1 at
//! light-off.

use crate::config::EngineThermalConfig;

/// The thermal state with its parameters.
#[derive(Clone, Debug)]
pub(crate) struct Thermal {
    config: EngineThermalConfig,
    coolant_degc: f64,
    aftertreatment_degc: f64,
}

impl Thermal {
    /// The state at its initial temperatures.
    pub(crate) fn new(config: &EngineThermalConfig) -> Self {
        Self {
            config: config.clone(),
            coolant_degc: config.initial_coolant_temperature_degc,
            aftertreatment_degc: config.initial_aftertreatment_temperature_degc,
        }
    }

    /// Coolant temperature in °C.
    pub(crate) fn coolant_degc(&self) -> f64 {
        self.coolant_degc
    }

    /// After-treatment temperature in °C.
    pub(crate) fn aftertreatment_degc(&self) -> f64 {
        self.aftertreatment_degc
    }

    /// Friction as a multiple of the hot friction (>= 1).
    pub(crate) fn friction_factor(&self) -> f64 {
        let c = &self.config;
        let coldness = (c.thermostat_temperature_degc - self.coolant_degc)
            / (c.thermostat_temperature_degc - c.ambient_temperature_degc);
        1.0 + (c.cold_friction_factor - 1.0) * coldness.clamp(0.0, 1.0)
    }

    /// Fraction of the full-load torque allowed (0..1).
    pub(crate) fn full_load_fraction(&self) -> f64 {
        let c = &self.config;
        let warmth = (self.aftertreatment_degc - c.ambient_temperature_degc)
            / (c.light_off_temperature_degc - c.ambient_temperature_degc);
        c.cold_full_load_fraction + (1.0 - c.cold_full_load_fraction) * warmth.clamp(0.0, 1.0)
    }

    /// Advances the running engine by `dt_s` with the fuel power
    /// `fuel_power_w` (rate × lower heating value) and the load fraction
    /// `load` (0..1; `None` in fuel cut).
    pub(crate) fn run(&mut self, fuel_power_w: f64, load: Option<f64>, dt_s: f64) {
        let c = &self.config;
        let heating = c.coolant_heat_fraction * fuel_power_w / c.coolant_heat_capacity_j_per_k;
        let cooling =
            (self.coolant_degc - c.ambient_temperature_degc) / c.coolant_soak_time_constant_s;
        self.coolant_degc =
            (self.coolant_degc + dt_s * (heating - cooling)).min(c.thermostat_temperature_degc);
        let exhaust = match load {
            Some(load) => {
                c.exhaust_temperature_idle_degc
                    + (c.exhaust_temperature_full_load_degc - c.exhaust_temperature_idle_degc)
                        * load.clamp(0.0, 1.0)
            }
            None => self.coolant_degc,
        };
        self.aftertreatment_degc +=
            (exhaust - self.aftertreatment_degc) * dt_s / (c.aftertreatment_time_constant_s + dt_s);
    }

    /// Cools both stores toward ambient for `duration_s` with the engine
    /// off (exact exponential decay).
    pub(crate) fn soak(&mut self, duration_s: f64) {
        let c = &self.config;
        let ambient = c.ambient_temperature_degc;
        let decay = |temperature: f64, time_constant_s: f64| {
            ambient + (temperature - ambient) * (-duration_s / time_constant_s).exp()
        };
        self.coolant_degc = decay(self.coolant_degc, c.coolant_soak_time_constant_s);
        self.aftertreatment_degc = decay(
            self.aftertreatment_degc,
            c.aftertreatment_soak_time_constant_s,
        );
    }

    /// Puts the engine in its warm state: coolant at the thermostat
    /// temperature, after-treatment at least at light-off.
    pub(crate) fn warm_up(&mut self) {
        self.coolant_degc = self.config.thermostat_temperature_degc;
        self.aftertreatment_degc = self
            .aftertreatment_degc
            .max(self.config.light_off_temperature_degc);
    }
}

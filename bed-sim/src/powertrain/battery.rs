//! The traction battery: open-circuit voltage linear in SOC, internal
//! resistance, SOC window and current limits.
//!
//! The state is the stored (chemical) energy `E`, counted from SOC 0 at
//! open-circuit voltage. With the charge capacity `Q` and
//! `V_oc(s) = V_0 + (V_1 − V_0)·s`, `E(s) = Q·(V_0·s + (V_1 − V_0)·s²/2)`;
//! the SOC is recovered from `E` in closed form. A sub-step with current `I`
//! (positive discharging) removes exactly `V_oc·I·dt`, of which `V·I·dt`
//! leaves at the terminals (`V = V_oc − R·I`) and `R·I²·dt` is lost as heat,
//! so the energy balance `ΔE = −∫ (V·I + R·I²) dt` holds to rounding.

use crate::config::BatteryConfig;

/// Width in SOC over which the power limits fade to 0 at the window edges.
const SOC_LIMIT_TAPER: f64 = 0.01;

/// A battery with its state.
#[derive(Clone, Debug)]
pub(crate) struct Battery {
    charge_capacity_as: f64,
    ocv_empty_v: f64,
    ocv_full_v: f64,
    resistance_ohm: f64,
    soc_min: f64,
    soc_max: f64,
    max_discharge_current_a: f64,
    max_charge_current_a: f64,
    energy_j: f64,
    current_a: f64,
    voltage_v: f64,
}

impl Battery {
    /// A battery at its initial SOC, at rest.
    pub(crate) fn new(config: &BatteryConfig) -> Self {
        let mean_ocv = 0.5 * (config.ocv_empty_v + config.ocv_full_v);
        let mut battery = Self {
            charge_capacity_as: config.capacity_wh * 3600.0 / mean_ocv,
            ocv_empty_v: config.ocv_empty_v,
            ocv_full_v: config.ocv_full_v,
            resistance_ohm: config.internal_resistance_ohm,
            soc_min: config.soc_min,
            soc_max: config.soc_max,
            max_discharge_current_a: config.max_discharge_current_a,
            max_charge_current_a: config.max_charge_current_a,
            energy_j: 0.0,
            current_a: 0.0,
            voltage_v: 0.0,
        };
        battery.energy_j = battery.energy_at_soc_j(config.initial_soc);
        battery.voltage_v = battery.open_circuit_voltage_v();
        battery
    }

    /// State of charge (fraction of the charge capacity).
    pub(crate) fn soc(&self) -> f64 {
        // E = b·s + a·s², solved for s in the cancellation-free form.
        let a = 0.5 * self.charge_capacity_as * (self.ocv_full_v - self.ocv_empty_v);
        let b = self.charge_capacity_as * self.ocv_empty_v;
        let discriminant = (b * b + 4.0 * a * self.energy_j).max(0.0);
        2.0 * self.energy_j / (b + discriminant.sqrt())
    }

    /// Stored energy in J.
    pub(crate) fn energy_j(&self) -> f64 {
        self.energy_j
    }

    /// Current in A of the last sub-step (positive discharging).
    pub(crate) fn current_a(&self) -> f64 {
        self.current_a
    }

    /// Terminal voltage in V of the last sub-step.
    pub(crate) fn voltage_v(&self) -> f64 {
        self.voltage_v
    }

    /// Open-circuit voltage in V at the present SOC.
    pub(crate) fn open_circuit_voltage_v(&self) -> f64 {
        self.ocv_empty_v + (self.ocv_full_v - self.ocv_empty_v) * self.soc()
    }

    /// Terminal power limits in W, (discharge, charge), both >= 0: the
    /// current limits, fading to 0 at the edges of the SOC window.
    pub(crate) fn power_limits_w(&self) -> (f64, f64) {
        let ocv = self.open_circuit_voltage_v();
        let soc = self.soc();
        let discharge_fade = ((soc - self.soc_min) / SOC_LIMIT_TAPER).clamp(0.0, 1.0);
        let charge_fade = ((self.soc_max - soc) / SOC_LIMIT_TAPER).clamp(0.0, 1.0);
        let discharge = self.max_discharge_current_a
            * (ocv - self.resistance_ohm * self.max_discharge_current_a);
        let charge =
            self.max_charge_current_a * (ocv + self.resistance_ohm * self.max_charge_current_a);
        (discharge.max(0.0) * discharge_fade, charge * charge_fade)
    }

    /// Draws `power_w` at the terminals for `dt_s` (positive discharging),
    /// clamped to the power limits; returns the power actually drawn.
    pub(crate) fn step(&mut self, power_w: f64, dt_s: f64) -> f64 {
        let (discharge_limit, charge_limit) = self.power_limits_w();
        let power = if power_w.is_nan() {
            0.0
        } else {
            power_w.clamp(-charge_limit, discharge_limit)
        };
        let ocv = self.open_circuit_voltage_v();
        // P = (V_oc − R·I)·I, the root with the smaller |I|.
        let root = (ocv * ocv - 4.0 * self.resistance_ohm * power)
            .max(0.0)
            .sqrt();
        let current = 2.0 * power / (ocv + root);
        self.current_a = current;
        self.voltage_v = ocv - self.resistance_ohm * current;
        self.energy_j -= ocv * current * dt_s;
        power
    }

    fn energy_at_soc_j(&self, soc: f64) -> f64 {
        self.charge_capacity_as
            * (self.ocv_empty_v * soc + 0.5 * (self.ocv_full_v - self.ocv_empty_v) * soc * soc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> BatteryConfig {
        BatteryConfig {
            capacity_wh: 30_000.0,
            ocv_empty_v: 560.0,
            ocv_full_v: 700.0,
            internal_resistance_ohm: 0.15,
            soc_min: 0.15,
            soc_max: 0.85,
            initial_soc: 0.5,
            max_discharge_current_a: 200.0,
            max_charge_current_a: 200.0,
        }
    }

    #[test]
    fn soc_and_energy_round_trip() {
        let battery = Battery::new(&config());
        assert!((battery.soc() - 0.5).abs() < 1e-12);
        let full = battery.energy_at_soc_j(1.0);
        assert!((full - 30_000.0 * 3600.0).abs() < 1e-6 * full);
    }

    #[test]
    fn energy_balance_holds_to_rounding() {
        let mut battery = Battery::new(&config());
        let start_j = battery.energy_j();
        let (mut terminal_j, mut loss_j) = (0.0, 0.0);
        let dt = 1e-3;
        for step in 0..200_000 {
            let power = 80_000.0 * (step as f64 * 1e-4).sin();
            battery.step(power, dt);
            let current = battery.current_a();
            terminal_j += battery.voltage_v() * current * dt;
            loss_j += 0.15 * current * current * dt;
        }
        let change_j = battery.energy_j() - start_j;
        let relative = (change_j + terminal_j + loss_j).abs() / change_j.abs();
        assert!(relative < 1e-9, "relative error {relative}");
    }

    #[test]
    fn limits_fade_at_the_window_edges() {
        let mut battery = Battery::new(&config());
        battery.energy_j = battery.energy_at_soc_j(0.15);
        assert_eq!(battery.power_limits_w().0, 0.0);
        assert!(battery.power_limits_w().1 > 0.0);
        assert_eq!(battery.step(50_000.0, 1e-3), 0.0);
        battery.energy_j = battery.energy_at_soc_j(0.85);
        assert_eq!(battery.power_limits_w().1, 0.0);
        assert_eq!(battery.step(-50_000.0, 1e-3), 0.0);
    }
}

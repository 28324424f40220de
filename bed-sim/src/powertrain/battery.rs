//! The electric storage: open-circuit voltage over SOC from a table
//! (linear by default), an internal resistance and an optional RC element
//! in series, each with its own values for charging (report 2.3.3); a
//! capacitor is the special case of an OCV rising linearly from 0
//! (report 2.3.4, see `CapacitorConfig::as_battery`).
//!
//! The state is the stored (chemical) energy `E`, counted from SOC 0 at
//! open-circuit voltage, and the RC voltage `U`. With the charge capacity
//! `Q`, `E(s) = Q·∫₀ˢ V_oc ds`, piecewise quadratic over the table; the SOC
//! is recovered from `E` in closed form on its segment. A sub-step with
//! current `I` (positive discharging) removes exactly `V_oc·I·dt`, of which
//! `V·I·dt` leaves at the terminals (`V = V_oc − U − R₀·I`), `R₀·I²·dt` is
//! lost as heat in the series resistance and `U·I·dt` goes into the RC
//! element (stored as `C·U²/2`, lost as `U²/R_rc`). `U` is advanced exactly
//! for the sub-step's constant current: `U ← R·I + (U − R·I)·e^(−dt/(R·C))`.

use crate::config::BatteryConfig;

/// Width in SOC over which the power limits fade to 0 at the window edges.
const SOC_LIMIT_TAPER: f64 = 0.01;

/// The RC element: values for discharging and charging, and its voltage.
#[derive(Clone, Debug)]
struct RcElement {
    discharge: (f64, f64),
    charge: (f64, f64),
    voltage_v: f64,
}

/// A segment of the OCV table, with what the SOC of an energy needs.
#[derive(Clone, Copy, Debug)]
struct OcvSegment {
    /// SOC, OCV in V and stored energy in J at its start.
    soc: f64,
    ocv_v: f64,
    energy_j: f64,
    /// OCV slope in V per unit SOC.
    slope_v: f64,
    /// `E − E₀ = b·d + a·d²` over the segment (`d` = SOC − start).
    a_j: f64,
    b_j: f64,
}

/// A battery (or capacitor) with its state.
#[derive(Clone, Debug)]
pub(crate) struct Battery {
    charge_capacity_as: f64,
    /// The OCV table's segments, SOC increasing.
    segments: Vec<OcvSegment>,
    discharge_resistance_ohm: f64,
    charge_resistance_ohm: f64,
    rc: Option<RcElement>,
    soc_min: f64,
    soc_max: f64,
    max_discharge_current_a: f64,
    max_charge_current_a: f64,
    energy_j: f64,
    /// SOC and open-circuit voltage of `energy_j` (kept with it: read many
    /// times per sub-step).
    soc: f64,
    open_circuit_voltage_v: f64,
    current_a: f64,
    voltage_v: f64,
}

impl Battery {
    /// A battery at its initial SOC, at rest.
    pub(crate) fn new(config: &BatteryConfig) -> Self {
        let (ocv_soc, ocv_v) = config.ocv_points();
        let mean_ocv: f64 = ocv_soc
            .windows(2)
            .zip(ocv_v.windows(2))
            .map(|(s, v)| 0.5 * (v[0] + v[1]) * (s[1] - s[0]))
            .sum();
        let charge_capacity_as = config.capacity_wh * 3600.0 / mean_ocv;
        let mut segments = Vec::new();
        let mut energy_j = 0.0;
        for (s, v) in ocv_soc.windows(2).zip(ocv_v.windows(2)) {
            segments.push(OcvSegment {
                soc: s[0],
                ocv_v: v[0],
                energy_j,
                slope_v: (v[1] - v[0]) / (s[1] - s[0]),
                a_j: 0.5 * charge_capacity_as * (v[1] - v[0]) / (s[1] - s[0]),
                b_j: charge_capacity_as * v[0],
            });
            energy_j += charge_capacity_as * 0.5 * (v[0] + v[1]) * (s[1] - s[0]);
        }
        let mut battery = Self {
            charge_capacity_as,
            segments,
            discharge_resistance_ohm: config.internal_resistance_ohm,
            charge_resistance_ohm: config
                .charge_internal_resistance_ohm
                .unwrap_or(config.internal_resistance_ohm),
            rc: config.rc.as_ref().map(|rc| RcElement {
                discharge: rc.element(false),
                charge: rc.element(true),
                voltage_v: 0.0,
            }),
            soc_min: config.soc_min,
            soc_max: config.soc_max,
            max_discharge_current_a: config.max_discharge_current_a,
            max_charge_current_a: config.max_charge_current_a,
            energy_j: 0.0,
            soc: 0.0,
            open_circuit_voltage_v: 0.0,
            current_a: 0.0,
            voltage_v: 0.0,
        };
        battery.set_energy_j(battery.energy_at_soc_j(config.initial_soc));
        battery.voltage_v = battery.open_circuit_voltage_v();
        battery
    }

    /// State of charge (fraction of the charge capacity).
    pub(crate) fn soc(&self) -> f64 {
        self.soc
    }

    /// Sets the stored energy and the SOC and open-circuit voltage with it.
    fn set_energy_j(&mut self, energy_j: f64) {
        self.energy_j = energy_j;
        self.soc = self.soc_of_energy();
        self.open_circuit_voltage_v = self.ocv_at(self.soc);
    }

    /// The SOC of the stored energy.
    fn soc_of_energy(&self) -> f64 {
        let segment = self.segment(|segment| segment.energy_j <= self.energy_j);
        // E − E₀ = b·d + a·d², solved for d in the cancellation-free form.
        let (a, b) = (segment.a_j, segment.b_j);
        let energy = self.energy_j - segment.energy_j;
        let discriminant = (b * b + 4.0 * a * energy).max(0.0);
        let denominator = b + discriminant.sqrt();
        if denominator > 0.0 {
            segment.soc + 2.0 * energy / denominator
        } else {
            segment.soc
        }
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

    /// Voltage in V across the RC element (0 without one).
    pub(crate) fn rc_voltage_v(&self) -> f64 {
        self.rc.as_ref().map_or(0.0, |rc| rc.voltage_v)
    }

    /// Open-circuit voltage in V at the present SOC.
    pub(crate) fn open_circuit_voltage_v(&self) -> f64 {
        self.open_circuit_voltage_v
    }

    /// Terminal power limits in W, (discharge, charge), both >= 0: the
    /// current limits, fading to 0 at the edges of the SOC window.
    pub(crate) fn power_limits_w(&self) -> (f64, f64) {
        let ocv = self.open_circuit_voltage_v() - self.rc_voltage_v();
        let soc = self.soc();
        let discharge_fade = ((soc - self.soc_min) / SOC_LIMIT_TAPER).clamp(0.0, 1.0);
        let charge_fade = ((self.soc_max - soc) / SOC_LIMIT_TAPER).clamp(0.0, 1.0);
        let discharge = self.max_discharge_current_a
            * (ocv - self.discharge_resistance_ohm * self.max_discharge_current_a);
        let charge = self.max_charge_current_a
            * (ocv + self.charge_resistance_ohm * self.max_charge_current_a);
        (
            discharge.max(0.0) * discharge_fade,
            charge.max(0.0) * charge_fade,
        )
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
        let source = ocv - self.rc_voltage_v();
        let resistance = if power < 0.0 {
            self.charge_resistance_ohm
        } else {
            self.discharge_resistance_ohm
        };
        // P = (V_oc − U − R·I)·I, the root with the smaller |I|.
        let root = (source * source - 4.0 * resistance * power).max(0.0).sqrt();
        let current = if source + root > 0.0 {
            2.0 * power / (source + root)
        } else {
            0.0
        };
        self.current_a = current;
        self.voltage_v = source - resistance * current;
        self.set_energy_j(self.energy_j - ocv * current * dt_s);
        if let Some(rc) = &mut self.rc {
            let (r, c) = if current < 0.0 {
                rc.charge
            } else {
                rc.discharge
            };
            let steady = r * current;
            rc.voltage_v = steady + (rc.voltage_v - steady) * (-dt_s / (r * c)).exp();
        }
        power
    }

    /// Moves the storage to `soc` at rest (tests).
    #[cfg(test)]
    pub(crate) fn set_soc(&mut self, soc: f64) {
        self.set_energy_j(self.energy_at_soc_j(soc.clamp(0.0, 1.0)));
    }

    /// The SOC window (min, max).
    pub(crate) fn soc_window(&self) -> (f64, f64) {
        (self.soc_min, self.soc_max)
    }

    /// The series resistance in Ω for a current of this sign (positive
    /// discharging).
    #[cfg(test)]
    pub(crate) fn series_resistance_ohm(&self, current_a: f64) -> f64 {
        if current_a < 0.0 {
            self.charge_resistance_ohm
        } else {
            self.discharge_resistance_ohm
        }
    }

    fn ocv_at(&self, soc: f64) -> f64 {
        let segment = self.segment(|segment| segment.soc <= soc);
        segment.ocv_v + segment.slope_v * (soc - segment.soc)
    }

    /// The last segment whose start passes `starts_before` (the first if none).
    fn segment(&self, starts_before: impl Fn(&OcvSegment) -> bool) -> OcvSegment {
        let index = self.segments.iter().rposition(starts_before).unwrap_or(0);
        self.segments[index]
    }

    fn energy_at_soc_j(&self, soc: f64) -> f64 {
        let segment = self.segment(|segment| segment.soc <= soc);
        let d = soc - segment.soc;
        segment.energy_j
            + self.charge_capacity_as * (segment.ocv_v * d + 0.5 * segment.slope_v * d * d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{CapacitorConfig, RcConfig};

    fn config() -> BatteryConfig {
        BatteryConfig {
            capacity_wh: 30_000.0,
            ocv_empty_v: 560.0,
            ocv_full_v: 700.0,
            ocv_soc: None,
            ocv_v: None,
            internal_resistance_ohm: 0.15,
            charge_internal_resistance_ohm: None,
            rc: None,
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
        battery.set_soc(0.15);
        assert_eq!(battery.power_limits_w().0, 0.0);
        assert!(battery.power_limits_w().1 > 0.0);
        assert_eq!(battery.step(50_000.0, 1e-3), 0.0);
        battery.set_soc(0.85);
        assert_eq!(battery.power_limits_w().1, 0.0);
        assert_eq!(battery.step(-50_000.0, 1e-3), 0.0);
    }

    /// A battery with an OCV table, its own resistances for charging and an
    /// RC element (time constants 20 s discharging, 12 s charging).
    fn rc_config() -> BatteryConfig {
        BatteryConfig {
            ocv_soc: Some(vec![0.1, 0.5, 0.9]),
            ocv_v: Some(vec![600.0, 640.0, 670.0]),
            charge_internal_resistance_ohm: Some(0.18),
            rc: Some(RcConfig {
                resistance_ohm: 0.05,
                capacitance_f: 400.0,
                charge_resistance_ohm: Some(0.06),
                charge_capacitance_f: Some(200.0),
            }),
            ..config()
        }
    }

    /// A pulse profile in W over `time_s`: discharge and charge pulses of
    /// different heights with rests in between.
    fn pulses(time_s: f64) -> f64 {
        match (time_s % 120.0) as u32 {
            0..=19 => 80_000.0,
            20..=39 => 0.0,
            40..=69 => -60_000.0,
            70..=79 => 0.0,
            80..=99 => 30_000.0,
            _ => -20_000.0,
        }
    }

    /// Runs `pulses` for `duration_s` and returns (ΔE chemical, ∫V_oc·I dt,
    /// ∫V·I dt, ∫R₀·I² dt, ∫U²/R_rc dt, Δ(C·U²/2), charge moved ∫I dt) in J
    /// and A·s, each integral by the trapezoid over the sub-step (the RC
    /// voltage moves within it).
    fn balance(config: &BatteryConfig, duration_s: f64) -> [f64; 7] {
        let mut battery = Battery::new(config);
        let dt = 1e-3;
        let start_j = battery.energy_j();
        let start_soc = battery.soc();
        let rc = config.rc.clone();
        let mut sums = [0.0; 7];
        let steps = (duration_s / dt) as usize;
        for step in 0..steps {
            let ocv = battery.open_circuit_voltage_v();
            let u0 = battery.rc_voltage_v();
            battery.step(pulses(step as f64 * dt), dt);
            let (current, u1) = (battery.current_a(), battery.rc_voltage_v());
            sums[1] += ocv * current * dt;
            sums[2] += battery.voltage_v() * current * dt;
            sums[3] += battery.series_resistance_ohm(current) * current * current * dt;
            if let Some(rc) = &rc {
                let (r, c) = rc.element(current < 0.0);
                sums[4] += 0.5 * (u0 * u0 + u1 * u1) / r * dt;
                sums[5] += 0.5 * c * (u1 * u1 - u0 * u0);
            }
            sums[6] += current * dt;
        }
        sums[0] = battery.energy_j() - start_j;
        // The charge moved, from the SOC change: Q·ΔSOC = −∫I dt.
        sums[6] += battery.charge_capacity_as * (battery.soc() - start_soc);
        sums
    }

    #[test]
    fn rc_battery_energy_balance_closes_with_its_losses() {
        let config = rc_config();
        let [change, ocv_i, terminal, series, rc_loss, rc_stored, charge_error] =
            balance(&config, 600.0);
        eprintln!(
            "RC battery over 600 s: ΔE = {:.1} kJ, ∫V_oc·I = {:.1} kJ, ∫V·I = {:.1} kJ, ∫R₀I² = {:.2} kJ, ∫U²/R = {:.3} kJ, Δ(CU²/2) = {:.4} kJ, charge error {charge_error:.2e} A·s",
            change / 1e3,
            ocv_i / 1e3,
            terminal / 1e3,
            series / 1e3,
            rc_loss / 1e3,
            rc_stored / 1e3
        );
        // The chemical energy falls by exactly ∫V_oc·I dt ...
        assert!((change + ocv_i).abs() < 1e-9 * ocv_i.abs().max(1.0));
        // ... which is the terminal energy plus the series and RC losses and
        // the energy left in the RC capacitance (to the trapezoid's error).
        let throughput = terminal.abs() + series + rc_loss;
        let residual = ocv_i - (terminal + series + rc_loss + rc_stored);
        assert!(
            residual.abs() < 1e-5 * throughput,
            "residual {residual} J of {throughput} J"
        );
        assert!(
            series > 1e4 && rc_loss > 1e3,
            "the losses must be exercised"
        );
        // The SOC moves by the charge: Q·ΔSOC = −∫I dt.
        assert!(
            charge_error.abs() < 1e-6 * battery_charge(&config),
            "{charge_error}"
        );
    }

    fn battery_charge(config: &BatteryConfig) -> f64 {
        Battery::new(config).charge_capacity_as
    }

    #[test]
    fn rc_voltage_reaches_63_percent_of_r_times_i_after_one_time_constant() {
        let mut battery = Battery::new(&rc_config());
        let dt = 1e-3;
        // 20 s = R·C discharging (0.05 Ω · 400 F).
        for _ in 0..20_000 {
            battery.step(50_000.0, dt);
        }
        let steady = 0.05 * battery.current_a();
        let fraction = battery.rc_voltage_v() / steady;
        assert!((fraction - 0.632).abs() < 0.01, "{fraction}");
    }

    #[test]
    fn ocv_follows_the_table_and_soc_round_trips() {
        let mut battery = Battery::new(&rc_config());
        for soc in [0.0, 0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.95, 1.0] {
            battery.set_soc(soc);
            assert!(
                (battery.soc() - soc).abs() < 1e-12,
                "{soc}: {}",
                battery.soc()
            );
        }
        battery.set_soc(0.3);
        assert!((battery.open_circuit_voltage_v() - 620.0).abs() < 1e-9);
        battery.set_soc(0.95);
        assert!((battery.open_circuit_voltage_v() - 685.0).abs() < 1e-9);
    }

    #[test]
    fn capacitor_energy_is_half_c_u_squared() {
        let capacitor = CapacitorConfig {
            capacitance_f: 60.0,
            internal_resistance_ohm: 0.05,
            rated_voltage_v: 750.0,
            max_voltage_v: 720.0,
            min_voltage_v: 375.0,
            initial_voltage_v: 600.0,
            max_current_a: 400.0,
        };
        let mut battery = Battery::new(&capacitor.as_battery());
        let energy = |u: f64| 0.5 * 60.0 * u * u;
        assert!((battery.energy_j() - energy(600.0)).abs() < 1e-6 * energy(600.0));
        assert!((battery.open_circuit_voltage_v() - 600.0).abs() < 1e-9);
        let dt = 1e-3;
        let mut charge = 0.0;
        for _ in 0..10_000 {
            battery.step(100_000.0, dt);
            charge += battery.current_a() * dt;
        }
        // The voltage falls by the charge over the capacitance.
        let expected = 600.0 - charge / 60.0;
        let u = battery.open_circuit_voltage_v();
        assert!((u - expected).abs() < 1e-6 * expected, "{u} vs {expected}");
        assert!((battery.energy_j() - energy(u)).abs() < 1e-9 * energy(u));
    }
}

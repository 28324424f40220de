//! The energy-management strategy of the P2 hybrid: when to drive
//! electrically with the engine decoupled, how much load-point shift keeps
//! the SOC at its target, the boost limit and the regenerative braking
//! torque.
//!
//! Modes:
//! * **Electric** (clutch open, engine idling): electric launch and low-speed
//!   driving while the demand is low and the SOC allows, and recuperation in
//!   overrun (accelerator released) while the battery takes charge.
//! * **Hybrid** (clutch closed): the engine drives; the e-machine fills the
//!   gap between the driver's demand and the engine torque (boost, the
//!   engine's torque lag) and shifts the engine's load point by
//!   `clamp(gain·(SOC − target), ±max) / ω` — charging below the target,
//!   assisting above it.
//!
//! Entering Electric needs margins on speed (90 % of the limit), demand
//! (80 % of the fraction) and SOC (+2 %), and at least one second in Hybrid;
//! leaving it happens as soon as a condition fails.

use crate::config::StrategyConfig;
use crate::units::rpm_to_rad_s;

/// Accelerator position below which the driver is in overrun.
const OVERRUN_ACCELERATOR: f64 = 0.01;
/// Minimum time in s in Hybrid mode before going back to Electric.
const MIN_HYBRID_TIME_S: f64 = 1.0;
/// Margin on the speed limit for entering Electric mode.
const ENTER_SPEED_FRACTION: f64 = 0.9;
/// Margin on the demand limit for entering Electric mode.
const ENTER_DEMAND_FRACTION: f64 = 0.8;
/// Margin in SOC for entering Electric mode.
const ENTER_SOC_MARGIN: f64 = 0.02;

/// Whether the engine drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum HybridMode {
    /// Engine decoupled and idling; the e-machine alone drives or recuperates.
    Electric,
    /// Engine coupled; the e-machine assists or charges.
    Hybrid,
}

/// What the mode selection looks at.
#[derive(Clone, Copy, Debug)]
pub(crate) struct StrategyInputs {
    /// The powertrain is in drive.
    pub(crate) drive: bool,
    /// Accelerator, 0..1.
    pub(crate) accelerator: f64,
    /// Gearbox output speed in rad/s.
    pub(crate) output_speed_rad_s: f64,
    /// The driver's torque demand at the gearbox input in N·m.
    pub(crate) demand_nm: f64,
    /// Motoring torque the e-machine can give now in N·m.
    pub(crate) motor_available_nm: f64,
    /// State of charge.
    pub(crate) soc: f64,
    /// The battery takes charge now.
    pub(crate) charge_available: bool,
}

/// The strategy with its mode state.
#[derive(Clone, Debug)]
pub(crate) struct Strategy {
    soc_target: f64,
    soc_max: f64,
    electric_max_output_speed_rad_s: f64,
    electric_max_demand_fraction: f64,
    electric_min_soc: f64,
    load_point_shift_gain_w_per_soc: f64,
    load_point_shift_max_power_w: f64,
    max_boost_power_w: f64,
    regen_torque_at_full_brake_nm: f64,
    regen_min_speed_rad_s: f64,
    mode: HybridMode,
    time_in_mode_s: f64,
}

impl Strategy {
    /// A strategy starting in Electric mode; `soc_max` is the top of the
    /// battery's SOC window.
    pub(crate) fn new(config: &StrategyConfig, soc_max: f64) -> Self {
        Self {
            soc_target: config.soc_target,
            soc_max,
            electric_max_output_speed_rad_s: rpm_to_rad_s(
                config.electric_drive_max_output_speed_rpm,
            ),
            electric_max_demand_fraction: config.electric_drive_max_demand_fraction,
            electric_min_soc: config.electric_drive_min_soc,
            load_point_shift_gain_w_per_soc: config.load_point_shift_gain_w_per_soc,
            load_point_shift_max_power_w: config.load_point_shift_max_power_w,
            max_boost_power_w: config.max_boost_power_w,
            regen_torque_at_full_brake_nm: config.regen_torque_at_full_brake_nm,
            regen_min_speed_rad_s: rpm_to_rad_s(config.regen_min_speed_rpm),
            mode: HybridMode::Electric,
            time_in_mode_s: 0.0,
        }
    }

    /// Selects the mode for this sub-step.
    pub(crate) fn select(&mut self, inputs: &StrategyInputs, dt_s: f64) -> HybridMode {
        self.time_in_mode_s += dt_s;
        let overrun = inputs.accelerator < OVERRUN_ACCELERATOR;
        let electric_drive = |speed_fraction: f64, demand_fraction: f64, soc_margin: f64| {
            inputs.output_speed_rad_s < speed_fraction * self.electric_max_output_speed_rad_s
                && inputs.demand_nm
                    <= demand_fraction
                        * self.electric_max_demand_fraction
                        * inputs.motor_available_nm
                && inputs.soc > self.electric_min_soc + soc_margin
        };
        let stay_electric = (overrun && inputs.charge_available) || electric_drive(1.0, 1.0, 0.0);
        let enter_electric =
            (overrun && inputs.charge_available && inputs.soc < self.soc_max - ENTER_SOC_MARGIN)
                || electric_drive(
                    ENTER_SPEED_FRACTION,
                    ENTER_DEMAND_FRACTION,
                    ENTER_SOC_MARGIN,
                );
        let next = match self.mode {
            _ if !inputs.drive => HybridMode::Electric,
            HybridMode::Electric if stay_electric => HybridMode::Electric,
            HybridMode::Electric => HybridMode::Hybrid,
            HybridMode::Hybrid if enter_electric && self.time_in_mode_s >= MIN_HYBRID_TIME_S => {
                HybridMode::Electric
            }
            HybridMode::Hybrid => HybridMode::Hybrid,
        };
        if next != self.mode {
            self.mode = next;
            self.time_in_mode_s = 0.0;
        }
        next
    }

    /// Load-point shift torque in N·m for the e-machine at `speed_rad_s`
    /// (> 0): positive (assist) above the SOC target, negative (charge)
    /// below.
    pub(crate) fn load_point_shift_nm(&self, soc: f64, speed_rad_s: f64) -> f64 {
        let power_w = (self.load_point_shift_gain_w_per_soc * (soc - self.soc_target)).clamp(
            -self.load_point_shift_max_power_w,
            self.load_point_shift_max_power_w,
        );
        power_w / speed_rad_s
    }

    /// Largest boost torque in N·m at `speed_rad_s` (> 0) while the engine is
    /// coupled.
    pub(crate) fn boost_limit_nm(&self, speed_rad_s: f64) -> f64 {
        self.max_boost_power_w / speed_rad_s
    }

    /// Factor 0..1 on regenerative torque: fades to 0 at standstill.
    pub(crate) fn regen_fade(&self, input_speed_rad_s: f64) -> f64 {
        (input_speed_rad_s.abs() / self.regen_min_speed_rad_s).clamp(0.0, 1.0)
    }

    /// Regenerative torque in N·m (<= 0) demanded by the brake pedal at the
    /// e-machine speed `input_speed_rad_s`.
    pub(crate) fn brake_torque_nm(&self, brake: f64, input_speed_rad_s: f64) -> f64 {
        -brake * self.regen_torque_at_full_brake_nm * self.regen_fade(input_speed_rad_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strategy() -> Strategy {
        Strategy::new(
            &StrategyConfig {
                soc_target: 0.5,
                electric_drive_max_output_speed_rpm: 150.0,
                electric_drive_max_demand_fraction: 0.8,
                electric_drive_min_soc: 0.3,
                load_point_shift_gain_w_per_soc: 500_000.0,
                load_point_shift_max_power_w: 30_000.0,
                max_boost_power_w: 40_000.0,
                regen_torque_at_full_brake_nm: 800.0,
                regen_min_speed_rpm: 50.0,
            },
            0.85,
        )
    }

    fn inputs() -> StrategyInputs {
        StrategyInputs {
            drive: true,
            accelerator: 0.3,
            output_speed_rad_s: 5.0,
            demand_nm: 300.0,
            motor_available_nm: 800.0,
            soc: 0.5,
            charge_available: true,
        }
    }

    #[test]
    fn launches_electrically_and_hands_over_to_the_engine() {
        let mut strategy = strategy();
        assert_eq!(strategy.select(&inputs(), 1e-3), HybridMode::Electric);
        let fast = StrategyInputs {
            output_speed_rad_s: 20.0,
            ..inputs()
        };
        assert_eq!(strategy.select(&fast, 1e-3), HybridMode::Hybrid);
        // Back to low speed: not before one second in Hybrid.
        assert_eq!(strategy.select(&inputs(), 0.5), HybridMode::Hybrid);
        assert_eq!(strategy.select(&inputs(), 0.6), HybridMode::Electric);
    }

    #[test]
    fn high_demand_or_low_soc_needs_the_engine() {
        let mut strategy = strategy();
        let high = StrategyInputs {
            demand_nm: 700.0,
            ..inputs()
        };
        assert_eq!(strategy.select(&high, 1e-3), HybridMode::Hybrid);
        let mut strategy = self::strategy();
        let low = StrategyInputs {
            soc: 0.29,
            ..inputs()
        };
        assert_eq!(strategy.select(&low, 1e-3), HybridMode::Hybrid);
    }

    #[test]
    fn overrun_recuperates_electrically_at_any_speed() {
        let mut strategy = strategy();
        let overrun = StrategyInputs {
            accelerator: 0.0,
            output_speed_rad_s: 150.0,
            demand_nm: -150.0,
            ..inputs()
        };
        assert_eq!(strategy.select(&overrun, 1e-3), HybridMode::Electric);
        let full = StrategyInputs {
            charge_available: false,
            ..overrun
        };
        assert_eq!(strategy.select(&full, 1e-3), HybridMode::Hybrid);
    }

    #[test]
    fn load_point_shift_charges_below_target_and_assists_above() {
        let strategy = strategy();
        assert!((strategy.load_point_shift_nm(0.45, 100.0) + 250.0).abs() < 1e-9);
        assert!((strategy.load_point_shift_nm(0.9, 100.0) - 300.0).abs() < 1e-9);
        assert_eq!(strategy.brake_torque_nm(0.5, 0.0), 0.0);
        assert_eq!(strategy.brake_torque_nm(0.5, 100.0), -400.0);
    }
}

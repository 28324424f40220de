//! The e-machine: torque and power limits for motoring and generating, an
//! overload budget for peak power, a speed limit and a constant efficiency
//! or efficiency maps over speed and torque, one for motoring and one for
//! generating (report 2.3.2).
//!
//! Electric power: `P_el = P_mech / η` motoring, `P_mech · η` generating
//! (`P_mech = T·ω`). With a constant efficiency the model has no losses at
//! standstill.
//!
//! Overload: the budget `(P_peak,motor − P_cont)·t_overload` fills with
//! `|P_mech| − P_cont` and empties below continuous power. Over its last
//! tenth the power limits fade linearly from peak to continuous, so a
//! machine at peak settles at continuous power once the budget is spent.

use crate::config::EmachineConfig;
use crate::units::rpm_to_rad_s;

use super::curve::Map;

/// The efficiency of machine and inverter.
#[derive(Clone, Debug)]
enum Efficiency {
    /// The same in both directions everywhere.
    Constant(f64),
    /// Maps over speed and torque magnitude in rad/s and N·m.
    Maps { motoring: Map, generating: Map },
}

impl Efficiency {
    fn motoring(&self, speed_rad_s: f64, torque_nm: f64) -> f64 {
        match self {
            Self::Constant(efficiency) => *efficiency,
            Self::Maps { motoring, .. } => motoring.eval(speed_rad_s.abs(), torque_nm.abs()),
        }
    }

    fn generating(&self, speed_rad_s: f64, torque_nm: f64) -> f64 {
        match self {
            Self::Constant(efficiency) => *efficiency,
            Self::Maps { generating, .. } => generating.eval(speed_rad_s.abs(), torque_nm.abs()),
        }
    }
}

/// Fraction of the overload budget after which the limits fade to
/// continuous power.
const OVERLOAD_FADE_START: f64 = 0.9;
/// Below this speed in rad/s power limits do not bound the torque.
const STANDSTILL_RAD_S: f64 = 1e-6;

/// An e-machine with its overload state and last operating point.
#[derive(Clone, Debug)]
pub(crate) struct EMachine {
    max_motor_torque_nm: f64,
    max_generator_torque_nm: f64,
    peak_motor_power_w: f64,
    peak_generator_power_w: f64,
    continuous_power_w: f64,
    overload_budget_j: f64,
    max_speed_rad_s: f64,
    efficiency: Efficiency,
    overload_j: f64,
    speed_rad_s: f64,
    torque_nm: f64,
}

impl EMachine {
    /// A cold machine at rest.
    pub(crate) fn new(config: &EmachineConfig) -> Self {
        Self {
            max_motor_torque_nm: config.max_motor_torque_nm,
            max_generator_torque_nm: config.max_generator_torque_nm,
            peak_motor_power_w: config.peak_motor_power_w,
            peak_generator_power_w: config.peak_generator_power_w,
            continuous_power_w: config.continuous_power_w,
            overload_budget_j: (config.peak_motor_power_w - config.continuous_power_w)
                * config.overload_time_s,
            max_speed_rad_s: rpm_to_rad_s(config.max_speed_rpm),
            efficiency: match &config.efficiency_map {
                Some(map) => {
                    let speeds: Vec<f64> =
                        map.speed_rpm.iter().copied().map(rpm_to_rad_s).collect();
                    Efficiency::Maps {
                        motoring: Map::new(
                            speeds.clone(),
                            map.torque_nm.clone(),
                            map.motoring.clone(),
                        ),
                        generating: Map::new(speeds, map.torque_nm.clone(), map.generating.clone()),
                    }
                }
                None => Efficiency::Constant(config.efficiency.unwrap_or(1.0)),
            },
            overload_j: 0.0,
            speed_rad_s: 0.0,
            torque_nm: 0.0,
        }
    }

    /// Speed in rad/s at the last step.
    pub(crate) fn speed_rad_s(&self) -> f64 {
        self.speed_rad_s
    }

    /// Torque in N·m at the last step (positive in the driving direction).
    pub(crate) fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Torque range in N·m `(min <= 0, max >= 0)` at `speed_rad_s`, from the
    /// machine's torque and (derated) power limits and from the battery's
    /// terminal power limits in W (`discharge_w`, `charge_w`).
    pub(crate) fn torque_limits_nm(
        &self,
        speed_rad_s: f64,
        discharge_w: f64,
        charge_w: f64,
    ) -> (f64, f64) {
        if speed_rad_s.is_nan() || speed_rad_s.abs() > self.max_speed_rad_s {
            return (0.0, 0.0);
        }
        let (motor_power_w, generator_power_w) = self.power_limits_w();
        let motoring = self
            .max_motor_torque_nm
            .min(torque_for_power(motor_power_w, speed_rad_s))
            .min(torque_for_power(
                discharge_w
                    * self
                        .efficiency
                        .motoring(speed_rad_s, self.max_motor_torque_nm),
                speed_rad_s,
            ));
        let generating = self
            .max_generator_torque_nm
            .min(torque_for_power(generator_power_w, speed_rad_s))
            .min(torque_for_power(
                charge_w
                    / self
                        .efficiency
                        .generating(speed_rad_s, self.max_generator_torque_nm),
                speed_rad_s,
            ));
        if speed_rad_s >= 0.0 {
            (-generating, motoring)
        } else {
            (-motoring, generating)
        }
    }

    /// Peak motoring torque in N·m at `speed_rad_s >= 0` (cold machine,
    /// battery not limiting).
    pub(crate) fn peak_motor_torque_nm(&self, speed_rad_s: f64) -> f64 {
        if speed_rad_s > self.max_speed_rad_s {
            0.0
        } else {
            self.max_motor_torque_nm
                .min(torque_for_power(self.peak_motor_power_w, speed_rad_s))
        }
    }

    /// Electric power in W (positive drawn from the battery) for `torque_nm`
    /// at `speed_rad_s`.
    pub(crate) fn electric_power_w(&self, torque_nm: f64, speed_rad_s: f64) -> f64 {
        let mechanical_w = torque_nm * speed_rad_s;
        if mechanical_w >= 0.0 {
            mechanical_w / self.efficiency.motoring(speed_rad_s, torque_nm)
        } else {
            mechanical_w * self.efficiency.generating(speed_rad_s, torque_nm)
        }
    }

    /// Records the operating point of a sub-step and updates the overload
    /// budget.
    pub(crate) fn apply(&mut self, torque_nm: f64, speed_rad_s: f64, dt_s: f64) {
        self.torque_nm = torque_nm;
        self.speed_rad_s = speed_rad_s;
        let excess_w = (torque_nm * speed_rad_s).abs() - self.continuous_power_w;
        self.overload_j = (self.overload_j + excess_w * dt_s).clamp(0.0, self.overload_budget_j);
    }

    /// Mechanical power limits in W (motoring, generating), derated from
    /// peak toward continuous as the overload budget runs out.
    fn power_limits_w(&self) -> (f64, f64) {
        let derate = if self.overload_budget_j > 0.0 {
            ((self.overload_j / self.overload_budget_j - OVERLOAD_FADE_START)
                / (1.0 - OVERLOAD_FADE_START))
                .clamp(0.0, 1.0)
        } else {
            1.0
        };
        let fade = |peak: f64| peak - derate * (peak - self.continuous_power_w.min(peak));
        (
            fade(self.peak_motor_power_w),
            fade(self.peak_generator_power_w),
        )
    }
}

/// The torque magnitude that `power_w` allows at `speed_rad_s`; unbounded
/// at standstill.
fn torque_for_power(power_w: f64, speed_rad_s: f64) -> f64 {
    if speed_rad_s.abs() > STANDSTILL_RAD_S {
        power_w / speed_rad_s.abs()
    } else {
        f64::INFINITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn machine() -> EMachine {
        EMachine::new(&config())
    }

    fn config() -> EmachineConfig {
        EmachineConfig {
            inertia_kgm2: 0.5,
            max_motor_torque_nm: 800.0,
            max_generator_torque_nm: 800.0,
            peak_motor_power_w: 80_000.0,
            peak_generator_power_w: 80_000.0,
            continuous_power_w: 60_000.0,
            overload_time_s: 30.0,
            max_speed_rpm: 3000.0,
            efficiency: Some(0.92),
            efficiency_map: None,
        }
    }

    #[test]
    fn limits_follow_torque_then_power() {
        let machine = machine();
        assert_eq!(machine.torque_limits_nm(0.0, 1e9, 1e9), (-800.0, 800.0));
        let (low, high) = machine.torque_limits_nm(200.0, 1e9, 1e9);
        assert!((high - 400.0).abs() < 1e-9 && (low + 400.0).abs() < 1e-9);
        // The battery limits: 46 kW discharge allows 46 · 0.92 kW mechanical.
        let (_, high) = machine.torque_limits_nm(200.0, 46_000.0, 1e9);
        assert!((high - 46_000.0 * 0.92 / 200.0).abs() < 1e-9);
        assert_eq!(machine.torque_limits_nm(400.0, 1e9, 1e9), (0.0, 0.0));
        assert_eq!(machine.torque_limits_nm(f64::NAN, 1e9, 1e9), (0.0, 0.0));
    }

    #[test]
    fn derates_to_continuous_power_after_the_overload_time() {
        let mut machine = machine();
        let speed = 150.0;
        for _ in 0..60_000 {
            let (_, high) = machine.torque_limits_nm(speed, 1e9, 1e9);
            machine.apply(high, speed, 1e-3);
        }
        let power = machine.torque_nm() * speed;
        assert!((power - 60_000.0).abs() < 100.0, "{power}");
    }

    #[test]
    fn electric_power_has_losses_both_ways() {
        let machine = machine();
        assert!((machine.electric_power_w(100.0, 100.0) - 10_000.0 / 0.92).abs() < 1e-9);
        assert!((machine.electric_power_w(-100.0, 100.0) + 9_200.0).abs() < 1e-9);
    }

    #[test]
    fn efficiency_maps_give_the_electric_power_of_the_operating_point() {
        let machine = EMachine::new(&EmachineConfig {
            efficiency: None,
            efficiency_map: Some(crate::config::EfficiencyMapConfig {
                speed_rpm: vec![0.0, 3000.0],
                torque_nm: vec![0.0, 800.0],
                motoring: vec![vec![0.70, 0.80], vec![0.90, 0.94]],
                generating: vec![vec![0.60, 0.76], vec![0.88, 0.92]],
            }),
            ..config()
        });
        // 1500 rpm, 400 N·m: the cell's middle, η = mean of the corners.
        let speed = rpm_to_rad_s(1500.0);
        let motoring = (0.70 + 0.80 + 0.90 + 0.94) / 4.0;
        let generating = (0.60 + 0.76 + 0.88 + 0.92) / 4.0;
        let power = machine.electric_power_w(400.0, speed);
        assert!((power - 400.0 * speed / motoring).abs() < 1e-9 * power);
        let power = machine.electric_power_w(-400.0, speed);
        assert!((power + 400.0 * speed * generating).abs() < 1e-9 * power.abs());
        // Negative speed: the maps are over magnitudes.
        let power = machine.electric_power_w(-400.0, -speed);
        assert!((power - 400.0 * speed / motoring).abs() < 1e-9 * power);
    }
}

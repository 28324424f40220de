//! The certification test sequence (report 2.5, spec section 8): a cold-start cycle, a hot
//! soak, a hot-start cycle, weighted as gtr No. 4 weights the WHTC; the charge balance of a
//! cycle (report 2.1.1: the neutral state of charge) and the rule that adjusts the initial SOC
//! until a cycle is balanced.
//!
//! ```text
//!  [cold soak] ─► cold cycle ─completed─► hot soak ─done─► hot cycle ─► done
//!                      └─ incomplete ─► done     └─ interrupted ─► done
//! ```
//!
//! The shell carries out each [`Stage`] (a soak through the bed's preconditioning command, a
//! cycle through the runner) and reports whether it completed; a stage that did not complete
//! ends the sequence, so a hot cycle never follows a cold one that was stopped or faulted.

use serde::{Deserialize, Serialize};

use crate::Invalid;

/// Weight of the cold-start cycle (gtr No. 4, weighted WHTC result: 0.14 cold, 0.86 hot).
pub const COLD_WEIGHT: f64 = 0.14;
/// Weight of the hot-start cycle (gtr No. 4, weighted WHTC result).
pub const HOT_WEIGHT: f64 = 0.86;
/// Hot soak between the cycles, s (gtr No. 4 WHTC: 10 min).
pub const DEFAULT_HOT_SOAK_S: f64 = 600.0;
/// Highest coolant temperature of a cold start, °C (gtr No. 4 cold start: the engine soaked
/// to 20-30 °C; the spec names 25 °C).
pub const DEFAULT_MAX_COLD_COOLANT_DEGC: f64 = 30.0;
/// Longest soak accepted in a configuration, s (a week).
const MAX_SOAK_S: f64 = 7.0 * 24.0 * 3600.0;

/// The `[sequence]` section of a test configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SequenceConfig {
    /// Hot soak between the cold and the hot cycle, s (bed idle, engine off).
    pub soak_s: f64,
    /// Soak before the cold cycle, s (0: the bed is cold already, e.g. after the lab's
    /// overnight soak; on bed-sim, whose configurations start warm, e.g. 43200 for 12 h).
    pub cold_soak_s: f64,
    /// Highest coolant temperature the bed may report at the start of the cold cycle, °C.
    pub max_cold_coolant_degc: f64,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        Self {
            soak_s: DEFAULT_HOT_SOAK_S,
            cold_soak_s: 0.0,
            max_cold_coolant_degc: DEFAULT_MAX_COLD_COOLANT_DEGC,
        }
    }
}

impl SequenceConfig {
    /// Checks every field against its rule (errors name `sequence.<field>`).
    pub fn validate(&self) -> Result<(), Invalid> {
        for (name, value) in [("soak_s", self.soak_s), ("cold_soak_s", self.cold_soak_s)] {
            if !(0.0..=MAX_SOAK_S).contains(&value) {
                return Err(Invalid::new(
                    format!("sequence.{name}"),
                    value,
                    format!("must be in 0-{MAX_SOAK_S} s"),
                ));
            }
        }
        let t = self.max_cold_coolant_degc;
        if !(-40.0..=100.0).contains(&t) {
            return Err(Invalid::new(
                "sequence.max_cold_coolant_degc",
                t,
                "must be in -40-100 °C",
            ));
        }
        Ok(())
    }
}

/// Which cycle of the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cycle {
    /// The cold-start cycle.
    Cold,
    /// The hot-start cycle.
    Hot,
}

impl Cycle {
    /// `cold` or `hot` (directory and field names).
    pub fn name(self) -> &'static str {
        match self {
            Cycle::Cold => "cold",
            Cycle::Hot => "hot",
        }
    }
}

/// What the sequence asks for next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stage {
    /// Soak the bed (engine off, standing) for `duration_s` before the cold cycle.
    ColdSoak {
        /// Soak time, s.
        duration_s: f64,
    },
    /// Drive a cycle.
    Cycle(Cycle),
    /// Soak the bed between the cycles.
    HotSoak {
        /// Soak time, s.
        duration_s: f64,
    },
    /// The sequence is over (all stages completed, or one did not).
    Done,
}

/// The sequence's state machine.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    config: SequenceConfig,
    stage: Stage,
    completed: bool,
}

impl Sequence {
    /// A sequence at its first stage.
    pub fn new(config: SequenceConfig) -> Self {
        let stage = if config.cold_soak_s > 0.0 {
            Stage::ColdSoak {
                duration_s: config.cold_soak_s,
            }
        } else {
            Stage::Cycle(Cycle::Cold)
        };
        Self {
            config,
            stage,
            completed: false,
        }
    }

    /// The stage to carry out now.
    pub fn stage(&self) -> Stage {
        self.stage
    }

    /// The current stage ended, `completed` or not; returns the next stage.
    pub fn advance(&mut self, completed: bool) -> Stage {
        self.stage = match (self.stage, completed) {
            (Stage::Done, _) | (_, false) => Stage::Done,
            (Stage::ColdSoak { .. }, true) => Stage::Cycle(Cycle::Cold),
            (Stage::Cycle(Cycle::Cold), true) => Stage::HotSoak {
                duration_s: self.config.soak_s,
            },
            (Stage::HotSoak { .. }, true) => Stage::Cycle(Cycle::Hot),
            (Stage::Cycle(Cycle::Hot), true) => {
                self.completed = true;
                Stage::Done
            }
        };
        self.stage
    }

    /// Whether every stage completed.
    pub fn completed(&self) -> bool {
        self.completed
    }
}

/// The weighted system work 0.14·W_cold + 0.86·W_hot (the denominator of the weighted
/// specific emissions, gtr No. 4), in the unit of its arguments.
pub fn weighted_work(cold: f64, hot: f64) -> f64 {
    COLD_WEIGHT * cold + HOT_WEIGHT * hot
}

/// Largest |ΔE_storage| / W_sys of a charge-balanced cycle by default. An assumption: the
/// report (2.1.1) requires a neutral SOC over the cycle without a number, and no gtr No. 4 /
/// UN R49 text found states one; 1 % of the system work is what this software accepts unless
/// the test configuration says otherwise (`[charge_balance] max_energy_ratio`).
pub const DEFAULT_MAX_ENERGY_RATIO: f64 = 0.01;

/// The `[charge_balance]` section of a test configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChargeBalanceConfig {
    /// Largest |ΔE_storage| / W_sys of a balanced cycle.
    pub max_energy_ratio: f64,
    /// Most cycles `--balance-soc` drives (the first included).
    pub max_attempts: u32,
    /// Power of the lab's cycler that sets an adjusted initial SOC, W.
    pub cycler_power_w: f64,
}

impl Default for ChargeBalanceConfig {
    fn default() -> Self {
        Self {
            max_energy_ratio: DEFAULT_MAX_ENERGY_RATIO,
            max_attempts: 5,
            cycler_power_w: 20_000.0,
        }
    }
}

impl ChargeBalanceConfig {
    /// Checks every field against its rule (errors name `charge_balance.<field>`).
    pub fn validate(&self) -> Result<(), Invalid> {
        let r = self.max_energy_ratio;
        if !(r > 0.0 && r <= 0.5) {
            return Err(Invalid::new(
                "charge_balance.max_energy_ratio",
                r,
                "must be > 0 and at most 0.5",
            ));
        }
        if !(1..=20).contains(&self.max_attempts) {
            return Err(Invalid::new(
                "charge_balance.max_attempts",
                self.max_attempts,
                "must be in 1-20",
            ));
        }
        let p = self.cycler_power_w;
        if !(p > 0.0 && p <= 1e6) {
            return Err(Invalid::new(
                "charge_balance.cycler_power_w",
                p,
                "must be > 0 and at most 1000000 W",
            ));
        }
        Ok(())
    }
}

/// The charge balance of one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChargeBalance {
    /// Net energy change of the storage over the cycle, kWh (end − start; < 0: discharged).
    pub storage_energy_change_kwh: f64,
    /// System work of the cycle, kWh (eq. 10).
    pub system_work_kwh: f64,
    /// |ΔE_storage| / W_sys.
    pub ratio: f64,
    /// The largest ratio accepted.
    pub limit: f64,
    /// Whether the cycle is charge-balanced.
    pub passed: bool,
}

impl ChargeBalance {
    /// Judges a cycle's storage change against `limit` (a cycle without positive system work
    /// is never balanced).
    pub fn judge(storage_energy_change_kwh: f64, system_work_kwh: f64, limit: f64) -> Self {
        let ratio = if system_work_kwh > 0.0 {
            storage_energy_change_kwh.abs() / system_work_kwh
        } else {
            f64::INFINITY
        };
        Self {
            storage_energy_change_kwh,
            system_work_kwh,
            ratio,
            limit,
            passed: ratio <= limit,
        }
    }
}

/// One attempt of the SOC balancing: the initial SOC, where the storage ended and its balance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// SOC at the start of the cycle.
    pub start_soc: f64,
    /// SOC at its end.
    pub end_soc: f64,
    /// The cycle's charge balance.
    pub balance: ChargeBalance,
}

/// The initial SOC of the next attempt, within `range` (low, high).
///
/// After one attempt: its end SOC (a charge-sustaining strategy drives the storage toward its
/// own target, so the end of one cycle is the first estimate of the balanced start). After two
/// or more: the secant through the last two (initial SOC, ΔE_storage) pairs, the root of
/// ΔE(SOC₀) = 0; where the two ΔE are equal (no slope), the last end SOC again.
pub fn next_start_soc(attempts: &[Attempt], range: (f64, f64)) -> Option<f64> {
    let last = attempts.last()?;
    let secant = match attempts {
        [.., a, b] => {
            let (fa, fb) = (
                a.balance.storage_energy_change_kwh,
                b.balance.storage_energy_change_kwh,
            );
            let x = b.start_soc - fb * (b.start_soc - a.start_soc) / (fb - fa);
            x.is_finite().then_some(x)
        }
        _ => None,
    };
    Some(secant.unwrap_or(last.end_soc).clamp(range.0, range.1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stages_follow_in_order_and_an_incomplete_one_ends_the_sequence() {
        let config = SequenceConfig {
            cold_soak_s: 43_200.0,
            ..SequenceConfig::default()
        };
        let mut s = Sequence::new(config);
        assert_eq!(
            s.stage(),
            Stage::ColdSoak {
                duration_s: 43_200.0
            }
        );
        assert_eq!(s.advance(true), Stage::Cycle(Cycle::Cold));
        assert_eq!(s.advance(true), Stage::HotSoak { duration_s: 600.0 });
        assert_eq!(s.advance(true), Stage::Cycle(Cycle::Hot));
        assert!(!s.completed());
        assert_eq!(s.advance(true), Stage::Done);
        assert!(s.completed());
        assert_eq!(s.advance(true), Stage::Done);
        // Without a cold soak the cold cycle comes first; a stopped cold cycle has no hot one.
        let mut s = Sequence::new(SequenceConfig::default());
        assert_eq!(s.stage(), Stage::Cycle(Cycle::Cold));
        assert_eq!(s.advance(false), Stage::Done);
        assert!(!s.completed());
        // An interrupted hot soak: no hot cycle.
        let mut s = Sequence::new(SequenceConfig::default());
        s.advance(true);
        assert_eq!(s.advance(false), Stage::Done);
        assert!(!s.completed());
    }

    #[test]
    fn the_weighting_is_the_whtc_one() {
        assert_eq!(COLD_WEIGHT + HOT_WEIGHT, 1.0);
        assert!((weighted_work(10.0, 20.0) - 18.6).abs() < 1e-12);
        assert_eq!(weighted_work(7.0, 7.0), 7.0);
    }

    #[test]
    fn config_errors_name_the_field() {
        let bad = SequenceConfig {
            soak_s: -1.0,
            ..SequenceConfig::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("sequence.soak_s = -1"));
        let bad = SequenceConfig {
            cold_soak_s: f64::NAN,
            ..SequenceConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "sequence.cold_soak_s");
        assert!(SequenceConfig::default().validate().is_ok());
    }

    #[test]
    fn the_balance_is_the_storage_change_over_the_system_work() {
        let b = ChargeBalance::judge(-0.3, 20.0, 0.01);
        assert!((b.ratio - 0.015).abs() < 1e-12);
        assert!(!b.passed);
        let b = ChargeBalance::judge(0.19, 20.0, 0.01);
        assert!(b.passed);
        assert!(!ChargeBalance::judge(0.0, 0.0, 0.01).passed);
    }

    fn attempt(start_soc: f64, end_soc: f64, change_kwh: f64) -> Attempt {
        Attempt {
            start_soc,
            end_soc,
            balance: ChargeBalance::judge(change_kwh, 20.0, 0.01),
        }
    }

    #[test]
    fn the_next_start_is_the_end_soc_then_the_secant() {
        assert_eq!(next_start_soc(&[], (0.2, 0.8)), None);
        let first = attempt(0.70, 0.62, -0.8);
        assert_eq!(next_start_soc(&[first], (0.2, 0.8)), Some(0.62));
        // ΔE linear in the start SOC with its root at 0.6: the secant finds it at once.
        let f = |soc: f64| -10.0 * (soc - 0.6);
        let a = attempt(0.70, 0.62, f(0.70));
        let b = attempt(0.62, 0.61, f(0.62));
        let next = next_start_soc(&[a, b], (0.2, 0.8)).unwrap();
        assert!((next - 0.6).abs() < 1e-12, "{next}");
        // Clamped to the range; no slope: the last end SOC.
        let c = attempt(0.62, 0.61, -0.2);
        let d = attempt(0.61, 0.605, -0.2);
        assert_eq!(next_start_soc(&[c, d], (0.2, 0.8)), Some(0.605));
        let e = attempt(0.30, 0.25, 1.0);
        let g = attempt(0.25, 0.24, 2.0);
        assert_eq!(next_start_soc(&[e, g], (0.2, 0.8)), Some(0.35));
        assert_eq!(next_start_soc(&[e, g], (0.2, 0.3)), Some(0.3));
    }
}

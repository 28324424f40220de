//! The procedure's settings (`[rated_power]` of the run configuration), with their defaults
//! and the rules [`RatedPowerSettings::validate`] checks.

use serde::{Deserialize, Serialize};

/// How the rated-power procedure runs. Every field has a default; the report fixes none of
/// these numbers except the test conditions and the evaluation (Table 7.1, eq. 12-14), so each
/// default is an engineering choice and says why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RatedPowerSettings {
    /// Largest difference between the declared and the determined rated power that ends the
    /// iteration (report 2.1.1 step 5: "close to the declared value", no number given), % of
    /// the declared value. Default 2 %, the size of the COV rule's band (an assumption).
    pub tolerance_percent: f64,
    /// Largest number of iterations (each one the nine tests with the generic vehicle of the
    /// declared value) before the procedure gives up. Default 5.
    pub max_iterations: usize,
    /// Acceleration of the schedule that brings the vehicle to the initial speed (on the
    /// level), m/s². Default 0.5, a moderate heavy-duty acceleration the driver can follow.
    pub approach_acceleration_mps2: f64,
    /// Time over which the gradient ramps from 0 to the test's gradient at the initial speed,
    /// s. Default 3 s, the ramp of the WHVC's gradient changes (report 5.2).
    pub gradient_ramp_s: f64,
    /// Time the initial speed is held on the test's gradient before full accelerator, s.
    /// Default 5 s.
    pub hold_s: f64,
    /// Longest full-accelerator phase, s. Default 60 s.
    pub max_full_load_s: f64,
    /// The full-accelerator phase ends at this vehicle speed, km/h. Default 90 km/h (the
    /// heavy-duty speed limiter; the WHVC tops out at 87.8 km/h).
    pub max_speed_kmh: f64,
    /// "Clearly peaked": the full-accelerator phase ends once the highest 5 Hz value with COV
    /// below 2 % has not risen by more than [`Self::peak_rise_percent`] for this long, s.
    /// Default 8 s: longer than two shifts of an AMT (0.7 s each, 0.5 s minimum in gear), so
    /// the next gear's peak has come if there is one.
    pub peak_settle_s: f64,
    /// A rise of the best 5 Hz value by at most this much does not count as still rising, %.
    /// Default 0.5 %.
    pub peak_rise_percent: f64,
    /// SOC the storage is brought to before each test (report 7.1: above 90 % of the usable
    /// range), fraction. Default 0.8: above 90 % of the shipped beds' windows (0.15-0.85 gives
    /// 0.78, 0.3-0.8 gives 0.75).
    pub soc_target: f64,
    /// The storage's usable SOC window `[min, max]` as the manufacturer declares it; given, the
    /// target must lie above 90 % of it.
    pub usable_soc: Option<[f64; 2]>,
    /// Power of the lab's cycler for the SOC preconditioning, kW. Default 50 kW.
    pub soc_power_kw: f64,
}

impl Default for RatedPowerSettings {
    fn default() -> Self {
        Self {
            tolerance_percent: 2.0,
            max_iterations: 5,
            approach_acceleration_mps2: 0.5,
            gradient_ramp_s: 3.0,
            hold_s: 5.0,
            max_full_load_s: 60.0,
            max_speed_kmh: 90.0,
            peak_settle_s: 8.0,
            peak_rise_percent: 0.5,
            soc_target: 0.8,
            usable_soc: None,
            soc_power_kw: 50.0,
        }
    }
}

/// Share of the usable SOC window the storage must be above before each test (report 7.1).
pub const MIN_USABLE_SOC_SHARE: f64 = 0.9;

impl RatedPowerSettings {
    /// Checks every field; the error names it (`rated_power.<field>`) and the rule.
    pub fn validate(&self) -> Result<(), crate::Invalid> {
        use crate::Invalid;
        let range = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(Invalid::new(
                    format!("rated_power.{name}"),
                    v,
                    format!("must be in {lo}-{hi}"),
                ))
            }
        };
        range("tolerance_percent", self.tolerance_percent, 0.01, 20.0)?;
        if !(1..=20).contains(&self.max_iterations) {
            return Err(Invalid::new(
                "rated_power.max_iterations",
                self.max_iterations,
                "must be in 1-20",
            ));
        }
        range(
            "approach_acceleration_mps2",
            self.approach_acceleration_mps2,
            0.05,
            3.0,
        )?;
        range("gradient_ramp_s", self.gradient_ramp_s, 0.0, 60.0)?;
        range("hold_s", self.hold_s, 0.0, 120.0)?;
        range("max_full_load_s", self.max_full_load_s, 1.0, 600.0)?;
        // Above 60 km/h: the fastest initial speed must leave room to accelerate.
        range("max_speed_kmh", self.max_speed_kmh, 61.0, 200.0)?;
        range("peak_settle_s", self.peak_settle_s, 0.2, 120.0)?;
        range("peak_rise_percent", self.peak_rise_percent, 0.0, 10.0)?;
        range("soc_target", self.soc_target, 0.0, 1.0)?;
        range("soc_power_kw", self.soc_power_kw, 0.1, 10_000.0)?;
        if let Some([low, high]) = self.usable_soc {
            if !(low.is_finite() && high.is_finite() && 0.0 <= low && low < high && high <= 1.0) {
                return Err(Invalid::new(
                    "rated_power.usable_soc",
                    format!("[{low}, {high}]"),
                    "must be 0 <= min < max <= 1",
                ));
            }
            let floor = low + MIN_USABLE_SOC_SHARE * (high - low);
            if !(self.soc_target > floor && self.soc_target <= high) {
                return Err(Invalid::new(
                    "rated_power.soc_target",
                    self.soc_target,
                    format!(
                        "must be above 90 % of the usable window \
                         [{low}, {high}] (> {floor:.4}) and at most its top"
                    ),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_each_rule_names_its_field() {
        RatedPowerSettings::default().validate().unwrap();
        let bad = [
            (
                RatedPowerSettings {
                    tolerance_percent: 0.0,
                    ..Default::default()
                },
                "rated_power.tolerance_percent",
            ),
            (
                RatedPowerSettings {
                    max_iterations: 0,
                    ..Default::default()
                },
                "rated_power.max_iterations",
            ),
            (
                RatedPowerSettings {
                    max_speed_kmh: 60.0,
                    ..Default::default()
                },
                "rated_power.max_speed_kmh",
            ),
            (
                RatedPowerSettings {
                    hold_s: f64::NAN,
                    ..Default::default()
                },
                "rated_power.hold_s",
            ),
            (
                // 90 % of 0.15-0.85 is 0.78.
                RatedPowerSettings {
                    soc_target: 0.78,
                    usable_soc: Some([0.15, 0.85]),
                    ..Default::default()
                },
                "rated_power.soc_target",
            ),
            (
                RatedPowerSettings {
                    usable_soc: Some([0.8, 0.3]),
                    ..Default::default()
                },
                "rated_power.usable_soc",
            ),
        ];
        for (settings, field) in bad {
            let e = settings.validate().unwrap_err();
            assert_eq!(e.field, field);
            assert!(e.to_string().starts_with(field), "{e}");
        }
        RatedPowerSettings {
            soc_target: 0.79,
            usable_soc: Some([0.15, 0.85]),
            ..Default::default()
        }
        .validate()
        .unwrap();
    }
}

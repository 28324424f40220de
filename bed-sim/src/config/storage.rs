//! Configuration of the electric storage: a battery (open-circuit voltage
//! over SOC, internal resistance and an optional RC element, each
//! direction its own) or a capacitor (capacitance and internal resistance),
//! report 2.3.3 and 2.3.4.

use serde::{Deserialize, Serialize};

use super::rules::{greater_than, join, positive, require, within};
use super::ConfigError;

/// A traction battery: open-circuit voltage over SOC (linear between
/// `ocv_empty_v` and `ocv_full_v`, or through the points of `ocv_soc` /
/// `ocv_v` in between), an internal resistance (its own for charging when
/// `charge_internal_resistance_ohm` is given) and an optional RC element in
/// series (`[rc]`), SOC window and current limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryConfig {
    /// Energy in Wh stored between SOC 0 and SOC 1 at open-circuit voltage.
    pub capacity_wh: f64,
    /// Open-circuit voltage at SOC 0 in V.
    pub ocv_empty_v: f64,
    /// Open-circuit voltage at SOC 1 in V.
    pub ocv_full_v: f64,
    /// SOC of the open-circuit voltage points between SOC 0 and SOC 1,
    /// strictly increasing within (0, 1); absent: OCV linear in SOC.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ocv_soc: Option<Vec<f64>>,
    /// Open-circuit voltage in V at `ocv_soc` (> 0, as many points).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ocv_v: Option<Vec<f64>>,
    /// Internal (series) resistance in Ω; when discharging, and when
    /// charging too unless `charge_internal_resistance_ohm` is given.
    pub internal_resistance_ohm: f64,
    /// Internal resistance in Ω when charging.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub charge_internal_resistance_ohm: Option<f64>,
    /// The RC element in series with the internal resistance; absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rc: Option<RcConfig>,
    /// Lower end of the usable SOC window (fraction 0..1).
    pub soc_min: f64,
    /// Upper end of the usable SOC window (fraction 0..1).
    pub soc_max: f64,
    /// SOC at the start (fraction 0..1).
    pub initial_soc: f64,
    /// Maximum discharge current in A.
    pub max_discharge_current_a: f64,
    /// Maximum charge current in A (a magnitude).
    pub max_charge_current_a: f64,
}

/// The resistor–capacitor parallel element of a battery (report 2.3.3):
/// its voltage `U` follows `C·dU/dt = I − U/R`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RcConfig {
    /// Resistance in Ω when discharging (and charging, unless
    /// `charge_resistance_ohm` is given).
    pub resistance_ohm: f64,
    /// Capacitance in F when discharging (and charging, unless
    /// `charge_capacitance_f` is given).
    pub capacitance_f: f64,
    /// Resistance in Ω when charging.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub charge_resistance_ohm: Option<f64>,
    /// Capacitance in F when charging.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub charge_capacitance_f: Option<f64>,
}

/// A (super)capacitor: a capacitance in series with an internal resistance
/// (report 2.3.4), used between `min_voltage_v` and `max_voltage_v`. Its
/// SOC is the charge fraction `U / rated_voltage_v`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CapacitorConfig {
    /// Capacitance in F.
    pub capacitance_f: f64,
    /// Internal resistance in Ω.
    pub internal_resistance_ohm: f64,
    /// Rated voltage in V (SOC 1).
    pub rated_voltage_v: f64,
    /// Highest capacitor voltage in V in use (top of the SOC window,
    /// <= the rated voltage).
    pub max_voltage_v: f64,
    /// Lowest capacitor voltage in V in use (bottom of the SOC window).
    pub min_voltage_v: f64,
    /// Capacitor voltage in V at the start.
    pub initial_voltage_v: f64,
    /// Maximum current in A, both directions (a magnitude).
    pub max_current_a: f64,
}

impl BatteryConfig {
    /// The open-circuit voltage table: SOC points from 0 to 1 and their
    /// voltages in V.
    pub(crate) fn ocv_points(&self) -> (Vec<f64>, Vec<f64>) {
        let mut soc = vec![0.0];
        let mut ocv = vec![self.ocv_empty_v];
        if let (Some(points), Some(voltages)) = (&self.ocv_soc, &self.ocv_v) {
            soc.extend_from_slice(points);
            ocv.extend_from_slice(voltages);
        }
        soc.push(1.0);
        ocv.push(self.ocv_full_v);
        (soc, ocv)
    }

    /// The lowest open-circuit voltage in V within the SOC window.
    fn min_window_ocv_v(&self) -> f64 {
        let (soc, ocv) = self.ocv_points();
        let at = |s: f64| {
            let upper = soc
                .partition_point(|&point| point <= s)
                .clamp(1, soc.len() - 1);
            let (s0, s1, v0, v1) = (soc[upper - 1], soc[upper], ocv[upper - 1], ocv[upper]);
            v0 + (v1 - v0) * (s - s0) / (s1 - s0)
        };
        soc.iter()
            .zip(&ocv)
            .filter(|(s, _)| **s > self.soc_min && **s < self.soc_max)
            .map(|(_, v)| *v)
            .chain([at(self.soc_min), at(self.soc_max)])
            .fold(f64::INFINITY, f64::min)
    }

    pub(crate) fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        positive(&path("capacity_wh"), self.capacity_wh)?;
        positive(&path("ocv_empty_v"), self.ocv_empty_v)?;
        require(
            self.ocv_full_v.is_finite() && self.ocv_full_v >= self.ocv_empty_v,
            &path("ocv_full_v"),
            || {
                format!(
                    "must be >= ocv_empty_v ({}), got {}",
                    self.ocv_empty_v, self.ocv_full_v
                )
            },
        )?;
        self.validate_ocv_table(section)?;
        positive(
            &path("internal_resistance_ohm"),
            self.internal_resistance_ohm,
        )?;
        if let Some(resistance) = self.charge_internal_resistance_ohm {
            positive(&path("charge_internal_resistance_ohm"), resistance)?;
        }
        if let Some(rc) = &self.rc {
            rc.validate(&path("rc"))?;
        }
        within(&path("soc_min"), self.soc_min, 0.0, 1.0)?;
        within(&path("soc_max"), self.soc_max, 0.0, 1.0)?;
        greater_than(&path("soc_max"), self.soc_max, "soc_min", self.soc_min)?;
        within(&path("initial_soc"), self.initial_soc, 0.0, 1.0)?;
        positive(
            &path("max_discharge_current_a"),
            self.max_discharge_current_a,
        )?;
        let resistance =
            self.internal_resistance_ohm + self.rc.as_ref().map_or(0.0, |rc| rc.resistance_ohm);
        let (current_bound, rule) = if self.ocv_soc.is_none() && self.rc.is_none() {
            (
                self.ocv_empty_v / (2.0 * resistance),
                "ocv_empty_v / (2 · internal_resistance_ohm)",
            )
        } else {
            (
                self.min_window_ocv_v() / (2.0 * resistance),
                "the lowest OCV in the SOC window / (2 · (internal_resistance_ohm + rc.resistance_ohm))",
            )
        };
        require(
            self.max_discharge_current_a <= current_bound,
            &path("max_discharge_current_a"),
            || {
                format!(
                    "must be <= {rule} ({current_bound:.1} A, the current of maximum power), got {}",
                    self.max_discharge_current_a
                )
            },
        )?;
        positive(&path("max_charge_current_a"), self.max_charge_current_a)
    }

    fn validate_ocv_table(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        let (points, voltages) = match (&self.ocv_soc, &self.ocv_v) {
            (None, None) => return Ok(()),
            (Some(points), Some(voltages)) => (points, voltages),
            (Some(_), None) => {
                return Err(ConfigError::new(
                    path("ocv_v"),
                    "is missing: ocv_soc needs its voltages",
                ))
            }
            (None, Some(_)) => {
                return Err(ConfigError::new(
                    path("ocv_soc"),
                    "is missing: ocv_v needs its SOC points",
                ))
            }
        };
        require(voltages.len() == points.len(), &path("ocv_v"), || {
            format!(
                "must have as many points as ocv_soc ({}), got {}",
                points.len(),
                voltages.len()
            )
        })?;
        let mut previous = 0.0;
        for (index, &soc) in points.iter().enumerate() {
            require(
                soc.is_finite() && soc > previous && soc < 1.0,
                &format!("{}[{index}]", path("ocv_soc")),
                || format!("must be strictly increasing within (0, 1), got {soc} after {previous}"),
            )?;
            previous = soc;
        }
        for (index, &voltage) in voltages.iter().enumerate() {
            positive(&format!("{}[{index}]", path("ocv_v")), voltage)?;
        }
        Ok(())
    }
}

impl RcConfig {
    /// Resistance in Ω and capacitance in F for charging (`charging`) or
    /// discharging.
    pub(crate) fn element(&self, charging: bool) -> (f64, f64) {
        if charging {
            (
                self.charge_resistance_ohm.unwrap_or(self.resistance_ohm),
                self.charge_capacitance_f.unwrap_or(self.capacitance_f),
            )
        } else {
            (self.resistance_ohm, self.capacitance_f)
        }
    }

    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        positive(&path("resistance_ohm"), self.resistance_ohm)?;
        positive(&path("capacitance_f"), self.capacitance_f)?;
        if let Some(resistance) = self.charge_resistance_ohm {
            positive(&path("charge_resistance_ohm"), resistance)?;
        }
        if let Some(capacitance) = self.charge_capacitance_f {
            positive(&path("charge_capacitance_f"), capacitance)?;
        }
        Ok(())
    }
}

impl CapacitorConfig {
    /// The capacitor as the storage model sees it: a battery whose
    /// open-circuit voltage rises linearly from 0 at SOC 0 to the rated
    /// voltage at SOC 1, so that its energy `Q·U_r·s²/2` is `C·U²/2` and
    /// its charge capacity `C·U_r`.
    pub(crate) fn as_battery(&self) -> BatteryConfig {
        let rated = self.rated_voltage_v;
        BatteryConfig {
            capacity_wh: 0.5 * self.capacitance_f * rated * rated / 3600.0,
            ocv_empty_v: 0.0,
            ocv_full_v: rated,
            ocv_soc: None,
            ocv_v: None,
            internal_resistance_ohm: self.internal_resistance_ohm,
            charge_internal_resistance_ohm: None,
            rc: None,
            soc_min: self.min_voltage_v / rated,
            soc_max: self.max_voltage_v / rated,
            initial_soc: self.initial_voltage_v / rated,
            max_discharge_current_a: self.max_current_a,
            max_charge_current_a: self.max_current_a,
        }
    }

    pub(crate) fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        positive(&path("capacitance_f"), self.capacitance_f)?;
        positive(
            &path("internal_resistance_ohm"),
            self.internal_resistance_ohm,
        )?;
        positive(&path("rated_voltage_v"), self.rated_voltage_v)?;
        positive(&path("max_voltage_v"), self.max_voltage_v)?;
        require(
            self.max_voltage_v <= self.rated_voltage_v,
            &path("max_voltage_v"),
            || {
                format!(
                    "must be <= rated_voltage_v ({}), got {}",
                    self.rated_voltage_v, self.max_voltage_v
                )
            },
        )?;
        positive(&path("min_voltage_v"), self.min_voltage_v)?;
        require(
            self.min_voltage_v < self.max_voltage_v,
            &path("min_voltage_v"),
            || {
                format!(
                    "must be < max_voltage_v ({}), got {}",
                    self.max_voltage_v, self.min_voltage_v
                )
            },
        )?;
        within(
            &path("initial_voltage_v"),
            self.initial_voltage_v,
            self.min_voltage_v,
            self.max_voltage_v,
        )?;
        positive(&path("max_current_a"), self.max_current_a)?;
        let bound = self.min_voltage_v / (2.0 * self.internal_resistance_ohm);
        require(self.max_current_a <= bound, &path("max_current_a"), || {
            format!(
                "must be <= min_voltage_v / (2 · internal_resistance_ohm) ({bound:.1} A, the current of maximum power at the lowest voltage), got {}",
                self.max_current_a
            )
        })
    }
}

//! Edge: the `[pretest]` section of a test configuration and the facts the pre-test checks of
//! a certification run look at ([`ptbd_core::pretest`]): a previous `rated_power.json` read
//! from its file, the bed's answer to a status request.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use ptb_protocol::precondition::BedConditions;
use ptbd_core::pretest::{PretestFacts, RatedPowerResult, DEFAULT_RATED_POWER_TOLERANCE};

use crate::run::{Built, RunConfig};

/// The `[pretest]` section: what the pre-test checks compare against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PretestConfig {
    /// The manufacturer's declared rated power, kW (default: `rated_power_kw`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub declared_rated_power_kw: Option<f64>,
    /// Lowest storage SOC at the start (with `soc_start_max`; none: not checked).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub soc_start_min: Option<f64>,
    /// Highest storage SOC at the start.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub soc_start_max: Option<f64>,
    /// A previous `rated_power.json` (`declared_kw`, `determined_kw`; relative to the
    /// configuration file), whose determined power must match `rated_power_kw`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rated_power_result: Option<PathBuf>,
    /// Tolerance of that match, a fraction of the determined power (default 0.01, an
    /// assumption: the report names no number).
    pub rated_power_tolerance: f64,
}

impl Default for PretestConfig {
    fn default() -> Self {
        Self {
            declared_rated_power_kw: None,
            soc_start_min: None,
            soc_start_max: None,
            rated_power_result: None,
            rated_power_tolerance: DEFAULT_RATED_POWER_TOLERANCE,
        }
    }
}

impl PretestConfig {
    /// Checks every field against its rule (errors name `pretest.<field>`).
    pub fn validate(&self) -> Result<(), String> {
        if let Some(p) = self.declared_rated_power_kw {
            ptbd_core::vehicle::GenericVehicle::from_rated_power_kw(p)
                .map_err(|e| format!("pretest.declared_rated_power_kw: {e}"))?;
        }
        match (self.soc_start_min, self.soc_start_max) {
            (None, None) => {}
            (Some(low), Some(high)) if (0.0..=1.0).contains(&low) && low <= high && high <= 1.0 => {}
            (low, high) => {
                return Err(format!(
                    "pretest.soc_start_min = {low:?} and pretest.soc_start_max = {high:?}: give both, with 0 <= min <= max <= 1"
                ))
            }
        }
        let t = self.rated_power_tolerance;
        if !(t > 0.0 && t <= 0.2) {
            return Err(format!(
                "pretest.rated_power_tolerance = {t} must be > 0 and at most 0.2"
            ));
        }
        Ok(())
    }

    /// The start range of the SOC, if configured.
    pub fn soc_range(&self) -> Option<(f64, f64)> {
        self.soc_start_min.zip(self.soc_start_max)
    }

    /// Resolves a relative `rated_power_result` against the configuration's directory.
    pub fn resolve_against(&mut self, dir: &Path) {
        if let Some(path) = &mut self.rated_power_result {
            if path.is_relative() {
                *path = dir.join(&*path);
            }
        }
    }
}

/// Largest `rated_power.json` read, bytes (`ptbd rated-power` writes a few kB).
pub const MAX_RATED_POWER_RESULT_BYTES: u64 = 1 << 20;

/// Reads `declared_kw` and `determined_kw` of a `rated_power.json` (its other fields are
/// `ptbd rated-power`'s own).
pub fn read_rated_power(path: &Path) -> Result<RatedPowerResult, String> {
    let text = crate::input_file::read_regular(path, MAX_RATED_POWER_RESULT_BYTES)?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let field = |name: &str| {
        value
            .get(name)
            .and_then(serde_json::Value::as_f64)
            .filter(|v| v.is_finite() && *v > 0.0)
            .ok_or_else(|| format!("{}: `{name}` must be a number > 0 kW", path.display()))
    };
    Ok(RatedPowerResult {
        declared_kw: field("declared_kw")?,
        determined_kw: field("determined_kw")?,
    })
}

/// The facts of a configured test (`bed`: the bed's answer to a status request, if asked).
pub fn facts(
    config: &RunConfig,
    built: &Built,
    bed: Option<Result<BedConditions, String>>,
) -> PretestFacts {
    let p = &config.pretest;
    PretestFacts {
        official_schedule: built.official,
        rated_power_kw: config.rated_power_kw,
        declared_rated_power_kw: p.declared_rated_power_kw.unwrap_or(config.rated_power_kw),
        vehicle: *built.controller.vehicle(),
        bed,
        soc_range: p.soc_range(),
        rated_power_result: p.rated_power_result.as_deref().map(read_rated_power),
        rated_power_tolerance: p.rated_power_tolerance,
    }
}

//! Edge: the `[pretest]` section of a test configuration and the facts the pre-test checks of
//! a certification run look at ([`ptbd_core::pretest`]): a previous `rated_power.json` read
//! from its file, the bed's answer to a status request.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use ptb_protocol::precondition::BedConditions;
use ptbd_core::pretest::{PretestFacts, RatedPowerResult, DEFAULT_RATED_POWER_TOLERANCE};
use ptbd_core::vehicle::RatedPowerError;

use crate::run::{Built, RunConfig};

/// A `[pretest]` field that breaks its rule ([`PretestConfig::validate`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PretestError {
    /// `pretest.declared_rated_power_kw` is outside the rated-power range.
    #[error("pretest.declared_rated_power_kw: {0}")]
    DeclaredRatedPower(#[source] RatedPowerError),
    /// Only one of the SOC bounds is given, or they are out of order or outside 0-1.
    #[error(
        "pretest.soc_start_min = {low:?} and pretest.soc_start_max = {high:?}: give both, with 0 <= min <= max <= 1"
    )]
    SocRange {
        /// `soc_start_min`.
        low: Option<f64>,
        /// `soc_start_max`.
        high: Option<f64>,
    },
    /// `pretest.rated_power_tolerance` is not in (0, 0.2].
    #[error("pretest.rated_power_tolerance = {0} must be > 0 and at most 0.2")]
    Tolerance(f64),
}

/// Why a previous `rated_power.json` could not be taken ([`read_rated_power`]).
#[derive(Debug, thiserror::Error)]
pub enum RatedPowerFileError {
    /// The file could not be read.
    #[error(transparent)]
    Read(#[from] crate::input_file::ReadError),
    /// The file is not JSON.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error.
        #[source]
        source: serde_json::Error,
    },
    /// A power is missing or not a positive number.
    #[error("{}: `{name}` must be a number > 0 kW", path.display())]
    Field {
        /// The file.
        path: PathBuf,
        /// The field (`declared_kw`, `determined_kw`).
        name: &'static str,
    },
}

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
    pub fn validate(&self) -> Result<(), PretestError> {
        if let Some(p) = self.declared_rated_power_kw {
            ptbd_core::vehicle::GenericVehicle::from_rated_power_kw(p)
                .map_err(PretestError::DeclaredRatedPower)?;
        }
        match (self.soc_start_min, self.soc_start_max) {
            (None, None) => {}
            (Some(low), Some(high)) if (0.0..=1.0).contains(&low) && low <= high && high <= 1.0 => {
            }
            (low, high) => return Err(PretestError::SocRange { low, high }),
        }
        let t = self.rated_power_tolerance;
        if !(t > 0.0 && t <= 0.2) {
            return Err(PretestError::Tolerance(t));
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
pub fn read_rated_power(path: &Path) -> Result<RatedPowerResult, RatedPowerFileError> {
    let text = crate::input_file::read_regular(path, MAX_RATED_POWER_RESULT_BYTES)?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|source| RatedPowerFileError::Json {
            path: path.to_path_buf(),
            source,
        })?;
    let field = |name: &'static str| {
        value
            .get(name)
            .and_then(serde_json::Value::as_f64)
            .filter(|v| v.is_finite() && *v > 0.0)
            .ok_or_else(|| RatedPowerFileError::Field {
                path: path.to_path_buf(),
                name,
            })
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
        rated_power_result: p
            .rated_power_result
            .as_deref()
            .map(|path| read_rated_power(path).map_err(|e| e.to_string())),
        rated_power_tolerance: p.rated_power_tolerance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_pretest_field_and_a_bad_result_file_say_which() {
        let config = PretestConfig {
            soc_start_min: Some(0.5),
            ..PretestConfig::default()
        };
        assert!(matches!(
            config.validate(),
            Err(PretestError::SocRange {
                low: Some(_),
                high: None
            })
        ));
        let config = PretestConfig {
            rated_power_tolerance: 0.5,
            ..PretestConfig::default()
        };
        assert_eq!(config.validate(), Err(PretestError::Tolerance(0.5)));
        let dir = std::env::temp_dir().join(format!("ptbd-pretest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("rated_power.json");
        std::fs::write(&file, r#"{"declared_kw": 200}"#).unwrap();
        assert!(matches!(
            read_rated_power(&file),
            Err(RatedPowerFileError::Field {
                name: "determined_kw",
                ..
            })
        ));
        std::fs::write(&file, "{").unwrap();
        assert!(matches!(
            read_rated_power(&file),
            Err(RatedPowerFileError::Json { .. })
        ));
        assert!(matches!(
            read_rated_power(&dir),
            Err(RatedPowerFileError::Read(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

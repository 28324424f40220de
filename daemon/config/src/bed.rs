//! A `[bed]` table, a test's and a service's alike ([`BedSection`]): the bed's id in the key
//! expressions (`ptb/v1/<id>/...`), how long a lock-step bed may take to answer a step, and
//! what only a test describes (its simulated bed, its engine's declared torque), with their
//! rules.

use std::path::PathBuf;
use std::time::Duration;

use ptb_protocol::keys::BedIdError;
use serde::{Deserialize, Serialize};

/// How long a lock-step bed may take to answer a step unless configured, ms.
pub const DEFAULT_TIMEOUT_MS: u64 = 2000;

/// The fields of a `[bed]` that describe a test's bed, not a service's: a service's
/// configuration refuses them ([`service_table_errors`]).
pub const TEST_ONLY_FIELDS: [&str; 2] = ["sim_config", "engine_max_torque_nm"];

/// A `[bed]` field that breaks its rule ([`BedSection::errors`], [`service_table_errors`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BedError {
    /// `bed.id` is not a valid bed id in the key expressions.
    #[error("bed.id: {0}")]
    Id(#[source] BedIdError),
    /// `bed.timeout_ms` is outside 1-60000.
    #[error("bed.timeout_ms = {0} must be in 1-60000")]
    TimeoutMs(u64),
    /// `bed.engine_max_torque_nm` is not a positive torque.
    #[error("bed.engine_max_torque_nm = {0} must be a positive torque, N·m")]
    EngineMaxTorque(f64),
    /// A service's `[bed]` names no id.
    #[error("bed.id: a service names the bed it serves")]
    NoId,
    /// A service's `[bed]` has a field of a test's bed ([`TEST_ONLY_FIELDS`]).
    #[error("bed.{0}: describes a test's bed; a service's [bed] takes only id and timeout_ms")]
    TestOnly(&'static str),
}

/// Which bed and how to reach it: the `[bed]` of a test's configuration and of a service's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BedSection {
    /// Bed id in the key expressions (`ptb/v1/<id>/...`); required in a service's.
    pub id: String,
    /// How long a lock-step bed may take to answer a step, ms.
    pub timeout_ms: u64,
    /// A test's only: the bed-sim configuration for in-process runs and `ptbd demo` (relative
    /// to the configuration file).
    pub sim_config: PathBuf,
    /// A test's only: the declared maximum torque of the engine of the powertrain on the bed,
    /// N·m (its full-load curve's peak). Recorded with the configuration; `ptbd family`
    /// normalises the engine torque by it (report ch. 8). None: not declared.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub engine_max_torque_nm: Option<f64>,
}

impl Default for BedSection {
    fn default() -> Self {
        Self {
            id: "bed1".into(),
            timeout_ms: DEFAULT_TIMEOUT_MS,
            sim_config: "../bed-sim/parallel-hybrid.toml".into(),
            engine_max_torque_nm: None,
        }
    }
}

impl BedSection {
    /// How long to wait for the bed's answer in lock-step.
    pub fn timeout(&self) -> Duration {
        Duration::from_millis(self.timeout_ms)
    }

    /// Every rule of the table it breaks; each names the field and the rule.
    pub fn errors(&self) -> Vec<BedError> {
        let mut errors = Vec::new();
        if let Err(e) = ptb_protocol::keys::validate_bed_id(&self.id) {
            errors.push(BedError::Id(e));
        }
        if !(1..=60_000).contains(&self.timeout_ms) {
            errors.push(BedError::TimeoutMs(self.timeout_ms));
        }
        if let Some(t) = self.engine_max_torque_nm {
            if !(t.is_finite() && t > 0.0) {
                errors.push(BedError::EngineMaxTorque(t));
            }
        }
        errors
    }
}

/// The rules of a service's `[bed]` as written (`file`: the parsed configuration): the bed's
/// id named, no field of a test's bed ([`TEST_ONLY_FIELDS`]).
pub fn service_table_errors(file: &toml::Table) -> Vec<BedError> {
    let Some(toml::Value::Table(bed)) = file.get("bed") else {
        return Vec::new();
    };
    let mut errors = Vec::new();
    if !bed.contains_key("id") {
        errors.push(BedError::NoId);
    }
    for field in TEST_ONLY_FIELDS
        .into_iter()
        .filter(|f| bed.contains_key(*f))
    {
        errors.push(BedError::TestOnly(field));
    }
    errors
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_service_names_its_bed_and_nothing_of_a_test() {
        let table = |text: &str| text.parse::<toml::Table>().unwrap();
        assert!(service_table_errors(&table("[bed]\nid = \"b\"\ntimeout_ms = 5")).is_empty());
        let errors = service_table_errors(&table(
            "[bed]\nsim_config = \"x.toml\"\nengine_max_torque_nm = 900",
        ));
        assert_eq!(
            errors,
            [
                BedError::NoId,
                BedError::TestOnly("sim_config"),
                BedError::TestOnly("engine_max_torque_nm"),
            ]
        );
        assert_eq!(
            errors[1].to_string(),
            "bed.sim_config: describes a test's bed; a service's [bed] takes only id and timeout_ms"
        );
    }

    #[test]
    fn each_rule_names_its_field() {
        let bed = BedSection {
            id: "a/b".into(),
            timeout_ms: 0,
            engine_max_torque_nm: Some(-1.0),
            ..BedSection::default()
        };
        let errors = bed.errors();
        assert!(
            matches!(
                errors.as_slice(),
                [
                    BedError::Id(BedIdError::Character { position: 1, .. }),
                    BedError::TimeoutMs(0),
                    BedError::EngineMaxTorque(t),
                ] if *t == -1.0
            ),
            "{errors:?}"
        );
        for (e, field) in
            errors
                .iter()
                .zip(["bed.id", "bed.timeout_ms", "bed.engine_max_torque_nm"])
        {
            assert!(e.to_string().starts_with(field), "{e}");
        }
        assert!(BedSection::default().errors().is_empty());
    }
}

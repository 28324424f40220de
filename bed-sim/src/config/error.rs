//! The error of a configuration that cannot be used.

use std::fmt;

/// Why a configuration was refused: the dotted path of the offending field
/// (e.g. `powertrain.engine.rated_speed_rpm`) and the rule it breaks.
///
/// `Display` renders `"<field> <rule>"`, e.g.
/// `powertrain.engine.rated_speed_rpm must be > idle_speed_rpm (600 rpm), got 500`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError {
    field: String,
    rule: String,
}

impl ConfigError {
    /// An error on `field` (dotted path from the document root) breaking `rule`
    /// (a phrase that reads after the field name, e.g. "must be > 0").
    pub fn new(field: impl Into<String>, rule: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            rule: rule.into(),
        }
    }

    /// The dotted path of the offending field, e.g. `dyno.inertia_kgm2`.
    /// `"(document)"` when the text is not valid TOML at all.
    pub fn field(&self) -> &str {
        &self.field
    }

    /// The rule the field breaks, e.g. `must be > 0, got -1`.
    pub fn rule(&self) -> &str {
        &self.rule
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.field, self.rule)
    }
}

impl std::error::Error for ConfigError {}

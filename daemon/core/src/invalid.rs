//! The error of every check of a configuration value in the core: the field, its value and
//! the rule it breaks.

use std::fmt;

/// A configuration value that breaks its rule, found by a `validate` of the core (driver,
/// drivetrain, tolerance, real-time options, limits, sequence, rated-power settings). Shown as
/// `<field> = <value> <rule>` (`driver.kd = -1 must be a finite number >= 0`), or, for a rule
/// about several values of one field, `<field>: <rule>`.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    /// The field, as a configuration writes it (`drivetrain.tyre_radius_m`).
    pub field: String,
    /// Its value as the message shows it (with a unit where the rule needs one); `None`: the
    /// rule is about several values of the field.
    pub value: Option<String>,
    /// The rule broken (`must be in 0.1-2 m`).
    pub rule: String,
}

impl Invalid {
    /// `field = value` breaks `rule`.
    pub fn new(
        field: impl Into<String>,
        value: impl fmt::Display,
        rule: impl Into<String>,
    ) -> Self {
        Self {
            field: field.into(),
            value: Some(value.to_string()),
            rule: rule.into(),
        }
    }

    /// The values of `field` together break `rule`.
    pub fn of_field(field: impl Into<String>, rule: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            value: None,
            rule: rule.into(),
        }
    }
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.value {
            Some(value) => write!(f, "{} = {value} {}", self.field, self.rule),
            None => write!(f, "{}: {}", self.field, self.rule),
        }
    }
}

impl std::error::Error for Invalid {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_and_a_field_read_as_before() {
        assert_eq!(
            Invalid::new("driver.kd", -1.0, "must be a finite number >= 0").to_string(),
            "driver.kd = -1 must be a finite number >= 0"
        );
        assert_eq!(
            Invalid::of_field("limits.storage_soc", "levels must be ordered").to_string(),
            "limits.storage_soc: levels must be ordered"
        );
    }
}

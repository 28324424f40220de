//! Small validation rules shared by the configuration sections. Each returns
//! a [`ConfigError`] naming the field and the rule it breaks.

use super::ConfigError;

/// Joins a section path and a field name: `("dyno", "inertia_kgm2")` gives
/// `dyno.inertia_kgm2`.
pub(crate) fn join(section: &str, field: &str) -> String {
    format!("{section}.{field}")
}

/// `value` must be finite and > 0.
pub(crate) fn positive(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            path,
            format!("must be a finite number > 0, got {value}"),
        ))
    }
}

/// `value` must be finite and >= 0.
pub(crate) fn non_negative(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            path,
            format!("must be a finite number >= 0, got {value}"),
        ))
    }
}

/// `value` must lie in the closed interval `[low, high]`.
pub(crate) fn within(path: &str, value: f64, low: f64, high: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= low && value <= high {
        Ok(())
    } else {
        Err(ConfigError::new(
            path,
            format!("must be within [{low}, {high}], got {value}"),
        ))
    }
}

/// `value` must lie in `(0, 1]` (an efficiency, a fraction that cannot be 0).
pub(crate) fn fraction(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 && value <= 1.0 {
        Ok(())
    } else {
        Err(ConfigError::new(
            path,
            format!("must be within (0, 1], got {value}"),
        ))
    }
}

/// `value` must be strictly greater than `bound`, named `bound_name` in the
/// message (e.g. "idle_speed_rpm").
pub(crate) fn greater_than(
    path: &str,
    value: f64,
    bound_name: &str,
    bound: f64,
) -> Result<(), ConfigError> {
    if value > bound {
        Ok(())
    } else {
        Err(ConfigError::new(
            path,
            format!("must be > {bound_name} ({bound}), got {value}"),
        ))
    }
}

/// `condition` must hold; otherwise the error carries `rule`.
pub(crate) fn require(
    condition: bool,
    path: &str,
    rule: impl FnOnce() -> String,
) -> Result<(), ConfigError> {
    if condition {
        Ok(())
    } else {
        Err(ConfigError::new(path, rule()))
    }
}

/// A table given as two arrays (`<name>_speed_rpm`, `<name>_torque_nm`):
/// at least two points, equal lengths, finite values, speeds >= 0 and
/// strictly increasing.
pub(crate) fn speed_table(
    section: &str,
    name: &str,
    speeds_rpm: &[f64],
    values: &[f64],
) -> Result<(), ConfigError> {
    table(
        &join(section, &format!("{name}_speed_rpm")),
        speeds_rpm,
        &join(section, &format!("{name}_torque_nm")),
        values,
    )
}

/// A table given as two arrays at `x_path` and `y_path`: at least two
/// points, equal lengths, finite values, `x` >= 0 and strictly increasing.
pub(crate) fn table(x_path: &str, x: &[f64], y_path: &str, y: &[f64]) -> Result<(), ConfigError> {
    axis(x_path, x)?;
    require(y.len() == x.len(), y_path, || {
        format!(
            "must have as many points as {} ({}), got {}",
            x_path.rsplit('.').next().unwrap_or(x_path),
            x.len(),
            y.len()
        )
    })?;
    for (index, &value) in y.iter().enumerate() {
        require(value.is_finite(), &format!("{y_path}[{index}]"), || {
            format!("must be finite, got {value}")
        })?;
    }
    Ok(())
}

/// The axis of a table or map: at least two points, finite, >= 0 and
/// strictly increasing.
pub(crate) fn axis(path: &str, x: &[f64]) -> Result<(), ConfigError> {
    require(x.len() >= 2, path, || {
        format!("must have at least 2 points, got {}", x.len())
    })?;
    for (index, &value) in x.iter().enumerate() {
        non_negative(&format!("{path}[{index}]"), value)?;
        if index > 0 {
            let previous = x[index - 1];
            require(value > previous, &format!("{path}[{index}]"), || {
                format!("must be strictly increasing, got {value} after {previous}")
            })?;
        }
    }
    Ok(())
}

/// A map's values at `path`: one row per point of its first axis (`rows`
/// of them), each with one value per point of its second (`columns`), each
/// value passing `rule`.
pub(crate) fn grid(
    path: &str,
    values: &[Vec<f64>],
    rows: usize,
    columns: usize,
    rule: impl Fn(&str, f64) -> Result<(), ConfigError>,
) -> Result<(), ConfigError> {
    require(values.len() == rows, path, || {
        format!(
            "must have one row per speed point ({rows}), got {}",
            values.len()
        )
    })?;
    for (row_index, row) in values.iter().enumerate() {
        let row_path = format!("{path}[{row_index}]");
        require(row.len() == columns, &row_path, || {
            format!(
                "must have one value per torque point ({columns}), got {}",
                row.len()
            )
        })?;
        for (index, &value) in row.iter().enumerate() {
            rule(&format!("{row_path}[{index}]"), value)?;
        }
    }
    Ok(())
}

//! Unit conversions at the configuration boundary (SI inside).

use std::f64::consts::TAU;

/// Converts a speed in rpm to rad/s.
pub(crate) fn rpm_to_rad_s(speed_rpm: f64) -> f64 {
    speed_rpm * TAU / 60.0
}

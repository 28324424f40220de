//! Unit conversions used at the edges (km/h and rpm appear only in files and on screen).

/// km/h to m/s.
pub fn kmh_to_mps(speed_kmh: f64) -> f64 {
    speed_kmh / 3.6
}

/// m/s to km/h.
pub fn mps_to_kmh(speed_mps: f64) -> f64 {
    speed_mps * 3.6
}

/// J to kWh.
pub fn j_to_kwh(energy_j: f64) -> f64 {
    energy_j / 3.6e6
}

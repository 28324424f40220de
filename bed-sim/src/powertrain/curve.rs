//! Piecewise-linear tables and the peak power of a torque curve.

use crate::units::rpm_to_rad_s;

/// Number of speed intervals sampled to find the peak power of a curve.
const PEAK_POWER_SAMPLES: usize = 20_000;

/// A piecewise-linear table `y(x)` with strictly increasing `x` (validated
/// by the configuration), held constant beyond both ends.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Table {
    x: Vec<f64>,
    y: Vec<f64>,
}

impl Table {
    /// A table of `y` over `x`.
    pub(crate) fn new(x: Vec<f64>, y: Vec<f64>) -> Self {
        Self { x, y }
    }

    /// A table of values versus speed, the speeds given in rpm and stored in
    /// rad/s.
    pub(crate) fn from_rpm(speeds_rpm: &[f64], values: &[f64]) -> Self {
        Self {
            x: speeds_rpm.iter().copied().map(rpm_to_rad_s).collect(),
            y: values.to_vec(),
        }
    }

    /// Linear interpolation at `x`; the end values beyond the ends (and the
    /// first value for a NaN argument, so the result is always finite).
    pub(crate) fn eval(&self, x: f64) -> f64 {
        let (Some(&first_x), Some(&last_x)) = (self.x.first(), self.x.last()) else {
            return 0.0;
        };
        if x.is_nan() || x <= first_x {
            return self.y[0];
        }
        if x >= last_x {
            return self.y[self.y.len() - 1];
        }
        let upper = self.x.partition_point(|&point| point <= x);
        let (x0, x1) = (self.x[upper - 1], self.x[upper]);
        let (y0, y1) = (self.y[upper - 1], self.y[upper]);
        y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    }
}

/// A map `z(x, y)` on a grid with strictly increasing axes (validated by
/// the configuration): bilinear inside, held at the edges.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Map {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<Vec<f64>>,
}

impl Map {
    /// A map with rows `z[i]` at `x[i]`, each with one value per `y`.
    pub(crate) fn new(x: Vec<f64>, y: Vec<f64>, z: Vec<Vec<f64>>) -> Self {
        Self { x, y, z }
    }

    /// Bilinear interpolation at `(x, y)`, held at the edges (NaN counts as
    /// the first point).
    pub(crate) fn eval(&self, x: f64, y: f64) -> f64 {
        let (i, u) = cell(&self.x, x);
        let (j, v) = cell(&self.y, y);
        let (i1, j1) = ((i + 1).min(self.x.len() - 1), (j + 1).min(self.y.len() - 1));
        let low = self.z[i][j] + (self.z[i][j1] - self.z[i][j]) * v;
        let high = self.z[i1][j] + (self.z[i1][j1] - self.z[i1][j]) * v;
        low + (high - low) * u
    }
}

/// The cell of `value` on `axis` and the fraction within it, 0..1.
fn cell(axis: &[f64], value: f64) -> (usize, f64) {
    let last = axis.len() - 1;
    if value.is_nan() || value <= axis[0] {
        return (0, 0.0);
    }
    if value >= axis[last] {
        return (last, 0.0);
    }
    let upper = axis.partition_point(|&point| point <= value);
    let (x0, x1) = (axis[upper - 1], axis[upper]);
    (upper - 1, (value - x0) / (x1 - x0))
}

/// The maximum of `torque_nm(ω)·ω` over `0..=max_speed_rad_s`, sampled on a
/// fine uniform grid (20 000 intervals; the error on piecewise-linear curves
/// is far below 0.01 %).
pub(crate) fn peak_power_w(torque_nm: impl Fn(f64) -> f64, max_speed_rad_s: f64) -> f64 {
    (0..=PEAK_POWER_SAMPLES)
        .map(|sample| {
            let speed = max_speed_rad_s * sample as f64 / PEAK_POWER_SAMPLES as f64;
            torque_nm(speed) * speed
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> Table {
        Table {
            x: vec![1.0, 2.0, 4.0],
            y: vec![10.0, 20.0, 0.0],
        }
    }

    #[test]
    fn interpolates_and_holds_the_ends() {
        let table = table();
        assert_eq!(table.eval(0.0), 10.0);
        assert_eq!(table.eval(1.5), 15.0);
        assert_eq!(table.eval(3.0), 10.0);
        assert_eq!(table.eval(4.0), 0.0);
        assert_eq!(table.eval(100.0), 0.0);
        assert_eq!(table.eval(f64::NAN), 10.0);
    }

    #[test]
    fn map_is_bilinear_and_held_at_the_edges() {
        let map = Map::new(
            vec![0.0, 10.0],
            vec![0.0, 1.0, 2.0],
            vec![vec![0.0, 1.0, 2.0], vec![10.0, 11.0, 14.0]],
        );
        assert_eq!(map.eval(5.0, 0.5), 5.5);
        assert_eq!(map.eval(10.0, 1.5), 12.5);
        assert_eq!(map.eval(20.0, 5.0), 14.0);
        assert_eq!(map.eval(f64::NAN, -1.0), 0.0);
        assert_eq!(map.eval(2.5, 2.0), 5.0);
    }

    #[test]
    fn peak_power_finds_the_maximum_inside_a_segment() {
        // P = 10·ω² on [1, 2] and ω·(40 − 10·ω) on [2, 4]: 40 W at ω = 2.
        let table = table();
        let peak = peak_power_w(|speed| table.eval(speed), 4.0);
        assert!((peak - 40.0).abs() < 1e-9, "{peak}");
        // A falling line y = 4 − ω has its power maximum ω = 2 inside.
        let peak = peak_power_w(|speed| 4.0 - speed, 4.0);
        assert!((peak - 4.0).abs() < 1e-6, "{peak}");
    }
}

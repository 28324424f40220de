//! Vehicle schedules: target speed and road gradient at any test time.
//!
//! One type, [`Schedule`], answers both; the sources differ only in how they build it:
//! - [`official`]: the gtr No. 4 Annex 1(b) WHVC table (speed plus gradient coefficients);
//! - [`trace`]: any plain speed trace (`time_s,speed_kmh[,gradient_percent]`);
//! - [`minicycle`]: the report's basic Minicycle method, which computes a gradient pattern for a
//!   speed trace so that its work matches the reference WHTC.

pub mod minicycle;
pub mod official;
pub mod trace;

use crate::units::kmh_to_mps;

/// Minicycle boundaries of the WHVC, s (report Table 5.1).
pub const MINICYCLE_BOUNDARIES_S: [f64; 13] = [
    1.0, 48.0, 139.0, 218.0, 243.0, 282.0, 306.0, 347.0, 653.0, 740.0, 900.0, 1176.0, 1800.0,
];

/// Target of the schedule at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Target vehicle speed, m/s.
    pub speed_mps: f64,
    /// Slope of the target speed, m/s².
    pub acceleration_mps2: f64,
    /// Road gradient, per cent (positive uphill).
    pub gradient_percent: f64,
}

/// A problem with a schedule's data; the message names the line or second and the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ScheduleError(pub String);

impl ScheduleError {
    /// A problem described by `msg`.
    pub fn new(msg: impl Into<String>) -> Self {
        Self(msg.into())
    }
}

/// Target speed and gradient over test time, linearly interpolated between knots.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    name: String,
    time_s: Vec<f64>,
    speed_mps: Vec<f64>,
    gradient_percent: Vec<f64>,
}

impl Schedule {
    /// Builds a schedule from knots; times strictly increasing, speeds finite and >= 0,
    /// gradients finite, at least two knots.
    pub fn new(
        name: impl Into<String>,
        time_s: Vec<f64>,
        speed_mps: Vec<f64>,
        gradient_percent: Vec<f64>,
    ) -> Result<Self, ScheduleError> {
        if time_s.len() < 2 {
            return Err(ScheduleError::new("a schedule needs at least two points"));
        }
        if speed_mps.len() != time_s.len() || gradient_percent.len() != time_s.len() {
            return Err(ScheduleError::new(
                "time, speed and gradient columns differ in length",
            ));
        }
        for (i, &t) in time_s.iter().enumerate() {
            if !t.is_finite() || t < 0.0 {
                return Err(ScheduleError::new(format!(
                    "time {t} s at point {i} must be finite and >= 0"
                )));
            }
            if i > 0 && t <= time_s[i - 1] {
                return Err(ScheduleError::new(format!(
                    "time must increase: {t} s at point {i} follows {} s",
                    time_s[i - 1]
                )));
            }
            if !speed_mps[i].is_finite() || speed_mps[i] < 0.0 {
                return Err(ScheduleError::new(format!(
                    "speed {} m/s at t = {t} s must be finite and >= 0",
                    speed_mps[i]
                )));
            }
            if !gradient_percent[i].is_finite() {
                return Err(ScheduleError::new(format!(
                    "gradient at t = {t} s must be finite"
                )));
            }
        }
        Ok(Self {
            name: name.into(),
            time_s,
            speed_mps,
            gradient_percent,
        })
    }

    /// Builds a schedule from speeds in km/h at 1 Hz starting at `start_time_s`.
    pub fn from_1hz_kmh(
        name: impl Into<String>,
        start_time_s: f64,
        speed_kmh: &[f64],
        gradient_percent: Vec<f64>,
    ) -> Result<Self, ScheduleError> {
        let time_s = (0..speed_kmh.len())
            .map(|i| start_time_s + i as f64)
            .collect();
        Self::new(
            name,
            time_s,
            speed_kmh.iter().map(|&v| kmh_to_mps(v)).collect(),
            gradient_percent,
        )
    }

    /// The schedule's name (e.g. `C-WTVC (Minicycle gradients, 200 kW)`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// First test time, s.
    pub fn start_time_s(&self) -> f64 {
        self.time_s[0]
    }

    /// Last test time, s.
    pub fn end_time_s(&self) -> f64 {
        self.time_s[self.time_s.len() - 1]
    }

    /// Length, s.
    pub fn duration_s(&self) -> f64 {
        self.end_time_s() - self.start_time_s()
    }

    /// The knots: (time s, speed m/s, gradient %).
    pub fn points(&self) -> impl Iterator<Item = (f64, f64, f64)> + '_ {
        (0..self.time_s.len())
            .map(|i| (self.time_s[i], self.speed_mps[i], self.gradient_percent[i]))
    }

    /// Index of the segment [i, i+1] that holds `time_s` (clamped to the ends).
    fn segment(&self, time_s: f64) -> usize {
        let last = self.time_s.len() - 2;
        match self.time_s.partition_point(|&t| t <= time_s) {
            0 => 0,
            n => (n - 1).min(last),
        }
    }

    /// Target at `time_s`; before the start and after the end the end values hold with zero
    /// acceleration.
    pub fn target(&self, time_s: f64) -> Target {
        if time_s <= self.start_time_s() || time_s >= self.end_time_s() {
            let i = if time_s <= self.start_time_s() {
                0
            } else {
                self.time_s.len() - 1
            };
            return Target {
                speed_mps: self.speed_mps[i],
                acceleration_mps2: 0.0,
                gradient_percent: self.gradient_percent[i],
            };
        }
        let i = self.segment(time_s);
        let (t0, t1) = (self.time_s[i], self.time_s[i + 1]);
        let f = (time_s - t0) / (t1 - t0);
        let lerp = |v: &[f64]| v[i] + (v[i + 1] - v[i]) * f;
        Target {
            speed_mps: lerp(&self.speed_mps),
            acceleration_mps2: (self.speed_mps[i + 1] - self.speed_mps[i]) / (t1 - t0),
            gradient_percent: lerp(&self.gradient_percent),
        }
    }

    /// Lowest and highest target speed over [t0, t1], m/s (the interpolant's extremes lie at
    /// the ends or at knots).
    pub fn speed_range_mps(&self, t0: f64, t1: f64) -> (f64, f64) {
        let (a, b) = (self.target(t0).speed_mps, self.target(t1).speed_mps);
        let (mut lo, mut hi) = (a.min(b), a.max(b));
        let first = self.time_s.partition_point(|&t| t <= t0);
        for i in first..self.time_s.len() {
            if self.time_s[i] >= t1 {
                break;
            }
            lo = lo.min(self.speed_mps[i]);
            hi = hi.max(self.speed_mps[i]);
        }
        (lo, hi)
    }

    /// Distance of the target trace, m (exact for the piecewise-linear speed).
    pub fn distance_m(&self) -> f64 {
        self.time_s
            .windows(2)
            .zip(self.speed_mps.windows(2))
            .map(|(t, v)| 0.5 * (v[0] + v[1]) * (t[1] - t[0]))
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> Schedule {
        Schedule::new(
            "t",
            vec![0.0, 1.0, 3.0],
            vec![0.0, 2.0, 2.0],
            vec![1.0, -1.0, 3.0],
        )
        .unwrap()
    }

    #[test]
    fn interpolates_speed_and_gradient() {
        let s = sample();
        let t = s.target(0.5);
        assert_eq!(
            (t.speed_mps, t.acceleration_mps2, t.gradient_percent),
            (1.0, 2.0, 0.0)
        );
        let t = s.target(2.0);
        assert_eq!(
            (t.speed_mps, t.acceleration_mps2, t.gradient_percent),
            (2.0, 0.0, 1.0)
        );
        assert_eq!(s.target(1.0).speed_mps, 2.0);
        assert_eq!(s.target(-1.0).speed_mps, 0.0);
        assert_eq!(s.target(9.0).gradient_percent, 3.0);
        assert_eq!(s.target(9.0).acceleration_mps2, 0.0);
        assert_eq!(s.distance_m(), 1.0 + 4.0);
    }

    #[test]
    fn refuses_bad_knots() {
        let e = Schedule::new("t", vec![0.0, 0.0], vec![0.0, 1.0], vec![0.0, 0.0]).unwrap_err();
        assert!(e.0.contains("time must increase"), "{e}");
        let e = Schedule::new("t", vec![0.0, 1.0], vec![0.0, -1.0], vec![0.0, 0.0]).unwrap_err();
        assert!(e.0.contains(">= 0"), "{e}");
        let e =
            Schedule::new("t", vec![0.0, 1.0], vec![0.0, f64::NAN], vec![0.0, 0.0]).unwrap_err();
        assert!(e.0.contains("finite"), "{e}");
    }

    proptest! {
        #[test]
        fn interpolation_stays_between_neighbouring_knots(
            speeds in proptest::collection::vec(0.0f64..40.0, 2..50),
            frac in 0.0f64..1.0,
        ) {
            let n = speeds.len();
            let s = Schedule::new("p", (0..n).map(|i| i as f64).collect(), speeds.clone(), vec![0.0; n]).unwrap();
            let t = frac * (n - 1) as f64;
            let i = (t.floor() as usize).min(n - 2);
            let v = s.target(t).speed_mps;
            let (lo, hi) = (speeds[i].min(speeds[i + 1]), speeds[i].max(speeds[i + 1]));
            prop_assert!(v >= lo - 1e-12 && v <= hi + 1e-12);
            let (rlo, rhi) = s.speed_range_mps(t - 1.0, t + 1.0);
            prop_assert!(rlo <= v + 1e-12 && v <= rhi + 1e-12);
            // Exact at the knots.
            prop_assert_eq!(s.target(i as f64).speed_mps, speeds[i]);
        }
    }
}

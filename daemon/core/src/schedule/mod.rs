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

/// Shortest stretch of steady cruise, s ([`Schedule::steady_cruise`]).
pub const CRUISE_MIN_S: f64 = 10.0;

/// Largest span of the target over 10 s at steady cruise, m/s: 0.05 m/s² × 10 s.
pub const CRUISE_RANGE_MPS: f64 = 0.5;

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

/// A problem with a schedule's data (its points, its CSV table, the official WHVC table, the
/// reference WHTC, a pedal trace, the Minicycle method) or with its name; the message names the
/// file, line or second and the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// Fewer than two points.
    #[error("a schedule needs at least two points")]
    TooFewPoints,
    /// The time, speed and gradient columns differ in length.
    #[error("time, speed and gradient columns differ in length")]
    Lengths,
    /// A point's time is not finite or negative.
    #[error("time {t} s at point {point} must be finite and >= 0")]
    Time {
        /// The point, from 0.
        point: usize,
        /// Its time, s.
        t: f64,
    },
    /// A point's time does not follow the previous one's.
    #[error("time must increase: {t} s at point {point} follows {previous} s")]
    TimeOrder {
        /// The point, from 0.
        point: usize,
        /// Its time, s.
        t: f64,
        /// The previous point's time, s.
        previous: f64,
    },
    /// A point's speed is not finite or negative.
    #[error("speed {speed_mps} m/s at t = {t} s must be finite and >= 0")]
    Speed {
        /// The point's time, s.
        t: f64,
        /// Its speed, m/s.
        speed_mps: f64,
    },
    /// A point's gradient is not finite.
    #[error("gradient at t = {t} s must be finite")]
    Gradient {
        /// The point's time, s.
        t: f64,
    },
    /// The CSV header line does not read.
    #[error("{file}: cannot read the header line: {reason}")]
    Header {
        /// The table's name.
        file: String,
        /// The CSV reader's error.
        reason: String,
    },
    /// A CSV record does not read.
    #[error("{file}: {reason}")]
    Csv {
        /// The table's name.
        file: String,
        /// The CSV reader's error.
        reason: String,
    },
    /// The table has a header and no row.
    #[error("{file}: no data rows")]
    NoRows {
        /// The table's name.
        file: String,
    },
    /// A column the table needs is not in its header.
    #[error("{file}: missing column `{column}` (the header has: {header})")]
    MissingColumn {
        /// The table's name.
        file: String,
        /// The column.
        column: String,
        /// The header's columns, comma-separated.
        header: String,
    },
    /// A cell that must have a number is empty.
    #[error("{file} line {line}: `{column}` is empty")]
    EmptyCell {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The column.
        column: String,
    },
    /// A cell is not a finite number.
    #[error("{file} line {line}: `{column}` = `{cell}` is not a finite number")]
    NotANumber {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The column.
        column: String,
        /// The cell's text.
        cell: String,
    },
    /// A trace's time is negative.
    #[error("{file} line {line}: time_s = {t} is negative")]
    NegativeTime {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The time, s.
        t: f64,
    },
    /// A trace's time does not follow the previous row's.
    #[error("{file} line {line}: time_s = {t} does not increase (previous {previous})")]
    TraceTimeOrder {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The time, s.
        t: f64,
        /// The previous row's time, s.
        previous: f64,
    },
    /// A trace's or the official table's speed is negative.
    #[error("{file} line {line}: speed_kmh = {speed_kmh} is negative")]
    NegativeSpeed {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The speed, km/h.
        speed_kmh: f64,
    },
    /// The official table ends after a day.
    #[error("{file} line {line}: time_s = {first} with {rows} rows ends after {max_s} s", max_s = official::MAX_TABLE_S)]
    TableTooLong {
        /// The table's name.
        file: String,
        /// The first row's line.
        line: usize,
        /// The first row's time, s.
        first: f64,
        /// The rows.
        rows: usize,
    },
    /// The official table's first second is not whole or negative.
    #[error("{file} line {line}: time_s = {first} must be a whole second >= 0")]
    FirstSecond {
        /// The table's name.
        file: String,
        /// The first row's line.
        line: usize,
        /// The first row's time, s.
        first: f64,
    },
    /// The official table skips or repeats a second.
    #[error(
        "{file} line {line}: time_s = {t}, expected {want} (the table has one row per second)"
    )]
    NotConsecutive {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The row's time, s.
        t: f64,
        /// The second expected, s.
        want: f64,
    },
    /// The official table's first row has no gradient coefficients.
    #[error("{file} line {line}: the first row must carry the gradient coefficients a0, a1, a2")]
    FirstCoefficients {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
    },
    /// A row of the official table has some of the coefficients, not all.
    #[error("{file} line {line}: a0, a1, a2 must be given together or all left blank")]
    PartialCoefficients {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
    },
    /// The official table lacks seconds of the WHVC.
    #[error("{file}: not a complete WHVC table: it has seconds {first_s}-{last_s} and lacks seconds {missing}. A complete table has \
             speed and gradient coefficients for every second up to {end_s} s; the official table is \
             published in {source_doc}. Install it as configs/cycles/whvc.csv (columns time_s,speed_kmh,a0,a1,a2).",
             end_s = official::WHVC_END_S, source_doc = official::OFFICIAL_SOURCE)]
    IncompleteWhvc {
        /// The table's name.
        file: String,
        /// Its first second.
        first_s: u32,
        /// Its last second.
        last_s: u32,
        /// The ranges of seconds it lacks (`0-9 and 1701-1800`).
        missing: String,
    },
    /// The reference WHTC's time is not a whole second from 1.
    #[error("{file} line {line}: time_s = {t} must be a whole second >= 1")]
    ReferenceSecond {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The time, s.
        t: f64,
    },
    /// The reference WHTC's time does not increase.
    #[error("{file} line {line}: time_s = {t} does not increase")]
    ReferenceOrder {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// The time, s.
        t: f64,
    },
    /// The reference WHTC does not begin at 1 s.
    #[error("{file}: the table must start at t = 1 s")]
    ReferenceStart {
        /// The table's name.
        file: String,
    },
    /// A pedal trace's time does not increase.
    #[error("{file} line {line}: time_s does not increase")]
    PedalTimeOrder {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
    },
    /// A pedal is outside 0..1.
    #[error("{file} line {line}: {pedal} = {value} is outside 0..1")]
    Pedal {
        /// The table's name.
        file: String,
        /// The line.
        line: usize,
        /// `accelerator` or `brake`.
        pedal: &'static str,
        /// Its value.
        value: f64,
    },
    /// The trace ends after the reference WHTC (the Minicycle method).
    #[error("the trace ends at {end_s} s, after the reference WHTC ({reference_end_s} s): the Minicycle method needs reference work for every second")]
    BeyondReference {
        /// The trace's last whole second.
        end_s: usize,
        /// The reference's last second.
        reference_end_s: usize,
    },
    /// The Minicycle options break their rule.
    #[error("minicycle options: max_gradient_percent must be in 0-30 and min_section_s >= 1")]
    MinicycleOptions,
    /// The trace is shorter than one second (the Minicycle method).
    #[error("the trace is shorter than one second")]
    TooShort,
    /// The rated power has no generic vehicle (the Minicycle method's gradients).
    #[error(transparent)]
    RatedPower(#[from] crate::vehicle::RatedPowerError),
    /// The schedule file could not be read (its reader's message).
    #[error("schedule file: {reason}")]
    File {
        /// Why it could not be read.
        reason: String,
    },
    /// `whvc` is named and the official table is not installed.
    #[error("the official WHVC table is not installed: put it at {install_path} or name it with {env} \
             (columns time_s,speed_kmh,a0,a1,a2; published in {source_doc})", source_doc = official::OFFICIAL_SOURCE)]
    WhvcNotInstalled {
        /// Where the table is looked for.
        install_path: &'static str,
        /// The environment variable that names it.
        env: &'static str,
    },
    /// `whvc-931-1800` is named for a test.
    #[error("whvc-931-1800 is only part of the WHVC (seconds 931-1800) and cannot be driven as a test; use it with `ptbd cycle`")]
    PartOfWhvc,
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
            return Err(ScheduleError::TooFewPoints);
        }
        if speed_mps.len() != time_s.len() || gradient_percent.len() != time_s.len() {
            return Err(ScheduleError::Lengths);
        }
        for (i, &t) in time_s.iter().enumerate() {
            if !t.is_finite() || t < 0.0 {
                return Err(ScheduleError::Time { point: i, t });
            }
            if i > 0 && t <= time_s[i - 1] {
                return Err(ScheduleError::TimeOrder {
                    point: i,
                    t,
                    previous: time_s[i - 1],
                });
            }
            if !speed_mps[i].is_finite() || speed_mps[i] < 0.0 {
                return Err(ScheduleError::Speed {
                    t,
                    speed_mps: speed_mps[i],
                });
            }
            if !gradient_percent[i].is_finite() {
                return Err(ScheduleError::Gradient { t });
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

    /// Mean target speed over [t0, t1] (t0 < t1), m/s: the exact integral of the
    /// piecewise-linear speed (the trapezoids between the ends and the knots inside) over the
    /// window's length.
    pub fn mean_speed_mps(&self, t0: f64, t1: f64) -> f64 {
        let first = self.time_s.partition_point(|&t| t <= t0);
        let inside = self.time_s[first..]
            .iter()
            .zip(&self.speed_mps[first..])
            .take_while(|(&t, _)| t < t1)
            .map(|(&t, &v)| (t, v));
        let mut last = (t0, self.target(t0).speed_mps);
        let mut area = 0.0;
        for (t, v) in inside.chain([(t1, self.target(t1).speed_mps)]) {
            area += 0.5 * (last.1 + v) * (t - last.0);
            last = (t, v);
        }
        area / (t1 - t0)
    }

    /// The stretches of steady cruise, [start, end] in s: at least [`CRUISE_MIN_S`] on the 1 s
    /// grid from the start where the target, above 1 m/s, spans at most
    /// [`CRUISE_RANGE_MPS`] over [t − 5 s, t + 5 s] (a mean acceleration below 0.05 m/s²
    /// across any part of the window). Where the driver should hold the pedal (report ch.
    /// 10.2); [`crate::driver::PedalActivity`] counts its activity there.
    pub fn steady_cruise(&self) -> Vec<(f64, f64)> {
        let start = self.start_time_s();
        let steps = self.duration_s().floor() as usize;
        let at_cruise = |k: usize| {
            let t = start + k as f64;
            let (lo, hi) = self.speed_range_mps(t - 5.0, t + 5.0);
            lo > 1.0 && hi - lo <= CRUISE_RANGE_MPS
        };
        let mut stretches = Vec::new();
        let mut first = None;
        for k in 0..=steps + 1 {
            match (first, k <= steps && at_cruise(k)) {
                (None, true) => first = Some(k),
                (Some(a), false) => {
                    if (k - 1 - a) as f64 >= CRUISE_MIN_S {
                        stretches.push((start + a as f64, start + (k - 1) as f64));
                    }
                    first = None;
                }
                _ => {}
            }
        }
        stretches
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

    #[test]
    fn steady_cruise_is_10_s_or_more_within_half_a_metre_per_second() {
        // Standing 0..20 s, up to 20 m/s by 40 s, 20 m/s ± 0.1 (jitter) to 100 s, down.
        let speed: Vec<f64> = (0..=130)
            .map(|t| match t {
                0..=20 => 0.0,
                21..=40 => (t - 20) as f64,
                41..=100 => 20.0 + if t % 2 == 0 { 0.1 } else { -0.1 },
                _ => (20.0 - (t - 100) as f64).max(0.0),
            })
            .collect();
        let s = Schedule::new(
            "c",
            (0..=130).map(f64::from).collect(),
            speed,
            vec![0.0; 131],
        )
        .unwrap();
        // From 5 s after the ramp's end to 5 s before the fall: 45..95 s (a standstill is no
        // cruise).
        assert_eq!(s.steady_cruise(), vec![(45.0, 95.0)]);
        // Too short a stretch is none.
        let short = Schedule::new(
            "s",
            vec![0.0, 10.0, 28.0, 40.0],
            vec![0.0, 20.0, 20.0, 0.0],
            vec![0.0; 4],
        )
        .unwrap();
        assert_eq!(short.steady_cruise(), vec![]);
    }

    #[test]
    fn the_mean_speed_is_the_integral_over_the_window() {
        // 0 -> 2 m/s over 1 s, then 2 m/s to 3 s.
        let s = sample();
        assert!((s.mean_speed_mps(0.0, 3.0) - s.distance_m() / 3.0).abs() < 1e-12);
        // 0.5..1.5 s: 0.5·(1 + 2)·0.5 + 2·0.5 = 1.75 m over 1 s.
        assert!((s.mean_speed_mps(0.5, 1.5) - 1.75).abs() < 1e-12);
        // Within one segment: the mid-point speed; outside the schedule: the end values.
        assert!((s.mean_speed_mps(0.25, 0.75) - 1.0).abs() < 1e-12);
        assert!((s.mean_speed_mps(3.0, 5.0) - 2.0).abs() < 1e-12);
        assert!((s.mean_speed_mps(-2.0, 0.0)).abs() < 1e-12);
    }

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
        assert_eq!(
            e,
            ScheduleError::TimeOrder {
                point: 1,
                t: 0.0,
                previous: 0.0
            }
        );
        assert_eq!(
            e.to_string(),
            "time must increase: 0 s at point 1 follows 0 s"
        );
        let e = Schedule::new("t", vec![0.0, 1.0], vec![0.0, -1.0], vec![0.0, 0.0]).unwrap_err();
        assert_eq!(
            e,
            ScheduleError::Speed {
                t: 1.0,
                speed_mps: -1.0
            }
        );
        assert_eq!(
            e.to_string(),
            "speed -1 m/s at t = 1 s must be finite and >= 0"
        );
        let e =
            Schedule::new("t", vec![0.0, 1.0], vec![0.0, f64::NAN], vec![0.0, 0.0]).unwrap_err();
        assert!(
            matches!(e, ScheduleError::Speed { t, .. } if t == 1.0),
            "{e:?}"
        );
        assert!(e.to_string().contains("finite"), "{e}");
        let e = Schedule::new("t", vec![0.0], vec![0.0], vec![0.0]).unwrap_err();
        assert_eq!(e, ScheduleError::TooFewPoints);
        let e = Schedule::new("t", vec![0.0, 1.0], vec![0.0], vec![0.0, 0.0]).unwrap_err();
        assert_eq!(e, ScheduleError::Lengths);
        let e = Schedule::new("t", vec![-1.0, 1.0], vec![0.0, 0.0], vec![0.0, 0.0]).unwrap_err();
        assert_eq!(e, ScheduleError::Time { point: 0, t: -1.0 });
        let e = Schedule::new(
            "t",
            vec![0.0, 1.0],
            vec![0.0, 0.0],
            vec![0.0, f64::INFINITY],
        )
        .unwrap_err();
        assert_eq!(e, ScheduleError::Gradient { t: 1.0 });
        assert_eq!(e.to_string(), "gradient at t = 1 s must be finite");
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

//! The reference WHTC of report ch. 5.1 / Appendix A: normalised crankshaft power per second,
//! de-normalised with the rated power of the system under test.

use crate::schedule::trace::Table;
use crate::schedule::ScheduleError;

/// Efficiency of gearbox and final drive of a conventional vehicle, applied twice to bring the
/// crankshaft reference to the wheel hub (report ch. 5.1; eq. 10 divides by its square).
pub const REFERENCE_EFFICIENCY: f64 = 0.95;

/// The reference shipped with ptbd (`configs/cycles/reference_whtc_power.csv`).
pub const EMBEDDED_CSV: &str = include_str!("../../../configs/cycles/reference_whtc_power.csv");

/// Normalised reference power; sample `i` (1-based second) belongs to the interval [i-1, i] s.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceWhtc {
    /// Index 0 is t = 0 (no interval ends there; 0).
    normalized_power: Vec<f64>,
}

impl ReferenceWhtc {
    /// The embedded reference of report Appendix A.
    pub fn embedded() -> Self {
        Self::parse(EMBEDDED_CSV, "reference_whtc_power.csv")
            .expect("embedded reference WHTC is valid")
    }

    /// Parses `time_s,normalized_power` rows for whole seconds from 1 up; seconds missing between
    /// two rows (the report's table lacks 282, 326, 370 and 414) are interpolated linearly.
    pub fn parse(text: &str, source: &str) -> Result<Self, ScheduleError> {
        let table = Table::parse(text, source)?;
        let time_s = table.required("time_s")?;
        let power = table.required("normalized_power")?;
        let mut normalized_power = vec![0.0];
        let mut last: Option<(f64, f64)> = None;
        for (i, (&t, &p)) in time_s.iter().zip(&power).enumerate() {
            if t.fract() != 0.0 || t < 1.0 {
                return Err(ScheduleError::ReferenceSecond {
                    file: source.to_owned(),
                    line: table.line(i),
                    t,
                });
            }
            let expected = last.map_or(1.0, |(lt, _)| lt + 1.0);
            if t < expected {
                return Err(ScheduleError::ReferenceOrder {
                    file: source.to_owned(),
                    line: table.line(i),
                    t,
                });
            }
            if t > expected {
                let Some((lt, lp)) = last else {
                    return Err(ScheduleError::ReferenceStart {
                        file: source.to_owned(),
                    });
                };
                for k in 1..(t - lt) as usize {
                    let f = k as f64 / (t - lt);
                    normalized_power.push(lp + (p - lp) * f);
                }
            }
            normalized_power.push(p);
            last = Some((t, p));
        }
        Ok(Self { normalized_power })
    }

    /// Last second with a value.
    pub fn end_s(&self) -> usize {
        self.normalized_power.len() - 1
    }

    /// Normalised power of the interval ending at second `i` (0 outside the table).
    pub fn normalized(&self, i: usize) -> f64 {
        self.normalized_power.get(i).copied().unwrap_or(0.0)
    }

    /// Positive reference work at the crankshaft over [t0, t1] s, J (de-normalised with the rated
    /// power; whole seconds).
    pub fn positive_work_j(&self, rated_power_kw: f64, t0_s: usize, t1_s: usize) -> f64 {
        ((t0_s + 1)..=t1_s)
            .map(|i| self.normalized(i).max(0.0))
            .sum::<f64>()
            * rated_power_kw
            * 1e3
    }

    /// Positive reference work brought to the wheel hub (x 0.95², report ch. 5.1), J.
    pub fn positive_wheel_hub_work_j(&self, rated_power_kw: f64, t0_s: usize, t1_s: usize) -> f64 {
        self.positive_work_j(rated_power_kw, t0_s, t1_s)
            * REFERENCE_EFFICIENCY
            * REFERENCE_EFFICIENCY
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_reference_fills_the_four_missing_seconds() {
        let r = ReferenceWhtc::embedded();
        assert_eq!(r.end_s(), 1800);
        for s in [282, 326, 370, 414] {
            let mid = 0.5 * (r.normalized(s - 1) + r.normalized(s + 1));
            assert!((r.normalized(s) - mid).abs() < 1e-12, "second {s}");
        }
    }

    #[test]
    fn work_is_the_sum_of_positive_samples() {
        let r =
            ReferenceWhtc::parse("time_s,normalized_power\n1,0.5\n2,-0.2\n4,0.1\n", "r").unwrap();
        assert!((r.normalized(3) + 0.05).abs() < 1e-15);
        assert_eq!(r.positive_work_j(100.0, 0, 4), (0.5 + 0.1) * 100e3);
        assert_eq!(r.positive_work_j(100.0, 1, 2), 0.0);
    }
}

//! Evaluation of a run (spec sections 5, 6, 8): wheel-hub work and system work, the speed
//! tolerance envelope with the full-accelerator exception, and linear regressions.
//! Everything accumulates online, one sample at a time, so a run needs no stored trace.

use serde::{Deserialize, Serialize};

use crate::reference::REFERENCE_EFFICIENCY;
use crate::schedule::Schedule;
use crate::units::kmh_to_mps;

/// System work from positive wheel-hub work (eq. 10), J.
pub fn system_work_j(wheel_hub_positive_j: f64) -> f64 {
    // eq. 10
    wheel_hub_positive_j / (REFERENCE_EFFICIENCY * REFERENCE_EFFICIENCY)
}

/// Online least-squares fit y = slope·x + intercept with R² (Welford-style updates, stable
/// over millions of samples).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Regression {
    n: u64,
    mean_x: f64,
    mean_y: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
}

/// Result of a [`Regression`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegressionResult {
    /// Slope of y over x.
    pub slope: f64,
    /// Intercept, in the unit of y.
    pub intercept: f64,
    /// Coefficient of determination.
    pub r2: f64,
    /// Standard error of estimate of y on x, in the unit of y:
    /// √(Σ(y − intercept − slope·x)² / (n − 2)) (gtr No. 4's SEE; 0 for two samples, which
    /// lie on their line).
    pub see: f64,
    /// Number of samples.
    pub samples: u64,
}

impl Regression {
    /// Adds a sample (x = reference, y = actual).
    pub fn add(&mut self, x: f64, y: f64) {
        self.n += 1;
        let n = self.n as f64;
        let dx = x - self.mean_x;
        let dy = y - self.mean_y;
        self.mean_x += dx / n;
        self.mean_y += dy / n;
        self.sxx += dx * (x - self.mean_x);
        self.syy += dy * (y - self.mean_y);
        self.sxy += dx * (y - self.mean_y);
    }

    /// The fit; `None` with fewer than two samples or a constant reference.
    pub fn result(&self) -> Option<RegressionResult> {
        if self.n < 2 || self.sxx <= 0.0 {
            return None;
        }
        let slope = self.sxy / self.sxx;
        let r2 = if self.syy > 0.0 {
            self.sxy * self.sxy / (self.sxx * self.syy)
        } else {
            1.0
        };
        // The residual sum of squares, syy − sxy²/sxx (not below 0 by rounding).
        let residual = (self.syy - self.sxy * slope).max(0.0);
        let see = if self.n > 2 {
            (residual / (self.n - 2) as f64).sqrt()
        } else {
            0.0
        };
        Some(RegressionResult {
            slope,
            intercept: self.mean_y - slope * self.mean_x,
            r2,
            see,
            samples: self.n,
        })
    }
}

/// Default smallest speed R² of a valid test: the figure of the report's Table 9.1, where it
/// is a limit of HiLS *model verification* (simulated against measured chassis-dyno speed,
/// Kokujikan No. 281, report ch. 9.2), not of the powertrain test. The report gives the
/// powertrain test one speed rule, the ±2 km/h band with the full-accelerator exception
/// for the certification (report 5.6.1; the exception: 2.4.2, 5.6.2, 7.3); ptbd judges R² as
/// well, an assumption
/// (docs/procedures.md, "Validity"), taken by default over the samples the exception does not
/// excuse (as the regulation omits gear-shift periods from its regressions, report 2.4.1).
pub const DEFAULT_MIN_SPEED_R2: f64 = 0.97;

/// Which samples the speed regression that decides validity is taken over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum R2Samples {
    /// Every sample but those excused at full accelerator (below the band with the
    /// accelerator fully pressed): a vehicle that cannot reach the target is judged where it
    /// can follow.
    #[default]
    NotExcused,
    /// Every sample of the run.
    All,
}

/// The speed tolerance of a valid test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Tolerance {
    /// Speed band either side of the target, km/h.
    pub speed_kmh: f64,
    /// Time band either side, s: the envelope is the target's range over t ± this.
    pub time_s: f64,
    /// Accelerator position from which a deviation below the band is excused (the
    /// full-accelerator exception, report 2.4.2).
    pub full_accelerator: f64,
    /// Smallest speed R² of a valid test (0: R² is not judged); see [`DEFAULT_MIN_SPEED_R2`].
    pub min_speed_r2: f64,
    /// The samples the judged R² is taken over.
    pub speed_r2_samples: R2Samples,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            speed_kmh: 2.0,
            time_s: 1.0,
            full_accelerator: 0.99,
            min_speed_r2: DEFAULT_MIN_SPEED_R2,
            speed_r2_samples: R2Samples::NotExcused,
        }
    }
}

impl Tolerance {
    /// Checks the parameters; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), crate::Invalid> {
        use crate::Invalid;
        if !(self.speed_kmh.is_finite() && self.speed_kmh > 0.0) {
            return Err(Invalid::new(
                "tolerance.speed_kmh",
                self.speed_kmh,
                "must be > 0",
            ));
        }
        if !(self.time_s.is_finite() && self.time_s >= 0.0) {
            return Err(Invalid::new(
                "tolerance.time_s",
                self.time_s,
                "must be >= 0",
            ));
        }
        if !(0.0..=1.0).contains(&self.full_accelerator) {
            return Err(Invalid::new(
                "tolerance.full_accelerator",
                self.full_accelerator,
                "must be in 0..1",
            ));
        }
        if !(0.0..=1.0).contains(&self.min_speed_r2) {
            return Err(Invalid::new(
                "tolerance.min_speed_r2",
                self.min_speed_r2,
                "must be in 0..1 (0: not judged)",
            ));
        }
        Ok(())
    }

    /// The envelope at `time_s`, m/s.
    pub fn envelope_mps(&self, schedule: &Schedule, time_s: f64) -> (f64, f64) {
        let (lo, hi) = schedule.speed_range_mps(time_s - self.time_s, time_s + self.time_s);
        let band = kmh_to_mps(self.speed_kmh);
        (lo - band, hi + band)
    }
}

/// One stretch of time outside the envelope.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// Start, s.
    pub start_s: f64,
    /// End, s.
    pub end_s: f64,
    /// Largest distance outside the envelope, km/h.
    pub max_excess_kmh: f64,
}

/// Where a sample lies relative to the envelope.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnvelopeState {
    /// Inside.
    Inside,
    /// Below at full accelerator: excused.
    Excused,
    /// Outside: a violation.
    Outside,
}

/// Everything the evaluation accumulates over a run.
#[derive(Debug, Clone, Default)]
pub struct Evaluation {
    tolerance: Tolerance,
    positive_j: f64,
    negative_j: f64,
    speed: Regression,
    speed_not_excused: Regression,
    max_deviation_mps: f64,
    max_deviation_not_excused_mps: f64,
    violations: Vec<Violation>,
    open: Option<Violation>,
    excused_s: f64,
    samples: u64,
}

impl Evaluation {
    /// A fresh evaluation with the given tolerance.
    pub fn new(tolerance: Tolerance) -> Self {
        Self {
            tolerance,
            ..Self::default()
        }
    }

    /// Adds one step: its wheel-hub work, and at the step's end time the actual speed and the
    /// accelerator held during the step.
    pub fn record(
        &mut self,
        schedule: &Schedule,
        time_s: f64,
        dt_s: f64,
        speed_mps: f64,
        accelerator: f64,
        wheel_work_j: f64,
    ) -> EnvelopeState {
        if wheel_work_j > 0.0 {
            self.positive_j += wheel_work_j;
        } else {
            self.negative_j += wheel_work_j;
        }
        self.samples += 1;
        let target = schedule.target(time_s).speed_mps;
        let deviation_mps = (speed_mps - target).abs();
        self.speed.add(target, speed_mps);
        self.max_deviation_mps = self.max_deviation_mps.max(deviation_mps);
        let (lo, hi) = self.tolerance.envelope_mps(schedule, time_s);
        let excess_mps = (lo - speed_mps).max(speed_mps - hi);
        let state = if excess_mps <= 0.0 {
            EnvelopeState::Inside
        } else if speed_mps < lo && accelerator >= self.tolerance.full_accelerator {
            EnvelopeState::Excused
        } else {
            EnvelopeState::Outside
        };
        if state != EnvelopeState::Excused {
            self.speed_not_excused.add(target, speed_mps);
            self.max_deviation_not_excused_mps =
                self.max_deviation_not_excused_mps.max(deviation_mps);
        }
        match state {
            EnvelopeState::Outside => {
                let excess_kmh = excess_mps * 3.6;
                let v = self.open.get_or_insert(Violation {
                    start_s: time_s - dt_s,
                    end_s: time_s,
                    max_excess_kmh: 0.0,
                });
                v.end_s = time_s;
                v.max_excess_kmh = v.max_excess_kmh.max(excess_kmh);
            }
            _ => {
                if state == EnvelopeState::Excused {
                    self.excused_s += dt_s;
                }
                if let Some(v) = self.open.take() {
                    self.violations.push(v);
                }
            }
        }
        state
    }

    /// Positive wheel-hub work, J.
    pub fn wheel_hub_positive_j(&self) -> f64 {
        self.positive_j
    }

    /// Negative wheel-hub work (<= 0), J.
    pub fn wheel_hub_negative_j(&self) -> f64 {
        self.negative_j
    }

    /// System work (eq. 10), J.
    pub fn system_work_j(&self) -> f64 {
        system_work_j(self.positive_j)
    }

    /// Speed regression actual vs target.
    pub fn speed_regression(&self) -> Option<RegressionResult> {
        self.speed.result()
    }

    /// Speed regression actual vs target over the samples not excused at full accelerator.
    pub fn speed_regression_not_excused(&self) -> Option<RegressionResult> {
        self.speed_not_excused.result()
    }

    /// The R² that decides validity, over the samples the tolerance names (0 without a fit).
    pub fn judged_speed_r2(&self) -> f64 {
        match self.tolerance.speed_r2_samples {
            R2Samples::NotExcused => self.speed_regression_not_excused(),
            R2Samples::All => self.speed_regression(),
        }
        .map_or(0.0, |f| f.r2)
    }

    /// The tolerance the run is judged against.
    pub fn tolerance(&self) -> &Tolerance {
        &self.tolerance
    }

    /// Largest |actual − target| speed at equal time, m/s.
    pub fn max_deviation_mps(&self) -> f64 {
        self.max_deviation_mps
    }

    /// Largest |actual − target| speed at equal time over the samples not excused, m/s.
    pub fn max_deviation_not_excused_mps(&self) -> f64 {
        self.max_deviation_not_excused_mps
    }

    /// Stretches outside the envelope (closed and open).
    pub fn violations(&self) -> Vec<Violation> {
        self.violations.iter().copied().chain(self.open).collect()
    }

    /// Time below the envelope at full accelerator (excused), s.
    pub fn excused_s(&self) -> f64 {
        self.excused_s
    }

    /// Samples recorded.
    pub fn samples(&self) -> u64 {
        self.samples
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regression_of_an_exact_line() {
        let mut r = Regression::default();
        for i in 0..100 {
            let x = i as f64;
            r.add(x, 2.0 * x + 3.0);
        }
        let f = r.result().unwrap();
        assert!(
            (f.slope - 2.0).abs() < 1e-12
                && (f.intercept - 3.0).abs() < 1e-10
                && (f.r2 - 1.0).abs() < 1e-12
                && f.see < 1e-6
        );
    }

    #[test]
    fn regression_r2_of_noisy_data_matches_the_closed_form() {
        // y = x + (-1)^i: R² = sxy² / (sxx·syy) computed directly.
        let xs: Vec<f64> = (0..50).map(|i| i as f64).collect();
        let ys: Vec<f64> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| x + if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let mut r = Regression::default();
        xs.iter().zip(&ys).for_each(|(&x, &y)| r.add(x, y));
        let n = xs.len() as f64;
        let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
        let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
        let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
        let syy: f64 = ys.iter().map(|y| (y - my).powi(2)).sum();
        let f = r.result().unwrap();
        assert!((f.r2 - sxy * sxy / (sxx * syy)).abs() < 1e-12);
        assert!((f.slope - sxy / sxx).abs() < 1e-12);
        // SEE from the residuals themselves.
        let intercept = my - f.slope * mx;
        let sse: f64 = xs
            .iter()
            .zip(&ys)
            .map(|(x, y)| (y - intercept - f.slope * x).powi(2))
            .sum();
        assert!((f.see - (sse / (n - 2.0)).sqrt()).abs() < 1e-12);
        // Alternating ±1 about y = x: the residuals are nearly ±1, SEE ≈ √(50/48).
        assert!((f.see - (50.0f64 / 48.0).sqrt()).abs() < 0.01, "{}", f.see);
    }

    #[test]
    fn envelope_uses_the_time_band_and_full_accelerator_exception() {
        // Target ramps 0 -> 10 m/s over 10 s.
        let s = Schedule::new(
            "r",
            vec![0.0, 10.0, 20.0],
            vec![0.0, 10.0, 10.0],
            vec![0.0; 3],
        )
        .unwrap();
        let tol = Tolerance::default();
        let (lo, hi) = tol.envelope_mps(&s, 5.0);
        let band = 2.0 / 3.6;
        assert!((lo - (4.0 - band)).abs() < 1e-12 && (hi - (6.0 + band)).abs() < 1e-12);
        let mut e = Evaluation::new(tol);
        assert_eq!(
            e.record(&s, 5.0, 0.1, 4.0 - band + 1e-9, 0.5, 0.0),
            EnvelopeState::Inside
        );
        assert_eq!(
            e.record(&s, 5.1, 0.1, 3.0, 1.0, 0.0),
            EnvelopeState::Excused
        );
        assert_eq!(
            e.record(&s, 5.2, 0.1, 3.0, 0.5, 0.0),
            EnvelopeState::Outside
        );
        assert_eq!(
            e.record(&s, 5.3, 0.1, 9.0, 0.0, 0.0),
            EnvelopeState::Outside
        );
        assert_eq!(e.record(&s, 5.4, 0.1, 5.4, 0.0, 0.0), EnvelopeState::Inside);
        let v = e.violations();
        assert_eq!(v.len(), 1);
        assert!((v[0].start_s - 5.1).abs() < 1e-12 && (v[0].end_s - 5.3).abs() < 1e-12);
        assert!((e.excused_s() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn the_judged_r2_leaves_out_the_excused_samples() {
        // Target 0 -> 20 m/s over 20 s; the vehicle follows exactly but for 10..15 s, where it
        // stays at 10 m/s at full accelerator (excused: below the band, pedal fully pressed).
        let s = Schedule::new("r", vec![0.0, 20.0], vec![0.0, 20.0], vec![0.0; 2]).unwrap();
        let run = |tol: Tolerance| {
            let mut e = Evaluation::new(tol);
            for k in 1..=200 {
                let t = k as f64 * 0.1;
                let limited = (10.0..15.0).contains(&t);
                let (v, acc) = if limited { (10.0, 1.0) } else { (t, 0.5) };
                e.record(&s, t, 0.1, v, acc, 0.0);
            }
            e
        };
        let e = run(Tolerance::default());
        assert!(e.violations().is_empty(), "{:?}", e.violations());
        // Below the band once t − 1 s − 2 km/h passes 10 m/s, 1.56 s after 10 s (on a ramp
        // of 1 m/s² that is also the largest deviation before): excused from then to 15 s.
        let band_s = 1.0 + 2.0 / 3.6;
        assert!(
            (e.excused_s() - (5.0 - band_s)).abs() < 0.1 + 1e-9,
            "{}",
            e.excused_s()
        );
        // Over the samples not excused the line is nearly exact; over all it is not.
        let all = e.speed_regression().unwrap();
        let not_excused = e.speed_regression_not_excused().unwrap();
        assert!(
            not_excused.r2 > 0.995 && all.r2 < not_excused.r2,
            "{all:?} {not_excused:?}"
        );
        assert_eq!(
            not_excused.samples + (e.excused_s() / 0.1).round() as u64,
            200
        );
        assert_eq!(e.judged_speed_r2(), not_excused.r2);
        assert!((e.max_deviation_mps() - 4.9).abs() < 1e-9);
        assert!(e.max_deviation_not_excused_mps() < band_s + 0.1);
        let e = run(Tolerance {
            speed_r2_samples: R2Samples::All,
            ..Tolerance::default()
        });
        assert_eq!(e.judged_speed_r2(), all.r2);
    }

    #[test]
    fn work_split_and_system_work() {
        let s = Schedule::new("r", vec![0.0, 1.0], vec![0.0, 0.0], vec![0.0; 2]).unwrap();
        let mut e = Evaluation::new(Tolerance::default());
        e.record(&s, 0.1, 0.1, 0.0, 0.0, 100.0);
        e.record(&s, 0.2, 0.1, 0.0, 0.0, -40.0);
        assert_eq!(
            (e.wheel_hub_positive_j(), e.wheel_hub_negative_j()),
            (100.0, -40.0)
        );
        assert!((e.system_work_j() - 100.0 / 0.9025).abs() < 1e-12);
    }
}

//! Proof of hybrid powertrain family membership (report ch. 8, spec section 8): the engine
//! torque of the member's duty cycle against the parent's, each normalised by its own engine's
//! maximum torque, by linear regression (member = y, parent = x), judged against the regression
//! tolerances of gtr No. 4 for torque ("In case the linear regression analysis meets the
//! tolerances as specified in gtr No.4 [3], only the parent needs to be certified", report
//! ch. 8).
//!
//! Alignment and shift handling are those of the run comparison ([`crate::comparison`], report
//! Table 9.1 / 9.2): both runs on the cycle's test time (`bed_time_s` of the telemetry), the
//! parent interpolated linearly onto each member sample inside the parent's time span (member
//! samples outside it are left out, so runs of different lengths or rates compare over their
//! common span at the member's rate), and the gear-shift periods of either run, widened by a
//! margin, excluded from the regression only. The work sums count every sample.
//!
//! Pure: telemetry in, numbers out.

use ptb_protocol::PowertrainTelemetry;
use serde::{Deserialize, Serialize};

use crate::comparison::{component_work, pairs, Signal, DEFAULT_SHIFT_MARGIN_S};
use crate::evaluation::Regression;

/// The regression tolerances of the family check, on torques normalised by the maximum torque.
///
/// Defaults: the regression line tolerances for torque of the gtr No. 4 (WHDC) test cycle
/// validation (gtr No. 4 paragraph 7.8.7, the same table in UN Regulation No. 49): slope
/// 0.83–1.03, intercept ±20 N·m or ±2 % of the maximum torque whichever is greater, R² at
/// least 0.850, standard error of estimate at most 10 % of the maximum torque.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Tolerances {
    /// Smallest slope.
    pub slope_min: f64,
    /// Largest slope.
    pub slope_max: f64,
    /// Largest magnitude of the intercept, as a fraction of the member's maximum torque …
    pub intercept_max: f64,
    /// … or this torque of the member's engine, N·m, whichever is greater.
    pub intercept_max_nm: f64,
    /// Smallest coefficient of determination.
    pub r2_min: f64,
    /// Largest standard error of estimate, as a fraction of the member's maximum torque.
    pub see_max: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            slope_min: 0.83,
            slope_max: 1.03,
            intercept_max: 0.02,
            intercept_max_nm: 20.0,
            r2_min: 0.85,
            see_max: 0.10,
        }
    }
}

/// How the family check is done (`ptbd family --config`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FamilyConfig {
    /// Time excluded from the regression before and after each gear shift, s.
    pub shift_margin_s: f64,
    /// The pass/fail limits.
    pub tolerances: Tolerances,
}

impl Default for FamilyConfig {
    fn default() -> Self {
        Self {
            shift_margin_s: DEFAULT_SHIFT_MARGIN_S,
            tolerances: Tolerances::default(),
        }
    }
}

impl FamilyConfig {
    /// Every rule the configuration breaks, each naming its field.
    pub fn errors(&self) -> Vec<String> {
        let t = &self.tolerances;
        let mut errors = Vec::new();
        let mut check = |ok: bool, message: String| {
            if !ok {
                errors.push(message);
            }
        };
        check(
            (0.0..=10.0).contains(&self.shift_margin_s),
            format!("shift_margin_s = {} must be in 0-10 s", self.shift_margin_s),
        );
        check(
            t.slope_min.is_finite() && t.slope_max.is_finite() && t.slope_min < t.slope_max,
            format!(
                "tolerances.slope_min = {} must be finite and below tolerances.slope_max = {}",
                t.slope_min, t.slope_max
            ),
        );
        for (name, value, top) in [
            ("intercept_max", t.intercept_max, 1.0),
            ("r2_min", t.r2_min, 1.0),
            ("see_max", t.see_max, 1.0),
            ("intercept_max_nm", t.intercept_max_nm, 1e5),
        ] {
            check(
                (0.0..=top).contains(&value),
                format!("tolerances.{name} = {value} must be in 0-{top}"),
            );
        }
        errors
    }
}

/// One engine's duty cycle: its telemetry (in time order, `bed_time_s` the cycle's test time)
/// and its maximum torque.
#[derive(Debug, Clone, Copy)]
pub struct DutyCycle<'a> {
    /// The run's telemetry.
    pub telemetry: &'a [PowertrainTelemetry],
    /// The engine's maximum torque, N·m (the normalisation).
    pub max_torque_nm: f64,
}

/// One criterion: `min <= value <= max`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Criterion {
    /// `slope`, `intercept`, `r2` or `see`.
    pub name: String,
    /// The regression's value (intercept and SEE in units of the member's maximum torque).
    pub value: f64,
    /// Lower limit, if any.
    pub min: Option<f64>,
    /// Upper limit, if any.
    pub max: Option<f64>,
    /// Whether the value is within the limits.
    pub pass: bool,
}

impl Criterion {
    fn new(name: &str, value: f64, min: Option<f64>, max: Option<f64>) -> Self {
        Self {
            name: name.into(),
            value,
            min,
            max,
            pass: min.is_none_or(|m| value >= m) && max.is_none_or(|m| value <= m),
        }
    }
}

/// The family check's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FamilyResult {
    /// Time excluded before and after each shift, s.
    pub shift_margin_s: f64,
    /// Member samples inside the parent's time span.
    pub samples: u64,
    /// Of those, samples excluded as gear-shift periods (of either run, ± the margin).
    pub excluded_points: u64,
    /// Of the others, samples where either run reports no engine torque.
    pub without_engine_points: u64,
    /// Points in the regression.
    pub points: u64,
    /// Slope of member over parent normalised torque.
    pub slope: f64,
    /// Intercept, in units of the member's maximum torque.
    pub intercept: f64,
    /// Coefficient of determination.
    pub r2: f64,
    /// Standard error of estimate, in units of the member's maximum torque.
    pub see: f64,
    /// Each criterion with its limits.
    pub criteria: Vec<Criterion>,
    /// Positive engine work, member / parent (every sample, shifts included).
    pub engine_positive_work_ratio: Option<f64>,
    /// Whether every criterion passes: the member belongs to the parent's family.
    pub pass: bool,
}

/// One point of the scatter plot: normalised engine torques at a member sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Test time, s.
    pub time_s: f64,
    /// Parent's torque / its maximum torque (interpolated to the member's time).
    pub parent: f64,
    /// Member's torque / its maximum torque.
    pub member: f64,
    /// In a gear-shift period: not in the regression.
    pub excluded: bool,
}

/// Why no family check could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FamilyError {
    /// A maximum torque that cannot normalise.
    #[error("the {0}'s maximum engine torque {1} N·m must be finite and positive")]
    MaxTorque(&'static str, f64),
    /// Too few points, or a constant parent torque.
    #[error(
        "no regression: {points} points with engine torque outside gear shifts (of {samples} \
         member samples in the parent's time span); both runs need engine torque over a \
         common part of the cycle, and the parent's must vary"
    )]
    NoRegression {
        /// Member samples in the parent's span.
        samples: u64,
        /// Points that would have entered the regression.
        points: u64,
    },
}

/// The family check of `member` against `parent`, with every point for the plot.
pub fn check(
    parent: DutyCycle<'_>,
    member: DutyCycle<'_>,
    config: &FamilyConfig,
) -> Result<(FamilyResult, Vec<Point>), FamilyError> {
    for (who, d) in [("parent", parent), ("member", member)] {
        if !(d.max_torque_nm.is_finite() && d.max_torque_nm > 0.0) {
            return Err(FamilyError::MaxTorque(who, d.max_torque_nm));
        }
    }
    let torque = Signal::EngineTorqueNm;
    let mut fit = Regression::default();
    let mut points = Vec::new();
    let (mut samples, mut excluded_points, mut without_engine_points) = (0u64, 0u64, 0u64);
    for pair in pairs(member.telemetry, parent.telemetry, config.shift_margin_s) {
        samples += 1;
        let (Some(x), Some(y)) = (pair.reference(torque), torque.value(pair.actual)) else {
            if pair.excluded {
                excluded_points += 1;
            } else {
                without_engine_points += 1;
            }
            continue;
        };
        let point = Point {
            time_s: pair.actual.bed_time_s,
            parent: x / parent.max_torque_nm,
            member: y / member.max_torque_nm,
            excluded: pair.excluded,
        };
        if pair.excluded {
            excluded_points += 1;
        } else {
            fit.add(point.parent, point.member);
        }
        points.push(point);
    }
    let n = samples - excluded_points - without_engine_points;
    let f = fit
        .result()
        .filter(|f| f.samples > 2)
        .ok_or(FamilyError::NoRegression { samples, points: n })?;
    let t = &config.tolerances;
    let intercept_limit = t
        .intercept_max
        .max(t.intercept_max_nm / member.max_torque_nm);
    let criteria = vec![
        Criterion::new("slope", f.slope, Some(t.slope_min), Some(t.slope_max)),
        Criterion::new(
            "intercept",
            f.intercept,
            Some(-intercept_limit),
            Some(intercept_limit),
        ),
        Criterion::new("r2", f.r2, Some(t.r2_min), None),
        Criterion::new("see", f.see, None, Some(t.see_max)),
    ];
    let positive = |run| component_work(run).engine.map(|w| w.positive_j);
    let engine_positive_work_ratio = positive(member.telemetry)
        .zip(positive(parent.telemetry))
        .filter(|&(_, p)| p > 0.0)
        .map(|(m, p)| m / p);
    let result = FamilyResult {
        shift_margin_s: config.shift_margin_s,
        samples,
        excluded_points,
        without_engine_points,
        points: f.samples,
        slope: f.slope,
        intercept: f.intercept,
        r2: f.r2,
        see: f.see,
        pass: criteria.iter().all(|c| c.pass),
        criteria,
        engine_positive_work_ratio,
    };
    Ok((result, points))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ptb_protocol::present;

    /// An engine's telemetry at 100 Hz for `seconds`: torque `torque_nm(t)` at 150 rad/s.
    fn run(
        seconds: f64,
        torque_nm: impl Fn(f64) -> f64,
        shifting: impl Fn(f64) -> bool,
    ) -> Vec<PowertrainTelemetry> {
        (0..=(seconds * 100.0).round() as usize)
            .map(|i| {
                let t = i as f64 / 100.0;
                PowertrainTelemetry {
                    header: ptb_protocol::Header::new(i as u64, 0),
                    bed_time_s: t,
                    present: present::ENGINE,
                    storage_soc: 0.0,
                    storage_energy_j: 0.0,
                    storage_voltage_v: 0.0,
                    storage_current_a: 0.0,
                    engine_speed_rad_s: 150.0,
                    engine_torque_nm: torque_nm(t),
                    emachine_speed_rad_s: 0.0,
                    emachine_torque_nm: 0.0,
                    gear: 3,
                    shifting: shifting(t),
                    run_id: 0,
                }
            })
            .collect()
    }

    fn wave(t: f64) -> f64 {
        400.0 + 300.0 * (0.3 * t).sin()
    }

    fn criterion<'a>(r: &'a FamilyResult, name: &str) -> &'a Criterion {
        r.criteria.iter().find(|c| c.name == name).unwrap()
    }

    #[test]
    fn a_run_against_itself_passes_exactly() {
        let r = run(60.0, wave, |_| false);
        let cycle = DutyCycle {
            telemetry: &r,
            max_torque_nm: 960.0,
        };
        let (f, points) = check(cycle, cycle, &FamilyConfig::default()).unwrap();
        assert!((f.slope - 1.0).abs() < 1e-12, "{f:?}");
        assert!(f.intercept.abs() < 1e-12 && (f.r2 - 1.0).abs() < 1e-12 && f.see < 1e-6);
        assert_eq!((f.samples, f.points, f.excluded_points), (6001, 6001, 0));
        assert_eq!(points.len(), 6001);
        assert_eq!(f.engine_positive_work_ratio, Some(1.0));
        assert!(f.pass && f.criteria.iter().all(|c| c.pass));
    }

    #[test]
    fn each_engine_is_normalised_by_its_own_maximum() {
        // The member's engine has 3/4 of the parent's maximum torque and runs the same cycle at
        // 3/4 of the torque: the normalised cycles are identical.
        let parent = run(60.0, wave, |_| false);
        let member = run(60.0, |t| 0.75 * wave(t), |_| false);
        let (f, _) = check(
            DutyCycle {
                telemetry: &parent,
                max_torque_nm: 1200.0,
            },
            DutyCycle {
                telemetry: &member,
                max_torque_nm: 900.0,
            },
            &FamilyConfig::default(),
        )
        .unwrap();
        assert!(
            (f.slope - 1.0).abs() < 1e-12 && f.intercept.abs() < 1e-12,
            "{f:?}"
        );
        assert!((f.engine_positive_work_ratio.unwrap() - 0.75).abs() < 1e-12);
        // Normalised by the same maximum instead, the slope is 0.75: below 0.83.
        let (g, _) = check(
            DutyCycle {
                telemetry: &parent,
                max_torque_nm: 1200.0,
            },
            DutyCycle {
                telemetry: &member,
                max_torque_nm: 1200.0,
            },
            &FamilyConfig::default(),
        )
        .unwrap();
        assert!((g.slope - 0.75).abs() < 1e-12);
        assert!(!criterion(&g, "slope").pass && !g.pass);
    }

    #[test]
    fn the_criteria_use_the_gtr4_limits() {
        // Member = 0.9·parent + 0.03·T_max: slope passes, the intercept of 0.03 does not (the
        // limit is max(0.02, 20 N·m / 960 N·m) = 0.0208).
        let parent = run(60.0, wave, |_| false);
        let member = run(60.0, |t| 0.9 * wave(t) + 0.03 * 960.0, |_| false);
        let cycle = |telemetry| DutyCycle {
            telemetry,
            max_torque_nm: 960.0,
        };
        let (f, _) = check(cycle(&parent), cycle(&member), &FamilyConfig::default()).unwrap();
        assert!((f.slope - 0.9).abs() < 1e-12 && (f.intercept - 0.03).abs() < 1e-12);
        let intercept = criterion(&f, "intercept");
        assert!((intercept.max.unwrap() - 20.0 / 960.0).abs() < 1e-15);
        assert!(!intercept.pass && criterion(&f, "slope").pass && !f.pass);
        // A larger engine: 2 % of 2000 N·m is 40 N·m, more than 20 N·m.
        let big = |telemetry| DutyCycle {
            telemetry,
            max_torque_nm: 2000.0,
        };
        let (g, _) = check(big(&parent), big(&member), &FamilyConfig::default()).unwrap();
        assert_eq!(criterion(&g, "intercept").max, Some(0.02));
        // Noise: SEE is the residual spread. A ±0.2·T_max square wave (uncorrelated with the
        // parent) gives SEE ≈ 0.2 > 0.10 and R² well below 0.85.
        let noisy = run(
            60.0,
            |t| {
                wave(t)
                    + if (t * 100.0).round() as i64 % 2 == 0 {
                        192.0
                    } else {
                        -192.0
                    }
            },
            |_| false,
        );
        let (h, _) = check(cycle(&parent), cycle(&noisy), &FamilyConfig::default()).unwrap();
        assert!((h.see - 0.2).abs() < 0.002, "{h:?}");
        assert!(!criterion(&h, "see").pass && !criterion(&h, "r2").pass);
    }

    #[test]
    fn shifts_are_excluded_and_counted() {
        // A 0.5 s shift every 4 s in the member (2.00 ..= 2.49 s of each period: 50 samples),
        // with the torque interrupted: 15 shifts in 60 s.
        let shifting = |t: f64| t % 4.0 >= 2.0 && t % 4.0 < 2.495;
        let parent = run(60.0, wave, |_| false);
        let member = run(
            60.0,
            |t| if shifting(t) { -80.0 } else { wave(t) },
            shifting,
        );
        let cycle = |telemetry| DutyCycle {
            telemetry,
            max_torque_nm: 960.0,
        };
        let config = |margin_s| FamilyConfig {
            shift_margin_s: margin_s,
            ..FamilyConfig::default()
        };
        let (f, points) = check(cycle(&parent), cycle(&member), &config(0.0)).unwrap();
        assert_eq!(f.excluded_points, 15 * 50);
        assert_eq!(f.points, 6001 - 15 * 50);
        assert_eq!(points.iter().filter(|p| p.excluded).count(), 15 * 50);
        assert!((f.r2 - 1.0).abs() < 1e-12 && f.pass, "{f:?}");
        // A margin of 0.505 s widens each window to 1.495 ..= 2.995 s: 150 samples (1.50 ..=
        // 2.99 s; the extra 5 ms keeps the window's ends off the sample times).
        let (g, _) = check(cycle(&parent), cycle(&member), &config(0.505)).unwrap();
        assert_eq!(g.excluded_points, 15 * 150);
        // Without the shift flags the interruptions spoil the fit.
        let unflagged: Vec<_> = member
            .iter()
            .map(|t| PowertrainTelemetry {
                shifting: false,
                ..*t
            })
            .collect();
        let (h, _) = check(cycle(&parent), cycle(&unflagged), &config(0.0)).unwrap();
        assert_eq!(h.excluded_points, 0);
        assert!(h.r2 < 0.85 && !h.pass, "{h:?}");
    }

    #[test]
    fn runs_of_other_lengths_and_rates_compare_over_their_common_span() {
        // The parent at 100 Hz for 60 s, the member at 50 Hz for 90 s: the member's samples
        // up to 60 s (3001 of them) are compared, the parent interpolated to their times.
        let parent = run(60.0, wave, |_| false);
        let member: Vec<_> = run(90.0, wave, |_| false).into_iter().step_by(2).collect();
        let cycle = |telemetry| DutyCycle {
            telemetry,
            max_torque_nm: 960.0,
        };
        let (f, _) = check(cycle(&parent), cycle(&member), &FamilyConfig::default()).unwrap();
        assert_eq!((f.samples, f.points), (3001, 3001));
        assert!((f.slope - 1.0).abs() < 1e-12 && (f.r2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_inputs_are_refused_with_the_reason() {
        let r = run(10.0, wave, |_| false);
        let cycle = |max_torque_nm| DutyCycle {
            telemetry: &r,
            max_torque_nm,
        };
        let e = check(cycle(960.0), cycle(f64::NAN), &FamilyConfig::default()).unwrap_err();
        assert!(
            e.to_string().contains("member's maximum engine torque NaN"),
            "{e}"
        );
        assert!(check(cycle(0.0), cycle(960.0), &FamilyConfig::default()).is_err());
        // No engine in the member (a serial hybrid's telemetry without the engine flag).
        let no_engine: Vec<_> = r
            .iter()
            .map(|t| PowertrainTelemetry { present: 0, ..*t })
            .collect();
        let e = check(
            cycle(960.0),
            DutyCycle {
                telemetry: &no_engine,
                max_torque_nm: 960.0,
            },
            &FamilyConfig::default(),
        )
        .unwrap_err();
        assert_eq!(
            e,
            FamilyError::NoRegression {
                samples: 1001,
                points: 0
            }
        );
        let bad = FamilyConfig {
            shift_margin_s: -1.0,
            tolerances: Tolerances {
                slope_min: 1.1,
                r2_min: 2.0,
                ..Tolerances::default()
            },
        };
        let errors = bad.errors();
        assert_eq!(errors.len(), 3, "{errors:?}");
        assert!(errors[0].starts_with("shift_margin_s"));
        assert!(errors[1].starts_with("tolerances.slope_min"));
        assert!(errors[2].starts_with("tolerances.r2_min"));
        assert!(FamilyConfig::default().errors().is_empty());
    }
}

//! Powertrain signals of a run, on their own and against a reference run (spec section 8,
//! report Table 9.1): the work of each component from the bed's telemetry, and the linear
//! regressions of actual vs reference engine torque and power, e-machine torque and power and
//! storage power. Gear-shift periods (of either run, widened by a margin either side, report
//! Table 9.2) are excluded from the regressions only, never from the work sums (report 9.1).
//!
//! The reference is another run of the same schedule — a parent powertrain for a family
//! member (report ch. 8), a HiLS or chassis-dyno run, the hot start after the cold start —
//! sampled at its own times; it is interpolated linearly onto the actual run's samples.
//! Pure: telemetry in, numbers out.

use ptb_protocol::{present, PowertrainTelemetry};
use serde::{Deserialize, Serialize};

use crate::evaluation::{Regression, RegressionResult};

/// Smallest R² of a torque or power regression (report Table 9.1).
pub const MIN_COMPONENT_R2: f64 = 0.88;
/// Smallest ratio of actual to reference positive engine work (report Table 9.1).
pub const MIN_ENGINE_WORK_RATIO: f64 = 0.97;
/// Default time excluded before and after each gear shift, s (report Table 9.2).
pub const DEFAULT_SHIFT_MARGIN_S: f64 = 1.0;

/// Positive and negative work of one component over a run, J.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Work {
    /// Work delivered (motoring, discharging), J.
    pub positive_j: f64,
    /// Work absorbed (generating, charging, dragged), J (<= 0).
    pub negative_j: f64,
}

impl Work {
    fn add(&mut self, power_w: f64, dt_s: f64) {
        let e = power_w * dt_s;
        if e >= 0.0 {
            self.positive_j += e;
        } else {
            self.negative_j += e;
        }
    }
}

/// The work of each component the telemetry reports, over the whole run (shifts included).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ComponentWork {
    /// Telemetry samples used.
    pub samples: u64,
    /// Time spent shifting, s.
    pub shifting_s: f64,
    /// Combustion engine at its crankshaft (torque × speed).
    pub engine: Option<Work>,
    /// Electric machine at its shaft (positive motoring).
    pub emachine: Option<Work>,
    /// Storage at its terminals (voltage × current, positive discharging).
    pub storage: Option<Work>,
}

/// One powertrain signal compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Signal {
    /// Engine torque, N·m.
    EngineTorqueNm,
    /// Engine power, W.
    EnginePowerW,
    /// E-machine torque, N·m.
    EmachineTorqueNm,
    /// E-machine power, W.
    EmachinePowerW,
    /// Storage terminal power, W.
    StoragePowerW,
}

impl Signal {
    const ALL: [Signal; 5] = [
        Signal::EngineTorqueNm,
        Signal::EnginePowerW,
        Signal::EmachineTorqueNm,
        Signal::EmachinePowerW,
        Signal::StoragePowerW,
    ];

    /// The signal's name (as in `report.json`).
    pub fn name(self) -> &'static str {
        match self {
            Signal::EngineTorqueNm => "engine_torque_nm",
            Signal::EnginePowerW => "engine_power_w",
            Signal::EmachineTorqueNm => "emachine_torque_nm",
            Signal::EmachinePowerW => "emachine_power_w",
            Signal::StoragePowerW => "storage_power_w",
        }
    }

    /// The signal's value in a telemetry message, if the message carries it.
    pub fn value(self, t: &PowertrainTelemetry) -> Option<f64> {
        let has = |flag| t.present & flag != 0;
        match self {
            Signal::EngineTorqueNm => has(present::ENGINE).then_some(t.engine_torque_nm),
            Signal::EnginePowerW => {
                has(present::ENGINE).then_some(t.engine_torque_nm * t.engine_speed_rad_s)
            }
            Signal::EmachineTorqueNm => has(present::EMACHINE).then_some(t.emachine_torque_nm),
            Signal::EmachinePowerW => {
                has(present::EMACHINE).then_some(t.emachine_torque_nm * t.emachine_speed_rad_s)
            }
            Signal::StoragePowerW => {
                has(present::STORAGE).then_some(t.storage_voltage_v * t.storage_current_a)
            }
        }
    }
}

/// One regression of actual vs reference with its limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SignalRegression {
    /// The signal.
    pub signal: Signal,
    /// Fit of actual (y) over reference (x).
    pub fit: RegressionResult,
    /// R² limit (report Table 9.1).
    pub min_r2: f64,
    /// Whether R² meets the limit.
    pub pass: bool,
}

/// The comparison of a run with its reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Time excluded before and after each shift, s.
    pub shift_margin_s: f64,
    /// Actual samples inside the reference's time span.
    pub samples: u64,
    /// Of those, samples excluded from the regressions as gear-shift periods.
    pub excluded_samples: u64,
    /// The regressions, for every signal both runs carry.
    pub regressions: Vec<SignalRegression>,
    /// Positive engine work, actual / reference (over all samples, shifts included).
    pub engine_positive_work_ratio: Option<f64>,
    /// Whether every regression and the work ratio meet their limits.
    pub pass: bool,
}

/// Length of each sample's interval, s: the time since the previous sample (the first
/// sample takes the second's interval).
fn intervals_s(run: &[PowertrainTelemetry]) -> impl Iterator<Item = f64> + '_ {
    let first = match run {
        [a, b, ..] => b.bed_time_s - a.bed_time_s,
        _ => 0.0,
    };
    std::iter::once(first).chain(run.windows(2).map(|w| w[1].bed_time_s - w[0].bed_time_s))
}

/// The work of each component over a run.
pub fn component_work(run: &[PowertrainTelemetry]) -> ComponentWork {
    let mut w = ComponentWork {
        samples: run.len() as u64,
        ..ComponentWork::default()
    };
    for (t, dt_s) in run.iter().zip(intervals_s(run)) {
        if t.shifting {
            w.shifting_s += dt_s;
        }
        for (slot, signal) in [
            (&mut w.engine, Signal::EnginePowerW),
            (&mut w.emachine, Signal::EmachinePowerW),
            (&mut w.storage, Signal::StoragePowerW),
        ] {
            if let Some(p) = signal.value(t) {
                slot.get_or_insert_with(Work::default).add(p, dt_s);
            }
        }
    }
    w
}

/// The shifting samples of both runs, each widened by `margin_s` either side, merged into
/// sorted disjoint intervals.
fn shift_windows(runs: [&[PowertrainTelemetry]; 2], margin_s: f64) -> Vec<(f64, f64)> {
    let mut windows: Vec<(f64, f64)> = runs
        .into_iter()
        .flatten()
        .filter(|t| t.shifting)
        .map(|t| (t.bed_time_s - margin_s, t.bed_time_s + margin_s))
        .collect();
    windows.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut merged: Vec<(f64, f64)> = Vec::with_capacity(windows.len());
    for (start, end) in windows {
        match merged.last_mut() {
            Some(last) if start <= last.1 => last.1 = last.1.max(end),
            _ => merged.push((start, end)),
        }
    }
    merged
}

/// The samples of `run` either side of `time_s` and the fraction of the way from the first
/// to the second (`None` outside its span); `cursor` only moves forward, for times in order.
fn neighbours<'a>(
    run: &'a [PowertrainTelemetry],
    time_s: f64,
    cursor: &mut usize,
) -> Option<(&'a PowertrainTelemetry, &'a PowertrainTelemetry, f64)> {
    while *cursor + 1 < run.len() && run[*cursor + 1].bed_time_s < time_s {
        *cursor += 1;
    }
    let a = run.get(*cursor)?;
    let b = run.get(*cursor + 1).unwrap_or(a);
    if time_s < a.bed_time_s || time_s > b.bed_time_s {
        return None;
    }
    let span = b.bed_time_s - a.bed_time_s;
    let f = if span > 0.0 {
        (time_s - a.bed_time_s) / span
    } else {
        0.0
    };
    Some((a, b, f))
}

/// One sample of the actual run with the reference at its time.
#[derive(Debug, Clone, Copy)]
pub struct Pair<'a> {
    /// The actual run's sample.
    pub actual: &'a PowertrainTelemetry,
    /// Whether the sample lies in a gear-shift period of either run (± the margin): excluded
    /// from regressions.
    pub excluded: bool,
    before: &'a PowertrainTelemetry,
    after: &'a PowertrainTelemetry,
    fraction: f64,
}

impl Pair<'_> {
    /// The reference's `signal` interpolated linearly to the actual sample's time, if the
    /// reference carries it.
    pub fn reference(&self, signal: Signal) -> Option<f64> {
        signal
            .value(self.before)
            .zip(signal.value(self.after))
            .map(|(va, vb)| va + (vb - va) * self.fraction)
    }
}

/// Every sample of `actual` (in time order) inside the time span of `reference` (in time
/// order), paired with the reference at its time; samples outside that span are left out.
pub fn pairs<'a>(
    actual: &'a [PowertrainTelemetry],
    reference: &'a [PowertrainTelemetry],
    shift_margin_s: f64,
) -> impl Iterator<Item = Pair<'a>> + 'a {
    let excluded = shift_windows([actual, reference], shift_margin_s);
    let (mut window, mut cursor) = (0usize, 0usize);
    actual.iter().filter_map(move |t| {
        let (before, after, fraction) = neighbours(reference, t.bed_time_s, &mut cursor)?;
        while window < excluded.len() && excluded[window].1 < t.bed_time_s {
            window += 1;
        }
        Some(Pair {
            actual: t,
            excluded: excluded.get(window).is_some_and(|w| w.0 <= t.bed_time_s),
            before,
            after,
            fraction,
        })
    })
}

/// Compares `actual` with `reference` (both in time order).
pub fn compare(
    actual: &[PowertrainTelemetry],
    reference: &[PowertrainTelemetry],
    shift_margin_s: f64,
) -> Comparison {
    let mut fits = [Regression::default(); Signal::ALL.len()];
    let (mut samples, mut excluded_samples) = (0u64, 0u64);
    for pair in pairs(actual, reference, shift_margin_s) {
        samples += 1;
        if pair.excluded {
            excluded_samples += 1;
            continue;
        }
        for (fit, signal) in fits.iter_mut().zip(Signal::ALL) {
            if let (Some(x), Some(y)) = (pair.reference(signal), signal.value(pair.actual)) {
                fit.add(x, y);
            }
        }
    }
    let regressions: Vec<_> = Signal::ALL
        .into_iter()
        .zip(fits)
        .filter_map(|(signal, fit)| {
            let fit = fit.result()?;
            Some(SignalRegression {
                signal,
                fit,
                min_r2: MIN_COMPONENT_R2,
                pass: fit.r2 >= MIN_COMPONENT_R2,
            })
        })
        .collect();
    let positive = |run| component_work(run).engine.map(|w| w.positive_j);
    let engine_positive_work_ratio = positive(actual)
        .zip(positive(reference))
        .filter(|&(_, r)| r > 0.0)
        .map(|(a, r)| a / r);
    let pass = regressions.iter().all(|r| r.pass)
        && engine_positive_work_ratio.is_none_or(|r| r >= MIN_ENGINE_WORK_RATIO);
    Comparison {
        shift_margin_s,
        samples,
        excluded_samples,
        regressions,
        engine_positive_work_ratio,
        pass,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A parallel hybrid's telemetry at 100 Hz: engine torque 500 + 300·sin, engine speed
    /// 150 rad/s, e-machine torque 200·cos at 150 rad/s, storage 600 V.
    fn run(seconds: f64, shifting: impl Fn(f64) -> bool) -> Vec<PowertrainTelemetry> {
        (0..=(seconds * 100.0) as usize)
            .map(|i| {
                let t = i as f64 / 100.0;
                let emachine_torque_nm = 200.0 * (0.7 * t).cos();
                PowertrainTelemetry {
                    header: ptb_protocol::Header::new(i as u64, 0),
                    bed_time_s: t,
                    present: present::ENGINE | present::EMACHINE | present::STORAGE,
                    storage_soc: 0.5,
                    storage_energy_j: 0.0,
                    storage_voltage_v: 600.0,
                    storage_current_a: emachine_torque_nm * 150.0 / 600.0,
                    engine_speed_rad_s: 150.0,
                    engine_torque_nm: 500.0 + 300.0 * (0.3 * t).sin(),
                    emachine_speed_rad_s: 150.0,
                    emachine_torque_nm,
                    gear: 3,
                    shifting: shifting(t),
                    run_id: 0,
                }
            })
            .collect()
    }

    #[test]
    fn component_work_matches_the_integrals() {
        let r = run(100.0, |_| false);
        let w = component_work(&r);
        // Engine: ∫ (500 + 300 sin 0.3t)·150 dt over 0..100 s, with the first sample
        // counted once more (the rectangle rule at 10 ms).
        let exact = 150.0 * (500.0 * 100.0 + 300.0 / 0.3 * (1.0 - (30.0f64).cos()));
        let engine = w.engine.unwrap();
        assert!(
            (engine.positive_j - exact).abs() < 1e-3 * exact,
            "{engine:?}"
        );
        assert_eq!(engine.negative_j, 0.0);
        // E-machine power and storage power are the same signal here.
        let (e, s) = (w.emachine.unwrap(), w.storage.unwrap());
        assert!((e.positive_j - s.positive_j).abs() < 1e-6 * e.positive_j);
        assert!((e.negative_j - s.negative_j).abs() < 1e-6 * e.positive_j);
        // Net e-machine energy: 200·150/0.7·sin(70).
        let net = 200.0 * 150.0 / 0.7 * (70.0f64).sin();
        assert!((e.positive_j + e.negative_j - net).abs() < 1e-3 * e.positive_j);
        assert_eq!(w.shifting_s, 0.0);
    }

    #[test]
    fn identical_runs_regress_exactly() {
        let r = run(60.0, |_| false);
        let c = compare(&r, &r, DEFAULT_SHIFT_MARGIN_S);
        assert_eq!(c.regressions.len(), 5);
        for reg in &c.regressions {
            assert!((reg.fit.slope - 1.0).abs() < 1e-12, "{reg:?}");
            assert!((reg.fit.r2 - 1.0).abs() < 1e-12, "{reg:?}");
        }
        assert_eq!(c.engine_positive_work_ratio, Some(1.0));
        assert!(c.pass);
    }

    /// Disturbs the engine torque while shifting (a torque interruption of one run only).
    fn interrupted(r: &[PowertrainTelemetry]) -> Vec<PowertrainTelemetry> {
        r.iter()
            .map(|t| PowertrainTelemetry {
                engine_torque_nm: if t.shifting {
                    -800.0
                } else {
                    t.engine_torque_nm
                },
                ..*t
            })
            .collect()
    }

    #[test]
    fn shifts_are_excluded_from_regressions_but_not_from_work() {
        // A 0.5 s shift every 4 s.
        let shifting = |t: f64| t % 4.0 >= 2.0 && t % 4.0 < 2.5;
        let reference = run(60.0, |_| false);
        let actual = interrupted(&run(60.0, shifting));
        let torque_r2 = |c: &Comparison| {
            c.regressions
                .iter()
                .find(|r| r.signal == Signal::EngineTorqueNm)
                .unwrap()
                .fit
                .r2
        };
        let with = compare(&actual, &reference, 0.0);
        assert!((torque_r2(&with) - 1.0).abs() < 1e-12, "{with:?}");
        // 15 shifts of 50 samples each (2.00 ..= 2.49 s).
        assert_eq!(with.excluded_samples, 15 * 50);
        // Without the exclusion the interruptions ruin the fit.
        let mut no_exclusion = actual.clone();
        for t in &mut no_exclusion {
            t.shifting = false;
        }
        let ruined = compare(&no_exclusion, &reference, 0.0);
        assert!(torque_r2(&ruined) < MIN_COMPONENT_R2, "{ruined:?}");
        assert!(!ruined.pass);
        // The work ratio still counts the shifts: less positive engine work.
        let ratio = with.engine_positive_work_ratio.unwrap();
        assert!(ratio < 0.97, "{ratio}");
        assert!(!with.pass, "the work ratio fails the test");
        // A margin widens every window by 1 s either side: 15 × 250 samples (± rounding).
        let wide = compare(&actual, &reference, 1.0);
        assert!((15 * 249..=15 * 251).contains(&wide.excluded_samples));
    }

    #[test]
    fn shifts_of_the_reference_are_excluded_too_and_times_are_interpolated() {
        let shifting = |t: f64| (10.0..10.3).contains(&t);
        let reference = interrupted(&run(30.0, shifting));
        // The actual run sampled at other times (every 7 ms, offset 3 ms).
        let dense = run(30.0, |_| false);
        let actual: Vec<_> = (0..4000)
            .map(|i| 0.003 + i as f64 * 0.007)
            .take_while(|&t| t <= 30.0)
            .map(|t| {
                let i = (t * 100.0) as usize;
                let (a, b) = (dense[i], dense[(i + 1).min(dense.len() - 1)]);
                let f = (t - a.bed_time_s) * 100.0;
                PowertrainTelemetry {
                    bed_time_s: t,
                    engine_torque_nm: a.engine_torque_nm
                        + f * (b.engine_torque_nm - a.engine_torque_nm),
                    ..a
                }
            })
            .collect();
        let c = compare(&actual, &reference, 0.5);
        let fit = c
            .regressions
            .iter()
            .find(|r| r.signal == Signal::EngineTorqueNm)
            .unwrap()
            .fit;
        assert!(
            (fit.r2 - 1.0).abs() < 1e-9 && (fit.slope - 1.0).abs() < 1e-6,
            "{fit:?}"
        );
        // 9.5 ..= 10.79 s excluded: about 1.3 s at 7 ms.
        assert!(
            (180..=190).contains(&c.excluded_samples),
            "{}",
            c.excluded_samples
        );
    }
}

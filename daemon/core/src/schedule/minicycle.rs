//! The report's basic Minicycle method (ch. 5.2, spec section 4): a road-gradient pattern for
//! any speed trace, so that the generic vehicle's positive wheel-hub work over every minicycle
//! equals the reference WHTC's (x 0.95², de-normalised with the rated power).
//!
//! Per minicycle one gradient G. In deceleration sections (moving, flat-road propulsion power
//! <= 0) the sign is inverted; such sections shorter than 3 s, and interruptions shorter than
//! 3 s, are ignored. Every change of the pattern ramps over 3 s: the per-second gradient is the
//! centred three-second mean of the step pattern, which reproduces the official table's ramps
//! (old + Δ/3, old + 2Δ/3, new around the change). Windows are solved one after another with
//! the others fixed until the pattern settles (the ramps couple neighbours). A window whose
//! reference work cannot be met within ±`max_gradient_percent` on the branch around zero is
//! merged with its neighbour; every window's residual is reported.

use super::{Schedule, ScheduleError, MINICYCLE_BOUNDARIES_S};
use crate::cycle_work::{interval_power_w, windows};
use crate::reference::ReferenceWhtc;
use crate::vehicle::GenericVehicle;

/// Settings of the method.
#[derive(Debug, Clone, PartialEq)]
pub struct MinicycleOptions {
    /// Window boundaries, s (default: report Table 5.1).
    pub boundaries_s: Vec<f64>,
    /// Largest gradient magnitude the method may choose, %.
    pub max_gradient_percent: f64,
    /// Shortest inverted section (and shortest interruption) that counts, s.
    pub min_section_s: usize,
}

impl Default for MinicycleOptions {
    fn default() -> Self {
        Self {
            boundaries_s: MINICYCLE_BOUNDARIES_S.to_vec(),
            max_gradient_percent: 8.0,
            min_section_s: 3,
        }
    }
}

/// One solved window (a minicycle, or several merged).
#[derive(Debug, Clone, PartialEq)]
pub struct SolvedWindow {
    /// Start, s.
    pub start_s: usize,
    /// End, s.
    pub end_s: usize,
    /// Gradient outside inverted sections, %.
    pub gradient_percent: f64,
    /// Positive wheel-hub work with that gradient, J.
    pub positive_j: f64,
    /// Reference positive work at the wheel hub, J.
    pub reference_j: f64,
    /// How many minicycles the window spans (> 1 where windows were merged).
    pub minicycles: usize,
    /// Whether the reference work is met (to 1e-6 relative).
    pub matched: bool,
}

/// A speed trace with its computed gradient pattern.
#[derive(Debug, Clone, PartialEq)]
pub struct MinicycleSchedule {
    /// The complete schedule (speed and gradient per second).
    pub schedule: Schedule,
    /// Solved windows in time order.
    pub windows: Vec<SolvedWindow>,
    /// Per second from the trace's start: whether the gradient sign is inverted there.
    pub inverted: Vec<bool>,
}

/// The problem of one speed trace at one vehicle: everything but the gradients is fixed.
struct Problem<'a> {
    vehicle: &'a GenericVehicle,
    speed_mps: Vec<f64>,
    /// +1 or -1 per second.
    sign: Vec<f64>,
    /// Window index per second.
    window_of: Vec<usize>,
}

impl Problem<'_> {
    /// Assigns every second to its window.
    fn set_windows(&mut self, bounds: &[(usize, usize)]) {
        for (w, &(a, b)) in bounds.iter().enumerate() {
            self.window_of[a..=b].fill(w);
        }
    }

    /// Gradient of second `i` for window gradients `g`: the centred 3 s mean of the step
    /// pattern (the 3 s ramps).
    fn gradient_at(&self, g: &[f64], i: usize) -> f64 {
        let n = self.sign.len();
        let step = |i: usize| g[self.window_of[i]] * self.sign[i];
        (step(i.saturating_sub(1)) + step(i) + step((i + 1).min(n - 1))) / 3.0
    }

    /// Positive work over seconds [a, b] (offsets from the start) for window gradients `g`.
    fn positive_work_j(&self, g: &[f64], a: usize, b: usize) -> f64 {
        let mut w = 0.0;
        let mut g_prev = self.gradient_at(g, a);
        for i in (a + 1)..=b {
            let g_i = self.gradient_at(g, i);
            w += interval_power_w(
                self.vehicle,
                self.speed_mps[i - 1],
                self.speed_mps[i],
                g_prev,
                g_i,
            )
            .max(0.0);
            g_prev = g_i;
        }
        w
    }
}

/// Finds the window gradient on the branch around zero: steps away from 0 in the direction
/// that reduces the work error until it changes sign, then bisects. `None` if no gradient in
/// ±`limit` meets the target; then the best gradient scanned is returned in the error.
fn solve_branch(mut f: impl FnMut(f64) -> f64, limit: f64) -> Result<f64, f64> {
    const STEP: f64 = 0.05;
    let f0 = f(0.0);
    if f0 == 0.0 {
        return Ok(0.0);
    }
    let dir = if f0 < 0.0 { 1.0 } else { -1.0 };
    let (mut a, mut fa) = (0.0, f0);
    let (mut best, mut best_abs) = (0.0, f0.abs());
    let steps = (limit / STEP).ceil() as usize;
    for k in 1..=steps {
        let b = dir * (k as f64 * STEP).min(limit);
        let fb = f(b);
        if fb.abs() < best_abs {
            (best, best_abs) = (b, fb.abs());
        }
        if fb.signum() != fa.signum() {
            let (mut lo, mut hi, flo) = (a, b, fa);
            for _ in 0..80 {
                let mid = 0.5 * (lo + hi);
                let fm = f(mid);
                if fm == 0.0 {
                    return Ok(mid);
                }
                if fm.signum() == flo.signum() {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return Ok(0.5 * (lo + hi));
        }
        (a, fa) = (b, fb);
    }
    Err(best)
}

/// Marks runs of `true` shorter than `min` as false after filling `false` gaps shorter than
/// `min` between two runs of `true`.
fn filter_sections(mask: &mut [bool], min: usize) {
    let runs = |mask: &[bool], value: bool| -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < mask.len() {
            if mask[i] == value {
                let s = i;
                while i < mask.len() && mask[i] == value {
                    i += 1;
                }
                out.push((s, i));
            } else {
                i += 1;
            }
        }
        out
    };
    for (s, e) in runs(mask, false) {
        if s > 0 && e < mask.len() && e - s < min {
            mask[s..e].fill(true);
        }
    }
    for (s, e) in runs(mask, true) {
        if e - s < min {
            mask[s..e].fill(false);
        }
    }
}

/// Computes the Minicycle gradient pattern of `trace` (its speed at whole seconds; any
/// gradient it has is ignored) for the generic vehicle `vehicle`.
pub fn apply(
    trace: &Schedule,
    vehicle: &GenericVehicle,
    reference: &ReferenceWhtc,
    options: &MinicycleOptions,
) -> Result<MinicycleSchedule, ScheduleError> {
    let start_s = trace.start_time_s().ceil() as usize;
    let end_s = trace.end_time_s().floor() as usize;
    if end_s > reference.end_s() {
        return Err(ScheduleError::BeyondReference {
            end_s,
            reference_end_s: reference.end_s(),
        });
    }
    if !(0.0..=30.0).contains(&options.max_gradient_percent) || options.min_section_s == 0 {
        return Err(ScheduleError::MinicycleOptions);
    }
    let speed_mps: Vec<f64> = (start_s..=end_s)
        .map(|t| trace.target(t as f64).speed_mps)
        .collect();
    let n = speed_mps.len();
    if n < 2 {
        return Err(ScheduleError::TooShort);
    }
    // A second is in a deceleration section when the interval that starts there is driven with
    // zero or negative flat-road propulsion power (report 5.2).
    let mut inverted: Vec<bool> = (0..n)
        .map(|i| {
            let j = (i + 1).min(n - 1);
            let moving = speed_mps[i] > 0.0 || speed_mps[j] > 0.0;
            moving && interval_power_w(vehicle, speed_mps[i], speed_mps[j], 0.0, 0.0) <= 0.0
        })
        .collect();
    inverted[n - 1] = inverted[n - 2];
    filter_sections(&mut inverted, options.min_section_s);
    let sign: Vec<f64> = inverted
        .iter()
        .map(|&inv| if inv { -1.0 } else { 1.0 })
        .collect();

    // Windows as index ranges; merged greedily until every window is met or one is left.
    let mut bounds: Vec<(usize, usize)> = windows(trace, &options.boundaries_s)
        .into_iter()
        .map(|(a, b)| (a - start_s, b - start_s))
        .collect();
    let minicycles_total = bounds.len();
    let mut spans: Vec<usize> = vec![1; minicycles_total];
    let mut problem = Problem {
        vehicle,
        speed_mps,
        sign,
        window_of: vec![0; n],
    };
    loop {
        problem.set_windows(&bounds);
        let targets: Vec<f64> = bounds
            .iter()
            .map(|&(a, b)| {
                reference.positive_wheel_hub_work_j(
                    vehicle.rated_power_kw,
                    a + start_s,
                    b + start_s,
                )
            })
            .collect();
        let mut g = vec![0.0; bounds.len()];
        let mut matched = vec![true; bounds.len()];
        for _sweep in 0..50 {
            let mut change: f64 = 0.0;
            for (w, &(a, b)) in bounds.iter().enumerate() {
                let mut trial = g.clone();
                let result = solve_branch(
                    |x| {
                        trial[w] = x;
                        problem.positive_work_j(&trial, a, b) - targets[w]
                    },
                    options.max_gradient_percent,
                );
                matched[w] = result.is_ok();
                let x = result.unwrap_or_else(|best| best);
                change = change.max((x - g[w]).abs());
                g[w] = x;
            }
            if change < 1e-9 {
                break;
            }
        }
        let unmatched = matched.iter().position(|m| !m);
        match unmatched {
            Some(w) if bounds.len() > 1 => {
                // Merge with the following window (the previous one for the last).
                let other = if w + 1 < bounds.len() { w + 1 } else { w - 1 };
                let (lo, hi) = (w.min(other), w.max(other));
                bounds[lo] = (bounds[lo].0, bounds[hi].1);
                bounds.remove(hi);
                spans[lo] += spans[hi];
                spans.remove(hi);
                continue;
            }
            _ => {}
        }
        let gradient = (0..n).map(|i| problem.gradient_at(&g, i)).collect();
        let solved = bounds
            .iter()
            .enumerate()
            .map(|(w, &(a, b))| SolvedWindow {
                start_s: a + start_s,
                end_s: b + start_s,
                gradient_percent: g[w],
                positive_j: problem.positive_work_j(&g, a, b),
                reference_j: targets[w],
                minicycles: spans[w],
                matched: matched[w],
            })
            .collect();
        let name = format!(
            "{} (Minicycle gradients, {} kW)",
            trace.name(),
            vehicle.rated_power_kw
        );
        let time_s = (start_s..=end_s).map(|t| t as f64).collect();
        let schedule = Schedule::new(name, time_s, problem.speed_mps, gradient)?;
        return Ok(MinicycleSchedule {
            schedule,
            windows: solved,
            inverted,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_sections_and_gaps_are_ignored() {
        let mut m: Vec<bool> = "0011000111101111000".chars().map(|c| c == '1').collect();
        filter_sections(&mut m, 3);
        let s: String = m.iter().map(|&b| if b { '1' } else { '0' }).collect();
        // "11" at 2-3 is too short; the one-second gap at 9 is filled.
        assert_eq!(s, "0000000111111111000");
    }

    #[test]
    fn branch_solver_takes_the_root_nearest_zero() {
        // f has roots at -1 and -5; from f(0) > 0 the solver walks down and stops at -1.
        let x = solve_branch(|g| (g + 1.0) * (g + 5.0), 8.0).unwrap();
        assert!((x + 1.0).abs() < 1e-9, "{x}");
        // No root within ±8 %: the best scanned point is returned as an error.
        let e = solve_branch(|g| (g + 3.0) * (g + 3.0) + 1.0, 8.0).unwrap_err();
        assert!((e + 3.0).abs() < 0.05 + 1e-9, "{e}");
    }

    fn cwtvc() -> Schedule {
        super::super::trace::parse(
            include_str!("../../../../configs/cycles/cwtvc.csv"),
            "C-WTVC",
        )
        .unwrap()
    }

    /// Report ch. 5.2 over the whole power range: total work met to 1 %, the work-time curve
    /// aligned at every minicycle boundary to 1 % of the cycle's reference, gradients plausible.
    #[test]
    fn cwtvc_work_aligns_with_the_reference_from_60_to_560_kw() {
        let trace = cwtvc();
        let reference = ReferenceWhtc::embedded();
        for p in (60..=560).step_by(20) {
            let vehicle = GenericVehicle::from_rated_power_kw(p as f64).unwrap();
            let solved = apply(&trace, &vehicle, &reference, &MinicycleOptions::default()).unwrap();
            let work = crate::cycle_work::by_window(
                &solved.schedule,
                &vehicle,
                &reference,
                &MINICYCLE_BOUNDARIES_S,
            );
            let last = work.last().unwrap();
            let total_ref = last.cumulative_reference_j;
            let ratio = last.cumulative_positive_j / total_ref;
            assert!((ratio - 1.0).abs() < 0.01, "{p} kW: total ratio {ratio}");
            for w in &work {
                let err = (w.cumulative_positive_j - w.cumulative_reference_j).abs() / total_ref;
                assert!(
                    err < 0.01,
                    "{p} kW: cumulative error {err} at {} s",
                    w.end_s
                );
            }
            for (t, _, g) in solved.schedule.points() {
                assert!(g.abs() <= 8.0 + 1e-9, "{p} kW: gradient {g} % at {t} s");
            }
            // The inverted sections are decelerations: the solver never inverts at a standstill.
            for (i, inv) in solved.inverted.iter().enumerate() {
                if *inv {
                    let v = solved.schedule.target(i as f64).speed_mps
                        + solved.schedule.target(i as f64 + 1.0).speed_mps;
                    assert!(v > 0.0, "{p} kW: inverted at standstill, {i} s");
                }
            }
        }
    }

    #[test]
    fn decelerations_invert_the_gradient_with_three_second_ramps() {
        // Accelerate 0..20 s, cruise 20..60 s, brake 60..80 s, stand 80..90 s: one minicycle.
        let speed: Vec<f64> = (0..=90)
            .map(|t| match t {
                0..=20 => t as f64 * 2.5,
                21..=60 => 50.0,
                61..=80 => 50.0 - (t - 60) as f64 * 2.5,
                _ => 0.0,
            })
            .collect();
        let trace =
            Schedule::from_1hz_kmh("synthetic", 0.0, &speed, vec![0.0; speed.len()]).unwrap();
        let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
        // A reference that asks for a little more work than the flat road gives.
        let flat: f64 = (1..=90)
            .map(|t| {
                interval_power_w(&vehicle, speed[t - 1] / 3.6, speed[t] / 3.6, 0.0, 0.0).max(0.0)
            })
            .sum();
        let per_second = 1.1 * flat / (vehicle.rated_power_w() * 0.9025 * 60.0);
        let mut csv = String::from("time_s,normalized_power\n");
        (1..=90).for_each(|t| {
            csv.push_str(&format!("{t},{}\n", if t <= 60 { per_second } else { 0.0 }))
        });
        let reference = ReferenceWhtc::parse(&csv, "r").unwrap();
        let options = MinicycleOptions {
            boundaries_s: vec![0.0, 90.0],
            ..MinicycleOptions::default()
        };
        let solved = apply(&trace, &vehicle, &reference, &options).unwrap();
        let w = &solved.windows[0];
        assert!(w.matched && w.gradient_percent > 0.0, "{w:?}");
        assert!((w.positive_j / w.reference_j - 1.0).abs() < 1e-6);
        // Inverted exactly while braking (seconds 60..79 start a deceleration interval).
        let inverted: Vec<usize> = (0..=90).filter(|&t| solved.inverted[t]).collect();
        assert_eq!(inverted, (60..80).collect::<Vec<_>>());
        // Ramps as in the official table: old + Δ/3 and old + 2Δ/3 around the change.
        let g = |t: f64| solved.schedule.target(t).gradient_percent;
        let big_g = w.gradient_percent;
        assert!((g(58.0) - big_g).abs() < 1e-9);
        assert!((g(59.0) - big_g / 3.0).abs() < 1e-9);
        assert!((g(60.0) + big_g / 3.0).abs() < 1e-9);
        assert!((g(61.0) + big_g).abs() < 1e-9);
    }
}

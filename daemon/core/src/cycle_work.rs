//! Work of the generic vehicle on a schedule computed from the schedule alone (report eq. 7
//! and 8 per one-second interval), compared with the reference WHTC. This is how a schedule is
//! judged before any test runs, and what the Minicycle method solves against.

use crate::reference::ReferenceWhtc;
use crate::schedule::Schedule;
use crate::vehicle::GenericVehicle;

/// Mean traction power over the interval from second `t - 1` to `t` with speeds and
/// gradients at both ends, W (eq. 7, 8; the gradient as the mean of the ends).
pub fn interval_power_w(
    vehicle: &GenericVehicle,
    v0_mps: f64,
    v1_mps: f64,
    g0_percent: f64,
    g1_percent: f64,
) -> f64 {
    vehicle.interval_traction_power_w(v0_mps, v1_mps, 1.0, 0.5 * (g0_percent + g1_percent))
}

/// Positive and negative wheel-hub work and the reference over one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowWork {
    /// Window start, s.
    pub start_s: usize,
    /// Window end, s.
    pub end_s: usize,
    /// Positive wheel-hub work of the generic vehicle, J.
    pub positive_j: f64,
    /// Negative wheel-hub work (<= 0), J.
    pub negative_j: f64,
    /// Reference WHTC positive work at the wheel hub (x 0.95²), J.
    pub reference_j: f64,
    /// Positive work from the schedule's start to the window end, J.
    pub cumulative_positive_j: f64,
    /// Reference work from the schedule's start to the window end, J.
    pub cumulative_reference_j: f64,
}

/// Windows between the given boundaries inside the schedule's whole seconds. The first and
/// last boundary mark the cycle's start and end (Table 5.1 starts at 1 s), so the schedule's
/// own start and end take their place.
pub fn windows(schedule: &Schedule, boundaries_s: &[f64]) -> Vec<(usize, usize)> {
    let start = schedule.start_time_s().ceil() as usize;
    let end = schedule.end_time_s().floor() as usize;
    let inner = boundaries_s
        .get(1..boundaries_s.len().saturating_sub(1))
        .unwrap_or(&[]);
    let mut points = vec![start];
    points.extend(
        inner
            .iter()
            .map(|&b| b as usize)
            .filter(|&b| b > start && b < end),
    );
    points.push(end);
    points.windows(2).map(|w| (w[0], w[1])).collect()
}

/// Work per window of the schedule at the generic vehicle of `vehicle`.
pub fn by_window(
    schedule: &Schedule,
    vehicle: &GenericVehicle,
    reference: &ReferenceWhtc,
    boundaries_s: &[f64],
) -> Vec<WindowWork> {
    let p_kw = vehicle.rated_power_kw;
    let (mut cum_pos, mut cum_ref) = (0.0, 0.0);
    windows(schedule, boundaries_s)
        .into_iter()
        .map(|(a, b)| {
            let (mut pos, mut neg) = (0.0, 0.0);
            for t in (a + 1)..=b {
                let (x0, x1) = (schedule.target((t - 1) as f64), schedule.target(t as f64));
                let p = interval_power_w(
                    vehicle,
                    x0.speed_mps,
                    x1.speed_mps,
                    x0.gradient_percent,
                    x1.gradient_percent,
                );
                if p > 0.0 {
                    pos += p;
                } else {
                    neg += p;
                }
            }
            let reference_j = reference.positive_wheel_hub_work_j(p_kw, a, b);
            cum_pos += pos;
            cum_ref += reference_j;
            WindowWork {
                start_s: a,
                end_s: b,
                positive_j: pos,
                negative_j: neg,
                reference_j,
                cumulative_positive_j: cum_pos,
                cumulative_reference_j: cum_ref,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::official::OfficialTable;
    use crate::schedule::MINICYCLE_BOUNDARIES_S;

    /// Positive wheel-hub work over 931-1800 s of the official table vs the reference.
    fn ratio_931_1800(p_kw: f64) -> f64 {
        let table = OfficialTable::parse(
            include_str!("../../../configs/cycles/whvc_931_1800.csv"),
            "part",
        )
        .unwrap();
        let s = table.schedule(p_kw).unwrap();
        let v = GenericVehicle::from_rated_power_kw(p_kw).unwrap();
        let w = by_window(&s, &v, &ReferenceWhtc::embedded(), &MINICYCLE_BOUNDARIES_S);
        let last = w.last().unwrap();
        last.cumulative_positive_j / last.cumulative_reference_j
    }

    #[test]
    fn official_second_half_matches_reference_work() {
        // Computed independently (plain Python over the same CSV files, eq. 7/8 per second with
        // the interval-mean gradient): 0.9943 / 1.0105 / 1.0277 at 100 / 200 / 400 kW.
        // The spec quotes 0.999 / 1.020 / 1.047, which are reproduced when the rotational mass
        // is taken as 7 % of the *test* mass; eq. 7 puts it on the curb mass, which ptbd follows.
        for (p, want) in [(100.0, 0.9943), (200.0, 1.0105), (400.0, 1.0277)] {
            let r = ratio_931_1800(p);
            assert!((r - want).abs() < 5e-4, "{p} kW: {r}");
        }
    }

    #[test]
    fn windows_follow_the_boundaries_inside_the_schedule() {
        let table = OfficialTable::parse(
            include_str!("../../../configs/cycles/whvc_931_1800.csv"),
            "part",
        )
        .unwrap();
        let s = table.schedule(100.0).unwrap();
        assert_eq!(
            windows(&s, &MINICYCLE_BOUNDARIES_S),
            vec![(931, 1176), (1176, 1800)]
        );
    }
}

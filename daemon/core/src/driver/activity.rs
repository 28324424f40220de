//! Pedal activity: how busy the pedals were (travel and reversals), the report's measure of
//! a calm driver (ch. 10.2), over the run and at steady cruise, where a person holds the pedal
//! ([`Schedule::steady_cruise`](crate::schedule::Schedule::steady_cruise)).

use serde::{Deserialize, Serialize};

use super::Pedals;

/// Length of the blocks the cruise stretches are judged in, s.
pub const CRUISE_BLOCK_S: f64 = 10.0;

/// How busy the pedals were: total travel and direction reversals, and at steady cruise the
/// reversals per minute and how far the accelerator strays from its mean.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PedalActivity {
    /// Sum of |Δaccelerator| over the run.
    pub accelerator_travel: f64,
    /// Sum of |Δbrake| over the run.
    pub brake_travel: f64,
    /// How often a pedal changed direction (by more than 1 %).
    pub reversals: u64,
    /// Time at steady cruise, s.
    #[serde(default)]
    pub cruise_s: f64,
    /// Reversals at steady cruise.
    #[serde(default)]
    pub cruise_reversals: u64,
    /// Reversals at steady cruise per minute of it (0 without cruise).
    #[serde(default)]
    pub cruise_reversals_per_min: f64,
    /// The largest distance of the accelerator from its mean over a block of
    /// [`CRUISE_BLOCK_S`] at steady cruise (the stretches cut into blocks from their start; a
    /// last shorter block counts too, a block still open when the run stops does not).
    #[serde(default)]
    pub cruise_accelerator_spread: f64,
    #[serde(skip)]
    cruise: Vec<(f64, f64)>,
    #[serde(skip)]
    block: Option<Block>,
    #[serde(skip)]
    last: Option<Pedals>,
    #[serde(skip)]
    trend: [f64; 2],
    #[serde(skip)]
    anchor: [f64; 2],
}

/// The accelerator over one cruise block so far.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Block {
    /// Which block: (stretch, block within it).
    id: (usize, u64),
    sum: f64,
    n: u64,
    min: f64,
    max: f64,
}

impl Block {
    fn spread(&self) -> f64 {
        let mean = self.sum / self.n as f64;
        (self.max - mean).max(mean - self.min)
    }
}

impl PedalActivity {
    /// Activity counted over the run, and at cruise over `cruise` ([start, end] in s).
    pub fn with_cruise(cruise: Vec<(f64, f64)>) -> Self {
        Self {
            cruise,
            ..Self::default()
        }
    }

    /// Adds the pedals held during the step that ends at `time_s` (`dt_s` long).
    pub fn record(&mut self, pedals: Pedals, time_s: f64, dt_s: f64) {
        let now = [pedals.accelerator, pedals.brake];
        if let Some(last) = self.last {
            self.accelerator_travel += (pedals.accelerator - last.accelerator).abs();
            self.brake_travel += (pedals.brake - last.brake).abs();
        } else {
            self.anchor = now;
        }
        let stretch = self
            .cruise
            .iter()
            .position(|&(a, b)| time_s > a && time_s <= b + 1e-9);
        for ((&value, anchor), trend) in now.iter().zip(&mut self.anchor).zip(&mut self.trend) {
            let delta = value - *anchor;
            if delta.abs() > 0.01 {
                if *trend != 0.0 && delta.signum() != *trend {
                    self.reversals += 1;
                    self.cruise_reversals += u64::from(stretch.is_some());
                }
                *trend = delta.signum();
                *anchor = value;
            }
        }
        let block = stretch.map(|i| {
            let index = ((time_s - self.cruise[i].0) / CRUISE_BLOCK_S - 1e-9) as u64;
            (i, index)
        });
        if let Some(open) = self.block.filter(|b| Some(b.id) != block) {
            self.cruise_accelerator_spread = self.cruise_accelerator_spread.max(open.spread());
            self.block = None;
        }
        if let Some(id) = block {
            self.cruise_s += dt_s;
            self.cruise_reversals_per_min = self.cruise_reversals as f64 / (self.cruise_s / 60.0);
            let b = self.block.get_or_insert(Block {
                id,
                sum: 0.0,
                n: 0,
                min: pedals.accelerator,
                max: pedals.accelerator,
            });
            b.sum += pedals.accelerator;
            b.n += 1;
            b.min = b.min.min(pedals.accelerator);
            b.max = b.max.max(pedals.accelerator);
        }
        self.last = Some(pedals);
    }

    /// Total pedal travel (both pedals).
    pub fn total_travel(&self) -> f64 {
        self.accelerator_travel + self.brake_travel
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn accelerator(a: f64) -> Pedals {
        Pedals {
            accelerator: a,
            brake: 0.0,
        }
    }

    #[test]
    fn pedal_activity_counts_travel_and_reversals() {
        let mut a = PedalActivity::default();
        for (k, acc) in [0.0, 0.5, 1.0, 0.5, 0.5, 0.8].into_iter().enumerate() {
            a.record(accelerator(acc), k as f64, 1.0);
        }
        assert!((a.accelerator_travel - 1.8).abs() < 1e-12);
        assert_eq!(a.reversals, 2);
        assert_eq!((a.cruise_s, a.cruise_reversals), (0.0, 0));
    }

    #[test]
    fn cruise_activity_counts_only_inside_the_stretches() {
        // Cruise over 10..30 s; the accelerator swings ±0.05 about 0.4 every 2 s over
        // 0..40 s (0.45 from 0.1 s, 0.35 from 2.1 s, ...), at 0.1 s steps: a reversal every
        // 2 s.
        let mut a = PedalActivity::with_cruise(vec![(10.0, 30.0)]);
        for k in 1..=400 {
            let t = k as f64 * 0.1;
            let swing = if ((k - 1) / 20) % 2 == 0 { 0.05 } else { -0.05 };
            a.record(accelerator(0.4 + swing), t, 0.1);
        }
        assert!((a.cruise_s - 20.0).abs() < 1e-9, "{}", a.cruise_s);
        // 10 reversals in the 20 s of cruise (at 10.1, 12.1, ... 28.1 s), of 18 over the run
        // (the first swing sets the direction).
        assert_eq!(a.reversals, 18);
        assert_eq!(a.cruise_reversals, 10, "{a:?}");
        assert!((a.cruise_reversals_per_min - 30.0).abs() < 1e-9);
        // Each 10 s block holds 3 half-swings at one value and 2 at the other (mean 0.39 in
        // 10..20 s, 0.41 in 20..30 s): 0.06 from the mean.
        assert!(
            (a.cruise_accelerator_spread - 0.06).abs() < 1e-9,
            "{}",
            a.cruise_accelerator_spread
        );
    }
}

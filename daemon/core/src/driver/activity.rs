//! Pedal activity: how busy the pedals were (travel and reversals), the report's measure of
//! a calm driver (ch. 10.2).

use serde::{Deserialize, Serialize};

use super::Pedals;

/// How busy the pedals were: total travel and direction reversals.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PedalActivity {
    /// Sum of |Δaccelerator| over the run.
    pub accelerator_travel: f64,
    /// Sum of |Δbrake| over the run.
    pub brake_travel: f64,
    /// How often a pedal changed direction (by more than 1 %).
    pub reversals: u64,
    #[serde(skip)]
    last: Option<Pedals>,
    #[serde(skip)]
    trend: [f64; 2],
    #[serde(skip)]
    anchor: [f64; 2],
}

impl PedalActivity {
    /// Adds one step's pedals.
    pub fn record(&mut self, pedals: Pedals) {
        let now = [pedals.accelerator, pedals.brake];
        if let Some(last) = self.last {
            self.accelerator_travel += (pedals.accelerator - last.accelerator).abs();
            self.brake_travel += (pedals.brake - last.brake).abs();
        } else {
            self.anchor = now;
        }
        for ((&value, anchor), trend) in now.iter().zip(&mut self.anchor).zip(&mut self.trend) {
            let delta = value - *anchor;
            if delta.abs() > 0.01 {
                if *trend != 0.0 && delta.signum() != *trend {
                    self.reversals += 1;
                }
                *trend = delta.signum();
                *anchor = value;
            }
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

    #[test]
    fn pedal_activity_counts_travel_and_reversals() {
        let mut a = PedalActivity::default();
        for acc in [0.0, 0.5, 1.0, 0.5, 0.5, 0.8] {
            a.record(Pedals {
                accelerator: acc,
                brake: 0.0,
            });
        }
        assert!((a.accelerator_travel - 1.8).abs() < 1e-12);
        assert_eq!(a.reversals, 2);
    }
}

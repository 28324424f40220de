//! Loop statistics, always on: histograms of step jitter, compute time, measurement age and
//! round-trip latency, and the count of missed deadlines. Recording never allocates (the
//! histograms are sized up front).

use hdrhistogram::Histogram;
pub use ptb_protocol::Percentiles;
use serde::{Deserialize, Serialize};

/// Highest value a histogram tracks, ns (10 s); larger values are clamped to it.
const MAX_NS: u64 = 10_000_000_000;

/// The `loop` object of `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopSummary {
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Steps executed.
    pub steps: u64,
    /// Steps whose work ended after the next deadline.
    pub missed_deadlines: u64,
    /// Step start minus its absolute deadline.
    pub jitter_us: Percentiles,
    /// Compute time of a step (read, step, publish).
    pub compute_us: Percentiles,
    /// Age of the newest measurement when a step used it.
    pub measurement_age_us: Percentiles,
    /// Set-point publication to the first measurement that echoes it, among the measurements
    /// the loop sees at its ticks (one overwritten before the next tick is not seen).
    pub rtt_us: Percentiles,
}

/// One latency histogram in ns.
#[derive(Debug, Clone)]
pub struct LatencyHistogram(Histogram<u64>);

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self(Histogram::new_with_bounds(1, MAX_NS, 3).expect("valid histogram bounds"))
    }
}

impl LatencyHistogram {
    /// Records a value, ns (clamped to 1 ns..10 s).
    pub fn record_ns(&mut self, ns: u64) {
        self.0.saturating_record(ns.clamp(1, MAX_NS));
    }

    /// Number of values recorded.
    pub fn len(&self) -> u64 {
        self.0.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The percentiles in µs (zeros when empty).
    pub fn percentiles_us(&self) -> Percentiles {
        if self.0.is_empty() {
            return Percentiles::default();
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Percentiles {
            p50: us(self.0.value_at_quantile(0.5)),
            p99: us(self.0.value_at_quantile(0.99)),
            p999: us(self.0.value_at_quantile(0.999)),
            max: us(self.0.max()),
        }
    }
}

/// The timing of one tick of the loop, as the loop measured it and the recording keeps it
/// (schema `ptbd::Timing`, field order = `ptbd_record::TIMING_IDL`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TickTiming {
    /// Tick number from 0 (safe-stop ticks included).
    pub tick: u64,
    /// Test time at the tick, ns.
    pub time_ns: u64,
    /// Wake-up minus the tick's absolute deadline, ns.
    pub jitter_ns: u64,
    /// Wake-up to the end of the tick's work (read, step, publish), ns.
    pub compute_ns: u64,
    /// Age of the newest measurement at wake-up, ns (before the first one: since the first
    /// tick).
    pub measurement_age_ns: u64,
    /// Set-point publication to this tick's new measurement that echoes it, ns; 0 when no
    /// new echoing measurement arrived for this tick.
    pub rtt_ns: u64,
    /// 1 when the work ended after the next deadline.
    pub missed: u8,
}

/// All loop statistics.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    /// Step start minus deadline.
    pub jitter: LatencyHistogram,
    /// Compute time per step.
    pub compute: LatencyHistogram,
    /// Measurement age at use.
    pub measurement_age: LatencyHistogram,
    /// Set-point to echoing measurement.
    pub rtt: LatencyHistogram,
    /// Steps executed.
    pub steps: u64,
    /// Steps that ended after the next deadline.
    pub missed_deadlines: u64,
}

impl LoopStats {
    /// Adds one tick (the loop and a report of its recording share this, so they agree).
    pub fn add(&mut self, t: &TickTiming) {
        self.jitter.record_ns(t.jitter_ns);
        self.compute.record_ns(t.compute_ns);
        self.measurement_age.record_ns(t.measurement_age_ns);
        if t.rtt_ns > 0 {
            self.rtt.record_ns(t.rtt_ns);
        }
        self.steps += 1;
        self.missed_deadlines += u64::from(t.missed);
    }

    /// The summary at a rate.
    pub fn summary(&self, rate_hz: f64) -> LoopSummary {
        LoopSummary {
            rate_hz,
            steps: self.steps,
            missed_deadlines: self.missed_deadlines,
            jitter_us: self.jitter.percentiles_us(),
            compute_us: self.compute.percentiles_us(),
            measurement_age_us: self.measurement_age.percentiles_us(),
            rtt_us: self.rtt.percentiles_us(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::default();
        for ns in 1..=1000u64 {
            h.record_ns(ns * 1000); // 1..1000 µs
        }
        let p = h.percentiles_us();
        // Three significant digits: within 0.1 %.
        assert!((p.p50 - 500.0).abs() <= 1.0, "{p:?}");
        assert!((p.p99 - 990.0).abs() <= 1.0, "{p:?}");
        assert!((p.p999 - 999.0).abs() <= 1.0, "{p:?}");
        assert!((p.max - 1000.0).abs() <= 1.0, "{p:?}");
        assert_eq!(
            LatencyHistogram::default().percentiles_us(),
            Percentiles::default()
        );
    }
}

//! The minimum safety layer of a real-time run (pure): when the newest measurement is older
//! than a limit, or the bed's liveliness token is gone, the loop leaves normal operation for a
//! safe stop — pedals to zero, the set-point ramped down at a fixed deceleration — and the test
//! is invalid.

use crate::fault::Fault;

/// Watchdog settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watchdog {
    /// Oldest measurement the loop accepts, ns.
    pub max_measurement_age_ns: u64,
}

impl Watchdog {
    /// The fault when the loop must stop: the bed is gone, or the measurement is too old.
    pub fn check(&self, measurement_age_ns: u64, bed_alive: bool) -> Option<Fault> {
        if !bed_alive {
            return Some(Fault::BedTokenLost);
        }
        (measurement_age_ns > self.max_measurement_age_ns).then(|| Fault::StaleMeasurement {
            age_ms: measurement_age_ns as f64 / 1e6,
            limit_ms: self.max_measurement_age_ns as f64 / 1e6,
        })
    }
}

/// The set-point ramp of a safe stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeStopRamp {
    /// Set-point speed when the stop began, rad/s.
    pub start_speed_rad_s: f64,
    /// Deceleration at the connection, rad/s².
    pub decel_rad_s2: f64,
}

impl SafeStopRamp {
    /// Set-point speed `elapsed_s` after the stop began, rad/s (never below zero).
    pub fn speed_rad_s(&self, elapsed_s: f64) -> f64 {
        (self.start_speed_rad_s - self.decel_rad_s2 * elapsed_s).max(0.0)
    }

    /// Set-point acceleration `elapsed_s` after the stop began, rad/s².
    pub fn acceleration_rad_s2(&self, elapsed_s: f64) -> f64 {
        if self.speed_rad_s(elapsed_s) > 0.0 {
            -self.decel_rad_s2
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fires_on_stale_data_or_lost_bed() {
        let w = Watchdog {
            max_measurement_age_ns: 50_000_000,
        };
        assert_eq!(w.check(49_000_000, true), None);
        let stale = w.check(51_000_000, true).unwrap();
        assert_eq!(stale.code(), "stale_measurement");
        assert!(stale.to_string().contains("51.0 ms old"));
        assert_eq!(w.check(0, false), Some(Fault::BedTokenLost));
    }

    #[test]
    fn ramp_reaches_zero_and_stays() {
        let r = SafeStopRamp {
            start_speed_rad_s: 100.0,
            decel_rad_s2: 20.0,
        };
        assert_eq!(r.speed_rad_s(1.0), 80.0);
        assert_eq!(r.speed_rad_s(5.0), 0.0);
        assert_eq!(r.speed_rad_s(9.0), 0.0);
        assert_eq!(r.acceleration_rad_s2(1.0), -20.0);
        assert_eq!(r.acceleration_rad_s2(6.0), 0.0);
    }
}

//! Pedal replay: recorded pedal positions fed back, linearly interpolated.

use super::Pedals;
use crate::schedule::{trace::Table, ScheduleError};

/// Replays recorded pedal positions, linearly interpolated.
#[derive(Debug, Clone)]
pub struct ReplayDriver {
    time_s: Vec<f64>,
    pedals: Vec<Pedals>,
    pub(super) speed_error_mps: f64,
}

impl ReplayDriver {
    /// Parses CSV `time_s,accelerator,brake` (times increasing, pedals 0..1).
    pub fn parse(text: &str, source: &str) -> Result<Self, ScheduleError> {
        let table = Table::parse(text, source)?;
        let time_s = table.required("time_s")?;
        let acc = table.required("accelerator")?;
        let brake = table.required("brake")?;
        for i in 0..time_s.len() {
            if i > 0 && time_s[i] <= time_s[i - 1] {
                return Err(ScheduleError::PedalTimeOrder {
                    file: source.to_owned(),
                    line: table.line(i),
                });
            }
            for (name, v) in [("accelerator", acc[i]), ("brake", brake[i])] {
                if !(0.0..=1.0).contains(&v) {
                    return Err(ScheduleError::Pedal {
                        file: source.to_owned(),
                        line: table.line(i),
                        pedal: name,
                        value: v,
                    });
                }
            }
        }
        let pedals = acc
            .iter()
            .zip(&brake)
            .map(|(&accelerator, &brake)| Pedals { accelerator, brake })
            .collect();
        Ok(Self {
            time_s,
            pedals,
            speed_error_mps: 0.0,
        })
    }

    /// The recorded pedals at `time_s` (the ends hold).
    pub fn pedals_at(&self, time_s: f64) -> Pedals {
        let n = self.time_s.len();
        let i = self.time_s.partition_point(|&t| t <= time_s);
        if i == 0 {
            return self.pedals[0];
        }
        if i >= n {
            return self.pedals[n - 1];
        }
        let (t0, t1) = (self.time_s[i - 1], self.time_s[i]);
        let f = (time_s - t0) / (t1 - t0);
        let (a, b) = (self.pedals[i - 1], self.pedals[i]);
        Pedals {
            accelerator: a.accelerator + (b.accelerator - a.accelerator) * f,
            brake: a.brake + (b.brake - a.brake) * f,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replay_interpolates_and_validates() {
        let r =
            ReplayDriver::parse("time_s,accelerator,brake\n0,0,0\n2,1,0\n3,0,0.5\n", "r").unwrap();
        assert_eq!(
            r.pedals_at(1.0),
            Pedals {
                accelerator: 0.5,
                brake: 0.0
            }
        );
        assert_eq!(
            r.pedals_at(9.0),
            Pedals {
                accelerator: 0.0,
                brake: 0.5
            }
        );
        let e = ReplayDriver::parse("time_s,accelerator,brake\n0,1.2,0\n", "r").unwrap_err();
        assert_eq!(
            e,
            ScheduleError::Pedal {
                file: "r".into(),
                line: 2,
                pedal: "accelerator",
                value: 1.2
            }
        );
        assert_eq!(e.to_string(), "r line 2: accelerator = 1.2 is outside 0..1");
    }
}

//! The driver at the full-load boundary (report 2.4.2, 5.6.2, 7.3; ch. 5 on the speed-limited
//! MAN Lion's City Hybrid): "the test candidate needs to have the accelerator pedal fully
//! pressed in sections where it is not capable of following the WHVC vehicle schedule". A
//! deviation below the speed band is excused only at full accelerator, so a driver that
//! eases off while the vehicle is still below the band turns an excused stretch into a
//! violation. Once the accelerator is fully pressed with the vehicle below the band, it stays
//! pressed until the vehicle is back inside the band (now and at the end of the coming step,
//! where the evaluation judges it); only then may the driver ease off, at its normal rate.

use crate::evaluation::Tolerance;

use super::{DriverInput, Pedals};

/// Keeps the accelerator fully pressed while the vehicle is below the tolerance band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullLoadHold {
    tolerance: Tolerance,
}

impl FullLoadHold {
    /// The hold for the test's speed tolerance.
    pub fn new(tolerance: Tolerance) -> Self {
        Self { tolerance }
    }

    /// The pedals for the coming `dt_s`: full accelerator if it is fully pressed now
    /// (`accelerator`, the pedal held during the last step) and the vehicle is below the
    /// band, else `want`.
    pub fn apply(
        &self,
        input: &DriverInput<'_>,
        dt_s: f64,
        accelerator: f64,
        want: Pedals,
    ) -> Pedals {
        let lowest_mps = |time_s| self.tolerance.envelope_mps(input.schedule, time_s).0;
        let below = input.speed_mps < lowest_mps(input.time_s).max(lowest_mps(input.time_s + dt_s));
        if accelerator >= 1.0 && below {
            Pedals {
                accelerator: 1.0,
                brake: 0.0,
            }
        } else {
            want
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::Schedule;

    #[test]
    fn full_accelerator_is_held_until_the_vehicle_is_inside_the_band() {
        // 70 km/h falling to 60 km/h over 10 s from 100 s.
        let speed_kmh: Vec<f64> = (0..=120)
            .map(|t| match t {
                0..=100 => 70.0,
                101..=110 => 70.0 - (t - 100) as f64,
                _ => 60.0,
            })
            .collect();
        let schedule = Schedule::from_1hz_kmh("fall", 0.0, &speed_kmh, vec![0.0; 121]).unwrap();
        let hold = FullLoadHold::new(Tolerance::default());
        let eased = Pedals {
            accelerator: 0.9,
            brake: 0.0,
        };
        let at = |time_s: f64, speed_kmh: f64, accelerator: f64| {
            let input = DriverInput {
                time_s,
                speed_mps: speed_kmh / 3.6,
                schedule: &schedule,
            };
            hold.apply(&input, 0.01, accelerator, eased)
        };
        let full = Pedals {
            accelerator: 1.0,
            brake: 0.0,
        };
        // At 105 s the band's lowest is the target's lowest over 104..106 s (64 km/h) − 2 km/h
        // = 62 km/h: 64 km/h is inside, the driver eases off.
        assert_eq!(at(105.0, 64.0, 1.0), eased);
        // At 103 s the band's lowest is 70 − 4 − 2 = 64 km/h: 63.9 km/h is below, held.
        assert_eq!(at(103.0, 63.9, 1.0), full);
        // Not fully pressed: nothing to hold.
        assert_eq!(at(103.0, 63.9, 0.99), eased);
        // Above the band: the driver's own pedals.
        assert_eq!(at(50.0, 73.0, 1.0), eased);
    }

    /// A plant that cannot exceed 64 km/h (the serial bus of report 9.2.3) on a schedule that
    /// asks for 80 km/h: the look-ahead driver with the hold ends every stretch below the band
    /// at full accelerator (all excused); a band so wide that the hold never engages shows
    /// what happens without it (the driver eases off while still below, a violation).
    #[test]
    fn a_speed_limited_plant_is_excused_all_the_way_back_into_the_band() {
        use crate::driver::{LookAheadDriver, LookAheadParams, VehicleModel};
        use crate::evaluation::{EnvelopeState, Evaluation};
        use crate::vehicle::GenericVehicle;
        let vehicle = GenericVehicle::from_rated_power_kw(145.0).unwrap();
        let model = VehicleModel {
            vehicle,
            mass_kg: 11_000.0,
            max_wheel_power_w: 145e3 * 0.95 * 0.95,
            corner_speed_mps: 5.0,
            max_brake_force_n: 66e3,
        };
        // 0 -> 80 km/h in 40 s, 80 km/h to 100 s, down to 40 km/h by 120 s, held to 150 s.
        let speed_kmh: Vec<f64> = (0..=150)
            .map(|t| match t {
                0..=40 => 2.0 * t as f64,
                41..=100 => 80.0,
                101..=120 => 80.0 - 2.0 * (t - 100) as f64,
                _ => 40.0,
            })
            .collect();
        let schedule = Schedule::from_1hz_kmh("limited", 0.0, &speed_kmh, vec![0.0; 151]).unwrap();
        let limit_mps = 64.0 / 3.6;
        let drive = |hold: FullLoadHold| {
            let mut driver = LookAheadDriver::new(LookAheadParams::default(), model, hold);
            let mut evaluation = Evaluation::new(Tolerance::default());
            let (dt_s, mut speed_mps) = (0.01, 0.0f64);
            let mut released_below = 0;
            for k in 0..15_000 {
                let time_s = k as f64 * dt_s;
                let input = DriverInput {
                    time_s,
                    speed_mps,
                    schedule: &schedule,
                };
                let pedals = driver.step(&input, dt_s);
                // Propulsion as the model expects, none beyond the speed limit.
                let drive_n = if speed_mps < limit_mps {
                    pedals.accelerator * model.max_drive_force_n(speed_mps)
                } else {
                    0.0
                };
                let brake_n = pedals.brake * model.max_brake_force_n;
                let force_n = drive_n - brake_n - vehicle.road_load_n(speed_mps, 0.0);
                speed_mps = (speed_mps + force_n / model.mass_kg * dt_s).max(0.0);
                let state = evaluation.record(
                    &schedule,
                    time_s + dt_s,
                    dt_s,
                    speed_mps,
                    pedals.accelerator,
                    0.0,
                );
                if state == EnvelopeState::Outside && pedals.accelerator < 1.0 {
                    released_below += 1;
                }
            }
            (evaluation, released_below)
        };
        let (held, released_below) = drive(FullLoadHold::new(Tolerance::default()));
        assert_eq!(held.violations(), vec![], "with the hold");
        assert_eq!(released_below, 0);
        // Below the band from about 37 s to about 108 s: that long excused.
        assert!(
            held.excused_s() > 60.0 && held.excused_s() < 75.0,
            "{}",
            held.excused_s()
        );
        let never = FullLoadHold::new(Tolerance {
            speed_kmh: 1e6,
            ..Tolerance::default()
        });
        let (without, released_below) = drive(never);
        assert!(!without.violations().is_empty(), "without the hold");
        assert!(released_below > 0);
    }
}

//! The automated manual gearbox (AMT): ratios, mesh efficiency, shift
//! schedule and the timing of a shift with torque interruption.
//!
//! A shift runs through three phases: torque ramp-down with the old gear
//! still engaged, neutral (no gear: no torque at the output), and torque
//! ramp-up with the new gear engaged. The synchronizer brings the gearbox
//! input to the new gear's speed during the neutral phase. A shift out of
//! neutral starts at the neutral phase; a shift into neutral ends after it.

use crate::config::GearboxConfig;
use crate::units::rpm_to_rad_s;

use super::clutch::ClutchState;

/// Where a newly selected gear puts the input speed, as a fraction of the
/// band between the downshift and the upshift speed (from the bottom).
const SELECTION_BAND_FRACTION: f64 = 0.25;

/// The phase of a shift in progress.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ShiftPhase {
    /// The old gear is engaged; the torque ramps down.
    TorqueDown,
    /// No gear is engaged.
    Neutral,
    /// The new gear is engaged; the torque ramps up.
    TorqueUp,
}

/// What the shift schedule looks at in one sub-step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ShiftInputs {
    /// False: go to neutral.
    pub(crate) drive: bool,
    /// Load for the load-dependent thresholds (accelerator, 0..1).
    pub(crate) load: f64,
    /// Gearbox output speed in rad/s.
    pub(crate) output_speed_rad_s: f64,
    /// What the clutch is doing: no shift while it slips.
    pub(crate) clutch: ClutchState,
    /// Engine idle speed in rad/s.
    pub(crate) idle_speed_rad_s: f64,
}

#[derive(Clone, Copy, Debug)]
struct Shift {
    from: Option<usize>,
    to: Option<usize>,
    elapsed_s: f64,
}

/// The gearbox with its engaged gear and any shift in progress. Gears are
/// indexed from 0 (first gear) inside; reported 1-based.
#[derive(Clone, Debug)]
pub(crate) struct Gearbox {
    ratios: Vec<f64>,
    efficiency: f64,
    start_gear: usize,
    shift_time_s: f64,
    torque_ramp_time_s: f64,
    min_time_in_gear_s: f64,
    upshift_low_rad_s: f64,
    upshift_full_rad_s: f64,
    downshift_low_rad_s: f64,
    downshift_full_rad_s: f64,
    gear: Option<usize>,
    shift: Option<Shift>,
    time_in_gear_s: f64,
    last: Option<LastUpdate>,
}

/// The inputs of the last update and the output acceleration they showed.
#[derive(Clone, Copy, Debug)]
struct LastUpdate {
    inputs: ShiftInputs,
    output_acceleration_rad_s2: f64,
}

impl Gearbox {
    /// A gearbox in neutral.
    pub(crate) fn new(config: &GearboxConfig) -> Self {
        Self {
            ratios: config.ratios.clone(),
            efficiency: config.efficiency,
            start_gear: config.start_gear - 1,
            shift_time_s: config.shift_time_s,
            torque_ramp_time_s: config.torque_ramp_time_s,
            min_time_in_gear_s: config.min_time_in_gear_s,
            upshift_low_rad_s: rpm_to_rad_s(config.upshift_speed_low_load_rpm),
            upshift_full_rad_s: rpm_to_rad_s(config.upshift_speed_full_load_rpm),
            downshift_low_rad_s: rpm_to_rad_s(config.downshift_speed_low_load_rpm),
            downshift_full_rad_s: rpm_to_rad_s(config.downshift_speed_full_load_rpm),
            gear: None,
            shift: None,
            time_in_gear_s: 0.0,
            last: None,
        }
    }

    /// Advances a shift in progress, or starts one when the schedule asks.
    pub(crate) fn update(&mut self, inputs: &ShiftInputs, dt_s: f64) {
        let output_acceleration_rad_s2 = self.last.map_or(0.0, |last| {
            (inputs.output_speed_rad_s - last.inputs.output_speed_rad_s) / dt_s
        });
        self.last = Some(LastUpdate {
            inputs: *inputs,
            output_acceleration_rad_s2,
        });
        if let Some(shift) = &mut self.shift {
            shift.elapsed_s += dt_s;
            let end_s = if shift.to.is_some() {
                self.shift_time_s
            } else {
                self.shift_time_s - self.torque_ramp_time_s
            };
            if shift.elapsed_s >= end_s {
                self.gear = shift.to;
                self.shift = None;
                self.time_in_gear_s = 0.0;
            }
            return;
        }
        self.time_in_gear_s += dt_s;
        let desired = self.desired_gear(inputs);
        if desired != self.gear {
            self.shift = Some(Shift {
                from: self.gear,
                to: desired,
                elapsed_s: if self.gear.is_some() {
                    0.0
                } else {
                    self.torque_ramp_time_s
                },
            });
        }
    }

    /// The gear engaged right now (index), depending on the shift phase.
    pub(crate) fn engaged(&self) -> Option<usize> {
        match (self.shift, self.phase()) {
            (Some(shift), Some(ShiftPhase::TorqueDown)) => shift.from,
            (Some(shift), Some(ShiftPhase::TorqueUp)) => shift.to,
            (Some(_), _) => None,
            (None, _) => self.gear,
        }
    }

    /// The ratio of the gear engaged right now, if any.
    pub(crate) fn engaged_ratio(&self) -> Option<f64> {
        self.engaged().map(|gear| self.ratios[gear])
    }

    /// The ratio of the gear engaged or being shifted to, if any.
    pub(crate) fn target_ratio(&self) -> Option<f64> {
        let target = match self.shift {
            Some(shift) => shift.to,
            None => self.gear,
        };
        target.map(|gear| self.ratios[gear])
    }

    /// The phase of the shift in progress, if any.
    pub(crate) fn phase(&self) -> Option<ShiftPhase> {
        let shift = self.shift?;
        Some(if shift.elapsed_s < self.torque_ramp_time_s {
            ShiftPhase::TorqueDown
        } else if shift.elapsed_s < self.shift_time_s - self.torque_ramp_time_s {
            ShiftPhase::Neutral
        } else {
            ShiftPhase::TorqueUp
        })
    }

    /// True while a shift is in progress.
    pub(crate) fn shifting(&self) -> bool {
        self.shift.is_some()
    }

    /// True while a shift is in progress but for its neutral phase (no gear:
    /// nothing reaches the output) up to twice `horizon_s` before its end, or
    /// when the schedule may start a shift within `horizon_s`: the minimum
    /// time in gear runs out, or the schedule
    /// would shift at the output speed extrapolated over twice the horizon
    /// with its rate of change in the last update (the inputs of the last
    /// update otherwise).
    pub(crate) fn shift_near(&self, horizon_s: f64) -> bool {
        if let Some(shift) = self.shift {
            // Neutral ends (a gear engages, or a shift into neutral is over) at the same time.
            let neutral_end_s = self.shift_time_s - self.torque_ramp_time_s;
            return self.phase() != Some(ShiftPhase::Neutral)
                || neutral_end_s - shift.elapsed_s <= 2.0 * horizon_s;
        }
        let Some(last) = self.last else {
            return false;
        };
        if self.time_in_gear_s < self.min_time_in_gear_s {
            return self.time_in_gear_s + horizon_s >= self.min_time_in_gear_s;
        }
        let extrapolated = ShiftInputs {
            output_speed_rad_s: last.inputs.output_speed_rad_s
                + 2.0 * horizon_s * last.output_acceleration_rad_s2,
            ..last.inputs
        };
        self.desired_gear(&extrapolated) != self.gear
    }

    /// True when the powertrain is in drive: a gear is selected, or a shift
    /// from one gear to another is in progress.
    pub(crate) fn in_drive(&self) -> bool {
        match self.shift {
            Some(shift) => shift.from.is_some() && shift.to.is_some(),
            None => self.gear.is_some(),
        }
    }

    /// The engaged gear, 1-based, 0 for none.
    pub(crate) fn gear_number(&self) -> i8 {
        self.engaged()
            .map_or(0, |gear| i8::try_from(gear + 1).unwrap_or(i8::MAX))
    }

    /// Factor 0..1 on the torques at the gearbox input: the ramps of a
    /// shift, 0 with no gear engaged, 1 otherwise.
    pub(crate) fn torque_factor(&self) -> f64 {
        let Some(shift) = self.shift else {
            return if self.gear.is_some() { 1.0 } else { 0.0 };
        };
        match self.phase() {
            Some(ShiftPhase::TorqueDown) => 1.0 - shift.elapsed_s / self.torque_ramp_time_s,
            Some(ShiftPhase::TorqueUp) => ((shift.elapsed_s
                - (self.shift_time_s - self.torque_ramp_time_s))
                / self.torque_ramp_time_s)
                .clamp(0.0, 1.0),
            Some(ShiftPhase::Neutral) | None => 0.0,
        }
    }

    /// Output torque in N·m for `input_torque_nm` through `ratio`: the mesh
    /// losses reduce the driving torque and increase the drag when the
    /// output drives the input.
    pub(crate) fn output_torque_nm(&self, input_torque_nm: f64, ratio: f64) -> f64 {
        if input_torque_nm >= 0.0 {
            input_torque_nm * ratio * self.efficiency
        } else {
            input_torque_nm * ratio / self.efficiency
        }
    }

    fn desired_gear(&self, inputs: &ShiftInputs) -> Option<usize> {
        if !inputs.drive {
            return None;
        }
        let Some(gear) = self.gear else {
            return Some(self.gear_for_speed(inputs));
        };
        let input_speed = self.ratios[gear] * inputs.output_speed_rad_s;
        Some(match inputs.clutch {
            ClutchState::Launching | ClutchState::Engaging => gear,
            ClutchState::Open if input_speed < inputs.idle_speed_rad_s => {
                self.gear_for_speed(inputs)
            }
            ClutchState::Open | ClutchState::Locked => {
                if self.time_in_gear_s < self.min_time_in_gear_s {
                    gear
                } else {
                    self.scheduled_gear(gear, inputs)
                }
            }
        })
    }

    /// Up or down when the input speed leaves the band: at least one gear,
    /// more when the gear selected for the speed is further away (skip
    /// shifts), never below the start gear.
    fn scheduled_gear(&self, gear: usize, inputs: &ShiftInputs) -> usize {
        let input_speed = self.ratios[gear] * inputs.output_speed_rad_s;
        let (down, up) = self.thresholds(inputs.load);
        if input_speed > up && gear + 1 < self.ratios.len() {
            self.gear_for_speed(inputs).max(gear + 1)
        } else if input_speed < down && gear > self.start_gear {
            self.gear_for_speed(inputs).min(gear - 1)
        } else {
            gear
        }
    }

    /// The highest gear (not below the start gear) that puts the input speed
    /// into the lower part of the band, or the next higher gear when that
    /// one would be above the upshift speed; the start gear when none does.
    fn gear_for_speed(&self, inputs: &ShiftInputs) -> usize {
        let (down, up) = self.thresholds(inputs.load);
        let lower = down + SELECTION_BAND_FRACTION * (up - down);
        let speed = |gear: usize| self.ratios[gear] * inputs.output_speed_rad_s;
        let Some(gear) = (self.start_gear..self.ratios.len())
            .rev()
            .find(|&gear| speed(gear) >= lower)
        else {
            return self.start_gear;
        };
        let higher = gear + 1;
        if speed(gear) > up && higher < self.ratios.len() && speed(higher) >= down {
            higher
        } else {
            gear
        }
    }

    /// (downshift, upshift) input speeds in rad/s at `load`.
    fn thresholds(&self, load: f64) -> (f64, f64) {
        let load = load.clamp(0.0, 1.0);
        let lerp = |low: f64, full: f64| low + load * (full - low);
        (
            lerp(self.downshift_low_rad_s, self.downshift_full_rad_s),
            lerp(self.upshift_low_rad_s, self.upshift_full_rad_s),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gearbox() -> Gearbox {
        Gearbox::new(&GearboxConfig {
            ratios: vec![3.0, 2.0, 1.0],
            efficiency: 0.95,
            input_inertia_kgm2: 0.1,
            start_gear: 1,
            shift_time_s: 0.6,
            torque_ramp_time_s: 0.1,
            min_time_in_gear_s: 1.0,
            upshift_speed_low_load_rpm: 1500.0,
            upshift_speed_full_load_rpm: 2000.0,
            downshift_speed_low_load_rpm: 700.0,
            downshift_speed_full_load_rpm: 900.0,
        })
    }

    fn inputs(output_speed_rpm: f64, clutch: ClutchState) -> ShiftInputs {
        ShiftInputs {
            drive: true,
            load: 0.0,
            output_speed_rad_s: rpm_to_rad_s(output_speed_rpm),
            clutch,
            idle_speed_rad_s: rpm_to_rad_s(600.0),
        }
    }

    fn run(gearbox: &mut Gearbox, inputs: &ShiftInputs, duration_s: f64) {
        for _ in 0..(duration_s * 1e4).round() as usize {
            gearbox.update(inputs, 1e-4);
        }
    }

    #[test]
    fn engages_the_start_gear_from_neutral_without_torque_down() {
        let mut gearbox = gearbox();
        let standstill = inputs(0.0, ClutchState::Open);
        gearbox.update(&standstill, 1e-4);
        assert_eq!(gearbox.phase(), Some(ShiftPhase::Neutral));
        assert!(!gearbox.in_drive());
        // Neutral phase (0.4 s) and torque ramp-up (0.1 s), no ramp-down.
        run(&mut gearbox, &standstill, 0.49);
        assert!(gearbox.shifting());
        run(&mut gearbox, &standstill, 0.02);
        assert_eq!(gearbox.gear_number(), 1);
        assert!(!gearbox.shifting());
        assert!(gearbox.in_drive());
        assert_eq!(gearbox.torque_factor(), 1.0);
    }

    #[test]
    fn shifts_up_with_phases_and_torque_ramps() {
        let mut gearbox = gearbox();
        run(&mut gearbox, &inputs(0.0, ClutchState::Open), 2.0);
        // 1st gear at 600 rpm output: input 1800 rpm > 1500 rpm upshift.
        let fast = inputs(600.0, ClutchState::Locked);
        gearbox.update(&fast, 1e-4);
        assert_eq!(gearbox.phase(), Some(ShiftPhase::TorqueDown));
        assert_eq!(gearbox.gear_number(), 1);
        run(&mut gearbox, &fast, 0.05);
        assert!((gearbox.torque_factor() - 0.5).abs() < 0.01);
        run(&mut gearbox, &fast, 0.1);
        assert_eq!(gearbox.phase(), Some(ShiftPhase::Neutral));
        assert_eq!(gearbox.gear_number(), 0);
        assert_eq!(gearbox.torque_factor(), 0.0);
        run(&mut gearbox, &fast, 0.4);
        assert_eq!(gearbox.phase(), Some(ShiftPhase::TorqueUp));
        assert_eq!(gearbox.gear_number(), 2);
        run(&mut gearbox, &fast, 0.1);
        assert!(!gearbox.shifting());
        assert_eq!(gearbox.gear_number(), 2);
        assert!(gearbox.in_drive());
    }

    #[test]
    fn waits_the_minimum_time_in_gear_and_never_shifts_while_slipping() {
        let mut gearbox = gearbox();
        run(&mut gearbox, &inputs(0.0, ClutchState::Open), 0.6);
        run(&mut gearbox, &inputs(600.0, ClutchState::Launching), 2.0);
        assert_eq!(gearbox.gear_number(), 1);
        assert!(!gearbox.shifting());
        run(&mut gearbox, &inputs(600.0, ClutchState::Engaging), 2.0);
        assert!(!gearbox.shifting());
    }

    #[test]
    fn open_clutch_at_low_input_speed_goes_back_to_the_start_gear() {
        let mut gearbox = gearbox();
        // From neutral at 800 rpm output: 3rd gives 800 rpm, below the
        // selection point 700 + 0.25 · 800 = 900 rpm; 2nd gives 1600 rpm,
        // above the 1500 rpm upshift speed, so 3rd it is.
        run(&mut gearbox, &inputs(800.0, ClutchState::Open), 1.0);
        assert_eq!(gearbox.gear_number(), 3);
        run(&mut gearbox, &inputs(100.0, ClutchState::Open), 1.0);
        assert_eq!(gearbox.gear_number(), 1);
    }

    #[test]
    fn efficiency_reduces_drive_and_increases_drag() {
        let gearbox = gearbox();
        assert!((gearbox.output_torque_nm(100.0, 2.0) - 190.0).abs() < 1e-9);
        assert!((gearbox.output_torque_nm(-100.0, 2.0) + 200.0 / 0.95).abs() < 1e-9);
    }

    #[test]
    fn drive_off_goes_to_neutral() {
        let mut gearbox = gearbox();
        run(&mut gearbox, &inputs(0.0, ClutchState::Open), 1.0);
        let mut off = inputs(0.0, ClutchState::Open);
        off.drive = false;
        run(&mut gearbox, &off, 1.0);
        assert_eq!(gearbox.gear_number(), 0);
        assert!(!gearbox.shifting());
        assert!(!gearbox.in_drive());
        assert_eq!(gearbox.torque_factor(), 0.0);
    }

    #[test]
    fn says_when_a_shift_is_near() {
        let mut gearbox = gearbox();
        assert!(!gearbox.shift_near(1e-3), "no update yet");
        // Engaging 1st from neutral: the neutral phase (0.1 .. 0.5 s) is not
        // transient until 2 ms before its end, the torque ramp-up is.
        gearbox.update(&inputs(0.0, ClutchState::Open), 1e-4);
        assert_eq!(gearbox.phase(), Some(ShiftPhase::Neutral));
        assert!(!gearbox.shift_near(1e-3));
        run(&mut gearbox, &inputs(0.0, ClutchState::Open), 0.397);
        assert!(!gearbox.shift_near(1e-3));
        run(&mut gearbox, &inputs(0.0, ClutchState::Open), 0.002);
        assert!(gearbox.shift_near(1e-3));
        run(&mut gearbox, &inputs(0.0, ClutchState::Open), 0.05);
        assert_eq!(gearbox.phase(), Some(ShiftPhase::TorqueUp));
        assert!(gearbox.shift_near(1e-3));
        run(&mut gearbox, &inputs(0.0, ClutchState::Open), 0.2);
        assert_eq!(gearbox.gear_number(), 1);
        // In 1st at 300 rpm output (900 rpm input, in the band): the minimum
        // time in gear (1 s) runs out within the horizon only at its end.
        let steady = inputs(300.0, ClutchState::Locked);
        while gearbox.time_in_gear_s < gearbox.min_time_in_gear_s - 2e-3 {
            gearbox.update(&steady, 1e-4);
            assert!(!gearbox.shift_near(1e-3), "{}", gearbox.time_in_gear_s);
        }
        run(&mut gearbox, &steady, 1.5e-3);
        assert!(gearbox.shift_near(1e-3), "{}", gearbox.time_in_gear_s);
        run(&mut gearbox, &steady, 0.01);
        assert!(!gearbox.shift_near(1e-3), "in the band, at constant speed");
        // Accelerating at 1000 rpm/s output toward the 1500 rpm upshift
        // (500 rpm output): near once the extrapolation crosses it.
        gearbox.update(&inputs(489.9, ClutchState::Locked), 1e-4);
        let mut speed_rpm = 490.0;
        let mut near_at_rpm = None;
        while gearbox.gear_number() == 1 && speed_rpm < 520.0 {
            gearbox.update(&inputs(speed_rpm, ClutchState::Locked), 1e-4);
            if near_at_rpm.is_none() && gearbox.shift_near(1e-3) {
                near_at_rpm = Some(speed_rpm);
            }
            speed_rpm += 0.1;
        }
        let near_at_rpm = near_at_rpm.unwrap();
        // 2 ms ahead at 1000 rpm/s is 2 rpm of output, 6 rpm of input.
        assert!((498.0..500.0).contains(&near_at_rpm), "{near_at_rpm}");
    }
}

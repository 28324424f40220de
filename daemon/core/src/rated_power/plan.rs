//! One test of Table 7.1 as a plan and a state machine.
//!
//! **Plan** ([`TestPlan`]): a schedule and the time full accelerator begins. With an initial
//! speed `v0 > 0`: accelerate on the level at `approach_acceleration_mps2` to `v0` (rounded up
//! to whole seconds), ramp the gradient from 0 to the test's over `gradient_ramp_s` at `v0`,
//! hold `v0` on the gradient for `hold_s` — all with the configured closed-loop driver — then
//! full accelerator ([`FullLoadDriver`]) for at most `max_full_load_s`. With `v0 = 0` the
//! vehicle stands on the gradient for `hold_s`, then full accelerator. The approach runs on
//! the level so that the vehicle reaches `v0` even where the powertrain could not accelerate
//! to it on the gradient (a weak one then cannot hold `v0` and slows while its driver is at
//! full accelerator: the start speed is in the result).
//!
//! **State machine** ([`TestMonitor`]): fed every completed control step; before full
//! accelerator it only watches, from then on it feeds the [`PowerTrace`] and ends the test,
//! first of: the power has **clearly peaked** (the best 5 Hz value with COV below 2 % has not
//! risen by more than `peak_rise_percent` for `peak_settle_s`, and the vehicle has not slowed
//! by more than [`PEAK_SLOWDOWN_KMH`] over that time: a vehicle losing speed at full
//! accelerator is about to shift down, and the lower gear may give more power), the vehicle
//! reached `max_speed_kmh`, or `max_full_load_s` passed.

use serde::Serialize;

use super::evaluation::{PowerBlock, PowerTrace, RAW_RATE_HZ, SAMPLES_PER_BLOCK};
use super::settings::RatedPowerSettings;
use crate::chassis::Drivetrain;
use crate::controller::{Controller, ControllerError, StepRecord};
use crate::driver::{Driver, DriverConfig, FullLoadDriver};
use crate::evaluation::Tolerance;
use crate::schedule::{Schedule, ScheduleError};
use crate::units::{kmh_to_mps, mps_to_kmh};
use crate::vehicle::GenericVehicle;

/// One test condition of Table 7.1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TestCondition {
    /// Initial vehicle speed, km/h.
    pub initial_speed_kmh: f64,
    /// Constant road gradient, %.
    pub gradient_percent: f64,
}

/// A vehicle that slowed by more than this over the settling time has not "clearly peaked",
/// km/h.
pub const PEAK_SLOWDOWN_KMH: f64 = 0.5;

/// The nine tests of Table 7.1 in the report's numbering (test #1 first): initial speed 0, 30,
/// 60 km/h, each on 0, 2 and 6 %.
pub const TABLE_7_1: [TestCondition; 9] = {
    const fn c(initial_speed_kmh: f64, gradient_percent: f64) -> TestCondition {
        TestCondition {
            initial_speed_kmh,
            gradient_percent,
        }
    }
    [
        c(0.0, 0.0),
        c(0.0, 2.0),
        c(0.0, 6.0),
        c(30.0, 0.0),
        c(30.0, 2.0),
        c(30.0, 6.0),
        c(60.0, 0.0),
        c(60.0, 2.0),
        c(60.0, 6.0),
    ]
};

/// The schedule of one test and when full accelerator begins.
#[derive(Debug, Clone, PartialEq)]
pub struct TestPlan {
    /// The test condition.
    pub condition: TestCondition,
    /// Target speed and gradient over the test (the speed target of the full-load phase is
    /// the initial speed: only the gradient matters there).
    pub schedule: Schedule,
    /// Test time at which full accelerator begins, s.
    pub full_load_from_s: f64,
}

impl TestPlan {
    /// The plan of `condition` with `settings` (see the module doc).
    pub fn new(
        condition: TestCondition,
        settings: &RatedPowerSettings,
    ) -> Result<Self, ScheduleError> {
        let v0 = kmh_to_mps(condition.initial_speed_kmh);
        let g = condition.gradient_percent;
        let mut knots: Vec<(f64, f64, f64)> = Vec::new();
        if v0 > 0.0 {
            let approach_s = (v0 / settings.approach_acceleration_mps2).ceil();
            knots.push((0.0, 0.0, 0.0));
            knots.push((approach_s, v0, 0.0));
            if settings.gradient_ramp_s > 0.0 {
                knots.push((approach_s + settings.gradient_ramp_s, v0, g));
            }
        } else {
            knots.push((0.0, 0.0, g));
        }
        let hold_from_s = knots.last().map_or(0.0, |k| k.0);
        let full_load_from_s = hold_from_s + settings.hold_s;
        if settings.hold_s > 0.0 {
            knots.push((full_load_from_s, v0, g));
        }
        knots.push((full_load_from_s + settings.max_full_load_s, v0, g));
        let schedule = Schedule::new(
            format!(
                "rated power {} km/h, {} %",
                condition.initial_speed_kmh, condition.gradient_percent
            ),
            knots.iter().map(|k| k.0).collect(),
            knots.iter().map(|k| k.1).collect(),
            knots.iter().map(|k| k.2).collect(),
        )?;
        Ok(Self {
            condition,
            schedule,
            full_load_from_s,
        })
    }

    /// The controller that drives this test: the generic vehicle of the declared power, the
    /// configured driver until [`Self::full_load_from_s`], full accelerator from then on.
    pub fn controller(
        &self,
        vehicle: GenericVehicle,
        drivetrain: Drivetrain,
        driver: &DriverConfig,
        tolerance: Tolerance,
        dt_s: f64,
    ) -> Result<Controller, ControllerError> {
        let mut controller = Controller::new(
            self.schedule.clone(),
            vehicle,
            drivetrain,
            driver,
            tolerance,
            dt_s,
        )?;
        let model = Controller::vehicle_model(&vehicle, controller.chassis());
        // The initial speed is held exactly, not gently as at cruise.
        let before = Driver::from_config(&driver.without_cruise(), model, tolerance)?;
        controller.set_driver(Driver::FullLoad(FullLoadDriver::new(
            before,
            self.full_load_from_s,
        )));
        Ok(controller)
    }
}

/// Why a test's full-accelerator phase ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TestEnd {
    /// The power has clearly peaked.
    Peaked,
    /// The vehicle reached the speed limit.
    SpeedLimit,
    /// The full-accelerator phase reached its longest time.
    TimeLimit,
}

/// Where a test is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TestPhase {
    /// Reaching and holding the initial speed with the closed-loop driver.
    Approach,
    /// Full accelerator, the power evaluated.
    FullLoad,
    /// Over.
    Ended(TestEnd),
}

/// The state machine of one test (see the module doc).
#[derive(Debug, Clone)]
pub struct TestMonitor {
    condition: TestCondition,
    full_load_from_s: f64,
    max_full_load_s: f64,
    max_speed_mps: f64,
    settle_blocks: usize,
    rise_factor: f64,
    phase: TestPhase,
    trace: PowerTrace,
    /// The best steady 5 Hz mean so far, W, and the index of the 5 Hz value at which it last
    /// rose by more than the rise tolerance.
    best: Option<(f64, usize)>,
    /// Vehicle speed at the end of each 5 Hz value, m/s.
    block_speeds_mps: Vec<f64>,
    start_speed_mps: Option<f64>,
    /// Control steps at full accelerator and their length, s.
    full_load_steps: u64,
    dt_s: f64,
}

impl TestMonitor {
    /// A monitor for `plan`'s test.
    pub fn new(plan: &TestPlan, settings: &RatedPowerSettings) -> Self {
        let block_s = SAMPLES_PER_BLOCK as f64 / RAW_RATE_HZ;
        Self {
            condition: plan.condition,
            full_load_from_s: plan.full_load_from_s,
            max_full_load_s: settings.max_full_load_s,
            max_speed_mps: kmh_to_mps(settings.max_speed_kmh),
            settle_blocks: (settings.peak_settle_s / block_s).round() as usize,
            rise_factor: 1.0 + settings.peak_rise_percent / 100.0,
            phase: TestPhase::Approach,
            trace: PowerTrace::new(),
            best: None,
            block_speeds_mps: Vec::new(),
            start_speed_mps: None,
            full_load_steps: 0,
            dt_s: 0.0,
        }
    }

    /// Where the test is.
    pub fn phase(&self) -> TestPhase {
        self.phase
    }

    /// Takes a completed control step of `dt_s`; returns the end once the test is over.
    pub fn record(&mut self, step: &StepRecord, dt_s: f64) -> Option<TestEnd> {
        if let TestPhase::Ended(end) = self.phase {
            return Some(end);
        }
        if step.command.time_s < self.full_load_from_s - 1e-9 {
            return None;
        }
        if self.phase == TestPhase::Approach {
            self.phase = TestPhase::FullLoad;
            // The speed at the start of the step that begins full load.
            self.start_speed_mps =
                Some(step.chassis.speed_mps - step.chassis.acceleration_mps2 * dt_s);
        }
        self.full_load_steps += 1;
        self.dt_s = dt_s;
        let full_load_s = self.full_load_s();
        if self.trace.add_step(step.chassis.wheel_work_j, dt_s) {
            self.block_speeds_mps.push(step.chassis.speed_mps);
            self.update_best();
        }
        let end = if self.peaked() {
            Some(TestEnd::Peaked)
        } else if step.chassis.speed_mps >= self.max_speed_mps {
            Some(TestEnd::SpeedLimit)
        } else if full_load_s >= self.max_full_load_s - 1e-9 {
            Some(TestEnd::TimeLimit)
        } else {
            None
        };
        if let Some(end) = end {
            self.phase = TestPhase::Ended(end);
        }
        end
    }

    /// The best steady value has not risen for the settling time and the vehicle has not
    /// slowed over it.
    fn peaked(&self) -> bool {
        let n = self.block_speeds_mps.len();
        let Some((_, at)) = self.best else {
            return false;
        };
        n > at + self.settle_blocks
            && self.block_speeds_mps[n - 1]
                >= self.block_speeds_mps[n - 1 - self.settle_blocks] - kmh_to_mps(PEAK_SLOWDOWN_KMH)
    }

    /// Time at full accelerator so far, s.
    fn full_load_s(&self) -> f64 {
        self.full_load_steps as f64 * self.dt_s
    }

    fn update_best(&mut self) {
        let index = self.trace.blocks().len() - 1;
        let block = self.trace.blocks()[index];
        if !block.steady() {
            return;
        }
        self.best = match self.best {
            None => Some((block.mean_w, index)),
            Some((best, _)) if block.mean_w > best * self.rise_factor => {
                Some((block.mean_w, index))
            }
            Some((best, at)) => Some((best.max(block.mean_w), at)),
        };
    }

    /// The test's result (also for a test stopped before its end: `end` is then `None`).
    pub fn result(&self) -> TestResult {
        TestResult {
            condition: self.condition,
            end: match self.phase {
                TestPhase::Ended(end) => Some(end),
                _ => None,
            },
            start_speed_kmh: self.start_speed_mps.map(mps_to_kmh),
            full_load_s: self.full_load_s(),
            trace: self.trace.clone(),
        }
    }
}

/// What one test gave.
#[derive(Debug, Clone, PartialEq)]
pub struct TestResult {
    /// The test condition.
    pub condition: TestCondition,
    /// How its full-accelerator phase ended (`None`: it did not end by the rules).
    pub end: Option<TestEnd>,
    /// Vehicle speed when full accelerator began, km/h (`None`: it never began).
    pub start_speed_kmh: Option<f64>,
    /// Length of the full-accelerator phase, s.
    pub full_load_s: f64,
    /// Raw and 5 Hz power of the full-accelerator phase.
    pub trace: PowerTrace,
}

/// The numbers of one test for `rated_power.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TestSummary {
    /// Initial vehicle speed, km/h.
    pub initial_speed_kmh: f64,
    /// Road gradient, %.
    pub gradient_percent: f64,
    /// Highest raw 100 Hz `P_sys_raw`, kW (the naive peak).
    pub peak_raw_kw: f64,
    /// The test's rated-power candidate, the highest 5 Hz mean with COV below 2 %, kW.
    pub rated_candidate_kw: Option<f64>,
    /// When the candidate's 5 Hz window ended, s from the start of full accelerator.
    pub time_s: Option<f64>,
    /// The candidate's COV.
    pub candidate_cov: Option<f64>,
    /// Largest COV among the 5 Hz values of at least half the highest 5 Hz mean.
    pub max_cov: Option<f64>,
    /// Vehicle speed when full accelerator began, km/h.
    pub start_speed_kmh: Option<f64>,
    /// Length of the full-accelerator phase, s.
    pub full_load_s: f64,
    /// How the full-accelerator phase ended.
    pub end: Option<TestEnd>,
}

impl TestResult {
    /// The test's candidate.
    pub fn candidate(&self) -> Option<PowerBlock> {
        self.trace.candidate()
    }

    /// The numbers for the result file.
    pub fn summary(&self) -> TestSummary {
        let candidate = self.candidate();
        TestSummary {
            initial_speed_kmh: self.condition.initial_speed_kmh,
            gradient_percent: self.condition.gradient_percent,
            peak_raw_kw: self.trace.peak_raw_w() / 1e3,
            rated_candidate_kw: candidate.map(|c| c.mean_w / 1e3),
            time_s: candidate.map(|c| c.time_s),
            candidate_cov: candidate.map(|c| c.cov),
            max_cov: self.trace.max_cov(),
            start_speed_kmh: self.start_speed_kmh,
            full_load_s: self.full_load_s,
            end: self.end,
        }
    }
}

/// The rated power the tests determine: the highest candidate of all, kW (`None`: no test
/// had a 5 Hz value with COV below 2 %).
pub fn determined_kw(results: &[TestResult]) -> Option<f64> {
    results
        .iter()
        .filter_map(TestResult::candidate)
        .map(|c| c.mean_w / 1e3)
        .max_by(f64::total_cmp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ideal;

    #[test]
    fn table_7_1_has_the_nine_conditions_in_the_reports_order() {
        let speeds: Vec<f64> = TABLE_7_1.iter().map(|c| c.initial_speed_kmh).collect();
        let gradients: Vec<f64> = TABLE_7_1.iter().map(|c| c.gradient_percent).collect();
        assert_eq!(speeds, [0.0, 0.0, 0.0, 30.0, 30.0, 30.0, 60.0, 60.0, 60.0]);
        assert_eq!(gradients, [0.0, 2.0, 6.0, 0.0, 2.0, 6.0, 0.0, 2.0, 6.0]);
    }

    #[test]
    fn plan_approaches_on_the_level_then_ramps_the_gradient_and_holds() {
        let settings = RatedPowerSettings::default();
        // 60 km/h at 0.5 m/s²: 33.3 s, rounded up to 34 s; ramp 3 s; hold 5 s.
        let plan = TestPlan::new(TABLE_7_1[8], &settings).unwrap();
        assert_eq!(plan.full_load_from_s, 42.0);
        let points: Vec<(f64, f64, f64)> = plan.schedule.points().collect();
        let v0 = 60.0 / 3.6;
        assert_eq!(
            points,
            [
                (0.0, 0.0, 0.0),
                (34.0, v0, 0.0),
                (37.0, v0, 6.0),
                (42.0, v0, 6.0),
                (102.0, v0, 6.0)
            ]
        );
        // From standstill: stand on the gradient for the hold, then full load.
        let plan = TestPlan::new(TABLE_7_1[2], &settings).unwrap();
        assert_eq!(plan.full_load_from_s, 5.0);
        let points: Vec<(f64, f64, f64)> = plan.schedule.points().collect();
        assert_eq!(points, [(0.0, 0.0, 6.0), (5.0, 0.0, 6.0), (65.0, 0.0, 6.0)]);
    }

    /// Drives `plan` with the ideal powertrain (exactly the rated power at the wheel hubs
    /// times 0.95², above 5 m/s) to the monitor's end.
    fn drive_ideal(rated_kw: f64, condition: TestCondition) -> TestResult {
        let settings = RatedPowerSettings::default();
        let plan = TestPlan::new(condition, &settings).unwrap();
        let vehicle = GenericVehicle::from_rated_power_kw(rated_kw).unwrap();
        let drivetrain = Drivetrain::default();
        let dt_s = 0.01;
        let mut controller = plan
            .controller(
                vehicle,
                drivetrain,
                &DriverConfig::default(),
                Tolerance::default(),
                dt_s,
            )
            .unwrap();
        let model = Controller::vehicle_model(&vehicle, controller.chassis());
        let mut monitor = TestMonitor::new(&plan, &settings);
        while !controller.finished() {
            let command = controller.command();
            if controller.time_s() >= plan.full_load_from_s {
                assert_eq!(command.pedals.accelerator, 1.0);
            }
            let speed = controller.chassis().speed_mps();
            let torque = ideal::shaft_torque_nm(&model, &drivetrain, command.pedals, speed);
            let step = controller.advance(torque);
            if monitor.record(&step, dt_s).is_some() {
                break;
            }
        }
        monitor.result()
    }

    #[test]
    fn the_ideal_powertrain_gives_its_rated_power_and_the_test_ends_once_peaked() {
        for condition in [TABLE_7_1[0], TABLE_7_1[5], TABLE_7_1[8]] {
            let result = drive_ideal(200.0, condition);
            let candidate = result.candidate().unwrap();
            // The ideal force is set from the speed at the step's start, the work is done at
            // its mean speed: high by a·dt/(2v), 0.2 % just above the corner speed (2 m/s² at
            // 5 m/s), where the launch has its best value.
            assert!(
                (candidate.mean_w - 200e3).abs() < 0.0025 * 200e3,
                "{condition:?}: {candidate:?}"
            );
            assert_eq!(result.end, Some(TestEnd::Peaked), "{condition:?}");
            // The best value comes within the first 5 Hz values above the corner speed;
            // 8 s later the test is over.
            assert!(
                result.full_load_s > 8.0 && result.full_load_s < 12.0,
                "{condition:?}: {}",
                result.full_load_s
            );
        }
        // 30 km/h held on 6 % before full accelerator (the driver holds within 1 km/h).
        let held = drive_ideal(200.0, TABLE_7_1[5]).start_speed_kmh.unwrap();
        assert!((held - 30.0).abs() < 1.0, "{held}");
    }

    #[test]
    fn a_rising_power_runs_to_the_time_or_speed_limit() {
        let settings = RatedPowerSettings {
            max_full_load_s: 3.0,
            ..RatedPowerSettings::default()
        };
        let plan = TestPlan::new(TABLE_7_1[6], &settings).unwrap();
        let mut monitor = TestMonitor::new(&plan, &settings);
        let mut step = StepRecord {
            command: Default::default(),
            time_s: 0.0,
            target: plan.schedule.target(0.0),
            shaft_torque_nm: 0.0,
            chassis: Default::default(),
            envelope: crate::evaluation::EnvelopeState::Inside,
        };
        step.chassis.speed_mps = 20.0;
        let mut end = None;
        for k in 0..1000 {
            step.command.time_s = plan.full_load_from_s + k as f64 * 0.01;
            // 1 % more power every 5 Hz value: never "peaked".
            step.chassis.wheel_work_j = 100e3 * (1.01f64).powi(k / 20) * 0.01;
            end = monitor.record(&step, 0.01);
            if end.is_some() {
                assert_eq!(k, 299);
                break;
            }
        }
        assert_eq!(end, Some(TestEnd::TimeLimit));
        let mut monitor = TestMonitor::new(&plan, &settings);
        step.command.time_s = plan.full_load_from_s;
        step.chassis.speed_mps = 25.0;
        assert_eq!(monitor.record(&step, 0.01), Some(TestEnd::SpeedLimit));
        // Before full load the monitor only watches.
        let mut monitor = TestMonitor::new(&plan, &settings);
        step.command.time_s = 1.0;
        assert_eq!(monitor.record(&step, 0.01), None);
        assert_eq!(monitor.phase(), TestPhase::Approach);
    }
}

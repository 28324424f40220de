//! Edge: the rated-power procedure (report ch. 7, `ptbd rated-power`) against a bed. The pure
//! parts — the nine tests' plans, the per-test state machine, eq. 12-14, the iteration — are
//! [`ptbd_core::rated_power`]; here each test is preconditioned over the link
//! ([`BedLink::precondition`]: storage to the configured SOC, the system warm) and driven
//! through the same loop as every run ([`runner::run`], the controlled stop included: a test
//! that has peaked ends with the stop ramp, so the vehicle stands for the next
//! preconditioning); the results go to `rated_power.json` and `rated_power.html`.

use crate::stop::StopFlags;

use crate::link::{BedLink, LinkError};
use crate::runner;
use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptbd_config::run::RunConfig;
use ptbd_core::controller::ControllerError;
use ptbd_core::rated_power::{
    determined_kw, Iteration, IterationStep, Next, RatedPowerSettings, TestCondition, TestMonitor,
    TestPlan, TestResult, TestSummary, TABLE_7_1,
};
use ptbd_core::schedule::ScheduleError;
use ptbd_core::vehicle::GenericVehicle;
use ptbd_record::RunInfo;
use ptbd_report::rated_power::{IterationRun, Outcome, Preconditioning, TestRun};

/// What the procedure reports while it runs.
pub enum Progress<'a> {
    /// A test is over.
    Test {
        /// Iteration, from 1.
        iteration: usize,
        /// Test number of Table 7.1, from 1.
        number: usize,
        /// Its numbers.
        summary: &'a TestSummary,
    },
    /// An iteration is over.
    Iteration {
        /// Iteration, from 1.
        iteration: usize,
        /// Its declared and determined values.
        step: &'a IterationStep,
    },
}

/// Why the procedure did not complete.
#[derive(Debug, thiserror::Error)]
pub enum RatedPowerError {
    /// The settings make no schedule for a test.
    #[error("{source}")]
    Plan {
        /// Test number of Table 7.1.
        number: usize,
        /// Why the test's schedule is invalid.
        source: ScheduleError,
    },
    /// The configuration makes no controller for a test (its loop step, its driver).
    #[error("{source}")]
    Controller {
        /// Test number of Table 7.1.
        number: usize,
        /// Why the controller could not be made.
        source: ControllerError,
    },
    /// The declared rated power has no generic vehicle.
    #[error("declared rated power: {0}")]
    DeclaredPower(#[source] ptbd_core::vehicle::RatedPowerError),
    /// The bed or the link failed.
    #[error("test {number} ({speed_kmh} km/h, {gradient_percent} %): {error}")]
    Link {
        /// Test number of Table 7.1.
        number: usize,
        /// Initial speed, km/h.
        speed_kmh: f64,
        /// Gradient, %.
        gradient_percent: f64,
        /// What failed.
        error: LinkError,
    },
    /// A signal stopped the procedure.
    #[error("interrupted by a signal during test {0}")]
    Interrupted(usize),
    /// No test of an iteration had a 5 Hz value with COV below 2 %.
    #[error("declared {0} kW: no test had a 5 Hz value with COV below 2 %, no rated power")]
    NoCandidate(f64),
}

/// Preconditions the bed for a test (report 7.1): the storage to the configured SOC, then the
/// system warm. A bed without storage or without thermal state (its status says so) skips
/// the command and says so.
pub fn precondition(
    link: &mut dyn BedLink,
    settings: &RatedPowerSettings,
) -> Result<Preconditioning, LinkError> {
    let status = link.precondition(&PreconditionCommand::Status)?;
    let mut done = Preconditioning {
        soc_before: status.storage_soc,
        soc_after: None,
        coolant_temperature_degc: None,
        not_applicable: Vec::new(),
    };
    let mut last: BedConditions = status;
    if status.storage_soc.is_some() {
        last = link.precondition(&PreconditionCommand::Soc {
            target: settings.soc_target,
            power_w: settings.soc_power_kw * 1e3,
        })?;
        done.soc_after = last.storage_soc;
    } else {
        done.not_applicable
            .push("storage SOC: the bed reports no storage".into());
    }
    if last.coolant_temperature_degc.is_some() {
        let warm = link.precondition(&PreconditionCommand::WarmUp)?;
        done.coolant_temperature_degc = warm.coolant_temperature_degc;
    } else {
        done.not_applicable
            .push("warm-up: the bed reports no thermal state".into());
    }
    Ok(done)
}

/// Preconditions the bed and drives one test with `vehicle` to its end (the controlled stop
/// after it); `info.run_id` is the test's run.
pub fn run_test(
    config: &RunConfig,
    vehicle: GenericVehicle,
    condition: TestCondition,
    link: &mut dyn BedLink,
    info: &RunInfo,
    signal: &StopFlags,
) -> Result<TestRun, RatedPowerError> {
    let settings = &config.rated_power;
    let number = TABLE_7_1
        .iter()
        .position(|c| *c == condition)
        .map_or(0, |i| i + 1);
    let link_error = |error| RatedPowerError::Link {
        number,
        speed_kmh: condition.initial_speed_kmh,
        gradient_percent: condition.gradient_percent,
        error,
    };
    let preconditioning = precondition(link, settings).map_err(link_error)?;
    let plan = TestPlan::new(condition, settings)
        .map_err(|source| RatedPowerError::Plan { number, source })?;
    let dt_s = config.dt_s();
    let mut controller = plan
        .controller(
            vehicle,
            config.drivetrain,
            &config.driver,
            config.tolerance,
            dt_s,
        )
        .map_err(|source| RatedPowerError::Controller { number, source })?;
    let mut monitor = TestMonitor::new(&plan, settings);
    let stop = StopFlags::default();
    let summary = runner::run(
        &mut controller,
        link,
        info,
        &config.loop_options(),
        &stop,
        None,
        |tick| {
            let ended = tick
                .step
                .as_ref()
                .is_some_and(|step| monitor.record(step, dt_s).is_some());
            if ended {
                stop.stop();
            }
            stop.follow(signal);
        },
    )
    .map_err(|e| link_error(e.error))?;
    if signal.any() {
        return Err(RatedPowerError::Interrupted(number));
    }
    Ok(TestRun {
        preconditioning,
        result: monitor.result(),
        soc_at_start: summary.storage_soc_start,
        clamped_setpoints: summary.clamped_setpoints,
    })
}

/// Runs the nine tests of Table 7.1 with the generic vehicle of `declared_kw`; the tests'
/// runs get the ids `info.run_id`, `info.run_id + 1`, ….
pub fn run_iteration(
    config: &RunConfig,
    declared_kw: f64,
    link: &mut dyn BedLink,
    info: &RunInfo,
    signal: &StopFlags,
    mut on_test: impl FnMut(usize, &TestSummary),
) -> Result<IterationRun, RatedPowerError> {
    let vehicle =
        GenericVehicle::from_rated_power_kw(declared_kw).map_err(RatedPowerError::DeclaredPower)?;
    let mut tests = Vec::with_capacity(TABLE_7_1.len());
    for (index, condition) in TABLE_7_1.iter().enumerate() {
        let test_info = RunInfo {
            run_id: info.run_id + index as u64,
            ..info.clone()
        };
        let test = run_test(config, vehicle, *condition, link, &test_info, signal)?;
        on_test(index + 1, &test.result.summary());
        tests.push(test);
    }
    let results: Vec<TestResult> = tests.iter().map(|t| t.result.clone()).collect();
    let determined_kw = determined_kw(&results).ok_or(RatedPowerError::NoCandidate(declared_kw))?;
    Ok(IterationRun {
        declared_kw,
        tests,
        determined_kw,
    })
}

/// The procedure: iterations of the nine tests from `declared_kw` until the determined value
/// agrees with the declared one within the tolerance or the largest count is reached.
pub fn determine(
    config: &RunConfig,
    declared_kw: f64,
    link: &mut dyn BedLink,
    info: &RunInfo,
    signal: &StopFlags,
    mut progress: impl FnMut(Progress<'_>),
) -> Result<Outcome, RatedPowerError> {
    let settings = &config.rated_power;
    let mut iteration = Iteration::new(settings.tolerance_percent, settings.max_iterations);
    let mut iterations = Vec::new();
    let mut declared = declared_kw;
    loop {
        let number = iterations.len() + 1;
        // Run ids of successive iterations never overlap (nine tests each).
        let info = RunInfo {
            run_id: info.run_id + 10 * (number as u64 - 1),
            ..info.clone()
        };
        let run = run_iteration(config, declared, link, &info, signal, |n, s| {
            progress(Progress::Test {
                iteration: number,
                number: n,
                summary: s,
            })
        })?;
        let next = iteration.record(declared, run.determined_kw);
        progress(Progress::Iteration {
            iteration: number,
            step: iteration.steps().last().expect("just recorded"),
        });
        iterations.push(run);
        match next {
            Next::Repeat(value) => declared = value,
            Next::Converged | Next::GaveUp => break,
        }
    }
    Ok(Outcome {
        iterations,
        converged: iteration.converged(),
    })
}

//! Edge: the rated-power procedure (report ch. 7, `ptbd rated-power`) against a bed. The pure
//! parts — the nine tests' plans, the per-test state machine, eq. 12-14, the iteration — are
//! [`ptbd_core::rated_power`]; here each test is preconditioned over the link
//! ([`BedLink::precondition`]: storage to the configured SOC, the system warm) and driven
//! through the same loop as every run ([`runner::run`], the controlled stop included: a test
//! that has peaked ends with the stop ramp, so the vehicle stands for the next
//! preconditioning); the results go to `rated_power.json` and `rated_power.html`.

pub mod html;

use crate::stop::StopFlags;
use std::path::Path;

use serde::Serialize;

use crate::link::{BedLink, LinkError};
use crate::runner::{self, RunInfo};
use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptbd_config::run::RunConfig;
use ptbd_core::rated_power::{
    determined_kw, Iteration, IterationStep, Next, RatedPowerSettings, TestCondition, TestMonitor,
    TestPlan, TestResult, TestSummary, TABLE_7_1,
};
use ptbd_core::vehicle::GenericVehicle;

/// What the bed did before a test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Preconditioning {
    /// Storage SOC before the SOC command (`None`: the bed reports no storage).
    pub soc_before: Option<f64>,
    /// Storage SOC the bed reported once done.
    pub soc_after: Option<f64>,
    /// Coolant temperature once warm, °C (`None`: the bed reports no thermal state).
    pub coolant_temperature_degc: Option<f64>,
    /// What did not apply and why (e.g. a conventional powertrain has no storage).
    pub not_applicable: Vec<String>,
}

/// One test of an iteration: its preconditioning, its result and the SOC the bed reported at
/// the test's first step.
#[derive(Debug, Clone)]
pub struct TestRun {
    /// What the bed did before the test.
    pub preconditioning: Preconditioning,
    /// The test's power trace and end.
    pub result: TestResult,
    /// Storage SOC in the telemetry of the test's first step.
    pub soc_at_start: Option<f64>,
    /// Set-points the limits clamped (0: the test's full accelerator stayed within them).
    pub clamped_setpoints: u64,
}

/// The nine tests with the generic vehicle of one declared value.
#[derive(Debug, Clone)]
pub struct IterationRun {
    /// The rated power the vehicle was built from, kW.
    pub declared_kw: f64,
    /// The nine tests, in Table 7.1's order.
    pub tests: Vec<TestRun>,
    /// The highest candidate of the nine, kW.
    pub determined_kw: f64,
}

/// The whole procedure.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Every iteration, the first with the manufacturer's declared value.
    pub iterations: Vec<IterationRun>,
    /// Whether the last iteration agreed within the tolerance.
    pub converged: bool,
}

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
    /// The configuration cannot build a test.
    #[error("{0}")]
    Config(String),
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
    let plan = TestPlan::new(condition, settings).map_err(RatedPowerError::Config)?;
    let dt_s = config.dt_s();
    let mut controller = plan
        .controller(
            vehicle,
            config.drivetrain,
            &config.driver,
            config.tolerance,
            dt_s,
        )
        .map_err(RatedPowerError::Config)?;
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
    let vehicle = GenericVehicle::from_rated_power_kw(declared_kw)
        .map_err(|e| RatedPowerError::Config(format!("declared rated power: {e}")))?;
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

/// `rated_power.json`.
#[derive(Debug, Clone, Serialize)]
pub struct RatedPowerFile {
    /// The manufacturer's declared rated power, kW.
    pub declared_kw: f64,
    /// The rated power the last iteration determined, kW.
    pub determined_kw: f64,
    /// Whether the last iteration agreed with its declared value within the tolerance.
    pub converged: bool,
    /// Tolerance of the iteration, % of the declared value.
    pub tolerance_percent: f64,
    /// Every iteration's declared and determined value.
    pub iterations: Vec<IterationStep>,
    /// The nine tests of the last iteration, in Table 7.1's order.
    pub tests: Vec<TestSummary>,
    /// What the bed did before each of those tests.
    pub preconditioning: Vec<Preconditioning>,
    /// Storage SOC at each of those tests' first step.
    pub soc_at_start: Vec<Option<f64>>,
    /// `lockstep` or `inproc`, and the bed.
    pub mode: String,
    /// Bed id.
    pub bed: String,
    /// The procedure's settings.
    pub settings: RatedPowerSettings,
}

impl RatedPowerFile {
    /// The file's content for an outcome.
    pub fn new(outcome: &Outcome, settings: &RatedPowerSettings, info: &RunInfo) -> Self {
        let last = outcome.iterations.last().expect("at least one iteration");
        Self {
            declared_kw: outcome.iterations[0].declared_kw,
            determined_kw: last.determined_kw,
            converged: outcome.converged,
            tolerance_percent: settings.tolerance_percent,
            iterations: outcome
                .iterations
                .iter()
                .map(|i| IterationStep {
                    declared_kw: i.declared_kw,
                    determined_kw: i.determined_kw,
                })
                .collect(),
            tests: last.tests.iter().map(|t| t.result.summary()).collect(),
            preconditioning: last
                .tests
                .iter()
                .map(|t| t.preconditioning.clone())
                .collect(),
            soc_at_start: last.tests.iter().map(|t| t.soc_at_start).collect(),
            mode: info.mode.clone(),
            bed: info.bed.clone(),
            settings: settings.clone(),
        }
    }
}

/// `summary.json` of the procedure as `ptbd serve` runs it: valid only if it converged and its
/// results were written ([`ptbd_core::outcome::procedure_verdict`]).
#[derive(Debug, Clone, Serialize)]
pub struct ProcedureSummary {
    /// `rated_power`.
    pub procedure: String,
    /// The run's id.
    pub run_id: String,
    /// The manufacturer's declared rated power, kW.
    pub declared_kw: f64,
    /// The rated power the last iteration determined, kW (none if no iteration ended).
    pub determined_kw: Option<f64>,
    /// Whether the last iteration agreed with its declared value within the tolerance.
    pub converged: bool,
    /// Whether the procedure ran to its end.
    pub completed: bool,
    /// Whether the result is valid.
    pub valid: bool,
    /// Why not.
    pub invalid_reasons: Vec<String>,
    /// The run's recording (the service's transitions), when it was written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<crate::summary::RecordingInfo>,
}

/// The procedure's result file.
pub const RESULT_JSON: &str = "rated_power.json";
/// The procedure's result page.
pub const RESULT_HTML: &str = "rated_power.html";

/// Writes `rated_power.json` and `rated_power.html` into `out`.
pub fn write(
    outcome: &Outcome,
    config: &RunConfig,
    info: &RunInfo,
    out: &Path,
) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let file = RatedPowerFile::new(outcome, &config.rated_power, info);
    let json = serde_json::to_string_pretty(&file).map_err(|e| e.to_string())? + "\n";
    crate::summary::write_atomic(&out.join(RESULT_JSON), &json)?;
    let page = html::page(outcome, &file)?;
    crate::summary::write_atomic(&out.join(RESULT_HTML), &page)
}

//! The rated-power procedure's results (report ch. 7): what each test and iteration gave
//! ([`Outcome`]), `rated_power.json` ([`RatedPowerFile`]) and the page `rated_power.html`
//! ([`html`]); `ptbd`'s `rated_power` runs the procedure against a bed.

pub mod html;

use std::path::Path;

use serde::Serialize;

use ptbd_config::run::RunConfig;
use ptbd_core::rated_power::{IterationStep, RatedPowerSettings, TestResult, TestSummary};
use ptbd_record::RunInfo;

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
) -> Result<(), crate::ReportError> {
    crate::file::create_dir(out)?;
    let file = RatedPowerFile::new(outcome, &config.rated_power, info);
    crate::file::write_json(&out.join(RESULT_JSON), &file)?;
    let page = html::page(outcome, &file)?;
    Ok(crate::file::write(&out.join(RESULT_HTML), &page)?)
}

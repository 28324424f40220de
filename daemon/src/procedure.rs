//! Edge: a test of one or more cycles against a bed, as one test with one run id. Before the
//! start the pre-test checks ([`ptbd_core::pretest`]); then a single cycle, the cold/soak/hot
//! sequence of `[sequence]` ([`ptbd_core::sequence::Sequence`]), or `--balance-soc`'s
//! attempts (the cycle repeated from an adjusted initial SOC,
//! [`ptbd_core::sequence::next_start_soc`], until it is charge-balanced or
//! `charge_balance.max_attempts`). Each cycle is recorded and evaluated in a directory of its
//! own (`cold/`, `hot/`, `attempt-<n>/`; a single cycle in the output directory itself); the
//! combined result is [`TestResult`], written as `test.json`.
//!
//! How a cycle is driven, and how a soak passes, is the [`TestBed`]'s: `ptbd run` through its
//! link, `ptbd serve` through its run (both in lock-step, where a soak passes in bed time: a
//! real-time bed never resumes a run it stopped, so a sequence's hot cycle could not go on).

use std::path::Path;

use serde::{Deserialize, Serialize};

use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptbd_core::pretest::{pretest_checks, Check};
use ptbd_core::sequence::{next_start_soc, weighted_work, Attempt, Cycle, Sequence, Stage};

use ptbd_config::run::{Built, RunConfig};
use ptbd_report::file::{self, FileError};
use ptbd_report::summary::Summary;

use crate::link::LinkError;

/// The combined result's file in the output directory.
pub const RESULT_FILE: &str = "test.json";

/// What a test needs of its bed.
pub trait TestBed {
    /// Carries out a preconditioning command; the bed's conditions when done.
    fn precondition(
        &mut self,
        command: &PreconditionCommand,
    ) -> Result<BedConditions, TestBedError>;
    /// Drives one cycle, recorded and evaluated in `dir` (its summary written there, saying
    /// whether the run is for `certification`).
    fn run_cycle(
        &mut self,
        dir: &Path,
        not_for_certification: Option<&str>,
    ) -> Result<Summary, TestBedError>;
    /// Soaks the bed for `duration_s` (engine off, standing); `false`: interrupted by a stop.
    fn soak(&mut self, duration_s: f64) -> Result<bool, TestBedError>;
}

/// Why a [`TestBed`] could not do what the test asked of it.
#[derive(Debug, thiserror::Error)]
pub enum TestBedError {
    /// The link failed or the bed refused (a preconditioning command, a soak, a step).
    #[error(transparent)]
    Link(#[from] LinkError),
    /// `ptbd run`: the cycle's session failed (the link, the recording, the evaluation), with
    /// its causes.
    #[error("{0:#}")]
    Session(anyhow::Error),
    /// `ptbd serve`: the cycle ended without a summary, for the run's reasons.
    #[error("{}", .reasons.join("; "))]
    NoSummary {
        /// Why, in the order the run gave them.
        reasons: Vec<String>,
    },
}

/// Why a test could not be driven to its end, or its result not written.
#[derive(Debug, thiserror::Error)]
pub enum TestError {
    /// The output directory could not be created, or `test.json` not written.
    #[error(transparent)]
    File(#[from] FileError),
    /// The bed did not answer the status request a test of several cycles starts with.
    #[error("the bed does not answer a status request: {0}")]
    Status(#[source] TestBedError),
    /// The soak before the cold cycle failed.
    #[error("cold soak: {0}")]
    ColdSoak(#[source] TestBedError),
    /// The soak between the cycles failed.
    #[error("soak: {0}")]
    Soak(#[source] TestBedError),
    /// The bed did not answer the status request before the hot cycle.
    #[error("hot start: {0}")]
    HotStart(#[source] TestBedError),
    /// A cycle of the sequence could not be driven.
    #[error("{cycle} cycle: {source}")]
    Cycle {
        /// `cold` or `hot`.
        cycle: &'static str,
        /// What failed.
        source: TestBedError,
    },
    /// The single cycle or an attempt of `--balance-soc` could not be driven, or the cycler's
    /// command failed.
    #[error(transparent)]
    Bed(TestBedError),
    /// `--balance-soc` on a bed that reports no storage SOC.
    #[error("--balance-soc: the bed reports no storage SOC")]
    NoStorageSoc,
    /// `--balance-soc`: an attempt's summary has no storage change (no end SOC or no charge
    /// balance).
    #[error("{attempt}: the cycle reported no storage change")]
    NoStorageChange {
        /// `attempt-<n>`.
        attempt: String,
    },
}

/// One cycle of the test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CycleResult {
    /// `cycle`, `cold`, `hot` or `attempt-<n>`.
    pub name: String,
    /// Its directory (recording, summary).
    pub directory: String,
    /// The bed's conditions at its start.
    pub start: BedConditions,
    /// Whether its schedule was driven to the end.
    pub completed: bool,
    /// Whether it is valid (its evaluation and its charge balance).
    pub valid: bool,
    /// System work, kWh (eq. 10).
    pub system_work_kwh: f64,
    /// Storage SOC at the start and the end of the cycle.
    pub storage_soc_start: Option<f64>,
    /// See `storage_soc_start`.
    pub storage_soc_end: Option<f64>,
    /// The charge balance (hybrids).
    pub charge_balance: Option<ptbd_core::sequence::ChargeBalance>,
    /// Why it is invalid.
    pub invalid_reasons: Vec<String>,
}

/// The sequence's own results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceResult {
    /// System work of the cold-start cycle, kWh.
    pub cold_system_work_kwh: Option<f64>,
    /// System work of the hot-start cycle, kWh.
    pub hot_system_work_kwh: Option<f64>,
    /// 0.14·W_cold + 0.86·W_hot, kWh (gtr No. 4 weighting), when both cycles completed.
    pub weighted_system_work_kwh: Option<f64>,
    /// Soak before the cold cycle, s.
    pub cold_soak_s: f64,
    /// Soak between the cycles, s.
    pub soak_s: f64,
    /// Whether the cold cycle started cold (the coolant temperature the bed reported).
    pub cold_start: Check,
}

/// What `test.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestResult {
    /// The test's run id (every cycle's recording carries it).
    pub run_id: String,
    /// A certification test whose pre-test checks all passed; `false`: not for certification.
    pub certification: bool,
    /// Why not, when not (`certification = false`, or the first pre-test check that failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub not_for_certification: Option<String>,
    /// The pre-test checks, each with its result and reason.
    pub pretest: Vec<Check>,
    /// The cycles in the order driven.
    pub cycles: Vec<CycleResult>,
    /// The sequence (a test with `[sequence]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<SequenceResult>,
    /// `--balance-soc`: every attempt's initial SOC and charge balance, in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub soc_attempts: Vec<Attempt>,
    /// Whether every planned cycle was driven to its end.
    pub completed: bool,
    /// Whether the test is valid: completed, every cycle (of the sequence; with
    /// `--balance-soc` the last attempt) valid.
    pub valid: bool,
    /// Why not.
    pub invalid_reasons: Vec<String>,
}

impl TestResult {
    /// A test of run `run_id` before anything is driven: its pre-test checks, whether it is
    /// for certification, nothing completed or valid yet.
    fn before_driving(run_id: u64, pretest: Vec<Check>, why_not: Option<String>) -> Self {
        Self {
            run_id: run_id.to_string(),
            certification: why_not.is_none(),
            not_for_certification: why_not,
            pretest,
            cycles: Vec::new(),
            sequence: None,
            soc_attempts: Vec::new(),
            completed: false,
            valid: false,
            invalid_reasons: Vec::new(),
        }
    }
}

impl std::fmt::Display for TestResult {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "test {}", self.run_id)?;
        for c in &self.pretest {
            let mark = if c.passed { "pass" } else { "FAIL" };
            writeln!(f, "  pre-test {:<20} {mark}: {}", c.name, c.reason)?;
        }
        for a in &self.soc_attempts {
            writeln!(
                f,
                "  SOC attempt  start {:.4} -> end {:.4}, ΔE {:+.3} kWh, {:.2} % of W_sys: {}",
                a.start_soc,
                a.end_soc,
                a.balance.storage_energy_change_kwh,
                100.0 * a.balance.ratio,
                if a.balance.passed {
                    "balanced"
                } else {
                    "not balanced"
                }
            )?;
        }
        for c in &self.cycles {
            writeln!(
                f,
                "  cycle {:<10} W_sys {:.3} kWh, {}",
                c.name,
                c.system_work_kwh,
                if c.valid { "VALID" } else { "INVALID" }
            )?;
        }
        if let Some(s) = &self.sequence {
            if let Some(w) = s.weighted_system_work_kwh {
                writeln!(f, "  weighted work 0.14·W_cold + 0.86·W_hot = {w:.3} kWh")?;
            }
        }
        if let Some(why) = &self.not_for_certification {
            writeln!(f, "  not for certification: {why}")?;
        }
        if self.valid {
            write!(f, "  result VALID")
        } else {
            write!(f, "  result INVALID: {}", self.invalid_reasons.join("; "))
        }
    }
}

/// How the test is to be driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TestOptions {
    /// Repeat the cycle from an adjusted initial SOC until it is charge-balanced.
    pub balance_soc: bool,
}

/// Runs the test of `config` on `bed` into `out` and writes `out/test.json` (also when a
/// cycle fails after the pre-test checks: what was driven until then). What may run is the
/// caller's [`ptbd_core::outcome::admit`].
pub fn run_test(
    config: &RunConfig,
    built: &Built,
    bed: &mut dyn TestBed,
    out: &Path,
    run_id: u64,
    options: TestOptions,
) -> Result<TestResult, TestError> {
    file::create_dir(out)?;
    let status = bed.precondition(&PreconditionCommand::Status);
    let pretest = pretest_checks(&ptbd_config::pretest::facts(
        config,
        built,
        Some(status.as_ref().cloned().map_err(ToString::to_string)),
    ));
    let why_not = ptbd_core::outcome::not_for_certification(config.certification, &pretest);
    let mut result = TestResult::before_driving(run_id, pretest, why_not);
    let status = match status {
        // A single cycle needs no preconditioning: a bed without the command still drives it
        // (the `bed` check failed: not for certification).
        Err(_) if config.sequence.is_none() && !options.balance_soc => Ok(BedConditions {
            bed_time_s: 0.0,
            storage_soc: None,
            coolant_temperature_degc: None,
            aftertreatment_temperature_degc: None,
        }),
        other => other,
    };
    let driven = match status {
        Err(e) => Err(TestError::Status(e)),
        Ok(start) => match (&config.sequence, options.balance_soc) {
            (Some(_), _) => drive_sequence(config, bed, out, start, &mut result),
            (None, true) => drive_balanced(config, bed, out, start, &mut result),
            (None, false) => drive_cycle(bed, out, "cycle", out, start, &mut result)
                .map(|s| result.completed = s.completed)
                .map_err(TestError::Bed),
        },
    };
    if let Err(e) = &driven {
        result.invalid_reasons.push(e.to_string());
    }
    // With --balance-soc the last attempt is the test; otherwise every cycle.
    let judged = if options.balance_soc {
        &result.cycles[result.cycles.len().saturating_sub(1)..]
    } else {
        &result.cycles[..]
    };
    let invalid: Vec<String> = judged
        .iter()
        .filter(|c| !c.valid)
        .map(|c| {
            format!(
                "cycle {} is invalid: {}",
                c.name,
                c.invalid_reasons.join("; ")
            )
        })
        .collect();
    if !result.completed {
        result
            .invalid_reasons
            .push("not every cycle was driven to its end".into());
    }
    result.valid = driven.is_ok()
        && result.completed
        && invalid.is_empty()
        && result.invalid_reasons.is_empty();
    result.invalid_reasons.extend(invalid);
    write_result(out, &result)?;
    driven.map(|()| result)
}

/// The result of a test whose bed could not be reached (`error`): the pre-test checks with
/// the `bed` check failed, nothing driven; written to `out/test.json`.
pub fn bed_unreachable(
    config: &RunConfig,
    built: &Built,
    out: &Path,
    run_id: u64,
    error: &LinkError,
) -> Result<TestResult, TestError> {
    let pretest = pretest_checks(&ptbd_config::pretest::facts(
        config,
        built,
        Some(Err(error.to_string())),
    ));
    let why_not = ptbd_core::outcome::not_for_certification(config.certification, &pretest)
        .unwrap_or_else(|| format!("the bed cannot be reached: {error}"));
    let mut result = TestResult::before_driving(run_id, pretest, Some(why_not));
    result
        .invalid_reasons
        .push(format!("the bed cannot be reached: {error}"));
    write_result(out, &result)?;
    Ok(result)
}

/// Writes `out/test.json`.
fn write_result(out: &Path, result: &TestResult) -> Result<(), FileError> {
    file::create_dir(out)?;
    file::write_json(&out.join(RESULT_FILE), result)
}

/// Drives one cycle into `dir` and adds it to `result`; its summary.
fn drive_cycle(
    bed: &mut dyn TestBed,
    out: &Path,
    name: &str,
    dir: &Path,
    start: BedConditions,
    result: &mut TestResult,
) -> Result<Summary, TestBedError> {
    let summary = bed.run_cycle(dir, result.not_for_certification.as_deref())?;
    result.cycles.push(CycleResult {
        name: name.to_owned(),
        directory: dir
            .strip_prefix(out)
            .map_or_else(|_| dir.display().to_string(), |d| d.display().to_string()),
        start,
        completed: summary.completed,
        valid: summary.valid && summary.completed,
        system_work_kwh: summary.system_work_kwh,
        storage_soc_start: summary.storage_soc_start,
        storage_soc_end: summary.storage_soc_end,
        charge_balance: summary.charge_balance,
        invalid_reasons: summary.invalid_reasons.clone(),
    });
    Ok(summary)
}

/// Cold soak, cold cycle, soak, hot cycle.
fn drive_sequence(
    config: &RunConfig,
    bed: &mut dyn TestBed,
    out: &Path,
    mut start: BedConditions,
    result: &mut TestResult,
) -> Result<(), TestError> {
    let plan = config.sequence.unwrap_or_default();
    let mut sequence = Sequence::new(plan);
    let mut sr = SequenceResult {
        cold_system_work_kwh: None,
        hot_system_work_kwh: None,
        weighted_system_work_kwh: None,
        cold_soak_s: plan.cold_soak_s,
        soak_s: plan.soak_s,
        cold_start: Check {
            name: "cold start".into(),
            passed: false,
            reason: "the cold cycle was not driven".into(),
        },
    };
    let outcome = loop {
        let completed = match sequence.stage() {
            Stage::Done => break Ok(()),
            Stage::ColdSoak { duration_s } => {
                match bed.precondition(&PreconditionCommand::Soak { duration_s }) {
                    Ok(c) => {
                        start = c;
                        true
                    }
                    Err(e) => break Err(TestError::ColdSoak(e)),
                }
            }
            Stage::HotSoak { duration_s } => match bed.soak(duration_s) {
                Ok(done) => done,
                Err(e) => break Err(TestError::Soak(e)),
            },
            Stage::Cycle(cycle) => {
                if cycle == Cycle::Hot {
                    start = match bed.precondition(&PreconditionCommand::Status) {
                        Ok(c) => c,
                        Err(e) => break Err(TestError::HotStart(e)),
                    };
                } else {
                    sr.cold_start = cold_start_check(&start, plan.max_cold_coolant_degc);
                    if !sr.cold_start.passed {
                        result
                            .invalid_reasons
                            .push(format!("cold start: {}", sr.cold_start.reason));
                    }
                }
                let dir = out.join(cycle.name());
                let summary = match drive_cycle(bed, out, cycle.name(), &dir, start, result) {
                    Ok(s) => s,
                    Err(source) => {
                        break Err(TestError::Cycle {
                            cycle: cycle.name(),
                            source,
                        })
                    }
                };
                let work = Some(summary.system_work_kwh);
                match cycle {
                    Cycle::Cold => sr.cold_system_work_kwh = work,
                    Cycle::Hot => sr.hot_system_work_kwh = work,
                }
                summary.completed
            }
        };
        sequence.advance(completed);
    };
    if let (Some(cold), Some(hot), true) = (
        sr.cold_system_work_kwh,
        sr.hot_system_work_kwh,
        sequence.completed(),
    ) {
        sr.weighted_system_work_kwh = Some(weighted_work(cold, hot));
    }
    result.completed = sequence.completed();
    result.sequence = Some(sr);
    outcome
}

/// Whether the bed's conditions are a cold start: the coolant at most `max_degc` (a bed
/// without a coolant temperature passes and says so).
fn cold_start_check(start: &BedConditions, max_degc: f64) -> Check {
    let (passed, reason) = match start.coolant_temperature_degc {
        None => (
            true,
            "the bed reports no coolant temperature: its cold state is the lab's".to_owned(),
        ),
        Some(t) => (
            t <= max_degc,
            format!("coolant {t:.1} °C at the start (at most {max_degc} °C)"),
        ),
    };
    Check {
        name: "cold start".into(),
        passed,
        reason,
    }
}

/// `--balance-soc`: the cycle from the present SOC, then from adjusted ones, until balanced.
fn drive_balanced(
    config: &RunConfig,
    bed: &mut dyn TestBed,
    out: &Path,
    mut start: BedConditions,
    result: &mut TestResult,
) -> Result<(), TestError> {
    let balance = &config.charge_balance;
    let range = config.pretest.soc_range().unwrap_or((0.0, 1.0));
    let mut completed = false;
    for n in 1..=balance.max_attempts {
        let start_soc = start.storage_soc.ok_or(TestError::NoStorageSoc)?;
        let name = format!("attempt-{n}");
        let summary = drive_cycle(bed, out, &name, &out.join(&name), start, result)
            .map_err(TestError::Bed)?;
        let (Some(end_soc), Some(charge)) = (summary.storage_soc_end, summary.charge_balance)
        else {
            return Err(TestError::NoStorageChange { attempt: name });
        };
        result.soc_attempts.push(Attempt {
            start_soc,
            end_soc,
            balance: charge,
        });
        completed = summary.completed;
        if charge.passed || !summary.completed || n == balance.max_attempts {
            break;
        }
        let target = next_start_soc(&result.soc_attempts, range).unwrap_or(end_soc);
        start = bed
            .precondition(&PreconditionCommand::Soc {
                target,
                power_w: balance.cycler_power_w,
            })
            .map_err(TestError::Bed)?;
    }
    result.completed = completed;
    if !result.soc_attempts.last().is_some_and(|a| a.balance.passed) {
        result.invalid_reasons.push(format!(
            "--balance-soc: not balanced after {} attempts",
            result.soc_attempts.len()
        ));
    }
    Ok(())
}

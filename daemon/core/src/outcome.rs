//! The run's outcome, decided in one place: facts in, decision out.
//!
//! - [`verdict`]: whether a cycle is valid, with its invalid reasons in a fixed order (what
//!   ended the run first — a failure, a fault, an interruption —, then the evaluation — the
//!   tolerance, the speed regression, an incomplete run —, then the charge balance, then the
//!   recording).
//! - [`End`]: the cause of a run's end (completed, stopped, a fault with its [`Alert`], a
//!   failure of the link or the thread), as the service's [`RunEnd`] and as the text of the
//!   run's last transition ([`End::transition`]).
//! - [`procedure_verdict`], [`ProcedureFacts::end`]: the same for a procedure that is no
//!   cycle (the rated power).
//! - [`not_for_certification`]: why a test is not for certification (its setting or the first
//!   failed pre-test check).
//! - [`admit`]: what a clock allows a host to run, with the refusal's text ([`Refusal`]).
//!
//! The edges gather the facts (the loop's end, the recorder's finish, the configuration) and
//! carry the decision out (`summary.json`, the service's state machine, the refusal).

use std::fmt;

use crate::evaluation::R2Samples;
use crate::fault::Alert;
use crate::sequence::ChargeBalance;
use crate::service::{end_state, RunEnd, RunState, StopCause};

/// Why a test of `certification` with `pretest`'s checks is not for certification, naming the
/// first failed check; `None`: it is.
pub fn not_for_certification(
    certification: bool,
    pretest: &[crate::pretest::Check],
) -> Option<String> {
    if !certification {
        return Some("certification = false in the test configuration".into());
    }
    pretest
        .iter()
        .find(|c| !c.passed)
        .map(|c| format!("the pre-test check `{}` failed: {}", c.name, c.reason))
}

/// How a run's recording ended.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Recording {
    /// Not recorded, or not finished yet.
    #[default]
    None,
    /// Finalised; `dropped` records were lost because the writer fell behind (must be 0).
    Written {
        /// Records dropped.
        dropped: u64,
    },
    /// Writing it failed (why).
    Failed(String),
}

/// What a cycle's verdict is decided from.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Facts {
    /// Stretches outside the speed tolerance (not excused).
    pub tolerance_violations: usize,
    /// R² of actual vs target speed over `speed_r2_samples`.
    pub speed_r2: f64,
    /// The smallest valid `speed_r2` (0: not judged; a ptbd assumption, see
    /// [`crate::evaluation::DEFAULT_MIN_SPEED_R2`]).
    pub min_speed_r2: f64,
    /// The samples `speed_r2` is taken over.
    pub speed_r2_samples: R2Samples,
    /// Test time driven, s.
    pub duration_s: f64,
    /// The schedule's duration, s.
    pub schedule_duration_s: f64,
    /// The fault that stopped the run, if one did.
    pub fault: Option<Alert>,
    /// Test time at which a signal or an operator's request stopped the run, s.
    pub interrupted_at_s: Option<f64>,
    /// Why the run failed after it began (its link or its thread), if it did.
    pub failed: Option<String>,
    /// Net energy change of the storage over the run, kWh (a bed with a storage).
    pub storage_energy_change_kwh: Option<f64>,
    /// System work of the run, kWh (eq. 10).
    pub system_work_kwh: f64,
    /// The largest |ΔE_storage| / W_sys of a balanced cycle, when the balance is judged.
    pub max_energy_ratio: Option<f64>,
    /// How the recording ended.
    pub recording: Recording,
    /// Steps missing from the recording the summary was computed from (`"1200..1599"`).
    pub missing_steps: Option<String>,
    /// What `ptbd recover` skipped to make the recording the summary was computed from.
    pub recoveries: Vec<String>,
}

impl Facts {
    /// Whether the schedule was driven to its end.
    pub fn completed(&self) -> bool {
        self.duration_s >= self.schedule_duration_s - 1e-9
    }
}

/// A decision: valid or not, and why not.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// Whether the test is valid.
    pub valid: bool,
    /// Whether the schedule was driven to its end.
    pub completed: bool,
    /// The charge balance, when it was judged.
    pub charge_balance: Option<ChargeBalance>,
    /// Why not valid, in the order of the module doc.
    pub invalid_reasons: Vec<String>,
}

/// The verdict of a cycle. The charge balance is judged only for a run with a storage,
/// driven to its end, with a limit given (the balance is a cycle's).
pub fn verdict(f: &Facts) -> Verdict {
    let mut reasons = Vec::new();
    if let Some(error) = &f.failed {
        reasons.push(format!("the run failed: {error}"));
    }
    if let Some(fault) = &f.fault {
        reasons.push(format!(
            "fault at {:.3} s: {} [{}]",
            fault.time_s, fault.message, fault.code
        ));
    }
    if let Some(time_s) = f.interrupted_at_s {
        reasons.push(format!("interrupted by a signal at {time_s:.2} s"));
    }
    if f.tolerance_violations > 0 {
        reasons.push(format!(
            "{} stretches outside the speed tolerance",
            f.tolerance_violations
        ));
    }
    if f.speed_r2 < f.min_speed_r2 {
        let samples = match f.speed_r2_samples {
            R2Samples::NotExcused => "samples not excused at full accelerator",
            R2Samples::All => "all samples",
        };
        reasons.push(format!(
            "speed R² {:.4} below {} ({samples})",
            f.speed_r2, f.min_speed_r2
        ));
    }
    let completed = f.completed();
    if !completed {
        reasons.push(format!(
            "incomplete: {:.2} s of the schedule's {:.2} s driven",
            f.duration_s, f.schedule_duration_s
        ));
    }
    let charge_balance = match (f.storage_energy_change_kwh, f.max_energy_ratio) {
        (Some(change_kwh), Some(limit)) if completed => {
            Some(ChargeBalance::judge(change_kwh, f.system_work_kwh, limit))
        }
        _ => None,
    };
    if let Some(b) = charge_balance.filter(|b| !b.passed) {
        reasons.push(format!(
            "charge balance: |ΔE| {:.3} kWh is {:.2} % of the system work, at most {:.2} %",
            b.storage_energy_change_kwh.abs(),
            100.0 * b.ratio,
            100.0 * b.limit
        ));
    }
    recording_reasons(&f.recording, &mut reasons);
    if let Some(gaps) = &f.missing_steps {
        reasons.push(format!("steps missing from the recording: {gaps}"));
    }
    for recovery in &f.recoveries {
        reasons.push(format!(
            "recovered by `ptbd recover`, not the recording as written: {recovery}"
        ));
    }
    Verdict {
        valid: reasons.is_empty(),
        completed,
        charge_balance,
        invalid_reasons: reasons,
    }
}

/// What a recording's end adds to the reasons.
fn recording_reasons(recording: &Recording, reasons: &mut Vec<String>) {
    match recording {
        Recording::None | Recording::Written { dropped: 0 } => {}
        Recording::Written { dropped } => {
            reasons.push(format!("{dropped} records dropped by the recording"))
        }
        Recording::Failed(e) => reasons.push(format!("recording: {e}")),
    }
}

/// Why a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum End {
    /// The schedule (or the procedure) was driven to its end.
    Completed,
    /// It ended before its end without a fault: a stop, an abort or a signal, or the
    /// duration asked for.
    Stopped,
    /// A fault stopped it.
    Fault(Alert),
    /// It failed: its link or its thread (why).
    Failed(String),
}

/// What a run's end is the end of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// A test's last (or only) cycle.
    LastCycle,
    /// A cycle another follows (a sequence's cold cycle).
    CycleOfMany,
    /// The rated-power procedure.
    RatedPower,
}

impl End {
    /// The end of a cycle: a failure first, then a fault, then a run that did not reach its
    /// schedule's end (stopped), else completed.
    pub fn of(f: &Facts) -> Self {
        match (&f.failed, &f.fault) {
            (Some(e), _) => End::Failed(e.clone()),
            (None, Some(fault)) => End::Fault(fault.clone()),
            (None, None) if !f.completed() => End::Stopped,
            (None, None) => End::Completed,
        }
    }

    /// The end as the service's state machine takes it.
    pub fn run_end(&self) -> RunEnd {
        match self {
            End::Completed => RunEnd::Completed,
            End::Stopped => RunEnd::Stopped,
            End::Fault(_) | End::Failed(_) => RunEnd::Faulted,
        }
    }

    /// The run's last transition, to the state (given the stop in progress, if one was) and
    /// its cause's text; a completed cycle another follows stays RUNNING.
    pub fn transition(&self, stopping: Option<StopCause>, scope: Scope) -> (RunState, String) {
        let cause = match (self, scope) {
            (End::Completed, Scope::CycleOfMany) => {
                return (
                    RunState::Running,
                    "end of the cycle; the test goes on".into(),
                )
            }
            (End::Completed, Scope::RatedPower) => "end of the rated-power procedure".into(),
            (End::Completed, _) => "end of the schedule".into(),
            (End::Stopped, _) => "the controlled stop is done".into(),
            (End::Fault(f), _) => format!("fault {}: {}", f.code, f.message),
            (End::Failed(e), _) => format!("the run failed: {e}"),
        };
        (end_state(stopping, self.run_end()), cause)
    }
}

/// What the rated-power procedure's verdict is decided from.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ProcedureFacts {
    /// Why the procedure did not finish, if it did not.
    pub error: Option<String>,
    /// A stop was requested (stop, abort, signal) before it finished.
    pub stop_requested: bool,
    /// Whether its last iteration agreed with its declared value within the tolerance.
    pub converged: bool,
    /// Why its results could not be written, if they could not.
    pub write_error: Option<String>,
    /// How the recording ended.
    pub recording: Recording,
}

impl ProcedureFacts {
    /// The procedure's end: stopped when a stop was asked for before it finished, failed when
    /// it did not finish or its results could not be written, else completed.
    pub fn end(&self) -> End {
        match (&self.error, &self.write_error) {
            (Some(_), _) if self.stop_requested => End::Stopped,
            (Some(e), _) | (None, Some(e)) => End::Failed(e.clone()),
            (None, None) => End::Completed,
        }
    }
}

/// The rated-power procedure's verdict: valid only if it finished, converged and its results
/// were written (and its recording did not fail).
pub fn procedure_verdict(f: &ProcedureFacts) -> Verdict {
    let mut reasons = Vec::new();
    if let Some(e) = &f.error {
        reasons.push(e.clone());
    } else if !f.converged {
        reasons.push("the rated power did not converge within rated_power.max_iterations".into());
    }
    if let Some(e) = &f.write_error {
        reasons.push(e.clone());
    }
    recording_reasons(&f.recording, &mut reasons);
    Verdict {
        valid: reasons.is_empty(),
        completed: f.end() == End::Completed,
        charge_balance: None,
        invalid_reasons: reasons,
    }
}

/// Which clock drives a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Virtual time: each step waits for the bed's answer.
    Lockstep,
    /// Wall time against a live bed.
    Realtime,
}

/// What is asked to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    /// The clock.
    pub clock: Clock,
    /// The host drives cycles only (`ptbd run`); `ptbd serve` runs the procedures too.
    pub cycles_only: bool,
    /// `procedure = "rated_power"`.
    pub rated_power: bool,
    /// A `[sequence]` test.
    pub sequence: bool,
    /// `--balance-soc`.
    pub balance_soc: bool,
}

/// Why a plan is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The rated-power procedure on a host that drives cycles only.
    NoCycle,
    /// `--balance-soc` with a `[sequence]`.
    BalanceSocWithSequence,
    /// The rated-power procedure in real time.
    RatedPowerInRealTime,
    /// A `[sequence]` in real time.
    SequenceInRealTime,
    /// `--balance-soc` in real time.
    BalanceSocInRealTime,
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const NO_RESUME: &str = "a real-time bed never resumes a run it stopped (docs/protocol.md, section 2: no resume)";
        match self {
            Refusal::NoCycle => f.write_str(
                "procedure = \"rated_power\" is no cycle: run it with `ptbd rated-power --config FILE --declared-kw P`, or load it into `ptbd serve`",
            ),
            Refusal::BalanceSocWithSequence => f.write_str(
                "--balance-soc balances a single cycle (a test without [sequence]): find the balanced initial SOC with hot cycles, then run the sequence from it (a cold start cannot be repeated without its soak)",
            ),
            Refusal::RatedPowerInRealTime => f.write_str(
                "procedure = \"rated_power\": its nine tests run in virtual time, each after the bed's preconditioning: run it with the lock-step clock (`clock = \"lockstep\"`)",
            ),
            Refusal::SequenceInRealTime => write!(
                f,
                "[sequence]: {NO_RESUME}, so the hot cycle could not continue the test's run: run a sequence with the lock-step clock (`clock = \"lockstep\"`)"
            ),
            Refusal::BalanceSocInRealTime => write!(
                f,
                "--balance-soc: {NO_RESUME}, so the next attempt could not follow: run it with the lock-step clock"
            ),
        }
    }
}

/// Whether `plan` may run: the first rule it breaks, if any.
pub fn admit(plan: &Plan) -> Result<(), Refusal> {
    let realtime = plan.clock == Clock::Realtime;
    let refusal = if plan.rated_power && plan.cycles_only {
        Refusal::NoCycle
    } else if plan.balance_soc && plan.sequence {
        Refusal::BalanceSocWithSequence
    } else if realtime && plan.rated_power {
        Refusal::RatedPowerInRealTime
    } else if realtime && plan.sequence {
        Refusal::SequenceInRealTime
    } else if realtime && plan.balance_soc {
        Refusal::BalanceSocInRealTime
    } else {
        return Ok(());
    };
    Err(refusal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::Fault;

    /// A valid run: complete, in tolerance, R² 0.999, recorded without loss.
    fn valid() -> Facts {
        Facts {
            speed_r2: 0.999,
            min_speed_r2: 0.97,
            duration_s: 1800.0,
            schedule_duration_s: 1800.0,
            system_work_kwh: 10.0,
            recording: Recording::Written { dropped: 0 },
            ..Facts::default()
        }
    }

    fn stale() -> Fault {
        Fault::StaleMeasurement {
            age_ms: 600.0,
            limit_ms: 500.0,
        }
    }

    fn reasons(f: &Facts) -> Vec<String> {
        let v = verdict(f);
        assert_eq!(v.valid, v.invalid_reasons.is_empty());
        v.invalid_reasons
    }

    #[test]
    fn not_for_certification_names_the_setting_or_the_first_failed_check() {
        let check = |name: &str, passed| crate::pretest::Check {
            name: name.into(),
            passed,
            reason: format!("{name} found"),
        };
        let checks = [
            check("schedule", true),
            check("bed", false),
            check("vehicle", false),
        ];
        assert_eq!(
            not_for_certification(false, &checks).as_deref(),
            Some("certification = false in the test configuration")
        );
        assert_eq!(
            not_for_certification(true, &checks).as_deref(),
            Some("the pre-test check `bed` failed: bed found")
        );
        assert_eq!(not_for_certification(true, &checks[..1]), None);
    }

    #[test]
    fn a_complete_run_in_tolerance_is_valid_and_completed() {
        let v = verdict(&valid());
        assert!(v.valid && v.completed, "{v:?}");
        assert_eq!(End::of(&valid()), End::Completed);
    }

    #[test]
    fn speed_r2_below_0_97_is_invalid_and_0_97_is_valid() {
        let at = |r2| Facts {
            speed_r2: r2,
            ..valid()
        };
        assert_eq!(
            reasons(&at(0.9699)),
            ["speed R² 0.9699 below 0.97 (samples not excused at full accelerator)"]
        );
        assert!(verdict(&at(0.97)).valid);
        let all = Facts {
            speed_r2_samples: R2Samples::All,
            ..at(0.9)
        };
        assert_eq!(reasons(&all), ["speed R² 0.9000 below 0.97 (all samples)"]);
        // 0: R² is not judged.
        assert!(
            verdict(&Facts {
                min_speed_r2: 0.0,
                ..at(0.1)
            })
            .valid
        );
    }

    #[test]
    fn tolerance_violations_are_invalid() {
        let f = Facts {
            tolerance_violations: 3,
            ..valid()
        };
        assert_eq!(reasons(&f), ["3 stretches outside the speed tolerance"]);
    }

    #[test]
    fn an_incomplete_run_is_invalid_and_stopped() {
        let f = Facts {
            duration_s: 20.0,
            ..valid()
        };
        assert_eq!(
            reasons(&f),
            ["incomplete: 20.00 s of the schedule's 1800.00 s driven"]
        );
        assert!(!verdict(&f).completed);
        assert_eq!(End::of(&f), End::Stopped);
        // Within a nanosecond of the end is the end.
        let f = Facts {
            duration_s: 1800.0 - 1e-10,
            ..valid()
        };
        assert!(verdict(&f).valid);
    }

    #[test]
    fn an_interrupted_run_is_invalid_with_its_time() {
        let f = Facts {
            interrupted_at_s: Some(69.999),
            duration_s: 69.999,
            ..valid()
        };
        assert_eq!(
            reasons(&f),
            [
                "interrupted by a signal at 70.00 s",
                "incomplete: 70.00 s of the schedule's 1800.00 s driven"
            ]
        );
        assert_eq!(End::of(&f), End::Stopped);
    }

    #[test]
    fn a_fault_is_invalid_with_its_code_and_ends_faulted() {
        let alert = stale().alert(8.01, 801);
        let f = Facts {
            fault: Some(alert.clone()),
            duration_s: 8.01,
            ..valid()
        };
        let r = reasons(&f);
        assert!(
            r[0].starts_with("fault at 8.010 s: ") && r[0].ends_with("[stale_measurement]"),
            "{r:?}"
        );
        assert_eq!(End::of(&f), End::Fault(alert));
        assert_eq!(End::of(&f).run_end(), RunEnd::Faulted);
    }

    #[test]
    fn a_failed_run_is_invalid_first_and_ends_faulted() {
        let f = Facts {
            failed: Some("bed `lost` did not answer step 800".into()),
            fault: Some(stale().alert(8.0, 800)),
            duration_s: 8.0,
            ..valid()
        };
        let r = reasons(&f);
        assert_eq!(r[0], "the run failed: bed `lost` did not answer step 800");
        assert_eq!(r.len(), 3, "{r:?}");
        // A failure outranks the fault.
        assert_eq!(
            End::of(&f),
            End::Failed("bed `lost` did not answer step 800".into())
        );
    }

    #[test]
    fn ten_dropped_records_are_invalid_and_a_failed_recording_too() {
        let dropped = Facts {
            recording: Recording::Written { dropped: 10 },
            ..valid()
        };
        assert_eq!(reasons(&dropped), ["10 records dropped by the recording"]);
        let failed = Facts {
            recording: Recording::Failed("disk full".into()),
            ..valid()
        };
        assert_eq!(reasons(&failed), ["recording: disk full"]);
        // Neither changes how the run ended.
        assert_eq!(End::of(&failed), End::Completed);
    }

    #[test]
    fn the_charge_balance_is_judged_only_for_a_complete_run_with_a_storage_and_a_limit() {
        // 0.5 kWh of 10 kWh is 5 %: over a 1 % limit, within a 10 % one.
        let with = |change, limit, duration_s| Facts {
            storage_energy_change_kwh: change,
            max_energy_ratio: limit,
            duration_s,
            ..valid()
        };
        let v = verdict(&with(Some(-0.5), Some(0.01), 1800.0));
        assert_eq!(
            v.invalid_reasons,
            ["charge balance: |ΔE| 0.500 kWh is 5.00 % of the system work, at most 1.00 %"]
        );
        assert!(v.charge_balance.is_some_and(|b| !b.passed));
        let v = verdict(&with(Some(-0.5), Some(0.1), 1800.0));
        assert!(v.valid && v.charge_balance.is_some_and(|b| b.passed));
        assert_eq!(
            verdict(&with(None, Some(0.01), 1800.0)).charge_balance,
            None
        );
        assert_eq!(
            verdict(&with(Some(-0.5), None, 1800.0)).charge_balance,
            None
        );
        // An incomplete run: no balance of a cycle (invalid anyway).
        let v = verdict(&with(Some(-0.5), Some(0.01), 900.0));
        assert_eq!(v.charge_balance, None);
        assert_eq!(v.invalid_reasons.len(), 1, "{v:?}");
    }

    #[test]
    fn gaps_and_recoveries_of_the_recording_are_invalid() {
        let f = Facts {
            missing_steps: Some("1200..1599".into()),
            recoveries: vec!["chunk at 4096 skipped".into()],
            ..valid()
        };
        assert_eq!(
            reasons(&f),
            [
                "steps missing from the recording: 1200..1599",
                "recovered by `ptbd recover`, not the recording as written: chunk at 4096 skipped"
            ]
        );
    }

    #[test]
    fn the_reasons_come_in_their_order() {
        let f = Facts {
            failed: Some("lost".into()),
            fault: Some(stale().alert(1.0, 100)),
            interrupted_at_s: Some(1.0),
            tolerance_violations: 1,
            speed_r2: 0.5,
            duration_s: 1.0,
            recording: Recording::Written { dropped: 1 },
            ..valid()
        };
        let r = reasons(&f);
        let expected = [
            "the run failed: ",
            "fault at ",
            "interrupted by a signal",
            "1 stretches outside",
            "speed R²",
            "incomplete: ",
            "1 records dropped",
        ];
        assert_eq!(r.len(), expected.len(), "{r:?}");
        for (reason, start) in r.iter().zip(expected) {
            assert!(
                reason.starts_with(start),
                "{reason:?} is not {start:?}: {r:?}"
            );
        }
    }

    #[test]
    fn each_end_goes_to_its_state_with_its_cause() {
        let fault = stale().alert(8.0, 800);
        let code = fault.code.clone();
        let cases = [
            (
                End::Completed,
                None,
                Scope::LastCycle,
                RunState::Finished,
                "end of the schedule".to_owned(),
            ),
            (
                End::Completed,
                None,
                Scope::CycleOfMany,
                RunState::Running,
                "end of the cycle; the test goes on".into(),
            ),
            (
                End::Completed,
                None,
                Scope::RatedPower,
                RunState::Finished,
                "end of the rated-power procedure".into(),
            ),
            // A stop requested just as the schedule ended: STOPPED.
            (
                End::Completed,
                Some(StopCause::Stop),
                Scope::LastCycle,
                RunState::Stopped,
                "end of the schedule".into(),
            ),
            (
                End::Stopped,
                Some(StopCause::Stop),
                Scope::LastCycle,
                RunState::Stopped,
                "the controlled stop is done".into(),
            ),
            (
                End::Stopped,
                Some(StopCause::Fault),
                Scope::LastCycle,
                RunState::Faulted,
                "the controlled stop is done".into(),
            ),
            (
                End::Fault(fault.clone()),
                None,
                Scope::CycleOfMany,
                RunState::Faulted,
                format!("fault {code}: {}", fault.message),
            ),
            (
                End::Failed("bed `b` did not answer step 8".into()),
                None,
                Scope::LastCycle,
                RunState::Faulted,
                "the run failed: bed `b` did not answer step 8".into(),
            ),
        ];
        for (end, stopping, scope, state, cause) in cases {
            assert_eq!(
                end.transition(stopping, scope),
                (state, cause),
                "{end:?} {stopping:?} {scope:?}"
            );
        }
    }

    #[test]
    fn the_rated_power_is_valid_only_converged_and_written() {
        let done = ProcedureFacts {
            converged: true,
            recording: Recording::Written { dropped: 0 },
            ..ProcedureFacts::default()
        };
        let v = procedure_verdict(&done);
        assert_eq!(done.end(), End::Completed);
        assert!(v.valid && v.completed);
        let diverged = ProcedureFacts {
            converged: false,
            ..done.clone()
        };
        assert_eq!(diverged.end(), End::Completed);
        assert_eq!(
            procedure_verdict(&diverged).invalid_reasons,
            ["the rated power did not converge within rated_power.max_iterations"]
        );
        let unwritten = ProcedureFacts {
            write_error: Some("cannot write rated_power.json".into()),
            ..done.clone()
        };
        assert_eq!(
            unwritten.end(),
            End::Failed("cannot write rated_power.json".into())
        );
        let v = procedure_verdict(&unwritten);
        assert!(!v.valid && !v.completed);
        let interrupted = ProcedureFacts {
            error: Some("interrupted by a signal during test 3".into()),
            converged: false,
            ..done.clone()
        };
        let stopped = ProcedureFacts {
            stop_requested: true,
            ..interrupted.clone()
        };
        assert_eq!(stopped.end(), End::Stopped);
        assert_eq!(
            procedure_verdict(&stopped).invalid_reasons,
            ["interrupted by a signal during test 3"]
        );
        assert_eq!(interrupted.end().run_end(), RunEnd::Faulted);
        let v = procedure_verdict(&ProcedureFacts {
            recording: Recording::Failed("disk full".into()),
            ..done
        });
        assert_eq!(v.invalid_reasons, ["recording: disk full"]);
    }

    #[test]
    fn admission_by_clock_and_procedure() {
        let plan = |clock, cycles_only, rated_power, sequence, balance_soc| Plan {
            clock,
            cycles_only,
            rated_power,
            sequence,
            balance_soc,
        };
        use Clock::{Lockstep as L, Realtime as R};
        let cases = [
            (plan(L, true, false, false, false), Ok(())),
            (plan(R, true, false, false, false), Ok(())),
            (plan(L, true, false, true, false), Ok(())),
            (plan(L, true, false, false, true), Ok(())),
            (plan(L, true, true, false, false), Err(Refusal::NoCycle)),
            (plan(R, true, true, false, false), Err(Refusal::NoCycle)),
            (
                plan(L, true, false, true, true),
                Err(Refusal::BalanceSocWithSequence),
            ),
            (
                plan(R, true, false, true, false),
                Err(Refusal::SequenceInRealTime),
            ),
            (
                plan(R, true, false, false, true),
                Err(Refusal::BalanceSocInRealTime),
            ),
            (plan(L, false, true, false, false), Ok(())),
            (plan(L, false, false, true, false), Ok(())),
            (
                plan(R, false, true, false, false),
                Err(Refusal::RatedPowerInRealTime),
            ),
            (
                plan(R, false, false, true, false),
                Err(Refusal::SequenceInRealTime),
            ),
        ];
        for (p, expected) in cases {
            assert_eq!(admit(&p), expected, "{p:?}");
        }
        assert!(Refusal::SequenceInRealTime
            .to_string()
            .contains("a real-time bed never resumes a run it stopped"));
        assert!(Refusal::RatedPowerInRealTime
            .to_string()
            .contains("clock = \"lockstep\""));
    }
}

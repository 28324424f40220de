//! The results of a run as `summary.json` and as text for a person, and how they are computed
//! from a run's state ([`summarize_state`]: the live controller's, or a recording's).

use std::fmt;

use serde::{Deserialize, Serialize};

use ptbd_core::driver::PedalActivity;
use ptbd_core::evaluation::{R2Samples, Tolerance, Violation};
use ptbd_core::fault::Alert;
use ptbd_core::outcome::{Facts, Verdict};
use ptbd_core::realtime::stats::LoopSummary;
use ptbd_core::realtime::{LoopEnd, MAX_WARNINGS};
use ptbd_core::reference::ReferenceWhtc;
use ptbd_core::sequence::ChargeBalance;
use ptbd_core::units::{j_to_kwh, mps_to_kmh};
use ptbd_record::RunInfo;

/// Everything `summary.json` holds. `wall_time_s`, `real_time_factor` and `loop` depend on
/// the machine; all others are deterministic for a lock-step or in-process run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Schedule name.
    pub schedule: String,
    /// Rated power, kW.
    pub rated_power_kw: f64,
    /// Test time driven, s.
    pub duration_s: f64,
    /// The schedule's duration, s.
    #[serde(default)]
    pub schedule_duration_s: f64,
    /// Test time at which a signal or a requested stop ended the run, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interrupted_at_s: Option<f64>,
    /// System work W_sys = W_wheelhub / 0.95² (eq. 10), kWh.
    pub system_work_kwh: f64,
    /// Positive wheel-hub work, kWh.
    pub wheel_hub_positive_work_kwh: f64,
    /// Negative wheel-hub work (<= 0), kWh.
    pub wheel_hub_negative_work_kwh: f64,
    /// Reference WHTC positive work de-normalised with the rated power (crankshaft level,
    /// comparable to system work), kWh.
    pub reference_work_kwh: f64,
    /// System work / reference work.
    pub work_ratio: f64,
    /// R² of actual vs target speed, every sample.
    pub speed_r2: f64,
    /// R² of actual vs target speed over the samples not excused at full accelerator.
    #[serde(default)]
    pub speed_r2_not_excused: f64,
    /// The speed R² rule the run was judged by (`tolerance.min_speed_r2`,
    /// `tolerance.speed_r2_samples`; a ptbd assumption, docs/procedures.md).
    #[serde(default)]
    pub speed_r2_rule: SpeedR2Rule,
    /// Slope of actual vs target speed.
    pub speed_slope: f64,
    /// Intercept of actual vs target speed, km/h.
    pub speed_intercept_kmh: f64,
    /// Largest |actual − target| speed, km/h.
    pub max_speed_deviation_kmh: f64,
    /// Largest |actual − target| speed over the samples not excused at full accelerator,
    /// km/h.
    #[serde(default)]
    pub max_speed_deviation_not_excused_kmh: f64,
    /// Number of stretches outside the tolerance envelope (not excused).
    pub tolerance_violations: usize,
    /// The stretches.
    pub violations: Vec<Violation>,
    /// Time below the envelope at full accelerator (excused), s.
    pub excused_s: f64,
    /// Control steps executed.
    pub steps: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// How the bed was reached: `lockstep` (Zenoh, virtual time) or `inproc`.
    pub mode: String,
    /// Bed id.
    pub bed: String,
    /// Storage state of charge at the start and end (hybrids).
    pub storage_soc_start: Option<f64>,
    /// See `storage_soc_start`.
    pub storage_soc_end: Option<f64>,
    /// Net energy change of the storage over the run, kWh (charge balance, spec section 8).
    pub storage_energy_change_kwh: Option<f64>,
    /// The charge balance judged against the test's limit (hybrids; judged when the test's
    /// edge gives the limit, [`Self::judge`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub charge_balance: Option<ChargeBalance>,
    /// Pedal activity.
    pub pedal_activity: PedalActivity,
    /// Messages received and rejected.
    pub rejected_messages: u64,
    /// Set-points clamped to the limits before they were sent.
    #[serde(default)]
    pub clamped_setpoints: u64,
    /// Limit warnings raised.
    #[serde(default)]
    pub limit_warnings: u64,
    /// Whether the schedule was driven to its end.
    #[serde(default)]
    pub completed: bool,
    /// Whether the test is valid.
    pub valid: bool,
    /// Why not, if not.
    pub invalid_reasons: Vec<String>,
    /// Wall time of the run, s (machine-dependent).
    pub wall_time_s: f64,
    /// Test time per wall time (machine-dependent).
    pub real_time_factor: f64,
    /// Statistics of the real-time loop (real-time runs only; machine-dependent).
    #[serde(rename = "loop", default, skip_serializing_if = "Option::is_none")]
    pub loop_stats: Option<LoopSummary>,
    /// The fault that stopped the run, if one did (`{code, message, time_s, step}`; codes in
    /// docs/safety.md).
    #[serde(default, alias = "watchdog")]
    pub fault: Option<Alert>,
    /// The software E-stop, if one came (also during a stop already under way).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estop: Option<Alert>,
    /// The limit warnings raised (the first [`MAX_WARNINGS`]; `limit_warnings` counts all).
    #[serde(default)]
    pub warnings: Vec<Alert>,
    /// How the controlled stop ended, if there was one: 1 (power off) or 2 (power kept on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_category: Option<u8>,
    /// The run's id (`ptbd serve`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_id: Option<String>,
    /// A certification test; `false`: "not for certification" (`certification = false`).
    #[serde(default = "yes")]
    pub certification: bool,
    /// Why not, when not (`certification = false`, or the pre-test check that failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub not_for_certification: Option<String>,
    /// The run's recording, when one was written.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingInfo>,
}

fn yes() -> bool {
    true
}

/// The speed R² rule of a run: the smallest valid R² (0: not judged) and its samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpeedR2Rule {
    /// Smallest valid R².
    pub min: f64,
    /// The samples it is taken over.
    pub samples: R2Samples,
}

impl Default for SpeedR2Rule {
    /// The default tolerance's rule (also for a summary written before the rule was kept).
    fn default() -> Self {
        let t = Tolerance::default();
        Self {
            min: t.min_speed_r2,
            samples: t.speed_r2_samples,
        }
    }
}

impl SpeedR2Rule {
    /// The rule of `tolerance`.
    pub fn of(tolerance: &Tolerance) -> Self {
        Self {
            min: tolerance.min_speed_r2,
            samples: tolerance.speed_r2_samples,
        }
    }
}

/// Where a run was recorded and how completely.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingInfo {
    /// The MCAP file.
    pub path: String,
    /// Records written.
    pub records: u64,
    /// Records dropped because the writer fell behind (must be 0).
    pub dropped: u64,
}

/// Writes `text` to `path` atomically and durably: a temporary file beside it (`<name>.tmp`),
/// synced, renamed over `path`, then the directory synced. A crash or a full disk leaves the
/// old file or the new one, never half of one, and once this returns the new one is on the
/// disk. Every result file goes through it (summary.json, report.json and .html, test.json,
/// rated_power.*, family.*).
pub fn write_atomic(path: &std::path::Path, text: &str) -> Result<(), crate::WriteError> {
    use std::io::Write;
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    let tmp = path.with_file_name(name);
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    let written = std::fs::File::create(&tmp)
        .and_then(|mut f| {
            f.write_all(text.as_bytes())?;
            f.sync_all()
        })
        .and_then(|()| std::fs::rename(&tmp, path))
        .and_then(|()| std::fs::File::open(dir)?.sync_all());
    written.map_err(|source| {
        let _ = std::fs::remove_file(&tmp);
        crate::WriteError {
            path: path.to_path_buf(),
            source,
        }
    })
}

impl Summary {
    /// The facts of the run this summary holds, for [`ptbd_core::outcome::verdict`] (the
    /// edge adds what it knows beyond them: a failure, the recording, the balance's limit).
    pub fn facts(&self) -> Facts {
        Facts {
            tolerance_violations: self.tolerance_violations,
            speed_r2: match self.speed_r2_rule.samples {
                R2Samples::NotExcused => self.speed_r2_not_excused,
                R2Samples::All => self.speed_r2,
            },
            min_speed_r2: self.speed_r2_rule.min,
            speed_r2_samples: self.speed_r2_rule.samples,
            duration_s: self.duration_s,
            schedule_duration_s: self.schedule_duration_s,
            fault: self.fault.clone(),
            interrupted_at_s: self.interrupted_at_s,
            storage_energy_change_kwh: self.storage_energy_change_kwh,
            system_work_kwh: self.system_work_kwh,
            ..Facts::default()
        }
    }

    /// Judges the run on `facts` ([`ptbd_core::outcome::verdict`]): validity, the reasons,
    /// completion and the charge balance are the core's decision, replacing any before.
    pub fn judge(&mut self, facts: &Facts) {
        let Verdict {
            valid,
            completed,
            charge_balance,
            invalid_reasons,
        } = ptbd_core::outcome::verdict(facts);
        self.valid = valid;
        self.completed = completed;
        self.charge_balance = charge_balance;
        self.invalid_reasons = invalid_reasons;
    }

    /// What the loop's end tells of the run: its fault, E-stop, interruption, stop category,
    /// clamps and warnings (both clocks; before [`Self::judge`]).
    pub fn record_loop(&mut self, end: &LoopEnd) {
        self.interrupted_at_s = end.interrupted_at_s;
        self.clamped_setpoints = end.clamped_setpoints;
        self.limit_warnings = end.limit_warnings;
        self.fault.clone_from(&end.fault);
        self.estop.clone_from(&end.estop);
        self.stop_category = end.stop_category.map(|c| c.number());
        self.add_warnings(&end.warnings);
    }

    /// Lists `warnings` (the first [`MAX_WARNINGS`]).
    pub fn add_warnings<'a>(&mut self, warnings: impl IntoIterator<Item = &'a Alert>) {
        let room = MAX_WARNINGS.saturating_sub(self.warnings.len());
        self.warnings
            .extend(warnings.into_iter().take(room).cloned());
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "schedule            {}", self.schedule)?;
        writeln!(
            f,
            "bed                 {} ({}, {} Hz, {} steps)",
            self.bed, self.mode, self.rate_hz, self.steps
        )?;
        if self.wall_time_s > 0.0 {
            writeln!(
                f,
                "duration            {:.1} s in {:.2} s wall time ({:.0}x real time)",
                self.duration_s, self.wall_time_s, self.real_time_factor
            )?;
        } else {
            // Recomputed from a recording: no wall time of its own.
            writeln!(f, "duration            {:.1} s", self.duration_s)?;
        }
        writeln!(
            f,
            "system work         {:.3} kWh (eq. 10)",
            self.system_work_kwh
        )?;
        writeln!(
            f,
            "reference work      {:.3} kWh (ratio {:.4})",
            self.reference_work_kwh, self.work_ratio
        )?;
        writeln!(
            f,
            "wheel-hub work      +{:.3} / {:.3} kWh",
            self.wheel_hub_positive_work_kwh, self.wheel_hub_negative_work_kwh
        )?;
        writeln!(
            f,
            "speed regression    R² {:.5} (not excused {:.5}), slope {:.4}, intercept {:+.3} km/h",
            self.speed_r2, self.speed_r2_not_excused, self.speed_slope, self.speed_intercept_kmh
        )?;
        let rule = &self.speed_r2_rule;
        if rule.min > 0.0 {
            let samples = match rule.samples {
                R2Samples::NotExcused => "the samples not excused",
                R2Samples::All => "all samples",
            };
            writeln!(
                f,
                "speed R² rule       at least {} over {samples}",
                rule.min
            )?;
        } else {
            writeln!(
                f,
                "speed R² rule       not judged (tolerance.min_speed_r2 = 0)"
            )?;
        }
        writeln!(
            f,
            "speed deviation     max {:.2} km/h ({:.2} not excused), {} violations, {:.1} s excused at full accelerator",
            self.max_speed_deviation_kmh,
            self.max_speed_deviation_not_excused_kmh,
            self.tolerance_violations,
            self.excused_s
        )?;
        if let (Some(a), Some(b), Some(e)) = (
            self.storage_soc_start,
            self.storage_soc_end,
            self.storage_energy_change_kwh,
        ) {
            writeln!(
                f,
                "storage             SOC {:.3} -> {:.3}, net {:+.3} kWh",
                a, b, e
            )?;
        }
        if let Some(c) = &self.charge_balance {
            writeln!(
                f,
                "charge balance      |ΔE|/W_sys {:.2} % (at most {:.2} %): {}",
                100.0 * c.ratio,
                100.0 * c.limit,
                if c.passed { "balanced" } else { "NOT balanced" }
            )?;
        }
        writeln!(
            f,
            "pedal travel        accelerator {:.1}, brake {:.1}, {} reversals",
            self.pedal_activity.accelerator_travel,
            self.pedal_activity.brake_travel,
            self.pedal_activity.reversals
        )?;
        let a = &self.pedal_activity;
        if a.cruise_s > 0.0 {
            writeln!(
                f,
                "pedals at cruise    {:.0} s: {} reversals ({:.2} per min), accelerator within ±{:.3} of its 10 s mean",
                a.cruise_s, a.cruise_reversals, a.cruise_reversals_per_min, a.cruise_accelerator_spread
            )?;
        }
        if let Some(l) = &self.loop_stats {
            writeln!(
                f,
                "loop                {} Hz, {} steps, {} missed deadlines",
                l.rate_hz, l.steps, l.missed_deadlines
            )?;
            for (name, p) in [
                ("jitter", l.jitter_us),
                ("compute", l.compute_us),
                ("measurement age", l.measurement_age_us),
                ("round trip", l.rtt_us),
            ] {
                writeln!(
                    f,
                    "  {name:<17} p50 {:>8.1} µs  p99 {:>8.1} µs  p99.9 {:>8.1} µs  max {:>9.1} µs",
                    p.p50, p.p99, p.p999, p.max
                )?;
            }
        }
        if let Some(r) = &self.recording {
            writeln!(
                f,
                "recording           {} ({} records, {} dropped)",
                r.path, r.records, r.dropped
            )?;
        }
        if let Some(id) = &self.run_id {
            writeln!(f, "run                 {id}")?;
        }
        if !self.certification {
            writeln!(
                f,
                "certification       not for certification: {}",
                self.not_for_certification
                    .as_deref()
                    .unwrap_or("so recorded (test.json names a failed pre-test check)")
            )?;
        }
        if self.valid {
            write!(f, "result              VALID")
        } else {
            write!(
                f,
                "result              INVALID: {}",
                self.invalid_reasons.join("; ")
            )
        }
    }
}

/// What a summary is computed from: the live controller, or a recording replayed.
pub struct SummaryInputs<'a> {
    /// The schedule driven.
    pub schedule: &'a ptbd_core::schedule::Schedule,
    /// Rated power, kW.
    pub rated_power_kw: f64,
    /// The speed evaluation so far.
    pub evaluation: &'a ptbd_core::evaluation::Evaluation,
    /// The pedals' activity so far.
    pub pedal_activity: &'a ptbd_core::driver::PedalActivity,
    /// Steps done.
    pub steps: u64,
    /// Control step, s.
    pub dt_s: f64,
}

/// The summary of a run state.
pub fn summarize_state(
    c: &SummaryInputs<'_>,
    info: &RunInfo,
    first: Option<ptb_protocol::PowertrainTelemetry>,
    last: Option<ptb_protocol::PowertrainTelemetry>,
    rejected_messages: u64,
    wall_time_s: f64,
) -> Summary {
    let e = c.evaluation;
    let s = c.schedule;
    let fit = e.speed_regression();
    // The reference over the part of the schedule driven (a real-time run may stop early).
    let start_s = s.start_time_s().ceil() as usize;
    let end_s =
        (s.end_time_s().floor() as usize).min(start_s + (c.steps as f64 * c.dt_s).round() as usize);
    let reference_j = ReferenceWhtc::embedded().positive_work_j(c.rated_power_kw, start_s, end_s);
    let storage = |t: &Option<ptb_protocol::PowertrainTelemetry>| {
        t.filter(|t| t.present & ptb_protocol::present::STORAGE != 0)
    };
    let (storage_first, storage_last) = (storage(&first), storage(&last));
    let violations = e.violations();
    let duration_s = c.steps as f64 * c.dt_s;
    let mut summary = Summary {
        schedule: s.name().to_owned(),
        rated_power_kw: c.rated_power_kw,
        duration_s,
        schedule_duration_s: s.duration_s(),
        interrupted_at_s: None,
        system_work_kwh: j_to_kwh(e.system_work_j()),
        wheel_hub_positive_work_kwh: j_to_kwh(e.wheel_hub_positive_j()),
        wheel_hub_negative_work_kwh: j_to_kwh(e.wheel_hub_negative_j()),
        reference_work_kwh: j_to_kwh(reference_j),
        work_ratio: e.system_work_j() / reference_j,
        speed_r2: fit.map_or(0.0, |f| f.r2),
        speed_r2_not_excused: e.speed_regression_not_excused().map_or(0.0, |f| f.r2),
        speed_r2_rule: SpeedR2Rule::of(e.tolerance()),
        speed_slope: fit.map_or(0.0, |f| f.slope),
        speed_intercept_kmh: fit.map_or(0.0, |f| mps_to_kmh(f.intercept)),
        max_speed_deviation_kmh: mps_to_kmh(e.max_deviation_mps()),
        max_speed_deviation_not_excused_kmh: mps_to_kmh(e.max_deviation_not_excused_mps()),
        tolerance_violations: violations.len(),
        violations,
        excused_s: e.excused_s(),
        steps: c.steps,
        rate_hz: info.rate_hz,
        mode: info.mode.clone(),
        bed: info.bed.clone(),
        storage_soc_start: storage_first.map(|t| t.storage_soc),
        storage_soc_end: storage_last.map(|t| t.storage_soc),
        storage_energy_change_kwh: storage_first
            .zip(storage_last)
            .map(|(a, b)| j_to_kwh(b.storage_energy_j - a.storage_energy_j)),
        charge_balance: None,
        pedal_activity: c.pedal_activity.clone(),
        rejected_messages,
        clamped_setpoints: 0,
        limit_warnings: 0,
        // Decided below.
        completed: false,
        valid: false,
        invalid_reasons: Vec::new(),
        wall_time_s,
        real_time_factor: duration_s / wall_time_s.max(1e-9),
        loop_stats: None,
        fault: None,
        estop: None,
        warnings: Vec::new(),
        stop_category: None,
        run_id: (info.run_id != 0).then(|| info.run_id.to_string()),
        certification: true,
        not_for_certification: None,
        recording: None,
    };
    summary.judge(&summary.facts());
    summary
}

#[cfg(test)]
mod tests {
    use super::write_atomic;

    #[test]
    fn an_atomic_write_replaces_the_file_whole_and_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("ptbd-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("report.html");
        write_atomic(&path, "old").unwrap();
        write_atomic(&path, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["report.html"]);
        let missing = dir.join("nope/summary.json");
        let e = write_atomic(&missing, "x").unwrap_err();
        assert!(
            e.to_string()
                .starts_with(&format!("cannot write {}: ", missing.display())),
            "{e}"
        );
        assert_eq!(e.path, missing);
        assert_eq!(e.source.kind(), std::io::ErrorKind::NotFound);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

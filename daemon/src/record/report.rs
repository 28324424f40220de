//! `ptbd report`: the results recomputed from a recording alone — the same evaluation code
//! over the recorded steps, never the daemon's memory — so the report agrees with the run's
//! own summary.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use byteorder::LittleEndian;
use ptb_protocol::{DaemonState, LoopStatistics, Message, PowertrainTelemetry};
use serde::Serialize;

use super::recover::RECOVERY_METADATA;
use super::{Recovery, RunMeta, StepRow, FAULT_SCHEMA_NAMES, WARNING_SCHEMA_NAMES};
use crate::runner::{summarize_state, RunInfo, RunState};
use crate::summary::Summary;
use ptbd_core::comparison::{
    compare, component_work, Comparison, ComponentWork, MIN_ENGINE_WORK_RATIO,
};
use ptbd_core::driver::{PedalActivity, Pedals};
use ptbd_core::evaluation::Evaluation;
use ptbd_core::fault::Alert;
use ptbd_core::outcome::Facts;
use ptbd_core::realtime::stats::{LoopStats, TickTiming};
use ptbd_core::schedule::trace::Table;
use ptbd_core::schedule::Schedule;
use ptbd_core::sequence::DEFAULT_MAX_ENERGY_RATIO;

/// Everything a recording holds, decoded.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The run's metadata.
    pub meta: RunMeta,
    /// The schedule driven.
    pub schedule: Schedule,
    /// Every recorded step, in order.
    pub steps: Vec<StepRow>,
    /// Every recorded telemetry message, in order.
    pub telemetry: Vec<PowertrainTelemetry>,
    /// The timing of every tick (real-time runs).
    pub timing: Vec<TickTiming>,
    /// Every state message the loop published (real-time runs).
    pub states: Vec<DaemonState>,
    /// Every loop-statistics message the loop published (real-time runs).
    pub loop_statistics: Vec<LoopStatistics>,
    /// The fault that stopped the run, if one did.
    pub fault: Option<Alert>,
    /// The limit warnings raised, in order.
    pub warnings: Vec<Alert>,
    /// The service's state transitions during the run (`ptbd serve`).
    pub transitions: Vec<super::Transition>,
    /// What `ptbd recover` skipped, each time it copied this recording (empty: the recording
    /// as written).
    pub recoveries: Vec<Recovery>,
    /// SHA-256 of the `schedule.csv` attachment's bytes as stored (lowercase hex).
    pub schedule_sha256: String,
}

/// The report's file.
pub const REPORT_JSON: &str = "report.json";
/// The report's page.
pub const REPORT_HTML: &str = "report.html";

fn parse_meta(map: &BTreeMap<String, String>) -> Result<RunMeta, String> {
    let get = |k: &str| {
        map.get(k)
            .ok_or_else(|| format!("recording metadata lacks `{k}`"))
    };
    let num = |k: &str| -> Result<f64, String> {
        get(k)?
            .parse()
            .map_err(|_| format!("metadata `{k}` is not a number"))
    };
    Ok(RunMeta {
        schedule: get("schedule")?.clone(),
        rate_hz: num("rate_hz")?,
        rated_power_kw: num("rated_power_kw")?,
        dt_s: num("dt_s")?,
        tolerance: serde_json::from_str(get("tolerance")?)
            .map_err(|e| format!("metadata `tolerance`: {e}"))?,
        bed: get("bed")?.clone(),
        mode: get("mode")?.clone(),
        version: get("version")?.clone(),
        config: get("config")?.clone(),
        drivetrain: json_opt(map, "drivetrain")?,
        driver: json_opt(map, "driver")?,
        run_id: json_opt(map, "run_id")?.unwrap_or(0),
        certification: json_opt(map, "certification")?,
        not_for_certification: map
            .get("not_for_certification")
            .filter(|h| *h != "null")
            .cloned(),
        config_sha256: map.get("config_sha256").filter(|h| *h != "null").cloned(),
        schedule_sha256: map.get("schedule_sha256").filter(|h| *h != "null").cloned(),
    })
}

/// An optional metadata field holding JSON (`null` or missing: none).
fn json_opt<T: serde::de::DeserializeOwned>(
    map: &BTreeMap<String, String>,
    key: &str,
) -> Result<Option<T>, String> {
    map.get(key).map_or(Ok(None), |text| {
        serde_json::from_str(text).map_err(|e| format!("metadata `{key}`: {e}"))
    })
}

fn parse_schedule(csv: &str, name: &str) -> Result<Schedule, String> {
    let table = Table::parse(csv, "schedule.csv").map_err(|e| e.0)?;
    let col = |c: &str| table.required(c).map_err(|e| e.0);
    Schedule::new(
        name,
        col("time_s")?,
        col("speed_mps")?,
        col("gradient_percent")?,
    )
    .map_err(|e| e.0)
}

/// Decodes a recording from its bytes.
pub fn read(bytes: &[u8]) -> Result<Recording, String> {
    let e = |e: mcap::McapError| e.to_string();
    let (mut meta, mut schedule_csv, mut recoveries) = (None, None, Vec::new());
    for record in mcap::read::LinearReader::new(bytes).map_err(e)? {
        match record.map_err(e)? {
            mcap::records::Record::Metadata(m) if m.name == "ptbd.run" => {
                meta = Some(parse_meta(&m.metadata)?)
            }
            mcap::records::Record::Metadata(m) if m.name == RECOVERY_METADATA => recoveries.push(
                json_opt(&m.metadata, "recovery")?
                    .ok_or_else(|| format!("metadata `{RECOVERY_METADATA}` lacks `recovery`"))?,
            ),
            mcap::records::Record::Attachment { header, data, .. }
                if header.name == "schedule.csv" =>
            {
                schedule_csv = Some((
                    String::from_utf8_lossy(&data).into_owned(),
                    crate::integrity::sha256_hex(&data),
                ))
            }
            _ => {}
        }
    }
    let meta = meta.ok_or("not a ptbd recording: no `ptbd.run` metadata")?;
    let (schedule_csv, schedule_sha256) =
        schedule_csv.ok_or("the recording has no schedule.csv attachment")?;
    let schedule = parse_schedule(&schedule_csv, "recorded schedule")?;
    let mut rec = Recording {
        meta,
        schedule,
        steps: Vec::new(),
        telemetry: Vec::new(),
        timing: Vec::new(),
        states: Vec::new(),
        loop_statistics: Vec::new(),
        fault: None,
        warnings: Vec::new(),
        transitions: Vec::new(),
        recoveries,
        schedule_sha256,
    };
    for message in messages(bytes, false) {
        let message = message.map_err(e)?;
        let data = &message.data[..];
        match message.channel.schema.as_ref().map(|s| s.name.as_str()) {
            Some("ptbd::Step") => rec.steps.push(own_cdr(data)?),
            Some("ptbd::Timing") => rec.timing.push(own_cdr(data)?),
            // The first fault is the run's; an E-stop during its stop follows it.
            Some(name) if FAULT_SCHEMA_NAMES.contains(&name) => {
                let fault = serde_json::from_slice(data).map_err(|e| e.to_string())?;
                rec.fault.get_or_insert(fault);
            }
            Some(name) if WARNING_SCHEMA_NAMES.contains(&name) => rec
                .warnings
                .push(serde_json::from_slice(data).map_err(|e| e.to_string())?),
            Some("ptbd.Transition") => rec
                .transitions
                .push(serde_json::from_slice(data).map_err(|e| e.to_string())?),
            Some(PowertrainTelemetry::TYPE_NAME) => rec.telemetry.push(protocol(data)?),
            Some(DaemonState::TYPE_NAME) => rec.states.push(protocol(data)?),
            Some(LoopStatistics::TYPE_NAME) => rec.loop_statistics.push(protocol(data)?),
            _ => {}
        }
    }
    Ok(rec)
}

/// The messages of an MCAP file in file order (`ignore_end_magic`: also of a file that lost its
/// end). No record inside a chunk may be longer than the file, the limit mcap's own
/// `LinearReader` sets: `mcap::MessageStream` sets none, so a corrupt record length in a
/// compressed chunk made it allocate that many bytes and abort (found by fuzzing).
pub(super) fn messages(
    bytes: &[u8],
    ignore_end_magic: bool,
) -> impl Iterator<Item = mcap::McapResult<mcap::Message<'static>>> + '_ {
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(bytes.len())
        .with_skip_end_magic(ignore_end_magic);
    mcap::io::MessageReader::new_with_options(bytes, options)
}

/// Decodes one of ptbd's own CDR records (after the 4-byte encapsulation header).
fn own_cdr<T: serde::de::DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    let body = data
        .get(4..)
        .ok_or("a message shorter than its encapsulation header")?;
    Ok(cdr_encoding::from_bytes::<T, LittleEndian>(body)
        .map_err(|e| e.to_string())?
        .0)
}

/// Decodes a protocol message (checked like any received message).
fn protocol<M: Message>(data: &[u8]) -> Result<M, String> {
    ptb_protocol::decode::<M>(data).map_err(|e| e.to_string())
}

/// The summary of a run that failed after it began (its loop panicked, its session was lost),
/// from what its finalised recording holds: never valid, the failure its first reason.
pub fn summary_of_failed_run(recording: &Path, error: &str) -> Result<Summary, String> {
    let bytes = std::fs::read(recording).map_err(|e| e.to_string())?;
    Ok(summarize_judged(&read(&bytes)?, Some(error)))
}

/// Recomputes the run's results from the recording.
pub fn summarize(rec: &Recording) -> Summary {
    summarize_judged(rec, None)
}

/// The run's results from the recording, judged as the run judged them, `failed` (why the
/// run failed after it began) added.
fn summarize_judged(rec: &Recording, failed: Option<&str>) -> Summary {
    let mut evaluation = Evaluation::new(rec.meta.tolerance);
    let mut activity = PedalActivity::with_cruise(rec.schedule.steady_cruise());
    for row in &rec.steps {
        evaluation.record(
            &rec.schedule,
            row.time_s,
            row.dt_s,
            row.speed_mps,
            row.accelerator,
            row.wheel_work_j,
        );
        activity.record(
            Pedals {
                accelerator: row.accelerator,
                brake: row.brake,
            },
            row.time_s,
            row.dt_s,
        );
    }
    let state = RunState {
        schedule: &rec.schedule,
        rated_power_kw: rec.meta.rated_power_kw,
        evaluation: &evaluation,
        pedal_activity: &activity,
        steps: rec.steps.len() as u64,
        dt_s: rec.meta.dt_s,
    };
    let info = RunInfo {
        mode: rec.meta.mode.clone(),
        bed: rec.meta.bed.clone(),
        rate_hz: rec.meta.rate_hz,
        run_id: rec.meta.run_id,
    };
    let mut s = summarize_state(
        &state,
        &info,
        rec.telemetry.first().copied(),
        rec.telemetry.last().copied(),
        0,
        0.0,
    );
    s.schedule = rec.meta.schedule.clone();
    if !rec.timing.is_empty() {
        let mut stats = LoopStats::default();
        for t in &rec.timing {
            stats.add(t);
        }
        s.loop_stats = Some(stats.summary(rec.meta.rate_hz));
    }
    s.fault = rec.fault.clone();
    s.add_warnings(&rec.warnings);
    // Judged as the run judged it: the charge balance against the recorded configuration's
    // limit, for certification as decided before the run began.
    let limit = ptbd_config::run::RunConfig::parse(&rec.meta.config, "the recorded configuration")
        .map_or(DEFAULT_MAX_ENERGY_RATIO, |c| {
            c.charge_balance.max_energy_ratio
        });
    s.certification = rec.meta.certification.unwrap_or(true);
    // The reason as recorded; a recording without one says only what its flag says.
    s.not_for_certification = rec
        .meta
        .not_for_certification
        .clone()
        .or_else(|| ptbd_core::outcome::not_for_certification(s.certification, &[]));
    s.judge(&Facts {
        failed: failed.map(str::to_owned),
        max_energy_ratio: Some(limit),
        missing_steps: missing_steps(&rec.steps),
        recoveries: rec.recoveries.iter().map(ToString::to_string).collect(),
        ..s.facts()
    });
    s
}

/// The gaps in the step numbers of `steps` (which count from 0), if any: `"1200..1599, 4000"`.
fn missing_steps(steps: &[StepRow]) -> Option<String> {
    let mut gaps = Vec::new();
    let mut next = 0;
    for row in steps {
        if row.step > next {
            gaps.push(match row.step - next {
                1 => next.to_string(),
                _ => format!("{next}..{}", row.step - 1),
            });
        }
        next = next.max(row.step + 1);
    }
    (!gaps.is_empty()).then(|| gaps.join(", "))
}

/// `report.json`: the summary's keys (recomputed) plus what only the recording can tell.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The results, recomputed: the same keys as `summary.json`.
    #[serde(flatten)]
    pub summary: Summary,
    /// Work of each powertrain component from the bed's telemetry (where it reports any).
    pub components: Option<ComponentWork>,
    /// The regressions against a reference run, when one was given.
    pub comparison: Option<ReferenceComparison>,
}

/// A comparison with a reference recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReferenceComparison {
    /// The reference recording.
    pub reference: String,
    /// Its schedule.
    pub reference_schedule: String,
    /// The numbers.
    #[serde(flatten)]
    pub comparison: Comparison,
}

/// The report of `rec`, compared with `reference` (named `reference_name`) if given.
pub fn report(
    rec: &Recording,
    reference: Option<(&str, &Recording)>,
    shift_margin_s: f64,
) -> Report {
    Report {
        summary: summarize(rec),
        components: (!rec.telemetry.is_empty()).then(|| component_work(&rec.telemetry)),
        comparison: reference.map(|(name, r)| ReferenceComparison {
            reference: name.to_owned(),
            reference_schedule: r.meta.schedule.clone(),
            comparison: compare(&rec.telemetry, &r.telemetry, shift_margin_s),
        }),
    }
}

impl std::fmt::Display for ReferenceComparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.comparison;
        writeln!(
            f,
            "against {} ({}): {} samples, {} excluded as gear shifts (± {} s)",
            self.reference,
            self.reference_schedule,
            c.samples,
            c.excluded_samples,
            c.shift_margin_s
        )?;
        for r in &c.regressions {
            writeln!(
                f,
                "  {:<20} R² {:.4} (>= {})  slope {:.4}  intercept {:.3}  {}",
                r.signal.name(),
                r.fit.r2,
                r.min_r2,
                r.fit.slope,
                r.fit.intercept,
                if r.pass { "ok" } else { "FAIL" }
            )?;
        }
        if let Some(ratio) = c.engine_positive_work_ratio {
            writeln!(
                f,
                "  positive engine work ratio {ratio:.4} (>= {MIN_ENGINE_WORK_RATIO})"
            )?;
        }
        write!(
            f,
            "  comparison {}",
            if c.pass { "PASSES" } else { "FAILS" }
        )
    }
}

/// Reads the recording at `path` and writes its report (no reference run) into `dir`.
pub fn write_for_file(path: &Path, dir: &Path) -> Result<(), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    write(
        &read(&bytes)?,
        None,
        ptbd_core::comparison::DEFAULT_SHIFT_MARGIN_S,
        dir,
    )
    .map(|_| ())
}

/// Writes `report.json` and the self-contained `report.html` of `recording` into `out` (see
/// [`report`]); returns the report and the path of `report.json`.
pub fn write(
    recording: &Recording,
    reference: Option<(&str, &Recording)>,
    shift_margin_s: f64,
    out: &Path,
) -> Result<(Report, PathBuf), String> {
    let report = report(recording, reference, shift_margin_s);
    std::fs::create_dir_all(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let path = out.join(REPORT_JSON);
    let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())? + "\n";
    crate::summary::write_atomic(&path, &json)?;
    let html =
        super::html::report_html(recording, &report).map_err(|e| format!("report.html: {e}"))?;
    crate::summary::write_atomic(&out.join(REPORT_HTML), &html)?;
    Ok((report, path))
}

/// Writes one CSV per topic into `dir`: `step.csv` (every field of `ptbd::Step`, units in the
/// column names) and, when present, `telemetry.csv`. Returns the files written.
pub fn export_csv(
    rec: &Recording,
    dir: &std::path::Path,
) -> Result<Vec<std::path::PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let err = |e: csv::Error| e.to_string();
    let steps = dir.join("step.csv");
    let mut w = csv::Writer::from_path(&steps).map_err(err)?;
    for row in &rec.steps {
        w.serialize(row).map_err(err)?;
    }
    w.flush().map_err(|e| e.to_string())?;
    let mut files = vec![steps];
    if !rec.timing.is_empty() {
        let path = dir.join("timing.csv");
        let mut w = csv::Writer::from_path(&path).map_err(err)?;
        for t in &rec.timing {
            w.serialize(t).map_err(err)?;
        }
        w.flush().map_err(|e| e.to_string())?;
        files.push(path);
    }
    if !rec.telemetry.is_empty() {
        let path = dir.join("telemetry.csv");
        let mut w = csv::Writer::from_path(&path).map_err(err)?;
        w.write_record([
            "bed_time_s",
            "present",
            "storage_soc",
            "storage_voltage_v",
            "storage_current_a",
            "storage_energy_j",
            "engine_speed_rad_s",
            "engine_torque_nm",
            "emachine_speed_rad_s",
            "emachine_torque_nm",
            "gear",
            "shifting",
        ])
        .map_err(err)?;
        for t in &rec.telemetry {
            let f = |v: f64| format!("{v:?}");
            w.write_record([
                f(t.bed_time_s),
                t.present.to_string(),
                f(t.storage_soc),
                f(t.storage_voltage_v),
                f(t.storage_current_a),
                f(t.storage_energy_j),
                f(t.engine_speed_rad_s),
                f(t.engine_torque_nm),
                f(t.emachine_speed_rad_s),
                f(t.emachine_torque_nm),
                t.gear.to_string(),
                u8::from(t.shifting).to_string(),
            ])
            .map_err(err)?;
        }
        w.flush().map_err(|e| e.to_string())?;
        files.push(path);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An MCAP record: opcode, length, body.
    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    /// A complete MCAP file with one zstd chunk whose only record claims 2⁶⁰ bytes: the chunk is
    /// a zstd frame with one raw block, so its content is exactly these bytes.
    fn huge_record_in_a_chunk() -> Vec<u8> {
        let mut content = vec![0x05]; // a message record ...
        content.extend_from_slice(&(1u64 << 60).to_le_bytes()); // ... of 2⁶⁰ bytes
        content.extend_from_slice(&[0; 16]);
        let mut frame = vec![0x28, 0xb5, 0x2f, 0xfd, 0x20, content.len() as u8];
        frame.extend_from_slice(&((content.len() as u32) << 3 | 1).to_le_bytes()[..3]);
        frame.extend_from_slice(&content);
        let mut chunk = [0u64, 0, content.len() as u64]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>();
        chunk.extend_from_slice(&0u32.to_le_bytes()); // no CRC
        chunk.extend_from_slice(&4u32.to_le_bytes());
        chunk.extend_from_slice(b"zstd");
        chunk.extend_from_slice(&(frame.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&frame);
        let mut file = mcap::MAGIC.to_vec();
        file.extend(record(0x01, &[0; 8])); // header: empty profile and library
        file.extend(record(0x06, &chunk));
        file.extend(record(0x0f, &[0; 4])); // data end
        file.extend(record(0x02, &[0; 20])); // footer: no summary
        file.extend_from_slice(mcap::MAGIC);
        file
    }

    #[test]
    fn a_record_longer_than_the_file_is_an_error_not_an_allocation() {
        let bytes = huge_record_in_a_chunk();
        for ignore_end_magic in [false, true] {
            let read: Vec<_> = messages(&bytes, ignore_end_magic).collect();
            assert!(
                matches!(
                    read[..],
                    [Err(mcap::McapError::RecordTooLarge { opcode: 0x05, len })] if len == 1 << 60
                ),
                "{read:?}"
            );
        }
    }

    #[test]
    fn recover_skips_a_chunk_with_a_record_longer_than_the_chunk() {
        let dir = std::env::temp_dir().join(format!("ptbd-huge-record-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (input, output) = (dir.join("damaged.mcap"), dir.join("recovered.mcap"));
        std::fs::write(&input, huge_record_in_a_chunk()).unwrap();
        let recovery = super::super::recover(&input, &output).unwrap();
        assert_eq!(recovery.messages, 0);
        assert!(recovery.complete, "{recovery:?}");
        assert!(
            matches!(&recovery.skipped[..], [s] if s.offset == 25 && s.reason.contains("1152921504606846976")),
            "{recovery:?}"
        );
        let recovered = std::fs::read(&output).unwrap();
        assert_eq!(messages(&recovered, false).count(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

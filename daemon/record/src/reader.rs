//! Reading a recording back: every record decoded into a [`Recording`] (`ptbd report`,
//! `ptbd verify`, `ptbd replay`), the messages of a file in file order ([`messages`], also for
//! `recover`).

use std::collections::BTreeMap;

use byteorder::LittleEndian;
use ptb_protocol::{DaemonState, LoopStatistics, Message, PowertrainTelemetry};

use crate::recover::RECOVERY_METADATA;
use crate::{Recovery, RunMeta, StepRow, Transition, FAULT_SCHEMA_NAMES, WARNING_SCHEMA_NAMES};
use ptbd_core::fault::Alert;
use ptbd_core::realtime::stats::TickTiming;
use ptbd_core::schedule::trace::Table;
use ptbd_core::schedule::{Schedule, ScheduleError};

/// Why a recording could not be decoded ([`read`]): it is no MCAP file or no ptbd recording,
/// its metadata or schedule is missing or malformed, or a record does not decode.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The MCAP file itself does not read.
    #[error("{0}")]
    Mcap(#[from] mcap::McapError),
    /// The file has no `ptbd.run` metadata record.
    #[error("not a ptbd recording: no `ptbd.run` metadata")]
    NotARecording,
    /// The run's metadata lacks a key.
    #[error("recording metadata lacks `{key}`")]
    MissingMeta { key: String },
    /// A numeric metadata value does not parse.
    #[error("metadata `{key}` is not a number")]
    NotANumber { key: String },
    /// A metadata value holding JSON does not parse.
    #[error("metadata `{key}`: {source}")]
    MetaJson {
        key: String,
        #[source]
        source: serde_json::Error,
    },
    /// A recovery metadata record lacks its `recovery` key.
    #[error("metadata `{RECOVERY_METADATA}` lacks `recovery`")]
    RecoveryWithoutKey,
    /// The file has no `schedule.csv` attachment.
    #[error("the recording has no schedule.csv attachment")]
    NoSchedule,
    /// The attached schedule is not a valid schedule.
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    /// A CDR record is shorter than its encapsulation header.
    #[error("a message shorter than its encapsulation header")]
    ShortMessage,
    /// A CDR record (step, timing) does not decode.
    #[error("{0}")]
    Cdr(#[from] cdr_encoding::Error),
    /// A JSON record (fault, warning, transition) does not decode.
    #[error("{0}")]
    Json(#[source] serde_json::Error),
    /// A protocol message does not decode.
    #[error(transparent)]
    Protocol(#[from] ptb_protocol::DecodeError),
}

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
    pub transitions: Vec<Transition>,
    /// What `ptbd recover` skipped, each time it copied this recording (empty: the recording
    /// as written).
    pub recoveries: Vec<Recovery>,
    /// SHA-256 of the `schedule.csv` attachment's bytes as stored (lowercase hex).
    pub schedule_sha256: String,
}

fn parse_meta(map: &BTreeMap<String, String>) -> Result<RunMeta, ReadError> {
    let get = |k: &str| {
        map.get(k)
            .ok_or_else(|| ReadError::MissingMeta { key: k.to_owned() })
    };
    let num = |k: &str| -> Result<f64, ReadError> {
        get(k)?
            .parse()
            .map_err(|_| ReadError::NotANumber { key: k.to_owned() })
    };
    Ok(RunMeta {
        schedule: get("schedule")?.clone(),
        rate_hz: num("rate_hz")?,
        rated_power_kw: num("rated_power_kw")?,
        dt_s: num("dt_s")?,
        tolerance: serde_json::from_str(get("tolerance")?).map_err(|source| {
            ReadError::MetaJson {
                key: "tolerance".to_owned(),
                source,
            }
        })?,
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
) -> Result<Option<T>, ReadError> {
    map.get(key).map_or(Ok(None), |text| {
        serde_json::from_str(text).map_err(|source| ReadError::MetaJson {
            key: key.to_owned(),
            source,
        })
    })
}

fn parse_schedule(csv: &str, name: &str) -> Result<Schedule, ScheduleError> {
    let table = Table::parse(csv, "schedule.csv")?;
    let col = |c: &str| table.required(c);
    Schedule::new(
        name,
        col("time_s")?,
        col("speed_mps")?,
        col("gradient_percent")?,
    )
}

/// Decodes a recording from its bytes.
pub fn read(bytes: &[u8]) -> Result<Recording, ReadError> {
    let (mut meta, mut schedule_csv, mut recoveries) = (None, None, Vec::new());
    for record in mcap::read::LinearReader::new(bytes)? {
        match record? {
            mcap::records::Record::Metadata(m) if m.name == "ptbd.run" => {
                meta = Some(parse_meta(&m.metadata)?)
            }
            mcap::records::Record::Metadata(m) if m.name == RECOVERY_METADATA => recoveries
                .push(json_opt(&m.metadata, "recovery")?.ok_or(ReadError::RecoveryWithoutKey)?),
            mcap::records::Record::Attachment { header, data, .. }
                if header.name == "schedule.csv" =>
            {
                schedule_csv = Some((
                    String::from_utf8_lossy(&data).into_owned(),
                    crate::sha256_hex(&data),
                ))
            }
            _ => {}
        }
    }
    let meta = meta.ok_or(ReadError::NotARecording)?;
    let (schedule_csv, schedule_sha256) = schedule_csv.ok_or(ReadError::NoSchedule)?;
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
        let message = message?;
        let data = &message.data[..];
        match message.channel.schema.as_ref().map(|s| s.name.as_str()) {
            Some("ptbd::Step") => rec.steps.push(own_cdr(data)?),
            Some("ptbd::Timing") => rec.timing.push(own_cdr(data)?),
            // The first fault is the run's; an E-stop during its stop follows it.
            Some(name) if FAULT_SCHEMA_NAMES.contains(&name) => {
                let fault = serde_json::from_slice(data).map_err(ReadError::Json)?;
                rec.fault.get_or_insert(fault);
            }
            Some(name) if WARNING_SCHEMA_NAMES.contains(&name) => rec
                .warnings
                .push(serde_json::from_slice(data).map_err(ReadError::Json)?),
            Some("ptbd.Transition") => rec
                .transitions
                .push(serde_json::from_slice(data).map_err(ReadError::Json)?),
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
pub fn messages(
    bytes: &[u8],
    ignore_end_magic: bool,
) -> impl Iterator<Item = mcap::McapResult<mcap::Message<'static>>> + '_ {
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(bytes.len())
        .with_skip_end_magic(ignore_end_magic);
    mcap::io::MessageReader::new_with_options(bytes, options)
}

/// Decodes one of ptbd's own CDR records (after the 4-byte encapsulation header).
fn own_cdr<T: serde::de::DeserializeOwned>(data: &[u8]) -> Result<T, ReadError> {
    let body = data.get(4..).ok_or(ReadError::ShortMessage)?;
    Ok(cdr_encoding::from_bytes::<T, LittleEndian>(body)?.0)
}

/// Decodes a protocol message (checked like any received message).
fn protocol<M: Message>(data: &[u8]) -> Result<M, ReadError> {
    Ok(ptb_protocol::decode::<M>(data)?)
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
    fn an_mcap_file_without_the_run_metadata_is_not_a_recording() {
        let mut w = mcap::WriteOptions::new()
            .create(std::io::Cursor::new(Vec::new()))
            .unwrap();
        w.finish().unwrap();
        let file = w.into_inner().into_inner();
        assert!(matches!(read(&file), Err(ReadError::NotARecording)));
        assert!(matches!(read(b"not mcap"), Err(ReadError::Mcap(_))));
        let meta = BTreeMap::from([("schedule".to_owned(), "s".to_owned())]);
        assert!(
            matches!(parse_meta(&meta), Err(ReadError::MissingMeta { key }) if key == "rate_hz")
        );
        assert!(matches!(own_cdr::<u8>(&[0]), Err(ReadError::ShortMessage)));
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
        let recovery = crate::recover(&input, &output).unwrap();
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

//! `ptbd recover`: a readable copy of a recording that lost its end (a killed process) or was
//! damaged on the disk.
//!
//! The file is walked record by record. A chunk that does not decode (bad CRC, bad length,
//! garbage, a record that does not parse) is skipped whole and the walk goes on after it; where
//! the damage hides where the next record begins (a length that does not add up, an unknown
//! opcode, a length past the end of the file), the walk goes on at the next chunk found by
//! scanning for one that decodes completely (header, length, decompression and CRC). Every part
//! skipped is returned with its offset, size, reason and, when the message indexes following a
//! chunk survived, the number of messages they list. The copy carries the metadata record
//! [`RECOVERY_METADATA`] saying so, and a report of it is never VALID
//! (`ptbd_report::report::summarize`).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::records::{op, Channel, MessageHeader, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::{Deserialize, Serialize};

use super::mcap_text;

/// Why [`recover`] could not make a copy: the input cannot be read or is no MCAP file, the
/// output is the input, or the copy cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    /// The damaged recording could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The output is the input file itself (by any path or link): refused, nothing written.
    #[error(
        "--out {} is the recording being recovered ({}): write the copy to another file",
        output.display(),
        input.display()
    )]
    SameFile { input: PathBuf, output: PathBuf },
    /// The input does not begin with the MCAP magic.
    #[error("{} is not an MCAP file (it does not begin with the MCAP magic)", path.display())]
    NotMcap { path: PathBuf },
    /// The copy could not be created.
    #[error("cannot create {}: {source}", path.display())]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Writing the copy failed in the MCAP writer.
    #[error("{}", mcap_text(.0))]
    Mcap(#[from] mcap::McapError),
    /// What was recovered could not be serialised for the copy's metadata.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// Writing out the copy's last buffered bytes failed.
    #[error("cannot write {}: {source}", path.display())]
    Flush {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Name of the metadata record that marks a recovered recording (key `recovery`: a
/// [`Recovery`] as JSON).
pub const RECOVERY_METADATA: &str = "ptbd.recovery";

/// A chunk claiming more than this uncompressed is damage, not data (ptbd writes 1 MiB).
const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// The rescan's budget: the uncompressed bytes it may decode in candidates that turn out
/// damaged, in all, are at most this many times the file's size plus [`RESCAN_EXTRA_BYTES`].
/// Every offset costs a constant check first (opcode, length, chunk header, compression name);
/// only a candidate that passes them all is decompressed and its CRC checked. Without a budget
/// a crafted file of nested candidates made that quadratic in the file's size; with it
/// `recover` takes time linear in the file's size (and in what its intact chunks hold). ptbd's
/// chunks compress about tenfold, so a damaged real file stays far within it.
const RESCAN_BUDGET_PER_BYTE: u64 = 16;
/// See [`RESCAN_BUDGET_PER_BYTE`]: 64 MiB, room for a small file's damaged chunks.
const RESCAN_EXTRA_BYTES: u64 = 64 << 20;
/// The longest compression name a candidate chunk may carry (`zstd`, `lz4` or none).
const MAX_COMPRESSION_NAME: usize = 16;

/// A part of the damaged file that was skipped.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Skipped {
    /// Where it begins, bytes from the start of the file.
    pub offset: u64,
    /// Its length, bytes.
    pub bytes: u64,
    /// Why it was skipped.
    pub reason: String,
    /// Messages the skipped chunk held according to the message indexes that follow it, when
    /// they survived.
    pub messages: Option<u64>,
}

/// What [`recover`] found and copied.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Recovery {
    /// Messages copied.
    pub messages: u64,
    /// The parts skipped, in file order (the unfinished end of a killed recording among them).
    pub skipped: Vec<Skipped>,
    /// Messages read whose channel was defined in a skipped part: not copied.
    pub orphaned_messages: u64,
    /// Whether the data section ended as a finished file's does (its data-end record).
    pub complete: bool,
    /// Messages the damaged file's own statistics claim, when its summary section is intact.
    pub claimed_messages: Option<u64>,
}

impl std::fmt::Display for Skipped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} bytes at offset {}: {}",
            self.bytes, self.offset, self.reason
        )?;
        if let Some(n) = self.messages {
            write!(f, " ({n} messages by its message indexes)")?;
        }
        Ok(())
    }
}

impl std::fmt::Display for Recovery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} messages recovered", self.messages)?;
        if !self.skipped.is_empty() {
            let bytes: u64 = self.skipped.iter().map(|s| s.bytes).sum();
            let listed: u64 = self.skipped.iter().filter_map(|s| s.messages).sum();
            write!(f, ", {} parts skipped ({bytes} bytes", self.skipped.len())?;
            if listed > 0 {
                write!(f, ", {listed} messages by their indexes")?;
            }
            write!(f, ")")?;
        }
        if self.orphaned_messages > 0 {
            write!(
                f,
                ", {} messages of channels defined in a skipped part dropped",
                self.orphaned_messages
            )?;
        }
        if !self.complete {
            write!(f, ", the writer never finished the file")?;
        }
        if let Some(claimed) = self.claimed_messages {
            write!(
                f,
                "; the file's statistics claim {claimed} messages ({} lost)",
                claimed.saturating_sub(self.messages)
            )?;
        }
        Ok(())
    }
}

/// Damage met in the input.
enum Damage {
    /// The record's length is trustworthy: skip it and go on after it.
    Contained(String),
    /// Where the next record begins is unknown: scan for one.
    Boundary(String),
}

/// What one record of the input told the walk.
enum Step {
    /// Go on with the next record.
    Next,
    /// A message index listing this many messages: go on.
    Index(u64),
    /// The data section ended.
    End,
    /// The record is damaged.
    Damaged(Damage),
}

/// A record of the input: opcode, body and where the next one begins.
fn frame(bytes: &[u8], pos: usize) -> Result<(u8, &[u8], usize), String> {
    let header = bytes
        .get(pos..pos + 9)
        .ok_or("the file ends inside a record's opcode and length")?;
    let opcode = header[0];
    if !matches!(opcode, op::HEADER..=op::DATA_END) {
        return Err(format!("unknown record opcode {opcode:#04x}"));
    }
    let len = u64::from_le_bytes(header[1..].try_into().expect("8 bytes"));
    let available = (bytes.len() - pos - 9) as u64;
    if len > available {
        return Err(if opcode == op::CHUNK && len == u64::MAX {
            "a chunk the writer never completed (the file ends inside it)".to_owned()
        } else {
            format!("a record (opcode {opcode:#04x}) of {len} bytes, {available} left in the file")
        });
    }
    let end = pos + 9 + len as usize;
    Ok((opcode, &bytes[pos + 9..end], end))
}

/// The records of a chunk, all decoded and its CRC checked, or why not.
fn decode_chunk(body: &[u8]) -> Result<Vec<Record<'static>>, Damage> {
    let header = match mcap::parse_record(op::CHUNK, body) {
        Ok(Record::Chunk { header, .. }) => header,
        Ok(_) => unreachable!("a chunk opcode parses as a chunk"),
        Err(e) => return Err(Damage::Boundary(format!("chunk header: {e}"))),
    };
    // start and end time, uncompressed size, CRC, compression string, compressed size
    let header_bytes = 8 + 8 + 8 + 4 + 4 + header.compression.len() as u64 + 8;
    if header_bytes.checked_add(header.compressed_size) != Some(body.len() as u64) {
        return Err(Damage::Boundary(format!(
            "bad chunk length: a record of {} bytes holding {} compressed bytes",
            body.len(),
            header.compressed_size
        )));
    }
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(Damage::Contained(format!(
            "a chunk claiming {} bytes uncompressed",
            header.uncompressed_size
        )));
    }
    let content = |e: mcap::McapError| Damage::Contained(format!("chunk content: {e}"));
    let records = chunk_records(body, header.uncompressed_size).map_err(content)?;
    match records.iter().find(|r| {
        !matches!(
            r,
            Record::Schema { .. } | Record::Channel(_) | Record::Message { .. }
        )
    }) {
        Some(r) => Err(Damage::Contained(format!(
            "a record of opcode {:#04x} inside a chunk",
            r.opcode()
        ))),
        None => Ok(records),
    }
}

/// The records inside the chunk record `body`, its CRC checked, none longer than the chunk's
/// `uncompressed_size` or its body: mcap's `ChunkReader` sets no such limit, so a corrupt
/// record length in a compressed chunk made it allocate that many bytes and abort (found by
/// fuzzing).
fn chunk_records(body: &[u8], uncompressed_size: u64) -> mcap::McapResult<Vec<Record<'static>>> {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(
                usize::try_from(uncompressed_size).map_or(usize::MAX, |n| n.max(body.len())),
            ),
    );
    let record = [&[op::CHUNK][..], &(body.len() as u64).to_le_bytes(), body].concat();
    let mut input = &record[..];
    let mut records = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(need) => {
                let (now, later) = input.split_at(need.min(input.len()));
                reader.insert(now.len()).copy_from_slice(now);
                reader.notify_read(now.len());
                input = later;
            }
            LinearReadEvent::Record { opcode, data } => {
                records.push(mcap::parse_record(opcode, data)?.into_owned());
            }
        }
    }
    Ok(records)
}

/// The uncompressed size a chunk record's `body` claims, if its header is consistent with the
/// body's length: constant work, before anything is decompressed.
fn claimed_size(body: &[u8]) -> Option<u64> {
    let u64_at = |at: usize| Some(u64::from_le_bytes(body.get(at..at + 8)?.try_into().ok()?));
    // start and end time, uncompressed size, CRC, compression name, compressed size
    let uncompressed = u64_at(16)?;
    let name_len = u32::from_le_bytes(body.get(28..32)?.try_into().ok()?) as usize;
    if name_len > MAX_COMPRESSION_NAME {
        return None;
    }
    let compressed = u64_at(32 + name_len)?;
    let header = 40 + name_len as u64;
    (header.checked_add(compressed) == Some(body.len() as u64) && uncompressed <= MAX_CHUNK_BYTES)
        .then_some(uncompressed)
}

/// Where the walk goes on after damage at `from - 1`: the next chunk that decodes completely,
/// or the data-end record, or the end of the file. A candidate that passes the constant checks
/// ([`claimed_size`]) is decoded only while `budget` (uncompressed bytes) covers its claim;
/// a damaged one is taken from it ([`RESCAN_BUDGET_PER_BYTE`]).
fn resync(bytes: &[u8], from: usize, budget: &mut u64) -> usize {
    (from..bytes.len())
        .find(|&i| match (bytes[i], frame(bytes, i)) {
            (op::CHUNK, Ok((_, body, _))) => match claimed_size(body) {
                Some(claim) if claim <= *budget => {
                    let intact = decode_chunk(body).is_ok();
                    if !intact {
                        *budget -= claim;
                    }
                    intact
                }
                _ => false,
            },
            (op::DATA_END, Ok((_, body, _))) => body.len() == 4,
            _ => false,
        })
        .unwrap_or(bytes.len())
}

/// The copy being written, with the schemas and channels read so far.
struct Salvage<W: Write + std::io::Seek> {
    w: mcap::Writer<W>,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channels: HashMap<u16, Channel>,
    /// Input channel id → the copy's (`None`: defined in a skipped part).
    ids: HashMap<u16, Option<u16>>,
    recovery: Recovery,
}

impl<W: Write + std::io::Seek> Salvage<W> {
    /// Copies one record of the input (or takes its schema or channel); `Err`: the copy
    /// cannot be written.
    fn record(&mut self, opcode: u8, body: &[u8]) -> Result<Step, RecoverError> {
        if opcode == op::CHUNK {
            return match decode_chunk(body) {
                Ok(records) => {
                    for r in records {
                        self.take(r)?;
                    }
                    Ok(Step::Next)
                }
                Err(damage) => Ok(Step::Damaged(damage)),
            };
        }
        match mcap::parse_record(opcode, body) {
            Err(e) => Ok(Step::Damaged(Damage::Contained(format!(
                "record of opcode {opcode:#04x}: {e}"
            )))),
            Ok(Record::MessageIndex(index)) => Ok(Step::Index(index.records.len() as u64)),
            Ok(Record::DataEnd(_)) => Ok(Step::End),
            Ok(Record::Metadata(m)) => {
                self.w.write_metadata(&m)?;
                Ok(Step::Next)
            }
            Ok(Record::Attachment { header, data, .. }) => {
                self.w.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name,
                    media_type: header.media_type,
                    data,
                })?;
                Ok(Step::Next)
            }
            Ok(r) => {
                self.take(r.into_owned())?;
                Ok(Step::Next)
            }
        }
    }

    /// A schema, channel or message (outside a chunk or out of one); anything else is index
    /// or header data the copy makes anew.
    fn take(&mut self, record: Record<'static>) -> Result<(), RecoverError> {
        match record {
            Record::Schema { header, data } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                self.channels.insert(c.id, c);
            }
            Record::Message { header, data } => self.message(&header, &data)?,
            _ => {}
        }
        Ok(())
    }

    fn message(&mut self, header: &MessageHeader, data: &[u8]) -> Result<(), RecoverError> {
        let id = match self.ids.get(&header.channel_id) {
            Some(&id) => id,
            None => {
                let id = self.add_channel(header.channel_id)?;
                self.ids.insert(header.channel_id, id);
                id
            }
        };
        let Some(channel_id) = id else {
            self.recovery.orphaned_messages += 1;
            return Ok(());
        };
        self.w.write_to_known_channel(
            &MessageHeader {
                channel_id,
                ..*header
            },
            data,
        )?;
        self.recovery.messages += 1;
        Ok(())
    }

    /// The copy's id of input channel `id`, added with its schema; `None` when either was
    /// not read.
    fn add_channel(&mut self, id: u16) -> Result<Option<u16>, RecoverError> {
        let Some(channel) = self.channels.get(&id) else {
            return Ok(None);
        };
        let schema_id = match channel.schema_id {
            0 => 0,
            s => match self.schemas.get(&s) {
                Some((name, encoding, data)) => self.w.add_schema(name, encoding, data)?,
                None => return Ok(None),
            },
        };
        self.w
            .add_channel(
                schema_id,
                &channel.topic,
                &channel.message_encoding,
                &channel.metadata,
            )
            .map(Some)
            .map_err(RecoverError::Mcap)
    }

    /// Walks the input from after its magic to the end of its data section.
    fn walk(&mut self, bytes: &[u8]) -> Result<(), RecoverError> {
        let mut pos = mcap::MAGIC.len();
        let mut budget = RESCAN_EXTRA_BYTES
            .saturating_add(RESCAN_BUDGET_PER_BYTE.saturating_mul(bytes.len() as u64));
        // The chunk skipped whole just before, whose message indexes may follow.
        let mut skipped_chunk = None;
        while pos < bytes.len() {
            let reason = match frame(bytes, pos) {
                Err(reason) => reason,
                Ok((opcode, body, end)) => match self.record(opcode, body)? {
                    Step::End => {
                        self.recovery.complete = true;
                        return Ok(());
                    }
                    Step::Index(n) => {
                        if let Some(i) = skipped_chunk {
                            let s: &mut Skipped = &mut self.recovery.skipped[i];
                            s.messages = Some(s.messages.unwrap_or(0) + n);
                        }
                        pos = end;
                        continue;
                    }
                    Step::Next => {
                        skipped_chunk = None;
                        pos = end;
                        continue;
                    }
                    Step::Damaged(Damage::Contained(reason)) => {
                        skipped_chunk =
                            (opcode == op::CHUNK).then_some(self.recovery.skipped.len());
                        self.skip(pos, end, reason);
                        pos = end;
                        continue;
                    }
                    Step::Damaged(Damage::Boundary(reason)) => reason,
                },
            };
            skipped_chunk = None;
            let next = resync(bytes, pos + 1, &mut budget);
            self.skip(pos, next, reason);
            pos = next;
        }
        Ok(())
    }

    fn skip(&mut self, from: usize, to: usize, reason: String) {
        self.recovery.skipped.push(Skipped {
            offset: from as u64,
            bytes: (to - from) as u64,
            reason,
            messages: None,
        });
    }
}

/// Reads every message that survives in the recording `input` and writes a complete,
/// readable copy to `output`, marked as recovered (metadata [`RECOVERY_METADATA`]); returns
/// what was copied and what was skipped. An `output` that is `input` (the same file, by any
/// path or link) is refused before anything is written: the damaged file is the evidence.
pub fn recover(input: &Path, output: &Path) -> Result<Recovery, RecoverError> {
    use std::os::unix::fs::MetadataExt;
    let bytes = std::fs::read(input).map_err(|source| RecoverError::Read {
        path: input.to_path_buf(),
        source,
    })?;
    let same =
        |a: &std::fs::Metadata, b: &std::fs::Metadata| a.dev() == b.dev() && a.ino() == b.ino();
    if let (Ok(i), Ok(o)) = (std::fs::metadata(input), std::fs::metadata(output)) {
        if same(&i, &o) {
            return Err(RecoverError::SameFile {
                input: input.to_path_buf(),
                output: output.to_path_buf(),
            });
        }
    }
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecoverError::NotMcap {
            path: input.to_path_buf(),
        });
    }
    let file = File::create(output).map_err(|source| RecoverError::Create {
        path: output.to_path_buf(),
        source,
    })?;
    let w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("ptbd")
        .create(BufWriter::new(file))?;
    let mut copy = Salvage {
        w,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        ids: HashMap::new(),
        recovery: Recovery::default(),
    };
    copy.walk(&bytes)?;
    let mut recovery = copy.recovery;
    recovery.claimed_messages = mcap::Summary::read(&bytes)
        .ok()
        .flatten()
        .and_then(|s| s.stats)
        .map(|s| s.message_count);
    let json = serde_json::to_string(&recovery)?;
    let mut w = copy.w;
    w.write_metadata(&mcap::records::Metadata {
        name: RECOVERY_METADATA.into(),
        metadata: BTreeMap::from([("recovery".to_owned(), json)]),
    })?;
    w.finish()?;
    w.into_inner()
        .flush()
        .map_err(|source| RecoverError::Flush {
            path: output.to_path_buf(),
            source,
        })?;
    Ok(recovery)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A finished MCAP file with one chunk of `messages` messages; the chunk's record.
    fn one_chunk(messages: u64) -> Vec<u8> {
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .create(std::io::Cursor::new(Vec::new()))
            .unwrap();
        let channel = w.add_channel(0, "t", "json", &BTreeMap::new()).unwrap();
        for i in 0..messages {
            let header = MessageHeader {
                channel_id: channel,
                sequence: i as u32,
                log_time: i,
                publish_time: i,
            };
            w.write_to_known_channel(&header, b"{\"x\": 1}").unwrap();
        }
        w.finish().unwrap();
        let file = w.into_inner().into_inner();
        let mut budget = u64::MAX;
        let at = resync(&file, mcap::MAGIC.len(), &mut budget);
        let (opcode, _, end) = frame(&file, at).unwrap();
        assert_eq!((opcode, budget), (op::CHUNK, u64::MAX));
        file[at..end].to_vec()
    }

    #[test]
    fn the_damaged_file_itself_or_a_file_that_is_no_mcap_is_refused() {
        let dir = std::env::temp_dir().join(format!("ptbd-recover-refused-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let input = dir.join("damaged.mcap");
        std::fs::write(&input, b"not an MCAP file").unwrap();
        let out = dir.join("copy.mcap");
        assert!(matches!(
            recover(&input, &input),
            Err(RecoverError::SameFile { .. })
        ));
        assert!(matches!(
            recover(&input, &out),
            Err(RecoverError::NotMcap { path }) if path == input
        ));
        assert!(matches!(
            recover(&dir.join("missing.mcap"), &out),
            Err(RecoverError::Read { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_rescan_decodes_damaged_candidates_within_its_budget_only() {
        let good = one_chunk(1000);
        let claim = claimed_size(&good[9..]).unwrap();
        assert!(claim > 10_000, "{claim}");
        let mut bad = good.clone();
        bad[9 + 24] ^= 0xff; // the CRC of the uncompressed records
        assert!(matches!(decode_chunk(&bad[9..]), Err(Damage::Contained(_))));
        let mut file = mcap::MAGIC.to_vec();
        file.push(0xff);
        for _ in 0..5 {
            file.extend_from_slice(&bad);
        }
        let good_at = file.len();
        file.extend_from_slice(&good);
        // Enough budget: each damaged candidate decoded once, the intact chunk found.
        let mut budget = 10 * claim;
        assert_eq!(resync(&file, mcap::MAGIC.len() + 1, &mut budget), good_at);
        assert_eq!(budget, 5 * claim);
        // Two and a half candidates' worth: two decoded, none after (the constant checks only).
        let mut budget = 5 * claim / 2;
        assert_eq!(
            resync(&file, mcap::MAGIC.len() + 1, &mut budget),
            file.len()
        );
        assert_eq!(budget, 5 * claim / 2 - 2 * claim);
        // A header whose lengths do not add up is no candidate at all.
        let mut short = good.clone();
        short.pop();
        assert_eq!(claimed_size(&short[9..]), None);
    }
}

//! The writer thread of a recording and the producer's handle on its queue.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ptbd_core::realtime::stats::LatencyHistogram;
use ptbd_core::schedule::Schedule;

use crate::{mcap_text, schedule_csv, sha256_hex, EncodeError, Event, RunMeta, Topic};

/// Why a recording could not be written, found by the writer thread (creating, writing or
/// syncing the file) or when its recorder is finished.
#[derive(Debug, thiserror::Error)]
pub enum WriterError {
    /// The file could not be created.
    #[error("cannot create {}: {source}", path.display())]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file's handle could not be duplicated (for syncing it while the writer holds it).
    #[error("cannot open {} twice: {source}", path.display())]
    Reopen {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer failed (a full disk among its I/O errors).
    #[error("{}", mcap_text(.0))]
    Mcap(#[from] mcap::McapError),
    /// Syncing a chunk or the file's end to the disk failed.
    #[error("cannot sync the recording to the disk: {0}")]
    Sync(#[source] std::io::Error),
    /// Writing out the file's last buffered bytes failed.
    #[error("cannot write {}: {source}", path.display())]
    Flush {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The run's metadata could not be serialised.
    #[error("{0}")]
    Metadata(#[source] serde_json::Error),
    /// A record could not be encoded.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// The writer thread panicked.
    #[error("recorder thread panicked")]
    Panicked,
    /// The writer thread could not be started.
    #[error("could not start the recorder for {}", path.display())]
    NotStarted { path: PathBuf },
}

/// What hears each record as it is queued (the live view of `ptbd serve`, the service's own
/// view of its run): offered, never waited for, so an implementation drops rather than waits.
pub trait Tap: Send + Sync {
    /// Offers `event`, queued for the recording too.
    fn offer(&self, event: &Event);
}

/// A cheap handle for the producer side; never blocks, but for [`RecordSink::send_waiting`].
#[derive(Clone)]
pub struct RecordSink {
    tx: SyncSender<Event>,
    dropped: Arc<AtomicU64>,
    failed: Arc<AtomicBool>,
    taps: Vec<Arc<dyn Tap>>,
}

impl RecordSink {
    /// The same sink, also offering each record to `tap` (never waiting for it).
    pub fn with_tap(mut self, tap: Arc<dyn Tap>) -> Self {
        self.taps.push(tap);
        self
    }

    fn offer_taps(&self, event: &Event) {
        for tap in &self.taps {
            tap.offer(event);
        }
    }

    /// Queues an event; a full queue drops it (counted).
    pub fn send(&self, event: Event) {
        if !self.try_send(event) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues an event, waiting while the queue is full: for runs in virtual time, where the
    /// producer may wait for the disk and nothing need be dropped (never on a real-time loop).
    /// A writer that has stopped (it failed) counts the event as dropped.
    pub fn send_waiting(&self, event: Event) {
        self.offer_taps(&event);
        if self.tx.send(event).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Whether the writer failed (a full disk, an I/O error): nothing more reaches the file.
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Relaxed)
    }

    /// Queues an event if there is room; `false` (nothing counted) when the queue is full.
    pub fn try_send(&self, event: Event) -> bool {
        self.offer_taps(&event);
        !matches!(
            self.tx.try_send(event),
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_))
        )
    }
}

/// The writer thread of one recording.
pub struct Recorder {
    sink: Option<RecordSink>,
    thread: Option<JoinHandle<Result<Written, WriterError>>>,
    dropped: Arc<AtomicU64>,
    path: PathBuf,
}

/// Records the queue holds before it drops (a few seconds at 10 kHz).
const QUEUE_LEN: usize = 65_536;

/// When the writer ends a chunk, and whether it then syncs the file.
///
/// The writer decides every chunk boundary itself (the `mcap` crate's own size trigger is off),
/// so every chunk ends here, and with `sync` every chunk reaches the disk (`fdatasync`) before
/// the writer takes the next record: a crash loses at most the chunk being filled, and a full
/// or failing disk is met at the latest when that chunk ends, during the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkPolicy {
    /// A chunk ends once this much wall time has passed since its first record reached the
    /// writer, whether more records come or not.
    pub span: Duration,
    /// … or once its records hold this many bytes (uncompressed), whichever comes first.
    pub max_bytes: u64,
    /// Whether each chunk, and the end of the file, is synced to the disk.
    pub sync: bool,
}

impl Default for ChunkPolicy {
    /// One second or 1 MiB, synced: at 1 kHz a chunk is a second of the run (about 0.3 MiB);
    /// an in-process run (some 300 times real time) ends one per MiB, about ten a second.
    fn default() -> Self {
        Self {
            span: Duration::from_secs(1),
            max_bytes: 1 << 20,
            sync: true,
        }
    }
}

/// Bytes of a message record besides its data: opcode, length, channel, sequence, two times.
const MESSAGE_OVERHEAD_BYTES: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// The open chunk of a recording being written, and the file to sync when it ends.
struct Chunks {
    policy: ChunkPolicy,
    file: File,
    /// When the open chunk's first record reached the writer; `None`: no chunk is open.
    opened: Option<Instant>,
    bytes: u64,
    syncs: LatencyHistogram,
}

impl Chunks {
    /// How long the writer may wait for a record before the open chunk is due.
    fn wait(&self) -> Option<Duration> {
        self.opened
            .map(|t| (t + self.policy.span).saturating_duration_since(Instant::now()))
    }

    /// Counts a record of `data_bytes` written into the open chunk (opening it); whether the
    /// chunk is now due to end.
    fn add(&mut self, data_bytes: usize) -> bool {
        let opened = *self.opened.get_or_insert_with(Instant::now);
        self.bytes += data_bytes as u64 + MESSAGE_OVERHEAD_BYTES;
        self.bytes >= self.policy.max_bytes || opened.elapsed() >= self.policy.span
    }

    /// Ends the open chunk: written out and, by the policy, synced.
    fn end<W: std::io::Write + std::io::Seek>(
        &mut self,
        w: &mut mcap::Writer<W>,
    ) -> Result<(), WriterError> {
        w.flush()?;
        self.opened = None;
        self.bytes = 0;
        self.sync()
    }

    fn sync(&mut self) -> Result<(), WriterError> {
        if self.policy.sync {
            let t0 = Instant::now();
            self.file.sync_data().map_err(WriterError::Sync)?;
            self.syncs.record_ns(t0.elapsed().as_nanos() as u64);
        }
        Ok(())
    }
}

/// What the writer thread wrote.
struct Written {
    records: u64,
    syncs: LatencyHistogram,
}

fn write_all(
    path: &Path,
    meta: &RunMeta,
    schedule: &Schedule,
    policy: ChunkPolicy,
    rx: Receiver<Event>,
) -> Result<Written, WriterError> {
    let file = File::create(path).map_err(|source| WriterError::Create {
        path: path.to_path_buf(),
        source,
    })?;
    let mut chunks = Chunks {
        policy,
        file: file.try_clone().map_err(|source| WriterError::Reopen {
            path: path.to_path_buf(),
            source,
        })?,
        opened: None,
        bytes: 0,
        syncs: LatencyHistogram::default(),
    };
    let options = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(None)
        .profile("ptbd");
    let mut w = options.create(BufWriter::new(file))?;
    let csv = schedule_csv(schedule);
    // The hashes of what is recorded, decided here from it.
    let meta = RunMeta {
        config_sha256: Some(sha256_hex(meta.config.as_bytes())),
        schedule_sha256: Some(sha256_hex(csv.as_bytes())),
        ..meta.clone()
    };
    let json = serde_json::to_value(&meta).map_err(WriterError::Metadata)?;
    let metadata: BTreeMap<String, String> = json
        .as_object()
        .into_iter()
        .flatten()
        .map(|(k, v)| {
            (
                k.clone(),
                v.as_str().map_or_else(|| v.to_string(), str::to_owned),
            )
        })
        .collect();
    w.write_metadata(&mcap::records::Metadata {
        name: "ptbd.run".into(),
        metadata,
    })?;
    w.attach(&mcap::Attachment {
        log_time: 0,
        create_time: 0,
        name: "schedule.csv".into(),
        media_type: "text/csv".into(),
        data: csv.into_bytes().into(),
    })?;
    let none = BTreeMap::new();
    let mut channels = BTreeMap::new();
    for topic in Topic::ALL {
        let t = topic.schema(&meta.bed);
        let id = w.add_schema(t.schema_name, t.schema_encoding, t.schema.as_bytes())?;
        let channel = w.add_channel(id, &t.topic, t.message_encoding, &none)?;
        channels.insert(topic, channel);
    }
    // The schemas and channels in a chunk of their own, on the disk before the first record:
    // whatever chunk is lost later, `recover` can still read the others.
    chunks.end(&mut w)?;
    let mut count = 0u64;
    loop {
        let next = match chunks.wait() {
            None => rx.recv().map_err(|_| RecvTimeoutError::Disconnected),
            Some(wait) => rx.recv_timeout(wait),
        };
        let event = match next {
            Ok(event) => event,
            Err(RecvTimeoutError::Timeout) => {
                chunks.end(&mut w)?;
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let (topic, time_s, data) = event.encode()?;
        let channel_id = channels[&topic];
        let log_time = (time_s.max(0.0) * 1e9) as u64;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: count as u32,
            log_time,
            publish_time: log_time,
        };
        w.write_to_known_channel(&header, &data)?;
        count += 1;
        if chunks.add(data.len()) {
            chunks.end(&mut w)?;
        }
    }
    w.finish()?;
    // The mcap writer leaves its buffer to be flushed on drop, where an error would be lost.
    w.into_inner()
        .flush()
        .map_err(|source| WriterError::Flush {
            path: path.to_path_buf(),
            source,
        })?;
    chunks.sync()?;
    Ok(Written {
        records: count,
        syncs: chunks.syncs,
    })
}

/// What a recorder wrote, when it finished.
#[derive(Debug, Clone)]
pub struct Finished {
    /// Records written.
    pub records: u64,
    /// Records dropped because the queue was full.
    pub dropped: u64,
    /// How long each sync of a chunk (and of the file's end) took.
    pub syncs: LatencyHistogram,
}

/// Sets its flag when dropped during a panic: a writer thread that panicked has failed, at once
/// (the loop reads the flag every tick and faults), not only when the recorder is finished.
struct FailOnPanic(Arc<AtomicBool>);

impl Drop for FailOnPanic {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// Starts the writer thread running `write`; `failed` is set when it returns an error or
/// panics. `None`: the thread did not start.
fn spawn_writer(
    failed: Arc<AtomicBool>,
    write: impl FnOnce() -> Result<Written, WriterError> + Send + 'static,
) -> Option<JoinHandle<Result<Written, WriterError>>> {
    std::thread::Builder::new()
        .name("ptbd-recorder".into())
        .spawn(move || {
            let guard = FailOnPanic(failed);
            let result = write();
            guard.0.store(result.is_err(), Ordering::Relaxed);
            result
        })
        .ok()
}

impl Recorder {
    /// Creates `path` and starts the writer thread, chunks as [`ChunkPolicy::default`].
    pub fn start(path: &Path, meta: RunMeta, schedule: Schedule) -> Self {
        Self::start_with(path, meta, schedule, ChunkPolicy::default())
    }

    /// Creates `path` and starts the writer thread, chunks as `policy`.
    pub fn start_with(path: &Path, meta: RunMeta, schedule: Schedule, policy: ChunkPolicy) -> Self {
        let (tx, rx) = sync_channel(QUEUE_LEN);
        let dropped = Arc::new(AtomicU64::new(0));
        let failed = Arc::new(AtomicBool::new(false));
        let owned = path.to_path_buf();
        let thread = spawn_writer(failed.clone(), move || {
            write_all(&owned, &meta, &schedule, policy, rx)
        });
        // Only here when the thread did not start: one that failed at once has said so
        // already, and storing `false` would hide it.
        if thread.is_none() {
            failed.store(true, Ordering::Relaxed);
        }
        Self {
            sink: Some(RecordSink {
                tx,
                dropped: dropped.clone(),
                failed,
                taps: Vec::new(),
            }),
            thread,
            dropped,
            path: path.to_path_buf(),
        }
    }

    /// The producer handle.
    pub fn sink(&self) -> Option<RecordSink> {
        self.sink.clone()
    }

    /// Closes the queue, waits for the writer and finalises the file; returns (records
    /// written, records dropped).
    pub fn finish(self) -> Result<(u64, u64), WriterError> {
        self.finish_measured().map(|f| (f.records, f.dropped))
    }

    /// [`Self::finish`], with the time each sync took.
    pub fn finish_measured(mut self) -> Result<Finished, WriterError> {
        self.sink = None;
        let written = match self.thread.take() {
            Some(t) => t.join().map_err(|_| WriterError::Panicked)??,
            None => {
                return Err(WriterError::NotStarted {
                    path: self.path.clone(),
                })
            }
        };
        Ok(Finished {
            records: written.records,
            dropped: self.dropped.load(Ordering::Relaxed),
            syncs: written.syncs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_of_the_writer_thread_is_a_failure_at_once() {
        let failed = Arc::new(AtomicBool::new(false));
        let (go, wait) = sync_channel::<()>(1);
        let thread = spawn_writer(failed.clone(), move || {
            let _ = wait.recv();
            panic!("a bug in the writer");
        })
        .expect("the thread starts");
        assert!(!failed.load(Ordering::Relaxed));
        go.send(()).unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        while !failed.load(Ordering::Relaxed) {
            assert!(Instant::now() < deadline, "the panic never set `failed`");
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(thread.join().is_err());
    }

    #[test]
    fn a_writer_that_panicked_or_never_started_finishes_with_its_error() {
        let recorder = |thread| Recorder {
            sink: None,
            thread,
            dropped: Arc::new(AtomicU64::new(0)),
            path: PathBuf::from("run.mcap"),
        };
        let panics = spawn_writer(Arc::new(AtomicBool::new(false)), || panic!("a bug"));
        assert!(matches!(
            recorder(panics).finish(),
            Err(WriterError::Panicked)
        ));
        assert!(matches!(
            recorder(None).finish(),
            Err(WriterError::NotStarted { path }) if path == Path::new("run.mcap")
        ));
    }
}

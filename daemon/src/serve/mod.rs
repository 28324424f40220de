//! Edge: `ptbd serve`, the daemon as a lab service for one bed. It runs until its stop flag
//! is set (SIGINT/SIGTERM), declares `ptb/v1/<bed>/alive/daemon` for its whole life, answers
//! the control and status queryables (JSON, [`api`]), publishes `daemon/state` at its rate in
//! every state, and runs one test at a time on a thread of its own — real time
//! ([`crate::realtime`]) or lock-step ([`crate::runner`]) — each in its own directory
//! `<data_dir>/<UTC time>-<bed>-<run id>/` (summary.json, recording.mcap, report.json,
//! report.html, on every way out of the run).
//!
//! Every command goes through the pure run state machine
//! ([`ptbd_core::service::RunMachine`]); the arm pre-checks are
//! [`ptbd_core::service::failed_arm_checks`] of what this shell observed. Queries are
//! answered on the service's thread, never on a control loop's; during a run the loop itself
//! publishes the state at its rate.

pub mod api;

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptb_protocol::{keys, DaemonState, DaemonView, DynoMeasurement, DynoSetpoint, Header};
use ptb_zenoh::{header_time_ns, Publisher};
use ptbd_core::fault::{Alert, Fault};
use ptbd_core::outcome::{self, End, Plan, ProcedureFacts, Scope};
use ptbd_core::service::{
    end_state, failed_arm_checks, failed_start_checks, ArmFacts, Command, RunEnd, RunMachine,
    RunState, StopCause,
};
use zenoh::query::Query;
use zenoh::Session;

use self::api::{ControlReply, ControlRequest, LastResult, Loaded, StatusReply};
use crate::cycle;
use crate::integrity;
use crate::link::lockstep::ZenohLockstep;
use crate::live::{Live, LiveFeed};
use crate::procedure::{self, TestBed, TestOptions};
use crate::rated_power;
use crate::runner::{self, new_run_id};
use crate::stop::StopFlags;
use ptbd_config::input_file::Confinement;
use ptbd_config::run::{Built, Procedure, RunConfig};
use ptbd_config::serve::{ServeClock, ServeConfig};
use ptbd_record::RunInfo;
use ptbd_record::{Event, RecordSink, Recorder, RunMeta, Tap, Transition};
use ptbd_report::summary::Summary;

/// Recording size budgeted per control step when arming, bytes (measured: about 185 B per
/// 1 kHz tick with telemetry at 100 Hz; twice that, for margin).
const RECORDING_BYTES_PER_STEP: u64 = 400;
/// How long `arm` waits for the bed's answer to a status request.
const BED_STATUS_WAIT: Duration = Duration::from_secs(1);
/// Alarms kept for the status reply.
const MAX_ALARMS: usize = 32;
/// Faults, warnings and states of a run's loop on their way to the service (20 states a
/// second: a few seconds' worth; a full queue drops, the loop never waits).
const EVENT_QUEUE: usize = 256;

/// Pushes `alert`, keeping the newest [`MAX_ALARMS`].
fn keep_newest(list: &mut Vec<Alert>, alert: Alert) {
    list.push(alert);
    if list.len() > MAX_ALARMS {
        list.remove(0);
    }
}

/// Queries waiting for the service thread (a poller at 50 Hz and a few commands: it answers
/// each within a millisecond); a full queue answers "busy" at once.
const QUERY_QUEUE: usize = 16;

/// A query handed from Zenoh's callback to the service thread: a control request with its
/// text (at most [`ptb_protocol::MAX_CONTROL_REQUEST_BYTES`]), or a status query (its payload
/// never read).
enum Request {
    Control(Query, String),
    Status(Query),
}

/// The queries the service refused before reading them (oversized, or the queue full).
#[derive(Default)]
struct Refused(AtomicU64);

impl Refused {
    /// Answers `query` with the error `why` and counts it.
    fn refuse(&self, query: &Query, why: &str) {
        self.0.fetch_add(1, Ordering::Relaxed);
        tracing::debug!(key = %query.key_expr(), "query refused: {why}");
        let _ = ptb_zenoh::query::reply_err(query, why);
    }

    /// Hands `request` to the service thread, or answers "busy" when its queue is full.
    fn hand_on(&self, queue: &SyncSender<Request>, request: Request) {
        if let Err(TrySendError::Full(r)) = queue.try_send(request) {
            let (Request::Control(q, _) | Request::Status(q)) = &r;
            self.refuse(
                q,
                &format!("busy: {QUERY_QUEUE} queries are waiting for the service; ask again"),
            );
        }
    }
}

/// The bed as the service watches it in every state.
#[derive(Default)]
struct BedWatch {
    alive: AtomicBool,
    newest: Mutex<Option<(DynoMeasurement, Instant)>>,
    /// A sample arrived on the bed's E-stop key since the service last looked.
    estop: AtomicBool,
    /// The safety gateway's token is alive.
    gateway_alive: AtomicBool,
}

impl BedWatch {
    /// The view of `state` between runs: the bed's token and newest measurement as the
    /// service watches them, nothing commanded.
    fn view_of(&self, state: &DaemonState) -> DaemonView {
        let newest = self.newest.lock().ok().and_then(|m| *m);
        let mut view = DaemonView {
            bed_alive: self.alive.load(Ordering::Relaxed),
            ..DaemonView::of_state(state)
        };
        if let Some((m, at)) = newest {
            view.measurement_present = true;
            view.shaft_torque_nm = m.shaft_torque_nm;
            view.shaft_speed_rad_s = m.speed_rad_s;
            view.measurement_age_s = at.elapsed().as_secs_f64();
        }
        view
    }
}

/// The loaded test.
struct LoadedTest {
    config: RunConfig,
    built: Built,
    run_id: u64,
    ignored: Vec<String>,
}

/// What a run's thread hands back.
struct RunOutcome {
    end: RunEnd,
    result: LastResult,
}

/// What the service and a run's thread share.
struct RunShared {
    /// The run's recording, until its thread closes it (the service records its transitions).
    recording: Mutex<Option<RecordSink>>,
    /// Why a stop is in progress, if one is.
    stopping: Mutex<Option<StopCause>>,
    /// The live view, if the service has one.
    live: Option<LiveFeed>,
    /// Where the run's loop sends its faults, warnings and states (never waited for).
    events: SyncSender<Event>,
}

impl RunShared {
    /// Records a transition of the run, and shows it live.
    fn record(&self, t: Transition) {
        let event = Event::Transition(t);
        if let Some(live) = &self.live {
            live.offer(&event);
        }
        if let Some(sink) = self.recording.lock().ok().as_ref().and_then(|s| s.as_ref()) {
            sink.send(event);
        }
    }
}

/// The service's own view of its run: each fault, warning and daemon state the loop records
/// (the service hears its run from the run itself, never through its own broadcasts); a full
/// queue drops it here (it is recorded anyway), the loop never waits.
struct RunEvents(SyncSender<Event>);

impl Tap for RunEvents {
    fn offer(&self, event: &Event) {
        if matches!(event, Event::Warning(_) | Event::Fault(_) | Event::State(_)) {
            let _ = self.0.try_send(event.clone());
        }
    }
}

/// The run in progress.
struct ActiveRun {
    stop: Arc<StopFlags>,
    shared: Arc<RunShared>,
    thread: JoinHandle<RunOutcome>,
}

/// Confines the files a loaded test names (its schedule, its rated-power result; relative ones
/// resolved against `base`) to `files`: each is replaced by its canonical path, which is what
/// the build and the pre-test checks then read ([`ptbd_config::input_file::read_regular`]: regular
/// files of bounded size only).
fn confine_files(
    files: &Confinement,
    base: Option<&Path>,
    config: &mut RunConfig,
) -> Result<(), String> {
    if ptbd_config::catalog::is_file(&config.schedule) {
        let path = files.confine(Path::new(&config.schedule), base, "schedule")?;
        config.schedule = path.display().to_string();
    }
    if let Some(result) = &mut config.pretest.rated_power_result {
        *result = files.confine(result, base, "pretest.rated_power_result")?;
    }
    Ok(())
}

/// Free space of the file system holding `dir`, bytes.
fn free_bytes(dir: &Path) -> Result<u64, String> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes()).map_err(|e| e.to_string())?;
    // SAFETY: a valid NUL-terminated path and a zeroed statvfs for the call to fill.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(path.as_ptr(), &mut st) } != 0 {
        return Err(std::io::Error::last_os_error().to_string());
    }
    Ok(st.f_bavail as u64 * st.f_frsize as u64)
}

/// Whether `dir` exists or can be made, and a file can be written in it.
fn writable(dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let probe = dir.join(format!(".ptbd-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"ptbd")
        .map_err(|e| format!("cannot write in {}: {e}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// `20261215T082100Z`: UTC time for directory names.
fn utc_stamp() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now())
        .to_string()
        .replace(['-', ':'], "")
}

/// The service.
struct Service {
    config: ServeConfig,
    session: Session,
    started: Instant,
    machine: RunMachine,
    loaded: Option<LoadedTest>,
    /// The current or last run's id.
    run_id: u64,
    active: Option<ActiveRun>,
    last_result: Option<LastResult>,
    /// Faults of the service and of its runs, newest last.
    alarms: Vec<Alert>,
    bed: Arc<BedWatch>,
    state: Publisher<DaemonState>,
    view: Publisher<DaemonView>,
    state_sequence: u64,
    /// The last state the run's loop handed over (its numbers stay in the idle states after
    /// it); never the service's own broadcast.
    run_state: Option<DaemonState>,
    /// The run in progress raised a fault of its own (its loop is stopping on it).
    run_faulted: bool,
    probe: Publisher<DynoSetpoint>,
    probe_sequence: u64,
    /// SIGINT/SIGTERM arrived: no new run.
    shutting_down: bool,
    /// The live view's feed, if `[foxglove]` asks for one.
    live: Option<LiveFeed>,
    /// Warnings of the current (or last) run, newest last.
    warnings: Vec<Alert>,
    /// Where the run's loop sends its faults, warnings and states, and where they arrive.
    events_rx: Receiver<Event>,
    events_tx: SyncSender<Event>,
    /// Queries refused before they were read.
    refused: Arc<Refused>,
}

/// Runs the service until `stop` is set (then: a running test's controlled stop, its
/// recording finalised, its summary written).
pub fn serve(config: ServeConfig, stop: &AtomicBool) -> anyhow::Result<()> {
    let e = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
    let session = ptb_zenoh::open(&config.zenoh).map_err(|e| anyhow::anyhow!(e))?;
    let bed_id = config.bed.id.clone();
    let _token = crate::link::claim_bed(&session, &bed_id)?;
    let bed = Arc::new(BedWatch::default());
    let _bed_token = {
        let bed = bed.clone();
        ptb_zenoh::liveliness::watch(&session, &keys::bed_liveliness(&bed_id), move |alive| {
            bed.alive.store(alive, Ordering::Relaxed)
        })
        .map_err(e)?
    };
    let _measurements = {
        let bed = bed.clone();
        ptb_zenoh::subscribe::<DynoMeasurement>(&session, &bed_id, move |m| {
            if let (Ok(m), Ok(mut newest)) = (m, bed.newest.lock()) {
                *newest = Some((m, Instant::now()));
            }
        })
        .map_err(e)?
    };
    let live = match &config.foxglove {
        Some(f) => Some(
            Live::start(
                f.address().map_err(|e| anyhow::anyhow!(e))?,
                &session,
                &bed_id,
            )
            .map_err(|e| anyhow::anyhow!(e))?,
        ),
        None => None,
    };
    // The E-stop in every state, not only inside a run's loop (which hears it on its own).
    let _estop = {
        let bed = bed.clone();
        ptb_zenoh::subscribe_any(&session, &keys::safety_estop(&bed_id), move || {
            bed.estop.store(true, Ordering::Relaxed)
        })
        .map_err(e)?
    };
    let _gateway = {
        let bed = bed.clone();
        ptb_zenoh::liveliness::watch(&session, &keys::safety_liveliness(&bed_id), move |alive| {
            bed.gateway_alive.store(alive, Ordering::Relaxed)
        })
        .map_err(e)?
    };
    let (tx, rx) = mpsc::sync_channel(QUERY_QUEUE);
    let refused = Arc::new(Refused::default());
    let _control = {
        let (tx, refused) = (tx.clone(), refused.clone());
        ptb_zenoh::query::queryable(&session, &keys::daemon_control(&bed_id), move |q| {
            match ptb_zenoh::query::payload_text(&q, ptb_protocol::MAX_CONTROL_REQUEST_BYTES) {
                Ok(text) => refused.hand_on(&tx, Request::Control(q, text)),
                Err(e) => refused.refuse(&q, &format!("control request: {e}")),
            }
        })
        .map_err(e)?
    };
    // A status query's payload is never read.
    let _status = {
        let refused = refused.clone();
        ptb_zenoh::query::queryable(&session, &keys::daemon_status(&bed_id), move |q| {
            refused.hand_on(&tx, Request::Status(q))
        })
        .map_err(e)?
    };
    let (events_tx, events_rx) = mpsc::sync_channel(EVENT_QUEUE);
    let mut service = Service {
        state: ptb_zenoh::publisher(&session, &bed_id).map_err(e)?,
        view: ptb_zenoh::publisher(&session, &bed_id).map_err(e)?,
        probe: ptb_zenoh::publisher(&session, &bed_id).map_err(e)?,
        config,
        session,
        started: Instant::now(),
        machine: RunMachine::default(),
        loaded: None,
        run_id: 0,
        active: None,
        last_result: None,
        alarms: Vec::new(),
        warnings: Vec::new(),
        events_rx,
        events_tx,
        bed,
        state_sequence: 0,
        run_state: None,
        run_faulted: false,
        probe_sequence: 0,
        shutting_down: false,
        live: live.as_ref().map(Live::feed),
        refused,
    };
    tracing::info!(
        bed = bed_id,
        clock = ?service.config.run.clock,
        listen = ?service.config.zenoh.listen,
        listening = ?ptb_zenoh::listening_locators(&service.session),
        connect = ?service.config.zenoh.connect,
        zenoh_config = ?service.config.zenoh.config,
        "serving"
    );
    service.run(&rx, stop);
    drop(live);
    tracing::info!(bed = bed_id, "service stopped");
    Ok(())
}

impl Service {
    fn run(&mut self, rx: &Receiver<Request>, stop: &AtomicBool) {
        let period = Duration::from_secs_f64(1.0 / self.config.run.state_rate_hz);
        let mut next_state = Instant::now();
        let mut stopping = false;
        loop {
            match rx.recv_timeout(next_state.saturating_duration_since(Instant::now())) {
                Ok(Request::Control(q, text)) => {
                    let reply = self.control(&text);
                    self.answer(&q, &reply);
                }
                Ok(Request::Status(q)) => {
                    let reply = self.status();
                    self.answer(&q, &reply);
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            self.watch_estop();
            self.take_events();
            self.poll_run();
            self.watch_armed();
            self.watch_gateway();
            if stop.load(Ordering::Relaxed) && !stopping {
                stopping = true;
                self.shutting_down = true;
                if self.machine.state() == RunState::Running {
                    tracing::warn!("signal: the controlled stop of the running test");
                    self.command(Command::Stop, "signal").ok();
                }
            }
            if stopping && self.active.is_none() {
                self.publish_state();
                break;
            }
            if Instant::now() >= next_state {
                if self.active.is_none() {
                    self.publish_state();
                }
                next_state += period;
                if next_state < Instant::now() {
                    next_state = Instant::now() + period;
                }
            }
        }
    }

    fn answer<T: serde::Serialize>(&self, query: &Query, reply: &T) {
        let text = serde_json::to_string(reply).unwrap_or_else(|e| {
            format!(
                r#"{{"ok":false,"state":"{}","error":"{e}"}}"#,
                self.machine.state().name()
            )
        });
        if let Err(e) = ptb_zenoh::query::reply(query, &text) {
            tracing::warn!("cannot reply to a query: {e}");
        }
    }

    /// What the run's loop handed over since the last look: its warnings (the newest
    /// [`MAX_ALARMS`] kept), its faults (the run's stop on its own authority: the machine
    /// follows), its states.
    fn take_events(&mut self) {
        while let Ok(event) = self.events_rx.try_recv() {
            match event {
                Event::Warning(w) => keep_newest(&mut self.warnings, w),
                Event::Fault(f) => {
                    let from = self.machine.state();
                    // The loop stops on its own authority; the machine follows. The E-stop's
                    // latch is the service's own (it hears the key and the gateway itself).
                    if from.in_motion() {
                        self.run_faulted = true;
                        self.machine.fault();
                        self.transition(from, &format!("fault: {}", f.code));
                    }
                    self.alarm(f);
                }
                Event::State(s) => self.run_state = Some(s),
                _ => {}
            }
        }
    }

    fn alarm(&mut self, alert: Alert) {
        tracing::warn!(code = alert.code, "{}", alert.message);
        keep_newest(&mut self.alarms, alert);
    }

    /// An alert of the service itself (not of a run's loop), at the run's test time.
    fn service_alert(&self, fault: Fault) -> Alert {
        let (time_s, step) = self
            .run_state
            .map_or((0.0, 0), |s| (s.test_time_s, s.steps));
        fault.alert(time_s, step)
    }

    /// The E-stop, in every state: latched until `reset`; a test in motion ramps down on its
    /// loop's authority (its own subscription, and the flag here), an armed one faults.
    fn watch_estop(&mut self) {
        if !self.bed.estop.swap(false, Ordering::Relaxed) {
            return;
        }
        if let Some(active) = &self.active {
            active.stop.estop();
        }
        let from = self.machine.state();
        let first = !self.machine.estop_latched();
        self.machine.estop();
        if first {
            self.alarm(self.service_alert(Fault::Estop));
        }
        self.transition(from, "fault: estop");
    }

    /// The required safety gateway's token lost while a test is in motion: an E-stop.
    fn watch_gateway(&mut self) {
        if !self.config.safety.require_gateway
            || self.bed.gateway_alive.load(Ordering::Relaxed)
            || !self.machine.state().in_motion()
            || self.machine.estop_latched()
        {
            return;
        }
        if let Some(active) = &self.active {
            active.stop.gateway_lost();
        }
        let from = self.machine.state();
        self.machine.estop();
        self.alarm(self.service_alert(Fault::SafetyGatewayLost));
        self.transition(from, "fault: safety_gateway_lost");
    }

    fn run_id_text(&self) -> Option<String> {
        (self.run_id != 0).then(|| self.run_id.to_string())
    }

    /// Logs a transition, and records it in the run's recording while there is one.
    fn transition(&mut self, from: RunState, why: &str) {
        let to = self.machine.state();
        if to == from {
            return;
        }
        tracing::info!(
            run_id = self.run_id,
            "{} -> {} ({why})",
            from.name(),
            to.name()
        );
        let transition = Transition {
            from: from.name().to_owned(),
            to: to.name().to_owned(),
            cause: why.to_owned(),
            test_time_s: self.test_time_s(),
            run_id: self.run_id,
        };
        if let Some(active) = &self.active {
            if let Ok(mut stopping) = active.shared.stopping.lock() {
                *stopping = self.machine.stopping();
            }
            active.shared.record(transition);
        } else if let Some(live) = &self.live {
            live.offer(&Event::Transition(transition));
        }
    }

    /// Test time of the run in progress (or the last one), s.
    fn test_time_s(&self) -> f64 {
        self.run_state.map_or(0.0, |s| s.test_time_s)
    }

    fn reply(&self, result: Result<Vec<String>, String>) -> ControlReply {
        let (ok, error, ignored) = match result {
            Ok(ignored) => (true, None, ignored),
            Err(e) => (false, Some(e), Vec::new()),
        };
        ControlReply {
            ok,
            state: self.machine.state().name().to_owned(),
            run_id: self.run_id_text(),
            error,
            ignored,
        }
    }

    /// A control query: never a panic, never silence.
    fn control(&mut self, text: &str) -> ControlReply {
        let request: ControlRequest = match serde_json::from_str(text) {
            Ok(r) => r,
            Err(e) => return self.reply(Err(format!("malformed control request: {e}"))),
        };
        let Some(command) = Command::parse(&request.command) else {
            return self.reply(Err(format!(
                "unknown command `{}`: one of load, arm, start, stop, abort, reset",
                request.command
            )));
        };
        let result = match command {
            Command::Load => self.load(&request),
            _ => self.command(command, command.name()).map(|()| Vec::new()),
        };
        if let Err(e) = &result {
            tracing::info!("{} refused: {e}", command.name());
        }
        self.reply(result)
    }

    fn load(&mut self, request: &ControlRequest) -> Result<Vec<String>, String> {
        self.machine.check(Command::Load)?;
        let files = self.config.run.confinement()?;
        let max = ptb_protocol::MAX_TEST_CONFIG_BYTES;
        let (config, text, source) = match (&request.config, &request.config_toml) {
            (Some(path), None) => {
                let file = files.confine(path, files.base(), "config")?;
                let text = ptbd_config::input_file::read_regular(&file, max as u64)
                    .map_err(|e| format!("config: {e}"))?;
                let source = path.display().to_string();
                let mut config = RunConfig::parse_named_file(&text, &source).map_err(|e| e.0)?;
                confine_files(&files, file.parent(), &mut config)
                    .map_err(|e| format!("{source}: {e}"))?;
                (config, text, source)
            }
            (None, Some(text)) => {
                if text.len() > max {
                    return Err(format!(
                        "config_toml has {} bytes: at most {max} bytes",
                        text.len()
                    ));
                }
                let source = request
                    .source
                    .clone()
                    .unwrap_or_else(|| "config_toml".into());
                let mut config = RunConfig::parse(text, &source).map_err(|e| e.0)?;
                confine_files(&files, files.base(), &mut config)
                    .map_err(|e| format!("{source}: {e}"))?;
                (config, text.clone(), source)
            }
            _ => {
                return Err("load takes exactly one of `config` (a path) and `config_toml`".into())
            }
        };
        let built = config.build().map_err(|e| format!("{source}: {e}"))?;
        self.config
            .check_test(&config, &built.controller)
            .map_err(|e| format!("{source}: {e}"))?;
        outcome::admit(&Plan {
            clock: match self.config.run.clock {
                ServeClock::Lockstep => outcome::Clock::Lockstep,
                ServeClock::Realtime => outcome::Clock::Realtime,
            },
            cycles_only: false,
            rated_power: config.procedure == Procedure::RatedPower,
            sequence: config.sequence.is_some(),
            balance_soc: false,
        })
        .map_err(|r| format!("{source}: {r}"))?;
        let ignored = ptbd_config::serve::ignored_test_fields(&text);
        let from = self.machine.state();
        self.machine.apply(Command::Load)?;
        self.run_id = new_run_id();
        self.loaded = Some(LoadedTest {
            config,
            built,
            run_id: self.run_id,
            ignored: ignored.clone(),
        });
        self.transition(from, "load");
        Ok(ignored)
    }

    /// Carries out `command` (`why`: what asked for it, for the log and the recording).
    fn command(&mut self, command: Command, why: &str) -> Result<(), String> {
        let from = self.machine.state();
        match command {
            Command::Load => unreachable!("load is handled with its request"),
            Command::Arm => {
                self.machine.check(Command::Arm)?;
                let failed = failed_arm_checks(&self.arm_facts());
                self.machine.arm(&failed)?;
            }
            Command::Start => {
                self.machine.check(Command::Start)?;
                if self.shutting_down {
                    return Err("the service is shutting down (SIGINT/SIGTERM): no new run".into());
                }
                // The bed may have changed since `arm`: at rest, no fault, measuring.
                let failed = failed_start_checks(&self.bed_facts());
                if !failed.is_empty() {
                    return Err(format!("start checks failed: {}", failed.join("; ")));
                }
                self.active = Some(self.start_run()?);
                self.machine.apply(Command::Start)?;
            }
            Command::Stop | Command::Abort => {
                self.machine.apply(command)?;
                if let Some(active) = &self.active {
                    if command == Command::Abort {
                        active.stop.abort();
                    } else {
                        active.stop.stop();
                    }
                }
            }
            Command::Reset => {
                self.machine.apply(Command::Reset)?;
                self.loaded = None;
            }
        }
        self.transition(from, why);
        Ok(())
    }

    /// What `start` checks again (and `arm` first): in lock-step a probe set-point the bed
    /// answers without advancing its time (a bed there answers set-points only), in real time
    /// the newest measurement; the gateway's token if it is required.
    fn bed_facts(&mut self) -> ArmFacts {
        if self.config.run.clock == ServeClock::Lockstep {
            self.probe_bed();
        }
        let measurement =
            self.bed.newest.lock().ok().and_then(|m| {
                m.map(|(m, at)| (m.status, m.speed_rad_s, at.elapsed().as_secs_f64()))
            });
        ArmFacts {
            bed_alive: self.bed.alive.load(Ordering::Relaxed),
            measurement,
            directory: Ok(()),
            free_bytes: 0,
            needed_bytes: 0,
            pretest: Vec::new(),
            certification: false,
            gateway_alive: self
                .config
                .safety
                .require_gateway
                .then(|| self.bed.gateway_alive.load(Ordering::Relaxed)),
        }
    }

    /// What `arm` checks: the bed ([`Self::bed_facts`]), the recording directory, the loaded
    /// test's pre-test checks.
    fn arm_facts(&mut self) -> ArmFacts {
        let bed = self.bed_facts();
        let loaded = self.loaded.as_ref();
        let steps = loaded.map_or(0, |l| l.built.controller.total_steps());
        let dir = &self.config.run.data_dir;
        let directory = writable(dir);
        ArmFacts {
            free_bytes: directory
                .as_ref()
                .ok()
                .and_then(|()| free_bytes(dir).ok())
                .unwrap_or(0),
            directory,
            needed_bytes: steps * RECORDING_BYTES_PER_STEP,
            pretest: loaded.map_or_else(
                || vec![ptbd_core::pretest::schedule_check(false)],
                |l| {
                    // The bed is asked for its state only where a check needs it (a SOC start
                    // range); its liveliness and measurements are the arm checks above.
                    let bed = l.config.pretest.soc_range().map(|_| {
                        crate::link::precondition_over_zenoh(
                            &self.session,
                            &self.config.bed.id,
                            &PreconditionCommand::Status,
                            BED_STATUS_WAIT,
                            BED_STATUS_WAIT,
                        )
                        .map_err(|e| e.to_string())
                    });
                    ptbd_core::pretest::pretest_checks(&ptbd_config::pretest::facts(
                        &l.config, &l.built, bed,
                    ))
                },
            ),
            // The pre-test checks are a certification cycle's; a rated-power procedure has none.
            certification: loaded
                .is_none_or(|l| l.config.certification && l.config.procedure == Procedure::Cycle),
            ..bed
        }
    }

    /// Sends a probe (hold 0 s, IDLE) and waits up to 0.5 s for its answer.
    fn probe_bed(&mut self) {
        self.probe_sequence += 1;
        let sent = Instant::now();
        let probe = DynoSetpoint::probe(Header::new(self.probe_sequence, header_time_ns()));
        if self.probe.put(&probe).is_err() {
            return;
        }
        let answered = || {
            self.bed
                .newest
                .lock()
                .is_ok_and(|m| m.is_some_and(|(_, at)| at >= sent))
        };
        while !answered() && sent.elapsed() < Duration::from_millis(500) {
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// A fault of an armed test: the bed went away.
    fn watch_armed(&mut self) {
        if self.machine.state() == RunState::Armed && !self.bed.alive.load(Ordering::Relaxed) {
            self.machine.fault();
            self.alarm(self.service_alert(Fault::BedTokenLost));
            self.transition(RunState::Armed, "fault: bed_token_lost");
        }
    }

    fn start_run(&mut self) -> Result<ActiveRun, String> {
        // A new run's warnings and state; what the last one left behind is gone with it.
        self.take_events();
        self.warnings.clear();
        self.run_faulted = false;
        let loaded = self.loaded.as_ref().ok_or("nothing loaded")?;
        let run_id = loaded.run_id;
        let dir = self.config.run.data_dir.join(format!(
            "{}-{}-{run_id}",
            utc_stamp(),
            self.config.bed.id
        ));
        std::fs::create_dir_all(&dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        let info = RunInfo {
            mode: match self.config.run.clock {
                ServeClock::Realtime => "realtime",
                ServeClock::Lockstep => "lockstep",
            }
            .into(),
            bed: self.config.bed.id.clone(),
            rate_hz: loaded.config.control_loop.rate_hz,
            run_id,
        };
        let controller = loaded.built.controller.clone();
        // The first cycle's recording exists before the start, so that it holds the start.
        let first_dir = match loaded.config.sequence {
            Some(_) => dir.join(ptbd_core::sequence::Cycle::Cold.name()),
            None => dir.clone(),
        };
        std::fs::create_dir_all(&first_dir)
            .map_err(|e| format!("cannot create {}: {e}", first_dir.display()))?;
        let meta = RunMeta::new(&controller, &info, &loaded.config, false);
        let recorder = Recorder::start(
            &first_dir.join("recording.mcap"),
            meta,
            controller.schedule().clone(),
        );
        let shared = Arc::new(RunShared {
            recording: Mutex::new(recorder.sink()),
            stopping: Mutex::new(None),
            live: self.live.clone(),
            events: self.events_tx.clone(),
        });
        let stop = Arc::new(StopFlags::default());
        let job = RunJob {
            config: loaded.config.clone(),
            controller,
            official: loaded.built.official,
            info,
            dir,
            first_recorder: Cell::new(Some(recorder)),
            clock: self.config.run.clock,
            serve: self.config.clone(),
            session: self.session.clone(),
            stop: stop.clone(),
            shared: shared.clone(),
        };
        self.run_state = None;
        let thread = std::thread::Builder::new()
            .name(format!("run {run_id}"))
            .spawn(move || job.run())
            .map_err(|e| format!("cannot start the run: {e}"))?;
        Ok(ActiveRun {
            stop,
            shared,
            thread,
        })
    }

    /// Collects a run that ended.
    fn poll_run(&mut self) {
        if !self.active.as_ref().is_some_and(|a| a.thread.is_finished()) {
            return;
        }
        let Some(active) = self.active.take() else {
            return;
        };
        let from = self.machine.state();
        let outcome = active.thread.join().unwrap_or_else(|_| RunOutcome {
            end: RunEnd::Faulted,
            result: LastResult {
                run_id: self.run_id.to_string(),
                state: "FAULTED".into(),
                valid: false,
                completed: false,
                directory: String::new(),
                system_work_kwh: None,
                work_ratio: None,
                invalid_reasons: vec!["the run's thread panicked".into()],
                certification: false,
            },
        });
        let state = self.machine.run_ended(outcome.end);
        // The run's thread recorded this last transition before it closed the recording.
        // A run that failed without a fault of its loop (the bed lost, the thread gone).
        if state == RunState::Faulted && !self.run_faulted {
            let why = outcome.result.invalid_reasons.join("; ");
            let alert = self.service_alert(Fault::RunFailed);
            self.alarm(Alert {
                message: format!("run {} FAULTED: {why}", self.run_id),
                ..alert
            });
        }
        self.last_result = Some(LastResult {
            state: state.name().to_owned(),
            ..outcome.result
        });
        tracing::info!(
            run_id = self.run_id,
            "{} -> {} (end of the run)",
            from.name(),
            state.name()
        );
    }

    fn publish_state(&mut self) {
        self.state_sequence += 1;
        let last = self.run_state;
        let header = Header::new(self.state_sequence, header_time_ns());
        let phase = self.machine.state().phase();
        let state = DaemonState {
            header,
            phase,
            run_id: self.run_id,
            ..last.unwrap_or(DaemonState::empty(header, phase, self.run_id))
        };
        let _ = self.state.put(&state);
        let _ = self.view.put(&self.bed.view_of(&state));
    }

    fn status(&self) -> StatusReply {
        let test_time_s = self.test_time_s();
        StatusReply {
            state: self.machine.state().name().to_owned(),
            version: env!("CARGO_PKG_VERSION").to_owned(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            bed: self.config.bed.id.clone(),
            clock: match self.config.run.clock {
                ServeClock::Realtime => "realtime",
                ServeClock::Lockstep => "lockstep",
            }
            .to_owned(),
            run_id: self.run_id_text(),
            loaded: self.loaded.as_ref().map(|l| {
                let c = &l.built.controller;
                Loaded {
                    schedule: c.schedule().name().to_owned(),
                    rated_power_kw: l.config.rated_power_kw,
                    rate_hz: l.config.control_loop.rate_hz,
                    duration_s: c.schedule().duration_s(),
                    certification: l.config.certification,
                    official_schedule: l.built.official,
                    ignored: l.ignored.clone(),
                }
            }),
            test_time_s,
            last_result: self.last_result.clone(),
            estop_latched: self.machine.estop_latched(),
            alarms: self.alarms.clone(),
            warnings: self.warnings.clone(),
            refused_queries: self.refused.0.load(Ordering::Relaxed),
        }
    }
}

/// One run, on its thread: the loop, the recording, the summary and the report of each of
/// its cycles (one, or the cold and hot cycles of a `[sequence]` test).
struct RunJob {
    config: RunConfig,
    controller: ptbd_core::controller::Controller,
    /// The loaded schedule is the complete official WHVC (for the pre-test checks).
    official: bool,
    info: RunInfo,
    dir: PathBuf,
    /// The first cycle's recorder, started before the run (it records the start).
    first_recorder: Cell<Option<Recorder>>,
    clock: ServeClock,
    serve: ServeConfig,
    session: Session,
    stop: Arc<StopFlags>,
    shared: Arc<RunShared>,
}

/// How one cycle of a run ended.
struct CycleEnd {
    /// The state the cycle's last transition went to.
    last: RunState,
    /// The cycle's end, summary and reasons.
    run: cycle::CycleEnd,
}

/// The bed of a `[sequence]` test in `ptbd serve`: each cycle through [`RunJob::cycle`], the
/// preconditioning commands and the soak over the bed's queryable (lock-step: in bed time).
struct ServeBed<'a> {
    job: &'a RunJob,
    /// How each cycle driven so far ended.
    cycles: Vec<CycleEnd>,
}

impl TestBed for ServeBed<'_> {
    fn precondition(&mut self, command: &PreconditionCommand) -> Result<BedConditions, String> {
        let bed = &self.job.serve.bed;
        crate::link::precondition_over_zenoh(
            &self.job.session,
            &bed.id,
            command,
            crate::link::lockstep::PRECONDITION_REPLY.max(Duration::from_millis(bed.timeout_ms)),
            crate::link::PRECONDITION_DONE_TIMEOUT,
        )
        .map_err(|e| e.to_string())
    }

    fn run_cycle(&mut self, dir: &Path, why_not: Option<&str>) -> Result<Summary, String> {
        // The first cycle (cold) is followed by the hot one.
        let cycle = self
            .job
            .cycle(dir, self.cycles.is_empty(), why_not.map(str::to_owned));
        let summary = cycle.run.summary.clone();
        let reasons = cycle.run.reasons.join("; ");
        self.cycles.push(cycle);
        summary.ok_or(reasons)
    }

    fn soak(&mut self, duration_s: f64) -> Result<bool, String> {
        if self.job.stop.any() {
            return Ok(false);
        }
        self.precondition(&PreconditionCommand::Soak { duration_s })
            .map(|_| !self.job.stop.any())
    }
}

impl RunJob {
    /// The run, then its directory's manifest (signed with the service's key).
    fn run(self) -> RunOutcome {
        let outcome = self.drive();
        let run = integrity::Run {
            config: &self.config,
            bed: &self.info.bed,
            run_id: self.info.run_id,
            schedule: (self.config.procedure == Procedure::Cycle)
                .then(|| self.controller.schedule()),
        };
        let key = self.serve.integrity.signing_key.as_deref();
        if let Err(e) = integrity::seal(&self.dir, &run, key) {
            tracing::error!(
                run_id = self.info.run_id,
                "manifest of {}: {e}",
                self.dir.display()
            );
        }
        outcome
    }

    fn drive(&self) -> RunOutcome {
        if self.config.procedure == Procedure::RatedPower {
            return self.rated_power();
        }
        if self.config.sequence.is_some() {
            return self.sequence();
        }
        let cycle = self.cycle(
            &self.dir,
            false,
            ptbd_core::outcome::not_for_certification(self.config.certification, &[]),
        );
        let summary = cycle.run.summary.as_ref();
        RunOutcome {
            end: cycle.run.end.run_end(),
            result: LastResult {
                run_id: self.info.run_id.to_string(),
                state: cycle.last.name().to_owned(),
                valid: summary.is_some_and(|s| s.valid && s.completed),
                completed: summary.is_some_and(|s| s.completed),
                directory: self.dir.display().to_string(),
                system_work_kwh: summary.map(|s| s.system_work_kwh),
                work_ratio: summary.map(|s| s.work_ratio),
                invalid_reasons: cycle.run.reasons,
                certification: self.config.certification,
            },
        }
    }

    /// A `[sequence]` test ([`procedure::run_test`]): cold soak, cold cycle, soak, hot cycle,
    /// each cycle in its directory under the run's, the combined result in `test.json`.
    fn sequence(&self) -> RunOutcome {
        let built = Built {
            controller: self.controller.clone(),
            official: self.official,
        };
        let mut bed = ServeBed {
            job: self,
            cycles: Vec::new(),
        };
        let test = procedure::run_test(
            &self.config,
            &built,
            &mut bed,
            &self.dir,
            self.info.run_id,
            TestOptions::default(),
        );
        let cycles = bed.cycles;
        let last = cycles.last();
        let stopping = self.stopping();
        let (end, state, reasons) = match (&test, last) {
            (Ok(t), Some(c)) if c.last != RunState::Running => {
                (c.run.end.run_end(), c.last, t.invalid_reasons.clone())
            }
            // The test ended between cycles (a stop during the soak, a soak refused, the bed
            // silent): the vehicle stands after the last cycle's controlled stop.
            _ => {
                let why = match &test {
                    Err(e) => vec![e.clone()],
                    Ok(t) => t.invalid_reasons.clone(),
                };
                let end = if self.stop.any() {
                    RunEnd::Stopped
                } else {
                    RunEnd::Faulted
                };
                (end, end_state(stopping, end), why)
            }
        };
        if last.is_none_or(|c| c.last != state) {
            self.record_end(stopping, state, reasons.join("; "), 0.0);
        }
        let test = test.ok();
        let weighted = test
            .as_ref()
            .and_then(|t| t.sequence.as_ref())
            .and_then(|s| s.weighted_system_work_kwh);
        RunOutcome {
            end,
            result: LastResult {
                run_id: self.info.run_id.to_string(),
                state: state.name().to_owned(),
                valid: test.as_ref().is_some_and(|t| t.valid),
                completed: test.as_ref().is_some_and(|t| t.completed),
                directory: self.dir.display().to_string(),
                system_work_kwh: weighted,
                work_ratio: None,
                invalid_reasons: reasons,
                certification: test.as_ref().is_some_and(|t| t.certification),
            },
        }
    }

    /// The rated-power procedure with `rated_power_kw` as the declared value
    /// ([`rated_power::determine`], lock-step): `rated_power.json` and `rated_power.html` in the
    /// run's directory, as `ptbd rated-power` writes them, and the procedure's `summary.json`
    /// (the core's [`outcome::procedure_verdict`]); the run's recording holds the service's
    /// transitions.
    fn rated_power(&self) -> RunOutcome {
        let recorder = self.first_recorder.take();
        let bed = &self.serve.bed;
        let declared_kw = self.config.rated_power_kw;
        // The service's loop settings; of the two sets of limits, the stricter (as in a cycle).
        let options = self.serve.test_options(&self.config);
        let config = RunConfig {
            limits: options.limits,
            realtime: options,
            ..self.config.clone()
        };
        let procedure = ZenohLockstep::connect(
            &self.session,
            &bed.id,
            Duration::from_millis(bed.timeout_ms),
        )
        .map_err(|e| e.to_string())
        .and_then(|mut link| {
            rated_power::determine(
                &config,
                declared_kw,
                &mut link,
                &self.info,
                &self.stop,
                |p| {
                    if let rated_power::Progress::Iteration { iteration, step } = p {
                        tracing::info!(
                            run_id = self.info.run_id,
                            "rated power, iteration {iteration}: declared {:.2} kW -> determined {:.2} kW",
                            step.declared_kw,
                            step.determined_kw
                        );
                    }
                },
            )
            .map_err(|e| e.to_string())
        });
        let write_error = procedure
            .as_ref()
            .ok()
            .and_then(|o| ptbd_report::rated_power::write(o, &config, &self.info, &self.dir).err());
        let mut facts = ProcedureFacts {
            error: procedure.as_ref().err().cloned(),
            stop_requested: self.stop.any(),
            converged: procedure.as_ref().is_ok_and(|o| o.converged),
            write_error,
            recording: outcome::Recording::None,
        };
        let end = facts.end();
        let stopping = self.stopping();
        let (state, cause) = end.transition(stopping, Scope::RatedPower);
        self.record_end(stopping, state, cause, 0.0);
        if let Ok(mut recording) = self.shared.recording.lock() {
            *recording = None;
        }
        let finished = recorder.map(Recorder::finish);
        facts.recording = match &finished {
            Some(Ok((_, dropped))) => outcome::Recording::Written { dropped: *dropped },
            Some(Err(e)) => outcome::Recording::Failed(e.to_string()),
            None => outcome::Recording::None,
        };
        let verdict = outcome::procedure_verdict(&facts);
        let determined = procedure
            .as_ref()
            .ok()
            .and_then(|o| o.iterations.last())
            .map(|i| i.determined_kw);
        if let Some(kw) = determined {
            tracing::info!(run_id = self.info.run_id, "rated power {kw:.2} kW");
        }
        let summary = ptbd_report::rated_power::ProcedureSummary {
            procedure: "rated_power".into(),
            run_id: self.info.run_id.to_string(),
            declared_kw,
            determined_kw: determined,
            converged: facts.converged,
            completed: verdict.completed,
            valid: verdict.valid,
            invalid_reasons: verdict.invalid_reasons,
            recording: match finished {
                Some(Ok((records, dropped))) => Some(ptbd_report::summary::RecordingInfo {
                    path: self.dir.join(cycle::RECORDING).display().to_string(),
                    records,
                    dropped,
                }),
                _ => None,
            },
        };
        let mut reasons = summary.invalid_reasons.clone();
        if let Err(e) = cycle::write_json(&self.dir.join(cycle::SUMMARY), &summary) {
            reasons.push(e);
        }
        RunOutcome {
            end: end.run_end(),
            result: LastResult {
                run_id: self.info.run_id.to_string(),
                state: state.name().to_owned(),
                valid: reasons.is_empty(),
                completed: summary.completed,
                directory: self.dir.display().to_string(),
                system_work_kwh: None,
                work_ratio: None,
                invalid_reasons: reasons,
                certification: false,
            },
        }
    }

    /// Why a stop is in progress, if one is.
    fn stopping(&self) -> Option<StopCause> {
        self.shared.stopping.lock().ok().and_then(|s| *s)
    }

    /// Records the run's transition from RUNNING (STOPPING while a stop is in progress) to
    /// `to`, at test time `test_time_s`.
    fn record_end(
        &self,
        stopping: Option<StopCause>,
        to: RunState,
        cause: String,
        test_time_s: f64,
    ) {
        self.shared.record(Transition {
            from: if stopping.is_some() {
                "STOPPING"
            } else {
                "RUNNING"
            }
            .to_owned(),
            to: to.name().to_owned(),
            cause,
            test_time_s,
            run_id: self.info.run_id,
        });
    }

    /// One cycle recorded into `dir` ([`cycle::run_cycle`]: recording, summary.json, report);
    /// `more_follow`: a completed cycle is not the run's end (its transition stays in RUNNING).
    fn cycle(&self, dir: &Path, more_follow: bool, why_not: Option<String>) -> CycleEnd {
        let bed = self.serve.bed.id.clone();
        let info = self.info.clone();
        let started = self.first_recorder.take().map(Ok).unwrap_or_else(|| {
            let meta = RunMeta {
                certification: Some(why_not.is_none()),
                not_for_certification: why_not.clone(),
                ..RunMeta::new(&self.controller, &info, &self.config, false)
            };
            let recorder = cycle::recorder(dir, meta, self.controller.schedule().clone())?;
            if let Ok(mut recording) = self.shared.recording.lock() {
                *recording = recorder.sink();
            }
            Ok::<_, String>(recorder)
        });
        let recorder = match started {
            Ok(recorder) => recorder,
            Err(e) => {
                return CycleEnd {
                    last: RunState::Faulted,
                    run: cycle::CycleEnd {
                        end: End::Failed(e.clone()),
                        summary: None,
                        reasons: vec![e.clone()],
                        error: Some(e),
                    },
                }
            }
        };
        // The service's loop settings; of the two sets of limits, the stricter.
        let options = self.serve.test_options(&self.config);
        let judge = cycle::Judge {
            not_for_certification: why_not,
            ..cycle::Judge::of(&self.config)
        };
        let scope = if more_follow {
            Scope::CycleOfMany
        } else {
            Scope::LastCycle
        };
        let mut last = RunState::Faulted;
        let run = cycle::run_cycle(
            dir,
            recorder,
            judge,
            true,
            |sink| {
                // The loop's records are offered to the live view too (never waited for).
                let sink = sink.map(|s| {
                    let s = match self.shared.live.clone() {
                        Some(live) => s.with_tap(Arc::new(live)),
                        None => s,
                    };
                    s.with_tap(Arc::new(RunEvents(self.shared.events.clone())))
                });
                match self.clock {
                    ServeClock::Realtime => crate::realtime::run(
                        self.controller.clone(),
                        &self.session,
                        &bed,
                        &options,
                        &info,
                        self.stop.clone(),
                        sink,
                    )
                    .map_err(runner::RunError::from),
                    ServeClock::Lockstep => self.lockstep(&info, &options, sink),
                }
            },
            |end, summary| {
                // The last transition, as the service's state machine will make it, recorded
                // before the recording is closed.
                let stopping = self.stopping();
                let (to, cause) = end.transition(stopping, scope);
                last = to;
                self.record_end(stopping, to, cause, summary.map_or(0.0, |s| s.duration_s));
                if let Ok(mut recording) = self.shared.recording.lock() {
                    *recording = None;
                }
            },
        );
        CycleEnd { last, run }
    }

    /// A lock-step run; the loop's states go out at the service's rate (in wall time).
    fn lockstep(
        &self,
        info: &RunInfo,
        options: &ptbd_core::realtime::RealtimeOptions,
        sink: Option<ptbd_record::RecordSink>,
    ) -> Result<Summary, runner::RunError> {
        let bed = &self.serve.bed;
        let timeout = Duration::from_millis(bed.timeout_ms);
        // A sequence's hot cycle continues the run the bed followed a moment ago.
        let mut link = ZenohLockstep::connect_for(&self.session, &bed.id, timeout, info.run_id)?;
        let transport = |e: zenoh::Error| crate::link::LinkError::Transport(e.to_string());
        let mut states: Publisher<DaemonState> =
            ptb_zenoh::publisher(&self.session, &bed.id).map_err(transport)?;
        let mut views: Publisher<DaemonView> =
            ptb_zenoh::publisher(&self.session, &bed.id).map_err(transport)?;
        let every = Duration::from_secs_f64(1.0 / self.serve.run.state_rate_hz);
        let mut next = Instant::now();
        let mut controller = self.controller.clone();
        runner::run(
            &mut controller,
            &mut link,
            info,
            options,
            &self.stop,
            sink.as_ref(),
            |t| {
                if let (Some(state), Some(view)) = (&t.state, &t.view) {
                    if Instant::now() >= next {
                        let _ = states.put(state);
                        let _ = views.put(view);
                        // The service hears its run from the run, never from the broadcast.
                        let _ = self.shared.events.try_send(Event::State(*state));
                        next = Instant::now() + every;
                    }
                }
            },
        )
    }
}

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
//!
//! Three jobs, one module each: this one is the service (its state machine, the queries'
//! answers, arm and start); [`queries`] takes the queries off Zenoh, bounded; [`bed_watch`]
//! watches the bed, its E-stop and its safety gateway in every state; [`run_job`] is one run on
//! its thread.

pub mod api;
mod bed_watch;
mod queries;
mod run_job;

use std::cell::Cell;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ptb_protocol::precondition::PreconditionCommand;
use ptb_protocol::{DaemonState, DaemonView, DynoSetpoint, Header};
use ptb_zenoh::{header_time_ns, Publisher};
use ptbd_core::fault::{Alert, Fault};
use ptbd_core::outcome::{self, Plan};
use ptbd_core::service::{
    failed_arm_checks, failed_start_checks, ArmFacts, Command, RunEnd, RunMachine, RunState,
};
use zenoh::query::Query;
use zenoh::Session;

use self::api::{ControlReply, ControlRequest, LastResult, Loaded, StatusReply};
use self::bed_watch::BedWatch;
use self::queries::{Refused, Request};
use self::run_job::{RunJob, RunOutcome, RunShared};
use crate::live::{Live, LiveFeed};
use crate::runner::new_run_id;
use crate::stop::StopFlags;
use ptbd_config::input_file::{ConfineError, Confinement};
use ptbd_config::run::{Built, Procedure, RunConfig};
use ptbd_config::serve::{ServeClock, ServeConfig};
use ptbd_record::RunInfo;
use ptbd_record::{Event, Recorder, RunMeta, Tap, Transition};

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

/// The loaded test.
struct LoadedTest {
    config: RunConfig,
    built: Built,
    run_id: u64,
    ignored: Vec<String>,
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
) -> Result<(), ConfineError> {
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
    let (bed, _bed_watch) = BedWatch::start(&session, &bed_id).map_err(e)?;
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
    let (rx, refused, _queries) = queries::start(&session, &bed_id).map_err(e)?;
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
        self.machine
            .check(Command::Load)
            .map_err(|e| e.to_string())?;
        let files = self.config.run.confinement().map_err(|e| e.to_string())?;
        let max = ptb_protocol::MAX_TEST_CONFIG_BYTES;
        let (config, text, source) = match (&request.config, &request.config_toml) {
            (Some(path), None) => {
                let file = files
                    .confine(path, files.base(), "config")
                    .map_err(|e| e.to_string())?;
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
        self.machine
            .apply(Command::Load)
            .map_err(|e| e.to_string())?;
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
                self.machine
                    .check(Command::Arm)
                    .map_err(|e| e.to_string())?;
                let failed = failed_arm_checks(&self.arm_facts());
                self.machine.arm(&failed).map_err(|e| e.to_string())?;
            }
            Command::Start => {
                self.machine
                    .check(Command::Start)
                    .map_err(|e| e.to_string())?;
                if self.shutting_down {
                    return Err("the service is shutting down (SIGINT/SIGTERM): no new run".into());
                }
                // The bed may have changed since `arm`: at rest, no fault, measuring.
                let failed = failed_start_checks(&self.bed_facts());
                if !failed.is_empty() {
                    return Err(format!("start checks failed: {}", failed.join("; ")));
                }
                self.active = Some(self.start_run()?);
                self.machine
                    .apply(Command::Start)
                    .map_err(|e| e.to_string())?;
            }
            Command::Stop | Command::Abort => {
                self.machine.apply(command).map_err(|e| e.to_string())?;
                if let Some(active) = &self.active {
                    if command == Command::Abort {
                        active.stop.abort();
                    } else {
                        active.stop.stop();
                    }
                }
            }
            Command::Reset => {
                self.machine
                    .apply(Command::Reset)
                    .map_err(|e| e.to_string())?;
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
            refused_queries: self.refused.count(),
        }
    }
}

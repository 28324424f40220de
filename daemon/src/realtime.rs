//! Edge: the real-time loop as ptbd runs it in a lab — a thin shell around the pure tick state
//! machine [`ptbd_core::realtime::LoopCore`], which holds every policy (zero-order hold,
//! fresh-data filter, watchdog, safe-stop ramp, round-trip matching, statistics). The shell
//! owns the thread, the clock and the sockets:
//!
//! - a thread of its own with absolute deadlines ([`PeriodTimer`]);
//! - Zenoh callbacks store the newest measurement in a lock-free [`Newest`] (a seqlock the loop
//!   reads without ever waiting), telemetry for the recording and the summary, and the bed's
//!   token;
//! - per tick: read the newest measurement, [`LoopCore::tick`], publish what it returns with
//!   the protocol's QoS (control traffic: RealTime, express, dropped under congestion, so a
//!   congested link drops a set-point instead of blocking the loop), hand the records to the
//!   recording (never waiting), [`LoopCore::end_tick`].
//!
//! **Invariant:** the loop thread never waits on the network or on the recording, and
//! allocates nothing of its own per tick (Zenoh's `put` copies the payload into its buffer).
//! The `stop` flag (SIGINT/SIGTERM through [`crate::runner::stop_on_signals`], or the service's
//! stop) begins the controlled stop; the run then ends with its recording finalised and a
//! summary that says it was interrupted.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ptb_protocol::{
    keys, DaemonState, DaemonView, DriverPedals, DynoMeasurement, DynoSetpoint, LoopStatistics,
    PowertrainTelemetry, Stamped,
};
use ptb_zenoh::{header_time_ns, Publisher};
use ptbd_core::controller::Controller;
use ptbd_core::fault::Fault;
use ptbd_core::realtime::limits::Storage;
use ptbd_core::realtime::stop::StopAfterPanic;
use ptbd_core::realtime::stream::{TelemetryFilter, Verdict};
use ptbd_core::realtime::{LoopCore, LoopEnd, LoopPolicy, RealtimeOptions, TickInput};
use ptbd_rt::{monotonic_ns, setup_current_thread, Newest, PeriodTimer, Read};
use zenoh::Session;

use crate::link::LinkError;
use crate::runner::summarize;
use crate::stop::StopFlags;
use ptbd_record::RunInfo;
use ptbd_record::{Event, RecordSink, StepRow};
use ptbd_report::summary::Summary;

/// The storage of the newest telemetry for the loop's limits, lock-free: each value on its
/// own, so a tick may pair values of two consecutive samples (10 ms apart), harmless for limits
/// with persistence.
#[derive(Default)]
struct StorageCell {
    present: AtomicBool,
    soc: AtomicU64,
    voltage_v: AtomicU64,
    current_a: AtomicU64,
}

impl StorageCell {
    fn put(&self, t: &PowertrainTelemetry) {
        if let Some(s) = Storage::of(t) {
            self.soc.store(s.soc.to_bits(), Ordering::Relaxed);
            self.voltage_v
                .store(s.voltage_v.to_bits(), Ordering::Relaxed);
            self.current_a
                .store(s.current_a.to_bits(), Ordering::Relaxed);
            self.present.store(true, Ordering::Release);
        }
    }

    fn get(&self) -> Option<Storage> {
        self.present.load(Ordering::Acquire).then(|| Storage {
            soc: f64::from_bits(self.soc.load(Ordering::Relaxed)),
            voltage_v: f64::from_bits(self.voltage_v.load(Ordering::Relaxed)),
            current_a: f64::from_bits(self.current_a.load(Ordering::Relaxed)),
        })
    }
}

/// Shared between the Zenoh callbacks and the loop thread; never locked by the loop.
struct Inbox {
    /// The newest telemetry's storage, for the limits.
    storage: StorageCell,
    measurement: Newest<Stamped<DynoMeasurement>, 10>,
    /// The telemetry of the run taken (first and newest, for the summary; read by the main
    /// thread only once the loop is over).
    telemetry: Mutex<TelemetryFilter>,
    bed_alive: AtomicBool,
    rejected: AtomicU64,
    /// Any sample on the bed's E-stop key.
    estop: AtomicBool,
}

impl Inbox {
    /// The inbox of run `run_id`: telemetry of another run is refused.
    fn new(run_id: u64) -> Self {
        Self {
            storage: StorageCell::default(),
            measurement: Newest::default(),
            telemetry: Mutex::new(TelemetryFilter::new(run_id)),
            bed_alive: AtomicBool::new(false),
            rejected: AtomicU64::new(0),
            estop: AtomicBool::new(false),
        }
    }

    /// Telemetry received: taken (the limits' storage, the summary, the recording) if the
    /// core's filter takes it, else counted as rejected.
    fn telemetry(&self, t: PowertrainTelemetry, record: Option<&RecordSink>) {
        let taken = self
            .telemetry
            .lock()
            .is_ok_and(|mut filter| filter.take(&t) == Verdict::Taken);
        if !taken {
            self.rejected.fetch_add(1, Ordering::Relaxed);
            return;
        }
        self.storage.put(&t);
        if let Some(sink) = record {
            sink.send(Event::Telemetry(t));
        }
    }
}

/// The loop's publishers and the recording.
struct Outbox {
    setpoint: Publisher<DynoSetpoint>,
    pedals: Publisher<DriverPedals>,
    state: Publisher<DaemonState>,
    view: Publisher<DaemonView>,
    loop_stats: Publisher<LoopStatistics>,
    record: Option<RecordSink>,
    /// The set-point last published (where an emergency ramp begins).
    last_setpoint: Option<DynoSetpoint>,
}

impl Outbox {
    /// Hands `event` to the recording, if any (never waits).
    fn record(&self, event: Event) {
        if let Some(sink) = &self.record {
            sink.send(event);
        }
    }

    // Each put drops under congestion: a failed put is a lost message, never a blocked loop.
    fn publish_state(&mut self, state: DaemonState, view: DaemonView) {
        let _ = self.state.put(&state);
        let _ = self.view.put(&view);
        self.record(Event::State(state));
    }

    fn publish_loop_stats(&mut self, stats: LoopStatistics) {
        let _ = self.loop_stats.put(&stats);
        self.record(Event::LoopStatistics(stats));
    }
}

/// Runs `controller` in real time against whatever bed answers on `bed_id`; `stop`'s
/// requests (and an E-stop on the bed's key) go to the core at every tick: the controlled
/// stop as it decides (a stop while the start waits for the bed: at once
/// [`LinkError::Stopped`], nothing sent). The caller holds the daemon's claim on the bed
/// ([`crate::link::claim_bed`]) for the run.
pub fn run(
    controller: Controller,
    session: &Session,
    bed_id: &str,
    options: &RealtimeOptions,
    info: &RunInfo,
    stop: Arc<StopFlags>,
    record: Option<RecordSink>,
) -> Result<Summary, LinkError> {
    let policy = LoopPolicy {
        run_id: info.run_id,
        ..LoopPolicy::new(options, &controller)?
    };
    let inbox = Arc::new(Inbox::new(info.run_id));
    let _measurements = {
        let inbox = inbox.clone();
        ptb_zenoh::subscribe::<DynoMeasurement>(session, bed_id, move |m| match m {
            Ok(msg) => inbox.measurement.store(Stamped {
                msg,
                received_ns: monotonic_ns(),
            }),
            Err(_) => {
                inbox.rejected.fetch_add(1, Ordering::Relaxed);
            }
        })
        .map_err(LinkError::zenoh(bed_id))?
    };
    let _telemetry = {
        let inbox = inbox.clone();
        let record = record.clone();
        ptb_zenoh::subscribe::<PowertrainTelemetry>(session, bed_id, move |m| match m {
            Ok(t) => inbox.telemetry(t, record.as_ref()),
            Err(_) => {
                inbox.rejected.fetch_add(1, Ordering::Relaxed);
            }
        })
        .map_err(LinkError::zenoh(bed_id))?
    };
    let _bed_token = {
        let inbox = inbox.clone();
        ptb_zenoh::liveliness::watch(session, &keys::bed_liveliness(bed_id), move |alive| {
            inbox.bed_alive.store(alive, Ordering::Relaxed)
        })
        .map_err(LinkError::zenoh(bed_id))?
    };
    let _estop = {
        let inbox = inbox.clone();
        ptb_zenoh::subscribe_any(session, &keys::safety_estop(bed_id), move || {
            inbox.estop.store(true, Ordering::Relaxed)
        })
        .map_err(LinkError::zenoh(bed_id))?
    };
    let mut outbox = Outbox {
        setpoint: ptb_zenoh::publisher(session, bed_id).map_err(LinkError::zenoh(bed_id))?,
        pedals: ptb_zenoh::publisher(session, bed_id).map_err(LinkError::zenoh(bed_id))?,
        state: ptb_zenoh::publisher(session, bed_id).map_err(LinkError::zenoh(bed_id))?,
        view: ptb_zenoh::publisher(session, bed_id).map_err(LinkError::zenoh(bed_id))?,
        loop_stats: ptb_zenoh::publisher(session, bed_id).map_err(LinkError::zenoh(bed_id))?,
        record: record.clone(),
        last_setpoint: None,
    };

    // Start only once the bed is alive, measuring and free: bound to no run, or to this one
    // (a bed following another daemon's run is refused).
    let deadline = monotonic_ns() + (options.startup_timeout_s * 1e9) as u64;
    let bound_elsewhere = |m: Read<Stamped<DynoMeasurement>>| {
        m.value()
            .map(|m| m.msg.run_id)
            .filter(|&r| r != 0 && r != info.run_id)
    };
    while !(inbox.bed_alive.load(Ordering::Relaxed)
        && inbox.measurement.load() != Read::Empty
        && bound_elsewhere(inbox.measurement.load()).is_none())
    {
        // A stop or a signal ends the wait at once: the loop never began, nothing was sent.
        if stop.any() {
            return Err(LinkError::Stopped {
                bed: bed_id.to_owned(),
            });
        }
        if monotonic_ns() > deadline {
            return Err(match bound_elsewhere(inbox.measurement.load()) {
                Some(run) => LinkError::OtherRun {
                    bed: bed_id.to_owned(),
                    run,
                },
                None => LinkError::NotMeasuring {
                    bed: bed_id.to_owned(),
                    timeout_s: options.startup_timeout_s,
                },
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let started_ns = monotonic_ns();
    let (end, setup) = {
        let inbox = inbox.clone();
        let options = options.clone();
        let panic_at = test_panic_step();
        std::thread::Builder::new()
            .name("ptbd-rt".into())
            .spawn(move || {
                let setup = setup_current_thread(options.rt_priority, options.cpu).to_string();
                let core = LoopCore::new(controller, policy);
                // A panic of the loop is caught at the thread's boundary: the controlled stop
                // still goes out, from the set-point last published.
                let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    control_loop(core, &inbox, &mut outbox, &options, &stop, panic_at)
                }));
                match run {
                    Ok(end) => Ok((end, setup)),
                    Err(_) => {
                        stop_after_panic(&mut outbox, &policy, &inbox, &stop);
                        Err(LinkError::LoopPanicked)
                    }
                }
            })
            .map_err(|e| LinkError::Spawn {
                reason: e.to_string(),
            })?
            .join()
            .map_err(|_| LinkError::LoopThread)??
    };
    let wall_time_s = (monotonic_ns() - started_ns) as f64 / 1e9;
    tracing::info!("real-time loop: {setup}");
    let (first_telemetry, last_telemetry) = inbox
        .telemetry
        .lock()
        .map_or((None, None), |t| (t.first(), t.newest()));
    let mut summary = summarize(
        &end.controller,
        info,
        first_telemetry,
        last_telemetry,
        inbox.rejected.load(Ordering::Relaxed) + end.refused.total(),
        wall_time_s,
    );
    summary.loop_stats = Some(end.stats.summary(options.rate_hz));
    summary.record_loop(&end);
    summary.judge(&summary.facts());
    Ok(summary)
}

/// The test-only hook `PTBD_TEST_PANIC_AT_STEP=N`: the loop panics at step N (to test the
/// path out of a panic with a real process).
fn test_panic_step() -> Option<u64> {
    std::env::var("PTBD_TEST_PANIC_AT_STEP").ok()?.parse().ok()
}

/// The controlled stop after a panic of the loop ([`StopAfterPanic`], the core's policy):
/// from the set-point last published, category 1, the E-stop's ramp from the tick one is
/// pending; the panic recorded as the run's fault.
fn stop_after_panic(outbox: &mut Outbox, policy: &LoopPolicy, inbox: &Inbox, stop: &StopFlags) {
    let Some(last) = outbox.last_setpoint else {
        return;
    };
    tracing::error!(
        "the real-time loop panicked: the controlled stop from {:.2} rad/s",
        last.speed_rad_s
    );
    outbox.record(Event::Fault(
        Fault::LoopPanicked.alert(last.test_time_s, last.header.sequence_number),
    ));
    let estop =
        || inbox.estop.load(Ordering::Relaxed) || stop.estop_requested() || stop.gateway_is_lost();
    let mut after = StopAfterPanic::new(last, policy, estop(), monotonic_ns());
    let mut timer = PeriodTimer::new(
        Duration::from_nanos(policy.period_ns),
        Duration::from_micros(50),
    );
    loop {
        let tick = timer.wait();
        let Some((pedals, setpoint)) = after.tick(tick.woke_ns, header_time_ns(), estop()) else {
            break;
        };
        let _ = outbox.pedals.put(&pedals);
        let _ = outbox.setpoint.put(&setpoint);
        outbox.last_setpoint = Some(setpoint);
    }
}

/// The loop thread: ticks until the core says the run is over.
fn control_loop(
    mut core: LoopCore,
    inbox: &Inbox,
    outbox: &mut Outbox,
    options: &RealtimeOptions,
    stop: &StopFlags,
    panic_at: Option<u64>,
) -> LoopEnd {
    let mut timer = PeriodTimer::new(
        Duration::from_nanos(core.policy().period_ns),
        Duration::from_micros(options.spin_us),
    );
    let mut newest = None;
    loop {
        let tick = timer.wait();
        assert!(
            panic_at != Some(core.controller().steps()),
            "PTBD_TEST_PANIC_AT_STEP: the loop panics, as asked"
        );
        // A busy read (the callback mid-store) keeps what the last tick read.
        if let Read::Value(m) = inbox.measurement.load() {
            newest = Some(m);
        }
        let out = core.tick(&TickInput {
            index: tick.index,
            deadline_ns: tick.deadline_ns,
            woke_ns: tick.woke_ns,
            wall_time_ns: header_time_ns(),
            newest,
            bed_alive: inbox.bed_alive.load(Ordering::Relaxed),
            shell_rejected: inbox.rejected.load(Ordering::Relaxed),
            stop: stop.request(),
            estop: inbox.estop.load(Ordering::Relaxed) || stop.estop_requested(),
            gateway_lost: stop.gateway_is_lost(),
            recording_failed: outbox.record.as_ref().is_some_and(RecordSink::failed),
            storage: inbox.storage.get(),
        });
        if let Some(fault) = &out.fault {
            tracing::warn!(
                code = fault.code,
                "fault at {:.3} s: {}; the controlled stop",
                fault.time_s,
                fault.message
            );
            outbox.record(Event::Fault(fault.clone()));
        }
        for warning in &out.warnings {
            tracing::warn!(
                code = warning.code,
                "warning at {:.3} s: {}",
                warning.time_s,
                warning.message
            );
            outbox.record(Event::Warning(warning.clone()));
        }
        if let Some(step) = &out.step {
            outbox.record(Event::Step(StepRow::new(step, core.controller().dt_s())));
        }
        if out.done {
            break;
        }
        if let Some((pedals, setpoint)) = &out.command {
            let _ = outbox.pedals.put(pedals);
            let sent_ns = monotonic_ns();
            let _ = outbox.setpoint.put(setpoint);
            outbox.last_setpoint = Some(*setpoint);
            core.sent(setpoint.header.sequence_number, sent_ns);
        }
        if let Some(stats) = out.loop_statistics {
            outbox.publish_loop_stats(stats);
        }
        if let (Some(state), Some(view)) = (out.state, out.view) {
            outbox.publish_state(state, view);
        }
        let timing = core.end_tick(monotonic_ns());
        outbox.record(Event::Timing(timing));
    }
    let end = core.finish(header_time_ns(), monotonic_ns());
    outbox.publish_state(end.state, end.view);
    end
}

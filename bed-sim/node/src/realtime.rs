//! The bed on Zenoh in real time, as a real dynamometer runs: its own clock and loop rate,
//! following whatever set-points arrive. A thin shell around the pure tick state machine
//! [`bed_sim::realtime::BedLoop`], which holds the policy (timeout, token loss, safe stop,
//! run binding); this module only moves messages and reads the clock.
//!
//! The Zenoh callbacks decode the set-points and pedals, keep the newest of each
//! ([`bed_sim::realtime::accept`]) with its monotonic receive time in a lock-free
//! [`Newest`]; the loop thread never waits for the network. Each period (absolute deadlines,
//! [`PeriodTimer`]) the loop hands the newest set-point, pedals and the daemon's token to
//! [`BedLoop::tick`] and publishes a [`DynoMeasurement`] as [`Publish`] says (and
//! [`PowertrainTelemetry`] at its own rate).
//!
//! In `setpoint` mode the set-point callback answers every newly accepted set-point at once
//! with the newest period's measurement, echoing that set-point; the loop publishes on its
//! clock only in periods in which no measurement went out (before the first set-point, after
//! they stop). Neither side waits for the other: after each step the loop stores the period's
//! values in a [`Newest`], every measurement publishes them from there, and the loop's
//! publication and the answers go through a [`HandOff`] (a thread that finds the other one
//! publishing leaves its job to it), which also keeps `header.sequence_number`, `bed_time_s`
//! and `setpoint_sequence` in publication order. The answer is put from Zenoh's callback
//! itself, without a thread switch, as in a raw ping-pong.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

use bed_sim::realtime::{
    accept, Admission, BedLoop, BedOptions, BedTickInput, Binding, DaemonToken, OfRun, Publish,
};
use bed_sim::Bed;
use ptb_protocol::{keys, DriverPedals, DynoMeasurement, DynoSetpoint, Header, Stamped};
use ptbd_rt::{
    monotonic_ns, setup_current_thread, HandOff, Newest, PeriodTimer, Read, Turn, Words,
};
use zenoh::Session;

use crate::error::ServeError;
use crate::faults::{FaultEdge, Faults};
use crate::outputs::BedOutputs;
use crate::precondition::Conditioner;

/// What the real-time loop did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RealtimeStats {
    /// Periods simulated.
    pub steps: u64,
    /// Measurements published (or attempted): one per period in `clock` mode; in `setpoint`
    /// mode one per answer plus one per period without an answer.
    pub measurements: u64,
    /// Messages dropped: not decodable, failing validation, older than the newest one, or of
    /// another run.
    pub rejected: u64,
    /// Set-points and pedals refused as another run's than the bound one (a second daemon),
    /// or of the run the bed ended.
    pub other_run: u64,
    /// Safe stops entered.
    pub safe_stops: u64,
    /// Set-points accepted.
    pub setpoints_received: u64,
    /// Measurements changed, dropped or garbled by injected faults.
    pub faulted: u64,
}

/// The loop's newest period, as every measurement publishes it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Snapshot {
    /// Periods simulated so far (0: nothing measured yet).
    steps: u64,
    bed_time_s: f64,
    shaft_torque_nm: f64,
    speed_rad_s: f64,
    status: u32,
    /// The bound run (0: none).
    run_id: u64,
}

impl Words<6> for Snapshot {
    fn to_words(&self) -> [u64; 6] {
        [
            self.steps,
            self.bed_time_s.to_bits(),
            self.shaft_torque_nm.to_bits(),
            self.speed_rad_s.to_bits(),
            u64::from(self.status),
            self.run_id,
        ]
    }

    fn from_words(w: [u64; 6]) -> Self {
        Self {
            steps: w[0],
            bed_time_s: f64::from_bits(w[1]),
            shaft_torque_nm: f64::from_bits(w[2]),
            speed_rad_s: f64::from_bits(w[3]),
            status: w[4] as u32,
            run_id: w[5],
        }
    }
}

/// What a measurement's `setpoint_sequence` names.
#[derive(Debug, Clone, Copy)]
enum Echo {
    /// The set-point the loop applied in the period (`clock` mode).
    Applied(u64),
    /// The newest set-point received (`setpoint` mode).
    Newest,
}

const DAEMON_UNSEEN: u8 = 0;
const DAEMON_ALIVE: u8 = 1;
const DAEMON_LOST: u8 = 2;

/// What the Zenoh callbacks and the loop share.
struct Shared {
    setpoint: Newest<Stamped<DynoSetpoint>, 10>,
    pedals: Newest<Stamped<DriverPedals>, 9>,
    rejected: AtomicU64,
    other_run: AtomicU64,
    /// The loop's binding after its last period: the bound run (0: none) and the ended one.
    bound_run: AtomicU64,
    ended_run: AtomicU64,
    setpoints_received: AtomicU64,
    daemon: AtomicU8,
    outputs: BedOutputs,
    /// The injected faults.
    faults: Arc<FaultEdge>,
    /// Preconditioning commands handed to the loop, and their report.
    conditioner: Conditioner,
    /// The newest period, written by the loop.
    snapshot: Newest<Snapshot, 6>,
    /// Lets one thread at a time publish measurements.
    hand_off: HandOff,
    /// Measurements published (or attempted) = the newest `header.sequence_number`.
    measurements: AtomicU64,
}

impl Shared {
    /// Keeps `msg` in `cell` if [`accept`] says it is newer than what the cell holds and of a
    /// run the bed takes.
    fn offer<M: OfRun + Copy, const N: usize>(
        &self,
        cell: &Newest<Stamped<M>, N>,
        msg: Result<M, ptb_protocol::DecodeError>,
        stale_ns: u64,
    ) -> bool
    where
        Stamped<M>: Words<N>,
    {
        let Ok(msg) = msg else {
            self.rejected.fetch_add(1, Ordering::Relaxed);
            return false;
        };
        let received_ns = monotonic_ns();
        // One callback at a time per subscriber, and the loop only reads: load + store is safe.
        let held = match cell.load() {
            Read::Value(v) => Some(v),
            Read::Empty | Read::Busy => None,
        };
        match accept(held.as_ref(), &msg, received_ns, stale_ns, self.binding()) {
            Admission::Accepted => {}
            Admission::Older => {
                self.rejected.fetch_add(1, Ordering::Relaxed);
                return false;
            }
            Admission::ForeignRun | Admission::EndedRun => {
                self.rejected.fetch_add(1, Ordering::Relaxed);
                if self.other_run.fetch_add(1, Ordering::Relaxed) == 0 {
                    tracing::warn!(
                        run_id = msg.run_id(),
                        bound_run = self.bound_run.load(Ordering::Relaxed),
                        ended_run = self.ended_run.load(Ordering::Relaxed),
                        "refusing {} of a run the bed does not follow (a second daemon, or \
                         the run it stopped); counted from now on",
                        M::TYPE_NAME
                    );
                }
                return false;
            }
        }
        cell.store(Stamped { msg, received_ns });
        true
    }

    /// Publishes the newest period echoing `echo` (nothing before the first period). Runs only
    /// in the holder of `hand_off`, so measurements go out in the order of their sequences.
    fn publish(&self, echo: Echo, buf: &mut Vec<u8>) {
        let Some(s) = self.snapshot.load().value().filter(|s| s.steps > 0) else {
            return;
        };
        let setpoint_sequence = match echo {
            Echo::Applied(sequence) => sequence,
            Echo::Newest => self
                .setpoint
                .load()
                .value()
                .map_or(0, |sp| sp.msg.header.sequence_number),
        };
        let sequence = self.measurements.fetch_add(1, Ordering::Relaxed) + 1;
        let m = DynoMeasurement {
            header: Header::new(sequence, ptb_zenoh::header_time_ns()),
            setpoint_sequence,
            bed_time_s: s.bed_time_s,
            shaft_torque_nm: s.shaft_torque_nm,
            speed_rad_s: s.speed_rad_s,
            status: s.status,
            run_id: s.run_id,
        };
        self.faults.publish(&m, &self.outputs, buf);
    }

    /// The loop's measurement of a period, unless an answer is going out right now (then that
    /// one is the period's); then the answers requested meanwhile.
    fn publish_period(&self, echo: Echo, buf: &mut Vec<u8>) {
        self.hand_off.try_run(|turn| {
            let echo = match turn {
                Turn::Own => echo,
                Turn::Request => Echo::Newest,
            };
            self.publish(echo, buf);
        });
    }

    /// Answers a newly accepted set-point: now, or through the thread publishing right now,
    /// right after its own measurement (never waiting for it).
    fn answer(&self) {
        let mut buf = Vec::new();
        self.hand_off
            .request(|_| self.publish(Echo::Newest, &mut buf));
    }

    /// The loop's binding as of its last period.
    fn binding(&self) -> Binding {
        match self.bound_run.load(Ordering::Relaxed) {
            0 => Binding::Open {
                ended: self.ended_run.load(Ordering::Relaxed),
            },
            run => Binding::Bound { run },
        }
    }

    fn daemon(&self) -> DaemonToken {
        match self.daemon.load(Ordering::Relaxed) {
            DAEMON_ALIVE => DaemonToken::Alive,
            DAEMON_LOST => DaemonToken::Lost,
            _ => DaemonToken::Unseen,
        }
    }
}

/// Serves `bed` as bed `bed_id` on `session` in real time until `stop` is set, injecting
/// `faults` and those of the run-time key (see [`crate::faults`]; their times are the bed's
/// own, from its start); the loop runs on the calling thread (which it sets up with
/// [`setup_current_thread`]).
///
/// # Errors
/// Invalid options or faults (naming the field), a crash fault without a crash, or a Zenoh
/// declaration that fails. Failed publications are logged once and do not stop the loop: the
/// dyno must keep control without the network.
pub fn serve_realtime(
    session: &Session,
    bed_id: &str,
    bed: Bed,
    options: &BedOptions,
    faults: &Faults,
    stop: &AtomicBool,
) -> Result<RealtimeStats, ServeError> {
    let mut core = BedLoop::new(bed, options.clone())?;
    let faults = Arc::new(FaultEdge::new(faults, bed_id)?);
    let stale_ns = options.stale_ns();
    let shared = Arc::new(Shared {
        setpoint: Newest::default(),
        pedals: Newest::default(),
        rejected: AtomicU64::new(0),
        other_run: AtomicU64::new(0),
        bound_run: AtomicU64::new(0),
        ended_run: AtomicU64::new(0),
        setpoints_received: AtomicU64::new(0),
        daemon: AtomicU8::new(DAEMON_UNSEEN),
        outputs: BedOutputs::declare(session, bed_id).map_err(ServeError::Declare)?,
        faults,
        conditioner: Conditioner::default(),
        snapshot: Newest::default(),
        hand_off: HandOff::default(),
        measurements: AtomicU64::new(0),
    });

    let _fault_key = shared
        .faults
        .declare(session)
        .map_err(ServeError::Declare)?;
    let sh = Arc::clone(&shared);
    let _precondition =
        ptb_zenoh::query::queryable(session, &keys::bed_precondition(bed_id), move |query| {
            sh.conditioner.on_query(&query)
        })
        .map_err(ServeError::Declare)?;
    let sh = Arc::clone(&shared);
    let answer = options.publish == Publish::Setpoint;
    let setpoints = ptb_zenoh::subscribe::<DynoSetpoint>(session, bed_id, move |m| {
        if sh.offer(&sh.setpoint, m, stale_ns) {
            sh.setpoints_received.fetch_add(1, Ordering::Relaxed);
            if answer {
                sh.answer();
            }
        }
    })
    .map_err(ServeError::Declare)?;
    let sh = Arc::clone(&shared);
    let _pedals = ptb_zenoh::subscribe::<DriverPedals>(session, bed_id, move |m| {
        sh.offer(&sh.pedals, m, stale_ns);
    })
    .map_err(ServeError::Declare)?;
    let sh = Arc::clone(&shared);
    let _daemon =
        ptb_zenoh::liveliness::watch(session, &keys::daemon_liveliness(bed_id), move |alive| {
            if alive {
                sh.daemon.store(DAEMON_ALIVE, Ordering::Relaxed);
            } else {
                // Only a daemon seen alive can be lost.
                let _ = sh.daemon.compare_exchange(
                    DAEMON_ALIVE,
                    DAEMON_LOST,
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                );
            }
        })
        .map_err(ServeError::Declare)?;
    let rt = setup_current_thread(options.rt_priority, options.cpu);
    tracing::info!(bed_id, rate_hz = options.rate_hz, "real-time loop: {rt}");

    let mut telemetry_sequence = 0u64;
    // Measurements published when the previous period's own publication was done.
    let mut published_before = 0u64;
    let mut max_jitter_ns = 0u64;
    let (mut measurement_buf, mut telemetry_buf) =
        (Vec::with_capacity(128), Vec::with_capacity(128));
    let mut timer = PeriodTimer::new(
        Duration::from_secs_f64(core.dt_s()),
        Duration::from_micros(options.spin_us),
    );
    let mut input = BedTickInput::default();
    while !stop.load(Ordering::Relaxed) {
        let tick = timer.wait();
        max_jitter_ns = max_jitter_ns.max(tick.jitter_ns());
        input.now_ns = tick.woke_ns;
        // A busy read (a callback mid-store) keeps the previous tick's value.
        if let Read::Value(sp) = shared.setpoint.load() {
            input.setpoint = Some(sp);
        }
        if let Read::Value(p) = shared.pedals.load() {
            input.pedals = Some(p);
        }
        input.daemon = shared.daemon();
        shared.faults.before_step(core.bed_mut());
        let steps = core.steps();
        shared.conditioner.before_step(core.bed_mut(), steps);
        let t = core.tick(&input);
        if let Some(reason) = t.stopped {
            tracing::warn!(
                bed_id,
                dyno_speed_rad_s = t.input.setpoint_speed_rad_s,
                "safe stop: {reason}; ramping the dyno to standstill at {} rad/s²",
                options.safe_stop_decel_rad_s2
            );
        }
        if let Some(run_id) = t.bound {
            tracing::info!(bed_id, run_id, "following run {run_id}");
        }
        if let Some(run_id) = t.ended {
            tracing::warn!(
                bed_id,
                run_id,
                "run {run_id} ended by the bed's own safe stop: it is not resumed (a new run \
                 is needed)"
            );
        }
        let binding = core.binding();
        if let Binding::Open { ended } = binding {
            shared.ended_run.store(ended, Ordering::Relaxed);
        }
        shared.bound_run.store(binding.run(), Ordering::Relaxed);
        shared.snapshot.store(Snapshot {
            steps: t.steps,
            bed_time_s: t.bed_time_s,
            shaft_torque_nm: t.output.shaft_torque_nm,
            speed_rad_s: t.output.dyno_speed_rad_s,
            status: t.output.status,
            run_id: binding.run(),
        });
        let echo = match options.publish {
            Publish::Clock => Some(Echo::Applied(t.applied_sequence)),
            Publish::Setpoint => (shared.measurements.load(Ordering::Relaxed) == published_before)
                .then_some(Echo::Newest),
        };
        if let Some(echo) = echo {
            shared.publish_period(echo, &mut measurement_buf);
        }
        published_before = shared.measurements.load(Ordering::Relaxed);
        shared.faults.flush(&shared.outputs, &mut measurement_buf);
        if t.telemetry_due {
            telemetry_sequence += 1;
            let message = t.output.telemetry.message(
                telemetry_sequence,
                t.bed_time_s,
                ptb_zenoh::header_time_ns(),
                binding.run(),
            );
            shared.outputs.telemetry(&message, &mut telemetry_buf);
        }
    }
    // No more set-points, so no more answers: the counts are final.
    drop(setpoints);
    let stats = RealtimeStats {
        steps: core.steps(),
        measurements: shared.measurements.load(Ordering::Relaxed),
        rejected: shared.rejected.load(Ordering::Relaxed),
        other_run: shared.other_run.load(Ordering::Relaxed),
        safe_stops: core.safe_stops(),
        setpoints_received: shared.setpoints_received.load(Ordering::Relaxed),
        faulted: shared.faults.applied(),
    };
    tracing::info!(
        bed_id,
        steps = stats.steps,
        measurements = stats.measurements,
        max_jitter_us = max_jitter_ns as f64 * 1e-3,
        "real-time loop stopped"
    );
    Ok(stats)
}

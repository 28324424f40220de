//! Lock-step over Zenoh (virtual time): for each step the daemon publishes the pedals and the
//! set-point (with `hold_s` = the step) and waits for the measurement that echoes the
//! set-point's sequence. Deterministic: the result depends only on the messages, never on when
//! they arrive.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptb_protocol::{
    keys, DriverPedals, DynoMeasurement, DynoSetpoint, Header, PowertrainTelemetry,
};
use ptb_zenoh::{decode_sample, Publisher};
use ptbd_core::realtime::stream::{TelemetryFilter, Verdict};
use zenoh::handlers::{FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use super::{BedLink, LinkError};

/// The daemon's side of a lock-step run over Zenoh.
pub struct ZenohLockstep {
    session: Session,
    bed_id: String,
    setpoint: Publisher<DynoSetpoint>,
    pedals: Publisher<DriverPedals>,
    measurements: Subscriber<FifoChannelHandler<Sample>>,
    /// A ring: a reader that falls behind loses the oldest telemetry, never stalls the
    /// session's reception of measurements as a full FIFO would.
    telemetry: Subscriber<RingChannelHandler<Sample>>,
    /// The telemetry taken, of the run of the set-points last sent.
    telemetry_filter: TelemetryFilter,
    /// Telemetry received and not yet drained, oldest first.
    unread: VecDeque<PowertrainTelemetry>,
    last_step: u64,
    timeout: Duration,
    rejected: u64,
    resent: u64,
    /// Set by any sample on the bed's E-stop key.
    estop: Arc<AtomicBool>,
    _estop: Subscriber<()>,
}

/// Telemetry messages the subscriber keeps before it loses the oldest (one arrives per step
/// and the runner drains them every step).
const TELEMETRY_RING: usize = 64;

/// The sequence of the probe before a run: above every step's, so that its answer is never
/// taken for a step's.
const PROBE_SEQUENCE: u64 = u64::MAX;

/// How long the probe before a run waits for its answer.
const PROBE_WAIT: Duration = Duration::from_secs(1);

/// How long a preconditioning query waits for a lock-step bed's reply (it simulates a SOC
/// precondition to its end before it replies).
pub(crate) const PRECONDITION_REPLY: Duration = Duration::from_secs(120);

/// Quiet time after which a lock-step command is published again.
const RESEND_AFTER: Duration = Duration::from_millis(100);

impl ZenohLockstep {
    /// Declares publishers and subscribers for `bed_id`, waits for the bed's liveliness token,
    /// and refuses a bed in the middle of another daemon's run.
    pub fn connect(session: &Session, bed_id: &str, timeout: Duration) -> Result<Self, LinkError> {
        Self::connect_for(session, bed_id, timeout, 0)
    }

    /// [`Self::connect`] for run `own_run`, which the bed may be in the middle of (a later
    /// cycle of the same test); a bed in another run is refused.
    pub fn connect_for(
        session: &Session,
        bed_id: &str,
        timeout: Duration,
        own_run: u64,
    ) -> Result<Self, LinkError> {
        let measurements = session
            .declare_subscriber(keys::key::<DynoMeasurement>(bed_id))
            .wait()
            .map_err(LinkError::zenoh(bed_id))?;
        let telemetry = session
            .declare_subscriber(keys::key::<PowertrainTelemetry>(bed_id))
            .with(RingChannel::new(TELEMETRY_RING))
            .wait()
            .map_err(LinkError::zenoh(bed_id))?;
        let estop = Arc::new(AtomicBool::new(false));
        let _estop = {
            let estop = estop.clone();
            ptb_zenoh::subscribe_any(session, &keys::safety_estop(bed_id), move || {
                estop.store(true, Ordering::Relaxed)
            })
            .map_err(LinkError::zenoh(bed_id))?
        };
        let mut link = Self {
            session: session.clone(),
            bed_id: bed_id.to_owned(),
            setpoint: ptb_zenoh::publisher(session, bed_id).map_err(LinkError::zenoh(bed_id))?,
            pedals: ptb_zenoh::publisher(session, bed_id).map_err(LinkError::zenoh(bed_id))?,
            measurements,
            telemetry,
            telemetry_filter: TelemetryFilter::new(own_run),
            unread: VecDeque::new(),
            last_step: 0,
            timeout,
            rejected: 0,
            resent: 0,
            estop,
            _estop,
        };
        ptb_zenoh::liveliness::wait_for(session, &keys::bed_liveliness(bed_id), timeout)?;
        link.refuse_a_taken_bed(own_run)?;
        Ok(link)
    }

    /// A probe (hold 0 s, `IDLE`, run 0) before the run: a bed whose answer names a run other
    /// than `own_run` is in the middle of another daemon's run, and is refused. A bed that does
    /// not answer within [`PROBE_WAIT`] is taken as free (its first step will tell).
    fn refuse_a_taken_bed(&mut self, own_run: u64) -> Result<(), LinkError> {
        let probe = DynoSetpoint::probe(Header::new(PROBE_SEQUENCE, 0));
        self.setpoint
            .put(&probe)
            .map_err(LinkError::zenoh(&self.bed_id))?;
        let deadline = Instant::now() + PROBE_WAIT;
        while let Some(sample) = self
            .measurements
            .recv_deadline(deadline)
            .map_err(LinkError::zenoh(&self.bed_id))?
        {
            match decode_sample::<DynoMeasurement>(&sample) {
                Ok(m)
                    if m.setpoint_sequence == PROBE_SEQUENCE
                        && m.run_id != 0
                        && m.run_id != own_run =>
                {
                    return Err(LinkError::OtherRun {
                        bed: self.bed_id.clone(),
                        run: m.run_id,
                    });
                }
                Ok(m) if m.setpoint_sequence == PROBE_SEQUENCE => return Ok(()),
                _ => {}
            }
        }
        Ok(())
    }

    /// How often a step had to be published again.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    fn take_telemetry(&mut self, sample: &Sample) {
        let Ok(t) = decode_sample::<PowertrainTelemetry>(sample) else {
            self.rejected += 1;
            return;
        };
        match self.telemetry_filter.take(&t) {
            Verdict::Taken => self.unread.push_back(t),
            // A repeated step's telemetry (after a resend) is the one already taken.
            Verdict::Duplicate | Verdict::Reordered => {}
            // Telemetry of another run: counted, never used.
            Verdict::ForeignRun | Verdict::LeftRun(_) => self.rejected += 1,
        }
    }

    /// The newest telemetry taken.
    fn latest_telemetry(&self) -> Option<PowertrainTelemetry> {
        self.telemetry_filter.newest()
    }
}

impl BedLink for ZenohLockstep {
    fn exchange(
        &mut self,
        pedals: &DriverPedals,
        setpoint: &DynoSetpoint,
    ) -> Result<DynoMeasurement, LinkError> {
        let step = setpoint.header.sequence_number;
        // The telemetry taken from now on is of the set-point's run (a new run, a new count).
        if self.telemetry_filter.run_id() != setpoint.run_id {
            self.telemetry_filter = TelemetryFilter::new(setpoint.run_id);
        }
        let deadline = Instant::now() + self.timeout;
        loop {
            self.pedals
                .put(pedals)
                .map_err(LinkError::zenoh(&self.bed_id))?;
            self.setpoint
                .put(setpoint)
                .map_err(LinkError::zenoh(&self.bed_id))?;
            // Control traffic may be dropped under congestion (CongestionControl::Drop): after a
            // quiet interval the same step is published again; the bed answers a repeated step
            // from its cache without simulating it twice.
            let resend_at = (Instant::now() + RESEND_AFTER).min(deadline);
            while let Some(sample) = self
                .measurements
                .recv_deadline(resend_at)
                .map_err(LinkError::zenoh(&self.bed_id))?
            {
                match decode_sample::<DynoMeasurement>(&sample) {
                    Ok(m) if m.setpoint_sequence == step => {
                        self.last_step = step;
                        return Ok(m);
                    }
                    // A repeated answer to an earlier step (after a resend): ignore.
                    Ok(m) if m.setpoint_sequence < step => {}
                    // An answer to no step sent yet, or garbage: count, never use.
                    _ => self.rejected += 1,
                }
            }
            if Instant::now() >= deadline {
                return Err(LinkError::Timeout {
                    bed: self.bed_id.clone(),
                    step,
                    timeout_ms: self.timeout.as_millis() as u64,
                });
            }
            self.resent += 1;
        }
    }

    /// Telemetry travels at a lower priority than the measurement, so the telemetry of the
    /// last step may still be on its way: wait for it (up to the timeout) to keep results
    /// deterministic.
    fn telemetry(&mut self) -> Option<PowertrainTelemetry> {
        let deadline = Instant::now() + self.timeout;
        while self
            .latest_telemetry()
            .is_none_or(|t| t.header.sequence_number < self.last_step)
        {
            match self.telemetry.recv_deadline(deadline) {
                Ok(Some(sample)) => self.take_telemetry(&sample),
                _ => break,
            }
        }
        self.latest_telemetry()
            .filter(|t| t.header.sequence_number == self.last_step)
    }

    fn drain_telemetry(&mut self, each: &mut dyn FnMut(PowertrainTelemetry)) {
        while let Ok(Some(sample)) = self.telemetry.try_recv() {
            self.take_telemetry(&sample);
        }
        for t in self.unread.drain(..) {
            each(t);
        }
    }

    fn rejected_messages(&self) -> u64 {
        self.rejected
    }

    fn estop(&self) -> bool {
        self.estop.load(Ordering::Relaxed)
    }

    /// A lock-step bed replies once it is done (a SOC precondition in its bed time: up to
    /// [`PRECONDITION_REPLY`]); a bed that answers `running` is asked again until done.
    fn precondition(&mut self, command: &PreconditionCommand) -> Result<BedConditions, LinkError> {
        super::precondition_over_zenoh(
            &self.session,
            &self.bed_id,
            command,
            PRECONDITION_REPLY.max(self.timeout),
            super::PRECONDITION_DONE_TIMEOUT,
        )
    }
}

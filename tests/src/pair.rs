//! The Pair harness (after quinn-proto's `Pair`): the daemon's real-time tick state machine
//! ([`LoopCore`]) and the bed's ([`BedLoop`], with the simulated plant) connected by a
//! simulated link with latency, jitter, loss, duplication and reordering, on a mock clock that
//! only the harness moves. Messages travel as the protocol's bytes, so what arrives is decoded
//! and validated as on Zenoh. Both sides see their inputs exactly as their shells hand them
//! over: the daemon the newest measurement received (overwritten by every arrival), the bed the
//! newest set-point and pedals it accepted ([`accept`]).
//!
//! [`Pair::step`] moves time to the earliest event (a delivery, a bed tick, a daemon tick) and
//! handles it; [`Pair::run_until`] and [`Pair::run_to_end`] are bounded: a livelock fails the
//! test instead of hanging it. Scripted incidents: the bed or the daemon killed (its token
//! goes too) or hung (its token stays), a stall of the daemon's loop thread (a VM pause: the
//! ticks whose deadlines pass during it run back to back when it ends), a frozen bed that
//! repeats its last measurement, a bed whose measurements are tampered with, a requested
//! stop, an E-stop.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::clock::{MockClock, MockHandle};
use bed_sim::realtime::{
    accept, Admission, BedLoop, BedOptions, BedTick, BedTickInput, Binding, DaemonToken, OfRun,
};
use bed_sim::{Bed, BedConfig};
use ptb_protocol::{
    decode, encode, DaemonState, DriverPedals, DynoMeasurement, DynoSetpoint, Header, Stamped,
};
use ptbd_core::controller::{Controller, StepRecord};
use ptbd_core::fault::Alert;
use ptbd_core::realtime::{
    LoopCore, LoopEnd, LoopPolicy, RealtimeOptions as LoopOptions, StopRequest, TickInput,
};

/// The daemon's run id in every Pair.
pub const RUN_ID: u64 = 1_765_000_000_001;

/// Most events a bounded drive handles before it calls the run a livelock.
const MAX_EVENTS: u64 = 50_000_000;

/// One direction of the simulated link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkModel {
    /// Delay of every packet, ns.
    pub latency_ns: u64,
    /// Extra delay, uniform in `0..=jitter_ns`.
    pub jitter_ns: u64,
    /// Probability that a packet is lost.
    pub loss: f64,
    /// Probability that a packet arrives twice.
    pub duplicate: f64,
    /// How much later than the original the copy arrives, ns.
    pub duplicate_delay_ns: u64,
    /// Probability that a packet is held back by `reorder_delay_ns` (later ones overtake it).
    pub reorder: f64,
    /// How long a reordered packet is held back, ns.
    pub reorder_delay_ns: u64,
}

impl LinkModel {
    /// A fixed delay and nothing else.
    pub fn ideal(latency_ns: u64) -> Self {
        Self {
            latency_ns,
            jitter_ns: 0,
            loss: 0.0,
            duplicate: 0.0,
            duplicate_delay_ns: 0,
            reorder: 0.0,
            reorder_delay_ns: 0,
        }
    }
}

/// A seeded xorshift64* generator: the same seed, the same link.
#[derive(Debug, Clone)]
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.unit() < p
    }

    fn up_to(&mut self, max: u64) -> u64 {
        if max == 0 {
            0
        } else {
            self.next_u64() % (max + 1)
        }
    }
}

/// What travels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Wire {
    Setpoint(Vec<u8>),
    Pedals(Vec<u8>),
    Measurement(Vec<u8>),
}

/// A packet on its way: delivered at `at_ns`, ties in send order.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) struct InFlight {
    pub(crate) at_ns: u64,
    pub(crate) order: u64,
    pub(crate) wire: WireKey,
}

/// [`Wire`] made orderable by an index into the payload store.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) struct WireKey(pub(crate) usize);

/// What a faulty bed does to each measurement.
pub type Tamper = fn(&mut DynoMeasurement);

/// A daemon tick as it happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DaemonTick {
    /// When it began, ns.
    pub woke_ns: u64,
    /// Its deadline, ns.
    pub deadline_ns: u64,
    /// `header.sequence_number` of the measurement held after the tick.
    pub held_sequence: Option<u64>,
}

/// What the bed's shell does with an arriving message: decode it, keep it in `held` if
/// [`accept`] says it is newer and of a run the bed takes; `false` when it was rejected.
fn offer<M: OfRun>(
    held: &mut Option<Stamped<M>>,
    bytes: &[u8],
    now_ns: u64,
    stale_ns: u64,
    binding: Binding,
) -> bool {
    match decode::<M>(bytes) {
        Ok(msg)
            if accept(held.as_ref(), &msg, now_ns, stale_ns, binding) == Admission::Accepted =>
        {
            *held = Some(Stamped {
                msg,
                received_ns: now_ns,
            });
            true
        }
        _ => false,
    }
}

/// The daemon core and the bed core over a simulated link, on a mock clock.
pub struct Pair {
    clock: MockClock,
    handle: MockHandle,
    rng: Rng,
    /// The daemon → bed direction.
    pub to_bed: LinkModel,
    /// The bed → daemon direction.
    pub to_daemon: LinkModel,
    /// Delay until a lost liveliness token is noticed, ns.
    pub token_latency_ns: u64,
    /// Compute time the daemon's ticks take, ns (for the timing records).
    pub daemon_compute_ns: u64,
    /// How long after the first measurement the daemon's loop starts (the shell's start-up
    /// gate and thread start), ns.
    pub start_delay_ns: u64,
    daemon: Option<LoopCore>,
    daemon_start_ns: Option<u64>,
    daemon_tick: u64,
    /// How the run ended, once it did.
    pub end: Option<LoopEnd>,
    bed: BedLoop,
    bed_phase_ns: u64,
    bed_tick: u64,
    in_flight: BinaryHeap<Reverse<InFlight>>,
    payloads: Vec<Option<Wire>>,
    order: u64,
    daemon_newest: Option<Stamped<DynoMeasurement>>,
    daemon_rejected: u64,
    bed_input: BedTickInput,
    /// Messages the bed could not decode or did not accept.
    pub bed_rejected: u64,
    measurement_sequence: u64,
    last_measurement: Option<Vec<u8>>,
    /// The bed process dies at this time: it stops, its token disappears.
    pub bed_killed_at_ns: Option<u64>,
    /// The bed hangs at this time: it stops, its token stays.
    pub bed_hung_at_ns: Option<u64>,
    /// The daemon process dies at this time: it stops, its token disappears.
    pub daemon_killed_at_ns: Option<u64>,
    /// The daemon hangs at this time: it stops, its token stays.
    pub daemon_hung_at_ns: Option<u64>,
    /// From this time on the bed repeats its last measurement, bytes and all.
    pub bed_frozen_at_ns: Option<u64>,
    /// Stalls of the daemon's loop thread, `[from, to)` ns.
    pub stalls: Vec<(u64, u64)>,
    /// A stop is requested (signal, operator) from this time on.
    pub stop_at_ns: Option<u64>,
    /// An `abort` is requested from this time on.
    pub abort_at_ns: Option<u64>,
    /// The E-stop key has a sample from this time on.
    pub estop_at_ns: Option<u64>,
    /// The run's recording fails (a full disk) at this time.
    pub recording_fails_at_ns: Option<u64>,
    /// From this time on the bed's measurements are changed by this (a faulty bed).
    pub bed_tamper: Option<(u64, Tamper)>,
    /// Every set-point the daemon sent, with the time it went out.
    pub sent: Vec<(u64, DynoSetpoint)>,
    /// Every pedals command the daemon sent, with its send time.
    pub pedals_sent: Vec<(u64, DriverPedals)>,
    /// Every daemon tick.
    pub ticks: Vec<DaemonTick>,
    /// Every completed control step.
    pub steps: Vec<StepRecord>,
    /// The last fault the daemon raised (the run's first, or an E-stop during its stop).
    pub fault: Option<Alert>,
    /// Every daemon state published.
    pub states: Vec<DaemonState>,
    /// Every bed tick, with its time.
    pub bed_ticks: Vec<(u64, BedTick)>,
    events: u64,
}

impl Pair {
    /// The daemon running `controller` under `options` and the bed `bed` under `bed_options`,
    /// whose ticks lie `bed_phase_ns` after the daemon's clock origin; links of `latency_ns`.
    pub fn new(
        controller: Controller,
        options: &LoopOptions,
        bed: &BedConfig,
        bed_options: &BedOptions,
        bed_phase_ns: u64,
        latency_ns: u64,
    ) -> Self {
        let mut policy = LoopPolicy::new(options, &controller).expect("valid loop options");
        policy.run_id = RUN_ID;
        let bed = BedLoop::new(Bed::new(bed).expect("valid bed"), bed_options.clone())
            .expect("valid bed options");
        let (clock, handle) = MockClock::new(0);
        Self {
            clock,
            handle,
            rng: Rng(0x9E37_79B9_7F4A_7C15),
            to_bed: LinkModel::ideal(latency_ns),
            to_daemon: LinkModel::ideal(latency_ns),
            token_latency_ns: 1_000_000,
            daemon_compute_ns: 20_000,
            start_delay_ns: 100_000,
            daemon: Some(LoopCore::new(controller, policy)),
            daemon_start_ns: None,
            daemon_tick: 0,
            end: None,
            bed,
            bed_phase_ns,
            bed_tick: 0,
            in_flight: BinaryHeap::new(),
            payloads: Vec::new(),
            order: 0,
            daemon_newest: None,
            daemon_rejected: 0,
            bed_input: BedTickInput {
                daemon: DaemonToken::Alive,
                ..BedTickInput::default()
            },
            bed_rejected: 0,
            measurement_sequence: 0,
            last_measurement: None,
            bed_killed_at_ns: None,
            bed_hung_at_ns: None,
            daemon_killed_at_ns: None,
            daemon_hung_at_ns: None,
            bed_frozen_at_ns: None,
            stalls: Vec::new(),
            stop_at_ns: None,
            abort_at_ns: None,
            estop_at_ns: None,
            recording_fails_at_ns: None,
            bed_tamper: None,
            sent: Vec::new(),
            pedals_sent: Vec::new(),
            ticks: Vec::new(),
            steps: Vec::new(),
            fault: None,
            states: Vec::new(),
            bed_ticks: Vec::new(),
            events: 0,
        }
    }

    /// Seeds the link's randomness.
    pub fn seed(&mut self, seed: u64) {
        self.rng = Rng(seed.max(1));
    }

    /// Now, ns.
    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// The daemon's loop, while it runs.
    pub fn daemon(&self) -> Option<&LoopCore> {
        self.daemon.as_ref()
    }

    /// The bed's loop.
    pub fn bed(&self) -> &BedLoop {
        &self.bed
    }

    fn send(&mut self, link: LinkModel, wire: Wire) {
        let now = self.now_ns();
        if self.rng.chance(link.loss) {
            return;
        }
        let mut at_ns = now + link.latency_ns + self.rng.up_to(link.jitter_ns);
        if self.rng.chance(link.reorder) {
            at_ns += link.reorder_delay_ns;
        }
        let mut arrivals = vec![at_ns];
        if self.rng.chance(link.duplicate) {
            arrivals.push(at_ns + link.duplicate_delay_ns);
        }
        for at_ns in arrivals {
            self.payloads.push(Some(wire.clone()));
            self.order += 1;
            self.in_flight.push(Reverse(InFlight {
                at_ns,
                order: self.order,
                wire: WireKey(self.payloads.len() - 1),
            }));
        }
    }

    fn daemon_alive(&self, now_ns: u64) -> bool {
        self.daemon.is_some()
            && self.daemon_killed_at_ns.is_none_or(|k| now_ns < k)
            && self.daemon_hung_at_ns.is_none_or(|h| now_ns < h)
    }

    fn bed_ticking(&self, now_ns: u64) -> bool {
        self.bed_killed_at_ns.is_none_or(|k| now_ns < k)
            && self.bed_hung_at_ns.is_none_or(|h| now_ns < h)
    }

    /// The bed's token as the daemon sees it.
    fn bed_token_alive(&self, now_ns: u64) -> bool {
        self.bed_killed_at_ns
            .is_none_or(|k| now_ns < k + self.token_latency_ns)
    }

    fn next_bed_tick_ns(&self) -> Option<u64> {
        let t = self.bed_phase_ns + self.bed_tick * self.bed_period_ns();
        self.bed_ticking(t).then_some(t)
    }

    fn bed_period_ns(&self) -> u64 {
        (self.bed.dt_s() * 1e9).round() as u64
    }

    /// The next daemon tick: (deadline, wake-up).
    fn next_daemon_tick(&self) -> Option<(u64, u64)> {
        let core = self.daemon.as_ref()?;
        let deadline = self.daemon_start_ns? + self.daemon_tick * core.policy().period_ns;
        let woke = self
            .stalls
            .iter()
            .filter(|(from, to)| (*from..*to).contains(&deadline))
            .map(|&(_, to)| to)
            .max()
            .unwrap_or(deadline);
        self.daemon_alive(woke).then_some((deadline, woke))
    }

    /// Handles the earliest event; `false` when nothing is left to happen.
    pub fn step(&mut self) -> bool {
        self.events += 1;
        assert!(self.events < MAX_EVENTS, "livelock: {MAX_EVENTS} events");
        let delivery = self.in_flight.peek().map(|Reverse(p)| p.at_ns);
        let bed = self.next_bed_tick_ns();
        let daemon = self.next_daemon_tick();
        let Some(t) = [delivery, bed, daemon.map(|d| d.1)]
            .into_iter()
            .flatten()
            .min()
        else {
            return false;
        };
        self.handle.set_ns(t);
        if delivery == Some(t) {
            self.deliver();
        } else if bed == Some(t) {
            self.bed_step();
        } else if let Some((deadline, woke)) = daemon {
            self.daemon_step(deadline, woke);
        }
        true
    }

    /// The time of the next event, if any.
    fn next_event_ns(&self) -> Option<u64> {
        let delivery = self.in_flight.peek().map(|Reverse(p)| p.at_ns);
        [
            delivery,
            self.next_bed_tick_ns(),
            self.next_daemon_tick().map(|d| d.1),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Runs every event up to `t_ns` (bounded).
    pub fn run_until(&mut self, t_ns: u64) {
        while self.next_event_ns().is_some_and(|t| t <= t_ns) {
            self.step();
        }
        self.handle.set_ns(t_ns);
    }

    /// Runs until the daemon's run is over, at most `limit_ns` of virtual time; returns how it
    /// ended.
    pub fn run_to_end(&mut self, limit_ns: u64) -> &LoopEnd {
        while self.end.is_none() {
            assert!(
                self.next_event_ns().is_some_and(|t| t <= limit_ns),
                "the run did not end within {} s of virtual time",
                limit_ns as f64 * 1e-9
            );
            self.step();
        }
        self.end.as_ref().expect("the run ended")
    }

    fn deliver(&mut self) {
        let Some(Reverse(packet)) = self.in_flight.pop() else {
            return;
        };
        let now = self.now_ns();
        let stale_ns = self.bed.options().stale_ns();
        match self.payloads[packet.wire.0].take() {
            Some(Wire::Measurement(bytes)) => match decode::<DynoMeasurement>(&bytes) {
                Ok(msg) => {
                    self.daemon_newest = Some(Stamped {
                        msg,
                        received_ns: now,
                    });
                    if self.daemon_start_ns.is_none() && self.bed_token_alive(now) {
                        self.daemon_start_ns = Some(now + self.start_delay_ns);
                    }
                }
                Err(_) => self.daemon_rejected += 1,
            },
            Some(Wire::Setpoint(bytes)) => {
                let (held, binding) = (&mut self.bed_input.setpoint, self.bed.binding());
                self.bed_rejected += u64::from(!offer(held, &bytes, now, stale_ns, binding));
            }
            Some(Wire::Pedals(bytes)) => {
                let (held, binding) = (&mut self.bed_input.pedals, self.bed.binding());
                self.bed_rejected += u64::from(!offer(held, &bytes, now, stale_ns, binding));
            }
            None => {}
        }
    }

    fn bed_step(&mut self) {
        let now = self.now_ns();
        self.bed_tick += 1;
        self.bed_input.now_ns = now;
        self.bed_input.daemon = match self.daemon_killed_at_ns {
            Some(k) if now >= k + self.token_latency_ns => DaemonToken::Lost,
            _ => DaemonToken::Alive,
        };
        let t = self.bed.tick(&self.bed_input);
        self.bed_ticks.push((now, t));
        let frozen = self.bed_frozen_at_ns.is_some_and(|f| now >= f);
        let bytes = match (&self.last_measurement, frozen) {
            (Some(last), true) => last.clone(),
            _ => {
                self.measurement_sequence += 1;
                let mut m = DynoMeasurement {
                    header: Header::new(self.measurement_sequence, now),
                    setpoint_sequence: t.applied_sequence,
                    bed_time_s: t.bed_time_s,
                    shaft_torque_nm: t.output.shaft_torque_nm,
                    speed_rad_s: t.output.dyno_speed_rad_s,
                    status: t.output.status,
                    run_id: self.bed.binding().run(),
                };
                if let Some((_, tamper)) = self.bed_tamper.filter(|(from, _)| now >= *from) {
                    tamper(&mut m);
                }
                encode(&m)
            }
        };
        self.last_measurement = Some(bytes.clone());
        self.send(self.to_daemon, Wire::Measurement(bytes));
    }

    fn daemon_step(&mut self, deadline_ns: u64, woke_ns: u64) {
        let Some(mut core) = self.daemon.take() else {
            return;
        };
        let input = TickInput {
            index: self.daemon_tick,
            deadline_ns,
            woke_ns,
            wall_time_ns: woke_ns,
            newest: self.daemon_newest,
            bed_alive: self.bed_token_alive(woke_ns),
            shell_rejected: self.daemon_rejected,
            stop: if self.abort_at_ns.is_some_and(|t| woke_ns >= t) {
                StopRequest::Abort
            } else if self.stop_at_ns.is_some_and(|t| woke_ns >= t) {
                StopRequest::Stop
            } else {
                StopRequest::None
            },
            estop: self.estop_at_ns.is_some_and(|t| woke_ns >= t),
            gateway_lost: false,
            recording_failed: self.recording_fails_at_ns.is_some_and(|t| woke_ns >= t),
            // The harness carries no telemetry (the storage limits are tested in lock-step).
            storage: None,
        };
        self.daemon_tick += 1;
        let out = core.tick(&input);
        if out.fault.is_some() {
            self.fault = out.fault.clone();
        }
        self.steps.extend(out.step);
        if out.done {
            self.end = Some(core.finish(woke_ns, woke_ns));
            return;
        }
        if let Some((pedals, setpoint)) = out.command {
            self.send(self.to_bed, Wire::Pedals(encode(&pedals)));
            core.sent(setpoint.header.sequence_number, woke_ns);
            self.send(self.to_bed, Wire::Setpoint(encode(&setpoint)));
            self.sent.push((woke_ns, setpoint));
            self.pedals_sent.push((woke_ns, pedals));
        }
        self.states.extend(out.state);
        core.end_tick(woke_ns + self.daemon_compute_ns);
        self.ticks.push(DaemonTick {
            woke_ns,
            deadline_ns,
            held_sequence: core.held().map(|h| h.msg.header.sequence_number),
        });
        self.daemon = Some(core);
    }
}

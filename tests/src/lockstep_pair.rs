//! The lock-step pair: the lock-step bed's state machine ([`LockstepBed`], with the simulated
//! plant) against simulated daemons that drive it as ptbd's lock-step link does
//! (`daemon/src/link/lockstep.rs`): an optional probe before the run, then for each step the
//! pedals and the set-point, the wait for the measurement that echoes the step, the same step
//! published again after [`RESEND_AFTER_NS`] of quiet, a timeout naming the step. Messages
//! travel as the protocol's bytes over a link of fixed latency on a mock clock that only the
//! harness moves; every measurement reaches every daemon and the observer (Zenoh's fan-out).
//!
//! Scripted incidents: an answer or a set-point lost on its way, the bed process restarted (a
//! new [`LockstepBed`] takes over: what arrives from then on reaches it), probes from an
//! observer. [`LockstepPair::run`] is bounded: a livelock fails the test instead of hanging it.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::clock::{MockClock, MockHandle};
use bed_sim::lockstep::{Decision, Input, LockstepBed, Now};
use bed_sim::BedConfig;
use ptb_protocol::{
    decode, encode, DecodeError, DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, Header,
    SetpointMode,
};

use crate::pair::{InFlight, Wire, WireKey};

/// Quiet time after which a daemon publishes the same step again, ns (ptbd's link:
/// `RESEND_AFTER`).
pub const RESEND_AFTER_NS: u64 = 100_000_000;

/// The sequence of a daemon's probe before its run (ptbd's link: `PROBE_SEQUENCE`).
pub const PROBE_SEQUENCE: u64 = u64::MAX;

/// How long a daemon's probe waits for its answer, ns (ptbd's link: `PROBE_WAIT`).
pub const PROBE_WAIT_NS: u64 = 1_000_000_000;

/// The sequence of the observer's probes (never a daemon's).
pub const OBSERVER_SEQUENCE: u64 = u64::MAX - 1;

/// Most events a bounded run handles before it calls the run a livelock.
const MAX_EVENTS: u64 = 10_000_000;

/// What a simulated daemon does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Script {
    /// Its run id.
    pub run_id: u64,
    /// When it begins (its probe, or its step 0), ns.
    pub start_ns: u64,
    /// Steps of its run.
    pub steps: u64,
    /// Its step (every set-point's `hold_s`), s.
    pub dt_s: f64,
    /// How long it waits for a step's answer before the run fails, ns.
    pub timeout_ns: u64,
    /// It probes the bed before its run and refuses a bed in another run.
    pub probe_first: bool,
}

impl Script {
    /// Run `run_id` of `steps` steps of 10 ms from `start_ns`, a 1 s timeout, no probe.
    pub fn new(run_id: u64, start_ns: u64, steps: u64) -> Self {
        Self {
            run_id,
            start_ns,
            steps,
            dt_s: 0.01,
            timeout_ns: 1_000_000_000,
            probe_first: false,
        }
    }

    /// The pedals and set-point of step `k`: 2 rad/s² from standstill, 20 % accelerator.
    pub fn command(&self, k: u64) -> (DriverPedals, DynoSetpoint) {
        let header = Header::new(k, 0);
        let t_s = k as f64 * self.dt_s;
        (
            DriverPedals {
                header,
                test_time_s: t_s,
                accelerator: 0.2,
                brake: 0.0,
                drive_mode: DriveMode::Drive,
                run_id: self.run_id,
            },
            DynoSetpoint {
                header,
                test_time_s: t_s,
                speed_rad_s: 2.0 * t_s,
                acceleration_rad_s2: 2.0,
                hold_s: self.dt_s,
                mode: SetpointMode::Speed,
                run_id: self.run_id,
            },
        )
    }
}

/// How a daemon's run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DaemonEnd {
    /// Every step answered; the last answer arrived at this time, ns.
    Finished {
        /// When, ns.
        at_ns: u64,
    },
    /// No answer to `step` within the timeout.
    TimedOut {
        /// The step.
        step: u64,
        /// When, ns.
        at_ns: u64,
    },
    /// The probe's answer named another run: the daemon did not start.
    Refused {
        /// The run the bed follows.
        run_id: u64,
        /// When, ns.
        at_ns: u64,
    },
}

/// Where a daemon is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Probes the bed at `at_ns`.
    Probe {
        at_ns: u64,
    },
    /// Publishes step `step` at `at_ns` (its first publication).
    Next {
        step: u64,
        at_ns: u64,
    },
    /// Waits for its probe's answer until `deadline_ns`.
    Probing {
        deadline_ns: u64,
    },
    /// Waits for the answer to `step`: publishes it again at `resend_ns`, fails once it is
    /// `deadline_ns`.
    Waiting {
        step: u64,
        resend_ns: u64,
        deadline_ns: u64,
    },
    Done,
}

/// A simulated daemon and what it saw.
#[derive(Debug, Clone)]
pub struct SimDaemon {
    /// Its script.
    pub script: Script,
    phase: Phase,
    /// Every answer it took (one per step), with its arrival time.
    pub answers: Vec<(u64, DynoMeasurement)>,
    /// The answers' bytes, as they arrived.
    pub answer_bytes: Vec<Vec<u8>>,
    /// Steps published again.
    pub resent: u64,
    /// Measurements it did not take: another step's or another run's (ptbd's core refuses a
    /// measurement of another run).
    pub ignored: u64,
    /// How its run ended.
    pub end: Option<DaemonEnd>,
}

impl SimDaemon {
    fn new(script: Script) -> Self {
        let phase = if script.probe_first {
            Phase::Probe {
                at_ns: script.start_ns,
            }
        } else {
            Phase::Next {
                step: 0,
                at_ns: script.start_ns,
            }
        };
        Self {
            script,
            phase,
            answers: Vec::new(),
            answer_bytes: Vec::new(),
            resent: 0,
            ignored: 0,
            end: None,
        }
    }

    /// When it acts next on its own, ns.
    fn next_timer_ns(&self) -> Option<u64> {
        match self.phase {
            Phase::Probe { at_ns } | Phase::Next { at_ns, .. } => Some(at_ns),
            Phase::Probing { deadline_ns } => Some(deadline_ns),
            Phase::Waiting { resend_ns, .. } => Some(resend_ns),
            Phase::Done => None,
        }
    }
}

/// The lock-step bed and simulated daemons over a simulated link, on a mock clock.
pub struct LockstepPair {
    clock: MockClock,
    handle: MockHandle,
    config: BedConfig,
    /// Delay of every packet, either way, ns.
    pub latency_ns: u64,
    /// Time a daemon takes from an answer to its next step, ns.
    pub think_ns: u64,
    bed: LockstepBed,
    /// The simulated daemons.
    pub daemons: Vec<SimDaemon>,
    in_flight: BinaryHeap<Reverse<InFlight>>,
    payloads: Vec<Option<Wire>>,
    order: u64,
    /// The first answer to each (run, step) listed is lost on its way to the daemons.
    pub lose_answers: Vec<(u64, u64)>,
    /// The first set-point of each (run, step) listed is lost on its way to the bed.
    pub lose_setpoints: Vec<(u64, u64)>,
    /// The bed process is restarted at this time (a new plant, no run).
    pub bed_restart_at_ns: Option<u64>,
    /// Restarts of the bed so far: the bed a decision is made by (0 the first).
    restarts: usize,
    /// The observer probes the bed at these times.
    pub probes_at_ns: Vec<u64>,
    /// The answers to the observer's probes, with their arrival time.
    pub probe_answers: Vec<(u64, DynoMeasurement)>,
    /// Every decision of the bed: its time, the bed that made it (0, after a restart 1), the
    /// decision.
    pub decisions: Vec<(u64, usize, Decision)>,
    /// Every measurement the bed published, as bytes, with its time.
    pub published: Vec<(u64, Vec<u8>)>,
    events: u64,
}

impl LockstepPair {
    /// The bed of `config` and a daemon per script, links of `latency_ns`, 20 µs to think.
    pub fn new(config: &BedConfig, scripts: &[Script], latency_ns: u64) -> Self {
        let (clock, handle) = MockClock::new(0);
        Self {
            clock,
            handle,
            config: config.clone(),
            latency_ns,
            think_ns: 20_000,
            bed: LockstepBed::new(config, false).expect("valid bed"),
            daemons: scripts.iter().copied().map(SimDaemon::new).collect(),
            in_flight: BinaryHeap::new(),
            payloads: Vec::new(),
            order: 0,
            lose_answers: Vec::new(),
            lose_setpoints: Vec::new(),
            bed_restart_at_ns: None,
            restarts: 0,
            probes_at_ns: Vec::new(),
            probe_answers: Vec::new(),
            decisions: Vec::new(),
            published: Vec::new(),
            events: 0,
        }
    }

    /// Now, ns.
    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// The bed serving now.
    pub fn bed(&self) -> &LockstepBed {
        &self.bed
    }

    fn send(&mut self, wire: Wire) {
        self.payloads.push(Some(wire));
        self.order += 1;
        self.in_flight.push(Reverse(InFlight {
            at_ns: self.now_ns() + self.latency_ns,
            order: self.order,
            wire: WireKey(self.payloads.len() - 1),
        }));
    }

    fn next_event_ns(&self) -> Option<u64> {
        let delivery = self.in_flight.peek().map(|Reverse(p)| p.at_ns);
        let daemons = self.daemons.iter().filter_map(SimDaemon::next_timer_ns);
        let probes = self.probes_at_ns.iter().copied();
        delivery
            .into_iter()
            .chain(daemons)
            .chain(probes)
            .chain(self.bed_restart_at_ns)
            .min()
    }

    /// Runs every event until nothing is left to happen (bounded).
    pub fn run(&mut self) {
        while let Some(t) = self.next_event_ns() {
            self.events += 1;
            assert!(self.events < MAX_EVENTS, "livelock: {MAX_EVENTS} events");
            self.handle.set_ns(t);
            self.event(t);
        }
    }

    /// Handles one event due at `t`: a restart, then deliveries, then probes, then daemons.
    fn event(&mut self, t: u64) {
        if self.bed_restart_at_ns == Some(t) {
            self.bed_restart_at_ns = None;
            self.bed = LockstepBed::new(&self.config, false).expect("valid bed");
            self.restarts += 1;
        } else if self.in_flight.peek().is_some_and(|Reverse(p)| p.at_ns == t) {
            self.deliver();
        } else if let Some(i) = self.probes_at_ns.iter().position(|&p| p == t) {
            self.probes_at_ns.remove(i);
            let probe = DynoSetpoint::probe(Header::new(OBSERVER_SEQUENCE, 0));
            self.send(Wire::Setpoint(encode(&probe)));
        } else if let Some(i) = self
            .daemons
            .iter()
            .position(|d| d.next_timer_ns() == Some(t))
        {
            self.daemon_timer(i, t);
        }
    }

    fn deliver(&mut self) {
        let Some(Reverse(packet)) = self.in_flight.pop() else {
            return;
        };
        match self.payloads[packet.wire.0].take() {
            Some(Wire::Setpoint(bytes)) => {
                self.bed_input(decode::<DynoSetpoint>(&bytes).map(Input::Setpoint))
            }
            Some(Wire::Pedals(bytes)) => {
                self.bed_input(decode::<DriverPedals>(&bytes).map(Input::Pedals))
            }
            Some(Wire::Measurement(bytes)) => self.measurement_arrives(&bytes),
            None => {}
        }
    }

    fn bed_input(&mut self, input: Result<Input, DecodeError>) {
        let now_ns = self.now_ns();
        let now = Now {
            monotonic_ns: now_ns,
            publish_time_ns: now_ns,
        };
        let decision = self
            .bed
            .handle(input.unwrap_or_else(Input::Malformed), now, |_, _| {});
        let measurement = match &decision {
            Decision::Step { answer, .. } | Decision::Repeat(answer) => Some(answer.measurement),
            Decision::Probe(m) => Some(*m),
            Decision::Held | Decision::Refused(_) => None,
        };
        self.decisions.push((now_ns, self.restarts, decision));
        if let Some(m) = measurement {
            let bytes = encode(&m);
            self.published.push((now_ns, bytes.clone()));
            let lost = (m.run_id, m.setpoint_sequence);
            if let Some(i) = self.lose_answers.iter().position(|&l| l == lost) {
                self.lose_answers.remove(i);
            } else {
                self.send(Wire::Measurement(bytes));
            }
        }
    }

    fn measurement_arrives(&mut self, bytes: &[u8]) {
        let now = self.now_ns();
        let m = decode::<DynoMeasurement>(bytes).expect("the bed's measurements decode");
        if m.setpoint_sequence == OBSERVER_SEQUENCE {
            self.probe_answers.push((now, m));
        }
        for d in &mut self.daemons {
            match d.phase {
                Phase::Probing { .. } if m.setpoint_sequence == PROBE_SEQUENCE => {
                    if m.run_id != 0 && m.run_id != d.script.run_id {
                        d.phase = Phase::Done;
                        d.end = Some(DaemonEnd::Refused {
                            run_id: m.run_id,
                            at_ns: now,
                        });
                    } else {
                        d.phase = Phase::Next {
                            step: 0,
                            at_ns: now,
                        };
                    }
                }
                Phase::Waiting { step, .. }
                    if m.setpoint_sequence == step && m.run_id == d.script.run_id =>
                {
                    d.answers.push((now, m));
                    d.answer_bytes.push(bytes.to_vec());
                    if step + 1 == d.script.steps {
                        d.phase = Phase::Done;
                        d.end = Some(DaemonEnd::Finished { at_ns: now });
                    } else {
                        d.phase = Phase::Next {
                            step: step + 1,
                            at_ns: now + self.think_ns,
                        };
                    }
                }
                Phase::Waiting { .. } => d.ignored += 1,
                _ => {}
            }
        }
    }

    /// Daemon `i`'s timer at `t`: its probe or first publication of a step, a resend, or
    /// the end of a wait.
    fn daemon_timer(&mut self, i: usize, t: u64) {
        let d = &mut self.daemons[i];
        let timeout_ns = d.script.timeout_ns;
        match d.phase {
            Phase::Probe { .. } => {
                d.phase = Phase::Probing {
                    deadline_ns: t + PROBE_WAIT_NS,
                };
                let probe = DynoSetpoint::probe(Header::new(PROBE_SEQUENCE, 0));
                self.send(Wire::Setpoint(encode(&probe)));
            }
            // No answer to the probe: taken as free (its first step will tell).
            Phase::Probing { .. } => self.publish_step(i, 0, t + timeout_ns),
            Phase::Next { step, .. } => self.publish_step(i, step, t + timeout_ns),
            Phase::Waiting {
                step, deadline_ns, ..
            } if t >= deadline_ns => {
                d.phase = Phase::Done;
                d.end = Some(DaemonEnd::TimedOut { step, at_ns: t });
            }
            Phase::Waiting {
                step, deadline_ns, ..
            } => {
                d.resent += 1;
                self.publish_step(i, step, deadline_ns);
            }
            Phase::Done => {}
        }
    }

    /// Daemon `i` publishes the pedals and set-point of `step` now and waits for the answer
    /// until `deadline_ns`.
    fn publish_step(&mut self, i: usize, step: u64, deadline_ns: u64) {
        let t = self.now_ns();
        let d = &mut self.daemons[i];
        d.phase = Phase::Waiting {
            step,
            resend_ns: (t + RESEND_AFTER_NS).min(deadline_ns),
            deadline_ns,
        };
        let script = d.script;
        let (pedals, setpoint) = script.command(step);
        self.send(Wire::Pedals(encode(&pedals)));
        let lost = (script.run_id, step);
        if let Some(k) = self.lose_setpoints.iter().position(|&l| l == lost) {
            self.lose_setpoints.remove(k);
        } else {
            self.send(Wire::Setpoint(encode(&setpoint)));
        }
    }
}

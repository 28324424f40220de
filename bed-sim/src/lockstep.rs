//! The lock-step bed's policy as a state machine (pure: time is an input): which run the bed
//! serves and what it does with every set-point and pedals command that arrives. The Zenoh
//! shell (`bed-sim-node`'s `lockstep`) decodes the messages, reads its clock, hands each one to
//! [`LockstepBed::handle`] and publishes what the [`Decision`] says; the lock-step harness of
//! the integration tests does the same on a mock clock.
//!
//! A step is answered by advancing the plant by the set-point's `hold_s` with the pedals of the
//! same step (the same `header.sequence_number` and run id): the step's telemetry, then the
//! measurement that echoes the set-point's sequence. The rules:
//!
//! - **A run starts at step 0.** A step 0 after later ones, or of another run id than the last
//!   one served, begins a new run ([`RunBegun`]) on a plant in its configured initial state (one
//!   bed serves successive runs), unless the bed was preconditioned since the last run's step
//!   ([`LockstepBed::precondition`]): then the plant as preconditioned, its time going on.
//! - **No resume.** A later step (not step 0) of a run this bed did not begin — a bed started,
//!   or restarted after a crash, in the middle of that run — is refused
//!   ([`Refusal::NotBegunHere`]): the bed's plant is not that run's.
//! - **One run at a time.** While a run is going on (a step of it handled within
//!   [`RUN_QUIET_NS`]), set-points and pedals of another run are refused
//!   ([`Refusal::OtherRun`]): a second daemon cannot take the bed over in the middle of a run.
//!   After the quiet time a step 0 of another run begins it.
//! - **Repeats.** A step handled again (a daemon's resend after 100 ms of quiet) is answered
//!   from the cache, bit-identical, without advancing the plant ([`Decision::Repeat`]); a step
//!   older than the last one answered is refused ([`Refusal::Stale`]), and so is a set-point
//!   whose pedals of a later step came first ([`Refusal::Superseded`]).
//! - **Probes.** A set-point with `hold_s` = 0 and mode `IDLE` is answered at once with the
//!   bed's present state, echoing its sequence, without advancing time ([`Decision::Probe`]);
//!   its `run_id` is the run going on (0: none), which a daemon reads before it starts.
//! - Every measurement carries the run's id.
//!
//! Every decision is counted ([`Counters`]), each refusal by its reason.

use ptb_protocol::precondition::{PreconditionCommand, PreconditionReply};
use ptb_protocol::{
    DecodeError, DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, Header,
    PowertrainTelemetry, SetpointMode,
};

use crate::{procedure, Bed, BedConfig, BedInput, ConfigError};

/// A run with no step handled for this long is over: another run may begin, ns.
pub const RUN_QUIET_NS: u64 = 200_000_000;

/// The time a message is handled at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Now {
    /// Monotonic time, ns: the run's quiet time is measured on it.
    pub monotonic_ns: u64,
    /// What the answers' `header.publish_time_ns` say, ns.
    pub publish_time_ns: u64,
}

/// A message as the shell received it.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A set-point (decoded and validated).
    Setpoint(DynoSetpoint),
    /// Pedals (decoded and validated).
    Pedals(DriverPedals),
    /// A set-point or pedals that did not decode or failed validation.
    Malformed(DecodeError),
}

/// One step's answer: publish the telemetry, then the measurement (the daemon waits for the
/// measurement).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer {
    /// The step's telemetry (`header.sequence_number` = the step).
    pub telemetry: PowertrainTelemetry,
    /// The measurement at the end of the hold, echoing the step.
    pub measurement: DynoMeasurement,
}

impl Answer {
    /// The step answered.
    pub fn sequence(&self) -> u64 {
        self.measurement.setpoint_sequence
    }
}

/// The plant a new run begins on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plant {
    /// In its configured initial state, bed time 0.
    Fresh,
    /// As preconditioned since the last run's step, its time going on.
    Preconditioned,
}

/// A new run begun at its step 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunBegun {
    /// The run's id.
    pub run_id: u64,
    /// The run the bed served before (none: the first run since the bed started); another
    /// run, or the same id counting from 0 again.
    pub previous_run: Option<u64>,
    /// The plant the run begins on.
    pub plant: Plant,
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// A set-point or pedals of run `run_id` while run `going_on` is going on.
    OtherRun {
        /// The message's run.
        run_id: u64,
        /// The run going on.
        going_on: u64,
    },
    /// A later step of a run this bed did not begin (no resume).
    NotBegunHere {
        /// The step's run.
        run_id: u64,
        /// The step.
        sequence: u64,
    },
    /// A step older than the last one answered (reordered on the way).
    Stale {
        /// The step.
        sequence: u64,
        /// The last step answered.
        last: u64,
    },
    /// A set-point dropped unanswered: the pedals held are of a later step of its run.
    Superseded {
        /// The set-point's step.
        sequence: u64,
        /// The step of the pedals held.
        pedals_sequence: u64,
    },
    /// A set-point that neither holds (`hold_s` = 0) nor is a probe (mode not `IDLE`).
    NoHold {
        /// The set-point's sequence.
        sequence: u64,
    },
    /// Did not decode or failed validation.
    Malformed(DecodeError),
}

/// What to do with a message.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// A step simulated: publish its answer.
    Step {
        /// The answer.
        answer: Answer,
        /// The run this step 0 began.
        begun: Option<RunBegun>,
    },
    /// A step answered before: publish the cached answer again (bit-identical; the plant did
    /// not move).
    Repeat(Answer),
    /// A probe: publish this measurement of the present state (time stood still).
    Probe(DynoMeasurement),
    /// Taken, nothing to publish: a set-point waiting for its step's pedals, or pedals waiting
    /// for their set-point.
    Held,
    /// Refused, nothing to publish.
    Refused(Refusal),
}

/// Refusals so far, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Refusals {
    /// [`Refusal::OtherRun`].
    pub other_run: u64,
    /// [`Refusal::NotBegunHere`].
    pub not_begun_here: u64,
    /// [`Refusal::Stale`].
    pub stale: u64,
    /// [`Refusal::Superseded`].
    pub superseded: u64,
    /// [`Refusal::NoHold`].
    pub no_hold: u64,
    /// [`Refusal::Malformed`].
    pub malformed: u64,
}

/// What the bed did so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Steps simulated and answered.
    pub steps: u64,
    /// Repeated steps answered from the cache.
    pub repeated: u64,
    /// Probes answered.
    pub probes: u64,
    /// Runs begun.
    pub runs: u64,
    /// Messages refused.
    pub refused: Refusals,
}

impl Counters {
    fn count(&mut self, decision: &Decision) {
        let r = &mut self.refused;
        match decision {
            Decision::Step { begun, .. } => {
                self.steps += 1;
                self.runs += u64::from(begun.is_some());
            }
            Decision::Repeat(_) => self.repeated += 1,
            Decision::Probe(_) => self.probes += 1,
            Decision::Held => {}
            Decision::Refused(refusal) => match refusal {
                Refusal::OtherRun { .. } => r.other_run += 1,
                Refusal::NotBegunHere { .. } => r.not_begun_here += 1,
                Refusal::Stale { .. } => r.stale += 1,
                Refusal::Superseded { .. } => r.superseded += 1,
                Refusal::NoHold { .. } => r.no_hold += 1,
                Refusal::Malformed(_) => r.malformed += 1,
            },
        }
    }
}

/// The run served last and when its last step was handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Run {
    id: u64,
    last_step_ns: u64,
}

/// Whether a set-point is a probe: answered with the present state, time standing still.
fn is_probe(sp: &DynoSetpoint) -> bool {
    sp.hold_s == 0.0 && sp.mode == SetpointMode::Idle
}

/// The measurement of `bed`'s present state in run `run_id`, echoing `sequence`.
fn measurement(bed: &Bed, sequence: u64, run_id: u64, publish_time_ns: u64) -> DynoMeasurement {
    let out = bed.output();
    DynoMeasurement {
        header: Header::new(sequence, publish_time_ns),
        setpoint_sequence: sequence,
        bed_time_s: bed.time_s(),
        shaft_torque_nm: out.shaft_torque_nm,
        speed_rad_s: out.dyno_speed_rad_s,
        status: out.status,
        run_id,
    }
}

/// The lock-step bed: a [`Bed`] and its run binding, driven one message at a time.
pub struct LockstepBed {
    config: BedConfig,
    not_ready: bool,
    bed: Bed,
    /// The newest pedals taken.
    pedals: Option<DriverPedals>,
    /// A set-point waiting for its step's pedals.
    pending: Option<DynoSetpoint>,
    /// The last answer, kept to repeat it.
    last: Option<Answer>,
    run: Option<Run>,
    /// Preconditioned since the last run's step: the next run begins on this plant.
    conditioned: bool,
    counters: Counters,
}

impl LockstepBed {
    /// The bed of `config`, serving no run yet; `not_ready`: its measurements report
    /// NOT_READY (a bed a daemon must refuse to arm on).
    ///
    /// # Errors
    /// A [`ConfigError`] if the configuration breaks a rule.
    pub fn new(config: &BedConfig, not_ready: bool) -> Result<Self, ConfigError> {
        let mut bed = Bed::new(config)?;
        bed.set_not_ready(not_ready);
        Ok(Self {
            config: config.clone(),
            not_ready,
            bed,
            pedals: None,
            pending: None,
            last: None,
            run: None,
            conditioned: false,
            counters: Counters::default(),
        })
    }

    /// The plant.
    pub fn bed(&self) -> &Bed {
        &self.bed
    }

    /// What the bed did so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The run going on at monotonic time `now_ns` (a step of it handled within
    /// [`RUN_QUIET_NS`]).
    pub fn run_going_on(&self, now_ns: u64) -> Option<u64> {
        self.run
            .filter(|run| now_ns.saturating_sub(run.last_step_ns) < RUN_QUIET_NS)
            .map(|run| run.id)
    }

    /// Handles one message at `now`. `before_step` is called just before the plant advances
    /// (with the run that step begins, if it does): the shell sets the plant's injected faults
    /// there.
    pub fn handle(
        &mut self,
        input: Input,
        now: Now,
        before_step: impl FnOnce(&mut Bed, Option<&RunBegun>),
    ) -> Decision {
        let decision = match input {
            Input::Malformed(e) => Decision::Refused(Refusal::Malformed(e)),
            Input::Setpoint(sp) if is_probe(&sp) => {
                let run_id = self.run_going_on(now.monotonic_ns).unwrap_or(0);
                let sequence = sp.header.sequence_number;
                Decision::Probe(measurement(
                    &self.bed,
                    sequence,
                    run_id,
                    now.publish_time_ns,
                ))
            }
            Input::Setpoint(sp) if sp.hold_s > 0.0 => match self.other_run(sp.run_id, now) {
                Some(refusal) => Decision::Refused(refusal),
                None => {
                    self.pending = Some(sp);
                    self.try_step(now, before_step)
                }
            },
            Input::Setpoint(sp) => Decision::Refused(Refusal::NoHold {
                sequence: sp.header.sequence_number,
            }),
            Input::Pedals(p) => match self.other_run(p.run_id, now) {
                Some(refusal) => Decision::Refused(refusal),
                None => {
                    self.pedals = Some(p);
                    self.try_step(now, before_step)
                }
            },
        };
        self.counters.count(&decision);
        decision
    }

    /// Carries out a preconditioning `command` on the plant to its end in bed time (between
    /// steps, also of a run: a test sequence's soak); a command other than `status` makes the
    /// next run begin on the preconditioned plant.
    pub fn precondition(&mut self, command: &PreconditionCommand) -> PreconditionReply {
        self.conditioned |= *command != PreconditionCommand::Status;
        match procedure::carry_out(&mut self.bed, command) {
            Ok(conditions) => PreconditionReply::accepted(
                procedure::state(self.bed.precondition_status()),
                conditions,
            ),
            Err(error) => PreconditionReply::refused(error.to_string()),
        }
    }

    /// The refusal of a message of run `run_id` while another run is going on.
    fn other_run(&self, run_id: u64, now: Now) -> Option<Refusal> {
        self.run_going_on(now.monotonic_ns)
            .filter(|&going_on| going_on != run_id)
            .map(|going_on| Refusal::OtherRun { run_id, going_on })
    }

    /// The step of the set-point held, once its pedals are held too.
    fn try_step(
        &mut self,
        now: Now,
        before_step: impl FnOnce(&mut Bed, Option<&RunBegun>),
    ) -> Decision {
        let (Some(sp), Some(p)) = (self.pending, self.pedals) else {
            return Decision::Held;
        };
        let sequence = sp.header.sequence_number;
        if p.header.sequence_number != sequence || p.run_id != sp.run_id {
            // Wait for the pedals of this step; pedals of a later step mean the set-point is
            // stale.
            if p.run_id == sp.run_id && p.header.sequence_number > sequence {
                self.pending = None;
                return Decision::Refused(Refusal::Superseded {
                    sequence,
                    pedals_sequence: p.header.sequence_number,
                });
            }
            return Decision::Held;
        }
        self.pending = None;
        let begun = match self.begin(&sp) {
            Ok(begun) => begun,
            Err(refusal) => return Decision::Refused(refusal),
        };
        self.run = Some(Run {
            id: sp.run_id,
            last_step_ns: now.monotonic_ns,
        });
        self.conditioned = false;
        match self.last {
            Some(last) if last.sequence() == sequence => return Decision::Repeat(last),
            Some(last) if last.sequence() > sequence => {
                return Decision::Refused(Refusal::Stale {
                    sequence,
                    last: last.sequence(),
                })
            }
            _ => {}
        }
        let input = BedInput {
            setpoint_speed_rad_s: sp.speed_rad_s,
            setpoint_acceleration_rad_s2: sp.acceleration_rad_s2,
            accelerator: p.accelerator,
            brake: p.brake,
            drive: p.drive_mode == DriveMode::Drive,
        };
        before_step(&mut self.bed, begun.as_ref());
        let out = self.bed.step(&input, sp.hold_s);
        let answer = Answer {
            telemetry: out.telemetry.message(
                sequence,
                self.bed.time_s(),
                now.publish_time_ns,
                sp.run_id,
            ),
            measurement: measurement(&self.bed, sequence, sp.run_id, now.publish_time_ns),
        };
        self.last = Some(answer);
        Decision::Step { answer, begun }
    }

    /// Whether step `sp` begins a run (a new plant for it unless preconditioned), belongs to
    /// the run served, or is a later step of a run this bed did not begin.
    fn begin(&mut self, sp: &DynoSetpoint) -> Result<Option<RunBegun>, Refusal> {
        let sequence = sp.header.sequence_number;
        let previous_run = self.run.map(|run| run.id);
        let new_id = previous_run.is_some_and(|id| id != sp.run_id);
        if sequence == 0 && (new_id || self.last.is_some_and(|last| last.sequence() > 0)) {
            if !self.conditioned {
                self.bed = self.fresh_bed();
            }
            self.last = None;
        }
        if sequence == 0 && self.last.is_none() {
            Ok(Some(RunBegun {
                run_id: sp.run_id,
                previous_run,
                plant: if self.conditioned {
                    Plant::Preconditioned
                } else {
                    Plant::Fresh
                },
            }))
        } else if new_id || previous_run.is_none() {
            Err(Refusal::NotBegunHere {
                run_id: sp.run_id,
                sequence,
            })
        } else {
            Ok(None)
        }
    }

    /// The plant in its configured initial state.
    fn fresh_bed(&self) -> Bed {
        let mut bed = Bed::new(&self.config)
            .expect("the configuration is unchanged since it built the first plant");
        bed.set_not_ready(self.not_ready);
        bed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HYBRID: &str = include_str!("../../configs/bed-sim/parallel-hybrid.toml");
    const RUN: u64 = 1_765_000_000_001;
    const OTHER: u64 = 1_765_000_000_002;
    const DT_S: f64 = 0.01;
    const MS: u64 = 1_000_000;

    fn bed() -> LockstepBed {
        LockstepBed::new(&BedConfig::from_toml_str(HYBRID).unwrap(), false).unwrap()
    }

    fn at(ms: u64) -> Now {
        Now {
            monotonic_ns: ms * MS,
            publish_time_ns: ms * MS,
        }
    }

    fn setpoint(run_id: u64, sequence: u64) -> DynoSetpoint {
        DynoSetpoint {
            header: Header::new(sequence, 0),
            test_time_s: sequence as f64 * DT_S,
            speed_rad_s: 2.0 * sequence as f64 * DT_S,
            acceleration_rad_s2: 2.0,
            hold_s: DT_S,
            mode: SetpointMode::Speed,
            run_id,
        }
    }

    fn pedals(run_id: u64, sequence: u64) -> DriverPedals {
        DriverPedals {
            header: Header::new(sequence, 0),
            test_time_s: sequence as f64 * DT_S,
            accelerator: 0.2,
            brake: 0.0,
            drive_mode: DriveMode::Drive,
            run_id,
        }
    }

    /// Pedals then set-point of one step at `ms`; the set-point's decision.
    fn step(bed: &mut LockstepBed, run_id: u64, sequence: u64, ms: u64) -> Decision {
        let p = bed.handle(Input::Pedals(pedals(run_id, sequence)), at(ms), |_, _| {});
        assert!(
            matches!(p, Decision::Held | Decision::Refused(_)),
            "pedals alone: {p:?}"
        );
        bed.handle(
            Input::Setpoint(setpoint(run_id, sequence)),
            at(ms),
            |_, _| {},
        )
    }

    fn answer(decision: &Decision) -> Answer {
        match decision {
            Decision::Step { answer, .. } => *answer,
            other => panic!("not a step: {other:?}"),
        }
    }

    #[test]
    fn the_first_step_0_binds_and_each_step_advances_by_its_hold() {
        let mut bed = bed();
        let first = step(&mut bed, RUN, 0, 0);
        let Decision::Step { answer: a, begun } = first else {
            panic!("{first:?}");
        };
        assert_eq!(
            begun,
            Some(RunBegun {
                run_id: RUN,
                previous_run: None,
                plant: Plant::Fresh
            })
        );
        assert_eq!((a.sequence(), a.measurement.run_id), (0, RUN));
        assert_eq!(a.measurement.bed_time_s, DT_S);
        assert_eq!(a.telemetry.header.sequence_number, 0);
        for k in 1..10 {
            let a = answer(&step(&mut bed, RUN, k, k));
            assert_eq!(a.sequence(), k);
            assert!((a.measurement.bed_time_s - (k + 1) as f64 * DT_S).abs() < 1e-12);
        }
        assert_eq!(bed.run_going_on(9 * MS + RUN_QUIET_NS - 1), Some(RUN));
        assert_eq!(bed.run_going_on(9 * MS + RUN_QUIET_NS), None);
        let c = bed.counters();
        assert_eq!((c.steps, c.runs, c.refused), (10, 1, Refusals::default()));
    }

    #[test]
    fn a_set_point_waits_for_its_pedals_in_either_order() {
        let mut bed = bed();
        let sp = bed.handle(Input::Setpoint(setpoint(RUN, 0)), at(0), |_, _| {});
        assert_eq!(sp, Decision::Held);
        let mut hooked = None;
        let p = bed.handle(Input::Pedals(pedals(RUN, 0)), at(0), |b, begun| {
            hooked = Some((b.time_s(), begun.copied()));
        });
        assert_eq!(answer(&p).sequence(), 0);
        // The hook ran before the step, with the run it begins.
        let (time_s, begun) = hooked.unwrap();
        assert_eq!(time_s, 0.0);
        assert_eq!(begun.map(|b| b.run_id), Some(RUN));
        // Pedals of another step of the run, then a set-point: held until its pedals come.
        assert_eq!(
            bed.handle(Input::Setpoint(setpoint(RUN, 1)), at(1), |_, _| {}),
            Decision::Held
        );
        let p = bed.handle(Input::Pedals(pedals(RUN, 1)), at(1), |_, _| {});
        assert_eq!(answer(&p).sequence(), 1);
    }

    #[test]
    fn a_repeat_is_answered_from_the_cache_without_advancing_the_plant() {
        let mut bed = bed();
        step(&mut bed, RUN, 0, 0);
        let first = answer(&step(&mut bed, RUN, 1, 1));
        let again = step(&mut bed, RUN, 1, 101);
        assert_eq!(again, Decision::Repeat(first));
        assert_eq!(bed.bed().time_s(), 2.0 * DT_S);
        let c = bed.counters();
        assert_eq!((c.steps, c.repeated), (2, 1));
        // The repeat kept the run going.
        assert_eq!(bed.run_going_on(101 * MS + RUN_QUIET_NS - 1), Some(RUN));
    }

    #[test]
    fn an_older_step_or_one_overtaken_by_its_pedals_is_refused() {
        let mut bed = bed();
        for k in 0..3 {
            step(&mut bed, RUN, k, k);
        }
        assert_eq!(
            step(&mut bed, RUN, 1, 3),
            Decision::Refused(Refusal::Stale {
                sequence: 1,
                last: 2
            })
        );
        // The pedals of step 4 came before the set-point of step 3.
        bed.handle(Input::Pedals(pedals(RUN, 4)), at(4), |_, _| {});
        assert_eq!(
            bed.handle(Input::Setpoint(setpoint(RUN, 3)), at(4), |_, _| {}),
            Decision::Refused(Refusal::Superseded {
                sequence: 3,
                pedals_sequence: 4
            })
        );
        assert_eq!(answer(&step(&mut bed, RUN, 4, 5)).sequence(), 4);
        let mut hold_0 = setpoint(RUN, 5);
        hold_0.hold_s = 0.0;
        assert_eq!(
            bed.handle(Input::Setpoint(hold_0), at(6), |_, _| {}),
            Decision::Refused(Refusal::NoHold { sequence: 5 })
        );
        let malformed = Input::Malformed(DecodeError::Truncated { len: 3 });
        assert!(matches!(
            bed.handle(malformed, at(6), |_, _| {}),
            Decision::Refused(Refusal::Malformed(_))
        ));
        let r = bed.counters().refused;
        assert_eq!(
            (r.stale, r.superseded, r.no_hold, r.malformed),
            (1, 1, 1, 1)
        );
        assert_eq!(bed.counters().steps, 4);
        assert_eq!(bed.bed().time_s(), 4.0 * DT_S);
    }

    #[test]
    fn another_run_is_refused_while_one_goes_on_and_begins_after_the_quiet_time() {
        let mut bed = bed();
        for k in 0..5 {
            step(&mut bed, RUN, k, k);
        }
        let refused = Decision::Refused(Refusal::OtherRun {
            run_id: OTHER,
            going_on: RUN,
        });
        // 4 ms was the last step: refused up to 203.999… ms.
        let quiet_ms = RUN_QUIET_NS / MS;
        for ms in [5, 4 + quiet_ms - 1] {
            assert_eq!(
                bed.handle(Input::Pedals(pedals(OTHER, 0)), at(ms), |_, _| {}),
                refused
            );
            assert_eq!(
                bed.handle(Input::Setpoint(setpoint(OTHER, 0)), at(ms), |_, _| {}),
                refused
            );
        }
        assert_eq!(bed.counters().refused.other_run, 4);
        assert_eq!(bed.bed().time_s(), 5.0 * DT_S);
        // Quiet: the other run's step 0 begins it on a fresh plant.
        let begun = step(&mut bed, OTHER, 0, 4 + quiet_ms);
        let Decision::Step { answer: a, begun } = begun else {
            panic!("{begun:?}");
        };
        assert_eq!(
            begun,
            Some(RunBegun {
                run_id: OTHER,
                previous_run: Some(RUN),
                plant: Plant::Fresh
            })
        );
        assert_eq!(
            (a.measurement.bed_time_s, a.measurement.run_id),
            (DT_S, OTHER)
        );
        // The fresh plant answers step 0 as the first run's plant did.
        let mut again = self::bed();
        let first = answer(&step(&mut again, RUN, 0, 0)).measurement;
        assert_eq!(a.measurement.shaft_torque_nm, first.shaft_torque_nm);
        assert_eq!(a.measurement.speed_rad_s, first.speed_rad_s);
        // Now the first run is the other one.
        assert_eq!(
            step(&mut bed, RUN, 5, 4 + quiet_ms + 1),
            Decision::Refused(Refusal::OtherRun {
                run_id: RUN,
                going_on: OTHER
            })
        );
        assert_eq!(bed.counters().runs, 2);
    }

    #[test]
    fn a_later_step_of_a_run_not_begun_here_is_refused() {
        let mut bed = bed();
        // A restarted bed: the daemon's run is at step 40.
        let refused = Decision::Refused(Refusal::NotBegunHere {
            run_id: RUN,
            sequence: 40,
        });
        assert_eq!(step(&mut bed, RUN, 40, 0), refused);
        assert_eq!(step(&mut bed, RUN, 40, 100), refused);
        assert_eq!(bed.bed().time_s(), 0.0);
        assert_eq!(bed.run_going_on(100 * MS), None);
        // After a run of its own, a later step of another run (past the quiet time) is too.
        step(&mut bed, RUN, 0, 200);
        assert_eq!(
            step(&mut bed, OTHER, 7, 200 + RUN_QUIET_NS / MS),
            Decision::Refused(Refusal::NotBegunHere {
                run_id: OTHER,
                sequence: 7
            })
        );
        let c = bed.counters();
        assert_eq!((c.refused.not_begun_here, c.steps, c.runs), (3, 1, 1));
    }

    #[test]
    fn a_step_0_after_later_ones_begins_the_run_again_on_a_fresh_plant() {
        let mut bed = bed();
        for k in 0..3 {
            step(&mut bed, RUN, k, k);
        }
        let Decision::Step { answer: a, begun } = step(&mut bed, RUN, 0, 3) else {
            panic!("no step");
        };
        assert_eq!(begun.map(|b| b.previous_run), Some(Some(RUN)));
        assert_eq!(a.measurement.bed_time_s, DT_S);
        // A repeated step 0 right after it is a repeat, not another run.
        assert_eq!(step(&mut bed, RUN, 0, 4), Decision::Repeat(a));
        assert_eq!(bed.counters().runs, 2);
    }

    #[test]
    fn a_probe_answers_the_present_state_and_the_run_going_on() {
        let mut bed = bed();
        let probe = DynoSetpoint::probe(Header::new(u64::MAX, 0));
        let Decision::Probe(free) = bed.handle(Input::Setpoint(probe), at(0), |_, _| {}) else {
            panic!("no probe answer");
        };
        assert_eq!(
            (free.setpoint_sequence, free.run_id, free.bed_time_s),
            (u64::MAX, 0, 0.0)
        );
        for k in 0..3 {
            step(&mut bed, RUN, k, k);
        }
        let Decision::Probe(busy) = bed.handle(Input::Setpoint(probe), at(3), |_, _| {}) else {
            panic!("no probe answer");
        };
        assert_eq!((busy.run_id, busy.bed_time_s), (RUN, 3.0 * DT_S));
        assert_eq!(busy.shaft_torque_nm, bed.bed().output().shaft_torque_nm);
        assert_eq!(bed.bed().time_s(), 3.0 * DT_S);
        let quiet = 2 + RUN_QUIET_NS / MS;
        let Decision::Probe(over) = bed.handle(Input::Setpoint(probe), at(quiet), |_, _| {}) else {
            panic!("no probe answer");
        };
        assert_eq!((over.run_id, over.bed_time_s), (0, 3.0 * DT_S));
        let c = bed.counters();
        assert_eq!((c.probes, c.steps), (3, 3));
    }

    #[test]
    fn a_run_after_preconditioning_begins_on_the_preconditioned_plant() {
        let mut bed = bed();
        step(&mut bed, RUN, 0, 0);
        let reply = bed.precondition(&PreconditionCommand::Soc {
            target: 0.55,
            power_w: 50_000.0,
        });
        assert!(reply.ok, "{reply:?}");
        let soaked_s = bed.bed().time_s();
        assert!(soaked_s > 10.0, "{soaked_s}");
        let Decision::Step { answer: a, begun } = step(&mut bed, OTHER, 0, 1 + RUN_QUIET_NS / MS)
        else {
            panic!("no step");
        };
        assert_eq!(begun.map(|b| b.plant), Some(Plant::Preconditioned));
        assert!((a.measurement.bed_time_s - (soaked_s + DT_S)).abs() < 1e-9);
        // `status` asks only: the run after this one begins afresh.
        assert!(bed.precondition(&PreconditionCommand::Status).ok);
        let Decision::Step { begun, .. } = step(&mut bed, RUN, 0, 2 + 2 * RUN_QUIET_NS / MS) else {
            panic!("no step");
        };
        assert_eq!(begun.map(|b| b.plant), Some(Plant::Fresh));
        assert_eq!(bed.bed().time_s(), DT_S);
    }
}

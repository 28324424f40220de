//! ptbd-core: the pure core of the gtr No. 4 Annex 10 powertrain-method test-bed controller.
//!
//! Everything here is deterministic: inputs and time as data in, outputs out. The crate opens
//! no file, socket or thread, reads no clock and no environment; its `clippy.toml` makes any
//! such call a CI failure, and its dependencies (see `cargo tree -p ptbd-core`) are pure too.
//! The same code runs lock-step in virtual time, in process, in real time against a dyno, in
//! the test harness on a mock clock, and in `ptbd replay`.
//!
//! - [`vehicle`]: the generic vehicle from the rated power (eq. 1-6), road load (eq. 7).
//! - [`schedule`]: target speed and gradient; the official table (eq. 9), plain traces, the
//!   Minicycle method (report ch. 5.2).
//! - [`reference`]: the reference WHTC power; [`cycle_work`]: work of a schedule (eq. 7-8).
//! - [`chassis`]: final drive, brake blending, the energy-exact integrator, the set-point.
//! - [`driver`]: look-ahead, PID and replay drivers; pedal activity.
//! - [`evaluation`]: wheel-hub work, system work (eq. 10), tolerance envelope, regression.
//! - [`comparison`]: component work and regressions against a reference run (Table 9.1).
//! - [`family`]: proof of hybrid family membership, the normalised engine torque of a member
//!   against its parent's (report ch. 8) with the gtr No. 4 regression tolerances.
//! - [`controller`]: one control step; [`ideal`]: an ideal powertrain for tests.
//! - [`realtime`]: the real-time loop's policies as a tick state machine (deadline
//!   bookkeeping, zero-order hold, fresh-data filter, watchdog, safe-stop ramp, round-trip
//!   matching, loop statistics), driven by a thin shell in `ptbd`.
//! - [`rated_power`]: the rated power of the hybrid system (report ch. 7): the nine tests of
//!   Table 7.1, eq. 12-14, the iteration.
//! - [`fault`]: every fault and warning as a type with a stable code, reported as an `Alert`.
//! - [`service`]: the run state machine of `ptbd serve` (IDLE … FAULTED), every command
//!   allowed or refused with its rule.
//! - [`outcome`]: the run's outcome decided once: the verdict (valid, the ordered invalid
//!   reasons), the cause of the end, what a clock admits.
//! - [`sequence`]: the cold/soak/hot test sequence, its weighting, the charge balance and the
//!   initial-SOC adjustment; [`pretest`]: the pre-test checks of a certification run.
//! - [`units`]: km/h and rpm conversions for the edges.

#![warn(missing_docs)]

pub mod chassis;
pub mod comparison;
pub mod controller;
pub mod cycle_work;
pub mod driver;
pub mod evaluation;
pub mod family;
pub mod fault;
pub mod ideal;
mod invalid;
pub mod outcome;
pub mod pretest;
pub mod rated_power;
pub mod realtime;
pub mod reference;
pub mod schedule;
pub mod sequence;
pub mod service;
pub mod units;
pub mod vehicle;

pub use invalid::Invalid;

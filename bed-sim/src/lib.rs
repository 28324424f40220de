//! `bed-sim`: a simulated powertrain test bed for the powertrain method of
//! UNECE gtr No. 4 Annex 10 — a dynamometer under speed control, an elastic
//! shaft with a load cell, and a simulated conventional, P2 parallel-hybrid
//! or serial-hybrid powertrain behind it (component models after report
//! 2.3; preconditioning commands for the procedures: [`Bed::precondition`]).
//!
//! The library is a pure, deterministic, sans-I/O plant: no clock, threads,
//! sockets or files (its `clippy.toml` rejects them, and it does not depend on Zenoh; the
//! Zenoh servers and the `bed-sim` binary are the crate `bed-sim-node`). The caller reads the configuration text
//! ([`BedConfig::from_toml_str`]), builds a [`Bed`] and calls
//! [`Bed::step`] at its loop rate; the bed steps the powertrain at
//! `powertrain_rate_hz` (1 kHz by default, at `physics_rate_hz` = 10 kHz
//! while its clutch slips or it shifts) and advances the shaft, dyno and load
//! cell by their exact discretisation (`physics = "exact"`), or integrates
//! everything at `physics_rate_hz` (`physics = "reference"`). The same inputs
//! and seed give bit-identical outputs.
//!
//! [`realtime`] is the real-time bed's policy as a tick state machine ([`realtime::BedLoop`]):
//! set-point timeout, daemon token loss, safe-stop ramp and resume, with time as an input.
//!
//! [`lockstep`] is the lock-step bed's policy as a state machine ([`lockstep::LockstepBed`]):
//! one step per set-point by its `hold_s`, run binding (a run begins at step 0, another run
//! refused while one goes on, no resume), repeats from a cache, probes, with time as an input.
//!
//! [`fault`] is fault injection as data: the `[faults]` table and the run-time JSON, validated,
//! and the injector that changes measurements and the plant in a fault's window of bed time.
//!
//! Units are SI and carried in the names (`torque_nm`, `speed_rad_s`,
//! `time_s`); rpm appears only in configuration fields named `*_rpm`.
//!
//! The powertrain's "output" is the gearbox output shaft: the caller's
//! vehicle model applies the final drive and the wheels.

#![warn(missing_docs)]

mod bed;
pub mod config;
mod dyno;
pub mod fault;
mod linear;
mod load_cell;
pub mod lockstep;
mod noise;
pub mod powertrain;
pub mod procedure;
pub mod realtime;
mod shaft;
mod telemetry;
mod units;

pub use bed::{Bed, BedInput, BedOutput};
pub use config::{BedConfig, ConfigError};
pub use powertrain::{
    Conditions, Powertrain, PowertrainCommand, PowertrainState, PreconditionCommand,
    PreconditionError, PreconditionStatus,
};
pub use telemetry::Telemetry;

//! bed-sim on Zenoh: the servers around the pure plant of the `bed-sim` crate.
//!
//! - [`lockstep`]: the lock-step server (virtual time: one step per set-point, by its
//!   `hold_s`), deterministic.
//! - [`realtime`]: the real-time bed on its own clock, a thin shell around
//!   [`bed_sim::realtime::BedLoop`].
//! - [`spawn`]: either server on a thread of its own, for demos, benches and tests.
//!
//! The binary `bed-sim` runs one of them as a process.

#![warn(missing_docs)]

pub mod lockstep;
mod outputs;
pub mod realtime;
pub mod spawn;

//! bed-sim on Zenoh: the servers around the pure plant of the `bed-sim` crate.
//!
//! - [`lockstep`]: the lock-step server (virtual time: one step per set-point, by its
//!   `hold_s`), deterministic.
//! - [`realtime`]: the real-time bed on its own clock, a thin shell around
//!   [`bed_sim::realtime::BedLoop`].
//! - [`faults`]: fault injection at the edges (the `[faults]` table and the run-time key
//!   `ptb/v1/<bed>/sim/fault`), applied by both servers.
//! - `precondition`: the preconditioning queryable `ptb/v1/<bed>/precondition` of both
//!   servers (lock-step: carried out in bed time before the reply; real time: handed to the loop).
//! - [`spawn`]: either server on a thread of its own, for demos, benches and tests.
//! - [`error`]: why a server did not serve ([`ServeError`]).
//!
//! The binary `bed-sim` runs one of them as a process.

#![warn(missing_docs)]

pub mod error;
pub mod faults;
pub mod lockstep;
mod outputs;
mod precondition;
pub mod realtime;
pub mod spawn;

pub use error::ServeError;

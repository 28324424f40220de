//! ptbd-rt: what a real-time loop thread needs around a pure tick state machine, shared by the
//! ptbd daemon and the bed simulator.
//!
//! - [`clock`]: [`monotonic_ns`] (`CLOCK_MONOTONIC`), the shells' time (the pure state
//!   machines take time as data; the test harness has its own mock clock).
//! - [`timer`]: [`PeriodTimer`], absolute deadlines (`start + k·period`) with
//!   `clock_nanosleep(TIMER_ABSTIME)` and a short spin, so a late tick never shifts the next.
//! - [`thread`]: best-effort real-time setup of the calling thread (SCHED_FIFO, pinning,
//!   locked memory, minimal timer slack), reporting what the OS refused.
//! - [`seqlock`]: the newest value of a message from network callbacks to the loop thread,
//!   lock-free for both: writers never wait for the reader, the reader never waits at all.
//! - [`hand_off`]: jobs of several threads serialised without any of them waiting.
//!
//! The protocol's control messages (measurement, set-point, pedals) with their receive time
//! implement [`Words`], so a [`Newest`] carries them.

#![warn(missing_docs)]

pub mod clock;
pub mod hand_off;
pub mod seqlock;
pub mod thread;
pub mod timer;
mod words;

pub use clock::monotonic_ns;
pub use hand_off::{HandOff, Turn};
pub use seqlock::{Newest, Read, Words};
pub use thread::{setup_current_thread, RtError, RtSetup};
pub use timer::{PeriodTimer, Tick};

//! Edge: what asks a run to stop, shared lock-free between the threads that ask (a signal
//! handler, the service's thread, the service's E-stop and gateway watchers) and the loop that
//! reads it at every tick. The loop's core ([`ptbd_core::realtime::LoopCore`]) decides what
//! each request does (docs/safety.md, "Stop categories"); this only carries the requests.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use ptbd_core::realtime::StopRequest;

/// The stop requests of one run.
#[derive(Debug, Default)]
pub struct StopFlags {
    /// `stop`, SIGINT/SIGTERM (the flag signal-hook sets, for a run of the CLI).
    stop: Arc<AtomicBool>,
    abort: AtomicBool,
    estop: AtomicBool,
    gateway_lost: AtomicBool,
}

impl StopFlags {
    /// Requests whose `stop` is `signal` (the flag SIGINT/SIGTERM set).
    pub fn with_signal(signal: Arc<AtomicBool>) -> Self {
        Self {
            stop: signal,
            ..Self::default()
        }
    }

    /// The operator's `stop` (category 2).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// The operator's `abort` (category 1 at the E-stop's deceleration).
    pub fn abort(&self) {
        self.abort.store(true, Ordering::Relaxed);
    }

    /// A software E-stop.
    pub fn estop(&self) {
        self.estop.store(true, Ordering::Relaxed);
    }

    /// The required safety gateway's token disappeared (an E-stop).
    pub fn gateway_lost(&self) {
        self.gateway_lost.store(true, Ordering::Relaxed);
    }

    /// What the operator (or a signal) asks for now; an `abort` outranks a `stop`.
    pub fn request(&self) -> StopRequest {
        if self.abort.load(Ordering::Relaxed) {
            StopRequest::Abort
        } else if self.stop.load(Ordering::Relaxed) {
            StopRequest::Stop
        } else {
            StopRequest::None
        }
    }

    /// Whether an E-stop was asked for.
    pub fn estop_requested(&self) -> bool {
        self.estop.load(Ordering::Relaxed)
    }

    /// Whether the gateway was lost.
    pub fn gateway_is_lost(&self) -> bool {
        self.gateway_lost.load(Ordering::Relaxed)
    }

    /// Asks for everything `other` asks for (a run inside a procedure follows the
    /// procedure's requests).
    pub fn follow(&self, other: &StopFlags) {
        match other.request() {
            StopRequest::None => {}
            StopRequest::Stop => self.stop(),
            StopRequest::Abort => self.abort(),
        }
        if other.estop_requested() {
            self.estop();
        }
        if other.gateway_is_lost() {
            self.gateway_lost();
        }
    }

    /// Whether anything asks the run to stop (between the cycles of a test: no next one).
    pub fn any(&self) -> bool {
        self.request() != StopRequest::None || self.estop_requested() || self.gateway_is_lost()
    }
}

//! Time as a dependency. The shells read [`MonotonicClock`]; tests, the harness and replay use
//! [`MockClock`], which only its [`MockHandle`] moves (as copper-rs's `RobotClock::mock()`), so
//! a test decides exactly when every event happens.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// A source of monotonic time in ns. Only differences between two readings mean anything.
pub trait Clock: Send + Sync {
    /// Now, ns.
    fn now_ns(&self) -> u64;
}

/// Nanoseconds on the OS's monotonic clock (`CLOCK_MONOTONIC`).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The OS's monotonic clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// A clock that stands still until its [`MockHandle`] moves it. Clones share the time.
#[derive(Debug, Clone)]
pub struct MockClock(Arc<AtomicU64>);

/// The only thing that moves a [`MockClock`].
#[derive(Debug)]
pub struct MockHandle(Arc<AtomicU64>);

impl MockClock {
    /// A mock clock at `start_ns` and the handle that moves it.
    pub fn new(start_ns: u64) -> (MockClock, MockHandle) {
        let ns = Arc::new(AtomicU64::new(start_ns));
        (MockClock(Arc::clone(&ns)), MockHandle(ns))
    }
}

impl Clock for MockClock {
    fn now_ns(&self) -> u64 {
        self.0.load(Ordering::SeqCst)
    }
}

impl MockHandle {
    /// Moves the clock forward by `ns`.
    pub fn advance_ns(&self, ns: u64) {
        self.0.fetch_add(ns, Ordering::SeqCst);
    }

    /// Sets the clock to `ns`; time never goes back, so an earlier value is ignored.
    pub fn set_ns(&self, ns: u64) {
        self.0.fetch_max(ns, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_handle_moves_a_mock_clock_and_never_back() {
        let (clock, handle) = MockClock::new(1_000);
        let copy = clock.clone();
        assert_eq!(clock.now_ns(), 1_000);
        handle.advance_ns(500);
        assert_eq!((clock.now_ns(), copy.now_ns()), (1_500, 1_500));
        handle.set_ns(1_200);
        assert_eq!(clock.now_ns(), 1_500, "never back");
        handle.set_ns(9_000);
        assert_eq!(copy.now_ns(), 9_000);
    }

    #[test]
    fn the_monotonic_clock_never_goes_back() {
        let c = MonotonicClock;
        let mut last = c.now_ns();
        for _ in 0..10_000 {
            let now = c.now_ns();
            assert!(now >= last);
            last = now;
        }
    }
}

//! The harness's clock: a mock that stands still until its [`MockHandle`] moves it (as
//! copper-rs's `RobotClock::mock()`), so a test decides exactly when every event happens. The
//! shells read the OS's monotonic clock (`ptbd_rt::monotonic_ns`); the pure state machines
//! take time as data.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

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

    /// Now, ns.
    pub fn now_ns(&self) -> u64 {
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
}

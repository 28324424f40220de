//! A periodic timer with absolute deadlines on the monotonic clock: it sleeps with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` until shortly before the deadline and spins
//! the rest. Deadlines are `start + k·period`, so a late tick never shifts the ones after it,
//! and there is no drift over any run length. A tick whose deadline has passed returns at once
//! (the caller decides what a late tick does: see the tick state machines' catch-up policies).

use std::time::Duration;

use crate::clock::monotonic_ns;

fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME. An
    // interrupted sleep (EINTR) just returns early; the caller spins to the deadline.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// A periodic timer with absolute deadlines.
#[derive(Debug, Clone)]
pub struct PeriodTimer {
    start_ns: u64,
    period_ns: u64,
    spin_ns: u64,
    next: u64,
}

/// When one period began, relative to its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Period number, from 0.
    pub index: u64,
    /// The deadline, monotonic ns.
    pub deadline_ns: u64,
    /// When the wait returned, monotonic ns (>= the deadline).
    pub woke_ns: u64,
}

impl Tick {
    /// Lateness of the wake-up, ns.
    pub fn jitter_ns(&self) -> u64 {
        self.woke_ns - self.deadline_ns
    }
}

impl PeriodTimer {
    /// A timer whose first deadline is now; `spin` is the busy-wait before each deadline.
    pub fn new(period: Duration, spin: Duration) -> Self {
        Self {
            start_ns: monotonic_ns(),
            period_ns: period.as_nanos() as u64,
            spin_ns: spin.as_nanos() as u64,
            next: 0,
        }
    }

    /// Start of period 0, monotonic ns.
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// Waits for the next deadline (returns at once when it has passed) and returns the tick.
    pub fn wait(&mut self) -> Tick {
        let index = self.next;
        self.next += 1;
        let deadline_ns = self.start_ns + index * self.period_ns;
        let now = monotonic_ns();
        if now + self.spin_ns < deadline_ns {
            sleep_until_ns(deadline_ns - self.spin_ns);
        }
        let mut woke_ns = monotonic_ns();
        while woke_ns < deadline_ns {
            std::hint::spin_loop();
            woke_ns = monotonic_ns();
        }
        Tick {
            index,
            deadline_ns,
            woke_ns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_are_absolute_and_never_early() {
        let mut t = PeriodTimer::new(Duration::from_micros(500), Duration::from_micros(50));
        let ticks: Vec<Tick> = (0..200).map(|_| t.wait()).collect();
        for (k, tick) in ticks.iter().enumerate() {
            assert_eq!(tick.index, k as u64);
            assert_eq!(tick.deadline_ns, t.start_ns() + k as u64 * 500_000);
            assert!(tick.woke_ns >= tick.deadline_ns);
        }
    }
}

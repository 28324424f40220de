//! [`HandOff`]: jobs of several threads serialised without any of them waiting (a thread that
//! finds another one busy leaves its job to it).

use std::sync::atomic::{AtomicBool, Ordering};

/// Whose job [`HandOff`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Turn {
    /// The calling thread's own job ([`HandOff::try_run`]).
    Own,
    /// A job another thread left with [`HandOff::request`].
    Request,
}

/// Serialises the jobs of several threads without any of them waiting for another: the
/// thread that holds the hand-off runs its own job and then every job requested meanwhile;
/// a thread that finds it held leaves its request there and returns at once.
///
/// Requests coalesce: requests left while one is pending are served by one run of the job,
/// after all of them were made (so a job that reads the newest state serves them all).
#[derive(Debug, Default)]
pub struct HandOff {
    busy: AtomicBool,
    requested: AtomicBool,
}

impl HandOff {
    /// Runs `job(Turn::Own)` unless another thread holds the hand-off (then returns at once
    /// without running it); the holder then runs `job(Turn::Request)` for the requests left
    /// meanwhile (once per coalesced batch) before letting go.
    pub fn try_run(&self, mut job: impl FnMut(Turn)) {
        self.hold(true, &mut job);
    }

    /// Has `job(Turn::Request)` run after this call: by this thread now, or, when another
    /// thread holds the hand-off, by that thread before it lets go (this one returns at once).
    pub fn request(&self, mut job: impl FnMut(Turn)) {
        self.requested.store(true, Ordering::SeqCst);
        self.hold(false, &mut job);
    }

    /// Takes the hand-off (or returns), runs the own job if `own`, serves the requests, and
    /// lets go.
    fn hold(&self, own: bool, job: &mut impl FnMut(Turn)) {
        if self.busy.swap(true, Ordering::SeqCst) {
            return;
        }
        if own {
            job(Turn::Own);
        }
        loop {
            while self.requested.swap(false, Ordering::SeqCst) {
                job(Turn::Request);
            }
            self.busy.store(false, Ordering::SeqCst);
            // A request left after the last swap but before letting go found the hand-off
            // held: serve it, unless another thread has taken the hand-off (and so serves it).
            if !self.requested.load(Ordering::SeqCst) || self.busy.swap(true, Ordering::SeqCst) {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    #[test]
    fn a_hand_off_serves_the_newest_request_and_never_runs_two_jobs_at_once() {
        let hand_off = HandOff::default();
        let (running, newest, served) =
            (AtomicBool::new(false), AtomicU64::new(0), AtomicU64::new(0));
        let job = |_: Turn| {
            assert!(!running.swap(true, Ordering::SeqCst), "two jobs at once");
            served.fetch_max(newest.load(Ordering::SeqCst), Ordering::SeqCst);
            running.store(false, Ordering::SeqCst);
        };
        std::thread::scope(|s| {
            for t in 0..3u64 {
                let (hand_off, newest) = (&hand_off, &newest);
                s.spawn(move || {
                    for k in 0..20_000u64 {
                        if t == 0 {
                            hand_off.try_run(job);
                        } else {
                            newest.fetch_max(k * 2 + t, Ordering::SeqCst);
                            hand_off.request(job);
                        }
                    }
                });
            }
        });
        // Every request is served after it was made, so the newest value was seen.
        assert_eq!(served.load(Ordering::SeqCst), newest.load(Ordering::SeqCst));
    }
}

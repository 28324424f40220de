//! Real-time thread utilities shared by the daemon's control loop and the bed's: an
//! absolute-deadline period timer on the monotonic clock, and best-effort real-time setup
//! (SCHED_FIFO, CPU pinning, locked memory, minimal timer slack) that reports what the OS
//! allowed and falls back cleanly where it does not.
//!
//! The timer sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` until shortly before
//! the deadline and spins the rest: deadlines are absolute (`start + k·period`), so a late step
//! never shifts the ones after it, and there is no drift over any run length.
//!
//! Two lock-free hand-overs between a loop thread and the network's callbacks: a [`seqlock`]
//! (the loop writes a few words without ever waiting; a reader gets all of them from one
//! write) and a [`HandOff`] (jobs of two threads serialised without either waiting: a thread
//! that finds the other one busy leaves its job to it).

use std::sync::atomic::{fence, AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Nanoseconds on the monotonic clock.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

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

/// What real-time setup the OS granted this thread.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtSetup {
    /// SCHED_FIFO at the requested priority.
    pub fifo: Result<i32, String>,
    /// Pinned to this CPU.
    pub pinned: Option<Result<usize, String>>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub memory_locked: Result<(), String>,
}

impl std::fmt::Display for RtSetup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.fifo {
            Ok(p) => write!(f, "SCHED_FIFO priority {p}")?,
            Err(e) => write!(f, "normal scheduling (SCHED_FIFO refused: {e})")?,
        }
        match &self.pinned {
            Some(Ok(cpu)) => write!(f, ", pinned to CPU {cpu}")?,
            Some(Err(e)) => write!(f, ", not pinned ({e})")?,
            None => write!(f, ", not pinned")?,
        }
        match &self.memory_locked {
            Ok(()) => write!(f, ", memory locked"),
            Err(e) => write!(f, ", memory not locked ({e})"),
        }
    }
}

fn errno() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Asks for real-time scheduling of the calling thread (priority 1-99, or none with 0), an
/// optional CPU, locked memory and 1 ns timer slack; whatever is refused is reported, never
/// fatal.
pub fn setup_current_thread(priority: i32, cpu: Option<usize>) -> RtSetup {
    // SAFETY: plain syscalls on the calling thread with valid arguments.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    let fifo = if priority <= 0 {
        Err("not requested".to_owned())
    } else {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: valid sched_param; 0 = the calling thread.
        match unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } {
            0 => Ok(priority),
            _ => Err(errno()),
        }
    };
    let pinned = cpu.map(|cpu| {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET stays within it for cpu < CPU_SETSIZE.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu >= libc::CPU_SETSIZE as usize {
                return Err(format!("CPU {cpu} out of range"));
            }
            libc::CPU_SET(cpu, &mut set);
            match libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) {
                0 => Ok(cpu),
                _ => Err(errno()),
            }
        }
    });
    // SAFETY: mlockall takes flags only.
    let memory_locked = match unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } {
        0 => Ok(()),
        _ => Err(errno()),
    };
    RtSetup {
        fifo,
        pinned,
        memory_locked,
    }
}

/// The words of a [`seqlock`] and its stamp (odd while a write is in progress).
struct SeqWords<const N: usize> {
    stamp: AtomicU64,
    words: [AtomicU64; N],
}

/// The writing end of a [`seqlock`]; there is exactly one, and it never waits.
pub struct SeqWriter<const N: usize>(Arc<SeqWords<N>>);

/// The reading end of a [`seqlock`].
pub struct SeqReader<const N: usize>(Arc<SeqWords<N>>);

/// A single-writer sequence lock holding `initial`: [`SeqWriter::write`] stores `N` words
/// without ever waiting; [`SeqReader::read`] returns the `N` words of one write, retrying only
/// while a write (`N` stores) is in progress. Every access is atomic, so a read that overlaps
/// a write is retried, never a data race.
pub fn seqlock<const N: usize>(initial: [u64; N]) -> (SeqWriter<N>, SeqReader<N>) {
    let words = Arc::new(SeqWords {
        stamp: AtomicU64::new(0),
        words: initial.map(AtomicU64::new),
    });
    (SeqWriter(Arc::clone(&words)), SeqReader(words))
}

impl<const N: usize> SeqWriter<N> {
    /// Replaces the words; wait-free.
    pub fn write(&mut self, words: [u64; N]) {
        let s = &self.0;
        // The only writer: nobody else changes the stamp.
        let stamp = s.stamp.load(Ordering::Relaxed);
        s.stamp.store(stamp.wrapping_add(1), Ordering::Relaxed);
        // A reader that sees any of the new words sees the odd stamp after its acquire fence.
        fence(Ordering::Release);
        for (cell, w) in s.words.iter().zip(words) {
            cell.store(w, Ordering::Relaxed);
        }
        s.stamp.store(stamp.wrapping_add(2), Ordering::Release);
    }
}

impl<const N: usize> SeqReader<N> {
    /// The words of the newest completed write.
    pub fn read(&self) -> [u64; N] {
        let s = &self.0;
        loop {
            let before = s.stamp.load(Ordering::Acquire);
            if before % 2 == 0 {
                let words = std::array::from_fn(|i| s.words[i].load(Ordering::Relaxed));
                fence(Ordering::Acquire);
                if s.stamp.load(Ordering::Relaxed) == before {
                    return words;
                }
            }
            std::hint::spin_loop();
        }
    }
}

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

    #[test]
    fn a_seqlock_read_never_mixes_two_writes() {
        let (mut writer, reader) = seqlock([0u64; 4]);
        let done = AtomicBool::new(false);
        std::thread::scope(|s| {
            s.spawn(|| {
                for k in 1..=200_000u64 {
                    writer.write([k, k, k, k]);
                }
                done.store(true, Ordering::SeqCst);
            });
            let mut last = 0;
            while !done.load(Ordering::SeqCst) {
                let w = reader.read();
                assert!(w.iter().all(|&x| x == w[0]), "{w:?}");
                assert!(w[0] >= last, "went back from {last} to {}", w[0]);
                last = w[0];
            }
        });
        assert_eq!(reader.read(), [200_000; 4]);
    }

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

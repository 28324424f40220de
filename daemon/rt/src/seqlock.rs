//! [`Newest`]: the newest value of something, handed from network callbacks to a loop thread.
//!
//! It is a sequence lock over `N` atomic words. A writer takes its turn by moving the stamp
//! from even to odd (a compare-and-swap that only another *writer* can make it retry), stores
//! the words, and makes the stamp even again; it never waits for a reader. A reader copies the
//! words between two loads of the stamp and keeps the copy only when the stamp was even and
//! unchanged; it retries a bounded number of times and then reports [`Read::Busy`] instead of
//! waiting, so the loop thread never waits for anybody — not even for a writer that the OS
//! preempted in the middle of its few stores. Every access is atomic: a read that overlaps a
//! write is discarded, never a data race.
//!
//! (crossbeam's `AtomicCell` of a value wider than a word falls back to a global lock; this
//! does not.)

use std::marker::PhantomData;
use std::sync::atomic::{fence, AtomicU64, Ordering};

/// A value that travels as `N` words (the caller defines the layout; `f64` as its bits).
pub trait Words<const N: usize>: Copy {
    /// The value as words.
    fn to_words(&self) -> [u64; N];
    /// The value from its words.
    fn from_words(words: [u64; N]) -> Self;
}

impl<const N: usize> Words<N> for [u64; N] {
    fn to_words(&self) -> [u64; N] {
        *self
    }

    fn from_words(words: [u64; N]) -> Self {
        words
    }
}

/// What a [`Newest::load`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Read<T> {
    /// Nothing was ever stored.
    Empty,
    /// The newest value completely stored.
    Value(T),
    /// A write was in progress at every try; the caller keeps what it had.
    Busy,
}

impl<T> Read<T> {
    /// The value, if the read got one.
    pub fn value(self) -> Option<T> {
        match self {
            Read::Value(v) => Some(v),
            Read::Empty | Read::Busy => None,
        }
    }
}

/// Tries of a read before it reports [`Read::Busy`]; a write is a handful of stores, so a read
/// that overlaps one succeeds at the next try unless the writer was preempted.
const READ_TRIES: usize = 64;

/// The newest `T`, stored by any thread and read by any thread without locks.
#[derive(Debug)]
pub struct Newest<T, const N: usize> {
    /// Even: stable (0 = never written); odd: a write is in progress.
    stamp: AtomicU64,
    words: [AtomicU64; N],
    _value: PhantomData<fn() -> T>,
}

impl<T: Words<N>, const N: usize> Default for Newest<T, N> {
    fn default() -> Self {
        Self {
            stamp: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
            _value: PhantomData,
        }
    }
}

impl<T: Words<N>, const N: usize> Newest<T, N> {
    /// Replaces the value. Waits only while another writer is storing (its `N` stores).
    pub fn store(&self, value: T) {
        let mut stamp = self.stamp.load(Ordering::Relaxed);
        loop {
            if stamp % 2 == 1 {
                std::hint::spin_loop();
                stamp = self.stamp.load(Ordering::Relaxed);
                continue;
            }
            // Acquire: this writer's stores come after the previous writer's.
            match self.stamp.compare_exchange_weak(
                stamp,
                stamp + 1,
                Ordering::Acquire,
                Ordering::Relaxed,
            ) {
                Ok(_) => break,
                Err(now) => stamp = now,
            }
        }
        // A reader that sees any of the new words sees the odd stamp after its acquire fence.
        fence(Ordering::Release);
        for (cell, w) in self.words.iter().zip(value.to_words()) {
            cell.store(w, Ordering::Relaxed);
        }
        self.stamp.store(stamp + 2, Ordering::Release);
    }

    /// The newest value completely stored; never waits (see [`Read::Busy`]).
    pub fn load(&self) -> Read<T> {
        for _ in 0..READ_TRIES {
            let before = self.stamp.load(Ordering::Acquire);
            if before == 0 {
                return Read::Empty;
            }
            if before % 2 == 0 {
                let words = std::array::from_fn(|i| self.words[i].load(Ordering::Relaxed));
                fence(Ordering::Acquire);
                if self.stamp.load(Ordering::Relaxed) == before {
                    return Read::Value(T::from_words(words));
                }
            }
            std::hint::spin_loop();
        }
        Read::Busy
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;

    #[test]
    fn a_read_never_mixes_two_writes_of_two_writers() {
        let cell = Newest::<[u64; 4], 4>::default();
        assert_eq!(cell.load(), Read::Empty);
        let done = AtomicBool::new(false);
        let (mut values, mut busy) = (0u64, 0u64);
        std::thread::scope(|s| {
            let writers: Vec<_> = (0..2u64)
                .map(|w| {
                    let cell = &cell;
                    s.spawn(move || {
                        for k in 1..=100_000u64 {
                            let v = k * 2 + w;
                            cell.store([v, v, v, v]);
                        }
                    })
                })
                .collect();
            s.spawn(|| {
                for w in writers {
                    w.join().unwrap();
                }
                done.store(true, Ordering::SeqCst);
            });
            // Until the writers are done, and at least one value was read (on a loaded
            // machine the writers may finish before this thread runs).
            while !done.load(Ordering::SeqCst) || values == 0 {
                match cell.load() {
                    Read::Value(w) => {
                        assert!(w.iter().all(|&x| x == w[0]), "{w:?}");
                        values += 1;
                    }
                    Read::Busy => busy += 1,
                    Read::Empty => {}
                }
            }
        });
        println!("{values} values read, {busy} busy reads");
        assert_eq!(cell.stamp.load(Ordering::SeqCst), 400_000, "200 000 stores");
        let last = cell.load().value().unwrap()[0];
        assert!(last == 200_000 || last == 200_001, "{last}");
    }

    #[test]
    fn a_reader_does_not_wait_for_a_writer_stuck_in_the_middle() {
        let cell = Newest::<[u64; 2], 2>::default();
        cell.store([7, 7]);
        // A writer preempted after taking its turn: the stamp stays odd.
        cell.stamp.fetch_add(1, Ordering::SeqCst);
        assert_eq!(cell.load(), Read::Busy);
        cell.stamp.fetch_add(1, Ordering::SeqCst);
        assert_eq!(cell.load(), Read::Value([7, 7]));
    }
}

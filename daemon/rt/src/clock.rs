//! The OS's monotonic clock, which the real-time shells read ([`crate::PeriodTimer`], the loop
//! statistics). The pure tick state machines take time as data, so their tests need no clock
//! trait: the integration harness moves its own mock clock (`ptbd_integration::clock`).

/// Nanoseconds on the OS's monotonic clock (`CLOCK_MONOTONIC`). Only differences between two
/// readings mean anything.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_monotonic_clock_never_goes_back() {
        let mut last = monotonic_ns();
        for _ in 0..10_000 {
            let now = monotonic_ns();
            assert!(now >= last);
            last = now;
        }
    }
}

//! Best-effort real-time setup of the calling thread: SCHED_FIFO, CPU pinning, locked memory
//! and 1 ns timer slack, each reported as granted or refused, never fatal.

/// What real-time setup the OS granted this thread.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtSetup {
    /// SCHED_FIFO at the requested priority.
    pub fifo: Result<i32, RtError>,
    /// Pinned to this CPU.
    pub pinned: Option<Result<usize, RtError>>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub memory_locked: Result<(), RtError>,
}

/// Why a part of the real-time setup was not granted; the message is the OS's (as
/// [`std::io::Error`] prints its errno) or names the refusal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RtError {
    /// SCHED_FIFO was not asked for (priority 0 or less).
    #[error("not requested")]
    FifoNotRequested,
    /// `sched_setscheduler` refused SCHED_FIFO (no privilege, a priority outside 1-99).
    #[error("{}", os_error(*errno))]
    FifoRefused {
        /// The errno of `sched_setscheduler`.
        errno: i32,
    },
    /// The CPU is beyond what a `cpu_set_t` holds (`CPU_SETSIZE`).
    #[error("CPU {cpu} out of range")]
    CpuOutOfRange {
        /// The CPU asked for.
        cpu: usize,
    },
    /// `sched_setaffinity` refused the CPU (not online, not allowed to this process).
    #[error("{}", os_error(*errno))]
    AffinityRefused {
        /// The errno of `sched_setaffinity`.
        errno: i32,
    },
    /// `mlockall` refused to lock the memory (no privilege, `RLIMIT_MEMLOCK`).
    #[error("{}", os_error(*errno))]
    MlockallRefused {
        /// The errno of `mlockall`.
        errno: i32,
    },
}

/// How [`std::io::Error`] prints `errno` (e.g. `Operation not permitted (os error 1)`).
fn os_error(errno: i32) -> std::io::Error {
    std::io::Error::from_raw_os_error(errno)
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

/// The calling thread's errno after a failed syscall.
fn errno() -> i32 {
    std::io::Error::last_os_error()
        .raw_os_error()
        .unwrap_or_default()
}

/// Asks for real-time scheduling of the calling thread (priority 1-99, or none with 0), an
/// optional CPU, locked memory and 1 ns timer slack; whatever is refused is reported, never
/// fatal.
pub fn setup_current_thread(priority: i32, cpu: Option<usize>) -> RtSetup {
    // SAFETY: plain syscalls on the calling thread with valid arguments.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    let fifo = if priority <= 0 {
        Err(RtError::FifoNotRequested)
    } else {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: valid sched_param; 0 = the calling thread.
        match unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } {
            0 => Ok(priority),
            _ => Err(RtError::FifoRefused { errno: errno() }),
        }
    };
    let pinned = cpu.map(|cpu| {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET stays within it for cpu < CPU_SETSIZE.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu >= libc::CPU_SETSIZE as usize {
                return Err(RtError::CpuOutOfRange { cpu });
            }
            libc::CPU_SET(cpu, &mut set);
            match libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) {
                0 => Ok(cpu),
                _ => Err(RtError::AffinityRefused { errno: errno() }),
            }
        }
    });
    // SAFETY: mlockall takes flags only.
    let memory_locked = match unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } {
        0 => Ok(()),
        _ => Err(RtError::MlockallRefused { errno: errno() }),
    };
    RtSetup {
        fifo,
        pinned,
        memory_locked,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Set up on a thread of its own, so the test's thread keeps its scheduling.
    fn setup_on_a_thread(priority: i32, cpu: Option<usize>) -> RtSetup {
        std::thread::spawn(move || setup_current_thread(priority, cpu))
            .join()
            .unwrap()
    }

    /// A priority outside SCHED_FIFO's 1-99 and a CPU that is not on the machine are refused by
    /// the OS (also to root), each reported by its variant with the OS's text.
    #[test]
    fn what_the_os_refuses_is_reported_by_variant_with_its_text() {
        let last_cpu = libc::CPU_SETSIZE as usize - 1;
        let setup = setup_on_a_thread(100, Some(last_cpu));
        assert!(matches!(
            setup.fifo,
            Err(RtError::FifoRefused {
                errno: libc::EINVAL
            })
        ));
        assert!(matches!(
            setup.pinned,
            Some(Err(RtError::AffinityRefused {
                errno: libc::EINVAL
            }))
        ));
        assert!(matches!(
            setup.memory_locked,
            Ok(()) | Err(RtError::MlockallRefused { .. })
        ));
        let invalid = std::io::Error::from_raw_os_error(libc::EINVAL);
        assert!(
            setup.to_string().starts_with(&format!(
                "normal scheduling (SCHED_FIFO refused: {invalid}), not pinned ({invalid}), memory "
            )),
            "{setup}"
        );
    }

    /// Without a priority SCHED_FIFO is not asked for; a CPU beyond `CPU_SETSIZE` is refused
    /// before the OS is asked.
    #[test]
    fn no_priority_and_a_cpu_out_of_range_are_named() {
        let cpu = libc::CPU_SETSIZE as usize;
        let setup = setup_on_a_thread(0, Some(cpu));
        assert!(matches!(setup.fifo, Err(RtError::FifoNotRequested)));
        assert!(matches!(
            setup.pinned,
            Some(Err(RtError::CpuOutOfRange { cpu: refused })) if refused == cpu
        ));
        assert!(
            setup.to_string().starts_with(&format!(
                "normal scheduling (SCHED_FIFO refused: not requested), not pinned (CPU {cpu} out \
                 of range), memory "
            )),
            "{setup}"
        );
    }
}

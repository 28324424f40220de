//! Best-effort real-time setup of the calling thread: SCHED_FIFO, CPU pinning, locked memory
//! and 1 ns timer slack, each reported as granted or refused, never fatal.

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

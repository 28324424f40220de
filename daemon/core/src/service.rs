//! The run state machine of `ptbd serve` (pure): which command is allowed in which state, and
//! where the end of a run leaves the service. Every path of the service goes through it, and
//! every refusal names the rule.
//!
//! ```text
//!  IDLE ─load─► LOADED ─arm─► ARMED ─start─► RUNNING ─end of schedule─► FINISHED
//!    ▲            ▲ load                        │ stop / abort / fault        │
//!    │            │                             ▼                             │
//!    │            │                         STOPPING ─ramp done─► STOPPED     │
//!    │            │                             │ (after a fault)              │
//!    │            └──── load ◄── FINISHED, STOPPED         ▼                  │
//!    └────────────── reset ◄── FINISHED, STOPPED, FAULTED ◄┘◄─────────────────┘
//! ```
//!
//! A bed that comes back after a fault is never resumed: `reset`, then `load` and `arm` again.
//!
//! **The E-stop latches** ([`RunMachine::estop`]), in every state: a running test's loop
//! stops on its own authority (the E-stop's ramp, category 1) and the run ends FAULTED; an
//! armed test faults at once; in any state `arm` and `start` are refused, naming the E-stop,
//! until `reset` (allowed then in IDLE and LOADED too).

use ptb_protocol::RunPhase;

/// The service's state (also `DaemonState.phase` on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RunState {
    /// No test loaded.
    Idle,
    /// A test is loaded and validated.
    Loaded,
    /// The pre-checks passed; `start` begins the test.
    Armed,
    /// The test is running.
    Running,
    /// The controlled stop is in progress.
    Stopping,
    /// The schedule was driven to its end.
    Finished,
    /// Stopped by `stop` or `abort` (or a signal): the result is incomplete.
    Stopped,
    /// Ended by a fault: the test is invalid.
    Faulted,
}

impl RunState {
    /// Every state, for tables.
    pub const ALL: [RunState; 8] = [
        RunState::Idle,
        RunState::Loaded,
        RunState::Armed,
        RunState::Running,
        RunState::Stopping,
        RunState::Finished,
        RunState::Stopped,
        RunState::Faulted,
    ];

    /// The phase on the wire.
    pub fn phase(self) -> RunPhase {
        match self {
            RunState::Idle => RunPhase::Idle,
            RunState::Loaded => RunPhase::Loaded,
            RunState::Armed => RunPhase::Armed,
            RunState::Running => RunPhase::Running,
            RunState::Stopping => RunPhase::Stopping,
            RunState::Finished => RunPhase::Finished,
            RunState::Stopped => RunPhase::Stopped,
            RunState::Faulted => RunPhase::Faulted,
        }
    }

    /// The state's name in the control API (`"ARMED"`).
    pub fn name(self) -> &'static str {
        match self {
            RunState::Idle => "IDLE",
            RunState::Loaded => "LOADED",
            RunState::Armed => "ARMED",
            RunState::Running => "RUNNING",
            RunState::Stopping => "STOPPING",
            RunState::Finished => "FINISHED",
            RunState::Stopped => "STOPPED",
            RunState::Faulted => "FAULTED",
        }
    }

    /// Whether the dyno may be moving under ptbd's command.
    pub fn in_motion(self) -> bool {
        matches!(self, RunState::Running | RunState::Stopping)
    }
}

/// A command of the control API.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// Load a test configuration (validated by the caller before).
    Load,
    /// Arm the loaded test (the pre-checks are evaluated by the caller, see
    /// [`RunMachine::arm`]).
    Arm,
    /// Start the armed test.
    Start,
    /// The controlled stop of a running test.
    Stop,
    /// The controlled stop at once, also during a stop in progress (the same ramp as `stop`;
    /// the fastest ramp is the E-stop's).
    Abort,
    /// Back to IDLE after a run.
    Reset,
}

impl Command {
    /// Every command, for tables.
    pub const ALL: [Command; 6] = [
        Command::Load,
        Command::Arm,
        Command::Start,
        Command::Stop,
        Command::Abort,
        Command::Reset,
    ];

    /// The command's name in the control API.
    pub fn name(self) -> &'static str {
        match self {
            Command::Load => "load",
            Command::Arm => "arm",
            Command::Start => "start",
            Command::Stop => "stop",
            Command::Abort => "abort",
            Command::Reset => "reset",
        }
    }

    /// The command of a name.
    pub fn parse(name: &str) -> Option<Command> {
        Command::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// How a run's loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// The schedule was driven to its end.
    Completed,
    /// A requested stop completed (stop, abort, signal).
    Stopped,
    /// A fault stopped it (watchdog, lost bed, a limit, an error).
    Faulted,
}

/// Why a stop is in progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopCause {
    /// `stop`.
    Stop,
    /// `abort`.
    Abort,
    /// A fault.
    Fault,
}

/// The state machine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunMachine {
    state: RunState,
    stopping: Option<StopCause>,
    estop_latched: bool,
}

impl Default for RunMachine {
    fn default() -> Self {
        Self {
            state: RunState::Idle,
            stopping: None,
            estop_latched: false,
        }
    }
}

/// The refusal of `arm` and `start` while the E-stop is latched.
pub const ESTOP_LATCHED: &str = "the E-stop is latched: `reset` first";

/// Why the run state machine refuses a command ([`RunMachine::check`], `apply`, `arm`): the
/// rule it breaks in the present state.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    /// `arm` or `start` while the E-stop is latched.
    #[error("{}: {ESTOP_LATCHED}", command.name())]
    EstopLatched {
        /// The command refused.
        command: Command,
    },
    /// The command needs another state.
    #[error("{} needs {what}; the state is {}", command.name(), state.name())]
    Needs {
        /// The command refused.
        command: Command,
        /// What it needs (`a LOADED test`).
        what: &'static str,
        /// The present state.
        state: RunState,
    },
    /// `load` after a fault.
    #[error("load after a fault needs `reset` first")]
    LoadAfterFault,
    /// `load` in a state that does not allow it.
    #[error("load is allowed in IDLE, LOADED, FINISHED or STOPPED, not {}", .0.name())]
    LoadNotAllowed(RunState),
    /// `arm` while armed.
    #[error("already ARMED")]
    AlreadyArmed,
    /// `start` after a fault.
    #[error("start after a fault needs `reset`, `load` and `arm` first")]
    StartAfterFault,
    /// `stop` while stopping.
    #[error("a stop is already in progress")]
    StopInProgress,
    /// `reset` in a state that does not allow it.
    #[error("reset is allowed in FINISHED, STOPPED or FAULTED, not {}", .0.name())]
    ResetNotAllowed(RunState),
    /// `arm` with pre-checks that failed, each named.
    #[error("pre-checks failed: {}", failed.join("; "))]
    PreChecks {
        /// The pre-checks that failed.
        failed: Vec<String>,
    },
}

impl RunMachine {
    /// The state now.
    pub fn state(&self) -> RunState {
        self.state
    }

    /// Why the stop in progress began, while STOPPING.
    pub fn stopping(&self) -> Option<StopCause> {
        self.stopping
    }

    /// Whether an E-stop is latched (until `reset`).
    pub fn estop_latched(&self) -> bool {
        self.estop_latched
    }

    /// An E-stop: latched; a test in motion begins its stop as after a fault (its loop takes
    /// the E-stop's ramp on its own), an armed test faults at once.
    pub fn estop(&mut self) -> RunState {
        self.estop_latched = true;
        self.fault()
    }

    /// Whether `command` is allowed now; the error is the rule that refuses it.
    pub fn check(&self, command: Command) -> Result<RunState, Refused> {
        use RunState::*;
        let s = self.state;
        if self.estop_latched {
            match (command, s) {
                (Command::Arm | Command::Start, _) => {
                    return Err(Refused::EstopLatched { command })
                }
                (Command::Reset, Idle | Loaded) => return Ok(Idle),
                _ => {}
            }
        }
        let needs = |what: &'static str| {
            Err(Refused::Needs {
                command,
                what,
                state: s,
            })
        };
        let next = match (command, s) {
            (Command::Load, Idle | Loaded | Finished | Stopped) => Loaded,
            (Command::Load, Faulted) => return Err(Refused::LoadAfterFault),
            (Command::Load, _) => return Err(Refused::LoadNotAllowed(s)),
            (Command::Arm, Loaded) => Armed,
            (Command::Arm, Armed) => return Err(Refused::AlreadyArmed),
            (Command::Arm, _) => return needs("a LOADED test"),
            (Command::Start, Armed) => Running,
            (Command::Start, Faulted) => return Err(Refused::StartAfterFault),
            (Command::Start, _) => return needs("an ARMED test"),
            (Command::Stop, Running) => Stopping,
            (Command::Stop, Stopping) => return Err(Refused::StopInProgress),
            (Command::Stop, _) => return needs("a RUNNING test"),
            (Command::Abort, Running | Stopping) => Stopping,
            (Command::Abort, _) => return needs("a test in motion (RUNNING or STOPPING)"),
            (Command::Reset, Finished | Stopped | Faulted) => Idle,
            (Command::Reset, _) => return Err(Refused::ResetNotAllowed(s)),
        };
        Ok(next)
    }

    /// Applies `command` (anything but [`Command::Arm`], which goes through [`Self::arm`]).
    pub fn apply(&mut self, command: Command) -> Result<RunState, Refused> {
        if command == Command::Arm {
            return self.arm(&[]);
        }
        let next = self.check(command)?;
        self.stopping = match command {
            Command::Stop => Some(StopCause::Stop),
            // An abort never softens a stop that a fault began.
            Command::Abort if self.stopping != Some(StopCause::Fault) => Some(StopCause::Abort),
            Command::Abort => self.stopping,
            _ => None,
        };
        if command == Command::Reset {
            self.estop_latched = false;
        }
        self.state = next;
        Ok(next)
    }

    /// Arms the loaded test if every pre-check passed; `failed` names each one that did not
    /// (the refusal lists them all).
    pub fn arm(&mut self, failed: &[String]) -> Result<RunState, Refused> {
        let next = self.check(Command::Arm)?;
        if !failed.is_empty() {
            return Err(Refused::PreChecks {
                failed: failed.to_vec(),
            });
        }
        self.state = next;
        Ok(next)
    }

    /// A fault: a running test begins its controlled stop (and ends FAULTED); an armed test
    /// faults at once. Elsewhere nothing moves and the state stays.
    pub fn fault(&mut self) -> RunState {
        match self.state {
            RunState::Running | RunState::Stopping => {
                self.state = RunState::Stopping;
                self.stopping = Some(StopCause::Fault);
            }
            RunState::Armed => self.state = RunState::Faulted,
            _ => {}
        }
        self.state
    }

    /// The run's loop ended as `end`: FINISHED, STOPPED or FAULTED (see [`end_state`]).
    pub fn run_ended(&mut self, end: RunEnd) -> RunState {
        if self.state.in_motion() {
            self.state = end_state(self.stopping, end);
            self.stopping = None;
        }
        self.state
    }
}

/// Where a run ends, given why a stop was in progress (if one was) and how its loop saw the
/// end: a fault wins, then a requested stop (a run stopped just as its schedule ended is still
/// STOPPED), then the schedule's end.
pub fn end_state(stopping: Option<StopCause>, end: RunEnd) -> RunState {
    match (stopping, end) {
        (Some(StopCause::Fault), _) | (_, RunEnd::Faulted) => RunState::Faulted,
        (Some(_), _) | (None, RunEnd::Stopped) => RunState::Stopped,
        (None, RunEnd::Completed) => RunState::Finished,
    }
}

/// What the service knows when `arm` is asked (gathered by the shell: the bed's token and
/// newest measurement, the recording directory, the loaded test).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmFacts {
    /// The bed's liveliness token is alive.
    pub bed_alive: bool,
    /// The newest measurement: its status flags, shaft speed (rad/s) and age (s); `None` if
    /// none arrived (in lock-step: no answer to the probe).
    pub measurement: Option<(u32, f64, f64)>,
    /// Whether the recording directory is writable (or why not).
    pub directory: Result<(), String>,
    /// Free space there, bytes.
    pub free_bytes: u64,
    /// What the run's recording is expected to take, bytes.
    pub needed_bytes: u64,
    /// The loaded test's pre-test checks ([`crate::pretest::pretest_checks`]: the schedule,
    /// rated power, vehicle, bed, SOC, a previous rated-power result).
    pub pretest: Vec<crate::pretest::Check>,
    /// The loaded test is a certification test (only then do failed pre-test checks refuse).
    pub certification: bool,
    /// The safety gateway's token, where `[safety] require_gateway` asks for it (`None`: not
    /// required).
    pub gateway_alive: Option<bool>,
}

/// Newest measurement accepted for arming, s.
pub const ARM_MEASUREMENT_AGE_S: f64 = 1.0;
/// Largest shaft speed at which a test may be armed, rad/s.
pub const ARM_MAX_SPEED_RAD_S: f64 = 1.0;

/// The pre-checks of `arm` that fail, each named with what was found (empty: arm).
pub fn failed_arm_checks(f: &ArmFacts) -> Vec<String> {
    let mut failed = failed_start_checks(f);
    if let Err(e) = &f.directory {
        failed.push(format!("recording directory: {e}"));
    } else if f.free_bytes < f.needed_bytes {
        failed.push(format!(
            "recording directory: {} MB free, the run needs {} MB",
            f.free_bytes / 1_000_000,
            f.needed_bytes / 1_000_000
        ));
    }
    if f.certification {
        failed.extend(
            f.pretest
                .iter()
                .filter(|c| !c.passed)
                .map(|c| format!("{}: {}", c.name, c.reason)),
        );
    }
    failed
}

/// The checks `start` makes again (the bed may have changed since `arm`): the bed's token, a
/// fresh measurement, its status, the shaft at rest, the safety gateway (the rest of `facts`
/// is `arm`'s alone).
pub fn failed_start_checks(f: &ArmFacts) -> Vec<String> {
    use ptb_protocol::status::{DYNO_FAULT, NOT_READY, SPEED_OVERRANGE, TORQUE_OVERRANGE};
    let mut failed = Vec::new();
    if f.gateway_alive == Some(false) {
        failed.push(
            "safety gateway: its liveliness token is not alive (require_gateway = true)".to_owned(),
        );
    }
    if !f.bed_alive {
        failed.push("bed token: the bed's liveliness token is not alive".to_owned());
    }
    match f.measurement {
        None => failed.push("measurement: none from the bed".to_owned()),
        Some((_, _, age_s)) if age_s > ARM_MEASUREMENT_AGE_S => failed.push(format!(
            "measurement: the newest is {age_s:.1} s old (at most {ARM_MEASUREMENT_AGE_S} s)"
        )),
        Some((status, speed_rad_s, _)) => {
            for (flag, name) in [
                (DYNO_FAULT, "DYNO_FAULT"),
                (TORQUE_OVERRANGE, "TORQUE_OVERRANGE"),
                (SPEED_OVERRANGE, "SPEED_OVERRANGE"),
                (NOT_READY, "NOT_READY"),
            ] {
                if status & flag != 0 {
                    failed.push(format!("bed status: {name}"));
                }
            }
            if speed_rad_s.abs() > ARM_MAX_SPEED_RAD_S {
                failed.push(format!(
                    "shaft speed: {speed_rad_s:.2} rad/s (at most {ARM_MAX_SPEED_RAD_S} rad/s at rest)"
                ));
            }
        }
    }
    failed
}

#[cfg(test)]
mod tests {
    use super::*;
    use Command::*;
    use RunState::*;

    fn machine(state: RunState) -> RunMachine {
        RunMachine {
            state,
            stopping: (state == Stopping).then_some(StopCause::Stop),
            estop_latched: false,
        }
    }

    /// Every state × every command: the next state, or the words the refusal must contain.
    #[test]
    fn every_state_and_command() {
        let table: [(RunState, [Result<RunState, &str>; 6]); 8] = [
            (
                Idle,
                [
                    Ok(Loaded),
                    Err("needs a LOADED"),
                    Err("needs an ARMED"),
                    Err("needs a RUNNING"),
                    Err("in motion"),
                    Err("reset is allowed in"),
                ],
            ),
            (
                Loaded,
                [
                    Ok(Loaded),
                    Ok(Armed),
                    Err("needs an ARMED"),
                    Err("needs a RUNNING"),
                    Err("in motion"),
                    Err("reset is allowed in"),
                ],
            ),
            (
                Armed,
                [
                    Err("load is allowed in"),
                    Err("already ARMED"),
                    Ok(Running),
                    Err("needs a RUNNING"),
                    Err("in motion"),
                    Err("reset is allowed in"),
                ],
            ),
            (
                Running,
                [
                    Err("load is allowed in"),
                    Err("needs a LOADED"),
                    Err("needs an ARMED"),
                    Ok(Stopping),
                    Ok(Stopping),
                    Err("reset is allowed in"),
                ],
            ),
            (
                Stopping,
                [
                    Err("load is allowed in"),
                    Err("needs a LOADED"),
                    Err("needs an ARMED"),
                    Err("already in progress"),
                    Ok(Stopping),
                    Err("reset is allowed in"),
                ],
            ),
            (
                Finished,
                [
                    Ok(Loaded),
                    Err("needs a LOADED"),
                    Err("needs an ARMED"),
                    Err("needs a RUNNING"),
                    Err("in motion"),
                    Ok(Idle),
                ],
            ),
            (
                Stopped,
                [
                    Ok(Loaded),
                    Err("needs a LOADED"),
                    Err("needs an ARMED"),
                    Err("needs a RUNNING"),
                    Err("in motion"),
                    Ok(Idle),
                ],
            ),
            (
                Faulted,
                [
                    Err("reset` first"),
                    Err("needs a LOADED"),
                    Err("`reset`, `load` and `arm`"),
                    Err("needs a RUNNING"),
                    Err("in motion"),
                    Ok(Idle),
                ],
            ),
        ];
        for (state, row) in table {
            for (command, want) in Command::ALL.into_iter().zip(row) {
                let mut m = machine(state);
                let got = m.apply(command);
                match (want, &got) {
                    (Ok(next), Ok(n)) => {
                        assert_eq!(*n, next, "{} in {}", command.name(), state.name());
                        assert_eq!(m.state(), next);
                    }
                    (Err(words), Err(rule)) => {
                        assert!(
                            rule.to_string().contains(words),
                            "{} in {}: `{rule}`",
                            command.name(),
                            state.name()
                        );
                        assert_eq!(m.state(), state, "a refusal changes nothing");
                    }
                    _ => panic!(
                        "{} in {}: got {got:?}, want {want:?}",
                        command.name(),
                        state.name()
                    ),
                }
            }
        }
    }

    #[test]
    fn arm_lists_every_failed_check() {
        let mut m = machine(Loaded);
        let failed = [
            "bed token: not alive".to_owned(),
            "shaft speed: 3.2 rad/s".to_owned(),
        ];
        let e = m.arm(&failed).unwrap_err();
        assert!(
            e.to_string()
                .contains("bed token: not alive; shaft speed: 3.2 rad/s"),
            "{e}"
        );
        assert!(matches!(&e, Refused::PreChecks { failed: f } if f[..] == failed[..]));
        m.apply(Stop).unwrap_err();
        assert_eq!(
            m.apply(Stop),
            Err(Refused::Needs {
                command: Stop,
                what: "a RUNNING test",
                state: Loaded
            })
        );
        assert_eq!(m.state(), Loaded);
        assert_eq!(m.arm(&[]), Ok(Armed));
    }

    #[test]
    fn how_a_run_ends_decides_the_state() {
        let run = || {
            let mut m = RunMachine::default();
            m.apply(Load).unwrap();
            m.arm(&[]).unwrap();
            m.apply(Start).unwrap();
            m
        };
        let mut m = run();
        assert_eq!(m.run_ended(RunEnd::Completed), Finished);
        let mut m = run();
        assert_eq!(m.run_ended(RunEnd::Faulted), Faulted);
        let mut m = run();
        assert_eq!(m.run_ended(RunEnd::Stopped), Stopped, "a signal");
        let mut m = run();
        m.apply(Stop).unwrap();
        assert_eq!(m.stopping(), Some(StopCause::Stop));
        m.apply(Abort).unwrap();
        assert_eq!(
            m.stopping(),
            Some(StopCause::Abort),
            "abort is recorded as the cause"
        );
        assert_eq!(
            m.run_ended(RunEnd::Completed),
            Stopped,
            "stopped before the end"
        );
        let mut m = run();
        assert_eq!(m.fault(), Stopping);
        m.apply(Abort).unwrap();
        assert_eq!(
            m.stopping(),
            Some(StopCause::Fault),
            "an abort keeps the fault"
        );
        assert_eq!(m.run_ended(RunEnd::Stopped), Faulted);
        // A fault of an armed test: nothing moves, FAULTED at once; then start is refused.
        let mut m = RunMachine::default();
        m.apply(Load).unwrap();
        m.arm(&[]).unwrap();
        assert_eq!(m.fault(), Faulted);
        assert_eq!(m.apply(Start), Err(Refused::StartAfterFault));
        // Outside a run a fault changes nothing.
        let mut m = RunMachine::default();
        assert_eq!(m.fault(), Idle);
    }

    #[test]
    fn command_names_round_trip() {
        for c in Command::ALL {
            assert_eq!(Command::parse(c.name()), Some(c));
        }
        assert_eq!(Command::parse("START"), None);
        for s in RunState::ALL {
            assert_eq!(s.phase() as u8 as usize, phase_index(s));
        }
    }

    #[test]
    fn arm_checks_name_what_they_found() {
        let good = ArmFacts {
            bed_alive: true,
            measurement: Some((0, 0.0, 0.01)),
            directory: Ok(()),
            free_bytes: 10_000_000_000,
            needed_bytes: 100_000_000,
            pretest: vec![crate::pretest::schedule_check(true)],
            certification: true,
            gateway_alive: None,
        };
        assert!(failed_arm_checks(&good).is_empty());
        let not_for_certification = ArmFacts {
            pretest: vec![crate::pretest::schedule_check(false)],
            certification: false,
            ..good.clone()
        };
        assert!(failed_arm_checks(&not_for_certification).is_empty());
        let bad = ArmFacts {
            bed_alive: false,
            measurement: Some((ptb_protocol::status::NOT_READY, 3.5, 0.2)),
            directory: Ok(()),
            free_bytes: 50_000_000,
            pretest: vec![crate::pretest::schedule_check(false)],
            ..good.clone()
        };
        let failed = failed_arm_checks(&bad);
        assert_eq!(failed.len(), 5, "{failed:?}");
        for words in [
            "token",
            "NOT_READY",
            "3.50 rad/s",
            "50 MB free, the run needs 100 MB",
            "official WHVC",
        ] {
            assert!(
                failed.iter().any(|f| f.contains(words)),
                "{words}: {failed:?}"
            );
        }
        let stale = ArmFacts {
            measurement: Some((0, 0.0, 2.5)),
            directory: Err("permission denied".into()),
            ..good.clone()
        };
        let failed = failed_arm_checks(&stale);
        assert_eq!(
            failed,
            [
                "measurement: the newest is 2.5 s old (at most 1 s)",
                "recording directory: permission denied"
            ]
        );
        let none = ArmFacts {
            measurement: None,
            ..good
        };
        assert_eq!(failed_arm_checks(&none), ["measurement: none from the bed"]);
        // `start` checks the bed and the gateway again, not the directory or the pre-tests.
        let moved = ArmFacts {
            measurement: Some((ptb_protocol::status::DYNO_FAULT, 5.0, 0.01)),
            gateway_alive: Some(false),
            directory: Err("gone".into()),
            ..stale
        };
        assert_eq!(
            failed_start_checks(&moved),
            [
                "safety gateway: its liveliness token is not alive (require_gateway = true)",
                "bed status: DYNO_FAULT",
                "shaft speed: 5.00 rad/s (at most 1 rad/s at rest)"
            ]
        );
    }

    #[test]
    fn an_estop_latches_in_every_state_until_reset() {
        for state in RunState::ALL {
            let mut m = machine(state);
            let after = m.estop();
            assert!(m.estop_latched());
            // A test in motion stops as after a fault; an armed one faults at once.
            let expected = match state {
                RunState::Running | RunState::Stopping => RunState::Stopping,
                RunState::Armed => RunState::Faulted,
                s => s,
            };
            assert_eq!(after, expected, "{state:?}");
            for c in [Command::Arm, Command::Start] {
                assert_eq!(m.check(c), Err(Refused::EstopLatched { command: c }));
                assert_eq!(
                    m.check(c).unwrap_err().to_string(),
                    format!("{}: {ESTOP_LATCHED}", c.name()),
                    "{state:?}"
                );
            }
            if state.in_motion() {
                assert_eq!(m.stopping(), Some(StopCause::Fault));
                assert_eq!(m.run_ended(RunEnd::Faulted), RunState::Faulted);
            }
            // Reset clears it, also from IDLE and LOADED.
            assert_eq!(m.apply(Command::Reset), Ok(RunState::Idle), "{state:?}");
            assert!(!m.estop_latched());
            assert_eq!(
                m.check(Command::Arm).unwrap_err().to_string(),
                "arm needs a LOADED test; the state is IDLE"
            );
        }
    }

    fn phase_index(s: RunState) -> usize {
        [0, 1, 6, 2, 3, 4, 7, 5][RunState::ALL.iter().position(|x| *x == s).unwrap()]
    }
}

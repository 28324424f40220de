//! Typed faults and warnings (pure): what stops a run, what is only reported, each with a
//! stable snake_case [`Fault::code`] / [`Warning::code`] that summaries, the service's status,
//! the recording's events and the monitor carry as [`Alert`] `{code, message, time_s, step}`.
//! Tests and lab tools match codes, never prose; docs/safety.md lists every code with its
//! level, persistence and reaction (the cell's alarm table).

use std::fmt;

use serde::{Deserialize, Serialize};

/// A quantity with a warning and an alarm level (`[limits]`); each side of a band is its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Limit {
    /// Measured shaft speed |ω|, rad/s.
    MeasuredSpeed,
    /// Measured shaft torque |T|, N·m.
    MeasuredTorque,
    /// |measured − set-point speed|, rad/s.
    TrackingError,
    /// Set-points sent since the last one the bed echoed.
    EchoLag,
    /// Rejected messages per second.
    Rejections,
    /// The storage's SOC below its band.
    StorageSocLow,
    /// The storage's SOC above its band.
    StorageSocHigh,
    /// The storage's terminal voltage below its band, V.
    StorageVoltageLow,
    /// The storage's terminal voltage above its band, V.
    StorageVoltageHigh,
    /// The storage's current |I|, A.
    StorageCurrent,
}

impl Limit {
    /// Every limit, for tables.
    pub const ALL: [Limit; 10] = [
        Limit::MeasuredSpeed,
        Limit::MeasuredTorque,
        Limit::TrackingError,
        Limit::EchoLag,
        Limit::Rejections,
        Limit::StorageSocLow,
        Limit::StorageSocHigh,
        Limit::StorageVoltageLow,
        Limit::StorageVoltageHigh,
        Limit::StorageCurrent,
    ];

    /// The stable code of the limit's fault and warning (`limit_measured_torque`).
    pub fn code(self) -> &'static str {
        match self {
            Limit::MeasuredSpeed => "limit_measured_speed",
            Limit::MeasuredTorque => "limit_measured_torque",
            Limit::TrackingError => "limit_tracking_error",
            Limit::EchoLag => "limit_echo_lag",
            Limit::Rejections => "limit_rejections",
            Limit::StorageSocLow => "limit_storage_soc_low",
            Limit::StorageSocHigh => "limit_storage_soc_high",
            Limit::StorageVoltageLow => "limit_storage_voltage_low",
            Limit::StorageVoltageHigh => "limit_storage_voltage_high",
            Limit::StorageCurrent => "limit_storage_current",
        }
    }

    /// Its field in `[limits]`.
    pub fn field(self) -> &'static str {
        match self {
            Limit::MeasuredSpeed => "measured_speed_rad_s",
            Limit::MeasuredTorque => "measured_torque_nm",
            Limit::TrackingError => "tracking_error_rad_s",
            Limit::EchoLag => "echo_lag_setpoints",
            Limit::Rejections => "rejections_per_s",
            Limit::StorageSocLow | Limit::StorageSocHigh => "storage_soc",
            Limit::StorageVoltageLow | Limit::StorageVoltageHigh => "storage_voltage_v",
            Limit::StorageCurrent => "storage_current_a",
        }
    }

    /// The unit of its value, as printed after it (`" N·m"`; the SOC has none).
    pub fn unit(self) -> &'static str {
        match self {
            Limit::MeasuredSpeed | Limit::TrackingError => " rad/s",
            Limit::MeasuredTorque => " N·m",
            Limit::EchoLag => " set-points",
            Limit::Rejections => " /s",
            Limit::StorageSocLow | Limit::StorageSocHigh => "",
            Limit::StorageVoltageLow | Limit::StorageVoltageHigh => " V",
            Limit::StorageCurrent => " A",
        }
    }

    /// Whether the value is bad below its level (the low side of a band).
    pub fn low(self) -> bool {
        matches!(self, Limit::StorageSocLow | Limit::StorageVoltageLow)
    }
}

/// A value past a level of a [`Limit`] for its persistence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    /// Which limit.
    pub limit: Limit,
    /// The value that crossed it (in the limit's unit).
    pub value: f64,
    /// The level crossed.
    pub level: f64,
    /// How long it stayed past the level, ms.
    pub persistence_ms: f64,
}

impl Crossing {
    fn describe(&self, f: &mut fmt::Formatter<'_>, level: &str) -> fmt::Result {
        let (sense, unit) = (
            if self.limit.low() { "below" } else { "above" },
            self.limit.unit(),
        );
        write!(
            f,
            "limit {}: {}{unit} {sense} the {level} level {}{unit} for {} ms",
            self.limit.field(),
            readable(self.value),
            self.level,
            self.persistence_ms
        )
    }
}

/// A status flag of the bed that stops a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BedFlag {
    /// `DYNO_FAULT`.
    DynoFault,
    /// `TORQUE_OVERRANGE`.
    TorqueOverrange,
    /// `SPEED_OVERRANGE`.
    SpeedOverrange,
}

impl BedFlag {
    /// The flags that stop a run, with their bits.
    pub const ALL: [(u32, BedFlag); 3] = [
        (ptb_protocol::status::DYNO_FAULT, BedFlag::DynoFault),
        (
            ptb_protocol::status::TORQUE_OVERRANGE,
            BedFlag::TorqueOverrange,
        ),
        (
            ptb_protocol::status::SPEED_OVERRANGE,
            BedFlag::SpeedOverrange,
        ),
    ];

    /// The flag's name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            BedFlag::DynoFault => "DYNO_FAULT",
            BedFlag::TorqueOverrange => "TORQUE_OVERRANGE",
            BedFlag::SpeedOverrange => "SPEED_OVERRANGE",
        }
    }

    /// The first flag of `status` that stops a run.
    pub fn of(status: u32) -> Option<BedFlag> {
        Self::ALL
            .into_iter()
            .find(|(bit, _)| status & bit != 0)
            .map(|(_, f)| f)
    }
}

/// What stops a run (or faults a service that is armed): every reason the controlled stop
/// follows on its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// A sample on `ptb/v1/<bed>/safety/estop`: the lab's safety gateway (or an operator).
    Estop,
    /// The safety gateway's liveliness token disappeared while it was required.
    SafetyGatewayLost,
    /// The bed's liveliness token disappeared.
    BedTokenLost,
    /// The newest measurement is older than the watchdog's limit.
    StaleMeasurement {
        /// Its age, ms.
        age_ms: f64,
        /// The limit, ms.
        limit_ms: f64,
    },
    /// The bed left this run (its measurements name another run, 0: it ended it on its own).
    BedLeftRun {
        /// This run's id.
        run_id: u64,
        /// The run its measurements name.
        theirs: u64,
    },
    /// The bed reports a status flag that stops a run.
    BedStatus(BedFlag),
    /// New measurements keep the same bed time.
    BedFrozen {
        /// The bed time that stands still, s.
        bed_time_s: f64,
        /// For how long, ms.
        frozen_ms: f64,
    },
    /// A value past its alarm level for its persistence.
    Limit(Crossing),
    /// The run's recording failed (a full disk, an I/O error).
    RecordingFailed,
    /// The loop's thread panicked.
    LoopPanicked,
    /// The bed did not answer (lock-step: a step unanswered within the timeout; or the link
    /// failed).
    BedLost,
    /// A run ended FAULTED without a fault of its loop (its link or thread failed).
    RunFailed,
}

impl Fault {
    /// The stable code (`"estop"`, `"limit_measured_torque"`, …).
    pub fn code(&self) -> &'static str {
        match self {
            Fault::Estop => "estop",
            Fault::SafetyGatewayLost => "safety_gateway_lost",
            Fault::BedTokenLost => "bed_token_lost",
            Fault::StaleMeasurement { .. } => "stale_measurement",
            Fault::BedLeftRun { .. } => "bed_left_run",
            Fault::BedStatus(BedFlag::DynoFault) => "bed_dyno_fault",
            Fault::BedStatus(BedFlag::TorqueOverrange) => "bed_torque_overrange",
            Fault::BedStatus(BedFlag::SpeedOverrange) => "bed_speed_overrange",
            Fault::BedFrozen { .. } => "bed_frozen",
            Fault::Limit(c) => c.limit.code(),
            Fault::RecordingFailed => "recording_failed",
            Fault::LoopPanicked => "loop_panicked",
            Fault::BedLost => "bed_lost",
            Fault::RunFailed => "run_failed",
        }
    }

    /// The fault as reported at `time_s`, step `step`.
    pub fn alert(&self, time_s: f64, step: u64) -> Alert {
        Alert::new(self.code(), self.to_string(), time_s, step)
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::Estop => f.write_str("E-stop from the safety gateway"),
            Fault::SafetyGatewayLost => {
                f.write_str("the safety gateway's liveliness token disappeared (an E-stop)")
            }
            Fault::BedTokenLost => f.write_str("the bed's liveliness token disappeared"),
            Fault::StaleMeasurement { age_ms, limit_ms } => write!(
                f,
                "newest measurement is {age_ms:.1} ms old (limit {limit_ms:.1} ms)"
            ),
            Fault::BedLeftRun { run_id, theirs } => write!(
                f,
                "the bed left run {run_id} (its measurements say run {theirs}): it stopped on \
                 its own"
            ),
            Fault::BedStatus(flag) => write!(f, "the bed reports {}", flag.name()),
            Fault::BedFrozen {
                bed_time_s,
                frozen_ms,
            } => write!(
                f,
                "the bed is frozen: new measurements keep bed time {bed_time_s} s for \
                 {frozen_ms:.0} ms"
            ),
            Fault::Limit(c) => c.describe(f, "alarm"),
            Fault::RecordingFailed => {
                f.write_str("the recording failed (nothing more reaches its file)")
            }
            Fault::LoopPanicked => f.write_str("the real-time loop panicked"),
            Fault::BedLost => f.write_str("the bed did not answer"),
            Fault::RunFailed => f.write_str("the run failed"),
        }
    }
}

/// What is reported and counted but stops nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Warning {
    /// A value past its warning level for its persistence.
    Limit(Crossing),
    /// The first set-point clamped to its limits (further clamps are counted).
    SetpointClamped {
        /// Speed asked, rad/s.
        asked_rad_s: f64,
        /// Acceleration asked, rad/s².
        asked_rad_s2: f64,
        /// Speed sent, rad/s.
        sent_rad_s: f64,
        /// Acceleration sent, rad/s².
        sent_rad_s2: f64,
    },
}

impl Warning {
    /// The stable code (`"limit_measured_torque"`, `"setpoint_clamped"`).
    pub fn code(&self) -> &'static str {
        match self {
            Warning::Limit(c) => c.limit.code(),
            Warning::SetpointClamped { .. } => "setpoint_clamped",
        }
    }

    /// The warning as reported at `time_s`, step `step`.
    pub fn alert(&self, time_s: f64, step: u64) -> Alert {
        Alert::new(self.code(), self.to_string(), time_s, step)
    }
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Warning::Limit(c) => c.describe(f, "warning"),
            Warning::SetpointClamped {
                asked_rad_s,
                asked_rad_s2,
                sent_rad_s,
                sent_rad_s2,
            } => write!(
                f,
                "set-point clamped to its limits ({asked_rad_s} rad/s, {asked_rad_s2} rad/s² \
                 asked; {sent_rad_s} rad/s, {sent_rad_s2} rad/s² sent); further clamps counted"
            ),
        }
    }
}

/// A fault or warning as reported: in summary.json, the status reply, the recording's events
/// and the monitor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alert {
    /// The stable code ([`Fault::code`], [`Warning::code`]; `"unknown"` in recordings made
    /// before codes existed).
    #[serde(default = "unknown_code")]
    pub code: String,
    /// What happened, for people.
    #[serde(alias = "reason")]
    pub message: String,
    /// Test time, s.
    pub time_s: f64,
    /// Step number.
    pub step: u64,
}

fn unknown_code() -> String {
    "unknown".to_owned()
}

impl Alert {
    /// An alert of `code` saying `message`.
    pub fn new(code: &str, message: String, time_s: f64, step: u64) -> Self {
        Self {
            code: code.to_owned(),
            message,
            time_s,
            step,
        }
    }
}

impl fmt::Display for Alert {
    /// `61.230 s [limit_measured_torque] limit measured_torque_nm: …`
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.3} s [{}] {}", self.time_s, self.code, self.message)
    }
}

/// A value for a message: plain, or with an exponent when huge.
fn readable(value: f64) -> String {
    if value.abs() < 1e9 {
        format!("{value}")
    } else {
        format!("{value:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_stable_snake_case_and_distinct() {
        let mut faults: Vec<Fault> = vec![
            Fault::Estop,
            Fault::SafetyGatewayLost,
            Fault::BedTokenLost,
            Fault::StaleMeasurement {
                age_ms: 1.0,
                limit_ms: 1.0,
            },
            Fault::BedLeftRun {
                run_id: 1,
                theirs: 0,
            },
            Fault::BedFrozen {
                bed_time_s: 1.0,
                frozen_ms: 1.0,
            },
            Fault::RecordingFailed,
            Fault::LoopPanicked,
            Fault::BedLost,
            Fault::RunFailed,
        ];
        faults.extend(BedFlag::ALL.map(|(_, f)| Fault::BedStatus(f)));
        faults.extend(Limit::ALL.map(|limit| {
            Fault::Limit(Crossing {
                limit,
                value: 1.0,
                level: 1.0,
                persistence_ms: 1.0,
            })
        }));
        let mut codes: Vec<&str> = faults.iter().map(Fault::code).collect();
        codes.push(
            Warning::SetpointClamped {
                asked_rad_s: 0.0,
                asked_rad_s2: 0.0,
                sent_rad_s: 0.0,
                sent_rad_s2: 0.0,
            }
            .code(),
        );
        for c in &codes {
            assert!(
                c.chars().all(|ch| ch.is_ascii_lowercase() || ch == '_'),
                "{c}"
            );
        }
        let n = codes.len();
        codes.sort_unstable();
        codes.dedup();
        assert_eq!(codes.len(), n, "codes must be distinct");
        assert_eq!(n, 10 + 3 + 10 + 1);
    }

    #[test]
    fn messages_say_what_and_how_much() {
        let c = Crossing {
            limit: Limit::StorageSocLow,
            value: 0.19,
            level: 0.2,
            persistence_ms: 500.0,
        };
        assert_eq!(
            Fault::Limit(c).to_string(),
            "limit storage_soc: 0.19 below the alarm level 0.2 for 500 ms"
        );
        let torque = Crossing {
            limit: Limit::MeasuredTorque,
            value: 1e300,
            level: 6000.0,
            persistence_ms: 20.0,
        };
        let a = Fault::Limit(torque).alert(8.02, 802);
        assert_eq!(a.code, "limit_measured_torque");
        assert_eq!(
            a.message,
            "limit measured_torque_nm: 1e300 N·m above the alarm level 6000 N·m for 20 ms"
        );
        assert_eq!(
            Warning::Limit(torque).to_string(),
            "limit measured_torque_nm: 1e300 N·m above the warning level 6000 N·m for 20 ms"
        );
        assert_eq!(
            BedFlag::of(ptb_protocol::status::DYNO_FAULT),
            Some(BedFlag::DynoFault)
        );
        assert_eq!(BedFlag::of(ptb_protocol::status::NOT_READY), None);
    }

    #[test]
    fn alerts_of_old_recordings_read_back() {
        let old: Alert = serde_json::from_str(r#"{"time_s":1.5,"step":150,"reason":"x"}"#).unwrap();
        assert_eq!(old, Alert::new("unknown", "x".into(), 1.5, 150));
        let new = Fault::Estop.alert(2.0, 200);
        let text = serde_json::to_string(&new).unwrap();
        assert_eq!(
            text,
            r#"{"code":"estop","message":"E-stop from the safety gateway","time_s":2.0,"step":200}"#
        );
    }
}

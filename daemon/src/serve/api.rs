//! The JSON of the control and status API (schemas in `docs/schemas/`, documented in
//! docs/protocol.md, section 8). Low rate, so JSON is the language-neutral choice.

use std::path::PathBuf;

use ptbd_core::fault::Alert;
use serde::{Deserialize, Serialize};

/// A query to `ptb/v1/<bed>/daemon/control`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlRequest {
    /// `load`, `arm`, `start`, `stop`, `abort` or `reset`.
    pub command: String,
    /// `load`: a test configuration file on the daemon's host.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<PathBuf>,
    /// `load`: the test configuration's text.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config_toml: Option<String>,
    /// `load` with `config_toml`: the name of the file it came from, for messages.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// The reply to a control query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlReply {
    /// Whether the command was carried out.
    pub ok: bool,
    /// The state after the command (`IDLE` … `FAULTED`).
    pub state: String,
    /// The run the state belongs to, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_id: Option<String>,
    /// The rule that refused the command.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// `load`: fields of the loaded file that the service ignores (its own bed and session).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ignored: Vec<String>,
}

/// The loaded test, in a status reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Loaded {
    /// Schedule name.
    pub schedule: String,
    /// Rated power, kW.
    pub rated_power_kw: f64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Test time of the schedule, s.
    pub duration_s: f64,
    /// A certification test.
    pub certification: bool,
    /// The schedule is the complete official WHVC.
    pub official_schedule: bool,
    /// Fields of the loaded file that the service ignores.
    pub ignored: Vec<String>,
}

/// The result of the last run, in a status reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LastResult {
    /// The run.
    pub run_id: String,
    /// `FINISHED`, `STOPPED` or `FAULTED`.
    pub state: String,
    /// Whether the test is valid (never for an incomplete or faulted run).
    pub valid: bool,
    /// Whether the schedule was driven to its end.
    pub completed: bool,
    /// The run's directory.
    pub directory: String,
    /// System work, kWh (eq. 10), when the run produced a summary.
    pub system_work_kwh: Option<f64>,
    /// System work / reference work.
    pub work_ratio: Option<f64>,
    /// Why the test is invalid.
    pub invalid_reasons: Vec<String>,
    /// A certification test; `false`: not for certification.
    pub certification: bool,
}

/// The reply to a status query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReply {
    /// `IDLE` … `FAULTED`.
    pub state: String,
    /// ptbd's version.
    pub version: String,
    /// Time since the service started, s.
    pub uptime_s: f64,
    /// The bed id.
    pub bed: String,
    /// `realtime` or `lockstep`.
    pub clock: String,
    /// The current (or last) run.
    pub run_id: Option<String>,
    /// The loaded test.
    pub loaded: Option<Loaded>,
    /// Test time of the run in progress (or of the last one), s.
    pub test_time_s: f64,
    /// The last run's result.
    pub last_result: Option<LastResult>,
    /// The E-stop is latched: `arm` and `start` are refused until `reset`.
    #[serde(default)]
    pub estop_latched: bool,
    /// Faults of the service and its runs, newest last (codes in docs/safety.md).
    pub alarms: Vec<Alert>,
    /// Warnings of the current (or last) run, newest last.
    pub warnings: Vec<Alert>,
    /// Queries the service refused before reading them since it started: larger than
    /// `ptb_protocol::MAX_CONTROL_REQUEST_BYTES`, or its queue full ("busy").
    #[serde(default)]
    pub refused_queries: u64,
}

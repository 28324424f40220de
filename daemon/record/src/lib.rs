//! ptbd-record: every run on disk as one MCAP file — its topics and their schemas, the writer,
//! the reader and `recover`. No Zenoh, no async runtime.
//!
//! The control step hands its records to a writer thread ([`Recorder`]) through a bounded
//! queue and never waits for the disk (a full queue drops the record and counts it); a [`Tap`]
//! (the live view of `ptbd serve`, the service itself) hears each record as it is queued. The
//! writer ends each chunk (zstd) itself, after a second or 1 MiB ([`ChunkPolicy`]), and syncs
//! the file to the disk before it takes the next record: a killed process or a crashed machine
//! loses at most the chunk being filled, and a full or failing disk is met when a chunk ends,
//! during the run. [`reader`] decodes a recording; [`recover`] turns a file that lost its end
//! or has damaged chunks into a readable one, saying what it skipped.
//!
//! Contents: a metadata record `ptbd.run` (rated power, step, tolerance, software version, the
//! configuration), the schedule as the attachment `schedule.csv` (knots in SI, full
//! precision), and the topics
//! - `ptb/v1/<bed>/daemon/step` (`ptbd::Step`, CDR with the OMG IDL in [`STEP_IDL`]): every
//!   signal of every control step;
//! - `ptb/v1/<bed>/powertrain/telemetry` (`ptb::PowertrainTelemetry`, the protocol's IDL);
//!
//! and, in real-time runs, the loop's own timing and what it told monitors:
//! - `ptb/v1/<bed>/daemon/timing` (`ptbd::Timing`, IDL in [`TIMING_IDL`]): jitter, compute
//!   time, measurement age and round trip of every tick;
//! - `ptb/v1/<bed>/daemon/state` and `ptb/v1/<bed>/daemon/loop` (`ptb::DaemonState`,
//!   `ptb::LoopStatistics`): every message published on those keys;
//! - `ptb/v1/<bed>/daemon/event` (JSON, schema in [`EVENT_SCHEMA`]): the watchdog's safe stop;
//!
//! and, in runs of `ptbd serve`, `ptb/v1/<bed>/daemon/transition` (JSON, schema in
//! [`TRANSITION_SCHEMA`]): every transition of its run state machine during the run.

pub mod reader;
pub mod recover;
mod writer;

pub use reader::ReadError;
pub use recover::{recover, RecoverError, Recovery, Skipped};
pub use writer::{ChunkPolicy, Finished, RecordSink, Recorder, Tap, WriterError};

use byteorder::LittleEndian;
use ptb_protocol::{keys, DaemonState, LoopStatistics, Message, PowertrainTelemetry};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use ptbd_config::run::RunConfig;
use ptbd_core::chassis::Drivetrain;
use ptbd_core::controller::{Controller, StepRecord};
use ptbd_core::driver::DriverConfig;
use ptbd_core::evaluation::{EnvelopeState, Tolerance};
use ptbd_core::fault::Alert;
use ptbd_core::realtime::stats::TickTiming;
use ptbd_core::schedule::Schedule;

/// OMG IDL of the step record (schema `ptbd::Step`).
pub const STEP_IDL: &str = "module ptbd {
  // One control step of the Annex 10 loop; SI units as in the field names.
  struct Step {
    uint64 step;                  // step number from 0
    double time_s;                // test time at the end of the step
    double dt_s;                  // step length
    double target_speed_mps;
    double target_acceleration_mps2;
    double gradient_percent;
    double speed_mps;             // simulated vehicle speed at the end of the step
    double acceleration_mps2;
    double distance_m;            // distance in the step
    double wheel_force_n;
    double wheel_power_w;
    double wheel_work_j;          // wheel-hub work of the step
    double friction_brake_force_n;
    double road_load_n;
    double setpoint_speed_rad_s;
    double setpoint_acceleration_rad_s2;
    double shaft_torque_nm;       // measured torque used
    double accelerator;
    double brake;
    double speed_error_mps;       // driver: target minus actual speed
    double feed_forward_mps2;     // driver: feed-forward from the schedule (look-ahead)
    double error_integral_m;      // driver: integral of the speed error
    double demand_acceleration_mps2; // driver: acceleration demanded
    double demand_force_n;        // driver: wheel force demanded
    uint8 envelope;               // 0 inside, 1 excused (full accelerator), 2 outside
  };
};
";

/// OMG IDL of a tick's timing (schema `ptbd::Timing`, [`TickTiming`]).
pub const TIMING_IDL: &str = "module ptbd {
  // Timing of one tick of the real-time loop; all durations in ns.
  struct Timing {
    uint64 tick;                  // tick number from 0 (safe-stop ticks included)
    uint64 time_ns;               // test time at the tick
    uint64 jitter_ns;             // wake-up minus the absolute deadline
    uint64 compute_ns;            // wake-up to the end of the tick's work
    uint64 measurement_age_ns;    // age of the newest measurement at wake-up
    uint64 rtt_ns;                // set-point to its echo, for a new measurement; 0 = none
    uint8 missed;                 // 1 when the work ended after the next deadline
  };
};
";

/// JSON Schema of the event topic (an [`Alert`]: a fault, codes in docs/safety.md).
pub const EVENT_SCHEMA: &str = r#"{"title":"ptbd.Fault","type":"object","properties":{"code":{"type":"string","description":"stable snake_case code"},"message":{"type":"string"},"time_s":{"type":"number","description":"test time, s"},"step":{"type":"integer"}},"required":["code","message","time_s","step"]}"#;

/// JSON Schema of the warning topic (an [`Alert`] that stops nothing).
pub const WARNING_SCHEMA: &str = r#"{"title":"ptbd.Warning","type":"object","properties":{"code":{"type":"string","description":"stable snake_case code"},"message":{"type":"string"},"time_s":{"type":"number","description":"test time, s"},"step":{"type":"integer"}},"required":["code","message","time_s","step"]}"#;

/// Schema names of the fault topic, the first the one written (older recordings: the other).
pub const FAULT_SCHEMA_NAMES: [&str; 2] = ["ptbd.Fault", "ptbd.WatchdogEvent"];
/// Schema names of the warning topic, the first the one written.
pub const WARNING_SCHEMA_NAMES: [&str; 2] = ["ptbd.Warning", "ptbd.LimitWarning"];

/// JSON Schema of the transition topic (a [`Transition`]).
pub const TRANSITION_SCHEMA: &str = r#"{"title":"ptbd.Transition","type":"object","properties":{"from":{"type":"string"},"to":{"type":"string"},"cause":{"type":"string"},"test_time_s":{"type":"number","description":"test time, s"},"run_id":{"type":"integer"}},"required":["from","to","cause","test_time_s","run_id"]}"#;

/// A transition of the service's run state machine during a run (`ptbd serve`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// The state before (`ARMED`, …).
    pub from: String,
    /// The state after.
    pub to: String,
    /// What caused it (`start`, `stop`, `signal`, `end of the schedule`, a fault's reason).
    pub cause: String,
    /// Test time, s.
    pub test_time_s: f64,
    /// The run.
    pub run_id: u64,
}

/// One step as recorded (field order = [`STEP_IDL`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepRow {
    /// Step number.
    pub step: u64,
    /// Test time at the end of the step, s.
    pub time_s: f64,
    /// Step length, s.
    pub dt_s: f64,
    /// Target speed, m/s.
    pub target_speed_mps: f64,
    /// Target acceleration, m/s².
    pub target_acceleration_mps2: f64,
    /// Gradient, %.
    pub gradient_percent: f64,
    /// Vehicle speed, m/s.
    pub speed_mps: f64,
    /// Vehicle acceleration, m/s².
    pub acceleration_mps2: f64,
    /// Distance in the step, m.
    pub distance_m: f64,
    /// Wheel-hub force, N.
    pub wheel_force_n: f64,
    /// Wheel-hub power, W.
    pub wheel_power_w: f64,
    /// Wheel-hub work of the step, J.
    pub wheel_work_j: f64,
    /// Friction brake force, N.
    pub friction_brake_force_n: f64,
    /// Road load, N.
    pub road_load_n: f64,
    /// Dyno set-point, rad/s.
    pub setpoint_speed_rad_s: f64,
    /// Dyno set-point acceleration, rad/s².
    pub setpoint_acceleration_rad_s2: f64,
    /// Measured shaft torque, N·m.
    pub shaft_torque_nm: f64,
    /// Accelerator pedal, 0..1.
    pub accelerator: f64,
    /// Brake pedal, 0..1.
    pub brake: f64,
    /// Driver: target minus actual speed, m/s.
    pub speed_error_mps: f64,
    /// Driver: feed-forward acceleration, m/s².
    pub feed_forward_mps2: f64,
    /// Driver: integral of the speed error, m.
    pub error_integral_m: f64,
    /// Driver: acceleration demanded, m/s².
    pub demand_acceleration_mps2: f64,
    /// Driver: wheel force demanded, N.
    pub demand_force_n: f64,
    /// Envelope state: 0 inside, 1 excused, 2 outside.
    pub envelope: u8,
}

impl StepRow {
    /// The row of a step record.
    pub fn new(r: &StepRecord, dt_s: f64) -> Self {
        Self {
            step: r.command.step,
            time_s: r.time_s,
            dt_s,
            target_speed_mps: r.target.speed_mps,
            target_acceleration_mps2: r.target.acceleration_mps2,
            gradient_percent: r.target.gradient_percent,
            speed_mps: r.chassis.speed_mps,
            acceleration_mps2: r.chassis.acceleration_mps2,
            distance_m: r.chassis.distance_m,
            wheel_force_n: r.chassis.wheel_force_n,
            wheel_power_w: r.chassis.wheel_power_w,
            wheel_work_j: r.chassis.wheel_work_j,
            friction_brake_force_n: r.chassis.friction_brake_force_n,
            road_load_n: r.chassis.road_load_n,
            setpoint_speed_rad_s: r.command.setpoint_speed_rad_s,
            setpoint_acceleration_rad_s2: r.command.setpoint_acceleration_rad_s2,
            shaft_torque_nm: r.shaft_torque_nm,
            accelerator: r.command.pedals.accelerator,
            brake: r.command.pedals.brake,
            speed_error_mps: r.command.driver.speed_error_mps,
            feed_forward_mps2: r.command.driver.feed_forward_mps2,
            error_integral_m: r.command.driver.error_integral_m,
            demand_acceleration_mps2: r.command.driver.demand_acceleration_mps2,
            demand_force_n: r.command.driver.demand_force_n,
            envelope: match r.envelope {
                EnvelopeState::Inside => 0,
                EnvelopeState::Excused => 1,
                EnvelopeState::Outside => 2,
            },
        }
    }
}

/// Which bed transport ran a run, and at what rate: what its recording and its summary say.
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// `lockstep`, `inproc` or `realtime`.
    pub mode: String,
    /// Bed id.
    pub bed: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// The run's id (0: none).
    pub run_id: u64,
}

/// What a recording says about its run (the `ptbd.run` metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMeta {
    /// Schedule name.
    pub schedule: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Rated power, kW.
    pub rated_power_kw: f64,
    /// Control step, s.
    pub dt_s: f64,
    /// Speed tolerance.
    pub tolerance: Tolerance,
    /// Bed id.
    pub bed: String,
    /// `lockstep`, `inproc` or `realtime`.
    pub mode: String,
    /// ptbd version.
    pub version: String,
    /// The run configuration (TOML), for the record.
    pub config: String,
    /// Drivetrain of the chassis model (`ptbd replay` rebuilds the controller from it; absent in
    /// recordings made before replay existed).
    pub drivetrain: Option<Drivetrain>,
    /// The closed-loop driver; absent when recorded pedals were replayed (`--replay-pedals`) or
    /// in recordings made before replay existed.
    pub driver: Option<DriverConfig>,
    /// The run's id (0 in recordings made before runs had one).
    pub run_id: u64,
    /// Whether the run is for certification, as decided before it began: the configuration's
    /// `certification` and, where they ran (`ptbd run`), the pre-test checks. Absent in
    /// recordings made before the pre-test checks existed.
    pub certification: Option<bool>,
    /// Why not for certification (`certification = false`, or the first failed pre-test
    /// check), as the summary says it; `None`: for certification, or a recording made before
    /// the reason was kept.
    pub not_for_certification: Option<String>,
    /// SHA-256 of `config` (lowercase hex); the recorder sets it from the configuration it
    /// records. Absent in recordings made before manifests existed.
    pub config_sha256: Option<String>,
    /// SHA-256 of the `schedule.csv` attachment ([`schedule_sha256`]); the recorder sets it
    /// from the schedule it attaches. Absent in recordings made before manifests existed.
    pub schedule_sha256: Option<String>,
}

impl RunMeta {
    /// The metadata of the run `info` of `config` (`replayed_pedals`: the driver was replaced by
    /// recorded pedals).
    pub fn new(
        controller: &Controller,
        info: &RunInfo,
        config: &RunConfig,
        replayed_pedals: bool,
    ) -> Self {
        Self {
            schedule: controller.schedule().name().to_owned(),
            rate_hz: info.rate_hz,
            rated_power_kw: controller.vehicle().rated_power_kw,
            dt_s: controller.dt_s(),
            tolerance: config.tolerance,
            bed: info.bed.clone(),
            mode: info.mode.clone(),
            version: env!("CARGO_PKG_VERSION").to_owned(),
            config: config.to_toml(),
            drivetrain: Some(config.drivetrain),
            driver: (!replayed_pedals).then(|| config.driver.clone()),
            run_id: info.run_id,
            certification: Some(config.certification),
            not_for_certification: ptbd_core::outcome::not_for_certification(
                config.certification,
                &[],
            ),
            config_sha256: None,
            schedule_sha256: None,
        }
    }
}

/// Something to record.
#[derive(Debug, Clone)]
pub enum Event {
    /// A control step.
    Step(StepRow),
    /// Powertrain telemetry.
    Telemetry(PowertrainTelemetry),
    /// The timing of a real-time tick.
    Timing(TickTiming),
    /// A state message the loop published.
    State(DaemonState),
    /// Loop statistics the loop published.
    LoopStatistics(LoopStatistics),
    /// A fault stopped the run (or an E-stop came during a stop under way).
    Fault(Alert),
    /// A warning was raised.
    Warning(Alert),
    /// The service's state machine moved.
    Transition(Transition),
}

/// A topic of the recording, and of the live view (`ptbd serve`'s `[foxglove]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Topic {
    /// `daemon/step`: [`StepRow`], `ptbd::Step`.
    Step,
    /// `powertrain/telemetry`: the protocol's message.
    Telemetry,
    /// `daemon/timing`: [`TickTiming`], `ptbd::Timing`.
    Timing,
    /// `daemon/state`: the protocol's message.
    State,
    /// `daemon/loop`: the protocol's message.
    Loop,
    /// `daemon/event`: a fault, the controlled stop's cause (JSON).
    Fault,
    /// `daemon/warning`: a limit warning (JSON).
    Warning,
    /// `daemon/transition`: the service's run state machine moved (JSON).
    Transition,
}

/// Where a topic goes and how its messages are encoded: the one source of the recording's
/// channels and the live view's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSchema {
    /// The topic (`ptb/v1/<bed>/...`, the Zenoh key where there is one).
    pub topic: String,
    /// The schema's name (`ptbd::Step`, `ptb::DaemonState`, …).
    pub schema_name: &'static str,
    /// `omgidl` or `jsonschema`.
    pub schema_encoding: &'static str,
    /// The schema's text.
    pub schema: &'static str,
    /// `cdr` or `json`.
    pub message_encoding: &'static str,
}

impl TopicSchema {
    /// A protocol message on its key: the protocol's IDL, CDR.
    pub fn protocol<M: Message>(bed: &str) -> Self {
        Self {
            topic: keys::key::<M>(bed),
            schema_name: M::TYPE_NAME,
            schema_encoding: "omgidl",
            schema: ptb_protocol::IDL,
            message_encoding: "cdr",
        }
    }

    fn daemon(bed: &str, name: &str, schema_name: &'static str, idl: &'static str) -> Self {
        Self {
            topic: format!("{}/{bed}/daemon/{name}", keys::PREFIX),
            schema_name,
            schema_encoding: "omgidl",
            schema: idl,
            message_encoding: "cdr",
        }
    }

    fn json(bed: &str, name: &str, schema_name: &'static str, schema: &'static str) -> Self {
        Self {
            schema_encoding: "jsonschema",
            message_encoding: "json",
            ..Self::daemon(bed, name, schema_name, schema)
        }
    }
}

impl Topic {
    /// Every topic, in the order of the recording's channels.
    pub const ALL: [Topic; 8] = [
        Topic::Step,
        Topic::Telemetry,
        Topic::Timing,
        Topic::State,
        Topic::Loop,
        Topic::Fault,
        Topic::Warning,
        Topic::Transition,
    ];

    /// The topic's name and schema for `bed`.
    pub fn schema(self, bed: &str) -> TopicSchema {
        match self {
            Topic::Step => TopicSchema::daemon(bed, "step", "ptbd::Step", STEP_IDL),
            Topic::Telemetry => TopicSchema::protocol::<PowertrainTelemetry>(bed),
            Topic::Timing => TopicSchema::daemon(bed, "timing", "ptbd::Timing", TIMING_IDL),
            Topic::State => TopicSchema::protocol::<DaemonState>(bed),
            Topic::Loop => TopicSchema::protocol::<LoopStatistics>(bed),
            Topic::Fault => TopicSchema::json(bed, "event", FAULT_SCHEMA_NAMES[0], EVENT_SCHEMA),
            Topic::Warning => {
                TopicSchema::json(bed, "warning", WARNING_SCHEMA_NAMES[0], WARNING_SCHEMA)
            }
            Topic::Transition => {
                TopicSchema::json(bed, "transition", "ptbd.Transition", TRANSITION_SCHEMA)
            }
        }
    }
}

impl Event {
    /// The event's topic, its time (test time, s) and its message, as recorded.
    pub fn encode(&self) -> Result<(Topic, f64, Vec<u8>), EncodeError> {
        Ok(match self {
            Event::Step(row) => (Topic::Step, row.time_s, cdr(row)),
            Event::Telemetry(t) => (Topic::Telemetry, t.bed_time_s, ptb_protocol::encode(t)),
            Event::Timing(t) => (Topic::Timing, t.time_ns as f64 / 1e9, cdr(t)),
            Event::State(m) => (Topic::State, m.test_time_s, ptb_protocol::encode(m)),
            Event::LoopStatistics(m) => (Topic::Loop, m.test_time_s, ptb_protocol::encode(m)),
            Event::Fault(e) => (Topic::Fault, e.time_s, json(e)?),
            Event::Warning(e) => (Topic::Warning, e.time_s, json(e)?),
            Event::Transition(t) => (Topic::Transition, t.test_time_s, json(t)?),
        })
    }
}

/// The schedule as a recording attaches it (`schedule.csv`: knots in SI, full precision).
fn schedule_csv(schedule: &Schedule) -> String {
    let mut s = String::from("time_s,speed_mps,gradient_percent\n");
    for (t, v, g) in schedule.points() {
        s.push_str(&format!("{t:?},{v:?},{g:?}\n"));
    }
    s
}

/// SHA-256 (lowercase hex) of `schedule` as a recording attaches it (`schedule.csv`).
pub fn schedule_sha256(schedule: &Schedule) -> String {
    sha256_hex(schedule_csv(schedule).as_bytes())
}

/// SHA-256 of `bytes`, lowercase hex (what a recording and a run's manifest hold).
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// An event that cannot be encoded as recorded: its JSON serialisation failed (a fault, a
/// warning or a transition; the CDR and protocol records cannot fail).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct EncodeError(#[from] serde_json::Error);

fn json<T: Serialize>(value: &T) -> Result<Vec<u8>, EncodeError> {
    Ok(serde_json::to_vec(value)?)
}

fn cdr<T: Serialize>(value: &T) -> Vec<u8> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    // Serializing plain structs of numbers cannot fail.
    out.extend(cdr_encoding::to_vec::<T, LittleEndian>(value).unwrap_or_default());
    out
}

/// The text of an error of the `mcap` crate, with the I/O error behind it (`No space left on
/// device`).
fn mcap_text(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => format!("I/O error: {io}"),
        e => e.to_string(),
    }
}

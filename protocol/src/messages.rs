//! The message types, their common [`Header`] and the [`Message`] trait.
//!
//! Field order here *is* the wire order: every struct is encoded field by
//! field as plain CDR (see [`crate::codec`] and `idl/ptb.idl`). Units are SI
//! and part of each field name.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::flags::{present, status};
use crate::wire::Wire;
use crate::{DecodeError, DriveMode, RunPhase, SetpointMode, PROTOCOL_VERSION};

/// The first field of every message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Header {
    /// [`PROTOCOL_VERSION`] of the sender; a receiver rejects any other value.
    pub protocol_version: u16,
    /// Message counter of the publisher on this key, incremented by one per
    /// message; a gap reveals lost messages. (Named `sequence_number`: `sequence` is a
    /// reserved word of OMG IDL.)
    pub sequence_number: u64,
    /// Wall-clock time of publication, in ns since the UNIX epoch (UTC);
    /// 0 in virtual-time runs.
    pub publish_time_ns: u64,
}

impl Header {
    /// A header of the current [`PROTOCOL_VERSION`].
    pub fn new(sequence_number: u64, publish_time_ns: u64) -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            sequence_number,
            publish_time_ns,
        }
    }
}

/// Transport priority of a message class, highest first (Zenoh's `Priority` of the same
/// name; the protocol names it so that every binding maps it the same way).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QosPriority {
    /// Control traffic: set-points, pedals, measurements.
    RealTime,
    /// Telemetry of the powertrain.
    DataHigh,
    /// Status for monitors.
    Data,
}

/// How a message travels: its priority, whether it is sent at once without batching
/// (`express`), and whether a congested link drops it instead of blocking the publisher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Transport priority.
    pub priority: QosPriority,
    /// Sent at once, never batched with other messages.
    pub express: bool,
    /// A congested link drops the message rather than blocking the publisher.
    pub drop_when_congested: bool,
}

impl Qos {
    /// Set-points, pedals and measurements: a late control sample is worse than a lost one.
    pub const CONTROL: Qos = Qos {
        priority: QosPriority::RealTime,
        express: true,
        drop_when_congested: true,
    };
    /// Powertrain telemetry.
    pub const TELEMETRY: Qos = Qos {
        priority: QosPriority::DataHigh,
        express: false,
        drop_when_congested: true,
    };
    /// Daemon state, view and loop statistics for monitors.
    pub const STATUS: Qos = Qos {
        priority: QosPriority::Data,
        express: false,
        drop_when_congested: true,
    };
}

/// A message of the protocol: its IDL type name, the key suffix it is
/// published on, and its own range checks.
///
/// The trait is sealed: the message set is the closed list of this crate.
pub trait Message: Serialize + DeserializeOwned + Wire {
    /// The IDL `module::struct` name, e.g. `"ptb::DynoSetpoint"`; this is the
    /// MCAP schema name for the `omgidl` schema [`IDL`](crate::IDL).
    const TYPE_NAME: &'static str;
    /// The key expression suffix after `ptb/v1/<bed>/`, e.g. `"dyno/setpoint"`.
    const KEY_SUFFIX: &'static str;
    /// How the message travels (docs/protocol.md, section 2): the protocol's QoS table.
    const QOS: Qos;

    /// The message's header.
    fn header(&self) -> &Header;

    /// Range and finiteness checks beyond the encoding: every `f64` finite,
    /// times non-negative, pedals in `0..=1`, no unknown flag bits, ...
    /// (the rules of each message are listed on its type).
    ///
    /// [`decode`](crate::decode) calls this; a sender may call it before
    /// [`encode`](crate::encode), which does not.
    fn validate(&self) -> Result<(), DecodeError>;
}

/// Dynamometer speed set-point, published by the daemon every control step.
///
/// Validation: every `f64` finite, `test_time_s >= 0`, `hold_s` in
/// `0..=1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "crate::wire::DynoSetpointWire")]
pub struct DynoSetpoint {
    /// Common header.
    pub header: Header,
    /// Test (cycle) time this set-point belongs to, in s since the start of the run.
    pub test_time_s: f64,
    /// Demanded shaft speed in rad/s.
    pub speed_rad_s: f64,
    /// Demanded shaft acceleration in rad/s² (feed-forward for the dyno controller).
    pub acceleration_rad_s2: f64,
    /// How long the bed holds this set-point before the next one, s.
    ///
    /// In lock-step (virtual time) runs the bed advances its simulation by
    /// exactly this much and then answers with the measurement at the end of
    /// the hold; in real-time runs it is the nominal loop period (the
    /// set-point holds until the next arrives) and a dyno may ignore it.
    pub hold_s: f64,
    /// What the dyno is asked to do.
    pub mode: SetpointMode,
    /// The daemon run this set-point belongs to (0: none, e.g. a probe between runs). A bed
    /// binds to one run and refuses set-points of another.
    pub run_id: u64,
}

/// Dynamometer measurement, published by the bed in answer to set-points.
///
/// Validation: every `f64` finite, `bed_time_s >= 0`, `status` has no bit
/// outside [`status`](crate::status).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DynoMeasurement {
    /// Common header.
    pub header: Header,
    /// `header.sequence_number` of the latest set-point the bed had applied when
    /// measuring (in lock-step: the set-point this measurement answers).
    pub setpoint_sequence: u64,
    /// Bed time of the measurement in s since the start of the run.
    pub bed_time_s: f64,
    /// Measured shaft torque in N·m, positive when the powertrain drives the dyno.
    pub shaft_torque_nm: f64,
    /// Measured shaft speed in rad/s.
    pub speed_rad_s: f64,
    /// Bit flags of [`status`](crate::status); [`status::OK`] is 0.
    pub status: u32,
    /// The daemon run the bed is bound to (the `run_id` of the set-points it follows; 0:
    /// none). A daemon refuses measurements of another run.
    pub run_id: u64,
}

/// Driver commands (pedals and drive selector), published by the daemon
/// every control step.
///
/// Validation: every `f64` finite, `test_time_s >= 0`, `accelerator` and
/// `brake` in `0..=1`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "crate::wire::DriverPedalsWire")]
pub struct DriverPedals {
    /// Common header.
    pub header: Header,
    /// Test (cycle) time these commands belong to, in s since the start of the run.
    pub test_time_s: f64,
    /// Accelerator pedal position, fraction `0..=1` (1 = fully pressed).
    pub accelerator: f64,
    /// Brake pedal position, fraction `0..=1` (1 = fully pressed).
    pub brake: f64,
    /// Drive selector.
    pub drive_mode: DriveMode,
    /// The daemon run these commands belong to (0: none).
    pub run_id: u64,
}

/// Powertrain signals measured at the bed, published by the bed.
///
/// Groups of fields are optional: [`present`](Self::present) says which
/// carry data, and the fields of an absent group are zero.
///
/// Validation: every `f64` finite, `bed_time_s >= 0`, no unknown bit in
/// `present`, `storage_soc` in `0..=1` when [`present::STORAGE`] is set, and
/// the fields of every absent group zero.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PowertrainTelemetry {
    /// Common header.
    pub header: Header,
    /// Bed time of the sample in s since the start of the run.
    pub bed_time_s: f64,
    /// Bit flags of [`present`](crate::present).
    pub present: u32,
    /// Energy storage state of charge, fraction `0..=1`.
    pub storage_soc: f64,
    /// Energy storage terminal voltage in V.
    pub storage_voltage_v: f64,
    /// Energy storage current in A, positive when discharging.
    pub storage_current_a: f64,
    /// Energy held by the storage in J (at open-circuit voltage; falls when discharging):
    /// its change over a run is the storage's net energy change (spec section 8).
    pub storage_energy_j: f64,
    /// Engine crankshaft speed in rad/s.
    pub engine_speed_rad_s: f64,
    /// Engine torque in N·m.
    pub engine_torque_nm: f64,
    /// Electric machine speed in rad/s.
    pub emachine_speed_rad_s: f64,
    /// Electric machine torque in N·m, positive when motoring.
    pub emachine_torque_nm: f64,
    /// Engaged gear: 0 neutral, negative reverse.
    pub gear: i8,
    /// True while a gear shift is in progress.
    pub shifting: bool,
    /// The daemon run the bed is bound to (as in [`DynoMeasurement::run_id`]; 0: none). A
    /// daemon refuses telemetry of another run.
    pub run_id: u64,
}

/// The daemon's run state, published for monitoring and recording.
///
/// Validation: every `f64` finite, `test_time_s >= 0`,
/// `target_speed_mps >= 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "crate::wire::DaemonStateWire")]
pub struct DaemonState {
    /// Common header.
    pub header: Header,
    /// Current run phase.
    pub phase: RunPhase,
    /// Test (cycle) time in s since the start of the run.
    pub test_time_s: f64,
    /// Cycle target vehicle speed in m/s.
    pub target_speed_mps: f64,
    /// Simulated vehicle speed in m/s.
    pub vehicle_speed_mps: f64,
    /// Road gradient in percent (100 · rise / run), positive uphill.
    pub gradient_percent: f64,
    /// Force at the wheels in N, positive when propelling.
    pub wheel_force_n: f64,
    /// Power at the wheels in W, positive when propelling.
    pub wheel_power_w: f64,
    /// Accumulated positive system work in J since the start of the run.
    pub system_work_j: f64,
    /// Control steps executed since the start of the run.
    pub steps: u64,
    /// Received messages rejected by decoding or validation since start.
    pub rejected_messages: u64,
    /// The run this state belongs to (`ptbd serve` assigns one at `load`, `ptbd run` at its
    /// start; 0: no run yet).
    pub run_id: u64,
}

/// Four order statistics of one loop quantity, in µs.
///
/// Carried in [`LoopStatistics`]; on the wire four `double`s in this order
/// (IDL `ptb::Percentiles`, 32 bytes). All zero while there is no sample.
///
/// Validation (as part of its message): every value finite and `>= 0`, and
/// `p50 <= p99 <= p999 <= max`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest value.
    pub max: f64,
}

/// Timing of the daemon's real-time control loop, published by the daemon
/// about once per second during real-time runs (not in lock-step runs).
///
/// Counters and percentiles cover the run so far, from its first control
/// step: a lost message loses nothing, and the last one sums up the run.
///
/// Validation: every `f64` finite and `>= 0`, `rate_hz` in `(0, 100000]`,
/// and each [`Percentiles`] monotone (`p50 <= p99 <= p999 <= max`); a
/// violation is reported as `OutOfRange` with the field named as in
/// `"jitter_us.p99"` (the first value below its predecessor).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopStatistics {
    /// Common header.
    pub header: Header,
    /// Test (cycle) time of publication, in s since the start of the run.
    pub test_time_s: f64,
    /// Nominal control loop rate in Hz (1 / loop period).
    pub rate_hz: f64,
    /// Control steps executed since the start of the run.
    pub steps: u64,
    /// Control steps since the start of the run that missed their deadline:
    /// the step was not done when the next step's deadline passed.
    pub missed_deadlines: u64,
    /// Step start minus its absolute deadline, µs (how late steps start).
    pub jitter_us: Percentiles,
    /// Time spent computing a step, µs.
    pub compute_us: Percentiles,
    /// Age of the newest measurement when a step used it, µs.
    pub measurement_age_us: Percentiles,
    /// Round-trip time from a set-point's publication to the first
    /// measurement that echoes it (`setpoint_sequence`), µs.
    pub rtt_us: Percentiles,
    /// The run these statistics belong to.
    pub run_id: u64,
}

impl DynoSetpoint {
    /// A probe: hold 0 s, mode `IDLE`, run 0 (between runs). A lock-step bed answers it at once
    /// with its present state (and the run going on, if one is), without advancing its time.
    pub fn probe(header: Header) -> Self {
        Self {
            header,
            test_time_s: 0.0,
            speed_rad_s: 0.0,
            acceleration_rad_s2: 0.0,
            hold_s: 0.0,
            mode: SetpointMode::Idle,
            run_id: 0,
        }
    }
}

impl Message for DynoSetpoint {
    const TYPE_NAME: &'static str = "ptb::DynoSetpoint";
    const KEY_SUFFIX: &'static str = "dyno/setpoint";
    const QOS: Qos = Qos::CONTROL;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        non_negative("test_time_s", self.test_time_s)?;
        finite("speed_rad_s", self.speed_rad_s)?;
        finite("acceleration_rad_s2", self.acceleration_rad_s2)?;
        within("hold_s", self.hold_s, 0.0, MAX_HOLD_S)
    }
}

impl Message for DynoMeasurement {
    const TYPE_NAME: &'static str = "ptb::DynoMeasurement";
    const KEY_SUFFIX: &'static str = "dyno/measurement";
    const QOS: Qos = Qos::CONTROL;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        non_negative("bed_time_s", self.bed_time_s)?;
        finite("shaft_torque_nm", self.shaft_torque_nm)?;
        finite("speed_rad_s", self.speed_rad_s)?;
        known_bits("status", self.status, status::KNOWN)
    }
}

impl Message for DriverPedals {
    const TYPE_NAME: &'static str = "ptb::DriverPedals";
    const KEY_SUFFIX: &'static str = "driver/pedals";
    const QOS: Qos = Qos::CONTROL;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        non_negative("test_time_s", self.test_time_s)?;
        fraction("accelerator", self.accelerator)?;
        fraction("brake", self.brake)
    }
}

impl Message for PowertrainTelemetry {
    const TYPE_NAME: &'static str = "ptb::PowertrainTelemetry";
    const KEY_SUFFIX: &'static str = "powertrain/telemetry";
    const QOS: Qos = Qos::TELEMETRY;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        non_negative("bed_time_s", self.bed_time_s)?;
        known_bits("present", self.present, present::KNOWN)?;
        let storage = Group::new(self.present, present::STORAGE);
        storage.check("storage_soc", self.storage_soc)?;
        if storage.present {
            fraction("storage_soc", self.storage_soc)?;
        }
        storage.check("storage_voltage_v", self.storage_voltage_v)?;
        storage.check("storage_current_a", self.storage_current_a)?;
        storage.check("storage_energy_j", self.storage_energy_j)?;
        let engine = Group::new(self.present, present::ENGINE);
        engine.check("engine_speed_rad_s", self.engine_speed_rad_s)?;
        engine.check("engine_torque_nm", self.engine_torque_nm)?;
        let emachine = Group::new(self.present, present::EMACHINE);
        emachine.check("emachine_speed_rad_s", self.emachine_speed_rad_s)?;
        emachine.check("emachine_torque_nm", self.emachine_torque_nm)?;
        let gear = Group::new(self.present, present::GEAR);
        gear.check("gear", f64::from(self.gear))?;
        gear.check("shifting", f64::from(u8::from(self.shifting)))
    }
}

impl DaemonState {
    /// The state of a daemon in `phase` with no run data yet (every quantity 0).
    pub fn empty(header: Header, phase: RunPhase, run_id: u64) -> Self {
        Self {
            header,
            phase,
            test_time_s: 0.0,
            target_speed_mps: 0.0,
            vehicle_speed_mps: 0.0,
            gradient_percent: 0.0,
            wheel_force_n: 0.0,
            wheel_power_w: 0.0,
            system_work_j: 0.0,
            steps: 0,
            rejected_messages: 0,
            run_id,
        }
    }
}

impl Message for DaemonState {
    const TYPE_NAME: &'static str = "ptb::DaemonState";
    const KEY_SUFFIX: &'static str = "daemon/state";
    const QOS: Qos = Qos::STATUS;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        non_negative("test_time_s", self.test_time_s)?;
        non_negative("target_speed_mps", self.target_speed_mps)?;
        finite("vehicle_speed_mps", self.vehicle_speed_mps)?;
        finite("gradient_percent", self.gradient_percent)?;
        finite("wheel_force_n", self.wheel_force_n)?;
        finite("wheel_power_w", self.wheel_power_w)?;
        finite("system_work_j", self.system_work_j)
    }
}

/// The names `"<field>.p50"`, `"<field>.p99"`, `"<field>.p999"` and
/// `"<field>.max"` of the members of a [`Percentiles`] field.
macro_rules! percentile_fields {
    ($field:literal) => {
        [
            concat!($field, ".p50"),
            concat!($field, ".p99"),
            concat!($field, ".p999"),
            concat!($field, ".max"),
        ]
    };
}

impl Message for LoopStatistics {
    const TYPE_NAME: &'static str = "ptb::LoopStatistics";
    const KEY_SUFFIX: &'static str = "daemon/loop";
    const QOS: Qos = Qos::STATUS;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        non_negative("test_time_s", self.test_time_s)?;
        finite("rate_hz", self.rate_hz)?;
        if !(self.rate_hz > 0.0 && self.rate_hz <= MAX_RATE_HZ) {
            return Err(DecodeError::OutOfRange {
                field: "rate_hz",
                value: self.rate_hz,
            });
        }
        self.jitter_us.check(percentile_fields!("jitter_us"))?;
        self.compute_us.check(percentile_fields!("compute_us"))?;
        self.measurement_age_us
            .check(percentile_fields!("measurement_age_us"))?;
        self.rtt_us.check(percentile_fields!("rtt_us"))
    }
}

/// Largest accepted [`LoopStatistics::rate_hz`], Hz.
const MAX_RATE_HZ: f64 = 100_000.0;

impl Percentiles {
    /// Every value finite and non-negative, then each at least its
    /// predecessor; `fields` names `p50`, `p99`, `p999`, `max`.
    fn check(&self, fields: [&'static str; 4]) -> Result<(), DecodeError> {
        let values = [self.p50, self.p99, self.p999, self.max];
        for (field, value) in fields.into_iter().zip(values) {
            non_negative(field, value)?;
        }
        for (pair, &field) in values.windows(2).zip(&fields[1..]) {
            if pair[1] < pair[0] {
                return Err(DecodeError::OutOfRange {
                    field,
                    value: pair[1],
                });
            }
        }
        Ok(())
    }
}

/// Largest accepted [`DynoSetpoint::hold_s`], s.
const MAX_HOLD_S: f64 = 1.0;

pub(crate) fn finite(field: &'static str, value: f64) -> Result<(), DecodeError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(DecodeError::NonFinite { field })
    }
}

pub(crate) fn within(
    field: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), DecodeError> {
    finite(field, value)?;
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(DecodeError::OutOfRange { field, value })
    }
}

pub(crate) fn non_negative(field: &'static str, value: f64) -> Result<(), DecodeError> {
    within(field, value, 0.0, f64::MAX)
}

pub(crate) fn fraction(field: &'static str, value: f64) -> Result<(), DecodeError> {
    within(field, value, 0.0, 1.0)
}

fn known_bits(field: &'static str, bits: u32, known: u32) -> Result<(), DecodeError> {
    if bits & !known == 0 {
        Ok(())
    } else {
        Err(DecodeError::OutOfRange {
            field,
            value: f64::from(bits),
        })
    }
}

/// An optional group of [`PowertrainTelemetry`] fields.
struct Group {
    present: bool,
}

impl Group {
    fn new(present_bits: u32, flag: u32) -> Self {
        Self {
            present: present_bits & flag != 0,
        }
    }

    /// A field must be finite, and zero when its group is absent.
    fn check(&self, field: &'static str, value: f64) -> Result<(), DecodeError> {
        finite(field, value)?;
        if self.present || value == 0.0 {
            Ok(())
        } else {
            Err(DecodeError::OutOfRange { field, value })
        }
    }
}

/// A received message and its monotonic receive time, as a receiver keeps the newest one
/// (not a wire type).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<M> {
    /// The message.
    pub msg: M,
    /// When it arrived, monotonic ns.
    pub received_ns: u64,
}

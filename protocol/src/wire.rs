//! How each message is read off the wire before its enums are checked.
//!
//! Private to the crate (this is what seals [`Message`](crate::Message)):
//! messages with `uint8` enums are first read into a mirror with raw `u8`
//! fields, so an unknown value becomes a typed
//! [`DecodeError::InvalidEnum`](crate::DecodeError::InvalidEnum) rather than
//! a serde message string.

use serde::de::DeserializeOwned;
use serde::Deserialize;

use crate::{
    DaemonState, DecodeError, DriverPedals, DynoMeasurement, DynoSetpoint, Header, LoopStatistics,
    PowertrainTelemetry,
};

/// The wire representation of a message and its conversion.
pub trait Wire: Sized {
    /// What CDR deserializes (same layout as the message).
    type Repr: DeserializeOwned;
    /// The message of a decoded representation; rejects unknown enum values.
    fn from_repr(repr: Self::Repr) -> Result<Self, DecodeError>;
}

/// Implements [`Wire`] for a message without enum fields.
macro_rules! wire_is_self {
    ($($message:ty),+) => {$(
        impl Wire for $message {
            type Repr = Self;
            fn from_repr(repr: Self) -> Result<Self, DecodeError> {
                Ok(repr)
            }
        }
    )+};
}
wire_is_self!(DynoMeasurement, PowertrainTelemetry, LoopStatistics);

/// Implements [`Wire`] for a message read through a raw mirror.
macro_rules! wire_via_mirror {
    ($($message:ty => $mirror:ty),+) => {$(
        impl Wire for $message {
            type Repr = $mirror;
            fn from_repr(repr: $mirror) -> Result<Self, DecodeError> {
                repr.try_into()
            }
        }
    )+};
}
wire_via_mirror!(
    DynoSetpoint => DynoSetpointWire,
    DriverPedals => DriverPedalsWire,
    DaemonState => DaemonStateWire
);

/// [`DynoSetpoint`] with `mode` as its raw `u8`.
#[derive(Deserialize)]
pub struct DynoSetpointWire {
    header: Header,
    test_time_s: f64,
    speed_rad_s: f64,
    acceleration_rad_s2: f64,
    hold_s: f64,
    mode: u8,
    run_id: u64,
}

impl TryFrom<DynoSetpointWire> for DynoSetpoint {
    type Error = DecodeError;
    fn try_from(raw: DynoSetpointWire) -> Result<Self, DecodeError> {
        Ok(Self {
            header: raw.header,
            test_time_s: raw.test_time_s,
            speed_rad_s: raw.speed_rad_s,
            acceleration_rad_s2: raw.acceleration_rad_s2,
            hold_s: raw.hold_s,
            mode: raw.mode.try_into()?,
            run_id: raw.run_id,
        })
    }
}

/// [`DriverPedals`] with `drive_mode` as its raw `u8`.
#[derive(Deserialize)]
pub struct DriverPedalsWire {
    header: Header,
    test_time_s: f64,
    accelerator: f64,
    brake: f64,
    drive_mode: u8,
    run_id: u64,
}

impl TryFrom<DriverPedalsWire> for DriverPedals {
    type Error = DecodeError;
    fn try_from(raw: DriverPedalsWire) -> Result<Self, DecodeError> {
        Ok(Self {
            header: raw.header,
            test_time_s: raw.test_time_s,
            accelerator: raw.accelerator,
            brake: raw.brake,
            drive_mode: raw.drive_mode.try_into()?,
            run_id: raw.run_id,
        })
    }
}

/// [`DaemonState`] with `phase` as its raw `u8`.
#[derive(Deserialize)]
pub struct DaemonStateWire {
    header: Header,
    phase: u8,
    test_time_s: f64,
    target_speed_mps: f64,
    vehicle_speed_mps: f64,
    gradient_percent: f64,
    wheel_force_n: f64,
    wheel_power_w: f64,
    system_work_j: f64,
    steps: u64,
    rejected_messages: u64,
    run_id: u64,
}

impl TryFrom<DaemonStateWire> for DaemonState {
    type Error = DecodeError;
    fn try_from(raw: DaemonStateWire) -> Result<Self, DecodeError> {
        Ok(Self {
            header: raw.header,
            phase: raw.phase.try_into()?,
            test_time_s: raw.test_time_s,
            target_speed_mps: raw.target_speed_mps,
            vehicle_speed_mps: raw.vehicle_speed_mps,
            gradient_percent: raw.gradient_percent,
            wheel_force_n: raw.wheel_force_n,
            wheel_power_w: raw.wheel_power_w,
            system_work_j: raw.system_work_j,
            steps: raw.steps,
            rejected_messages: raw.rejected_messages,
            run_id: raw.run_id,
        })
    }
}

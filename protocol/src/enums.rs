//! The `uint8` enumerations carried in messages.
//!
//! On the wire each is a single `uint8` (IDL `octet`-sized, no alignment);
//! the named values are IDL constants in `idl/ptb.idl`. Unknown values are
//! rejected with [`DecodeError::InvalidEnum`].

use serde::{Deserialize, Serialize};

use crate::DecodeError;

/// Declares a `#[repr(u8)]` enum that (de)serializes as its `u8` value and
/// whose `TryFrom<u8>` names the message field it is carried in.
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident in field $field:literal {
            $( $(#[$variant_meta:meta])* $variant:ident = $value:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(into = "u8", try_from = "u8")]
        #[repr(u8)]
        pub enum $name {
            $( $(#[$variant_meta])* $variant = $value, )+
        }

        impl From<$name> for u8 {
            fn from(value: $name) -> u8 {
                value as u8
            }
        }

        impl TryFrom<u8> for $name {
            type Error = DecodeError;

            /// Maps the raw value; an unknown one is
            #[doc = concat!("`DecodeError::InvalidEnum { field: \"", $field, "\", .. }`.")]
            fn try_from(value: u8) -> Result<Self, DecodeError> {
                match value {
                    $( $value => Ok(Self::$variant), )+
                    _ => Err(DecodeError::InvalidEnum { field: $field, value }),
                }
            }
        }
    };
}

wire_enum! {
    /// What the dynamometer is asked to do (`DynoSetpoint.mode`).
    pub enum SetpointMode in field "mode" {
        /// Follow `speed_rad_s` / `acceleration_rad_s2` (normal operation).
        Speed = 0,
        /// Ramp the shaft to standstill at the bed's safe deceleration and hold;
        /// the speed fields are informative only.
        SafeStop = 1,
        /// Dyno unpowered / freewheeling; the speed fields are ignored.
        Idle = 2,
    }
}

wire_enum! {
    /// The driver's drive selector (`DriverPedals.drive_mode`).
    pub enum DriveMode in field "drive_mode" {
        /// Powertrain off; pedals are ignored.
        Off = 0,
        /// Powertrain ready (ignition on), no traction requested.
        Ready = 1,
        /// Drive: the powertrain follows the pedals.
        Drive = 2,
    }
}

wire_enum! {
    /// The daemon's run phase (`DaemonState.phase`): the state of `ptbd serve`'s run state
    /// machine, also of a single `ptbd run`.
    pub enum RunPhase in field "phase" {
        /// No test loaded.
        Idle = 0,
        /// A test is loaded and validated.
        Loaded = 1,
        /// The test cycle is running.
        Running = 2,
        /// The controlled stop is in progress (stop, abort, signal, or a fault).
        Stopping = 3,
        /// The schedule was driven to its end.
        Finished = 4,
        /// The run ended by a fault (watchdog, lost bed, a limit); the test is invalid.
        Faulted = 5,
        /// The pre-checks passed; the test starts on command.
        Armed = 6,
        /// The run was stopped before its end (stop, abort, signal); the result is incomplete.
        Stopped = 7,
    }
}

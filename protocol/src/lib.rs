//! The ptbd wire contract: message types, key expressions and their CDR
//! encoding, shared by the test-bed daemon, the bed (simulated or real) and
//! lab clients in other languages.
//!
//! No I/O, no clock, no threads: this crate only says what the bytes on each
//! key are. The contract for implementers in other languages is
//! `docs/protocol.md`; the schema is [`IDL`] (OMG IDL 4, `idl/ptb.idl`).
//!
//! ```
//! use ptb_protocol::{decode, encode, keys, DynoSetpoint, Header, SetpointMode};
//!
//! let setpoint = DynoSetpoint {
//!     header: Header::new(7, 0),
//!     test_time_s: 1.5,
//!     speed_rad_s: 42.0,
//!     acceleration_rad_s2: 0.5,
//!     hold_s: 0.001,
//!     mode: SetpointMode::Speed,
//!     run_id: 1,
//! };
//! let bytes = encode(&setpoint);
//! assert_eq!(bytes.len(), 76);
//! assert_eq!(decode::<DynoSetpoint>(&bytes), Ok(setpoint));
//! assert_eq!(keys::key::<DynoSetpoint>("bed1"), "ptb/v1/bed1/dyno/setpoint");
//! ```

#![warn(missing_docs)]

mod codec;
mod enums;
mod error;
mod flags;
pub mod keys;
mod limits;
mod messages;
pub mod precondition;
mod session;
mod view;
mod wire;

pub use codec::{decode, encode, encode_into};
pub use enums::{DriveMode, RunPhase, SetpointMode};
pub use error::DecodeError;
pub use flags::{present, status};
pub use limits::{
    MAX_BED_QUERY_BYTES, MAX_CONTROL_REQUEST_BYTES, MAX_MESSAGE_SIZE_BYTES, MAX_TEST_CONFIG_BYTES,
};
pub use messages::{
    DaemonState, DriverPedals, DynoMeasurement, DynoSetpoint, Header, LoopStatistics, Message,
    Percentiles, PowertrainTelemetry, Qos, QosPriority, Stamped,
};
pub use session::{NoEndpoint, ZenohConfig};
pub use view::DaemonView;

/// Version of this protocol, carried in every [`Header`] and in the key
/// prefix ([`keys::PREFIX`]). A receiver rejects any other version.
pub const PROTOCOL_VERSION: u16 = 1;

/// Largest payload accepted by [`decode`] (bytes); larger is
/// [`DecodeError::Oversized`].
pub const MAX_PAYLOAD_BYTES: usize = 4096;

/// The OMG IDL 4 schema of every message (`idl/ptb.idl`), for MCAP schema
/// encoding `omgidl` with schema names [`Message::TYPE_NAME`].
pub const IDL: &str = include_str!("../idl/ptb.idl");

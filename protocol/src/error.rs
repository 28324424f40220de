//! The typed reasons a payload is rejected by [`decode`](crate::decode).

/// Why a received payload was rejected.
///
/// A receiver never acts on a rejected message: it drops it, counts it and
/// reports it (see `docs/protocol.md`, "Validation").
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The payload is longer than [`MAX_PAYLOAD_BYTES`](crate::MAX_PAYLOAD_BYTES);
    /// it was not parsed at all.
    #[error("payload of {len} bytes exceeds the maximum of {max} bytes")]
    Oversized {
        /// Length of the received payload in bytes.
        len: usize,
        /// The accepted maximum in bytes.
        max: usize,
    },

    /// The payload ends before the message does.
    #[error("payload of {len} bytes is too short for this message")]
    Truncated {
        /// Length of the received payload in bytes.
        len: usize,
    },

    /// The 2-byte encapsulation identifier is neither CDR_LE (`00 01`) nor
    /// CDR_BE (`00 00`).
    #[error(
        "unsupported encapsulation identifier {:02x} {:02x}; expected 00 01 (CDR_LE) or 00 00 (CDR_BE)",
        found[0],
        found[1]
    )]
    Encapsulation {
        /// The first two bytes of the payload.
        found: [u8; 2],
    },

    /// The header carries a protocol version this build does not speak.
    #[error("protocol version {found} is not supported; expected {expected}")]
    WrongVersion {
        /// `protocol_version` found in the header.
        found: u16,
        /// [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION) of this build.
        expected: u16,
    },

    /// A floating-point field is NaN or infinite.
    #[error("field `{field}` is not finite")]
    NonFinite {
        /// Name of the field, as in the IDL.
        field: &'static str,
    },

    /// A field is finite (or an integer) but outside its allowed range, or
    /// carries bits/data the contract forbids.
    #[error("field `{field}` = {value} is out of range")]
    OutOfRange {
        /// Name of the field, as in the IDL.
        field: &'static str,
        /// The offending value (integers are converted exactly to `f64`).
        value: f64,
    },

    /// A `uint8` enumeration field carries a value with no named constant.
    #[error("field `{field}` has unknown enumeration value {value}")]
    InvalidEnum {
        /// Name of the field, as in the IDL.
        field: &'static str,
        /// The unknown raw value.
        value: u8,
    },

    /// The CDR body could not be deserialized for another reason (for
    /// example a `boolean` byte that is neither 0 nor 1).
    #[error("malformed CDR payload: {0}")]
    Malformed(String),

    /// Bytes follow the message beyond the tolerated alignment padding.
    #[error("{extra} unexpected bytes after the end of the message")]
    TrailingBytes {
        /// Number of bytes after the end of the message body.
        extra: usize,
    },
}

//! The protocol's size bounds: what a process takes from the network at most. Every session
//! `ptb_zenoh::open` opens sets Zenoh's `transport/link/rx/max_message_size` to
//! [`MAX_MESSAGE_SIZE_BYTES`] (the shipped and generated `configs/zenoh/*.json5` state the same
//! figure), so a larger message is dropped by the transport — fragment by fragment, before it
//! is ever whole in memory — and every queryable checks its payload's size against its own
//! bound before it copies or parses it.

/// Largest test configuration a `load` request carries inline (`config_toml`), bytes: 256 KiB,
/// about 50 times the largest shipped test configuration (`configs/daemon/realtime.toml`,
/// 5.5 kB with its comments).
pub const MAX_TEST_CONFIG_BYTES: usize = 256 * 1024;

/// Largest control request `ptbd serve` reads, bytes: a `load` with an inline test
/// configuration of [`MAX_TEST_CONFIG_BYTES`], JSON-escaped (valid TOML has no control
/// character but the tab, so escaping at most doubles it: `"`, `\`, newline and tab take two
/// bytes each), plus 4 KiB for the request's other fields (`command`, `source`).
pub const MAX_CONTROL_REQUEST_BYTES: usize = 2 * MAX_TEST_CONFIG_BYTES + 4096;

/// Largest query to a bed (`precondition`, bed-sim's `sim/fault`), bytes: one JSON object of a
/// few hundred bytes; 4 KiB, as the CDR messages ([`crate::MAX_PAYLOAD_BYTES`]).
pub const MAX_BED_QUERY_BYTES: usize = 4096;

/// The largest message a session receives (`transport/link/rx/max_message_size`), bytes:
/// 1 MiB. Derived from the largest message of the protocol, a control request with an inline
/// test configuration ([`MAX_CONTROL_REQUEST_BYTES`], 516 KiB), with Zenoh's own framing
/// (under 1 KiB) and a margin of about two: rounded up to the power of two. Every other
/// message is far smaller: the CDR messages at most 4 KiB, a status reply with its 32 alarms
/// and 32 warnings under 64 KiB. Zenoh's default is 1 GiB: a read-only client could make a
/// daemon hold that much per query.
pub const MAX_MESSAGE_SIZE_BYTES: usize = 1024 * 1024;

const _: () = assert!(MAX_CONTROL_REQUEST_BYTES + 1024 <= MAX_MESSAGE_SIZE_BYTES);

//! ptb-zenoh: the Zenoh edge of the ptbd protocol, shared by the daemon, bed-sim and tools.
//!
//! Every process opens its session through [`open`] with a [`ZenohConfig`] (the `[zenoh]`
//! section of its TOML), declares publishers with [`publisher`] (the protocol's QoS for the
//! message type, [`ptb_protocol::Message::QOS`], so no caller spells a priority), subscribes
//! with [`subscribe`] (the payload's length is checked before it is copied, then decoded and
//! validated), declares or watches liveliness tokens with [`liveliness`], and asks or answers
//! the JSON API of `ptbd serve` with [`query`]. Message headers carry [`header_time_ns`]. What
//! a session takes from the network is bounded ([`ptb_protocol::MAX_MESSAGE_SIZE_BYTES`] and
//! the bounds beside it).

#![warn(missing_docs)]

mod config;
pub mod liveliness;
pub mod loopback;
pub mod query;
mod typed;

pub use config::{
    is_loopback, open, session_config, unguarded_endpoint, validate, SessionError,
    PLACEHOLDER_PASSWORD,
};
/// The `[zenoh]` section [`open`] takes (plain data, in the protocol crate so configurations
/// parse without Zenoh).
pub use ptb_protocol::ZenohConfig;
pub use typed::{decode_sample, publisher, raw_publisher, subscribe, subscribe_any, Publisher};

/// The endpoints `session` listens on, as others reach them (`tcp/127.0.0.1:40123`: the port
/// the operating system gave a listener on port 0, not the 0).
pub fn listening_locators(session: &zenoh::Session) -> Vec<String> {
    use zenoh::Wait;
    session
        .info()
        .locators()
        .wait()
        .into_iter()
        .map(|l| l.to_string())
        .collect()
}

/// Wall-clock time for message headers, ns since the UNIX epoch (0 before 1970); never used
/// in any result.
pub fn header_time_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

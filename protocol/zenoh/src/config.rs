//! Session configuration: a peer with explicit endpoints and no multicast scouting, so nothing
//! leaves the endpoints a lab configures (tests use 127.0.0.1 with ports of their own, so they
//! run in parallel).

use serde::{Deserialize, Serialize};
use zenoh::{Config, Session, Wait};

/// The `[zenoh]` section of a daemon or bed configuration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
}

impl Default for ZenohConfig {
    /// The daemon's default: listen on `tcp/127.0.0.1:7447`.
    fn default() -> Self {
        Self::listening(vec!["tcp/127.0.0.1:7447".into()])
    }
}

impl ZenohConfig {
    /// A session that listens on `listen` and connects nowhere.
    pub fn listening(listen: Vec<String>) -> Self {
        Self {
            listen,
            connect: Vec::new(),
        }
    }

    /// A session that connects to `connect` and listens nowhere.
    pub fn connecting(connect: Vec<String>) -> Self {
        Self {
            listen: Vec::new(),
            connect,
        }
    }

    /// Checks the section; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), String> {
        if self.listen.is_empty() && self.connect.is_empty() {
            return Err("zenoh: give at least one endpoint in `listen` or `connect`".into());
        }
        session_config(self).map(|_| ())
    }
}

/// The Zenoh configuration of a [`ZenohConfig`].
pub fn session_config(zenoh: &ZenohConfig) -> Result<Config, String> {
    let mut config = Config::default();
    let list = |v: &[String]| {
        let quoted: Vec<String> = v.iter().map(|s| format!("{s:?}")).collect();
        format!("[{}]", quoted.join(","))
    };
    let settings = [
        ("mode", "\"peer\"".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("listen/endpoints", list(&zenoh.listen)),
        ("connect/endpoints", list(&zenoh.connect)),
    ];
    for (key, value) in settings {
        config
            .insert_json5(key, &value)
            .map_err(|e| format!("zenoh {key} = {value}: {e}"))?;
    }
    Ok(config)
}

/// Opens a session with [`session_config`].
pub fn open(zenoh: &ZenohConfig) -> Result<Session, String> {
    let config = session_config(zenoh)?;
    zenoh::open(config).wait().map_err(|e| {
        format!(
            "cannot open the Zenoh session (listen {:?}, connect {:?}): {e}",
            zenoh.listen, zenoh.connect
        )
    })
}

/// `tcp/127.0.0.1:<port>` with a port that was free a moment ago (for demos, benches and
/// tests that run side by side).
pub fn loopback_endpoint() -> std::io::Result<String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_section_needs_an_endpoint_and_valid_ones() {
        assert!(ZenohConfig::default().validate().is_ok());
        let none = ZenohConfig::listening(vec![]);
        assert!(none
            .validate()
            .unwrap_err()
            .contains("at least one endpoint"));
        let endpoint = loopback_endpoint().unwrap();
        assert!(endpoint.starts_with("tcp/127.0.0.1:"), "{endpoint}");
        assert!(ZenohConfig::connecting(vec![endpoint]).validate().is_ok());
    }
}

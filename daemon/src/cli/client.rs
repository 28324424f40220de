//! Where the client tools (`ptbd ctl`, `ptbd monitor`) meet the daemons: a daemon's endpoint
//! directly, or the lab's router with a Zenoh client configuration (role, credentials, TLS).

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use ptb_zenoh::ZenohConfig;

/// The daemon's default endpoint.
const DEFAULT_CONNECT: &str = "tcp/127.0.0.1:7447";

/// `--connect` and `--zenoh-config`.
#[derive(clap::Args, Debug, Clone)]
pub struct Connect {
    /// Zenoh endpoint of a daemon or of the lab's router (without either option:
    /// tcp/127.0.0.1:7447).
    #[arg(long)]
    connect: Option<String>,
    /// Zenoh JSON5 client configuration of the lab's router, credentials and TLS:
    /// configs/zenoh/operator.json5 for `ptbd ctl`, monitor.json5 for `ptbd monitor` and
    /// `ptbd web`; `--connect` replaces its endpoints.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
}

impl Connect {
    /// The session's section.
    fn section(&self) -> ZenohConfig {
        let connect = match (&self.connect, &self.zenoh_config) {
            (Some(endpoint), _) => vec![endpoint.clone()],
            (None, Some(_)) => Vec::new(),
            (None, None) => vec![DEFAULT_CONNECT.to_owned()],
        };
        let section = ZenohConfig::connecting(connect);
        match &self.zenoh_config {
            Some(file) => section.with_file(file),
            None => section,
        }
    }

    /// Opens the session.
    pub fn open(&self) -> Result<zenoh::Session> {
        ptb_zenoh::open(&self.section()).map_err(|e| anyhow!(e))
    }

    /// Where the session goes, for messages.
    pub fn describe(&self) -> String {
        match (&self.connect, &self.zenoh_config) {
            (Some(endpoint), _) => endpoint.clone(),
            (None, Some(file)) => format!("the endpoints of {}", file.display()),
            (None, None) => DEFAULT_CONNECT.to_owned(),
        }
    }
}

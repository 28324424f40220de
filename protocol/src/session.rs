//! The `[zenoh]` section of a daemon or bed configuration as plain data: where a session
//! listens and connects, and the Zenoh file it takes. Opening a session from it (and checking
//! its file and endpoints, which takes Zenoh) is `ptb_zenoh`'s.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The daemon's endpoint when a section names none and no Zenoh file.
const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// The `[zenoh]` section of a daemon or bed configuration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, from = "Section")]
pub struct ZenohConfig {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (with a Zenoh file: empty keeps the
    /// file's).
    pub listen: Vec<String>,
    /// Endpoints to connect to (with a Zenoh file: empty keeps the file's).
    pub connect: Vec<String>,
    /// A Zenoh JSON5 configuration file (`configs/zenoh/`); a relative path is resolved by
    /// [`ZenohConfig::resolve_against`] (the TOML file's directory).
    pub config: Option<PathBuf>,
}

/// The section as written: a missing `listen` is the default only without a Zenoh file.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Section {
    listen: Option<Vec<String>>,
    #[serde(default)]
    connect: Vec<String>,
    config: Option<PathBuf>,
}

impl From<Section> for ZenohConfig {
    fn from(s: Section) -> Self {
        let listen = match (s.listen, &s.config) {
            (Some(listen), _) => listen,
            (None, Some(_)) => Vec::new(),
            (None, None) => vec![DEFAULT_LISTEN.into()],
        };
        Self {
            listen,
            connect: s.connect,
            config: s.config,
        }
    }
}

impl Default for ZenohConfig {
    /// The daemon's default: listen on `tcp/127.0.0.1:7447`.
    fn default() -> Self {
        Self::listening(vec![DEFAULT_LISTEN.into()])
    }
}

/// A `[zenoh]` section with neither an endpoint nor a Zenoh file ([`ZenohConfig::validate`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("zenoh: give at least one endpoint in `listen` or `connect`, or a `config` file")]
pub struct NoEndpoint;

impl ZenohConfig {
    /// A session that listens on `listen` and connects nowhere.
    pub fn listening(listen: Vec<String>) -> Self {
        Self {
            listen,
            connect: Vec::new(),
            config: None,
        }
    }

    /// A session that connects to `connect` and listens nowhere.
    pub fn connecting(connect: Vec<String>) -> Self {
        Self {
            listen: Vec::new(),
            connect,
            config: None,
        }
    }

    /// The same section with a Zenoh file (its endpoints kept unless the section names some).
    pub fn with_file(mut self, file: impl Into<PathBuf>) -> Self {
        self.config = Some(file.into());
        self
    }

    /// Resolves a relative Zenoh file against `dir` (the directory of the TOML that names it).
    pub fn resolve_against(&mut self, dir: &Path) {
        if let Some(file) = self.config.as_mut().filter(|f| f.is_relative()) {
            *file = dir.join(&*file);
        }
    }

    /// Checks what the section says by itself (the error names the field and the rule); its
    /// Zenoh file and endpoints are checked where sessions are opened (`ptb_zenoh::validate`).
    pub fn validate(&self) -> Result<(), NoEndpoint> {
        if self.listen.is_empty() && self.connect.is_empty() && self.config.is_none() {
            return Err(NoEndpoint);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_section_without_endpoint_or_file_is_refused() {
        let none = ZenohConfig {
            listen: Vec::new(),
            connect: Vec::new(),
            config: None,
        };
        assert_eq!(none.validate(), Err(NoEndpoint));
    }
}

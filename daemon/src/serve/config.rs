//! The service's configuration (`configs/daemon/serve.toml`): which bed, the Zenoh session, the
//! clock and where runs go. Every error names the field and the rule.

use std::path::{Path, PathBuf};

use ptb_zenoh::ZenohConfig;
use ptbd_core::realtime::limits::Limits;
use ptbd_core::realtime::RealtimeOptions;
use serde::{Deserialize, Serialize};

use crate::config::ConfigError;

/// The bed a service controls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeBed {
    /// Bed id in the key expressions (`ptb/v1/<id>/...`).
    pub id: String,
    /// How long a lock-step bed may take to answer a step, ms.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
}

fn default_timeout_ms() -> u64 {
    2000
}

/// Which clock drives the service's runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ServeClock {
    /// The real-time loop against a live bed (the default).
    Realtime,
    /// Virtual time, each step answered by the bed (simulation labs, CI).
    Lockstep,
}

/// How runs are run and kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeRun {
    /// The clock of every run.
    #[serde(default = "default_clock")]
    pub clock: ServeClock,
    /// Where each run gets its directory `<UTC time>-<bed>-<run id>/`.
    pub data_dir: PathBuf,
    /// How often `daemon/state` is published, in every state, Hz.
    #[serde(default = "default_state_rate_hz")]
    pub state_rate_hz: f64,
}

fn default_clock() -> ServeClock {
    ServeClock::Realtime
}

fn default_state_rate_hz() -> f64 {
    20.0
}

/// The live view in Foxglove (`[foxglove]`; without the section, off).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeFoxglove {
    /// Where the Foxglove WebSocket server listens: an IP address and port
    /// (`127.0.0.1:8765`; port 0: any free port).
    pub listen: String,
}

impl ServeFoxglove {
    /// The address to listen on, or the rule `listen` breaks.
    pub fn address(&self) -> Result<std::net::SocketAddr, String> {
        self.listen.parse().map_err(|_| {
            format!(
                "foxglove.listen = {:?} must be an IP address and a port, e.g. \"127.0.0.1:8765\"",
                self.listen
            )
        })
    }
}

/// A service's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeConfig {
    /// The bed.
    pub bed: ServeBed,
    /// The Zenoh session.
    #[serde(default)]
    pub zenoh: ZenohConfig,
    /// Runs.
    pub run: ServeRun,
    /// The real-time loop (rate and duration come from each test).
    #[serde(default)]
    pub realtime: RealtimeOptions,
    /// The bed's limits; a test's own never loosen them (each run takes the stricter).
    #[serde(default)]
    pub limits: Limits,
    /// The live view in Foxglove; `None`: off.
    #[serde(default)]
    pub foxglove: Option<ServeFoxglove>,
    /// The lab's safety gateway.
    #[serde(default)]
    pub safety: ServeSafety,
}

/// `[safety]`: what the service asks of the lab's safety gateway (docs/safety.md).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeSafety {
    /// The gateway must declare `ptb/v1/<bed>/alive/safety`: `arm` and `start` are refused
    /// without it, and its loss while a test is in motion is an E-stop.
    #[serde(default)]
    pub require_gateway: bool,
}

impl ServeConfig {
    /// Parses and checks TOML text; `source` names the file in messages. Every rule broken is
    /// in the error, one per line.
    pub fn parse(text: &str, source: &str) -> Result<Self, ConfigError> {
        let config: Self =
            toml::from_str(text).map_err(|e| ConfigError(format!("{source}: {e}")))?;
        let errors = config.errors();
        if errors.is_empty() {
            Ok(config)
        } else {
            Err(ConfigError(
                errors
                    .iter()
                    .map(|e| format!("{source}: {e}"))
                    .collect::<Vec<_>>()
                    .join("\n"),
            ))
        }
    }

    /// Reads, parses and checks a file; a relative `data_dir` is resolved against the file's
    /// directory.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError(format!("cannot read {}: {e}", path.display())))?;
        let mut config = Self::parse(&text, &path.display().to_string())?;
        config
            .zenoh
            .resolve_against(path.parent().unwrap_or(Path::new(".")));
        if config.run.data_dir.is_relative() {
            config.run.data_dir = path
                .parent()
                .unwrap_or(Path::new("."))
                .join(&config.run.data_dir);
        }
        Ok(config)
    }

    /// Every rule the configuration breaks.
    pub fn errors(&self) -> Vec<String> {
        let mut errors = Vec::new();
        if let Err(e) = ptb_protocol::keys::validate_bed_id(&self.bed.id) {
            errors.push(format!("bed.id: {e}"));
        }
        if !(1..=60_000).contains(&self.bed.timeout_ms) {
            errors.push(format!(
                "bed.timeout_ms = {} must be in 1-60000",
                self.bed.timeout_ms
            ));
        }
        if let Err(e) = self.zenoh.validate() {
            errors.push(e);
        }
        let r = self.run.state_rate_hz;
        if !(r.is_finite() && (1.0..=100.0).contains(&r)) {
            errors.push(format!("run.state_rate_hz = {r} must be in 1-100 Hz"));
        }
        if let Some(Err(e)) = self.foxglove.as_ref().map(ServeFoxglove::address) {
            errors.push(e);
        }
        if self.run.data_dir.as_os_str().is_empty() {
            errors.push("run.data_dir must name a directory".into());
        }
        // The loop's own settings, at the rate of any valid test.
        if let Err(e) = (RealtimeOptions {
            rate_hz: 1000.0,
            limits: self.limits,
            ..self.realtime.clone()
        })
        .validate()
        {
            errors.push(e);
        }
        errors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_service_configs_are_valid() {
        for text in [
            include_str!("../../../configs/daemon/serve.toml"),
            include_str!("../../../configs/daemon/serve-lockstep.toml"),
        ] {
            let c = ServeConfig::parse(text, "shipped").unwrap();
            assert_eq!(c.bed.id, "bed1");
            assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_owned()]);
            assert_eq!(c.foxglove, None, "the live view is off unless asked for");
        }
    }

    #[test]
    fn every_broken_rule_is_named_at_once() {
        let text = "[bed]\nid = \"a/b\"\ntimeout_ms = 0\n[zenoh]\nlisten = []\n[run]\ndata_dir = \"x\"\nstate_rate_hz = 0\n[realtime]\nmax_measurement_age_ms = -1\n";
        let e = ServeConfig::parse(text, "s.toml").unwrap_err().0;
        for field in [
            "bed.id",
            "bed.timeout_ms",
            "at least one endpoint",
            "run.state_rate_hz",
            "realtime.max_measurement_age_ms",
        ] {
            assert!(e.contains(field), "{field}: {e}");
        }
        assert_eq!(e.lines().count(), 5, "{e}");
        let e = ServeConfig::parse(
            "[bed]\nid = \"b\"\n[run]\ndata_dir = \"x\"\nclock = \"fast\"\n",
            "s",
        )
        .unwrap_err();
        assert!(e.0.contains("clock"), "{e}");
    }

    #[test]
    fn the_live_view_listens_on_an_ip_address_and_port() {
        let base = "[bed]\nid = \"b\"\n[run]\ndata_dir = \"x\"\n";
        let live = ServeConfig::parse(
            &format!("{base}[foxglove]\nlisten = \"0.0.0.0:8765\"\n"),
            "s",
        )
        .unwrap()
        .foxglove
        .unwrap();
        assert_eq!(live.address().unwrap().port(), 8765);
        for listen in ["localhost:8765", "127.0.0.1", "127.0.0.1:70000", ""] {
            let e = ServeConfig::parse(
                &format!("{base}[foxglove]\nlisten = {listen:?}\n"),
                "s.toml",
            )
            .unwrap_err()
            .0;
            assert_eq!(
                e,
                format!("s.toml: foxglove.listen = {listen:?} must be an IP address and a port, e.g. \"127.0.0.1:8765\"")
            );
        }
    }
}

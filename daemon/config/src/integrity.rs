//! The `[integrity]` section of a test's or a service's configuration: the key that signs every
//! run's manifest (the manifest itself is `ptbd`'s `integrity`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// `[integrity]` of a run's or a service's configuration.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegrityConfig {
    /// The ed25519 private key (PKCS#8 PEM, `ptbd keygen`) that signs every manifest; a
    /// relative path is relative to the configuration file. None: manifests are not signed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signing_key: Option<PathBuf>,
}

impl IntegrityConfig {
    /// Whether nothing is configured (the section is left out of a recorded configuration).
    pub fn is_empty(&self) -> bool {
        self.signing_key.is_none()
    }

    /// Resolves a relative key file against `dir` (the configuration file's directory).
    pub fn resolve_against(&mut self, dir: &Path) {
        if let Some(key) = self.signing_key.as_mut().filter(|k| k.is_relative()) {
            *key = dir.join(&*key);
        }
    }
}

//! Edge: what only Zenoh can check of a configuration's `[zenoh]` section, which ptbd-config
//! parses without it: its Zenoh file and endpoints ([`ptb_zenoh::validate`]) and, for a
//! service, whether it reaches off this host with no access control guarding it.

use std::path::Path;

use ptbd_config::run::{ConfigError, RunConfig};
use ptbd_config::serve::ServeConfig;

/// The rule a test's `[zenoh]` breaks, if it breaks one.
pub fn test_errors(config: &RunConfig) -> Vec<String> {
    section_errors(&config.zenoh)
}

/// Every rule a service's `[zenoh]` breaks.
pub fn service_errors(config: &ServeConfig) -> Vec<String> {
    let mut errors = section_errors(&config.zenoh);
    if let (Ok(Some(endpoint)), false) = (
        ptb_zenoh::unguarded_endpoint(&config.zenoh),
        config.insecure,
    ) {
        errors.push(format!(
            "zenoh: {endpoint:?} leaves this host, and no access control guards the session: \
             name a client file of the lab's router in `[zenoh] config` (`ptbd zenoh-config`, \
             docs/deployment.md), or write `insecure = true` to serve anyone who reaches it"
        ));
    }
    errors
}

fn section_errors(zenoh: &ptb_protocol::ZenohConfig) -> Vec<String> {
    ptb_zenoh::validate(zenoh)
        .err()
        .into_iter()
        .map(|e| e.to_string())
        .collect()
}

/// [`RunConfig::load`], then [`test_errors`]; every error names the file.
pub fn load_test(path: &Path) -> Result<RunConfig, ConfigError> {
    let config = RunConfig::load(path)?;
    named(path, test_errors(&config)).map(|()| config)
}

/// [`ServeConfig::load`], then [`service_errors`]; every error names the file.
pub fn load_service(path: &Path) -> Result<ServeConfig, ConfigError> {
    let config = ServeConfig::load(path)?;
    named(path, service_errors(&config)).map(|()| config)
}

/// `errors`, one per line, each named by the file `path`; `Ok` when there are none.
fn named(path: &Path, errors: Vec<String>) -> Result<(), ConfigError> {
    ConfigError::of_all(path.display(), &errors).map_or(Ok(()), Err)
}

//! One module per subcommand.

#[cfg(feature = "sim")]
pub mod bench;
pub mod check_config;
pub mod client;
pub mod ctl;
pub mod cycle;
#[cfg(feature = "sim")]
pub mod demo;
pub mod family;
pub mod monitor;
pub mod rated_power;
pub mod replay;
pub mod report;
pub mod run;
pub mod serve;
pub mod session;
pub mod vehicle;
pub mod verify;
pub mod web;
pub mod zenoh_config;

use std::path::Path;

use anyhow::{anyhow, Result};
use ptbd::integrity::{self, Run};
use ptbd_core::vehicle::GenericVehicle;

/// The daemon's Zenoh session for bed `bed_id`, and a log line of where it listens (the port
/// the OS gave a listener on port 0 included), for whoever connects to it.
pub fn open_daemon_session(zenoh: &ptb_zenoh::ZenohConfig, bed_id: &str) -> Result<zenoh::Session> {
    let session = ptb_zenoh::open(zenoh).map_err(|e| anyhow!(e))?;
    tracing::info!(
        bed = bed_id,
        listening = ?ptb_zenoh::listening_locators(&session),
        "zenoh session open"
    );
    Ok(session)
}

/// Writes the run directory's manifest (signed with `run.config`'s `[integrity] signing_key`)
/// and says where.
pub fn seal(dir: &Path, run: &Run) -> Result<()> {
    let path = integrity::seal(dir, run, run.config.integrity.signing_key.as_deref())
        .map_err(|e| anyhow!("manifest: {e}"))?;
    println!("manifest written to {}", path.display());
    Ok(())
}

/// The generic vehicle, with the CLI's wording for a bad rated power.
pub fn vehicle_for(rated_power_kw: f64) -> Result<GenericVehicle> {
    GenericVehicle::from_rated_power_kw(rated_power_kw)
        .map_err(|e| anyhow::anyhow!("--rated-power-kw: {e}"))
}

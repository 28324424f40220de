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
pub mod web;

use anyhow::Result;
use ptbd_core::vehicle::GenericVehicle;

/// The generic vehicle, with the CLI's wording for a bad rated power.
pub fn vehicle_for(rated_power_kw: f64) -> Result<GenericVehicle> {
    GenericVehicle::from_rated_power_kw(rated_power_kw)
        .map_err(|e| anyhow::anyhow!("--rated-power-kw: {e}"))
}

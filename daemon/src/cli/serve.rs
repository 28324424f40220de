//! `ptbd serve`: the daemon as a lab service (see `ptbd::serve`).

use std::path::PathBuf;

use anyhow::{Context, Result};

/// Arguments of `ptbd serve`.
#[derive(clap::Args)]
pub struct Args {
    /// Service configuration (TOML, see configs/daemon/serve.toml).
    #[arg(long)]
    config: PathBuf,
}

/// Runs the service until SIGINT or SIGTERM.
pub fn run(args: &Args) -> Result<()> {
    let config = ptbd::zenoh_checks::load_service(&args.config)?;
    let stop = ptbd::runner::stop_on_signals().context("cannot handle SIGINT/SIGTERM")?;
    ptbd::serve::serve(config, &stop)
}

//! `bed-sim`: the simulated bed as its own process on Zenoh.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;

use clap::Parser;

/// Simulated dynamometer with a simulated powertrain, answering a ptbd daemon over Zenoh.
#[derive(Parser)]
#[command(version, about)]
struct Args {
    /// bed-sim configuration (TOML, see configs/bed-sim/).
    #[arg(long)]
    config: PathBuf,
    /// Bed id in the key expressions (`ptb/v1/<id>/...`).
    #[arg(long, default_value = "bed1")]
    bed_id: String,
    /// Zenoh endpoints to connect to (the daemon listens on tcp/127.0.0.1:7447 by default).
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: Vec<String>,
    /// Zenoh endpoints to listen on.
    #[arg(long)]
    listen: Vec<String>,
}

fn run(args: &Args) -> Result<(), String> {
    ptb_protocol::keys::validate_bed_id(&args.bed_id).map_err(|e| format!("--bed-id: {e}"))?;
    let text = std::fs::read_to_string(&args.config)
        .map_err(|e| format!("cannot read {}: {e}", args.config.display()))?;
    let config = bed_sim::BedConfig::from_toml_str(&text)
        .map_err(|e| format!("{}: {e}", args.config.display()))?;
    let bed = bed_sim::Bed::new(&config).map_err(|e| format!("{}: {e}", args.config.display()))?;
    let session = bed_sim::net::open(&args.listen, &args.connect)?;
    eprintln!(
        "bed-sim: bed `{}` ({:.0} kW) serving lock-step on Zenoh",
        args.bed_id,
        bed.rated_power_w() / 1e3
    );
    let stop = AtomicBool::new(false);
    let stats = bed_sim::node::serve_lockstep(&session, &args.bed_id, bed, &stop)?;
    eprintln!(
        "bed-sim: {} steps, {} messages rejected",
        stats.steps, stats.rejected
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

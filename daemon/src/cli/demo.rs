//! `ptbd demo`: the whole method with one command. The simulated bed (embedded parallel
//! hybrid) runs in this process on its own Zenoh session; the daemon drives it over Zenoh on
//! 127.0.0.1 in lock-step through the embedded default schedule.

use std::path::PathBuf;

use anyhow::{anyhow, Result};
use ptb_zenoh::ZenohConfig;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd_config::bed::BedSection;
use ptbd_config::run::{LoopConfig, RunConfig};
use ptbd_record::RunInfo;
use ptbd_record::RunMeta;

/// The embedded simulated bed.
const BED_CONFIG: &str = include_str!("../../../configs/bed-sim/parallel-hybrid.toml");

/// Arguments of `ptbd demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory for summary.json.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Control rate, Hz (100-10000).
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Schedule name or file (default: the official WHVC when installed, else the C-WTVC with
    /// Minicycle gradients).
    #[arg(long, default_value = "default")]
    schedule: String,
}

/// The embedded bed and its rated power, kW (to 0.1 kW: the declared rated power).
pub fn embedded_bed() -> Result<(bed_sim::BedConfig, f64)> {
    let config =
        bed_sim::BedConfig::from_toml_str(BED_CONFIG).map_err(|e| anyhow!("embedded bed: {e}"))?;
    let rated_w = bed_sim::Bed::new(&config)
        .map_err(|e| anyhow!("{e}"))?
        .rated_power_w();
    Ok((config, (rated_w / 100.0).round() / 10.0))
}

/// The run configuration of a daemon beside the embedded bed `bed_id`, listening on a
/// loopback port the operating system chooses; checked.
pub fn embedded_run_config(
    rated_power_kw: f64,
    schedule: &str,
    rate_hz: f64,
    bed_id: &str,
) -> Result<RunConfig> {
    let config = RunConfig {
        schedule: schedule.to_owned(),
        control_loop: LoopConfig { rate_hz },
        bed: BedSection {
            id: bed_id.to_owned(),
            ..BedSection::default()
        },
        zenoh: ZenohConfig::listening(vec![ptb_zenoh::loopback::ANY_LOOPBACK_PORT.into()]),
        ..RunConfig::new(rated_power_kw)
    };
    config.validate().map_err(|e| anyhow!("{e}"))?;
    Ok(config)
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let (bed_config, rated_power_kw) = embedded_bed()?;
    let config = embedded_run_config(rated_power_kw, &args.schedule, args.rate_hz, "demo")?;
    let mut controller = super::run::controller_for(&config)?;
    let daemon = ptb_zenoh::open(&config.zenoh).map_err(|e| anyhow!(e))?;
    let endpoint = ptb_zenoh::loopback::listening_endpoint(&daemon).map_err(|e| anyhow!(e))?;
    println!("ptbd demo: {} on a simulated parallel hybrid ({rated_power_kw:.0} kW), lock-step over Zenoh at {endpoint}", controller.schedule().name());
    let bed = bed_sim_node::spawn::lockstep(
        &bed_config,
        &ZenohConfig::connecting(vec![endpoint]),
        "demo",
    )
    .map_err(|e| anyhow!("bed: {e}"))?;
    let result = ZenohLockstep::connect(&daemon, "demo", config.bed.timeout())
        .map_err(anyhow::Error::from)
        .and_then(|mut link| {
            let info = RunInfo {
                mode: "lockstep".into(),
                bed: "demo".into(),
                rate_hz: config.control_loop.rate_hz,
                run_id: ptbd::runner::new_run_id(),
            };
            let meta = RunMeta::new(&controller, &info, &config, false);
            super::session::execute(
                &mut controller,
                &mut link,
                &info,
                &config.loop_options(),
                &args.out,
                meta,
                ptbd::cycle::Judge::of(&config),
                false,
            )
        });
    // A bed error explains a daemon timeout, so it is reported first.
    let stats = bed.finish().map_err(|e| anyhow!("bed: {e}"))?;
    let summary = result?;
    let raw = super::bench::ping_pong(1000.0, 2.0, 0)?
        .rtt
        .percentiles_us();
    let step_us = summary.wall_time_s / summary.steps as f64 * 1e6;
    println!(
        "lock-step: {step_us:.0} µs per step (two messages out, two back, plus the bed's physics); \
         raw Zenoh round trip on this machine (1 kHz pings, 2 s): p50 {:.0} µs, p99 {:.0} µs",
        raw.p50, raw.p99
    );
    println!(
        "bed-sim answered {} steps ({} repeats), rejected {} messages; daemon rejected {}",
        stats.steps, stats.repeated, stats.rejected, summary.rejected_messages
    );
    Ok(())
}

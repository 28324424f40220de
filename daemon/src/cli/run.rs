//! `ptbd run`: a configured run against a bed in process or over Zenoh in lock-step.

use std::path::PathBuf;

use super::session;
use anyhow::{anyhow, Context, Result};
use clap::ValueEnum;
use ptbd::config::RunConfig;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::record::{Recorder, RunMeta};
use ptbd::runner::{self, RunInfo};
use ptbd_core::controller::Controller;
use ptbd_core::driver::{Driver, ReplayDriver};
use ptbd_core::realtime::RealtimeOptions;

/// How the bed is reached.
#[derive(Clone, Copy, ValueEnum)]
pub enum BedMode {
    /// Any bed on the configured Zenoh endpoints, virtual time.
    Lockstep,
    /// bed-sim linked into this process (`bed.sim_config`).
    Inproc,
}

/// Which clock drives the run.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Clock {
    /// Virtual time: each step waits for the bed's answer.
    Lockstep,
    /// Wall clock: the loop runs at its rate on its own thread against a live bed.
    Realtime,
}

/// Arguments of `ptbd run`.
#[derive(clap::Args)]
pub struct Args {
    /// Run configuration (TOML, see configs/daemon/).
    #[arg(long)]
    config: PathBuf,
    /// How the bed is reached (lock-step clock only).
    #[arg(long, value_enum, default_value = "lockstep")]
    bed: BedMode,
    /// Which clock drives the run.
    #[arg(long, value_enum, default_value = "lockstep")]
    clock: Clock,
    /// Control rate, Hz (overrides `loop.rate_hz`).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Stop after this much test time, s (real-time clock).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Output directory for summary.json.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Replay recorded pedals (CSV `time_s,accelerator,brake`) instead of the configured driver.
    #[arg(long)]
    replay_pedals: Option<PathBuf>,
}

/// A controller for a configuration.
pub fn controller_for(config: &RunConfig) -> Result<Controller> {
    Ok(config.build().map_err(|e| anyhow!(e))?.controller)
}

/// Loads a bed-sim configuration file.
#[cfg(feature = "sim")]
pub fn load_bed(path: &std::path::Path) -> Result<bed_sim::Bed> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow!("cannot read bed-sim config {}: {e}", path.display()))?;
    let config =
        bed_sim::BedConfig::from_toml_str(&text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    bed_sim::Bed::new(&config).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let mut config = RunConfig::load(&args.config)?;
    if let Some(rate_hz) = args.rate_hz {
        config.control_loop.rate_hz = rate_hz;
        config.validate().map_err(|e| anyhow!("--rate-hz: {e}"))?;
    }
    let mut controller = controller_for(&config)?;
    if let Some(path) = &args.replay_pedals {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?;
        controller.set_driver(Driver::Replay(ReplayDriver::parse(
            &text,
            &path.display().to_string(),
        )?));
    }
    let run_id = runner::new_run_id();
    let info = |mode: &str| RunInfo {
        mode: mode.into(),
        bed: config.bed.id.clone(),
        rate_hz: config.control_loop.rate_hz,
        run_id,
    };
    if args.clock == Clock::Realtime {
        return run_realtime(&config, controller, &info("realtime"), args);
    }
    let replayed = args.replay_pedals.is_some();
    match args.bed {
        BedMode::Inproc => run_inproc(&config, &mut controller, &info("inproc"), args),
        BedMode::Lockstep => {
            let session = ptb_zenoh::open(&config.zenoh).map_err(|e| anyhow!(e))?;
            let _claim = ptbd::link::claim_bed(&session, &config.bed.id)?;
            let mut link = ZenohLockstep::connect(&session, &config.bed.id, config.bed.timeout())?;
            let info = info("lockstep");
            let meta = RunMeta::new(&controller, &info, &config, replayed);
            session::execute(
                &mut controller,
                &mut link,
                &info,
                &config.loop_options(),
                &args.out,
                meta,
            )?;
            Ok(())
        }
    }
}

#[cfg(feature = "sim")]
fn run_inproc(
    config: &RunConfig,
    controller: &mut Controller,
    info: &RunInfo,
    args: &Args,
) -> Result<()> {
    let mut link = ptbd::link::inproc::InProcess::new(load_bed(&config.bed.sim_config)?);
    let meta = RunMeta::new(controller, info, config, args.replay_pedals.is_some());
    session::execute(
        controller,
        &mut link,
        info,
        &config.loop_options(),
        &args.out,
        meta,
    )?;
    Ok(())
}

#[cfg(not(feature = "sim"))]
fn run_inproc(_: &RunConfig, _: &mut Controller, _: &RunInfo, _: &Args) -> Result<()> {
    Err(anyhow!(
        "--bed inproc: this ptbd was built without the simulator (cargo feature `sim`)"
    ))
}

fn run_realtime(
    config: &RunConfig,
    controller: Controller,
    info: &RunInfo,
    args: &Args,
) -> Result<()> {
    if matches!(args.bed, BedMode::Inproc) {
        return Err(anyhow!("--clock realtime needs a live bed on Zenoh (e.g. `bed-sim --clock realtime`), not --bed inproc"));
    }
    let options = RealtimeOptions {
        duration_s: args.duration_s,
        ..config.loop_options()
    };
    options.validate().map_err(|e| anyhow!(e))?;
    let session = ptb_zenoh::open(&config.zenoh).map_err(|e| anyhow!(e))?;
    let _claim = ptbd::link::claim_bed(&session, &config.bed.id)?;
    eprintln!(
        "real-time run at {} Hz; waiting for bed `{}`",
        options.rate_hz, config.bed.id
    );
    std::fs::create_dir_all(&args.out)
        .map_err(|e| anyhow!("cannot create {}: {e}", args.out.display()))?;
    let recording = args.out.join("recording.mcap");
    // An old summary never stands beside a new recording.
    let _ = std::fs::remove_file(args.out.join("summary.json"));
    let meta = RunMeta::new(&controller, info, config, args.replay_pedals.is_some());
    let recorder = Recorder::start(&recording, meta, controller.schedule().clone());
    let stop = runner::stop_on_signals().context("cannot handle SIGINT/SIGTERM")?;
    let result = ptbd::realtime::run(
        controller,
        &session,
        &config.bed.id,
        &options,
        info,
        stop,
        recorder.sink(),
    );
    session::finish(recorder, &recording, result.map_err(Into::into), &args.out)?;
    Ok(())
}

//! `ptbd run`: a configured run against a bed in process or over Zenoh in lock-step.

use std::path::{Path, PathBuf};

use super::session;
use anyhow::{anyhow, Context, Result};
use clap::ValueEnum;
use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptbd::cycle::{self, Judge};
use ptbd::integrity::Run;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::link::BedLink;
use ptbd::procedure::{self, TestBed, TestBedError, TestOptions};
use ptbd::runner;
use ptbd_config::run::{Built, Procedure, RunConfig};
use ptbd_core::controller::Controller;
use ptbd_core::driver::{Driver, ReplayDriver};
use ptbd_core::outcome::{self, Plan};
use ptbd_core::realtime::{LoopPolicy, RealtimeOptions};
use ptbd_record::RunInfo;
use ptbd_record::RunMeta;
use ptbd_report::summary::Summary;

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
pub enum ClockArg {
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
    clock: ClockArg,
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
    /// Repeat the cycle from an adjusted initial SOC (the bed's cycler) until it is
    /// charge-balanced or `charge_balance.max_attempts` cycles were driven (lock-step clock).
    #[arg(long)]
    balance_soc: bool,
}

/// A controller for a configuration (`ptbd demo` and `ptbd bench`).
#[cfg(feature = "sim")]
pub fn controller_for(config: &RunConfig) -> Result<Controller> {
    Ok(config.build().map_err(|e| anyhow!(e))?.controller)
}

/// A test's bed in virtual time: its link, each cycle driven from the test's controller at
/// its start, a soak through the bed's preconditioning command.
struct LinkBed<'a> {
    link: &'a mut dyn BedLink,
    config: &'a RunConfig,
    controller: &'a Controller,
    info: &'a RunInfo,
    replayed: bool,
    /// The test's output directory (a single cycle's too).
    out: &'a Path,
}

impl TestBed for LinkBed<'_> {
    fn precondition(
        &mut self,
        command: &PreconditionCommand,
    ) -> Result<BedConditions, TestBedError> {
        Ok(self.link.precondition(command)?)
    }

    fn run_cycle(&mut self, dir: &Path, why_not: Option<&str>) -> Result<Summary, TestBedError> {
        let mut controller = self.controller.clone();
        let mut meta = RunMeta::new(&controller, self.info, self.config, self.replayed);
        meta.certification = Some(why_not.is_none());
        meta.not_for_certification = why_not.map(str::to_owned);
        let judge = Judge {
            not_for_certification: why_not.map(str::to_owned),
            ..Judge::of(self.config)
        };
        // A test of several cycles: each evaluated in its directory (report.json, .html).
        session::execute(
            &mut controller,
            self.link,
            self.info,
            &self.config.loop_options(),
            dir,
            meta,
            judge,
            dir != self.out,
        )
        .map_err(TestBedError::Session)
    }

    fn soak(&mut self, duration_s: f64) -> Result<bool, TestBedError> {
        self.precondition(&PreconditionCommand::Soak { duration_s })
            .map(|_| true)
    }
}

/// Runs the configured test (one cycle, the sequence, or `--balance-soc`'s attempts) on `link`
/// and prints its combined result.
fn run_test(
    config: &RunConfig,
    built: &Built,
    link: &mut dyn BedLink,
    info: &RunInfo,
    args: &Args,
) -> Result<()> {
    let mut bed = LinkBed {
        link,
        config,
        controller: &built.controller,
        info,
        replayed: args.replay_pedals.is_some(),
        out: &args.out,
    };
    let options = TestOptions {
        balance_soc: args.balance_soc,
    };
    let result = procedure::run_test(config, built, &mut bed, &args.out, info.run_id, options);
    super::seal(
        &args.out,
        &Run {
            config,
            bed: &info.bed,
            run_id: info.run_id,
            schedule: Some(built.controller.schedule()),
        },
    )?;
    let result = result.map_err(|e| anyhow!(e))?;
    println!("{result}");
    println!(
        "test result written to {}",
        args.out.join(procedure::RESULT_FILE).display()
    );
    Ok(())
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
    let mut config = ptbd::zenoh_checks::load_test(&args.config)?;
    outcome::admit(&Plan {
        clock: match args.clock {
            ClockArg::Lockstep => outcome::Clock::Lockstep,
            ClockArg::Realtime => outcome::Clock::Realtime,
        },
        cycles_only: true,
        rated_power: config.procedure == Procedure::RatedPower,
        sequence: config.sequence.is_some(),
        balance_soc: args.balance_soc,
    })
    .map_err(|r| anyhow!("{}: {r}", args.config.display()))?;
    if let Some(rate_hz) = args.rate_hz {
        config.control_loop.rate_hz = rate_hz;
        config.validate().map_err(|e| anyhow!("--rate-hz: {e}"))?;
    }
    let mut built = config.build().map_err(|e| anyhow!(e))?;
    // The limits in force for the test's vehicle (no dyno rating without a service).
    LoopPolicy::new(&config.loop_options(), &built.controller)
        .map_err(|e| anyhow!("{}: {e}", args.config.display()))?;
    if let Some(path) = &args.replay_pedals {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow!("cannot read {}: {e}", path.display()))?;
        built
            .controller
            .set_driver(Driver::Replay(ReplayDriver::parse(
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
    if args.clock == ClockArg::Realtime {
        return run_realtime(&config, built.controller, &info("realtime"), args);
    }
    match args.bed {
        BedMode::Inproc => run_inproc(&config, &built, &info("inproc"), args),
        BedMode::Lockstep => {
            let session = super::open_daemon_session(&config.zenoh, &config.bed.id)?;
            let _claim = ptbd::link::claim_bed(&session, &config.bed.id)?;
            let info = info("lockstep");
            let mut link = ZenohLockstep::connect(&session, &config.bed.id, config.bed.timeout())
                .inspect_err(|e| {
                // The pre-test checks still say what failed, in `test.json`.
                let _ = procedure::bed_unreachable(&config, &built, &args.out, info.run_id, e);
            })?;
            run_test(&config, &built, &mut link, &info, args)
        }
    }
}

#[cfg(feature = "sim")]
fn run_inproc(config: &RunConfig, built: &Built, info: &RunInfo, args: &Args) -> Result<()> {
    let mut link = ptbd::link::inproc::InProcess::new(load_bed(&config.bed.sim_config)?);
    run_test(config, built, &mut link, info, args)
}

#[cfg(not(feature = "sim"))]
fn run_inproc(_: &RunConfig, _: &Built, _: &RunInfo, _: &Args) -> Result<()> {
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
    let session = super::open_daemon_session(&config.zenoh, &config.bed.id)?;
    let _claim = ptbd::link::claim_bed(&session, &config.bed.id)?;
    eprintln!(
        "real-time run at {} Hz; waiting for bed `{}`",
        options.rate_hz, config.bed.id
    );
    let meta = RunMeta::new(&controller, info, config, args.replay_pedals.is_some());
    let schedule = controller.schedule().clone();
    let recorder = cycle::recorder(&args.out, meta, controller.schedule().clone())
        .map_err(anyhow::Error::msg)?;
    let stop = std::sync::Arc::new(ptbd::stop::StopFlags::with_signal(
        runner::stop_on_signals().context("cannot handle SIGINT/SIGTERM")?,
    ));
    let end = cycle::run_cycle(
        &args.out,
        recorder,
        Judge::of(config),
        false,
        |sink| {
            ptbd::realtime::run(
                controller,
                &session,
                &config.bed.id,
                &options,
                info,
                stop,
                sink,
            )
            .map_err(Into::into)
        },
        |_, _| {},
    );
    super::seal(
        &args.out,
        &Run {
            config,
            bed: &info.bed,
            run_id: info.run_id,
            schedule: Some(&schedule),
        },
    )?;
    session::report_end(end, &args.out)?;
    Ok(())
}

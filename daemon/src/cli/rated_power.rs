//! `ptbd rated-power`: the rated-power procedure of report ch. 7 against a bed in process or
//! over Zenoh in lock-step; `rated_power.json` and `rated_power.html` in `--out`, the
//! iteration sequence on stdout.

use std::path::PathBuf;

use anyhow::{anyhow, Context, Result};
use ptbd::link::BedLink;
use ptbd::rated_power::{self, Progress};
use ptbd::runner;
use ptbd_config::run::RunConfig;
use ptbd_record::RunInfo;

use super::run::BedMode;

/// Arguments of `ptbd rated-power`.
#[derive(clap::Args)]
pub struct Args {
    /// Run configuration (TOML, see configs/daemon/); its `[rated_power]` section sets the
    /// procedure (docs/procedures.md).
    #[arg(long)]
    config: PathBuf,
    /// The manufacturer's declared rated power, kW: the generic vehicle of the first iteration.
    #[arg(long)]
    declared_kw: f64,
    /// How the bed is reached.
    #[arg(long, value_enum, default_value = "lockstep")]
    bed: BedMode,
    /// Output directory for rated_power.json and rated_power.html.
    #[arg(long, default_value = "out/rated-power")]
    out: PathBuf,
}

/// Runs the command.
pub fn run(args: &Args) -> Result<()> {
    let config = ptbd::zenoh_checks::load_test(&args.config)?;
    ptbd_core::vehicle::GenericVehicle::from_rated_power_kw(args.declared_kw)
        .map_err(|e| anyhow!("--declared-kw: {e}"))?;
    let info = |mode: &str| RunInfo {
        mode: mode.into(),
        bed: config.bed.id.clone(),
        rate_hz: config.control_loop.rate_hz,
        run_id: runner::new_run_id(),
    };
    match args.bed {
        BedMode::Inproc => {
            let mut link = inproc_link(&config)?;
            execute(&config, args, link.as_mut(), &info("inproc"))
        }
        BedMode::Lockstep => {
            let session = super::open_daemon_session(&config.zenoh, &config.bed.id)?;
            let _claim = ptbd::link::claim_bed(&session, &config.bed.id)?;
            let mut link = ptbd::link::lockstep::ZenohLockstep::connect(
                &session,
                &config.bed.id,
                config.bed.timeout(),
            )?;
            execute(&config, args, &mut link, &info("lockstep"))
        }
    }
}

#[cfg(feature = "sim")]
fn inproc_link(config: &RunConfig) -> Result<Box<dyn BedLink>> {
    Ok(Box::new(ptbd::link::inproc::InProcess::new(
        super::run::load_bed(&config.bed.sim_config)?,
    )))
}

#[cfg(not(feature = "sim"))]
fn inproc_link(_: &RunConfig) -> Result<Box<dyn BedLink>> {
    Err(anyhow!(
        "--bed inproc: this ptbd was built without the simulator (cargo feature `sim`)"
    ))
}

fn execute(config: &RunConfig, args: &Args, link: &mut dyn BedLink, info: &RunInfo) -> Result<()> {
    let signal = ptbd::stop::StopFlags::with_signal(
        runner::stop_on_signals().context("cannot handle SIGINT/SIGTERM")?,
    );
    eprintln!(
        "rated power: nine tests of Table 7.1 per iteration, declared {} kW, bed `{}` ({})",
        args.declared_kw, info.bed, info.mode
    );
    let outcome = rated_power::determine(config, args.declared_kw, link, info, &signal, |p| {
        match p
    {
        Progress::Test {
            iteration,
            number,
            summary: s,
        } => eprintln!(
            "  iteration {iteration} test #{number} ({} km/h, {} %): candidate {} kW, peak raw {:.1} kW, {:.1} s full load, {:?}",
            s.initial_speed_kmh,
            s.gradient_percent,
            s.rated_candidate_kw.map_or("none".into(), |c| format!("{c:.2}")),
            s.peak_raw_kw,
            s.full_load_s,
            s.end
        ),
        Progress::Iteration { iteration, step } => println!(
            "iteration {iteration}: declared {:.2} kW -> determined {:.2} kW ({:+.2} %)",
            step.declared_kw,
            step.determined_kw,
            100.0 * (step.determined_kw - step.declared_kw) / step.declared_kw
        ),
    }
    })?;
    ptbd_report::rated_power::write(&outcome, config, info, &args.out).map_err(|e| anyhow!(e))?;
    super::seal(
        &args.out,
        &ptbd::integrity::Run {
            config,
            bed: &info.bed,
            run_id: info.run_id,
            schedule: None,
        },
    )?;
    let last = outcome.iterations.last().expect("at least one iteration");
    println!(
        "rated power {:.2} kW ({}); results in {}",
        last.determined_kw,
        if outcome.converged {
            "converged"
        } else {
            "NOT converged within rated_power.max_iterations"
        },
        args.out.join("rated_power.json").display()
    );
    Ok(())
}

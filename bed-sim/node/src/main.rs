//! `bed-sim`: the simulated bed as its own process on Zenoh.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use bed_sim::realtime::{BedOptions, InvalidOption, Publish};
use bed_sim::ConfigError;
use bed_sim_node::ServeError;
use clap::{Parser, ValueEnum};
use ptb_protocol::keys::BedIdError;
use ptb_zenoh::{SessionError, ZenohConfig};

/// Why the process did not serve (exit code 2); the message names the flag or the file, and
/// the field and rule.
#[derive(Debug, thiserror::Error)]
enum RunError {
    /// `--bed-id` is no valid bed id.
    #[error("--bed-id: {0}")]
    BedId(#[source] BedIdError),
    /// A real-time option is invalid; `flag` is its field's name with dashes.
    #[error("--{flag}: {source}")]
    Option {
        /// The flag, without its leading dashes.
        flag: String,
        /// The option's rule broken.
        source: InvalidOption,
    },
    /// The configuration file cannot be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The configuration file.
        path: PathBuf,
        /// Why it cannot be read.
        source: std::io::Error,
    },
    /// The configuration is invalid (naming the field and the rule).
    #[error("{}: {source}", path.display())]
    Config {
        /// The configuration file.
        path: PathBuf,
        /// The field and the rule it breaks.
        source: ConfigError,
    },
    /// `--restart-delay-s` is negative or not finite.
    #[error("--restart-delay-s: must be a finite number >= 0, got {delay_s}")]
    RestartDelay {
        /// The delay given, s.
        delay_s: f64,
    },
    /// The configuration's `[zenoh]` section is not a Zenoh section.
    #[error("{}: [zenoh]: {source}", path.display())]
    ZenohSection {
        /// The configuration file.
        path: PathBuf,
        /// Why the section does not parse.
        source: toml::de::Error,
    },
    /// The Zenoh section (with the command line's endpoints) breaks a rule.
    #[error("{}: {source}", path.display())]
    Zenoh {
        /// The configuration file.
        path: PathBuf,
        /// The field and the rule it breaks.
        source: SessionError,
    },
    /// The Zenoh session did not open.
    #[error(transparent)]
    Session(SessionError),
    /// A signal's handler cannot be installed.
    #[error("cannot handle signal {signal}: {source}")]
    Signal {
        /// The signal's number.
        signal: i32,
        /// Why its handler cannot be installed.
        source: std::io::Error,
    },
    /// The server did not serve.
    #[error(transparent)]
    Serve(#[from] ServeError),
}

/// A flag that SIGINT and SIGTERM set: the serving loop stops and the process prints its
/// statistics.
fn stop_on_signals() -> Result<Arc<AtomicBool>, RunError> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .map_err(|source| RunError::Signal { signal, source })?;
    }
    Ok(stop)
}

/// How the bed keeps time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ClockArg {
    /// Virtual time: advance by each set-point's `hold_s`, answer each set-point once.
    Lockstep,
    /// Real time: the bed's own loop at `--rate-hz`, following the newest set-point.
    Realtime,
}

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
    /// Zenoh endpoints to connect to, over the configuration's `[zenoh]` section (without
    /// either: tcp/127.0.0.1:7447, where the daemon listens by default).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh endpoints to listen on, over the configuration's `[zenoh]` section.
    #[arg(long)]
    listen: Vec<String>,
    /// Lock-step (virtual time) or real time.
    #[arg(long, value_enum, default_value = "lockstep")]
    clock: ClockArg,
    /// Real time: loop and measurement rate, Hz.
    #[arg(long, default_value_t = BedOptions::default().rate_hz)]
    rate_hz: f64,
    /// Real time: SCHED_FIFO priority of the loop thread (1-99; 0 = normal scheduling).
    #[arg(long, default_value_t = 0)]
    rt_priority: i32,
    /// Real time: pin the loop thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Real time: publish measurements once per period (`clock`), or also at once in answer
    /// to every new set-point (`setpoint`, as a dyno whose fieldbus cycle the automation
    /// system triggers).
    #[arg(long, default_value = "clock", value_parser = str::parse::<Publish>)]
    publish: Publish,
    /// Report NOT_READY in every measurement (a bed a daemon must refuse to arm on).
    #[arg(long)]
    not_ready: bool,
    /// Real time: a set-point older than this starts the bed's own safe stop (which ends the
    /// run), s.
    #[arg(long, default_value_t = BedOptions::default().setpoint_timeout_s)]
    setpoint_timeout_s: f64,
    /// Real time: deceleration of the bed's own safe-stop ramp, rad/s².
    #[arg(long, default_value_t = BedOptions::default().safe_stop_decel_rad_s2)]
    safe_stop_decel_rad_s2: f64,
    /// Answer `ptb/v1/<bed>/sim/fault`: faults (a crash too) may be added at run time by
    /// anyone on the network who may query the key. Off: only the configuration's `[faults]`.
    #[arg(long)]
    allow_faults: bool,
    /// The restart after a crash fault (set by the crashing bed-sim for its successor): wait
    /// this long, s, then serve with the same arguments, without the configured crash faults.
    #[arg(long)]
    restart_delay_s: Option<f64>,
}

/// Exit code of a bed-sim that a crash fault ended.
const EXIT_CRASHED: i32 = 3;

/// A crash fault: a successor started if it asks for a restart (`--restart-delay-s`, the same
/// arguments otherwise), then the process ends at once with [`EXIT_CRASHED`], without a goodbye:
/// `_exit` runs no destructor, so no liveliness token is undeclared and no session closed (the
/// peers see the connection drop, as after a real crash).
fn crash(restart_after_s: Option<f64>) -> ! {
    if let Some(delay_s) = restart_after_s {
        let mut args: Vec<std::ffi::OsString> = Vec::new();
        let mut skip = false;
        for arg in std::env::args_os().skip(1) {
            if std::mem::take(&mut skip) {
                continue;
            }
            if arg == "--restart-delay-s" {
                skip = true;
                continue;
            }
            if arg.to_string_lossy().starts_with("--restart-delay-s=") {
                continue;
            }
            args.push(arg);
        }
        args.push("--restart-delay-s".into());
        args.push(delay_s.to_string().into());
        let spawned = std::env::current_exe()
            .and_then(|exe| std::process::Command::new(exe).args(&args).spawn());
        match spawned {
            Ok(child) => eprintln!(
                "bed-sim: crash; restarting as process {} in {delay_s} s",
                child.id()
            ),
            Err(e) => eprintln!("bed-sim: crash; the restart failed: {e}"),
        }
    }
    // SAFETY: `_exit` ends the process at once; nothing runs after it.
    unsafe { libc::_exit(EXIT_CRASHED) }
}

/// The session: the configuration's `[zenoh]` section (a relative Zenoh file resolved against
/// the configuration's directory), with the endpoints given on the command line over it.
fn zenoh_section(args: &Args, config: &bed_sim::BedConfig) -> Result<ZenohConfig, RunError> {
    let mut zenoh = match config.zenoh.clone() {
        Some(table) => {
            let mut zenoh: ZenohConfig =
                toml::Value::Table(table)
                    .try_into()
                    .map_err(|source| RunError::ZenohSection {
                        path: args.config.clone(),
                        source,
                    })?;
            zenoh.resolve_against(args.config.parent().unwrap_or(Path::new(".")));
            zenoh
        }
        None => ZenohConfig::connecting(vec!["tcp/127.0.0.1:7447".into()]),
    };
    if !args.connect.is_empty() {
        zenoh.connect = args.connect.clone();
    }
    if !args.listen.is_empty() {
        zenoh.listen = args.listen.clone();
    }
    ptb_zenoh::validate(&zenoh).map_err(|source| RunError::Zenoh {
        path: args.config.clone(),
        source,
    })?;
    Ok(zenoh)
}

fn run(args: &Args) -> Result<(), RunError> {
    ptb_protocol::keys::validate_bed_id(&args.bed_id).map_err(RunError::BedId)?;
    let options = BedOptions {
        rate_hz: args.rate_hz,
        rt_priority: args.rt_priority,
        cpu: args.cpu,
        publish: args.publish,
        setpoint_timeout_s: args.setpoint_timeout_s,
        safe_stop_decel_rad_s2: args.safe_stop_decel_rad_s2,
        ..BedOptions::default()
    };
    if args.clock == ClockArg::Realtime {
        // The error names the field; the flag is its name with dashes (`publish` is valid once
        // parsed).
        options.validate().map_err(|source| RunError::Option {
            flag: source.field.replace('_', "-"),
            source,
        })?;
    }
    let invalid = |source| RunError::Config {
        path: args.config.clone(),
        source,
    };
    let text = std::fs::read_to_string(&args.config).map_err(|source| RunError::Read {
        path: args.config.clone(),
        source,
    })?;
    let mut config = bed_sim::BedConfig::from_toml_str(&text).map_err(invalid)?;
    if let Some(delay_s) = args.restart_delay_s {
        if !(delay_s.is_finite() && delay_s >= 0.0) {
            return Err(RunError::RestartDelay { delay_s });
        }
        // The successor of a crashed bed: not the same crash again.
        config
            .faults
            .inject
            .retain(|f| f.get("fault").and_then(|k| k.as_str()) != Some("crash"));
        eprintln!("bed-sim: restarting after a crash in {delay_s} s");
        std::thread::sleep(std::time::Duration::from_secs_f64(delay_s));
    }
    let mut bed = bed_sim::Bed::new(&config).map_err(invalid)?;
    bed.set_not_ready(args.not_ready);
    let session = ptb_zenoh::open(&zenoh_section(args, &config)?).map_err(RunError::Session)?;
    // Where it listens, with the port the OS gave a listener on port 0.
    let listening = ptb_zenoh::listening_locators(&session);
    let stop = stop_on_signals()?;
    let faults = bed_sim_node::faults::Faults {
        config: config.faults.clone(),
        crash: Some(crash),
        at_run_time: args.allow_faults,
    };
    match args.clock {
        ClockArg::Lockstep => {
            eprintln!(
                "bed-sim: bed `{}` ({:.0} kW) serving lock-step on Zenoh, listening on {listening:?}",
                args.bed_id,
                bed.rated_power_w() / 1e3
            );
            let stats = bed_sim_node::lockstep::serve_lockstep(
                &session,
                &args.bed_id,
                &config,
                args.not_ready,
                &faults,
                &stop,
            )?;
            eprintln!(
                "bed-sim: {} runs, {} steps, {} probes, {} messages rejected, {} measurements \
                 faulted",
                stats.runs, stats.steps, stats.probes, stats.rejected, stats.faulted
            );
        }
        ClockArg::Realtime => {
            eprintln!(
                "bed-sim: bed `{}` ({:.0} kW) serving in real time at {} Hz on Zenoh \
                 (--publish {}), listening on {listening:?}",
                args.bed_id,
                bed.rated_power_w() / 1e3,
                options.rate_hz,
                options.publish
            );
            let stats = bed_sim_node::realtime::serve_realtime(
                &session,
                &args.bed_id,
                bed,
                &options,
                &faults,
                &stop,
            )?;
            eprintln!(
                "bed-sim: {} steps, {} measurements, {} set-points received, {} messages \
                 rejected, {} safe stops, {} measurements faulted",
                stats.steps,
                stats.measurements,
                stats.setpoints_received,
                stats.rejected,
                stats.safe_stops,
                stats.faulted
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HYBRID: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/bed-sim/parallel-hybrid.toml"
    );

    /// `run` of the command line `args` (after `bed-sim`).
    fn run_with(args: &[&str]) -> Result<(), RunError> {
        run(&Args::try_parse_from(std::iter::once("bed-sim").chain(args.iter().copied())).unwrap())
    }

    /// What the command line and the configuration break is refused by variant, before any
    /// session opens; the message names the flag or the file.
    #[test]
    fn a_bad_command_line_or_configuration_is_refused_by_variant() {
        assert!(matches!(
            run_with(&["--config", HYBRID, "--bed-id", "a/b"]),
            Err(RunError::BedId(_))
        ));
        let e =
            run_with(&["--config", HYBRID, "--clock", "realtime", "--rate-hz", "0"]).unwrap_err();
        assert!(matches!(&e, RunError::Option { flag, .. } if flag == "rate-hz"));
        assert!(
            e.to_string()
                .starts_with("--rate-hz: rate_hz = 0: must be in"),
            "{e}"
        );
        let e = run_with(&["--config", HYBRID, "--restart-delay-s=-1"]).unwrap_err();
        assert!(matches!(e, RunError::RestartDelay { delay_s } if delay_s == -1.0));
        assert_eq!(
            e.to_string(),
            "--restart-delay-s: must be a finite number >= 0, got -1"
        );

        let missing = concat!(env!("CARGO_MANIFEST_DIR"), "/missing.toml");
        let e = run_with(&["--config", missing]).unwrap_err();
        assert!(matches!(&e, RunError::Read { path, .. } if path.to_str() == Some(missing)));
        assert!(
            e.to_string()
                .starts_with(&format!("cannot read {missing}: ")),
            "{e}"
        );
        // The crate's manifest: TOML, but no bed's configuration.
        let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
        let e = run_with(&["--config", manifest]).unwrap_err();
        assert!(matches!(e, RunError::Config { .. }), "{e}");
        assert!(e.to_string().starts_with(&format!("{manifest}: ")), "{e}");
        let e = run_with(&["--config", HYBRID, "--connect", "nonsense"]).unwrap_err();
        assert!(matches!(e, RunError::Zenoh { .. }), "{e}");
    }
}

//! The `ptbd` command line: glue between the terminal and the library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

/// ptbd: powertrain test-bed controller for gtr No. 4 Annex 10 (the powertrain method).
#[derive(Parser)]
#[command(version, about)]
struct Args {
    /// Log lines as text for a person, or as JSON for log shippers.
    #[arg(long, value_enum, global = true, default_value = "text")]
    log_format: LogFormat,
    #[command(subcommand)]
    command: Command,
}

/// How log lines are written (to stderr).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum LogFormat {
    /// One readable line per event.
    Text,
    /// One JSON object per line.
    Json,
}

#[derive(Subcommand)]
enum Command {
    /// The generic vehicle for a rated power (spec section 2).
    Vehicle(cli::vehicle::Args),
    /// A vehicle schedule at 1 Hz with its work against the reference WHTC.
    Cycle(cli::cycle::Args),
    /// The whole method on the embedded simulated bed over Zenoh (lock-step).
    #[cfg(feature = "sim")]
    Demo(cli::demo::Args),
    /// A configured run against a bed (lock-step in process or over Zenoh, or real time).
    Run(cli::run::Args),
    /// The rated power of the hybrid system: the nine full-load accelerations of Table 7.1,
    /// iterated from the declared value (report ch. 7).
    RatedPower(cli::rated_power::Args),
    /// The real-time loop against bed-sim on loopback beside a raw Zenoh ping-pong.
    #[cfg(feature = "sim")]
    Bench(cli::bench::Args),
    /// Results recomputed from a recording alone (report.json).
    Report(cli::report::Args),
    /// A readable copy of a recording that lost its end (killed process) or has damaged chunks,
    /// skipping each damaged part and saying what it skipped.
    Recover(cli::report::RecoverArgs),
    /// A recording as CSV files, one per topic.
    Export(cli::report::ExportArgs),
    /// A recording re-simulated through the controller, every step compared bit for bit.
    Replay(cli::replay::Args),
    /// The hybrid family check: a member's normalised engine torque against its parent's.
    Family(cli::family::Args),
    /// The daemon as a lab service: run state machine, control and status API over Zenoh.
    Serve(cli::serve::Args),
    /// The client of `ptbd serve`: status, load, arm, start, stop, abort, reset, wait.
    Ctl(cli::ctl::Args),
    /// A read-only terminal view of every daemon reached: state, run, speeds, pedals, torque,
    /// work against the reference, SOC, loop statistics, alarms, a speed trace.
    Monitor(cli::monitor::Args),
    /// Every error of a service or test configuration at once (exit 0 or 2).
    CheckConfig(cli::check_config::Args),
    /// A run directory checked against its manifest: every file's hash, the signature, each
    /// recording's result recomputed against its summary (exit 0 verified, 1 a mismatch, 2 bad
    /// input).
    Verify(cli::verify::Args),
    /// A key pair to sign run manifests with (`[integrity] signing_key`).
    Keygen(cli::verify::KeygenArgs),
    /// The lab's Zenoh router with per-bed access rules, a client file per user, random
    /// passwords and (with --tls) certificates.
    ZenohConfig(cli::zenoh_config::Args),
}

fn main() -> ExitCode {
    let args = Args::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "info,zenoh=warn".into());
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match args.log_format {
        LogFormat::Text => logs.init(),
        LogFormat::Json => logs.json().init(),
    }
    let ok = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    let result = match args.command {
        Command::Vehicle(a) => ok(cli::vehicle::run(&a)),
        Command::Cycle(a) => ok(cli::cycle::run(&a)),
        #[cfg(feature = "sim")]
        Command::Demo(a) => ok(cli::demo::run(&a)),
        Command::Run(a) => ok(cli::run::run(&a)),
        Command::RatedPower(a) => ok(cli::rated_power::run(&a)),
        #[cfg(feature = "sim")]
        Command::Bench(a) => ok(cli::bench::run(&a)),
        Command::Report(a) => ok(cli::report::run(&a)),
        Command::Recover(a) => ok(cli::report::recover(&a)),
        Command::Export(a) => ok(cli::report::export(&a)),
        Command::Replay(a) => cli::replay::run(&a),
        Command::Family(a) => cli::family::run(&a),
        Command::Serve(a) => ok(cli::serve::run(&a)),
        Command::Ctl(a) => cli::ctl::run(&a),
        Command::Monitor(a) => ok(cli::monitor::run(&a)),
        Command::CheckConfig(a) => cli::check_config::run(&a),
        Command::Verify(a) => cli::verify::run(&a),
        Command::Keygen(a) => ok(cli::verify::keygen(&a)),
        Command::ZenohConfig(a) => ok(cli::zenoh_config::run(&a)),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

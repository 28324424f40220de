//! The `ptbd` command line: glue between the terminal and the library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

/// ptbd: powertrain test-bed controller for gtr No. 4 Annex 10 (the powertrain method).
#[derive(Parser)]
#[command(version, about)]
struct Args {
    #[command(subcommand)]
    command: Command,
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
    /// The real-time loop against bed-sim on loopback beside a raw Zenoh ping-pong.
    #[cfg(feature = "sim")]
    Bench(cli::bench::Args),
    /// Results recomputed from a recording alone (report.json).
    Report(cli::report::Args),
    /// A readable copy of a recording that lost its end (killed process).
    Recover(cli::report::RecoverArgs),
    /// A recording as CSV files, one per topic.
    Export(cli::report::ExportArgs),
    /// A recording re-simulated through the controller, every step compared bit for bit.
    Replay(cli::replay::Args),
}

fn main() -> ExitCode {
    let args = Args::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "info,zenoh=warn".into());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let ok = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    let result = match args.command {
        Command::Vehicle(a) => ok(cli::vehicle::run(&a)),
        Command::Cycle(a) => ok(cli::cycle::run(&a)),
        #[cfg(feature = "sim")]
        Command::Demo(a) => ok(cli::demo::run(&a)),
        Command::Run(a) => ok(cli::run::run(&a)),
        #[cfg(feature = "sim")]
        Command::Bench(a) => ok(cli::bench::run(&a)),
        Command::Report(a) => ok(cli::report::run(&a)),
        Command::Recover(a) => ok(cli::report::recover(&a)),
        Command::Export(a) => ok(cli::report::export(&a)),
        Command::Replay(a) => cli::replay::run(&a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

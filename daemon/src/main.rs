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
    Demo(cli::demo::Args),
    /// A configured run against a bed (lock-step in process or over Zenoh, or real time).
    Run(cli::run::Args),
    /// The real-time loop against bed-sim on loopback beside a raw Zenoh ping-pong.
    Bench(cli::bench::Args),
    /// Results recomputed from a recording alone (report.json).
    Report(cli::report::Args),
    /// A readable copy of a recording that lost its end (killed process).
    Recover(cli::report::RecoverArgs),
    /// A recording as CSV files, one per topic.
    Export(cli::report::ExportArgs),
}

fn main() -> ExitCode {
    let args = Args::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "info,zenoh=warn".into());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let result = match args.command {
        Command::Vehicle(a) => cli::vehicle::run(&a),
        Command::Cycle(a) => cli::cycle::run(&a),
        Command::Demo(a) => cli::demo::run(&a),
        Command::Run(a) => cli::run::run(&a),
        Command::Bench(a) => cli::bench::run(&a),
        Command::Report(a) => cli::report::run(&a),
        Command::Recover(a) => cli::report::recover(&a),
        Command::Export(a) => cli::report::export(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

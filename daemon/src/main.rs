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
    /// A configured run against a bed (in process or over Zenoh, lock-step).
    Run(cli::run::Args),
}

fn main() -> ExitCode {
    let args = Args::parse();
    let result = match args.command {
        Command::Vehicle(a) => cli::vehicle::run(&a),
        Command::Cycle(a) => cli::cycle::run(&a),
        Command::Demo(a) => cli::demo::run(&a),
        Command::Run(a) => cli::run::run(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

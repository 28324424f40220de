//! The `ptbd` command line: glue between the terminal and the library.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use tracing_subscriber::fmt::writer::BoxMakeWriter;

mod cli;

/// ptbd drives a powertrain on a dynamometer through the emission test cycle of UNECE gtr No. 4
/// Annex 10 (the powertrain method): it simulates the vehicle around the powertrain, sends the
/// dyno its speed set-points and the powertrain its pedals, records every run, and says whether
/// the test is valid (system work, speed tolerance, regressions).
///
/// Start with `ptbd demo` (a simulated bed, no hardware); a lab runs `ptbd serve` beside each
/// bed, commands it with `ptbd ctl` and watches it with `ptbd monitor` or `ptbd web`.
#[derive(Parser)]
#[command(version)]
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
    /// One test from a configuration file against a bed: the simulated one in this process, or
    /// any bed over Zenoh, in virtual time (lock-step) or in real time.
    Run(cli::run::Args),
    /// The rated power of the hybrid system: the nine full-load accelerations of Table 7.1,
    /// iterated from the declared value (report ch. 7).
    RatedPower(cli::rated_power::Args),
    /// Is this computer fast enough for real time? The 1 kHz loop against a simulated bed,
    /// beside Zenoh's own round trip on this machine.
    #[cfg(feature = "sim")]
    Bench(cli::bench::Args),
    /// A run's results recomputed from its recording alone (report.json, report.html).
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
    /// The bed's daemon as a lab service: it waits for `ptbd ctl` (or the lab's automation) to
    /// load, arm and start a test, runs one at a time and records each.
    Serve(cli::serve::Args),
    /// Command a `ptbd serve`: status, load, arm, start, stop, abort, reset, wait.
    Ctl(cli::ctl::Args),
    /// A read-only terminal view of every daemon reached: state, run, speeds, pedals, torque,
    /// work against the reference, SOC, loop statistics, alarms, a speed trace.
    Monitor(cli::monitor::Args),
    /// A read-only live web page of every daemon reached, for a browser on the lab's network.
    Web(cli::web::Args),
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

/// Where log lines go: stderr, or a file while a full-screen program owns the terminal.
fn log_writer(command: &Command) -> anyhow::Result<BoxMakeWriter> {
    match command {
        Command::Monitor(a) => {
            let path = a.log_file()?;
            let file = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(|e| anyhow::anyhow!("--log-file {}: {e}", path.display()))?;
            Ok(BoxMakeWriter::new(std::sync::Mutex::new(file)))
        }
        _ => Ok(BoxMakeWriter::new(std::io::stderr)),
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    let writer = match log_writer(&args.command) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    let to_terminal = !matches!(args.command, Command::Monitor(_));
    ptbd::logs::init(
        match args.log_format {
            LogFormat::Text => ptbd::logs::Format::Text,
            LogFormat::Json => ptbd::logs::Format::Json,
        },
        writer,
        to_terminal && std::io::IsTerminal::is_terminal(&std::io::stderr()),
    );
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
        Command::Web(a) => ok(cli::web::run(&a)),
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

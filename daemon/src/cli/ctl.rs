//! `ptbd ctl`: the command-line client of `ptbd serve`'s control and status API.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use super::client::Connect;
use anyhow::{anyhow, Context, Result};
use ptb_protocol::keys;
use ptbd::serve::api::{ControlReply, ControlRequest, StatusReply};

/// Arguments of `ptbd ctl`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    link: Connect,
    /// The bed the daemon serves.
    #[arg(long, default_value = "bed1")]
    bed: String,
    /// How long to wait for the daemon's answer, s.
    #[arg(long, default_value_t = 5.0)]
    reply_timeout_s: f64,
    #[command(subcommand)]
    command: CtlCommand,
}

/// What to ask.
#[derive(clap::Subcommand)]
pub enum CtlCommand {
    /// The daemon's status.
    Status,
    /// Load a test configuration (the file's text is sent; it may live on another host).
    Load {
        /// Test configuration (TOML, the `ptbd run` format).
        file: PathBuf,
    },
    /// Arm the loaded test (the pre-checks run).
    Arm,
    /// Start the armed test.
    Start,
    /// The controlled stop of the running test.
    Stop,
    /// The controlled stop at once.
    Abort,
    /// Back to IDLE after a run.
    Reset,
    /// Wait until the run ends, then print its result.
    Wait {
        /// Give up after this long, s.
        #[arg(long, default_value_t = 3600.0)]
        timeout_s: f64,
    },
}

/// Exit code when no daemon answered.
const NO_DAEMON: u8 = 3;

/// A session to the daemon and a way to ask it.
struct Client {
    session: zenoh::Session,
    bed: String,
    timeout: Duration,
}

impl Client {
    fn ask(&self, key: String, payload: &str) -> Result<Option<String>> {
        ptb_zenoh::query::ask(&self.session, &key, payload, self.timeout).map_err(|e| anyhow!(e))
    }

    fn status(&self) -> Result<Option<StatusReply>> {
        self.ask(keys::daemon_status(&self.bed), "{}")?
            .map(|text| serde_json::from_str(&text).context("the daemon's status reply"))
            .transpose()
    }
}

/// Runs the command: exit 0 done, 1 refused, 2 bad arguments, 3 no daemon answered.
pub fn run(args: &Args) -> Result<ExitCode> {
    ptb_protocol::keys::validate_bed_id(&args.bed).map_err(|e| anyhow!("--bed: {e}"))?;
    if !(args.reply_timeout_s.is_finite() && args.reply_timeout_s > 0.0) {
        return Err(anyhow!(
            "--reply-timeout-s {}: must be > 0",
            args.reply_timeout_s
        ));
    }
    let session = args.link.open()?;
    let client = Client {
        session,
        bed: args.bed.clone(),
        timeout: Duration::from_secs_f64(args.reply_timeout_s),
    };
    let silent = || {
        eprintln!(
            "no daemon for bed `{}` answered at {} within {} s",
            args.bed,
            args.link.describe(),
            args.reply_timeout_s
        );
        Ok(ExitCode::from(NO_DAEMON))
    };
    let request = |command: &str| ControlRequest {
        command: command.to_owned(),
        config: None,
        config_toml: None,
        source: None,
    };
    let request = match &args.command {
        CtlCommand::Status => {
            return match client.status()? {
                Some(status) => {
                    println!("{}", serde_json::to_string_pretty(&status)?);
                    Ok(ExitCode::SUCCESS)
                }
                None => silent(),
            }
        }
        CtlCommand::Wait { timeout_s } => return wait(&client, *timeout_s, silent),
        CtlCommand::Load { file } => ControlRequest {
            config_toml: Some(
                std::fs::read_to_string(file)
                    .with_context(|| format!("cannot read {}", file.display()))?,
            ),
            source: Some(file.display().to_string()),
            ..request("load")
        },
        CtlCommand::Arm => request("arm"),
        CtlCommand::Start => request("start"),
        CtlCommand::Stop => request("stop"),
        CtlCommand::Abort => request("abort"),
        CtlCommand::Reset => request("reset"),
    };
    let Some(text) = client.ask(
        keys::daemon_control(&args.bed),
        &serde_json::to_string(&request)?,
    )?
    else {
        return silent();
    };
    let reply: ControlReply = serde_json::from_str(&text).context("the daemon's control reply")?;
    println!("{}", serde_json::to_string_pretty(&reply)?);
    Ok(if reply.ok {
        ExitCode::SUCCESS
    } else {
        eprintln!(
            "refused: {}",
            reply.error.as_deref().unwrap_or("no reason given")
        );
        ExitCode::from(1)
    })
}

/// Polls the status until the run has ended (FINISHED, STOPPED, FAULTED), then prints it.
fn wait(
    client: &Client,
    timeout_s: f64,
    silent: impl Fn() -> Result<ExitCode>,
) -> Result<ExitCode> {
    if !(timeout_s.is_finite() && timeout_s > 0.0) {
        return Err(anyhow!("--timeout-s {timeout_s}: must be > 0"));
    }
    let deadline = Instant::now() + Duration::from_secs_f64(timeout_s);
    loop {
        let Some(status) = client.status()? else {
            return silent();
        };
        if matches!(status.state.as_str(), "FINISHED" | "STOPPED" | "FAULTED") {
            println!("{}", serde_json::to_string_pretty(&status.last_result)?);
            return Ok(ExitCode::SUCCESS);
        }
        if !matches!(status.state.as_str(), "RUNNING" | "STOPPING") {
            eprintln!("no run to wait for: the daemon is {}", status.state);
            return Ok(ExitCode::from(1));
        }
        if Instant::now() > deadline {
            eprintln!(
                "the run did not end within {timeout_s} s (state {})",
                status.state
            );
            return Ok(ExitCode::from(NO_DAEMON));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

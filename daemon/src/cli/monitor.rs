//! `ptbd monitor`: a read-only terminal view of every daemon the session reaches (directly or
//! through the lab's router): the daemons are found by their liveliness tokens, the numbers come
//! from each daemon's view (`daemon/view`, at its state rate), the state, loaded test and alarms
//! from each service's status (polled). Nothing is ever published or commanded. The pure part is
//! `ptbd::monitor`; the subscriptions are `ptbd::monitor::watch`.
//!
//! The terminal is the monitor's own: while it draws, every log line (Zenoh's too) goes to the
//! log file (`--log-file`), never to the screen.

use std::io;
use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use ptb_protocol::keys;
use ptbd::monitor::{view, watch, Fleet, Update};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};

use super::client::Connect;

/// Screen refresh.
const FRAME: Duration = Duration::from_millis(100);

/// Arguments of `ptbd monitor`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    link: Connect,
    /// Show this bed first (when its daemon appears).
    #[arg(long)]
    bed: Option<String>,
    /// How often each service's status is asked, s.
    #[arg(long, default_value_t = 0.5)]
    status_interval_s: f64,
    /// Where log lines go while the monitor draws (default: ptbd/monitor.log in the user's
    /// state directory, $XDG_STATE_HOME or ~/.local/state).
    #[arg(long)]
    log_file: Option<PathBuf>,
}

impl Args {
    /// The log file: `--log-file`, or `ptbd/monitor.log` in the user's state directory (its
    /// directory created).
    pub fn log_file(&self) -> Result<PathBuf> {
        let path = match &self.log_file {
            Some(p) => p.clone(),
            None => dirs::state_dir()
                .or_else(|| dirs::home_dir().map(|h| h.join(".local/state")))
                .ok_or_else(|| anyhow!("--log-file: no state or home directory; give a file"))?
                .join("ptbd/monitor.log"),
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| anyhow!("--log-file {}: {e}", path.display()))?;
        }
        Ok(path)
    }
}

/// Checks `--status-interval-s` and `--bed` (shared with `ptbd web`).
pub fn check(status_interval_s: f64, bed: Option<&str>) -> Result<Duration> {
    if !(status_interval_s.is_finite() && status_interval_s >= 0.05) {
        return Err(anyhow!(
            "--status-interval-s {status_interval_s}: must be at least 0.05"
        ));
    }
    if let Some(bed) = bed {
        keys::validate_bed_id(bed).map_err(|e| anyhow!("--bed: {e}"))?;
    }
    Ok(Duration::from_secs_f64(status_interval_s))
}

/// Runs the monitor until `q`.
pub fn run(args: &Args) -> Result<()> {
    let interval = check(args.status_interval_s, args.bed.as_deref())?;
    let session = args.link.open()?;
    let (_watch, rx) = watch::start(&session, interval).map_err(|e| anyhow!(e))?;
    show(&rx, args.bed.as_deref())
}

/// The terminal loop: apply what arrived, draw, handle keys.
fn show(rx: &Receiver<(String, Update)>, first: Option<&str>) -> Result<()> {
    let mut terminal = ratatui::try_init()?;
    let started = Instant::now();
    let result = (|| -> io::Result<()> {
        let mut fleet = Fleet::new();
        let mut wanted = first.map(str::to_owned);
        loop {
            let now_s = started.elapsed().as_secs_f64();
            while let Ok((bed, update)) = rx.try_recv() {
                fleet.apply(&bed, update, now_s);
            }
            if let Some(bed) = &wanted {
                if fleet.beds.contains_key(bed) {
                    fleet.select(bed);
                    wanted = None;
                }
            }
            terminal.draw(|f| view::draw(f, &fleet, now_s))?;
            if event::poll(FRAME)? {
                if let Event::Key(key) = event::read()? {
                    if key.kind != KeyEventKind::Press {
                        continue;
                    }
                    match key.code {
                        KeyCode::Char('q') | KeyCode::Esc => return Ok(()),
                        KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => {
                            return Ok(())
                        }
                        KeyCode::Right | KeyCode::Tab => fleet.next(),
                        KeyCode::Left | KeyCode::BackTab => fleet.previous(),
                        _ => {}
                    }
                }
            }
        }
    })();
    ratatui::restore();
    result.map_err(|e| anyhow!("terminal: {e}"))
}

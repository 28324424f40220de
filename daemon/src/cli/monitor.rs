//! `ptbd monitor`: a read-only terminal view of every daemon the session reaches (directly or
//! through the lab's router): the daemons are found by their liveliness tokens, the data comes
//! from the protocol's streams, the state, loaded test and alarms from each service's status
//! (polled). Nothing is ever published or commanded. The pure part is `ptbd::monitor`.

use std::collections::BTreeSet;
use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use ptb_protocol::{
    keys, DaemonState, DriverPedals, DynoMeasurement, DynoSetpoint, LoopStatistics, Message,
    PowertrainTelemetry,
};
use ptbd::monitor::{view, Fleet, Update};
use ptbd::serve::api::StatusReply;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use super::client::Connect;

/// Updates waiting for the screen; beyond this the newest are dropped (never blocks Zenoh).
const QUEUE: usize = 16_384;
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
}

type Sender = SyncSender<(String, Update)>;

/// The bed id of a key `ptb/v1/<bed>/...`.
fn bed_of(key: &str) -> String {
    key.split('/').nth(2).unwrap_or_default().to_owned()
}

/// Every bed's `M`, as an update.
fn stream<M: Message + 'static>(
    session: &Session,
    tx: &Sender,
    wrap: fn(M) -> Update,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let tx = tx.clone();
    session
        .declare_subscriber(keys::key::<M>("*"))
        .callback(move |sample| {
            if let Ok(m) = ptb_zenoh::decode_sample::<M>(&sample) {
                let _ = tx.try_send((bed_of(sample.key_expr().as_str()), wrap(m)));
            }
        })
        .wait()
        .map_err(|e| anyhow!("cannot subscribe to {}: {e}", M::KEY_SUFFIX))
}

/// Runs the monitor until `q`.
pub fn run(args: &Args) -> Result<()> {
    if !(args.status_interval_s.is_finite() && args.status_interval_s >= 0.05) {
        return Err(anyhow!(
            "--status-interval-s {}: must be at least 0.05",
            args.status_interval_s
        ));
    }
    if let Some(bed) = &args.bed {
        keys::validate_bed_id(bed).map_err(|e| anyhow!("--bed: {e}"))?;
    }
    let session = args.link.open()?;
    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let _streams = [
        stream::<DaemonState>(&session, &tx, Update::State)?,
        stream::<DynoSetpoint>(&session, &tx, Update::Setpoint)?,
        stream::<DriverPedals>(&session, &tx, Update::Pedals)?,
        stream::<DynoMeasurement>(&session, &tx, Update::Measurement)?,
        stream::<PowertrainTelemetry>(&session, &tx, Update::Telemetry)?,
        stream::<LoopStatistics>(&session, &tx, Update::Loop)?,
    ];
    let beds: Arc<Mutex<BTreeSet<String>>> = Arc::default();
    let tokens = {
        let (tx, beds) = (tx.clone(), beds.clone());
        session
            .liveliness()
            .declare_subscriber(keys::daemon_liveliness("*"))
            .history(true)
            .callback(move |sample| {
                let bed = bed_of(sample.key_expr().as_str());
                let alive = sample.kind() == SampleKind::Put;
                beds.lock().unwrap().insert(bed.clone());
                let _ = tx.try_send((bed, Update::Alive(alive)));
            })
            .wait()
            .map_err(|e| anyhow!("cannot watch the daemons' tokens: {e}"))?
    };
    let quit = Arc::new(AtomicBool::new(false));
    let poller = {
        let (session, quit) = (session.clone(), quit.clone());
        let interval = Duration::from_secs_f64(args.status_interval_s);
        std::thread::Builder::new()
            .name("monitor-status".into())
            .spawn(move || poll_status(&session, &beds, &tx, &quit, interval))?
    };
    let result = show(&rx, args.bed.as_deref());
    quit.store(true, Ordering::Relaxed);
    let _ = poller.join();
    drop(tokens);
    result
}

/// Asks every known service for its status, every `interval`.
fn poll_status(
    session: &Session,
    beds: &Mutex<BTreeSet<String>>,
    tx: &Sender,
    quit: &AtomicBool,
    interval: Duration,
) {
    while !quit.load(Ordering::Relaxed) {
        let next = Instant::now() + interval;
        let known: Vec<String> = beds.lock().unwrap().iter().cloned().collect();
        for bed in known {
            let reply = ptb_zenoh::query::ask(session, &keys::daemon_status(&bed), "{}", interval);
            if let Ok(Some(text)) = reply {
                if let Ok(status) = serde_json::from_str::<StatusReply>(&text) {
                    let _ = tx.try_send((bed, Update::Status(Box::new(status))));
                }
            }
        }
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
}

/// The terminal loop: apply what arrived, draw, handle keys.
fn show(rx: &Receiver<(String, Update)>, first: Option<&str>) -> Result<()> {
    let mut terminal = ratatui::try_init()?;
    let result = (|| -> io::Result<()> {
        let mut fleet = Fleet::new();
        let mut wanted = first.map(str::to_owned);
        loop {
            while let Ok((bed, update)) = rx.try_recv() {
                fleet.apply(&bed, update);
            }
            if let Some(bed) = &wanted {
                if fleet.beds.contains_key(bed) {
                    fleet.select(bed);
                    wanted = None;
                }
            }
            terminal.draw(|f| view::draw(f, &fleet))?;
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

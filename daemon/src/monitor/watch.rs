//! Edge: what every monitor (`ptbd monitor`, `ptbd web`) hears of the daemons its session
//! reaches: their tokens, their views (`daemon/view`) and loop statistics, and each service's
//! status (polled on a thread of its own). Everything lands in one bounded queue that drops
//! when full, so a slow reader never blocks Zenoh; nothing is published or commanded.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ptb_protocol::{keys, DaemonView, LoopStatistics, Message};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use super::model::Update;
use crate::serve::api::StatusReply;

/// Updates waiting for the reader; beyond this the newest are dropped (never blocks Zenoh).
const QUEUE: usize = 4096;

type Sender = SyncSender<(String, Update)>;

/// The subscriptions and the status poller; dropping it ends them.
pub struct Watch {
    _streams: Vec<zenoh::pubsub::Subscriber<()>>,
    _tokens: zenoh::pubsub::Subscriber<()>,
    quit: Arc<AtomicBool>,
    poller: Option<JoinHandle<()>>,
}

impl Drop for Watch {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(poller) = self.poller.take() {
            let _ = poller.join();
        }
    }
}

/// The bed id of a key `ptb/v1/<bed>/...`.
fn bed_of(key: &str) -> String {
    key.split('/').nth(2).unwrap_or_default().to_owned()
}

/// Why watching could not start ([`start`]).
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    /// A subscription to every bed's messages of one key was refused.
    #[error("cannot subscribe to {key}: {source}")]
    Subscribe {
        /// The key's suffix (`daemon/view`).
        key: &'static str,
        /// Zenoh's reason.
        #[source]
        source: zenoh::Error,
    },
    /// The daemons' liveliness tokens could not be watched.
    #[error("cannot watch the daemons' tokens: {0}")]
    Tokens(#[source] zenoh::Error),
    /// The status poller's thread did not start.
    #[error("cannot start the status poller: {0}")]
    Thread(#[source] std::io::Error),
}

/// Every bed's `M`, as an update.
fn stream<M: Message + 'static>(
    session: &Session,
    tx: &Sender,
    wrap: fn(M) -> Update,
) -> Result<zenoh::pubsub::Subscriber<()>, WatchError> {
    let tx = tx.clone();
    session
        .declare_subscriber(keys::key::<M>("*"))
        .callback(move |sample| {
            if let Ok(m) = ptb_zenoh::decode_sample::<M>(&sample) {
                let _ = tx.try_send((bed_of(sample.key_expr().as_str()), wrap(m)));
            }
        })
        .wait()
        .map_err(|source| WatchError::Subscribe {
            key: M::KEY_SUFFIX,
            source,
        })
}

/// Starts watching every daemon `session` reaches; each service's status is asked every
/// `status_interval`.
pub fn start(
    session: &Session,
    status_interval: Duration,
) -> Result<(Watch, Receiver<(String, Update)>), WatchError> {
    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let streams = vec![
        stream::<DaemonView>(session, &tx, Update::View)?,
        stream::<LoopStatistics>(session, &tx, Update::Loop)?,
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
            .map_err(WatchError::Tokens)?
    };
    let quit = Arc::new(AtomicBool::new(false));
    let poller = {
        let (session, quit) = (session.clone(), quit.clone());
        std::thread::Builder::new()
            .name("monitor-status".into())
            .spawn(move || poll_status(&session, &beds, &tx, &quit, status_interval))
            .map_err(WatchError::Thread)?
    };
    Ok((
        Watch {
            _streams: streams,
            _tokens: tokens,
            quit,
            poller: Some(poller),
        },
        rx,
    ))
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed session refuses the first subscription: `Subscribe`, naming its key.
    #[test]
    fn a_closed_session_is_a_refused_subscription() {
        let (session, _) = ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).unwrap();
        session.close().wait().unwrap();
        match start(&session, Duration::from_secs(1)) {
            Err(e @ WatchError::Subscribe { .. }) => {
                assert!(
                    matches!(e, WatchError::Subscribe { key, .. } if key == DaemonView::KEY_SUFFIX)
                );
            }
            Err(other) => panic!("{other}"),
            Ok(_) => panic!("watching on a closed session"),
        }
    }
}

//! The service's queryables (`daemon/control`, `daemon/status`): each query is checked for
//! size in Zenoh's callback, before it is copied or parsed, and handed to the service thread
//! through a bounded queue; a full queue answers "busy" at once.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;

use ptb_protocol::keys;
use zenoh::query::{Query, Queryable};
use zenoh::Session;

/// Queries waiting for the service thread (a poller at 50 Hz and a few commands: it answers
/// each within a millisecond); a full queue answers "busy" at once.
pub(super) const QUERY_QUEUE: usize = 16;

/// A query handed from Zenoh's callback to the service thread: a control request with its
/// text (at most [`ptb_protocol::MAX_CONTROL_REQUEST_BYTES`]), or a status query (its payload
/// never read).
pub(super) enum Request {
    Control(Query, String),
    Status(Query),
}

/// The queries the service refused before reading them (oversized, or the queue full).
#[derive(Default)]
pub(super) struct Refused(AtomicU64);

impl Refused {
    /// Answers `query` with the error `why` and counts it.
    pub(super) fn refuse(&self, query: &Query, why: &str) {
        self.0.fetch_add(1, Ordering::Relaxed);
        tracing::debug!(key = %query.key_expr(), "query refused: {why}");
        let _ = ptb_zenoh::query::reply_err(query, why);
    }

    /// Hands `request` to the service thread, or answers "busy" when its queue is full.
    fn hand_on(&self, queue: &SyncSender<Request>, request: Request) {
        if let Err(TrySendError::Full(r)) = queue.try_send(request) {
            let (Request::Control(q, _) | Request::Status(q)) = &r;
            self.refuse(
                q,
                &format!("busy: {QUERY_QUEUE} queries are waiting for the service; ask again"),
            );
        }
    }
}

impl Refused {
    /// How many queries were refused so far.
    pub(super) fn count(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// The queryables; dropping them ends the service's answers.
pub(super) struct Queryables {
    _queryables: [Queryable<()>; 2],
}

/// Declares the queryables of bed `bed_id`: the service thread takes their queries from the
/// returned queue.
pub(super) fn start(
    session: &Session,
    bed_id: &str,
) -> zenoh::Result<(Receiver<Request>, Arc<Refused>, Queryables)> {
    let (tx, rx) = mpsc::sync_channel(QUERY_QUEUE);
    let refused = Arc::new(Refused::default());
    let control = {
        let (tx, refused) = (tx.clone(), refused.clone());
        ptb_zenoh::query::queryable(session, &keys::daemon_control(bed_id), move |q| {
            match ptb_zenoh::query::payload_text(&q, ptb_protocol::MAX_CONTROL_REQUEST_BYTES) {
                Ok(text) => refused.hand_on(&tx, Request::Control(q, text)),
                Err(e) => refused.refuse(&q, &format!("control request: {e}")),
            }
        })?
    };
    // A status query's payload is never read.
    let status = {
        let refused = refused.clone();
        ptb_zenoh::query::queryable(session, &keys::daemon_status(bed_id), move |q| {
            refused.hand_on(&tx, Request::Status(q))
        })?
    };
    Ok((
        rx,
        refused,
        Queryables {
            _queryables: [control, status],
        },
    ))
}

//! Queries and queryables: the low-rate, language-neutral JSON API of `ptbd serve` (control and
//! status). The service answers on its own thread, never the control loop's. A queryable reads
//! a payload only through [`payload_text`], which refuses one above the queryable's bound
//! before it copies it; a refusal, or a service too busy to take the query, is an error reply
//! ([`reply_err`]), which [`ask`] returns as an error.

use std::time::Duration;

use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

/// Declares the queryable `key`; `on` gets every query (on Zenoh's thread: hand it on, it is
/// `Send`, and reply with [`reply`]).
pub fn queryable(
    session: &Session,
    key: &str,
    on: impl Fn(Query) + Send + Sync + 'static,
) -> zenoh::Result<Queryable<()>> {
    session
        .declare_queryable(key.to_owned())
        .callback(on)
        .wait()
}

/// A payload larger than its queryable reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Oversized {
    /// The payload's size, bytes.
    pub len: usize,
    /// The queryable's bound, bytes.
    pub max: usize,
}

impl std::fmt::Display for Oversized {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "a query payload of {} bytes is refused: at most {} bytes",
            self.len, self.max
        )
    }
}

/// The query's payload as text (empty when it has none; invalid UTF-8 replaced), if it has at
/// most `max_bytes`: the size is checked before the payload is copied.
pub fn payload_text(query: &Query, max_bytes: usize) -> Result<String, Oversized> {
    let Some(payload) = query.payload() else {
        return Ok(String::new());
    };
    if payload.len() > max_bytes {
        return Err(Oversized {
            len: payload.len(),
            max: max_bytes,
        });
    }
    Ok(String::from_utf8_lossy(&payload.to_bytes()).into_owned())
}

/// Replies `text` to `query` on the query's own key.
pub fn reply(query: &Query, text: &str) -> zenoh::Result<()> {
    query.reply(query.key_expr().clone(), text).wait()
}

/// The error reply by which Zenoh ends a query that no queryable answered in time.
const ZENOH_TIMEOUT: &str = "Timeout";

/// Replies to `query` with an error (a refused payload, a busy service): `ask` returns it as an
/// error.
pub fn reply_err(query: &Query, text: &str) -> zenoh::Result<()> {
    query.reply_err(text).wait()
}

/// Sends `payload` to the queryable `key` and returns the first reply's text; `None` when no
/// queryable answered within `timeout`; an error reply ([`reply_err`]) is an error naming the
/// key.
pub fn ask(
    session: &Session,
    key: &str,
    payload: &str,
    timeout: Duration,
) -> Result<Option<String>, String> {
    let replies = session
        .get(key.to_owned())
        .payload(payload)
        .timeout(timeout)
        .wait()
        .map_err(|e| e.to_string())?;
    if let Ok(reply) = replies.recv() {
        return match reply.result() {
            Ok(sample) => Ok(Some(
                String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned(),
            )),
            Err(e) => {
                let text = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                // Zenoh's own end of the wait: no queryable answered.
                if text == ZENOH_TIMEOUT {
                    return Ok(None);
                }
                Err(format!("{key} refused the query: {text}"))
            }
        };
    }
    Ok(None)
}

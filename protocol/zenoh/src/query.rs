//! Queries and queryables: the low-rate, language-neutral JSON API of `ptbd serve` (control and
//! status). The service answers on its own thread, never the control loop's.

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

/// The query's payload as text (empty when it has none; invalid UTF-8 replaced).
pub fn payload_text(query: &Query) -> String {
    query
        .payload()
        .map(|p| String::from_utf8_lossy(&p.to_bytes()).into_owned())
        .unwrap_or_default()
}

/// Replies `text` to `query` on the query's own key.
pub fn reply(query: &Query, text: &str) -> zenoh::Result<()> {
    query.reply(query.key_expr().clone(), text).wait()
}

/// Sends `payload` to the queryable `key` and returns the first reply's text; `None` when no
/// queryable answered within `timeout`.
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
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            return Ok(Some(
                String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned(),
            ));
        }
    }
    Ok(None)
}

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

/// Why [`ask`] has no reply to give.
#[derive(Debug, thiserror::Error)]
pub enum AskError {
    /// The query could not be sent (the session is closed, the key is not valid).
    #[error("{0}")]
    Send(#[source] zenoh::Error),
    /// The queryable answered with an error reply ([`reply_err`]: a refused payload, a busy
    /// service).
    #[error("{key} refused the query: {reason}")]
    Refused {
        /// The key asked.
        key: String,
        /// The queryable's reason.
        reason: String,
    },
}

/// Sends `payload` to the queryable `key` and returns the first reply's text; `None` when no
/// queryable answered within `timeout`; an error reply ([`reply_err`]) is
/// [`AskError::Refused`], naming the key.
pub fn ask(
    session: &Session,
    key: &str,
    payload: &str,
    timeout: Duration,
) -> Result<Option<String>, AskError> {
    let replies = session
        .get(key.to_owned())
        .payload(payload)
        .timeout(timeout)
        .wait()
        .map_err(AskError::Send)?;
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
                Err(AskError::Refused {
                    key: key.to_owned(),
                    reason: text,
                })
            }
        };
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loopback::{self, Role};
    use crate::ZenohConfig;

    /// An error reply is `Refused` with the key and the queryable's reason; no queryable at all
    /// is `None`.
    #[test]
    fn an_error_reply_is_refused_with_its_reason() {
        let (server, endpoint) = loopback::open(Role::Peer).unwrap();
        let client = crate::open(&ZenohConfig::connecting(vec![endpoint])).unwrap();
        let _queryable = queryable(&server, "ptb/v1/t/ask", |q| {
            reply_err(&q, "busy").unwrap();
        })
        .unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        let refused = loop {
            match ask(&client, "ptb/v1/t/ask", "{}", Duration::from_secs(1)) {
                Ok(None) if std::time::Instant::now() < deadline => continue,
                other => break other,
            }
        };
        match refused {
            Err(e @ AskError::Refused { .. }) => {
                assert!(
                    matches!(&e, AskError::Refused { key, reason } if key == "ptb/v1/t/ask" && reason == "busy")
                );
                assert_eq!(e.to_string(), "ptb/v1/t/ask refused the query: busy");
            }
            Ok(None) => panic!("no reply from the queryable on ptb/v1/t/ask within 10 s"),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            ask(&client, "ptb/v1/t/nobody", "{}", Duration::from_millis(200)),
            Ok(None)
        ));
    }
}

//! Liveliness tokens: a process declares its token for as long as it is up
//! (`ptb/v1/<bed>/alive/{bed,daemon}`); the other side watches it and reacts to its loss.

use std::time::{Duration, Instant};

use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

/// Declares the token `key` (alive until the returned token is dropped or the process ends).
pub fn declare(session: &Session, key: &str) -> zenoh::Result<LivelinessToken> {
    session.liveliness().declare_token(key.to_owned()).wait()
}

/// Watches the token `key`: `on(true)` when it is alive (also for a token alive before the
/// call), `on(false)` when it disappears.
pub fn watch(
    session: &Session,
    key: &str,
    on: impl Fn(bool) + Send + Sync + 'static,
) -> zenoh::Result<Subscriber<()>> {
    session
        .liveliness()
        .declare_subscriber(key.to_owned())
        .history(true)
        .callback(move |s| on(s.kind() == SampleKind::Put))
        .wait()
}

/// Whether a token `key` is alive, or appears within `window` (declarations of a peer just
/// connected to take a moment to arrive).
pub fn is_alive(session: &Session, key: &str, window: Duration) -> Result<bool, String> {
    match wait_for(session, key, window) {
        Ok(()) => Ok(true),
        Err(e) if e.starts_with("no liveliness token") => Ok(false),
        Err(e) => Err(e),
    }
}

/// Declares the token `key` unless one is alive already (a second process in the same role,
/// say a second daemon on one bed): then the error names the token.
pub fn declare_sole(session: &Session, key: &str) -> Result<LivelinessToken, String> {
    if is_alive(session, key, Duration::from_millis(500))? {
        return Err(format!(
            "the liveliness token `{key}` is alive already: another process holds this role"
        ));
    }
    declare(session, key).map_err(|e| e.to_string())
}

/// Waits until the token `key` is alive; the error says which token and how long.
pub fn wait_for(session: &Session, key: &str, timeout: Duration) -> Result<(), String> {
    let sub = session
        .liveliness()
        .declare_subscriber(key.to_owned())
        .history(true)
        .wait()
        .map_err(|e| e.to_string())?;
    let deadline = Instant::now() + timeout;
    while let Some(sample) = sub.recv_deadline(deadline).map_err(|e| e.to_string())? {
        if sample.kind() == SampleKind::Put {
            return Ok(());
        }
    }
    Err(format!(
        "no liveliness token `{key}` within {} ms",
        timeout.as_millis()
    ))
}

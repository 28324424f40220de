//! Liveliness tokens: a process declares its token for as long as it is up
//! (`ptb/v1/<bed>/alive/{bed,daemon}`); the other side watches it and reacts to its loss. A
//! role only one process may hold (the daemon of a bed) is taken with [`claim_sole`].

use std::collections::BTreeSet;
use std::sync::mpsc;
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

/// Why a liveliness token could not be had or was not seen.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LivelinessError {
    /// No token appeared in time.
    #[error("no liveliness token `{key}` within {timeout_ms} ms")]
    Absent {
        /// The token's key.
        key: String,
        /// How long it was waited for, ms.
        timeout_ms: u64,
    },
    /// Another process holds the role: its token is alive.
    #[error("the liveliness token `{key}` is alive already: another process holds this role")]
    Held {
        /// The role's token.
        key: String,
    },
    /// Another process claimed the role at the same time and won the tie-break.
    #[error("another process claims `{key}` at the same time (its claim `{rival}` wins the tie-break): this claim is withdrawn")]
    Outclaimed {
        /// The role's token.
        key: String,
        /// The winning claim's token.
        rival: String,
    },
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zenoh_error(e: impl std::fmt::Display) -> LivelinessError {
    LivelinessError::Zenoh(e.to_string())
}

/// Whether a token `key` is alive, or appears within `window` (declarations of a peer just
/// connected take a moment to arrive).
pub fn is_alive(session: &Session, key: &str, window: Duration) -> Result<bool, LivelinessError> {
    match wait_for(session, key, window) {
        Ok(()) => Ok(true),
        Err(LivelinessError::Absent { .. }) => Ok(false),
        Err(e) => Err(e),
    }
}

/// A role held by [`claim_sole`]: the role's token and the claim that won it, both alive
/// until this is dropped or the process ends.
pub struct SoleToken {
    _role: LivelinessToken,
    _claim: LivelinessToken,
}

/// Takes the role of token `key` (say, the daemon of a bed) if no other process holds it or
/// claims it at the same time. Atomic among claimers: the claim `<claims>/<session zid>` is
/// declared first, then for `window` the role's token and the other claims below `claims` are
/// watched. The role's token alive: refused ([`LivelinessError::Held`]). Another claim alive at
/// the end of the window whose name orders before this one's: withdrawn
/// ([`LivelinessError::Outclaimed`]), so that of two processes claiming at once exactly one
/// declares `key` (tokens take less than `window` to arrive).
pub fn claim_sole(
    session: &Session,
    key: &str,
    claims: &str,
    window: Duration,
) -> Result<SoleToken, LivelinessError> {
    let own = format!("{claims}/{}", session.zid());
    let (events, seen) = mpsc::channel::<(String, bool)>();
    let listen = |expr: String| {
        let events = events.clone();
        session
            .liveliness()
            .declare_subscriber(expr)
            .history(true)
            .callback(move |s| {
                let _ = events.send((s.key_expr().to_string(), s.kind() == SampleKind::Put));
            })
            .wait()
            .map_err(zenoh_error)
    };
    let _role_watch = listen(key.to_owned())?;
    let _claims_watch = listen(format!("{claims}/*"))?;
    let claim = declare(session, &own).map_err(zenoh_error)?;
    let mut rivals = BTreeSet::new();
    let deadline = Instant::now() + window;
    while let Some(timeout) = deadline.checked_duration_since(Instant::now()) {
        let Ok((token, alive)) = seen.recv_timeout(timeout) else {
            break;
        };
        if token == key && alive {
            return Err(LivelinessError::Held {
                key: key.to_owned(),
            });
        }
        if token != key && token != own {
            if alive {
                rivals.insert(token);
            } else {
                rivals.remove(&token);
            }
        }
    }
    if let Some(rival) = rivals.into_iter().find(|r| *r < own) {
        return Err(LivelinessError::Outclaimed {
            key: key.to_owned(),
            rival,
        });
    }
    Ok(SoleToken {
        _role: declare(session, key).map_err(zenoh_error)?,
        _claim: claim,
    })
}

/// Waits until the token `key` is alive; the error says which token and how long.
pub fn wait_for(session: &Session, key: &str, timeout: Duration) -> Result<(), LivelinessError> {
    let sub = session
        .liveliness()
        .declare_subscriber(key.to_owned())
        .history(true)
        .wait()
        .map_err(zenoh_error)?;
    let deadline = Instant::now() + timeout;
    while let Some(sample) = sub.recv_deadline(deadline).map_err(zenoh_error)? {
        if sample.kind() == SampleKind::Put {
            return Ok(());
        }
    }
    Err(LivelinessError::Absent {
        key: key.to_owned(),
        timeout_ms: timeout.as_millis() as u64,
    })
}

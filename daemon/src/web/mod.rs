//! Edge: `ptbd web`, a live page of every daemon the session reaches, for a browser on the
//! lab's network. Read-only: the page has no commands (control stays with the API and
//! `ptbd ctl`), the server answers GET only.
//!
//! The page and its script are in the binary ([`PAGE`], [`SCRIPT`]: no CDN, nothing fetched at
//! run time). [`crate::monitor::watch`] feeds a [`Fleet`] on a thread of its own, which makes a
//! JSON [`snapshot`] five times a second into a `tokio::sync::watch` channel (sending never
//! waits); each page holds one server-sent-event stream of those snapshots (`/events`). A slow
//! page only ever misses snapshots: the channel keeps the newest one.

pub mod snapshot;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use futures_util::stream::Stream;

use crate::monitor::{Fleet, Update};

/// The page.
pub const PAGE: &str = include_str!("page.html");
/// Its script.
pub const SCRIPT: &str = include_str!("app.js");
/// How often the page gets a snapshot.
pub const SNAPSHOT_EVERY: Duration = Duration::from_millis(200);

/// What the handlers share: the newest snapshot and each bed's report on this host.
#[derive(Clone)]
struct Shared {
    snapshots: tokio::sync::watch::Receiver<Arc<str>>,
    reports: Arc<Mutex<BTreeMap<String, PathBuf>>>,
}

/// Applies what `rx` brings to a fleet and publishes its snapshot every [`SNAPSHOT_EVERY`],
/// until every page and the server are gone (the channel closes).
fn model(
    rx: Receiver<(String, Update)>,
    tx: tokio::sync::watch::Sender<Arc<str>>,
    reports: Arc<Mutex<BTreeMap<String, PathBuf>>>,
) {
    let started = Instant::now();
    let mut fleet = Fleet::new();
    loop {
        let next = Instant::now() + SNAPSHOT_EVERY;
        let now_s = started.elapsed().as_secs_f64();
        loop {
            match rx.try_recv() {
                Ok((bed, update)) => fleet.apply(&bed, update, now_s),
                Err(std::sync::mpsc::TryRecvError::Empty) => break,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => return,
            }
        }
        if let Ok(mut reports) = reports.lock() {
            reports.clear();
            for (id, bed) in &fleet.beds {
                if let Some(path) = snapshot::report_of(bed) {
                    reports.insert(id.clone(), path);
                }
            }
        }
        let text: Arc<str> = snapshot::snapshot(&fleet, now_s).to_string().into();
        if tx.send(text).is_err() {
            return;
        }
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

async fn script() -> Response {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        SCRIPT,
    )
        .into_response()
}

async fn events(
    State(shared): State<Shared>,
) -> Sse<impl Stream<Item = Result<Event, std::convert::Infallible>>> {
    let rx = shared.snapshots;
    let stream = futures_util::stream::unfold((rx, true), |(mut rx, first)| async move {
        if !first && rx.changed().await.is_err() {
            return None;
        }
        let data = rx.borrow_and_update().clone();
        Some((Ok(Event::default().data(&*data)), (rx, false)))
    });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

async fn report(State(shared): State<Shared>, Path(bed): Path<String>) -> Response {
    let path = shared
        .reports
        .lock()
        .ok()
        .and_then(|r| r.get(&bed).cloned());
    let Some(path) = path else {
        return (
            StatusCode::NOT_FOUND,
            format!("no report of bed `{bed}` on this host (the page links a run's report.html when it runs on the daemon's host)"),
        )
            .into_response();
    };
    match tokio::fs::read(&path).await {
        Ok(bytes) => ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], bytes).into_response(),
        Err(e) => (StatusCode::NOT_FOUND, format!("{}: {e}", path.display())).into_response(),
    }
}

/// Why the page is not served ([`serve`]).
#[derive(Debug, thiserror::Error)]
pub enum WebError {
    /// The page's model thread did not start.
    #[error("cannot start the page's model: {0}")]
    Thread(#[source] std::io::Error),
    /// `--listen` could not be bound (or read back).
    #[error("--listen {listen}: {source}")]
    Listen {
        /// The address asked for.
        listen: SocketAddr,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The server stopped with an error.
    #[error("web server: {0}")]
    Serve(#[source] std::io::Error),
}

/// Serves the page on `listen` from what `rx` brings, for as long as the runtime runs it;
/// `ready` gets the address it listens on. Call on a tokio runtime; the model runs on a thread
/// of its own.
pub async fn serve(
    listen: SocketAddr,
    rx: Receiver<(String, Update)>,
    ready: impl FnOnce(SocketAddr),
) -> Result<(), WebError> {
    let (tx, snapshots) = tokio::sync::watch::channel::<Arc<str>>(Arc::from("{\"beds\":[]}"));
    let reports: Arc<Mutex<BTreeMap<String, PathBuf>>> = Arc::default();
    {
        let reports = reports.clone();
        std::thread::Builder::new()
            .name("ptbd-web-model".into())
            .spawn(move || model(rx, tx, reports))
            .map_err(WebError::Thread)?;
    }
    let app = Router::new()
        .route("/", get(page))
        .route("/app.js", get(script))
        .route("/events", get(events))
        .route("/report/{bed}", get(report))
        .with_state(Shared { snapshots, reports });
    let bound = |source| WebError::Listen { listen, source };
    let listener = tokio::net::TcpListener::bind(listen).await.map_err(bound)?;
    let local = listener.local_addr().map_err(bound)?;
    ready(local);
    axum::serve(listener, app).await.map_err(WebError::Serve)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An address another listener holds is `Listen`, naming it.
    #[test]
    fn a_taken_address_is_a_listen_error() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let at = taken.local_addr().unwrap();
        let (_tx, rx) = std::sync::mpsc::sync_channel(1);
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .build()
            .unwrap();
        let result = runtime.block_on(serve(at, rx, |_| panic!("not ready: the port is taken")));
        assert!(
            matches!(&result, Err(WebError::Listen { listen, .. }) if *listen == at),
            "{result:?}"
        );
    }
}

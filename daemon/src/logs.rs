//! Where ptbd's log lines go, and the one line of Zenoh's it leaves out.
//!
//! Zenoh warns "Scouting delay elapsed before start conditions are met." when a session that
//! connects to a peer returns before the peer's declarations arrived within the scouting delay
//! (a loaded machine is enough). It points at no fault: every ptbd process then waits for what
//! it needs (the bed's or daemon's token, a reply) with a deadline of its own and says what
//! never came, and an endpoint that cannot be reached is Zenoh's own warning ("Unable to
//! connect"). A newcomer reads it as a fault after a valid run, so exactly this event (its
//! target and its text) is dropped; every other event of the same target passes.

use tracing::field::{Field, Visit};
use tracing::{Event, Metadata, Subscriber};
use tracing_subscriber::fmt::writer::BoxMakeWriter;
use tracing_subscriber::layer::{Context, Filter, SubscriberExt};
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

/// The target of the dropped event.
const QUIET_TARGET: &str = "zenoh::net::runtime::orchestrator";
/// Its text.
const QUIET_MESSAGE: &str = "Scouting delay elapsed before start conditions are met.";

/// Drops the event of [`QUIET_TARGET`] whose message is [`QUIET_MESSAGE`].
pub struct Quiet;

/// Finds whether an event's message is [`QUIET_MESSAGE`].
struct IsQuiet(bool);

impl Visit for IsQuiet {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0 = value == QUIET_MESSAGE;
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}") == QUIET_MESSAGE;
        }
    }
}

impl<S: Subscriber> Filter<S> for Quiet {
    fn enabled(&self, _: &Metadata<'_>, _: &Context<'_, S>) -> bool {
        true
    }

    fn event_enabled(&self, event: &Event<'_>, _: &Context<'_, S>) -> bool {
        if event.metadata().target() != QUIET_TARGET {
            return true;
        }
        let mut quiet = IsQuiet(false);
        event.record(&mut quiet);
        !quiet.0
    }
}

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// One readable line per event.
    Text,
    /// One JSON object per line.
    Json,
}

/// Installs the logger: `RUST_LOG` or `info,zenoh=warn`, lines to `writer` (colours only on a
/// terminal), without the [`Quiet`] event.
pub fn init(format: Format, writer: BoxMakeWriter, ansi: bool) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=warn".into());
    let fmt = tracing_subscriber::fmt::layer()
        .with_ansi(ansi)
        .with_writer(writer);
    let layer = match format {
        Format::Text => fmt.with_filter(Quiet).boxed(),
        Format::Json => fmt.json().with_filter(Quiet).boxed(),
    };
    tracing_subscriber::registry()
        .with(filter)
        .with(layer)
        .init();
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use super::*;

    #[derive(Clone, Default)]
    struct Lines(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Lines {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn only_the_scouting_delay_warning_is_dropped() {
        let lines = Lines::default();
        let writer = {
            let lines = lines.clone();
            BoxMakeWriter::new(move || lines.clone())
        };
        let subscriber = tracing_subscriber::registry().with(
            tracing_subscriber::fmt::layer()
                .with_ansi(false)
                .with_writer(writer)
                .with_filter(Quiet),
        );
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(target: "zenoh::net::runtime::orchestrator", "Scouting delay elapsed before start conditions are met.");
            tracing::warn!(target: "zenoh::net::runtime::orchestrator", "Unable to connect to tcp/127.0.0.1:9! refused");
            tracing::warn!(target: "ptbd", "Scouting delay elapsed before start conditions are met.");
        });
        let text = String::from_utf8(lines.0.lock().unwrap().clone()).unwrap();
        let warnings: Vec<&str> = text.lines().collect();
        assert_eq!(warnings.len(), 2, "{text}");
        assert!(
            warnings[0].contains("Unable to connect to tcp/127.0.0.1:9"),
            "{text}"
        );
        assert!(warnings[1].contains("ptbd: Scouting delay"), "{text}");
    }
}

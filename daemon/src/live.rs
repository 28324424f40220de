//! Edge: the live view of `ptbd serve` (`[foxglove] listen`): the official Foxglove SDK's
//! WebSocket server, so a lab engineer plots a run live in Foxglove with no tool of ours.
//!
//! It publishes the recording's topics with the recording's schemas ([`ptbd_record::Topic`]) and,
//! beside them, the bed's set-points, measurements and pedals (the protocol's IDL, CDR):
//! - the protocol's messages on their Zenoh keys (set-point, measurement, pedals, telemetry,
//!   state, view, loop statistics) come from Zenoh subscriptions of the service's session, validated
//!   and re-encoded as the recording stores them, logged on Zenoh's threads;
//! - the records that never go over Zenoh (steps, tick timing, the watchdog's event, limit
//!   warnings) come from the run's recording sink ([`LiveFeed`], a bounded queue it offers each
//!   such record to and never waits for); the service's transitions, in every state, from the
//!   service. A thread of its own encodes them as the recording does and logs them.
//!
//! Nothing here runs on a control loop's thread, and nothing here can make one wait: the
//! feed drops when full, and the server keeps a bounded backlog per client that drops its
//! oldest messages for a slow client ([`BACKLOG`]).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Arc;

use foxglove::{ChannelBuilder, Context, RawChannel, Schema, WebSocketServer};
use ptb_protocol::{
    DaemonState, DaemonView, DriverPedals, DynoMeasurement, DynoSetpoint, LoopStatistics, Message,
    PowertrainTelemetry,
};
use zenoh::pubsub::Subscriber;
use zenoh::Session;

use ptbd_record::{Event, Tap, Topic, TopicSchema};

/// Messages the server keeps per client before it drops the oldest (about 1.5 s of a 1 kHz
/// run's six per-tick topics).
pub const BACKLOG: usize = 8192;
/// Records the feed holds for the live thread before it drops.
const FEED_LEN: usize = 8192;

/// The recording's topics the feed carries (the others come from Zenoh).
const FED: [Topic; 5] = [
    Topic::Step,
    Topic::Timing,
    Topic::Fault,
    Topic::Warning,
    Topic::Transition,
];

/// Where records reach the live view: offered, never waited for (a full queue drops, counted).
#[derive(Clone)]
pub struct LiveFeed {
    tx: SyncSender<Event>,
    dropped: Arc<AtomicU64>,
}

impl Tap for LiveFeed {
    /// Offers `event` if its topic is one the feed carries (not one the live view has from
    /// Zenoh); a full queue drops it.
    fn offer(&self, event: &Event) {
        let fed = matches!(
            event,
            Event::Step(_)
                | Event::Timing(_)
                | Event::Fault(_)
                | Event::Warning(_)
                | Event::Transition(_)
        );
        if fed && self.tx.try_send(event.clone()).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl LiveFeed {
    /// Records dropped because the feed was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The running live view; dropping it stops the server.
pub struct Live {
    server: Option<foxglove::WebSocketServerHandle>,
    /// The channels' context: dropping it closes them.
    _context: Arc<Context>,
    feed: LiveFeed,
    _subscribers: Vec<Subscriber<()>>,
}

/// Why the live view did not start ([`Live::start`]).
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// A Foxglove channel could not be made.
    #[error("foxglove channel {topic}: {source}")]
    Channel {
        /// The channel's topic.
        topic: String,
        /// Foxglove's reason.
        #[source]
        source: foxglove::FoxgloveError,
    },
    /// A topic's subscription was refused.
    #[error("zenoh: {0}")]
    Subscribe(#[source] zenoh::Error),
    /// The live view's thread did not start.
    #[error("cannot start the live view's thread: {0}")]
    Thread(#[source] std::io::Error),
    /// The WebSocket server did not start on `foxglove.listen`.
    #[error("foxglove.listen = \"{listen}\": cannot serve: {source}")]
    Serve {
        /// The address asked for.
        listen: SocketAddr,
        /// Foxglove's reason.
        #[source]
        source: foxglove::FoxgloveError,
    },
}

fn channel(context: &Arc<Context>, t: &TopicSchema) -> Result<Arc<RawChannel>, LiveError> {
    ChannelBuilder::new(&t.topic)
        .context(context)
        .schema(Schema::new(
            t.schema_name,
            t.schema_encoding,
            t.schema.as_bytes(),
        ))
        .message_encoding(t.message_encoding)
        .build_raw()
        .map_err(|source| LiveError::Channel {
            topic: t.topic.clone(),
            source,
        })
}

/// Logs every valid `M` of `bed` on its channel, as the recording encodes it.
fn relay<M: Message>(
    context: &Arc<Context>,
    session: &Session,
    bed: &str,
) -> Result<Subscriber<()>, LiveError> {
    let channel = channel(context, &TopicSchema::protocol::<M>(bed))?;
    ptb_zenoh::subscribe::<M>(session, bed, move |m| {
        if let Ok(m) = m {
            channel.log(&ptb_protocol::encode(&m));
        }
    })
    .map_err(LiveError::Subscribe)
}

/// The live thread: every fed record encoded as the recording does, then logged.
fn log_fed(rx: Receiver<Event>, channels: BTreeMap<Topic, Arc<RawChannel>>) {
    for event in rx {
        match event.encode() {
            Ok((topic, _, data)) => {
                if let Some(c) = channels.get(&topic) {
                    c.log(&data);
                }
            }
            Err(e) => tracing::warn!("live view: cannot encode a record: {e}"),
        }
    }
}

impl Live {
    /// Starts the server on `listen` with the topics of bed `bed`, fed by `session`.
    pub fn start(listen: SocketAddr, session: &Session, bed: &str) -> Result<Self, LiveError> {
        let context = Context::new();
        let mut channels = BTreeMap::new();
        for topic in FED {
            channels.insert(topic, channel(&context, &topic.schema(bed))?);
        }
        let subscribers = vec![
            relay::<DynoSetpoint>(&context, session, bed)?,
            relay::<DynoMeasurement>(&context, session, bed)?,
            relay::<DriverPedals>(&context, session, bed)?,
            relay::<PowertrainTelemetry>(&context, session, bed)?,
            relay::<DaemonState>(&context, session, bed)?,
            relay::<DaemonView>(&context, session, bed)?,
            relay::<LoopStatistics>(&context, session, bed)?,
        ];
        let (tx, rx) = sync_channel(FEED_LEN);
        std::thread::Builder::new()
            .name("ptbd-live".into())
            .spawn(move || log_fed(rx, channels))
            .map_err(LiveError::Thread)?;
        let server = WebSocketServer::new()
            .name(format!("ptbd {bed}"))
            .bind(listen.ip().to_string(), listen.port())
            .context(&context)
            .message_backlog_size(BACKLOG)
            .start_blocking()
            .map_err(|source| LiveError::Serve { listen, source })?;
        tracing::info!(
            "live view: Foxglove WebSocket on ws://{}:{}",
            listen.ip(),
            server.port()
        );
        Ok(Self {
            server: Some(server),
            _context: context,
            feed: LiveFeed {
                tx,
                dropped: Arc::new(AtomicU64::new(0)),
            },
            _subscribers: subscribers,
        })
    }

    /// The feed for the records that do not go over Zenoh.
    pub fn feed(&self) -> LiveFeed {
        self.feed.clone()
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
        let dropped = self.feed.dropped();
        if dropped > 0 {
            tracing::warn!("live view: {dropped} records dropped (the feed was full)");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{Live, LiveError};
    use ptb_protocol::{DaemonView, Message};

    /// The default Foxglove layout (`configs/foxglove/ptbd-view.json`) reads the daemon's view
    /// only: every path of every panel is a member of `ptb::DaemonView` on `daemon/view`.
    #[test]
    fn the_default_layout_reads_the_view_only() {
        let text = include_str!("../../configs/foxglove/ptbd-view.json");
        let layout: serde_json::Value = serde_json::from_str(text).unwrap();
        let idl = ptb_protocol::IDL;
        let body = &idl[idl.find("struct DaemonView {").unwrap()..];
        let body = &body[..body.find("};").unwrap()];
        let topic = format!("\"{}\"", ptb_protocol::keys::key::<DaemonView>("bed1"));
        let mut paths = 0;
        for panel in layout["configById"].as_object().unwrap().values() {
            let listed = panel["paths"].as_array().into_iter().flatten();
            for value in listed.map(|p| p["value"].as_str().unwrap()) {
                let field = value.strip_prefix(&format!("{topic}.")).expect(value);
                assert!(
                    body.contains(&format!(" {field};")),
                    "{field} not in the view"
                );
                paths += 1;
            }
            if let Some(t) = panel["topicPath"].as_str() {
                assert_eq!(t, topic);
            }
        }
        assert_eq!(paths, 7);
        assert_eq!(DaemonView::KEY_SUFFIX, "daemon/view");
    }

    /// An address another listener holds is `Serve`, naming it.
    #[test]
    fn a_taken_address_is_refused_naming_it() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let at = taken.local_addr().unwrap();
        let (session, _) = ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).unwrap();
        let result = Live::start(at, &session, "b");
        assert!(
            matches!(&result, Err(LiveError::Serve { listen, .. }) if *listen == at),
            "{:?}",
            result.err()
        );
    }
}

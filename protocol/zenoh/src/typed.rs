//! Typed publishers and subscribers: the key from the bed id and the message type, the QoS
//! from the protocol's table, CDR encoding into a reused buffer, and decoding that checks the
//! payload's length before copying it.

use ptb_protocol::{
    decode, encode_into, keys, DecodeError, Message, Qos, QosPriority, MAX_PAYLOAD_BYTES,
};
use zenoh::pubsub::Subscriber;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// A publisher of `M` on `ptb/v1/<bed>/<M::KEY_SUFFIX>` with `M::QOS`.
pub struct Publisher<M> {
    inner: zenoh::pubsub::Publisher<'static>,
    buf: Vec<u8>,
    _message: std::marker::PhantomData<fn(M)>,
}

fn priority(p: QosPriority) -> Priority {
    match p {
        QosPriority::RealTime => Priority::RealTime,
        QosPriority::DataHigh => Priority::DataHigh,
        QosPriority::Data => Priority::Data,
    }
}

/// Declares an untyped publisher on `key` with `qos` (a raw ping-pong measures the transport
/// with the control messages' QoS this way).
pub fn raw_publisher(
    session: &Session,
    key: String,
    qos: Qos,
) -> zenoh::Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key)
        .priority(priority(qos.priority))
        .congestion_control(if qos.drop_when_congested {
            CongestionControl::Drop
        } else {
            CongestionControl::Block
        })
        .express(qos.express)
        .wait()
}

/// Declares the publisher of `M` for bed `bed_id`.
pub fn publisher<M: Message>(session: &Session, bed_id: &str) -> zenoh::Result<Publisher<M>> {
    let inner = raw_publisher(session, keys::key::<M>(bed_id), M::QOS)?;
    Ok(Publisher {
        inner,
        buf: Vec::with_capacity(256),
        _message: std::marker::PhantomData,
    })
}

impl<M: Message> Publisher<M> {
    /// Encodes and publishes `message`. With the protocol's drop-when-congested QoS a
    /// congested link drops it; it never blocks on the network.
    pub fn put(&mut self, message: &M) -> zenoh::Result<()> {
        encode_into(message, &mut self.buf);
        self.inner.put(self.buf.as_slice()).wait()
    }

    /// Publishes bytes already encoded (a cached answer, or a test's malformed payload).
    pub fn put_bytes(&self, bytes: &[u8]) -> zenoh::Result<()> {
        self.inner.put(bytes).wait()
    }

    /// Whether any subscriber matches (for tests and start-up checks).
    pub fn has_subscribers(&self) -> bool {
        self.inner
            .matching_status()
            .wait()
            .is_ok_and(|s| s.matching())
    }
}

/// Decodes a sample as `M`; an oversized payload is rejected before it is copied.
pub fn decode_sample<M: Message>(sample: &Sample) -> Result<M, DecodeError> {
    let len = sample.payload().len();
    if len > MAX_PAYLOAD_BYTES {
        return Err(DecodeError::Oversized {
            len,
            max: MAX_PAYLOAD_BYTES,
        });
    }
    decode::<M>(&sample.payload().to_bytes())
}

/// Subscribes to `M` of bed `bed_id`; `on` gets every sample decoded (or why it was rejected),
/// on Zenoh's thread.
pub fn subscribe<M: Message>(
    session: &Session,
    bed_id: &str,
    on: impl Fn(Result<M, DecodeError>) + Send + Sync + 'static,
) -> zenoh::Result<Subscriber<()>> {
    session
        .declare_subscriber(keys::key::<M>(bed_id))
        .callback(move |s| on(decode_sample::<M>(&s)))
        .wait()
}

/// Subscribes to `key` where only the arrival matters (an E-stop): `on` runs for every sample,
/// whatever its payload.
pub fn subscribe_any(
    session: &Session,
    key: &str,
    on: impl Fn() + Send + Sync + 'static,
) -> zenoh::Result<Subscriber<()>> {
    session
        .declare_subscriber(key.to_owned())
        .callback(move |_| on())
        .wait()
}

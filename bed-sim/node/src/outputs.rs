//! What every bed publishes: measurements and telemetry (the protocol's QoS), and its
//! liveliness token for as long as this lives. Callable from several threads (the real-time
//! bed publishes answers from Zenoh's callback and its own loop); each caller brings its
//! encode buffer.

use std::sync::atomic::{AtomicBool, Ordering};

use ptb_protocol::{encode_into, keys, DynoMeasurement, PowertrainTelemetry};
use ptb_zenoh::Publisher;
use zenoh::liveliness::LivelinessToken;
use zenoh::Session;

/// The bed's publishers and token.
pub(crate) struct BedOutputs {
    measurement: Publisher<DynoMeasurement>,
    telemetry: Publisher<PowertrainTelemetry>,
    _token: LivelinessToken,
    bed_id: String,
    failed: AtomicBool,
}

impl BedOutputs {
    /// Declares the publishers and the token of bed `bed_id`.
    ///
    /// # Errors
    /// A declaration fails (a closed session, say).
    pub(crate) fn declare(session: &Session, bed_id: &str) -> zenoh::Result<Self> {
        Ok(Self {
            measurement: ptb_zenoh::publisher(session, bed_id)?,
            telemetry: ptb_zenoh::publisher(session, bed_id)?,
            _token: ptb_zenoh::liveliness::declare(session, &keys::bed_liveliness(bed_id))?,
            bed_id: bed_id.to_owned(),
            failed: AtomicBool::new(false),
        })
    }

    /// Publishes a measurement.
    pub(crate) fn measurement(&self, m: &DynoMeasurement, buf: &mut Vec<u8>) {
        encode_into(m, buf);
        self.note(self.measurement.put_bytes(buf));
    }

    /// Publishes raw bytes on the measurement key (fault injection: garbage).
    pub(crate) fn measurement_bytes(&self, bytes: &[u8]) {
        self.note(self.measurement.put_bytes(bytes));
    }

    /// Publishes telemetry.
    pub(crate) fn telemetry(&self, t: &PowertrainTelemetry, buf: &mut Vec<u8>) {
        encode_into(t, buf);
        self.note(self.telemetry.put_bytes(buf));
    }

    /// Logs the first failed publication; the dyno keeps control without the network.
    fn note(&self, result: zenoh::Result<()>) {
        if let Err(e) = result {
            if !self.failed.swap(true, Ordering::Relaxed) {
                tracing::warn!(
                    bed_id = self.bed_id,
                    "publishing failed (further failures not logged): {e}"
                );
            }
        }
    }
}

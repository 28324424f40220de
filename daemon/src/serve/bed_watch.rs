//! The bed as `ptbd serve` watches it in every state, run or not: the bed's token and newest
//! measurement, the E-stop key and the safety gateway's token. Zenoh's callbacks only store
//! what arrived; the service thread reads it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use ptb_protocol::{keys, DaemonState, DaemonView, DynoMeasurement};
use zenoh::pubsub::Subscriber;
use zenoh::Session;

/// The bed as the service watches it in every state.
#[derive(Default)]
pub(super) struct BedWatch {
    pub(super) alive: AtomicBool,
    pub(super) newest: Mutex<Option<(DynoMeasurement, Instant)>>,
    /// A sample arrived on the bed's E-stop key since the service last looked.
    pub(super) estop: AtomicBool,
    /// The safety gateway's token is alive.
    pub(super) gateway_alive: AtomicBool,
}

impl BedWatch {
    /// The view of `state` between runs: the bed's token and newest measurement as the
    /// service watches them, nothing commanded.
    pub(super) fn view_of(&self, state: &DaemonState) -> DaemonView {
        let newest = self.newest.lock().ok().and_then(|m| *m);
        let mut view = DaemonView {
            bed_alive: self.alive.load(Ordering::Relaxed),
            ..DaemonView::of_state(state)
        };
        if let Some((m, at)) = newest {
            view.measurement_present = true;
            view.shaft_torque_nm = m.shaft_torque_nm;
            view.shaft_speed_rad_s = m.speed_rad_s;
            view.measurement_age_s = at.elapsed().as_secs_f64();
        }
        view
    }
}

/// The subscriptions that keep a [`BedWatch`] up to date; dropping them ends it.
pub(super) struct Subscriptions {
    _subscribers: Vec<Subscriber<()>>,
}

impl BedWatch {
    /// Watches bed `bed_id` on `session`.
    pub(super) fn start(
        session: &Session,
        bed_id: &str,
    ) -> zenoh::Result<(Arc<BedWatch>, Subscriptions)> {
        let bed = Arc::new(BedWatch::default());
        let token = {
            let bed = bed.clone();
            ptb_zenoh::liveliness::watch(session, &keys::bed_liveliness(bed_id), move |alive| {
                bed.alive.store(alive, Ordering::Relaxed)
            })?
        };
        let measurements = {
            let bed = bed.clone();
            ptb_zenoh::subscribe::<DynoMeasurement>(session, bed_id, move |m| {
                if let (Ok(m), Ok(mut newest)) = (m, bed.newest.lock()) {
                    *newest = Some((m, Instant::now()));
                }
            })?
        };
        // The E-stop in every state, not only inside a run's loop (which hears it on its own).
        let estop = {
            let bed = bed.clone();
            ptb_zenoh::subscribe_any(session, &keys::safety_estop(bed_id), move || {
                bed.estop.store(true, Ordering::Relaxed)
            })?
        };
        let gateway = {
            let bed = bed.clone();
            ptb_zenoh::liveliness::watch(session, &keys::safety_liveliness(bed_id), move |alive| {
                bed.gateway_alive.store(alive, Ordering::Relaxed)
            })?
        };
        Ok((
            bed,
            Subscriptions {
                _subscribers: vec![token, measurements, estop, gateway],
            },
        ))
    }
}

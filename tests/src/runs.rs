//! Short runs the fault-injection tests share: to its end in virtual time against a link, in
//! real time against a bed on a session, and what went over the wire meanwhile.

use std::sync::{Arc, Mutex};

use ptb_protocol::DynoMeasurement;
use ptbd::link::BedLink;
use ptbd::runner::{self, RunError};
use ptbd_core::controller::Controller;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_record::RunInfo;
use ptbd_report::summary::Summary;
use zenoh::pubsub::Subscriber;
use zenoh::Session;

/// Runs `controller` to the end of its schedule in virtual time against `link` (bed `bed`,
/// `mode` for the summary), with a new run id and the default options.
pub fn virtual_run(
    controller: &mut Controller,
    link: &mut dyn BedLink,
    mode: &str,
    bed: &str,
) -> Result<Summary, RunError> {
    let info = RunInfo {
        mode: mode.into(),
        bed: bed.into(),
        rate_hz: 1.0 / controller.dt_s(),
        run_id: runner::new_run_id(),
    };
    let stop = ptbd::stop::StopFlags::default();
    runner::run(
        controller,
        link,
        &info,
        &RealtimeOptions::default(),
        &stop,
        None,
        |_| {},
    )
}

/// Runs `controller` (1 kHz) for `duration_s` of test time in real time against bed `bed` on
/// `session`, claiming the bed; the watchdog's age limit 500 ms (this shared machine stalls
/// for up to 170 ms).
pub fn realtime_run(
    controller: Controller,
    session: &Session,
    bed: &str,
    duration_s: f64,
) -> Summary {
    let options = RealtimeOptions {
        rate_hz: 1000.0,
        duration_s: Some(duration_s),
        max_measurement_age_ms: 500.0,
        ..RealtimeOptions::default()
    };
    let info = RunInfo {
        mode: "realtime".into(),
        bed: bed.into(),
        rate_hz: 1000.0,
        run_id: runner::new_run_id(),
    };
    let _claim = ptbd::link::claim_bed(session, bed).expect("a free bed");
    let stop = Arc::new(ptbd::stop::StopFlags::default());
    ptbd::realtime::run(controller, session, bed, &options, &info, stop, None)
        .expect("a real-time run")
}

/// The measurements of a bed on the wire: those that decode, in arrival order, and how many
/// did not.
pub struct Wire {
    seen: Arc<Mutex<(Vec<DynoMeasurement>, u64)>>,
    _subscriber: Subscriber<()>,
}

impl Wire {
    /// Watches bed `bed`'s measurements on `session`.
    pub fn watch(session: &Session, bed: &str) -> Wire {
        let seen: Arc<Mutex<(Vec<DynoMeasurement>, u64)>> = Arc::default();
        let sink = Arc::clone(&seen);
        let subscriber = ptb_zenoh::subscribe::<DynoMeasurement>(session, bed, move |m| {
            let mut seen = sink.lock().unwrap_or_else(|e| e.into_inner());
            match m {
                Ok(m) => seen.0.push(m),
                Err(_) => seen.1 += 1,
            }
        })
        .expect("a subscriber");
        Wire {
            seen,
            _subscriber: subscriber,
        }
    }

    /// What arrived so far: the measurements that decode and the count of those that did not.
    pub fn take(&self) -> (Vec<DynoMeasurement>, u64) {
        std::mem::take(&mut *self.seen.lock().unwrap_or_else(|e| e.into_inner()))
    }
}

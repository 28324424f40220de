//! The embedded bed: a bed-sim server on its own thread and its own Zenoh session, as `ptbd
//! demo`, `ptbd bench` and the integration tests run one beside the daemon.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use bed_sim::realtime::BedOptions;
use bed_sim::{Bed, BedConfig};
use ptb_zenoh::ZenohConfig;

use crate::faults::Faults;
use crate::lockstep::{serve_lockstep, NodeStats};
use crate::realtime::{serve_realtime, RealtimeStats};

/// A bed-sim server running on a thread of its own; it stops when [`EmbeddedBed::finish`] is
/// called or the value is dropped.
pub struct EmbeddedBed<S> {
    stop: Arc<AtomicBool>,
    listening: Vec<String>,
    thread: Option<JoinHandle<Result<S, String>>>,
}

impl<S: Send + 'static> EmbeddedBed<S> {
    fn spawn(
        config: &BedConfig,
        zenoh: &ZenohConfig,
        bed_id: &str,
        serve: impl FnOnce(&zenoh::Session, &str, &BedConfig, &AtomicBool) -> Result<S, String>
            + Send
            + 'static,
    ) -> Result<Self, String> {
        Bed::new(config).map_err(|e| e.to_string())?;
        // A crash fault needs a process of its own: refused here, before the thread starts.
        crate::faults::check(&config.faults, false)?;
        let session = ptb_zenoh::open(zenoh).map_err(|e| e.to_string())?;
        let config = config.clone();
        let listening = ptb_zenoh::listening_locators(&session);
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, bed_id) = (Arc::clone(&stop), bed_id.to_owned());
            std::thread::Builder::new()
                .name(format!("bed-sim {bed_id}"))
                .spawn(move || serve(&session, &bed_id, &config, &stop))
                .map_err(|e| format!("cannot start the bed thread: {e}"))?
        };
        Ok(Self {
            stop,
            listening,
            thread: Some(thread),
        })
    }

    /// The endpoints the bed's session listens on (with the port the OS gave a listener on
    /// port 0), for others to connect to.
    pub fn listening(&self) -> &[String] {
        &self.listening
    }

    /// The flag that stops the server (a test sets it to take the bed away mid-run).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.stop)
    }

    /// Stops the server and returns what it did.
    pub fn finish(mut self) -> Result<S, String> {
        self.join()
            .unwrap_or_else(|| Err("the bed was already stopped".into()))
    }

    fn join(&mut self) -> Option<Result<S, String>> {
        self.stop.store(true, Ordering::Relaxed);
        let thread = self.thread.take()?;
        Some(
            thread
                .join()
                .unwrap_or_else(|_| Err("the bed thread panicked".into())),
        )
    }
}

impl<S> Drop for EmbeddedBed<S> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// A lock-step bed `bed_id` on a session of `zenoh`.
pub fn lockstep(
    config: &BedConfig,
    zenoh: &ZenohConfig,
    bed_id: &str,
) -> Result<EmbeddedBed<NodeStats>, String> {
    EmbeddedBed::spawn(config, zenoh, bed_id, |session, bed_id, config, stop| {
        let faults = Faults {
            config: config.faults.clone(),
            crash: None,
            at_run_time: true,
        };
        serve_lockstep(session, bed_id, config, false, &faults, stop)
    })
}

/// A real-time bed `bed_id` on a session of `zenoh`.
pub fn realtime(
    config: &BedConfig,
    zenoh: &ZenohConfig,
    bed_id: &str,
    options: &BedOptions,
) -> Result<EmbeddedBed<RealtimeStats>, String> {
    options.validate().map_err(|e| e.to_string())?;
    let options = options.clone();
    EmbeddedBed::spawn(
        config,
        zenoh,
        bed_id,
        move |session, bed_id, config, stop| {
            let bed = Bed::new(config).map_err(|e| e.to_string())?;
            let faults = Faults {
                config: config.faults.clone(),
                crash: None,
                at_run_time: true,
            };
            serve_realtime(session, bed_id, bed, &options, &faults, stop)
        },
    )
}

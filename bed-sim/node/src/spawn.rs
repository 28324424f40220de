//! The embedded bed: a bed-sim server on its own thread and its own Zenoh session, as `ptbd
//! demo`, `ptbd bench` and the integration tests run one beside the daemon.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use bed_sim::realtime::BedOptions;
use bed_sim::{Bed, BedConfig};
use ptb_zenoh::ZenohConfig;

use crate::error::ServeError;
use crate::faults::Faults;
use crate::lockstep::{serve_lockstep, NodeStats};
use crate::realtime::{serve_realtime, RealtimeStats};

/// Why an embedded bed did not start or did not end well.
#[derive(Debug, thiserror::Error)]
pub enum EmbeddedBedError {
    /// The bed cannot serve: its configuration, a real-time option or a fault is invalid
    /// (refused before its thread starts; a crash needs a process of its own), or the server
    /// ended with an error (its Zenoh declarations, its loop).
    #[error(transparent)]
    Serve(#[from] ServeError),
    /// The bed's Zenoh session did not open.
    #[error(transparent)]
    Session(#[from] ptb_zenoh::SessionError),
    /// The bed's thread did not start.
    #[error("cannot start the bed thread: {0}")]
    Thread(#[source] std::io::Error),
    /// The bed's thread panicked.
    #[error("the bed thread panicked")]
    Panicked,
}

/// A bed-sim server running on a thread of its own; it stops when [`EmbeddedBed::finish`] is
/// called or the value is dropped.
pub struct EmbeddedBed<S> {
    stop: Arc<AtomicBool>,
    listening: Vec<String>,
    thread: Option<JoinHandle<Result<S, ServeError>>>,
}

impl<S: Send + 'static> EmbeddedBed<S> {
    fn spawn(
        config: &BedConfig,
        zenoh: &ZenohConfig,
        bed_id: &str,
        serve: impl FnOnce(&zenoh::Session, &str, &BedConfig, &AtomicBool) -> Result<S, ServeError>
            + Send
            + 'static,
    ) -> Result<Self, EmbeddedBedError> {
        Bed::new(config).map_err(ServeError::from)?;
        // A crash fault needs a process of its own: refused here, before the thread starts.
        crate::faults::check(&config.faults, false).map_err(ServeError::from)?;
        let session = ptb_zenoh::open(zenoh)?;
        let config = config.clone();
        let listening = ptb_zenoh::listening_locators(&session);
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, bed_id) = (Arc::clone(&stop), bed_id.to_owned());
            std::thread::Builder::new()
                .name(format!("bed-sim {bed_id}"))
                .spawn(move || serve(&session, &bed_id, &config, &stop))
                .map_err(EmbeddedBedError::Thread)?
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
    pub fn finish(mut self) -> Result<S, EmbeddedBedError> {
        self.stop.store(true, Ordering::Relaxed);
        // Only `finish` (which takes the bed) and `drop` take the thread.
        let thread = self.thread.take().expect("the bed's thread until finish");
        thread
            .join()
            .map_err(|_| EmbeddedBedError::Panicked)?
            .map_err(EmbeddedBedError::from)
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
) -> Result<EmbeddedBed<NodeStats>, EmbeddedBedError> {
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
) -> Result<EmbeddedBed<RealtimeStats>, EmbeddedBedError> {
    options.validate().map_err(ServeError::from)?;
    let options = options.clone();
    EmbeddedBed::spawn(
        config,
        zenoh,
        bed_id,
        move |session, bed_id, config, stop| {
            let bed = Bed::new(config)?;
            let faults = Faults {
                config: config.faults.clone(),
                crash: None,
                at_run_time: true,
            };
            serve_realtime(session, bed_id, bed, &options, &faults, stop)
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faults::FaultsError;

    /// What the embedded bed refuses before its thread starts, by variant.
    #[test]
    fn an_invalid_bed_or_option_is_refused_before_the_thread_starts() {
        let zenoh = ZenohConfig::listening(vec![ptb_zenoh::loopback::ANY_LOOPBACK_PORT.into()]);
        let shipped = BedConfig::from_toml_str(include_str!(
            "../../../configs/bed-sim/parallel-hybrid.toml"
        ))
        .unwrap();
        let options = BedOptions {
            rate_hz: 0.0,
            ..BedOptions::default()
        };
        assert!(matches!(
            realtime(&shipped, &zenoh, "b", &options),
            Err(EmbeddedBedError::Serve(ServeError::Option(_)))
        ));
        let mut crashing = shipped.clone();
        crashing.faults = toml::from_str("[[inject]]\nfault = \"crash\"\nat_s = 1\n").unwrap();
        assert!(matches!(
            lockstep(&crashing, &zenoh, "b"),
            Err(EmbeddedBedError::Serve(ServeError::Faults(
                FaultsError::Crash { index: 0 }
            )))
        ));
        let config = BedConfig {
            physics_rate_hz: 0.0,
            ..shipped
        };
        assert!(matches!(
            lockstep(&config, &zenoh, "b"),
            Err(EmbeddedBedError::Serve(ServeError::Config(_)))
        ));
    }
}

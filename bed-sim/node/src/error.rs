//! Why a server did not serve: the error of [`crate::lockstep::serve_lockstep`] and
//! [`crate::realtime::serve_realtime`].

use bed_sim::realtime::InvalidOption;
use bed_sim::ConfigError;

use crate::faults::FaultsError;

/// Why a bed-sim server (lock-step or real-time) did not start serving.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The lock-step bed's plant refuses the configuration (naming the field and the rule).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The real-time loop refuses its options (naming the field).
    #[error(transparent)]
    Option(#[from] InvalidOption),
    /// The faults cannot be injected: an invalid fault, or a crash without a process to end.
    #[error(transparent)]
    Faults(#[from] FaultsError),
    /// A Zenoh declaration failed (a publisher, subscriber, queryable or liveliness token; on a
    /// closed session, say); the message is Zenoh's.
    #[error("{0}")]
    Declare(#[source] zenoh::Error),
}

//! Fault injection at the edges: the pure [`Injector`] of `bed_sim::fault` applied to what a
//! server publishes and to its plant, the run-time key `ptb/v1/<bed>/sim/fault` (a queryable:
//! each query's JSON is one fault, the reply says what was applied or why it was refused), the
//! bed's log of every fault that begins or ends, and the crash (the process's own exit
//! without a goodbye, handed in by the binary).
//!
//! A delayed measurement waits in a queue that the server's loop publishes when it is due
//! (the lock-step server wakes every 5 ms while it holds one; the real-time loop looks every
//! period), so a delay never blocks the server. The injector sits behind a mutex held for the
//! microseconds of one measurement or one query, never across I/O.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use bed_sim::fault::{Emission, Fault, FaultKind, FaultsConfig, Injector, Payload, TooManyFaults};
use bed_sim::{Bed, ConfigError};
use ptb_protocol::{keys, DynoMeasurement};
use ptbd_rt::monotonic_ns;
use zenoh::query::Queryable;
use zenoh::Session;

use crate::outputs::BedOutputs;

/// The process's exit at a crash fault, without a goodbye (no liveliness token undeclared,
/// no session closed); its argument is the restart's delay, s (none: no restart). Only the
/// `bed-sim` binary has one: an embedded bed cannot crash its host.
pub type Crash = fn(Option<f64>) -> !;

/// The faults a server injects, and how its process crashes.
#[derive(Clone, Debug, Default)]
pub struct Faults {
    /// The configured faults (the `[faults]` table).
    pub config: FaultsConfig,
    /// The crash; none: a crash fault is refused.
    pub crash: Option<Crash>,
    /// Faults may be added at run time (the queryable `sim/fault` is declared): `bed-sim
    /// --allow-faults`, and the embedded bed of tests, demos and benches. Without it no one
    /// on the network can inject a fault or a crash.
    pub at_run_time: bool,
}

/// A crash fault where no process can crash: only the `bed-sim` binary has a [`Crash`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "is `crash`, which only the bed-sim process can do (an embedded bed cannot crash its host)"
)]
pub struct CrashRefused;

/// Why the faults of a `[faults]` table cannot be injected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FaultsError {
    /// An invalid fault, naming its field and the rule it breaks.
    #[error(transparent)]
    Invalid(#[from] ConfigError),
    /// A crash fault, which this bed cannot do ([`CrashRefused`]).
    #[error("faults.inject[{index}].fault {CrashRefused}")]
    Crash {
        /// The fault's index in `faults.inject`.
        index: usize,
    },
}

/// Why a fault given at run time was refused (the reply's `error`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
enum InjectError {
    /// Not a valid fault, naming its field as `fault.<field>`.
    #[error(transparent)]
    Invalid(#[from] ConfigError),
    /// A crash fault, which this bed cannot do ([`CrashRefused`]).
    #[error("fault.fault {CrashRefused}")]
    Crash,
    /// The bed holds as many faults as it can.
    #[error("fault: {0}")]
    Full(#[from] TooManyFaults),
}

/// The run-time fault key of bed `bed_id`: `ptb/v1/<bed_id>/sim/fault` (simulator only).
pub fn fault_key(bed_id: &str) -> String {
    format!("{}/{bed_id}/sim/fault", keys::PREFIX)
}

/// The faults of one server.
pub(crate) struct FaultEdge {
    injector: Mutex<Injector>,
    /// Delayed measurements with the monotonic time they are due, ns.
    queue: Mutex<Vec<(u64, Payload)>>,
    crash: Option<Crash>,
    at_run_time: bool,
    /// The bed's time, s (bits), for run-time faults without `at_s`.
    bed_time: AtomicU64,
    bed_id: String,
}

impl FaultEdge {
    /// The faults of `faults` for bed `bed_id`.
    ///
    /// # Errors
    /// An invalid fault (naming its field), or a crash fault without a [`Crash`].
    pub(crate) fn new(faults: &Faults, bed_id: &str) -> Result<Self, FaultsError> {
        let injector = Injector::new(&faults.config)?;
        let edge = Self {
            injector: Mutex::new(injector),
            queue: Mutex::new(Vec::new()),
            crash: faults.crash,
            at_run_time: faults.at_run_time,
            bed_time: AtomicU64::new(0),
            bed_id: bed_id.to_owned(),
        };
        for fault in check(&faults.config, faults.crash.is_some())? {
            tracing::info!(bed_id, "fault configured: {}", fault.to_json());
        }
        Ok(edge)
    }

    fn injector(&self) -> MutexGuard<'_, Injector> {
        self.injector.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Declares the queryable of the run-time key if faults may be added at run time
    /// ([`Faults::at_run_time`]; `None`: not declared): each query's payload is one fault as
    /// JSON (at most [`ptb_protocol::MAX_BED_QUERY_BYTES`]); the reply is
    /// `{"ok": true, "applied": <the fault>, "bed_time_s": …}` or `{"ok": false, "error": "…"}`.
    ///
    /// # Errors
    /// The queryable's declaration fails (a closed session, say).
    pub(crate) fn declare(
        self: &Arc<Self>,
        session: &Session,
    ) -> zenoh::Result<Option<Queryable<()>>> {
        if !self.at_run_time {
            return Ok(None);
        }
        let edge = Arc::clone(self);
        ptb_zenoh::query::queryable(session, &fault_key(&self.bed_id), move |query| {
            let reply =
                match ptb_zenoh::query::payload_text(&query, ptb_protocol::MAX_BED_QUERY_BYTES) {
                    Ok(json) => edge.inject(&json),
                    Err(e) => {
                        serde_json::json!({"ok": false, "error": format!("fault: {e}")}).to_string()
                    }
                };
            if let Err(e) = ptb_zenoh::query::reply(&query, &reply) {
                tracing::warn!(bed_id = edge.bed_id, "cannot reply to a fault query: {e}");
            }
        })
        .map(Some)
    }

    /// Adds the fault of a query's JSON; the reply's JSON.
    pub(crate) fn inject(&self, json: &str) -> String {
        let now_s = f64::from_bits(self.bed_time.load(Ordering::Relaxed));
        match self.add(json, now_s) {
            Ok(fault) => {
                tracing::warn!(
                    bed_id = self.bed_id,
                    bed_time_s = now_s,
                    "fault injected at run time: {}",
                    fault.to_json()
                );
                let reply = serde_json::json!({
                    "ok": true,
                    "applied": serde_json::to_value(&fault).unwrap_or_default(),
                    "bed_time_s": now_s,
                });
                reply.to_string()
            }
            Err(error) => {
                tracing::warn!(bed_id = self.bed_id, "fault refused: {error}");
                serde_json::json!({"ok": false, "error": error.to_string()}).to_string()
            }
        }
    }

    /// Adds the fault of `json`, at bed time `now_s` unless it gives its `at_s`.
    fn add(&self, json: &str, now_s: f64) -> Result<Fault, InjectError> {
        let fault = Fault::from_json(json, now_s)?;
        can_crash(&fault, self.crash.is_some()).map_err(|CrashRefused| InjectError::Crash)?;
        self.injector().add(fault.clone())?;
        Ok(fault)
    }

    /// A new run (lock-step): every fault from bed time 0 again.
    pub(crate) fn restart(&self) {
        self.injector().restart();
        self.bed_time.store(0, Ordering::Relaxed);
    }

    /// Before a step of `bed`: logs the faults that began or ended, sets the plant's faults,
    /// and crashes the process if a crash is due.
    pub(crate) fn before_step(&self, bed: &mut Bed) {
        let t_s = bed.time_s();
        self.bed_time.store(t_s.to_bits(), Ordering::Relaxed);
        let mut injector = self.injector();
        for t in injector.transitions(t_s) {
            if t.began {
                tracing::warn!(
                    bed_id = self.bed_id,
                    bed_time_s = t_s,
                    "fault begins: {}",
                    t.fault.to_json()
                );
            } else {
                tracing::info!(
                    bed_id = self.bed_id,
                    bed_time_s = t_s,
                    "fault ends: {}",
                    t.fault.to_json()
                );
            }
        }
        bed.set_faults(injector.plant(t_s));
        if let (Some(restart_after_s), Some(crash)) = (injector.crash(t_s), self.crash) {
            tracing::error!(
                bed_id = self.bed_id,
                bed_time_s = t_s,
                "crash fault: exiting without a goodbye{}",
                restart_after_s.map_or(String::new(), |s| format!(", restart in {s} s"))
            );
            crash(restart_after_s);
        }
    }

    /// Publishes `m` as the active faults make it (nothing, changed, garbage, several times,
    /// late).
    pub(crate) fn publish(&self, m: &DynoMeasurement, outputs: &BedOutputs, buf: &mut Vec<u8>) {
        let emissions = {
            let mut injector = self.injector();
            if injector.is_empty() {
                // No fault at all: as published without fault injection.
                drop(injector);
                outputs.measurement(m, buf);
                return;
            }
            injector.measurement(*m)
        };
        for Emission { payload, delay_s } in emissions {
            if delay_s <= 0.0 {
                send(&payload, outputs, buf);
            } else {
                let due_ns = monotonic_ns() + (delay_s * 1e9) as u64;
                self.queue().push((due_ns, payload));
            }
        }
    }

    /// Publishes the delayed measurements that are due, in the order they were delayed.
    pub(crate) fn flush(&self, outputs: &BedOutputs, buf: &mut Vec<u8>) {
        let now_ns = monotonic_ns();
        let due: Vec<Payload> = {
            let mut queue = self.queue();
            if queue.is_empty() {
                return;
            }
            let (due, later) = queue.drain(..).partition(|(at, _)| *at <= now_ns);
            *queue = later;
            due.into_iter().map(|(_, p)| p).collect()
        };
        for payload in &due {
            send(payload, outputs, buf);
        }
    }

    /// Whether delayed measurements wait to be published.
    pub(crate) fn delaying(&self) -> bool {
        !self.queue().is_empty()
    }

    fn queue(&self) -> MutexGuard<'_, Vec<(u64, Payload)>> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Measurements changed, dropped or garbled so far.
    pub(crate) fn applied(&self) -> u64 {
        self.injector().applied()
    }
}

/// The faults of `config`, refusing a crash fault unless `crash` (the bed-sim process).
///
/// # Errors
/// An invalid fault, or a crash fault an embedded bed cannot inject, naming its field.
pub(crate) fn check(config: &FaultsConfig, crash: bool) -> Result<Vec<Fault>, FaultsError> {
    let faults = config.faults()?;
    for (index, fault) in faults.iter().enumerate() {
        can_crash(fault, crash).map_err(|CrashRefused| FaultsError::Crash { index })?;
    }
    Ok(faults)
}

/// Whether `fault` can be injected where a crash is possible only if `crash`.
fn can_crash(fault: &Fault, crash: bool) -> Result<(), CrashRefused> {
    if matches!(fault.kind, FaultKind::Crash { .. }) && !crash {
        return Err(CrashRefused);
    }
    Ok(())
}

fn send(payload: &Payload, outputs: &BedOutputs, buf: &mut Vec<u8>) {
    match payload {
        Payload::Message(m) => outputs.measurement(m, buf),
        Payload::Bytes(bytes) => outputs.measurement_bytes(bytes),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `[faults]` table of `inject` (TOML).
    fn config(inject: &str) -> FaultsConfig {
        toml::from_str(inject).unwrap()
    }

    /// A crash in the `[faults]` table of a bed that cannot crash is refused by its index; an
    /// invalid fault by its field and rule.
    #[test]
    fn a_crash_without_a_process_and_an_invalid_fault_are_refused_by_variant() {
        let crashing = config(
            "[[inject]]\nfault = \"freeze\"\nat_s = 1\n[[inject]]\nfault = \"crash\"\nat_s = 2\n",
        );
        let refused = check(&crashing, false).unwrap_err();
        assert!(matches!(refused, FaultsError::Crash { index: 1 }));
        assert_eq!(
            refused.to_string(),
            "faults.inject[1].fault is `crash`, which only the bed-sim process can do (an \
             embedded bed cannot crash its host)"
        );
        assert_eq!(check(&crashing, true).unwrap().len(), 2);
        let faults = Faults {
            config: crashing,
            ..Faults::default()
        };
        assert!(matches!(
            FaultEdge::new(&faults, "b"),
            Err(FaultsError::Crash { index: 1 })
        ));
        let invalid = config("[[inject]]\nfault = \"loss\"\nfraction = 2\n");
        let refused = check(&invalid, true).unwrap_err();
        assert!(
            matches!(&refused, FaultsError::Invalid(e) if e.field() == "faults.inject[0].fraction")
        );
        assert_eq!(
            refused.to_string(),
            invalid.faults().unwrap_err().to_string()
        );
    }

    /// A fault given at run time is refused by variant: a crash the bed cannot do, an invalid
    /// fault, one more than the bed holds; the reply's `error` is the message.
    #[test]
    fn a_fault_at_run_time_is_refused_by_variant() {
        let edge = FaultEdge::new(&Faults::default(), "b").unwrap();
        let crash = r#"{"fault": "crash"}"#;
        assert!(matches!(edge.add(crash, 0.0), Err(InjectError::Crash)));
        let reply: serde_json::Value = serde_json::from_str(&edge.inject(crash)).unwrap();
        assert_eq!(
            reply["error"],
            "fault.fault is `crash`, which only the bed-sim process can do (an embedded bed \
             cannot crash its host)"
        );
        assert!(matches!(
            edge.add(r#"{"fault": "loss", "fraction": 2}"#, 0.0),
            Err(InjectError::Invalid(e)) if e.field() == "fault.fraction"
        ));
        for _ in 0..bed_sim::fault::MAX_FAULTS {
            edge.add(r#"{"fault": "freeze"}"#, 0.0).unwrap();
        }
        let full = edge.add(r#"{"fault": "freeze"}"#, 0.0).unwrap_err();
        assert!(matches!(full, InjectError::Full(TooManyFaults)));
        assert_eq!(full.to_string(), format!("fault: {TooManyFaults}"));
    }
}

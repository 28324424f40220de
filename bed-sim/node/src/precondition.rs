//! The preconditioning queryable `ptb/v1/<bed>/precondition` (docs/protocol.md, section 10) at
//! the edge of both servers. The lock-step server carries a command out to its end in bed time
//! before it replies ([`bed_sim::lockstep::LockstepBed::precondition`]); the real-time server hands it to its
//! loop, replies `running`, and reports the state and conditions to `status` queries.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use bed_sim::procedure;
use bed_sim::{Bed, PreconditionError};
use ptb_protocol::precondition::{PreconditionCommand, PreconditionReply, PreconditionState};
use zenoh::query::Query;

/// A query's command, or the reply that refuses it (larger than
/// [`ptb_protocol::MAX_BED_QUERY_BYTES`], not JSON, unknown command, bad numbers).
pub(crate) fn parse(query: &Query) -> Result<PreconditionCommand, PreconditionReply> {
    let text = ptb_zenoh::query::payload_text(query, ptb_protocol::MAX_BED_QUERY_BYTES)
        .map_err(|e| PreconditionReply::refused(format!("precondition query: {e}")))?;
    let command: PreconditionCommand = serde_json::from_str(&text)
        .map_err(|e| PreconditionReply::refused(format!("precondition query: {e}")))?;
    command
        .validate()
        .map_err(|e| PreconditionReply::refused(e.to_string()))?;
    Ok(command)
}

/// Sends `reply` (as JSON) to `query`.
pub(crate) fn reply(query: &Query, reply: &PreconditionReply) {
    let text = serde_json::to_string(reply).unwrap_or_default();
    if let Err(e) = ptb_zenoh::query::reply(query, &text) {
        tracing::warn!("cannot reply to a precondition query: {e}");
    }
}

/// The lock-step server's answer to `command` (carried out to its end), logged.
pub(crate) fn logged(command: &PreconditionCommand, reply: PreconditionReply) -> PreconditionReply {
    match (&reply.error, &reply.conditions) {
        (Some(error), _) => tracing::warn!(?command, "precondition refused: {error}"),
        (None, Some(conditions)) if *command != PreconditionCommand::Status => {
            tracing::info!(?command, ?conditions, "preconditioned");
        }
        _ => {}
    }
    reply
}

/// Loop ticks between two updates of the conditions that `status` reports.
const REPORT_EVERY_TICKS: u64 = 100;

/// What the real-time server's queryable and loop share: the command handed over and the last
/// report. The loop never waits for it (`try_lock` only).
#[derive(Default)]
pub(crate) struct Conditioner {
    pending: Mutex<Option<PreconditionCommand>>,
    has_pending: AtomicBool,
    /// The reply a `status` query gets; `None` until the loop's first report.
    report: Mutex<Option<PreconditionReply>>,
}

impl Conditioner {
    /// Answers a query: a command is handed to the loop (`running`, or refused at once if
    /// invalid); `status` gets the loop's last report.
    pub(crate) fn on_query(&self, query: &Query) {
        let answer = match parse(query) {
            Err(refused) => refused,
            Ok(PreconditionCommand::Status) => self.report(),
            Ok(command) => {
                *lock(&self.pending) = Some(command);
                // Before the report says `running`: the loop skips its report while a command
                // waits, so the report never shows an earlier command's `done` for this one.
                self.has_pending.store(true, Ordering::Release);
                let mut report = lock(&self.report);
                let conditions = report.as_ref().and_then(|r| r.conditions);
                *report =
                    conditions.map(|c| PreconditionReply::accepted(PreconditionState::Running, c));
                tracing::info!(?command, "precondition handed to the loop");
                report.clone().unwrap_or_else(not_started)
            }
        };
        reply(query, &answer);
    }

    fn report(&self) -> PreconditionReply {
        lock(&self.report).clone().unwrap_or_else(not_started)
    }

    /// The command handed over, if there is one and the queryable is not handing one over.
    fn take_pending(&self) -> Option<PreconditionCommand> {
        if !self.has_pending.load(Ordering::Acquire) {
            return None;
        }
        let mut pending = self.pending.try_lock().ok()?;
        self.has_pending.store(false, Ordering::Release);
        pending.take()
    }

    /// In the loop, before tick `tick`'s step: starts a handed-over command on `bed`, and every
    /// [`REPORT_EVERY_TICKS`] updates the report (never waiting, except to report a command
    /// it has just started).
    pub(crate) fn before_step(&self, bed: &mut Bed, tick: u64) {
        let started = self.take_pending().map(|command| start(bed, &command));
        let mut report = match started {
            Some(_) => lock(&self.report),
            None if tick % REPORT_EVERY_TICKS == 0 => match self.report.try_lock() {
                Ok(report) => report,
                Err(_) => return,
            },
            None => return,
        };
        *report = match started {
            Some(Err(error)) => Some(PreconditionReply::refused(error.to_string())),
            // A command waits (its `running` stays), or a refusal stays the answer until the
            // next command.
            None if self.has_pending.load(Ordering::Acquire)
                || report.as_ref().is_some_and(|r| !r.ok) =>
            {
                return
            }
            _ => Some(PreconditionReply::accepted(
                procedure::state(bed.precondition_status()),
                procedure::conditions(bed),
            )),
        };
    }
}

/// Starts `command` on `bed` (`status`: nothing to start).
fn start(bed: &mut Bed, command: &PreconditionCommand) -> Result<(), PreconditionError> {
    bed.precondition(*command).inspect_err(|e| {
        tracing::warn!(?command, "precondition refused: {e}");
    })
}

fn not_started() -> PreconditionReply {
    PreconditionReply::refused("the bed's loop has not started yet")
}

/// Locks `m`, also after a panic elsewhere (the data is a plain value).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

//! The bed on Zenoh, lock-step (virtual time): it answers each set-point by advancing the
//! simulation by the set-point's `hold_s` with the pedals of the same step, then publishes the
//! telemetry and the measurement that echoes the set-point's sequence.
//!
//! Messages that do not decode, fail validation or belong to no step are dropped and counted
//! (never printed one by one: a flood of bad messages must not flood the log).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use bed_sim::{Bed, BedInput};
use ptb_protocol::{DecodeError, DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, Header};
use zenoh::Session;

use crate::outputs::BedOutputs;

/// What the node did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeStats {
    /// Steps simulated and answered.
    pub steps: u64,
    /// Messages dropped (malformed, implausible, out of order).
    pub rejected: u64,
    /// Repeated steps answered from the cache.
    pub repeated: u64,
}

enum Incoming {
    Setpoint(Result<DynoSetpoint, DecodeError>),
    Pedals(Result<DriverPedals, DecodeError>),
}

/// Serves `bed` as bed `bed_id` on `session` until `stop` is set.
pub fn serve_lockstep(
    session: &Session,
    bed_id: &str,
    mut bed: Bed,
    stop: &AtomicBool,
) -> Result<NodeStats, String> {
    let z = |e: zenoh::Error| e.to_string();
    let (tx, rx) = mpsc::channel();
    let tx2 = tx.clone();
    let _setpoints = ptb_zenoh::subscribe::<DynoSetpoint>(session, bed_id, move |m| {
        let _ = tx.send(Incoming::Setpoint(m));
    })
    .map_err(z)?;
    let _pedals = ptb_zenoh::subscribe::<DriverPedals>(session, bed_id, move |m| {
        let _ = tx2.send(Incoming::Pedals(m));
    })
    .map_err(z)?;
    let outputs = BedOutputs::declare(session, bed_id)?;
    let mut buf = Vec::with_capacity(256);

    let mut stats = NodeStats::default();
    let mut pedals: Option<DriverPedals> = None;
    let mut pending: Option<DynoSetpoint> = None;
    // The last answer, kept to repeat it when the daemon publishes the same step again.
    let mut last: Option<(u64, ptb_protocol::PowertrainTelemetry, DynoMeasurement)> = None;
    while !stop.load(Ordering::Relaxed) {
        let msg = match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        match msg {
            Incoming::Setpoint(Ok(sp)) if sp.hold_s > 0.0 => pending = Some(sp),
            Incoming::Pedals(Ok(p)) => pedals = Some(p),
            Incoming::Setpoint(_) | Incoming::Pedals(Err(_)) => stats.rejected += 1,
        }
        let (Some(sp), Some(p)) = (pending, pedals) else {
            continue;
        };
        let seq = sp.header.sequence_number;
        if p.header.sequence_number != seq {
            // Wait for the pedals of this step; pedals of a later step mean the set-point is stale.
            if p.header.sequence_number > seq {
                stats.rejected += 1;
                pending = None;
            }
            continue;
        }
        pending = None;
        match last {
            Some((last_seq, telemetry, measurement)) if last_seq == seq => {
                outputs.telemetry(&telemetry, &mut buf);
                outputs.measurement(&measurement, &mut buf);
                stats.repeated += 1;
                continue;
            }
            Some((last_seq, ..)) if last_seq > seq => {
                stats.rejected += 1;
                continue;
            }
            _ => {}
        }
        let input = BedInput {
            setpoint_speed_rad_s: sp.speed_rad_s,
            setpoint_acceleration_rad_s2: sp.acceleration_rad_s2,
            accelerator: p.accelerator,
            brake: p.brake,
            drive: p.drive_mode == DriveMode::Drive,
        };
        let out = bed.step(&input, sp.hold_s);
        let now = ptb_zenoh::header_time_ns();
        let telemetry = out.telemetry.message(seq, bed.time_s(), now);
        let measurement = DynoMeasurement {
            header: Header::new(seq, now),
            setpoint_sequence: seq,
            bed_time_s: bed.time_s(),
            shaft_torque_nm: out.shaft_torque_nm,
            speed_rad_s: out.dyno_speed_rad_s,
            status: out.status,
        };
        // Telemetry first: the daemon waits for the measurement.
        outputs.telemetry(&telemetry, &mut buf);
        outputs.measurement(&measurement, &mut buf);
        last = Some((seq, telemetry, measurement));
        stats.steps += 1;
    }
    Ok(stats)
}

//! The bed on Zenoh, lock-step (virtual time): it answers each set-point by advancing the
//! simulation by the set-point's `hold_s` with the pedals of the same step, then publishes the
//! telemetry and the measurement that echoes the set-point's sequence.
//!
//! Messages that do not decode, fail validation or belong to no step are dropped and counted.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use ptb_protocol::{
    decode, encode_into, keys, DriverPedals, DynoMeasurement, DynoSetpoint, Header,
    PowertrainTelemetry,
};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

use crate::{Bed, BedInput, Telemetry};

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
    Setpoint(Vec<u8>),
    Pedals(Vec<u8>),
}

fn wall_time_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// What every bed publishes: measurements (real-time QoS), telemetry, and its liveliness
/// token for as long as this lives.
pub(crate) struct BedOutputs {
    pub(crate) measurement: Publisher<'static>,
    pub(crate) telemetry: Publisher<'static>,
    _token: LivelinessToken,
}

impl BedOutputs {
    /// Declares the publishers and the token of bed `bed_id`.
    pub(crate) fn declare(session: &Session, bed_id: &str) -> Result<Self, String> {
        let z = |e: zenoh::Error| e.to_string();
        Ok(Self {
            measurement: session
                .declare_publisher(keys::key::<DynoMeasurement>(bed_id))
                .priority(Priority::RealTime)
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .wait()
                .map_err(z)?,
            telemetry: session
                .declare_publisher(keys::key::<PowertrainTelemetry>(bed_id))
                .priority(Priority::DataHigh)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(z)?,
            _token: session
                .liveliness()
                .declare_token(keys::bed_liveliness(bed_id))
                .wait()
                .map_err(z)?,
        })
    }
}

/// The protocol's telemetry message for the bed's telemetry.
pub fn telemetry_message(
    t: &Telemetry,
    sequence: u64,
    bed_time_s: f64,
    publish_time_ns: u64,
) -> PowertrainTelemetry {
    PowertrainTelemetry {
        header: Header::new(sequence, publish_time_ns),
        bed_time_s,
        present: t.present,
        storage_soc: t.storage_soc,
        storage_voltage_v: t.storage_voltage_v,
        storage_current_a: t.storage_current_a,
        storage_energy_j: t.storage_energy_j,
        engine_speed_rad_s: t.engine_speed_rad_s,
        engine_torque_nm: t.engine_torque_nm,
        emachine_speed_rad_s: t.emachine_speed_rad_s,
        emachine_torque_nm: t.emachine_torque_nm,
        gear: t.gear,
        shifting: t.shifting,
    }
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
    let _setpoints = session
        .declare_subscriber(keys::key::<DynoSetpoint>(bed_id))
        .callback(move |s| {
            let _ = tx.send(Incoming::Setpoint(s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(z)?;
    let _pedals = session
        .declare_subscriber(keys::key::<DriverPedals>(bed_id))
        .callback(move |s| {
            let _ = tx2.send(Incoming::Pedals(s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(z)?;
    let outputs = BedOutputs::declare(session, bed_id)?;
    let (measurement, telemetry) = (&outputs.measurement, &outputs.telemetry);

    let mut stats = NodeStats::default();
    let mut pedals: Option<DriverPedals> = None;
    let mut pending: Option<DynoSetpoint> = None;
    // The last answer, kept to repeat it when the daemon publishes the same step again.
    let mut last_seq: Option<u64> = None;
    let (mut telemetry_buf, mut measurement_buf) =
        (Vec::with_capacity(256), Vec::with_capacity(256));
    while !stop.load(Ordering::Relaxed) {
        let msg = match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => m,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        match msg {
            Incoming::Setpoint(bytes) => match decode::<DynoSetpoint>(&bytes) {
                Ok(sp) if sp.hold_s > 0.0 => pending = Some(sp),
                other => {
                    eprintln!("DEBUG SP {other:?}");
                    stats.rejected += 1
                }
            },
            Incoming::Pedals(bytes) => match decode::<DriverPedals>(&bytes) {
                Ok(p) => pedals = Some(p),
                Err(e) => {
                    eprintln!("DEBUG PED {e:?}");
                    stats.rejected += 1
                }
            },
        }
        let (Some(sp), Some(p)) = (pending, pedals) else {
            continue;
        };
        if p.header.sequence_number != sp.header.sequence_number {
            // Wait for the pedals of this step; pedals of a later step mean the set-point is stale.
            if p.header.sequence_number > sp.header.sequence_number {
                stats.rejected += 1;
                pending = None;
            }
            continue;
        }
        pending = None;
        if let Some(seq) = last_seq {
            if seq == sp.header.sequence_number {
                telemetry.put(telemetry_buf.as_slice()).wait().map_err(z)?;
                measurement
                    .put(measurement_buf.as_slice())
                    .wait()
                    .map_err(z)?;
                stats.repeated += 1;
                continue;
            }
            if seq > sp.header.sequence_number {
                stats.rejected += 1;
                continue;
            }
        }
        let input = BedInput {
            setpoint_speed_rad_s: sp.speed_rad_s,
            setpoint_acceleration_rad_s2: sp.acceleration_rad_s2,
            accelerator: p.accelerator,
            brake: p.brake,
            drive: p.drive_mode == ptb_protocol::DriveMode::Drive,
        };
        let out = bed.step(&input, sp.hold_s);
        let seq = sp.header.sequence_number;
        let now = wall_time_ns();
        encode_into(
            &telemetry_message(&out.telemetry, seq, bed.time_s(), now),
            &mut telemetry_buf,
        );
        telemetry.put(telemetry_buf.as_slice()).wait().map_err(z)?;
        let m = DynoMeasurement {
            header: Header::new(seq, now),
            setpoint_sequence: seq,
            bed_time_s: bed.time_s(),
            shaft_torque_nm: out.shaft_torque_nm,
            speed_rad_s: out.dyno_speed_rad_s,
            status: out.status,
        };
        encode_into(&m, &mut measurement_buf);
        measurement
            .put(measurement_buf.as_slice())
            .wait()
            .map_err(z)?;
        last_seq = Some(seq);
        stats.steps += 1;
    }
    Ok(stats)
}

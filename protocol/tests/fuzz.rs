//! Property tests: valid messages round trip, and `decode` of any bytes
//! (random, or mutated valid payloads) never panics and either fails or
//! yields a message that validates and re-encodes to bytes that decode equal.

use std::fmt::Debug;

use proptest::prelude::*;
use ptb_protocol::{
    decode, encode, present, status, DaemonState, DaemonView, DecodeError, DriveMode, DriverPedals,
    DynoMeasurement, DynoSetpoint, Header, LoopStatistics, Message, Percentiles,
    PowertrainTelemetry, RunPhase, SetpointMode,
};

fn header() -> impl Strategy<Value = Header> {
    (any::<u64>(), any::<u64>()).prop_map(|(sequence, time)| Header::new(sequence, time))
}

/// A time in s: non-negative.
fn time_s() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), 0.0..1e7, Just(f64::MAX)]
}

/// Any finite value, including the extremes.
fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(-0.0),
        Just(f64::MAX),
        Just(f64::MIN),
        Just(f64::MIN_POSITIVE),
        -1e9..1e9,
    ]
}

fn fraction() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), Just(1.0), 0.0..=1.0]
}

/// A set-point hold in s: `0..=1`, including typical loop periods.
fn hold_s() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), Just(1e-4), Just(1e-3), Just(1.0), 0.0..=1.0]
}

fn setpoint() -> impl Strategy<Value = DynoSetpoint> {
    (
        header(),
        time_s(),
        finite(),
        finite(),
        hold_s(),
        0u8..3,
        any::<u64>(),
    )
        .prop_map(
            |(header, t, speed, accel, hold_s, mode, run_id)| DynoSetpoint {
                header,
                test_time_s: t,
                speed_rad_s: speed,
                acceleration_rad_s2: accel,
                hold_s,
                mode: SetpointMode::try_from(mode).expect("valid mode"),
                run_id,
            },
        )
}

fn measurement() -> impl Strategy<Value = DynoMeasurement> {
    (
        header(),
        any::<u64>(),
        time_s(),
        finite(),
        finite(),
        0u32..16,
        any::<u64>(),
    )
        .prop_map(
            |(header, setpoint_sequence, t, torque, speed, status, run_id)| DynoMeasurement {
                header,
                setpoint_sequence,
                bed_time_s: t,
                shaft_torque_nm: torque,
                speed_rad_s: speed,
                status,
                run_id,
            },
        )
}

fn pedals() -> impl Strategy<Value = DriverPedals> {
    (
        header(),
        time_s(),
        fraction(),
        fraction(),
        0u8..3,
        any::<u64>(),
    )
        .prop_map(
            |(header, t, accelerator, brake, mode, run_id)| DriverPedals {
                header,
                test_time_s: t,
                accelerator,
                brake,
                drive_mode: DriveMode::try_from(mode).expect("valid drive mode"),
                run_id,
            },
        )
}

fn telemetry() -> impl Strategy<Value = PowertrainTelemetry> {
    (
        header(),
        time_s(),
        0u32..16,
        (fraction(), finite(), finite(), finite()),
        (finite(), finite(), finite(), finite()),
        (any::<i8>(), any::<bool>()),
        any::<u64>(),
    )
        .prop_map(
            |(header, t, bits, storage, machines, (gear, shifting), run_id)| {
                let on = |flag: u32, v: f64| if bits & flag != 0 { v } else { 0.0 };
                let has_gear = bits & present::GEAR != 0;
                PowertrainTelemetry {
                    header,
                    bed_time_s: t,
                    present: bits,
                    storage_soc: on(present::STORAGE, storage.0),
                    storage_voltage_v: on(present::STORAGE, storage.1),
                    storage_current_a: on(present::STORAGE, storage.2),
                    storage_energy_j: on(present::STORAGE, storage.3),
                    engine_speed_rad_s: on(present::ENGINE, machines.0),
                    engine_torque_nm: on(present::ENGINE, machines.1),
                    emachine_speed_rad_s: on(present::EMACHINE, machines.2),
                    emachine_torque_nm: on(present::EMACHINE, machines.3),
                    gear: if has_gear { gear } else { 0 },
                    shifting: has_gear && shifting,
                    run_id,
                }
            },
        )
}

fn state() -> impl Strategy<Value = DaemonState> {
    (
        header(),
        0u8..8,
        (time_s(), time_s(), finite(), finite()),
        (finite(), finite(), finite()),
        (any::<u64>(), any::<u64>(), any::<u64>()),
    )
        .prop_map(
            |(
                header,
                phase,
                (t, target, speed, gradient),
                (force, power, work),
                (steps, rej, run_id),
            )| {
                DaemonState {
                    header,
                    phase: RunPhase::try_from(phase).expect("valid phase"),
                    test_time_s: t,
                    target_speed_mps: target,
                    vehicle_speed_mps: speed,
                    gradient_percent: gradient,
                    wheel_force_n: force,
                    wheel_power_w: power,
                    system_work_j: work,
                    steps,
                    rejected_messages: rej,
                    run_id,
                }
            },
        )
}

/// A duration in µs: non-negative, including the extremes.
fn duration_us() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(f64::MIN_POSITIVE),
        Just(f64::MAX),
        0.0..1e3,
        0.0..1e7,
    ]
}

/// Monotone percentiles: four durations, sorted.
fn percentiles() -> impl Strategy<Value = Percentiles> {
    [duration_us(), duration_us(), duration_us(), duration_us()].prop_map(|mut v| {
        v.sort_by(f64::total_cmp);
        Percentiles {
            p50: v[0],
            p99: v[1],
            p999: v[2],
            max: v[3],
        }
    })
}

/// A loop rate in Hz: `(0, 100000]`.
fn rate_hz() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::MIN_POSITIVE),
        Just(1000.0),
        Just(100_000.0),
        1e-6..=100_000.0,
    ]
}

fn loop_statistics() -> impl Strategy<Value = LoopStatistics> {
    (
        header(),
        time_s(),
        rate_hz(),
        (any::<u64>(), any::<u64>()),
        [percentiles(), percentiles(), percentiles(), percentiles()],
        any::<u64>(),
    )
        .prop_map(
            |(header, t, rate_hz, (steps, missed), [jitter, compute, age, rtt], run_id)| {
                LoopStatistics {
                    header,
                    test_time_s: t,
                    rate_hz,
                    steps,
                    missed_deadlines: missed,
                    jitter_us: jitter,
                    compute_us: compute,
                    measurement_age_us: age,
                    rtt_us: rtt,
                    run_id,
                }
            },
        )
}

/// The encoding of a valid message of any type.
fn valid_payload() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        setpoint().prop_map(|m| encode(&m)),
        measurement().prop_map(|m| encode(&m)),
        pedals().prop_map(|m| encode(&m)),
        telemetry().prop_map(|m| encode(&m)),
        state().prop_map(|m| encode(&m)),
        loop_statistics().prop_map(|m| encode(&m)),
    ]
}

/// If `bytes` decode as `M`, the message validates and survives a round trip.
fn decodes_sanely<M: Message + PartialEq + Debug>(bytes: &[u8]) -> Result<(), TestCaseError> {
    if let Ok(msg) = decode::<M>(bytes) {
        prop_assert_eq!(msg.validate(), Ok(()));
        prop_assert_eq!(
            msg.header().protocol_version,
            ptb_protocol::PROTOCOL_VERSION
        );
        prop_assert_eq!(decode::<M>(&encode(&msg)), Ok(msg));
    }
    Ok(())
}

fn decodes_sanely_as_any_type(bytes: &[u8]) -> Result<(), TestCaseError> {
    decodes_sanely::<DynoSetpoint>(bytes)?;
    decodes_sanely::<DynoMeasurement>(bytes)?;
    decodes_sanely::<DriverPedals>(bytes)?;
    decodes_sanely::<PowertrainTelemetry>(bytes)?;
    decodes_sanely::<DaemonState>(bytes)?;
    decodes_sanely::<DaemonView>(bytes)?;
    decodes_sanely::<LoopStatistics>(bytes)
}

fn round_trips<M: Message + PartialEq + Debug>(msg: M, len: usize) -> Result<(), TestCaseError> {
    prop_assert_eq!(msg.validate(), Ok(()));
    let bytes = encode(&msg);
    prop_assert_eq!(bytes.len(), len);
    prop_assert_eq!(decode::<M>(&bytes), Ok(msg));
    Ok(())
}

proptest! {
    #[test]
    fn valid_setpoints_round_trip(msg in setpoint()) {
        round_trips(msg, 76)?;
    }

    #[test]
    fn holds_outside_zero_to_one_second_are_rejected(
        msg in setpoint(),
        hold_s in prop_oneof![-1e9..-1e-12, 1.000_000_001..1e9],
    ) {
        let msg = DynoSetpoint { hold_s, ..msg };
        prop_assert_eq!(
            decode::<DynoSetpoint>(&encode(&msg)),
            Err(DecodeError::OutOfRange { field: "hold_s", value: hold_s })
        );
    }

    #[test]
    fn valid_measurements_round_trip(msg in measurement()) {
        prop_assert_eq!(msg.status & !(status::DYNO_FAULT | status::TORQUE_OVERRANGE
            | status::SPEED_OVERRANGE | status::NOT_READY), 0);
        round_trips(msg, 76)?;
    }

    #[test]
    fn valid_pedals_round_trip(msg in pedals()) {
        round_trips(msg, 68)?;
    }

    #[test]
    fn valid_telemetry_round_trips(msg in telemetry()) {
        round_trips(msg, 124)?;
    }

    #[test]
    fn valid_states_round_trip(msg in state()) {
        round_trips(msg, 116)?;
    }

    #[test]
    fn valid_loop_statistics_round_trip(msg in loop_statistics()) {
        round_trips(msg, 196)?;
    }

    /// Swapping two different percentiles of one field breaks the order, and
    /// the error names the first member below its predecessor.
    #[test]
    fn unordered_percentiles_are_rejected(
        msg in loop_statistics(),
        field in 0usize..4,
        (i, j) in (0usize..4, 0usize..4),
    ) {
        let mut msg = msg;
        let fields = [
            &mut msg.jitter_us,
            &mut msg.compute_us,
            &mut msg.measurement_age_us,
            &mut msg.rtt_us,
        ];
        let p = fields.into_iter().nth(field).expect("four fields");
        let mut v = [p.p50, p.p99, p.p999, p.max];
        prop_assume!(v[i.min(j)] < v[i.max(j)]);
        v.swap(i, j);
        (p.p50, p.p99, p.p999, p.max) = (v[0], v[1], v[2], v[3]);
        let first = (1..4).find(|&k| v[k] < v[k - 1]).expect("out of order");
        let name = ["jitter_us", "compute_us", "measurement_age_us", "rtt_us"][field];
        let member = ["p50", "p99", "p999", "max"][first];
        match decode::<LoopStatistics>(&encode(&msg)) {
            Err(DecodeError::OutOfRange { field, value }) => {
                prop_assert_eq!(field, format!("{name}.{member}"));
                prop_assert_eq!(value, v[first]);
            }
            other => prop_assert!(false, "expected OutOfRange, got {:?}", other),
        }
    }

    /// Bodies of exactly the length of `LoopStatistics` (plus padding) with
    /// random content behind a valid header never panic, and whatever
    /// decodes is valid.
    #[test]
    fn random_loop_statistics_bodies_never_panic(
        big_endian in any::<bool>(),
        body in proptest::collection::vec(any::<u8>(), 182..=185),
    ) {
        let mut bytes = if big_endian {
            vec![0x00, 0x00, 0x00, 0x00, 0x00, 0x01]
        } else {
            vec![0x00, 0x01, 0x00, 0x00, 0x01, 0x00]
        };
        bytes.extend_from_slice(&body);
        decodes_sanely::<LoopStatistics>(&bytes)?;
    }

    /// Random doubles (any bit pattern) in every `LoopStatistics` field:
    /// decoding never panics and accepts exactly what validates.
    #[test]
    fn loop_statistics_of_arbitrary_doubles(
        msg in loop_statistics(),
        bits in proptest::collection::vec(any::<u64>(), 18),
    ) {
        let f = |k: usize| f64::from_bits(bits[k]);
        let p = |k: usize| Percentiles { p50: f(k), p99: f(k + 1), p999: f(k + 2), max: f(k + 3) };
        let msg = LoopStatistics {
            test_time_s: f(0),
            rate_hz: f(1),
            jitter_us: p(2),
            compute_us: p(6),
            measurement_age_us: p(10),
            rtt_us: p(14),
            ..msg
        };
        let bytes = encode(&msg);
        prop_assert_eq!(bytes.len(), 196);
        match msg.validate() {
            Ok(()) => prop_assert_eq!(decode::<LoopStatistics>(&bytes), Ok(msg)),
            Err(err) => prop_assert_eq!(decode::<LoopStatistics>(&bytes), Err(err)),
        }
        decodes_sanely::<LoopStatistics>(&bytes)?;
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
        decodes_sanely_as_any_type(&bytes)?;
    }

    /// Random bodies behind a valid encapsulation and version, so decoding
    /// gets past the first checks.
    #[test]
    fn random_bodies_never_panic(
        big_endian in any::<bool>(),
        body in proptest::collection::vec(any::<u8>(), 0..200),
    ) {
        let mut bytes = if big_endian {
            vec![0x00, 0x00, 0x00, 0x00, 0x00, 0x01]
        } else {
            vec![0x00, 0x01, 0x00, 0x00, 0x01, 0x00]
        };
        bytes.extend_from_slice(&body);
        decodes_sanely_as_any_type(&bytes)?;
    }

    #[test]
    fn mutated_payloads_never_panic(
        payload in valid_payload(),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 0..4),
        cut in proptest::option::of(any::<prop::sample::Index>()),
        appended in proptest::collection::vec(any::<u8>(), 0..9),
    ) {
        let mut bytes = payload;
        for (index, mask) in flips {
            let i = index.index(bytes.len());
            bytes[i] ^= mask;
        }
        if let Some(cut) = cut {
            bytes.truncate(cut.index(bytes.len() + 1));
        }
        bytes.extend_from_slice(&appended);
        decodes_sanely_as_any_type(&bytes)?;
    }
}

//! The byte layout, round trips and typed rejections of `encode` / `decode`.

use std::fmt::Debug;

use ptb_protocol::{
    decode, encode, encode_into, present, status, DaemonState, DaemonView, DecodeError, DriveMode,
    DriverPedals, DynoMeasurement, DynoSetpoint, Header, LoopStatistics, Message, Percentiles,
    PowertrainTelemetry, RunPhase, SetpointMode, MAX_PAYLOAD_BYTES,
};

fn setpoint() -> DynoSetpoint {
    DynoSetpoint {
        header: Header::new(0x0102_0304_0506_0708, 0x1112_1314_1516_1718),
        test_time_s: 1.5,
        speed_rad_s: 100.0,
        acceleration_rad_s2: -2.0,
        hold_s: 0.001,
        mode: SetpointMode::SafeStop,
        run_id: 0x2122_2324_2526_2728,
    }
}

fn measurement() -> DynoMeasurement {
    DynoMeasurement {
        header: Header::new(5, 1_700_000_000_000_000_000),
        setpoint_sequence: 4,
        bed_time_s: 0.25,
        shaft_torque_nm: 250.0,
        speed_rad_s: 100.0,
        status: status::TORQUE_OVERRANGE | status::NOT_READY,
        run_id: 1_765_787_000_123,
    }
}

fn pedals() -> DriverPedals {
    DriverPedals {
        header: Header::new(9, 0),
        test_time_s: 12.25,
        accelerator: 0.3,
        brake: 0.0,
        drive_mode: DriveMode::Drive,
        run_id: 1_765_787_000_123,
    }
}

fn telemetry() -> PowertrainTelemetry {
    PowertrainTelemetry {
        header: Header::new(3, 123),
        bed_time_s: 7.5,
        present: present::STORAGE | present::ENGINE | present::EMACHINE | present::GEAR,
        storage_soc: 0.55,
        storage_voltage_v: 650.0,
        storage_current_a: -120.5,
        storage_energy_j: -1.5e5,
        engine_speed_rad_s: 157.0,
        engine_torque_nm: 800.0,
        emachine_speed_rad_s: 314.0,
        emachine_torque_nm: -200.0,
        gear: -1,
        shifting: true,
        run_id: 1_765_787_000_123,
    }
}

fn state() -> DaemonState {
    DaemonState {
        header: Header::new(u64::MAX, u64::MAX - 1),
        phase: RunPhase::Running,
        test_time_s: 600.0,
        target_speed_mps: 22.2,
        vehicle_speed_mps: 22.1,
        gradient_percent: -1.5,
        wheel_force_n: 3500.0,
        wheel_power_w: 77_350.0,
        system_work_j: 4.2e7,
        steps: 600_000,
        rejected_messages: 2,
        run_id: 1_765_787_000_123,
    }
}

fn loop_statistics() -> LoopStatistics {
    LoopStatistics {
        header: Header::new(3600, 1_700_000_000_000_000_000),
        test_time_s: 60.0,
        rate_hz: 1000.0,
        steps: 60_000,
        missed_deadlines: 2,
        jitter_us: Percentiles {
            p50: 2.0,
            p99: 12.5,
            p999: 40.0,
            max: 95.0,
        },
        compute_us: Percentiles {
            p50: 8.0,
            p99: 16.0,
            p999: 24.0,
            max: 31.25,
        },
        measurement_age_us: Percentiles {
            p50: 100.0,
            p99: 500.0,
            p999: 750.0,
            max: 1000.0,
        },
        rtt_us: Percentiles {
            p50: 250.0,
            p99: 400.0,
            p999: 600.0,
            max: 1200.0,
        },
        run_id: 1_765_787_000_123,
    }
}

/// The `Percentiles` fields of `LoopStatistics` and their body offsets.
const PERCENTILE_FIELDS: [(&str, usize); 4] = [
    ("jitter_us", 56),
    ("compute_us", 88),
    ("measurement_age_us", 120),
    ("rtt_us", 152),
];

/// The members of `Percentiles`, 8 bytes apart.
const PERCENTILE_MEMBERS: [&str; 4] = ["p50", "p99", "p999", "max"];

/// Encodes, checks the encoded length and decodes back.
fn round_trip<M: Message + PartialEq + Debug>(msg: &M, encoded_len: usize) {
    msg.validate().expect("sample is valid");
    let bytes = encode(msg);
    assert_eq!(bytes.len(), encoded_len, "{}", M::TYPE_NAME);
    assert_eq!(&bytes[..4], [0x00, 0x01, 0x00, 0x00], "CDR_LE header");
    assert_eq!(decode::<M>(&bytes).as_ref(), Ok(msg), "{}", M::TYPE_NAME);
}

#[test]
fn every_message_round_trips_with_its_fixed_size() {
    round_trip(&setpoint(), 76);
    round_trip(&measurement(), 76);
    round_trip(&pedals(), 68);
    round_trip(&telemetry(), 124);
    round_trip(&state(), 116);
    round_trip(&loop_statistics(), 196);
    for mode in [
        SetpointMode::Speed,
        SetpointMode::SafeStop,
        SetpointMode::Idle,
    ] {
        round_trip(&DynoSetpoint { mode, ..setpoint() }, 76);
    }
    for hold_s in [0.0, 1e-4, 0.02, 1.0] {
        round_trip(
            &DynoSetpoint {
                hold_s,
                ..setpoint()
            },
            76,
        );
    }
    for drive_mode in [DriveMode::Off, DriveMode::Ready, DriveMode::Drive] {
        round_trip(
            &DriverPedals {
                drive_mode,
                ..pedals()
            },
            68,
        );
    }
    for phase in [
        RunPhase::Idle,
        RunPhase::Loaded,
        RunPhase::Running,
        RunPhase::Stopping,
        RunPhase::Finished,
        RunPhase::Faulted,
        RunPhase::Armed,
        RunPhase::Stopped,
    ] {
        round_trip(&DaemonState { phase, ..state() }, 116);
    }
    let no_groups = PowertrainTelemetry {
        present: 0,
        storage_soc: 0.0,
        storage_voltage_v: 0.0,
        storage_current_a: 0.0,
        storage_energy_j: 0.0,
        engine_speed_rad_s: 0.0,
        engine_torque_nm: 0.0,
        emachine_speed_rad_s: 0.0,
        emachine_torque_nm: 0.0,
        gear: 0,
        shifting: false,
        ..telemetry()
    };
    round_trip(&no_groups, 124);
    // No samples yet; equal percentiles; the extremes of the rate.
    let empty = LoopStatistics {
        header: Header::new(0, 0),
        test_time_s: 0.0,
        rate_hz: 100_000.0,
        steps: 0,
        missed_deadlines: 0,
        jitter_us: Percentiles::default(),
        compute_us: Percentiles::default(),
        measurement_age_us: Percentiles::default(),
        rtt_us: Percentiles::default(),
        run_id: 0,
    };
    round_trip(&empty, 196);
    let flat = Percentiles {
        p50: 7.0,
        p99: 7.0,
        p999: 7.0,
        max: 7.0,
    };
    for rate_hz in [f64::MIN_POSITIVE, 1e-3, 1.0, 10_000.0, 100_000.0] {
        round_trip(
            &LoopStatistics {
                rate_hz,
                jitter_us: flat,
                steps: u64::MAX,
                missed_deadlines: u64::MAX,
                ..loop_statistics()
            },
            196,
        );
    }
}

#[rustfmt::skip]
const SETPOINT_GOLDEN: [u8; 76] = [
    // encapsulation: CDR_LE, options 0
    0x00, 0x01, 0x00, 0x00,
    // body  0: header.protocol_version = 1 (uint16), then 6 padding bytes to align 8
    0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body  8: header.sequence_number = 0x0102030405060708 (uint64)
    0x08, 0x07, 0x06, 0x05, 0x04, 0x03, 0x02, 0x01,
    // body 16: header.publish_time_ns = 0x1112131415161718 (uint64)
    0x18, 0x17, 0x16, 0x15, 0x14, 0x13, 0x12, 0x11,
    // body 24: test_time_s = 1.5 (double)
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xf8, 0x3f,
    // body 32: speed_rad_s = 100.0 (double)
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x59, 0x40,
    // body 40: acceleration_rad_s2 = -2.0 (double)
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc0,
    // body 48: hold_s = 0.001 = 0x3f50624dd2f1a9fc (double)
    0xfc, 0xa9, 0xf1, 0xd2, 0x4d, 0x62, 0x50, 0x3f,
    // body 56: mode = SAFE_STOP (uint8), then 7 padding bytes to align 8
    0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body 64: run_id = 0x2122232425262728 (uint64); end of message
    0x28, 0x27, 0x26, 0x25, 0x24, 0x23, 0x22, 0x21,
];

#[rustfmt::skip]
const MEASUREMENT_GOLDEN: [u8; 76] = [
    0x00, 0x01, 0x00, 0x00,
    // body  0: header.protocol_version = 1, 6 padding bytes
    0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body  8: header.sequence_number = 5
    0x05, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body 16: header.publish_time_ns = 1_700_000_000_000_000_000 = 0x17979cfe362a0000
    0x00, 0x00, 0x2a, 0x36, 0xfe, 0x9c, 0x97, 0x17,
    // body 24: setpoint_sequence = 4 (uint64)
    0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body 32: bed_time_s = 0.25
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xd0, 0x3f,
    // body 40: shaft_torque_nm = 250.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x6f, 0x40,
    // body 48: speed_rad_s = 100.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x59, 0x40,
    // body 56: status = TORQUE_OVERRANGE | NOT_READY = 10 (uint32), then 4 padding bytes
    0x0a, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body 64: run_id = 1_765_787_000_123 = 0x19b211b5d3b (uint64)
    0x3b, 0x5d, 0x1b, 0x21, 0x9b, 0x01, 0x00, 0x00,
];

#[rustfmt::skip]
const LOOP_STATISTICS_GOLDEN: [u8; 196] = [
    // encapsulation: CDR_LE, options 0
    0x00, 0x01, 0x00, 0x00,
    // body   0: header.protocol_version = 1, 6 padding bytes
    0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body   8: header.sequence_number = 3600
    0x10, 0x0e, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body  16: header.publish_time_ns = 1_700_000_000_000_000_000
    0x00, 0x00, 0x2a, 0x36, 0xfe, 0x9c, 0x97, 0x17,
    // body  24: test_time_s = 60.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x4e, 0x40,
    // body  32: rate_hz = 1000.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x8f, 0x40,
    // body  40: steps = 60_000 = 0xea60 (uint64)
    0x60, 0xea, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body  48: missed_deadlines = 2 (uint64)
    0x02, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
    // body  56: jitter_us.p50 = 2.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x40,
    // body  64: jitter_us.p99 = 12.5
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x29, 0x40,
    // body  72: jitter_us.p999 = 40.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x44, 0x40,
    // body  80: jitter_us.max = 95.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0x57, 0x40,
    // body  88: compute_us.p50 = 8.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x20, 0x40,
    // body  96: compute_us.p99 = 16.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x30, 0x40,
    // body 104: compute_us.p999 = 24.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x38, 0x40,
    // body 112: compute_us.max = 31.25
    0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x3f, 0x40,
    // body 120: measurement_age_us.p50 = 100.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x59, 0x40,
    // body 128: measurement_age_us.p99 = 500.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x7f, 0x40,
    // body 136: measurement_age_us.p999 = 750.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x70, 0x87, 0x40,
    // body 144: measurement_age_us.max = 1000.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x8f, 0x40,
    // body 152: rtt_us.p50 = 250.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x40, 0x6f, 0x40,
    // body 160: rtt_us.p99 = 400.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x79, 0x40,
    // body 168: rtt_us.p999 = 600.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0x82, 0x40,
    // body 176: rtt_us.max = 1200.0
    0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0x92, 0x40,
    // body 184: run_id = 1_765_787_000_123 = 0x19b211b5d3b
    0x3b, 0x5d, 0x1b, 0x21, 0x9b, 0x01, 0x00, 0x00,
];

#[test]
fn setpoint_golden_bytes() {
    assert_eq!(encode(&setpoint()), SETPOINT_GOLDEN);
    assert_eq!(decode::<DynoSetpoint>(&SETPOINT_GOLDEN), Ok(setpoint()));
}

#[test]
fn measurement_golden_bytes() {
    assert_eq!(encode(&measurement()), MEASUREMENT_GOLDEN);
    assert_eq!(
        decode::<DynoMeasurement>(&MEASUREMENT_GOLDEN),
        Ok(measurement())
    );
}

#[test]
fn loop_statistics_golden_bytes() {
    assert_eq!(encode(&loop_statistics()), LOOP_STATISTICS_GOLDEN);
    assert_eq!(
        decode::<LoopStatistics>(&LOOP_STATISTICS_GOLDEN),
        Ok(loop_statistics())
    );
}

/// A hand-written CDR writer (aligning each primitive to its size from the
/// start of the body), independent of the codec under test.
struct Cdr {
    body: Vec<u8>,
    big_endian: bool,
}

impl Cdr {
    fn new(big_endian: bool) -> Self {
        Self {
            body: Vec::new(),
            big_endian,
        }
    }

    fn put<const N: usize>(&mut self, le: [u8; N]) -> &mut Self {
        while self.body.len() % N != 0 {
            self.body.push(0);
        }
        let mut bytes = le;
        if self.big_endian {
            bytes.reverse();
        }
        self.body.extend_from_slice(&bytes);
        self
    }

    fn u8(&mut self, v: u8) -> &mut Self {
        self.put(v.to_le_bytes())
    }
    fn i8(&mut self, v: i8) -> &mut Self {
        self.put(v.to_le_bytes())
    }
    fn u16(&mut self, v: u16) -> &mut Self {
        self.put(v.to_le_bytes())
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.put(v.to_le_bytes())
    }
    fn u64(&mut self, v: u64) -> &mut Self {
        self.put(v.to_le_bytes())
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.put(v.to_le_bytes())
    }

    fn header(&mut self, h: &Header) -> &mut Self {
        self.u16(h.protocol_version)
            .u64(h.sequence_number)
            .u64(h.publish_time_ns)
    }

    fn percentiles(&mut self, p: &Percentiles) -> &mut Self {
        self.f64(p.p50).f64(p.p99).f64(p.p999).f64(p.max)
    }

    fn payload(&self) -> Vec<u8> {
        let id = if self.big_endian { 0x00 } else { 0x01 };
        let mut out = vec![0x00, id, 0x00, 0x00];
        out.extend_from_slice(&self.body);
        out
    }
}

fn hand_setpoint(m: &DynoSetpoint, big_endian: bool) -> Vec<u8> {
    Cdr::new(big_endian)
        .header(&m.header)
        .f64(m.test_time_s)
        .f64(m.speed_rad_s)
        .f64(m.acceleration_rad_s2)
        .f64(m.hold_s)
        .u8(m.mode.into())
        .u64(m.run_id)
        .payload()
}

fn hand_measurement(m: &DynoMeasurement, big_endian: bool) -> Vec<u8> {
    Cdr::new(big_endian)
        .header(&m.header)
        .u64(m.setpoint_sequence)
        .f64(m.bed_time_s)
        .f64(m.shaft_torque_nm)
        .f64(m.speed_rad_s)
        .u32(m.status)
        .u64(m.run_id)
        .payload()
}

fn hand_pedals(m: &DriverPedals, big_endian: bool) -> Vec<u8> {
    Cdr::new(big_endian)
        .header(&m.header)
        .f64(m.test_time_s)
        .f64(m.accelerator)
        .f64(m.brake)
        .u8(m.drive_mode.into())
        .u64(m.run_id)
        .payload()
}

fn hand_telemetry(m: &PowertrainTelemetry, big_endian: bool) -> Vec<u8> {
    Cdr::new(big_endian)
        .header(&m.header)
        .f64(m.bed_time_s)
        .u32(m.present)
        .f64(m.storage_soc)
        .f64(m.storage_voltage_v)
        .f64(m.storage_current_a)
        .f64(m.storage_energy_j)
        .f64(m.engine_speed_rad_s)
        .f64(m.engine_torque_nm)
        .f64(m.emachine_speed_rad_s)
        .f64(m.emachine_torque_nm)
        .i8(m.gear)
        .u8(m.shifting.into())
        .u64(m.run_id)
        .payload()
}

fn hand_state(m: &DaemonState, big_endian: bool) -> Vec<u8> {
    Cdr::new(big_endian)
        .header(&m.header)
        .u8(m.phase.into())
        .f64(m.test_time_s)
        .f64(m.target_speed_mps)
        .f64(m.vehicle_speed_mps)
        .f64(m.gradient_percent)
        .f64(m.wheel_force_n)
        .f64(m.wheel_power_w)
        .f64(m.system_work_j)
        .u64(m.steps)
        .u64(m.rejected_messages)
        .u64(m.run_id)
        .payload()
}

fn hand_loop_statistics(m: &LoopStatistics, big_endian: bool) -> Vec<u8> {
    Cdr::new(big_endian)
        .header(&m.header)
        .f64(m.test_time_s)
        .f64(m.rate_hz)
        .u64(m.steps)
        .u64(m.missed_deadlines)
        .percentiles(&m.jitter_us)
        .percentiles(&m.compute_us)
        .percentiles(&m.measurement_age_us)
        .percentiles(&m.rtt_us)
        .u64(m.run_id)
        .payload()
}

#[test]
fn encoding_matches_a_hand_written_cdr_layout() {
    assert_eq!(encode(&setpoint()), hand_setpoint(&setpoint(), false));
    assert_eq!(
        encode(&measurement()),
        hand_measurement(&measurement(), false)
    );
    assert_eq!(encode(&pedals()), hand_pedals(&pedals(), false));
    assert_eq!(encode(&telemetry()), hand_telemetry(&telemetry(), false));
    assert_eq!(encode(&state()), hand_state(&state(), false));
    assert_eq!(
        encode(&loop_statistics()),
        hand_loop_statistics(&loop_statistics(), false)
    );
}

#[test]
fn big_endian_payloads_decode() {
    let be = hand_setpoint(&setpoint(), true);
    assert_eq!(&be[..6], [0x00, 0x00, 0x00, 0x00, 0x00, 0x01]);
    assert_eq!(decode::<DynoSetpoint>(&be), Ok(setpoint()));
    assert_eq!(
        decode::<DynoMeasurement>(&hand_measurement(&measurement(), true)),
        Ok(measurement())
    );
    assert_eq!(
        decode::<DriverPedals>(&hand_pedals(&pedals(), true)),
        Ok(pedals())
    );
    assert_eq!(
        decode::<PowertrainTelemetry>(&hand_telemetry(&telemetry(), true)),
        Ok(telemetry())
    );
    assert_eq!(
        decode::<DaemonState>(&hand_state(&state(), true)),
        Ok(state())
    );
    assert_eq!(
        decode::<LoopStatistics>(&hand_loop_statistics(&loop_statistics(), true)),
        Ok(loop_statistics())
    );
    // A big-endian version 1 read as little endian is version 256.
    let mut mislabelled = be;
    mislabelled[1] = 0x01;
    assert_eq!(
        decode::<DynoSetpoint>(&mislabelled),
        Err(DecodeError::WrongVersion {
            found: 256,
            expected: 1
        })
    );
}

/// Replaces the 8 bytes of a double at `body_offset` of an LE payload.
fn patch_f64(payload: &mut [u8], body_offset: usize, value: f64) {
    payload[4 + body_offset..4 + body_offset + 8].copy_from_slice(&value.to_le_bytes());
}

#[test]
fn wrong_version_is_rejected() {
    let mut bytes = encode(&setpoint());
    bytes[4..6].copy_from_slice(&2u16.to_le_bytes());
    assert_eq!(
        decode::<DynoSetpoint>(&bytes),
        Err(DecodeError::WrongVersion {
            found: 2,
            expected: 1
        })
    );
    // Also when built by hand, and before any other layout check.
    let v0 = Cdr::new(false).u16(0).payload();
    assert_eq!(
        decode::<DaemonState>(&v0),
        Err(DecodeError::WrongVersion {
            found: 0,
            expected: 1
        })
    );
}

#[test]
fn non_finite_values_are_rejected() {
    let mut bytes = encode(&setpoint());
    patch_f64(&mut bytes, 32, f64::NAN);
    assert_eq!(
        decode::<DynoSetpoint>(&bytes),
        Err(DecodeError::NonFinite {
            field: "speed_rad_s"
        })
    );
    let mut bytes = encode(&setpoint());
    patch_f64(&mut bytes, 48, f64::NAN);
    assert_eq!(
        decode::<DynoSetpoint>(&bytes),
        Err(DecodeError::NonFinite { field: "hold_s" })
    );
    let mut bytes = encode(&measurement());
    patch_f64(&mut bytes, 40, f64::INFINITY);
    assert_eq!(
        decode::<DynoMeasurement>(&bytes),
        Err(DecodeError::NonFinite {
            field: "shaft_torque_nm"
        })
    );
    let mut bytes = encode(&state());
    patch_f64(&mut bytes, 80, f64::NEG_INFINITY);
    assert_eq!(
        decode::<DaemonState>(&bytes),
        Err(DecodeError::NonFinite {
            field: "system_work_j"
        })
    );
    let nan_torque = PowertrainTelemetry {
        engine_torque_nm: f64::NAN,
        ..telemetry()
    };
    assert_eq!(
        decode::<PowertrainTelemetry>(&encode(&nan_torque)),
        Err(DecodeError::NonFinite {
            field: "engine_torque_nm"
        })
    );
    // Finiteness is checked before the absent-group rule.
    let absent_but_nan = PowertrainTelemetry {
        present: 0,
        storage_soc: f64::NAN,
        ..telemetry()
    };
    assert_eq!(
        absent_but_nan.validate(),
        Err(DecodeError::NonFinite {
            field: "storage_soc"
        })
    );
}

#[test]
fn out_of_range_values_are_rejected() {
    let over = DriverPedals {
        accelerator: 1.5,
        ..pedals()
    };
    let by_hand = hand_pedals(&over, false);
    assert_eq!(
        decode::<DriverPedals>(&by_hand),
        Err(DecodeError::OutOfRange {
            field: "accelerator",
            value: 1.5
        })
    );
    let mut bytes = encode(&pedals());
    patch_f64(&mut bytes, 40, -0.01);
    assert_eq!(
        decode::<DriverPedals>(&bytes),
        Err(DecodeError::OutOfRange {
            field: "brake",
            value: -0.01
        })
    );
    let mut bytes = encode(&setpoint());
    patch_f64(&mut bytes, 24, -1.0);
    assert_eq!(
        decode::<DynoSetpoint>(&bytes),
        Err(DecodeError::OutOfRange {
            field: "test_time_s",
            value: -1.0
        })
    );
    for hold_s in [-0.001, 1.001, 1e9] {
        let mut bytes = encode(&setpoint());
        patch_f64(&mut bytes, 48, hold_s);
        assert_eq!(
            decode::<DynoSetpoint>(&bytes),
            Err(DecodeError::OutOfRange {
                field: "hold_s",
                value: hold_s
            }),
            "{hold_s}"
        );
    }
    let long_hold = DynoSetpoint {
        hold_s: 2.0,
        ..setpoint()
    };
    assert_eq!(
        decode::<DynoSetpoint>(&hand_setpoint(&long_hold, false)),
        Err(DecodeError::OutOfRange {
            field: "hold_s",
            value: 2.0
        })
    );
    let unknown_status = DynoMeasurement {
        status: 16,
        ..measurement()
    };
    assert_eq!(
        unknown_status.validate(),
        Err(DecodeError::OutOfRange {
            field: "status",
            value: 16.0
        })
    );
    let soc = PowertrainTelemetry {
        storage_soc: 1.2,
        ..telemetry()
    };
    assert_eq!(
        soc.validate(),
        Err(DecodeError::OutOfRange {
            field: "storage_soc",
            value: 1.2
        })
    );
    let absent_storage = PowertrainTelemetry {
        present: present::ENGINE,
        ..telemetry()
    };
    assert_eq!(
        absent_storage.validate(),
        Err(DecodeError::OutOfRange {
            field: "storage_soc",
            value: 0.55
        })
    );
    let absent_gear = PowertrainTelemetry {
        present: present::ENGINE | present::EMACHINE | present::STORAGE,
        gear: 0,
        ..telemetry()
    };
    assert_eq!(
        absent_gear.validate(),
        Err(DecodeError::OutOfRange {
            field: "shifting",
            value: 1.0
        })
    );
    let unknown_group = PowertrainTelemetry {
        present: 0x1f,
        ..telemetry()
    };
    assert_eq!(
        unknown_group.validate(),
        Err(DecodeError::OutOfRange {
            field: "present",
            value: 31.0
        })
    );
}

#[test]
fn loop_statistics_out_of_range_values_are_rejected() {
    let mut bytes = encode(&loop_statistics());
    patch_f64(&mut bytes, 24, -0.5);
    assert_eq!(
        decode::<LoopStatistics>(&bytes),
        Err(DecodeError::OutOfRange {
            field: "test_time_s",
            value: -0.5
        })
    );
    for rate_hz in [0.0, -0.0, -1.0, 100_000.001, 1e9] {
        let mut bytes = encode(&loop_statistics());
        patch_f64(&mut bytes, 32, rate_hz);
        assert_eq!(
            decode::<LoopStatistics>(&bytes),
            Err(DecodeError::OutOfRange {
                field: "rate_hz",
                value: rate_hz
            }),
            "{rate_hz}"
        );
    }
    for (group, at) in PERCENTILE_FIELDS {
        let sample = encode(&loop_statistics());
        let read = |member: usize| {
            let start = 4 + at + 8 * member;
            f64::from_le_bytes(sample[start..start + 8].try_into().expect("8 bytes"))
        };
        for (member, name) in PERCENTILE_MEMBERS.iter().enumerate() {
            let field = format!("{group}.{name}");
            // Negative (the sign is checked before the order).
            let mut bytes = sample.clone();
            patch_f64(&mut bytes, at + 8 * member, -1.0);
            assert_eq!(
                out_of_range(decode::<LoopStatistics>(&bytes)),
                (field.clone(), -1.0)
            );
            // Below its predecessor (p50 has none).
            if member > 0 {
                let below = read(member - 1) - 0.5;
                let mut bytes = sample.clone();
                patch_f64(&mut bytes, at + 8 * member, below);
                assert_eq!(
                    out_of_range(decode::<LoopStatistics>(&bytes)),
                    (field.clone(), below)
                );
            }
        }
    }
    // The first member out of order is named: p999 < p99 although max < p50 too.
    let unordered = LoopStatistics {
        rtt_us: Percentiles {
            p50: 5.0,
            p99: 6.0,
            p999: 1.0,
            max: 0.5,
        },
        ..loop_statistics()
    };
    assert_eq!(
        unordered.validate(),
        Err(DecodeError::OutOfRange {
            field: "rtt_us.p999",
            value: 1.0
        })
    );
    assert_eq!(
        decode::<LoopStatistics>(&hand_loop_statistics(&unordered, false)),
        Err(DecodeError::OutOfRange {
            field: "rtt_us.p999",
            value: 1.0
        })
    );
}

/// The field name and value of an `OutOfRange` error.
fn out_of_range<M: Debug>(result: Result<M, DecodeError>) -> (String, f64) {
    match result {
        Err(DecodeError::OutOfRange { field, value }) => (field.to_owned(), value),
        other => panic!("expected OutOfRange, got {other:?}"),
    }
}

#[test]
fn loop_statistics_non_finite_values_are_rejected() {
    for (at, field) in [(24, "test_time_s"), (32, "rate_hz")] {
        for value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut bytes = encode(&loop_statistics());
            patch_f64(&mut bytes, at, value);
            assert_eq!(
                decode::<LoopStatistics>(&bytes),
                Err(DecodeError::NonFinite { field }),
                "{field} {value}"
            );
        }
    }
    for (group, at) in PERCENTILE_FIELDS {
        for (member, name) in PERCENTILE_MEMBERS.iter().enumerate() {
            for value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut bytes = encode(&loop_statistics());
                patch_f64(&mut bytes, at + 8 * member, value);
                match decode::<LoopStatistics>(&bytes) {
                    Err(DecodeError::NonFinite { field }) => {
                        assert_eq!(field, format!("{group}.{name}"), "{value}");
                    }
                    other => panic!("{group}.{name} = {value}: {other:?}"),
                }
            }
        }
    }
}

#[test]
fn unknown_enum_values_are_rejected() {
    let mut bytes = encode(&setpoint());
    bytes[4 + 56] = 3;
    assert_eq!(
        decode::<DynoSetpoint>(&bytes),
        Err(DecodeError::InvalidEnum {
            field: "mode",
            value: 3
        })
    );
    let mut bytes = encode(&pedals());
    bytes[4 + 48] = 200;
    assert_eq!(
        decode::<DriverPedals>(&bytes),
        Err(DecodeError::InvalidEnum {
            field: "drive_mode",
            value: 200
        })
    );
    let mut bytes = encode(&state());
    bytes[4 + 24] = 8;
    assert_eq!(
        decode::<DaemonState>(&bytes),
        Err(DecodeError::InvalidEnum {
            field: "phase",
            value: 8
        })
    );
}

#[test]
fn bad_boolean_is_malformed() {
    let mut bytes = encode(&telemetry());
    assert_eq!(bytes[4 + 105], 1, "shifting");
    bytes[4 + 105] = 2;
    assert!(matches!(
        decode::<PowertrainTelemetry>(&bytes),
        Err(DecodeError::Malformed(_))
    ));
}

#[test]
fn truncated_payloads_are_rejected() {
    let bytes = encode(&setpoint());
    for len in 0..bytes.len() {
        assert_eq!(
            decode::<DynoSetpoint>(&bytes[..len]),
            Err(DecodeError::Truncated { len }),
            "len {len}"
        );
    }
    let bytes = encode(&telemetry());
    assert_eq!(
        decode::<PowertrainTelemetry>(&bytes[..123]),
        Err(DecodeError::Truncated { len: 123 })
    );
    let bytes = encode(&loop_statistics());
    for len in 0..bytes.len() {
        assert_eq!(
            decode::<LoopStatistics>(&bytes[..len]),
            Err(DecodeError::Truncated { len }),
            "len {len}"
        );
    }
}

#[test]
fn oversized_payloads_are_rejected_unparsed() {
    let huge = vec![0xff; MAX_PAYLOAD_BYTES + 1];
    assert_eq!(
        decode::<DynoMeasurement>(&huge),
        Err(DecodeError::Oversized {
            len: MAX_PAYLOAD_BYTES + 1,
            max: MAX_PAYLOAD_BYTES
        })
    );
    let mut largest = encode(&measurement());
    largest.resize(MAX_PAYLOAD_BYTES, 0);
    assert_eq!(
        decode::<DynoMeasurement>(&largest),
        Err(DecodeError::TrailingBytes {
            extra: MAX_PAYLOAD_BYTES - 76
        })
    );
}

#[test]
fn trailing_bytes_beyond_padding_are_rejected() {
    // A 171-byte body (the view's) may be padded to 172, no further.
    let view = DaemonView::empty(Header::new(1, 2), RunPhase::Running, 3);
    let mut bytes = encode(&view);
    bytes.push(0);
    assert_eq!(decode::<DaemonView>(&bytes), Ok(view));
    bytes.push(0);
    assert_eq!(
        decode::<DaemonView>(&bytes),
        Err(DecodeError::TrailingBytes { extra: 2 })
    );
    // A body of a multiple of 4 bytes (every other message) is already aligned: nothing may
    // follow.
    let mut bytes = encode(&telemetry());
    bytes.push(0);
    assert_eq!(
        decode::<PowertrainTelemetry>(&bytes),
        Err(DecodeError::TrailingBytes { extra: 1 })
    );
    let mut bytes = encode(&setpoint());
    bytes.push(0);
    assert_eq!(
        decode::<DynoSetpoint>(&bytes),
        Err(DecodeError::TrailingBytes { extra: 1 })
    );
    let mut bytes = encode(&measurement());
    bytes.push(0);
    assert_eq!(
        decode::<DynoMeasurement>(&bytes),
        Err(DecodeError::TrailingBytes { extra: 1 })
    );
    let mut bytes = encode(&loop_statistics());
    bytes.push(0);
    assert_eq!(
        decode::<LoopStatistics>(&bytes),
        Err(DecodeError::TrailingBytes { extra: 1 })
    );
}

#[test]
fn unknown_encapsulations_are_rejected() {
    for id in [[0x00, 0x02], [0x00, 0x03], [0x00, 0x07], [0x01, 0x00]] {
        let mut bytes = encode(&setpoint());
        bytes[..2].copy_from_slice(&id);
        assert_eq!(
            decode::<DynoSetpoint>(&bytes),
            Err(DecodeError::Encapsulation { found: id })
        );
    }
    // The options bytes are ignored.
    let mut bytes = encode(&setpoint());
    bytes[2..4].copy_from_slice(&[0x00, 0x03]);
    assert_eq!(decode::<DynoSetpoint>(&bytes), Ok(setpoint()));
}

#[test]
fn decoding_as_the_wrong_type_fails_cleanly() {
    // A set-point (76 bytes) is too short for telemetry. (It is as long as a
    // measurement: CDR carries no type, the key tells which message it is.)
    let setpoint = encode(&setpoint());
    assert_eq!(
        decode::<PowertrainTelemetry>(&setpoint),
        Err(DecodeError::Truncated { len: 76 })
    );
    assert_eq!(
        decode::<DaemonState>(&setpoint),
        Err(DecodeError::Truncated { len: 76 })
    );
    assert_eq!(
        decode::<LoopStatistics>(&encode(&state())),
        Err(DecodeError::Truncated { len: 116 })
    );
    // Loop statistics are too long for any other message.
    let stats = encode(&loop_statistics());
    assert_eq!(
        decode::<DaemonState>(&stats),
        Err(DecodeError::TrailingBytes { extra: 80 })
    );
}

#[test]
fn encode_into_reuses_the_buffer() {
    let mut buf = Vec::with_capacity(128);
    let before = buf.as_ptr();
    for sequence in 0..1000 {
        let msg = DynoSetpoint {
            header: Header::new(sequence, 0),
            ..setpoint()
        };
        encode_into(&msg, &mut buf);
        assert_eq!(buf, encode(&msg));
    }
    encode_into(&telemetry(), &mut buf);
    assert_eq!(buf, encode(&telemetry()));
    assert_eq!(buf.as_ptr(), before, "no reallocation");
    assert_eq!(buf.capacity(), 128);
    // The largest message fits in 192 bytes.
    let mut buf = Vec::with_capacity(192);
    let before = buf.as_ptr();
    encode_into(&loop_statistics(), &mut buf);
    assert_eq!(buf, LOOP_STATISTICS_GOLDEN);
    encode_into(&telemetry(), &mut buf);
    assert_eq!(buf.as_ptr(), before, "no reallocation");
}

#[test]
fn header_new_fills_the_protocol_version() {
    let h = Header::new(7, 8);
    assert_eq!(
        h,
        Header {
            protocol_version: ptb_protocol::PROTOCOL_VERSION,
            sequence_number: 7,
            publish_time_ns: 8
        }
    );
    assert_eq!(setpoint().header(), &setpoint().header);
}

#[test]
fn errors_read_well() {
    assert_eq!(
        DecodeError::Encapsulation {
            found: [0x00, 0x07]
        }
        .to_string(),
        "unsupported encapsulation identifier 00 07; expected 00 01 (CDR_LE) or 00 00 (CDR_BE)"
    );
    assert_eq!(
        DecodeError::OutOfRange {
            field: "accelerator",
            value: 1.5
        }
        .to_string(),
        "field `accelerator` = 1.5 is out of range"
    );
    assert_eq!(
        DecodeError::WrongVersion {
            found: 2,
            expected: 1
        }
        .to_string(),
        "protocol version 2 is not supported; expected 1"
    );
}

#[test]
fn serde_deserialize_of_the_types_matches_decode() {
    // The types' own `Deserialize` (used by plain serde) reads the same body.
    let bytes = encode(&setpoint());
    let (msg, consumed) =
        cdr_encoding::from_bytes::<DynoSetpoint, byteorder::LittleEndian>(&bytes[4..])
            .expect("plain serde decode");
    assert_eq!((msg, consumed), (setpoint(), 72));
    let mut bad = bytes;
    bad[4 + 56] = 9;
    let err = cdr_encoding::from_bytes::<DynoSetpoint, byteorder::LittleEndian>(&bad[4..])
        .expect_err("unknown mode");
    assert_eq!(
        err.to_string(),
        "field `mode` has unknown enumeration value 9"
    );
}

//! The protocol's control messages as [`Words`], so a [`crate::Newest`] can hand them over:
//! every field as a `u64` (an `f64` as its bits, an enum as its `u8`), the receive time last.

use ptb_protocol::Stamped;
use ptb_protocol::{DriveMode, DriverPedals, DynoMeasurement, DynoSetpoint, Header, SetpointMode};

use crate::Words;

fn header_words(h: &Header) -> [u64; 3] {
    [
        u64::from(h.protocol_version),
        h.sequence_number,
        h.publish_time_ns,
    ]
}

fn header(w: &[u64]) -> Header {
    Header {
        protocol_version: w[0] as u16,
        sequence_number: w[1],
        publish_time_ns: w[2],
    }
}

impl Words<10> for Stamped<DynoMeasurement> {
    fn to_words(&self) -> [u64; 10] {
        let [v, s, t] = header_words(&self.msg.header);
        let m = &self.msg;
        [
            v,
            s,
            t,
            m.setpoint_sequence,
            m.bed_time_s.to_bits(),
            m.shaft_torque_nm.to_bits(),
            m.speed_rad_s.to_bits(),
            u64::from(m.status),
            m.run_id,
            self.received_ns,
        ]
    }

    fn from_words(w: [u64; 10]) -> Self {
        Stamped {
            msg: DynoMeasurement {
                header: header(&w),
                setpoint_sequence: w[3],
                bed_time_s: f64::from_bits(w[4]),
                shaft_torque_nm: f64::from_bits(w[5]),
                speed_rad_s: f64::from_bits(w[6]),
                status: w[7] as u32,
                run_id: w[8],
            },
            received_ns: w[9],
        }
    }
}

impl Words<10> for Stamped<DynoSetpoint> {
    fn to_words(&self) -> [u64; 10] {
        let [v, s, t] = header_words(&self.msg.header);
        let m = &self.msg;
        [
            v,
            s,
            t,
            m.test_time_s.to_bits(),
            m.speed_rad_s.to_bits(),
            m.acceleration_rad_s2.to_bits(),
            m.hold_s.to_bits(),
            u64::from(u8::from(m.mode)),
            m.run_id,
            self.received_ns,
        ]
    }

    fn from_words(w: [u64; 10]) -> Self {
        Stamped {
            msg: DynoSetpoint {
                header: header(&w),
                test_time_s: f64::from_bits(w[3]),
                speed_rad_s: f64::from_bits(w[4]),
                acceleration_rad_s2: f64::from_bits(w[5]),
                hold_s: f64::from_bits(w[6]),
                // Written by `to_words` from a valid mode; a safe stop if it ever were not.
                mode: SetpointMode::try_from(w[7] as u8).unwrap_or(SetpointMode::SafeStop),
                run_id: w[8],
            },
            received_ns: w[9],
        }
    }
}

impl Words<9> for Stamped<DriverPedals> {
    fn to_words(&self) -> [u64; 9] {
        let [v, s, t] = header_words(&self.msg.header);
        let m = &self.msg;
        [
            v,
            s,
            t,
            m.test_time_s.to_bits(),
            m.accelerator.to_bits(),
            m.brake.to_bits(),
            u64::from(u8::from(m.drive_mode)),
            m.run_id,
            self.received_ns,
        ]
    }

    fn from_words(w: [u64; 9]) -> Self {
        Stamped {
            msg: DriverPedals {
                header: header(&w),
                test_time_s: f64::from_bits(w[3]),
                accelerator: f64::from_bits(w[4]),
                brake: f64::from_bits(w[5]),
                // Written by `to_words` from a valid mode; released if it ever were not.
                drive_mode: DriveMode::try_from(w[6] as u8).unwrap_or(DriveMode::Off),
                run_id: w[7],
            },
            received_ns: w[8],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_survives_the_words() {
        let h = Header::new(42, 1_700_000_000_000_000_000);
        let m = Stamped {
            msg: DynoMeasurement {
                header: h,
                setpoint_sequence: 41,
                bed_time_s: 1.25,
                shaft_torque_nm: -812.5,
                speed_rad_s: 33.3,
                status: 9,
                run_id: 5,
            },
            received_ns: 77,
        };
        assert_eq!(Stamped::from_words(m.to_words()), m);
        let sp = Stamped {
            msg: DynoSetpoint {
                header: h,
                test_time_s: 2.0,
                speed_rad_s: -1.5,
                acceleration_rad_s2: 0.25,
                hold_s: 0.001,
                mode: SetpointMode::Idle,
                run_id: 6,
            },
            received_ns: 78,
        };
        assert_eq!(Stamped::from_words(sp.to_words()), sp);
        let p = Stamped {
            msg: DriverPedals {
                header: h,
                test_time_s: 3.0,
                accelerator: 0.75,
                brake: 0.0,
                drive_mode: DriveMode::Drive,
                run_id: 7,
            },
            received_ns: 79,
        };
        assert_eq!(Stamped::from_words(p.to_words()), p);
    }
}

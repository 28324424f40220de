//! [`DaemonView`]: what a person reads of a bed, downsampled by the daemon to the rate of its
//! state, so monitors and web pages never decode the 1 kHz control streams.

use serde::{Deserialize, Serialize};

use crate::messages::{finite, fraction, non_negative};
use crate::wire::Wire;
use crate::{DecodeError, Header, Message, Qos, RunPhase};

/// The daemon's view of its bed for monitors, published with its [`DaemonState`]
/// (`state_rate_hz`, 20 Hz by default): the run's state, the newest pedals, set-point and
/// measurement the daemon holds, the storage's SOC and the loop's counters. The 1 kHz keys
/// stay for recorders and tools that need every sample.
///
/// A value the daemon does not have is zero with its flag false (`measurement_present`,
/// `storage_present`), so a monitor can say why it is missing.
///
/// Validation: every `f64` finite, `test_time_s`, `target_speed_mps` and
/// `measurement_age_s >= 0`, pedals in `0..=1`, `storage_soc` in `0..=1`; the measured values
/// zero without `measurement_present`, the SOC zero without `storage_present`.
///
/// [`DaemonState`]: crate::DaemonState
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "DaemonViewWire")]
pub struct DaemonView {
    /// Common header.
    pub header: Header,
    /// Current run phase.
    pub phase: RunPhase,
    /// Test (cycle) time in s since the start of the run.
    pub test_time_s: f64,
    /// Cycle target vehicle speed in m/s.
    pub target_speed_mps: f64,
    /// Simulated vehicle speed in m/s.
    pub vehicle_speed_mps: f64,
    /// Road gradient in percent, positive uphill.
    pub gradient_percent: f64,
    /// Accelerator pedal last sent, fraction `0..=1`.
    pub accelerator: f64,
    /// Brake pedal last sent, fraction `0..=1`.
    pub brake: f64,
    /// Dyno speed set-point last sent, rad/s.
    pub setpoint_speed_rad_s: f64,
    /// Power at the wheels in W, positive when propelling.
    pub wheel_power_w: f64,
    /// Accumulated positive system work in J since the start of the run.
    pub system_work_j: f64,
    /// Shaft torque of the newest measurement, N·m.
    pub shaft_torque_nm: f64,
    /// Shaft speed of the newest measurement, rad/s.
    pub shaft_speed_rad_s: f64,
    /// Age of the newest measurement when the view was made, s.
    pub measurement_age_s: f64,
    /// Storage state of charge of the newest telemetry, fraction `0..=1`.
    pub storage_soc: f64,
    /// Control steps executed since the start of the run.
    pub steps: u64,
    /// Control steps that missed their deadline (real time; 0 in lock-step).
    pub missed_deadlines: u64,
    /// Received messages rejected since the start of the run.
    pub rejected_messages: u64,
    /// The run this view belongs to (0: no run yet).
    pub run_id: u64,
    /// The bed's liveliness token is alive, as the daemon sees it.
    pub bed_alive: bool,
    /// The daemon holds a measurement of the bed (the shaft fields carry it).
    pub measurement_present: bool,
    /// The bed's telemetry reports a storage (`storage_soc` carries it).
    pub storage_present: bool,
}

impl DaemonView {
    /// The view of a daemon in `phase` with no run data and no measurement (every quantity 0).
    pub fn empty(header: Header, phase: RunPhase, run_id: u64) -> Self {
        Self {
            header,
            phase,
            test_time_s: 0.0,
            target_speed_mps: 0.0,
            vehicle_speed_mps: 0.0,
            gradient_percent: 0.0,
            accelerator: 0.0,
            brake: 0.0,
            setpoint_speed_rad_s: 0.0,
            wheel_power_w: 0.0,
            system_work_j: 0.0,
            shaft_torque_nm: 0.0,
            shaft_speed_rad_s: 0.0,
            measurement_age_s: 0.0,
            storage_soc: 0.0,
            steps: 0,
            missed_deadlines: 0,
            rejected_messages: 0,
            run_id,
            bed_alive: false,
            measurement_present: false,
            storage_present: false,
        }
    }
}

impl DaemonView {
    /// The view of `state` (its run's numbers, header, phase and run), with nothing commanded,
    /// no measurement, no storage and the bed's token not seen: the caller adds what it holds.
    pub fn of_state(state: &crate::DaemonState) -> Self {
        Self {
            test_time_s: state.test_time_s,
            target_speed_mps: state.target_speed_mps,
            vehicle_speed_mps: state.vehicle_speed_mps,
            gradient_percent: state.gradient_percent,
            wheel_power_w: state.wheel_power_w,
            system_work_j: state.system_work_j,
            steps: state.steps,
            rejected_messages: state.rejected_messages,
            ..Self::empty(state.header, state.phase, state.run_id)
        }
    }
}

impl Message for DaemonView {
    const TYPE_NAME: &'static str = "ptb::DaemonView";
    const KEY_SUFFIX: &'static str = "daemon/view";
    const QOS: Qos = Qos::STATUS;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), DecodeError> {
        non_negative("test_time_s", self.test_time_s)?;
        non_negative("target_speed_mps", self.target_speed_mps)?;
        finite("vehicle_speed_mps", self.vehicle_speed_mps)?;
        finite("gradient_percent", self.gradient_percent)?;
        fraction("accelerator", self.accelerator)?;
        fraction("brake", self.brake)?;
        finite("setpoint_speed_rad_s", self.setpoint_speed_rad_s)?;
        finite("wheel_power_w", self.wheel_power_w)?;
        finite("system_work_j", self.system_work_j)?;
        let measured = [
            ("shaft_torque_nm", self.shaft_torque_nm),
            ("shaft_speed_rad_s", self.shaft_speed_rad_s),
            ("measurement_age_s", self.measurement_age_s),
        ];
        for (field, value) in measured {
            zero_unless(self.measurement_present, field, value)?;
        }
        non_negative("measurement_age_s", self.measurement_age_s)?;
        zero_unless(self.storage_present, "storage_soc", self.storage_soc)?;
        fraction("storage_soc", self.storage_soc)
    }
}

/// `value` finite, and zero unless its flag is set.
fn zero_unless(present: bool, field: &'static str, value: f64) -> Result<(), DecodeError> {
    finite(field, value)?;
    if present || value == 0.0 {
        Ok(())
    } else {
        Err(DecodeError::OutOfRange { field, value })
    }
}

impl Wire for DaemonView {
    type Repr = DaemonViewWire;
    fn from_repr(repr: DaemonViewWire) -> Result<Self, DecodeError> {
        repr.try_into()
    }
}

/// [`DaemonView`] with `phase` as its raw `u8`.
#[derive(Deserialize)]
pub struct DaemonViewWire {
    header: Header,
    phase: u8,
    test_time_s: f64,
    target_speed_mps: f64,
    vehicle_speed_mps: f64,
    gradient_percent: f64,
    accelerator: f64,
    brake: f64,
    setpoint_speed_rad_s: f64,
    wheel_power_w: f64,
    system_work_j: f64,
    shaft_torque_nm: f64,
    shaft_speed_rad_s: f64,
    measurement_age_s: f64,
    storage_soc: f64,
    steps: u64,
    missed_deadlines: u64,
    rejected_messages: u64,
    run_id: u64,
    bed_alive: bool,
    measurement_present: bool,
    storage_present: bool,
}

impl TryFrom<DaemonViewWire> for DaemonView {
    type Error = DecodeError;
    fn try_from(raw: DaemonViewWire) -> Result<Self, DecodeError> {
        Ok(Self {
            header: raw.header,
            phase: raw.phase.try_into()?,
            test_time_s: raw.test_time_s,
            target_speed_mps: raw.target_speed_mps,
            vehicle_speed_mps: raw.vehicle_speed_mps,
            gradient_percent: raw.gradient_percent,
            accelerator: raw.accelerator,
            brake: raw.brake,
            setpoint_speed_rad_s: raw.setpoint_speed_rad_s,
            wheel_power_w: raw.wheel_power_w,
            system_work_j: raw.system_work_j,
            shaft_torque_nm: raw.shaft_torque_nm,
            shaft_speed_rad_s: raw.shaft_speed_rad_s,
            measurement_age_s: raw.measurement_age_s,
            storage_soc: raw.storage_soc,
            steps: raw.steps,
            missed_deadlines: raw.missed_deadlines,
            rejected_messages: raw.rejected_messages,
            run_id: raw.run_id,
            bed_alive: raw.bed_alive,
            measurement_present: raw.measurement_present,
            storage_present: raw.storage_present,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    fn running() -> DaemonView {
        DaemonView {
            test_time_s: 12.5,
            target_speed_mps: 10.0,
            vehicle_speed_mps: 9.9,
            accelerator: 0.4,
            setpoint_speed_rad_s: 150.0,
            shaft_torque_nm: 800.0,
            shaft_speed_rad_s: 149.0,
            measurement_age_s: 0.0004,
            storage_soc: 0.55,
            steps: 12_500,
            bed_alive: true,
            measurement_present: true,
            storage_present: true,
            ..DaemonView::empty(Header::new(3, 7), RunPhase::Running, 42)
        }
    }

    #[test]
    fn a_view_round_trips_in_175_bytes() {
        let view = running();
        let bytes = encode(&view);
        assert_eq!(bytes.len(), 175);
        assert_eq!(decode::<DaemonView>(&bytes), Ok(view));
        assert_eq!(
            crate::keys::key::<DaemonView>("bed1"),
            "ptb/v1/bed1/daemon/view"
        );
    }

    #[test]
    fn a_value_without_its_flag_and_bad_ranges_are_rejected() {
        let no_measurement = DaemonView {
            measurement_present: false,
            ..running()
        };
        assert_eq!(
            decode::<DaemonView>(&encode(&no_measurement)),
            Err(DecodeError::OutOfRange {
                field: "shaft_torque_nm",
                value: 800.0
            })
        );
        let no_storage = DaemonView {
            storage_present: false,
            ..running()
        };
        assert!(matches!(
            decode::<DaemonView>(&encode(&no_storage)),
            Err(DecodeError::OutOfRange {
                field: "storage_soc",
                ..
            })
        ));
        let brake = DaemonView {
            brake: 1.5,
            ..running()
        };
        assert!(matches!(
            decode::<DaemonView>(&encode(&brake)),
            Err(DecodeError::OutOfRange { field: "brake", .. })
        ));
        let mut bytes = encode(&running());
        bytes[4 + 24] = 99;
        assert!(matches!(
            decode::<DaemonView>(&bytes),
            Err(DecodeError::InvalidEnum { .. })
        ));
    }
}

//! What the powertrain reports besides the shaft torque.

/// Powertrain telemetry. `present` tells which groups of fields carry
/// values (bit flags [`Telemetry::STORAGE`], [`Telemetry::ENGINE`],
/// [`Telemetry::EMACHINE`], [`Telemetry::GEAR`]); the fields of absent
/// groups are 0.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Telemetry {
    /// Bit flags of the groups present.
    pub present: u32,
    /// State of charge of the storage (fraction 0..1).
    pub storage_soc: f64,
    /// Terminal voltage of the storage in V.
    pub storage_voltage_v: f64,
    /// Current of the storage in A, positive when discharging.
    pub storage_current_a: f64,
    /// Energy held by the storage in J (chemical, at open-circuit voltage,
    /// counted from SOC 0). Its change equals −∫ (V·I + R·I²) dt.
    pub storage_energy_j: f64,
    /// Engine speed in rad/s.
    pub engine_speed_rad_s: f64,
    /// Engine net torque in N·m.
    pub engine_torque_nm: f64,
    /// E-machine speed in rad/s.
    pub emachine_speed_rad_s: f64,
    /// E-machine torque in N·m (positive motoring).
    pub emachine_torque_nm: f64,
    /// Engaged gear, 1-based; 0 for none (neutral, or mid-shift).
    pub gear: i8,
    /// True while a gear shift is in progress.
    pub shifting: bool,
}

impl Telemetry {
    /// `present` bit: the storage fields carry values.
    pub const STORAGE: u32 = 1;
    /// `present` bit: the engine fields carry values.
    pub const ENGINE: u32 = 2;
    /// `present` bit: the e-machine fields carry values.
    pub const EMACHINE: u32 = 4;
    /// `present` bit: the gear fields carry values.
    pub const GEAR: u32 = 8;
}

impl Telemetry {
    /// The protocol's telemetry message for this telemetry, of the daemon run `run_id` the
    /// bed follows (0: none).
    pub fn message(
        &self,
        sequence: u64,
        bed_time_s: f64,
        publish_time_ns: u64,
        run_id: u64,
    ) -> ptb_protocol::PowertrainTelemetry {
        ptb_protocol::PowertrainTelemetry {
            header: ptb_protocol::Header::new(sequence, publish_time_ns),
            bed_time_s,
            present: self.present,
            storage_soc: self.storage_soc,
            storage_voltage_v: self.storage_voltage_v,
            storage_current_a: self.storage_current_a,
            storage_energy_j: self.storage_energy_j,
            engine_speed_rad_s: self.engine_speed_rad_s,
            engine_torque_nm: self.engine_torque_nm,
            emachine_speed_rad_s: self.emachine_speed_rad_s,
            emachine_torque_nm: self.emachine_torque_nm,
            gear: self.gear,
            shifting: self.shifting,
            run_id,
        }
    }
}

//! Bit-flag constants carried in `uint32` fields.

/// Bits of [`DynoMeasurement::status`](crate::DynoMeasurement::status).
///
/// Flags combine with `|`; [`OK`](status::OK) (no bit set) means a healthy
/// measurement. A measurement with a bit set outside the constants below is
/// rejected by [`validate`](crate::Message::validate).
pub mod status {
    /// No flag set: the measurement is valid and the dyno follows the set-point.
    pub const OK: u32 = 0;
    /// The dynamometer or its drive reports a fault.
    pub const DYNO_FAULT: u32 = 1;
    /// The measured shaft torque is outside the transducer's range.
    pub const TORQUE_OVERRANGE: u32 = 2;
    /// The shaft speed is outside the dyno's permitted range.
    pub const SPEED_OVERRANGE: u32 = 4;
    /// The bed is not (yet) ready to follow set-points.
    pub const NOT_READY: u32 = 8;

    /// Every flag defined by this protocol version.
    pub(crate) const KNOWN: u32 = DYNO_FAULT | TORQUE_OVERRANGE | SPEED_OVERRANGE | NOT_READY;
}

/// Bits of [`PowertrainTelemetry::present`](crate::PowertrainTelemetry::present):
/// which optional groups of fields carry data.
///
/// The fields of an absent group must be zero (`0.0`, `gear` 0,
/// `shifting` false); [`validate`](crate::Message::validate) rejects a
/// message that breaks this or sets an unknown bit.
pub mod present {
    /// `storage_soc`, `storage_voltage_v`, `storage_current_a`, `storage_energy_j`.
    pub const STORAGE: u32 = 1;
    /// `engine_speed_rad_s`, `engine_torque_nm`.
    pub const ENGINE: u32 = 2;
    /// `emachine_speed_rad_s`, `emachine_torque_nm`.
    pub const EMACHINE: u32 = 4;
    /// `gear`, `shifting`.
    pub const GEAR: u32 = 8;

    /// Every group defined by this protocol version.
    pub(crate) const KNOWN: u32 = STORAGE | ENGINE | EMACHINE | GEAR;
}

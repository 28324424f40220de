//! Limits on what ptbd commands and accepts (`[limits]` of a test or service configuration),
//! checked at every tick on both clocks (pure).
//!
//! - The set-point is clamped before it is sent: to ±`setpoint_speed_max_rad_s`, and its change
//!   per tick to `setpoint_acceleration_max_rad_s2`·dt (its acceleration field too), whatever
//!   the model computes. Each clamped set-point is counted ([`LimitState::clamped`]). The
//!   acceleration limit fits the test's vehicle: unless configured it is derived from it
//!   ([`VehicleAccelerations`], [`Limits::in_force`]).
//! - Measured values against a warning and an alarm level, each held for `persistence_ms`
//!   before it counts (as a test bed's alarm table: high warning, high shutdown): the shaft
//!   speed (over-speed), the shaft torque (its magnitude: 1e300 N·m is an alarm, not a
//!   set-point running away), and the tracking error |measured − set-point speed|. A warning
//!   is counted; an alarm is a fault: the controlled stop, the test invalid.
//! - The bed's own status flags DYNO_FAULT, TORQUE_OVERRANGE and SPEED_OVERRANGE are alarms at
//!   once.
//! - From the bed's telemetry (when it reports its storage): the storage's SOC and terminal
//!   voltage against a band (low alarm, low warning, high warning, high alarm) and its current
//!   |I| against a level, each with its persistence.

use serde::{Deserialize, Serialize};

use crate::chassis::Drivetrain;
use crate::driver::VehicleModel;
use crate::fault::{BedFlag, Crossing, Fault, Limit, Warning};
use crate::Invalid;

/// A configured set-point acceleration limit above the one derived from the vehicle, beyond
/// the dyno's rating or without one ([`Limits::in_force`]).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "limits.setpoint_acceleration_max_rad_s2 = {configured_rad_s2} rad/s² is above the limit derived \
     from the vehicle ({derived_rad_s2:.1} rad/s²): a configuration may loosen it only up \
     to the dyno's rating, {}",
    rating_text(*.rating_rad_s2)
)]
pub struct AccelerationLimitError {
    /// The configured limit, rad/s².
    pub configured_rad_s2: f64,
    /// The limit derived from the vehicle, rad/s².
    pub derived_rad_s2: f64,
    /// The dyno's rating, if declared, rad/s².
    pub rating_rad_s2: Option<f64>,
}

fn rating_text(rating: Option<f64>) -> String {
    rating.map_or(
        "and none is declared (dyno.acceleration_max_rad_s2 of the service configuration)"
            .to_owned(),
        |r| format!("dyno.acceleration_max_rad_s2 = {r} rad/s²"),
    )
}

/// A high limit: a warning level, an alarm (shutdown) level, and how long a value must stay
/// above a level before it counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Level {
    /// Warning level (in the quantity's unit).
    pub warning: f64,
    /// Alarm level: the controlled stop (at least the warning level).
    pub alarm: f64,
    /// How long the value must stay above a level, ms (0-10000).
    #[serde(default)]
    pub persistence_ms: f64,
}

impl Level {
    fn validate(&self, name: &str, max: f64, unit: &str) -> Result<(), Invalid> {
        let Level {
            warning,
            alarm,
            persistence_ms,
        } = *self;
        if !(warning.is_finite() && warning > 0.0 && alarm.is_finite() && alarm <= max) {
            return Err(Invalid::of_field(
                format!("limits.{name}"),
                format!(
                    "warning = {warning} and alarm = {alarm} must be > 0 and at most {max} {unit}"
                ),
            ));
        }
        if warning > alarm {
            return Err(Invalid::of_field(
                format!("limits.{name}"),
                format!("warning = {warning} must not exceed alarm = {alarm} {unit}"),
            ));
        }
        if !(0.0..=10_000.0).contains(&persistence_ms) {
            return Err(persistence(name, persistence_ms));
        }
        Ok(())
    }
}

/// `limits.<name>.persistence_ms` outside 0-10000 ms.
fn persistence(name: &str, persistence_ms: f64) -> Invalid {
    Invalid::new(
        format!("limits.{name}.persistence_ms"),
        persistence_ms,
        "must be in 0-10000 ms",
    )
}

/// A band: low and high warning and alarm levels (as a test bed's alarm table: low shutdown,
/// low warning, high warning, high shutdown), and how long a value must stay beyond a level
/// before it counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Band {
    /// Low alarm level: the controlled stop below it.
    pub low_alarm: f64,
    /// Low warning level.
    pub low_warning: f64,
    /// High warning level.
    pub high_warning: f64,
    /// High alarm level: the controlled stop above it.
    pub high_alarm: f64,
    /// How long the value must stay beyond a level, ms (0-10000).
    #[serde(default)]
    pub persistence_ms: f64,
}

impl Band {
    fn validate(&self, name: &str, (min, max): (f64, f64), unit: &str) -> Result<(), Invalid> {
        let levels = [
            self.low_alarm,
            self.low_warning,
            self.high_warning,
            self.high_alarm,
        ];
        if !levels
            .iter()
            .all(|v| v.is_finite() && (min..=max).contains(v))
        {
            return Err(Invalid::of_field(
                format!("limits.{name}"),
                format!("every level must be in {min}-{max} {unit}"),
            ));
        }
        if !levels.windows(2).all(|w| w[0] <= w[1]) {
            return Err(Invalid::of_field(
                format!("limits.{name}"),
                format!(
                    "levels must be ordered low_alarm <= low_warning <= high_warning \
                     <= high_alarm ({unit})"
                ),
            ));
        }
        if !(0.0..=10_000.0).contains(&self.persistence_ms) {
            return Err(persistence(name, self.persistence_ms));
        }
        Ok(())
    }

    /// The high side as a [`Level`].
    fn high(&self) -> Level {
        Level {
            warning: self.high_warning,
            alarm: self.high_alarm,
            persistence_ms: self.persistence_ms,
        }
    }

    /// The low side as a [`Level`] on the negated value.
    fn low(&self) -> Level {
        Level {
            warning: -self.low_warning,
            alarm: -self.low_alarm,
            persistence_ms: self.persistence_ms,
        }
    }

    fn stricter(&self, other: &Band) -> Band {
        Band {
            low_alarm: self.low_alarm.max(other.low_alarm),
            low_warning: self.low_warning.max(other.low_warning),
            high_warning: self.high_warning.min(other.high_warning),
            high_alarm: self.high_alarm.min(other.high_alarm),
            persistence_ms: self.persistence_ms.min(other.persistence_ms),
        }
    }
}

/// The `[limits]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Largest set-point speed sent, rad/s (0-1000); the set-point is clamped to it.
    pub setpoint_speed_max_rad_s: f64,
    /// Largest set-point acceleration sent, rad/s² (0-10000); its change per tick is clamped
    /// to it. `None` (the default): derived from the test's vehicle with
    /// [`DERIVED_ACCELERATION_MARGIN`] ([`VehicleAccelerations`]); a configured value may be
    /// smaller, and larger only up to the dyno's rating ([`Limits::in_force`]). The loop reads
    /// the value in force, [`Limits::setpoint_acceleration_rad_s2`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub setpoint_acceleration_max_rad_s2: Option<f64>,
    /// Measured shaft speed |ω|, rad/s (over-speed).
    pub measured_speed_rad_s: Level,
    /// Measured shaft torque |T|, N·m.
    pub measured_torque_nm: Level,
    /// Tracking error |measured − set-point speed|, rad/s.
    pub tracking_error_rad_s: Level,
    /// Set-points sent since the last one the bed echoed.
    pub echo_lag_setpoints: Level,
    /// Messages rejected per second (malformed, duplicated, reordered), over one-second windows.
    pub rejections_per_s: Level,
    /// New measurements whose bed time stays the same this long are a frozen bed, ms
    /// (10-10000).
    pub frozen_bed_ms: f64,
    /// Deceleration of the E-stop ramp, m/s² (the fastest: at least the safe stop's).
    pub estop_decel_mps2: f64,
    /// The storage's state of charge (telemetry), fraction 0-1.
    pub storage_soc: Band,
    /// The storage's terminal voltage (telemetry), V (0-2000).
    pub storage_voltage_v: Band,
    /// The storage's current |I| (telemetry), A (up to 10000).
    pub storage_current_a: Level,
}

impl Default for Limits {
    /// For the shipped beds: a dyno of 3000 rpm (314 rad/s), a load cell of 30 kN·m.
    fn default() -> Self {
        Self {
            setpoint_speed_max_rad_s: 300.0,
            setpoint_acceleration_max_rad_s2: None,
            measured_speed_rad_s: Level {
                warning: 300.0,
                alarm: 320.0,
                persistence_ms: 0.0,
            },
            measured_torque_nm: Level {
                warning: 25_000.0,
                alarm: 30_000.0,
                persistence_ms: 20.0,
            },
            tracking_error_rad_s: Level {
                warning: 10.0,
                alarm: 30.0,
                persistence_ms: 500.0,
            },
            echo_lag_setpoints: Level {
                warning: 20.0,
                alarm: 200.0,
                persistence_ms: 0.0,
            },
            rejections_per_s: Level {
                warning: 10.0,
                alarm: 500.0,
                persistence_ms: 0.0,
            },
            frozen_bed_ms: 200.0,
            estop_decel_mps2: 5.0,
            // Outside any usable window (bed-sim's hybrid uses 0.15-0.85).
            storage_soc: Band {
                low_alarm: 0.02,
                low_warning: 0.05,
                high_warning: 0.95,
                high_alarm: 0.98,
                persistence_ms: 1000.0,
            },
            // A high-voltage system of up to 1000 V nominal.
            storage_voltage_v: Band {
                low_alarm: 0.0,
                low_warning: 0.0,
                high_warning: 1100.0,
                high_alarm: 1200.0,
                persistence_ms: 100.0,
            },
            storage_current_a: Level {
                warning: 1000.0,
                alarm: 1500.0,
                persistence_ms: 100.0,
            },
        }
    }
}

impl Level {
    fn stricter(&self, other: &Level) -> Level {
        Level {
            warning: self.warning.min(other.warning),
            alarm: self.alarm.min(other.alarm),
            persistence_ms: self.persistence_ms.min(other.persistence_ms),
        }
    }
}

impl Limits {
    /// The stricter of two sets, limit by limit (a limit never overrides a stricter one):
    /// the lower levels and maxima, the shorter persistence, the faster E-stop.
    pub fn stricter(&self, other: &Limits) -> Limits {
        Limits {
            setpoint_speed_max_rad_s: self
                .setpoint_speed_max_rad_s
                .min(other.setpoint_speed_max_rad_s),
            // A configured limit is stricter than none (the derived one): the smaller of two.
            setpoint_acceleration_max_rad_s2: match (
                self.setpoint_acceleration_max_rad_s2,
                other.setpoint_acceleration_max_rad_s2,
            ) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            },
            measured_speed_rad_s: self
                .measured_speed_rad_s
                .stricter(&other.measured_speed_rad_s),
            measured_torque_nm: self.measured_torque_nm.stricter(&other.measured_torque_nm),
            tracking_error_rad_s: self
                .tracking_error_rad_s
                .stricter(&other.tracking_error_rad_s),
            echo_lag_setpoints: self.echo_lag_setpoints.stricter(&other.echo_lag_setpoints),
            rejections_per_s: self.rejections_per_s.stricter(&other.rejections_per_s),
            frozen_bed_ms: self.frozen_bed_ms.min(other.frozen_bed_ms),
            estop_decel_mps2: self.estop_decel_mps2.max(other.estop_decel_mps2),
            storage_soc: self.storage_soc.stricter(&other.storage_soc),
            storage_voltage_v: self.storage_voltage_v.stricter(&other.storage_voltage_v),
            storage_current_a: self.storage_current_a.stricter(&other.storage_current_a),
        }
    }

    /// Checks every limit; the error names it, its unit and its range.
    pub fn validate(&self) -> Result<(), Invalid> {
        let within = |name: &str, v: f64, max: f64, unit: &str| {
            if v.is_finite() && v > 0.0 && v <= max {
                Ok(())
            } else {
                Err(Invalid::new(
                    format!("limits.{name}"),
                    v,
                    format!("must be > 0 and at most {max} {unit}"),
                ))
            }
        };
        within(
            "setpoint_speed_max_rad_s",
            self.setpoint_speed_max_rad_s,
            1000.0,
            "rad/s",
        )?;
        if let Some(a) = self.setpoint_acceleration_max_rad_s2 {
            within(
                "setpoint_acceleration_max_rad_s2",
                a,
                SETPOINT_ACCELERATION_CEILING_RAD_S2,
                "rad/s²",
            )?;
        }
        within("estop_decel_mps2", self.estop_decel_mps2, 20.0, "m/s²")?;
        if !(10.0..=10_000.0).contains(&self.frozen_bed_ms) {
            return Err(Invalid::new(
                "limits.frozen_bed_ms",
                self.frozen_bed_ms,
                "must be in 10-10000 ms",
            ));
        }
        self.echo_lag_setpoints
            .validate("echo_lag_setpoints", 100_000.0, "set-points")?;
        self.rejections_per_s
            .validate("rejections_per_s", 1e6, "/s")?;
        self.measured_speed_rad_s
            .validate("measured_speed_rad_s", 1000.0, "rad/s")?;
        self.measured_torque_nm
            .validate("measured_torque_nm", 1e6, "N·m")?;
        self.tracking_error_rad_s
            .validate("tracking_error_rad_s", 1000.0, "rad/s")?;
        self.storage_soc
            .validate("storage_soc", (0.0, 1.0), "(fraction)")?;
        self.storage_voltage_v
            .validate("storage_voltage_v", (0.0, 2000.0), "V")?;
        self.storage_current_a
            .validate("storage_current_a", 10_000.0, "A")
    }
}

/// The largest set-point acceleration any configuration may give, rad/s² (also the bound of a
/// dyno's rating).
pub const SETPOINT_ACCELERATION_CEILING_RAD_S2: f64 = 10_000.0;

/// The derived set-point acceleration limit over the largest acceleration the loop means to
/// command: 1.5. It covers what [`VehicleAccelerations`] leaves out: the road load on top of
/// the full brake (rolling resistance, drag and a climb of the schedules' ±8 % add up to
/// 1.6 m/s² for the lightest generic vehicle of 20 kW at 90 km/h, 28 % of its full brake;
/// 0.9 m/s², 16 %, at 200 kW) and a powertrain that pulls harder than the driver's model at
/// a launch.
pub const DERIVED_ACCELERATION_MARGIN: f64 = 1.5;

/// The largest accelerations of a test's simulated vehicle, from which the set-point
/// acceleration limit is derived when none is configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleAccelerations {
    /// Full accelerator: the driver model's largest propulsion force (the rated power at the
    /// wheel hub over its corner speed, [`VehicleModel::max_drive_force_n`]) over the chassis
    /// mass, m/s².
    pub drive_mps2: f64,
    /// Full brake: the friction brake at full pedal
    /// (`drivetrain.max_brake_deceleration_mps2` of the test mass) over the chassis mass, m/s².
    pub brake_mps2: f64,
    /// The fastest stop ramp the loop commands (the E-stop's or the safe stop's), m/s².
    pub stop_mps2: f64,
    /// Shaft speed at the dyno connection per vehicle speed
    /// ([`Drivetrain::shaft_per_vehicle`]), rad/m.
    pub shaft_per_vehicle_rad_per_m: f64,
}

impl VehicleAccelerations {
    /// The accelerations of the vehicle the driver's `model` describes on `drivetrain`, with
    /// the loop's fastest stop ramp `stop_mps2`.
    pub fn of(model: &VehicleModel, drivetrain: &Drivetrain, stop_mps2: f64) -> Self {
        Self {
            drive_mps2: model.max_drive_force_n(0.0) / model.mass_kg,
            brake_mps2: model.max_brake_force_n / model.mass_kg,
            stop_mps2,
            shaft_per_vehicle_rad_per_m: drivetrain.shaft_per_vehicle(),
        }
    }

    /// The largest of the three, m/s², and what it is.
    pub fn largest(&self) -> (f64, &'static str) {
        [
            (self.drive_mps2, "full accelerator"),
            (self.brake_mps2, "full brake"),
            (self.stop_mps2, "stop ramp"),
        ]
        .into_iter()
        .fold((0.0, "none"), |a, b| if b.0 > a.0 { b } else { a })
    }

    /// The derived limit: [`DERIVED_ACCELERATION_MARGIN`] × the largest acceleration × the
    /// shaft speed per vehicle speed, rad/s².
    pub fn setpoint_limit_rad_s2(&self) -> f64 {
        DERIVED_ACCELERATION_MARGIN * self.largest().0 * self.shaft_per_vehicle_rad_per_m
    }
}

/// Where the set-point acceleration limit in force comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AccelerationSource {
    /// Derived from the test's vehicle with the margin.
    Derived,
    /// Derived, but the dyno's rating is lower: the rating.
    DynoRating,
    /// Configured (`limits.setpoint_acceleration_max_rad_s2`).
    Configured,
}

/// The limits in force for one test: the set-point acceleration limit resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitsInForce {
    /// The limits, `setpoint_acceleration_max_rad_s2` always `Some`.
    pub limits: Limits,
    /// Where the acceleration limit comes from.
    pub source: AccelerationSource,
    /// What the vehicle gives.
    pub vehicle: VehicleAccelerations,
}

impl LimitsInForce {
    /// The acceleration limit, its value and where it came from, in words.
    pub fn describe(&self) -> String {
        let a = self.limits.setpoint_acceleration_rad_s2();
        let v = &self.vehicle;
        let (largest, what) = v.largest();
        let derived = format!(
            "{DERIVED_ACCELERATION_MARGIN} × {largest:.2} m/s² ({what}) × {:.3} rad/m = {:.1} rad/s²",
            v.shaft_per_vehicle_rad_per_m,
            v.setpoint_limit_rad_s2()
        );
        let from = match self.source {
            AccelerationSource::Derived => format!("derived from the vehicle: {derived}"),
            AccelerationSource::DynoRating => {
                format!("the dyno's rating, dyno.acceleration_max_rad_s2 (derived from the vehicle: {derived})")
            }
            AccelerationSource::Configured => {
                format!("configured (derived from the vehicle: {derived})")
            }
        };
        format!("limits.setpoint_acceleration_max_rad_s2 = {a:.1} rad/s², {from}")
    }
}

impl Limits {
    /// The set-point acceleration limit the loop clamps to, rad/s²: the one in force
    /// ([`Self::in_force`] resolves it, as `LoopPolicy::new` does). Unresolved, 0: the
    /// set-point holds its speed (fail-safe).
    pub fn setpoint_acceleration_rad_s2(&self) -> f64 {
        self.setpoint_acceleration_max_rad_s2.unwrap_or(0.0)
    }

    /// The limits in force for a test whose vehicle has `vehicle`'s accelerations, on a dyno
    /// rated for `dyno_rating_rad_s2` (`[dyno] acceleration_max_rad_s2` of the service;
    /// `None`: not declared). Not configured, the acceleration limit is the derived one, at
    /// most the rating; a configured value at most the derived one tightens it; one above
    /// loosens it, which only the dyno's rating allows: above the rating, or without one, the
    /// error names the field and the rule.
    pub fn in_force(
        &self,
        vehicle: &VehicleAccelerations,
        dyno_rating_rad_s2: Option<f64>,
    ) -> Result<LimitsInForce, AccelerationLimitError> {
        let derived = vehicle.setpoint_limit_rad_s2();
        let (value, source) = match (self.setpoint_acceleration_max_rad_s2, dyno_rating_rad_s2) {
            (None, Some(rating)) if rating < derived => (rating, AccelerationSource::DynoRating),
            (None, _) => (derived, AccelerationSource::Derived),
            (Some(a), _) if a <= derived => (a, AccelerationSource::Configured),
            (Some(a), Some(rating)) if a <= rating => (a, AccelerationSource::Configured),
            (Some(a), rating) => {
                return Err(AccelerationLimitError {
                    configured_rad_s2: a,
                    derived_rad_s2: derived,
                    rating_rad_s2: rating,
                })
            }
        };
        Ok(LimitsInForce {
            limits: Limits {
                setpoint_acceleration_max_rad_s2: Some(value),
                ..*self
            },
            source,
            vehicle: *vehicle,
        })
    }
}

/// How long one quantity has been above its levels.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Watch {
    above_warning_since_ns: Option<u64>,
    above_alarm_since_ns: Option<u64>,
    warned: bool,
}

impl Watch {
    /// Updates with `value` at `now_ns`: `(a new warning, an alarm)`.
    fn update(&mut self, level: &Level, value: f64, now_ns: u64) -> (bool, bool) {
        let persistence_ns = (level.persistence_ms * 1e6) as u64;
        let held = |since: &mut Option<u64>, above: bool| {
            if !above {
                *since = None;
                return false;
            }
            let t0 = *since.get_or_insert(now_ns);
            now_ns - t0 >= persistence_ns
        };
        // NaN is above every level.
        let above = |threshold: f64| value.is_nan() || value > threshold;
        let alarm = held(&mut self.above_alarm_since_ns, above(level.alarm));
        let warning = held(&mut self.above_warning_since_ns, above(level.warning));
        let new_warning = warning && !self.warned;
        self.warned = warning;
        (new_warning, alarm)
    }
}

/// What the limits keep between ticks.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LimitState {
    speed: Watch,
    torque: Watch,
    tracking: Watch,
    echo: Watch,
    rejections: Watch,
    soc_low: Watch,
    soc_high: Watch,
    voltage_low: Watch,
    voltage_high: Watch,
    current: Watch,
    /// The bed time last seen and since when it has not changed, ns.
    bed_time: Option<(f64, u64)>,
    last_setpoint_rad_s: Option<f64>,
    /// When the last set-point was made, monotonic ns.
    last_setpoint_ns: u64,
    /// Set-points clamped so far.
    pub clamped: u64,
    /// Warnings raised so far (each a value crossing a warning level for its persistence).
    pub warnings: u64,
    /// The warnings raised since the last [`Self::take_warnings`].
    raised: Vec<Warning>,
}

/// A measurement as the limits see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// Shaft speed, rad/s.
    pub speed_rad_s: f64,
    /// Shaft torque, N·m.
    pub torque_nm: f64,
    /// The bed's status flags.
    pub status: u32,
    /// Bed time of the measurement, s, when it is new this tick (`None`: the one held).
    pub new_bed_time_s: Option<f64>,
    /// Set-points sent since the last one the bed echoed.
    pub echo_lag: f64,
    /// Messages rejected per second, over the last full second.
    pub rejections_per_s: f64,
    /// The storage as the bed's newest telemetry reports it, if it does.
    pub storage: Option<Storage>,
}

/// The energy storage's state from telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Storage {
    /// State of charge, fraction.
    pub soc: f64,
    /// Terminal voltage, V.
    pub voltage_v: f64,
    /// Current, A (positive discharging).
    pub current_a: f64,
}

impl Storage {
    /// The storage of `telemetry`, if it reports one.
    pub fn of(telemetry: &ptb_protocol::PowertrainTelemetry) -> Option<Self> {
        (telemetry.present & ptb_protocol::present::STORAGE != 0).then_some(Self {
            soc: telemetry.storage_soc,
            voltage_v: telemetry.storage_voltage_v,
            current_a: telemetry.storage_current_a,
        })
    }
}

impl LimitState {
    /// The warnings raised since the last call, for the record (each once, when raised).
    pub fn take_warnings(&mut self) -> Vec<Warning> {
        std::mem::take(&mut self.raised)
    }

    /// Where the set-point starts: as if `speed_rad_s` had been sent at `at_ns` (monotonic),
    /// so that the first one keeps the acceleration limit from the shaft as measured.
    pub fn start_from(&mut self, speed_rad_s: f64, at_ns: u64) {
        self.last_setpoint_rad_s = Some(speed_rad_s);
        self.last_setpoint_ns = at_ns;
    }

    /// The set-point speed last sent, rad/s.
    pub fn last_setpoint_rad_s(&self) -> Option<f64> {
        self.last_setpoint_rad_s
    }

    /// The set-point `(speed, acceleration)` as it may be sent at `now_ns` (monotonic): within
    /// ±`setpoint_speed_max_rad_s`, and within `setpoint_acceleration_max_rad_s2` times the
    /// time since the last one — in time, not per tick, so ticks that catch up after a stall
    /// (all at one instant) cannot sweep the set-point.
    pub fn clamp(
        &mut self,
        limits: &Limits,
        speed_rad_s: f64,
        accel_rad_s2: f64,
        now_ns: u64,
    ) -> (f64, f64) {
        let v_max = limits.setpoint_speed_max_rad_s;
        let a_max = limits.setpoint_acceleration_rad_s2();
        let mut speed = if speed_rad_s.is_nan() {
            0.0
        } else {
            speed_rad_s
        };
        if let Some(last) = self.last_setpoint_rad_s {
            let reach = a_max * now_ns.saturating_sub(self.last_setpoint_ns) as f64 * 1e-9;
            speed = speed.clamp(last - reach, last + reach);
        }
        speed = speed.clamp(-v_max, v_max);
        let accel = if accel_rad_s2.is_nan() {
            0.0
        } else {
            accel_rad_s2.clamp(-a_max, a_max)
        };
        if speed != speed_rad_s || accel != accel_rad_s2 {
            if self.clamped == 0 {
                self.raised.push(Warning::SetpointClamped {
                    asked_rad_s: speed_rad_s,
                    asked_rad_s2: accel_rad_s2,
                    sent_rad_s: speed,
                    sent_rad_s2: accel,
                });
            }
            self.clamped += 1;
        }
        self.last_setpoint_rad_s = Some(speed);
        self.last_setpoint_ns = now_ns;
        (speed, accel)
    }

    /// Checks the held measurement against the limits and the set-point last sent; the alarm,
    /// if one is raised.
    pub fn check(&mut self, limits: &Limits, m: &Measured, now_ns: u64) -> Option<Fault> {
        if let Some(flag) = BedFlag::of(m.status) {
            return Some(Fault::BedStatus(flag));
        }
        if let Some(t) = m.new_bed_time_s {
            match self.bed_time {
                Some((last, since)) if last == t => {
                    let frozen_ms = now_ns.saturating_sub(since) as f64 * 1e-6;
                    if frozen_ms >= limits.frozen_bed_ms {
                        return Some(Fault::BedFrozen {
                            bed_time_s: t,
                            frozen_ms,
                        });
                    }
                }
                _ => self.bed_time = Some((t, now_ns)),
            }
        }
        let tracking = self
            .last_setpoint_rad_s
            .map_or(0.0, |sp| (m.speed_rad_s - sp).abs());
        let mut checks = vec![
            (
                Limit::MeasuredSpeed,
                limits.measured_speed_rad_s,
                &mut self.speed,
                m.speed_rad_s.abs(),
            ),
            (
                Limit::MeasuredTorque,
                limits.measured_torque_nm,
                &mut self.torque,
                m.torque_nm.abs(),
            ),
            (
                Limit::TrackingError,
                limits.tracking_error_rad_s,
                &mut self.tracking,
                tracking,
            ),
            (
                Limit::EchoLag,
                limits.echo_lag_setpoints,
                &mut self.echo,
                m.echo_lag,
            ),
            (
                Limit::Rejections,
                limits.rejections_per_s,
                &mut self.rejections,
                m.rejections_per_s,
            ),
        ];
        if let Some(st) = m.storage {
            // Each side of a band on its own watch; the low side on the negated value.
            let (soc, voltage) = (&limits.storage_soc, &limits.storage_voltage_v);
            checks.extend([
                (Limit::StorageSocLow, soc.low(), &mut self.soc_low, st.soc),
                (
                    Limit::StorageSocHigh,
                    soc.high(),
                    &mut self.soc_high,
                    st.soc,
                ),
                (
                    Limit::StorageVoltageLow,
                    voltage.low(),
                    &mut self.voltage_low,
                    st.voltage_v,
                ),
                (
                    Limit::StorageVoltageHigh,
                    voltage.high(),
                    &mut self.voltage_high,
                    st.voltage_v,
                ),
                (
                    Limit::StorageCurrent,
                    limits.storage_current_a,
                    &mut self.current,
                    st.current_a.abs(),
                ),
            ]);
        }
        let mut alarm = None;
        for (limit, level, watch, value) in checks {
            let sign = if limit.low() { -1.0 } else { 1.0 };
            let (warning, raised) = watch.update(&level, sign * value, now_ns);
            let crossing = |at: f64| Crossing {
                limit,
                value,
                level: sign * at,
                persistence_ms: level.persistence_ms,
            };
            if warning {
                self.warnings += 1;
                self.raised.push(Warning::Limit(crossing(level.warning)));
            }
            if raised && alarm.is_none() {
                alarm = Some(Fault::Limit(crossing(level.alarm)));
            }
        }
        alarm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn quiet(speed_rad_s: f64, torque_nm: f64) -> Measured {
        Measured {
            speed_rad_s,
            torque_nm,
            status: 0,
            new_bed_time_s: None,
            echo_lag: 0.0,
            rejections_per_s: 0.0,
            storage: None,
        }
    }

    #[test]
    fn storage_soc_voltage_and_current_have_bands_with_persistence() {
        let limits = Limits::default();
        let with = |soc: f64, voltage_v: f64, current_a: f64| Measured {
            storage: Some(Storage {
                soc,
                voltage_v,
                current_a,
            }),
            ..quiet(10.0, 100.0)
        };
        // SOC below the low warning (0.05): a warning after 1000 ms, once.
        let mut s = LimitState::default();
        assert_eq!(s.check(&limits, &with(0.04, 650.0, 10.0), 0), None);
        assert_eq!(s.warnings, 0);
        assert_eq!(s.check(&limits, &with(0.04, 650.0, 10.0), 1000 * MS), None);
        assert_eq!(s.warnings, 1);
        let w = s.take_warnings();
        assert_eq!(w.len(), 1);
        assert_eq!(w[0].code(), "limit_storage_soc_low");
        assert_eq!(
            w[0].to_string(),
            "limit storage_soc: 0.04 below the warning level 0.05 for 1000 ms"
        );
        assert!(s.take_warnings().is_empty(), "each warning once");
        // Below the low alarm (0.02) for 1000 ms: the alarm, as a low one.
        assert_eq!(s.check(&limits, &with(0.015, 650.0, 10.0), 1001 * MS), None);
        assert_eq!(
            s.check(&limits, &with(0.015, 650.0, 10.0), 2001 * MS)
                .map(|f| f.to_string())
                .as_deref(),
            Some("limit storage_soc: 0.015 below the alarm level 0.02 for 1000 ms")
        );
        // Above the high alarm: 0.99 > 0.98.
        let mut s = LimitState::default();
        assert_eq!(s.check(&limits, &with(0.99, 650.0, 10.0), 0), None);
        assert_eq!(
            s.check(&limits, &with(0.99, 650.0, 10.0), 1000 * MS)
                .map(|f| f.to_string())
                .as_deref(),
            Some("limit storage_soc: 0.99 above the alarm level 0.98 for 1000 ms")
        );
        // A value back inside the band resets the persistence.
        let mut s = LimitState::default();
        assert_eq!(s.check(&limits, &with(0.5, 1300.0, 10.0), 0), None);
        assert_eq!(s.check(&limits, &with(0.5, 650.0, 10.0), 50 * MS), None);
        assert_eq!(s.check(&limits, &with(0.5, 1300.0, 10.0), 100 * MS), None);
        assert_eq!(
            s.check(&limits, &with(0.5, 1300.0, 10.0), 200 * MS)
                .map(|f| f.to_string())
                .as_deref(),
            Some("limit storage_voltage_v: 1300 V above the alarm level 1200 V for 100 ms")
        );
        // The current's magnitude: charging at 2000 A.
        let mut s = LimitState::default();
        assert_eq!(s.check(&limits, &with(0.5, 650.0, -2000.0), 0), None);
        assert_eq!(
            s.check(&limits, &with(0.5, 650.0, -2000.0), 100 * MS)
                .map(|f| f.to_string())
                .as_deref(),
            Some("limit storage_current_a: 2000 A above the alarm level 1500 A for 100 ms")
        );
        // No telemetry of a storage: nothing checked.
        let mut s = LimitState::default();
        assert_eq!(s.check(&limits, &quiet(10.0, 100.0), 0), None);
        assert_eq!(s.check(&limits, &quiet(10.0, 100.0), 10_000 * MS), None);
    }

    #[test]
    fn a_band_is_validated_and_the_stricter_band_is_the_narrower() {
        let mut limits = Limits::default();
        limits.storage_soc.low_warning = 0.01;
        assert!(limits
            .validate()
            .unwrap_err()
            .to_string()
            .starts_with("limits.storage_soc: levels must be ordered"));
        let mut limits = Limits::default();
        limits.storage_voltage_v.high_alarm = 5000.0;
        assert_eq!(
            limits.validate().unwrap_err().to_string(),
            "limits.storage_voltage_v: every level must be in 0-2000 V"
        );
        let mut narrow = Limits::default();
        narrow.storage_soc.low_alarm = 0.04;
        narrow.storage_soc.high_alarm = 0.97;
        let wide = Limits::default();
        let s = wide.stricter(&narrow).storage_soc;
        assert_eq!((s.low_alarm, s.high_alarm), (0.04, 0.97));
        assert_eq!(narrow.stricter(&wide), wide.stricter(&narrow));
    }

    #[test]
    fn a_bed_whose_time_stands_still_is_frozen_and_echo_lag_and_rejections_have_levels() {
        let limits = Limits::default();
        let mut s = LimitState::default();
        let at = |t: f64| Measured {
            new_bed_time_s: Some(t),
            ..quiet(0.0, 0.0)
        };
        assert_eq!(s.check(&limits, &at(1.0), 0), None);
        assert_eq!(s.check(&limits, &at(1.0), 199 * MS), None);
        // The held measurement (no new one) is the watchdog's business, not this.
        assert_eq!(s.check(&limits, &quiet(0.0, 0.0), 500 * MS), None);
        let e = s.check(&limits, &at(1.0), 200 * MS).unwrap();
        assert_eq!(e.code(), "bed_frozen");
        assert_eq!(
            e.to_string(),
            "the bed is frozen: new measurements keep bed time 1 s for 200 ms"
        );
        let mut s = LimitState::default();
        let lag = Measured {
            echo_lag: 201.0,
            ..quiet(0.0, 0.0)
        };
        assert!(s
            .check(&limits, &lag, 0)
            .unwrap()
            .to_string()
            .starts_with("limit echo_lag_setpoints: 201 set-points"));
        let mut s = LimitState::default();
        let noisy = Measured {
            rejections_per_s: 50.0,
            ..quiet(0.0, 0.0)
        };
        assert_eq!(s.check(&limits, &noisy, 0), None);
        assert_eq!(s.warnings, 1, "50/s is a warning");
        let flood = Measured {
            rejections_per_s: 600.0,
            ..quiet(0.0, 0.0)
        };
        assert!(s
            .check(&limits, &flood, 0)
            .unwrap()
            .to_string()
            .starts_with("limit rejections_per_s: 600 /s"));
    }

    /// The generic vehicle of 200 kW on the shipped drivetrain (gearbox output, final drive
    /// 3.5, tyre 0.5 m, full brake 6 m/s²), with the shipped E-stop's 5 m/s².
    fn generic_200_kw() -> VehicleAccelerations {
        let vehicle = crate::vehicle::GenericVehicle::from_rated_power_kw(200.0).unwrap();
        let chassis = crate::chassis::Chassis::new(vehicle, Drivetrain::default()).unwrap();
        let model = crate::controller::Controller::vehicle_model(&vehicle, &chassis);
        VehicleAccelerations::of(&model, &Drivetrain::default(), 5.0)
    }

    #[test]
    fn the_acceleration_limit_is_derived_from_the_vehicle() {
        let v = generic_200_kw();
        // eq. 1: m_test = 15.1 · 200^1.31 = 15 607.2 kg; eq. 2: m_curb = 7629.1 kg; the chassis
        // mass (eq. 7, k_rot = 0.07, eq. 6): 15 607.2 + 0.07 · 7629.1 = 16 141.3 kg.
        // Full brake: 6 m/s² · 15 607.2 kg / 16 141.3 kg = 5.801 m/s².
        assert!((v.brake_mps2 - 5.8015).abs() < 1e-3, "{v:?}");
        // Full accelerator: 200 kW · 0.95² / 5 m/s / 16 141.3 kg = 2.237 m/s².
        assert!((v.drive_mps2 - 2.2365).abs() < 1e-3, "{v:?}");
        assert_eq!(v.largest(), (v.brake_mps2, "full brake"));
        // At the gearbox output: 3.5 / 0.5 m = 7 rad/m; 1.5 · 5.801 m/s² · 7 rad/m = 60.92 rad/s²,
        // 0.609 rad/s per 10 ms step (the old fixed 300 rad/s² allowed 3 rad/s).
        assert_eq!(v.shaft_per_vehicle_rad_per_m, 7.0);
        assert!((v.setpoint_limit_rad_s2() - 60.916).abs() < 1e-2, "{v:?}");
        let in_force = Limits::default().in_force(&v, None).unwrap();
        assert_eq!(in_force.source, AccelerationSource::Derived);
        assert_eq!(
            in_force.limits.setpoint_acceleration_max_rad_s2,
            Some(v.setpoint_limit_rad_s2())
        );
        assert_eq!(
            in_force.describe(),
            "limits.setpoint_acceleration_max_rad_s2 = 60.9 rad/s², derived from the vehicle: \
             1.5 × 5.80 m/s² (full brake) × 7.000 rad/m = 60.9 rad/s²"
        );
        // Both stop ramps fit with room: the E-stop's 5 m/s² is 35 rad/s².
        assert!(5.0 * 7.0 < v.setpoint_limit_rad_s2());
    }

    #[test]
    fn a_configuration_tightens_the_acceleration_limit_and_loosens_it_only_to_the_dyno_rating() {
        let v = generic_200_kw();
        let configured = |a: f64| Limits {
            setpoint_acceleration_max_rad_s2: Some(a),
            ..Limits::default()
        };
        let tight = configured(40.0).in_force(&v, None).unwrap();
        assert_eq!(
            (tight.limits.setpoint_acceleration_rad_s2(), tight.source),
            (40.0, AccelerationSource::Configured)
        );
        let loose = configured(100.0).in_force(&v, Some(150.0)).unwrap();
        assert_eq!(loose.limits.setpoint_acceleration_rad_s2(), 100.0);
        assert_eq!(
            configured(200.0)
                .in_force(&v, Some(150.0))
                .unwrap_err()
                .to_string(),
            "limits.setpoint_acceleration_max_rad_s2 = 200 rad/s² is above the limit derived from \
             the vehicle (60.9 rad/s²): a configuration may loosen it only up to the dyno's \
             rating, dyno.acceleration_max_rad_s2 = 150 rad/s²"
        );
        let e = configured(100.0).in_force(&v, None).unwrap_err();
        assert_eq!(e.rating_rad_s2, None);
        assert!(
            e.to_string().ends_with(
                "and none is declared (dyno.acceleration_max_rad_s2 of the service configuration)"
            ),
            "{e}"
        );
        // A dyno rated below the derived limit caps it.
        let capped = Limits::default().in_force(&v, Some(50.0)).unwrap();
        assert_eq!(
            (capped.limits.setpoint_acceleration_rad_s2(), capped.source),
            (50.0, AccelerationSource::DynoRating)
        );
        // Of a service's and a test's limits, a configured one is the stricter.
        let both = Limits::default().stricter(&configured(40.0));
        assert_eq!(both.setpoint_acceleration_max_rad_s2, Some(40.0));
        assert_eq!(
            configured(30.0)
                .stricter(&configured(40.0))
                .setpoint_acceleration_max_rad_s2,
            Some(30.0)
        );
        assert_eq!(
            Limits::default()
                .stricter(&Limits::default())
                .setpoint_acceleration_max_rad_s2,
            None
        );
    }

    #[test]
    fn the_setpoint_never_leaves_its_limits() {
        let limits = Limits {
            setpoint_acceleration_max_rad_s2: Some(300.0),
            ..Limits::default()
        };
        let mut s = LimitState::default();
        // A jump and a runaway: the change per tick and the value are bounded.
        let mut now = 0;
        let mut at = |dt_ms: u64| {
            now += dt_ms * MS;
            now
        };
        assert_eq!(s.clamp(&limits, 10.0, 0.0, at(0)), (10.0, 0.0));
        assert_eq!(s.clamp(&limits, 1e300, 1e300, at(1)), (10.3, 300.0));
        assert_eq!(s.clamp(&limits, f64::NAN, f64::NAN, at(1)), (10.0, 0.0));
        // Ticks at one instant (catching up after a stall) cannot move it at all.
        assert_eq!(s.clamp(&limits, 50.0, 0.0, at(0)), (10.0, 0.0));
        let mut v = 10.0;
        for _ in 0..2000 {
            v = s.clamp(&limits, 1e9, 0.0, at(1)).0;
        }
        assert_eq!(v, 300.0);
        assert_eq!(s.clamped, 2003);
        // At most 300 rad/s² down from 300 rad/s in 1 s: 0; the acceleration field clamped.
        assert_eq!(s.clamp(&limits, -1e9, -1e9, at(1000)), (0.0, -300.0));
    }

    #[test]
    fn an_alarm_needs_its_persistence_and_a_warning_counts_once() {
        let limits = Limits::default();
        let mut s = LimitState::default();
        // Torque: warning 25 kN·m, alarm 30 kN·m held 20 ms.
        assert_eq!(s.check(&limits, &quiet(0.0, 26_000.0), 0), None);
        assert_eq!(s.warnings, 0, "held 0 of 20 ms");
        assert_eq!(s.check(&limits, &quiet(0.0, 31_000.0), 19 * MS), None);
        assert_eq!(s.warnings, 0);
        // Below the alarm for a tick: its persistence starts again.
        assert_eq!(s.check(&limits, &quiet(0.0, 29_000.0), 20 * MS), None);
        assert_eq!(s.warnings, 1, "above the warning level for 20 ms");
        assert_eq!(s.check(&limits, &quiet(0.0, 1e300), 21 * MS), None);
        assert_eq!(s.check(&limits, &quiet(0.0, 1e300), 40 * MS), None);
        let alarm = s.check(&limits, &quiet(0.0, -1e300), 41 * MS).unwrap();
        assert_eq!(alarm.code(), "limit_measured_torque");
        let alarm = alarm.to_string();
        assert!(
            alarm.starts_with("limit measured_torque_nm: 1e300 N·m above the alarm level 30000"),
            "{alarm}"
        );
        assert_eq!(s.warnings, 1, "one warning for one episode");
        // NaN counts as above every level; over-speed has no persistence.
        let mut s = LimitState::default();
        let alarm = s.check(&limits, &quiet(321.0, 0.0), 0).unwrap();
        assert_eq!(alarm.code(), "limit_measured_speed");
        let alarm = alarm.to_string();
        assert!(
            alarm.starts_with("limit measured_speed_rad_s: 321 rad/s"),
            "{alarm}"
        );
        let mut s = LimitState::default();
        assert!(s.check(&limits, &quiet(f64::NAN, 0.0), 0).is_some());
    }

    #[test]
    fn the_bed_status_flags_are_alarms_at_once() {
        let limits = Limits::default();
        for (bit, code) in [
            (ptb_protocol::status::DYNO_FAULT, "bed_dyno_fault"),
            (
                ptb_protocol::status::TORQUE_OVERRANGE,
                "bed_torque_overrange",
            ),
            (ptb_protocol::status::SPEED_OVERRANGE, "bed_speed_overrange"),
        ] {
            let mut s = LimitState::default();
            let m = Measured {
                status: bit,
                ..quiet(0.0, 0.0)
            };
            let alarm = s.check(&limits, &m, 0).unwrap();
            assert_eq!(alarm.code(), code);
            assert!(alarm.to_string().starts_with("the bed reports "));
        }
        let mut s = LimitState::default();
        let ready = Measured {
            status: ptb_protocol::status::NOT_READY,
            ..quiet(0.0, 0.0)
        };
        assert_eq!(
            s.check(&limits, &ready, 0),
            None,
            "NOT_READY matters before arming"
        );
    }

    #[test]
    fn tracking_error_is_measured_against_the_setpoint_sent() {
        let limits = Limits::default();
        let mut s = LimitState::default();
        s.clamp(&limits, 100.0, 0.0, 0);
        assert_eq!(
            s.check(&limits, &quiet(60.0, 0.0), 0),
            None,
            "40 rad/s off, 0 of 500 ms"
        );
        let alarm = s.check(&limits, &quiet(60.0, 0.0), 500 * MS).unwrap();
        assert_eq!(alarm.code(), "limit_tracking_error");
        let alarm = alarm.to_string();
        assert!(
            alarm.starts_with("limit tracking_error_rad_s: 40 rad/s"),
            "{alarm}"
        );
    }

    #[test]
    fn a_limit_never_overrides_a_stricter_one() {
        let bed = Limits {
            setpoint_speed_max_rad_s: 200.0,
            measured_torque_nm: Level {
                warning: 20_000.0,
                alarm: 40_000.0,
                persistence_ms: 50.0,
            },
            ..Limits::default()
        };
        let test = Limits {
            estop_decel_mps2: 8.0,
            ..Limits::default()
        };
        let both = bed.stricter(&test);
        assert_eq!(both, test.stricter(&bed), "symmetric");
        assert_eq!(both.setpoint_speed_max_rad_s, 200.0);
        assert_eq!(
            both.measured_torque_nm,
            Level {
                warning: 20_000.0,
                alarm: 30_000.0,
                persistence_ms: 20.0
            }
        );
        assert_eq!(both.estop_decel_mps2, 8.0, "the faster E-stop");
    }

    #[test]
    fn bad_limits_name_the_field_unit_and_range() {
        let cases = [
            (
                Limits {
                    setpoint_speed_max_rad_s: 0.0,
                    ..Limits::default()
                },
                "limits.setpoint_speed_max_rad_s = 0 must be > 0 and at most 1000 rad/s",
            ),
            (
                Limits {
                    setpoint_acceleration_max_rad_s2: Some(f64::INFINITY),
                    ..Limits::default()
                },
                "limits.setpoint_acceleration_max_rad_s2",
            ),
            (
                Limits {
                    estop_decel_mps2: 50.0,
                    ..Limits::default()
                },
                "limits.estop_decel_mps2 = 50 must be > 0 and at most 20 m/s²",
            ),
            (
                Limits {
                    measured_torque_nm: Level {
                        warning: 40_000.0,
                        alarm: 30_000.0,
                        persistence_ms: 0.0,
                    },
                    ..Limits::default()
                },
                "limits.measured_torque_nm: warning = 40000 must not exceed alarm = 30000 N·m",
            ),
            (
                Limits {
                    tracking_error_rad_s: Level {
                        warning: 1.0,
                        alarm: 2.0,
                        persistence_ms: -1.0,
                    },
                    ..Limits::default()
                },
                "limits.tracking_error_rad_s.persistence_ms = -1 must be in 0-10000 ms",
            ),
        ];
        assert_eq!(Limits::default().validate(), Ok(()));
        for (limits, words) in cases {
            let e = limits.validate().unwrap_err();
            assert!(e.to_string().starts_with(words), "{e}");
        }
    }
}

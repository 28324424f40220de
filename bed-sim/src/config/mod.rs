//! The bed configuration: TOML in, validated values out.
//!
//! Every field carries its unit in its name. Speeds are given in rpm only
//! in fields named `*_rpm`; the models convert them to rad/s when they are
//! built. [`BedConfig::from_toml_str`] parses and validates; a refused
//! document yields a [`ConfigError`] naming the dotted field path and the
//! rule it breaks.
//!
//! # Physics
//!
//! `physics = "exact"` (the default) steps the powertrain at
//! `powertrain_rate_hz` and advances the linear part of the bed (shaft, dyno
//! under speed control, load-cell filter) over each such sub-step with its
//! exact discretisation (module `linear`). `physics = "reference"` integrates
//! everything explicitly (semi-implicit Euler) at `physics_rate_hz`; the exact
//! physics falls back to that integrator for a sub-step in which the dyno
//! would leave its torque or torque-rate limit.
//!
//! # Integration stability
//!
//! The reference integrator runs at `physics_rate_hz` in either physics.
//! Validation refuses parameter sets for which that is not
//! comfortably stable, using the smallest inertia the powertrain can present
//! at its output (`powertrain.output_inertia_kgm2`, gearbox in neutral):
//!
//! * the stiffest shaft mode, `ω = sqrt(k·(1/J_out,min + 1/J_dyno))`, must
//!   satisfy `ω·dt <= 0.2` (the explicit limit is 2);
//! * the shaft damper, `c·dt·(1/J_out,min + 1/J_dyno) <= 1` (limit 2);
//! * the dyno speed controller, `kp·dt/J_dyno <= 0.5` (limit 2);
//! * the load-cell cut-off must be below the Nyquist frequency.

mod error;
mod powertrain;
pub(crate) mod rules;
mod storage;

use std::f64::consts::TAU;

use serde::{Deserialize, Serialize};

pub use error::ConfigError;
pub use powertrain::{
    ClutchConfig, EfficiencyMapConfig, EmachineConfig, EngineBoostConfig, EngineConfig,
    EngineThermalConfig, FuelMapConfig, GearboxConfig, HybridConfig, PowertrainConfig,
    SerialHybridConfig, SerialStrategyConfig, StrategyConfig,
};
pub use storage::{BatteryConfig, CapacitorConfig, RcConfig};

use rules::{join, non_negative, positive, require, within};

/// Highest accepted `physics_rate_hz` and `powertrain_rate_hz`, Hz.
pub const MAX_PHYSICS_RATE_HZ: f64 = 100_000.0;

/// Largest `ω·dt` accepted for the stiffest shaft mode.
const MAX_SHAFT_OMEGA_DT: f64 = 0.2;
/// Largest `c·dt·(1/J1 + 1/J2)` accepted for the shaft damper.
const MAX_DAMPER_RATE_DT: f64 = 1.0;
/// Largest `kp·dt/J_dyno` accepted for the dyno speed controller.
const MAX_CONTROLLER_RATE_DT: f64 = 0.5;

/// Complete configuration of the simulated test bed: the dynamometer, the
/// shaft to the powertrain, the load cell on that shaft and the powertrain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BedConfig {
    /// How the plant is integrated (default [`Physics::Exact`]).
    #[serde(default)]
    pub physics: Physics,
    /// Rate in Hz of the reference integrator (default 10 000): with
    /// [`Physics::Reference`] each `Bed::step(dt_s)` is split into
    /// `ceil(dt_s · physics_rate_hz)` equal sub-steps; with
    /// [`Physics::Exact`] a sub-step in which the dyno reaches a limit is.
    #[serde(default = "default_physics_rate_hz")]
    pub physics_rate_hz: f64,
    /// Rate in Hz at which [`Physics::Exact`] steps the powertrain (default
    /// 1000): each `Bed::step(dt_s)` is split into
    /// `ceil(dt_s · powertrain_rate_hz)` equal sub-steps. Not used by
    /// [`Physics::Reference`].
    #[serde(default = "default_powertrain_rate_hz")]
    pub powertrain_rate_hz: f64,
    /// The dynamometer: rotor inertia and speed controller.
    pub dyno: DynoConfig,
    /// The elastic shaft between the powertrain output and the dyno.
    pub shaft: ShaftConfig,
    /// The torque flange (load cell) on the shaft.
    pub load_cell: LoadCellConfig,
    /// The powertrain behind the shaft.
    pub powertrain: PowertrainConfig,
    /// The `[zenoh]` section of the `bed-sim` process (endpoints, a Zenoh JSON5 file): read by
    /// the process, ignored by the simulation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<toml::Table>,
    /// Faults to inject into every run (none by default; see [`crate::fault`]).
    #[serde(default)]
    pub faults: crate::fault::FaultsConfig,
}

fn default_physics_rate_hz() -> f64 {
    10_000.0
}

fn default_powertrain_rate_hz() -> f64 {
    1_000.0
}

/// How the bed integrates its physics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Physics {
    /// The powertrain stepped at `powertrain_rate_hz`; the shaft, the dyno
    /// under speed control and the load-cell filter advanced over each
    /// sub-step by their exact discretisation (falling back to the reference
    /// integrator while the dyno is at a torque or rate limit).
    #[default]
    Exact,
    /// Everything integrated explicitly (semi-implicit Euler) at
    /// `physics_rate_hz`: the 10 kHz reference the exact physics is checked
    /// against.
    Reference,
}

/// The dynamometer: rotor inertia and its speed controller (PI on the speed
/// error plus feed-forward of the set-point acceleration times the rotor
/// inertia, with torque and torque-rate limits).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynoConfig {
    /// Rotor inertia in kg·m².
    pub inertia_kgm2: f64,
    /// Proportional gain of the speed controller in N·m per rad/s.
    pub speed_kp_nm_s_per_rad: f64,
    /// Integral gain of the speed controller in N·m per rad (of integrated
    /// speed error).
    pub speed_ki_nm_per_rad: f64,
    /// Torque limit of the dyno in N·m (both directions).
    pub max_torque_nm: f64,
    /// Torque rate limit of the dyno in N·m/s.
    pub torque_rate_limit_nm_per_s: f64,
    /// Maximum speed in rpm: set-points are clamped to ±this, and the
    /// SPEED_OVERRANGE flag is raised when the rotor exceeds it.
    pub max_speed_rpm: f64,
    /// Speed tracking error in rpm above which the dyno counts as faulty
    /// (DYNO_FAULT) once it has lasted `fault_delay_s`.
    pub fault_speed_error_rpm: f64,
    /// How long in s the tracking error must persist before DYNO_FAULT.
    pub fault_delay_s: f64,
}

/// The elastic shaft between the powertrain output flange and the dyno.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShaftConfig {
    /// Torsional stiffness in N·m/rad.
    pub stiffness_nm_per_rad: f64,
    /// Torsional damping in N·m·s/rad.
    pub damping_nm_s_per_rad: f64,
}

/// The torque flange on the shaft: first-order low-pass plus Gaussian noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadCellConfig {
    /// Cut-off frequency of the first-order low-pass in Hz.
    pub cutoff_hz: f64,
    /// Standard deviation of the additive Gaussian noise in N·m (0 = none).
    pub noise_std_nm: f64,
    /// Measuring range in N·m: the reading saturates at ±this and
    /// TORQUE_OVERRANGE is raised when the true torque exceeds it.
    pub range_nm: f64,
    /// Seed of the noise generator; the same seed gives the same noise.
    pub noise_seed: u64,
}

impl BedConfig {
    /// Parses a TOML document and validates it.
    ///
    /// # Errors
    /// A [`ConfigError`] naming the field path and the rule: a syntax error,
    /// a missing or unknown field, a value of the wrong type, or a value
    /// that breaks a rule (see [`BedConfig::validate`]).
    pub fn from_toml_str(text: &str) -> Result<BedConfig, ConfigError> {
        let deserializer =
            toml::de::Deserializer::parse(text).map_err(|error| syntax_error(text, &error))?;
        let config: BedConfig =
            serde_path_to_error::deserialize(deserializer).map_err(field_error)?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every rule on every field, and the stability of the explicit
    /// integration at `physics_rate_hz` (see the module documentation).
    ///
    /// # Errors
    /// The first broken rule, as a [`ConfigError`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_bed()?;
        self.powertrain.validate()?;
        self.check_integration_stability(self.powertrain.output_inertia_kgm2)?;
        self.faults.faults().map(|_| ())
    }

    /// Checks the sections of the bed itself (all but `powertrain`).
    pub(crate) fn validate_bed(&self) -> Result<(), ConfigError> {
        // Above 100 kHz a step of the loop would take millions of sub-steps (a hang, not a bed).
        within(
            "physics_rate_hz",
            self.physics_rate_hz,
            1.0,
            MAX_PHYSICS_RATE_HZ,
        )?;
        within(
            "powertrain_rate_hz",
            self.powertrain_rate_hz,
            1.0,
            MAX_PHYSICS_RATE_HZ,
        )?;
        self.dyno.validate("dyno")?;
        self.shaft.validate("shaft")?;
        self.load_cell.validate("load_cell", self.physics_rate_hz)
    }

    /// Natural frequency in Hz of the shaft between an output inertia of
    /// `output_inertia_kgm2` and the dyno rotor, both free:
    /// `sqrt(k·(1/J_out + 1/J_dyno)) / 2π`.
    pub fn shaft_natural_frequency_hz(&self, output_inertia_kgm2: f64) -> f64 {
        (self.shaft.stiffness_nm_per_rad * inverse_sum(output_inertia_kgm2, self.dyno.inertia_kgm2))
            .sqrt()
            / TAU
    }

    /// Damping ratio of that shaft mode: `c / (2·sqrt(k·J_eq))` with
    /// `J_eq = J_out·J_dyno / (J_out + J_dyno)`.
    pub fn shaft_damping_ratio(&self, output_inertia_kgm2: f64) -> f64 {
        let equivalent_inertia = 1.0 / inverse_sum(output_inertia_kgm2, self.dyno.inertia_kgm2);
        self.shaft.damping_nm_s_per_rad
            / (2.0 * (self.shaft.stiffness_nm_per_rad * equivalent_inertia).sqrt())
    }

    /// Checks that the explicit integration at `physics_rate_hz` is stable
    /// with margin when the powertrain presents `min_output_inertia_kgm2` at
    /// its output (its smallest reflected inertia).
    ///
    /// # Errors
    /// A [`ConfigError`] on `physics_rate_hz` giving the rate that would do.
    pub fn check_integration_stability(
        &self,
        min_output_inertia_kgm2: f64,
    ) -> Result<(), ConfigError> {
        let dt_s = 1.0 / self.physics_rate_hz;
        let inverse_inertia = inverse_sum(min_output_inertia_kgm2, self.dyno.inertia_kgm2);
        let shaft_omega = (self.shaft.stiffness_nm_per_rad * inverse_inertia).sqrt();
        require(
            shaft_omega * dt_s <= MAX_SHAFT_OMEGA_DT,
            "physics_rate_hz",
            || {
                format!(
                    "must be >= {:.0} Hz for the shaft mode of {:.1} Hz (needs ω·dt <= {MAX_SHAFT_OMEGA_DT}), got {}",
                    shaft_omega / MAX_SHAFT_OMEGA_DT,
                    shaft_omega / TAU,
                    self.physics_rate_hz
                )
            },
        )?;
        let damper_rate = self.shaft.damping_nm_s_per_rad * inverse_inertia;
        require(
            damper_rate * dt_s <= MAX_DAMPER_RATE_DT,
            "physics_rate_hz",
            || {
                format!(
                    "must be >= {:.0} Hz for the shaft damping (needs c·dt·(1/J_out + 1/J_dyno) <= {MAX_DAMPER_RATE_DT}), got {}",
                    damper_rate / MAX_DAMPER_RATE_DT,
                    self.physics_rate_hz
                )
            },
        )?;
        let controller_rate = self.dyno.speed_kp_nm_s_per_rad / self.dyno.inertia_kgm2;
        require(
            controller_rate * dt_s <= MAX_CONTROLLER_RATE_DT,
            "physics_rate_hz",
            || {
                format!(
                    "must be >= {:.0} Hz for the dyno speed gain (needs kp·dt/J_dyno <= {MAX_CONTROLLER_RATE_DT}), got {}",
                    controller_rate / MAX_CONTROLLER_RATE_DT,
                    self.physics_rate_hz
                )
            },
        )
    }
}

fn inverse_sum(a: f64, b: f64) -> f64 {
    1.0 / a + 1.0 / b
}

impl DynoConfig {
    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        positive(&join(section, "inertia_kgm2"), self.inertia_kgm2)?;
        non_negative(
            &join(section, "speed_kp_nm_s_per_rad"),
            self.speed_kp_nm_s_per_rad,
        )?;
        non_negative(
            &join(section, "speed_ki_nm_per_rad"),
            self.speed_ki_nm_per_rad,
        )?;
        positive(&join(section, "max_torque_nm"), self.max_torque_nm)?;
        positive(
            &join(section, "torque_rate_limit_nm_per_s"),
            self.torque_rate_limit_nm_per_s,
        )?;
        positive(&join(section, "max_speed_rpm"), self.max_speed_rpm)?;
        positive(
            &join(section, "fault_speed_error_rpm"),
            self.fault_speed_error_rpm,
        )?;
        non_negative(&join(section, "fault_delay_s"), self.fault_delay_s)
    }
}

impl ShaftConfig {
    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        positive(
            &join(section, "stiffness_nm_per_rad"),
            self.stiffness_nm_per_rad,
        )?;
        non_negative(
            &join(section, "damping_nm_s_per_rad"),
            self.damping_nm_s_per_rad,
        )
    }
}

impl LoadCellConfig {
    fn validate(&self, section: &str, physics_rate_hz: f64) -> Result<(), ConfigError> {
        let cutoff_path = join(section, "cutoff_hz");
        positive(&cutoff_path, self.cutoff_hz)?;
        require(self.cutoff_hz < physics_rate_hz / 2.0, &cutoff_path, || {
            format!(
                "must be below the Nyquist frequency physics_rate_hz / 2 ({}), got {}",
                physics_rate_hz / 2.0,
                self.cutoff_hz
            )
        })?;
        non_negative(&join(section, "noise_std_nm"), self.noise_std_nm)?;
        positive(&join(section, "range_nm"), self.range_nm)
    }
}

/// A TOML syntax error: no field to name, so the line and column are given.
fn syntax_error(text: &str, error: &toml::de::Error) -> ConfigError {
    let position = error
        .span()
        .and_then(|span| text.get(..span.start))
        .map(|before| {
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!(" at line {line}, column {column}")
        })
        .unwrap_or_default();
    ConfigError::new(
        "(document)",
        format!("is not valid TOML{position}: {}", error.message()),
    )
}

/// A field that is missing, unknown or of the wrong type.
fn field_error(error: serde_path_to_error::Error<toml::de::Error>) -> ConfigError {
    let path = error.path().to_string();
    let message = error.inner().message().to_owned();
    let within = |field: &str| {
        if path == "." {
            field.to_owned()
        } else {
            format!("{path}.{field}")
        }
    };
    if let Some(field) = quoted_after(&message, "missing field ") {
        ConfigError::new(within(field), "is missing")
    } else if let Some(field) = quoted_after(&message, "unknown field ") {
        let expected = message
            .split_once(", expected ")
            .map(|(_, rest)| format!(" (expected {rest})"))
            .unwrap_or_default();
        let field_path = if path.ends_with(field) {
            path.clone()
        } else {
            within(field)
        };
        ConfigError::new(field_path, format!("is not a known field{expected}"))
    } else if path == "." {
        ConfigError::new("(document)", format!("is invalid: {message}"))
    } else {
        ConfigError::new(path, format!("is invalid: {message}"))
    }
}

/// The back-quoted name following `prefix` in `message`, as serde writes
/// "missing field `name`".
fn quoted_after<'a>(message: &'a str, prefix: &str) -> Option<&'a str> {
    let rest = message.strip_prefix(prefix)?.strip_prefix('`')?;
    rest.split_once('`').map(|(name, _)| name)
}

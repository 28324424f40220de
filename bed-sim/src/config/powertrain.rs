//! Configuration of the powertrain behind the shaft: engine, launch clutch,
//! automated gearbox and, for a P2 parallel hybrid, e-machine, battery and
//! energy-management strategy.

use serde::{Deserialize, Serialize};

use super::rules::{
    axis, fraction, greater_than, grid, join, non_negative, positive, require, speed_table, table,
    within,
};
use super::storage::{BatteryConfig, CapacitorConfig};
use super::ConfigError;
use crate::powertrain::curve::{peak_power_w, Table};
use crate::units::rpm_to_rad_s;

/// Rated power must be within this fraction of the full-load curve's
/// maximum power at the rated speed.
const RATED_POWER_TOLERANCE: f64 = 0.05;

/// The powertrain: the shared engine / clutch / gearbox, and the hybrid
/// parts when `[powertrain.hybrid]` is present (a P2 parallel hybrid with the
/// e-machine between the clutch and the gearbox). Without it the
/// powertrain is conventional.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PowertrainConfig {
    /// Inertia in kg·m² on the gearbox output side (output shaft, flange,
    /// powertrain half of the test shaft): the smallest inertia the
    /// powertrain presents at its output, with the gearbox in neutral.
    pub output_inertia_kgm2: f64,
    /// The combustion engine.
    pub engine: EngineConfig,
    /// The clutch between the engine and the gearbox input (required
    /// unless the powertrain is a serial hybrid).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clutch: Option<ClutchConfig>,
    /// The automated manual gearbox (AMT) (required unless the powertrain
    /// is a serial hybrid).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gearbox: Option<GearboxConfig>,
    /// The hybrid parts of a P2 parallel hybrid; absent for a conventional
    /// powertrain.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hybrid: Option<HybridConfig>,
    /// The parts of a serial hybrid (the engine drives a generator only);
    /// with it, `clutch`, `gearbox` and `hybrid` must be absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial: Option<SerialHybridConfig>,
}

/// A serial hybrid: an engine-generator set, the electric storage, and a
/// traction motor on the output through a fixed ratio.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialHybridConfig {
    /// Fixed ratio traction-motor speed / output speed.
    pub ratio: f64,
    /// Efficiency of the fixed gear, (0, 1], in the direction of power flow.
    pub efficiency: f64,
    /// The generator on the engine shaft (its inertia adds to the engine's).
    pub generator: EmachineConfig,
    /// The traction motor.
    pub traction_motor: EmachineConfig,
    /// A battery as the storage (give this or `capacitor`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery: Option<BatteryConfig>,
    /// A capacitor as the storage (give this or `battery`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capacitor: Option<CapacitorConfig>,
    /// The genset's power/SOC rule and the traction control.
    pub strategy: SerialStrategyConfig,
}

/// The serial hybrid's rule: the genset delivers
/// `clamp(traction_power_fraction · P_traction + soc_gain_w_per_soc ·
/// (soc_target − SOC), 0, max_power_w)` of electric power, at the speed of
/// its operating line for that power; below `min_power_w` it idles without
/// load. The traction motor gives the accelerator's share of its torque
/// limit, up to the output speed limit; braking and the released
/// accelerator regenerate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialStrategyConfig {
    /// SOC the genset steers the storage to (fraction).
    pub soc_target: f64,
    /// Genset electric power in W per unit SOC below the target.
    pub soc_gain_w_per_soc: f64,
    /// Fraction of the traction motor's electric power the genset follows
    /// (0..1; the storage buffers the rest).
    pub traction_power_fraction: f64,
    /// Below this requested electric power in W the genset idles unloaded.
    pub min_power_w: f64,
    /// Largest genset electric power in W.
    pub max_power_w: f64,
    /// Electric powers in W of the operating line, strictly increasing.
    pub operating_power_w: Vec<f64>,
    /// Engine speeds in rpm of the operating line at those powers.
    pub operating_speed_rpm: Vec<f64>,
    /// Time constant in s of the generator's speed control of the genset.
    pub speed_control_time_constant_s: f64,
    /// Output speed in rpm of the speed limiter: positive traction torque
    /// fades to 0 over `speed_limit_band_rpm` below it.
    pub max_output_speed_rpm: f64,
    /// Width in rpm (output) over which the limiter fades the torque.
    pub speed_limit_band_rpm: f64,
    /// Regenerative torque in N·m at the traction motor with the
    /// accelerator released (coasting).
    pub coast_regen_torque_nm: f64,
    /// Regenerative torque in N·m at the traction motor at full brake pedal.
    pub regen_torque_at_full_brake_nm: f64,
    /// Below this traction-motor speed in rpm the regenerative torque fades
    /// linearly to 0.
    pub regen_min_speed_rpm: f64,
}

/// A combustion engine: full-load and motoring curves, idle governor and a
/// first-order torque response.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineConfig {
    /// Inertia of the engine with flywheel and clutch driving plate in kg·m².
    pub inertia_kgm2: f64,
    /// Idle speed held by the idle governor in rpm.
    pub idle_speed_rpm: f64,
    /// Rated speed (speed of maximum power) in rpm.
    pub rated_speed_rpm: f64,
    /// Time constant in s of the torque response when the torque rises
    /// (turbocharger lag).
    pub torque_rise_time_constant_s: f64,
    /// Time constant in s of the torque response when the torque falls.
    pub torque_fall_time_constant_s: f64,
    /// Speeds in rpm of the full-load curve points, strictly increasing.
    /// The first must be <= idle; the last is the cut-off speed, above
    /// which the full-load torque is 0.
    pub full_load_speed_rpm: Vec<f64>,
    /// Full-load torque in N·m at `full_load_speed_rpm` (>= 0; the last
    /// point, at the cut-off speed, must be 0).
    pub full_load_torque_nm: Vec<f64>,
    /// Speeds in rpm of the motoring (drag) curve points, strictly
    /// increasing; the first must be <= idle. Held constant beyond the ends.
    pub motoring_speed_rpm: Vec<f64>,
    /// Motoring torque in N·m at `motoring_speed_rpm` (<= 0).
    pub motoring_torque_nm: Vec<f64>,
    /// The slower, boost-pressure part of the torque build-up (report
    /// 2.3.1); absent: one first-order lag with the rise and fall time
    /// constants.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boost: Option<EngineBoostConfig>,
    /// The fuel rate map; absent: no fuel rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fuel_map: Option<FuelMapConfig>,
    /// The coarse thermal state (coolant, after-treatment); absent: always
    /// hot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thermal: Option<EngineThermalConfig>,
}

/// Torque build-up as two first-order parts (report 2.3.1): the fast part,
/// up to the instant torque at the present speed, with
/// `torque_rise_time_constant_s`, and the rest up to the demand (turbo and
/// boost pressure) with a time constant over speed. Both fall with
/// `torque_fall_time_constant_s`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineBoostConfig {
    /// Speeds in rpm of the instant-torque points, strictly increasing.
    pub instant_torque_speed_rpm: Vec<f64>,
    /// Torque in N·m the fast part reaches at those speeds (>= 0; above the
    /// full load it is the full load).
    pub instant_torque_nm: Vec<f64>,
    /// Speeds in rpm of the boost time-constant points, strictly increasing.
    pub time_constant_speed_rpm: Vec<f64>,
    /// Time constant in s of the boost part at those speeds (> 0): the part
    /// reaches 63.2 % of its step after one time constant.
    pub time_constant_s: Vec<f64>,
}

/// The engine's fuel rate as a map over speed and net torque (bilinear,
/// held at the edges); 0 while the engine is at its motoring curve (fuel
/// cut).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FuelMapConfig {
    /// Speeds in rpm of the map's rows, strictly increasing.
    pub speed_rpm: Vec<f64>,
    /// Net torques in N·m of the map's columns, strictly increasing.
    pub torque_nm: Vec<f64>,
    /// Fuel rate in g/s, one row per speed with one value per torque (>= 0).
    pub fuel_g_per_s: Vec<Vec<f64>>,
    /// Lower heating value of the fuel in J/g (the heat the thermal state
    /// gets from it).
    pub lower_heating_value_j_per_g: f64,
}

/// A coarse thermal state of the engine: a coolant (block) temperature and
/// an after-treatment temperature, each a single heat store. A cold coolant
/// raises the friction (the motoring torque, and the full-load torque by the
/// same amount); a cold after-treatment limits the full-load torque (the
/// engine's thermal management). Temperatures in °C (names `*_degc`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineThermalConfig {
    /// Temperature of the surroundings in °C, where a soak ends.
    pub ambient_temperature_degc: f64,
    /// Coolant temperature in °C at the start.
    pub initial_coolant_temperature_degc: f64,
    /// After-treatment temperature in °C at the start.
    pub initial_aftertreatment_temperature_degc: f64,
    /// Heat capacity of the engine block with its coolant in J/K.
    pub coolant_heat_capacity_j_per_k: f64,
    /// Fraction of the fuel's heat that goes into the coolant (0..1).
    pub coolant_heat_fraction: f64,
    /// The thermostat holds the coolant at this temperature in °C once warm.
    pub thermostat_temperature_degc: f64,
    /// Time constant in s of the coolant cooling to ambient (soak, and the
    /// losses of the running engine below the thermostat temperature).
    pub coolant_soak_time_constant_s: f64,
    /// Friction (motoring torque) at ambient coolant temperature as a
    /// multiple of the hot friction (>= 1; linear down to 1 at the
    /// thermostat temperature).
    pub cold_friction_factor: f64,
    /// Exhaust temperature in °C at the after-treatment at zero load.
    pub exhaust_temperature_idle_degc: f64,
    /// Exhaust temperature in °C at full load (linear in the load fraction
    /// between).
    pub exhaust_temperature_full_load_degc: f64,
    /// Time constant in s of the after-treatment temperature following the
    /// exhaust temperature while the engine runs.
    pub aftertreatment_time_constant_s: f64,
    /// Time constant in s of the after-treatment cooling to ambient (soak).
    pub aftertreatment_soak_time_constant_s: f64,
    /// After-treatment light-off temperature in °C: from it on the full
    /// load is not limited.
    pub light_off_temperature_degc: f64,
    /// Fraction of the full-load torque allowed with the after-treatment at
    /// ambient temperature (0..1; linear up to 1 at light-off).
    pub cold_full_load_fraction: f64,
}

/// The clutch between engine and gearbox input: launch slip control and
/// engagement after shifts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutchConfig {
    /// Torque capacity of the fully closed clutch in N·m (>= the engine's
    /// maximum full-load torque).
    pub max_torque_nm: f64,
    /// Engine speed in rpm held by the slipping clutch during a launch.
    pub launch_speed_rpm: f64,
    /// Time in s over which the capacity rises from 0 to `max_torque_nm`
    /// when the clutch engages at speed (after a shift).
    pub engagement_time_s: f64,
}

/// The automated manual gearbox and its shift schedule. Speeds are engine
/// (gearbox input) speeds; "load" is the accelerator pedal position, the
/// thresholds are interpolated linearly between low load (0) and full load (1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GearboxConfig {
    /// Gear ratios (input speed / output speed), first gear first, strictly
    /// decreasing.
    pub ratios: Vec<f64>,
    /// Efficiency of the gear mesh, (0, 1]; losses apply in both directions.
    pub efficiency: f64,
    /// Inertia of the gearbox input side (input shaft, countershaft, clutch
    /// driven plate) in kg·m², reflected through the engaged ratio.
    pub input_inertia_kgm2: f64,
    /// Gear (1-based) used to launch from standstill.
    pub start_gear: usize,
    /// Total duration of a shift in s, torque ramps included.
    pub shift_time_s: f64,
    /// Duration in s of the torque ramp-down before and of the ramp-up after
    /// the neutral phase of a shift (each < shift_time_s / 2).
    pub torque_ramp_time_s: f64,
    /// Minimum time in s in a gear before the next scheduled shift.
    pub min_time_in_gear_s: f64,
    /// Upshift engine speed at zero load in rpm.
    pub upshift_speed_low_load_rpm: f64,
    /// Upshift engine speed at full load in rpm.
    pub upshift_speed_full_load_rpm: f64,
    /// Downshift engine speed at zero load in rpm (> idle speed).
    pub downshift_speed_low_load_rpm: f64,
    /// Downshift engine speed at full load in rpm.
    pub downshift_speed_full_load_rpm: f64,
}

/// The hybrid parts of a P2 parallel hybrid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HybridConfig {
    /// The e-machine on the gearbox input shaft.
    pub emachine: EmachineConfig,
    /// The traction battery.
    pub battery: BatteryConfig,
    /// The energy-management strategy.
    pub strategy: StrategyConfig,
}

/// An e-machine with torque and power limits, an overload (peak) budget and
/// a constant efficiency.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmachineConfig {
    /// Rotor inertia in kg·m² (on the gearbox input shaft).
    pub inertia_kgm2: f64,
    /// Maximum motoring torque in N·m.
    pub max_motor_torque_nm: f64,
    /// Maximum generating torque in N·m (a magnitude, > 0).
    pub max_generator_torque_nm: f64,
    /// Peak (short-time) motoring mechanical power in W.
    pub peak_motor_power_w: f64,
    /// Peak (short-time) generating mechanical power in W (a magnitude).
    pub peak_generator_power_w: f64,
    /// Continuous mechanical power in W, both directions.
    pub continuous_power_w: f64,
    /// How long in s the machine can deliver peak instead of continuous
    /// power from cold: the overload budget is
    /// `(peak_motor_power_w − continuous_power_w) · overload_time_s`.
    pub overload_time_s: f64,
    /// Maximum speed in rpm; no torque above it.
    pub max_speed_rpm: f64,
    /// Efficiency of the machine with its inverter, (0, 1], both directions
    /// (give this or `[efficiency_map]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub efficiency: Option<f64>,
    /// Efficiency maps over speed and torque, motoring and generating
    /// (give this or `efficiency`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub efficiency_map: Option<EfficiencyMapConfig>,
}

/// Efficiency maps of an e-machine with its inverter over speed and torque
/// magnitude (bilinear, held at the edges), one for motoring
/// (`P_el = P_mech / η`) and one for generating (`P_el = P_mech · η`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EfficiencyMapConfig {
    /// Speeds in rpm of the maps' rows (magnitudes), strictly increasing.
    pub speed_rpm: Vec<f64>,
    /// Torques in N·m of the maps' columns (magnitudes), strictly increasing.
    pub torque_nm: Vec<f64>,
    /// Motoring efficiency, one row per speed with one value per torque, (0, 1].
    pub motoring: Vec<Vec<f64>>,
    /// Generating efficiency, one row per speed with one value per torque, (0, 1].
    pub generating: Vec<Vec<f64>>,
}

/// The energy-management strategy of the P2 hybrid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StrategyConfig {
    /// SOC the charge-sustaining load-point shift steers to (fraction).
    pub soc_target: f64,
    /// Electric driving (engine decoupled) is allowed below this gearbox
    /// output speed in rpm.
    pub electric_drive_max_output_speed_rpm: f64,
    /// Electric driving is allowed while the driver's torque demand is below
    /// this fraction of the e-machine's available motoring torque (0..1).
    pub electric_drive_max_demand_fraction: f64,
    /// Electric driving is allowed above this SOC (fraction).
    pub electric_drive_min_soc: f64,
    /// Load-point shift gain in W of e-machine power per unit SOC deviation
    /// (positive: assist when SOC > target, charge when below).
    pub load_point_shift_gain_w_per_soc: f64,
    /// Limit of the load-point shift power in W.
    pub load_point_shift_max_power_w: f64,
    /// Limit in W of e-machine motoring (boost) power while the engine is
    /// connected.
    pub max_boost_power_w: f64,
    /// Generating torque in N·m at the e-machine demanded at full brake pedal
    /// (proportional to the pedal; limited by the machine and the battery).
    pub regen_torque_at_full_brake_nm: f64,
    /// Below this e-machine speed in rpm the regenerative torque fades
    /// linearly to 0 (no regeneration at standstill).
    pub regen_min_speed_rpm: f64,
}

impl PowertrainConfig {
    /// Checks every rule of the powertrain section (paths start with
    /// `powertrain.`).
    ///
    /// # Errors
    /// The first broken rule, as a [`ConfigError`].
    pub fn validate(&self) -> Result<(), ConfigError> {
        let section = "powertrain";
        positive(
            &join(section, "output_inertia_kgm2"),
            self.output_inertia_kgm2,
        )?;
        let engine_section = join(section, "engine");
        self.engine.validate(&engine_section)?;
        if let Some(serial) = &self.serial {
            for (field, present) in [
                ("clutch", self.clutch.is_some()),
                ("gearbox", self.gearbox.is_some()),
                ("hybrid", self.hybrid.is_some()),
            ] {
                require(!present, &join(section, field), || {
                    "must be absent for a serial hybrid ([powertrain.serial])".to_owned()
                })?;
            }
            return serial.validate(&join(section, "serial"), &self.engine);
        }
        let (clutch, gearbox) = self.driveline()?;
        clutch.validate(&join(section, "clutch"), &self.engine, gearbox)?;
        gearbox.validate(&join(section, "gearbox"), &self.engine)?;
        if let Some(hybrid) = &self.hybrid {
            hybrid.validate(&join(section, "hybrid"), &self.engine)?;
        }
        Ok(())
    }

    /// The clutch and the gearbox of a conventional or P2 powertrain.
    ///
    /// # Errors
    /// A [`ConfigError`] naming the one that is missing.
    pub(crate) fn driveline(&self) -> Result<(&ClutchConfig, &GearboxConfig), ConfigError> {
        let missing = |field: &str| {
            ConfigError::new(
                join("powertrain", field),
                "is missing (a conventional or parallel-hybrid powertrain needs it)",
            )
        };
        Ok((
            self.clutch.as_ref().ok_or_else(|| missing("clutch"))?,
            self.gearbox.as_ref().ok_or_else(|| missing("gearbox"))?,
        ))
    }
}

impl EngineConfig {
    /// Full-load torque versus speed in rad/s (0 beyond the cut-off).
    pub(crate) fn full_load_table(&self) -> Table {
        Table::from_rpm(&self.full_load_speed_rpm, &self.full_load_torque_nm)
    }

    /// Motoring torque versus speed in rad/s.
    pub(crate) fn motoring_table(&self) -> Table {
        Table::from_rpm(&self.motoring_speed_rpm, &self.motoring_torque_nm)
    }

    /// The cut-off speed in rpm: the last full-load point.
    pub(crate) fn cutoff_speed_rpm(&self) -> f64 {
        self.full_load_speed_rpm.last().copied().unwrap_or(0.0)
    }

    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        positive(&path("inertia_kgm2"), self.inertia_kgm2)?;
        positive(&path("idle_speed_rpm"), self.idle_speed_rpm)?;
        greater_than(
            &path("rated_speed_rpm"),
            self.rated_speed_rpm,
            "idle_speed_rpm",
            self.idle_speed_rpm,
        )?;
        positive(
            &path("torque_rise_time_constant_s"),
            self.torque_rise_time_constant_s,
        )?;
        positive(
            &path("torque_fall_time_constant_s"),
            self.torque_fall_time_constant_s,
        )?;

        speed_table(
            section,
            "full_load",
            &self.full_load_speed_rpm,
            &self.full_load_torque_nm,
        )?;
        for (index, &torque) in self.full_load_torque_nm.iter().enumerate() {
            non_negative(&format!("{}[{index}]", path("full_load_torque_nm")), torque)?;
        }
        let first_speed = self.full_load_speed_rpm[0];
        require(
            first_speed <= self.idle_speed_rpm,
            &format!("{}[0]", path("full_load_speed_rpm")),
            || {
                format!(
                    "must be <= idle_speed_rpm ({}), got {first_speed}",
                    self.idle_speed_rpm
                )
            },
        )?;
        let last = self.full_load_torque_nm.len() - 1;
        require(
            self.full_load_torque_nm[last] == 0.0,
            &format!("{}[{last}]", path("full_load_torque_nm")),
            || {
                format!(
                    "must be 0: the last point is the cut-off speed, got {}",
                    self.full_load_torque_nm[last]
                )
            },
        )?;
        greater_than(
            &format!("{}[{last}]", path("full_load_speed_rpm")),
            self.cutoff_speed_rpm(),
            "rated_speed_rpm",
            self.rated_speed_rpm,
        )?;

        speed_table(
            section,
            "motoring",
            &self.motoring_speed_rpm,
            &self.motoring_torque_nm,
        )?;
        for (index, &torque) in self.motoring_torque_nm.iter().enumerate() {
            require(
                torque <= 0.0,
                &format!("{}[{index}]", path("motoring_torque_nm")),
                || format!("must be <= 0 (a drag torque), got {torque}"),
            )?;
        }
        let first_motoring = self.motoring_speed_rpm[0];
        require(
            first_motoring <= self.idle_speed_rpm,
            &format!("{}[0]", path("motoring_speed_rpm")),
            || {
                format!(
                    "must be <= idle_speed_rpm ({}), got {first_motoring}",
                    self.idle_speed_rpm
                )
            },
        )?;

        if let Some(boost) = &self.boost {
            boost.validate(&path("boost"))?;
        }
        if let Some(fuel_map) = &self.fuel_map {
            fuel_map.validate(&path("fuel_map"))?;
        }
        if let Some(thermal) = &self.thermal {
            require(self.fuel_map.is_some(), &path("fuel_map"), || {
                "is missing: the thermal state is heated by the fuel".to_owned()
            })?;
            thermal.validate(&path("thermal"))?;
        }

        let full_load = self.full_load_table();
        let idle_rad_s = rpm_to_rad_s(self.idle_speed_rpm);
        require(
            full_load.eval(idle_rad_s) > 0.0,
            &path("full_load_torque_nm"),
            || "must be > 0 at idle_speed_rpm".to_owned(),
        )?;
        let max_power_w = peak_power_w(
            |speed| full_load.eval(speed),
            rpm_to_rad_s(self.cutoff_speed_rpm()),
        );
        let rated_rad_s = rpm_to_rad_s(self.rated_speed_rpm);
        let rated_power_w = full_load.eval(rated_rad_s) * rated_rad_s;
        require(
            rated_power_w >= (1.0 - RATED_POWER_TOLERANCE) * max_power_w,
            &path("rated_speed_rpm"),
            || {
                format!(
                    "must be the speed of maximum power: the full-load curve gives {:.1} kW there but {:.1} kW at its maximum",
                    rated_power_w / 1e3,
                    max_power_w / 1e3
                )
            },
        )
    }
}

impl EngineBoostConfig {
    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        table(
            &path("instant_torque_speed_rpm"),
            &self.instant_torque_speed_rpm,
            &path("instant_torque_nm"),
            &self.instant_torque_nm,
        )?;
        for (index, &torque) in self.instant_torque_nm.iter().enumerate() {
            non_negative(&format!("{}[{index}]", path("instant_torque_nm")), torque)?;
        }
        table(
            &path("time_constant_speed_rpm"),
            &self.time_constant_speed_rpm,
            &path("time_constant_s"),
            &self.time_constant_s,
        )?;
        for (index, &time) in self.time_constant_s.iter().enumerate() {
            positive(&format!("{}[{index}]", path("time_constant_s")), time)?;
        }
        Ok(())
    }
}

impl FuelMapConfig {
    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        axis(&path("speed_rpm"), &self.speed_rpm)?;
        axis(&path("torque_nm"), &self.torque_nm)?;
        grid(
            &path("fuel_g_per_s"),
            &self.fuel_g_per_s,
            self.speed_rpm.len(),
            self.torque_nm.len(),
            non_negative,
        )?;
        positive(
            &path("lower_heating_value_j_per_g"),
            self.lower_heating_value_j_per_g,
        )
    }
}

impl EngineThermalConfig {
    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        let ambient = self.ambient_temperature_degc;
        within(&path("ambient_temperature_degc"), ambient, -50.0, 60.0)?;
        greater_than(
            &path("thermostat_temperature_degc"),
            self.thermostat_temperature_degc,
            "ambient_temperature_degc",
            ambient,
        )?;
        within(
            &path("initial_coolant_temperature_degc"),
            self.initial_coolant_temperature_degc,
            -50.0,
            self.thermostat_temperature_degc,
        )?;
        greater_than(
            &path("light_off_temperature_degc"),
            self.light_off_temperature_degc,
            "ambient_temperature_degc",
            ambient,
        )?;
        greater_than(
            &path("exhaust_temperature_idle_degc"),
            self.exhaust_temperature_idle_degc,
            "ambient_temperature_degc",
            ambient,
        )?;
        greater_than(
            &path("exhaust_temperature_full_load_degc"),
            self.exhaust_temperature_full_load_degc,
            "light_off_temperature_degc",
            self.light_off_temperature_degc,
        )?;
        within(
            &path("initial_aftertreatment_temperature_degc"),
            self.initial_aftertreatment_temperature_degc,
            -50.0,
            self.exhaust_temperature_full_load_degc,
        )?;
        positive(
            &path("coolant_heat_capacity_j_per_k"),
            self.coolant_heat_capacity_j_per_k,
        )?;
        within(
            &path("coolant_heat_fraction"),
            self.coolant_heat_fraction,
            0.0,
            1.0,
        )?;
        positive(
            &path("coolant_soak_time_constant_s"),
            self.coolant_soak_time_constant_s,
        )?;
        within(
            &path("cold_friction_factor"),
            self.cold_friction_factor,
            1.0,
            10.0,
        )?;
        positive(
            &path("aftertreatment_time_constant_s"),
            self.aftertreatment_time_constant_s,
        )?;
        positive(
            &path("aftertreatment_soak_time_constant_s"),
            self.aftertreatment_soak_time_constant_s,
        )?;
        fraction(
            &path("cold_full_load_fraction"),
            self.cold_full_load_fraction,
        )
    }
}

impl ClutchConfig {
    fn validate(
        &self,
        section: &str,
        engine: &EngineConfig,
        gearbox: &GearboxConfig,
    ) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        let max_engine_torque = engine
            .full_load_torque_nm
            .iter()
            .copied()
            .fold(0.0, f64::max);
        positive(&path("max_torque_nm"), self.max_torque_nm)?;
        require(
            self.max_torque_nm >= max_engine_torque,
            &path("max_torque_nm"),
            || {
                format!(
                    "must be >= the engine's maximum full-load torque ({max_engine_torque}), got {}",
                    self.max_torque_nm
                )
            },
        )?;
        greater_than(
            &path("launch_speed_rpm"),
            self.launch_speed_rpm,
            "engine.idle_speed_rpm",
            engine.idle_speed_rpm,
        )?;
        require(
            self.launch_speed_rpm < gearbox.upshift_speed_low_load_rpm,
            &path("launch_speed_rpm"),
            || {
                format!(
                    "must be < gearbox.upshift_speed_low_load_rpm ({}), got {}",
                    gearbox.upshift_speed_low_load_rpm, self.launch_speed_rpm
                )
            },
        )?;
        positive(&path("engagement_time_s"), self.engagement_time_s)
    }
}

impl GearboxConfig {
    /// The largest ratio step between neighbouring gears.
    pub(crate) fn largest_step(&self) -> f64 {
        self.ratios
            .windows(2)
            .map(|pair| pair[0] / pair[1])
            .fold(1.0, f64::max)
    }

    fn validate(&self, section: &str, engine: &EngineConfig) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        require(!self.ratios.is_empty(), &path("ratios"), || {
            "must list at least one gear".to_owned()
        })?;
        for (index, &ratio) in self.ratios.iter().enumerate() {
            let ratio_path = format!("{}[{index}]", path("ratios"));
            positive(&ratio_path, ratio)?;
            if index > 0 {
                let previous = self.ratios[index - 1];
                require(ratio < previous, &ratio_path, || {
                    format!("must be strictly decreasing, got {ratio} after {previous}")
                })?;
            }
        }
        within(&path("efficiency"), self.efficiency, f64::MIN_POSITIVE, 1.0)?;
        non_negative(&path("input_inertia_kgm2"), self.input_inertia_kgm2)?;
        let gears = self.ratios.len();
        require(
            (1..=gears).contains(&self.start_gear),
            &path("start_gear"),
            || format!("must be within 1..={gears}, got {}", self.start_gear),
        )?;
        positive(&path("torque_ramp_time_s"), self.torque_ramp_time_s)?;
        greater_than(
            &path("shift_time_s"),
            self.shift_time_s,
            "2 · torque_ramp_time_s",
            2.0 * self.torque_ramp_time_s,
        )?;
        non_negative(&path("min_time_in_gear_s"), self.min_time_in_gear_s)?;
        greater_than(
            &path("downshift_speed_low_load_rpm"),
            self.downshift_speed_low_load_rpm,
            "engine.idle_speed_rpm",
            engine.idle_speed_rpm,
        )?;
        greater_than(
            &path("downshift_speed_full_load_rpm"),
            self.downshift_speed_full_load_rpm,
            "engine.idle_speed_rpm",
            engine.idle_speed_rpm,
        )?;
        let cutoff = engine.cutoff_speed_rpm();
        for (field, value) in [
            (
                "upshift_speed_low_load_rpm",
                self.upshift_speed_low_load_rpm,
            ),
            (
                "upshift_speed_full_load_rpm",
                self.upshift_speed_full_load_rpm,
            ),
        ] {
            require(value.is_finite() && value < cutoff, &path(field), || {
                format!("must be < the engine cut-off speed ({cutoff} rpm), got {value}")
            })?;
        }
        let step = self.largest_step();
        for (up_field, up, down_field, down) in [
            (
                "upshift_speed_low_load_rpm",
                self.upshift_speed_low_load_rpm,
                "downshift_speed_low_load_rpm",
                self.downshift_speed_low_load_rpm,
            ),
            (
                "upshift_speed_full_load_rpm",
                self.upshift_speed_full_load_rpm,
                "downshift_speed_full_load_rpm",
                self.downshift_speed_full_load_rpm,
            ),
        ] {
            require(up > down * step, &path(up_field), || {
                format!(
                    "must be > {down_field} × the largest ratio step ({down} × {step:.3} = {:.0}) so that shifts cannot hunt, got {up}",
                    down * step
                )
            })?;
        }
        Ok(())
    }
}

impl HybridConfig {
    fn validate(&self, section: &str, engine: &EngineConfig) -> Result<(), ConfigError> {
        self.emachine
            .validate(&join(section, "emachine"), Some(engine))?;
        self.battery.validate(&join(section, "battery"))?;
        self.strategy
            .validate(&join(section, "strategy"), &self.battery)
    }
}

impl SerialHybridConfig {
    /// The storage as the battery model takes it (a capacitor converted);
    /// `None` if there is none (refused by validation).
    pub(crate) fn storage(&self) -> Option<BatteryConfig> {
        self.battery
            .clone()
            .or_else(|| self.capacitor.as_ref().map(CapacitorConfig::as_battery))
    }

    fn validate(&self, section: &str, engine: &EngineConfig) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        positive(&path("ratio"), self.ratio)?;
        fraction(&path("efficiency"), self.efficiency)?;
        self.generator.validate(&path("generator"), Some(engine))?;
        self.traction_motor
            .validate(&path("traction_motor"), None)?;
        match (&self.battery, &self.capacitor) {
            (Some(battery), None) => battery.validate(&path("battery"))?,
            (None, Some(capacitor)) => capacitor.validate(&path("capacitor"))?,
            (Some(_), Some(_)) => {
                return Err(ConfigError::new(
                    path("capacitor"),
                    "must be absent when battery is given (one storage)",
                ))
            }
            (None, None) => {
                return Err(ConfigError::new(
                    path("battery"),
                    "is missing: a serial hybrid needs a battery or a capacitor",
                ))
            }
        }
        if let Some(storage) = self.storage() {
            self.strategy
                .validate(&path("strategy"), &storage, engine)?;
        }
        let motor_speed_rpm = self.strategy.max_output_speed_rpm * self.ratio;
        require(
            motor_speed_rpm <= self.traction_motor.max_speed_rpm,
            &join(&path("strategy"), "max_output_speed_rpm"),
            || {
                format!(
                    "must be <= traction_motor.max_speed_rpm / ratio ({:.0} rpm), got {}",
                    self.traction_motor.max_speed_rpm / self.ratio,
                    self.strategy.max_output_speed_rpm
                )
            },
        )
    }
}

impl SerialStrategyConfig {
    fn validate(
        &self,
        section: &str,
        storage: &BatteryConfig,
        engine: &EngineConfig,
    ) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        within(
            &path("soc_target"),
            self.soc_target,
            storage.soc_min,
            storage.soc_max,
        )?;
        non_negative(&path("soc_gain_w_per_soc"), self.soc_gain_w_per_soc)?;
        within(
            &path("traction_power_fraction"),
            self.traction_power_fraction,
            0.0,
            1.0,
        )?;
        non_negative(&path("min_power_w"), self.min_power_w)?;
        greater_than(
            &path("max_power_w"),
            self.max_power_w,
            "min_power_w",
            self.min_power_w,
        )?;
        table(
            &path("operating_power_w"),
            &self.operating_power_w,
            &path("operating_speed_rpm"),
            &self.operating_speed_rpm,
        )?;
        let cutoff = engine.cutoff_speed_rpm();
        for (index, &speed) in self.operating_speed_rpm.iter().enumerate() {
            require(
                speed >= engine.idle_speed_rpm && speed < cutoff,
                &format!("{}[{index}]", path("operating_speed_rpm")),
                || {
                    format!(
                        "must be within [idle_speed_rpm, cut-off) ([{}, {cutoff}) rpm), got {speed}",
                        engine.idle_speed_rpm
                    )
                },
            )?;
        }
        positive(
            &path("speed_control_time_constant_s"),
            self.speed_control_time_constant_s,
        )?;
        positive(&path("max_output_speed_rpm"), self.max_output_speed_rpm)?;
        positive(&path("speed_limit_band_rpm"), self.speed_limit_band_rpm)?;
        non_negative(&path("coast_regen_torque_nm"), self.coast_regen_torque_nm)?;
        non_negative(
            &path("regen_torque_at_full_brake_nm"),
            self.regen_torque_at_full_brake_nm,
        )?;
        positive(&path("regen_min_speed_rpm"), self.regen_min_speed_rpm)
    }
}

impl EmachineConfig {
    /// Checks the machine's rules; `engine`: the engine it turns with (its
    /// maximum speed must reach the engine's cut-off).
    fn validate(&self, section: &str, engine: Option<&EngineConfig>) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        non_negative(&path("inertia_kgm2"), self.inertia_kgm2)?;
        positive(&path("max_motor_torque_nm"), self.max_motor_torque_nm)?;
        positive(
            &path("max_generator_torque_nm"),
            self.max_generator_torque_nm,
        )?;
        positive(&path("peak_motor_power_w"), self.peak_motor_power_w)?;
        positive(&path("peak_generator_power_w"), self.peak_generator_power_w)?;
        positive(&path("continuous_power_w"), self.continuous_power_w)?;
        require(
            self.continuous_power_w <= self.peak_motor_power_w,
            &path("continuous_power_w"),
            || {
                format!(
                    "must be <= peak_motor_power_w ({}), got {}",
                    self.peak_motor_power_w, self.continuous_power_w
                )
            },
        )?;
        positive(&path("overload_time_s"), self.overload_time_s)?;
        positive(&path("max_speed_rpm"), self.max_speed_rpm)?;
        if let Some(engine) = engine {
            let cutoff = engine.cutoff_speed_rpm();
            require(self.max_speed_rpm >= cutoff, &path("max_speed_rpm"), || {
                format!(
                        "must be >= the engine cut-off speed ({cutoff} rpm): the machine turns with the engine, got {}",
                        self.max_speed_rpm
                    )
            })?;
        }
        match (self.efficiency, &self.efficiency_map) {
            (Some(efficiency), None) => {
                within(&path("efficiency"), efficiency, f64::MIN_POSITIVE, 1.0)
            }
            (None, Some(map)) => map.validate(&path("efficiency_map")),
            (Some(_), Some(_)) => Err(ConfigError::new(
                path("efficiency"),
                "must be absent when efficiency_map is given (one or the other)",
            )),
            (None, None) => Err(ConfigError::new(
                path("efficiency"),
                "is missing: give a constant efficiency or an efficiency_map",
            )),
        }
    }
}

impl EfficiencyMapConfig {
    fn validate(&self, section: &str) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        axis(&path("speed_rpm"), &self.speed_rpm)?;
        axis(&path("torque_nm"), &self.torque_nm)?;
        for (name, rows) in [
            ("motoring", &self.motoring),
            ("generating", &self.generating),
        ] {
            grid(
                &path(name),
                rows,
                self.speed_rpm.len(),
                self.torque_nm.len(),
                fraction,
            )?;
        }
        Ok(())
    }
}

impl StrategyConfig {
    fn validate(&self, section: &str, battery: &BatteryConfig) -> Result<(), ConfigError> {
        let path = |field: &str| join(section, field);
        let target_path = path("soc_target");
        within(
            &target_path,
            self.soc_target,
            battery.soc_min,
            battery.soc_max,
        )?;
        non_negative(
            &path("electric_drive_max_output_speed_rpm"),
            self.electric_drive_max_output_speed_rpm,
        )?;
        within(
            &path("electric_drive_max_demand_fraction"),
            self.electric_drive_max_demand_fraction,
            0.0,
            1.0,
        )?;
        within(
            &path("electric_drive_min_soc"),
            self.electric_drive_min_soc,
            battery.soc_min,
            battery.soc_max,
        )?;
        non_negative(
            &path("load_point_shift_gain_w_per_soc"),
            self.load_point_shift_gain_w_per_soc,
        )?;
        non_negative(
            &path("load_point_shift_max_power_w"),
            self.load_point_shift_max_power_w,
        )?;
        non_negative(&path("max_boost_power_w"), self.max_boost_power_w)?;
        non_negative(
            &path("regen_torque_at_full_brake_nm"),
            self.regen_torque_at_full_brake_nm,
        )?;
        positive(&path("regen_min_speed_rpm"), self.regen_min_speed_rpm)
    }
}

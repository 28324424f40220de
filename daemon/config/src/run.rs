//! Edge: the run configuration (`configs/daemon/*.toml`), parsed into plain structs and
//! checked field by field. Every error names the field and the rule.

use std::path::Path;

use serde::{Deserialize, Serialize};

use ptb_protocol::ZenohConfig;
use ptbd_core::controller::{Controller, ControllerError};

use crate::bed::BedSection;
use crate::catalog::{self, Purpose};
use crate::integrity::IntegrityConfig;
use crate::pretest::PretestConfig;
use ptbd_core::chassis::Drivetrain;
use ptbd_core::driver::DriverConfig;
use ptbd_core::evaluation::Tolerance;
use ptbd_core::rated_power::RatedPowerSettings;
use ptbd_core::realtime::limits::Limits;
use ptbd_core::realtime::RealtimeOptions;
use ptbd_core::schedule::ScheduleError;
use ptbd_core::sequence::{ChargeBalanceConfig, SequenceConfig};
use ptbd_core::vehicle::{GenericVehicle, RatedPowerError};

/// A configured run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Rated power of the hybrid system, kW.
    pub rated_power_kw: f64,
    /// Schedule name or file (see [`crate::catalog`]).
    #[serde(default = "default_schedule")]
    pub schedule: String,
    /// Control loop.
    #[serde(default, rename = "loop")]
    pub control_loop: LoopConfig,
    /// Drivetrain downstream of the dyno connection.
    #[serde(default)]
    pub drivetrain: Drivetrain,
    /// Driver model.
    #[serde(default)]
    pub driver: DriverConfig,
    /// Speed tolerance of a valid test.
    #[serde(default)]
    pub tolerance: Tolerance,
    /// The bed.
    #[serde(default)]
    pub bed: BedSection,
    /// Zenoh session.
    #[serde(default)]
    pub zenoh: ZenohConfig,
    /// Real-time loop settings (`ptbd run --clock realtime`).
    #[serde(default)]
    pub realtime: RealtimeOptions,
    /// Limits on what ptbd commands and accepts.
    #[serde(default)]
    pub limits: Limits,
    /// A certification test (default): `ptbd serve` arms it only on the official WHVC. With
    /// `false` any schedule may be driven, and every result says "not for certification".
    #[serde(default = "certification_default")]
    pub certification: bool,
    /// The rated-power procedure (`ptbd rated-power`).
    #[serde(default)]
    pub rated_power: RatedPowerSettings,
    /// What the pre-test checks of a certification run compare against.
    #[serde(default)]
    pub pretest: PretestConfig,
    /// The charge balance of each cycle (and `ptbd run --balance-soc`).
    #[serde(default)]
    pub charge_balance: ChargeBalanceConfig,
    /// The test is a sequence: cold-start cycle, soak, hot-start cycle (report 2.5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<SequenceConfig>,
    /// What the test is: the schedule's cycle (or the `[sequence]`), or the rated-power
    /// procedure.
    #[serde(default)]
    pub procedure: Procedure,
    /// What ties the run's results to what produced them: the key that signs its manifest.
    #[serde(default, skip_serializing_if = "IntegrityConfig::is_empty")]
    pub integrity: IntegrityConfig,
}

/// What a loaded test does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Procedure {
    /// The schedule (one cycle, or the cold/soak/hot `[sequence]`).
    #[default]
    Cycle,
    /// The rated-power procedure of report ch. 7 with `rated_power_kw` as the declared value
    /// (`ptbd serve` in lock-step; on the command line `ptbd rated-power`).
    RatedPower,
}

fn default_schedule() -> String {
    "default".into()
}

fn certification_default() -> bool {
    true
}

/// A configuration made ready to run: its controller and what its schedule is.
pub struct Built {
    /// The controller at the start of the schedule.
    pub controller: Controller,
    /// Whether the schedule is the complete official WHVC.
    pub official: bool,
}

/// Control loop settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Control rate, Hz (100 to 10000).
    pub rate_hz: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self { rate_hz: 100.0 }
    }
}

/// Why a test's controller could not be built ([`RunConfig::build`]).
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The schedule does not resolve (an unknown name, a file that does not read or parse).
    #[error("schedule: {0}")]
    Schedule(#[source] ScheduleError),
    /// The rated power is outside the generic vehicle's range.
    #[error("rated_power_kw: {0}")]
    RatedPower(#[source] RatedPowerError),
    /// The controller refused its parameters.
    #[error(transparent)]
    Controller(#[from] ControllerError),
}

/// The first rule a test's configuration breaks ([`RunConfig::validate`]), naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{rule}")]
pub struct Invalid {
    /// The field and the rule it breaks.
    pub rule: String,
}

/// A configuration problem: what is wrong, where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

impl ConfigError {
    /// Every one of `errors` found in `source` (a file or its name), one per line; `None`
    /// when there is none.
    pub fn of_all(source: impl std::fmt::Display, errors: &[String]) -> Option<Self> {
        (!errors.is_empty()).then(|| {
            Self(
                errors
                    .iter()
                    .map(|e| format!("{source}: {e}"))
                    .collect::<Vec<_>>()
                    .join("\n"),
            )
        })
    }
}

impl RunConfig {
    /// A configuration with every default and the given rated power (check it with
    /// [`Self::validate`] after setting fields).
    pub fn new(rated_power_kw: f64) -> Self {
        Self {
            rated_power_kw,
            schedule: default_schedule(),
            control_loop: LoopConfig::default(),
            drivetrain: Drivetrain::default(),
            driver: DriverConfig::default(),
            tolerance: Tolerance::default(),
            bed: BedSection::default(),
            zenoh: ZenohConfig::default(),
            realtime: RealtimeOptions::default(),
            limits: Limits::default(),
            certification: true,
            rated_power: RatedPowerSettings::default(),
            pretest: PretestConfig::default(),
            charge_balance: ChargeBalanceConfig::default(),
            sequence: None,
            procedure: Procedure::Cycle,
            integrity: IntegrityConfig::default(),
        }
    }

    /// The loop's options: `[realtime]` at the `[loop]` rate with the `[limits]`.
    pub fn loop_options(&self) -> RealtimeOptions {
        RealtimeOptions {
            rate_hz: self.control_loop.rate_hz,
            limits: self.limits,
            ..self.realtime.clone()
        }
    }

    /// Resolves the schedule and builds the controller (schedule files are read here).
    pub fn build(&self) -> Result<Built, BuildError> {
        let resolved = catalog::resolve(&self.schedule, self.rated_power_kw, Purpose::Drive)
            .map_err(BuildError::Schedule)?;
        let vehicle = GenericVehicle::from_rated_power_kw(self.rated_power_kw)
            .map_err(BuildError::RatedPower)?;
        let controller = Controller::new(
            resolved.schedule,
            vehicle,
            self.drivetrain,
            &self.driver,
            self.tolerance,
            self.dt_s(),
        )
        .map_err(BuildError::Controller)?;
        Ok(Built {
            controller,
            official: resolved.official,
        })
    }

    /// The configuration as TOML (what a recording keeps of it).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# not representable as TOML: {e}\n"))
    }

    /// Parses and checks TOML text; `source` names the file in messages.
    pub fn parse(text: &str, source: &str) -> Result<Self, ConfigError> {
        let config: Self =
            toml::from_str(text).map_err(|e| ConfigError(format!("{source}: {e}")))?;
        config
            .validate()
            .map_err(|e| ConfigError(format!("{source}: {e}")))?;
        Ok(config)
    }

    /// [`Self::parse`] for the text of a file a request named (`ptbd serve`'s `load`): a
    /// syntax error says where (line and column) and what, never quotes the text around it.
    pub fn parse_named_file(text: &str, source: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| {
            let at = e.span().map_or(String::new(), |span| {
                let before = &text.as_bytes()[..span.start.min(text.len())];
                let line = before.iter().filter(|b| **b == b'\n').count() + 1;
                let column = before.iter().rev().take_while(|b| **b != b'\n').count() + 1;
                format!(" at line {line}, column {column}")
            });
            ConfigError(format!(
                "{source}: not a valid test configuration{at}: {}",
                e.message().trim_end()
            ))
        })?;
        config
            .validate()
            .map_err(|e| ConfigError(format!("{source}: {e}")))?;
        Ok(config)
    }

    /// Reads, parses and checks a file; a relative `bed.sim_config` is resolved against the
    /// file's directory.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text =
            crate::input_file::read_regular(path, ptb_protocol::MAX_TEST_CONFIG_BYTES as u64)
                .map_err(|e| ConfigError(e.to_string()))?;
        let mut config = Self::parse(&text, &path.display().to_string())?;
        config
            .zenoh
            .resolve_against(path.parent().unwrap_or(Path::new(".")));
        config
            .pretest
            .resolve_against(path.parent().unwrap_or(Path::new(".")));
        config
            .integrity
            .resolve_against(path.parent().unwrap_or(Path::new(".")));
        if config.bed.sim_config.is_relative() {
            config.bed.sim_config = path
                .parent()
                .unwrap_or(Path::new("."))
                .join(&config.bed.sim_config);
        }
        Ok(config)
    }

    /// Checks every field against its rule.
    pub fn validate(&self) -> Result<(), Invalid> {
        self.errors()
            .into_iter()
            .next()
            .map_or(Ok(()), |rule| Err(Invalid { rule }))
    }

    /// Every rule the configuration breaks (the first of each section), in file order.
    pub fn errors(&self) -> Vec<String> {
        let r = self.control_loop.rate_hz;
        let rate = if (100.0..=10_000.0).contains(&r) {
            Ok(())
        } else {
            Err(format!("loop.rate_hz = {r} must be in 100-10000 Hz (the recorded wheel-hub power needs >= 100 Hz, report ch. 7.1)"))
        };
        let driver = match &self.driver {
            DriverConfig::LookAhead(p) => p.validate(),
            DriverConfig::Pid(p) => p.validate(),
        }
        .map_err(|e| e.to_string());
        let realtime = RealtimeOptions {
            rate_hz: if rate.is_ok() { r } else { 1000.0 },
            ..self.loop_options()
        }
        .validate()
        .map_err(|e| e.to_string());
        let text = |e: ptbd_core::Invalid| e.to_string();
        let first = [
            GenericVehicle::from_rated_power_kw(self.rated_power_kw)
                .map(|_| ())
                .map_err(|e| format!("rated_power_kw: {e}")),
            rate,
            self.drivetrain.validate().map_err(text),
            self.tolerance.validate().map_err(text),
            driver,
        ];
        let rest = [
            realtime,
            self.zenoh.validate().map_err(|e| e.to_string()),
            self.rated_power.validate().map_err(text),
            self.pretest.validate().map_err(|e| e.to_string()),
            self.charge_balance.validate().map_err(text),
            self.sequence.map_or(Ok(()), |s| s.validate()).map_err(text),
            if self.procedure == Procedure::RatedPower && self.sequence.is_some() {
                Err("procedure = \"rated_power\" is no cycle: it takes no [sequence]".to_owned())
            } else {
                Ok(())
            },
        ];
        let mut errors: Vec<String> = first.into_iter().filter_map(Result::err).collect();
        errors.extend(self.bed.errors().iter().map(|e| e.to_string()));
        errors.extend(rest.into_iter().filter_map(Result::err));
        errors
    }

    /// Loop step, s.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.control_loop.rate_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_config_takes_defaults() {
        let c = RunConfig::parse("rated_power_kw = 200\n", "t").unwrap();
        assert_eq!(c.schedule, "default");
        assert_eq!(c.control_loop.rate_hz, 100.0);
        assert_eq!(c.bed.id, "bed1");
        assert_eq!(c.driver, DriverConfig::default());
    }

    #[test]
    fn a_schedule_that_does_not_resolve_and_a_broken_rule_are_typed() {
        let mut c = RunConfig::new(200.0);
        c.schedule = "no-such-schedule".into();
        assert!(matches!(c.build(), Err(BuildError::Schedule(_))));
        c.control_loop.rate_hz = 50.0;
        assert!(matches!(c.validate(), Err(Invalid { .. })));
    }

    #[test]
    fn errors_name_the_field_and_rule() {
        let cases = [
            ("rated_power_kw = 5\n", "rated_power_kw"),
            (
                "rated_power_kw = 200\n[loop]\nrate_hz = 50\n",
                "loop.rate_hz = 50",
            ),
            (
                "rated_power_kw = 200\n[drivetrain]\ntyre_radius_m = -1\n",
                "drivetrain.tyre_radius_m",
            ),
            (
                "rated_power_kw = 200\n[drivetrain]\nconnection = \"axle\"\n",
                "connection",
            ),
            (
                "rated_power_kw = 200\n[driver]\nkind = \"look-ahead\"\nlook_ahead_s = 0\n",
                "driver.look_ahead_s",
            ),
            ("rated_power_kw = 200\n[bed]\nid = \"a/b\"\n", "bed.id"),
            (
                "rated_power_kw = 200\nprocedure = \"rated_power\"\n[sequence]\n",
                "procedure = \"rated_power\" is no cycle",
            ),
            (
                "rated_power_kw = 200\n[bed]\nengine_max_torque_nm = 0\n",
                "bed.engine_max_torque_nm = 0 must be a positive torque",
            ),
            (
                "rated_power_kw = 200\n[tolerance]\nspeed_kmh = 0\n",
                "tolerance.speed_kmh",
            ),
            ("rated_power_kw = 200\nbogus = 1\n", "unknown field `bogus`"),
            (
                "rated_power_kw = 200\n[realtime]\nmax_measurement_age_ms = 0\n",
                "realtime.max_measurement_age_ms",
            ),
            (
                "rated_power_kw = 200\n[realtime]\nrt_priority = 120\n",
                "realtime.rt_priority",
            ),
            ("schedule = \"cwtvc\"\n", "missing field `rated_power_kw`"),
            // Bounds found by reading the code: no huge value hangs, overflows or disables.
            (
                "rated_power_kw = 200\n[drivetrain]\ntyre_radius_m = 1e9\n",
                "drivetrain.tyre_radius_m = 1000000000 must be in 0.1-2 m",
            ),
            (
                "rated_power_kw = 200\n[realtime]\nstartup_timeout_s = 1e30\n",
                "realtime.startup_timeout_s = 1000000000000000000000000000000 must be > 0 and at most 3600 s",
            ),
            (
                "rated_power_kw = 200\n[realtime]\nmax_measurement_age_ms = 1e9\n",
                "at most 1000 ms",
            ),
            (
                "rated_power_kw = 200\n[rated_power]\nmax_iterations = 0\n",
                "rated_power.max_iterations = 0 must be in 1-20",
            ),
            (
                "rated_power_kw = 200\n[rated_power]\ntolerance = 2\n",
                "unknown field `tolerance`",
            ),
            (
                "rated_power_kw = 200\n[realtime]\nsafe_stop_decel_mps2 = 100\n",
                "realtime.safe_stop_decel_mps2 = 100 must be > 0 and at most 10 m/s²",
            ),
        ];
        for (text, want) in cases {
            let e = RunConfig::parse(text, "t.toml").unwrap_err();
            assert!(e.0.contains(want), "{text:?}: got `{e}`");
        }
    }

    #[test]
    fn every_section_reports_its_error_at_once() {
        let text = "rated_power_kw = 5\n[loop]\nrate_hz = 50\n[bed]\nid = \"a b\"\n[tolerance]\nspeed_kmh = 0\n";
        let c: RunConfig = toml::from_str(text).unwrap();
        let e = c.errors();
        assert_eq!(e.len(), 4, "{e:?}");
        for (got, want) in e.iter().zip([
            "rated_power_kw",
            "loop.rate_hz",
            "tolerance.speed_kmh",
            "bed.id",
        ]) {
            assert!(got.contains(want), "{got} should name {want}");
        }
    }

    #[test]
    fn shipped_configs_are_valid() {
        for text in [
            include_str!("../../../configs/daemon/lockstep.toml"),
            include_str!("../../../configs/daemon/conventional.toml"),
        ] {
            RunConfig::parse(text, "shipped").unwrap();
        }
    }
}

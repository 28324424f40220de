//! The service's configuration (`configs/daemon/serve.toml`): which bed, the Zenoh session, the
//! clock and where runs go. Every error names the field and the rule.

use std::path::{Path, PathBuf};

use ptb_protocol::ZenohConfig;
use ptbd_core::controller::Controller;
use ptbd_core::realtime::limits::{Limits, SETPOINT_ACCELERATION_CEILING_RAD_S2};
use ptbd_core::realtime::{LoopPolicy, PolicyError, RealtimeOptions};
use serde::{Deserialize, Serialize};

use crate::bed::{self, BedSection};
use crate::input_file::{ConfineError, Confinement};
use crate::integrity::IntegrityConfig;
use crate::run::{ConfigError, RunConfig};

/// Which clock drives the service's runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ServeClock {
    /// The real-time loop against a live bed (the default).
    Realtime,
    /// Virtual time, each step answered by the bed (simulation labs, CI).
    Lockstep,
}

/// How runs are run and kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeRun {
    /// The clock of every run.
    #[serde(default = "default_clock")]
    pub clock: ServeClock,
    /// Where each run gets its directory `<UTC time>-<bed>-<run id>/`.
    pub data_dir: PathBuf,
    /// How often `daemon/state` is published, in every state, Hz.
    #[serde(default = "default_state_rate_hz")]
    pub state_rate_hz: f64,
    /// The lab's test directory: a `load` may name only files inside it (the configuration,
    /// its schedule, its rated-power result) or inside `cycles_dir`, after symlinks and `..`
    /// are resolved; relative paths of an inline configuration are resolved here. `None`: a
    /// test names no file but the cycles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tests_dir: Option<PathBuf>,
    /// The shipped cycles (`configs/cycles`), which a test may also name; default: `../cycles`
    /// beside the configuration file, if that directory exists.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cycles_dir: Option<PathBuf>,
}

impl ServeRun {
    /// The directories a `load` may name files in ([`Confinement`]); the error names the field
    /// of one that is no directory.
    pub fn confinement(&self) -> Result<Confinement, ConfineError> {
        let mut roots: Vec<(&Path, &'static str)> = Vec::new();
        if let Some(dir) = &self.tests_dir {
            roots.push((dir, "run.tests_dir"));
        }
        if let Some(dir) = &self.cycles_dir {
            roots.push((dir, "run.cycles_dir"));
        }
        Confinement::new(&roots)
    }
}

fn default_clock() -> ServeClock {
    ServeClock::Realtime
}

fn default_state_rate_hz() -> f64 {
    20.0
}

/// The live view in Foxglove (`[foxglove]`; without the section, off).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeFoxglove {
    /// Where the Foxglove WebSocket server listens: an IP address and port
    /// (`127.0.0.1:8765`; port 0: any free port).
    pub listen: String,
}

/// `foxglove.listen` that is not an IP address and a port ([`ServeFoxglove::address`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("foxglove.listen = {listen:?} must be an IP address and a port, e.g. \"127.0.0.1:8765\"")]
pub struct ListenError {
    /// The value configured.
    pub listen: String,
}

impl ServeFoxglove {
    /// The address to listen on, or the rule `listen` breaks.
    pub fn address(&self) -> Result<std::net::SocketAddr, ListenError> {
        self.listen.parse().map_err(|_| ListenError {
            listen: self.listen.clone(),
        })
    }
}

/// The dyno on the bed (`[dyno]`; without the section, no rating is declared).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeDyno {
    /// The dyno's rated acceleration at the connection shaft, rad/s² (its data sheet's largest
    /// speed change; 0-10000). The set-point acceleration limit derived from a test's vehicle
    /// never exceeds it, and a configuration may loosen the limit up to it, no further
    /// (`Limits::in_force`). Without it a configuration may only tighten the derived limit.
    pub acceleration_max_rad_s2: f64,
}

/// What the service manager allows the service (`[service]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServeService {
    /// How long the service manager waits for the service to end after SIGTERM, s (1-3600):
    /// it must match `TimeoutStopSec` of the unit (configs/systemd/ptbd@.service: 60). A
    /// controlled stop that could take longer is refused ([`Self::check_stop`]).
    pub stop_timeout_s: f64,
}

impl Default for ServeService {
    fn default() -> Self {
        Self {
            stop_timeout_s: 60.0,
        }
    }
}

/// What the end of a run takes after the stop's hold, s: the recording's last chunk synced and
/// its end written, summary.json, the report, the process's exit.
pub const STOP_MARGIN_S: f64 = 10.0;

/// The heavy-duty speed limiter, m/s (90 km/h; the WHVC tops out at 87.8 km/h and the
/// rated-power tests end at 90 km/h): a bed that drives a cycle must take this vehicle speed
/// within its set-point speed limit, so at most `setpoint_speed_max_rad_s` / 25 m/s rad per m
/// of vehicle speed. Where the vehicle is not known (the service at start), the stop is
/// judged with that conversion: the fastest ramp any test that drives the cycle can have, so
/// a service refused by it could run no such test.
pub const SPEED_LIMITER_MPS: f64 = 25.0;

/// A controlled stop that could outlast the service manager's `stop_timeout_s`
/// ([`ServeService::check_stop`]): the numbers it was judged by.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "the controlled stop from limits.setpoint_speed_max_rad_s = {speed_max_rad_s} rad/s at \
     realtime.safe_stop_decel_mps2 = {decel_mps2} m/s² ({decel_rad_s2:.2} rad/s² {conversion}), then \
     realtime.stop_hold_s = {hold_s} s and {STOP_MARGIN_S} s to end the run, takes {stop_s:.1} s: \
     longer than service.stop_timeout_s = {stop_timeout_s} s (TimeoutStopSec of the systemd unit), \
     the service manager would kill ptbd during the stop"
)]
pub struct StopTooLong {
    /// `limits.setpoint_speed_max_rad_s`.
    pub speed_max_rad_s: f64,
    /// `realtime.safe_stop_decel_mps2`.
    pub decel_mps2: f64,
    /// That deceleration at the shaft, rad/s².
    pub decel_rad_s2: f64,
    /// Which conversion to the shaft was used.
    pub conversion: String,
    /// `realtime.stop_hold_s`.
    pub hold_s: f64,
    /// The stop's length, with [`STOP_MARGIN_S`], s.
    pub stop_s: f64,
    /// `service.stop_timeout_s`.
    pub stop_timeout_s: f64,
}

/// Why a loaded test is refused on this service ([`ServeConfig::check_test`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TestRefused {
    /// Its limits in force for its vehicle break a rule (the dyno's rating, the stop ramps).
    #[error(transparent)]
    Limits(#[from] PolicyError),
    /// Its controlled stop could outlast the service manager's stop timeout.
    #[error(transparent)]
    Stop(#[from] StopTooLong),
}

impl ServeService {
    /// Refuses `options` if its controlled stop (the ramp from `limits.setpoint_speed_max_rad_s`
    /// at the slowest deceleration, `realtime.safe_stop_decel_mps2`, through
    /// `shaft_per_vehicle_rad_per_m` — `conversion` says which — then `realtime.stop_hold_s`,
    /// then [`STOP_MARGIN_S`]) could outlast the service manager's `stop_timeout_s`.
    pub fn check_stop(
        &self,
        options: &RealtimeOptions,
        shaft_per_vehicle_rad_per_m: f64,
        conversion: &str,
    ) -> Result<(), StopTooLong> {
        let stop_s = options.longest_stop_s(shaft_per_vehicle_rad_per_m) + STOP_MARGIN_S;
        if stop_s <= self.stop_timeout_s {
            return Ok(());
        }
        Err(StopTooLong {
            speed_max_rad_s: options.limits.setpoint_speed_max_rad_s,
            decel_mps2: options.safe_stop_decel_mps2,
            decel_rad_s2: options.safe_stop_decel_mps2 * shaft_per_vehicle_rad_per_m,
            conversion: conversion.to_owned(),
            hold_s: options.stop_hold_s,
            stop_s,
            stop_timeout_s: self.stop_timeout_s,
        })
    }
}

/// A service's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeConfig {
    /// The bed.
    pub bed: BedSection,
    /// The Zenoh session.
    #[serde(default)]
    pub zenoh: ZenohConfig,
    /// Runs.
    pub run: ServeRun,
    /// The real-time loop (rate and duration come from each test).
    #[serde(default)]
    pub realtime: RealtimeOptions,
    /// The bed's limits; a test's own never loosen them (each run takes the stricter).
    #[serde(default)]
    pub limits: Limits,
    /// The live view in Foxglove; `None`: off.
    #[serde(default)]
    pub foxglove: Option<ServeFoxglove>,
    /// The dyno's rating; `None`: not declared.
    #[serde(default)]
    pub dyno: Option<ServeDyno>,
    /// What the service manager allows.
    #[serde(default)]
    pub service: ServeService,
    /// The lab's safety gateway.
    #[serde(default)]
    pub safety: ServeSafety,
    /// The key that signs every run's manifest (a loaded test's `[integrity]` is ignored).
    #[serde(default)]
    pub integrity: IntegrityConfig,
    /// Serve on a network without access control: a listen or connect endpoint off this host
    /// with no client file of the lab's router (`[zenoh] config`) is refused unless this is
    /// `true` (written before the first section).
    #[serde(default)]
    pub insecure: bool,
}

/// `[safety]`: what the service asks of the lab's safety gateway (docs/safety.md).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeSafety {
    /// The gateway must declare `ptb/v1/<bed>/alive/safety`: `arm` and `start` are refused
    /// without it, and its loss while a test is in motion is an E-stop.
    #[serde(default)]
    pub require_gateway: bool,
}

impl ServeConfig {
    /// Parses and checks TOML text; `source` names the file in messages. Every rule broken is
    /// in the error, one per line.
    pub fn parse(text: &str, source: &str) -> Result<Self, ConfigError> {
        let config: Self =
            toml::from_str(text).map_err(|e| ConfigError(format!("{source}: {e}")))?;
        // The table as written: what only a test's [bed] says, and the id a service must name.
        let mut errors = text
            .parse::<toml::Table>()
            .map(|file| bed::service_table_errors(&file))
            .unwrap_or_default()
            .iter()
            .map(|e| e.to_string())
            .collect::<Vec<_>>();
        errors.extend(config.errors());
        match ConfigError::of_all(source, &errors) {
            None => Ok(config),
            Some(e) => Err(e),
        }
    }

    /// Reads, parses and checks a file; a relative `data_dir`, `tests_dir` or `cycles_dir` is
    /// resolved against the file's directory, and the last two must be directories.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError(format!("cannot read {}: {e}", path.display())))?;
        let source = path.display().to_string();
        let mut config = Self::parse(&text, &source)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        config.zenoh.resolve_against(dir);
        config.integrity.resolve_against(dir);
        let run = &mut config.run;
        for p in [
            Some(&mut run.data_dir),
            run.tests_dir.as_mut(),
            run.cycles_dir.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        }
        if run.cycles_dir.is_none() {
            run.cycles_dir = Some(dir.join("../cycles")).filter(|d| d.is_dir());
        }
        run.confinement()
            .map_err(|e| ConfigError(format!("{source}: {e}")))?;
        Ok(config)
    }

    /// Every rule the configuration breaks.
    pub fn errors(&self) -> Vec<String> {
        let mut errors: Vec<String> = self.bed.errors().iter().map(|e| e.to_string()).collect();
        if let Err(e) = self.zenoh.validate() {
            errors.push(e.to_string());
        }
        let r = self.run.state_rate_hz;
        if !(r.is_finite() && (1.0..=100.0).contains(&r)) {
            errors.push(format!("run.state_rate_hz = {r} must be in 1-100 Hz"));
        }
        if let Some(Err(e)) = self.foxglove.as_ref().map(ServeFoxglove::address) {
            errors.push(e.to_string());
        }
        if self.run.data_dir.as_os_str().is_empty() {
            errors.push("run.data_dir must name a directory".into());
        }
        // The loop's own settings, at the rate of any valid test.
        let options = RealtimeOptions {
            rate_hz: 1000.0,
            ..self.loop_options()
        };
        if let Err(e) = options.validate() {
            errors.push(e.to_string());
        }
        let rating = options.dyno_acceleration_max_rad_s2;
        if let Some(r) = rating {
            if !(r.is_finite() && r > 0.0 && r <= SETPOINT_ACCELERATION_CEILING_RAD_S2) {
                errors.push(format!(
                    "dyno.acceleration_max_rad_s2 = {r} must be > 0 and at most \
                     {SETPOINT_ACCELERATION_CEILING_RAD_S2} rad/s²"
                ));
            }
        }
        if let (Some(a), Some(r)) = (self.limits.setpoint_acceleration_max_rad_s2, rating) {
            if a > r {
                errors.push(format!(
                    "limits.setpoint_acceleration_max_rad_s2 = {a} rad/s² is above the dyno's \
                     rating, dyno.acceleration_max_rad_s2 = {r} rad/s²: a configuration may not \
                     loosen the limit beyond it"
                ));
            }
        }
        let t = self.service.stop_timeout_s;
        if !(t.is_finite() && (1.0..=3600.0).contains(&t)) {
            errors.push(format!(
                "service.stop_timeout_s = {t} must be in 1-3600 s (TimeoutStopSec of the systemd unit)"
            ));
        } else if let Err(e) = self.service.check_stop(
            &options,
            self.limits.setpoint_speed_max_rad_s / SPEED_LIMITER_MPS,
            "at the shaft of a vehicle at its 90 km/h limiter at that speed",
        ) {
            errors.push(e.to_string());
        }
        errors
    }

    /// The loop's own options: its `[realtime]`, its `[limits]`, its dyno's rating.
    pub fn loop_options(&self) -> RealtimeOptions {
        RealtimeOptions {
            limits: self.limits,
            dyno_acceleration_max_rad_s2: self.dyno.map(|d| d.acceleration_max_rad_s2),
            ..self.realtime.clone()
        }
    }

    /// The loop's options for `test`: the service's, at the test's rate, with the stricter of
    /// the two sets of limits, limit by limit.
    pub fn test_options(&self, test: &RunConfig) -> RealtimeOptions {
        RealtimeOptions {
            rate_hz: test.control_loop.rate_hz,
            limits: self.limits.stricter(&test.limits),
            ..self.loop_options()
        }
    }

    /// Refuses `test` on this service with the reason: its limits in force for its vehicle
    /// (the acceleration limit within the dyno's rating, the stop ramps within it) and its
    /// controlled stop within the service manager's stop timeout.
    pub fn check_test(&self, test: &RunConfig, controller: &Controller) -> Result<(), TestRefused> {
        let options = self.test_options(test);
        LoopPolicy::new(&options, controller)?;
        Ok(self.service.check_stop(
            &options,
            controller.chassis().drivetrain().shaft_per_vehicle(),
            "through the test's drivetrain",
        )?)
    }
}

/// The fields of a loaded test the service replaces with its own (`section`, `field`; `None`:
/// the whole section): its bed, its Zenoh session, its real-time loop, its signing key. Each
/// names a field of [`RunConfig`] (tested).
pub const IGNORED_TEST_FIELDS: [(&str, Option<&str>); 6] = [
    ("bed", Some("id")),
    ("bed", Some("sim_config")),
    ("bed", Some("timeout_ms")),
    ("zenoh", None),
    ("realtime", None),
    ("integrity", None),
];

/// The fields of `text` (a test's TOML) that the service ignores ([`IGNORED_TEST_FIELDS`]), as
/// `section.field`.
pub fn ignored_test_fields(text: &str) -> Vec<String> {
    let Ok(table) = text.parse::<toml::Table>() else {
        return Vec::new();
    };
    IGNORED_TEST_FIELDS
        .iter()
        .filter(|(section, field)| match (table.get(*section), field) {
            (Some(toml::Value::Table(t)), Some(f)) => t.contains_key(*f),
            (Some(_), None) => true,
            _ => false,
        })
        .map(|(section, field)| field.map_or(section.to_string(), |f| format!("{section}.{f}")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ignored_test_fields_are_fields_of_a_test_configuration() {
        let mut test = RunConfig::new(200.0);
        test.integrity.signing_key = Some("key.pem".into());
        let text = test.to_toml();
        let mut all: Vec<String> = IGNORED_TEST_FIELDS
            .iter()
            .map(|(section, field)| field.map_or(section.to_string(), |f| format!("{section}.{f}")))
            .collect();
        let mut found = ignored_test_fields(&text);
        all.sort();
        found.sort();
        assert_eq!(found, all, "{text}");
    }

    #[test]
    fn the_shipped_service_configs_are_valid() {
        for text in [
            include_str!("../../../configs/daemon/serve.toml"),
            include_str!("../../../configs/daemon/serve-lockstep.toml"),
        ] {
            let c = ServeConfig::parse(text, "shipped").unwrap();
            assert_eq!(c.bed.id, "bed1");
            assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_owned()]);
            assert_eq!(c.foxglove, None, "the live view is off unless asked for");
        }
    }

    #[test]
    fn every_broken_rule_is_named_at_once() {
        let text = "[bed]\nid = \"a/b\"\ntimeout_ms = 0\n[zenoh]\nlisten = []\n[run]\ndata_dir = \"x\"\nstate_rate_hz = 0\n[realtime]\nmax_measurement_age_ms = -1\n";
        let e = ServeConfig::parse(text, "s.toml").unwrap_err().0;
        for field in [
            "bed.id",
            "bed.timeout_ms",
            "at least one endpoint",
            "run.state_rate_hz",
            "realtime.max_measurement_age_ms",
        ] {
            assert!(e.contains(field), "{field}: {e}");
        }
        assert_eq!(e.lines().count(), 5, "{e}");
        let e = ServeConfig::parse(
            "[bed]\nid = \"b\"\n[run]\ndata_dir = \"x\"\nclock = \"fast\"\n",
            "s",
        )
        .unwrap_err();
        assert!(e.0.contains("clock"), "{e}");
        // A test's [bed] in a service's file: its fields named, and the missing id.
        let e = ServeConfig::parse(
            "[bed]\nsim_config = \"x.toml\"\n[run]\ndata_dir = \"x\"\n",
            "s",
        )
        .unwrap_err()
        .0;
        assert!(
            e.contains("bed.id: ") && e.contains("bed.sim_config: "),
            "{e}"
        );
    }

    #[test]
    fn the_stop_timeout_is_the_systemd_units() {
        let unit = include_str!("../../../configs/systemd/ptbd@.service");
        let timeout_s: f64 = unit
            .lines()
            .find_map(|l| l.strip_prefix("TimeoutStopSec="))
            .expect("the unit sets TimeoutStopSec")
            .trim()
            .parse()
            .unwrap();
        assert_eq!(timeout_s, 60.0);
        assert_eq!(ServeService::default().stop_timeout_s, timeout_s);
        for text in [
            include_str!("../../../configs/daemon/serve.toml"),
            include_str!("../../../configs/daemon/serve-lockstep.toml"),
        ] {
            let c = ServeConfig::parse(text, "shipped").unwrap();
            assert_eq!(c.service.stop_timeout_s, timeout_s);
        }
    }

    #[test]
    fn a_stop_that_could_outlast_the_service_manager_is_refused() {
        let base = "[bed]\nid = \"b\"\n[run]\ndata_dir = \"x\"\n";
        // At start, a vehicle at its 25 m/s limiter at 300 rad/s: 25 m/s / 2 m/s² = 12.5 s,
        // + 0.5 s hold + 10 s: 23 s of 60.
        let c = ServeConfig::parse(base, "s").unwrap();
        let k = c.limits.setpoint_speed_max_rad_s / SPEED_LIMITER_MPS;
        assert_eq!(c.realtime.safe_stop_decel_mps2, 2.0);
        assert!((c.loop_options().longest_stop_s(k) - 13.0).abs() < 1e-9);
        // 0.5 m/s²: 50 s + 0.5 s + 10 s = 60.5 s.
        let e = ServeConfig::parse(
            &format!("{base}[realtime]\nsafe_stop_decel_mps2 = 0.5\n"),
            "s.toml",
        )
        .unwrap_err()
        .0;
        assert_eq!(
            e,
            "s.toml: the controlled stop from limits.setpoint_speed_max_rad_s = 300 rad/s at \
             realtime.safe_stop_decel_mps2 = 0.5 m/s² (6.00 rad/s² at the shaft of a vehicle at \
             its 90 km/h limiter at that speed), then realtime.stop_hold_s = 0.5 s and 10 s to \
             end the run, takes 60.5 s: longer than service.stop_timeout_s = 60 s (TimeoutStopSec \
             of the systemd unit), the service manager would kill ptbd during the stop"
        );
        // A shorter timeout than the 23 s.
        let e = ServeConfig::parse(&format!("{base}[service]\nstop_timeout_s = 20\n"), "s")
            .unwrap_err()
            .0;
        assert!(
            e.contains("takes 23.0 s: longer than service.stop_timeout_s = 20 s"),
            "{e}"
        );
        // `load`: a test at the wheel hub (0.5 m tyre: 2 rad/m) from 300 rad/s at 2 m/s²
        // (4 rad/s²) ramps 75 s; with its own speed limit of 60 rad/s (30 m/s), 15 s.
        let test = |extra: &str| {
            let t = RunConfig::parse(
                &format!("rated_power_kw = 200\nschedule = \"cwtvc\"\n[drivetrain]\nconnection = \"wheel-hub\"\n{extra}"),
                "t",
            )
            .unwrap();
            let built = t.build().unwrap();
            c.check_test(&t, &built.controller)
        };
        let e = test("").unwrap_err();
        assert!(
            matches!(&e, TestRefused::Stop(s) if s.conversion == "through the test's drivetrain"),
            "{e:?}"
        );
        let e = e.to_string();
        assert!(
            e.contains("(4.00 rad/s² through the test's drivetrain)") && e.contains("takes 85.5 s"),
            "{e}"
        );
        test("[limits]\nsetpoint_speed_max_rad_s = 60\n").unwrap();
    }

    #[test]
    fn the_dyno_rating_bounds_a_loosened_acceleration_limit() {
        let base = "[bed]\nid = \"b\"\n[run]\ndata_dir = \"x\"\n";
        let e = ServeConfig::parse(&format!("{base}[dyno]\nacceleration_max_rad_s2 = 0\n"), "s")
            .unwrap_err()
            .0;
        assert_eq!(
            e,
            "s: dyno.acceleration_max_rad_s2 = 0 must be > 0 and at most 10000 rad/s²"
        );
        let e = ServeConfig::parse(
            &format!("{base}[dyno]\nacceleration_max_rad_s2 = 150\n[limits]\nsetpoint_acceleration_max_rad_s2 = 200\n"),
            "s",
        )
        .unwrap_err()
        .0;
        assert!(e.starts_with("s: limits.setpoint_acceleration_max_rad_s2 = 200 rad/s² is above the dyno's rating, dyno.acceleration_max_rad_s2 = 150 rad/s²"), "{e}");
        // A test loosening the derived 60.9 rad/s² (200 kW, shipped drivetrain) to 100 rad/s²:
        // refused without a rating, loaded on a dyno rated 150 rad/s².
        let test = RunConfig::parse(
            "rated_power_kw = 200\nschedule = \"cwtvc\"\n[limits]\nsetpoint_acceleration_max_rad_s2 = 100\n",
            "t",
        )
        .unwrap();
        let built = test.build().unwrap();
        let unrated = ServeConfig::parse(base, "s").unwrap();
        let e = unrated.check_test(&test, &built.controller).unwrap_err();
        assert!(
            matches!(
                &e,
                TestRefused::Limits(PolicyError::Acceleration(a)) if a.rating_rad_s2.is_none()
            ),
            "{e:?}"
        );
        assert!(e.to_string().contains("and none is declared"), "{e}");
        let rated = ServeConfig::parse(
            &format!("{base}[dyno]\nacceleration_max_rad_s2 = 150\n"),
            "s",
        )
        .unwrap();
        rated.check_test(&test, &built.controller).unwrap();
        let policy = LoopPolicy::new(&rated.test_options(&test), &built.controller).unwrap();
        assert_eq!(policy.limits.setpoint_acceleration_max_rad_s2, Some(100.0));
    }

    #[test]
    fn the_live_view_listens_on_an_ip_address_and_port() {
        let base = "[bed]\nid = \"b\"\n[run]\ndata_dir = \"x\"\n";
        let live = ServeConfig::parse(
            &format!("{base}[foxglove]\nlisten = \"0.0.0.0:8765\"\n"),
            "s",
        )
        .unwrap()
        .foxglove
        .unwrap();
        assert_eq!(live.address().unwrap().port(), 8765);
        let host = ServeFoxglove {
            listen: "localhost:8765".into(),
        };
        assert_eq!(
            host.address(),
            Err(ListenError {
                listen: "localhost:8765".into()
            })
        );
        for listen in ["localhost:8765", "127.0.0.1", "127.0.0.1:70000", ""] {
            let e = ServeConfig::parse(
                &format!("{base}[foxglove]\nlisten = {listen:?}\n"),
                "s.toml",
            )
            .unwrap_err()
            .0;
            assert_eq!(
                e,
                format!("s.toml: foxglove.listen = {listen:?} must be an IP address and a port, e.g. \"127.0.0.1:8765\"")
            );
        }
    }
}

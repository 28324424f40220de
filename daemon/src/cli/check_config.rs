//! `ptbd check-config`: every error of a service or test configuration at once.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use ptbd_config::run::RunConfig;
use ptbd_config::serve::{ServeConfig, ServeService, STOP_MARGIN_S};
use ptbd_core::realtime::LoopPolicy;

/// Arguments of `ptbd check-config`.
#[derive(clap::Args)]
pub struct Args {
    /// A service configuration (`[run]` with `data_dir`) or a test configuration (TOML).
    file: PathBuf,
}

/// Checks the file: exit 0 and what it is, or every error and exit 2.
pub fn run(args: &Args) -> Result<ExitCode> {
    let source = args.file.display().to_string();
    let text =
        std::fs::read_to_string(&args.file).with_context(|| format!("cannot read {source}"))?;
    let table: toml::Table = match text.parse() {
        Ok(t) => t,
        Err(e) => {
            eprintln!("{source}: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    let serve = table
        .get("run")
        .and_then(|r| r.as_table())
        .is_some_and(|r| r.contains_key("data_dir"));
    let (kind, checked) = if serve {
        let checked = match toml::from_str::<ServeConfig>(&text) {
            Ok(c) => {
                let mut errors = c.errors();
                errors.extend(ptbd::zenoh_checks::service_errors(&c));
                if errors.is_empty() {
                    Ok(service_limits(&c))
                } else {
                    Err(errors)
                }
            }
            Err(e) => Err(vec![e.to_string()]),
        };
        ("service configuration", checked)
    } else {
        let checked = match toml::from_str::<RunConfig>(&text) {
            Ok(c) => {
                let mut errors = c.errors();
                errors.extend(ptbd::zenoh_checks::test_errors(&c));
                if errors.is_empty() {
                    test_limits(&c).map_err(|e| vec![e])
                } else {
                    Err(errors)
                }
            }
            Err(e) => Err(vec![e.to_string()]),
        };
        ("test configuration", checked)
    };
    let errors = match checked {
        Ok(limits) => {
            println!("{source}: a valid {kind}");
            for line in limits {
                println!("  {line}");
            }
            return Ok(ExitCode::SUCCESS);
        }
        Err(errors) => errors,
    };
    for e in &errors {
        eprintln!("{source}: {}", e.trim_end());
    }
    eprintln!("{source}: {} error(s) in this {kind}", errors.len());
    Ok(ExitCode::from(2))
}

/// The set-point limits a service imposes on every test, and where they come from.
fn service_limits(c: &ServeConfig) -> Vec<String> {
    let rating = c.dyno.map(|d| d.acceleration_max_rad_s2);
    let acceleration = match (c.limits.setpoint_acceleration_max_rad_s2, rating) {
        (Some(a), _) => format!("{a} rad/s², configured (each test's at most this)"),
        (None, Some(r)) => format!(
            "derived from each test's vehicle, at most the dyno's rating dyno.acceleration_max_rad_s2 = {r} rad/s²"
        ),
        (None, None) => "derived from each test's vehicle (no dyno rating: a test may only tighten it)".into(),
    };
    vec![
        format!(
            "limits.setpoint_speed_max_rad_s = {} rad/s",
            c.limits.setpoint_speed_max_rad_s
        ),
        format!("limits.setpoint_acceleration_max_rad_s2: {acceleration}"),
        format!(
            "service.stop_timeout_s = {} s (TimeoutStopSec of the systemd unit)",
            c.service.stop_timeout_s
        ),
    ]
}

/// The set-point limits in force for a test on its own (`ptbd run`: no dyno rating) and where
/// they come from, or the first rule they break: the stop ramps within the acceleration limit,
/// the controlled stop within the shipped unit's stop timeout.
fn test_limits(c: &RunConfig) -> Result<Vec<String>, String> {
    let built = c.build().map_err(|e| e.to_string())?;
    let options = c.loop_options();
    LoopPolicy::new(&options, &built.controller).map_err(|e| e.to_string())?;
    let in_force = options
        .limits_in_force(&built.controller)
        .map_err(|e| e.to_string())?;
    let per_vehicle = built.controller.chassis().drivetrain().shaft_per_vehicle();
    let service = ServeService::default();
    service
        .check_stop(&options, per_vehicle, "through the drivetrain")
        .map_err(|e| e.to_string())?;
    Ok(vec![
        format!(
            "limits.setpoint_speed_max_rad_s = {} rad/s",
            options.limits.setpoint_speed_max_rad_s
        ),
        in_force.describe(),
        format!(
            "the controlled stop from it: {:.1} s (+ {STOP_MARGIN_S} s to end the run) of the \
             service manager's {} s",
            options.longest_stop_s(per_vehicle),
            service.stop_timeout_s
        ),
    ])
}

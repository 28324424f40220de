//! `ptbd check-config`: every error of a service or test configuration at once.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use ptbd::config::RunConfig;
use ptbd::serve::config::ServeConfig;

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
    let (kind, errors) = if serve {
        let errors = match toml::from_str::<ServeConfig>(&text) {
            Ok(c) => c.errors(),
            Err(e) => vec![e.to_string()],
        };
        ("service configuration", errors)
    } else {
        let errors = match toml::from_str::<RunConfig>(&text) {
            Ok(c) => {
                let mut errors = c.errors();
                if errors.is_empty() {
                    if let Err(e) = c.build() {
                        errors.push(e);
                    }
                }
                errors
            }
            Err(e) => vec![e.to_string()],
        };
        ("test configuration", errors)
    };
    if errors.is_empty() {
        println!("{source}: a valid {kind}");
        return Ok(ExitCode::SUCCESS);
    }
    for e in &errors {
        eprintln!("{source}: {}", e.trim_end());
    }
    eprintln!("{source}: {} error(s) in this {kind}", errors.len());
    Ok(ExitCode::from(2))
}

//! Edge: turns a schedule name or file into a [`Schedule`] for a rated power. The only module
//! of the library that reads files.
//!
//! Names: `cwtvc` (the embedded C-WTVC with Minicycle gradients), `whvc` (the official table,
//! installed by a lab as `configs/cycles/whvc.csv` or named by `PTBD_WHVC_TABLE`),
//! `whvc-931-1800` (the embedded official part, evaluation only) and `default` (`whvc` when
//! installed, else `cwtvc`). Anything else is a file: a table with `a0,a1,a2` columns is read as
//! the official layout; a plain trace with a `gradient_percent` column is driven as it is; a
//! plain trace without one gets Minicycle gradients.

use std::path::{Path, PathBuf};

use ptbd_core::reference::ReferenceWhtc;
use ptbd_core::schedule::minicycle::{self, MinicycleOptions, SolvedWindow};
use ptbd_core::schedule::official::OfficialTable;
use ptbd_core::schedule::{trace, Schedule, ScheduleError};
use ptbd_core::vehicle::GenericVehicle;

/// The embedded C-WTVC speed trace.
pub const CWTVC_CSV: &str = include_str!("../../../configs/cycles/cwtvc.csv");
/// The embedded official WHVC part, 931-1800 s.
pub const WHVC_931_1800_CSV: &str = include_str!("../../../configs/cycles/whvc_931_1800.csv");
/// Where a lab installs the complete official table.
pub const WHVC_INSTALL_PATH: &str = "configs/cycles/whvc.csv";
/// Environment variable that names the official table instead.
pub const WHVC_ENV: &str = "PTBD_WHVC_TABLE";

/// What a schedule is for: driving needs a complete cycle, evaluation takes a part too.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Purpose {
    /// A test run.
    Drive,
    /// Looking at the schedule (`ptbd cycle`).
    Evaluate,
}

/// A resolved schedule and how its gradient came about.
#[derive(Debug, Clone)]
pub struct Resolved {
    /// The schedule at the rated power.
    pub schedule: Schedule,
    /// The Minicycle solution, when the gradients were computed.
    pub minicycle: Option<Vec<SolvedWindow>>,
    /// Whether the schedule covers only part of a cycle.
    pub partial: bool,
    /// Whether it is the complete official WHVC (a certification schedule).
    pub official: bool,
}

fn installed_whvc() -> Option<PathBuf> {
    if let Ok(p) = std::env::var(WHVC_ENV) {
        return Some(PathBuf::from(p));
    }
    let p = Path::new(WHVC_INSTALL_PATH);
    p.exists().then(|| p.to_path_buf())
}

fn from_official(
    text: &str,
    source: &str,
    rated_power_kw: f64,
    purpose: Purpose,
) -> Result<Resolved, ScheduleError> {
    let table = OfficialTable::parse(text, source)?;
    let schedule = match purpose {
        Purpose::Drive => table.complete_schedule(rated_power_kw)?,
        Purpose::Evaluate => table.schedule(rated_power_kw)?,
    };
    Ok(Resolved {
        schedule,
        minicycle: None,
        partial: !table.is_complete(),
        official: table.is_complete(),
    })
}

fn with_minicycle(trace: &Schedule, rated_power_kw: f64) -> Result<Resolved, ScheduleError> {
    let vehicle = GenericVehicle::from_rated_power_kw(rated_power_kw)?;
    let solved = minicycle::apply(
        trace,
        &vehicle,
        &ReferenceWhtc::embedded(),
        &MinicycleOptions::default(),
    )?;
    Ok(Resolved {
        schedule: solved.schedule,
        minicycle: Some(solved.windows),
        partial: false,
        official: false,
    })
}

/// Largest schedule file read, bytes: 16 MiB (the complete WHVC table at 1 Hz has 60 kB; a
/// 10 Hz trace of a day, 8 MB).
pub const MAX_SCHEDULE_BYTES: u64 = 16 << 20;

/// The schedule names that are not files.
const NAMES: [&str; 4] = ["default", "cwtvc", "whvc", "whvc-931-1800"];

/// Whether `spec` names a file (anything but the names of the module doc).
pub fn is_file(spec: &str) -> bool {
    !NAMES.contains(&spec)
}

fn read(path: &Path) -> Result<String, ScheduleError> {
    crate::input_file::read_regular(path, MAX_SCHEDULE_BYTES).map_err(|e| ScheduleError::File {
        reason: e.to_string(),
    })
}

/// Resolves a schedule name or file (see the module doc).
pub fn resolve(
    spec: &str,
    rated_power_kw: f64,
    purpose: Purpose,
) -> Result<Resolved, ScheduleError> {
    match spec {
        "default" => match installed_whvc() {
            Some(_) => resolve("whvc", rated_power_kw, purpose),
            None => resolve("cwtvc", rated_power_kw, purpose),
        },
        "cwtvc" => with_minicycle(&trace::parse(CWTVC_CSV, "C-WTVC")?, rated_power_kw),
        "whvc" => {
            let path = installed_whvc().ok_or(ScheduleError::WhvcNotInstalled {
                install_path: WHVC_INSTALL_PATH,
                env: WHVC_ENV,
            })?;
            from_official(
                &read(&path)?,
                &path.display().to_string(),
                rated_power_kw,
                purpose,
            )
        }
        "whvc-931-1800" => {
            if purpose == Purpose::Drive {
                return Err(ScheduleError::PartOfWhvc);
            }
            from_official(
                WHVC_931_1800_CSV,
                "whvc_931_1800.csv",
                rated_power_kw,
                purpose,
            )
        }
        file => {
            let path = Path::new(file);
            let text = read(path)?;
            let header = text.lines().next().unwrap_or("");
            let name = path
                .file_stem()
                .map_or(file.to_owned(), |s| s.to_string_lossy().into_owned());
            if header.split(',').any(|c| c.trim() == "a0") {
                from_official(&text, file, rated_power_kw, purpose)
            } else {
                let trace = trace::parse(&text, &name)?;
                if header.split(',').any(|c| c.trim() == "gradient_percent") {
                    Ok(Resolved {
                        schedule: trace,
                        minicycle: None,
                        partial: false,
                        official: false,
                    })
                } else {
                    with_minicycle(&trace, rated_power_kw)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_files_that_give_no_schedule_say_why() {
        let e = resolve("whvc-931-1800", 200.0, Purpose::Drive).unwrap_err();
        assert_eq!(e, ScheduleError::PartOfWhvc);
        assert!(e.to_string().contains("use it with `ptbd cycle`"), "{e}");
        let e = resolve("cwtvc", 1.0, Purpose::Drive).unwrap_err();
        assert!(matches!(e, ScheduleError::RatedPower(_)), "{e:?}");
        let missing =
            std::env::temp_dir().join(format!("ptbd-no-schedule-{}.csv", std::process::id()));
        let e = resolve(&missing.display().to_string(), 200.0, Purpose::Drive).unwrap_err();
        assert!(matches!(e, ScheduleError::File { .. }), "{e:?}");
        assert!(e.to_string().starts_with("schedule file: "), "{e}");
    }
}

//! Edge: a recording as one ASAM MDF 4 file (`recording.mf4`) for measurement tools
//! (asammdf, CANape, …). One channel group per topic, each on its own time axis (the master,
//! `Time` in s: the step's `time_s`, the telemetry's `bed_time_s`); every recorded field is a
//! channel of the same name as its CSV column, written as f64, with the unit its name's suffix
//! names ([`unit`]). The file's start time is fixed at the epoch, so the same recording always
//! exports to the same bytes.
//!
//! Written with `falcon_mdf`, whose writer names every group's master `Time` and gives groups
//! no acquisition name: the groups are the topics in the order of [`export`] (`step`, then
//! `telemetry`, then a real-time run's `timing` with its master from `time_ns`),
//! and the recorded times stay channels of their own (`time_s`, `bed_time_s`). The records are
//! not compressed (plain `##DT` blocks, which every MDF 4 reader takes; deflate would save
//! about 40 % on a full cycle).
//!
//! A topic is a [`Topic`] table: its name, its time and one [`Channel`] per field. Adding a
//! topic is one table and one line in [`export`].

use std::path::{Path, PathBuf};

use falcon_mdf::Mf4Writer;
use ptb_protocol::PowertrainTelemetry;

use ptbd_core::realtime::stats::TickTiming;
use ptbd_record::reader::Recording;
use ptbd_record::StepRow;

/// Why [`export`] could not write the MDF 4 file: a channel group (or a channel of it) was
/// refused by the writer or has no unit rule, or the file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The MDF 4 writer refused a topic's group or one of its channels.
    #[error("MDF4 group `{group}`: {source}")]
    Group {
        /// The topic.
        group: &'static str,
        /// The writer's error.
        #[source]
        source: falcon_mdf::Mf4Error,
    },
    /// A channel's name has no unit rule ([`unit`]).
    #[error("MDF4 group `{group}`: no unit rule for channel `{channel}`")]
    NoUnit {
        /// The topic.
        group: &'static str,
        /// The channel.
        channel: &'static str,
    },
    /// The output directory could not be created.
    #[error("cannot create {}: {source}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The file could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The writer's error.
        #[source]
        source: falcon_mdf::Mf4Error,
    },
    /// A CSV file of `ptbd export --format csv` could not be written ([`crate::report::export_csv`]).
    #[error("{source}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// The CSV writer's error.
        #[source]
        source: csv::Error,
    },
}

/// Name of the file [`export`] writes.
const FILE_NAME: &str = "recording.mf4";

/// Start time of the measurement, ns since the Unix epoch: fixed, for identical output.
const START_TIME_NS: i64 = 0;

/// Units by name suffix, longest first where one suffix ends another (`_rad_s` before `_s`).
const SUFFIX_UNITS: &[(&str, &str)] = &[
    ("_rad_s2", "rad/s²"),
    ("_rad_s", "rad/s"),
    ("_mps2", "m/s²"),
    ("_mps", "m/s"),
    ("_percent", "%"),
    ("_nm", "Nm"),
    ("_ns", "ns"),
    ("_s", "s"),
    ("_m", "m"),
    ("_n", "N"),
    ("_w", "W"),
    ("_j", "J"),
    ("_v", "V"),
    ("_a", "A"),
];

/// Fields without a unit: counts, pedal positions and fractions, flags and enumerations.
const DIMENSIONLESS: &[&str] = &[
    "step",
    "tick",
    "missed",
    "accelerator",
    "brake",
    "envelope",
    "present",
    "storage_soc",
    "gear",
    "shifting",
];

/// The unit written for a dimensionless channel.
const NO_UNIT: &str = "-";

/// The unit of a channel named after a recorded field: from the SI suffix of its name
/// (`_mps2` → m/s², `_nm` → Nm, …), `-` for a known dimensionless field, `None` for a name
/// without a rule (the export refuses it rather than guess).
pub fn unit(name: &str) -> Option<&'static str> {
    SUFFIX_UNITS
        .iter()
        .find(|(suffix, _)| name.ends_with(suffix))
        .map(|&(_, unit)| unit)
        .or_else(|| DIMENSIONLESS.contains(&name).then_some(NO_UNIT))
}

/// One channel of a topic: the field's name and its value in a row.
struct Channel<R> {
    name: &'static str,
    value: fn(&R) -> f64,
}

/// A channel named after a field of the row, converted to f64 without loss.
macro_rules! field {
    ($field:ident) => {
        Channel {
            name: stringify!($field),
            value: |r| f64::from(r.$field),
        }
    };
}

/// A channel named after a 64-bit integer field of the row (exact below 2^53).
macro_rules! count {
    ($field:ident) => {
        Channel {
            name: stringify!($field),
            value: |r| r.$field as f64,
        }
    };
}

/// One topic as a channel group: its name (for messages), its time axis and its channels.
struct Topic<R: 'static> {
    name: &'static str,
    time_s: fn(&R) -> f64,
    channels: &'static [Channel<R>],
}

impl<R> Topic<R> {
    /// Adds the group of `rows` to `writer`; no group for a topic without rows.
    fn add_to(&self, writer: &mut Mf4Writer, rows: &[R]) -> Result<(), ExportError> {
        if rows.is_empty() {
            return Ok(());
        }
        let err = |source| ExportError::Group {
            group: self.name,
            source,
        };
        let times: Vec<f64> = rows.iter().map(self.time_s).collect();
        let group = writer.add_group(&times).map_err(err)?;
        for channel in self.channels {
            let unit = unit(channel.name).ok_or(ExportError::NoUnit {
                group: self.name,
                channel: channel.name,
            })?;
            let values: Vec<f64> = rows.iter().map(channel.value).collect();
            group
                .add_channel(channel.name, unit, &values)
                .map_err(err)?;
        }
        Ok(())
    }
}

/// The `ptbd::Step` topic, field by field.
const STEP: Topic<StepRow> = Topic {
    name: "step",
    time_s: |r| r.time_s,
    channels: &[
        count!(step),
        field!(time_s),
        field!(dt_s),
        field!(target_speed_mps),
        field!(target_acceleration_mps2),
        field!(gradient_percent),
        field!(speed_mps),
        field!(acceleration_mps2),
        field!(distance_m),
        field!(wheel_force_n),
        field!(wheel_power_w),
        field!(wheel_work_j),
        field!(friction_brake_force_n),
        field!(road_load_n),
        field!(setpoint_speed_rad_s),
        field!(setpoint_acceleration_rad_s2),
        field!(shaft_torque_nm),
        field!(accelerator),
        field!(brake),
        field!(speed_error_mps),
        field!(feed_forward_mps2),
        field!(error_integral_m),
        field!(demand_acceleration_mps2),
        field!(demand_force_n),
        field!(envelope),
    ],
};

/// Every field of a step record by name, as the MDF4 channels carry it (`f64`; the counts are
/// exact below 2^53): what `ptbd replay` compares bit for bit.
pub fn step_fields(row: &StepRow) -> impl Iterator<Item = (&'static str, f64)> + '_ {
    STEP.channels.iter().map(move |c| (c.name, (c.value)(row)))
}

/// The `ptb::PowertrainTelemetry` topic (without its header), field by field.
const TELEMETRY: Topic<PowertrainTelemetry> = Topic {
    name: "telemetry",
    time_s: |t| t.bed_time_s,
    channels: &[
        field!(bed_time_s),
        field!(present),
        field!(storage_soc),
        field!(storage_voltage_v),
        field!(storage_current_a),
        field!(storage_energy_j),
        field!(engine_speed_rad_s),
        field!(engine_torque_nm),
        field!(emachine_speed_rad_s),
        field!(emachine_torque_nm),
        field!(gear),
        field!(shifting),
    ],
};

/// The `ptbd::Timing` topic of a real-time run, field by field.
const TIMING: Topic<TickTiming> = Topic {
    name: "timing",
    time_s: |t| t.time_ns as f64 / 1e9,
    channels: &[
        count!(tick),
        count!(time_ns),
        count!(jitter_ns),
        count!(compute_ns),
        count!(measurement_age_ns),
        count!(rtt_ns),
        field!(missed),
    ],
};

/// Writes `recording.mf4` into `dir` (created if needed): the step group, then the telemetry
/// group when the recording has telemetry, then the timing group of a real-time run. Returns the file written.
pub fn export(rec: &Recording, dir: &Path) -> Result<PathBuf, ExportError> {
    let mut writer = Mf4Writer::with_start_time_ns(START_TIME_NS);
    STEP.add_to(&mut writer, &rec.steps)?;
    TELEMETRY.add_to(&mut writer, &rec.telemetry)?;
    TIMING.add_to(&mut writer, &rec.timing)?;
    std::fs::create_dir_all(dir).map_err(|source| ExportError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let path = dir.join(FILE_NAME);
    writer
        .write_to_file(&path)
        .map_err(|source| ExportError::Write {
            path: path.clone(),
            source,
        })?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_channel_without_a_unit_rule_and_an_unwritable_directory_are_refused() {
        const NAMELESS: Topic<StepRow> = Topic {
            name: "step",
            time_s: |r| r.time_s,
            channels: &[Channel {
                name: "mystery",
                value: |r| r.time_s,
            }],
        };
        let rec = crate::html::tests::crafted();
        let mut writer = Mf4Writer::with_start_time_ns(START_TIME_NS);
        assert!(matches!(
            NAMELESS.add_to(&mut writer, &rec.steps),
            Err(ExportError::NoUnit {
                group: "step",
                channel: "mystery"
            })
        ));
        let file = std::env::temp_dir().join(format!("ptbd-mdf4-file-{}", std::process::id()));
        std::fs::write(&file, "").unwrap();
        assert!(matches!(
            export(&rec, &file.join("out")),
            Err(ExportError::CreateDir { .. })
        ));
        std::fs::remove_file(&file).unwrap();
    }

    #[test]
    fn a_csv_file_that_cannot_be_written_is_named() {
        let rec = crate::html::tests::crafted();
        let dir = std::env::temp_dir().join(format!("ptbd-csv-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // A directory where the step table's file would go.
        std::fs::create_dir_all(dir.join("step.csv")).unwrap();
        let e = crate::report::export_csv(&rec, &dir);
        assert!(
            matches!(&e, Err(ExportError::Csv { path, .. }) if *path == dir.join("step.csv")),
            "{e:?}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn every_channel_has_a_unit() {
        let names = STEP.channels.iter().map(|c| c.name);
        let names = names.chain(TELEMETRY.channels.iter().map(|c| c.name));
        for name in names.chain(TIMING.channels.iter().map(|c| c.name)) {
            assert!(unit(name).is_some(), "no unit for `{name}`");
        }
    }

    #[test]
    fn units_follow_the_name_suffix() {
        for (name, expected) in [
            ("time_s", "s"),
            ("setpoint_speed_rad_s", "rad/s"),
            ("setpoint_acceleration_rad_s2", "rad/s²"),
            ("speed_mps", "m/s"),
            ("target_acceleration_mps2", "m/s²"),
            ("gradient_percent", "%"),
            ("distance_m", "m"),
            ("road_load_n", "N"),
            ("shaft_torque_nm", "Nm"),
            ("wheel_power_w", "W"),
            ("wheel_work_j", "J"),
            ("storage_voltage_v", "V"),
            ("storage_current_a", "A"),
            ("storage_soc", "-"),
            ("shifting", "-"),
        ] {
            assert_eq!(unit(name), Some(expected), "{name}");
        }
        assert_eq!(
            unit("engine_speed_rpm"),
            None,
            "no guess for an unknown suffix"
        );
    }
}

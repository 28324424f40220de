//! `ptbd export --format mdf4`: a short recording exported as ASAM MDF 4 and read back with
//! Python's asammdf (`read_mdf4.py`, needs `pip install asammdf`; `.ci/run` installs it): every
//! channel with its unit, as many samples as the CSV export has rows, the CSV's values; the
//! same recording exports to the same bytes.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{hybrid_run, ptbd_ok as ptbd, scratch};
use serde_json::Value;

/// Channels of the step group in file order, with their units (the master `Time` first).
const STEP_CHANNELS: &[(&str, &str)] = &[
    ("Time", "s"),
    ("step", "-"),
    ("time_s", "s"),
    ("dt_s", "s"),
    ("target_speed_mps", "m/s"),
    ("target_acceleration_mps2", "m/s²"),
    ("gradient_percent", "%"),
    ("speed_mps", "m/s"),
    ("acceleration_mps2", "m/s²"),
    ("distance_m", "m"),
    ("wheel_force_n", "N"),
    ("wheel_power_w", "W"),
    ("wheel_work_j", "J"),
    ("friction_brake_force_n", "N"),
    ("road_load_n", "N"),
    ("setpoint_speed_rad_s", "rad/s"),
    ("setpoint_acceleration_rad_s2", "rad/s²"),
    ("shaft_torque_nm", "Nm"),
    ("accelerator", "-"),
    ("brake", "-"),
    ("speed_error_mps", "m/s"),
    ("feed_forward_mps2", "m/s²"),
    ("error_integral_m", "m"),
    ("demand_acceleration_mps2", "m/s²"),
    ("demand_force_n", "N"),
    ("envelope", "-"),
];

/// Channels of the telemetry group in file order, with their units.
const TELEMETRY_CHANNELS: &[(&str, &str)] = &[
    ("Time", "s"),
    ("bed_time_s", "s"),
    ("present", "-"),
    ("storage_soc", "-"),
    ("storage_voltage_v", "V"),
    ("storage_current_a", "A"),
    ("storage_energy_j", "J"),
    ("engine_speed_rad_s", "rad/s"),
    ("engine_torque_nm", "Nm"),
    ("emachine_speed_rad_s", "rad/s"),
    ("emachine_torque_nm", "Nm"),
    ("gear", "-"),
    ("shifting", "-"),
];

/// A 22 s run of the parallel hybrid in process (start, accelerate uphill, cruise downhill,
/// stop); returns its recording.
fn short_recording(out: &Path) -> PathBuf {
    hybrid_run(
        out,
        "time_s,speed_kmh,gradient_percent\n0,0,0\n2,0,0\n8,20,1\n14,20,-1\n20,0,0\n22,0,0\n",
        "look-ahead",
    )
}

fn export(recording: &Path, format: &str, out: &Path) {
    let o = ptbd(&[
        "export",
        recording.to_str().unwrap(),
        "--format",
        format,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("wrote"));
}

/// The columns of a CSV export, by header, every value as f64.
fn csv_columns(path: &Path) -> Vec<(String, Vec<f64>)> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let mut columns: Vec<(String, Vec<f64>)> = reader
        .headers()
        .unwrap()
        .iter()
        .map(|h| (h.to_owned(), Vec::new()))
        .collect();
    for record in reader.records() {
        for (column, field) in columns.iter_mut().zip(record.unwrap().iter()) {
            column.1.push(field.parse().unwrap());
        }
    }
    columns
}

/// The Python with asammdf: the project's virtual environment that `scripts/test` makes
/// (`$PTB_PYTHON`, else `.venv/bin/python` of the checkout).
fn python() -> PathBuf {
    std::env::var_os("PTB_PYTHON").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"),
        PathBuf::from,
    )
}

/// The file as asammdf reads it (see `read_mdf4.py`).
fn asammdf(mf4: &Path) -> Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/read_mdf4.py");
    let python = python();
    let o = Command::new(&python)
        .arg(script)
        .arg(mf4)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} ({e}): this test needs the virtual environment that scripts/test \
                 makes, with asammdf",
                python.display()
            )
        });
    assert!(
        o.status.success(),
        "read_mdf4.py failed (this test needs asammdf; scripts/test installs it): {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn assert_close(what: &str, mdf: f64, csv: f64, scale: f64) {
    assert!(
        (mdf - csv).abs() <= 1e-12 * scale,
        "{what}: MDF4 {mdf} vs CSV {csv}"
    );
}

/// One group as asammdf read it against its expected channels and its CSV export; the master
/// `Time` against the CSV column `time_column`.
fn check_group(group: &Value, expected: &[(&str, &str)], csv: &Path, time_column: &str) {
    let channels = group["channels"].as_array().unwrap();
    let read: Vec<(&str, &str)> = channels
        .iter()
        .map(|c| (c["name"].as_str().unwrap(), c["unit"].as_str().unwrap()))
        .collect();
    assert_eq!(read, expected, "channel names and units");
    assert_eq!(channels[0]["master"], true, "Time is the master");
    let columns = csv_columns(csv);
    let names: Vec<&str> = columns.iter().map(|(name, _)| name.as_str()).collect();
    assert_eq!(
        names,
        expected[1..].iter().map(|(n, _)| *n).collect::<Vec<_>>(),
        "channels = CSV columns"
    );
    for channel in channels {
        let name = channel["name"].as_str().unwrap();
        let column = if name == "Time" { time_column } else { name };
        let values = &columns.iter().find(|(n, _)| n == column).unwrap().1;
        assert!(!values.is_empty(), "{name}: no rows");
        assert_eq!(
            channel["samples"].as_u64().unwrap(),
            values.len() as u64,
            "{name}: samples vs CSV rows"
        );
        let num = |key: &str| channel[key].as_f64().unwrap();
        let (first, last) = (values[0], values[values.len() - 1]);
        assert_close(&format!("{name} first"), num("first"), first, first.abs());
        assert_close(&format!("{name} last"), num("last"), last, last.abs());
        let sum: f64 = values.iter().sum();
        let sum_abs: f64 = values.iter().map(|v| v.abs()).sum();
        assert_close(&format!("{name} sum"), num("sum"), sum, sum_abs);
    }
}

#[test]
fn mdf4_export_reads_back_in_asammdf_with_units_and_the_csv_values() {
    let out = scratch("mdf4-export");
    let recording = short_recording(&out);
    export(&recording, "mdf4", &out.join("mdf4"));
    export(&recording, "csv", &out.join("csv"));
    let mf4 = out.join("mdf4/recording.mf4");
    let file = asammdf(&mf4);
    assert_eq!(file["version"], "4.11");
    let groups = file["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 2, "one group per topic: step, telemetry");
    check_group(
        &groups[0],
        STEP_CHANNELS,
        &out.join("csv/step.csv"),
        "time_s",
    );
    check_group(
        &groups[1],
        TELEMETRY_CHANNELS,
        &out.join("csv/telemetry.csv"),
        "bed_time_s",
    );

    // Deterministic: the same recording exports to the same bytes.
    export(&recording, "mdf4", &out.join("again"));
    assert!(
        std::fs::read(&mf4).unwrap() == std::fs::read(out.join("again/recording.mf4")).unwrap(),
        "two exports of one recording differ"
    );
    let _ = std::fs::remove_dir_all(&out);
}

//! The storage limits from telemetry (SOC, voltage, current) in a lock-step run of the
//! parallel hybrid, in process: the alarm stops the run, and the values in the summary show
//! why. (Each band's levels and persistence are exact in `ptbd_core::realtime::limits`.)

mod common;

use common::{json, ptbd, scratch};

#[test]
fn a_soc_below_its_alarm_level_stops_a_lock_step_run() {
    let out = scratch("soc-limit");
    let configs = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");
    let text = std::fs::read_to_string(format!("{configs}/daemon/lockstep.toml")).unwrap();
    let mut config: toml::Table = text.parse().unwrap();
    config["bed"]["sim_config"] = format!("{configs}/bed-sim/parallel-hybrid.toml").into();
    // The hybrid starts at SOC 0.5 and drives off electrically: the SOC falls through 0.4985.
    config.insert(
        "limits".into(),
        toml::toml! {
            [storage_soc]
            low_alarm = 0.4985
            low_warning = 0.499
            high_warning = 0.9
            high_alarm = 0.95
            persistence_ms = 200.0
        }
        .into(),
    );
    let path = out.join("run.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    let o = ptbd(&[
        "run",
        "--config",
        path.to_str().unwrap(),
        "--bed",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let summary = json(&out.join("summary.json"));
    assert_eq!(
        summary["fault"]["code"], "limit_storage_soc_low",
        "{summary:#}\n{stderr}"
    );
    // The run's last SOC is below the alarm level.
    assert!(
        summary["storage_soc_end"].as_f64().unwrap() < 0.4985,
        "{summary:#}"
    );
    // A warning first, recorded with its time, then the alarm; the run is incomplete and invalid.
    assert!(summary["limit_warnings"].as_u64().unwrap() >= 1);
    let bytes = std::fs::read(out.join("recording.mcap")).unwrap();
    let rec = ptbd_record::reader::read(&bytes).unwrap();
    let warning = rec
        .warnings
        .iter()
        .find(|w| w.code == "limit_storage_soc_low")
        .expect("the SOC warning recorded");
    assert!(
        warning
            .message
            .ends_with("below the warning level 0.499 for 200 ms"),
        "{warning:?}"
    );
    let alarm = summary["fault"]["time_s"].as_f64().unwrap();
    assert_eq!(summary["warnings"][0]["code"], "limit_storage_soc_low");
    assert!(warning.time_s < alarm, "{warning:?} before {alarm}");
    assert_eq!(summary["completed"], false);
    assert_eq!(summary["valid"], false);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("INVALID"), "{stdout}");
}

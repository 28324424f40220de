//! Every run is recorded; the report recomputes the results from the recording alone and
//! agrees with the run's own summary; a truncated recording is recovered; SIGINT finalises.

use std::path::{Path, PathBuf};
use std::process::Command;

fn ptbd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(args)
        .output()
        .unwrap()
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ptbd-rec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn config() -> String {
    concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/daemon/conventional.toml"
    )
    .to_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn run_inproc(out: &Path) {
    let o = ptbd(&[
        "run",
        "--config",
        &config(),
        "--bed",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn report_from_the_recording_agrees_with_the_summary() {
    let out = dir("agree");
    run_inproc(&out);
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["recording"]["dropped"], 0);
    let o = ptbd(&[
        "report",
        out.join("recording.mcap").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = json(&out.join("report.json"));
    let skip = [
        "wall_time_s",
        "real_time_factor",
        "recording",
        "rejected_messages",
    ];
    let mut compared = 0;
    for (key, value) in summary.as_object().unwrap() {
        if skip.contains(&key.as_str()) {
            continue;
        }
        match (value.as_f64(), report[key].as_f64()) {
            (Some(a), Some(b)) => assert!(
                (a - b).abs() <= 1e-6 * a.abs().max(1e-9),
                "{key}: {a} vs {b}"
            ),
            _ => assert_eq!(value, &report[key], "{key}"),
        }
        compared += 1;
    }
    assert!(compared >= 20, "compared {compared} keys");

    // report.html: self-contained (no scripts, nothing fetched), with the plots.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.matches("<svg").count() >= 5, "plots missing");
    assert!(
        !html.contains("<script") && !html.contains("src=\"http") && !html.contains("href=\"http")
    );
    for title in [
        "Vehicle speed and tolerance envelope",
        "Road gradient",
        "Wheel-hub power",
        "Cumulative positive wheel-hub work",
        "Pedals",
    ] {
        assert!(html.contains(title), "no plot `{title}`");
    }

    // The CSV export has every step with its unit-named columns, values as recorded.
    let csv_dir = out.join("csv");
    let o = ptbd(&[
        "export",
        out.join("recording.mcap").to_str().unwrap(),
        "--format",
        "csv",
        "--out",
        csv_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(csv_dir.join("step.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..3], &["step", "time_s", "dt_s"]);
    assert!(header.contains(&"wheel_work_j") && header.contains(&"shaft_torque_nm"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len() as u64, summary["steps"].as_u64().unwrap());
    let work_col = header.iter().position(|h| *h == "wheel_work_j").unwrap();
    let positive_j: f64 = rows
        .iter()
        .map(|r| {
            r.split(',')
                .nth(work_col)
                .unwrap()
                .parse::<f64>()
                .unwrap()
                .max(0.0)
        })
        .sum();
    // The powertrain telemetry of every step is recorded (the bed sends one per step).
    let telemetry = std::fs::read_to_string(csv_dir.join("telemetry.csv")).unwrap();
    assert_eq!(telemetry.lines().count() - 1, rows.len());
    let kwh = summary["wheel_hub_positive_work_kwh"].as_f64().unwrap();
    assert!(
        (positive_j / 3.6e6 - kwh).abs() <= 1e-9 * kwh,
        "{positive_j} J vs {kwh} kWh"
    );
}

#[test]
fn truncated_recording_is_recovered() {
    let out = dir("recover");
    run_inproc(&out);
    let bytes = std::fs::read(out.join("recording.mcap")).unwrap();
    // A killed process: the file ends somewhere in the data section.
    let cut = out.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = ptbd(&[
        "report",
        cut.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "a truncated file is not readable as it is"
    );
    let fixed = out.join("fixed.mcap");
    let o = ptbd(&[
        "recover",
        cut.to_str().unwrap(),
        "--out",
        fixed.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = ptbd(&[
        "report",
        fixed.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let steps = json(&out.join("report.json"))["steps"].as_u64().unwrap();
    // Lost at most the last chunks: most of the first two thirds survive.
    assert!(
        steps > 100_000 && steps < 180_000,
        "{steps} steps recovered"
    );
}

#[test]
fn sigint_finalises_the_recording_and_marks_the_run_interrupted() {
    let out = dir("sigint");
    let child = Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args([
            "run",
            "--config",
            &config(),
            "--bed",
            "inproc",
            "--out",
            out.to_str().unwrap(),
        ])
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(700));
    // SAFETY: signalling our own child process.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let status = child.wait_with_output().unwrap().status;
    assert!(status.success(), "{status:?}");
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["valid"], false);
    assert!(
        summary["invalid_reasons"]
            .to_string()
            .contains("interrupted"),
        "{summary}"
    );
    let o = ptbd(&[
        "report",
        out.join("recording.mcap").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "finalised: readable as it is; {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(json(&out.join("report.json"))["steps"], summary["steps"]);
}

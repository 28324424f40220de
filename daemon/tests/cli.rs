//! The `ptbd` command line: stable names, JSON keys, CSV columns, exit code 2 on bad input.

use std::process::{Command, Output};

fn ptbd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(args)
        .env_remove("PTBD_WHVC_TABLE")
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn vehicle_json_has_the_documented_keys() {
    let o = ptbd(&["vehicle", "--rated-power-kw", "130", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "rated_power_kw",
        "test_mass_kg",
        "curb_mass_kg",
        "frontal_area_m2",
        "drag_coefficient",
        "rolling_resistance_coefficient",
        "rotational_mass_factor",
    ] {
        assert!(v[key].is_number(), "missing {key}");
    }
    assert!((v["test_mass_kg"].as_f64().unwrap() - 8876.5).abs() < 0.1);
}

#[test]
fn bad_rated_power_exits_2_with_the_rule() {
    for p in ["19", "1001", "NaN"] {
        let o = ptbd(&["vehicle", "--rated-power-kw", p]);
        assert_eq!(o.status.code(), Some(2), "{p}");
        assert!(stderr(&o).contains("20-1000 kW"), "{}", stderr(&o));
    }
}

#[test]
fn cycle_csv_is_the_schedule_at_1_hz() {
    let o = ptbd(&[
        "cycle",
        "--rated-power-kw",
        "200",
        "--schedule",
        "cwtvc",
        "--csv",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout.clone()).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("time_s,speed_kmh,gradient_percent"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 1801);
    assert!(rows[1688].starts_with("1688,87.8000,"), "{}", rows[1688]);
    let summary = stderr(&o);
    assert!(
        summary.contains("C-WTVC (Minicycle gradients, 200 kW)") && summary.contains("total"),
        "{summary}"
    );
}

#[test]
fn cycle_summary_reports_the_official_part() {
    let o = ptbd(&[
        "cycle",
        "--rated-power-kw",
        "200",
        "--schedule",
        "whvc-931-1800",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("931-1176") && text.contains("evaluation only"),
        "{text}"
    );
}

#[test]
fn uninstalled_whvc_says_where_it_is_published() {
    let o = ptbd(&["cycle", "--rated-power-kw", "200", "--schedule", "whvc"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("ECE/TRANS/180/Add.4/Amend.3"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn bad_schedule_files_exit_2_naming_line_and_rule() {
    let dir = std::env::temp_dir().join(format!("ptbd-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        (
            "nan.csv",
            "time_s,speed_kmh,gradient_percent\n0,0,0\n1,NaN,0\n",
            "line 3: `speed_kmh` = `NaN`",
        ),
        (
            "back.csv",
            "time_s,speed_kmh,gradient_percent\n0,0,0\n2,1,0\n1,1,0\n",
            "does not increase",
        ),
        (
            "neg.csv",
            "time_s,speed_kmh,gradient_percent\n-1,0,0\n1,1,0\n",
            "negative",
        ),
        (
            "cols.csv",
            "time,speed_kmh\n0,0\n",
            "missing column `time_s`",
        ),
    ];
    for (name, text, want) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let o = ptbd(&[
            "cycle",
            "--rated-power-kw",
            "200",
            "--schedule",
            path.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{name}");
        assert!(stderr(&o).contains(want), "{name}: {}", stderr(&o));
    }
    let o = ptbd(&[
        "cycle",
        "--rated-power-kw",
        "200",
        "--schedule",
        "/nonexistent/x.csv",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("schedule file: cannot read"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn realtime_needs_a_live_bed_not_inproc() {
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/daemon/realtime.toml"
    );
    let o = ptbd(&[
        "run", "--config", config, "--clock", "realtime", "--bed", "inproc",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("needs a live bed"), "{}", stderr(&o));
    let o = ptbd(&[
        "run",
        "--config",
        config,
        "--clock",
        "realtime",
        "--rate-hz",
        "20000",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("loop.rate_hz = 20000"),
        "{}",
        stderr(&o)
    );
}

/// Quiet success: a clean `ptbd demo` (daemon and simulated bed over Zenoh, a short schedule:
/// driven to its end, no fault; too short to be valid) prints no warning on stderr, and
/// `ptbd --help` opens with what the program does.
#[test]
fn a_clean_demo_prints_no_warning() {
    let dir = std::env::temp_dir().join(format!("ptbd-cli-demo-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let schedule = dir.join("short.csv");
    std::fs::write(
        &schedule,
        "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n10,30,0\n14,0,0\n16,0,0\n",
    )
    .unwrap();
    let o = ptbd(&[
        "demo",
        "--schedule",
        schedule.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("out/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["completed"], true, "{summary}");
    assert_eq!(summary["fault"], serde_json::Value::Null, "{summary}");
    let warnings: Vec<&str> = err.lines().filter(|l| l.contains("WARN")).collect();
    assert!(warnings.is_empty(), "warnings on a clean demo:\n{err}");

    let help = ptbd(&["--help"]);
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(
        help.starts_with("ptbd drives a powertrain on a dynamometer"),
        "{help}"
    );
    assert!(!help.contains("edges around ptbd-core"), "{help}");
}

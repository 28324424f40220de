//! The certification procedures of `ptbd run` on the 130 kW parallel-hybrid truck in process:
//! the cold/soak/hot sequence with its weighted work, the charge balance and `--balance-soc`'s
//! attempts, and the pre-test checks, each failing on purpose. Full 1800 s cycles (in process a
//! cycle takes about 4 s here).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{json, scratch};
use serde_json::Value;

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");

/// The truck's test configuration with `extra` TOML appended, written into `dir`.
fn truck_config(dir: &Path, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(format!("{CONFIGS}/daemon/parallel-hybrid-truck.toml"))
        .unwrap()
        .replace(
            "\"../bed-sim/parallel-hybrid-truck.toml\"",
            &format!("\"{CONFIGS}/bed-sim/parallel-hybrid-truck.toml\""),
        );
    let path = dir.join("test.toml");
    std::fs::write(&path, format!("{text}\n{extra}")).unwrap();
    path
}

/// A stand-in for the official WHVC table (not the published one, which is not shipped): the
/// C-WTVC's speeds as a complete 0-1800 s table, flat (a0 = a1 = a2 = 0), so that the schedule
/// check sees a complete official table.
fn stand_in_whvc(dir: &Path) -> PathBuf {
    let cwtvc = std::fs::read_to_string(format!("{CONFIGS}/cycles/cwtvc.csv")).unwrap();
    let mut table = String::from("time_s,speed_kmh,a0,a1,a2\n");
    for (i, line) in cwtvc.lines().skip(1).enumerate() {
        table.push_str(line);
        table.push_str(if i == 0 { ",0,0,0\n" } else { ",,,\n" });
    }
    let path = dir.join("whvc.csv");
    std::fs::write(&path, table).unwrap();
    path
}

/// `ptbd run --bed inproc` of `config` into `out` with `args`, the official table `whvc`.
fn run(config: &Path, out: &Path, whvc: Option<&Path>, args: &[&str]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_ptbd"));
    command
        .args(["run", "--bed", "inproc", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .args(args)
        .env_remove("PTBD_WHVC_TABLE");
    if let Some(path) = whvc {
        command.env("PTBD_WHVC_TABLE", path);
    }
    command.output().unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The positive engine work of a cycle's report, kWh.
fn engine_positive_kwh(dir: &Path) -> f64 {
    f(&json(&dir.join("report.json"))["components"]["engine"]["positive_j"]) / 3.6e6
}

#[test]
fn a_cold_start_soak_and_hot_start_are_one_test_with_the_whtc_weighting() {
    let dir = scratch("sequence");
    let whvc = stand_in_whvc(&dir);
    // The bed's configuration starts warm: a 12 h soak before the cold cycle makes it cold.
    let config = truck_config(&dir, "[sequence]\ncold_soak_s = 43200.0\n");
    let out = dir.join("out");
    let o = run(&config, &out, Some(&whvc), &[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let t = json(&out.join("test.json"));
    eprintln!("{stdout}");
    // One manifest for the test: test.json and each cycle's recording, summary and report,
    // each cycle's result recomputed from its recording.
    let verified = common::ptbd(&["verify", out.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&verified.stdout);
    assert!(
        verified.status.success() && text.contains("9 files hashed, 2 recordings recomputed"),
        "{text}"
    );
    // Every pre-test check passes: a certification run.
    for check in t["pretest"].as_array().unwrap() {
        assert_eq!(check["passed"], true, "{check}");
    }
    assert_eq!(t["certification"], true);
    let cycles = t["cycles"].as_array().unwrap();
    assert_eq!(cycles.len(), 2);
    assert_eq!(
        (&cycles[0]["name"], &cycles[1]["name"]),
        (&"cold".into(), &"hot".into())
    );
    // One run id: both recordings carry it.
    let run_id = t["run_id"].as_str().unwrap();
    for c in cycles {
        let summary = json(
            &out.join(c["directory"].as_str().unwrap())
                .join("summary.json"),
        );
        assert_eq!(summary["run_id"], run_id);
        assert_eq!(summary["completed"], true);
    }
    // The cold start: 12 h toward 23 °C with τ = 3 h from 88 °C; the hot start after the
    // 600 s soak from the thermostat's 88 °C.
    let coolant = |c: &Value| f(&c["start"]["coolant_temperature_degc"]);
    let cold_start = 23.0 + 65.0 * (-4.0f64).exp();
    let hot_start = 23.0 + 65.0 * (-600.0f64 / 10_800.0).exp();
    assert!(
        (coolant(&cycles[0]) - cold_start).abs() < 1e-9,
        "{}",
        coolant(&cycles[0])
    );
    assert!(
        (coolant(&cycles[1]) - hot_start).abs() < 1e-6,
        "{}",
        coolant(&cycles[1])
    );
    let s = &t["sequence"];
    assert_eq!(s["cold_start"]["passed"], true);
    assert_eq!(f(&s["soak_s"]), 600.0);
    let (w_cold, w_hot) = (f(&s["cold_system_work_kwh"]), f(&s["hot_system_work_kwh"]));
    assert_eq!(w_cold, f(&cycles[0]["system_work_kwh"]));
    assert_eq!(w_hot, f(&cycles[1]["system_work_kwh"]));
    let weighted = f(&s["weighted_system_work_kwh"]);
    assert!((weighted - (0.14 * w_cold + 0.86 * w_hot)).abs() < 1e-12);
    // Cold and hot differ measurably in the storage the hot cycle starts from, which the cold
    // one charged. The system work hardly does: it is what the schedule asks of the vehicle.
    let (e_cold, e_hot) = (
        engine_positive_kwh(&out.join("cold")),
        engine_positive_kwh(&out.join("hot")),
    );
    let change = |c: &Value| f(&c["charge_balance"]["storage_energy_change_kwh"]);
    eprintln!(
        "W_cold {w_cold:.4} kWh, W_hot {w_hot:.4} kWh, weighted {weighted:.4} kWh; engine positive work cold {e_cold:.4} / hot {e_hot:.4} kWh; storage change cold {:+.4} / hot {:+.4} kWh",
        change(&cycles[0]),
        change(&cycles[1])
    );
    // The cold cycle starts from the configured SOC 0.55 and the strategy charges toward where
    // it sustains the charge; the hot one starts there: the engine works more in the cold one.
    assert!(change(&cycles[0]) > 0.05, "{}", change(&cycles[0]));
    assert!(change(&cycles[1]).abs() < change(&cycles[0]) / 2.0);
    assert!(e_cold > e_hot, "{e_cold} vs {e_hot}");
    // The hot cycle starts where the cold one ended.
    assert!(
        (f(&cycles[1]["start"]["storage_soc"]) - f(&cycles[0]["storage_soc_end"])).abs() < 0.01
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_charge_balance_fails_and_balance_soc_adjusts_the_initial_soc_until_it_passes() {
    let dir = scratch("balance-soc");
    // A tighter limit than the default 1 %: attempts from the end SOC, then the secant.
    let config = truck_config(
        &dir,
        "[charge_balance]\nmax_energy_ratio = 0.004\nmax_attempts = 4\n",
    );
    // Without --balance-soc: one cycle, judged unbalanced.
    let plain = dir.join("plain");
    let o = run(&config, &plain, None, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t = json(&plain.join("test.json"));
    let balance = &t["cycles"][0]["charge_balance"];
    eprintln!("without --balance-soc: {balance}");
    assert_eq!(balance["passed"], false);
    assert!(f(&balance["ratio"]) > 0.004, "{balance}");
    assert_eq!(t["valid"], false);
    let summary = json(&plain.join("summary.json"));
    assert!(summary["invalid_reasons"]
        .as_array()
        .unwrap()
        .iter()
        .any(|r| r.as_str().unwrap().starts_with("charge balance")));
    // With it: attempts until balanced.
    let balanced = dir.join("balanced");
    let o = run(&config, &balanced, None, &["--balance-soc"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("SOC attempt"), "{stdout}");
    let t = json(&balanced.join("test.json"));
    let attempts = t["soc_attempts"].as_array().unwrap();
    for a in attempts {
        eprintln!(
            "start {:.4} -> end {:.4}: ΔE {:+.4} kWh, {:.3} %",
            f(&a["start_soc"]),
            f(&a["end_soc"]),
            f(&a["balance"]["storage_energy_change_kwh"]),
            100.0 * f(&a["balance"]["ratio"])
        );
    }
    assert!((2..=4).contains(&attempts.len()), "{attempts:?}");
    // The first attempt is the plain run's cycle.
    assert_eq!(attempts[0]["balance"], *balance);
    assert!((f(&attempts[0]["start_soc"]) - 0.55).abs() < 1e-9);
    // Attempt 2 starts where attempt 1 ended (within the cycler's 0.1 % band), attempt 3 at
    // the secant's root through the first two.
    let (s0, s1) = (f(&attempts[0]["start_soc"]), f(&attempts[1]["start_soc"]));
    assert!((s1 - f(&attempts[0]["end_soc"])).abs() <= 0.001, "{s1}");
    let (d0, d1) = (
        f(&attempts[0]["balance"]["storage_energy_change_kwh"]),
        f(&attempts[1]["balance"]["storage_energy_change_kwh"]),
    );
    if let Some(third) = attempts.get(2) {
        let secant = s1 - d1 * (s1 - s0) / (d1 - d0);
        assert!((f(&third["start_soc"]) - secant).abs() <= 0.001);
    }
    // Every attempt but the last is unbalanced; the last is balanced.
    let (last, earlier) = attempts.split_last().unwrap();
    assert!(earlier.iter().all(|a| a["balance"]["passed"] == false));
    assert_eq!(last["balance"]["passed"], true);
    for n in 1..=attempts.len() {
        assert!(balanced
            .join(format!("attempt-{n}/recording.mcap"))
            .exists());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pre-test checks of `test.json` that failed, as (name, reason).
fn failed_checks(t: &Value) -> Vec<(String, String)> {
    t["pretest"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["passed"] == false)
        .map(|c| {
            (
                c["name"].as_str().unwrap().to_owned(),
                c["reason"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

#[test]
fn each_pre_test_check_fails_on_purpose_and_the_run_is_not_for_certification() {
    let dir = scratch("pretest");
    // A 60 s schedule: the checks are the point, not the cycle.
    let schedule = dir.join("short.csv");
    std::fs::write(&schedule, "time_s,speed_kmh\n0,0\n20,30\n40,30\n60,0\n").unwrap();
    let rated = dir.join("rated_power.json");
    std::fs::write(
        &rated,
        r#"{"declared_kw": 130.0, "determined_kw": 120.0, "iterations": []}"#,
    )
    .unwrap();
    let base = std::fs::read_to_string(format!("{CONFIGS}/daemon/parallel-hybrid-truck.toml"))
        .unwrap()
        .replace(
            "schedule = \"default\"",
            &format!("schedule = {:?}", schedule.to_str().unwrap()),
        );
    let cases: [(&str, &[(&str, &str)]); 3] = [
        (
            // The declared power differs (and so does its generic vehicle); SOC 0.55 below the
            // range; the rated-power result 8.3 % off.
            "[pretest]\ndeclared_rated_power_kw = 140.0\nsoc_start_min = 0.6\nsoc_start_max = 0.7\nrated_power_result = \"rated_power.json\"\n",
            &[
                ("schedule", "not the complete official WHVC"),
                ("rated power", "the test uses 130 kW, the declared rated power is 140 kW"),
                ("vehicle", "test_mass_kg"),
                ("storage SOC", "0.5500 at the start, the range is 0.6-0.7"),
                ("rated-power result", "determined 120 kW (declared 130 kW there), the test uses 130 kW: 8.33 % off, tolerance 1.00 %"),
            ],
        ),
        (
            "[pretest]\nrated_power_result = \"missing.json\"\n",
            &[
                ("schedule", "not the complete official WHVC"),
                ("rated-power result", "cannot read"),
            ],
        ),
        (
            "[pretest]\nrated_power_result = \"rated_power.json\"\nrated_power_tolerance = 0.1\n",
            &[("schedule", "not the complete official WHVC")],
        ),
    ];
    for (i, (extra, want)) in cases.iter().enumerate() {
        let case = dir.join(format!("case-{i}"));
        std::fs::create_dir_all(&case).unwrap();
        std::fs::copy(&rated, case.join("rated_power.json")).unwrap();
        let config = case.join("test.toml");
        std::fs::write(
            &config,
            format!("{base}\n{extra}").replace(
                "\"../bed-sim/parallel-hybrid-truck.toml\"",
                &format!("\"{CONFIGS}/bed-sim/parallel-hybrid-truck.toml\""),
            ),
        )
        .unwrap();
        let o = run(&config, &case.join("out"), None, &[]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let t = json(&case.join("out/test.json"));
        let failed = failed_checks(&t);
        assert_eq!(failed.len(), want.len(), "case {i}: {failed:?}");
        for ((name, reason), (want_name, want_reason)) in failed.iter().zip(want.iter()) {
            assert_eq!(name, want_name, "case {i}");
            assert!(reason.contains(want_reason), "case {i}: {reason}");
        }
        // Not refused: driven, and marked not for certification.
        assert_eq!(t["certification"], false);
        assert_eq!(t["completed"], true);
        let summary = json(&case.join("out/summary.json"));
        assert_eq!(summary["certification"], false);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bed_that_does_not_answer_fails_the_bed_check() {
    let dir = scratch("pretest-bed");
    // Lock-step over Zenoh with no bed on the endpoint: the status request times out.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let config = truck_config(&dir, "").to_str().unwrap().to_owned();
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("timeout_ms = 2000", "timeout_ms = 300")
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{port}"));
    std::fs::write(&config, text).unwrap();
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(["run", "--bed", "lockstep", "--config", &config, "--out"])
        .arg(&out)
        .env_remove("PTBD_WHVC_TABLE")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let t = json(&out.join("test.json"));
    let failed = failed_checks(&t);
    assert_eq!(failed[1].0, "bed", "{failed:?}");
    assert!(failed[1].1.starts_with("no answer"), "{failed:?}");
    assert_eq!(t["certification"], false);
    let _ = std::fs::remove_dir_all(&dir);
}

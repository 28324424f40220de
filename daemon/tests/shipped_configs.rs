//! Every shipped test configuration passes its own test: `ptbd run --config
//! configs/daemon/<name>.toml --bed inproc`, as a new user runs it first, is VALID (the
//! serve configurations are services, not tests). The speed-limited serial bus in particular:
//! it cannot follow above 64 km/h, so it drives those stretches at full accelerator all the way
//! back into the band (excused, report 5.6.2), is judged on the samples it can follow, and
//! starts at the SOC `--balance-soc` found (charge-balanced).

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};

fn run(config: &Path, out: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(["run", "--bed", "inproc", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .env_remove("PTBD_WHVC_TABLE")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn every_shipped_config_is_valid_in_process() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/daemon");
    let mut configs: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.ends_with(".toml") && !name.starts_with("serve")
        })
        .collect();
    configs.sort();
    let names: Vec<String> = configs
        .iter()
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.len() >= 7 && names.iter().any(|n| n == "serial-hybrid-bus"),
        "{names:?}"
    );
    let scratch = common::scratch("shipped-configs");
    let runs: Vec<_> = configs
        .iter()
        .zip(&names)
        .map(|(config, name)| (name, run(config, &scratch.join(name))))
        .collect();
    for (name, child) in runs {
        let o = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{name}: {stderr}");
        let text = std::fs::read_to_string(scratch.join(name).join("summary.json")).unwrap();
        let s: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(s["valid"], true, "{name}: {}", s["invalid_reasons"]);
        assert_eq!(s["tolerance_violations"], 0, "{name}");
        if let Some(balance) = s.get("charge_balance") {
            assert_eq!(balance["passed"], true, "{name}: {balance}");
        }
        let cruise = &s["pedal_activity"];
        if name == "serial-hybrid-bus" {
            // Over 400 s below the band at full accelerator, excused; R² over the rest.
            assert!(
                s["excused_s"].as_f64().unwrap() > 300.0,
                "{}",
                s["excused_s"]
            );
            assert!(s["speed_r2"].as_f64().unwrap() < 0.97);
            assert!(s["speed_r2_not_excused"].as_f64().unwrap() > 0.99);
            assert!(s["storage_energy_change_kwh"].as_f64().unwrap().abs() < 0.01);
        } else {
            // A calm driver at steady cruise (the motorway part): at most one reversal per
            // 10 s, the accelerator within ±0.03 of its 10 s mean.
            assert!(
                cruise["cruise_s"].as_f64().unwrap() > 200.0,
                "{name}: {cruise}"
            );
            assert!(
                cruise["cruise_reversals_per_min"].as_f64().unwrap() <= 6.0,
                "{name}: {cruise}"
            );
            assert!(
                cruise["cruise_accelerator_spread"].as_f64().unwrap() <= 0.03,
                "{name}: {cruise}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
}

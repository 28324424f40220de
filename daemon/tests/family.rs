//! `ptbd family` (report ch. 8) on real recordings: the parallel hybrid over the full cycle in
//! process against itself and against the same powertrain with a tenth of the battery, the
//! maximum torque declared or missing, the shipped declarations against bed-sim's curves.

mod common;

use std::path::{Path, PathBuf};

use common::{json, ptbd, ptbd_ok, run_inproc_config, scratch};
use serde_json::Value;

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

/// `ptbd run --bed inproc` of a shipped daemon configuration; returns the recording.
fn run(config: &str, out: &Path) -> PathBuf {
    run_inproc_config(&configs().join("daemon").join(config), out)
}

/// `ptbd family` with `extra` arguments; its exit code and family.json (if written).
fn family(parent: &Path, member: &Path, out: &Path, extra: &[&str]) -> (i32, Option<Value>) {
    let _ = std::fs::remove_file(out.join("family.json"));
    let mut args = vec![
        "family",
        parent.to_str().unwrap(),
        member.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = ptbd(&args);
    let path = out.join("family.json");
    (o.status.code().unwrap(), path.exists().then(|| json(&path)))
}

fn num(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"))
}

/// The samples of the recording within `margin_s` of a shifting sample: counted here by a
/// nearest-neighbour search over the shift times, independently of `ptbd_core::comparison`.
fn samples_near_shifts(recording: &Path, margin_s: f64) -> u64 {
    let rec = ptbd_record::reader::read(&std::fs::read(recording).unwrap()).unwrap();
    let shifts: Vec<f64> = rec
        .telemetry
        .iter()
        .filter(|t| t.shifting)
        .map(|t| t.bed_time_s)
        .collect();
    rec.telemetry
        .iter()
        .filter(|t| {
            let i = shifts.partition_point(|&s| s < t.bed_time_s);
            let near = |j: usize| {
                shifts
                    .get(j)
                    .is_some_and(|s| (s - t.bed_time_s).abs() <= margin_s)
            };
            near(i) || (i > 0 && near(i - 1))
        })
        .count() as u64
}

#[test]
fn the_parallel_hybrid_against_itself_and_a_smaller_battery() {
    let dir = scratch("family");
    let parent = run("lockstep.toml", &dir.join("parent"));
    let member = run(
        "parallel-hybrid-small-battery.toml",
        &dir.join("small-battery"),
    );

    // Against itself: the identity, exactly.
    let (code, own) = family(&parent, &parent, &dir.join("self"), &[]);
    let own = own.unwrap();
    assert_eq!(code, 0, "{own:#}");
    assert_eq!(num(&own, "slope"), 1.0);
    assert!(
        num(&own, "intercept").abs() < 1e-12 && num(&own, "see") < 1e-6,
        "{own:#}"
    );
    assert!((num(&own, "r2") - 1.0).abs() < 1e-12);
    assert_eq!(own["pass"], true);
    assert_eq!(num(&own, "engine_positive_work_ratio"), 1.0);
    // 1800 s at 100 Hz; the shifts ± 1 s excluded, counted independently here.
    assert_eq!(num(&own, "samples"), 180_000.0);
    let near_shifts = samples_near_shifts(&parent, 1.0);
    assert_eq!(num(&own, "excluded_points") as u64, near_shifts);
    assert_eq!(
        num(&own, "points") as u64,
        180_000 - near_shifts - num(&own, "without_engine_points") as u64
    );
    assert_eq!(own["parent"]["engine_max_torque_nm"], 960.0);
    assert_eq!(
        own["parent"]["engine_max_torque_source"],
        "bed.engine_max_torque_nm"
    );
    for c in own["criteria"].as_array().unwrap() {
        assert_eq!(c["pass"], true, "{c}");
    }
    let html = std::fs::read_to_string(dir.join("self/family.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("PASS"));

    // Against the smaller battery (same engine, rated power and cycle; a tenth of the
    // capacity): the engine's cycle changes (report ch. 8, Figure 8.2), the fit is worse.
    let (code, small) = family(&parent, &member, &dir.join("small"), &[]);
    let small = small.unwrap();
    let r2 = num(&small, "r2");
    eprintln!(
        "small battery: slope {} intercept {} R² {r2} SEE {} points {} excluded {} engine work \
         ratio {} engine share {} / {} storage ΔE {} / {} kWh",
        num(&small, "slope"),
        num(&small, "intercept"),
        num(&small, "see"),
        num(&small, "points"),
        num(&small, "excluded_points"),
        num(&small, "engine_positive_work_ratio"),
        num(&small["parent"], "engine_share_of_system_work"),
        num(&small["member"], "engine_share_of_system_work"),
        num(&small["parent"], "storage_energy_change_kwh"),
        num(&small["member"], "storage_energy_change_kwh"),
    );
    assert!(r2 < 0.999, "{small:#}");
    assert!((num(&small, "slope") - 1.0).abs() > 1e-4);
    // More positive engine work with the smaller storage.
    let ratio = num(&small, "engine_positive_work_ratio");
    assert!(ratio > 1.001, "{ratio}");
    assert_eq!(code, if small["pass"] == true { 0 } else { 1 });
    // The shipped configuration file holds the defaults: the same numbers.
    let gtr4 = configs().join("family/gtr4.toml");
    let (_, same) = family(
        &parent,
        &member,
        &dir.join("small"),
        &["--config", gtr4.to_str().unwrap()],
    );
    assert_eq!(same.unwrap(), small);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unknown_maximum_torque_is_refused_and_the_options_give_it() {
    let dir = scratch("family-torque");
    // A 60 s run of the parallel hybrid whose configuration declares no maximum torque.
    let schedule = dir.join("schedule.csv");
    std::fs::write(
        &schedule,
        "time_s,speed_kmh,gradient_percent\n0,0,0\n5,0,0\n25,50,0\n45,50,1\n60,0,0\n",
    )
    .unwrap();
    let text = std::fs::read_to_string(configs().join("daemon/lockstep.toml")).unwrap();
    let mut config: toml::Table = text.parse().unwrap();
    config["schedule"] = schedule.to_str().unwrap().into();
    config["bed"]["sim_config"] = configs()
        .join("bed-sim/parallel-hybrid.toml")
        .to_str()
        .unwrap()
        .into();
    config["bed"]
        .as_table_mut()
        .unwrap()
        .remove("engine_max_torque_nm");
    let config_path = dir.join("run.toml");
    std::fs::write(&config_path, toml::to_string(&config).unwrap()).unwrap();
    let out = dir.join("run");
    ptbd_ok(&[
        "run",
        "--config",
        config_path.to_str().unwrap(),
        "--bed",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]);
    let rec = out.join("recording.mcap");
    let (r, f) = (rec.to_str().unwrap(), dir.join("family"));
    let f = f.to_str().unwrap();

    let o = ptbd(&["family", r, r, "--out", f]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("recording.mcap: the engine's maximum torque is unknown")
            && err.contains("`bed.engine_max_torque_nm`")
            && err.contains("--parent-max-torque-nm"),
        "{err}"
    );
    assert!(!dir.join("family/family.json").exists());
    // The parent's given, the member's still missing.
    let o = ptbd(&["family", r, r, "--out", f, "--parent-max-torque-nm", "960"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--member-max-torque-nm"));
    // A torque that cannot normalise.
    let o = ptbd(&[
        "family",
        r,
        r,
        "--out",
        f,
        "--parent-max-torque-nm",
        "0",
        "--member-max-torque-nm",
        "960",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr)
        .contains("the parent's maximum engine torque 0 N·m must be finite and positive"));
    // Both given: the check runs, saying where the torques came from.
    let (code, v) = family(
        &rec,
        &rec,
        &dir.join("family"),
        &[
            "--parent-max-torque-nm",
            "960",
            "--member-max-torque-nm",
            "940",
        ],
    );
    let v = v.unwrap();
    assert_eq!(code, 0, "{v:#}");
    assert_eq!(
        v["member"]["engine_max_torque_source"],
        "--member-max-torque-nm"
    );
    // Each normalised by its own maximum: slope 960 / 940 (within 0.83-1.03).
    assert!((num(&v, "slope") - 960.0 / 940.0).abs() < 1e-9, "{v:#}");
    // A bad configuration names its field.
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[tolerances]\nr2_min = 1.5\n").unwrap();
    let o = ptbd(&[
        "family",
        r,
        r,
        "--out",
        f,
        "--config",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("tolerances.r2_min = 1.5 must be in 0-1"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The peak of the first `full_load_torque_nm` anywhere in a TOML table.
fn full_load_peak_nm(table: &toml::Table) -> Option<f64> {
    table.iter().find_map(|(key, value)| match value {
        toml::Value::Array(a) if key == "full_load_torque_nm" => {
            a.iter().filter_map(toml::Value::as_float).reduce(f64::max)
        }
        toml::Value::Table(t) => full_load_peak_nm(t),
        _ => None,
    })
}

#[test]
fn shipped_configurations_declare_their_engines_full_load_peak() {
    let mut checked = 0;
    for entry in std::fs::read_dir(configs().join("daemon")).unwrap() {
        let path = entry.unwrap().path();
        let config: toml::Table = std::fs::read_to_string(&path).unwrap().parse().unwrap();
        let Some(bed) = config.get("bed").and_then(toml::Value::as_table) else {
            continue;
        };
        let Some(sim) = bed.get("sim_config").and_then(toml::Value::as_str) else {
            continue;
        };
        let sim: toml::Table = std::fs::read_to_string(configs().join("daemon").join(sim))
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(
            bed.get("engine_max_torque_nm")
                .and_then(toml::Value::as_float),
            full_load_peak_nm(&sim),
            "{}",
            path.display()
        );
        checked += 1;
    }
    assert_eq!(checked, 7);
}

//! The rated-power procedure (report ch. 7) against bed-sim in process: a conventional
//! powertrain with the generic efficiencies gives its engine's rating; a parallel hybrid whose
//! e-machine boosts beyond its continuous power shows its time-limited overload in the
//! 60 km/h / 6 % test; the command line writes its files and refuses bad settings.

mod common;

use common::{json, ptbd, ptbd_ok, scratch};
use ptbd::link::inproc::InProcess;
use ptbd::rated_power::{self, Progress};
use ptbd_config::run::RunConfig;
use ptbd_core::rated_power::TABLE_7_1;
use ptbd_core::vehicle::GenericVehicle;
use ptbd_record::RunInfo;

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");

fn shipped(path: &str) -> String {
    std::fs::read_to_string(format!("{CONFIGS}/{path}")).unwrap()
}

/// A shipped file with `from` replaced by `to` (which must occur).
fn edited(text: &str, from: &str, to: &str) -> String {
    assert!(text.contains(from), "{from}");
    text.replace(from, to)
}

fn bed(text: &str) -> bed_sim::Bed {
    bed_sim::Bed::new(&bed_sim::BedConfig::from_toml_str(text).unwrap()).unwrap()
}

fn info() -> RunInfo {
    RunInfo {
        mode: "inproc".into(),
        bed: "bed1".into(),
        rate_hz: 100.0,
        run_id: 1,
    }
}

#[test]
fn a_conventional_powertrain_with_the_generic_efficiencies_gives_its_engines_rating() {
    // Gearbox and final drive at 0.95 each: the wheel-hub power / 0.95² is the engine's.
    let bed_text = edited(
        &shipped("bed-sim/conventional.toml"),
        "\nefficiency = 0.97\n",
        "\nefficiency = 0.95\n",
    );
    let config = RunConfig::parse(
        &edited(
            &shipped("daemon/conventional.toml"),
            "final_drive_efficiency = 0.96",
            "final_drive_efficiency = 0.95",
        ),
        "conventional, 0.95",
    )
    .unwrap();
    let mut link = InProcess::new(bed(&bed_text));
    let engine_kw = link.bed().rated_power_w() / 1e3;
    assert!((engine_kw - 200.0).abs() < 0.5, "{engine_kw}");
    let mut sequence = Vec::new();
    let outcome = rated_power::determine(
        &config,
        200.0,
        &mut link,
        &info(),
        &ptbd::stop::StopFlags::default(),
        |p| {
            if let Progress::Iteration { step, .. } = p {
                sequence.push((step.declared_kw, step.determined_kw));
            }
        },
    )
    .unwrap();
    assert!(outcome.converged);
    let last = outcome.iterations.last().unwrap();
    // Report ch. 7: a conventional vehicle gives its engine's rating, within 2 %. What is
    // missing is the power that accelerates the engine's and the gearbox's own inertia.
    assert!(
        (last.determined_kw - engine_kw).abs() < 0.02 * engine_kw,
        "{sequence:?}"
    );
    assert!(last.determined_kw < engine_kw);
    // Declared 200 -> 194.78 (-2.6 %, outside the 2 % tolerance) -> 196.96 (+1.1 %).
    assert_eq!(sequence.len(), 2, "{sequence:?}");
    assert!((sequence[0].1 - 194.78).abs() < 0.01, "{sequence:?}");
    assert_eq!(sequence[1].0, sequence[0].1);
    assert!((sequence[1].1 - 196.96).abs() < 0.01, "{sequence:?}");
    // Nine tests, each with a candidate; no storage and no thermal state: not applicable.
    assert_eq!(last.tests.len(), 9);
    for test in &last.tests {
        assert!(test.result.candidate().is_some());
        assert_eq!(test.preconditioning.not_applicable.len(), 2);
        // The limit derived from the vehicle keeps every full-accelerator launch.
        assert_eq!(test.clamped_setpoints, 0);
    }
}

/// Test `number` of Table 7.1 alone with the parallel hybrid of `bed_text`, vehicle of 240 kW,
/// the initial speed held 30 s; its candidate, kW.
fn hybrid_candidate_kw(bed_text: &str, number: usize) -> f64 {
    let config = RunConfig::parse(
        &(shipped("daemon/lockstep.toml") + "\n[rated_power]\nhold_s = 30.0\n"),
        "hybrid",
    )
    .unwrap();
    let mut link = InProcess::new(bed(bed_text));
    let vehicle = GenericVehicle::from_rated_power_kw(240.0).unwrap();
    let test = rated_power::run_test(
        &config,
        vehicle,
        TABLE_7_1[number - 1],
        &mut link,
        &info(),
        &ptbd::stop::StopFlags::default(),
    )
    .unwrap();
    assert_eq!(test.clamped_setpoints, 0, "test {number}");
    test.result.candidate().unwrap().mean_w / 1e3
}

#[test]
fn a_time_limited_e_machine_overload_lowers_the_60_kmh_6_percent_candidate() {
    // The shipped P2 hybrid boosts 40 kW, below its e-machine's 60 kW continuous power: its
    // overload budget never binds. Boosting at the 80 kW peak it does: 20 kW above
    // continuous for 30 s, then the machine fades to 60 kW (report 7.3).
    let limited = edited(
        &shipped("bed-sim/parallel-hybrid.toml"),
        "max_boost_power_w = 40000.0",
        "max_boost_power_w = 80000.0",
    );
    // The naive view: the peak power is there for as long as it is asked for.
    let unlimited = edited(
        &limited,
        "overload_time_s = 30.0",
        "overload_time_s = 1.0e6",
    );
    // 60 km/h on 6 %: holding the speed takes the whole system (240 kW), boost included, for
    // the 30 s hold; at full accelerator the budget is spent.
    let (test_9, naive_9) = (
        hybrid_candidate_kw(&limited, 9),
        hybrid_candidate_kw(&unlimited, 9),
    );
    eprintln!("60 km/h, 6 %: candidate {test_9:.2} kW, naive {naive_9:.2} kW");
    // The machine's fade from 80 to 60 kW shows at the candidate: at least half of it.
    assert!(naive_9 - test_9 > 10.0, "{test_9} vs naive {naive_9}");
    // 30 km/h on the level: the hold needs little power, the budget is full at full
    // accelerator and lasts beyond the peak: both alike, the rating the others give.
    let (test_4, naive_4) = (
        hybrid_candidate_kw(&limited, 4),
        hybrid_candidate_kw(&unlimited, 4),
    );
    eprintln!("30 km/h, 0 %: candidate {test_4:.2} kW, naive {naive_4:.2} kW");
    assert!((test_4 - naive_4).abs() < 0.01, "{test_4} {naive_4}");
    // The system's peak: engine and boosting machine at once, beyond the 9th test's.
    assert!(test_4 > naive_9, "{test_4} vs {naive_9}");
}

#[test]
fn the_command_writes_the_table_the_page_and_the_iteration_sequence() {
    let out = scratch("rated-power");
    let o = ptbd_ok(&[
        "rated-power",
        "--config",
        &format!("{CONFIGS}/daemon/lockstep.toml"),
        "--declared-kw",
        "200",
        "--bed",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let file = json(&out.join("rated_power.json"));
    let determined = file["determined_kw"].as_f64().unwrap();
    // One iteration: the parallel hybrid's 200 kW declaration is within the 2 % tolerance.
    assert!((determined - 200.0).abs() < 4.0, "{determined}");
    assert!(
        stdout.contains(&format!(
            "iteration 1: declared 200.00 kW -> determined {determined:.2} kW ({:+.2} %)",
            (determined - 200.0) / 2.0
        )),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("rated power {determined:.2} kW (converged)")),
        "{stdout}"
    );
    assert_eq!(file["declared_kw"], 200.0);
    assert_eq!(file["iterations"].as_array().unwrap().len(), 1);
    let tests = file["tests"].as_array().unwrap();
    assert_eq!(tests.len(), 9);
    for (t, c) in tests.iter().zip(TABLE_7_1) {
        assert_eq!(t["initial_speed_kmh"], c.initial_speed_kmh);
        assert_eq!(t["gradient_percent"], c.gradient_percent);
        let candidate = t["rated_candidate_kw"].as_f64().unwrap();
        assert!(candidate <= t["peak_raw_kw"].as_f64().unwrap());
        assert!(t["time_s"].as_f64().unwrap() > 0.0);
        assert!(t["max_cov"].as_f64().unwrap() > 0.0);
    }
    let page = std::fs::read_to_string(out.join("rated_power.html")).unwrap();
    assert_eq!(page.matches("<svg").count(), 18);
    assert!(page.contains("Test #9: system power from full accelerator"));
}

#[test]
fn bad_rated_power_settings_exit_2_naming_the_field() {
    let dir = scratch("rated-power-bad");
    for (section, want) in [
        (
            "max_speed_kmh = 50.0",
            "rated_power.max_speed_kmh = 50 must be in 61-200",
        ),
        (
            "soc_target = 0.7\nusable_soc = [0.15, 0.85]",
            "rated_power.soc_target = 0.7 must be above 90 % of the usable window",
        ),
        ("hold = 5", "unknown field `hold`"),
    ] {
        let config = dir.join("bad.toml");
        std::fs::write(
            &config,
            format!("rated_power_kw = 200\n[rated_power]\n{section}\n"),
        )
        .unwrap();
        let o = ptbd(&[
            "rated-power",
            "--config",
            config.to_str().unwrap(),
            "--declared-kw",
            "200",
            "--bed",
            "inproc",
        ]);
        assert_eq!(o.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(stderr.contains(want), "{stderr}");
    }
    let o = ptbd(&[
        "rated-power",
        "--config",
        &format!("{CONFIGS}/daemon/lockstep.toml"),
        "--declared-kw",
        "5",
        "--bed",
        "inproc",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--declared-kw: rated power 5 kW"));
}

#[test]
fn settings_that_make_no_test_fail_with_the_test_and_the_rule() {
    use ptbd::rated_power::RatedPowerError;
    use ptbd_core::controller::ControllerError;
    let config = RunConfig::parse(&shipped("daemon/conventional.toml"), "conventional").unwrap();
    let vehicle = GenericVehicle::from_rated_power_kw(200.0).unwrap();
    let mut link = InProcess::new(bed(&shipped("bed-sim/conventional.toml")));
    let signal = ptbd::stop::StopFlags::default();
    let test = |config: &RunConfig, link: &mut InProcess| {
        rated_power::run_test(config, vehicle, TABLE_7_1[3], link, &info(), &signal)
    };

    // Test 4 (30 km/h) without approach acceleration: the way to its speed takes forever.
    let mut stalled = config.clone();
    stalled.rated_power.approach_acceleration_mps2 = 0.0;
    let e = test(&stalled, &mut link).unwrap_err();
    assert!(
        matches!(e, RatedPowerError::Plan { number: 4, .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("must be finite"), "{e}");

    // A loop at 5 Hz: a step of 0.2 s, longer than the controller takes.
    let mut slow = config.clone();
    slow.control_loop.rate_hz = 5.0;
    let e = test(&slow, &mut link).unwrap_err();
    assert!(
        matches!(
            e,
            RatedPowerError::Controller {
                number: 4,
                source: ControllerError::Step { .. }
            }
        ),
        "{e:?}"
    );

    // A declared power the generic vehicle is not defined for.
    let e = rated_power::run_iteration(&config, 1.0, &mut link, &info(), &signal, |_, _| {})
        .unwrap_err();
    assert!(
        matches!(e, RatedPowerError::DeclaredPower(ref p) if p.0 == 1.0),
        "{e:?}"
    );
    assert!(
        e.to_string()
            .starts_with("declared rated power: rated power 1 kW is outside"),
        "{e}"
    );
}

//! A test's own failures ([`ptbd::procedure::run_test`]) as typed errors, on real beds: the
//! simulator in process, and a lock-step bed over real Zenoh that goes away. In each, the
//! failure comes before any cycle, so the test bed drives none; `test.json` is written anyway,
//! with the failure among its reasons.

use std::path::{Path, PathBuf};
use std::time::Duration;

use ptb_protocol::precondition::{BedConditions, PreconditionCommand};
use ptb_zenoh::loopback::Role;
use ptb_zenoh::ZenohConfig;
use ptbd::link::inproc::InProcess;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::link::BedLink;
use ptbd::procedure::{run_test, TestBed, TestBedError, TestError, TestOptions, TestResult};
use ptbd_config::run::RunConfig;
use ptbd_integration::{bed_config, CONVENTIONAL, HYBRID};
use ptbd_report::file::FileError;
use ptbd_report::summary::Summary;

/// A test's bed on `link` whose failures all come before the first cycle.
struct BeforeAnyCycle<L: BedLink>(L);

impl<L: BedLink> TestBed for BeforeAnyCycle<L> {
    fn precondition(
        &mut self,
        command: &PreconditionCommand,
    ) -> Result<BedConditions, TestBedError> {
        Ok(self.0.precondition(command)?)
    }

    fn run_cycle(&mut self, dir: &Path, _: Option<&str>) -> Result<Summary, TestBedError> {
        panic!(
            "a cycle into {} was driven after the test failed",
            dir.display()
        )
    }

    fn soak(&mut self, duration_s: f64) -> Result<bool, TestBedError> {
        self.precondition(&PreconditionCommand::Soak { duration_s })
            .map(|_| true)
    }
}

/// The shipped conventional test's configuration with `extra` appended.
fn config(extra: &str) -> RunConfig {
    let text = include_str!("../../configs/daemon/conventional.toml");
    RunConfig::parse(&format!("{text}\n{extra}"), "conventional.toml + test").unwrap()
}

fn out(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ptbd-procedure-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Runs `config`'s test on `bed` into `out`; the error and the `test.json` it left.
fn failed_test(
    config: &RunConfig,
    bed: &mut dyn TestBed,
    out: &Path,
    options: TestOptions,
) -> (TestError, TestResult) {
    let built = config.build().unwrap();
    let error = run_test(config, &built, bed, out, 7, options).expect_err("the test fails");
    let text = std::fs::read_to_string(out.join(ptbd::procedure::RESULT_FILE)).unwrap();
    (error, serde_json::from_str(&text).unwrap())
}

/// The failure is the result's last reason, and nothing was driven.
fn assert_failed_before_driving(error: &TestError, result: &TestResult) {
    assert!(result.cycles.is_empty(), "{:?}", result.cycles);
    assert!(!result.valid && !result.completed);
    assert!(
        result.invalid_reasons.contains(&error.to_string()),
        "{error} not among {:?}",
        result.invalid_reasons
    );
}

#[test]
fn balancing_the_soc_of_a_bed_without_storage_fails_with_no_storage_soc() {
    let bed = bed_sim::Bed::new(&bed_config(CONVENTIONAL)).unwrap();
    let mut bed = BeforeAnyCycle(InProcess::new(bed));
    let out = out("no-soc");
    let (error, result) = failed_test(
        &config(""),
        &mut bed,
        &out,
        TestOptions { balance_soc: true },
    );
    assert!(matches!(error, TestError::NoStorageSoc), "{error:?}");
    assert_eq!(
        error.to_string(),
        "--balance-soc: the bed reports no storage SOC"
    );
    assert_failed_before_driving(&error, &result);
    assert!(result.soc_attempts.is_empty());
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn a_cold_soak_the_bed_refuses_fails_the_sequence_with_the_beds_reason() {
    // The parallel hybrid's engine has no thermal state: it cannot soak.
    let bed = bed_sim::Bed::new(&bed_config(HYBRID)).unwrap();
    let mut bed = BeforeAnyCycle(InProcess::new(bed));
    let out = out("cold-soak");
    let (error, result) = failed_test(
        &config("[sequence]\ncold_soak_s = 3600.0\n"),
        &mut bed,
        &out,
        TestOptions::default(),
    );
    let TestError::ColdSoak(TestBedError::Link(refused)) = &error else {
        panic!("not a refused cold soak: {error:?}");
    };
    assert_eq!(error.to_string(), format!("cold soak: {refused}"));
    assert!(refused.to_string().contains("thermal state"), "{refused}");
    assert_failed_before_driving(&error, &result);
    // The sequence says the cold cycle never came.
    let sequence = result.sequence.expect("a sequence result");
    assert_eq!(sequence.cold_soak_s, 3600.0);
    assert_eq!(sequence.cold_system_work_kwh, None);
    assert!(!sequence.cold_start.passed);
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn a_bed_gone_before_the_status_request_fails_the_sequence_with_status() {
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let bed = bed_sim_node::spawn::lockstep(
        &bed_config(HYBRID),
        &ZenohConfig::connecting(vec![endpoint]),
        "gone",
    )
    .unwrap();
    let link = ZenohLockstep::connect(&daemon, "gone", Duration::from_secs(2)).unwrap();
    drop(bed);
    let mut bed = BeforeAnyCycle(link);
    let out = out("gone");
    let (error, result) = failed_test(
        &config("[sequence]\n"),
        &mut bed,
        &out,
        TestOptions::default(),
    );
    let TestError::Status(TestBedError::Link(lost)) = &error else {
        panic!("not a status request without an answer: {error:?}");
    };
    assert_eq!(
        error.to_string(),
        format!("the bed does not answer a status request: {lost}")
    );
    assert_failed_before_driving(&error, &result);
    // The pre-test check of the bed failed on the same answer.
    let check = result.pretest.iter().find(|c| c.name == "bed").unwrap();
    assert!(!check.passed);
    assert_eq!(check.reason, format!("no answer: {lost}"));
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn an_output_directory_that_cannot_be_made_fails_naming_it() {
    let plain = out("plain-file");
    std::fs::write(&plain, "not a directory").unwrap();
    let under = plain.join("test");
    let bed = bed_sim::Bed::new(&bed_config(CONVENTIONAL)).unwrap();
    let mut bed = BeforeAnyCycle(InProcess::new(bed));
    let config = config("");
    let built = config.build().unwrap();
    let error = run_test(&config, &built, &mut bed, &under, 7, TestOptions::default())
        .expect_err("no directory under a regular file");
    assert!(
        matches!(&error, TestError::File(FileError::CreateDir { path, .. }) if *path == under),
        "{error:?}"
    );
    assert!(error
        .to_string()
        .starts_with(&format!("cannot create {}: ", under.display())));
    let _ = std::fs::remove_file(plain);
}

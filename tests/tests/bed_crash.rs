//! The crash fault (issue #14) with a real `bed-sim` process: it exits at the fault's bed time
//! without a goodbye (`_exit`, exit code 3: no token undeclared, no session closed) and, with
//! `restart_after_s`, starts its successor. Lock-step: the daemon loses the bed at the step of
//! the crash; the successor serves the next run to its end. Real time: the bed's token
//! disappears and the daemon's controlled stop follows.

use ptb_zenoh::loopback::Role;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ptb_protocol::keys;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::link::LinkError;
use ptbd::runner::RunError;
use ptbd_integration::runs::{realtime_run, virtual_run};
use ptbd_integration::{bed_config, controller, cwtvc, rated_power_kw, CONVENTIONAL};
use ptbd_report::summary::Summary;
use zenoh::Session;

/// The `bed-sim` binary beside this test's (`cargo test --workspace` builds it).
fn bed_sim_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().unwrap().parent().unwrap().join("bed-sim");
    assert!(
        path.exists(),
        "{} is missing: run the tests with `cargo test --workspace` (or `cargo build -p bed-sim-node`)",
        path.display()
    );
    path
}

/// A scratch directory of this test.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ptbd-crash-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A bed-sim process in a process group of its own (its successor joins it), its log in
/// `dir/bed.log`; the group is ended with SIGTERM when this is dropped.
struct Bed {
    child: Child,
    log: PathBuf,
}

impl Bed {
    fn start(
        dir: &std::path::Path,
        bed_id: &str,
        endpoint: &str,
        faults: &str,
        extra: &[&str],
    ) -> Bed {
        let config = dir.join("bed.toml");
        std::fs::write(&config, format!("{CONVENTIONAL}\n{faults}")).unwrap();
        let log = dir.join("bed.log");
        let child = Command::new(bed_sim_binary())
            .args(["--config", config.to_str().unwrap()])
            .args(["--bed-id", bed_id, "--connect", endpoint])
            .args(extra)
            .env("RUST_LOG", "info,zenoh=warn")
            .stderr(Stdio::from(std::fs::File::create(&log).unwrap()))
            .process_group(0)
            .spawn()
            .unwrap();
        Bed { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits up to `timeout` for the log to contain `text`.
    fn wait_for_log(&self, text: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            let log = self.log();
            if log.contains(text) {
                return log;
            }
            assert!(
                t0.elapsed() < timeout,
                "`{text}` not in the bed's log:\n{log}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Bed {
    fn drop(&mut self) {
        // SAFETY: a signal to the process group this test created (its pid is the group's id).
        unsafe { libc::kill(-(self.child.id() as i32), libc::SIGTERM) };
        let _ = self.child.wait();
    }
}

/// The C-WTVC's first 12 s at 100 Hz in lock-step against bed `bed_id`.
fn lockstep_run(daemon: &Session, bed_id: &str) -> Result<Summary, RunError> {
    let rated = rated_power_kw(&bed_config(CONVENTIONAL));
    let mut controller = controller(cwtvc(rated, Some(12.0)), rated, 0.01);
    let mut link = ZenohLockstep::connect(daemon, bed_id, Duration::from_secs(5)).unwrap();
    virtual_run(&mut controller, &mut link, "lockstep", bed_id)
}

#[test]
fn a_crashed_lockstep_bed_is_lost_at_its_step_and_its_successor_serves_the_next_run() {
    let dir = scratch("lockstep");
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let mut bed = Bed::start(
        &dir,
        "crash",
        &endpoint,
        "[faults]\n[[faults.inject]]\nfault = \"crash\"\nat_s = 8.005\nrestart_after_s = 0.5\n",
        &[],
    );
    match lockstep_run(&daemon, "crash") {
        // The process ends before the first step that begins at or after 8.005 s: step 801
        // (8.01-8.02 s). Its successor, up 0.5 s later, refuses the daemon's resends of step
        // 801 (a run it did not begin), so the daemon's timeout ends the run.
        Err(RunError {
            error: LinkError::Timeout { step, .. },
            summary: Some(summary),
        }) => {
            assert_eq!(step, 801);
            assert_eq!(summary.steps, 801);
            assert!(!summary.valid && !summary.completed);
        }
        other => panic!(
            "the bed lost at step 800 expected: {:?}",
            other.map(|s| s.to_string())
        ),
    }
    let status = bed.child.wait().unwrap();
    assert_eq!(status.code(), Some(3), "exit code of a crash");
    let log = bed.log();
    assert!(
        log.contains(r#"fault configured: {"fault":"crash","restart_after_s":0.5,"at_s":8.005}"#),
        "{log}"
    );
    assert!(
        log.contains("crash fault: exiting without a goodbye, restart in 0.5 s"),
        "{log}"
    );
    // No goodbye: the process printed no statistics of its own.
    assert!(!log.contains("bed-sim: 1 runs"), "{log}");
    // The successor: back on the bed's token, without the crash fault.
    bed.wait_for_log("restarting after a crash in 0.5 s", Duration::from_secs(5));
    ptb_zenoh::liveliness::wait_for(
        &daemon,
        &keys::bed_liveliness("crash"),
        Duration::from_secs(10),
    )
    .unwrap();
    let second = lockstep_run(&daemon, "crash").expect("the successor serves a whole run");
    assert!(second.fault.is_none() && second.completed, "{second}");
    assert_eq!(second.steps, 1200);
}

#[test]
fn a_crashed_realtime_bed_is_a_lost_token_and_a_controlled_stop() {
    let dir = scratch("realtime");
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    // Bed time counts from the bed's start in real time: the crash 4 s after it, no restart.
    let bed = Bed::start(
        &dir,
        "rtcrash",
        &endpoint,
        "[faults]\n[[faults.inject]]\nfault = \"crash\"\nat_s = 4\n",
        &["--clock", "realtime", "--setpoint-timeout-s", "0.5"],
    );
    ptb_zenoh::liveliness::wait_for(
        &daemon,
        &keys::bed_liveliness("rtcrash"),
        Duration::from_secs(10),
    )
    .unwrap();
    let controller = controller(cwtvc(200.0, None), 200.0, 0.001);
    let summary = realtime_run(controller, &daemon, "rtcrash", 20.0);
    let w = summary.fault.as_ref().expect("a stop");
    // The kernel closes the dead process's socket: Zenoh sees the session go and with it the
    // token, usually before the echo lag (200 set-points) or the age limit (500 ms) sees the
    // measurements stop.
    assert!(
        ["bed_token_lost", "limit_echo_lag", "stale_measurement"].contains(&w.code.as_str()),
        "{w:?}"
    );
    assert!(w.time_s < 4.0, "before the bed's 4 s: {w:?}");
    assert!(!summary.valid && !summary.completed);
    let log = bed.wait_for_log(
        "crash fault: exiting without a goodbye",
        Duration::from_secs(5),
    );
    assert!(!log.contains("real-time loop stopped"), "no goodbye: {log}");
}

#[test]
fn an_invalid_fault_is_exit_code_2_naming_the_field() {
    let dir = scratch("invalid");
    let config = dir.join("bed.toml");
    std::fs::write(
        &config,
        format!("{CONVENTIONAL}\n[faults]\n[[faults.inject]]\nfault = \"loss\"\nfraction = 1.5\n"),
    )
    .unwrap();
    let o = Command::new(bed_sim_binary())
        .args(["--config", config.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("bed.toml: faults.inject[0].fraction must be within [0, 1], got 1.5"),
        "{stderr}"
    );
}

/// Issue 21: a `bed-sim` process answers the run-time fault key only when started with
/// `--allow-faults` (without it no one on the network can ask for a crash); with it, a query
/// over [`ptb_protocol::MAX_BED_QUERY_BYTES`] is refused without being read, and the faults it
/// holds are bounded.
#[test]
fn the_fault_key_is_answered_only_with_allow_faults_and_within_bounds() {
    let dir = scratch("allow-faults");
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let key = bed_sim_node::faults::fault_key("af");
    let crash = r#"{"fault": "crash"}"#;
    let ask = |payload: &str, timeout_s: u64| {
        ptb_zenoh::query::ask(&daemon, &key, payload, Duration::from_secs(timeout_s)).unwrap()
    };
    let bed = Bed::start(&dir, "af", &endpoint, "", &[]);
    ptb_zenoh::liveliness::wait_for(
        &daemon,
        &keys::bed_liveliness("af"),
        Duration::from_secs(20),
    )
    .unwrap();
    assert_eq!(ask(crash, 2), None, "no fault key without --allow-faults");
    drop(bed);
    let dir = scratch("allow-faults-on");
    let _bed = Bed::start(&dir, "af", &endpoint, "", &["--allow-faults"]);
    let deadline = Instant::now() + Duration::from_secs(20);
    let reply = loop {
        if let Some(reply) = ask(r#"{"fault": "loss", "fraction": 0.0}"#, 1) {
            break reply;
        }
        assert!(Instant::now() < deadline, "the fault key never answered");
    };
    let v: serde_json::Value = serde_json::from_str(&reply).unwrap();
    assert_eq!(v["ok"], true, "{v}");
    let big = format!(r#"{{"fault": "loss", "note": "{}"}}"#, "x".repeat(5000));
    let v: serde_json::Value = serde_json::from_str(&ask(&big, 2).unwrap()).unwrap();
    assert_eq!(
        v["error"],
        format!(
            "fault: a query payload of {} bytes is refused: at most 4096 bytes",
            big.len()
        )
    );
    for _ in 1..bed_sim::fault::MAX_FAULTS {
        let v: serde_json::Value =
            serde_json::from_str(&ask(r#"{"fault": "loss", "fraction": 0.0}"#, 2).unwrap())
                .unwrap();
        assert_eq!(v["ok"], true, "{v}");
    }
    let v: serde_json::Value = serde_json::from_str(&ask(crash, 2).unwrap()).unwrap();
    assert_eq!(
        v["error"],
        "fault: 16 faults are held already (configured and added): no more"
    );
}

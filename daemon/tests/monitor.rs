//! `ptbd monitor` as a person sees it: a real terminal (tmux) showing a real `ptbd serve` and
//! `bed-sim` (processes, Zenoh on loopback) through a lock-step run; the screen is read with
//! `tmux capture-pane`. Needs tmux (installed by .ci/run).

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{
    arm_and_start, bed_sim_binary, ctl, eighty_second_test, listening, scratch, serve_command, Proc,
};

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");

/// A tmux session of its own, killed when dropped.
struct Tmux(String);

impl Tmux {
    fn new(name: &str, command: &str) -> Self {
        let o = Command::new("tmux")
            .args([
                "new-session",
                "-d",
                "-s",
                name,
                "-x",
                "110",
                "-y",
                "32",
                command,
            ])
            .output()
            .unwrap_or_else(|e| panic!("cannot run tmux ({e}): this test needs tmux"));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        Self(name.to_owned())
    }

    fn screen(&self) -> String {
        let o = Command::new("tmux")
            .args(["capture-pane", "-p", "-t", &self.0])
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    /// The screen once it contains every one of `texts` (at most `timeout`).
    fn wait_for(&self, texts: &[&str], timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let screen = self.screen();
            if texts.iter().all(|t| screen.contains(t)) {
                return screen;
            }
            assert!(
                Instant::now() < deadline,
                "{texts:?} not on the screen:\n{screen}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn keys(&self, keys: &str) {
        Command::new("tmux")
            .args(["send-keys", "-t", &self.0, keys])
            .status()
            .unwrap();
    }

    fn alive(&self) -> bool {
        Command::new("tmux")
            .args(["has-session", "-t", &self.0])
            .stderr(Stdio::null())
            .status()
            .unwrap()
            .success()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["kill-session", "-t", &self.0])
            .stderr(Stdio::null())
            .status();
    }
}

/// A service for `bed` listening on a port the OS chose; with the endpoint it listens on.
fn serve(dir: &Path, bed: &str) -> (Proc, String) {
    let config = dir.join(format!("serve-{bed}.toml"));
    std::fs::write(
        &config,
        format!(
            "[bed]\nid = {bed:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\n[run]\nclock = \"lockstep\"\n\
             data_dir = \"data-{bed}\"\ntests_dir = \".\"\nstate_rate_hz = 20\n\
             # A warning level the run crosses (the hybrid's shaft torque), far below its alarm.\n\
             [limits]\nmeasured_torque_nm = {{ warning = 1000.0, alarm = 30000.0, persistence_ms = 20.0 }}\n"
        ),
    )
    .unwrap();
    listening(serve_command(&config))
}

#[test]
fn the_monitor_shows_a_served_bed_and_its_run_in_a_real_terminal() {
    let dir = scratch("monitor-tmux");
    let (_service, a) = serve(&dir, "mon1");
    let _bed = Proc(
        Command::new(bed_sim_binary())
            .args([
                "--config",
                &format!("{CONFIGS}/bed-sim/parallel-hybrid.toml"),
            ])
            .args(["--bed-id", "mon1", "--connect", &a])
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // The monitor connects to the daemon peer to peer: the daemon's view carries the bed's
    // measurement and SOC (the bed's own streams would need the router, which routes; peers do
    // not; through a router, daemon/tests/access.rs). Zenoh logs at debug level, all of it to the log
    // file, none on the screen the monitor draws (stderr is the terminal).
    let log = dir.join("monitor.log");
    let monitor = format!(
        "RUST_LOG=debug {} monitor --connect {a} --bed mon1 --log-file {}",
        env!("CARGO_BIN_EXE_ptbd"),
        log.display()
    );
    let tmux = Tmux::new(&format!("ptbd-monitor-{}", std::process::id()), &monitor);
    let idle = tmux.wait_for(&["mon1", "IDLE", "daemon alive"], Duration::from_secs(30));
    assert!(idle.contains("ptbd monitor: beds"), "{idle}");

    let test = eighty_second_test(&dir);
    assert!(ctl(&a, "mon1", &["load", test.to_str().unwrap()]).contains("LOADED"));
    arm_and_start(&a, "mon1");
    let running = tmux.wait_for(
        &["RUNNING", "N·m at", "accelerator", "storage SOC  "],
        Duration::from_secs(60),
    );
    assert!(!running.contains("- no measurement"), "{running}");
    let done = tmux.wait_for(&["FINISHED", " of     80 s"], Duration::from_secs(120));
    // The numbers of the run, from the daemon's view and the status.
    for text in [
        "run 1",
        "run at 200 kW",
        "system work",
        "of ref",
        "N·m at",
        "pedals      - nothing commanded (no run going on)",
        "speed, km/h, last 60 s",
        "alarms, faults and warnings",
        "warning ",
        "limit measured_torque_nm",
    ] {
        assert!(done.contains(text), "`{text}` not on\n{done}");
    }
    // The warning the screen shows is the service's status.
    let status: serde_json::Value = serde_json::from_str(&ctl(&a, "mon1", &["status"])).unwrap();
    let warnings = status["warnings"].as_array().unwrap();
    assert!(
        warnings.iter().any(|w| w["code"] == "limit_measured_torque"
            && w["message"]
                .as_str()
                .unwrap()
                .contains("limit measured_torque_nm")),
        "{status}"
    );
    // No log line on the screen, at any time it was looked at; Zenoh's lines in the file.
    for screen in [&idle, &running, &done] {
        for text in ["DEBUG", "INFO", "WARN", "zenoh::", "zenoh_"] {
            assert!(
                !screen.contains(text),
                "log text `{text}` on the screen:\n{screen}"
            );
        }
    }
    let logged = std::fs::read_to_string(&log).unwrap();
    assert!(
        logged.contains("DEBUG") && logged.contains("zenoh"),
        "{logged}"
    );
    // Quit with q: the terminal is restored and the process ends.
    tmux.keys("q");
    let deadline = Instant::now() + Duration::from_secs(10);
    while tmux.alive() {
        assert!(
            Instant::now() < deadline,
            "q did not quit:\n{}",
            tmux.screen()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

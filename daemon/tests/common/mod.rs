//! Helpers shared by the CLI-level tests: the `ptbd` binary, scratch directories, and short
//! in-process runs of the parallel hybrid.

// Each test binary uses a subset of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs `ptbd` with `args` (whatever its exit status).
pub fn ptbd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(args)
        .output()
        .unwrap()
}

/// The `bed-sim` binary, built beside `ptbd` by `cargo test --workspace`.
pub fn bed_sim_binary() -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_ptbd")).with_file_name("bed-sim");
    assert!(
        path.exists(),
        "{} is missing: run the tests with `cargo test --workspace` (or `cargo build -p bed-sim-node`)",
        path.display()
    );
    path
}

/// Runs `ptbd` with `args` and asserts it succeeded.
pub fn ptbd_ok(args: &[&str]) -> Output {
    let o = ptbd(args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// `ptbd report` of `dir/recording.mcap` into `dir`, asserted to succeed.
pub fn report(dir: &Path) -> Output {
    report_to(&dir.join("recording.mcap"), dir)
}

/// `ptbd report` of `recording` into `out`, asserted to succeed.
pub fn report_to(recording: &Path, out: &Path) -> Output {
    ptbd_ok(&[
        "report",
        recording.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
}

/// `ptbd recover` of `damaged` into `fixed`, asserted to succeed: the parts it skipped (its
/// stderr lines `skipped …`) and its stdout.
pub fn recover(damaged: &Path, fixed: &Path) -> (Vec<String>, String) {
    let o = ptbd_ok(&[
        "recover",
        damaged.to_str().unwrap(),
        "--out",
        fixed.to_str().unwrap(),
    ]);
    let skipped = String::from_utf8_lossy(&o.stderr)
        .lines()
        .filter(|l| l.starts_with("skipped "))
        .map(str::to_owned)
        .collect();
    (skipped, String::from_utf8_lossy(&o.stdout).into_owned())
}

/// An empty scratch directory named after the test and the process.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ptbd-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Runs the parallel hybrid in process on `schedule_csv` (columns time_s, speed_kmh,
/// gradient_percent) with the driver `driver` (`look-ahead` or `pid`), output in `out`;
/// returns the recording.
pub fn hybrid_run(out: &Path, schedule_csv: &str, driver: &str) -> PathBuf {
    let configs = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");
    std::fs::create_dir_all(out).unwrap();
    let schedule = out.join("schedule.csv");
    std::fs::write(&schedule, schedule_csv).unwrap();
    let text = std::fs::read_to_string(format!("{configs}/daemon/lockstep.toml")).unwrap();
    let mut config: toml::Table = text.parse().unwrap();
    config["schedule"] = schedule.to_str().unwrap().into();
    config["bed"]["sim_config"] = format!("{configs}/bed-sim/parallel-hybrid.toml").into();
    // The driver's default settings.
    config["driver"] = toml::toml! { kind = driver }.into();
    let config_path = out.join("run.toml");
    std::fs::write(&config_path, toml::to_string(&config).unwrap()).unwrap();
    run_inproc_config(&config_path, out)
}

/// `ptbd run --bed inproc` of the configuration file `config` into `out`; the recording.
pub fn run_inproc_config(config: &Path, out: &Path) -> PathBuf {
    ptbd_ok(&[
        "run",
        "--config",
        config.to_str().unwrap(),
        "--bed",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]);
    out.join("recording.mcap")
}

/// A child process killed when dropped (a failing test leaves nothing running).
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    /// Sends `signal` to the process.
    pub fn signal(&self, signal: libc::c_int) {
        // SAFETY: signalling our own child process.
        unsafe { libc::kill(self.0.id() as libc::pid_t, signal) };
    }

    /// Waits for the process to exit (at most `timeout`).
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.0.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "the process did not exit");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// `ptbd serve --config <config>` as a child process, its log discarded.
pub fn spawn_serve(config: &Path) -> Proc {
    Proc(
        Command::new(env!("CARGO_BIN_EXE_ptbd"))
            .args(["serve", "--config", config.to_str().unwrap()])
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

/// `ptbd --log-format json serve --config <config>`, for [`listening`].
pub fn serve_command(config: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_ptbd"));
    command
        .args(["--log-format", "json", "serve", "--config"])
        .arg(config);
    command
}

/// Spawns `command`, a process that listens on a port the operating system chose (its
/// `[zenoh] listen` or `--listen` says `tcp/127.0.0.1:0`) and names the endpoint on a line of
/// its stderr (`ptbd serve`'s JSON `serving` line, bed-sim's "listening on"); returns it with
/// that endpoint (20 s at most). The rest of its stderr is discarded.
pub fn listening(mut command: Command) -> (Proc, String) {
    let mut child = command.stderr(Stdio::piped()).spawn().unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufRead::lines(std::io::BufReader::new(stderr)).map_while(Result::ok) {
            if let Some(port) = loopback_port(&line) {
                let _ = tx.send(format!("tcp/127.0.0.1:{port}"));
            }
        }
    });
    let process = Proc(child);
    let endpoint = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("no line naming the endpoint the process listens on within 20 s");
    (process, endpoint)
}

/// The first port other than 0 of a `tcp/127.0.0.1:<port>` on a line that reports where a
/// process listens (the configured `:0` may come first).
pub fn loopback_port(line: &str) -> Option<u16> {
    if !line.contains("listening") {
        return None;
    }
    line.split("tcp/127.0.0.1:").skip(1).find_map(|rest| {
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        digits.parse().ok().filter(|&p: &u16| p != 0)
    })
}

/// Waits (`timeout` at most) until `session` sees no liveliness token `key`; panics naming it.
pub fn wait_for_token_gone(session: &zenoh::Session, key: &str, timeout: Duration) {
    use zenoh::Wait;
    let deadline = Instant::now() + timeout;
    // A token alive replies; the query ends without a reply once none is.
    let alive = || session.liveliness().get(key).wait().unwrap().recv().is_ok();
    while alive() {
        assert!(
            Instant::now() < deadline,
            "the token `{key}` still alive after {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `ptbd ctl --connect <endpoint> --bed <bed> <args>`, its stdout.
pub fn ctl(endpoint: &str, bed: &str, args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(["ctl", "--connect", endpoint, "--bed", bed])
        .args(args)
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// An 80 s test (a ramp to 60 km/h and back, 200 kW, not for certification) written into
/// `dir`; its file.
pub fn eighty_second_test(dir: &Path) -> PathBuf {
    let schedule = dir.join("run.csv");
    std::fs::write(
        &schedule,
        "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,60,2\n55,60,0\n75,0,-1\n80,0,0\n",
    )
    .unwrap();
    let test = dir.join("run.toml");
    std::fs::write(
        &test,
        format!(
            "rated_power_kw = 200\nschedule = {:?}\ncertification = false\n",
            schedule.to_str().unwrap()
        ),
    )
    .unwrap();
    test
}

/// Arms the loaded test of `bed` (retried until the bed answers, at most 30 s) and starts it.
pub fn arm_and_start(endpoint: &str, bed: &str) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !ctl(endpoint, bed, &["arm"]).contains("ARMED") {
        assert!(Instant::now() < deadline, "never armed");
        std::thread::sleep(Duration::from_millis(300));
    }
    assert!(ctl(endpoint, bed, &["start"]).contains("RUNNING"));
}

/// `ptbd web` on a port of the OS's choosing; its URL from the line it prints.
pub fn web(endpoint: &str) -> (Proc, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(["web", "--connect", endpoint, "--listen", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no URL in `{line}`"))
        .to_owned();
    (Proc(child), url)
}

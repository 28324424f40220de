//! `ptbd serve` as a real process, commanded with `ptbd ctl` (real processes) and raw queries,
//! against `bed-sim` as a real process, over Zenoh on loopback: two lock-step runs in one
//! service, identical to `ptbd run`; the refusals; SIGTERM during a run; a killed bed in real
//! time; oversized queries during a real-time run and the files `load` may read (issue 21).
//! Every JSON reply is validated against the schemas in docs/schemas/.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{bed_sim_binary, json, listening, ptbd, scratch, serve_command, Proc};
use ptb_protocol::{DaemonState, RunPhase};
use ptb_zenoh::ZenohConfig;
use ptbd_record::reader;
use serde_json::Value;

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");

/// 80 s: launch, accelerate through the gears to 60 km/h uphill, cruise, brake to a stop.
const SCHEDULE: &str =
    "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,60,2\n55,60,0\n75,0,-1\n80,0,0\n";

/// A service for bed `bed` with `clock`, its data in `dir/data`, listening on a port the OS
/// chose; with the endpoint it listens on.
fn serve(dir: &Path, bed: &str, clock: &str) -> (Proc, String) {
    serve_with(dir, bed, clock, "")
}

/// [`serve`], with `extra` TOML at the end of its configuration.
fn serve_with(dir: &Path, bed: &str, clock: &str, extra: &str) -> (Proc, String) {
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "[bed]\nid = {bed:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\n[run]\nclock = {clock:?}\n\
             data_dir = \"data\"\ntests_dir = \".\"\nstate_rate_hz = 20\n\
             # A stall of this VM (60-90 ms seen) must not fault a run; a killed bed must.\n\
             [realtime]\nmax_measurement_age_ms = 500\n{extra}"
        ),
    )
    .unwrap();
    listening(serve_command(&config))
}

/// A bed-sim process for `bed`, connecting to `endpoint`.
fn bed_sim(bed: &str, endpoint: &str, extra: &[&str]) -> Proc {
    bed_sim_of("parallel-hybrid.toml", bed, endpoint, extra)
}

/// A bed-sim process of the shipped bed configuration `config`, connecting to `endpoint`.
fn bed_sim_of(config: &str, bed: &str, endpoint: &str, extra: &[&str]) -> Proc {
    // The bed also connects to a watcher of the test's own, which sees its token (peers do
    // not route another peer's tokens on), and is returned once it does.
    let (watcher, watch) = ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).unwrap();
    let process = Proc(
        Command::new(bed_sim_binary())
            .args(["--config", &format!("{CONFIGS}/bed-sim/{config}")])
            .args(["--bed-id", bed, "--connect", endpoint, "--connect", &watch])
            .args(extra)
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let key = ptb_protocol::keys::bed_liveliness(bed);
    ptb_zenoh::liveliness::wait_for(&watcher, &key, Duration::from_secs(20))
        .unwrap_or_else(|e| panic!("bed-sim never came up: {e}"));
    process
}

/// `ptbd ctl` for `bed` at `endpoint`.
fn ctl(bed: &str, endpoint: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(["ctl", "--connect", endpoint, "--bed", bed])
        .args(args)
        .output()
        .unwrap()
}

/// The JSON a `ctl` command printed, checked against `schema` (a file in docs/schemas/).
fn reply(o: &Output, schema: &str) -> Value {
    let v: Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stdout)));
    valid(&v, schema);
    v
}

/// Asserts `value` satisfies `docs/schemas/<schema>`.
fn valid(value: &Value, schema: &str) {
    let path = format!("{}/../docs/schemas/{schema}", env!("CARGO_MANIFEST_DIR"));
    let schema: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let errors: Vec<String> = validator
        .iter_errors(value)
        .map(|e| e.to_string())
        .collect();
    assert!(errors.is_empty(), "{value} against {path}: {errors:?}");
}

/// Polls `ctl status` until `state` (at most `timeout`); returns the status.
fn wait_for(bed: &str, endpoint: &str, state: &str, timeout: Duration) -> Value {
    let deadline = Instant::now() + timeout;
    loop {
        let o = ctl(bed, endpoint, &["status"]);
        if o.status.success() {
            let s = reply(&o, "status-reply.schema.json");
            if s["state"] == state {
                return s;
            }
        }
        assert!(Instant::now() < deadline, "not {state} within {timeout:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Polls `ctl status` until the run of `bed` is RUNNING at test time `time_s` or later (60 s at
/// most); returns the status.
fn wait_for_test_time(bed: &str, endpoint: &str, time_s: f64) -> Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let o = ctl(bed, endpoint, &["status"]);
        if o.status.success() {
            let s = reply(&o, "status-reply.schema.json");
            if s["state"] == "RUNNING" && s["test_time_s"].as_f64().is_some_and(|t| t >= time_s) {
                return s;
            }
        }
        assert!(
            Instant::now() < deadline,
            "bed `{bed}` not RUNNING at {time_s} s of test time within 60 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A test configuration of `schedule` (a CSV written beside it), not for certification.
fn test_config(dir: &Path, name: &str, schedule: &str, rate_hz: f64) -> PathBuf {
    let csv = dir.join(format!("{name}.csv"));
    std::fs::write(&csv, schedule).unwrap();
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(
        &path,
        format!(
            "rated_power_kw = 200\nschedule = {:?}\ncertification = false\n[loop]\nrate_hz = {rate_hz}\n\
             [bed]\nid = \"ignored\"\nsim_config = \"{CONFIGS}/bed-sim/parallel-hybrid.toml\"\n\
             # A short schedule is far from charge-neutral; not what these tests check.\n\
             [charge_balance]\nmax_energy_ratio = 0.5\n",
            csv.to_str().unwrap()
        ),
    )
    .unwrap();
    path
}

/// The service's transitions recorded in a run's recording, as `(from, to, cause)`.
fn transitions(run_dir: &Path) -> Vec<(String, String, String)> {
    let rec = reader::read(&std::fs::read(run_dir.join("recording.mcap")).unwrap()).unwrap();
    rec.transitions
        .into_iter()
        .map(|t| (t.from, t.to, t.cause))
        .collect()
}

fn owned(t: [&str; 3]) -> (String, String, String) {
    (t[0].to_owned(), t[1].to_owned(), t[2].to_owned())
}

fn ok(o: &Output) -> Value {
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v = reply(o, "control-reply.schema.json");
    assert_eq!(v["ok"], true, "{v}");
    v
}

fn refused(o: &Output, words: &str) -> Value {
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let v = reply(o, "control-reply.schema.json");
    assert_eq!(v["ok"], false);
    let error = v["error"].as_str().unwrap();
    assert!(error.contains(words), "`{error}` should contain `{words}`");
    v
}

/// The numbers of a summary that a run determines (not the machine's).
fn numbers(summary: &Value) -> Vec<(String, Value)> {
    [
        "steps",
        "duration_s",
        "system_work_kwh",
        "wheel_hub_positive_work_kwh",
        "wheel_hub_negative_work_kwh",
        "work_ratio",
        "speed_r2",
        "max_speed_deviation_kmh",
        "tolerance_violations",
        "storage_soc_end",
        "storage_energy_change_kwh",
        "pedal_activity",
    ]
    .iter()
    .map(|k| (k.to_string(), summary[*k].clone()))
    .collect()
}

/// `load`, `arm`, `start` and `wait` of the test file `test`; the run's result.
fn load_arm_start_wait(bed: &str, endpoint: &str, test: &Path) -> Value {
    ok(&ctl(bed, endpoint, &["load", test.to_str().unwrap()]));
    ok(&ctl(bed, endpoint, &["arm"]));
    ok(&ctl(bed, endpoint, &["start"]));
    let o = ctl(bed, endpoint, &["wait", "--timeout-s", "120"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// `tools/foxglove-check/<script>` run by Node with `args`.
fn foxglove_tool(script: &str, args: &[&str]) -> Command {
    let tool = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/foxglove-check");
    assert!(
        tool.join("node_modules/ws").is_dir() && tool.join("node_modules/@mcap/core").is_dir(),
        "run `npm ci --prefix tools/foxglove-check` (as .ci/run does)"
    );
    let mut c = Command::new("node");
    c.arg(tool.join(script)).args(args);
    c
}

#[test]
fn a_foxglove_client_decodes_every_message_of_a_lockstep_run_live() {
    let dir = scratch("serve-foxglove");
    let bed = "sv4";
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let (_service, endpoint) = serve_with(
        &dir,
        bed,
        "lockstep",
        &format!("[foxglove]\nlisten = \"127.0.0.1:{port}\"\n"),
    );
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim(bed, &endpoint, &[]);
    // Foxglove's protocol over a real WebSocket: subscribed to every channel before the run.
    let mut client = foxglove_tool("live.mjs", &[&format!("ws://127.0.0.1:{port}")])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node");
    let mut out = std::io::BufReader::new(client.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    assert_eq!(line.trim(), r#"{"subscribed":12}"#, "{line}");
    let test = test_config(&dir, "short", SCHEDULE, 100.0);
    let result = load_arm_start_wait(bed, &endpoint, &test);
    assert_eq!(result["valid"], true, "{result}");
    let run_id: u64 = result["run_id"].as_str().unwrap().parse().unwrap();
    // The idle states after the run, then the client's account.
    wait_for(bed, &endpoint, "FINISHED", Duration::from_secs(5));
    std::thread::sleep(Duration::from_secs(1));
    drop(client.stdin.take());
    let status = client.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut client.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{stderr}");
    line.clear();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    let live: Value = serde_json::from_str(&line).unwrap();
    let counts: Vec<String> = live
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, v)| format!("{t}: {}", v["count"]))
        .collect();
    println!("received live: {}", counts.join(", "));

    // The same run as Foxglove decodes it from the recording.
    let run_dir = PathBuf::from(result["directory"].as_str().unwrap());
    let o = foxglove_tool(
        "check.mjs",
        &[run_dir.join("recording.mcap").to_str().unwrap()],
    )
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let recorded: Value = serde_json::from_slice(&o.stdout).unwrap();
    let topic = |name: &str| format!("ptb/v1/{bed}/{name}");
    let topics: Vec<&String> = live.as_object().unwrap().keys().collect();
    let mut expected: Vec<String> = [
        "daemon/step",
        "daemon/timing",
        "daemon/event",
        "daemon/warning",
        "daemon/transition",
        "dyno/setpoint",
        "dyno/measurement",
        "driver/pedals",
        "powertrain/telemetry",
        "daemon/state",
        "daemon/view",
        "daemon/loop",
    ]
    .iter()
    .map(|t| topic(t))
    .collect();
    expected.sort();
    assert_eq!(topics, expected.iter().collect::<Vec<_>>());
    // Every recorded topic is live with the recording's schema and encodings.
    for (name, r) in recorded.as_object().unwrap() {
        for field in ["schema", "schema_encoding", "encoding"] {
            assert_eq!(live[name][field], r[field], "{name} {field}");
        }
    }
    // Every step and every telemetry message, each the recording's (decoded alike).
    for name in ["daemon/step", "powertrain/telemetry"] {
        let (l, r) = (&live[topic(name)], &recorded[topic(name)]);
        assert_eq!(l["count"], r["count"], "{name}");
        assert_eq!(l["first"], r["first"], "{name}");
        assert_eq!(l["last"], r["last"], "{name}");
    }
    let steps = &live[topic("daemon/step")];
    assert_eq!(steps["count"], 8000);
    assert_eq!(steps["last"]["step"], 7999);
    // The transitions, from `load` on (the recording has those of the run).
    let t = &live[topic("daemon/transition")];
    assert_eq!(t["count"], 4);
    assert_eq!(
        (&t["first"]["from"], &t["first"]["to"], &t["first"]["cause"]),
        (&"IDLE".into(), &"LOADED".into(), &"load".into())
    );
    assert_eq!(t["last"], recorded[topic("daemon/transition")]["last"]);
    assert_eq!(t["last"]["to"], "FINISHED");
    assert_eq!(t["last"]["run_id"], run_id);
    // Every control step's set-point, pedals and measurement (and the arm's probe; a step
    // resent after 100 ms counts twice), the last of them the last step's.
    let last_step = &steps["last"];
    for name in ["dyno/setpoint", "driver/pedals", "dyno/measurement"] {
        let n = live[topic(name)]["count"].as_u64().unwrap();
        assert!((8000..8100).contains(&n), "{name}: {n} messages");
        assert_eq!(live[topic(name)]["last"]["run_id"], run_id, "{name}");
    }
    let setpoint = &live[topic("dyno/setpoint")]["last"];
    assert_eq!(setpoint["hold_s"], 0.01);
    assert_eq!(setpoint["speed_rad_s"], last_step["setpoint_speed_rad_s"]);
    assert_eq!(
        live[topic("driver/pedals")]["last"]["accelerator"],
        last_step["accelerator"]
    );
    // The service's states at 20 Hz in every phase, the last of the finished run.
    let states = &live[topic("daemon/state")];
    assert!(states["count"].as_u64().unwrap() >= 20, "{states}");
    assert_eq!(states["last"]["run_id"], run_id);
    // A lock-step run has no real-time ticks, watchdog or warnings.
    for name in [
        "daemon/timing",
        "daemon/event",
        "daemon/warning",
        "daemon/loop",
    ] {
        assert_eq!(live[topic(name)]["count"], 0, "{name}");
    }
}

#[test]
fn a_lockstep_service_runs_two_tests_like_ptbd_run_and_refuses_what_it_must() {
    let dir = scratch("serve-lockstep");
    let bed = "sv1";
    let (mut service, endpoint) = serve(&dir, bed, "lockstep");
    let status = wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    assert_eq!(status["clock"], "lockstep");
    assert!(status["loaded"].is_null() && status["last_result"].is_null());
    // A monitor sees the state at 20 Hz, idle included.
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let states = std::sync::Arc::new(std::sync::Mutex::new(Vec::<(Instant, DaemonState)>::new()));
    let _monitor = {
        let states = states.clone();
        ptb_zenoh::subscribe::<DaemonState>(&session, bed, move |s| {
            states.lock().unwrap().push((Instant::now(), s.unwrap()));
        })
        .unwrap()
    };
    std::thread::sleep(Duration::from_secs(2));
    let idle = states
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, s)| s.phase == RunPhase::Idle)
        .count();
    assert!(
        (20..=60).contains(&idle),
        "{idle} IDLE states in 2 s at 20 Hz"
    );

    // Refusals before anything is loaded, and of bad input.
    refused(
        &ctl(bed, &endpoint, &["start"]),
        "start needs an ARMED test; the state is IDLE",
    );
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "rated_power_kw = 200\n[loop]\nrate_hz = 50\n").unwrap();
    refused(
        &ctl(bed, &endpoint, &["load", bad.to_str().unwrap()]),
        "bad.toml: loop.rate_hz = 50 must be in 100-10000 Hz",
    );
    let control = ptb_protocol::keys::daemon_control(bed);
    for (payload, words) in [
        ("{not json", "malformed control request"),
        (r#"{"command": "fly"}"#, "unknown command `fly`"),
        (r#"{"command": "load"}"#, "exactly one of `config`"),
    ] {
        let text = ptb_zenoh::query::ask(&session, &control, payload, Duration::from_secs(5))
            .unwrap()
            .expect("an answer");
        let v: Value = serde_json::from_str(&text).unwrap();
        valid(&v, "control-reply.schema.json");
        assert_eq!(v["ok"], false);
        assert!(v["error"].as_str().unwrap().contains(words), "{v}");
    }

    // Without a bed `arm` is refused, naming the checks.
    let test = test_config(&dir, "short", SCHEDULE, 100.0);
    let loaded = ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    assert_eq!(loaded["state"], "LOADED");
    assert_eq!(
        loaded["ignored"],
        serde_json::json!(["bed.id", "bed.sim_config"])
    );
    let no_bed = refused(&ctl(bed, &endpoint, &["arm"]), "bed token");
    assert!(
        no_bed["error"]
            .as_str()
            .unwrap()
            .contains("measurement: none"),
        "{no_bed}"
    );

    // A bed that is not ready: refused on NOT_READY.
    let not_ready = bed_sim(bed, &endpoint, &["--not-ready"]);
    refused(&ctl(bed, &endpoint, &["arm"]), "bed status: NOT_READY");
    drop(not_ready);
    // The service sees the bed's token go: `arm` is refused for the token, no longer for the
    // bed's status.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let o = ctl(bed, &endpoint, &["arm"]);
        let error = serde_json::from_slice::<Value>(&o.stdout).unwrap()["error"].to_string();
        if error.contains("bed token") {
            break;
        }
        assert!(error.contains("NOT_READY"), "{error}");
        assert!(
            Instant::now() < deadline,
            "the bed's token still seen after 10 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    let _bed = bed_sim(bed, &endpoint, &[]);
    let mut results = Vec::new();
    for run in 0..2 {
        if run > 0 {
            ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
        }
        ok(&ctl(bed, &endpoint, &["arm"]));
        refused(&ctl(bed, &endpoint, &["arm"]), "already ARMED");
        let started = ok(&ctl(bed, &endpoint, &["start"]));
        assert_eq!(started["state"], "RUNNING");
        let o = ctl(bed, &endpoint, &["wait", "--timeout-s", "120"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let result: Value = serde_json::from_slice(&o.stdout).unwrap();
        let status = wait_for(bed, &endpoint, "FINISHED", Duration::from_secs(5));
        assert_eq!(status["last_result"], result);
        assert_eq!(result["state"], "FINISHED");
        assert_eq!(result["valid"], true, "{result}");
        assert_eq!(result["certification"], false);
        let run_dir = PathBuf::from(result["directory"].as_str().unwrap());
        let name = run_dir.file_name().unwrap().to_str().unwrap().to_owned();
        assert!(
            name.ends_with(&format!("-{bed}-{}", result["run_id"].as_str().unwrap())),
            "{name}"
        );
        for file in [
            "summary.json",
            "recording.mcap",
            "report.json",
            "report.html",
        ] {
            assert!(
                run_dir.join(file).is_file(),
                "{file} in {}",
                run_dir.display()
            );
        }
        // Sealed by the service: every file hashed, the result recomputed from the recording.
        let verified = ptbd(&["verify", run_dir.to_str().unwrap()]);
        let out = String::from_utf8_lossy(&verified.stdout);
        assert!(
            verified.status.success() && out.contains("4 files hashed, 1 recordings recomputed"),
            "{out}"
        );
        let summary = json(&run_dir.join("summary.json"));
        assert_eq!(summary["run_id"], result["run_id"]);
        assert_eq!(summary["completed"], true);
        assert_eq!(summary["certification"], false);
        assert_eq!(json(&run_dir.join("report.json"))["steps"], 8000);
        assert_eq!(
            transitions(&run_dir),
            [
                owned(["ARMED", "RUNNING", "start"]),
                owned(["RUNNING", "FINISHED", "end of the schedule"])
            ]
        );
        // The monitor saw the run's states with its id.
        let id: u64 = result["run_id"].as_str().unwrap().parse().unwrap();
        assert!(states
            .lock()
            .unwrap()
            .iter()
            .any(|(_, s)| s.phase == RunPhase::Running && s.run_id == id));
        results.push(summary);
    }
    // Each run starts the bed from its configured state: the second is the first again.
    assert_eq!(numbers(&results[0]), numbers(&results[1]));
    assert_ne!(results[0]["run_id"], results[1]["run_id"]);

    // `ptbd run` of the same file (in process) gives the same numbers.
    let out = dir.join("run");
    let o = ptbd(&[
        "run",
        "--config",
        test.to_str().unwrap(),
        "--bed",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        numbers(&json(&out.join("summary.json"))),
        numbers(&results[0])
    );

    ok(&ctl(bed, &endpoint, &["reset"]));
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

#[test]
fn a_lockstep_service_runs_a_cold_soak_hot_sequence_as_one_test() {
    let dir = scratch("serve-sequence");
    let bed = "sv7";
    let (mut service, endpoint) = serve(&dir, bed, "lockstep");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim_of("parallel-hybrid-truck.toml", bed, &endpoint, &[]);
    let test = test_config(&dir, "seq", SCHEDULE, 100.0);
    let text = std::fs::read_to_string(&test)
        .unwrap()
        .replace(
            "bed-sim/parallel-hybrid.toml",
            "bed-sim/parallel-hybrid-truck.toml",
        )
        .replace("rated_power_kw = 200", "rated_power_kw = 130")
        + "[sequence]\ncold_soak_s = 43200.0\n";
    std::fs::write(&test, text).unwrap();
    // A certification test's pre-test checks at `arm`, the bed asked for its SOC (0.55).
    let certified = dir.join("certified.toml");
    let text = std::fs::read_to_string(&test).unwrap().replace(
        "certification = false\n",
        "[pretest]\nsoc_start_min = 0.6\nsoc_start_max = 0.7\n",
    );
    std::fs::write(&certified, text).unwrap();
    ok(&ctl(bed, &endpoint, &["load", certified.to_str().unwrap()]));
    wait_for(bed, &endpoint, "LOADED", Duration::from_secs(5));
    let arm = refused(
        &ctl(bed, &endpoint, &["arm"]),
        "storage SOC: 0.5500 at the start, the range is 0.6-0.7",
    );
    assert!(
        arm["error"].as_str().unwrap().contains("schedule: "),
        "{arm}"
    );
    let run_id = ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]))["run_id"]
        .as_str()
        .unwrap()
        .to_owned();
    wait_for(bed, &endpoint, "LOADED", Duration::from_secs(5));
    ok(&ctl(bed, &endpoint, &["arm"]));
    ok(&ctl(bed, &endpoint, &["start"]));
    let o = ctl(bed, &endpoint, &["wait", "--timeout-s", "120"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let status = wait_for(bed, &endpoint, "FINISHED", Duration::from_secs(5));
    let result = &status["last_result"];
    let run_dir = PathBuf::from(result["directory"].as_str().unwrap());
    let t = json(&run_dir.join("test.json"));
    assert_eq!(t["run_id"], run_id.as_str());
    let cycles = t["cycles"].as_array().unwrap();
    assert_eq!(cycles.len(), 2, "{t}");
    // One run: both cycles' summaries carry its id, each cycle recorded and evaluated.
    for (cycle, name) in cycles.iter().zip(["cold", "hot"]) {
        assert_eq!(cycle["name"], name);
        let cycle_dir = run_dir.join(name);
        let summary = json(&cycle_dir.join("summary.json"));
        assert_eq!(summary["run_id"], run_id.as_str());
        assert_eq!(summary["completed"], true);
        assert!(cycle_dir.join("report.json").is_file());
    }
    // The cold soak in bed time: 12 h toward 23 °C with τ = 3 h from the bed's 88 °C.
    let coolant = |c: &Value| c["start"]["coolant_temperature_degc"].as_f64().unwrap();
    let cold = 23.0 + 65.0 * (-4.0f64).exp();
    assert!(
        (coolant(&cycles[0]) - cold).abs() < 1e-9,
        "{}",
        coolant(&cycles[0])
    );
    assert!(coolant(&cycles[1]) > cold + 1.0, "{}", coolant(&cycles[1]));
    // The status gives the weighted work 0.14·W_cold + 0.86·W_hot (gtr No. 4).
    let w = |c: &Value| c["system_work_kwh"].as_f64().unwrap();
    let weighted = t["sequence"]["weighted_system_work_kwh"].as_f64().unwrap();
    assert!((weighted - (0.14 * w(&cycles[0]) + 0.86 * w(&cycles[1]))).abs() < 1e-12);
    assert_eq!(result["system_work_kwh"].as_f64(), Some(weighted));
    assert_eq!(result["completed"], true);
    // The cold cycle's recording holds the start and the cycle's end without leaving RUNNING;
    // the hot one the end of the test.
    let cold_t = transitions(&run_dir.join("cold"));
    assert_eq!(
        cold_t[0],
        owned(["ARMED", "RUNNING", "start"]),
        "{cold_t:?}"
    );
    assert_eq!(
        cold_t.last().unwrap(),
        &owned(["RUNNING", "RUNNING", "end of the cycle; the test goes on"])
    );
    assert_eq!(
        transitions(&run_dir.join("hot")),
        vec![owned(["RUNNING", "FINISHED", "end of the schedule"])]
    );
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_service_determines_the_rated_power_as_ptbd_rated_power_does() {
    let dir = scratch("serve-rated-power");
    let bed = "sv8";
    let (mut service, endpoint) = serve(&dir, bed, "lockstep");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim_of("conventional.toml", bed, &endpoint, &[]);
    let test = test_config(&dir, "rp", SCHEDULE, 100.0);
    let text = std::fs::read_to_string(&test)
        .unwrap()
        .replace("bed-sim/parallel-hybrid.toml", "bed-sim/conventional.toml")
        .replace("certification = false\n", "procedure = \"rated_power\"\n")
        + "[rated_power]\nmax_iterations = 1\n";
    std::fs::write(&test, text).unwrap();
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    wait_for(bed, &endpoint, "LOADED", Duration::from_secs(5));
    ok(&ctl(bed, &endpoint, &["arm"]));
    ok(&ctl(bed, &endpoint, &["start"]));
    let o = ctl(bed, &endpoint, &["wait", "--timeout-s", "300"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let status = wait_for(bed, &endpoint, "FINISHED", Duration::from_secs(5));
    let run_dir = PathBuf::from(status["last_result"]["directory"].as_str().unwrap());
    let served = json(&run_dir.join("rated_power.json"));
    assert!(run_dir.join("rated_power.html").is_file());
    assert_eq!(served["tests"].as_array().unwrap().len(), 9);
    assert_eq!(
        transitions(&run_dir).last().unwrap(),
        &owned(["RUNNING", "FINISHED", "end of the rated-power procedure"])
    );
    // `ptbd rated-power` against another bed-sim of the same plant gives the same numbers.
    let out = dir.join("cli");
    // That bed listens on a port the OS chose (and connects to a watcher of its own, so its
    // `--connect` is not the default endpoint); the CLI connects to it.
    let (_watcher, watch) = ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).unwrap();
    let mut bed_command = Command::new(bed_sim_binary());
    bed_command
        .args(["--config", &format!("{CONFIGS}/bed-sim/conventional.toml")])
        .args(["--bed-id", "ignored", "--connect", &watch])
        .args(["--listen", ptb_zenoh::loopback::ANY_LOOPBACK_PORT]);
    let (_other, own) = listening(bed_command);
    let cli_config = dir.join("rp-cli.toml");
    let text = std::fs::read_to_string(&test).unwrap().replace(
        "[bed]\n",
        "[zenoh]\nlisten = []\nconnect = [\"OWN\"]\n[bed]\ntimeout_ms = 10000\n",
    );
    std::fs::write(&cli_config, text.replace("OWN", &own)).unwrap();
    let cli = Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(["rated-power", "--config", cli_config.to_str().unwrap()])
        .args(["--declared-kw", "200", "--bed", "lockstep", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = cli.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cli = json(&out.join("rated_power.json"));
    assert_eq!(served["determined_kw"], cli["determined_kw"]);
    assert_eq!(served["tests"], cli["tests"]);
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigterm_during_a_lockstep_run_stops_it_and_writes_everything() {
    let dir = scratch("serve-sigterm");
    let bed = "sv2";
    let (mut service, endpoint) = serve(&dir, bed, "lockstep");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim(bed, &endpoint, &[]);
    // The whole C-WTVC: far longer than the test waits.
    let test = dir.join("cwtvc.toml");
    std::fs::write(
        &test,
        "rated_power_kw = 200\nschedule = \"cwtvc\"\ncertification = false\n",
    )
    .unwrap();
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    ok(&ctl(bed, &endpoint, &["arm"]));
    ok(&ctl(bed, &endpoint, &["start"]));
    let running = wait_for_test_time(bed, &endpoint, 3.0);
    let run_id = running["run_id"].as_str().unwrap().to_owned();
    service.signal(libc::SIGTERM);
    assert!(
        service.wait(Duration::from_secs(60)).success(),
        "exit 0 after the controlled stop"
    );
    let data = dir.join("data");
    let run_dir = std::fs::read_dir(&data)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_str().unwrap().ends_with(&run_id))
        .expect("the run's directory");
    let summary = json(&run_dir.join("summary.json"));
    assert_eq!(summary["completed"], false);
    assert_eq!(summary["valid"], false);
    assert!(
        summary["invalid_reasons"]
            .to_string()
            .contains("interrupted"),
        "{summary}"
    );
    let steps = summary["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 180_000, "{steps}");
    // The recording was finalised: readable, and the report agrees.
    assert_eq!(json(&run_dir.join("report.json"))["steps"], steps);
    assert_eq!(
        transitions(&run_dir),
        [
            owned(["ARMED", "RUNNING", "start"]),
            owned(["RUNNING", "STOPPING", "signal"]),
            owned(["STOPPING", "STOPPED", "the controlled stop is done"])
        ]
    );
}

#[test]
fn a_killed_bed_faults_a_realtime_run_and_start_waits_for_reset_load_arm() {
    let dir = scratch("serve-killed");
    let bed = "sv3";
    let (mut service, endpoint) = serve(&dir, bed, "realtime");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let rt = ["--clock", "realtime", "--setpoint-timeout-s", "0.5"];
    let mut bed_process = bed_sim(bed, &endpoint, &rt);
    let test = test_config(&dir, "rt", SCHEDULE, 1000.0);
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    ok(&ctl(bed, &endpoint, &["arm"]));
    ok(&ctl(bed, &endpoint, &["start"]));
    wait_for_test_time(bed, &endpoint, 4.0);
    bed_process.signal(libc::SIGKILL);
    let killed = Instant::now();
    bed_process.wait(Duration::from_secs(5));
    wait_for(bed, &endpoint, "STOPPING", Duration::from_secs(5));
    let stopping = killed.elapsed();
    let status = wait_for(bed, &endpoint, "FAULTED", Duration::from_secs(10));
    println!(
        "after the kill: STOPPING (the fault seen) {stopping:?}, FAULTED (the ramp done) {:?} \
         (status polled every 100 ms)",
        killed.elapsed()
    );
    let result = &status["last_result"];
    assert_eq!(result["valid"], false);
    assert!(
        result["invalid_reasons"].to_string().contains("fault at"),
        "{result}"
    );
    // The bed's token gone, or its measurements stale first: the loop's own fault.
    let codes = alarm_codes(&status);
    assert!(
        codes
            .iter()
            .any(|c| c == "bed_token_lost" || c == "stale_measurement"),
        "{status}"
    );
    let run_dir = PathBuf::from(result["directory"].as_str().unwrap());
    let summary = json(&run_dir.join("summary.json"));
    assert!(summary["fault"]["code"].is_string(), "{summary}");
    assert!(
        json(&run_dir.join("report.json"))["steps"]
            .as_u64()
            .unwrap()
            > 1000
    );
    let t = transitions(&run_dir);
    assert_eq!(t.len(), 3, "{t:?}");
    let code = summary["fault"]["code"].as_str().unwrap();
    assert_eq!(
        t[1],
        owned(["RUNNING", "STOPPING", &format!("fault: {code}")])
    );
    assert_eq!((t[2].0.as_str(), t[2].1.as_str()), ("STOPPING", "FAULTED"));
    assert!(t[2].2.starts_with(&format!("fault {code}: ")), "{t:?}");
    // A test sequence needs a bed that goes on with the run after the soak: not in real time.
    let sequence = test_config(&dir, "seq", SCHEDULE, 1000.0);
    let text = std::fs::read_to_string(&sequence).unwrap() + "[sequence]\n";
    std::fs::write(&sequence, text).unwrap();
    // A bed that comes back is not resumed.
    let _again = bed_sim(bed, &endpoint, &rt);
    refused(
        &ctl(bed, &endpoint, &["start"]),
        "`reset`, `load` and `arm`",
    );
    refused(
        &ctl(bed, &endpoint, &["load", test.to_str().unwrap()]),
        "reset` first",
    );
    ok(&ctl(bed, &endpoint, &["reset"]));
    refused(
        &ctl(bed, &endpoint, &["load", sequence.to_str().unwrap()]),
        "a real-time bed never resumes a run it stopped",
    );
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    assert_eq!(ok(&ctl(bed, &endpoint, &["arm"]))["state"], "ARMED");
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

#[test]
fn json_logs_are_one_object_per_line() {
    let dir = scratch("serve-json-log");
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        "[bed]\nid = \"js\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\n[run]\ndata_dir = \"data\"\n",
    )
    .unwrap();
    let mut service = Proc(
        Command::new(env!("CARGO_BIN_EXE_ptbd"))
            .args([
                "--log-format",
                "json",
                "serve",
                "--config",
                config.to_str().unwrap(),
            ])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Its log up to the line that says where it listens, then the service at that endpoint.
    let mut stderr = std::io::BufReader::new(service.0.stderr.take().unwrap());
    let mut text = String::new();
    let endpoint = loop {
        let start = text.len();
        let read = std::io::BufRead::read_line(&mut stderr, &mut text).unwrap();
        assert!(read > 0, "the log ended before the `serving` line: {text}");
        if let Some(port) = common::loopback_port(&text[start..]) {
            break format!("tcp/127.0.0.1:{port}");
        }
    };
    wait_for("js", &endpoint, "IDLE", Duration::from_secs(20));
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
    std::io::Read::read_to_string(&mut stderr, &mut text).unwrap();
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert!(
        lines.iter().any(|l| l["fields"]["message"]
            .as_str()
            .is_some_and(|m| m == "serving")
            // The port the OS gave its listener, as others reach it.
            && l["fields"]["listening"]
                .as_str()
                .is_some_and(|v| v.contains("tcp/127.0.0.1:") && !v.contains(":0\""))),
        "{text}"
    );
    assert!(lines
        .iter()
        .all(|l| l["level"].is_string() && l["timestamp"].is_string()));
}

#[test]
fn no_daemon_exits_3_and_bad_arguments_exit_2() {
    // A session on this host, and no daemon behind it.
    let (_peer, endpoint) = ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).unwrap();
    let o = ctl("nobody", &endpoint, &["--reply-timeout-s", "0.5", "status"]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = ctl("a/b", &endpoint, &["status"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--bed"));
}

#[test]
fn check_config_lists_every_error_at_once() {
    let dir = scratch("check-config");
    for shipped in [
        "serve.toml",
        "serve-lockstep.toml",
        "lockstep.toml",
        "conventional.toml",
        "realtime.toml",
    ] {
        let o = ptbd(&["check-config", &format!("{CONFIGS}/daemon/{shipped}")]);
        assert!(
            o.status.success(),
            "{shipped}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    // The limits in force, and where they come from.
    let o = ptbd(&["check-config", &format!("{CONFIGS}/daemon/realtime.toml")]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains(
            "limits.setpoint_acceleration_max_rad_s2 = 60.9 rad/s², derived from the vehicle: \
             1.5 × 5.80 m/s² (full brake) × 7.000 rad/m = 60.9 rad/s²"
        ) && out.contains("the controlled stop from it: 21.9 s (+ 10 s to end the run) of the service manager's 60 s"),
        "{out}"
    );
    let o = ptbd(&["check-config", &format!("{CONFIGS}/daemon/serve.toml")]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("limits.setpoint_acceleration_max_rad_s2: derived from each test's vehicle (no dyno rating: a test may only tighten it)"),
        "{out}"
    );
    let fails = |name: &str, text: &str, words: &[&str]| {
        let file = dir.join(name);
        std::fs::write(&file, text).unwrap();
        let o = ptbd(&["check-config", file.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        for w in words {
            assert!(err.contains(w), "{w}: {err}");
        }
    };
    fails(
        "serve.toml",
        "[bed]\nid = \"a b\"\ntimeout_ms = 0\n[run]\ndata_dir = \"d\"\nstate_rate_hz = 500\n",
        &[
            "bed.id",
            "bed.timeout_ms = 0",
            "run.state_rate_hz = 500",
            "3 error(s) in this service configuration",
        ],
    );
    // Loosened beyond the derived 60.9 rad/s² with no dyno rating; tightened below the E-stop's
    // 35 rad/s² at the shaft.
    fails(
        "loose.toml",
        "rated_power_kw = 200\nschedule = \"cwtvc\"\n[limits]\nsetpoint_acceleration_max_rad_s2 = 100\n",
        &[
            "limits.setpoint_acceleration_max_rad_s2 = 100 rad/s² is above the limit derived from the vehicle (60.9 rad/s²)",
            "1 error(s) in this test configuration",
        ],
    );
    fails(
        "tight.toml",
        "rated_power_kw = 200\nschedule = \"cwtvc\"\n[limits]\nsetpoint_acceleration_max_rad_s2 = 20\n",
        &["limits.estop_decel_mps2 = 5 m/s² is 35 rad/s² at the dyno, above limits.setpoint_acceleration_max_rad_s2 = 20"],
    );
    fails(
        "test.toml",
        "rated_power_kw = 5\n[loop]\nrate_hz = 50\n[bed]\nid = \"x/y\"\n",
        &[
            "rated_power_kw",
            "loop.rate_hz = 50",
            "bed.id",
            "3 error(s) in this test configuration",
        ],
    );
}

/// A measurement, not a check (run with `--ignored --nocapture`): status-reply latency at
/// 50 Hz during a real-time run, and the loop's jitter with and without that poller, same
/// service, same bed, one after the other.
#[test]
#[ignore]
fn measure_status_latency_and_loop_jitter_with_a_50_hz_poller() {
    let dir = scratch("serve-latency");
    let bed = "sv4";
    let (mut service, endpoint) = serve(&dir, bed, "realtime");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim(
        bed,
        &endpoint,
        &["--clock", "realtime", "--setpoint-timeout-s", "0.5"],
    );
    let schedule = "time_s,speed_kmh,gradient_percent\n0,0,0\n5,0,0\n20,50,0\n35,0,0\n";
    let test = test_config(&dir, "jitter", schedule, 1000.0);
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let status_key = ptb_protocol::keys::daemon_status(bed);
    for poll in [false, true] {
        if poll {
            ok(&ctl(bed, &endpoint, &["reset"]));
        }
        ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
        ok(&ctl(bed, &endpoint, &["arm"]));
        ok(&ctl(bed, &endpoint, &["start"]));
        let mut latencies_us = Vec::new();
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(34) {
            if poll {
                let t = Instant::now();
                ptb_zenoh::query::ask(&session, &status_key, "{}", Duration::from_secs(1))
                    .unwrap()
                    .expect("a status reply");
                latencies_us.push(t.elapsed().as_secs_f64() * 1e6);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let status = wait_for(bed, &endpoint, "FINISHED", Duration::from_secs(30));
        let run_dir = PathBuf::from(status["last_result"]["directory"].as_str().unwrap());
        let l = json(&run_dir.join("summary.json"))["loop"].clone();
        latencies_us.sort_by(f64::total_cmp);
        let at = |q: f64| {
            latencies_us
                .get(((latencies_us.len() as f64 - 1.0) * q) as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        println!(
            "poller {}: {} status replies p50 {:.0} µs p99 {:.0} µs max {:.0} µs; loop jitter p50 {} p99 {} p99.9 {} µs, {} missed of {}",
            if poll { "50 Hz" } else { "off" },
            latencies_us.len(),
            at(0.5),
            at(0.99),
            latencies_us.last().copied().unwrap_or(f64::NAN),
            l["jitter_us"]["p50"],
            l["jitter_us"]["p99"],
            l["jitter_us"]["p999"],
            l["missed_deadlines"],
            l["steps"]
        );
    }
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

#[test]
fn a_schedule_ending_at_speed_ramps_down_and_finishes() {
    let dir = scratch("serve-at-speed");
    let bed = "sv5";
    let (mut service, endpoint) = serve(&dir, bed, "lockstep");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim(bed, &endpoint, &[]);
    // 40 s that end at 50 km/h.
    let schedule = "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,50,0\n40,50,0\n";
    let test = test_config(&dir, "at-speed", schedule, 100.0);
    let result = load_arm_start_wait(bed, &endpoint, &test);
    // The ramp at the end is the end of the run, not a fault.
    assert_eq!(result["state"], "FINISHED", "{result}");
    assert_eq!(result["valid"], true, "{result}");
    let status = wait_for(bed, &endpoint, "FINISHED", Duration::from_secs(5));
    assert!(status["alarms"].as_array().unwrap().is_empty(), "{status}");
    let run_dir = PathBuf::from(result["directory"].as_str().unwrap());
    assert_eq!(
        transitions(&run_dir),
        [
            owned(["ARMED", "RUNNING", "start"]),
            owned(["RUNNING", "FINISHED", "end of the schedule"])
        ]
    );
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

/// 50 km/h from 13 s on, for a minute: a real-time test that reaches cruise quickly.
const CRUISE: &str = "time_s,speed_kmh,gradient_percent\n0,0,0\n1,0,0\n13,50,0\n75,50,0\n";

/// What a test hears of the daemon on a bed's keys: every set-point and pedals command, with
/// the time it arrived.
#[derive(Clone, Default)]
struct Heard {
    setpoints: std::sync::Arc<std::sync::Mutex<Vec<(Instant, ptb_protocol::DynoSetpoint)>>>,
    pedals: std::sync::Arc<std::sync::Mutex<Vec<ptb_protocol::DriverPedals>>>,
}

impl Heard {
    /// Subscribes on `session` to `bed`'s set-points and pedals; keep the handles alive.
    fn listen(session: &zenoh::Session, bed: &str) -> (Self, impl Sized) {
        let heard = Heard::default();
        let (s, p) = (heard.setpoints.clone(), heard.pedals.clone());
        let subs = (
            ptb_zenoh::subscribe::<ptb_protocol::DynoSetpoint>(session, bed, move |m| {
                if let Ok(m) = m {
                    s.lock().unwrap().push((Instant::now(), m));
                }
            })
            .unwrap(),
            ptb_zenoh::subscribe::<ptb_protocol::DriverPedals>(session, bed, move |m| {
                if let Ok(m) = m {
                    p.lock().unwrap().push(m);
                }
            })
            .unwrap(),
        );
        (heard, subs)
    }

    fn setpoints(&self) -> Vec<(Instant, ptb_protocol::DynoSetpoint)> {
        self.setpoints.lock().unwrap().clone()
    }

    /// Waits (at most `timeout`) until a `SPEED` set-point of test time `time_s` or later
    /// arrived after the first `from` (those of earlier runs).
    fn wait_for_test_time(&self, from: usize, time_s: f64, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while !self.setpoints()[from..]
            .iter()
            .any(|(_, s)| s.mode == ptb_protocol::SetpointMode::Speed && s.test_time_s >= time_s)
        {
            assert!(Instant::now() < deadline, "no set-point of {time_s} s");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// `load`, `arm` (once the bed is ready) and `start` of `test` (the cruise), then waits
    /// until its set-points reach 14 s of test time (at 50 km/h); returns how many set-points
    /// came before its start.
    fn start_cruise(&self, bed: &str, endpoint: &str, test: &Path) -> usize {
        ok(&ctl(bed, endpoint, &["load", test.to_str().unwrap()]));
        arm_when_ready(bed, endpoint);
        let from = self.setpoints().len();
        ok(&ctl(bed, endpoint, &["start"]));
        self.wait_for_test_time(from, 14.0, Duration::from_secs(40));
        from
    }

    /// The last set-point and pedals: a category-1 end (IDLE, drive mode OFF) or not.
    /// Whether the last set-point heard is IDLE and the last pedals OFF (category 1), waiting
    /// up to 5 s for them: the service's state may reach FAULTED before the last messages
    /// reach this subscriber.
    fn ended_powered_off(&self) -> bool {
        let off = || {
            let last = self.setpoints().last().map(|(_, s)| s.mode);
            let pedals = self.pedals.lock().unwrap().last().map(|p| p.drive_mode);
            last == Some(ptb_protocol::SetpointMode::Idle)
                && pedals == Some(ptb_protocol::DriveMode::Off)
        };
        let deadline = Instant::now() + Duration::from_secs(5);
        while !off() {
            if Instant::now() > deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        true
    }
}

/// A real-time service for `bed` with its data in a fresh scratch directory `name`, IDLE, and
/// a real-time bed-sim connected to it: the service, its endpoint, the bed and the directory.
fn realtime_service_and_bed(name: &str, bed: &str) -> (Proc, String, Proc, PathBuf) {
    let dir = scratch(name);
    let (service, endpoint) = serve(&dir, bed, "realtime");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let bed_sim = bed_sim(bed, &endpoint, &["--clock", "realtime"]);
    (service, endpoint, bed_sim, dir)
}

/// The E-stop's sample on `bed`'s key.
fn estop(session: &zenoh::Session, bed: &str) {
    use zenoh::Wait;
    session
        .put(ptb_protocol::keys::safety_estop(bed), "stop")
        .wait()
        .unwrap();
}

/// `arm`, again until the bed's first measurements (or the gateway's token) are there (at
/// most 20 s).
fn arm_when_ready(bed: &str, endpoint: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !ctl(bed, endpoint, &["arm"]).status.success() {
        assert!(Instant::now() < deadline, "arm refused for 20 s");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The decelerations of the safe stop and of the E-stop at the shaft of `test`'s vehicle,
/// rad/s² (the shipped defaults through its drivetrain).
fn stop_decels(test: &Path) -> (f64, f64) {
    let built = ptbd_config::run::RunConfig::load(test)
        .unwrap()
        .build()
        .unwrap();
    let shaft = built.controller.chassis().drivetrain().shaft_per_vehicle();
    (
        ptbd_core::realtime::RealtimeOptions::default().safe_stop_decel_mps2 * shaft,
        ptbd_core::realtime::limits::Limits::default().estop_decel_mps2 * shaft,
    )
}

/// The run's summary.json of a status reply's last result.
fn last_summary(status: &Value) -> Value {
    json(&PathBuf::from(status["last_result"]["directory"].as_str().unwrap()).join("summary.json"))
}

impl Heard {
    /// The set-points after the first `from` ramp down at exactly `decel_rad_s2` while moving,
    /// and the stop ends in category 1.
    fn assert_category_1_ramp(&self, from: usize, decel_rad_s2: f64) {
        let ramp: Vec<_> = self.setpoints()[from..]
            .iter()
            .filter(|(_, s)| s.mode == ptb_protocol::SetpointMode::SafeStop && s.speed_rad_s > 0.0)
            .map(|(_, s)| s.acceleration_rad_s2)
            .collect();
        assert!(
            ramp.len() > 100 && ramp.iter().all(|a| *a == -decel_rad_s2),
            "{ramp:?}"
        );
        assert!(self.ended_powered_off(), "category 1");
    }
}

/// The alarm codes of a status reply.
fn alarm_codes(status: &Value) -> Vec<String> {
    status["alarms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["code"].as_str().unwrap().to_owned())
        .collect()
}

/// A real-time service and bed: a forged `DaemonState` changes nothing; `stop` at cruise and an
/// E-stop 1 s later switch to the E-stop's ramp and end in category 1, the E-stop latched until
/// `reset`; an E-stop while ARMED faults the test and no set-point moves the dyno; `abort`
/// ramps at the E-stop's deceleration and ends with IDLE and drive mode OFF.
#[test]
fn estop_wins_in_every_state_of_a_realtime_service() {
    let bed = "sv6";
    let (mut service, endpoint, _bed, dir) = realtime_service_and_bed("serve-estop", bed);
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let (heard, _subs) = Heard::listen(&session, bed);
    let test = test_config(&dir, "cruise", CRUISE, 1000.0);
    let (slow, fast) = stop_decels(&test);

    // 1. A forged DaemonState (STOPPING) on the bed's key: the service does not follow it.
    heard.start_cruise(bed, &endpoint, &test);
    let mut forged = ptb_zenoh::publisher::<DaemonState>(&session, bed).unwrap();
    for i in 0..20 {
        let header = ptb_protocol::Header::new(1_000_000 + i, 0);
        forged
            .put(&DaemonState::empty(header, RunPhase::Stopping, 1))
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let status = reply(
        &ctl(bed, &endpoint, &["status"]),
        "status-reply.schema.json",
    );
    assert_eq!(status["state"], "RUNNING", "{status}");
    // 2. `stop` at cruise, the E-stop 1 s later.
    assert_eq!(ok(&ctl(bed, &endpoint, &["stop"]))["state"], "STOPPING");
    std::thread::sleep(Duration::from_secs(1));
    let before = heard.setpoints().len();
    let at = Instant::now();
    estop(&session, bed);
    let status = wait_for(bed, &endpoint, "FAULTED", Duration::from_secs(30));
    let sent = heard.setpoints();
    let ramp: Vec<_> = sent
        .iter()
        .filter(|(_, s)| s.mode == ptb_protocol::SetpointMode::SafeStop)
        .collect();
    let slow_n = ramp
        .iter()
        .filter(|(_, s)| (s.acceleration_rad_s2 + slow).abs() < 1e-9)
        .count();
    assert!(slow_n > 500, "{slow_n} set-points on the stop's ramp first");
    // After the first set-point of the E-stop's ramp, never the slower one again.
    let first_fast = ramp
        .iter()
        .position(|(_, s)| (s.acceleration_rad_s2 + fast).abs() < 1e-9)
        .expect("the E-stop's ramp");
    assert!(ramp[first_fast..]
        .iter()
        .all(|(_, s)| s.acceleration_rad_s2 == -fast || s.acceleration_rad_s2 == 0.0));
    // From the set-point last sent: no jump.
    let (v0, v1) = (
        ramp[first_fast - 1].1.speed_rad_s,
        ramp[first_fast].1.speed_rad_s,
    );
    assert!((v0 - v1).abs() <= fast * 0.005, "{v0} -> {v1}");
    let late = sent[before..]
        .iter()
        .take_while(|(_, s)| s.acceleration_rad_s2 != -fast)
        .filter(|(t, _)| *t >= at)
        .count();
    println!(
        "E-stop during a stop ramp: {late} set-points of the slower ramp after the E-stop's sample, \
         then {fast:.1} rad/s² (was {slow:.1}) from {v1:.2} rad/s"
    );
    assert!(heard.ended_powered_off(), "category 1");
    assert!(status["estop_latched"].as_bool().unwrap(), "{status}");
    assert!(
        alarm_codes(&status).contains(&"estop".to_owned()),
        "{status}"
    );
    let summary = last_summary(&status);
    assert_eq!(summary["fault"]["code"], "estop", "{summary}");
    assert_eq!(summary["stop_category"], 1);
    ok(&ctl(bed, &endpoint, &["reset"]));

    // 3. An E-stop while ARMED: FAULTED, latched, `start` refused, nothing moves. (`arm`
    // waits for the powered-off shaft to coast to rest: its pre-checks want it below 1 rad/s.)
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    arm_when_ready(bed, &endpoint);
    let before = heard.setpoints().len();
    estop(&session, bed);
    let status = wait_for(bed, &endpoint, "FAULTED", Duration::from_secs(10));
    assert!(status["estop_latched"].as_bool().unwrap());
    refused(&ctl(bed, &endpoint, &["start"]), "the E-stop is latched");
    refused(&ctl(bed, &endpoint, &["arm"]), "the E-stop is latched");
    std::thread::sleep(Duration::from_secs(1));
    assert!(heard.setpoints()[before..]
        .iter()
        .all(|(_, s)| s.speed_rad_s == 0.0 && s.mode != ptb_protocol::SetpointMode::Speed));
    ok(&ctl(bed, &endpoint, &["reset"]));
    let status = reply(
        &ctl(bed, &endpoint, &["status"]),
        "status-reply.schema.json",
    );
    assert_eq!(status["estop_latched"], false);

    // 4. `abort` at cruise: the E-stop's ramp, then IDLE with drive mode OFF; STOPPED.
    heard.start_cruise(bed, &endpoint, &test);
    let before = heard.setpoints().len();
    assert_eq!(ok(&ctl(bed, &endpoint, &["abort"]))["state"], "STOPPING");
    wait_for(bed, &endpoint, "STOPPED", Duration::from_secs(30));
    heard.assert_category_1_ramp(before, fast);
    let stop = &heard.setpoints()[before..];
    let first = stop
        .iter()
        .find(|(_, s)| s.mode == ptb_protocol::SetpointMode::SafeStop)
        .unwrap();
    let zero = stop.iter().find(|(_, s)| s.speed_rad_s == 0.0).unwrap();
    let off = stop.last().unwrap();
    println!(
        "abort: {:.2} rad/s to 0 in {:.3} s, IDLE and drive OFF {:.3} s after the first SAFE_STOP",
        first.1.speed_rad_s,
        (zero.0 - first.0).as_secs_f64(),
        (off.0 - first.0).as_secs_f64()
    );
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

/// How fast each stop reacts, measured (not asserted beyond its category): a real-time service
/// and bed at 50 km/h cruise, once for each of `stop`, `abort`, an E-stop, and an E-stop 1 s
/// into a `stop`. On the wire (this test's subscriber): from the request to the first set-point
/// of its ramp, to standstill (the first zero set-point) and to the stop's end. From the run's
/// recording: the test time the stop began (the transition to STOPPING, or the E-stop's fault
/// event), and the loop's ticks from it to the stop's end (test time stands still in a stop).
#[test]
#[ignore = "a measurement: cargo test -p ptbd --test serve -- --ignored --nocapture measure_stop"]
fn measure_stop_reaction_times_by_category() {
    let bed = "sv9";
    let (mut service, endpoint, _bed, dir) = realtime_service_and_bed("serve-reaction", bed);
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let (heard, _subs) = Heard::listen(&session, bed);
    let test = test_config(&dir, "cruise", CRUISE, 1000.0);
    let (slow, fast) = stop_decels(&test);
    let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
    // From this test's session, so that a `ptbd ctl` process's start is not in the figures.
    let control = ptb_protocol::keys::daemon_control(bed);
    let command = |name: &str| {
        let reply = query_raw(&session, &control, &format!(r#"{{"command": "{name}"}}"#));
        let reply: Value = serde_json::from_str(&reply.unwrap().expect("a reply")).unwrap();
        assert_eq!(reply["ok"], true, "{reply}");
    };
    for case in ["stop", "abort", "estop", "stop, then the E-stop 1 s later"] {
        let from = heard.start_cruise(bed, &endpoint, &test);
        let asked = Instant::now();
        let (decel, estop_at) = match case {
            "estop" => {
                estop(&session, bed);
                (fast, Some(asked))
            }
            "abort" => {
                command("abort");
                (fast, None)
            }
            _ => {
                command("stop");
                if case == "stop" {
                    (slow, None)
                } else {
                    std::thread::sleep(Duration::from_secs(1));
                    let at = Instant::now();
                    estop(&session, bed);
                    (fast, Some(at))
                }
            }
        };
        let status = loop {
            let s = reply(
                &ctl(bed, &endpoint, &["status"]),
                "status-reply.schema.json",
            );
            if s["state"] == "STOPPED" || s["state"] == "FAULTED" {
                break s;
            }
            assert!(asked.elapsed() < Duration::from_secs(40), "{case}: no end");
            std::thread::sleep(Duration::from_millis(100));
        };
        let powered_off = heard.ended_powered_off();
        let sent: Vec<_> = heard.setpoints()[from..]
            .iter()
            .filter(|(t, _)| *t >= asked)
            .cloned()
            .collect();
        let ramp = sent
            .iter()
            .find(|(_, s)| s.mode == ptb_protocol::SetpointMode::SafeStop)
            .expect("a ramp");
        let switched = sent
            .iter()
            .find(|(_, s)| (s.acceleration_rad_s2 + decel).abs() < 1e-9)
            .expect("its deceleration");
        let zero = sent
            .iter()
            .find(|(_, s)| s.mode == ptb_protocol::SetpointMode::SafeStop && s.speed_rad_s == 0.0)
            .expect("standstill");
        let end = sent.last().unwrap();
        let run_dir = PathBuf::from(status["last_result"]["directory"].as_str().unwrap());
        let rec = reader::read(&std::fs::read(run_dir.join("recording.mcap")).unwrap()).unwrap();
        let requested_s = match &rec.fault {
            Some(f) if estop_at.is_some() => f.time_s,
            _ => rec
                .transitions
                .iter()
                .find(|t| t.to == "STOPPING")
                .map(|t| t.test_time_s)
                .expect("the stop's transition"),
        };
        // Test time stands still during a stop; the loop's ticks go on (one per period).
        let requested_ns = (requested_s * 1e9).round() as u64;
        let at_request = rec
            .timing
            .iter()
            .find(|t| t.time_ns >= requested_ns)
            .expect("the request's tick");
        let stop_ticks = rec.timing.last().unwrap().tick - at_request.tick;
        let category = last_summary(&status)["stop_category"].clone();
        println!(
            "{case}: from {:.2} rad/s at {decel:.1} rad/s²; category {category} (powered off: \
             {powered_off}). Wire: request -> first SAFE_STOP {:.1} ms, -> its deceleration \
             {:.1} ms ({} set-points before it), -> standstill {:.0} ms, -> the end {:.0} ms. \
             Recording: the stop began at {requested_s:.3} s of test time, then {stop_ticks} \
             ticks (ms) to its end",
            ramp.1.speed_rad_s,
            ms(asked, ramp.0),
            ms(estop_at.unwrap_or(asked), switched.0),
            sent.iter()
                .filter(|(t, _)| *t >= estop_at.unwrap_or(asked) && *t < switched.0)
                .count(),
            ms(asked, zero.0),
            ms(asked, end.0),
        );
        assert_eq!(
            category,
            if decel == fast { 1 } else { 2 },
            "{case}: category"
        );
        ok(&ctl(bed, &endpoint, &["reset"]));
    }
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

/// A panic of a real-time run's loop in `ptbd serve`: the controlled stop (category 1), and the
/// run's summary and report written, INVALID with the cause.
#[test]
fn a_panicked_realtime_run_in_serve_still_writes_its_summary_and_report() {
    let dir = scratch("serve-panic");
    let bed = "sv7";
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "[bed]\nid = {bed:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\n[run]\nclock = \"realtime\"\n\
             data_dir = \"data\"\ntests_dir = \".\"\n[realtime]\nmax_measurement_age_ms = 500\n"
        ),
    )
    .unwrap();
    let mut command = serve_command(&config);
    command.env("PTBD_TEST_PANIC_AT_STEP", "3000");
    let (mut service, endpoint) = listening(command);
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim(bed, &endpoint, &["--clock", "realtime"]);
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let (heard, _subs) = Heard::listen(&session, bed);
    let test = test_config(&dir, "cruise", CRUISE, 1000.0);
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    arm_when_ready(bed, &endpoint);
    ok(&ctl(bed, &endpoint, &["start"]));
    let status = wait_for(bed, &endpoint, "FAULTED", Duration::from_secs(30));
    assert!(heard.ended_powered_off(), "category 1 after the panic");
    let result = &status["last_result"];
    assert_eq!(result["valid"], false);
    let run_dir = PathBuf::from(result["directory"].as_str().unwrap());
    let summary = json(&run_dir.join("summary.json"));
    assert_eq!(summary["valid"], false);
    assert_eq!(summary["fault"]["code"], "loop_panicked", "{summary}");
    assert!(
        summary["invalid_reasons"].to_string().contains("panicked"),
        "{summary}"
    );
    let report = json(&run_dir.join("report.json"));
    assert_eq!(report["valid"], false);
    assert!(report["steps"].as_u64().unwrap() >= 2000, "{report}");
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

/// A lock-step service that requires the safety gateway: `arm` refused without its token, its
/// loss during a run an E-stop (latched); an E-stop sample during a lock-step run ramps down
/// at the E-stop's deceleration and ends in category 1, as in real time.
#[test]
fn a_lockstep_service_requires_its_gateway_and_honours_the_estop() {
    let dir = scratch("serve-gateway");
    let bed = "sv8";
    let (mut service, endpoint) =
        serve_with(&dir, bed, "lockstep", "[safety]\nrequire_gateway = true\n");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim(bed, &endpoint, &[]);
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let (heard, _subs) = Heard::listen(&session, bed);
    let test = test_config(&dir, "cruise", CRUISE, 1000.0);
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    let no_gateway = refused(&ctl(bed, &endpoint, &["arm"]), "safety gateway");
    assert!(
        no_gateway["error"]
            .as_str()
            .unwrap()
            .contains("require_gateway = true"),
        "{no_gateway}"
    );
    // The gateway comes: arm, start; it goes at 14 s of test time: an E-stop.
    let gateway =
        ptb_zenoh::liveliness::declare(&session, &ptb_protocol::keys::safety_liveliness(bed))
            .unwrap();
    arm_when_ready(bed, &endpoint);
    let from = heard.setpoints().len();
    ok(&ctl(bed, &endpoint, &["start"]));
    heard.wait_for_test_time(from, 14.0, Duration::from_secs(60));
    drop(gateway);
    let status = wait_for(bed, &endpoint, "FAULTED", Duration::from_secs(30));
    assert!(status["estop_latched"].as_bool().unwrap(), "{status}");
    assert!(
        alarm_codes(&status).contains(&"safety_gateway_lost".to_owned()),
        "{status}"
    );
    assert!(heard.ended_powered_off(), "category 1");
    let summary = last_summary(&status);
    assert_eq!(summary["fault"]["code"], "safety_gateway_lost", "{summary}");
    refused(&ctl(bed, &endpoint, &["arm"]), "the E-stop is latched");
    ok(&ctl(bed, &endpoint, &["reset"]));

    // An E-stop sample during a lock-step run.
    let _gateway =
        ptb_zenoh::liveliness::declare(&session, &ptb_protocol::keys::safety_liveliness(bed))
            .unwrap();
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    arm_when_ready(bed, &endpoint);
    let from = heard.setpoints().len();
    ok(&ctl(bed, &endpoint, &["start"]));
    heard.wait_for_test_time(from, 14.0, Duration::from_secs(60));
    let before = heard.setpoints().len();
    estop(&session, bed);
    let status = wait_for(bed, &endpoint, "FAULTED", Duration::from_secs(30));
    let summary = last_summary(&status);
    assert_eq!(summary["fault"]["code"], "estop", "{summary}");
    assert_eq!(summary["stop_category"], 1);
    heard.assert_category_1_ramp(before, stop_decels(&test).1);
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
}

/// The daemon's resident memory, kB (`VmRSS` of /proc/<pid>/status).
fn rss_kb(process: &Proc) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", process.0.id())).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS")
}

/// What a query to `key` with `payload` got within 3 s: `Ok(Some(reply))`, `Ok(None)` for no
/// reply at all, `Err` for an error reply.
fn query_raw(
    session: &zenoh::Session,
    key: &str,
    payload: &str,
) -> Result<Option<String>, ptb_zenoh::query::AskError> {
    ptb_zenoh::query::ask(session, key, payload, Duration::from_secs(3))
}

/// A real-time run of 35 s at 1 kHz in a service of its own; `during` runs 5 s into it with the
/// service process and a session of a client. Returns the run's `last_result` and the
/// summary's loop statistics.
fn realtime_run_with<K>(
    name: &str,
    bed: &str,
    during: impl FnOnce(&Proc, &zenoh::Session, &str) -> K,
) -> (Value, Value) {
    let dir = scratch(name);
    let (mut service, endpoint) = serve(&dir, bed, "realtime");
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let _bed = bed_sim(
        bed,
        &endpoint,
        &["--clock", "realtime", "--setpoint-timeout-s", "0.5"],
    );
    let schedule = "time_s,speed_kmh,gradient_percent\n0,0,0\n5,0,0\n20,50,0\n35,0,0\n";
    let test = test_config(&dir, "bounded", schedule, 1000.0);
    ok(&ctl(bed, &endpoint, &["load", test.to_str().unwrap()]));
    arm_when_ready(bed, &endpoint);
    ok(&ctl(bed, &endpoint, &["start"]));
    let deadline = Instant::now() + Duration::from_secs(20);
    while wait_for(bed, &endpoint, "RUNNING", Duration::from_secs(5))["test_time_s"]
        .as_f64()
        .unwrap()
        < 5.0
    {
        assert!(Instant::now() < deadline, "the run never reached 5 s");
        std::thread::sleep(Duration::from_millis(100));
    }
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    // What `during` returns is kept to the end of the run (monitors attached, say).
    let _kept = during(&service, &session, &endpoint);
    let status = wait_for(bed, &endpoint, "FINISHED", Duration::from_secs(60));
    let result = status["last_result"].clone();
    let run_dir = PathBuf::from(result["directory"].as_str().unwrap());
    let stats = json(&run_dir.join("summary.json"))["loop"].clone();
    service.signal(libc::SIGTERM);
    assert!(service.wait(Duration::from_secs(20)).success());
    (result, stats)
}

/// The oversized queries of issue 21 during a run: 16 MiB to `status` and to `control`
/// (dropped by Zenoh's transport at `MAX_MESSAGE_SIZE_BYTES`: no reply), one byte over the
/// control request's bound (refused by the queryable before it is read, counted), 32 status
/// queries at once (each answered, or refused "busy"); the daemon's RSS grows by the returned
/// kB.
fn oversized_queries(service: &Proc, session: &zenoh::Session, bed: &str) -> u64 {
    let status_key = ptb_protocol::keys::daemon_status(bed);
    let control_key = ptb_protocol::keys::daemon_control(bed);
    let before = rss_kb(service);
    for key in [&status_key, &control_key] {
        assert!(
            matches!(query_raw(session, key, &" ".repeat(16 << 20)), Ok(None)),
            "16 MiB to {key}: dropped"
        );
    }
    let over = ptb_protocol::MAX_CONTROL_REQUEST_BYTES + 1;
    match query_raw(session, &control_key, &" ".repeat(over)) {
        Err(ptb_zenoh::query::AskError::Refused { key, reason }) => {
            assert_eq!(key, control_key);
            assert_eq!(
                reason,
                format!(
                    "control request: a query payload of {over} bytes is refused: at most {} bytes",
                    ptb_protocol::MAX_CONTROL_REQUEST_BYTES
                )
            );
        }
        other => panic!("{other:?}"),
    }
    let grown_kb = rss_kb(service).saturating_sub(before);
    let status: Value = serde_json::from_str(
        &ptb_zenoh::query::ask(session, &status_key, "", Duration::from_secs(3))
            .unwrap()
            .expect("a status reply"),
    )
    .unwrap();
    valid(&status, "status-reply.schema.json");
    assert_eq!(status["state"], "RUNNING", "{status}");
    assert_eq!(status["refused_queries"], 1, "{status}");
    grown_kb
}

/// Bounded inputs (issue 21, item 1): during a real-time run, queries of 16 MiB to `status`
/// and `control` are dropped and one over the control bound is refused; the daemon's RSS grows
/// by less than 10 MB and the run finishes valid.
#[test]
fn oversized_queries_during_a_realtime_run_change_nothing() {
    let bed = "bd1";
    let mut grown_kb = 0;
    let (result, stats) = realtime_run_with("serve-bounded", bed, |service, session, _| {
        grown_kb = oversized_queries(service, session, bed);
    });
    assert!(grown_kb < 10_000, "RSS grew by {grown_kb} kB");
    assert_eq!(result["state"], "FINISHED", "{result}");
    assert_eq!(result["valid"], true, "{result}");
    assert_eq!(result["completed"], true, "{result}");
    assert!(stats["steps"].as_u64().unwrap() >= 35_000, "{stats}");
}

/// What monitors cost the loop (issue 24): missed deadlines with nothing attached, with 5
/// monitors, and with `ptbd web` serving 5 browsers.
#[test]
#[ignore = "a measurement for the closing note: cargo test -p ptbd --test serve -- --ignored --nocapture"]
fn measure_missed_deadlines_with_0_and_5_monitors() {
    // Rounds side by side, each attached from 5 s of test time to the end of the run: nothing;
    // 5 sessions that watch as `ptbd monitor` does (the daemon's view and loop statistics, a
    // status query every 500 ms); a `ptbd web` process with 5 clients reading its event stream.
    let bed = "bd5";
    for round in 0..3 {
        for attached in ["nothing", "5 monitors", "ptbd web + 5 browsers"] {
            let (result, stats) = realtime_run_with("serve-monitors", bed, |_, _, endpoint| {
                let kept: Box<dyn std::any::Any> = match attached {
                    "5 monitors" => Box::new(
                        (0..5)
                            .map(|_| {
                                let session =
                                    ptb_zenoh::open(&ZenohConfig::connecting(
                                        vec![endpoint.into()],
                                    ))
                                    .unwrap();
                                let watch = ptbd::monitor::watch::start(
                                    &session,
                                    Duration::from_millis(500),
                                )
                                .unwrap();
                                (session, watch)
                            })
                            .collect::<Vec<_>>(),
                    ),
                    "ptbd web + 5 browsers" => Box::new(WebClients::start(endpoint, 5)),
                    _ => Box::new(()),
                };
                kept
            });
            println!(
                "round {round}, {attached}: valid {}, {} missed of {} steps, jitter p99 {} µs",
                result["valid"],
                stats["missed_deadlines"],
                stats["steps"],
                stats["jitter_us"]["p99"],
            );
        }
    }
}

/// A `ptbd web` process and clients reading its event stream; when dropped it prints the
/// server's RSS and CPU time and the bytes each client read.
struct WebClients {
    web: Proc,
    started: Instant,
    readers: Vec<std::thread::JoinHandle<u64>>,
}

impl WebClients {
    fn start(endpoint: &str, clients: usize) -> Self {
        let (web, url) = common::web(endpoint);
        let address = url
            .trim_start_matches("http://")
            .trim_end_matches('/')
            .to_owned();
        let readers = (0..clients)
            .map(|_| {
                let address = address.clone();
                std::thread::spawn(move || {
                    use std::io::{Read, Write};
                    let mut stream = std::net::TcpStream::connect(&address).unwrap();
                    write!(stream, "GET /events HTTP/1.1\r\nHost: {address}\r\n\r\n").unwrap();
                    let (mut buffer, mut total) = ([0u8; 4096], 0u64);
                    while let Ok(n @ 1..) = stream.read(&mut buffer) {
                        total += n as u64;
                    }
                    total
                })
            })
            .collect();
        Self {
            web,
            started: Instant::now(),
            readers,
        }
    }
}

impl Drop for WebClients {
    fn drop(&mut self) {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.web.0.id())).unwrap();
        let fields: Vec<&str> = stat.rsplit(") ").next().unwrap().split(' ').collect();
        // utime and stime (fields 14 and 15 of /proc/<pid>/stat), in clock ticks of 10 ms.
        let cpu_s =
            (fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap()) / 100.0;
        let wall_s = self.started.elapsed().as_secs_f64();
        println!(
            "ptbd web: RSS {} kB, CPU {cpu_s:.2} s in {wall_s:.1} s ({:.1} %)",
            rss_kb(&self.web),
            100.0 * cpu_s / wall_s
        );
        let _ = self.web.0.kill();
        let read: Vec<u64> = self.readers.drain(..).map(|r| r.join().unwrap()).collect();
        println!("ptbd web: bytes read by each client {read:?}");
    }
}

/// The figures behind the test above: missed deadlines and the RSS change with and without
/// the oversized queries.
#[test]
#[ignore]
fn measure_missed_deadlines_with_and_without_oversized_queries() {
    let bed = "bd2";
    for queries in [false, true] {
        let mut grown_kb = 0;
        let (result, stats) =
            realtime_run_with("serve-bounded-measure", bed, |service, session, _| {
                if queries {
                    grown_kb = oversized_queries(service, session, bed);
                }
            });
        println!(
            "oversized queries {}: valid {}, {} missed of {} steps, jitter p99 {} µs, RSS +{grown_kb} kB",
            if queries { "on" } else { "off" },
            result["valid"],
            stats["missed_deadlines"],
            stats["steps"],
            stats["jitter_us"]["p99"],
        );
    }
}

/// `load` confined (issue 21, item 2): a configuration and every file it names must resolve
/// inside `[run] tests_dir` or `cycles_dir`, be a regular file and of bounded size; every
/// refusal names the path, the field and the rule, never the file's content, and a FIFO does
/// not block the service.
#[test]
fn load_reads_only_bounded_regular_files_inside_its_directories() {
    let dir = scratch("serve-confined");
    let tests = dir.join("tests");
    std::fs::create_dir_all(&tests).unwrap();
    let bed = "bd3";
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "[bed]\nid = {bed:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:0\"]\n[run]\nclock = \"lockstep\"\n\
             data_dir = \"data\"\ntests_dir = \"tests\"\ncycles_dir = \"{CONFIGS}/cycles\"\n"
        ),
    )
    .unwrap();
    let marker = "ptbd-secret-4711";
    let mut command = serve_command(&config);
    command.env("PTBD_TEST_MARKER", marker);
    let (_service, endpoint) = listening(command);
    wait_for(bed, &endpoint, "IDLE", Duration::from_secs(20));
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let control = ptb_protocol::keys::daemon_control(bed);
    let load = |request: Value| -> Value {
        let text = ptb_zenoh::query::ask(
            &session,
            &control,
            &request.to_string(),
            Duration::from_secs(5),
        )
        .unwrap()
        .expect("an answer within 5 s");
        let v: Value = serde_json::from_str(&text).unwrap();
        valid(&v, "control-reply.schema.json");
        assert!(!text.contains(marker), "{text}");
        v
    };
    let by_path = |path: &str| load(serde_json::json!({"command": "load", "config": path}));
    let inline = |toml: &str| load(serde_json::json!({"command": "load", "config_toml": toml}));
    let tests_c = std::fs::canonicalize(&tests).unwrap();
    let outside = |field: &str, path: &str, to: &str| {
        format!(
            "{field} = {path:?} resolves to {to}: outside the directories a test may name, \
             run.tests_dir ({}) and run.cycles_dir ({})",
            tests_c.display(),
            std::fs::canonicalize(format!("{CONFIGS}/cycles"))
                .unwrap()
                .display()
        )
    };
    // Outside: the daemon's environment, a walk up, a symlink out.
    std::os::unix::fs::symlink("/etc/passwd", tests.join("passwd.toml")).unwrap();
    for (path, to) in [
        ("../../../../../../etc/passwd", "/etc/passwd"),
        ("passwd.toml", "/etc/passwd"),
    ] {
        let v = by_path(path);
        assert_eq!(
            (&v["ok"], &v["state"]),
            (&Value::Bool(false), &Value::from("IDLE"))
        );
        assert_eq!(v["error"], outside("config", path, to), "{v}");
    }
    let v = by_path("/proc/self/environ");
    let error = v["error"].as_str().unwrap();
    assert!(
        error.starts_with("config = \"/proc/self/environ\" resolves to /proc/")
            && error.contains("/environ: outside the directories a test may name"),
        "{v}"
    );
    // Inside, but no regular file of bounded size: a FIFO (refused at once, the service goes
    // on), a 100 MB file, a device reached through a symlink.
    let fifo = tests.join("fifo.toml");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let asked = Instant::now();
    assert_eq!(
        by_path("fifo.toml")["error"],
        format!(
            "config: {} is a FIFO: only a regular file is read",
            tests_c.join("fifo.toml").display()
        )
    );
    assert!(asked.elapsed() < Duration::from_secs(5));
    let big = tests.join("big.toml");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(100_000_000)
        .unwrap();
    assert_eq!(
        by_path("big.toml")["error"],
        format!(
            "config: {} has 100000000 bytes: at most 262144 bytes are read",
            tests_c.join("big.toml").display()
        )
    );
    // A file that is no configuration: where, never what.
    std::fs::write(tests.join("notes.toml"), format!("{marker} here\n")).unwrap();
    let v = by_path("notes.toml");
    let error = v["error"].as_str().unwrap();
    assert!(
        error.starts_with("notes.toml: not a valid test configuration at line 1, column "),
        "{v}"
    );
    // The files a configuration names: its schedule, its rated-power result.
    let v = inline("rated_power_kw = 200\nschedule = \"../../../../../../etc/passwd\"\n");
    assert_eq!(
        v["error"],
        format!(
            "config_toml: {}",
            outside("schedule", "../../../../../../etc/passwd", "/etc/passwd")
        )
    );
    std::fs::write(tests.join("s.csv"), SCHEDULE).unwrap();
    std::os::unix::fs::symlink("/dev/zero", tests.join("zero.json")).unwrap();
    let v = inline(
        "rated_power_kw = 200\nschedule = \"s.csv\"\n[pretest]\nrated_power_result = \"zero.json\"\n",
    );
    assert_eq!(
        v["error"],
        format!(
            "config_toml: {}",
            outside("pretest.rated_power_result", "zero.json", "/dev/zero")
        )
    );
    let fifo_csv = tests.join("fifo.csv");
    let c = std::ffi::CString::new(fifo_csv.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let v = inline("rated_power_kw = 200\nschedule = \"fifo.csv\"\ncertification = false\n");
    assert_eq!(
        v["error"],
        format!(
            "config_toml: schedule: schedule file: {} is a FIFO: only a regular file is read",
            tests_c.join("fifo.csv").display()
        )
    );
    // What is inside loads: a test by path naming its schedule beside it, and one naming a
    // shipped cycle.
    std::fs::write(
        tests.join("ok.toml"),
        "rated_power_kw = 200\nschedule = \"s.csv\"\ncertification = false\n",
    )
    .unwrap();
    let v = by_path("ok.toml");
    assert_eq!(
        (&v["ok"], &v["state"]),
        (&Value::Bool(true), &Value::from("LOADED")),
        "{v}"
    );
    let v = inline(&format!(
        "rated_power_kw = 200\nschedule = \"{CONFIGS}/cycles/cwtvc.csv\"\ncertification = false\n"
    ));
    assert_eq!(v["ok"], true, "{v}");
}

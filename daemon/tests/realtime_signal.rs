//! A real `ptbd run --clock realtime` process against a real-time bed on Zenoh, stopped by a
//! real SIGTERM: the controlled stop (SAFE_STOP set-points down the ramp, which the bed obeys),
//! the recording finalised, the summary written and saying the run was interrupted, exit 0;
//! and the recording replays bit for bit. Killed (SIGKILL), it loses at most the chunk being
//! filled; on a disk that fills during the run, it stops within a chunk of the last data that
//! reached the disk.

mod common;

use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bed_sim::realtime::RealtimeOptions as BedOptions;
use common::{json, ptbd, scratch};
use ptb_protocol::RunPhase;
use ptb_zenoh::ZenohConfig;
use ptbd_record::reader;

const HYBRID: &str = include_str!("../../configs/bed-sim/parallel-hybrid.toml");

/// One real-time process at a time: they measure the machine.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A real-time bed `bed` listening on a loopback endpoint, and a run configuration for it
/// that connects to the bed and to `watcher` if given (peers do not route for others).
fn bed_and_config(
    out: &std::path::Path,
    bed: &str,
    watcher: Option<&str>,
) -> (
    bed_sim_node::spawn::EmbeddedBed<bed_sim_node::realtime::RealtimeStats>,
    std::path::PathBuf,
) {
    let endpoint = ptb_zenoh::loopback_endpoint().unwrap();
    let embedded = bed_sim_node::spawn::realtime(
        &bed_sim::BedConfig::from_toml_str(HYBRID).unwrap(),
        &ZenohConfig::listening(vec![endpoint.clone()]),
        bed,
        &BedOptions {
            // A stall of this VM (60-170 ms seen) must not end the run on the bed: its own
            // timeout is tested exactly on the Pair harness.
            setpoint_timeout_s: 0.5,
            ..BedOptions::default()
        },
    )
    .unwrap();
    let connect: Vec<String> = std::iter::once(endpoint)
        .chain(watcher.map(str::to_owned))
        .collect();
    let config = out.join("run.toml");
    std::fs::write(
        &config,
        format!(
            "rated_power_kw = 200\nschedule = \"cwtvc\"\n[loop]\nrate_hz = 1000\n[bed]\nid = {bed:?}\n\
             [zenoh]\nlisten = []\nconnect = {connect:?}\n\
             # A stall of this VM must not fire the watchdog: the path out is tested here.\n\
             [realtime]\nmax_measurement_age_ms = 1000\n"
        ),
    )
    .unwrap();
    (embedded, config)
}

/// Every set-point the daemon sent, as a watcher saw them.
type Setpoints = Arc<Mutex<Vec<ptb_protocol::DynoSetpoint>>>;

/// [`bed_and_config`] for bed `bed`, with a watcher session the daemon connects to and the
/// set-points it sees; the session and its subscriber watch as long as they are kept.
fn watched_bed(
    out: &std::path::Path,
    bed: &str,
) -> (
    bed_sim_node::spawn::EmbeddedBed<bed_sim_node::realtime::RealtimeStats>,
    std::path::PathBuf,
    Setpoints,
    (zenoh::Session, zenoh::pubsub::Subscriber<()>),
) {
    let watcher = ptb_zenoh::loopback_endpoint().unwrap();
    let session = ptb_zenoh::open(&ZenohConfig::listening(vec![watcher.clone()])).unwrap();
    let (embedded, config) = bed_and_config(out, bed, Some(&watcher));
    let setpoints = Setpoints::default();
    let subscriber = {
        let setpoints = setpoints.clone();
        ptb_zenoh::subscribe::<ptb_protocol::DynoSetpoint>(&session, bed, move |s| {
            setpoints.lock().unwrap().extend(s);
        })
        .unwrap()
    };
    (embedded, config, setpoints, (session, subscriber))
}

/// `ptbd run --clock realtime` of `config` for up to `duration_s`, into `out`.
fn run_realtime(config: &std::path::Path, out: &std::path::Path, duration_s: &str) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_ptbd"));
    command
        .args(["run", "--config", config.to_str().unwrap()])
        .args(["--clock", "realtime", "--duration-s", duration_s])
        .args(["--out", out.to_str().unwrap()]);
    command
}

/// Waits for `child` to exit after it was told to stop (at most 30 s).
fn exit_status(child: &mut std::process::Child) -> std::process::ExitStatus {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(
            Instant::now() < deadline,
            "ptbd did not end when told to stop"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_panic_of_the_loop_still_sends_the_controlled_stop() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("rt-panic");
    let (bed, config, setpoints, _watcher) = watched_bed(&out, "pan");
    let o = run_realtime(&config, &out, "60")
        .env("PTBD_TEST_PANIC_AT_STEP", "12000")
        .output()
        .unwrap();
    let bed = bed.finish().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("the real-time loop panicked; the controlled stop (category 1) was sent"),
        "{stderr}"
    );
    // The ramp went out after the panic: SAFE_STOP set-points, falling, down to 0.
    let sent = setpoints.lock().unwrap().clone();
    let stop: Vec<_> = sent
        .iter()
        .filter(|s| s.mode == ptb_protocol::SetpointMode::SafeStop)
        .collect();
    assert!(stop.len() > 400, "{} SAFE_STOP set-points", stop.len());
    let first = sent
        .iter()
        .position(|s| s.mode == ptb_protocol::SetpointMode::SafeStop)
        .unwrap();
    assert_eq!(
        sent[first].header.sequence_number,
        sent[first - 1].header.sequence_number + 1
    );
    // From the last set-point, within one step of it, and never faster than the safe stop's
    // 2 m/s² (14 rad/s² at the shaft): the ramp, not a jump.
    let v0 = sent[first - 1].speed_rad_s;
    assert!(v0 > 5.0, "moving at the panic: {v0}");
    assert!(
        (0.0..=0.3).contains(&(v0 - stop[0].speed_rad_s)),
        "{v0} -> {:?}",
        stop[0]
    );
    for w in stop.windows(2) {
        let dt_s = (w[1].header.publish_time_ns - w[0].header.publish_time_ns) as f64 * 1e-9;
        let dv = w[0].speed_rad_s - w[1].speed_rad_s;
        assert!(
            dv >= 0.0 && dv <= 14.0 * dt_s + 0.02,
            "{dv} rad/s in {dt_s} s: {w:?}"
        );
    }
    assert_eq!(stop.last().unwrap().speed_rad_s, 0.0);
    // Category 1: the last set-point is the power-off, one IDLE after the ramp and the hold.
    let last = sent.last().unwrap();
    assert_eq!(
        (last.mode, last.speed_rad_s),
        (ptb_protocol::SetpointMode::Idle, 0.0)
    );
    assert!(bed.safe_stops >= 1, "the bed obeyed them: {bed:?}");
    // The recording was finalised and holds the steps before the panic.
    let rec = reader::read(&std::fs::read(out.join("recording.mcap")).unwrap()).unwrap();
    assert_eq!(rec.steps.len(), 12_000);
    // The summary is written from the recording: the 12 s driven, invalid, and why.
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["valid"], false);
    assert_eq!(summary["completed"], false);
    assert_eq!(summary["duration_s"], 12.0, "{summary:#}");
    let reasons = summary["invalid_reasons"].to_string();
    assert!(reasons.contains("the real-time loop panicked"), "{reasons}");
    assert_eq!(summary["fault"]["code"], "loop_panicked", "{summary:#}");
}

#[test]
fn sigterm_ramps_down_finalises_the_recording_and_writes_the_summary() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("rt-sigterm");
    let (bed, config) = bed_and_config(&out, "sig", None);
    let mut child = run_realtime(&config, &out, "120").spawn().unwrap();
    // Into the cycle: the C-WTVC moves from 10 s on.
    std::thread::sleep(Duration::from_secs(15));
    // SAFETY: signalling our own child process.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    let status = exit_status(&mut child);
    let bed = bed.finish().unwrap();
    assert!(status.success(), "{status:?}");

    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["valid"], false);
    let reasons = summary["invalid_reasons"].to_string();
    assert!(reasons.contains("interrupted by a signal"), "{reasons}");
    assert!(summary["fault"].is_null(), "a stop, not a fault: {summary}");
    let steps = summary["steps"].as_u64().unwrap();
    assert!((5_000..120_000).contains(&steps), "{steps} steps");
    assert_eq!(summary["recording"]["dropped"], 0);
    // The bed obeyed the daemon's SAFE_STOP set-points: a safe stop, commanded.
    // (A stall of this VM longer than its 100 ms set-point timeout would add one of its own.)
    assert!(bed.safe_stops >= 1, "{bed:?}");

    // The recording is finalised: readable as it is, with the stop in its states.
    let recording = out.join("recording.mcap");
    let rec = reader::read(&std::fs::read(&recording).unwrap()).unwrap();
    assert_eq!(rec.steps.len() as u64, steps);
    assert!(rec.states.iter().any(|s| s.phase == RunPhase::Stopping));
    assert_eq!(rec.states.last().unwrap().phase, RunPhase::Stopped);
    let o = ptbd(&[
        "report",
        recording.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&out.join("report.json"))["steps"], steps);
    // Re-simulated from the recording: identical, bit for bit.
    let o = ptbd(&["replay", recording.to_str().unwrap()]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(String::from_utf8_lossy(&o.stdout).starts_with("identical"));
}

#[test]
fn an_estop_sample_stops_a_realtime_process_at_once() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("rt-estop");
    // The lab's safety gateway: a session the daemon connects to.
    let gateway = ptb_zenoh::loopback_endpoint().unwrap();
    let session = ptb_zenoh::open(&ZenohConfig::listening(vec![gateway.clone()])).unwrap();
    let (bed, config) = bed_and_config(&out, "est", Some(&gateway));
    let mut child = run_realtime(&config, &out, "120").spawn().unwrap();
    std::thread::sleep(Duration::from_secs(12));
    use zenoh::Wait;
    session
        .put(ptb_protocol::keys::safety_estop("est"), "stop")
        .wait()
        .unwrap();
    let status = exit_status(&mut child);
    bed.finish().unwrap();
    assert!(status.success(), "{status:?}");
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["valid"], false);
    assert_eq!(summary["fault"]["code"], "estop", "{summary}");
    assert_eq!(
        summary["fault"]["message"],
        "E-stop from the safety gateway"
    );
    assert_eq!(summary["stop_category"], 1, "an E-stop ends in category 1");
    let steps = summary["steps"].as_u64().unwrap();
    assert!((5_000..120_000).contains(&steps), "{steps}");
}

/// SIGKILL of the daemon mid-run: the bed ramps the dyno down on its own when the daemon's
/// token goes, ends the run, and neither the killed run's stray set-points nor a new run
/// without a daemon's token move it again.
#[test]
fn a_killed_daemon_leaves_the_bed_stopped_and_stray_setpoints_do_not_move_it() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("rt-kill-daemon");
    let bed_endpoint = ptb_zenoh::loopback_endpoint().unwrap();
    let bed = bed_sim_node::spawn::realtime(
        &bed_sim::BedConfig::from_toml_str(HYBRID).unwrap(),
        &ZenohConfig::listening(vec![bed_endpoint.clone()]),
        "kill",
        &BedOptions {
            // A stall of this VM (60-170 ms seen) must not end the run on the bed: its own
            // timeout is tested exactly on the Pair harness.
            setpoint_timeout_s: 0.5,
            ..BedOptions::default()
        },
    )
    .unwrap();
    // The watcher talks to the bed directly: its measurements, and stray set-points.
    let session = ptb_zenoh::open(&ZenohConfig::connecting(vec![bed_endpoint.clone()])).unwrap();
    type Seen = std::sync::Arc<std::sync::Mutex<Vec<(Instant, ptb_protocol::DynoMeasurement)>>>;
    let seen: Seen = Default::default();
    let _watch = {
        let seen = seen.clone();
        ptb_zenoh::subscribe::<ptb_protocol::DynoMeasurement>(&session, "kill", move |m| {
            seen.lock().unwrap().push((Instant::now(), m.unwrap()));
        })
        .unwrap()
    };
    let latest = || seen.lock().unwrap().last().map(|(_, m)| *m);
    let config = out.join("run.toml");
    std::fs::write(
        &config,
        format!(
            "rated_power_kw = 200\nschedule = \"cwtvc\"\n[loop]\nrate_hz = 1000\n[bed]\nid = \"kill\"\n\
             [zenoh]\nlisten = []\nconnect = [{bed_endpoint:?}]\n[realtime]\nmax_measurement_age_ms = 1000\n"
        ),
    )
    .unwrap();
    let mut child = run_realtime(&config, &out, "120").spawn().unwrap();
    // Kill it once the bed follows its run at speed.
    let deadline = Instant::now() + Duration::from_secs(40);
    let run_id = loop {
        if let Some(m) = latest().filter(|m| m.run_id != 0 && m.speed_rad_s > 5.0) {
            break m.run_id;
        }
        assert!(Instant::now() < deadline, "no run at speed: {:?}", latest());
        std::thread::sleep(Duration::from_millis(20));
    };
    child.kill().unwrap();
    child.wait().unwrap();
    let killed = Instant::now();
    // The bed's own stop: at 20 rad/s² from at most 30 rad/s, still within 3 s; the run ended.
    std::thread::sleep(Duration::from_secs(3));
    let after = latest().unwrap();
    assert_eq!(after.run_id, 0, "the run ended: {after:?}");
    assert!(after.speed_rad_s.abs() < 0.5, "{after:?}");
    let at_kill: Vec<_> = seen
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, _)| *t >= killed)
        .map(|(_, m)| m.speed_rad_s)
        .collect();
    assert!(at_kill[0] > 3.0, "moving when killed: {}", at_kill[0]);
    // Stray set-points: the killed run's (late ones), then a new run's without a daemon's token.
    let mut stray = ptb_zenoh::publisher::<ptb_protocol::DynoSetpoint>(&session, "kill").unwrap();
    let strays = Instant::now();
    for (k, run) in (0..1000u64).map(|k| (k, if k < 500 { run_id } else { run_id + 1 })) {
        stray
            .put(&ptb_protocol::DynoSetpoint {
                header: ptb_protocol::Header::new(1_000_000 + k, 0),
                test_time_s: 60.0,
                speed_rad_s: 20.0,
                acceleration_rad_s2: 0.0,
                hold_s: 1e-3,
                mode: ptb_protocol::SetpointMode::Speed,
                run_id: run,
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(Duration::from_millis(200));
    let during: Vec<_> = seen
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, _)| *t >= strays)
        .map(|(_, m)| *m)
        .collect();
    let stats = bed.finish().unwrap();
    assert!(during.len() > 500, "{} measurements", during.len());
    assert!(
        during
            .iter()
            .all(|m| m.run_id == 0 && m.speed_rad_s.abs() < 0.5),
        "the dyno moved: {:?}",
        during.iter().map(|m| m.speed_rad_s).fold(0.0, f64::max)
    );
    // The killed run's set-points were refused as the ended run's; one safe stop (the bed's).
    assert!(stats.other_run >= 450, "{stats:?}");
    assert_eq!(stats.safe_stops, 1, "{stats:?}");
}

/// `ptbd recover` of `out/recording.mcap` into `out/recovered.mcap`: the parts it skipped and
/// the recording recovered, whose steps are asserted to be 0, 1, 2, … .
fn recovered(out: &std::path::Path) -> (Vec<String>, reader::Recording) {
    let fixed = out.join("recovered.mcap");
    let (skipped, _) = common::recover(&out.join("recording.mcap"), &fixed);
    let rec = reader::read(&std::fs::read(&fixed).unwrap()).unwrap();
    assert!(rec
        .steps
        .iter()
        .enumerate()
        .all(|(i, r)| r.step == i as u64));
    (skipped, rec)
}

/// The steps a chunk of the recording holds at 1 kHz at the most (one second), and what this
/// VM's stalls and the last sync may add.
const CHUNK_STEPS: u64 = 1000;
const SLACK_STEPS: u64 = 1000;

#[test]
fn a_killed_process_loses_at_most_the_chunk_being_filled() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("rt-kill");
    let (bed, config, setpoints, _watcher) = watched_bed(&out, "kil");
    let mut child = run_realtime(&config, &out, "120").spawn().unwrap();
    std::thread::sleep(Duration::from_secs(12));
    // The newest set-point the daemon sent: one per step.
    let sent_before_kill = setpoints
        .lock()
        .unwrap()
        .iter()
        .map(|s| s.header.sequence_number)
        .max()
        .unwrap_or(0);
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run ended before the kill (a stall of this VM beyond the watchdog?): {:?}",
        std::fs::read_to_string(out.join("summary.json"))
    );
    child.kill().unwrap(); // SIGKILL: no handler, no finalisation
    child.wait().unwrap();
    bed.finish().unwrap();
    assert!(sent_before_kill > 5_000, "{sent_before_kill} set-points");
    assert!(!out.join("summary.json").exists());

    let (skipped, rec) = recovered(&out);
    // At most the chunk being filled is lost: it is the one part skipped (none when the kill
    // fell between two chunks), and the steps recovered reach to within a chunk of the kill.
    assert!(skipped.len() <= 1, "{skipped:?}");
    assert!(
        skipped
            .iter()
            .all(|s| s.contains("a chunk the writer never completed")),
        "{skipped:?}"
    );
    let steps = rec.steps.len() as u64;
    assert!(
        steps <= sent_before_kill + 1 && steps + CHUNK_STEPS + SLACK_STEPS >= sent_before_kill,
        "{steps} steps recovered of {sent_before_kill} sent before the kill"
    );
    // What survived replays bit for bit, and its report is never VALID.
    let recording = out.join("recovered.mcap");
    let o = ptbd(&["replay", recording.to_str().unwrap()]);
    assert!(
        String::from_utf8_lossy(&o.stdout).starts_with(&format!("identical: {steps} steps")),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    common::report_to(&recording, &out);
    let report = json(&out.join("report.json"));
    assert_eq!(report["valid"], false);
    assert!(report["invalid_reasons"]
        .to_string()
        .contains("the writer never finished the file"));
}

/// A file may grow to this many bytes: the disk is full after some seconds of the run.
const DISK_BYTES: u64 = 1_500_000;

#[test]
fn a_disk_that_fills_during_the_run_stops_it_within_a_chunk() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch("rt-full");
    let (bed, config) = bed_and_config(&out, "ful", None);
    let mut command = run_realtime(&config, &out, "120");
    // The disk fills at DISK_BYTES: the kernel fails every write past it (EFBIG; its signal
    // ignored, as a full disk's ENOSPC sends none).
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        command.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: DISK_BYTES,
                rlim_max: DISK_BYTES,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        })
    };
    let o = command.output().unwrap();
    bed.finish().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("File too large"), "{stderr}");
    assert!(std::fs::metadata(out.join("recording.mcap")).unwrap().len() <= DISK_BYTES);

    // Met during the run: a fault at that step, the controlled stop, an invalid summary.
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["completed"], false);
    assert_eq!(summary["valid"], false);
    let event = &summary["fault"];
    assert_eq!(event["code"], "recording_failed");
    assert_eq!(
        event["message"], "the recording failed (nothing more reaches its file)",
        "{summary}"
    );
    let stopped_at = event["step"].as_u64().unwrap();
    // Within a chunk of the last steps on the disk.
    let (_, rec) = recovered(&out);
    let on_disk = rec.steps.len() as u64;
    assert!(on_disk > 1_000, "{on_disk} steps on the disk");
    assert!(
        stopped_at >= on_disk && stopped_at <= on_disk + CHUNK_STEPS + SLACK_STEPS,
        "stopped at step {stopped_at}, {on_disk} steps on the disk"
    );
}

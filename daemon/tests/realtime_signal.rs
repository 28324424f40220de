//! A real `ptbd run --clock realtime` process against a real-time bed on Zenoh, stopped by a
//! real SIGTERM: the controlled stop (SAFE_STOP set-points down the ramp, which the bed obeys),
//! the recording finalised, the summary written and saying the run was interrupted, exit 0;
//! and the recording replays bit for bit. Killed (SIGKILL), it loses at most the chunk being
//! filled; on a disk that fills during the run, it stops within a chunk of the last data that
//! reached the disk.

mod common;

use ptb_zenoh::loopback::Role;
use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bed_sim::realtime::BedOptions;
use common::{json, ptbd, scratch};
use ptb_protocol::RunPhase;
use ptb_zenoh::ZenohConfig;
use ptbd_record::reader;

const HYBRID: &str = include_str!("../../configs/bed-sim/parallel-hybrid.toml");

/// One real-time process at a time: they measure the machine.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// One real-time run's rig: a real-time bed `bed` in this process, listening on a port the OS
/// chose; a watcher session (the test's, on a port of its own) that the daemon also connects
/// to, which sees the set-points the daemon sends and is where a safety gateway's E-stop comes
/// from (peers do not route for others); and the run configuration that connects to both.
struct Lab {
    watcher: zenoh::Session,
    bed: bed_sim_node::spawn::EmbeddedBed<bed_sim_node::realtime::RealtimeStats>,
    /// Where the bed listens.
    bed_endpoint: String,
    config: std::path::PathBuf,
    setpoints: Setpoints,
    _setpoints: zenoh::pubsub::Subscriber<()>,
}

/// Every set-point the daemon sent, as the watcher saw them.
type Setpoints = Arc<Mutex<Vec<ptb_protocol::DynoSetpoint>>>;

impl Lab {
    fn start(out: &std::path::Path, bed: &str) -> Lab {
        let (watcher, watch_endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
        let setpoints = Setpoints::default();
        let subscriber = {
            let setpoints = setpoints.clone();
            ptb_zenoh::subscribe::<ptb_protocol::DynoSetpoint>(&watcher, bed, move |s| {
                setpoints.lock().unwrap().extend(s);
            })
            .unwrap()
        };
        let embedded = bed_sim_node::spawn::realtime(
            &bed_sim::BedConfig::from_toml_str(HYBRID).unwrap(),
            &ZenohConfig::listening(vec![ptb_zenoh::loopback::ANY_LOOPBACK_PORT.into()]),
            bed,
            &BedOptions {
                // A stall of this VM (60-170 ms seen) must not end the run on the bed: its own
                // timeout is tested exactly on the Pair harness.
                setpoint_timeout_s: 0.5,
                ..BedOptions::default()
            },
        )
        .unwrap();
        let bed_endpoint = embedded.listening()[0].clone();
        let config = out.join("run.toml");
        std::fs::write(
            &config,
            format!(
                "rated_power_kw = 200\nschedule = \"cwtvc\"\n[loop]\nrate_hz = 1000\n[bed]\nid = {bed:?}\n\
                 [zenoh]\nlisten = []\nconnect = [{bed_endpoint:?}, {watch_endpoint:?}]\n\
                 # A stall of this VM (240 ms seen under a parallel build) must not fire the\n\
                 # watchdog or the echo-lag alarm: the path out is tested here.\n\
                 [realtime]\nmax_measurement_age_ms = 1000\n\
                 [limits]\necho_lag_setpoints = {{ warning = 20.0, alarm = 1000.0, persistence_ms = 0.0 }}\n"
            ),
        )
        .unwrap();
        Lab {
            watcher,
            bed: embedded,
            bed_endpoint,
            config,
            setpoints,
            _setpoints: subscriber,
        }
    }

    /// Waits (60 s at most) until the daemon's set-points reach test time `time_s`: the run
    /// is into the cycle.
    fn wait_for_test_time(&self, time_s: f64) {
        let deadline = Instant::now() + Duration::from_secs(60);
        let reached = || {
            self.setpoints
                .lock()
                .unwrap()
                .last()
                .is_some_and(|s| s.test_time_s >= time_s)
        };
        while !reached() {
            assert!(
                Instant::now() < deadline,
                "no set-point of test time {time_s} s within 60 s (last: {:?})",
                self.setpoints.lock().unwrap().last()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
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
    let lab = Lab::start(&out, "pan");
    let o = run_realtime(&lab.config, &out, "60")
        .env("PTBD_TEST_PANIC_AT_STEP", "12000")
        .output()
        .unwrap();
    let bed = lab.bed.finish().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("the real-time loop panicked; the controlled stop (category 1) was sent"),
        "{stderr}"
    );
    // The ramp went out after the panic: SAFE_STOP set-points, falling, down to 0.
    let sent = lab.setpoints.lock().unwrap().clone();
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
    let lab = Lab::start(&out, "sig");
    let mut child = run_realtime(&lab.config, &out, "120").spawn().unwrap();
    // Into the cycle: the C-WTVC moves from 10 s on.
    lab.wait_for_test_time(15.0);
    // SAFETY: signalling our own child process.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    let status = exit_status(&mut child);
    let bed = lab.bed.finish().unwrap();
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
    let lab = Lab::start(&out, "est");
    let mut child = run_realtime(&lab.config, &out, "120").spawn().unwrap();
    lab.wait_for_test_time(12.0);
    use zenoh::Wait;
    lab.watcher
        .put(ptb_protocol::keys::safety_estop("est"), "stop")
        .wait()
        .unwrap();
    let status = exit_status(&mut child);
    lab.bed.finish().unwrap();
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
    let lab = Lab::start(&out, "kill");
    // The test talks to the bed directly: its measurements, and stray set-points.
    let session =
        &ptb_zenoh::open(&ZenohConfig::connecting(vec![lab.bed_endpoint.clone()])).unwrap();
    type Seen = std::sync::Arc<std::sync::Mutex<Vec<(Instant, ptb_protocol::DynoMeasurement)>>>;
    let seen: Seen = Default::default();
    let _watch = {
        let seen = seen.clone();
        ptb_zenoh::subscribe::<ptb_protocol::DynoMeasurement>(session, "kill", move |m| {
            seen.lock().unwrap().push((Instant::now(), m.unwrap()));
        })
        .unwrap()
    };
    let latest = || seen.lock().unwrap().last().map(|(_, m)| *m);
    let mut child = run_realtime(&lab.config, &out, "120").spawn().unwrap();
    // Kill it once the bed follows its run at speed.
    let deadline = Instant::now() + Duration::from_secs(40);
    let run_id = loop {
        if let Some(m) = latest().filter(|m| m.run_id != 0 && m.speed_rad_s > 5.0) {
            break m.run_id;
        }
        assert!(Instant::now() < deadline, "no run at speed: {:?}", latest());
        std::thread::sleep(Duration::from_millis(20));
    };
    // The instant of the kill, not of its reaping: on a loaded machine `wait` may return
    // after the bed's own stop has already begun (or ended).
    let killed = Instant::now();
    child.kill().unwrap();
    child.wait().unwrap();
    // The bed's own stop: at 20 rad/s² from at most 30 rad/s, within 3 s; the run ended.
    let stopped = |m: &ptb_protocol::DynoMeasurement| m.run_id == 0 && m.speed_rad_s.abs() < 0.5;
    while !latest().is_some_and(|m| stopped(&m)) {
        assert!(
            killed.elapsed() < Duration::from_secs(3),
            "the bed did not stop on its own within 3 s of the kill: {:?}",
            latest()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let at_kill: Vec<_> = seen
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, _)| *t >= killed)
        .map(|(_, m)| m.speed_rad_s)
        .collect();
    assert!(
        at_kill.first().is_some_and(|v| *v > 3.0),
        "moving when killed: {at_kill:?}"
    );
    // Stray set-points: the killed run's (late ones), then a new run's without a daemon's token.
    let mut stray = ptb_zenoh::publisher::<ptb_protocol::DynoSetpoint>(session, "kill").unwrap();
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
    let stats = lab.bed.finish().unwrap();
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
    let lab = Lab::start(&out, "kil");
    let mut child = run_realtime(&lab.config, &out, "120").spawn().unwrap();
    lab.wait_for_test_time(12.0);
    // The newest set-point the daemon sent: one per step.
    let sent_before_kill = lab
        .setpoints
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
    lab.bed.finish().unwrap();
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
    let lab = Lab::start(&out, "ful");
    let mut command = run_realtime(&lab.config, &out, "120");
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
    lab.bed.finish().unwrap();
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

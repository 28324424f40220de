//! The recording opens in Foxglove (issue #5): 20 s of the C-WTVC at 100 Hz on the in-process
//! parallel-hybrid bed, plus real-time messages (timing, state, loop statistics, watchdog)
//! sent straight into the recorder, then `tools/foxglove-check/check.mjs` decodes every
//! message with Foxglove's own libraries (`@mcap/core`, `@foxglove/omgidl-parser`,
//! `@foxglove/omgidl-serialization`). Every topic must decode, with the counts recorded and
//! its first and last message equal, member by member, to the Rust values written.
//!
//! Needs Node and `npm ci --prefix tools/foxglove-check` (run by `.ci/run`); without them
//! the test fails and says so.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use ptb_protocol::{
    keys, DaemonState, DriverPedals, DynoMeasurement, DynoSetpoint, Header, LoopStatistics,
    Message, Percentiles, PowertrainTelemetry, RunPhase,
};
use ptbd::link::inproc::InProcess;
use ptbd::link::{BedLink, LinkError};
use ptbd::runner;
use ptbd_core::fault::Alert;
use ptbd_core::realtime::stats::TickTiming;
use ptbd_integration::{bed_config, controller as cwtvc_controller, cwtvc, run_meta, HYBRID};
use ptbd_record::RunInfo;
use ptbd_record::{Event, RecordSink, Recorder, StepRow, Transition};
use serde_json::Value;

const BED: &str = "fox";
const DURATION_S: f64 = 20.0;
const DT_S: f64 = 0.01;

/// What one topic should hold: its schema name, schema and message encoding, and every
/// message written, as JSON, in order.
struct Topic {
    schema: &'static str,
    encodings: (&'static str, &'static str),
    messages: Vec<Value>,
}

/// The in-process bed, keeping every telemetry message it hands to the recorder.
struct Tap {
    bed: InProcess,
    telemetry: Vec<PowertrainTelemetry>,
}

impl BedLink for Tap {
    fn exchange(
        &mut self,
        pedals: &DriverPedals,
        setpoint: &DynoSetpoint,
    ) -> Result<DynoMeasurement, LinkError> {
        self.bed.exchange(pedals, setpoint)
    }

    fn telemetry(&mut self) -> Option<PowertrainTelemetry> {
        self.bed.telemetry()
    }

    fn drain_telemetry(&mut self, each: &mut dyn FnMut(PowertrainTelemetry)) {
        let kept = &mut self.telemetry;
        self.bed.drain_telemetry(&mut |t| {
            kept.push(t);
            each(t);
        });
    }

    fn rejected_messages(&self) -> u64 {
        self.bed.rejected_messages()
    }

    fn precondition(
        &mut self,
        command: &ptb_protocol::precondition::PreconditionCommand,
    ) -> Result<ptb_protocol::precondition::BedConditions, LinkError> {
        self.bed.precondition(command)
    }
}

/// The JSON of every value of an iterator (serde's names, as the IDL's members).
macro_rules! json_all {
    ($values:expr) => {
        $values
            .into_iter()
            .map(|v| serde_json::to_value(v).unwrap())
            .collect()
    };
}

/// Runs the schedule in process into a recording at `path`; returns the steps and the
/// telemetry written, and the recorder, still open.
fn drive(path: &Path) -> (Vec<StepRow>, Vec<PowertrainTelemetry>, Recorder) {
    let bed = bed_sim::Bed::new(&bed_config(HYBRID)).unwrap();
    let rated_power_kw = bed.rated_power_w() / 1e3;
    let mut controller = cwtvc_controller(
        cwtvc(rated_power_kw, Some(DURATION_S)),
        rated_power_kw,
        DT_S,
    );
    let meta = run_meta(&controller, "inproc", BED);
    let recorder = Recorder::start(path, meta, controller.schedule().clone());
    let info = RunInfo {
        mode: "inproc".into(),
        bed: BED.into(),
        rate_hz: 1.0 / DT_S,
        run_id: ptbd::runner::new_run_id(),
    };
    let mut link = Tap {
        bed: InProcess::new(bed),
        telemetry: vec![],
    };
    let mut steps = vec![];
    let sink = recorder.sink().unwrap();
    let stop = ptbd::stop::StopFlags::default();
    let options = ptbd_core::realtime::RealtimeOptions::default();
    runner::run(
        &mut controller,
        &mut link,
        &info,
        &options,
        &stop,
        Some(&sink),
        |t| {
            steps.extend(t.step.map(|s| StepRow::new(&s, DT_S)));
        },
    )
    .unwrap();
    (steps, link.telemetry, recorder)
}

fn percentiles(p50: f64) -> Percentiles {
    Percentiles {
        p50,
        p99: 4.0 * p50,
        p999: 9.5 * p50,
        max: 31.25 * p50,
    }
}

fn loop_statistics(sequence: u64, steps: u64) -> LoopStatistics {
    LoopStatistics {
        header: Header::new(sequence, 1_765_500_000_123_456_789 + sequence),
        test_time_s: steps as f64 * 1e-3,
        rate_hz: 1000.0,
        steps,
        missed_deadlines: sequence,
        jitter_us: percentiles(3.2 + sequence as f64),
        compute_us: percentiles(41.7),
        measurement_age_us: percentiles(512.0 / 3.0),
        rtt_us: percentiles(388.5),
        run_id: 7,
    }
}

fn state(sequence: u64, phase: RunPhase, steps: u64) -> DaemonState {
    DaemonState {
        header: Header::new(sequence, 1_765_500_000_000_000_000 + sequence * 50_000_000),
        phase,
        test_time_s: steps as f64 * 1e-3,
        target_speed_mps: 5.111_111_111_111_111,
        vehicle_speed_mps: 5.087_654_321,
        gradient_percent: -0.35,
        wheel_force_n: 1_234.567_890_123,
        wheel_power_w: 6281.0 / 7.0,
        system_work_j: 98_765.432_1,
        steps,
        rejected_messages: 2,
        run_id: 7,
    }
}

/// Sends plausible real-time messages of every kind; returns them per topic.
fn send_realtime(sink: &RecordSink) -> Vec<(String, Topic)> {
    let timing = [
        (0, 0, u64::MAX, 0, 0),
        (1, 8_765, 412_000, 388_500, 0),
        (2, 1_204_000, 1_300_000, 0, 1),
    ]
    .map(|(tick, jitter_ns, age_ns, rtt_ns, missed)| TickTiming {
        tick,
        time_ns: tick * 1_000_000,
        jitter_ns,
        compute_ns: 48_000 + 1_000 * tick,
        measurement_age_ns: age_ns,
        rtt_ns,
        missed,
    });
    let states = [
        state(0, RunPhase::Running, 1),
        state(1, RunPhase::Stopping, 3),
    ];
    let loops = [loop_statistics(0, 1), loop_statistics(1, 3)];
    let watchdog = Alert::new(
        "stale_measurement",
        "newest measurement is 1.3 ms old (limit 1.0 ms)".into(),
        0.002,
        2,
    );
    timing.iter().for_each(|&t| sink.send(Event::Timing(t)));
    states.iter().for_each(|&m| sink.send(Event::State(m)));
    loops
        .iter()
        .for_each(|&m| sink.send(Event::LoopStatistics(m)));
    sink.send(Event::Fault(watchdog.clone()));
    let warning = Alert::new(
        "limit_storage_soc_low",
        "limit storage_soc: 0.04 below the warning level 0.05 for 1000 ms".into(),
        0.001,
        1,
    );
    sink.send(Event::Warning(warning.clone()));
    let transition = Transition {
        from: "RUNNING".into(),
        to: "STOPPING".into(),
        cause: "fault: stale_measurement".into(),
        test_time_s: 0.002,
        run_id: 7,
    };
    sink.send(Event::Transition(transition.clone()));
    let daemon = |name: &str| format!("{}/{BED}/daemon/{name}", keys::PREFIX);
    let cdr = ("omgidl", "cdr");
    vec![
        (
            daemon("timing"),
            Topic {
                schema: "ptbd::Timing",
                encodings: cdr,
                messages: json_all!(&timing),
            },
        ),
        (
            keys::key::<DaemonState>(BED),
            Topic {
                schema: DaemonState::TYPE_NAME,
                encodings: cdr,
                messages: json_all!(&states),
            },
        ),
        (
            keys::key::<LoopStatistics>(BED),
            Topic {
                schema: LoopStatistics::TYPE_NAME,
                encodings: cdr,
                messages: json_all!(&loops),
            },
        ),
        (
            daemon("event"),
            Topic {
                schema: "ptbd.Fault",
                encodings: ("jsonschema", "json"),
                messages: json_all!([&watchdog]),
            },
        ),
        (
            daemon("warning"),
            Topic {
                schema: "ptbd.Warning",
                encodings: ("jsonschema", "json"),
                messages: json_all!([&warning]),
            },
        ),
        (
            daemon("transition"),
            Topic {
                schema: "ptbd.Transition",
                encodings: ("jsonschema", "json"),
                messages: json_all!([&transition]),
            },
        ),
    ]
}

/// Writes the recording at `path`; returns what every topic should hold.
fn record(path: &Path) -> BTreeMap<String, Topic> {
    let (steps, telemetry, recorder) = drive(path);
    assert!(
        steps.len() as f64 >= DURATION_S / DT_S,
        "{} steps",
        steps.len()
    );
    let last = steps.last().unwrap();
    assert!(last.speed_mps > 1.0, "the vehicle moves: {last:?}");
    assert!(
        telemetry.iter().any(|t| t.gear > 1),
        "the gearbox shifts up"
    );
    let mut topics: BTreeMap<_, _> = send_realtime(&recorder.sink().unwrap())
        .into_iter()
        .collect();
    let (written, dropped) = recorder.finish().unwrap();
    assert_eq!(dropped, 0);
    topics.insert(
        format!("{}/{BED}/daemon/step", keys::PREFIX),
        Topic {
            schema: "ptbd::Step",
            encodings: ("omgidl", "cdr"),
            messages: json_all!(&steps),
        },
    );
    topics.insert(
        keys::key::<PowertrainTelemetry>(BED),
        Topic {
            schema: PowertrainTelemetry::TYPE_NAME,
            encodings: ("omgidl", "cdr"),
            messages: json_all!(&telemetry),
        },
    );
    let total: usize = topics.values().map(|t| t.messages.len()).sum();
    assert_eq!(written, total as u64);
    topics
}

/// `tools/foxglove-check/check.mjs` on `recording`: its JSON on success, else its message.
fn foxglove_check(recording: &Path) -> Result<Value, String> {
    let tool = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/foxglove-check");
    let setup = "run `npm ci --prefix tools/foxglove-check` (as .ci/run does)";
    assert!(
        tool.join("node_modules/@foxglove/omgidl-serialization")
            .is_dir(),
        "Foxglove's decoders are not installed in {}: {setup}",
        tool.display()
    );
    let out = Command::new("node")
        .arg(tool.join("check.mjs"))
        .arg(recording)
        .output()
        .unwrap_or_else(|e| panic!("cannot run `node` ({e}): install Node 20, then {setup}"));
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    Ok(serde_json::from_slice(&out.stdout).unwrap())
}

/// `decoded` is `rust`, member by member: integers exact (u64 beyond 2^53 included), floats
/// to the last bit that serde_json's default float parser may round, all else equal.
fn assert_same(at: &str, rust: &Value, decoded: &Value) {
    match (rust, decoded) {
        (Value::Object(r), Value::Object(d)) => {
            let names = |m: &serde_json::Map<String, Value>| {
                let mut names: Vec<_> = m.keys().cloned().collect();
                names.sort();
                names
            };
            assert_eq!(names(r), names(d), "{at}: members");
            for (name, value) in r {
                assert_same(&format!("{at}.{name}"), value, &d[name]);
            }
        }
        (Value::Number(r), Value::Number(d)) if r.is_f64() => {
            let (r, d) = (r.as_f64().unwrap(), d.as_f64().unwrap());
            assert!(
                (r - d).abs() <= f64::EPSILON * r.abs(),
                "{at}: Foxglove decoded {d}, Rust wrote {r}"
            );
        }
        _ => assert_eq!(
            rust, decoded,
            "{at}: Foxglove decoded {decoded}, Rust wrote {rust}"
        ),
    }
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ptbd-foxglove-{}-{name}", std::process::id()))
}

#[test]
fn foxglove_decodes_every_message_of_a_recording() {
    let path = temp_path("recording.mcap");
    let expected = record(&path);
    let decoded = foxglove_check(&path);
    let _ = std::fs::remove_file(&path);
    let decoded = decoded.unwrap_or_else(|e| panic!("Foxglove cannot open the recording: {e}"));
    let topics = decoded.as_object().unwrap();
    assert_eq!(
        topics.keys().collect::<Vec<_>>(),
        expected.keys().collect::<Vec<_>>()
    );
    for (name, topic) in &expected {
        let d = &topics[name];
        assert_eq!(d["schema"], topic.schema, "{name}");
        assert_eq!(d["schema_encoding"], topic.encodings.0, "{name}");
        assert_eq!(d["encoding"], topic.encodings.1, "{name}");
        assert_eq!(
            d["count"],
            topic.messages.len(),
            "{name}: every message decoded"
        );
        assert_same(&format!("{name} first"), &topic.messages[0], &d["first"]);
        let last = topic.messages.last().unwrap();
        assert_same(&format!("{name} last"), last, &d["last"]);
    }
}

#[test]
fn foxglove_check_rejects_a_file_that_is_not_mcap() {
    let path = temp_path("not.mcap");
    std::fs::write(&path, HYBRID).unwrap();
    let result = foxglove_check(&path);
    let _ = std::fs::remove_file(&path);
    let message = result.expect_err("a TOML file is no recording");
    assert!(
        message.starts_with("foxglove-check: ") && message.contains("MCAP magic"),
        "{message}"
    );
}

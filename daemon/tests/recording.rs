//! Every run is recorded; the report recomputes the results from the recording alone and
//! agrees with the run's own summary; a truncated recording is recovered; SIGINT finalises.

mod common;

use std::path::Path;
use std::process::Command;

use common::{json, ptbd, scratch as dir};

/// `ptbd run` of the conventional configuration in process, written to `out`.
fn run_args(out: &Path) -> [&str; 7] {
    [
        "run",
        "--config",
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../configs/daemon/conventional.toml"
        ),
        "--bed",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]
}

fn run_inproc(out: &Path) {
    let o = ptbd(&run_args(out));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn report_from_the_recording_agrees_with_the_summary() {
    let out = dir("rec-agree");
    run_inproc(&out);
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["recording"]["dropped"], 0);
    common::report(&out);
    let report = json(&out.join("report.json"));
    let skip = [
        "wall_time_s",
        "real_time_factor",
        "recording",
        "rejected_messages",
    ];
    let mut compared = 0;
    for (key, value) in summary.as_object().unwrap() {
        if skip.contains(&key.as_str()) {
            continue;
        }
        match (value.as_f64(), report[key].as_f64()) {
            (Some(a), Some(b)) => assert!(
                (a - b).abs() <= 1e-6 * a.abs().max(1e-9),
                "{key}: {a} vs {b}"
            ),
            _ => assert_eq!(value, &report[key], "{key}"),
        }
        compared += 1;
    }
    assert!(compared >= 20, "compared {compared} keys");

    // report.html: self-contained (no scripts, nothing fetched), with the plots.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.matches("<svg").count() >= 5, "plots missing");
    assert!(
        !html.contains("<script") && !html.contains("src=\"http") && !html.contains("href=\"http")
    );
    for title in [
        "Vehicle speed and tolerance envelope",
        "Road gradient",
        "Wheel-hub power",
        "Cumulative positive wheel-hub work",
        "Pedals",
    ] {
        assert!(html.contains(title), "no plot `{title}`");
    }

    // The CSV export has every step with its unit-named columns, values as recorded.
    let csv_dir = out.join("csv");
    let o = ptbd(&[
        "export",
        out.join("recording.mcap").to_str().unwrap(),
        "--format",
        "csv",
        "--out",
        csv_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(csv_dir.join("step.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..3], &["step", "time_s", "dt_s"]);
    assert!(header.contains(&"wheel_work_j") && header.contains(&"shaft_torque_nm"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len() as u64, summary["steps"].as_u64().unwrap());
    let work_col = header.iter().position(|h| *h == "wheel_work_j").unwrap();
    let positive_j: f64 = rows
        .iter()
        .map(|r| {
            r.split(',')
                .nth(work_col)
                .unwrap()
                .parse::<f64>()
                .unwrap()
                .max(0.0)
        })
        .sum();
    // The powertrain telemetry of every step is recorded (the bed sends one per step).
    let telemetry = std::fs::read_to_string(csv_dir.join("telemetry.csv")).unwrap();
    assert_eq!(telemetry.lines().count() - 1, rows.len());
    let kwh = summary["wheel_hub_positive_work_kwh"].as_f64().unwrap();
    assert!(
        (positive_j / 3.6e6 - kwh).abs() <= 1e-9 * kwh,
        "{positive_j} J vs {kwh} kWh"
    );
}

/// The sequence numbers of every message of an MCAP file (the recorder numbers its records
/// 0, 1, 2, … in the order written).
fn sequences(path: &Path) -> Vec<u32> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap().sequence)
        .collect()
}

/// `ptbd report` of `recording` into `out`, asserted to succeed; report.json.
fn report_of(recording: &Path, out: &Path) -> serde_json::Value {
    common::report_to(recording, out);
    json(&out.join("report.json"))
}

#[test]
fn truncated_recording_is_recovered() {
    let out = dir("rec-recover");
    run_inproc(&out);
    let bytes = std::fs::read(out.join("recording.mcap")).unwrap();
    // A killed process: the file ends somewhere in the data section.
    let cut = out.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = ptbd(&[
        "report",
        cut.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "a truncated file is not readable as it is"
    );
    // The damaged file is the evidence: never its own copy, by its name or a link to it.
    let link = out.join("link.mcap");
    std::os::unix::fs::symlink(&cut, &link).unwrap();
    for same in [&cut, &link] {
        let o = ptbd(&[
            "recover",
            cut.to_str().unwrap(),
            "--out",
            same.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2));
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("is the recording being recovered"),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    assert_eq!(std::fs::read(&cut).unwrap(), bytes[..bytes.len() * 2 / 3]);
    let fixed = out.join("fixed.mcap");
    let (skipped, stdout) = common::recover(&cut, &fixed);
    // What the cut left of the chunk it went through is skipped, and said so.
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert!(
        stdout.contains("the writer never finished the file"),
        "{stdout}"
    );
    let report = report_of(&fixed, &out);
    let steps = report["steps"].as_u64().unwrap();
    // Lost at most the chunk the cut went through: most of the first two thirds.
    assert!(
        steps > 100_000 && steps < 180_000,
        "{steps} steps recovered"
    );
    // Every message up to the cut's chunk, none twice.
    let recovered = sequences(&fixed);
    assert!(recovered.iter().enumerate().all(|(i, &s)| s == i as u32));
    assert_eq!(report["valid"], false);
    assert!(
        report["invalid_reasons"]
            .to_string()
            .contains("recovered by `ptbd recover`"),
        "{report}"
    );
}

/// Two chunks of a finished recording damaged on the disk: one's compressed bytes (its
/// length intact), the other's record header (where the next record begins is lost).
/// `ptbd recover` skips exactly those two chunks, says so, and keeps every other message; the
/// report of the copy names the missing steps and is INVALID.
#[test]
fn recover_skips_damaged_chunks_and_keeps_the_rest() {
    let out = dir("rec-damaged");
    run_inproc(&out);
    let original = out.join("recording.mcap");
    let mut bytes = std::fs::read(&original).unwrap();
    let all = sequences(&original);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunks = &summary.chunk_indexes;
    assert!(chunks.len() > 20, "{} chunks", chunks.len());
    // The messages of each chunk: a run of sequence numbers.
    let in_chunk = |i: usize| -> Vec<u32> {
        summary
            .stream_chunk(&bytes, &chunks[i])
            .unwrap()
            .map(|m| m.unwrap().sequence)
            .collect()
    };
    let (a, b) = (chunks.len() / 3, 2 * chunks.len() / 3);
    let (lost_a, lost_b) = (in_chunk(a), in_chunk(b));
    assert!(lost_a.len() > 1000 && lost_b.len() > 1000);
    // Bytes flipped in the middle of chunk a's compressed data.
    let mid = (chunks[a].chunk_start_offset + chunks[a].chunk_length / 2) as usize;
    for byte in &mut bytes[mid..mid + 16] {
        *byte ^= 0xff;
    }
    // Garbage over chunk b's opcode, length and header.
    let start = chunks[b].chunk_start_offset as usize;
    bytes[start..start + 40].fill(0x55);
    let damaged = out.join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();

    let fixed = out.join("fixed.mcap");
    let (skipped, stdout) = common::recover(&damaged, &fixed);
    assert_eq!(skipped.len(), 2, "{skipped:?}");
    // Chunk a: its record whole, the messages its indexes list.
    assert!(
        skipped[0].starts_with(&format!(
            "skipped {} bytes at offset {}: chunk content: ",
            chunks[a].chunk_length, chunks[a].chunk_start_offset
        )) && skipped[0].ends_with(&format!(
            "({} messages by its message indexes)",
            lost_a.len()
        )),
        "{}",
        skipped[0]
    );
    // Chunk b: from its start to the next chunk (its message indexes with it).
    assert_eq!(
        skipped[1],
        format!(
            "skipped {} bytes at offset {}: unknown record opcode 0x55",
            chunks[b + 1].chunk_start_offset - chunks[b].chunk_start_offset,
            chunks[b].chunk_start_offset
        )
    );
    let survivors: Vec<u32> = all
        .iter()
        .copied()
        .filter(|s| !lost_a.contains(s) && !lost_b.contains(s))
        .collect();
    assert_eq!(
        stdout.lines().next().unwrap(),
        format!(
            "{} messages recovered, 2 parts skipped ({} bytes, {} messages by their indexes); \
             the file's statistics claim {} messages ({} lost)",
            survivors.len(),
            chunks[a].chunk_length + chunks[b + 1].chunk_start_offset
                - chunks[b].chunk_start_offset,
            lost_a.len(),
            all.len(),
            lost_a.len() + lost_b.len()
        )
    );
    // Exactly the messages before, between and after the two chunks survive, in order.
    assert_eq!(sequences(&fixed), survivors);

    // The report of the copy: the steps of the two chunks missing, and marked recovered.
    let rec = ptbd_record::reader::read(&std::fs::read(&fixed).unwrap()).unwrap();
    let steps: Vec<u64> = rec.steps.iter().map(|r| r.step).collect();
    let first_gap = steps.windows(2).position(|w| w[1] != w[0] + 1).unwrap();
    let report = report_of(&fixed, &out);
    assert_eq!(report["valid"], false);
    let reasons = report["invalid_reasons"].to_string();
    assert!(
        reasons.contains(&format!(
            "steps missing from the recording: {}..",
            steps[first_gap] + 1
        )),
        "{reasons}"
    );
    assert!(reasons.contains("recovered by `ptbd recover`, not the recording as written: "));
    assert!(reasons.contains("2 parts skipped"), "{reasons}");
}

#[test]
fn sigint_finalises_the_recording_and_marks_the_run_interrupted() {
    let out = dir("rec-sigint");
    let child = Command::new(env!("CARGO_BIN_EXE_ptbd"))
        .args(run_args(&out))
        .spawn()
        .unwrap();
    // The run is on once its recording exists (the signals are handled from before that).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while !out.join("recording.mcap").exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "no recording.mcap within 20 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    // SAFETY: signalling our own child process.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let status = child.wait_with_output().unwrap().status;
    assert!(status.success(), "{status:?}");
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["valid"], false);
    assert!(
        summary["invalid_reasons"]
            .to_string()
            .contains("interrupted"),
        "{summary}"
    );
    let o = ptbd(&[
        "report",
        out.join("recording.mcap").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "finalised: readable as it is; {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(json(&out.join("report.json"))["steps"], summary["steps"]);
}

/// 80 s: launch, accelerate through the gears to 60 km/h uphill, cruise, brake to a stop.
const SHIFTING_SCHEDULE: &str =
    "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,60,2\n55,60,0\n75,0,-1\n80,0,0\n";

#[test]
fn report_regresses_components_against_a_reference_run_without_the_shifts() {
    let out = dir("rec-compare");
    let look_ahead = common::hybrid_run(&out.join("a"), SHIFTING_SCHEDULE, "look-ahead");
    let pid = common::hybrid_run(&out.join("b"), SHIFTING_SCHEDULE, "pid");
    let report = |run: &Path, reference: &Path, name: &str| {
        let dir = out.join(name);
        common::ptbd_ok(&[
            "report",
            run.to_str().unwrap(),
            "--reference",
            reference.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ]);
        json(&dir.join("report.json"))
    };

    // A run against itself: every fit exact; the shifts it made are excluded.
    let own = report(&look_ahead, &look_ahead, "own");
    let c = &own["comparison"];
    let signals: Vec<&str> = c["regressions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["signal"].as_str().unwrap())
        .collect();
    assert_eq!(
        signals,
        [
            "engine_torque_nm",
            "engine_power_w",
            "emachine_torque_nm",
            "emachine_power_w",
            "storage_power_w"
        ]
    );
    for r in c["regressions"].as_array().unwrap() {
        let fit = &r["fit"];
        assert!((fit["r2"].as_f64().unwrap() - 1.0).abs() < 1e-9, "{r}");
        assert!((fit["slope"].as_f64().unwrap() - 1.0).abs() < 1e-9, "{r}");
    }
    assert_eq!(c["engine_positive_work_ratio"], 1.0);
    let shifting_s = own["components"]["shifting_s"].as_f64().unwrap();
    assert!(shifting_s > 0.0, "the schedule makes the gearbox shift");
    let own_excluded = c["excluded_samples"].as_u64().unwrap();
    // Each shift is widened by 1 s either side: at least the shift plus 2 s at 100 Hz.
    assert!(own_excluded as f64 >= (shifting_s + 2.0) * 100.0 - 1.0);
    assert_eq!(
        c["samples"].as_u64().unwrap(),
        own["steps"].as_u64().unwrap()
    );

    // Against the PID driver's run: the shifts of both runs are excluded, the fits are real.
    let other = report(&look_ahead, &pid, "other");
    let c = &other["comparison"];
    assert!(c["excluded_samples"].as_u64().unwrap() >= own_excluded);
    for r in c["regressions"].as_array().unwrap() {
        let r2 = r["fit"]["r2"].as_f64().unwrap();
        assert!(r2 > 0.0 && r2 < 1.0, "{r}");
        assert_eq!(r["pass"], r2 >= 0.88, "{r}");
    }
    let ratio = c["engine_positive_work_ratio"].as_f64().unwrap();
    assert!(ratio > 0.5 && ratio < 2.0, "{ratio}");
    assert_eq!(
        c["pass"],
        c["regressions"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["pass"] == true)
            && ratio >= 0.97
    );
    let html = std::fs::read_to_string(out.join("other/report.html")).unwrap();
    assert!(html.contains("Regressions against") && html.contains("storage_power_w"));

    // Energy balance of the storage: what left the terminals (∫V·I dt) is the drop in the
    // energy held less the resistive loss, so never more than the drop.
    let storage = &own["components"]["storage"];
    let terminal_j =
        storage["positive_j"].as_f64().unwrap() + storage["negative_j"].as_f64().unwrap();
    let throughput_j =
        storage["positive_j"].as_f64().unwrap() - storage["negative_j"].as_f64().unwrap();
    let held_drop_j = -own["storage_energy_change_kwh"].as_f64().unwrap() * 3.6e6;
    assert!(
        throughput_j > 1e5,
        "the run exercises the battery: {throughput_j} J"
    );
    assert!(
        terminal_j <= held_drop_j + 1e-3 * throughput_j,
        "{terminal_j} vs {held_drop_j}"
    );
    assert!(
        (held_drop_j - terminal_j) < 0.05 * throughput_j,
        "{terminal_j} vs {held_drop_j}"
    );

    // A bad margin is refused with the flag and the rule.
    let o = ptbd(&[
        "report",
        look_ahead.to_str().unwrap(),
        "--shift-margin-s=-1",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("--shift-margin-s -1: must be between 0 and 10 s"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// A disk that refuses every write: the writer fails at its first write, before the run is
/// under way, and the run stops at once (`TickInput::recording_failed`, exact on the Pair
/// harness); it is INVALID and its summary, written atomically, says why. (A disk that fills
/// during a real-time run: `realtime_signal.rs`.)
#[test]
fn a_failing_recording_invalidates_the_run_and_the_summary_says_so() {
    let out = dir("rec-full-disk");
    // The recording goes to a device whose every write fails: a full disk.
    std::os::unix::fs::symlink("/dev/full", out.join("recording.mcap")).unwrap();
    let o = ptbd(&run_args(&out));
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("recording"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["valid"], false);
    let reasons = summary["invalid_reasons"].to_string();
    assert!(reasons.contains("recording: "), "{reasons}");
    assert_eq!(summary["completed"], false);
    assert!(reasons.contains("the recording failed"), "{reasons}");
    assert!(!out.join("summary.json.tmp").exists());
}

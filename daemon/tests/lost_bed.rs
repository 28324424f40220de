//! A lock-step run whose bed process is killed part-way: `ptbd run` exits 2 naming the bed and
//! the step, and still writes its summary — INVALID, incomplete, with the reason — and the
//! finalised recording's report agrees that the run is INVALID.

mod common;

use std::process::Command;
use std::time::Duration;

use common::{bed_sim_binary, json, ptbd, scratch};

#[test]
fn a_killed_lockstep_bed_leaves_an_invalid_summary_and_exit_2() {
    let dir = scratch("lost-bed");
    // The bed listens on a port the OS chose, and connects to a watcher of the test's (so its
    // `--connect` is not the default endpoint); the daemon connects to the bed.
    let (_watcher, watch) = ptb_zenoh::loopback::open(ptb_zenoh::loopback::Role::Peer).unwrap();
    let mut command = Command::new(bed_sim_binary());
    command
        .args([
            "--config",
            concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../configs/bed-sim/parallel-hybrid.toml"
            ),
        ])
        .args(["--bed-id", "lost", "--connect", &watch])
        .args(["--listen", ptb_zenoh::loopback::ANY_LOOPBACK_PORT]);
    let (mut bed, endpoint) = common::listening(command);
    let config = dir.join("run.toml");
    std::fs::write(
        &config,
        format!(
            "rated_power_kw = 200\nschedule = \"cwtvc\"\n[bed]\nid = \"lost\"\ntimeout_ms = 1000\n\
             [zenoh]\nlisten = []\nconnect = [{endpoint:?}]\n"
        ),
    )
    .unwrap();
    let killer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(4));
        bed.0.kill().unwrap();
        bed.0.wait().unwrap();
    });
    let out = dir.join("out");
    let o = ptbd(&[
        "run",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    killer.join().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("bed `lost` did not answer step"),
        "{stderr}"
    );
    let summary = json(&out.join("summary.json"));
    assert_eq!(summary["valid"], false);
    assert_eq!(summary["completed"], false);
    let reasons = summary["invalid_reasons"].to_string();
    assert!(
        reasons.contains("incomplete")
            && reasons.contains("the run failed: bed `lost` did not answer step"),
        "{reasons}"
    );
    let steps = summary["steps"].as_u64().unwrap();
    assert!((1..180_000).contains(&steps), "{steps}");
    // The recording holds what was driven, and its report says INVALID too.
    let o = common::report(&out);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("INVALID") && text.contains("incomplete"),
        "{text}"
    );
    assert!(
        !text.contains("x real time"),
        "no wall time of its own: {text}"
    );
    let report = json(&out.join("report.json"));
    assert_eq!(report["valid"], false);
    assert_eq!(report["steps"], steps);
}

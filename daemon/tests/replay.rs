//! `ptbd replay`: a recording re-simulated through the controller; identical for an unaltered
//! recording, the first divergent step and field for an altered one, exit 2 for a file that
//! is not a recording. (Lock-step and real-time recordings: tests/tests/zenoh_loop.rs,
//! tests/tests/realtime.rs and tests/realtime_signal.rs here.)

mod common;

use std::process::Output;

use common::{json, ptbd, scratch};
use ptbd_record::reader;
use ptbd_record::{Event, Recorder};

/// 80 s: launch, accelerate through the gears to 60 km/h uphill, cruise, brake to a stop.
const SCHEDULE: &str =
    "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,60,2\n55,60,0\n75,0,-1\n80,0,0\n";

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn a_recording_replays_identically_and_an_altered_torque_is_found_at_its_step() {
    let out = scratch("replay");
    let recording = common::hybrid_run(&out.join("run"), SCHEDULE, "look-ahead");
    let o = ptbd(&[
        "replay",
        recording.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout(&o).starts_with("identical: 8000 steps"),
        "{}",
        stdout(&o)
    );
    let verdict = json(&out.join("replay.json"));
    assert_eq!(verdict["verdict"], "identical");
    assert_eq!(verdict["steps"], 8000);

    // The same recording with the measured torque of step 4321 changed by 50 N·m.
    let mut rec = reader::read(&std::fs::read(&recording).unwrap()).unwrap();
    rec.steps[4321].shaft_torque_nm += 50.0;
    let altered = out.join("altered.mcap");
    let recorder = Recorder::start(&altered, rec.meta.clone(), rec.schedule.clone());
    let sink = recorder.sink().unwrap();
    for row in &rec.steps {
        // As fast as the writer takes them.
        while !sink.try_send(Event::Step(*row)) {
            std::thread::yield_now();
        }
    }
    drop(sink);
    recorder.finish().unwrap();
    let o = ptbd(&[
        "replay",
        altered.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // The step records up to 4320 agree; step 4321's torque is the altered one the replay was
    // fed, so the first field that differs is the speed it integrated to.
    assert!(
        stdout(&o).starts_with("diverged at step 4321 field `speed_mps`"),
        "{}",
        stdout(&o)
    );
    let verdict = json(&out.join("replay.json"));
    assert_eq!(verdict["divergence"]["step"], 4321);
    assert_eq!(verdict["divergence"]["field"], "speed_mps");
}

#[test]
fn a_file_that_is_not_a_recording_exits_2() {
    let out = scratch("replay-bad");
    let bad = out.join("bad.mcap");
    std::fs::write(&bad, b"not an mcap file").unwrap();
    let o = ptbd(&["replay", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.mcap"), "{err}");
    let o = ptbd(&["replay", out.join("missing.mcap").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
}

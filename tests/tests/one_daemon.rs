//! One daemon per bed, over real Zenoh sessions on 127.0.0.1: a second daemon is refused while
//! the first one's token is alive, and a daemon does not start on a bed that follows another
//! daemon's run.

use std::time::Duration;

use bed_sim::realtime::BedOptions;
use ptb_protocol::{DynoSetpoint, Header, SetpointMode};
use ptb_zenoh::loopback::Role;
use ptb_zenoh::ZenohConfig;
use ptbd::link::{claim_bed, LinkError};
use ptbd_core::realtime::RealtimeOptions;
use ptbd_integration::{bed_config, controller, cwtvc, HYBRID};
use ptbd_record::RunInfo;

#[test]
fn a_second_daemon_on_a_bed_is_refused_while_the_first_ones_token_lives() {
    let (first, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let second = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint])).unwrap();
    let token = claim_bed(&first, "dup").unwrap();
    let Err(LinkError::Transport(e)) = claim_bed(&second, "dup") else {
        panic!("the second claim was not refused");
    };
    assert!(
        e.contains("`ptb/v1/dup/alive/daemon` is alive already"),
        "{e}"
    );
    // Another bed is free, and so is this one once the first daemon is gone.
    let _other = claim_bed(&second, "other").unwrap();
    drop(token);
    std::thread::sleep(Duration::from_millis(300));
    let _claimed = claim_bed(&second, "dup").unwrap();
}

#[test]
fn a_daemon_does_not_start_on_a_bed_that_follows_another_run() {
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let bed = bed_sim_node::spawn::realtime(
        &bed_config(HYBRID),
        &ZenohConfig::connecting(vec![endpoint]),
        "taken",
        &BedOptions::default(),
    )
    .unwrap();
    // Another daemon's run (its set-points at 1 kHz from a thread) holds the bed.
    let other_run = 1_765_000_000_777;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let publisher = {
        let (stop, session) = (stop.clone(), daemon.clone());
        std::thread::spawn(move || {
            let mut setpoints = ptb_zenoh::publisher::<DynoSetpoint>(&session, "taken").unwrap();
            let mut sequence = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                sequence += 1;
                let sp = DynoSetpoint {
                    header: Header::new(sequence, 0),
                    test_time_s: sequence as f64 * 1e-3,
                    speed_rad_s: 0.0,
                    acceleration_rad_s2: 0.0,
                    hold_s: 1e-3,
                    mode: SetpointMode::Speed,
                    run_id: other_run,
                };
                setpoints.put(&sp).unwrap();
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    };
    let options = RealtimeOptions {
        rate_hz: 1000.0,
        duration_s: Some(1.0),
        startup_timeout_s: 2.0,
        ..RealtimeOptions::default()
    };
    let info = RunInfo {
        mode: "realtime".into(),
        bed: "taken".into(),
        rate_hz: 1000.0,
        run_id: other_run + 1,
    };
    let controller = controller(cwtvc(200.0, Some(10.0)), 200.0, 0.001);
    let stop_run = std::sync::Arc::new(ptbd::stop::StopFlags::default());
    let result = ptbd::realtime::run(
        controller, &daemon, "taken", &options, &info, stop_run, None,
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    publisher.join().unwrap();
    let stats = bed.finish().unwrap();
    let Err(LinkError::Transport(e)) = result else {
        panic!("the run started on a taken bed");
    };
    assert_eq!(
        e,
        format!(
            "bed `taken` follows run {other_run} of another daemon: refused (one daemon per bed)"
        )
    );
    // Not one of its set-points reached the dyno.
    assert_eq!(stats.other_run, 0, "{stats:?}");
}

#[test]
fn a_lock_step_daemon_does_not_start_on_a_bed_in_another_run() {
    use ptb_protocol::{DriveMode, DriverPedals};
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let bed = bed_sim_node::spawn::lockstep(
        &bed_config(HYBRID),
        &ZenohConfig::connecting(vec![endpoint]),
        "busy",
    )
    .unwrap();
    // Another daemon's lock-step run, one step every 2 ms from a thread.
    let other_run = 1_765_000_000_555;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let other = {
        let (stop, session) = (stop.clone(), daemon.clone());
        std::thread::spawn(move || {
            ptb_zenoh::liveliness::wait_for(
                &session,
                &ptb_protocol::keys::bed_liveliness("busy"),
                Duration::from_secs(10),
            )
            .unwrap();
            let mut setpoints = ptb_zenoh::publisher::<DynoSetpoint>(&session, "busy").unwrap();
            let mut pedals = ptb_zenoh::publisher::<DriverPedals>(&session, "busy").unwrap();
            let mut step = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let header = Header::new(step, 0);
                let p = DriverPedals {
                    header,
                    test_time_s: step as f64 * 0.01,
                    accelerator: 0.0,
                    brake: 0.0,
                    drive_mode: DriveMode::Ready,
                    run_id: other_run,
                };
                pedals.put(&p).unwrap();
                let sp = DynoSetpoint {
                    header,
                    test_time_s: step as f64 * 0.01,
                    speed_rad_s: 0.0,
                    acceleration_rad_s2: 0.0,
                    hold_s: 0.01,
                    mode: SetpointMode::Speed,
                    run_id: other_run,
                };
                setpoints.put(&sp).unwrap();
                step += 1;
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    // The bed is in that run once it answers one of its set-points.
    let answers = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let _answers = {
        let answers = answers.clone();
        ptb_zenoh::subscribe::<ptb_protocol::DynoMeasurement>(&daemon, "busy", move |m| {
            if m.is_ok_and(|m| m.run_id == other_run) {
                answers.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        })
        .unwrap()
    };
    let answered = |n: u64| {
        let deadline = std::time::Instant::now() + Duration::from_secs(15);
        while answers.load(std::sync::atomic::Ordering::Relaxed) < n {
            assert!(
                std::time::Instant::now() < deadline,
                "the bed answered fewer than {n} of the other run's set-points in 15 s"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    answered(1);
    let refused =
        ptbd::link::lockstep::ZenohLockstep::connect(&daemon, "busy", Duration::from_secs(5));
    // The probe did not disturb that run: the bed goes on answering it.
    answered(answers.load(std::sync::atomic::Ordering::Relaxed) + 50);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    other.join().unwrap();
    let Err(LinkError::Transport(e)) = refused else {
        panic!("the lock-step link connected to a bed in another run");
    };
    assert_eq!(
        e,
        format!(
            "bed `busy` follows run {other_run} of another daemon: refused (one daemon per bed)"
        )
    );
    // Once that run is over (no step for 200 ms), the bed is free.
    std::thread::sleep(Duration::from_millis(300));
    ptbd::link::lockstep::ZenohLockstep::connect(&daemon, "busy", Duration::from_secs(5))
        .expect("a free bed");
    let stats = bed.finish().unwrap();
    assert!(stats.steps > 50, "the other run went on: {stats:?}");
    assert_eq!(stats.probes, 2, "{stats:?}");
}

#[test]
fn a_stop_ends_the_wait_for_the_bed_at_once() {
    // No bed on `absent`: the start would wait its whole startup_timeout_s (an hour); a stop
    // while it waits ends it at once, before the loop began.
    let (daemon, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let options = RealtimeOptions {
        rate_hz: 1000.0,
        duration_s: Some(1.0),
        startup_timeout_s: 3600.0,
        ..RealtimeOptions::default()
    };
    let info = RunInfo {
        mode: "realtime".into(),
        bed: "absent".into(),
        rate_hz: 1000.0,
        run_id: ptbd::runner::new_run_id(),
    };
    let controller = controller(cwtvc(200.0, Some(10.0)), 200.0, 0.001);
    let stop = std::sync::Arc::new(ptbd::stop::StopFlags::default());
    let (done, result) = std::sync::mpsc::channel();
    let run = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let r = ptbd::realtime::run(controller, &daemon, "absent", &options, &info, stop, None);
            done.send(r.map(|_| ())).unwrap();
        })
    };
    stop.stop();
    let result = result
        .recv_timeout(Duration::from_secs(5))
        .expect("the wait ends within 5 s of the stop, not after its 3600 s");
    run.join().unwrap();
    let Err(LinkError::Stopped(e)) = result else {
        panic!("not stopped: {result:?}");
    };
    assert_eq!(
        e,
        "stopped while waiting for bed `absent` to be alive and measuring: no set-point was sent"
    );
}

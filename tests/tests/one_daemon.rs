//! One daemon per bed, over real Zenoh sessions on 127.0.0.1: a second daemon is refused while
//! the first one's token is alive, and a daemon does not start on a bed that follows another
//! daemon's run.

use std::time::Duration;

use bed_sim::realtime::BedOptions;
use ptb_protocol::{DynoSetpoint, Header, SetpointMode};
use ptb_zenoh::liveliness::LivelinessError;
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
    let Err(e) = claim_bed(&second, "dup") else {
        panic!("the second claim was not refused");
    };
    assert_eq!(
        e,
        LinkError::Claim {
            bed: "dup".into(),
            source: LivelinessError::Held {
                key: "ptb/v1/dup/alive/daemon".into()
            },
        }
    );
    assert_eq!(
        e.to_string(),
        "transport: bed `dup`: the liveliness token `ptb/v1/dup/alive/daemon` is alive already: \
         another process holds this role (a second daemon?)"
    );
    // Another bed is free, and so is this one once the first daemon is gone.
    let _other = claim_bed(&second, "other").unwrap();
    drop(token);
    std::thread::sleep(Duration::from_millis(300));
    let _claimed = claim_bed(&second, "dup").unwrap();
}

#[test]
fn of_two_daemons_claiming_a_bed_at_the_same_instant_exactly_one_wins() {
    use std::sync::{Arc, Barrier};
    // Two daemons' sessions, the second connected to the first (peer to peer).
    let (first, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let daemons = [
        first,
        ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint])).unwrap(),
    ];
    for round in 0..20 {
        let bed = format!("race{round}");
        let barrier = Arc::new(Barrier::new(2));
        let claims: Vec<_> = daemons
            .iter()
            .map(|session| {
                let (session, bed, barrier) = (session.clone(), bed.clone(), barrier.clone());
                std::thread::spawn(move || {
                    barrier.wait();
                    claim_bed(&session, &bed)
                })
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|claim| claim.join().unwrap())
            .collect();
        let (won, lost): (Vec<_>, Vec<_>) = claims.into_iter().partition(Result::is_ok);
        assert_eq!((won.len(), lost.len()), (1, 1), "round {round}");
        let Some(Err(LinkError::Claim {
            bed: claimed,
            source,
        })) = lost.into_iter().next()
        else {
            unreachable!("partitioned");
        };
        assert_eq!(claimed, bed, "round {round}");
        let key = format!("ptb/v1/{bed}/alive/daemon");
        let claims = format!("ptb/v1/{bed}/claim/daemon/");
        assert!(
            match &source {
                LivelinessError::Held { key: held } => *held == key,
                LivelinessError::Outclaimed { key: role, rival } =>
                    *role == key && rival.starts_with(&claims),
                _ => false,
            },
            "round {round}: {source:?}"
        );
    }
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
    let Err(e) = result else {
        panic!("the run started on a taken bed");
    };
    assert_eq!(
        e,
        LinkError::OtherRun {
            bed: "taken".into(),
            run: other_run,
        }
    );
    assert_eq!(
        e.to_string(),
        format!(
            "transport: bed `taken` follows run {other_run} of another daemon: refused (one daemon per bed)"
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
    let Err(e) = refused else {
        panic!("the lock-step link connected to a bed in another run");
    };
    assert_eq!(
        e,
        LinkError::OtherRun {
            bed: "busy".into(),
            run: other_run,
        }
    );
    assert_eq!(
        e.to_string(),
        format!(
            "transport: bed `busy` follows run {other_run} of another daemon: refused (one daemon per bed)"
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
    let Err(e) = result else {
        panic!("not stopped: {result:?}");
    };
    assert_eq!(
        e,
        LinkError::Stopped {
            bed: "absent".into()
        }
    );
    assert_eq!(
        e.to_string(),
        "stopped while waiting for bed `absent` to be alive and measuring: no set-point was sent"
    );
}

#[test]
fn telemetry_of_another_run_is_refused_and_counted_and_never_reaches_the_charge_balance() {
    use ptb_protocol::{present, DynoMeasurement, PowertrainTelemetry};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let other = ptb_zenoh::open(&ZenohConfig::connecting(vec![endpoint.clone()])).unwrap();
    let bed = bed_sim_node::spawn::realtime(
        &bed_config(HYBRID),
        &ZenohConfig::connecting(vec![endpoint]),
        "soc",
        &BedOptions {
            setpoint_timeout_s: 0.5,
            ..BedOptions::default()
        },
    )
    .unwrap();
    let run_id = ptbd::runner::new_run_id();
    let foreign_run = run_id + 1;
    // What the real bed publishes (any telemetry not of the foreign run), and when it follows
    // the run, as the daemon's session hears it.
    let real = Arc::new(Mutex::new(Vec::<PowertrainTelemetry>::new()));
    let _real = {
        let real = real.clone();
        ptb_zenoh::subscribe::<PowertrainTelemetry>(&daemon, "soc", move |t| match t {
            Ok(t) if t.run_id != foreign_run => real.lock().unwrap().push(t),
            _ => {}
        })
        .unwrap()
    };
    let following = Arc::new(AtomicBool::new(false));
    let _following = {
        let following = following.clone();
        ptb_zenoh::subscribe::<DynoMeasurement>(&daemon, "soc", move |m| {
            if m.is_ok_and(|m| m.run_id == run_id) {
                following.store(true, Ordering::Relaxed);
            }
        })
        .unwrap()
    };
    // Once the bed follows the run, a second publisher (a session of its own) sends 50
    // telemetry messages of another run, ahead of the bed's in sequence and time, with an
    // empty storage.
    const FOREIGN: u64 = 50;
    let foreign = {
        let (following, session) = (following.clone(), other.clone());
        std::thread::spawn(move || {
            let deadline = std::time::Instant::now() + Duration::from_secs(10);
            while !following.load(Ordering::Relaxed) {
                assert!(
                    std::time::Instant::now() < deadline,
                    "the bed did not follow the run within 10 s"
                );
                std::thread::sleep(Duration::from_millis(5));
            }
            let mut telemetry =
                ptb_zenoh::publisher::<PowertrainTelemetry>(&session, "soc").unwrap();
            for i in 0..FOREIGN {
                let t = PowertrainTelemetry {
                    header: Header::new(1_000_000 + i, ptb_zenoh::header_time_ns()),
                    bed_time_s: 1e6 + i as f64,
                    present: present::STORAGE,
                    storage_soc: 0.01,
                    storage_voltage_v: 400.0,
                    storage_current_a: 0.0,
                    storage_energy_j: -3.6e9,
                    engine_speed_rad_s: 0.0,
                    engine_torque_nm: 0.0,
                    emachine_speed_rad_s: 0.0,
                    emachine_torque_nm: 0.0,
                    gear: 0,
                    shifting: false,
                    run_id: foreign_run,
                };
                telemetry.put(&t).unwrap();
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };
    let options = RealtimeOptions {
        rate_hz: 1000.0,
        duration_s: Some(3.0),
        max_measurement_age_ms: 500.0,
        startup_timeout_s: 10.0,
        ..RealtimeOptions::default()
    };
    let info = RunInfo {
        mode: "realtime".into(),
        bed: "soc".into(),
        rate_hz: 1000.0,
        run_id,
    };
    let controller = controller(cwtvc(200.0, None), 200.0, 0.001);
    let _claim = claim_bed(&daemon, "soc").unwrap();
    let stop = Arc::new(ptbd::stop::StopFlags::default());
    let summary =
        ptbd::realtime::run(controller, &daemon, "soc", &options, &info, stop, None).unwrap();
    foreign.join().unwrap();
    drop(bed);
    // Every foreign message was sent during the run: refused and counted, nothing else was.
    assert_eq!(summary.rejected_messages, FOREIGN, "{summary}");
    assert!(summary.fault.is_none(), "{summary}");
    // The SOC at both ends and the energy change are those of two of the real bed's messages.
    let real = real.lock().unwrap();
    let of_real = |soc: f64| {
        real.iter()
            .find(|t| t.storage_soc == soc)
            .copied()
            .unwrap_or_else(|| panic!("SOC {soc} is not one the real bed published"))
    };
    let (start, end) = (
        of_real(summary.storage_soc_start.unwrap()),
        of_real(summary.storage_soc_end.unwrap()),
    );
    assert!(
        start.storage_soc > 0.1 && end.storage_soc > 0.1,
        "{summary}"
    );
    let change_kwh = (end.storage_energy_j - start.storage_energy_j) / 3.6e6;
    assert!(
        (summary.storage_energy_change_kwh.unwrap() - change_kwh).abs() < 1e-12,
        "{summary}"
    );
    assert!(change_kwh.abs() < 1.0, "{change_kwh} kWh in 3 s");
}

//! Preconditioning commands over real Zenoh (docs/protocol.md, section 10): the queryable
//! `ptb/v1/<bed>/precondition` of bed-sim's lock-step server (carried out in bed time before it
//! replies; the next run begins on the preconditioned plant) and of its real-time server
//! (`running`, then `done` to the daemon's `status` queries; the soak and warm-up of the
//! thermal state).

use ptb_zenoh::loopback::Role;
use std::time::Duration;

use bed_sim::realtime::BedOptions;
use ptb_protocol::keys;
use ptb_protocol::precondition::{PreconditionCommand, PreconditionReply, ReplyError};
use ptb_zenoh::ZenohConfig;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::link::{precondition_over_zenoh, BedLink, LinkError};
use ptbd_integration::{
    bed_config, controller, cwtvc, rated_power_kw, run_lockstep, HYBRID, HYBRID_TRUCK,
};

/// The cycler's power in the tests, W.
const CYCLER_W: f64 = 50_000.0;

#[test]
fn a_lockstep_bed_preconditions_in_bed_time_and_the_run_begins_there() {
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let config = bed_config(HYBRID);
    let _bed =
        bed_sim_node::spawn::lockstep(&config, &ZenohConfig::connecting(vec![endpoint]), "pre1")
            .unwrap();
    let mut link = ZenohLockstep::connect(&daemon, "pre1", Duration::from_secs(10)).unwrap();

    let before = link.precondition(&PreconditionCommand::Status).unwrap();
    assert_eq!(before.bed_time_s, 0.0);
    assert_eq!(before.coolant_temperature_degc, None);
    let initial_soc = before.storage_soc.expect("the hybrid has a storage");
    let target = initial_soc + 0.2;
    let done = link
        .precondition(&PreconditionCommand::Soc {
            target,
            power_w: CYCLER_W,
        })
        .unwrap();
    let soc = done.storage_soc.unwrap();
    assert!((soc - target).abs() <= 0.001, "SOC {soc}, target {target}");
    // The cycler took bed time: at least the energy over its power (the storage holds
    // well above 1 kWh per 0.1 SOC).
    assert!(
        done.bed_time_s > 0.1 * 3.6e6 / CYCLER_W,
        "{}",
        done.bed_time_s
    );

    // The parallel hybrid has no thermal engine state: warm-up is refused with the reason.
    match link.precondition(&PreconditionCommand::WarmUp) {
        Err(LinkError::Refused {
            bed,
            command: PreconditionCommand::WarmUp,
            reason: ReplyError::Refused {
                reason: Some(reason),
            },
        }) if bed == "pre1" => assert!(reason.contains("thermal state"), "{reason}"),
        other => panic!("warm-up on an engine without a thermal state: {other:?}"),
    }

    // A 20 s run begins on the preconditioned plant, not on a fresh one.
    let rated_kw = rated_power_kw(&config);
    let mut run = controller(cwtvc(rated_kw, Some(20.0)), rated_kw, 0.01);
    let summary = run_lockstep(&mut run, &mut link, "lockstep", "pre1");
    assert_eq!(summary.steps, 2000);
    let after = link.precondition(&PreconditionCommand::Status).unwrap();
    let soc_after = after.storage_soc.unwrap();
    assert!(
        (soc_after - target).abs() < 0.02,
        "SOC {soc_after} after the run, target {target}"
    );
    // Its time went on from the precondition's: 20 s of schedule and the controlled stop.
    let run_s = after.bed_time_s - done.bed_time_s;
    assert!(
        (20.0..25.0).contains(&run_s),
        "{run_s} s of bed time in the run"
    );
}

#[test]
fn a_realtime_bed_reports_running_then_done() {
    let (daemon, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let options = BedOptions {
        rate_hz: 1000.0,
        ..BedOptions::default()
    };
    let _bed = bed_sim_node::spawn::realtime(
        &bed_config(HYBRID_TRUCK),
        &ZenohConfig::connecting(vec![endpoint]),
        "pre2",
        &options,
    )
    .unwrap();
    ptb_zenoh::liveliness::wait_for(
        &daemon,
        &keys::bed_liveliness("pre2"),
        Duration::from_secs(10),
    )
    .unwrap();
    let reply = Duration::from_secs(5);
    let ask = |command| {
        precondition_over_zenoh(&daemon, "pre2", command, reply, Duration::from_secs(120))
    };

    // The loop reports its conditions within its first 100 ticks.
    let mut status = ask(&PreconditionCommand::Status);
    for _ in 0..50 {
        if status.is_ok() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
        status = ask(&PreconditionCommand::Status);
    }
    assert_eq!(status.unwrap().coolant_temperature_degc, Some(88.0));
    // A soak of one coolant time constant (3 h): 23 + (88 - 23)/e °C, in the loop's next ticks.
    let soaked = ask(&PreconditionCommand::Soak {
        duration_s: 10_800.0,
    })
    .unwrap();
    let coolant = soaked.coolant_temperature_degc.unwrap();
    let expected = 23.0 + 65.0 * (-1.0f64).exp();
    // The loop reports at most 100 ticks after the soak, the engine idling since (heating
    // its coolant by a few mK).
    assert!(
        (0.0..0.05).contains(&(coolant - expected)),
        "coolant {coolant} °C after the soak, expected {expected}"
    );
    let warm = ask(&PreconditionCommand::WarmUp).unwrap();
    assert_eq!(warm.coolant_temperature_degc, Some(88.0));
    assert!(warm.bed_time_s >= soaked.bed_time_s);

    // Refused: a target outside the storage's window (from the loop), and a malformed query
    // (at once, naming what is wrong).
    match ask(&PreconditionCommand::Soc {
        target: 0.99,
        power_w: 1e4,
    }) {
        // The loop refuses it in its reply to the `status` query that follows the command.
        Err(LinkError::Refused {
            bed,
            command: PreconditionCommand::Status,
            reason: ReplyError::Refused {
                reason: Some(reason),
            },
        }) if bed == "pre2" => assert!(reason.contains("window"), "{reason}"),
        other => panic!("a target outside the window: {other:?}"),
    }
    let text = ptb_zenoh::query::ask(
        &daemon,
        &keys::bed_precondition("pre2"),
        r#"{"command": "soc", "target": 0.5}"#,
        reply,
    )
    .unwrap()
    .expect("a reply");
    let refused: PreconditionReply = serde_json::from_str(&text).unwrap();
    assert!(!refused.ok);
    assert!(refused.error.unwrap().contains("power_w"), "{text}");
}

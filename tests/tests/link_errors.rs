//! Each way the link fails, made to happen over real Zenoh sessions on 127.0.0.1 (or the bed in
//! process): the [`LinkError`] variant names what failed, its message is the one the operator
//! reads.

use std::time::Duration;

use ptb_protocol::keys;
use ptb_protocol::precondition::{
    BedConditions, CommandError, PreconditionCommand, PreconditionReply, PreconditionState,
};
use ptb_zenoh::liveliness::LivelinessError;
use ptb_zenoh::loopback::Role;
use ptb_zenoh::query::{queryable, reply, reply_err};
use ptbd::link::inproc::InProcess;
use ptbd::link::lockstep::ZenohLockstep;
use ptbd::link::{precondition_over_zenoh, BedLink, LinkError};
use ptbd_core::realtime::{OptionsError, PolicyError, RealtimeOptions};
use ptbd_integration::{bed_config, controller, cwtvc, HYBRID};
use ptbd_record::RunInfo;
use zenoh::Wait;

const REPLY: Duration = Duration::from_millis(500);

/// `precondition_over_zenoh` against bed `bed` of `session`, waiting 0.5 s for each reply and
/// 1 s for the command's end.
fn ask(
    session: &zenoh::Session,
    bed: &str,
    command: &PreconditionCommand,
) -> Result<BedConditions, LinkError> {
    precondition_over_zenoh(session, bed, command, REPLY, Duration::from_secs(1))
}

/// A bed whose precondition queryable answers every query with `answer`.
fn answering(
    session: &zenoh::Session,
    bed: &str,
    answer: impl Fn(zenoh::query::Query) + Send + Sync + 'static,
) -> zenoh::query::Queryable<()> {
    queryable(session, &keys::bed_precondition(bed), answer).unwrap()
}

#[test]
fn an_invalid_command_is_refused_before_it_is_sent() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let e = ask(
        &session,
        "nobed",
        &PreconditionCommand::Soak { duration_s: -1.0 },
    )
    .unwrap_err();
    assert_eq!(e, LinkError::Command(CommandError::SoakDuration(-1.0)));
    assert_eq!(
        e.to_string(),
        "soak.duration_s must be finite and >= 0, got -1"
    );
}

#[test]
fn no_reply_names_the_bed_the_key_and_the_wait() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let e = ask(&session, "silent", &PreconditionCommand::Status).unwrap_err();
    assert!(
        matches!(&e, LinkError::NoReply { bed, key, timeout_s }
            if bed == "silent" && *key == keys::bed_precondition("silent") && *timeout_s == 0.5),
        "{e:?}"
    );
    assert_eq!(
        e.to_string(),
        "transport: bed `silent` did not answer the precondition query on \
         `ptb/v1/silent/precondition` within 0.5 s"
    );
}

#[test]
fn a_reply_that_is_no_precondition_reply_is_malformed() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let _bed = answering(&session, "garbled", |q| reply(&q, "not json").unwrap());
    let e = ask(&session, "garbled", &PreconditionCommand::Status).unwrap_err();
    assert!(
        matches!(&e, LinkError::MalformedReply { bed, .. } if bed == "garbled"),
        "{e:?}"
    );
    assert!(
        e.to_string()
            .starts_with("transport: bed `garbled`: malformed precondition reply: "),
        "{e}"
    );
}

#[test]
fn an_error_reply_is_a_refused_query_with_the_queryables_reason() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let _bed = answering(&session, "busy", |q| reply_err(&q, "busy").unwrap());
    let e = ask(&session, "busy", &PreconditionCommand::WarmUp).unwrap_err();
    assert_eq!(
        e,
        LinkError::QueryRefused {
            bed: "busy".into(),
            key: keys::bed_precondition("busy"),
            reason: "busy".into(),
        }
    );
    assert_eq!(
        e.to_string(),
        "transport: ptb/v1/busy/precondition refused the query: busy"
    );
}

#[test]
fn a_bed_that_refuses_names_the_command_and_its_reason() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let refusal = serde_json::to_string(&PreconditionReply::refused("no storage")).unwrap();
    let _bed = answering(&session, "nostorage", move |q| reply(&q, &refusal).unwrap());
    let command = PreconditionCommand::Soc {
        target: 0.5,
        power_w: 1e4,
    };
    let e = ask(&session, "nostorage", &command).unwrap_err();
    assert!(
        matches!(&e, LinkError::Refused { bed, command: c, reason: ptb_protocol::precondition::ReplyError::Refused { reason: Some(r) } }
            if bed == "nostorage" && *c == command && r == "no storage"),
        "{e:?}"
    );
    assert_eq!(
        e.to_string(),
        "bed `nostorage` refused Soc { target: 0.5, power_w: 10000.0 }: no storage"
    );
}

#[test]
fn a_command_still_running_at_the_deadline_is_not_done() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let conditions = BedConditions {
        bed_time_s: 1.0,
        storage_soc: None,
        coolant_temperature_degc: Some(40.0),
        aftertreatment_temperature_degc: None,
    };
    let running = serde_json::to_string(&PreconditionReply::accepted(
        PreconditionState::Running,
        conditions,
    ))
    .unwrap();
    let _bed = answering(&session, "slow", move |q| reply(&q, &running).unwrap());
    let e = ask(&session, "slow", &PreconditionCommand::WarmUp).unwrap_err();
    assert_eq!(
        e,
        LinkError::NotDone {
            bed: "slow".into(),
            command: PreconditionCommand::WarmUp,
            timeout_s: 1,
            state: PreconditionState::Running,
            conditions: Box::new(conditions),
        }
    );
    assert!(
        e.to_string().starts_with(
            "transport: bed `slow` did not report WarmUp done within 1 s (last: Running, "
        ),
        "{e}"
    );
}

#[test]
fn a_bed_in_process_that_cannot_warm_up_says_why() {
    let bed = bed_sim::Bed::new(&bed_config(HYBRID)).unwrap();
    let e = InProcess::new(bed)
        .precondition(&PreconditionCommand::WarmUp)
        .unwrap_err();
    assert!(
        matches!(
            e,
            LinkError::Procedure(bed_sim::procedure::ProcedureError::Refused(_))
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("thermal state"), "{e}");
}

#[test]
fn a_lock_step_link_to_an_absent_bed_names_its_token() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let Err(e) = ZenohLockstep::connect(&session, "absent", Duration::from_millis(200)) else {
        panic!("connected to no bed");
    };
    assert_eq!(
        e,
        LinkError::Liveliness(LivelinessError::Absent {
            key: keys::bed_liveliness("absent"),
            timeout_ms: 200,
        })
    );
    assert_eq!(
        e.to_string(),
        "transport: no liveliness token `ptb/v1/absent/alive/bed` within 200 ms"
    );
}

#[test]
fn a_closed_session_fails_with_zenohs_reason() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    session.close().wait().unwrap();
    let Err(e) = ZenohLockstep::connect(&session, "closed", Duration::from_millis(200)) else {
        panic!("connected over a closed session");
    };
    assert!(
        matches!(&e, LinkError::Zenoh { bed, .. } if bed == "closed"),
        "{e:?}"
    );
}

fn realtime_run(
    session: &zenoh::Session,
    bed: &str,
    options: &RealtimeOptions,
) -> Result<ptbd_report::summary::Summary, LinkError> {
    let info = RunInfo {
        mode: "realtime".into(),
        bed: bed.into(),
        rate_hz: options.rate_hz,
        run_id: ptbd::runner::new_run_id(),
    };
    let controller = controller(cwtvc(200.0, Some(10.0)), 200.0, 0.001);
    let stop = std::sync::Arc::new(ptbd::stop::StopFlags::default());
    ptbd::realtime::run(controller, session, bed, options, &info, stop, None)
}

#[test]
fn a_realtime_start_without_a_measuring_bed_names_its_timeout() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let options = RealtimeOptions {
        rate_hz: 1000.0,
        duration_s: Some(1.0),
        startup_timeout_s: 0.25,
        ..RealtimeOptions::default()
    };
    let e = realtime_run(&session, "quiet", &options).unwrap_err();
    assert_eq!(
        e,
        LinkError::NotMeasuring {
            bed: "quiet".into(),
            timeout_s: 0.25,
        }
    );
    assert_eq!(
        e.to_string(),
        "transport: bed `quiet` is not alive and measuring after 0.25 s (is it running in real \
         time on the configured endpoints?)"
    );
}

#[test]
fn a_realtime_run_at_a_rate_out_of_bounds_has_no_policy() {
    let (session, _endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
    let options = RealtimeOptions {
        rate_hz: 10.0,
        duration_s: Some(1.0),
        ..RealtimeOptions::default()
    };
    let e = realtime_run(&session, "slowloop", &options).unwrap_err();
    assert_eq!(
        e,
        LinkError::Policy(PolicyError::Options(OptionsError::Rate(10.0)))
    );
    assert_eq!(
        e.to_string(),
        "transport: loop rate 10 Hz must be in 100-10000"
    );
}

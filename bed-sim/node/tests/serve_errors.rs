//! Why the servers do not serve, by variant of [`ServeError`]: an invalid configuration, option
//! or fault, and Zenoh declarations on a session that is closed. The messages are those of the
//! errors they carry.

use std::sync::atomic::AtomicBool;

use bed_sim::realtime::BedOptions;
use bed_sim::{Bed, BedConfig};
use bed_sim_node::faults::{Faults, FaultsError};
use bed_sim_node::lockstep::serve_lockstep;
use bed_sim_node::realtime::serve_realtime;
use bed_sim_node::ServeError;
use ptb_zenoh::loopback::Role;
use zenoh::{Session, Wait};

const CONVENTIONAL: &str = include_str!("../../../configs/bed-sim/conventional.toml");

/// Set before the servers start: one that starts despite the error returns at once (and the
/// test fails on its `Ok`) instead of serving for ever.
static STOPPED: AtomicBool = AtomicBool::new(true);

fn shipped() -> BedConfig {
    BedConfig::from_toml_str(CONVENTIONAL).unwrap()
}

fn session() -> Session {
    ptb_zenoh::loopback::open(Role::Peer).unwrap().0
}

/// The error of the lock-step server of `config` with `faults` on `session`.
fn lockstep_error(session: &Session, config: &BedConfig, faults: &Faults) -> ServeError {
    serve_lockstep(session, "b", config, false, faults, &STOPPED).unwrap_err()
}

/// The error of the real-time server of the shipped bed with `options` and `faults` on
/// `session`.
fn realtime_error(session: &Session, options: &BedOptions, faults: &Faults) -> ServeError {
    let bed = Bed::new(&shipped()).unwrap();
    serve_realtime(session, "b", bed, options, faults, &STOPPED).unwrap_err()
}

#[test]
fn declarations_on_a_closed_session_fail_with_zenohs_error() {
    let session = session();
    session.close().wait().unwrap();
    let lockstep = lockstep_error(&session, &shipped(), &Faults::default());
    let ServeError::Declare(zenoh) = &lockstep else {
        panic!("not a declaration's error: {lockstep:?}");
    };
    assert_eq!(lockstep.to_string(), zenoh.to_string());
    assert!(std::error::Error::source(&lockstep).is_some());
    let realtime = realtime_error(&session, &BedOptions::default(), &Faults::default());
    assert!(matches!(realtime, ServeError::Declare(_)), "{realtime:?}");
}

#[test]
fn an_invalid_configuration_option_or_fault_is_refused_before_any_declaration() {
    let session = session();
    let config = BedConfig {
        physics_rate_hz: 0.0,
        ..shipped()
    };
    let invalid = lockstep_error(&session, &config, &Faults::default());
    assert!(matches!(&invalid, ServeError::Config(e) if e.field() == "physics_rate_hz"));
    assert_eq!(
        invalid.to_string(),
        Bed::new(&config).err().unwrap().to_string()
    );

    let options = BedOptions {
        rate_hz: 0.0,
        ..BedOptions::default()
    };
    let invalid = realtime_error(&session, &options, &Faults::default());
    assert!(matches!(&invalid, ServeError::Option(e) if e.field == "rate_hz"));
    assert_eq!(
        invalid.to_string(),
        options.validate().unwrap_err().to_string()
    );

    let crashing = Faults {
        config: toml::from_str("[[inject]]\nfault = \"crash\"\nat_s = 1\n").unwrap(),
        ..Faults::default()
    };
    let refused = realtime_error(&session, &BedOptions::default(), &crashing);
    assert!(matches!(
        refused,
        ServeError::Faults(FaultsError::Crash { index: 0 })
    ));
    assert_eq!(
        refused.to_string(),
        "faults.inject[0].fault is `crash`, which only the bed-sim process can do (an embedded \
         bed cannot crash its host)"
    );
    assert!(matches!(
        lockstep_error(&session, &shipped(), &crashing),
        ServeError::Faults(FaultsError::Crash { index: 0 })
    ));
}

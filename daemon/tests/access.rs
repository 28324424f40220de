//! Access control and authentication with the shipped Zenoh configurations (configs/zenoh/):
//! a router opened in process from `router.json5` (its ACL verbatim; only the listen endpoint,
//! the dictionary file and, for mTLS, the certificates are put over it), clients opened from the
//! role files with the test's endpoint and generated passwords, a real `ptbd serve` (daemon role)
//! and real `bed-sim` processes (bed role) through it. Three beds and three services through one
//! router, seen by one monitor, each run valid.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{bed_sim_binary, scratch, spawn_serve, Proc};
use ptb_protocol::keys;
use serde_json::Value;
use zenoh::{Config, Session, Wait};

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");
const ROLES: [&str; 4] = ["daemon", "bed", "operator", "monitor"];
/// The router's address in the shipped client files, replaced by the test's.
const ROUTER_PLACEHOLDER: &str = "tcp/ptb-router.lab:7447";
/// The password placeholder of the shipped client files.
const PASSWORD_PLACEHOLDER: &str = "CHANGE-ME";

/// A router from `configs/zenoh/router.json5` on a port of its own, with generated credentials.
struct Lab {
    dir: PathBuf,
    endpoint: String,
    passwords: BTreeMap<&'static str, String>,
    _router: Session,
}

fn shipped(name: &str) -> PathBuf {
    Path::new(CONFIGS).join("zenoh").join(name)
}

fn set(config: &mut Config, key: &str, json5: &str) {
    config
        .insert_json5(key, json5)
        .unwrap_or_else(|e| panic!("{key} = {json5}: {e}"));
}

impl Lab {
    /// User/password authentication over TCP.
    fn usrpwd(name: &str) -> Self {
        let dir = scratch(name);
        let passwords: BTreeMap<_, _> = ROLES
            .iter()
            .map(|role| {
                (
                    *role,
                    format!("{role}-{}-{:x}", std::process::id(), nanos()),
                )
            })
            .collect();
        let dictionary = dir.join("credentials.txt");
        let lines: String = passwords
            .iter()
            .map(|(u, p)| format!("{u}:{p}\n"))
            .collect();
        std::fs::write(&dictionary, lines).unwrap();
        let endpoint = ptb_zenoh::loopback_endpoint().unwrap();
        Self::open(dir, endpoint, passwords, |config| {
            set(
                config,
                "transport/auth/usrpwd/dictionary_file",
                &format!("{:?}", dictionary.to_str().unwrap()),
            );
        })
    }

    /// mTLS: the router's TLS block of `router.json5` (commented out there) with certificates of
    /// a CA generated here; no passwords.
    fn mtls(name: &str) -> (Self, Pki) {
        let dir = scratch(name);
        let pki = Pki::new(&dir);
        let endpoint = ptb_zenoh::loopback_endpoint()
            .unwrap()
            .replace("tcp/", "tls/");
        let passwords = ROLES.iter().map(|r| (*r, String::new())).collect();
        let (cert, key) = pki.issue("router");
        let lab = Self::open(dir, endpoint, passwords, |config| {
            set(config, "transport/auth/usrpwd/dictionary_file", "null");
            set(
                config,
                "transport/link/tls",
                &format!(
                    "{{root_ca_certificate: {:?}, listen_certificate: {cert:?}, \
                     listen_private_key: {key:?}, enable_mtls: true}}",
                    pki.ca
                ),
            );
        });
        (lab, pki)
    }

    fn open(
        dir: PathBuf,
        endpoint: String,
        passwords: BTreeMap<&'static str, String>,
        auth: impl FnOnce(&mut Config),
    ) -> Self {
        let mut config = Config::from_file(shipped("router.json5")).unwrap();
        set(&mut config, "listen/endpoints", &format!("[{endpoint:?}]"));
        auth(&mut config);
        let router = zenoh::open(config).wait().unwrap();
        Self {
            dir,
            endpoint,
            passwords,
            _router: router,
        }
    }

    /// A TLS client of `role`: its shipped file without the password, and the certificate of
    /// common name `cn` (none: `None`).
    fn tls_client(&self, pki: &Pki, role: &str, cn: Option<&str>) -> Result<Session, String> {
        let text = std::fs::read_to_string(self.client_file(role, None)).unwrap();
        let text: String = text
            .lines()
            .filter(|l| !l.contains("usrpwd:"))
            .map(|l| format!("{l}\n"))
            .collect();
        let path = self.dir.join(format!("{role}-tls.json5"));
        std::fs::write(&path, text).unwrap();
        let mut config = Config::from_file(&path).unwrap();
        let tls = match cn {
            Some(cn) => {
                let (cert, key) = pki.issue(cn);
                format!(
                    "{{root_ca_certificate: {:?}, connect_certificate: {cert:?}, \
                     connect_private_key: {key:?}, enable_mtls: true}}",
                    pki.ca
                )
            }
            None => format!("{{root_ca_certificate: {:?}}}", pki.ca),
        };
        set(&mut config, "transport/link/tls", &tls);
        zenoh::open(config).wait().map_err(|e| e.to_string())
    }

    /// The shipped client file of `role` with this lab's router and `password` (the role's own
    /// when `None`), written into the lab's directory.
    fn client_file(&self, role: &str, password: Option<&str>) -> PathBuf {
        let text = std::fs::read_to_string(shipped(&format!("{role}.json5"))).unwrap();
        assert!(text.contains(ROUTER_PLACEHOLDER) && text.contains(PASSWORD_PLACEHOLDER));
        let password = password.unwrap_or(&self.passwords[role]);
        let text = text
            .replace(ROUTER_PLACEHOLDER, &self.endpoint)
            .replace(PASSWORD_PLACEHOLDER, password);
        let path = self.dir.join(format!("{role}-{password}.json5"));
        // Written once: a process started before may be reading it.
        if !path.exists() {
            let partial = path.with_extension("partial");
            std::fs::write(&partial, text).unwrap();
            std::fs::rename(&partial, &path).unwrap();
        }
        path
    }

    /// A client session of `role` with `password` (the role's own when `None`).
    fn try_client(&self, role: &str, password: Option<&str>) -> Result<Session, String> {
        let file = self.client_file(role, password);
        ptb_zenoh::open(&ptb_zenoh::ZenohConfig::connecting(vec![]).with_file(file))
    }

    fn client(&self, role: &str) -> Session {
        self.try_client(role, None)
            .unwrap_or_else(|e| panic!("{role}: {e}"))
    }

    /// `ptbd serve` for `bed` in lock-step, as the daemon role through the router.
    fn serve(&self, bed: &str) -> Proc {
        let zenoh = self.client_file("daemon", None);
        let config = self.dir.join(format!("serve-{bed}.toml"));
        std::fs::write(
            &config,
            format!(
                "[bed]\nid = {bed:?}\n[zenoh]\nconfig = {:?}\n[run]\nclock = \"lockstep\"\n\
                 data_dir = \"data-{bed}\"\ntests_dir = \".\"\nstate_rate_hz = 20\n",
                zenoh.to_str().unwrap()
            ),
        )
        .unwrap();
        spawn_serve(&config)
    }

    /// A lock-step `bed-sim` for `bed` as the bed role: its TOML is the shipped parallel hybrid
    /// with a `[zenoh]` section naming the bed's client file.
    fn bed_sim(&self, bed: &str) -> Proc {
        let zenoh = self.client_file("bed", None);
        let base =
            std::fs::read_to_string(format!("{CONFIGS}/bed-sim/parallel-hybrid.toml")).unwrap();
        let config = self.dir.join(format!("bed-{bed}.toml"));
        std::fs::write(
            &config,
            format!("{base}\n[zenoh]\nconfig = {:?}\n", zenoh.to_str().unwrap()),
        )
        .unwrap();
        Proc(
            Command::new(bed_sim_binary())
                .args(["--config", config.to_str().unwrap(), "--bed-id", bed])
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    }
}

/// A certificate authority made for one test, and the certificates it issues (PEM files).
struct Pki {
    dir: PathBuf,
    ca: String,
    issuer: rcgen::Issuer<'static, rcgen::KeyPair>,
}

impl Pki {
    fn new(dir: &Path) -> Self {
        let key = rcgen::KeyPair::generate().unwrap();
        let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, "ptbd test CA");
        let cert = params.self_signed(&key).unwrap();
        let ca = dir.join("ca.pem");
        std::fs::write(&ca, cert.pem()).unwrap();
        Self {
            dir: dir.to_owned(),
            ca: ca.to_str().unwrap().to_owned(),
            issuer: rcgen::Issuer::new(params, key),
        }
    }

    /// A certificate of common name `cn` for 127.0.0.1: the paths of its PEM and its key's.
    fn issue(&self, cn: &str) -> (String, String) {
        let key = rcgen::KeyPair::generate().unwrap();
        let mut params =
            rcgen::CertificateParams::new(vec!["127.0.0.1".to_owned(), "localhost".to_owned()])
                .unwrap();
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, cn);
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        let (cert_path, key_path) = (
            self.dir.join(format!("{cn}.pem")),
            self.dir.join(format!("{cn}-key.pem")),
        );
        std::fs::write(&cert_path, cert.pem()).unwrap();
        std::fs::write(&key_path, key.serialize_pem()).unwrap();
        let path = |p: PathBuf| p.to_str().unwrap().to_owned();
        (path(cert_path), path(key_path))
    }
}

fn nanos() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos()
}

/// Counts the samples on `key` by their first byte.
fn count_by_tag(
    session: &Session,
    key: &str,
) -> (
    zenoh::pubsub::Subscriber<()>,
    Arc<Mutex<BTreeMap<u8, usize>>>,
) {
    let counts = Arc::new(Mutex::new(BTreeMap::new()));
    let c = counts.clone();
    let subscriber = session
        .declare_subscriber(key.to_owned())
        .callback(move |sample| {
            let tag = sample.payload().to_bytes().first().copied().unwrap_or(0);
            *c.lock().unwrap().entry(tag).or_insert(0) += 1;
        })
        .wait()
        .unwrap();
    (subscriber, counts)
}

fn count(counts: &Mutex<BTreeMap<u8, usize>>, tag: u8) -> usize {
    counts.lock().unwrap().get(&tag).copied().unwrap_or(0)
}

/// Publishes `tag` on `key` every 20 ms until `done` (at most `timeout`).
fn publish_until(
    session: &Session,
    key: &str,
    tag: u8,
    timeout: Duration,
    done: impl Fn() -> bool,
) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "`{}` never arrived", tag as char);
        session.put(key.to_owned(), vec![tag]).wait().unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn ask(session: &Session, key: &str, payload: &str) -> Option<Value> {
    ptb_zenoh::query::ask(session, key, payload, Duration::from_secs(2))
        .unwrap()
        .map(|text| serde_json::from_str(&text).unwrap())
}

#[test]
fn a_wrong_or_missing_password_cannot_connect_and_the_right_one_can() {
    let lab = Lab::usrpwd("access-auth");
    for role in ROLES {
        lab.client(role);
    }
    let wrong = lab.try_client("operator", Some("not-the-password"));
    assert!(wrong.is_err(), "a wrong password connected");
    // No credentials at all: the shipped file without its `usrpwd` line.
    let text = std::fs::read_to_string(lab.client_file("monitor", None)).unwrap();
    let anonymous: String = text
        .lines()
        .filter(|l| !l.contains("usrpwd:"))
        .map(|l| format!("{l}\n"))
        .collect();
    let path = lab.dir.join("anonymous.json5");
    std::fs::write(&path, anonymous).unwrap();
    let none = ptb_zenoh::open(&ptb_zenoh::ZenohConfig::connecting(vec![]).with_file(path));
    assert!(none.is_err(), "no password connected");
}

#[test]
fn only_the_daemon_role_reaches_the_bed_with_set_points() {
    let lab = Lab::usrpwd("access-setpoints");
    let key = keys::key::<ptb_protocol::DynoSetpoint>("acl1");
    let bed = lab.client("bed");
    let (_bed_sub, at_bed) = count_by_tag(&bed, &key);
    let monitor = lab.client("monitor");
    let (_monitor_sub, at_monitor) = count_by_tag(&monitor, "ptb/v1/**");
    let daemon = lab.client("daemon");
    // The daemon's set-points arrive (at the bed and at the monitor, which sees everything).
    publish_until(&daemon, &key, b'D', Duration::from_secs(10), || {
        count(&at_bed, b'D') > 0 && count(&at_monitor, b'D') > 0
    });
    // A monitor's, a bed credential's and an operator's are dropped by the router.
    let other_bed = lab.client("bed");
    let operator = lab.client("operator");
    for _ in 0..50 {
        for (session, tag) in [(&monitor, b'M'), (&other_bed, b'B'), (&operator, b'O')] {
            session.put(key.clone(), vec![tag]).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // Then the daemon's again, to know the others had their time to arrive.
    let before = count(&at_bed, b'D');
    publish_until(&daemon, &key, b'D', Duration::from_secs(10), || {
        count(&at_bed, b'D') >= before + 20
    });
    std::thread::sleep(Duration::from_millis(300));
    let at_bed = at_bed.lock().unwrap().clone();
    assert_eq!(
        at_bed.keys().copied().collect::<Vec<_>>(),
        vec![b'D'],
        "only the daemon's set-points reach the bed: {at_bed:?}"
    );
    // The monitor, which subscribes to everything, gets none of them from the router either
    // (its own it gets from its own session).
    assert_eq!((count(&at_monitor, b'B'), count(&at_monitor, b'O')), (0, 0));
}

#[test]
fn the_operator_commands_a_served_bed_a_monitor_only_reads_its_status() {
    let lab = Lab::usrpwd("access-control");
    let bed = "acl2";
    let _service = lab.serve(bed);
    let operator = lab.client("operator");
    ptb_zenoh::liveliness::wait_for(
        &operator,
        &keys::daemon_liveliness(bed),
        Duration::from_secs(30),
    )
    .unwrap();
    let monitor = lab.client("monitor");
    let bed_credential = lab.client("bed");
    let control = keys::daemon_control(bed);
    let status = keys::daemon_status(bed);
    let load = r#"{"command": "load", "config_toml": "rated_power_kw = 200\nschedule = \"cwtvc\"\ncertification = false\n", "source": "acl.toml"}"#;

    // A monitor and a bed get no answer to a command; the monitor reads the status.
    assert_eq!(ask(&monitor, &control, load), None);
    assert_eq!(ask(&bed_credential, &control, load), None);
    assert_eq!(ask(&bed_credential, &status, "{}"), None);
    let idle = ask(&monitor, &status, "{}").expect("the monitor reads the status");
    assert_eq!(idle["state"], "IDLE", "the refused commands did nothing");

    // The operator's command is carried out.
    let loaded = ask(&operator, &control, load).expect("the operator is answered");
    assert_eq!(loaded["ok"], true, "{loaded}");
    assert_eq!(loaded["state"], "LOADED");
    let status = ask(&monitor, &status, "{}").unwrap();
    assert_eq!(status["state"], "LOADED");
    assert_eq!(status["loaded"]["rated_power_kw"], 200.0);
}

#[test]
fn three_beds_and_three_services_through_one_router_each_run_valid() {
    let lab = Lab::usrpwd("access-three-beds");
    let beds = ["lab1", "lab2", "lab3"];
    let monitor = lab.client("monitor");
    let seen: Arc<Mutex<BTreeMap<String, usize>>> = Arc::default();
    let s = seen.clone();
    let _states = monitor
        .declare_subscriber("ptb/v1/*/daemon/state")
        .callback(move |sample| {
            let bed = sample
                .key_expr()
                .as_str()
                .split('/')
                .nth(2)
                .unwrap()
                .to_owned();
            *s.lock().unwrap().entry(bed).or_insert(0) += 1;
        })
        .wait()
        .unwrap();
    let _procs: Vec<Proc> = beds
        .iter()
        .flat_map(|bed| [lab.serve(bed), lab.bed_sim(bed)])
        .collect();
    let operator = lab.client("operator");
    let schedule = lab.dir.join("short.csv");
    std::fs::write(
        &schedule,
        "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,60,2\n55,60,0\n75,0,-1\n80,0,0\n",
    )
    .unwrap();
    let load = serde_json::json!({
        "command": "load",
        // 80 s are far from charge-neutral: the balance is not what this test checks.
        "config_toml": format!(
            "rated_power_kw = 200\nschedule = {:?}\ncertification = false\n\
             [charge_balance]\nmax_energy_ratio = 0.5\n",
            schedule.to_str().unwrap()
        ),
        "source": "short.toml",
    })
    .to_string();
    for bed in beds {
        for key in [keys::daemon_liveliness(bed), keys::bed_liveliness(bed)] {
            ptb_zenoh::liveliness::wait_for(&operator, &key, Duration::from_secs(30)).unwrap();
        }
    }
    for bed in beds {
        let control = keys::daemon_control(bed);
        for command in [
            load.as_str(),
            r#"{"command": "arm"}"#,
            r#"{"command": "start"}"#,
        ] {
            let reply = retry_until_ok(&operator, &control, command);
            assert_eq!(reply["ok"], true, "{bed}: {reply}");
        }
    }
    for bed in beds {
        let deadline = Instant::now() + Duration::from_secs(120);
        let result = loop {
            let status = ask(&monitor, &keys::daemon_status(bed), "{}").unwrap();
            if status["state"] == "FINISHED" {
                break status["last_result"].clone();
            }
            assert!(Instant::now() < deadline, "{bed}: {status}");
            std::thread::sleep(Duration::from_millis(200));
        };
        assert_eq!(result["valid"], true, "{bed}: {result}");
        assert_eq!(result["completed"], true, "{bed}: {result}");
    }
    let seen = seen.lock().unwrap().clone();
    assert_eq!(
        seen.keys().map(String::as_str).collect::<Vec<_>>(),
        beds.to_vec(),
        "one monitor session sees every bed's state"
    );
}

/// `arm` may need the bed's first measurement (lock-step: the service's probe): a refused
/// command is asked again for up to 10 s.
fn retry_until_ok(session: &Session, key: &str, command: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let reply = ask(session, key, command).expect("the operator is answered");
        if reply["ok"] == true || Instant::now() > deadline {
            return reply;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn with_mtls_a_client_needs_a_certificate_and_its_common_name_is_its_role() {
    let (lab, pki) = Lab::mtls("access-mtls");
    assert!(
        lab.tls_client(&pki, "daemon", None).is_err(),
        "a client without a certificate connected"
    );
    let key = keys::key::<ptb_protocol::DynoSetpoint>("tls1");
    let bed = lab.tls_client(&pki, "bed", Some("bed")).unwrap();
    let (_sub, at_bed) = count_by_tag(&bed, &key);
    let daemon = lab.tls_client(&pki, "daemon", Some("daemon")).unwrap();
    publish_until(&daemon, &key, b'D', Duration::from_secs(10), || {
        count(&at_bed, b'D') > 0
    });
    // A certificate named `monitor` is the monitor role: its set-points go nowhere.
    let monitor = lab.tls_client(&pki, "monitor", Some("monitor")).unwrap();
    for _ in 0..50 {
        monitor.put(key.clone(), vec![b'M']).wait().unwrap();
    }
    let before = count(&at_bed, b'D');
    publish_until(&daemon, &key, b'D', Duration::from_secs(10), || {
        count(&at_bed, b'D') >= before + 20
    });
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(count(&at_bed, b'M'), 0);
}

/// The router's cost: a set-point-sized ping from the daemon role answered by the bed role at
/// once, through the router and between two peers directly, one after the other in one run
/// (printed for the closing note and docs/deployment.md; no timed assertion).
#[test]
fn measure_the_round_trip_through_the_router_against_peer_to_peer() {
    let lab = Lab::usrpwd("access-round-trip");
    let routed = round_trip(&lab.client("daemon"), &lab.client("bed"), "rt1");
    let endpoint = ptb_zenoh::loopback_endpoint().unwrap();
    let listener =
        ptb_zenoh::open(&ptb_zenoh::ZenohConfig::listening(vec![endpoint.clone()])).unwrap();
    let connector = ptb_zenoh::open(&ptb_zenoh::ZenohConfig::connecting(vec![endpoint])).unwrap();
    let direct = round_trip(&listener, &connector, "rt2");
    eprintln!(
        "round trip p50 / p99, µs: through the router {:.0} / {:.0}, peer to peer {:.0} / {:.0}",
        routed.0, routed.1, direct.0, direct.1
    );
    assert!(routed.0 > 0.0 && direct.0 > 0.0);
}

/// Median and 99th percentile of 2000 round trips, µs: `daemon` puts a set-point-sized payload,
/// `bed` answers each on the measurement key.
fn round_trip(daemon: &Session, bed: &Session, bed_id: &str) -> (f64, f64) {
    let (setpoint, measurement) = (
        keys::key::<ptb_protocol::DynoSetpoint>(bed_id),
        keys::key::<ptb_protocol::DynoMeasurement>(bed_id),
    );
    let echo = bed.declare_publisher(measurement.clone()).wait().unwrap();
    let _answer = bed
        .declare_subscriber(setpoint.clone())
        .callback(move |sample| {
            echo.put(sample.payload().clone()).wait().unwrap();
        })
        .wait()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let _back = daemon
        .declare_subscriber(measurement)
        .callback(move |_| {
            let _ = tx.send(Instant::now());
        })
        .wait()
        .unwrap();
    let ping = daemon.declare_publisher(setpoint).wait().unwrap();
    let payload = vec![0u8; 80];
    // Until the path stands.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        ping.put(payload.clone()).wait().unwrap();
        if rx.recv_timeout(Duration::from_millis(50)).is_ok() {
            break;
        }
        assert!(Instant::now() < deadline, "no echo");
    }
    while rx.try_recv().is_ok() {}
    let mut samples: Vec<f64> = (0..2000)
        .filter_map(|_| {
            let sent = Instant::now();
            ping.put(payload.clone()).wait().unwrap();
            let back = rx.recv_timeout(Duration::from_secs(1)).ok()?;
            std::thread::sleep(Duration::from_micros(500));
            Some((back - sent).as_secs_f64() * 1e6)
        })
        .collect();
    assert!(samples.len() >= 1900, "{} of 2000 answered", samples.len());
    samples.sort_by(f64::total_cmp);
    let at = |q: f64| samples[((samples.len() - 1) as f64 * q) as usize];
    (at(0.5), at(0.99))
}

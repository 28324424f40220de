//! Access control and authentication with the lab's Zenoh configuration as `ptbd zenoh-config`
//! generates it (the shipped configs/zenoh/ is its output for bed1 with placeholders, checked
//! here too): a router opened in process from the generated `router.json5` verbatim, clients
//! opened from the generated user files, a real `ptbd serve` (`<bed>-daemon`) and real
//! `bed-sim` processes (`<bed>-bed`) through it. Per-bed users reach their own bed's keys only;
//! `<bed>-safety` only puts its E-stop. Three beds and three services through one router, seen
//! by one monitor, each run valid. A placeholder password and a service open to the network
//! without access control are refused.

mod common;

use ptb_zenoh::loopback::Role;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{bed_sim_binary, ptbd, ptbd_ok, scratch, spawn_serve, Proc};
use ptb_protocol::keys;
use serde_json::Value;
use zenoh::{Config, Session, Wait};

const CONFIGS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs");

/// A router from a generated `router.json5` on a port of its own, and its users' files.
struct Lab {
    /// The test's directory.
    dir: PathBuf,
    /// The generated files.
    zenoh: PathBuf,
    _router: Session,
}

/// A generated file's JSON (its `//` comment lines dropped).
fn read_json5(path: &Path) -> Value {
    let text: String = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .map(|l| format!("{l}\n"))
        .collect();
    serde_json::from_str(&text).unwrap()
}

impl Lab {
    /// `ptbd zenoh-config --beds <beds> <flags>` for a router on 127.0.0.1, and the router.
    fn generate(name: &str, beds: &[&str], flags: &[&str]) -> Self {
        let dir = scratch(name);
        let zenoh = dir.join("zenoh");
        // The router listens on a port the OS chooses; the users' files then name that port.
        let address = "127.0.0.1:0";
        let beds = beds.join(",");
        let mut args = vec![
            "zenoh-config",
            "--beds",
            &beds,
            "--out",
            zenoh.to_str().unwrap(),
            "--router",
            address,
            "--listen",
            address,
        ];
        args.extend(flags);
        ptbd_ok(&args);
        let config = Config::from_file(zenoh.join("router.json5")).unwrap();
        let router = zenoh::open(config).wait().unwrap();
        let listening = ptb_zenoh::listening_locators(&router);
        let port = listening[0].rsplit(':').next().unwrap();
        for file in std::fs::read_dir(&zenoh).unwrap() {
            let path = file.unwrap().path();
            if path.extension().is_some_and(|e| e == "json5") {
                let text = std::fs::read_to_string(&path).unwrap();
                std::fs::write(
                    &path,
                    text.replace("127.0.0.1:0\"", &format!("127.0.0.1:{port}\"")),
                )
                .unwrap();
            }
        }
        Self {
            dir,
            zenoh,
            _router: router,
        }
    }

    /// User/password authentication over TCP.
    fn usrpwd(name: &str, beds: &[&str]) -> Self {
        Self::generate(name, beds, &[])
    }

    /// TLS with client certificates (and the passwords).
    fn mtls(name: &str, beds: &[&str]) -> Self {
        Self::generate(name, beds, &["--tls"])
    }

    /// The generated file of `user`.
    fn file(&self, user: &str) -> PathBuf {
        self.zenoh.join(format!("{user}.json5"))
    }

    /// A copy of `user`'s file named `name`, changed by `edit`.
    fn variant(&self, user: &str, name: &str, edit: impl FnOnce(&mut Value)) -> PathBuf {
        let mut value = read_json5(&self.file(user));
        edit(&mut value);
        let path = self.dir.join(format!("{name}.json5"));
        std::fs::write(&path, serde_json::to_string_pretty(&value).unwrap()).unwrap();
        path
    }

    fn open(file: PathBuf) -> Result<Session, ptb_zenoh::SessionError> {
        ptb_zenoh::open(&ptb_zenoh::ZenohConfig::connecting(vec![]).with_file(file))
    }

    fn client(&self, user: &str) -> Session {
        Self::open(self.file(user)).unwrap_or_else(|e| panic!("{user}: {e}"))
    }

    /// A TOML with a `[zenoh]` section naming `user`'s file.
    fn toml_with(&self, base: &str, user: &str, name: &str) -> PathBuf {
        let config = self.dir.join(name);
        let zenoh = self.file(user);
        std::fs::write(
            &config,
            format!("{base}\n[zenoh]\nconfig = {:?}\n", zenoh.to_str().unwrap()),
        )
        .unwrap();
        config
    }

    /// `ptbd serve` for `bed` in lock-step, as `<bed>-daemon` through the router.
    fn serve(&self, bed: &str) -> Proc {
        let base = format!(
            "[bed]\nid = {bed:?}\n[run]\nclock = \"lockstep\"\ndata_dir = \"data-{bed}\"\ntests_dir = \".\"\n\
             state_rate_hz = 20\n"
        );
        spawn_serve(&self.toml_with(
            &base,
            &format!("{bed}-daemon"),
            &format!("serve-{bed}.toml"),
        ))
    }

    /// The `bed-sim` command for `bed` as `<bed>-bed`: the shipped parallel hybrid with a
    /// `[zenoh]` section naming the user's file.
    fn bed_sim_command(&self, bed: &str) -> Command {
        let base =
            std::fs::read_to_string(format!("{CONFIGS}/bed-sim/parallel-hybrid.toml")).unwrap();
        let config = self.toml_with(&base, &format!("{bed}-bed"), &format!("bed-{bed}.toml"));
        let mut command = Command::new(bed_sim_binary());
        command.args(["--config", config.to_str().unwrap(), "--bed-id", bed]);
        command
    }

    /// A lock-step `bed-sim` for `bed`.
    fn bed_sim(&self, bed: &str) -> Proc {
        Proc(
            self.bed_sim_command(bed)
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    }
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
    let lab = Lab::usrpwd("access-auth", &["acl0"]);
    // Every user of the lab, with its generated password.
    let users = [
        "acl0-daemon",
        "acl0-bed",
        "acl0-safety",
        "operator",
        "monitor",
    ];
    for user in users {
        lab.client(user);
    }
    // passwords.txt: one line per user, 256 random bits each, readable by its owner only.
    use std::os::unix::fs::PermissionsExt;
    let dictionary = lab.zenoh.join("passwords.txt");
    assert_eq!(
        std::fs::metadata(&dictionary).unwrap().permissions().mode() & 0o777,
        0o600
    );
    let text = std::fs::read_to_string(&dictionary).unwrap();
    let passwords: Vec<&str> = text.lines().map(|l| l.split_once(':').unwrap().1).collect();
    assert_eq!(passwords.len(), users.len());
    assert!(passwords
        .iter()
        .all(|p| p.len() == 64 && p.chars().all(|c| c.is_ascii_hexdigit())));
    let distinct: std::collections::BTreeSet<_> = passwords.iter().collect();
    assert_eq!(distinct.len(), users.len());

    let wrong = lab.variant("operator", "wrong", |v| {
        v["transport"]["auth"]["usrpwd"]["password"] = "not-the-password".into();
    });
    assert!(Lab::open(wrong).is_err(), "a wrong password connected");
    // Another user's password under this user's name.
    let swapped = lab.variant("acl0-daemon", "swapped", |v| {
        v["transport"]["auth"]["usrpwd"]["password"] = passwords[1].into();
    });
    assert!(
        Lab::open(swapped).is_err(),
        "another user's password connected"
    );
    let anonymous = lab.variant("monitor", "anonymous", |v| {
        v["transport"]["auth"] = serde_json::json!({});
    });
    assert!(Lab::open(anonymous).is_err(), "no password connected");
}

#[test]
fn only_the_daemon_role_reaches_the_bed_with_set_points() {
    let lab = Lab::usrpwd("access-setpoints", &["acl1", "acl9"]);
    let key = keys::key::<ptb_protocol::DynoSetpoint>("acl1");
    let bed = lab.client("acl1-bed");
    let (_bed_sub, at_bed) = count_by_tag(&bed, &key);
    let monitor = lab.client("monitor");
    let (_monitor_sub, at_monitor) = count_by_tag(&monitor, "ptb/v1/**");
    let daemon = lab.client("acl1-daemon");
    // The daemon's set-points arrive (at the bed and at the monitor, which sees everything).
    publish_until(&daemon, &key, b'D', Duration::from_secs(10), || {
        count(&at_bed, b'D') > 0 && count(&at_monitor, b'D') > 0
    });
    // A monitor's, a bed credential's, an operator's and another bed's daemon's are dropped
    // by the router.
    let other_bed = lab.client("acl9-bed");
    let operator = lab.client("operator");
    let other_daemon = lab.client("acl9-daemon");
    for _ in 0..50 {
        for (session, tag) in [
            (&monitor, b'M'),
            (&other_bed, b'B'),
            (&operator, b'O'),
            (&other_daemon, b'X'),
        ] {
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
    assert_eq!(
        (
            count(&at_monitor, b'B'),
            count(&at_monitor, b'O'),
            count(&at_monitor, b'X')
        ),
        (0, 0, 0)
    );
}

#[test]
fn the_operator_commands_a_served_bed_a_monitor_only_reads_its_status() {
    let lab = Lab::usrpwd("access-control", &["acl2"]);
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
    let bed_credential = lab.client("acl2-bed");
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
    let beds = ["lab1", "lab2", "lab3"];
    let lab = Lab::usrpwd("access-three-beds", &beds);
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
    // What `ptbd monitor` and `ptbd web` show, through the router with the monitor's
    // credentials: every value of a running bed arrives (the measurement and the SOC the daemon
    // holds), none is "missing".
    let (_watch, updates) = ptbd::monitor::watch::start(&monitor, Duration::from_millis(500))
        .expect("the monitor role may watch");
    let mut fleet = ptbd::monitor::Fleet::new();
    let mut shown: BTreeMap<&str, (f64, f64)> = BTreeMap::new();
    let t0 = Instant::now();
    for bed in beds {
        let deadline = Instant::now() + Duration::from_secs(120);
        let result = loop {
            for (from, update) in updates.try_iter() {
                fleet.apply(&from, update, t0.elapsed().as_secs_f64());
            }
            for (&b, view) in beds.iter().filter_map(|b| Some((b, fleet.beds.get(*b)?))) {
                let running = view
                    .view()
                    .is_ok_and(|v| v.phase == ptb_protocol::RunPhase::Running);
                if let (true, Ok((torque_nm, ..)), Ok(soc)) = (
                    running,
                    view.measured(t0.elapsed().as_secs_f64()),
                    view.soc_percent(),
                ) {
                    let seen = shown.entry(b).or_insert((0.0, soc));
                    seen.0 = seen.0.max(torque_nm.abs());
                }
            }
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
    for bed in beds {
        let (torque_nm, soc) = shown
            .get(bed)
            .unwrap_or_else(|| panic!("{bed}: no running view with a measurement and SOC"));
        // The hybrid drives 60 km/h uphill: hundreds of N·m at the shaft; its SOC inside the
        // shipped usable window (soc_min 0.15 .. soc_max 0.85).
        assert!(*torque_nm > 100.0, "{bed}: {torque_nm} N·m");
        assert!((15.0..=85.0).contains(soc), "{bed}: SOC {soc} %");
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
fn with_mtls_a_client_needs_a_certificate_and_its_common_name_names_its_rules() {
    let lab = Lab::mtls("access-mtls", &["tls1"]);
    let no_certificate = lab.variant("tls1-daemon", "no-certificate", |v| {
        let tls = v["transport"]["link"]["tls"].as_object_mut().unwrap();
        tls.remove("connect_certificate");
        tls.remove("connect_private_key");
    });
    assert!(
        Lab::open(no_certificate).is_err(),
        "a client without a certificate connected"
    );
    let key = keys::key::<ptb_protocol::DynoSetpoint>("tls1");
    let bed = lab.client("tls1-bed");
    let (_sub, at_bed) = count_by_tag(&bed, &key);
    let daemon = lab.client("tls1-daemon");
    publish_until(&daemon, &key, b'D', Duration::from_secs(10), || {
        count(&at_bed, b'D') > 0
    });
    // The monitor's set-points go nowhere ...
    let monitor = lab.client("monitor");
    // ... but with tls1-daemon's certificate, the monitor's password gets tls1-daemon's rules:
    // a certificate's common name is the user the ACL knows.
    let certified = lab.variant("monitor", "monitor-with-daemon-cert", |v| {
        let tls = &mut v["transport"]["link"]["tls"];
        for (field, file) in [
            ("connect_certificate", "tls1-daemon.pem"),
            ("connect_private_key", "tls1-daemon-key.pem"),
        ] {
            tls[field] = lab.zenoh.join(file).to_str().unwrap().into();
        }
    });
    let certified = Lab::open(certified).unwrap();
    for _ in 0..50 {
        monitor.put(key.clone(), vec![b'M']).wait().unwrap();
    }
    publish_until(&certified, &key, b'C', Duration::from_secs(10), || {
        count(&at_bed, b'C') > 0
    });
    let before = count(&at_bed, b'D');
    publish_until(&daemon, &key, b'D', Duration::from_secs(10), || {
        count(&at_bed, b'D') >= before + 20
    });
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(count(&at_bed, b'M'), 0);
    // The generated files as they are (password and certificate) connect too.
    lab.client("operator");
}

/// The router's cost: a set-point-sized ping from the daemon role answered by the bed role at
/// once, through the router and between two peers directly, one after the other in one run
/// (printed for the closing note and docs/deployment.md; no timed assertion).
#[test]
fn measure_the_round_trip_through_the_router_against_peer_to_peer() {
    let lab = Lab::usrpwd("access-round-trip", &["rt1"]);
    let routed = round_trip(&lab.client("rt1-daemon"), &lab.client("rt1-bed"), "rt1");
    let (listener, endpoint) = ptb_zenoh::loopback::open(Role::Peer).unwrap();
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

/// Whether a token on `key` is seen by `session` within a second.
fn token_seen(session: &Session, key: &str) -> bool {
    ptb_zenoh::liveliness::is_alive(session, key, Duration::from_secs(1)).unwrap()
}

#[test]
fn a_bed_user_reaches_its_own_bed_only() {
    let lab = Lab::usrpwd("access-per-bed", &["bed1", "bed2"]);
    let monitor = lab.client("monitor");

    // bed1-daemon cannot declare bed2's daemon token; its own it can.
    let bed1_daemon = lab.client("bed1-daemon");
    let _forged =
        ptb_zenoh::liveliness::declare(&bed1_daemon, &keys::daemon_liveliness("bed2")).unwrap();
    let _own =
        ptb_zenoh::liveliness::declare(&bed1_daemon, &keys::daemon_liveliness("bed1")).unwrap();
    ptb_zenoh::liveliness::wait_for(
        &monitor,
        &keys::daemon_liveliness("bed1"),
        Duration::from_secs(10),
    )
    .unwrap();
    assert!(
        !token_seen(&monitor, &keys::daemon_liveliness("bed2")),
        "bed1-daemon held bed2's alive/daemon"
    );

    // bed1-bed cannot publish bed2's telemetry (nor answer for it); bed2-bed can.
    let telemetry = keys::key::<ptb_protocol::PowertrainTelemetry>("bed2");
    let bed2_daemon = lab.client("bed2-daemon");
    let (_sub, at_daemon) = count_by_tag(&bed2_daemon, &telemetry);
    let bed2_bed = lab.client("bed2-bed");
    publish_until(&bed2_bed, &telemetry, b'B', Duration::from_secs(10), || {
        count(&at_daemon, b'B') > 0
    });
    let bed1_bed = lab.client("bed1-bed");
    for _ in 0..50 {
        bed1_bed.put(telemetry.clone(), vec![b'X']).wait().unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let before = count(&at_daemon, b'B');
    publish_until(&bed2_bed, &telemetry, b'B', Duration::from_secs(10), || {
        count(&at_daemon, b'B') >= before + 20
    });
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        count(&at_daemon, b'X'),
        0,
        "bed1-bed published bed2's telemetry"
    );

    // bed1-safety puts bed1's E-stop and declares its token, nothing else: not bed2's
    // E-stop, not a set-point of its own bed.
    let bed1_estop = keys::safety_estop("bed1");
    let (_e1, at_bed1_daemon) = count_by_tag(&bed1_daemon, &bed1_estop);
    let (_e2, at_bed2_daemon) = count_by_tag(&bed2_daemon, &keys::safety_estop("bed2"));
    let setpoint = keys::key::<ptb_protocol::DynoSetpoint>("bed1");
    let (_s, at_bed1_bed) = count_by_tag(&bed1_bed, &setpoint);
    let safety = lab.client("bed1-safety");
    let _gateway =
        ptb_zenoh::liveliness::declare(&safety, &keys::safety_liveliness("bed1")).unwrap();
    let _forged_gateway =
        ptb_zenoh::liveliness::declare(&safety, &keys::safety_liveliness("bed2")).unwrap();
    publish_until(&safety, &bed1_estop, b'S', Duration::from_secs(10), || {
        count(&at_bed1_daemon, b'S') > 0
    });
    for _ in 0..50 {
        safety
            .put(keys::safety_estop("bed2"), vec![b'X'])
            .wait()
            .unwrap();
        safety.put(setpoint.clone(), vec![b'X']).wait().unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let before = count(&at_bed1_daemon, b'S');
    publish_until(&safety, &bed1_estop, b'S', Duration::from_secs(10), || {
        count(&at_bed1_daemon, b'S') >= before + 20
    });
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        count(&at_bed2_daemon, b'X'),
        0,
        "bed1-safety put bed2's E-stop"
    );
    assert_eq!(count(&at_bed1_bed, b'X'), 0, "bed1-safety put a set-point");
    assert!(token_seen(&monitor, &keys::safety_liveliness("bed1")));
    assert!(!token_seen(&monitor, &keys::safety_liveliness("bed2")));

    // sim/fault is not granted without --with-sim-faults: a bed's queryable is never asked.
    let fault = "ptb/v1/bed1/sim/fault".to_owned();
    let _queryable = bed1_bed
        .declare_queryable(fault.clone())
        .callback(|query| {
            let _ = query.reply(query.key_expr().clone(), "{}").wait();
        })
        .wait()
        .unwrap();
    let operator = lab.client("operator");
    assert_eq!(ask(&operator, &fault, r#"{"kind": "crash"}"#), None);
}

/// The first lines of `child`'s stderr, waiting at most 30 s for it to exit.
fn refused(mut command: Command) -> (Option<i32>, String) {
    let mut child = Proc(
        command
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let status = child.wait(Duration::from_secs(30));
    let mut stderr = String::new();
    use std::io::Read;
    child
        .0
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    (status.code(), stderr)
}

#[test]
fn a_placeholder_password_or_an_unguarded_network_is_refused() {
    let lab = Lab::usrpwd("access-placeholder", &["ph1"]);
    // The shipped files' placeholder, in a daemon's and a bed's file.
    for user in ["ph1-daemon", "ph1-bed"] {
        let path = lab.file(user);
        let mut v = read_json5(&path);
        v["transport"]["auth"]["usrpwd"]["password"] = ptb_zenoh::PLACEHOLDER_PASSWORD.into();
        std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    }
    let serve = lab.toml_with(
        "[bed]\nid = \"ph1\"\n[run]\nclock = \"lockstep\"\ndata_dir = \"data\"\n",
        "ph1-daemon",
        "serve.toml",
    );
    let mut command = Command::new(env!("CARGO_BIN_EXE_ptbd"));
    command.args(["serve", "--config", serve.to_str().unwrap()]);
    let (code, stderr) = refused(command);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("ph1-daemon.json5") && stderr.contains("placeholder"),
        "{stderr}"
    );
    let (code, stderr) = refused(lab.bed_sim_command("ph1"));
    assert_ne!(code, Some(0), "{stderr}");
    assert!(
        stderr.contains("ph1-bed.json5") && stderr.contains("placeholder"),
        "{stderr}"
    );

    // `ptbd serve` listening off this host without a client file of the router: refused,
    // unless `insecure = true`.
    let open = lab.dir.join("open.toml");
    let text = "[bed]\nid = \"ph1\"\n[zenoh]\nlisten = [\"tcp/0.0.0.0:7447\"]\n[run]\nclock = \"lockstep\"\ndata_dir = \"data\"\n";
    std::fs::write(&open, text).unwrap();
    let o = ptbd(&["check-config", open.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("\"tcp/0.0.0.0:7447\" leaves this host")
            && stderr.contains("insecure = true"),
        "{stderr}"
    );
    std::fs::write(&open, format!("insecure = true\n{text}")).unwrap();
    let o = ptbd(&["check-config", open.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn the_shipped_configs_are_the_generators_output_for_bed1_with_placeholders() {
    let dir = scratch("access-shipped");
    ptbd_ok(&[
        "zenoh-config",
        "--beds",
        "bed1",
        "--placeholders",
        "--router",
        "ptb-router.lab:7447",
        "--listen",
        "0.0.0.0:7447",
        "--install-dir",
        "/etc/ptbd/zenoh",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let shipped = Path::new(CONFIGS).join("zenoh");
    let names = |d: &Path| {
        let mut n: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        n.sort();
        n
    };
    assert_eq!(names(&shipped), names(&dir));
    for name in names(&dir) {
        assert_eq!(
            std::fs::read_to_string(shipped.join(&name)).unwrap(),
            std::fs::read_to_string(dir.join(&name)).unwrap(),
            "configs/zenoh/{name}: regenerate it (docs/deployment.md)"
        );
    }
}

/// The bed claim as a lab makes it: two sessions with the bed's daemon credential, clients of
/// the lab's router (not peers of each other), claim the bed at the same instant; exactly one
/// wins, every time.
#[test]
fn of_two_daemons_claiming_a_bed_through_the_router_at_once_exactly_one_wins() {
    let beds: Vec<String> = (0..8).map(|i| format!("race{i}")).collect();
    let lab = Lab::usrpwd(
        "access-claim-race",
        &beds.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    for bed in &beds {
        let user = format!("{bed}-daemon");
        let sessions = [lab.client(&user), lab.client(&user)];
        let barrier = Arc::new(std::sync::Barrier::new(2));
        let claims: Vec<_> = sessions
            .iter()
            .map(|session| {
                let (session, bed, barrier) = (session.clone(), bed.clone(), barrier.clone());
                std::thread::spawn(move || {
                    barrier.wait();
                    ptbd::link::claim_bed(&session, &bed)
                })
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|claim| claim.join().unwrap())
            .collect();
        let won = claims.iter().filter(|c| c.is_ok()).count();
        let refused: Vec<String> = claims
            .iter()
            .filter_map(|c| c.as_ref().err().map(|e| e.to_string()))
            .collect();
        assert_eq!(won, 1, "{bed}: {won} claims won; refused: {refused:?}");
        assert!(
            refused[0].contains(&format!("ptb/v1/{bed}/alive/daemon")),
            "{bed}: {refused:?}"
        );
    }
}

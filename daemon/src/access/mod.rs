//! Edge: the lab's Zenoh access control, generated per lab (`ptbd zenoh-config`). One router
//! configuration with a default-deny ACL, one client file per user, the router's password
//! dictionary (random passwords from the OS's CSPRNG) and, with TLS, a CA and a certificate
//! per user and for the router ([`pki`]).
//!
//! Users: for each bed `<bed>-daemon`, `<bed>-bed` and `<bed>-safety`, whose rules name only
//! their own bed's keys (no wildcard for the bed id; a daemon declares and watches the claims
//! `ptb/v1/<bed>/claim/daemon/*` of its own bed only), plus the lab-wide `operator` and
//! `monitor`. `<bed>-safety` may only put `ptb/v1/<bed>/safety/estop` and declare
//! `ptb/v1/<bed>/alive/safety`. `sim/fault` (bed-sim's fault injection) is granted only with
//! `--with-sim-faults`. Every file limits `transport/link/rx/max_message_size` to
//! [`ptb_protocol::MAX_MESSAGE_SIZE_BYTES`].

pub mod pki;

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::integrity::signing::{write_new, SigningError};

/// The router's password dictionary in the output directory.
pub const PASSWORDS_FILE: &str = "passwords.txt";
/// The router's configuration in the output directory.
pub const ROUTER_FILE: &str = "router.json5";
/// Bytes of randomness in each generated password (256 bits; hex, 64 characters).
pub const PASSWORD_BYTES: usize = 32;

/// What to generate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabSpec {
    /// The beds (each a valid bed id).
    pub beds: Vec<String>,
    /// Where clients reach the router (`host:port`).
    pub router: String,
    /// Where the router listens (`address:port`).
    pub listen: String,
    /// Where the files will be on the hosts (the paths inside the files: dictionary,
    /// certificates).
    pub install_dir: PathBuf,
    /// The router listens on TLS and clients connect with mTLS ([`pki`]).
    pub tls: bool,
    /// Grant `sim/fault` (bed-sim's run-time fault injection): simulation labs only.
    pub sim_faults: bool,
    /// Write [`ptb_zenoh::PLACEHOLDER_PASSWORD`] instead of passwords, and neither the
    /// dictionary nor certificates (the repository's `configs/zenoh/`).
    pub placeholders: bool,
}

/// A user of the lab's router.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct User {
    /// The user name and the certificate's common name.
    pub name: String,
    /// The rules: (id suffix, flows, messages, keys).
    rules: Vec<Rule>,
    /// What the file's comment says the user is.
    what: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Rule {
    id: &'static str,
    flow: &'static str,
    messages: Vec<&'static str>,
    keys: Vec<String>,
}

fn rule(id: &'static str, flow: &'static str, messages: &[&'static str], keys: &[String]) -> Rule {
    Rule {
        id,
        flow,
        messages: messages.to_vec(),
        keys: keys.to_vec(),
    }
}

/// Rules to publish `keys`: the puts in, the subscribers matching them out. A subscriber to
/// any bed's key (`ptb/v1/*/daemon/state`, as `ptbd monitor` subscribes) is made known to the
/// publisher too: the one wildcard for the bed id in a bed's rules, which lets no message
/// through (what may be put stays `keys`).
fn publish(keys: &[String]) -> [Rule; 2] {
    let mut matching = keys.to_vec();
    matching.extend(keys.iter().filter_map(|k| {
        let rest = k.strip_prefix(ptb_protocol::keys::PREFIX)?;
        let (_, suffix) = rest.trim_start_matches('/').split_once('/')?;
        Some(format!("{}/*/{suffix}", ptb_protocol::keys::PREFIX))
    }));
    matching.dedup();
    [
        rule("publish", "ingress", &["put", "delete"], keys),
        rule(
            "publish-matching",
            "egress",
            &["declare_subscriber"],
            &matching,
        ),
    ]
}

/// Rules to subscribe to `keys`: the subscription in, the samples out.
fn subscribe(keys: &[String]) -> [Rule; 2] {
    [
        rule("subscribe", "ingress", &["declare_subscriber"], keys),
        rule("receive", "egress", &["put", "delete"], keys),
    ]
}

/// Rules to answer queries on `keys`: the queryable and its replies in, the queries out.
fn serve(keys: &[String]) -> [Rule; 2] {
    [
        rule("serve", "ingress", &["declare_queryable", "reply"], keys),
        rule("serve-queries", "egress", &["query"], keys),
    ]
}

/// Rules to query `keys`: the query in, the replies out.
fn ask(keys: &[String]) -> [Rule; 2] {
    [
        rule("ask", "ingress", &["query"], keys),
        rule("answers", "egress", &["reply"], keys),
    ]
}

/// Rules to watch the tokens of `keys`.
fn watch(keys: &[String]) -> [Rule; 2] {
    [
        rule(
            "watch-tokens",
            "ingress",
            &["declare_liveliness_subscriber", "liveliness_query"],
            keys,
        ),
        rule("see-tokens", "egress", &["liveliness_token", "reply"], keys),
    ]
}

fn token(key: String) -> Rule {
    rule("token", "ingress", &["liveliness_token"], &[key])
}

/// `ptb/v1/<bed>/<suffix>` for each suffix.
fn keys(bed: &str, suffixes: &[&str]) -> Vec<String> {
    suffixes
        .iter()
        .map(|s| format!("{}/{bed}/{s}", ptb_protocol::keys::PREFIX))
        .collect()
}

impl LabSpec {
    /// Every user of the lab, per bed first, then `operator` and `monitor`.
    pub fn users(&self) -> Vec<User> {
        let mut users = Vec::new();
        for bed in &self.beds {
            let k = |s: &[&str]| keys(bed, s);
            let fault: &[&str] = if self.sim_faults { &["sim/fault"] } else { &[] };
            // The daemon's claims on its bed (`ptb/v1/<bed>/claim/daemon/<zid>`).
            let claims = format!("{}/*", ptb_protocol::keys::daemon_claims(bed));
            let daemon = [
                publish(&k(&[
                    "dyno/setpoint",
                    "driver/pedals",
                    "daemon/state",
                    "daemon/view",
                    "daemon/loop",
                ]))
                .to_vec(),
                subscribe(&k(&[
                    "dyno/measurement",
                    "powertrain/telemetry",
                    "safety/estop",
                ]))
                .to_vec(),
                serve(&k(&["daemon/control", "daemon/status"])).to_vec(),
                vec![
                    rule("precondition", "ingress", &["query"], &k(&["precondition"])),
                    rule(
                        "precondition-answers",
                        "egress",
                        &["reply"],
                        &k(&["precondition"]),
                    ),
                    rule(
                        "token",
                        "ingress",
                        &["liveliness_token"],
                        &[ptb_protocol::keys::daemon_liveliness(bed), claims.clone()],
                    ),
                ],
                watch(&[k(&["alive/*"]), vec![claims]].concat()).to_vec(),
            ]
            .concat();
            let bed_rules = [
                publish(&k(&["dyno/measurement", "powertrain/telemetry"])).to_vec(),
                subscribe(&k(
                    &[&["dyno/setpoint", "driver/pedals"][..], fault].concat()
                ))
                .to_vec(),
                serve(&k(&[&["precondition"][..], fault].concat())).to_vec(),
                vec![token(ptb_protocol::keys::bed_liveliness(bed))],
                watch(&k(&["alive/*"])).to_vec(),
            ]
            .concat();
            let safety = [
                publish(&[ptb_protocol::keys::safety_estop(bed)]).to_vec(),
                vec![token(ptb_protocol::keys::safety_liveliness(bed))],
            ]
            .concat();
            users.extend([
                User {
                    name: format!("{bed}-daemon"),
                    rules: daemon,
                    what: format!("the daemon of bed {bed} (ptbd serve or ptbd run)"),
                },
                User {
                    name: format!("{bed}-bed"),
                    rules: bed_rules,
                    what: format!("the bed {bed} (its adapter, or bed-sim)"),
                },
                User {
                    name: format!("{bed}-safety"),
                    rules: safety,
                    what: format!("the safety gateway of bed {bed}: its E-stop and its token only"),
                },
            ]);
        }
        let all = |s: &[&str]| keys("*", s);
        let fault: &[&str] = if self.sim_faults { &["sim/fault"] } else { &[] };
        users.push(User {
            name: "operator".into(),
            rules: [
                ask(&all(
                    &[&["daemon/control", "daemon/status"][..], fault].concat()
                ))
                .to_vec(),
                publish(&all(&[&["safety/estop"][..], fault].concat())).to_vec(),
                watch(&all(&["alive/*"])).to_vec(),
            ]
            .concat(),
            what: "the lab's operators and automation (ptbd ctl, ptb_client): every bed".into(),
        });
        users.push(User {
            name: "monitor".into(),
            rules: [
                subscribe(&[format!("{}/**", ptb_protocol::keys::PREFIX)]).to_vec(),
                ask(&all(&["daemon/status"])).to_vec(),
                watch(&all(&["alive/*"])).to_vec(),
            ]
            .concat(),
            what: "read-only views (ptbd monitor): everything in, the status only out".into(),
        });
        users
    }

    fn installed(&self, name: &str) -> String {
        self.install_dir.join(name).display().to_string()
    }

    fn scheme(&self) -> &'static str {
        if self.tls {
            "tls"
        } else {
            "tcp"
        }
    }

    /// The common part of every file: no scouting, the message size bound.
    fn base(&self, mode: &str, listen: Vec<String>, connect: Vec<String>) -> Value {
        json!({
            "mode": mode,
            "listen": { "endpoints": listen },
            "connect": { "endpoints": connect },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            "transport": {
                "link": { "rx": { "max_message_size": ptb_protocol::MAX_MESSAGE_SIZE_BYTES } },
            },
        })
    }

    /// The router's configuration.
    pub fn router(&self) -> Value {
        let users = self.users();
        let mut v = self.base(
            "router",
            vec![format!("{}/{}", self.scheme(), self.listen)],
            vec![],
        );
        v["transport"]["auth"] =
            json!({ "usrpwd": { "dictionary_file": self.installed(PASSWORDS_FILE) } });
        if self.tls {
            v["transport"]["link"]["tls"] = json!({
                "root_ca_certificate": self.installed(pki::CA_FILE),
                "listen_certificate": self.installed(&pki::cert_file(pki::ROUTER)),
                "listen_private_key": self.installed(&pki::key_file(pki::ROUTER)),
                "enable_mtls": true,
            });
        }
        let mut rules = Vec::new();
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        for user in &users {
            let ids: Vec<String> = user
                .rules
                .iter()
                .map(|r| format!("{}-{}", user.name, r.id))
                .collect();
            for (r, id) in user.rules.iter().zip(&ids) {
                rules.push(json!({
                    "id": id, "permission": "allow", "flows": [r.flow],
                    "messages": r.messages, "key_exprs": r.keys,
                }));
            }
            // A user name (password) and a certificate's common name (mTLS) are two subjects:
            // one that named both would need both.
            let mut names = vec![format!("{}-user", user.name)];
            subjects.push(json!({ "id": names[0], "usernames": [user.name] }));
            if self.tls {
                names.push(format!("{}-cert", user.name));
                subjects.push(json!({ "id": names[1], "cert_common_names": [user.name] }));
            }
            policies.push(json!({ "id": user.name, "subjects": names, "rules": ids }));
        }
        v["access_control"] = json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        });
        v
    }

    /// The client file of `user` with `password`.
    pub fn client(&self, user: &str, password: &str) -> Value {
        let mut v = self.base(
            "client",
            vec![],
            vec![format!("{}/{}", self.scheme(), self.router)],
        );
        v["transport"]["auth"] = json!({ "usrpwd": { "user": user, "password": password } });
        if self.tls {
            v["transport"]["link"]["tls"] = json!({
                "root_ca_certificate": self.installed(pki::CA_FILE),
                "connect_certificate": self.installed(&pki::cert_file(user)),
                "connect_private_key": self.installed(&pki::key_file(user)),
                "enable_mtls": true,
            });
        }
        v
    }

    /// The comment at the top of every file.
    fn header(&self, what: &str) -> String {
        let mut args = format!("--beds {}", self.beds.join(","));
        for (on, flag) in [
            (self.tls, " --tls"),
            (self.sim_faults, " --with-sim-faults"),
            (self.placeholders, " --placeholders"),
        ] {
            if on {
                args.push_str(flag);
            }
        }
        format!(
            "// {what}\n// Generated by `ptbd zenoh-config {args} --router {} --listen {} \
             --install-dir {}`:\n// regenerate rather than edit (docs/deployment.md).\n",
            self.router,
            self.listen,
            self.install_dir.display()
        )
    }

    /// Every file to write: (name, text, mode). The passwords are `password(user)`.
    pub fn files(&self, mut password: impl FnMut(&str) -> String) -> Vec<(String, String, u32)> {
        let pretty = |v: &Value| serde_json::to_string_pretty(v).unwrap_or_default() + "\n";
        let router_what = "The lab's Zenoh router (zenohd -c router.json5): default deny, each \
                           user only what its rules allow; clients never meet but here.";
        let mut files = vec![(
            ROUTER_FILE.to_owned(),
            self.header(router_what) + &pretty(&self.router()),
            0o644,
        )];
        let mut dictionary = String::new();
        for user in self.users() {
            let secret = password(&user.name);
            dictionary.push_str(&format!("{}:{secret}\n", user.name));
            let what = format!(
                "The Zenoh client file of user {}: {}.",
                user.name, user.what
            );
            files.push((
                format!("{}.json5", user.name),
                self.header(&what) + &pretty(&self.client(&user.name, &secret)),
                if self.placeholders { 0o644 } else { 0o600 },
            ));
        }
        if !self.placeholders {
            files.push((PASSWORDS_FILE.to_owned(), dictionary, 0o600));
        }
        files
    }
}

/// Why the lab's files were not written ([`generate`]).
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// A name of `--beds` is not a bed id.
    #[error("--beds: {0}")]
    BedId(#[source] ptb_protocol::keys::BedIdError),
    /// `--beds` names no bed.
    #[error("--beds: name at least one bed")]
    NoBed,
    /// The output directory could not be created.
    #[error("cannot create {}: {source}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The operating system gave no random numbers for a password.
    #[error("no random numbers from the OS: {0}")]
    Random(#[source] getrandom::Error),
    /// A file could not be written (or already exists: credentials are never replaced).
    #[error(transparent)]
    Write(#[from] SigningError),
    /// A certificate could not be made.
    #[error("cannot make a certificate: {0}")]
    Certificate(#[from] rcgen::Error),
}

/// A password of [`PASSWORD_BYTES`] random bytes from the OS, hex.
fn random_password() -> Result<String, GenerateError> {
    let mut bytes = [0u8; PASSWORD_BYTES];
    getrandom::getrandom(&mut bytes).map_err(GenerateError::Random)?;
    Ok(hex::encode(bytes))
}

/// Writes the lab's files into `out` (which must not hold any of them: credentials are never
/// replaced); returns the paths written.
pub fn generate(spec: &LabSpec, out: &Path) -> Result<Vec<PathBuf>, GenerateError> {
    for bed in &spec.beds {
        ptb_protocol::keys::validate_bed_id(bed).map_err(GenerateError::BedId)?;
    }
    if spec.beds.is_empty() {
        return Err(GenerateError::NoBed);
    }
    std::fs::create_dir_all(out).map_err(|source| GenerateError::CreateDir {
        path: out.to_path_buf(),
        source,
    })?;
    let mut failure = None;
    let files = spec.files(|_| {
        if spec.placeholders {
            return ptb_zenoh::PLACEHOLDER_PASSWORD.to_owned();
        }
        random_password().unwrap_or_else(|e| {
            failure = Some(e);
            String::new()
        })
    });
    if let Some(e) = failure {
        return Err(e);
    }
    let mut written = Vec::new();
    for (name, text, mode) in files {
        let path = out.join(name);
        write_new(&path, &text, mode)?;
        written.push(path);
    }
    if spec.tls && !spec.placeholders {
        let names: Vec<String> = spec.users().into_iter().map(|u| u.name).collect();
        written.extend(pki::generate(out, &spec.router, &names)?);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(beds: &[&str]) -> LabSpec {
        LabSpec {
            beds: beds.iter().map(|b| (*b).to_owned()).collect(),
            router: "ptb-router.lab:7447".into(),
            listen: "0.0.0.0:7447".into(),
            install_dir: "/etc/ptbd/zenoh".into(),
            tls: false,
            sim_faults: false,
            placeholders: true,
        }
    }

    #[test]
    fn a_bed_users_rules_name_its_own_bed_only_and_safety_only_its_estop() {
        let lab = spec(&["bed1", "bed2"]);
        for user in lab.users() {
            let bed = user.name.split('-').next().unwrap();
            // What a user may do; `publish-matching` only makes wildcard subscribers known.
            for r in user.rules.iter().filter(|r| r.id != "publish-matching") {
                for k in &r.keys {
                    if user.name.contains('-') {
                        assert!(
                            k.starts_with(&format!("ptb/v1/{bed}/")),
                            "{}: {k}",
                            user.name
                        );
                    }
                    assert!(
                        !k.contains("sim/fault"),
                        "{}: {k} without --with-sim-faults",
                        user.name
                    );
                }
            }
            if user.name.ends_with("-safety") {
                let keys: Vec<&str> = user
                    .rules
                    .iter()
                    .filter(|r| r.flow == "ingress")
                    .flat_map(|r| r.keys.iter().map(String::as_str))
                    .collect();
                assert_eq!(
                    keys,
                    [
                        &format!("ptb/v1/{bed}/safety/estop"),
                        &format!("ptb/v1/{bed}/alive/safety")
                    ]
                );
            }
        }
        let with = LabSpec {
            sim_faults: true,
            ..spec(&["bed1"])
        };
        assert!(with.router().to_string().contains("ptb/v1/bed1/sim/fault"));
    }

    #[test]
    fn every_file_bounds_the_message_size() {
        let lab = LabSpec {
            tls: true,
            ..spec(&["b"])
        };
        for v in [lab.router(), lab.client("b-daemon", "p")] {
            assert_eq!(
                v["transport"]["link"]["rx"]["max_message_size"],
                ptb_protocol::MAX_MESSAGE_SIZE_BYTES
            );
        }
        assert_eq!(
            lab.client("monitor", "p")["connect"]["endpoints"][0],
            "tls/ptb-router.lab:7447"
        );
    }

    /// What `generate` refuses, by variant: no bed, a bad bed id, a file already there.
    #[test]
    fn generate_refuses_no_bed_a_bad_id_and_an_existing_file() {
        let out = std::env::temp_dir().join(format!("ptbd-access-refusals-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        assert!(matches!(
            generate(&spec(&[]), &out),
            Err(GenerateError::NoBed)
        ));
        assert!(matches!(
            generate(&spec(&["a/b"]), &out),
            Err(GenerateError::BedId(_))
        ));
        assert!(generate(&spec(&["bed1"]), &out).is_ok());
        let again = generate(&spec(&["bed1"]), &out);
        assert!(
            matches!(again, Err(GenerateError::Write(SigningError::Write { .. }))),
            "{again:?}"
        );
        std::fs::remove_dir_all(&out).unwrap();
    }
}

//! Session configuration. Without a Zenoh file: a peer with explicit endpoints and no multicast
//! scouting, so nothing leaves the endpoints a lab configures (tests use 127.0.0.1 with ports of
//! their own, so they run in parallel). With one (`config = "daemon.json5"`): Zenoh's own JSON5
//! configuration (mode, authentication, TLS, ...), with the section's endpoints put over it.
//! Either way the session receives no message larger than [`MAX_MESSAGE_SIZE_BYTES`]
//! (`transport/link/rx/max_message_size`, put over what a file says).

use std::path::PathBuf;

use ptb_protocol::{NoEndpoint, ZenohConfig, MAX_MESSAGE_SIZE_BYTES};
use zenoh::{Config, Session, Wait};

/// Where Zenoh's configuration bounds the size of a received message.
pub const MAX_MESSAGE_SIZE_KEY: &str = "transport/link/rx/max_message_size";

/// The password of the repository's client files (`configs/zenoh/`): a session whose file
/// still has it is refused (`ptbd zenoh-config` generates the lab's).
pub const PLACEHOLDER_PASSWORD: &str = "CHANGE-ME";

/// Why a Zenoh session could not be configured or opened.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SessionError {
    /// The `[zenoh]` section names neither an endpoint nor a Zenoh file.
    #[error(transparent)]
    NoEndpoint(#[from] NoEndpoint),
    /// The section's Zenoh file cannot be read as a Zenoh configuration.
    #[error("zenoh.config = {:?}: {reason}", .file.display().to_string())]
    File {
        /// The Zenoh file.
        file: PathBuf,
        /// Zenoh's reason.
        reason: String,
    },
    /// The section's Zenoh file still has the repository's placeholder password.
    #[error("zenoh.config = {:?}: its password is the placeholder {PLACEHOLDER_PASSWORD:?}:                      generate the lab's credentials with `ptbd zenoh-config` (docs/deployment.md)", .file.display().to_string())]
    PlaceholderPassword {
        /// The Zenoh file.
        file: PathBuf,
    },
    /// Zenoh refused a value of the configuration (an endpoint it cannot parse, say).
    #[error("zenoh {key} = {value}: {reason}")]
    Value {
        /// The configuration's key.
        key: String,
        /// The value, as JSON5.
        value: String,
        /// Zenoh's reason.
        reason: String,
    },
    /// Zenoh could not open a session with a valid configuration (an endpoint taken, say).
    #[error("cannot open the Zenoh session (listen {listen:?}, connect {connect:?}{}): {reason}", .file.as_ref().map(|f| format!(", config {}", f.display())).unwrap_or_default())]
    Open {
        /// The section's listen endpoints.
        listen: Vec<String>,
        /// The section's connect endpoints.
        connect: Vec<String>,
        /// The section's Zenoh file, if it has one.
        file: Option<PathBuf>,
        /// Zenoh's reason.
        reason: String,
    },
    /// Zenoh could not open a loopback session ([`crate::loopback::open`]).
    #[error("{reason}")]
    OpenLoopback {
        /// Zenoh's reason.
        reason: String,
    },
    /// The session listens on no TCP endpoint, so none can be read back.
    #[error("the Zenoh session listens on no TCP endpoint")]
    NoTcpListener,
}

impl SessionError {
    /// Zenoh's refusal of `value` at `key`, for `map_err`.
    pub(crate) fn value<E: std::fmt::Display>(key: &str, value: &str) -> impl Fn(E) -> Self {
        let (key, value) = (key.to_owned(), value.to_owned());
        move |e| Self::Value {
            key: key.clone(),
            value: value.clone(),
            reason: e.to_string(),
        }
    }
}

/// Checks a section: what it says by itself ([`ZenohConfig::validate`]), then its Zenoh file and
/// endpoints as Zenoh reads them ([`session_config`]); the error names the field and the rule.
pub fn validate(zenoh: &ZenohConfig) -> Result<(), SessionError> {
    zenoh.validate()?;
    session_config(zenoh).map(|_| ())
}

/// The Zenoh configuration of a [`ZenohConfig`]: the file's (or a scouting-free peer's), with
/// the section's endpoints and [`MAX_MESSAGE_SIZE_BYTES`] over it.
pub fn session_config(zenoh: &ZenohConfig) -> Result<Config, SessionError> {
    let mut config = match &zenoh.config {
        Some(file) => {
            let config = Config::from_file(file).map_err(|e| SessionError::File {
                file: file.clone(),
                reason: e.to_string(),
            })?;
            if config.get_json("transport/auth/usrpwd/password").ok()
                == Some(format!("{PLACEHOLDER_PASSWORD:?}"))
            {
                return Err(SessionError::PlaceholderPassword { file: file.clone() });
            }
            config
        }
        None => {
            let mut config = Config::default();
            for (key, value) in [
                ("mode", "\"peer\""),
                ("scouting/multicast/enabled", "false"),
            ] {
                config
                    .insert_json5(key, value)
                    .map_err(SessionError::value(key, value))?;
            }
            config
        }
    };
    let max = MAX_MESSAGE_SIZE_BYTES.to_string();
    config
        .insert_json5(MAX_MESSAGE_SIZE_KEY, &max)
        .map_err(SessionError::value(MAX_MESSAGE_SIZE_KEY, &max))?;
    let list = |v: &[String]| {
        let quoted: Vec<String> = v.iter().map(|s| format!("{s:?}")).collect();
        format!("[{}]", quoted.join(","))
    };
    for (key, endpoints) in [
        ("listen/endpoints", &zenoh.listen),
        ("connect/endpoints", &zenoh.connect),
    ] {
        if endpoints.is_empty() && zenoh.config.is_some() {
            continue;
        }
        let value = list(endpoints);
        config
            .insert_json5(key, &value)
            .map_err(SessionError::value(key, &value))?;
    }
    Ok(config)
}

/// Whether `endpoint` (`tcp/127.0.0.1:7447`, `tls/[::1]:7447`, `tcp/localhost:7447`) stays on
/// this host.
pub fn is_loopback(endpoint: &str) -> bool {
    let address = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let address = address.split(['#', '?']).next().unwrap_or(address);
    let host = address.rsplit_once(':').map_or(address, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// The first endpoint of `zenoh` that leaves this host while no access control guards it, if
/// there is one. Access-controlled: a Zenoh file in client mode with credentials (a user or a
/// client certificate), i.e. a client of the lab's router, whose ACL decides. Otherwise every
/// listen and connect endpoint of the session must be loopback.
pub fn unguarded_endpoint(zenoh: &ZenohConfig) -> Result<Option<String>, SessionError> {
    let config = session_config(zenoh)?;
    let get = |key: &str| config.get_json(key).unwrap_or_default();
    let credentials = get("transport/auth/usrpwd/user") != "null"
        || get("transport/link/tls/connect_certificate") != "null";
    if get("mode") == "\"client\"" && credentials {
        return Ok(None);
    }
    let mut endpoints = Vec::new();
    for key in ["listen/endpoints", "connect/endpoints"] {
        let text = get(key);
        // `{"router": [...], "peer": [...]}` per mode, or a plain list.
        let value: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        let mut list = |v: &serde_json::Value| {
            endpoints.extend(
                v.as_array()
                    .into_iter()
                    .flatten()
                    .filter_map(|e| e.as_str().map(str::to_owned)),
            );
        };
        match &value {
            serde_json::Value::Object(modes) => modes.values().for_each(&mut list),
            v => list(v),
        }
    }
    Ok(endpoints.into_iter().find(|e| !is_loopback(e)))
}

/// Opens a session with [`session_config`].
pub fn open(zenoh: &ZenohConfig) -> Result<Session, SessionError> {
    let config = session_config(zenoh)?;
    zenoh::open(config).wait().map_err(|e| SessionError::Open {
        listen: zenoh.listen.clone(),
        connect: zenoh.connect.clone(),
        file: zenoh.config.clone(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn a_section_needs_an_endpoint_and_valid_ones() {
        assert!(validate(&ZenohConfig::default()).is_ok());
        let none = ZenohConfig::listening(vec![]);
        let e = validate(&none).unwrap_err();
        assert!(matches!(e, SessionError::NoEndpoint(_)), "{e:?}");
        assert!(e.to_string().contains("at least one endpoint"));
        let bad = ZenohConfig::listening(vec!["not an endpoint".into()]);
        let e = validate(&bad).unwrap_err();
        assert!(
            matches!(&e, SessionError::Value { key, value, .. }
                if key == "listen/endpoints" && value == r#"["not an endpoint"]"#),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with(r#"zenoh listen/endpoints = ["not an endpoint"]: "#),
            "{e}"
        );
        let endpoint = "tcp/127.0.0.1:7447".to_owned();
        assert!(validate(&ZenohConfig::connecting(vec![endpoint.clone()])).is_ok());
        let config = session_config(&ZenohConfig::connecting(vec![endpoint])).unwrap();
        assert_eq!(
            config.get_json(MAX_MESSAGE_SIZE_KEY).unwrap(),
            "1048576",
            "a session without a file receives at most 1 MiB"
        );
    }

    #[test]
    fn every_shipped_zenoh_config_states_the_message_size_bound() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/zenoh");
        let mut files = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "json5") {
                let config = Config::from_file(&path).unwrap();
                assert_eq!(
                    config.get_json(MAX_MESSAGE_SIZE_KEY).unwrap(),
                    MAX_MESSAGE_SIZE_BYTES.to_string(),
                    "{}",
                    path.display()
                );
                files += 1;
            }
        }
        assert!(
            files >= 5,
            "router, daemon, bed, operator, monitor: {files} files"
        );
    }

    #[test]
    fn a_file_keeps_its_endpoints_unless_the_section_names_some() {
        let dir = std::env::temp_dir().join(format!("ptb-zenoh-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("client.json5"),
            r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7999"] },
                 scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }"#,
        )
        .unwrap();
        let section: ZenohConfig = serde_json::from_str(r#"{"config": "client.json5"}"#).unwrap();
        assert!(section.listen.is_empty(), "no default listen with a file");
        let mut section = section;
        section.resolve_against(&dir);
        let config = session_config(&section).unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(
            config.get_json("connect/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7999"]"#
        );
        section.connect = vec!["tcp/127.0.0.1:7001".into()];
        let config = session_config(&section).unwrap();
        assert_eq!(
            config.get_json("connect/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7001"]"#
        );
        // The file's own bound (Zenoh's default of 1 GiB here) gives way to the protocol's.
        assert_eq!(
            config.get_json(MAX_MESSAGE_SIZE_KEY).unwrap(),
            MAX_MESSAGE_SIZE_BYTES.to_string()
        );
        let missing = ZenohConfig::default().with_file(dir.join("nope.json5"));
        let e = validate(&missing).unwrap_err();
        assert!(
            matches!(&e, SessionError::File { file, .. } if *file == dir.join("nope.json5")),
            "{e:?}"
        );
        assert!(
            e.to_string().starts_with(&format!(
                "zenoh.config = {:?}: ",
                dir.join("nope.json5").display().to_string()
            )),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_placeholder_password_is_refused_naming_the_file() {
        let dir =
            std::env::temp_dir().join(format!("ptb-zenoh-placeholder-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("bed1-bed.json5");
        let client = |password: &str| {
            format!(
                r#"{{ mode: "client", connect: {{ endpoints: ["tcp/127.0.0.1:7999"] }},
                     transport: {{ auth: {{ usrpwd: {{ user: "bed1-bed", password: "{password}" }} }} }} }}"#
            )
        };
        std::fs::write(&file, client(PLACEHOLDER_PASSWORD)).unwrap();
        let section = ZenohConfig::connecting(vec![]).with_file(&file);
        let e = session_config(&section).unwrap_err();
        assert_eq!(e, SessionError::PlaceholderPassword { file: file.clone() });
        assert_eq!(
            e.to_string(),
            format!(
                "zenoh.config = {:?}: its password is the placeholder \"CHANGE-ME\":                      \
                 generate the lab's credentials with `ptbd zenoh-config` (docs/deployment.md)",
                file.display().to_string()
            )
        );
        std::fs::write(&file, client("0123456789abcdef0123456789abcdef")).unwrap();
        assert!(session_config(&section).is_ok());
        // A client of the router with credentials is guarded by its ACL, wherever it connects.
        std::fs::write(&file, client("x").replace("127.0.0.1", "10.1.2.3")).unwrap();
        assert_eq!(unguarded_endpoint(&section), Ok(None));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_endpoint_taken_fails_to_open_naming_the_section() {
        let (_first, endpoint) = crate::loopback::open(crate::loopback::Role::Peer).unwrap();
        let taken = ZenohConfig::listening(vec![endpoint.clone()]);
        let Err(e) = open(&taken) else {
            panic!("a second session listened on {endpoint}");
        };
        assert!(
            matches!(&e, SessionError::Open { listen, connect, file: None, .. }
                if *listen == [endpoint.clone()] && connect.is_empty()),
            "{e:?}"
        );
        assert!(
            e.to_string().starts_with(&format!(
                "cannot open the Zenoh session (listen [{endpoint:?}], connect []): "
            )),
            "{e}"
        );
    }

    #[test]
    fn a_peer_off_this_host_is_unguarded() {
        assert!(is_loopback("tcp/127.0.0.1:7447"));
        assert!(is_loopback("tls/[::1]:7447"));
        assert!(is_loopback("tcp/localhost:7447"));
        assert!(!is_loopback("tcp/0.0.0.0:7447"));
        assert!(!is_loopback("tcp/192.0.2.7:7447"));
        assert_eq!(unguarded_endpoint(&ZenohConfig::default()), Ok(None));
        let lan = ZenohConfig::listening(vec!["tcp/0.0.0.0:7447".into()]);
        assert_eq!(
            unguarded_endpoint(&lan),
            Ok(Some("tcp/0.0.0.0:7447".into()))
        );
        let connect = ZenohConfig::connecting(vec!["tcp/192.0.2.7:7447".into()]);
        assert_eq!(
            unguarded_endpoint(&connect),
            Ok(Some("tcp/192.0.2.7:7447".into()))
        );
    }
}

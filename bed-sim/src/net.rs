//! Zenoh session settings shared by the daemon and bed-sim: a peer with explicit endpoints and
//! no multicast scouting, so nothing leaves the endpoints a lab configures (tests use
//! 127.0.0.1 with ports of their own, so they can run in parallel).

use zenoh::{Config, Session, Wait};

/// A peer session configuration listening on `listen` and connecting to `connect`
/// (Zenoh endpoints such as `tcp/127.0.0.1:7447`).
pub fn session_config(listen: &[String], connect: &[String]) -> Result<Config, String> {
    let mut config = Config::default();
    let list = |v: &[String]| serde_json_list(v);
    let settings = [
        ("mode", "\"peer\"".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("listen/endpoints", list(listen)),
        ("connect/endpoints", list(connect)),
    ];
    for (key, value) in settings {
        config
            .insert_json5(key, &value)
            .map_err(|e| format!("zenoh {key} = {value}: {e}"))?;
    }
    Ok(config)
}

fn serde_json_list(v: &[String]) -> String {
    let quoted: Vec<String> = v.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// Opens a session with [`session_config`].
pub fn open(listen: &[String], connect: &[String]) -> Result<Session, String> {
    let config = session_config(listen, connect)?;
    zenoh::open(config).wait().map_err(|e| {
        format!("cannot open the Zenoh session (listen {listen:?}, connect {connect:?}): {e}")
    })
}

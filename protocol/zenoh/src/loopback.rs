//! Sessions on this host with a port the operating system chose: for the demo, the bench and
//! tests that run side by side. The session listens on `tcp/127.0.0.1:0` and reads its
//! locator back, so no two of them ever race for a port (a port "free a moment ago" can be
//! taken by the time it is bound).

use zenoh::{Session, Wait};

use crate::config::{session_config, SessionError};
use crate::ZenohConfig;

/// The endpoint that has the operating system choose a free loopback port.
pub const ANY_LOOPBACK_PORT: &str = "tcp/127.0.0.1:0";

/// What a loopback session is in the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A peer, as every ptbd process is without a Zenoh file.
    Peer,
    /// A router: it forwards between the sessions that connect to it, as a lab's router does.
    Router,
}

/// Opens a session listening on a free loopback port; returns it with the endpoint others
/// connect to (`tcp/127.0.0.1:<port>`).
pub fn open(role: Role) -> Result<(Session, String), SessionError> {
    let mut config = session_config(&ZenohConfig::listening(vec![ANY_LOOPBACK_PORT.into()]))?;
    if role == Role::Router {
        config
            .insert_json5("mode", "\"router\"")
            .map_err(SessionError::value("mode", "\"router\""))?;
    }
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| SessionError::OpenLoopback {
            reason: e.to_string(),
        })?;
    let endpoint = listening_endpoint(&session)?;
    Ok((session, endpoint))
}

/// The TCP endpoint `session` listens on, with the port the operating system gave it.
pub fn listening_endpoint(session: &Session) -> Result<String, SessionError> {
    crate::listening_locators(session)
        .into_iter()
        .find(|l| l.starts_with("tcp/"))
        .ok_or(SessionError::NoTcpListener)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_endpoint_read_back_is_one_others_can_connect_to() {
        let (router, endpoint) = open(Role::Router).unwrap();
        assert!(endpoint.starts_with("tcp/127.0.0.1:"), "{endpoint}");
        assert!(!endpoint.ends_with(":0"), "{endpoint}");
        let (peer, other) = open(Role::Peer).unwrap();
        assert_ne!(endpoint, other);
        let client = crate::open(&ZenohConfig::connecting(vec![endpoint])).unwrap();
        let connected = || client.info().routers_zid().wait().count();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while connected() == 0 {
            assert!(
                std::time::Instant::now() < deadline,
                "no connection to the router in 5 s"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        drop((router, peer));
    }
}

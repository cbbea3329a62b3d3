//! Zenoh sessions: a user's configuration file as Zenoh documents it, or a loopback default.
//!
//! With no file, a service listens on [`DEFAULT_ENDPOINT`] and a client connects to it, both in
//! peer mode with multicast scouting off: nothing listens beyond 127.0.0.1 and nothing is
//! announced on the network unless a configuration file says so. A file is taken as it is
//! (`mode`, `connect`, `listen`, `transport/link/tls`, `transport/auth/usrpwd`, ...); Zenoh fills
//! what it leaves out with Zenoh's own defaults, which for a peer include listening on every
//! interface, so a file for a vehicle should name its `listen/endpoints`.

use std::path::Path;

use zenoh::{Config, Session, Wait};

use crate::ZenohError;

/// Where the loopback default service listens and the default client connects.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Which side of a link the default configuration is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Answers queries (`uwnav serve detector`): listens on [`DEFAULT_ENDPOINT`].
    Service,
    /// Asks and publishes (`uwnav run`): connects to [`DEFAULT_ENDPOINT`], listens nowhere,
    /// and keeps retrying while the service is away.
    Client,
}

/// The configuration a session opens with: `file` when given, else the loopback default of
/// `role` (see the module docs).
pub fn config_for(file: Option<&Path>, role: Role) -> Result<Config, ZenohError> {
    if let Some(path) = file {
        return Config::from_file(path).map_err(|e| ZenohError::Config {
            path: path.into(),
            reason: e.to_string(),
        });
    }
    let mut config = Config::default();
    let endpoint = format!("[\"{DEFAULT_ENDPOINT}\"]");
    let (listen, connect) = match role {
        Role::Service => (endpoint.as_str(), "[]"),
        Role::Client => ("[]", endpoint.as_str()),
    };
    let settings = [
        ("mode", "\"peer\""),
        ("listen/endpoints", listen),
        ("connect/endpoints", connect),
        ("scouting/multicast/enabled", "false"),
        // A client starts even when the service is not up yet, and reconnects when it returns.
        ("connect/exit_on_failure", "false"),
        ("connect/timeout_ms", "0"),
    ];
    for (key, value) in settings {
        config
            .insert_json5(key, value)
            .map_err(|e| ZenohError::Config {
                path: format!("<default {role:?} configuration: {key}>").into(),
                reason: e.to_string(),
            })?;
    }
    Ok(config)
}

/// Opens a session with [`config_for`]'s configuration.
pub fn open(file: Option<&Path>, role: Role) -> Result<Session, ZenohError> {
    let config = config_for(file, role)?;
    zenoh::open(config).wait().map_err(|e| ZenohError::Open {
        config: file.map_or_else(
            || format!("the default {role:?} configuration"),
            |p| p.display().to_string(),
        ),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_listens_on_loopback_only() -> Result<(), ZenohError> {
        let service = config_for(None, Role::Service)?;
        let listen = service
            .get_json("listen/endpoints")
            .map_err(|e| ZenohError::Open {
                config: "test".into(),
                reason: e.to_string(),
            })?;
        assert!(listen.contains("127.0.0.1"), "{listen}");
        let client = config_for(None, Role::Client)?;
        for key in ["listen/endpoints", "scouting/multicast/enabled"] {
            let value = client.get_json(key).map_err(|e| ZenohError::Open {
                config: "test".into(),
                reason: e.to_string(),
            })?;
            assert!(
                value.contains("[]") || value.contains("false"),
                "{key}: {value}"
            );
        }
        Ok(())
    }

    #[test]
    fn a_bad_file_is_named() {
        let path = std::env::temp_dir().join(format!("uw-zenoh-bad-{}.json5", std::process::id()));
        let written = std::fs::write(&path, "{ mode: 42 ");
        assert!(written.is_ok());
        let e = config_for(Some(&path), Role::Client)
            .err()
            .map(|e| e.to_string());
        let _ = std::fs::remove_file(&path);
        assert!(e.is_some_and(|e| e.contains("uw-zenoh-bad-")));
    }
}

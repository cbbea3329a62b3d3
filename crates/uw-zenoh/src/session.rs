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

/// The port of [`DEFAULT_ENDPOINT`].
pub const DEFAULT_PORT: u16 = 7447;

/// The loopback configuration of `role` on `port`, as a Zenoh configuration file would hold
/// it (JSON5): peer mode, multicast scouting off; a service listens on `tcp/127.0.0.1:<port>`,
/// a client listens nowhere, connects there, starts even when the service is not up yet and
/// keeps retrying.
pub fn loopback_json5(role: Role, port: u16) -> String {
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let links = match role {
        Role::Service => format!("listen: {{ endpoints: [\"{endpoint}\"] }}"),
        Role::Client => format!(
            "listen: {{ endpoints: [] }}, connect: {{ endpoints: [\"{endpoint}\"], \
             timeout_ms: 0, exit_on_failure: false }}"
        ),
    };
    format!("{{ mode: \"peer\", {links}, scouting: {{ multicast: {{ enabled: false }} }} }}")
}

/// The configuration a session opens with: `file` when given, else the loopback default of
/// `role` (see the module docs).
pub fn config_for(file: Option<&Path>, role: Role) -> Result<Config, ZenohError> {
    let Some(path) = file else {
        return Config::from_json5(&loopback_json5(role, DEFAULT_PORT)).map_err(|e| {
            ZenohError::Config {
                path: format!("<default {role:?} configuration>").into(),
                reason: e.to_string(),
            }
        });
    };
    Config::from_file(path).map_err(|e| ZenohError::Config {
        path: path.into(),
        reason: e.to_string(),
    })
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

//! Building the Zenoh session config from explicit endpoints (`--connect`, `--listen`) and an
//! optional Zenoh config file (`--zenoh-config`: TLS, user/password, access control).
//!
//! Rules: multicast scouting is off unless the file turns it on (a station must not pick up every
//! robot on a shared competition network by accident); endpoints given on the command line replace
//! the file's; without a file and without `--listen` the session listens nowhere.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::LinkError;

/// Where a session connects and listens.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Endpoints {
    /// Endpoints to connect to, e.g. `tcp/192.168.1.20:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// A Zenoh config file (JSON5) to start from.
    pub config_file: Option<PathBuf>,
}

impl Endpoints {
    /// Listen only on `endpoint`.
    pub fn listen(endpoint: impl Into<String>) -> Self {
        Self {
            listen: vec![endpoint.into()],
            ..Self::default()
        }
    }

    /// Connect only to `endpoint`.
    pub fn connect(endpoint: impl Into<String>) -> Self {
        Self {
            connect: vec![endpoint.into()],
            ..Self::default()
        }
    }

    /// True when neither endpoints nor a config file are given.
    pub fn is_empty(&self) -> bool {
        self.connect.is_empty() && self.listen.is_empty() && self.config_file.is_none()
    }
}

fn json_list(items: &[String]) -> Result<String, LinkError> {
    serde_json::to_string(items).map_err(|e| LinkError::Config(e.to_string()))
}

/// Builds the Zenoh config for `endpoints` (peer mode unless the file says otherwise).
pub fn zenoh_config(endpoints: &Endpoints) -> Result<zenoh::Config, LinkError> {
    for e in endpoints.connect.iter().chain(&endpoints.listen) {
        e.parse::<zenoh::config::EndPoint>()
            .map_err(|err| LinkError::Config(format!("endpoint {e:?}: {err}")))?;
    }
    let mut config = match &endpoints.config_file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| LinkError::Config(format!("zenoh config {}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    let set = |config: &mut zenoh::Config, key: &str, value: &str| {
        config
            .insert_json5(key, value)
            .map_err(|e| LinkError::Config(format!("zenoh config {key} = {value}: {e}")))
    };
    let from_file = endpoints.config_file.is_some();
    let multicast_set = config
        .get_json("scouting/multicast/enabled")
        .map(|v| v != "null")
        .unwrap_or(false);
    if !(from_file && multicast_set) {
        set(&mut config, "scouting/multicast/enabled", "false")?;
    }
    if !endpoints.connect.is_empty() {
        set(
            &mut config,
            "connect/endpoints",
            &json_list(&endpoints.connect)?,
        )?;
    }
    if !endpoints.listen.is_empty() || !from_file {
        set(
            &mut config,
            "listen/endpoints",
            &json_list(&endpoints.listen)?,
        )?;
    }
    if !from_file {
        // Reconnect within a second once a robot comes back on lossy WiFi (default backs off to 4 s).
        set(
            &mut config,
            "connect/retry",
            r#"{ "period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2.0 }"#,
        )?;
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_endpoints_and_no_multicast() {
        let c = zenoh_config(&Endpoints {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec![],
            config_file: None,
        })
        .unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert!(
            c.get_json("connect/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:7447")
        );
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
    }

    #[test]
    fn bad_endpoints_and_files_are_named() {
        let e = zenoh_config(&Endpoints::connect("nonsense")).unwrap_err();
        assert!(e.to_string().contains("nonsense"), "{e}");
        let e = zenoh_config(&Endpoints {
            config_file: Some("/nonexistent/z.json5".into()),
            ..Endpoints::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/z.json5"), "{e}");
    }

    #[test]
    fn a_file_may_enable_multicast_and_keep_its_endpoints() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("z.json5");
        std::fs::write(
            &p,
            r#"{ mode: "peer", scouting: { multicast: { enabled: true } }, listen: { endpoints: ["tcp/127.0.0.1:17447"] } }"#,
        )
        .unwrap();
        let c = zenoh_config(&Endpoints {
            config_file: Some(p),
            ..Endpoints::default()
        })
        .unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "true");
        assert!(c.get_json("listen/endpoints").unwrap().contains("17447"));
    }
}

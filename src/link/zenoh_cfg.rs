//! Building the Zenoh session config from explicit endpoints (`--connect`, `--listen`) and an
//! optional Zenoh config file (`--zenoh-config`: TLS, user/password, access control).
//!
//! Rules: multicast scouting is off unless the file turns it on (a station must not pick up every
//! robot on a shared competition network by accident); endpoints given on the command line replace
//! the file's; without a file and without `--listen` the session listens nowhere.
//!
//! The Rescue Station link itself ([`link_config`]) also caps Zenoh's message size at what the
//! protocol allows ([`super::protocol::MAX_MESSAGE_BYTES`]), and with mission keys
//! (`--keys DIR --identity NAME`) goes over mutual TLS with access control ([`super::secure`]);
//! without keys it warns once when an endpoint leaves this machine.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::LinkError;
use super::keys::LoadedMission;
use super::secure::{self, MissionKeys};

/// Where a session connects and listens.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Endpoints {
    /// Endpoints to connect to, e.g. `tcp/192.168.1.20:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// A Zenoh config file (JSON5) to start from.
    pub config_file: Option<PathBuf>,
    /// Mission keys: mutual TLS and access control on the Rescue Station link.
    #[serde(default)]
    pub keys: Option<MissionKeys>,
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

    /// The same endpoints with mission keys.
    pub fn with_keys(self, keys: Option<MissionKeys>) -> Self {
        Self { keys, ..self }
    }

    /// Every endpoint given, connect and listen (not those inside a config file).
    pub fn all(&self) -> impl Iterator<Item = &String> {
        self.connect.iter().chain(&self.listen)
    }

    /// The endpoints that reach beyond this machine (see [`is_local_endpoint`]).
    pub fn exposed(&self) -> Vec<&str> {
        self.all()
            .map(String::as_str)
            .filter(|e| !is_local_endpoint(e))
            .collect()
    }

    /// How well this link is protected, for the UNSECURED LINK badge and the CLI warning.
    pub fn security(&self) -> LinkSecurity {
        if self.keys.is_some() {
            LinkSecurity::MissionKeys
        } else if self.config_file.is_some() {
            // The operator's own Zenoh config may set up TLS or passwords: not ours to judge.
            LinkSecurity::ConfigFile
        } else if self.exposed().is_empty() {
            LinkSecurity::Loopback
        } else {
            LinkSecurity::Unsecured
        }
    }
}

/// How a link is protected.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum LinkSecurity {
    /// Mutual TLS with the mission's certificates and access control.
    MissionKeys,
    /// Whatever the `--zenoh-config` file sets up (TLS, user/password, access control).
    ConfigFile,
    /// Only endpoints on this machine (the built-in simulated robot): nobody else can join.
    Loopback,
    /// Plaintext on an endpoint others can reach: anyone there can join the link.
    Unsecured,
}

/// True for endpoints other machines cannot reach: loopback addresses, `localhost`, Unix
/// sockets. `0.0.0.0` and every other address count as reachable.
pub fn is_local_endpoint(endpoint: &str) -> bool {
    let Some((proto, rest)) = endpoint.split_once('/') else {
        return false;
    };
    if proto.starts_with("unixsock") || proto == "unixpipe" {
        return true;
    }
    // Strip Zenoh's `?metadata` / `#config` suffixes and the port.
    let addr = rest.split(['?', '#']).next().unwrap_or(rest);
    let host = match addr.rsplit_once(':') {
        Some((h, port)) if port.chars().all(|c| c.is_ascii_digit()) => h,
        _ => addr,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.eq_ignore_ascii_case("localhost") {
        return true;
    }
    host.parse::<std::net::IpAddr>()
        .is_ok_and(|ip| ip.is_loopback())
}

static WARNED_UNSECURED: AtomicBool = AtomicBool::new(false);

/// Warns (once per process) that a plaintext link is open beyond this machine.
fn warn_if_unsecured(endpoints: &Endpoints) {
    if endpoints.security() == LinkSecurity::Unsecured
        && !WARNED_UNSECURED.swap(true, Ordering::SeqCst)
    {
        tracing::warn!(
            "UNSECURED LINK on {}: anyone who reaches it can show this station a false map or \
             drive its robots; give every robot and station mission keys (--keys DIR, see \
             `rescue-station keys --help` and README \"Securing a mission\")",
            endpoints.exposed().join(", ")
        );
    }
}

/// The Zenoh config of a Rescue Station link session ([`super::StationLink`],
/// [`super::RobotLink`]): [`zenoh_config`], Zenoh's message size capped at the protocol's largest
/// message, and with keys mutual TLS plus access control. Returns the mission loaded from the keys.
pub fn link_config(
    endpoints: &Endpoints,
) -> Result<(zenoh::Config, Option<LoadedMission>), LinkError> {
    let mut config = base_config(endpoints)?;
    config
        .insert_json5(
            "transport/link/rx/max_message_size",
            &super::protocol::MAX_MESSAGE_BYTES.to_string(),
        )
        .map_err(|e| LinkError::Config(format!("zenoh config max_message_size: {e}")))?;
    let Some(keys) = &endpoints.keys else {
        warn_if_unsecured(endpoints);
        return Ok((config, None));
    };
    for e in endpoints.all() {
        secure::check_endpoint(e)?;
    }
    // Endpoints from a config file must be TLS as well.
    for key in ["connect/endpoints", "listen/endpoints"] {
        let listed: Vec<String> = config
            .get_json(key)
            .ok()
            .and_then(|j| serde_json::from_str::<Value>(&j).ok())
            .map(|v| endpoint_strings(&v))
            .unwrap_or_default();
        for e in listed {
            secure::check_endpoint(&e)?;
        }
    }
    let mission = keys.load()?;
    secure::apply(&mut config, &mission)?;
    Ok((config, Some(mission)))
}

/// Endpoint strings of a `connect/endpoints` or `listen/endpoints` value (a list, or a map of
/// lists per mode).
fn endpoint_strings(v: &Value) -> Vec<String> {
    match v {
        Value::String(s) => vec![s.clone()],
        Value::Array(a) => a.iter().flat_map(endpoint_strings).collect(),
        Value::Object(o) => o.values().flat_map(endpoint_strings).collect(),
        _ => Vec::new(),
    }
}

fn json_list(items: &[String]) -> Result<String, LinkError> {
    serde_json::to_string(items).map_err(|e| LinkError::Config(e.to_string()))
}

/// Builds the Zenoh config for `endpoints` (peer mode unless the file says otherwise), for
/// sessions that are not the Rescue Station link (ROS 2 robots): mission keys are refused here,
/// their access rules speak only the `rescue/` keys.
pub fn zenoh_config(endpoints: &Endpoints) -> Result<zenoh::Config, LinkError> {
    if endpoints.keys.is_some() {
        return Err(LinkError::Config(
            "mission keys (--keys) secure the Rescue Station link only; secure a ROS 2 robot's \
             Zenoh session with its own config (--zenoh-config FILE: TLS, access control)"
                .into(),
        ));
    }
    base_config(endpoints)
}

fn base_config(endpoints: &Endpoints) -> Result<zenoh::Config, LinkError> {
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
            ..Endpoints::default()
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

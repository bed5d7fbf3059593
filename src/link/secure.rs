//! The secure link: Zenoh over `tls/` with mutual TLS against the mission CA, and access-control
//! rules generated from the mission's identities ([`super::keys`]).
//!
//! Zenoh enforces access control on the *receiving* node, by the common name of the certificate
//! the remote peer presented: an attacker runs whatever config it likes, so what protects a node
//! is its own ingress rules. Every rule below is written for both directions (ingress: what this
//! node accepts from a member; egress: what it sends to one) and everything else is denied:
//!
//! | node | from / to | allowed |
//! | --- | --- | --- |
//! | station | `robot-ID` in | put `rescue/ID/**` except `cmd_vel`; its `alive` token; queryables and replies on `rescue/ID/{info,map/snapshot,path}`; a subscriber on `rescue/ID/cmd_vel` |
//! | station | `robot-ID` out | put `rescue/ID/cmd_vel`; queries on `rescue/ID/**`; subscribers, liveliness subscribers and queries on `rescue/**` |
//! | station | other `station-*` in / out | put `rescue/*/cmd_vel` and the marker topics; subscribers, liveliness subscribers, queries on `rescue/**` |
//! | robot ID | `station-*` in | put `rescue/ID/cmd_vel`; queries on `rescue/ID/**`; subscribers, liveliness subscribers and queries on `rescue/**` |
//! | robot ID | `station-*` out | put, replies, queryables on `rescue/ID/**` except a put on `cmd_vel`; its `alive` token; its subscriber on `rescue/ID/cmd_vel` |
//! | robot ID | other robots | nothing |
//!
//! So a robot's certificate can neither publish as another robot, nor answer another robot's
//! queries, nor drive anything; a station's certificate cannot publish map data; a peer without a
//! certificate from this CA never completes the TLS handshake.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::LinkError;
use super::keys::{self, Identity, LoadedMission, Role};

/// The ROS 2 marker topic a station may publish on a mission's link (the default topic of
/// `--markers-topic`, in rmw_zenoh's and zenoh-bridge-ros2dds's key formats).
pub const MARKER_KEY_EXPRS: [&str; 2] = ["*/rescue_station/victims/**", "rescue_station/victims"];

/// `--keys DIR --identity NAME`: which mission and who this node is.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MissionKeys {
    /// The keys directory (`ca.pem`, this node's `.pem` and `.key`, the others' `.pem`).
    pub dir: PathBuf,
    /// This node's identity (`robot-ID` or `station-NAME`).
    pub identity: String,
}

impl MissionKeys {
    /// Keys for `identity` in `dir`.
    pub fn new(dir: impl Into<PathBuf>, identity: impl Into<String>) -> Self {
        Self {
            dir: dir.into(),
            identity: identity.into(),
        }
    }

    /// Checks the identity and reads the mission (certificates, members).
    pub fn load(&self) -> Result<LoadedMission, LinkError> {
        let identity = Identity::parse(&self.identity)?;
        Ok(keys::load(&self.dir, &identity)?)
    }
}

/// Refuses a plaintext endpoint: with keys, everything goes over mutual TLS.
pub fn check_endpoint(endpoint: &str) -> Result<(), LinkError> {
    if endpoint.starts_with("tls/") {
        return Ok(());
    }
    let (proto, addr) = endpoint.split_once('/').unwrap_or(("?", endpoint));
    Err(LinkError::Config(format!(
        "{endpoint}: with --keys every endpoint must be tls/HOST:PORT (mutual TLS against the \
         mission CA); {proto}/ would carry the robots' maps and the driving commands unauthenticated \
         and in clear, so it is refused. Use tls/{addr} (on every robot and station)"
    )))
}

fn absolute(p: &Path) -> String {
    std::fs::canonicalize(p)
        .unwrap_or_else(|_| p.to_path_buf())
        .display()
        .to_string()
}

/// Sets the TLS and access-control parts of a Zenoh config for `mission`: only `tls/` links,
/// mutual authentication against the CA, this node's certificate on both ends, rules from
/// [`access_control`].
pub fn apply(config: &mut zenoh::Config, mission: &LoadedMission) -> Result<(), LinkError> {
    let tls = json!({
        "root_ca_certificate": absolute(&mission.ca_cert),
        "listen_certificate": absolute(&mission.cert),
        "listen_private_key": absolute(&mission.key),
        "connect_certificate": absolute(&mission.cert),
        "connect_private_key": absolute(&mission.key),
        "enable_mtls": true,
        // Robots move between addresses: peers are recognised by certificate, not host name.
        "verify_name_on_connect": false,
        "close_link_on_expiration": true,
    });
    let set = |config: &mut zenoh::Config, key: &str, value: &Value| {
        config
            .insert_json5(key, &value.to_string())
            .map_err(|e| LinkError::Config(format!("zenoh config {key}: {e}")))
    };
    set(config, "transport/link/tls", &tls)?;
    // No plaintext link at all, not even one a peer advertises by gossip.
    set(config, "transport/link/protocols", &json!(["tls"]))?;
    set(
        config,
        "access_control",
        &access_control(&mission.identity, &mission.members),
    )?;
    Ok(())
}

fn rule(id: String, flow: &str, permission: &str, messages: &[&str], keys: &[String]) -> Value {
    json!({
        "id": id,
        "flows": [flow],
        "permission": permission,
        "messages": messages,
        "key_exprs": keys,
    })
}

/// The access-control config (Zenoh's `access_control` section) of node `me` in a mission whose
/// members are `members`; see the module docs for what it allows.
pub fn access_control(me: &Identity, members: &[Identity]) -> Value {
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let all = vec!["rescue/**".to_string()];
    let markers: Vec<String> = MARKER_KEY_EXPRS.iter().map(|s| s.to_string()).collect();
    let watch = [
        "declare_subscriber",
        "declare_liveliness_subscriber",
        "liveliness_query",
    ];
    for peer in members {
        if peer == me {
            continue;
        }
        let name = peer.name();
        let mut ids = Vec::new();
        let mut push = |rules: &mut Vec<Value>, v: Value| {
            if let Some(id) = v.get("id").and_then(Value::as_str) {
                ids.push(id.to_string());
            }
            rules.push(v);
        };
        match (me.role(), peer.role(), peer.robot_id(), me.robot_id()) {
            (Role::Station, Role::Robot, Some(id), _) => {
                let own = vec![format!("rescue/{id}/**")];
                let cmd = vec![format!("rescue/{id}/cmd_vel")];
                let queryables = ["info", "map/snapshot", "path"]
                    .iter()
                    .map(|s| format!("rescue/{id}/{s}"))
                    .collect::<Vec<_>>();
                push(
                    &mut rules,
                    rule(
                        format!("{name}-in-data"),
                        "ingress",
                        "allow",
                        &["put"],
                        &own,
                    ),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-in-no-cmd"),
                        "ingress",
                        "deny",
                        &["put", "delete"],
                        &cmd,
                    ),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-in-alive"),
                        "ingress",
                        "allow",
                        &["liveliness_token"],
                        &[format!("rescue/{id}/alive")],
                    ),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-in-answers"),
                        "ingress",
                        "allow",
                        &["declare_queryable", "reply"],
                        &queryables,
                    ),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-in-cmd-sub"),
                        "ingress",
                        "allow",
                        &["declare_subscriber"],
                        &cmd,
                    ),
                );
                push(
                    &mut rules,
                    rule(format!("{name}-out-cmd"), "egress", "allow", &["put"], &cmd),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-out-query"),
                        "egress",
                        "allow",
                        &["query"],
                        &own,
                    ),
                );
                push(
                    &mut rules,
                    rule(format!("{name}-out-watch"), "egress", "allow", &watch, &all),
                );
            }
            (Role::Station, Role::Station, ..) => {
                let mut puts = vec!["rescue/*/cmd_vel".to_string()];
                puts.extend(markers.iter().cloned());
                for flow in ["ingress", "egress"] {
                    let short = &flow[..flow.len().min(3)];
                    push(
                        &mut rules,
                        rule(
                            format!("{name}-{short}-cmd"),
                            flow,
                            "allow",
                            &["put"],
                            &puts,
                        ),
                    );
                    let mut looks = watch.to_vec();
                    looks.push("query");
                    push(
                        &mut rules,
                        rule(format!("{name}-{short}-watch"), flow, "allow", &looks, &all),
                    );
                }
            }
            (Role::Robot, Role::Station, _, Some(id)) => {
                let own = vec![format!("rescue/{id}/**")];
                let cmd = vec![format!("rescue/{id}/cmd_vel")];
                push(
                    &mut rules,
                    rule(format!("{name}-in-cmd"), "ingress", "allow", &["put"], &cmd),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-in-query"),
                        "ingress",
                        "allow",
                        &["query"],
                        &own,
                    ),
                );
                push(
                    &mut rules,
                    rule(format!("{name}-in-watch"), "ingress", "allow", &watch, &all),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-out-data"),
                        "egress",
                        "allow",
                        &["put", "reply", "declare_queryable"],
                        &own,
                    ),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-out-no-cmd"),
                        "egress",
                        "deny",
                        &["put", "delete"],
                        &cmd,
                    ),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-out-alive"),
                        "egress",
                        "allow",
                        &["liveliness_token"],
                        &[format!("rescue/{id}/alive")],
                    ),
                );
                push(
                    &mut rules,
                    rule(
                        format!("{name}-out-cmd-sub"),
                        "egress",
                        "allow",
                        &["declare_subscriber"],
                        &cmd,
                    ),
                );
            }
            // Robots have nothing to say to each other.
            _ => {}
        }
        if ids.is_empty() {
            continue;
        }
        subjects.push(json!({ "id": name, "cert_common_names": [name] }));
        policies.push(json!({ "id": format!("{name}-policy"), "rules": ids, "subjects": [name] }));
    }
    if rules.is_empty() {
        // Zenoh wants non-empty lists; a mission of one node allows nothing to anybody.
        rules.push(rule("nothing".into(), "ingress", "deny", &["put"], &all));
        subjects.push(
            json!({ "id": "nobody", "cert_common_names": [format!("{}-nobody", me.name())] }),
        );
        policies.push(json!({ "id": "nothing", "rules": ["nothing"], "subjects": ["nobody"] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(v: &Value, key: &str) -> Vec<String> {
        v[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["id"].as_str().unwrap().to_string())
            .collect()
    }

    #[test]
    fn rules_follow_the_roles() {
        let r1 = Identity::robot("r1").unwrap();
        let r2 = Identity::robot("r2").unwrap();
        let s = Identity::station("ops").unwrap();
        let s2 = Identity::station("rec").unwrap();
        let members = [r1.clone(), r2.clone(), s.clone(), s2.clone()];
        let station = access_control(&s, &members);
        assert_eq!(station["default_permission"], "deny");
        assert_eq!(
            ids(&station, "subjects"),
            ["robot-r1", "robot-r2", "station-rec"]
        );
        let text = station.to_string();
        assert!(text.contains("rescue/r1/**") && text.contains("rescue/r2/cmd_vel"));
        // The robot node talks to stations only, and only about itself.
        let robot = access_control(&r1, &members);
        assert_eq!(ids(&robot, "subjects"), ["station-ops", "station-rec"]);
        let text = robot.to_string();
        assert!(!text.contains("rescue/r2"), "{text}");
        // The config parses as Zenoh's own.
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &robot.to_string())
            .unwrap();
        c.insert_json5("access_control", &station.to_string())
            .unwrap();
        let lonely = access_control(&r1, std::slice::from_ref(&r1));
        c.insert_json5("access_control", &lonely.to_string())
            .unwrap();
    }

    #[test]
    fn plaintext_endpoints_are_refused_with_the_reason() {
        assert!(check_endpoint("tls/10.0.0.2:7447").is_ok());
        let e = check_endpoint("tcp/10.0.0.2:7447").unwrap_err().to_string();
        assert!(
            e.contains("tls/10.0.0.2:7447") && e.contains("unauthenticated"),
            "{e}"
        );
    }
}

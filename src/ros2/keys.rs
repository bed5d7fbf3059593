//! Zenoh key expressions of ROS 2 topics, and the liveliness tokens that announce them.
//!
//! Two formats exist in the field (see docs/ROS2.md):
//! - **rmw_zenoh** (ROS 2 with `RMW_IMPLEMENTATION=rmw_zenoh_cpp`): data on
//!   `<domain>/<topic>/<dds type>/<type hash>`, e.g.
//!   `0/robot1/scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_64c1…`; the topic without its leading
//!   and trailing `/`. Entities announce themselves with liveliness tokens
//!   `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS|SS|SC>/<enclave>/<namespace>/<node>`
//!   followed, for topics, by `/<topic>/<type>/<hash>/<qos>`, every `/` inside a name replaced by `%`.
//! - **zenoh-bridge-ros2dds** (a DDS robot behind the bridge): data on the topic name alone (`scan`,
//!   or `<bridge namespace>/scan`), payload the DDS CDR unchanged; tokens
//!   `@/<bridge zid>/@ros2_lv/MP/<key with / as §>/<ROS type with / as §>/<qos>`.

use std::fmt;

/// Which key layout the robot side uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum KeyFormat {
    /// rmw_zenoh_cpp.
    #[default]
    RmwZenoh,
    /// zenoh-bridge-ros2dds in front of a DDS robot.
    Bridge,
}

/// A ROS message type we know: names and the RIHS01 hash ROS 2 Jazzy/Kilted compute for it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KnownType {
    /// `pkg/msg/Name`.
    pub ros_name: &'static str,
    /// RIHS01 type hash (Jazzy / Kilted / Rolling; Humble has none).
    pub type_hash: &'static str,
}

impl KnownType {
    /// The DDS type name rmw_zenoh puts in keys: `pkg::msg::dds_::Name_`.
    pub fn dds_name(&self) -> String {
        dds_type_name(self.ros_name)
    }
}

/// `sensor_msgs/msg/LaserScan`.
pub const LASER_SCAN: KnownType = KnownType {
    ros_name: "sensor_msgs/msg/LaserScan",
    type_hash: "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
};
/// `nav_msgs/msg/Odometry`.
pub const ODOMETRY: KnownType = KnownType {
    ros_name: "nav_msgs/msg/Odometry",
    type_hash: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
};
/// `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE: KnownType = KnownType {
    ros_name: "tf2_msgs/msg/TFMessage",
    type_hash: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
};
/// `nav_msgs/msg/OccupancyGrid`.
pub const OCCUPANCY_GRID: KnownType = KnownType {
    ros_name: "nav_msgs/msg/OccupancyGrid",
    type_hash: "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
};
/// `map_msgs/msg/OccupancyGridUpdate`.
pub const OCCUPANCY_GRID_UPDATE: KnownType = KnownType {
    ros_name: "map_msgs/msg/OccupancyGridUpdate",
    type_hash: "RIHS01_c4095b0be2e4363f8978a1570e0293ee093436f1e1c61d99b48502ac317025e8",
};
/// `nav_msgs/msg/Path`.
pub const PATH: KnownType = KnownType {
    ros_name: "nav_msgs/msg/Path",
    type_hash: "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
};
/// `visualization_msgs/msg/MarkerArray`.
pub const MARKER_ARRAY: KnownType = KnownType {
    ros_name: "visualization_msgs/msg/MarkerArray",
    type_hash: "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
};

/// `sensor_msgs/msg/CompressedImage` (a camera stream).
pub const COMPRESSED_IMAGE: KnownType = KnownType {
    ros_name: "sensor_msgs/msg/CompressedImage",
    type_hash: "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
};

/// `geometry_msgs/msg/Twist` (out: teleoperation set-points; not subscribed or recorded).
pub const TWIST: KnownType = KnownType {
    ros_name: "geometry_msgs/msg/Twist",
    type_hash: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
};
/// `geometry_msgs/msg/TwistStamped` (out, for robots whose controllers want stamped commands).
pub const TWIST_STAMPED: KnownType = KnownType {
    ros_name: "geometry_msgs/msg/TwistStamped",
    type_hash: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
};

/// Every subscribed or recorded type above (the command types are only published).
pub const KNOWN_TYPES: [KnownType; 8] = [
    LASER_SCAN,
    ODOMETRY,
    TF_MESSAGE,
    OCCUPANCY_GRID,
    OCCUPANCY_GRID_UPDATE,
    PATH,
    MARKER_ARRAY,
    COMPRESSED_IMAGE,
];

/// `pkg/msg/Name` → `pkg::msg::dds_::Name_`.
pub fn dds_type_name(ros_name: &str) -> String {
    match ros_name.rsplit_once('/') {
        Some((pkg_and_kind, name)) => format!("{}::dds_::{name}_", pkg_and_kind.replace('/', "::")),
        None => format!("{ros_name}_"),
    }
}

/// `pkg::msg::dds_::Name_` → `pkg/msg/Name` (None if it is not of that shape).
pub fn ros_type_name(dds_name: &str) -> Option<String> {
    let (head, name) = dds_name.rsplit_once("::dds_::")?;
    let name = name.strip_suffix('_')?;
    Some(format!("{}/{name}", head.replace("::", "/")))
}

/// Errors of names and tokens.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum KeyError {
    /// A topic or namespace that cannot be a key expression.
    #[error("ROS name {0:?} cannot be a Zenoh key (empty, '//', or one of * $ # ?)")]
    BadName(String),
    /// A liveliness token that is not in either format.
    #[error("liveliness token {key:?}: {what}")]
    BadToken {
        /// The key.
        key: String,
        /// What is wrong.
        what: &'static str,
    },
}

/// Resolves a topic name against a namespace as ROS does: absolute names (`/tf`) stay, relative ones
/// (`scan`) go under the namespace (`/robot1/scan`). The result starts with `/` and has no trailing
/// `/`.
pub fn resolve_topic(namespace: &str, topic: &str) -> Result<String, KeyError> {
    let bad = || KeyError::BadName(topic.to_string());
    let full = if topic.starts_with('/') {
        topic.to_string()
    } else {
        let ns = namespace.trim_end_matches('/');
        let ns = if ns.is_empty() || ns.starts_with('/') {
            ns.to_string()
        } else {
            format!("/{ns}")
        };
        format!("{ns}/{topic}")
    };
    let full = full.trim_end_matches('/').to_string();
    let ok = full.len() > 1
        && !full.contains("//")
        && !full.contains(['*', '$', '#', '?', ' '])
        && full.starts_with('/');
    if ok { Ok(full) } else { Err(bad()) }
}

/// How to name one robot's topics on the wire.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Naming {
    /// Key layout.
    pub format: KeyFormat,
    /// ROS domain id (rmw_zenoh keys only; the bridge maps one domain).
    pub domain: u32,
}

impl Naming {
    /// The data key of a resolved topic. For rmw_zenoh, `hash: None` gives a `*` in the hash chunk so
    /// any version of the type matches.
    pub fn data_key(&self, full_topic: &str, ty: &KnownType, hash: Option<&str>) -> String {
        let bare = full_topic.trim_matches('/');
        match self.format {
            KeyFormat::RmwZenoh => format!(
                "{}/{bare}/{}/{}",
                self.domain,
                ty.dds_name(),
                hash.unwrap_or("*")
            ),
            KeyFormat::Bridge => bare.to_string(),
        }
    }

    /// Key expression that covers every liveliness token of this format (and domain).
    pub fn liveliness_selector(&self) -> String {
        match self.format {
            KeyFormat::RmwZenoh => format!("@ros2_lv/{}/**", self.domain),
            KeyFormat::Bridge => "@/*/@ros2_lv/**".to_string(),
        }
    }

    /// Where a late joiner asks for a transient-local topic's history, when the format has a place
    /// of its own for it (the bridge's publication caches). rmw_zenoh uses the zenoh-ext advanced
    /// publisher cache, which the advanced subscriber queries by itself.
    pub fn history_selector(&self, full_topic: &str) -> Option<String> {
        match self.format {
            KeyFormat::RmwZenoh => None,
            KeyFormat::Bridge => Some(format!(
                "@ros2_pub_cache/*/{}",
                full_topic.trim_matches('/')
            )),
        }
    }
}

/// Kind of a ROS graph entity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EntityKind {
    /// `NN`.
    Node,
    /// `MP`.
    Publisher,
    /// `MS`.
    Subscription,
    /// `SS`.
    Service,
    /// `SC`.
    Client,
    /// `AS` / `AC` (bridge only).
    Action,
}

impl EntityKind {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "NN" => Self::Node,
            "MP" => Self::Publisher,
            "MS" => Self::Subscription,
            "SS" => Self::Service,
            "SC" => Self::Client,
            "AS" | "AC" => Self::Action,
            _ => return None,
        })
    }

    /// The two-letter code.
    pub fn code(self) -> &'static str {
        match self {
            Self::Node => "NN",
            Self::Publisher => "MP",
            Self::Subscription => "MS",
            Self::Service => "SS",
            Self::Client => "SC",
            Self::Action => "AS",
        }
    }
}

/// The QoS a token announces (only what the station acts on).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TokenQos {
    /// Reliable (true) or best effort (false).
    pub reliable: bool,
    /// Durability transient local (latched).
    pub transient_local: bool,
    /// History depth, when given.
    pub depth: Option<u32>,
}

/// A topic as a token describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicInfo {
    /// Full ROS name, `/robot1/scan`.
    pub name: String,
    /// ROS type, `sensor_msgs/msg/LaserScan`.
    pub type_name: String,
    /// RIHS01 hash (rmw_zenoh), `None` for the bridge or `TypeHashNotSupported`.
    pub type_hash: Option<String>,
    /// QoS.
    pub qos: TokenQos,
}

/// One parsed liveliness token.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraphEntity {
    /// Format the token was in.
    pub format: KeyFormat,
    /// Domain (rmw_zenoh only).
    pub domain: Option<u32>,
    /// Zenoh id of the session (rmw_zenoh: the ROS context; bridge: the bridge).
    pub zid: String,
    /// Node id within the session (rmw_zenoh).
    pub node_id: String,
    /// Entity id within the session (rmw_zenoh).
    pub entity_id: String,
    /// What it is.
    pub kind: EntityKind,
    /// Node namespace (`/` when none), rmw_zenoh only.
    pub namespace: String,
    /// Node name, rmw_zenoh only.
    pub node_name: String,
    /// The topic, for publishers and subscriptions.
    pub topic: Option<TopicInfo>,
}

impl fmt::Display for GraphEntity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.kind.code(), self.node_name)?;
        if let Some(t) = &self.topic {
            write!(f, " {} [{}]", t.name, t.type_name)?;
        }
        Ok(())
    }
}

/// `%` → `/` (rmw_zenoh's mangling).
fn demangle(s: &str) -> String {
    s.replace('%', "/")
}

/// `/` → `%`.
fn mangle(s: &str) -> String {
    s.replace('/', "%")
}

/// Parses a liveliness token key in either format.
pub fn parse_token(key: &str) -> Result<GraphEntity, KeyError> {
    let bad = |what| KeyError::BadToken {
        key: key.to_string(),
        what,
    };
    let parts: Vec<&str> = key.split('/').collect();
    match parts.as_slice() {
        [
            "@ros2_lv",
            domain,
            zid,
            nid,
            id,
            kind,
            _enclave,
            ns,
            node,
            rest @ ..,
        ] => {
            let kind = EntityKind::parse(kind).ok_or_else(|| bad("unknown entity kind"))?;
            let domain = domain.parse().map_err(|_| bad("domain is not a number"))?;
            let topic = match (kind, rest) {
                (EntityKind::Node, []) => None,
                (EntityKind::Node, _) => return Err(bad("node token with topic fields")),
                (_, [topic, ty, hash, qos]) => {
                    let type_name = ros_type_name(ty).unwrap_or_else(|| demangle(ty));
                    Some(TopicInfo {
                        name: demangle(topic),
                        type_name,
                        type_hash: (hash.starts_with("RIHS")).then(|| (*hash).to_string()),
                        qos: parse_rmw_qos(qos).ok_or_else(|| bad("bad QoS field"))?,
                    })
                }
                _ => {
                    return Err(bad(
                        "expected topic, type, hash and QoS after the node name",
                    ));
                }
            };
            Ok(GraphEntity {
                format: KeyFormat::RmwZenoh,
                domain: Some(domain),
                zid: (*zid).to_string(),
                node_id: (*nid).to_string(),
                entity_id: (*id).to_string(),
                kind,
                namespace: demangle(ns),
                node_name: demangle(node),
                topic,
            })
        }
        ["@", zid, "@ros2_lv", kind, rest @ ..] => {
            let kind = EntityKind::parse(kind).ok_or_else(|| bad("unknown entity kind"))?;
            let (ke, ty, qos) = match rest {
                [ke, ty, qos] => (ke, ty, Some(qos)),
                [ke, ty] => (ke, ty, None),
                _ => return Err(bad("expected key, type [and QoS] after the kind")),
            };
            let qos = match qos {
                Some(q) => parse_bridge_qos(q).ok_or_else(|| bad("bad QoS field"))?,
                None => TokenQos::default(),
            };
            Ok(GraphEntity {
                format: KeyFormat::Bridge,
                domain: None,
                zid: (*zid).to_string(),
                node_id: String::new(),
                entity_id: String::new(),
                kind,
                namespace: "/".to_string(),
                node_name: String::new(),
                topic: Some(TopicInfo {
                    name: format!("/{}", ke.replace('§', "/")),
                    type_name: ty.replace('§', "/"),
                    type_hash: None,
                    qos,
                }),
            })
        }
        _ => Err(bad("neither an rmw_zenoh nor a zenoh-bridge-ros2dds token")),
    }
}

/// rmw_zenoh QoS: `<rel>:<dur>:<hist>,<depth>:<deadline>:<lifespan>:<liveliness>`, empty = default
/// (reliable, volatile, keep last 42). Enums are rmw's: reliability 1 reliable / 2 best effort,
/// durability 1 transient local / 2 volatile.
fn parse_rmw_qos(s: &str) -> Option<TokenQos> {
    let parts: Vec<&str> = s.split(':').collect();
    let rel = parts.first()?;
    let dur = parts.get(1)?;
    let (_hist, depth) = parts.get(2)?.split_once(',')?;
    Some(TokenQos {
        reliable: !matches!(*rel, "2"),
        transient_local: *dur == "1",
        depth: if depth.is_empty() {
            Some(42)
        } else {
            Some(depth.parse().ok()?)
        },
    })
}

/// Bridge QoS: `[K]:<rel>:<dur>:<hist>,<depth>[:user data]`, DDS enums (reliability 1 reliable,
/// durability 1 transient local), empty = DDS default.
fn parse_bridge_qos(s: &str) -> Option<TokenQos> {
    let parts: Vec<&str> = s.split(':').collect();
    let rel = parts.get(1)?;
    let dur = parts.get(2)?;
    let depth = parts
        .get(3)
        .and_then(|h| h.split_once(','))
        .and_then(|(_, d)| d.parse().ok());
    Some(TokenQos {
        reliable: *rel == "1",
        transient_local: *dur == "1" || *dur == "2" || *dur == "3",
        depth,
    })
}

/// The identity the station announces for itself in the ROS graph (rmw_zenoh format).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeIdentity {
    /// Domain.
    pub domain: u32,
    /// Our Zenoh session id, as the session prints it.
    pub zid: String,
    /// Namespace (`/` for none).
    pub namespace: String,
    /// Node name.
    pub name: String,
}

impl NodeIdentity {
    fn prefix(&self, entity_id: u32, kind: EntityKind) -> String {
        format!(
            "@ros2_lv/{}/{}/0/{entity_id}/{}/%/{}/{}",
            self.domain,
            self.zid,
            kind.code(),
            mangle(&self.namespace),
            mangle(&self.name)
        )
    }

    /// The node's own token (`NN`, entity id 0).
    pub fn node_token(&self) -> String {
        self.prefix(0, EntityKind::Node)
    }

    /// A publisher (`MP`) or subscription (`MS`) token for a resolved topic.
    pub fn topic_token(
        &self,
        entity_id: u32,
        kind: EntityKind,
        full_topic: &str,
        ty: &KnownType,
        qos: TokenQos,
    ) -> String {
        let rel = if qos.reliable { "" } else { "2" };
        let dur = if qos.transient_local { "1" } else { "" };
        let depth = qos.depth.map(|d| d.to_string()).unwrap_or_default();
        format!(
            "{}/{}/{}/{}/{rel}:{dur}:,{depth}:,:,:,,",
            self.prefix(entity_id, kind),
            mangle(full_topic),
            ty.dds_name(),
            ty.type_hash
        )
    }
}

/// rmw_zenoh's attachment: sequence number, source time and the publisher's GID, as zenoh-ext
/// serializes `(i64, i64, [u8; 16])`: two little-endian i64 and a length-prefixed (varint 16) array.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    /// Per-publisher sequence number, from 1.
    pub sequence_number: i64,
    /// Publication time, ns since the Unix epoch.
    pub source_timestamp_ns: i64,
    /// Publisher GID.
    pub gid: [u8; 16],
}

impl Attachment {
    /// Encoded size.
    pub const LEN: usize = 8 + 8 + 1 + 16;

    /// Parses; `None` for anything but the exact layout.
    pub fn parse(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != Self::LEN || bytes.get(16) != Some(&16) {
            return None;
        }
        let seq = i64::from_le_bytes(bytes.get(0..8)?.try_into().ok()?);
        let ts = i64::from_le_bytes(bytes.get(8..16)?.try_into().ok()?);
        let gid: [u8; 16] = bytes.get(17..33)?.try_into().ok()?;
        Some(Self {
            sequence_number: seq,
            source_timestamp_ns: ts,
            gid,
        })
    }

    /// Encodes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(Self::LEN);
        v.extend_from_slice(&self.sequence_number.to_le_bytes());
        v.extend_from_slice(&self.source_timestamp_ns.to_le_bytes());
        v.push(16);
        v.extend_from_slice(&self.gid);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_convert_both_ways() {
        assert_eq!(LASER_SCAN.dds_name(), "sensor_msgs::msg::dds_::LaserScan_");
        assert_eq!(
            ros_type_name("map_msgs::msg::dds_::OccupancyGridUpdate_").as_deref(),
            Some("map_msgs/msg/OccupancyGridUpdate")
        );
        for t in KNOWN_TYPES {
            assert_eq!(ros_type_name(&t.dds_name()).as_deref(), Some(t.ros_name));
            assert!(t.type_hash.starts_with("RIHS01_") && t.type_hash.len() == 7 + 64);
        }
        assert_eq!(ros_type_name("Foo"), None);
    }

    #[test]
    fn topics_resolve_like_ros() {
        assert_eq!(resolve_topic("", "scan").unwrap(), "/scan");
        assert_eq!(resolve_topic("/", "scan").unwrap(), "/scan");
        assert_eq!(resolve_topic("/robot1", "scan").unwrap(), "/robot1/scan");
        assert_eq!(
            resolve_topic("robot1/", "map_updates").unwrap(),
            "/robot1/map_updates"
        );
        assert_eq!(resolve_topic("/robot1", "/tf").unwrap(), "/tf");
        assert!(resolve_topic("/r", "a//b").is_err());
        assert!(resolve_topic("/r", "sc*n").is_err());
        assert!(resolve_topic("", "/").is_err());
    }

    #[test]
    fn data_keys_in_both_formats() {
        let z = Naming {
            format: KeyFormat::RmwZenoh,
            domain: 3,
        };
        assert_eq!(
            z.data_key("/robot1/scan", &LASER_SCAN, None),
            "3/robot1/scan/sensor_msgs::msg::dds_::LaserScan_/*"
        );
        assert_eq!(
            z.data_key("/map", &OCCUPANCY_GRID, Some(OCCUPANCY_GRID.type_hash)),
            format!(
                "3/map/nav_msgs::msg::dds_::OccupancyGrid_/{}",
                OCCUPANCY_GRID.type_hash
            )
        );
        let b = Naming {
            format: KeyFormat::Bridge,
            domain: 0,
        };
        assert_eq!(b.data_key("/robot1/scan", &LASER_SCAN, None), "robot1/scan");
        assert_eq!(
            b.history_selector("/map").as_deref(),
            Some("@ros2_pub_cache/*/map")
        );
        assert_eq!(z.liveliness_selector(), "@ros2_lv/3/**");
    }

    #[test]
    fn parses_rmw_zenoh_tokens() {
        // As rmw_zenoh_cpp (Jazzy) declares them for map_server's /map publisher.
        let key = "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/11/MP/%/%robot1/map_server/\
                   %robot1%map/nav_msgs::msg::dds_::OccupancyGrid_/\
                   RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7/\
                   :1:,1:,:,:,,";
        let e = parse_token(key).unwrap();
        assert_eq!(e.kind, EntityKind::Publisher);
        assert_eq!(e.domain, Some(0));
        assert_eq!(e.namespace, "/robot1");
        assert_eq!(e.node_name, "map_server");
        let t = e.topic.unwrap();
        assert_eq!(t.name, "/robot1/map");
        assert_eq!(t.type_name, "nav_msgs/msg/OccupancyGrid");
        assert_eq!(t.type_hash.as_deref(), Some(OCCUPANCY_GRID.type_hash));
        assert!(t.qos.transient_local && t.qos.reliable);
        assert_eq!(t.qos.depth, Some(1));
        let node = parse_token("@ros2_lv/0/aac3/0/0/NN/%/%/talker").unwrap();
        assert_eq!(
            (node.kind, node.namespace.as_str(), node.topic),
            (EntityKind::Node, "/", None)
        );
        let be = parse_token(
            "@ros2_lv/0/z/0/12/MP/%/%/n/%scan/sensor_msgs::msg::dds_::LaserScan_/TypeHashNotSupported/2::,5:,:,:,,",
        )
        .unwrap()
        .topic
        .unwrap();
        assert!(!be.qos.reliable && !be.qos.transient_local);
        assert_eq!(be.type_hash, None);
    }

    #[test]
    fn parses_bridge_tokens() {
        let e = parse_token("@/1f2e3d/@ros2_lv/MP/robot1§map/nav_msgs§msg§OccupancyGrid/:1:1:0,1")
            .unwrap();
        assert_eq!(e.format, KeyFormat::Bridge);
        let t = e.topic.unwrap();
        assert_eq!(t.name, "/robot1/map");
        assert_eq!(t.type_name, "nav_msgs/msg/OccupancyGrid");
        assert!(t.qos.transient_local && t.qos.reliable);
    }

    #[test]
    fn bad_tokens_are_errors() {
        for key in [
            "@ros2_lv/x/z/0/1/MP/%/%/n/%scan/T/H/::,:,:,:,,",
            "@ros2_lv/0/z/0/1/XX/%/%/n",
            "@ros2_lv/0/z/0/1/MP/%/%/n",
            "@ros2_lv/0/z/0/1/MP/%/%/n/%scan/T/H/garbage",
            "@/z/@ros2_lv/MP",
            "rescue/robot1/map",
            "",
        ] {
            assert!(parse_token(key).is_err(), "{key}");
        }
    }

    #[test]
    fn our_tokens_parse_back() {
        let me = NodeIdentity {
            domain: 0,
            zid: "abc123".into(),
            namespace: "/".into(),
            name: "rescue_station".into(),
        };
        assert_eq!(
            me.node_token(),
            "@ros2_lv/0/abc123/0/0/NN/%/%/rescue_station"
        );
        let qos = TokenQos {
            reliable: true,
            transient_local: true,
            depth: Some(1),
        };
        let k = me.topic_token(1, EntityKind::Publisher, "/victims", &MARKER_ARRAY, qos);
        let e = parse_token(&k).unwrap();
        let t = e.topic.unwrap();
        assert_eq!(t.name, "/victims");
        assert_eq!(t.type_name, MARKER_ARRAY.ros_name);
        assert_eq!(t.qos, qos);
    }

    #[test]
    fn attachment_round_trip() {
        let a = Attachment {
            sequence_number: 7,
            source_timestamp_ns: 1_700_000_000_123_456_789,
            gid: [9; 16],
        };
        let b = a.to_bytes();
        assert_eq!(b.len(), Attachment::LEN);
        assert_eq!(Attachment::parse(&b), Some(a));
        assert_eq!(Attachment::parse(&b[..20]), None);
    }
}

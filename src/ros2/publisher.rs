//! A ROS 2 publisher on the station's Zenoh session, as ROS tools expect one: the data key of the
//! robot's key format, the graph's liveliness tokens (rmw_zenoh: a node `NN` and a publisher `MP`
//! token; bridge: a bridge-style `MP` token so the robot's zenoh-bridge-ros2dds creates the DDS
//! writer), and rmw_zenoh's attachment (sequence number, source time, GID) on every message.
//!
//! Latched (transient local) publishers keep their last message in a zenoh-ext cache for late
//! rmw_zenoh subscribers, and answer the bridge's history queries.

use std::sync::{Arc, Mutex};

use zenoh::Wait;
use zenoh_ext::AdvancedPublisherBuilderExt;

use super::Ros2Error;
use super::keys::{Attachment, EntityKind, KeyFormat, KnownType, Naming, NodeIdentity, TokenQos};

/// How a publisher behaves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PublisherQos {
    /// Transient local with a history of one (a map, the markers); else volatile.
    pub latched: bool,
    /// Keep-last depth announced to the graph.
    pub depth: u32,
    /// Drop rather than wait when the network is congested (commands: a stale set-point is
    /// worthless, and the GUI thread must never block).
    pub drop_when_congested: bool,
}

/// A declared ROS 2 publisher. Dropping it undeclares it (and its tokens).
pub struct RosPublisher {
    publisher: zenoh_ext::AdvancedPublisher<'static>,
    topic: String,
    gid: [u8; 16],
    sequence: i64,
    last: Arc<Mutex<Option<Vec<u8>>>>,
    _cache_queryable: Option<zenoh::query::Queryable<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
}

/// `pkg/msg/Name` in the bridge's token spelling (`/` → `§`).
fn bridge_segment(s: &str) -> String {
    s.replace('/', "§")
}

impl RosPublisher {
    /// Declares a publisher of `ty` on the full topic name `full_topic`, announced as node
    /// `node_name` (rmw_zenoh).
    pub fn new(
        session: &zenoh::Session,
        naming: &Naming,
        node_name: &str,
        full_topic: &str,
        ty: &KnownType,
        qos: PublisherQos,
    ) -> Result<Self, Ros2Error> {
        let key = naming.data_key(full_topic, ty, Some(ty.type_hash));
        let congestion = if qos.drop_when_congested {
            zenoh::qos::CongestionControl::Drop
        } else {
            zenoh::qos::CongestionControl::Block
        };
        let builder = session
            .declare_publisher(key.clone())
            .reliability(zenoh::qos::Reliability::Reliable)
            .congestion_control(congestion)
            .publisher_detection();
        let publisher = if qos.latched {
            builder
                .cache(zenoh_ext::CacheConfig::default().max_samples(1))
                .wait()
        } else {
            builder.wait()
        }
        .map_err(|e| Ros2Error::zenoh(format!("declare publisher {key}"), e))?;
        let zid = session.zid().to_string();
        let mut keys_to_declare = Vec::new();
        let last: Arc<Mutex<Option<Vec<u8>>>> = Arc::new(Mutex::new(None));
        let mut cache_queryable = None;
        match naming.format {
            KeyFormat::RmwZenoh => {
                let me = NodeIdentity {
                    domain: naming.domain,
                    zid: zid.clone(),
                    namespace: "/".into(),
                    name: node_name.into(),
                };
                keys_to_declare.push(me.node_token());
                keys_to_declare.push(me.topic_token(
                    1,
                    EntityKind::Publisher,
                    full_topic,
                    ty,
                    TokenQos {
                        reliable: true,
                        transient_local: qos.latched,
                        depth: Some(qos.depth),
                    },
                ));
            }
            KeyFormat::Bridge => {
                let ke = full_topic.trim_matches('/');
                // QoS as the bridge spells it: keyless:reliability:durability:history,depth
                // (reliable = 1, transient local = 1, empty = volatile, keep last = 0).
                let durability = if qos.latched { "1" } else { "" };
                keys_to_declare.push(format!(
                    "@/{zid}/@ros2_lv/MP/{}/{}/:1:{durability}:0,{}",
                    bridge_segment(ke),
                    bridge_segment(ty.ros_name),
                    qos.depth
                ));
                if qos.latched {
                    // A late-joining bridge asks the publication caches for history.
                    let cache_key = format!("@ros2_pub_cache/{zid}/{ke}");
                    let data_key = key.clone();
                    let last = last.clone();
                    let q = session
                        .declare_queryable(cache_key.clone())
                        .callback(move |query| {
                            let payload = crate::ros2::source::lock(&last).clone();
                            if let Some(p) = payload
                                && let Err(e) = query.reply(data_key.clone(), p).wait()
                            {
                                tracing::debug!("cannot answer a history query: {e}");
                            }
                        })
                        .wait()
                        .map_err(|e| {
                            Ros2Error::zenoh(format!("declare queryable {cache_key}"), e)
                        })?;
                    cache_queryable = Some(q);
                }
            }
        }
        let mut tokens = Vec::new();
        for k in keys_to_declare {
            tokens.push(
                session
                    .liveliness()
                    .declare_token(k.clone())
                    .wait()
                    .map_err(|e| Ros2Error::zenoh(format!("declare token {k}"), e))?,
            );
        }
        // rmw_zenoh derives GIDs from a hash of the token; any stable 16 bytes do for a station.
        let mut gid = [0u8; 16];
        for (k, b) in format!("{zid}{full_topic}").bytes().enumerate() {
            if let Some(g) = gid.get_mut(k % 16) {
                *g = g.wrapping_mul(31).wrapping_add(b);
            }
        }
        Ok(Self {
            publisher,
            topic: full_topic.to_string(),
            gid,
            sequence: 0,
            last,
            _cache_queryable: cache_queryable,
            _tokens: tokens,
        })
    }

    /// The full topic name.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Publishes one CDR-encoded message with rmw_zenoh's attachment.
    pub fn put(&mut self, cdr: Vec<u8>) -> Result<(), Ros2Error> {
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
        self.sequence += 1;
        let att = Attachment {
            sequence_number: self.sequence,
            source_timestamp_ns: now_ns,
            gid: self.gid,
        };
        *crate::ros2::source::lock(&self.last) = Some(cdr.clone());
        self.publisher
            .put(cdr)
            .attachment(att.to_bytes())
            .wait()
            .map_err(|e| Ros2Error::zenoh(format!("publish on {}", self.topic), e))
    }
}

//! The operator's work for ROS tools: victims (and features) as a `visualization_msgs/MarkerArray`
//! that RViz and Foxglove draw.
//!
//! The array is a full picture every time: it starts with a `DELETEALL` so markers the operator
//! removed disappear, then per victim a red cylinder (namespace `victims`, id = victim number) and a
//! camera-facing label "Victim N" with the note's first line (namespace `victim_labels`), and per
//! feature an orange sphere with its label (`features` / `feature_labels`, id = marker id). The
//! topic is published latched (transient local), so a late RViz still gets it.

use std::sync::{Arc, Mutex};

use zenoh::Wait;
use zenoh_ext::AdvancedPublisherBuilderExt;

use crate::annotations::{Marker, MarkerKind};

use super::Ros2Error;
use super::keys::{
    Attachment, EntityKind, KeyFormat, MARKER_ARRAY, Naming, NodeIdentity, TokenQos,
};
use super::msgs::{self, ColorRgba, Header, Pose, Quaternion, Time, Vector3};

/// Label text: the title, then the first line of the note (at most 60 characters).
fn label(m: &Marker) -> String {
    let first = m.note.lines().next().unwrap_or("").trim();
    if first.is_empty() {
        m.title()
    } else {
        let short: String = first.chars().take(60).collect();
        format!("{}: {short}", m.title())
    }
}

fn marker(header: &Header, ns: &str, id: i32, kind: i32, x: f64, y: f64, z: f64) -> msgs::Marker {
    msgs::Marker {
        header: header.clone(),
        ns: ns.to_string(),
        id,
        kind,
        action: msgs::ACTION_ADD,
        pose: Pose {
            position: Vector3 { x, y, z },
            orientation: Quaternion::IDENTITY,
        },
        ..msgs::Marker::default()
    }
}

/// The MarkerArray for a set of annotations, stamped `stamp_s` in frame `frame_id`.
pub fn marker_array<'a>(
    markers: impl IntoIterator<Item = &'a Marker>,
    frame_id: &str,
    stamp_s: f64,
) -> msgs::MarkerArray {
    let header = Header {
        stamp: Time::from_secs_f64(stamp_s),
        frame_id: frame_id.to_string(),
    };
    let mut out = vec![msgs::Marker {
        header: header.clone(),
        action: msgs::ACTION_DELETEALL,
        ..msgs::Marker::default()
    }];
    for m in markers {
        if !(m.x.is_finite() && m.y.is_finite()) {
            continue;
        }
        let (ns, label_ns, id, color) = match &m.kind {
            MarkerKind::Victim { number } => (
                "victims",
                "victim_labels",
                i32::try_from(*number).unwrap_or(i32::MAX),
                ColorRgba {
                    r: 0.9,
                    g: 0.1,
                    b: 0.1,
                    a: 0.9,
                },
            ),
            MarkerKind::Feature { .. } => (
                "features",
                "feature_labels",
                i32::try_from(m.id.0).unwrap_or(i32::MAX),
                ColorRgba {
                    r: 1.0,
                    g: 0.55,
                    b: 0.0,
                    a: 0.9,
                },
            ),
        };
        let shape = if matches!(m.kind, MarkerKind::Victim { .. }) {
            msgs::MARKER_CYLINDER
        } else {
            msgs::MARKER_SPHERE
        };
        let mut body = marker(&header, ns, id, shape, m.x, m.y, 0.25);
        body.scale = Vector3 {
            x: 0.4,
            y: 0.4,
            z: 0.5,
        };
        body.color = color;
        out.push(body);
        let mut text = marker(
            &header,
            label_ns,
            id,
            msgs::MARKER_TEXT_VIEW_FACING,
            m.x,
            m.y,
            0.8,
        );
        text.scale = Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.3,
        };
        text.color = ColorRgba {
            r: 1.0,
            g: 1.0,
            b: 1.0,
            a: 1.0,
        };
        text.text = label(m);
        out.push(text);
    }
    msgs::MarkerArray { markers: out }
}

/// Publishes the operator's markers as a latched `MarkerArray` on one topic, announced in the ROS
/// graph (rmw_zenoh: `NN` + `MP` tokens; bridge: a bridge-style `MP` token, so the robot's bridge
/// creates the DDS writer) and with rmw_zenoh's attachment on every message.
pub struct MarkerPublisher {
    publisher: zenoh_ext::AdvancedPublisher<'static>,
    topic: String,
    gid: [u8; 16],
    sequence: i64,
    last: Arc<Mutex<Option<Vec<u8>>>>,
    _cache_queryable: Option<zenoh::query::Queryable<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
}

impl MarkerPublisher {
    /// Declares the publisher on a full topic name (e.g. `/rescue_station/victims`).
    pub fn new(
        session: &zenoh::Session,
        naming: &Naming,
        full_topic: &str,
    ) -> Result<Self, Ros2Error> {
        let key = naming.data_key(full_topic, &MARKER_ARRAY, Some(MARKER_ARRAY.type_hash));
        let publisher = session
            .declare_publisher(key.clone())
            .reliability(zenoh::qos::Reliability::Reliable)
            .cache(zenoh_ext::CacheConfig::default().max_samples(1))
            .publisher_detection()
            .wait()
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
                    name: "rescue_station_markers".into(),
                };
                keys_to_declare.push(me.node_token());
                keys_to_declare.push(me.topic_token(
                    1,
                    EntityKind::Publisher,
                    full_topic,
                    &MARKER_ARRAY,
                    TokenQos {
                        reliable: true,
                        transient_local: true,
                        depth: Some(1),
                    },
                ));
            }
            KeyFormat::Bridge => {
                let ke = full_topic.trim_matches('/');
                keys_to_declare.push(format!(
                    "@/{zid}/@ros2_lv/MP/{}/{}/:1:1:0,1",
                    ke.replace('/', "§"),
                    MARKER_ARRAY.ros_name.replace('/', "§")
                ));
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
                    .map_err(|e| Ros2Error::zenoh(format!("declare queryable {cache_key}"), e))?;
                cache_queryable = Some(q);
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

    /// Publishes the current markers (the whole set, see module docs).
    pub fn publish<'a>(
        &mut self,
        markers: impl IntoIterator<Item = &'a Marker>,
        frame_id: &str,
    ) -> Result<(), Ros2Error> {
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
        let arr = marker_array(markers, frame_id, now_ns as f64 * 1e-9);
        let bytes = msgs::encode(&arr)?;
        self.sequence += 1;
        let att = Attachment {
            sequence_number: self.sequence,
            source_timestamp_ns: now_ns,
            gid: self.gid,
        };
        *crate::ros2::source::lock(&self.last) = Some(bytes.clone());
        self.publisher
            .put(bytes)
            .attachment(att.to_bytes())
            .wait()
            .map_err(|e| Ros2Error::zenoh(format!("publish on {}", self.topic), e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::annotations::{Annotations, Edit, FeatureKind};

    #[test]
    fn victims_become_cylinders_with_labels() {
        let mut a = Annotations::new();
        let now = chrono::Utc::now();
        let v = a
            .apply(
                Edit::AddVictim {
                    x: 1.5,
                    y: -2.0,
                    robot_id: None,
                },
                now,
            )
            .unwrap();
        a.apply(
            Edit::SetNote {
                id: v,
                note: "conscious, trapped leg\nsecond line".into(),
            },
            now,
        )
        .unwrap();
        a.apply(
            Edit::AddFeature {
                x: 0.0,
                y: 3.0,
                feature: FeatureKind::Hazard,
                robot_id: None,
            },
            now,
        )
        .unwrap();
        let arr = marker_array(a.markers(), "odom", 12.5);
        assert_eq!(arr.markers.len(), 5);
        assert_eq!(arr.markers[0].action, msgs::ACTION_DELETEALL);
        let body = &arr.markers[1];
        assert_eq!(
            (body.ns.as_str(), body.id, body.kind),
            ("victims", 1, msgs::MARKER_CYLINDER)
        );
        assert_eq!((body.pose.position.x, body.pose.position.y), (1.5, -2.0));
        assert_eq!(body.header.frame_id, "odom");
        assert_eq!(arr.markers[2].text, "Victim 1: conscious, trapped leg");
        assert_eq!(arr.markers[4].text, "Hazard");
        let bytes = msgs::encode(&arr).unwrap();
        assert_eq!(msgs::decode::<msgs::MarkerArray>(&bytes).unwrap(), arr);
    }
}

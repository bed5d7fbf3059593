//! The operator's work for ROS tools: victims (and features) as a `visualization_msgs/MarkerArray`
//! that RViz and Foxglove draw.
//!
//! The array is a full picture every time: it starts with a `DELETEALL` so markers the operator
//! removed disappear, then per victim a red cylinder (namespace `victims`, id = victim number) and a
//! camera-facing label "Victim N" with the note's first line (namespace `victim_labels`), and per
//! feature an orange sphere with its label (`features` / `feature_labels`, id = marker id). The
//! topic is published latched (transient local), so a late RViz still gets it.

use crate::session::annotations::{Marker, MarkerKind};

use super::Ros2Error;
use super::keys::{MARKER_ARRAY, Naming};
use super::msgs::{self, ColorRgba, Header, Pose, Quaternion, Time, Vector3};
use super::publisher::{PublisherQos, RosPublisher};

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
/// graph (see [`RosPublisher`]), so a late RViz still gets the current set.
pub struct MarkerPublisher {
    publisher: RosPublisher,
}

impl MarkerPublisher {
    /// Declares the publisher on a full topic name (e.g. `/rescue_station/victims`).
    pub fn new(
        session: &zenoh::Session,
        naming: &Naming,
        full_topic: &str,
    ) -> Result<Self, Ros2Error> {
        let publisher = RosPublisher::new(
            session,
            naming,
            "rescue_station_markers",
            full_topic,
            &MARKER_ARRAY,
            PublisherQos {
                latched: true,
                depth: 1,
                drop_when_congested: false,
            },
        )?;
        Ok(Self { publisher })
    }

    /// The full topic name.
    pub fn topic(&self) -> &str {
        self.publisher.topic()
    }

    /// Publishes the current markers (the whole set, see module docs).
    pub fn publish<'a>(
        &mut self,
        markers: impl IntoIterator<Item = &'a Marker>,
        frame_id: &str,
    ) -> Result<(), Ros2Error> {
        let now_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let arr = marker_array(markers, frame_id, now_s);
        self.publisher.put(msgs::encode(&arr)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::annotations::{Annotations, Edit, FeatureKind};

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

//! Which robots the station talks to: [`LiveChoice`] (from the command line or the Connect
//! dialog) and [`ConnectRequest`], the Connect dialog's fields with their validation. Plain state:
//! the dialog in `ui::connect_ui` only edits a request and hands it back.

use crate::link::MissionKeys;
use crate::link::zenoh_cfg::Endpoints;
use crate::mapping::mapper::MapperConfig;
use crate::ros2::keys::{KeyFormat, Naming};
use crate::ros2::{Ros2Config, Ros2Robot};
use crate::station::ros2_live::{
    DEFAULT_MARKERS_TOPIC, DEFAULT_ROUTER, Ros2LiveConfig, check_markers_topic,
};

/// Which robots the station talks to.
#[derive(Clone, Debug, Default)]
pub enum LiveChoice {
    /// No live link.
    #[default]
    None,
    /// Start the built-in simulated robot in-process and reach it through the real Zenoh link on
    /// loopback (what `rescue-station` with no arguments does).
    Simulated,
    /// Connect to / listen for real robots on the Rescue Station link.
    Link(Endpoints),
    /// A ROS 2 robot over rmw_zenoh or zenoh-bridge-ros2dds.
    Ros2(Box<Ros2LiveConfig>),
}

/// What kind of robot the Connect dialog reaches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RobotKind {
    /// Rescue Station's own link (`rescue/<id>/…`).
    #[default]
    RescueLink,
    /// ROS 2 with rmw_zenoh (keys `<domain>/<topic>/<type>/<hash>`).
    Ros2,
    /// ROS 2 over DDS behind zenoh-bridge-ros2dds (keys are bare topic names).
    Ros2Bridge,
}

impl RobotKind {
    /// Every kind, in dialog order.
    pub const ALL: [RobotKind; 3] = [
        RobotKind::RescueLink,
        RobotKind::Ros2,
        RobotKind::Ros2Bridge,
    ];

    /// What the dialog calls it.
    pub fn label(self) -> &'static str {
        match self {
            RobotKind::RescueLink => "Rescue Station link",
            RobotKind::Ros2 => "ROS 2 (rmw_zenoh)",
            RobotKind::Ros2Bridge => "ROS 2 via zenoh-bridge-ros2dds",
        }
    }

    /// True for both ROS 2 kinds.
    pub fn is_ros2(self) -> bool {
        matches!(self, RobotKind::Ros2 | RobotKind::Ros2Bridge)
    }
}

/// The Connect dialog's fields, as typed.
#[derive(Clone, Debug, PartialEq)]
pub struct ConnectRequest {
    /// Robot kind.
    pub kind: RobotKind,
    /// Zenoh endpoint, e.g. `tcp/192.168.1.20:7447`.
    pub endpoint: String,
    /// Listen on the endpoint (robots connect to us) instead of connecting to it.
    pub listen: bool,
    /// ROS domain id, as typed.
    pub domain: String,
    /// ROS namespace of the robot (`/robot1`, or empty).
    pub namespace: String,
    /// Publish the operator's markers to ROS tools.
    pub publish_markers: bool,
    /// Topic of the markers.
    pub markers_topic: String,
    /// Teleoperation set-points as `TwistStamped` rather than `Twist`.
    pub cmd_vel_stamped: bool,
    /// The station's mission keys, when it was started with them.
    pub keys: Option<MissionKeys>,
    /// Use [`ConnectRequest::keys`] for a Rescue Station robot (mutual TLS, access control).
    pub use_keys: bool,
}

impl Default for ConnectRequest {
    fn default() -> Self {
        Self {
            kind: RobotKind::RescueLink,
            endpoint: DEFAULT_ROUTER.to_string(),
            listen: false,
            domain: "0".into(),
            namespace: String::new(),
            publish_markers: true,
            markers_topic: DEFAULT_MARKERS_TOPIC.into(),
            cmd_vel_stamped: false,
            keys: None,
            use_keys: false,
        }
    }
}

impl ConnectRequest {
    /// The dialog of a station started with `keys`: they are used by default, and the endpoint
    /// suggested is TLS (the only kind mission keys allow).
    pub fn with_keys(self, keys: Option<MissionKeys>) -> Self {
        let Some(keys) = keys else {
            return self;
        };
        let endpoint = match self.endpoint.split_once('/') {
            Some(("tcp", rest)) => format!("tls/{rest}"),
            _ => self.endpoint,
        };
        Self {
            keys: Some(keys),
            use_keys: true,
            endpoint,
            ..self
        }
    }

    /// What the fields ask for, or what is wrong with them (named for the operator).
    pub fn choice(&self) -> Result<LiveChoice, String> {
        let endpoint = self.endpoint.trim();
        if endpoint.is_empty() {
            return Err("Endpoint: give one, e.g. tcp/192.168.1.20:7447".into());
        }
        endpoint
            .parse::<zenoh::config::EndPoint>()
            .map_err(|e| format!("Endpoint {endpoint:?}: {e} (expected e.g. tcp/HOST:7447)"))?;
        let endpoints = if self.listen {
            Endpoints::listen(endpoint)
        } else {
            Endpoints::connect(endpoint)
        };
        if !self.kind.is_ros2() {
            let keys = self.keys.clone().filter(|_| self.use_keys);
            if keys.is_some() && !endpoint.starts_with("tls/") {
                return Err(format!(
                    "Endpoint {endpoint:?}: mission keys need a tls/HOST:PORT endpoint (or untick \
                     \"Use the mission keys\")"
                ));
            }
            return Ok(LiveChoice::Link(endpoints.with_keys(keys)));
        }
        let domain: u32 = self
            .domain
            .trim()
            .parse()
            .ok()
            .filter(|d| *d <= 232)
            .ok_or_else(|| format!("Domain {:?}: a number from 0 to 232", self.domain.trim()))?;
        let robot = Ros2Config {
            naming: Naming {
                format: if self.kind == RobotKind::Ros2Bridge {
                    KeyFormat::Bridge
                } else {
                    KeyFormat::RmwZenoh
                },
                domain,
            },
            namespace: self.namespace.trim().to_string(),
            mapper: MapperConfig::default(),
            ..Ros2Config::default()
        };
        Ros2Robot::new(robot.clone()).map_err(|e| format!("Namespace: {e}"))?;
        let markers_topic = if self.publish_markers {
            Some(
                check_markers_topic(&self.markers_topic)
                    .map_err(|e| format!("Markers topic: {e}"))?,
            )
        } else {
            None
        };
        Ok(LiveChoice::Ros2(Box::new(Ros2LiveConfig {
            endpoints,
            robot,
            markers_topic,
            cmd_vel_topic: crate::ros2::cmd_vel::DEFAULT_CMD_VEL_TOPIC.into(),
            cmd_vel_stamped: self.cmd_vel_stamped,
        })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_station_with_mission_keys_connects_with_them_over_tls() {
        let keys = MissionKeys::new("/mission", "station-base");
        let r = ConnectRequest::default().with_keys(Some(keys.clone()));
        assert!(r.use_keys);
        assert!(r.endpoint.starts_with("tls/"), "{}", r.endpoint);
        let LiveChoice::Link(e) = r.choice().unwrap() else {
            panic!("expected the link")
        };
        assert_eq!(e.keys.as_ref(), Some(&keys));
        assert_eq!(
            e.security(),
            crate::link::zenoh_cfg::LinkSecurity::MissionKeys
        );
        // Plaintext with keys is refused in the dialog, naming the field.
        let plain = ConnectRequest {
            endpoint: "tcp/10.0.0.2:7447".into(),
            ..r.clone()
        };
        let err = plain.choice().unwrap_err();
        assert!(err.starts_with("Endpoint") && err.contains("tls/"), "{err}");
        // Unticked: a plain link (which the toolbar then shows as UNSECURED LINK).
        let unticked = ConnectRequest {
            use_keys: false,
            ..plain
        };
        let LiveChoice::Link(e) = unticked.choice().unwrap() else {
            panic!("expected the link")
        };
        assert!(e.keys.is_none());
        assert_eq!(
            e.security(),
            crate::link::zenoh_cfg::LinkSecurity::Unsecured
        );
        // Without keys nothing changes.
        assert_eq!(
            ConnectRequest::default().with_keys(None),
            ConnectRequest::default()
        );
    }

    #[test]
    fn the_rescue_link_needs_only_an_endpoint() {
        let r = ConnectRequest {
            endpoint: " tcp/10.0.0.2:7447 ".into(),
            ..ConnectRequest::default()
        };
        let LiveChoice::Link(e) = r.choice().unwrap() else {
            panic!("expected the link")
        };
        assert_eq!(e.connect, ["tcp/10.0.0.2:7447"]);
        let listen = ConnectRequest {
            listen: true,
            ..r.clone()
        };
        let LiveChoice::Link(e) = listen.choice().unwrap() else {
            panic!("expected the link")
        };
        assert_eq!(e.listen, ["tcp/10.0.0.2:7447"]);
        let bad = ConnectRequest {
            endpoint: "10.0.0.2".into(),
            ..r
        };
        assert!(bad.choice().unwrap_err().starts_with("Endpoint"));
    }

    #[test]
    fn ros2_fields_are_checked_and_named() {
        let r = ConnectRequest {
            kind: RobotKind::Ros2Bridge,
            domain: "3".into(),
            namespace: "/robot1".into(),
            ..ConnectRequest::default()
        };
        let LiveChoice::Ros2(c) = r.choice().unwrap() else {
            panic!("expected ROS 2")
        };
        assert_eq!(c.robot.naming.format, KeyFormat::Bridge);
        assert_eq!(c.robot.naming.domain, 3);
        assert_eq!(c.robot.robot_id(), "ros2:/robot1");
        assert_eq!(c.markers_topic.as_deref(), Some(DEFAULT_MARKERS_TOPIC));

        let e = |r: ConnectRequest| r.choice().unwrap_err();
        assert!(
            e(ConnectRequest {
                domain: "x".into(),
                ..r.clone()
            })
            .starts_with("Domain")
        );
        assert!(
            e(ConnectRequest {
                domain: "999".into(),
                ..r.clone()
            })
            .starts_with("Domain")
        );
        assert!(
            e(ConnectRequest {
                namespace: "/bad name".into(),
                ..r.clone()
            })
            .starts_with("Namespace")
        );
        assert!(
            e(ConnectRequest {
                markers_topic: "victims".into(),
                ..r.clone()
            })
            .starts_with("Markers topic")
        );
        let quiet = ConnectRequest {
            publish_markers: false,
            markers_topic: String::new(),
            ..r
        };
        let LiveChoice::Ros2(c) = quiet.choice().unwrap() else {
            panic!("expected ROS 2")
        };
        assert_eq!(c.markers_topic, None);
    }
}

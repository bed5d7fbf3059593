//! Teleoperation set-points for a ROS 2 robot: `geometry_msgs/msg/Twist` (or `TwistStamped`, as
//! Jazzy's diff_drive_controller wants by default) on the robot's `cmd_vel` topic, published
//! reliably but dropped rather than queued when the network is congested (a stale set-point is
//! worthless; the robot's own timeout stops it when set-points stop arriving).

use super::Ros2Error;
use super::keys::{Naming, TWIST, TWIST_STAMPED};
use super::msgs::{self, Header, Time, Twist, TwistStamped, Vector3};
use super::publisher::{PublisherQos, RosPublisher};

/// Default command topic (relative: resolves under the robot's namespace).
pub const DEFAULT_CMD_VEL_TOPIC: &str = "cmd_vel";

/// Publishes velocity set-points on one topic.
pub struct TwistPublisher {
    publisher: RosPublisher,
    stamped: bool,
    frame_id: String,
}

impl TwistPublisher {
    /// Declares the publisher on the full topic name (e.g. `/robot1/cmd_vel`); `stamped` sends
    /// `TwistStamped` with `frame_id` (normally `base_link`).
    pub fn new(
        session: &zenoh::Session,
        naming: &Naming,
        full_topic: &str,
        stamped: bool,
        frame_id: &str,
    ) -> Result<Self, Ros2Error> {
        let ty = if stamped { &TWIST_STAMPED } else { &TWIST };
        let publisher = RosPublisher::new(
            session,
            naming,
            "rescue_station_teleop",
            full_topic,
            ty,
            PublisherQos {
                latched: false,
                depth: 10,
                drop_when_congested: true,
            },
        )?;
        Ok(Self {
            publisher,
            stamped,
            frame_id: frame_id.to_string(),
        })
    }

    /// The full topic name.
    pub fn topic(&self) -> &str {
        self.publisher.topic()
    }

    /// Publishes one set-point: `linear` m/s forward, `angular` rad/s counter-clockwise.
    pub fn publish(&mut self, linear: f64, angular: f64) -> Result<(), Ros2Error> {
        let bytes = encode(linear, angular, self.stamped, &self.frame_id, now_s())?;
        self.publisher.put(bytes)
    }
}

fn now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The CDR bytes of one set-point.
pub fn encode(
    linear: f64,
    angular: f64,
    stamped: bool,
    frame_id: &str,
    stamp_s: f64,
) -> Result<Vec<u8>, msgs::CdrError> {
    let twist = Twist {
        linear: Vector3 {
            x: linear,
            ..Vector3::default()
        },
        angular: Vector3 {
            z: angular,
            ..Vector3::default()
        },
    };
    if stamped {
        msgs::encode(&TwistStamped {
            header: Header {
                stamp: Time::from_secs_f64(stamp_s),
                frame_id: frame_id.to_string(),
            },
            twist,
        })
    } else {
        msgs::encode(&twist)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_twist_is_six_doubles_after_the_header() {
        let b = encode(0.3, -0.5, false, "", 0.0).unwrap();
        // 4-byte encapsulation header (CDR little endian), then 6 × f64.
        assert_eq!(b.len(), 4 + 48);
        assert_eq!(&b[..2], &[0, 1]);
        assert_eq!(f64::from_le_bytes(b[4..12].try_into().unwrap()), 0.3);
        assert_eq!(f64::from_le_bytes(b[44..52].try_into().unwrap()), -0.5);
        let t: Twist = msgs::decode(&b).unwrap();
        assert_eq!((t.linear.x, t.angular.z), (0.3, -0.5));
        let s: TwistStamped =
            msgs::decode(&encode(0.1, 0.2, true, "base_link", 12.5).unwrap()).unwrap();
        assert_eq!(s.header.frame_id, "base_link");
        assert_eq!(s.header.stamp.as_secs_f64(), 12.5);
        assert_eq!((s.twist.linear.x, s.twist.angular.z), (0.1, 0.2));
    }
}

//! ROS 2 robots without ROS: the station talks to a robot running rmw_zenoh (or a DDS robot behind
//! zenoh-bridge-ros2dds) over its own Zenoh session.
//!
//! - [`msgs`]: our serde structs of the ROS messages, CDR with the encapsulation header;
//! - [`keys`]: key expressions of both formats, liveliness tokens, attachments, type hashes;
//! - [`tf`]: the transform tree that places a scan (`odom ← base_link ← laser`);
//! - [`convert`]: LaserScan → mapper scan, OccupancyGrid(+Update) → map layer, Path → trajectory;
//! - [`state`]: one robot as plain state (presence, per-topic health, fallback map, robot map);
//! - [`source`]: the Zenoh subscriptions feeding that state;
//! - [`publisher`]: a publisher as ROS tools expect one (keys, graph tokens, attachment, latching);
//! - [`markers`]: the operator's victims as a `MarkerArray` for RViz / Foxglove;
//! - [`cmd_vel`]: teleoperation set-points as `geometry_msgs/Twist` (or `TwistStamped`);
//! - [`record`]: MCAP recording with `ros2msg` schemas;
//!
//! Formats and the occupancy → belief mapping: docs/ROS2.md. One robot in the station window is
//! [`crate::station::ros2_live`].
//!
//! May use: `mapping`, `session`, `link` (Zenoh session config).

pub mod cmd_vel;
pub mod convert;
pub mod keys;
pub mod markers;
pub mod msgs;
pub mod publisher;
pub mod record;
pub mod source;
pub mod state;
pub mod tf;

use zenoh::Wait;

pub use keys::KeyFormat;
pub use source::{RawRos2, Ros2Source};
pub use state::{Role, Ros2Config, Ros2Robot, TopicNames};

/// Errors of the ROS 2 layer.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// Zenoh refused something.
    #[error("zenoh: cannot {what}: {error}")]
    Zenoh {
        /// What we tried.
        what: String,
        /// Zenoh's message.
        error: String,
    },
    /// Bad session settings.
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// A message could not be encoded.
    #[error(transparent)]
    Cdr(#[from] msgs::CdrError),
    /// A name or setting.
    #[error(transparent)]
    State(#[from] state::StateError),
    /// The worker thread could not start.
    #[error("cannot start the ROS 2 worker thread: {0}")]
    Thread(std::io::Error),
}

impl Ros2Error {
    pub(crate) fn zenoh(what: impl Into<String>, error: impl std::fmt::Display) -> Self {
        Self::Zenoh {
            what: what.into(),
            error: error.to_string(),
        }
    }
}

/// Where the session connects / listens: the link's endpoints (`--connect`, `--listen`,
/// `--zenoh-config`).
pub type SessionEndpoints = crate::link::Endpoints;

/// Opens the session the link would open for these endpoints (explicit endpoints, multicast
/// scouting off unless a config file turns it on), with timestamping on: zenoh-ext's cache needs it
/// for the latched marker topic, as rmw_zenoh enables it.
pub fn open_session(endpoints: &SessionEndpoints) -> Result<zenoh::Session, Ros2Error> {
    let mut config = crate::link::zenoh_cfg::zenoh_config(endpoints)
        .map_err(|e| Ros2Error::Config(e.to_string()))?;
    config
        .insert_json5(
            "timestamping/enabled",
            "{ router: true, peer: true, client: true }",
        )
        .map_err(|e| Ros2Error::Config(format!("timestamping: {e}")))?;
    zenoh::open(config)
        .wait()
        .map_err(|e| Ros2Error::zenoh("open the session", e))
}

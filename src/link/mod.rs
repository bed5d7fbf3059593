//! The robot link over Zenoh: vocabulary ([`protocol`]), the station side ([`StationLink`] running
//! the plain state machine in [`station`]), the robot side ([`RobotLink`]) and session config
//! ([`zenoh_cfg`]). Wire format and rules: docs/PROTOCOL.md.
//!
//! Threads: Zenoh runs its own tokio runtime; our callbacks only copy payloads into a bounded
//! channel. One station worker thread decodes, applies and issues queries, holding the
//! `Mutex<StationState>` only while applying; a GUI locks the same mutex to read. A rebuild thread
//! redraws `graph` fallback layers from their optimised poses off that lock; the worker installs
//! each redraw.

pub mod clock;
pub mod command;
pub mod fallback;
pub mod health;
pub mod keys;
pub mod protocol;
mod robot;
pub mod secure;
pub mod station;
mod station_link;
pub mod zenoh_cfg;

pub use command::{CommandInbox, CommandStats, NativeCommandSink, ReceivedCommand};
pub use health::{HealthSummary, LinkHealth, StreamHealth};
pub use protocol::{MapUpdate, RobotInfo, SensorInfo, Stream};
pub use robot::{RobotLink, RobotLinkStats};
pub use secure::MissionKeys;
pub use station::{
    EventKind, FallbackPolicy, Layer, LayerId, LayerKind, RobotState, StationConfig, StationEvent,
    StationState,
};
pub use station_link::{LinkConfig, RawKind, RawMessage, StationLink};
pub use zenoh_cfg::Endpoints;

/// Errors of the link layer.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The Zenoh configuration (endpoints, config file) is unusable.
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// Opening the session or declaring an entity failed.
    #[error("zenoh: cannot {what}: {error}")]
    Zenoh {
        /// What we tried.
        what: String,
        /// Zenoh's message.
        error: String,
    },
    /// A message could not be encoded.
    #[error(transparent)]
    Protocol(#[from] protocol::ProtocolError),
    /// A thread could not be started.
    #[error("cannot start the link thread: {0}")]
    Thread(std::io::Error),
    /// The mission keys (`--keys DIR --identity NAME`) cannot be used.
    #[error(transparent)]
    Keys(#[from] keys::KeysError),
}

impl LinkError {
    fn zenoh(what: impl Into<String>, error: impl std::fmt::Display) -> Self {
        LinkError::Zenoh {
            what: what.into(),
            error: error.to_string(),
        }
    }
}

/// Seconds since the Unix epoch (robot timestamps on the wire).
pub fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

//! Teleoperation on the native link: `rescue/<id>/cmd_vel` (docs/PROTOCOL.md).
//!
//! Station side: [`NativeCommandSink`] publishes [`CmdVelMsg`]s on the station's Zenoh session
//! (one publisher per robot, declared on first use). Robot side: [`CommandInbox`] is what
//! [`super::RobotLink`]'s `cmd_vel` subscriber fills — the latest valid command with its arrival
//! time, and counters. The robot applies the dead-man rule on the arrival time, so neither clock
//! skew nor a dead link can keep it moving.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority, Reliability};
use zenoh::sample::Locality;

use super::LinkError;
use super::protocol::{self, CmdVelMsg, Stream};
use crate::mapping::geometry::Twist;

/// A sink refused a command.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct SinkError(pub String);

impl SinkError {
    /// An error with this message.
    pub fn new(what: impl Into<String>) -> Self {
        SinkError(what.into())
    }
}

/// Where set-points go: the native link ([`NativeCommandSink`], `rescue/<id>/cmd_vel`), a ROS 2
/// `geometry_msgs/Twist` publisher, a test recorder (the station's teleoperation drives any of them).
///
/// Called on the GUI thread, at most a few times per tick (the rate, plus zeros on release,
/// STOP, or a change of robot), so it must not block: publish with a drop-on-congestion QoS.
/// `twist` is already within the station's limits (linear m/s forward, angular rad/s CCW, robot
/// frame); a zero means stop. An error is logged and shown; the next tick tries again.
pub trait CommandSink: Send {
    /// Sends one set-point to the robot `robot_id`.
    fn send(&mut self, robot_id: &str, twist: Twist) -> Result<(), SinkError>;
}

/// One command as the robot received it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReceivedCommand {
    /// The message (validated).
    pub msg: CmdVelMsg,
    /// When it arrived (robot's monotonic clock).
    pub received: Instant,
}

impl ReceivedCommand {
    /// The set-point.
    pub fn twist(&self) -> Twist {
        Twist {
            linear: self.msg.linear,
            angular: self.msg.angular,
        }
    }
}

/// Counters of the `cmd_vel` stream on the robot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CommandStats {
    /// Valid commands received.
    pub received: u64,
    /// Payloads refused (undecodable, wrong version, non-finite or absurd values).
    pub malformed: u64,
    /// Why the last refused payload was refused.
    pub last_error: Option<String>,
}

/// How many arrival times [`CommandInbox::arrivals`] keeps.
const ARRIVALS_KEPT: usize = 512;

#[derive(Debug, Default)]
struct Inbox {
    latest: Option<ReceivedCommand>,
    stats: CommandStats,
    arrivals: VecDeque<Instant>,
}

/// The robot's view of its `cmd_vel` stream: cheap to clone, shared with the subscriber callback.
#[derive(Clone, Debug, Default)]
pub struct CommandInbox {
    inner: Arc<Mutex<Inbox>>,
}

impl CommandInbox {
    fn lock(&self) -> MutexGuard<'_, Inbox> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Decodes one payload that arrived at `at`: a valid one becomes the latest command, anything
    /// else is counted (and logged once) and changes nothing.
    pub fn on_payload(&self, payload: &[u8], at: Instant) {
        let decoded = protocol::decode::<CmdVelMsg>(Stream::CmdVel, payload);
        let mut inbox = self.lock();
        match decoded {
            Ok(msg) => {
                inbox.latest = Some(ReceivedCommand { msg, received: at });
                inbox.stats.received += 1;
                inbox.arrivals.push_back(at);
                if inbox.arrivals.len() > ARRIVALS_KEPT {
                    inbox.arrivals.pop_front();
                }
            }
            Err(e) => {
                if inbox.stats.malformed == 0 {
                    tracing::warn!("cmd_vel: refused a payload ({e}); further ones are counted");
                }
                inbox.stats.malformed += 1;
                inbox.stats.last_error = Some(e.to_string());
            }
        }
    }

    /// The latest valid command, if any arrived.
    pub fn latest(&self) -> Option<ReceivedCommand> {
        self.lock().latest
    }

    /// Counters.
    pub fn stats(&self) -> CommandStats {
        self.lock().stats.clone()
    }

    /// Arrival times of the last few hundred valid commands, oldest first.
    pub fn arrivals(&self) -> Vec<Instant> {
        self.lock().arrivals.iter().copied().collect()
    }

    /// Commands per second over the arrivals within `window` before the latest one (`None` with
    /// fewer than two).
    pub fn rate_hz(&self, window: Duration) -> Option<f64> {
        let inbox = self.lock();
        let last = *inbox.arrivals.back()?;
        let recent: Vec<Instant> = inbox
            .arrivals
            .iter()
            .copied()
            .filter(|t| last.saturating_duration_since(*t) <= window)
            .collect();
        let first = *recent.first()?;
        let span = last.saturating_duration_since(first).as_secs_f64();
        (recent.len() >= 2 && span > 0.0).then(|| (recent.len() - 1) as f64 / span)
    }
}

/// Publishes set-points on `rescue/<id>/cmd_vel` through an existing station session.
///
/// QoS: reliable (a release's zero must arrive), **dropped rather than blocking** under congestion
/// (the GUI thread publishes; the next set-point follows within 100 ms anyway), express, priority
/// interactive-high. Only remote subscribers get them: the station's own `rescue/*/**` subscriber
/// does not hear its own commands.
pub struct NativeCommandSink {
    session: zenoh::Session,
    publishers: HashMap<String, zenoh::pubsub::Publisher<'static>>,
    seq: u64,
}

impl std::fmt::Debug for NativeCommandSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NativeCommandSink")
            .field("robots", &self.publishers.keys().collect::<Vec<_>>())
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl NativeCommandSink {
    /// A sink on `session` (e.g. [`super::StationLink::session`], cloned).
    pub fn new(session: zenoh::Session) -> Self {
        Self {
            session,
            publishers: HashMap::new(),
            seq: 0,
        }
    }

    /// Commands sent so far.
    pub fn sent(&self) -> u64 {
        self.seq
    }

    /// Publishes one set-point to `robot_id`.
    pub fn publish(&mut self, robot_id: &str, twist: Twist) -> Result<(), LinkError> {
        protocol::validate_robot_id(robot_id)?;
        let msg = CmdVelMsg {
            seq: self.seq,
            timestamp: super::unix_now(),
            linear: twist.linear,
            angular: twist.angular,
        };
        // Refuse to send what a robot would refuse: the caller learns of the bug here.
        protocol::WireMessage::validate(&msg)?;
        let bytes = protocol::encode(&msg)?;
        if !self.publishers.contains_key(robot_id) {
            let key = protocol::key(robot_id, Stream::CmdVel);
            let publisher = self
                .session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Drop)
                .reliability(Reliability::Reliable)
                .priority(Priority::InteractiveHigh)
                .express(true)
                .allowed_destination(Locality::Remote)
                .wait()
                .map_err(|e| LinkError::zenoh(format!("declare publisher {key}"), e))?;
            self.publishers.insert(robot_id.to_string(), publisher);
        }
        let Some(publisher) = self.publishers.get(robot_id) else {
            return Err(LinkError::Config(format!("no publisher for {robot_id}")));
        };
        publisher
            .put(bytes)
            .wait()
            .map_err(|e| LinkError::zenoh("publish cmd_vel", e))?;
        self.seq += 1;
        Ok(())
    }
}

impl CommandSink for NativeCommandSink {
    fn send(&mut self, robot_id: &str, twist: Twist) -> Result<(), SinkError> {
        self.publish(robot_id, twist)
            .map_err(|e| SinkError::new(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_inbox_keeps_the_latest_valid_command_and_counts_the_rest() {
        let inbox = CommandInbox::default();
        let t0 = Instant::now();
        let good = CmdVelMsg {
            seq: 1,
            timestamp: 0.0,
            linear: 0.3,
            angular: 0.0,
        };
        inbox.on_payload(&protocol::encode(&good).unwrap(), t0);
        inbox.on_payload(&[], t0);
        inbox.on_payload(&[9, 1, 2], t0);
        let nan = CmdVelMsg {
            linear: f64::NAN,
            ..good
        };
        inbox.on_payload(&protocol::encode(&nan).unwrap(), t0);
        assert_eq!(inbox.latest().unwrap().msg, good);
        let s = inbox.stats();
        assert_eq!((s.received, s.malformed), (1, 3));
        for k in 1..=10 {
            inbox.on_payload(
                &protocol::encode(&good).unwrap(),
                t0 + Duration::from_millis(100 * k),
            );
        }
        let rate = inbox.rate_hz(Duration::from_secs(5)).unwrap();
        assert!((rate - 10.0).abs() < 1e-6, "{rate}");
    }
}

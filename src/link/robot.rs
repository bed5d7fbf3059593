//! The robot side of the link: publishes info, map deltas, pose, scans and odometry, answers the
//! `map/snapshot`, `path` and `info` queries, holds the robot's liveliness token, and receives
//! teleoperation set-points on `cmd_vel` ([`super::command::CommandInbox`]).
//!
//! The publisher keeps a mirror of what it has published (the grid as of the last delta and the
//! path). Snapshots are served from that mirror, so a snapshot's version always belongs to the
//! delta chain the station sees.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority, Reliability};

use super::LinkError;
use super::protocol::{
    self, CameraMsg, MapUpdate, OdomMsg, PoseMsg, RobotInfo, ScanMsg, Stream, key,
};
use super::zenoh_cfg::{Endpoints, link_config};
use crate::mapping::geometry::Pose2;
use crate::mapping::grid::BeliefGrid;
use crate::mapping::scan::{LaserScan, OdometryReading};
use crate::mapping::trajectory::Trajectory;

/// What the queryables serve.
struct Shared {
    mirror: BeliefGrid,
    max_belief: i16,
    path: Trajectory,
    info_bytes: Vec<u8>,
    epoch: u64,
}

/// Bytes and messages published, per stream (for the delta-vs-snapshot figures).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RobotLinkStats {
    /// Deltas published.
    pub deltas: u64,
    /// Bytes of deltas published.
    pub delta_bytes: u64,
    /// Scans published.
    pub scans: u64,
    /// Bytes of scans published.
    pub scan_bytes: u64,
    /// Poses published.
    pub poses: u64,
    /// Odometry messages published.
    pub odoms: u64,
    /// Snapshot queries answered.
    pub snapshot_replies: u64,
    /// Bytes of the last snapshot served.
    pub last_snapshot_bytes: u64,
    /// Camera frames published.
    pub camera_frames: u64,
    /// Bytes of camera frames published.
    pub camera_bytes: u64,
}

/// The robot's Zenoh session and everything it declares.
pub struct RobotLink {
    robot_id: String,
    epoch: u64,
    session: zenoh::Session,
    delta_pub: zenoh::pubsub::Publisher<'static>,
    pose_pub: zenoh::pubsub::Publisher<'static>,
    scan_pub: zenoh::pubsub::Publisher<'static>,
    odom_pub: zenoh::pubsub::Publisher<'static>,
    camera_pub: zenoh::pubsub::Publisher<'static>,
    shared: Arc<Mutex<Shared>>,
    stats: RobotLinkStats,
    snapshot_replies: Arc<AtomicU64>,
    last_snapshot_bytes: Arc<AtomicU64>,
    commands: super::command::CommandInbox,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    _cmd_sub: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl std::fmt::Debug for RobotLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RobotLink")
            .field("robot_id", &self.robot_id)
            .field("epoch", &self.epoch)
            .finish_non_exhaustive()
    }
}

fn lock(shared: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    // A panic while holding this lock cannot leave the mirror half-written (apply_delta validates
    // first), so a poisoned lock is still usable.
    shared
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl RobotLink {
    /// Opens a session for a robot starting with an empty map.
    pub fn open(
        endpoints: &Endpoints,
        info: RobotInfo,
        resolution: f64,
        max_belief: i16,
    ) -> Result<Self, LinkError> {
        let grid = BeliefGrid::new(resolution).map_err(|e| LinkError::Config(e.to_string()))?;
        Self::open_with(endpoints, info, &grid, max_belief, &Trajectory::new())
    }

    /// Opens a session for a robot that already holds `grid` and `path` in `info.epoch` (a restart of
    /// the link with the same epoch: versions continue, the station resyncs from the snapshot).
    pub fn open_with(
        endpoints: &Endpoints,
        info: RobotInfo,
        grid: &BeliefGrid,
        max_belief: i16,
        path: &Trajectory,
    ) -> Result<Self, LinkError> {
        protocol::validate_robot_id(&info.robot_id)?;
        let id = info.robot_id.clone();
        let epoch = info.epoch;
        let info_bytes = protocol::encode(&info)?;
        let (config, _mission) = link_config(endpoints)?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| LinkError::zenoh("open the session", e))?;
        let declare = |stream: Stream,
                       cc: CongestionControl,
                       rel: Reliability,
                       prio: Priority,
                       express: bool| {
            session
                .declare_publisher(key(&id, stream))
                .congestion_control(cc)
                .reliability(rel)
                .priority(prio)
                .express(express)
                .wait()
                .map_err(|e| LinkError::zenoh(format!("declare publisher {}", key(&id, stream)), e))
        };
        // Deltas must arrive: reliable, and block rather than drop when the queue is full.
        let delta_pub = declare(
            Stream::MapDelta,
            CongestionControl::Block,
            Reliability::Reliable,
            Priority::DataHigh,
            false,
        )?;
        // Poses build the station's path: reliable and not dropped either (3 Hz, 40 bytes).
        let pose_pub = declare(
            Stream::Pose,
            CongestionControl::Block,
            Reliability::Reliable,
            Priority::Data,
            false,
        )?;
        // Scans and odometry are latest-value: best effort, dropped under congestion. Zenoh keeps
        // only two batches per priority and drops after 1 ms of waiting, so the frequent odometry
        // gets its own (lower) priority and is batched, leaving the scans' queue free; scans are
        // express for the fallback mapper's latency.
        let scan_pub = declare(
            Stream::Scan,
            CongestionControl::Drop,
            Reliability::BestEffort,
            Priority::Data,
            true,
        )?;
        let odom_pub = declare(
            Stream::Odom,
            CongestionControl::Drop,
            Reliability::BestEffort,
            Priority::DataLow,
            false,
        )?;
        // Camera frames are the largest messages and the least urgent for mapping: lowest priority,
        // dropped under congestion, so they never hold up scans, poses or deltas.
        let camera_pub = declare(
            Stream::Camera,
            CongestionControl::Drop,
            Reliability::BestEffort,
            Priority::Background,
            false,
        )?;
        let info_pub = declare(
            Stream::Info,
            CongestionControl::Block,
            Reliability::Reliable,
            Priority::Data,
            false,
        )?;

        let mut mirror =
            BeliefGrid::new(grid.resolution()).map_err(|e| LinkError::Config(e.to_string()))?;
        mirror
            .apply_delta(&grid.snapshot())
            .map_err(|e| LinkError::Config(e.to_string()))?;
        let shared = Arc::new(Mutex::new(Shared {
            mirror,
            max_belief,
            path: path.clone(),
            info_bytes: info_bytes.clone(),
            epoch,
        }));
        let snapshot_replies = Arc::new(AtomicU64::new(0));
        let last_snapshot_bytes = Arc::new(AtomicU64::new(0));

        let mut queryables = Vec::new();
        for stream in [Stream::MapSnapshot, Stream::Path, Stream::Info] {
            let k = key(&id, stream);
            let sh = shared.clone();
            let (replies, bytes_gauge) = (snapshot_replies.clone(), last_snapshot_bytes.clone());
            let reply_key = k.clone();
            let q = session
                .declare_queryable(k.clone())
                .callback(move |query| {
                    let payload = {
                        let s = lock(&sh);
                        match stream {
                            Stream::MapSnapshot => protocol::encode(&MapUpdate::from_delta(
                                s.epoch,
                                s.max_belief,
                                &s.mirror.snapshot(),
                            )),
                            Stream::Path => protocol::encode(&protocol::path_msg(s.epoch, &s.path)),
                            _ => Ok(s.info_bytes.clone()),
                        }
                    };
                    match payload {
                        Ok(bytes) => {
                            if stream == Stream::MapSnapshot {
                                replies.fetch_add(1, Ordering::Relaxed);
                                bytes_gauge.store(bytes.len() as u64, Ordering::Relaxed);
                            }
                            if let Err(e) = query.reply(reply_key.clone(), bytes).wait() {
                                tracing::warn!("cannot answer the query on {reply_key}: {e}");
                            }
                        }
                        Err(e) => tracing::error!("cannot encode the reply on {reply_key}: {e}"),
                    }
                })
                .wait()
                .map_err(|e| LinkError::zenoh(format!("declare queryable {k}"), e))?;
            queryables.push(q);
        }
        // Teleoperation: the callback only decodes and stores the latest command with its arrival
        // time; whoever drives the robot applies limits and the dead-man rule.
        let commands = super::command::CommandInbox::default();
        let cmd_key = key(&id, Stream::CmdVel);
        let inbox = commands.clone();
        let cmd_sub = session
            .declare_subscriber(cmd_key.clone())
            .callback(move |sample| {
                inbox.on_payload(&sample.payload().to_bytes(), std::time::Instant::now());
            })
            .wait()
            .map_err(|e| LinkError::zenoh(format!("subscribe to {cmd_key}"), e))?;
        let token = session
            .liveliness()
            .declare_token(key(&id, Stream::Alive))
            .wait()
            .map_err(|e| LinkError::zenoh("declare the liveliness token", e))?;
        info_pub
            .put(info_bytes)
            .wait()
            .map_err(|e| LinkError::zenoh("publish info", e))?;
        Ok(Self {
            robot_id: id,
            epoch,
            session,
            delta_pub,
            pose_pub,
            scan_pub,
            odom_pub,
            camera_pub,
            shared,
            stats: RobotLinkStats::default(),
            snapshot_replies,
            last_snapshot_bytes,
            commands,
            _queryables: queryables,
            _cmd_sub: cmd_sub,
            _token: token,
        })
    }

    /// The robot id.
    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    /// The `cmd_vel` commands received (latest, arrival time, counters).
    pub fn commands(&self) -> &super::command::CommandInbox {
        &self.commands
    }

    /// The epoch.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// The version of the last published delta.
    pub fn published_version(&self) -> u64 {
        lock(&self.shared).mirror.version()
    }

    /// The endpoints this session listens on (the real port when listening on port 0).
    pub fn locators(&self) -> Vec<String> {
        self.session
            .info()
            .locators()
            .wait()
            .iter()
            .map(ToString::to_string)
            .collect()
    }

    /// Publishes the tiles of `grid` changed since the last published version. Returns the delta's
    /// size in bytes, or `None` when nothing changed.
    pub fn publish_map(&mut self, grid: &BeliefGrid) -> Result<Option<usize>, LinkError> {
        let bytes = {
            let mut s = lock(&self.shared);
            let have = s.mirror.version();
            if grid.version() == have {
                return Ok(None);
            }
            if grid.version() < have {
                return Err(LinkError::Config(format!(
                    "grid version went back from {have} to {} within epoch {}; a fresh map needs a new epoch",
                    grid.version(),
                    self.epoch
                )));
            }
            let delta = grid.changes_since(have);
            // Patches against what the station holds at `have`: only the changed cells travel.
            let update = MapUpdate::from_delta_against(self.epoch, s.max_belief, &delta, &s.mirror);
            s.mirror
                .apply_delta(&delta)
                .map_err(|e| LinkError::Config(e.to_string()))?;
            protocol::encode(&update)?
        };
        let n = bytes.len();
        self.delta_pub
            .put(bytes)
            .wait()
            .map_err(|e| LinkError::zenoh("publish map/delta", e))?;
        self.stats.deltas += 1;
        self.stats.delta_bytes += n as u64;
        Ok(Some(n))
    }

    /// Publishes the sensor pose and appends it to the path served to late joiners.
    pub fn publish_pose(
        &mut self,
        timestamp: f64,
        sensor_pose_in_map: Pose2,
    ) -> Result<(), LinkError> {
        let msg = PoseMsg {
            epoch: self.epoch,
            timestamp,
            sensor_pose_in_map,
        };
        let bytes = protocol::encode(&msg)?;
        lock(&self.shared).path.push(timestamp, sensor_pose_in_map);
        self.pose_pub
            .put(bytes)
            .wait()
            .map_err(|e| LinkError::zenoh("publish pose", e))?;
        self.stats.poses += 1;
        Ok(())
    }

    /// Publishes a scan (numbered `seq` within the epoch). Returns its size in bytes.
    pub fn publish_scan(&mut self, seq: u64, scan: &LaserScan) -> Result<usize, LinkError> {
        let bytes = protocol::encode(&ScanMsg::from_scan(self.epoch, seq, scan))?;
        let n = bytes.len();
        self.scan_pub
            .put(bytes)
            .wait()
            .map_err(|e| LinkError::zenoh("publish scan", e))?;
        self.stats.scans += 1;
        self.stats.scan_bytes += n as u64;
        Ok(n)
    }

    /// Publishes an odometry reading.
    pub fn publish_odom(&mut self, reading: &OdometryReading) -> Result<(), LinkError> {
        let bytes = protocol::encode(&OdomMsg {
            epoch: self.epoch,
            reading: *reading,
        })?;
        self.odom_pub
            .put(bytes)
            .wait()
            .map_err(|e| LinkError::zenoh("publish odom", e))?;
        self.stats.odoms += 1;
        Ok(())
    }

    /// Publishes a camera frame (its `epoch` is set to the link's). Returns its size in bytes.
    pub fn publish_camera(&mut self, frame: &CameraMsg) -> Result<usize, LinkError> {
        let bytes = if frame.epoch == self.epoch {
            protocol::encode(frame)?
        } else {
            protocol::encode(&CameraMsg {
                epoch: self.epoch,
                ..frame.clone()
            })?
        };
        let n = bytes.len();
        if n > Stream::Camera.max_frame_bytes() {
            return Err(LinkError::Protocol(protocol::ProtocolError::TooLarge {
                len: n,
                max: Stream::Camera.max_frame_bytes(),
            }));
        }
        self.camera_pub
            .put(bytes)
            .wait()
            .map_err(|e| LinkError::zenoh("publish camera", e))?;
        self.stats.camera_frames += 1;
        self.stats.camera_bytes += n as u64;
        Ok(n)
    }

    /// True when some subscriber (a station, a recorder) listens to this robot's scans.
    pub fn has_subscribers(&self) -> bool {
        self.scan_pub
            .matching_status()
            .wait()
            .is_ok_and(|m| m.matching())
    }

    /// Publishing counters so far.
    pub fn stats(&self) -> RobotLinkStats {
        RobotLinkStats {
            snapshot_replies: self.snapshot_replies.load(Ordering::Relaxed),
            last_snapshot_bytes: self.last_snapshot_bytes.load(Ordering::Relaxed),
            ..self.stats.clone()
        }
    }

    /// Size in bytes a snapshot of the published map has right now.
    pub fn snapshot_bytes(&self) -> usize {
        let s = lock(&self.shared);
        protocol::encode(&MapUpdate::from_delta(
            s.epoch,
            s.max_belief,
            &s.mirror.snapshot(),
        ))
        .map_or(0, |b| b.len())
    }
}

impl Drop for RobotLink {
    fn drop(&mut self) {
        // Close explicitly so the liveliness token disappears at once for every station.
        if let Err(e) = self.session.close().wait() {
            tracing::debug!("closing the robot session: {e}");
        }
    }
}

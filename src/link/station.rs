//! Station-side state of every robot, and the rules that keep it in step with the link.
//!
//! Plain Rust, no Zenoh: the link feeds decoded-or-not payloads in ([`StationState::on_sample`],
//! [`StationState::on_reply`], [`StationState::on_presence`], [`StationState::tick`]) and executes
//! the [`Action`]s it gets back (snapshot, path and info queries). That keeps the resync logic
//! testable without a network and independent of transport caches.
//!
//! # Map sync
//! A robot's onboard map is mirrored per epoch. A delta applies only if it belongs to the mirrored
//! epoch and its `base_version` is exactly the mirror's version (a robot sends one delta per mapper
//! batch, so that is version + 1). Anything else starts a resync: a gap, a delta of an unknown epoch
//! (robot restarted), a late join or a reconnect each query `map/snapshot`; deltas arriving while
//! the query is out are buffered and replayed on top of the snapshot. Deltas the mirror already
//! covers are stale and ignored. A robot that restarts its map without taking a new epoch breaks
//! the protocol, but is still caught: by a whole map from an empty grid (base 0) newer than the
//! mirror, by a snapshot below the mirror's version, or by several stale deltas in a row (which
//! trigger a resync).
//!
//! # Nothing is lost
//! A new epoch opens new layers; the previous epoch's layers stay, read-only. A snapshot whose
//! version is below the mirror's in the same epoch (map reset without a new epoch) archives the old
//! mirror as its own layer before starting the new one. Operator annotations are not part of this
//! state at all, so no link event can touch them.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::health::LinkHealth;
use super::protocol::{
    self, CameraMsg, MapUpdate, OdomMsg, PathMsg, PoseMsg, ProtocolError, RobotInfo, ScanMsg,
    Stream,
};
use crate::mapping::camera::CameraFrame;
use crate::mapping::grid::BeliefGrid;
use crate::mapping::mapper::{Mapper, MapperConfig};
use crate::mapping::scan::LaserScan;
use crate::mapping::scanmatch::{CorrectedMapper, PoseCorrection, ScanMatchConfig};
use crate::mapping::trajectory::Trajectory;
use crate::session::{EncodedGrid, LayerSource, MapLayer, RobotRecord};

/// When the station runs its fallback mapper on a robot's scans.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FallbackPolicy {
    /// Only for robots without an onboard mapper (their info says so, or they never send a map).
    #[default]
    Auto,
    /// For every robot, next to its onboard map.
    Always,
    /// Never.
    Never,
}

/// The station's numbers.
#[derive(Clone, Debug)]
pub struct StationConfig {
    /// When to run the fallback mapper.
    pub fallback: FallbackPolicy,
    /// The fallback mapper's numbers.
    pub fallback_mapper: MapperConfig,
    /// How the fallback mapper places scans: at the robot's pose (the seed's mapper), or corrected
    /// by scan matching (default matcher settings, docs/scan-matching.md).
    pub pose_correction: PoseCorrection,
    /// A snapshot query without an answer is repeated after this long.
    pub snapshot_retry: Duration,
    /// Scans kept while it is not known yet whether a robot maps onboard (Auto policy); once full,
    /// the robot is taken as scans-only.
    pub pending_scan_limit: usize,
    /// Deltas buffered while a snapshot query is out.
    pub resync_buffer_limit: usize,
    /// Consecutive stale deltas that make the station suspect a map reset and resync.
    pub stale_resync_threshold: u32,
}

impl Default for StationConfig {
    fn default() -> Self {
        Self {
            fallback: FallbackPolicy::Auto,
            fallback_mapper: MapperConfig::default(),
            pose_correction: PoseCorrection::None,
            snapshot_retry: Duration::from_secs(2),
            pending_scan_limit: 64,
            resync_buffer_limit: 256,
            stale_resync_threshold: 3,
        }
    }
}

/// Camera frames are decoded at most this often per robot (about 11 Hz); the others are counted
/// and skipped undecoded: a person watching cannot tell, and a fast camera cannot load the station.
pub const CAMERA_DECODE_PERIOD: Duration = Duration::from_millis(90);

/// A camera image decoded: width, height and RGBA pixels, or why it did not decode.
pub type CameraPixels = Result<(u32, u32, Vec<u8>), String>;

/// A `camera` sample, decoded: the message, and its picture when it was due for decoding
/// (`None`: skipped by [`CAMERA_DECODE_PERIOD`]). The link's worker decodes it before taking the
/// state's lock, so the GUI never waits for a JPEG decoder.
#[derive(Debug)]
pub struct CameraSample {
    /// The message.
    pub msg: CameraMsg,
    /// Width, height and RGBA pixels, or why the image did not decode.
    pub pixels: Option<CameraPixels>,
}

/// Decodes a `camera` payload, and its image when `decode_pixels` (the size in the message must
/// match the image's).
pub fn decode_camera_sample(
    payload: &[u8],
    decode_pixels: bool,
) -> Result<CameraSample, ProtocolError> {
    let msg = protocol::decode::<CameraMsg>(Stream::Camera, payload)?;
    let pixels = decode_pixels.then(|| {
        let (w, h, rgba) =
            crate::mapping::camera::decode(&msg.format, &msg.data).map_err(|e| e.to_string())?;
        if (w, h) != (msg.width, msg.height) {
            return Err(format!(
                "the image is {w}×{h} pixels, the message says {}×{}",
                msg.width, msg.height
            ));
        }
        Ok((w, h, rgba))
    });
    Ok(CameraSample { msg, pixels })
}

/// Identifies a query the station sent, so that only the answer to the latest one is used.
pub type QueryId = u64;

/// Unique id of a layer within a station run (a renderer keys its textures by it).
pub type LayerId = u64;

/// Something the link must do for the state.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Action {
    /// Query `rescue/<robot>/map/snapshot`; pass the reply to [`StationState::on_reply`] with `query`.
    QuerySnapshot {
        /// Robot id.
        robot: String,
        /// Query id.
        query: QueryId,
    },
    /// Query `rescue/<robot>/path`.
    QueryPath {
        /// Robot id.
        robot: String,
        /// Query id.
        query: QueryId,
    },
    /// Query `rescue/<robot>/info`.
    QueryInfo {
        /// Robot id.
        robot: String,
        /// Query id.
        query: QueryId,
    },
}

/// Why a resync started.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResyncReason {
    /// The robot appeared (late join or first contact).
    Join,
    /// A delta's base did not match the mirror.
    Gap {
        /// The mirror's version.
        expected: u64,
        /// The delta's base version.
        got: u64,
    },
    /// A message of an epoch not seen before (robot restarted).
    NewEpoch {
        /// The new epoch.
        epoch: u64,
    },
    /// Several deltas in a row older than the mirror.
    StaleDeltas,
}

/// What changed, for listeners (GUI repaint, headless tools, benchmarks).
#[derive(Clone, Debug, PartialEq)]
pub struct StationEvent {
    /// When the state changed.
    pub at: Instant,
    /// Robot id.
    pub robot: String,
    /// What happened.
    pub kind: EventKind,
}

/// Kinds of [`StationEvent`].
#[derive(Clone, Debug, PartialEq)]
pub enum EventKind {
    /// A layer's grid changed; it is now at `version`.
    LayerUpdated {
        /// The layer.
        layer: LayerId,
        /// Onboard or fallback.
        kind: LayerKind,
        /// Its grid version.
        version: u64,
        /// For fallback layers: the scan that was inserted.
        scan_seq: Option<u64>,
    },
    /// A new layer was opened.
    LayerAdded {
        /// The layer.
        layer: LayerId,
    },
    /// The robot's path grew or was replaced.
    PathUpdated,
    /// Presence changed.
    Presence {
        /// Now present.
        present: bool,
    },
    /// A resync started.
    ResyncStarted(ResyncReason),
    /// A snapshot was applied; the mirror is in step again.
    Resynced {
        /// Mirror version.
        version: u64,
    },
    /// Info received.
    Info,
}

/// Onboard mirror or fallback mapper output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerKind {
    /// The robot's own map, mirrored cell-exactly.
    Onboard,
    /// The station's fallback mapper fed from the robot's scans.
    Fallback,
}

#[derive(Clone, Debug)]
enum LayerGrid {
    Mirror { grid: BeliefGrid, max_belief: i16 },
    Fallback(Box<CorrectedMapper>),
}

/// One map layer of one robot.
#[derive(Clone, Debug)]
pub struct Layer {
    id: LayerId,
    kind: LayerKind,
    epoch: u64,
    name: String,
    live: bool,
    grid: LayerGrid,
}

impl Layer {
    /// Stable id.
    pub fn id(&self) -> LayerId {
        self.id
    }

    /// Onboard mirror or fallback.
    pub fn kind(&self) -> LayerKind {
        self.kind
    }

    /// The robot epoch the layer belongs to.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Human name, e.g. "onboard map, run 2".
    pub fn name(&self) -> &str {
        &self.name
    }

    /// True while the layer still receives updates (current epoch, not archived).
    pub fn is_live(&self) -> bool {
        self.live
    }

    /// The grid; a renderer asks it for `changes_since(its version)`.
    pub fn grid(&self) -> &BeliefGrid {
        match &self.grid {
            LayerGrid::Mirror { grid, .. } => grid,
            LayerGrid::Fallback(m) => m.grid(),
        }
    }

    /// The grid's version.
    pub fn version(&self) -> u64 {
        self.grid().version()
    }

    /// The belief bound for shading.
    pub fn max_belief(&self) -> i16 {
        match &self.grid {
            LayerGrid::Mirror { max_belief, .. } => *max_belief,
            LayerGrid::Fallback(m) => m.mapper().config().max_belief,
        }
    }

    /// The fallback mapper's pose-correction counts (scans matched, fallen back), for fallback
    /// layers.
    pub fn fallback_correction(&self) -> Option<&crate::mapping::scanmatch::CorrectionStats> {
        match &self.grid {
            LayerGrid::Fallback(m) => Some(m.stats()),
            LayerGrid::Mirror { .. } => None,
        }
    }

    /// The fallback mapper, for fallback layers.
    pub fn fallback_mapper(&self) -> Option<&Mapper> {
        match &self.grid {
            LayerGrid::Fallback(m) => Some(m.mapper()),
            LayerGrid::Mirror { .. } => None,
        }
    }
}

/// The path of one epoch.
#[derive(Clone, Debug)]
pub struct Track {
    /// The epoch.
    pub epoch: u64,
    /// Sensor poses in the robot's map frame.
    pub path: Trajectory,
    /// True once a `pose` message arrived (then scans no longer extend the path).
    pose_seen: bool,
}

#[derive(Clone, Debug, Default)]
enum SyncState {
    /// No onboard map known (yet).
    #[default]
    Idle,
    /// The mirror of the current epoch is in step.
    Synced,
    /// A snapshot query is out.
    Resync {
        query: QueryId,
        requested_at: Instant,
        buffered: Vec<MapUpdate>,
    },
}

/// Everything the station knows about one robot.
#[derive(Clone, Debug)]
pub struct RobotState {
    id: String,
    info: Option<RobotInfo>,
    layers: Vec<Layer>,
    tracks: Vec<Track>,
    epochs: Vec<u64>,
    sync: SyncState,
    onboard: Option<bool>,
    fallback_on: Option<bool>,
    pending_scans: Vec<ScanMsg>,
    consecutive_stale: u32,
    path_query: Option<QueryId>,
    info_query: Option<QueryId>,
    last_scan: Option<ScanMsg>,
    last_odom: Option<OdomMsg>,
    camera: Option<Arc<CameraFrame>>,
    camera_frames: u64,
    camera_skipped: u64,
    camera_decoded_at: Option<Instant>,
    first_scan_stamp: Option<f64>,
    first_seen: Instant,
    /// Link health numbers.
    pub health: LinkHealth,
}

impl RobotState {
    fn new(id: &str, now: Instant) -> Self {
        Self {
            id: id.to_string(),
            info: None,
            layers: Vec::new(),
            tracks: Vec::new(),
            epochs: Vec::new(),
            sync: SyncState::Idle,
            onboard: None,
            fallback_on: None,
            pending_scans: Vec::new(),
            consecutive_stale: 0,
            path_query: None,
            info_query: None,
            last_scan: None,
            last_odom: None,
            camera: None,
            camera_frames: 0,
            camera_skipped: 0,
            camera_decoded_at: None,
            first_scan_stamp: None,
            first_seen: now,
            health: LinkHealth::default(),
        }
    }

    /// The robot stamp of the first scan this station received from it (what a replay of a
    /// recording of this link counts its time from).
    pub fn first_scan_stamp(&self) -> Option<f64> {
        self.first_scan_stamp
    }

    /// The newest decoded camera frame.
    pub fn camera(&self) -> Option<&Arc<CameraFrame>> {
        self.camera.as_ref()
    }

    /// Camera frames decoded / skipped by the decode rate limit.
    pub fn camera_counts(&self) -> (u64, u64) {
        (self.camera_frames, self.camera_skipped)
    }

    /// True when the next camera frame should be decoded ([`CAMERA_DECODE_PERIOD`]).
    pub fn camera_due(&self, now: Instant) -> bool {
        self.camera_decoded_at
            .is_none_or(|t| now.saturating_duration_since(t) >= CAMERA_DECODE_PERIOD)
    }

    /// The robot id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The robot's info, once received.
    pub fn info(&self) -> Option<&RobotInfo> {
        self.info.as_ref()
    }

    /// Display name (info name, else the id).
    pub fn name(&self) -> &str {
        self.info.as_ref().map_or(&self.id, |i| &i.name)
    }

    /// Every layer, oldest first (earlier epochs and archived mirrors included).
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// A layer by id.
    pub fn layer(&self, id: LayerId) -> Option<&Layer> {
        self.layers.iter().find(|l| l.id == id)
    }

    /// The current epoch (latest seen).
    pub fn current_epoch(&self) -> Option<u64> {
        self.epochs.last().copied()
    }

    /// The live layer of a kind in the current epoch.
    pub fn current_layer(&self, kind: LayerKind) -> Option<&Layer> {
        let epoch = self.current_epoch()?;
        self.layers
            .iter()
            .rev()
            .find(|l| l.live && l.kind == kind && l.epoch == epoch)
    }

    /// Paths per epoch, oldest first.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// The path of an epoch.
    pub fn track(&self, epoch: u64) -> Option<&Track> {
        self.tracks.iter().find(|t| t.epoch == epoch)
    }

    /// The path of the current epoch.
    pub fn current_path(&self) -> Option<&Trajectory> {
        self.current_epoch()
            .and_then(|e| self.track(e))
            .map(|t| &t.path)
    }

    /// Latest scan received.
    pub fn last_scan(&self) -> Option<&ScanMsg> {
        self.last_scan.as_ref()
    }

    /// Latest odometry received.
    pub fn last_odom(&self) -> Option<&OdomMsg> {
        self.last_odom.as_ref()
    }

    /// True when the onboard mirror of the current epoch is in step with the robot.
    pub fn is_synced(&self) -> bool {
        matches!(self.sync, SyncState::Synced)
    }

    /// True while a snapshot query is out.
    pub fn is_resyncing(&self) -> bool {
        matches!(self.sync, SyncState::Resync { .. })
    }

    /// Whether the fallback mapper runs for this robot (`None`: not decided yet).
    pub fn fallback_active(&self) -> Option<bool> {
        self.fallback_on
    }

    /// The robot as a session record: every layer (RLE-encoded) and the current path.
    pub fn to_record(&self) -> RobotRecord {
        let path = self.current_path().cloned().unwrap_or_default();
        RobotRecord {
            id: self.id.clone(),
            name: self.name().to_string(),
            simulated: self.info.as_ref().is_some_and(|i| i.simulated),
            layers: self
                .layers
                .iter()
                .map(|l| MapLayer {
                    name: l.name.clone(),
                    source: match l.kind {
                        LayerKind::Onboard => LayerSource::Onboard { epoch: l.epoch },
                        LayerKind::Fallback => LayerSource::Fallback,
                    },
                    max_belief: l.max_belief(),
                    grid: EncodedGrid::encode(l.grid()),
                })
                .collect(),
            start: path.start(),
            path,
        }
    }

    fn is_old_epoch(&self, epoch: u64) -> bool {
        self.epochs.contains(&epoch) && self.current_epoch() != Some(epoch)
    }

    fn run_number(&self, epoch: u64) -> usize {
        self.epochs
            .iter()
            .position(|&e| e == epoch)
            .map_or(0, |k| k + 1)
    }

    fn mirror_index(&self, epoch: u64) -> Option<usize> {
        self.layers
            .iter()
            .rposition(|l| l.live && l.kind == LayerKind::Onboard && l.epoch == epoch)
    }

    fn track_mut(&mut self, epoch: u64) -> &mut Track {
        let k = match self.tracks.iter().position(|t| t.epoch == epoch) {
            Some(k) => k,
            None => {
                self.tracks.push(Track {
                    epoch,
                    path: Trajectory::new(),
                    pose_seen: false,
                });
                self.tracks.len() - 1
            }
        };
        &mut self.tracks[k]
    }
}

/// Appends a pose if it is newer than the path's last one (pose and scan streams may both carry it).
fn push_newer(
    path: &mut Trajectory,
    timestamp: f64,
    pose: crate::mapping::geometry::Pose2,
) -> bool {
    if path
        .poses()
        .last()
        .is_some_and(|p| p.timestamp >= timestamp)
    {
        return false;
    }
    path.push(timestamp, pose)
}

/// The station's view of every robot.
#[derive(Debug)]
pub struct StationState {
    config: StationConfig,
    robots: BTreeMap<String, RobotState>,
    next_layer_id: LayerId,
    next_query_id: QueryId,
    revision: u64,
    events: Vec<StationEvent>,
    unattributed_errors: u64,
}

impl StationState {
    /// An empty station.
    pub fn new(config: StationConfig) -> Self {
        Self {
            config,
            robots: BTreeMap::new(),
            next_layer_id: 1,
            next_query_id: 1,
            revision: 0,
            events: Vec::new(),
            unattributed_errors: 0,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &StationConfig {
        &self.config
    }

    /// Robots by id.
    pub fn robots(&self) -> &BTreeMap<String, RobotState> {
        &self.robots
    }

    /// One robot.
    pub fn robot(&self, id: &str) -> Option<&RobotState> {
        self.robots.get(id)
    }

    /// Bumped on every change: a UI can skip work while it stays the same.
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Messages that could not be attributed to a robot (keys outside the vocabulary).
    pub fn unattributed_errors(&self) -> u64 {
        self.unattributed_errors
    }

    /// Counts a message on a key outside the vocabulary.
    pub fn on_unknown_key(&mut self, key: &str) {
        if self.unattributed_errors == 0 {
            tracing::warn!(
                "ignoring link message on unknown key {key:?} (further ones are counted)"
            );
        }
        self.unattributed_errors += 1;
    }

    /// Takes the events produced since the last call.
    pub fn drain_events(&mut self) -> Vec<StationEvent> {
        std::mem::take(&mut self.events)
    }

    /// Every robot as session records.
    pub fn robot_records(&self) -> Vec<RobotRecord> {
        self.robots.values().map(RobotState::to_record).collect()
    }

    fn query_id(&mut self) -> QueryId {
        let q = self.next_query_id;
        self.next_query_id += 1;
        q
    }

    fn emit(&mut self, now: Instant, robot: &str, kind: EventKind) {
        self.revision += 1;
        self.events.push(StationEvent {
            at: now,
            robot: robot.to_string(),
            kind,
        });
    }

    fn robot_mut(&mut self, id: &str, now: Instant) -> &mut RobotState {
        self.robots
            .entry(id.to_string())
            .or_insert_with(|| RobotState::new(id, now))
    }

    /// Counts a decode error: logged the first time per robot and stream, counted always.
    fn decode_error(&mut self, robot: &str, stream: Stream, err: &ProtocolError, now: Instant) {
        let r = self.robot_mut(robot, now);
        let h = r.health.stream_mut(stream);
        h.decode_errors += 1;
        let first = h.decode_errors == 1;
        r.health.decode_errors += 1;
        let text = format!("rescue/{robot}/{}: {err}", stream.suffix());
        if first {
            tracing::warn!(
                "{text} (message ignored; further errors on this stream are only counted)"
            );
        } else {
            tracing::debug!("{text}");
        }
        r.health.last_error = Some(text);
        self.revision += 1;
    }

    /// A robot's liveliness token appeared or vanished.
    pub fn on_presence(&mut self, robot: &str, present: bool, now: Instant) -> Vec<Action> {
        let r = self.robot_mut(robot, now);
        if r.health.present == present {
            return Vec::new();
        }
        r.health.present = present;
        r.health.presence_changes += 1;
        self.emit(now, robot, EventKind::Presence { present });
        if !present {
            return Vec::new();
        }
        // Appeared (first contact, late join or reconnect): fetch what it has; any state we hold may
        // be behind.
        let mut actions = self.query_info_and_path(robot);
        let onboard = self.robots.get(robot).and_then(|r| r.onboard);
        if onboard != Some(false) {
            actions.extend(self.start_resync(robot, ResyncReason::Join, now, Vec::new()));
        }
        actions
    }

    fn query_info_and_path(&mut self, robot: &str) -> Vec<Action> {
        let (qi, qp) = (self.query_id(), self.query_id());
        if let Some(r) = self.robots.get_mut(robot) {
            r.info_query = Some(qi);
            r.path_query = Some(qp);
        }
        vec![
            Action::QueryInfo {
                robot: robot.to_string(),
                query: qi,
            },
            Action::QueryPath {
                robot: robot.to_string(),
                query: qp,
            },
        ]
    }

    fn start_resync(
        &mut self,
        robot: &str,
        reason: ResyncReason,
        now: Instant,
        mut buffered: Vec<MapUpdate>,
    ) -> Vec<Action> {
        let query = self.query_id();
        let limit = self.config.resync_buffer_limit;
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        if let SyncState::Resync { buffered: old, .. } = &mut r.sync {
            let mut old = std::mem::take(old);
            old.append(&mut buffered);
            buffered = old;
        }
        buffered.truncate(limit);
        r.sync = SyncState::Resync {
            query,
            requested_at: now,
            buffered,
        };
        r.consecutive_stale = 0;
        r.health.resyncs += 1;
        tracing::debug!("robot {robot}: resync ({reason:?})");
        self.emit(now, robot, EventKind::ResyncStarted(reason));
        vec![Action::QuerySnapshot {
            robot: robot.to_string(),
            query,
        }]
    }

    /// Repeats unanswered snapshot queries; call it a few times a second.
    pub fn tick(&mut self, now: Instant) -> Vec<Action> {
        let retry = self.config.snapshot_retry;
        let due: Vec<String> = self
            .robots
            .values()
            .filter(|r| match &r.sync {
                SyncState::Resync { requested_at, .. } => {
                    let recently_heard = r
                        .health
                        .streams
                        .values()
                        .filter_map(|s| s.age(now))
                        .any(|a| a < Duration::from_secs(5));
                    now.saturating_duration_since(*requested_at) >= retry
                        && (r.health.present || recently_heard)
                }
                _ => false,
            })
            .map(|r| r.id.clone())
            .collect();
        let mut actions = Vec::new();
        for id in due {
            let query = self.query_id();
            if let Some(r) = self.robots.get_mut(&id) {
                if r.onboard == Some(false) {
                    // A scans-only robot has no snapshot to give.
                    r.sync = SyncState::Idle;
                    continue;
                }
                if let SyncState::Resync {
                    query: q,
                    requested_at,
                    ..
                } = &mut r.sync
                {
                    *q = query;
                    *requested_at = now;
                }
            }
            actions.push(Action::QuerySnapshot { robot: id, query });
        }
        actions
    }

    /// A sample published by a robot on `stream` (undecoded payload).
    pub fn on_sample(
        &mut self,
        robot: &str,
        stream: Stream,
        payload: &[u8],
        now: Instant,
    ) -> Vec<Action> {
        if stream == Stream::CmdVel {
            // Commands go from stations to robots; another station's driving is none of this
            // station's state (and must not make a robot appear).
            return Vec::new();
        }
        if stream == Stream::Camera {
            let due = self.robots.get(robot).is_none_or(|r| r.camera_due(now));
            let sample = decode_camera_sample(payload, due);
            return self.on_camera(robot, payload.len(), sample, now);
        }
        self.robot_mut(robot, now)
            .health
            .stream_mut(stream)
            .record(now, payload.len());
        self.revision += 1;
        let result =
            match stream {
                Stream::MapDelta => protocol::decode::<MapUpdate>(stream, payload)
                    .map(|u| self.on_delta(robot, u, now)),
                Stream::Pose => protocol::decode::<PoseMsg>(stream, payload)
                    .map(|p| self.on_pose(robot, p, now)),
                Stream::Scan => protocol::decode::<ScanMsg>(stream, payload)
                    .map(|s| self.on_scan(robot, s, now)),
                Stream::Odom => protocol::decode::<OdomMsg>(stream, payload)
                    .map(|o| self.on_odom(robot, o, now)),
                Stream::Info => protocol::decode::<RobotInfo>(stream, payload)
                    .and_then(|i| self.on_info(robot, i, now)),
                Stream::MapSnapshot
                | Stream::Path
                | Stream::Alive
                | Stream::CmdVel
                | Stream::Camera => Err(ProtocolError::Invalid {
                    field: "key",
                    what: format!("{} is not published, only queried", stream.suffix()),
                }),
            };
        match result {
            Ok(actions) => actions,
            Err(e) => {
                self.decode_error(robot, stream, &e, now);
                Vec::new()
            }
        }
    }

    /// A reply to one of our queries.
    pub fn on_reply(
        &mut self,
        robot: &str,
        stream: Stream,
        query: QueryId,
        payload: &[u8],
        now: Instant,
    ) -> Vec<Action> {
        self.robot_mut(robot, now)
            .health
            .stream_mut(stream)
            .record(now, payload.len());
        self.revision += 1;
        let result = match stream {
            Stream::MapSnapshot => protocol::decode::<MapUpdate>(stream, payload)
                .map(|u| self.on_snapshot(robot, query, u, now)),
            Stream::Path => protocol::decode::<PathMsg>(stream, payload)
                .map(|p| self.on_path(robot, query, p, now)),
            // Info replies and publications carry the same thing.
            Stream::Info => protocol::decode::<RobotInfo>(stream, payload)
                .and_then(|i| self.on_info(robot, i, now)),
            _ => Err(ProtocolError::Invalid {
                field: "key",
                what: format!("{} is not a queryable", stream.suffix()),
            }),
        };
        match result {
            Ok(actions) => actions,
            Err(e) => {
                self.decode_error(robot, stream, &e, now);
                Vec::new()
            }
        }
    }

    /// Registers an epoch; a new one becomes current (earlier layers stop being live).
    fn note_epoch(&mut self, robot: &str, epoch: u64) -> (bool, Vec<Action>) {
        let Some(r) = self.robots.get_mut(robot) else {
            return (false, Vec::new());
        };
        if r.epochs.contains(&epoch) {
            return (false, Vec::new());
        }
        let previous = r.current_epoch();
        r.epochs.push(epoch);
        for l in &mut r.layers {
            l.live = false;
        }
        if matches!(r.sync, SyncState::Synced) {
            r.sync = SyncState::Idle;
        }
        if let Some(p) = previous {
            tracing::info!(
                "robot {robot}: new epoch {epoch} (was {p}); the earlier maps are kept as layers"
            );
        }
        let mut actions = Vec::new();
        if previous.is_some() {
            actions = self.query_info_and_path(robot);
        }
        (true, actions)
    }

    fn new_layer(
        &mut self,
        robot: &str,
        kind: LayerKind,
        epoch: u64,
        grid: LayerGrid,
        suffix: &str,
        now: Instant,
    ) -> LayerId {
        let id = self.next_layer_id;
        self.next_layer_id += 1;
        if let Some(r) = self.robots.get_mut(robot) {
            let run = r.run_number(epoch);
            let what = match kind {
                LayerKind::Onboard => "onboard map",
                LayerKind::Fallback => "fallback map",
            };
            r.layers.push(Layer {
                id,
                kind,
                epoch,
                name: format!("{what}, run {run}{suffix}"),
                live: true,
                grid,
            });
        }
        self.emit(now, robot, EventKind::LayerAdded { layer: id });
        id
    }

    fn decide_onboard(&mut self, robot: &str, onboard: bool, now: Instant) {
        let policy = self.config.fallback;
        let Some(r) = self.robots.get_mut(robot) else {
            return;
        };
        if r.onboard == Some(onboard) {
            return;
        }
        r.onboard = Some(onboard);
        if !onboard && matches!(r.sync, SyncState::Resync { .. }) {
            r.sync = SyncState::Idle;
        }
        let fallback = match policy {
            FallbackPolicy::Always => true,
            FallbackPolicy::Never => false,
            FallbackPolicy::Auto => !onboard,
        };
        self.set_fallback(robot, fallback, now);
    }

    fn set_fallback(&mut self, robot: &str, on: bool, now: Instant) {
        let Some(r) = self.robots.get_mut(robot) else {
            return;
        };
        if r.fallback_on == Some(on) {
            return;
        }
        r.fallback_on = Some(on);
        let pending = std::mem::take(&mut r.pending_scans);
        if on {
            for s in pending {
                self.feed_fallback(robot, &s, now);
            }
        }
    }

    /// A decoded `info` (for transports other than this crate's Zenoh keys, e.g. a ROS 2 bridge).
    pub fn on_info(
        &mut self,
        robot: &str,
        info: RobotInfo,
        now: Instant,
    ) -> Result<Vec<Action>, ProtocolError> {
        self.robot_mut(robot, now);
        if info.robot_id != robot {
            return Err(ProtocolError::Invalid {
                field: "robot_id",
                what: format!(
                    "{:?} does not match the key's robot {robot:?}",
                    info.robot_id
                ),
            });
        }
        let epoch = info.epoch;
        let onboard = info.onboard_mapper;
        let (_, mut actions) = self.note_epoch(robot, epoch);
        if let Some(r) = self.robots.get_mut(robot) {
            r.info = Some(info);
        }
        self.decide_onboard(robot, onboard, now);
        self.emit(now, robot, EventKind::Info);
        // An onboard robot whose current epoch we do not mirror yet: fetch its map.
        let needs_map = self.robots.get(robot).is_some_and(|r| {
            onboard
                && r.mirror_index(epoch).is_none()
                && !matches!(r.sync, SyncState::Resync { .. })
        });
        if needs_map {
            actions.extend(self.start_resync(
                robot,
                ResyncReason::NewEpoch { epoch },
                now,
                Vec::new(),
            ));
        }
        Ok(actions)
    }

    fn apply_to_mirror(
        &mut self,
        robot: &str,
        index: usize,
        u: &MapUpdate,
        now: Instant,
    ) -> Result<u64, String> {
        let Some(r) = self.robots.get_mut(robot) else {
            return Err("unknown robot".into());
        };
        let Some(layer) = r.layers.get_mut(index) else {
            return Err("unknown layer".into());
        };
        let LayerGrid::Mirror { grid, max_belief } = &mut layer.grid else {
            return Err("not a mirror".into());
        };
        u.apply_to(grid).map_err(|e| e.to_string())?;
        *max_belief = u.max_belief;
        let (id, version) = (layer.id, grid.version());
        self.emit(
            now,
            robot,
            EventKind::LayerUpdated {
                layer: id,
                kind: LayerKind::Onboard,
                version,
                scan_seq: None,
            },
        );
        Ok(version)
    }

    fn mirror_from(
        &mut self,
        robot: &str,
        u: &MapUpdate,
        suffix: &str,
        now: Instant,
    ) -> Result<usize, String> {
        let grid = BeliefGrid::new(u.resolution).map_err(|e| e.to_string())?;
        self.new_layer(
            robot,
            LayerKind::Onboard,
            u.epoch,
            LayerGrid::Mirror {
                grid,
                max_belief: u.max_belief,
            },
            suffix,
            now,
        );
        let index = self
            .robots
            .get(robot)
            .map_or(0, |r| r.layers.len().saturating_sub(1));
        self.apply_to_mirror(robot, index, u, now)?;
        Ok(index)
    }

    /// A decoded, validated `map/delta`.
    pub fn on_delta(&mut self, robot: &str, u: MapUpdate, now: Instant) -> Vec<Action> {
        self.robot_mut(robot, now);
        self.decide_onboard(robot, true, now);
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        if r.is_old_epoch(u.epoch) {
            r.health.stale_deltas += 1;
            return Vec::new();
        }
        if let SyncState::Resync { buffered, .. } = &mut r.sync {
            if buffered.len() < self.config.resync_buffer_limit {
                buffered.push(u);
            }
            return Vec::new();
        }
        let (new_epoch, mut actions) = self.note_epoch(robot, u.epoch);
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        match r.mirror_index(u.epoch) {
            Some(k) => {
                let have = r.layers[k].version();
                if u.base_version == have {
                    r.consecutive_stale = 0;
                    r.sync = SyncState::Synced;
                    r.health.deltas_applied += 1;
                    if let Err(e) = self.apply_to_mirror(robot, k, &u, now) {
                        self.count_apply_error(robot, &e, now);
                        actions.extend(self.start_resync(
                            robot,
                            ResyncReason::Gap {
                                expected: have,
                                got: u.base_version,
                            },
                            now,
                            Vec::new(),
                        ));
                    }
                } else if u.version <= have {
                    r.health.stale_deltas += 1;
                    r.consecutive_stale += 1;
                    if r.consecutive_stale >= self.config.stale_resync_threshold {
                        actions.extend(self.start_resync(
                            robot,
                            ResyncReason::StaleDeltas,
                            now,
                            Vec::new(),
                        ));
                    }
                } else if u.base_version == 0 {
                    // A whole map from an empty grid, newer than ours, in the same epoch: the
                    // robot started its map over without a new epoch. Keep ours, start a new
                    // mirror. (An older one is a late duplicate, stale above.)
                    tracing::warn!(
                        "robot {robot}: map restarted within epoch {}; keeping the old map as a layer",
                        u.epoch
                    );
                    r.layers[k].live = false;
                    r.layers[k].name.push_str(" (before reset)");
                    r.sync = SyncState::Synced;
                    r.consecutive_stale = 0;
                    r.health.deltas_applied += 1;
                    if let Err(e) = self.mirror_from(robot, &u, " (after reset)", now) {
                        self.count_apply_error(robot, &e, now);
                    }
                } else {
                    let reason = ResyncReason::Gap {
                        expected: have,
                        got: u.base_version,
                    };
                    actions.extend(self.start_resync(robot, reason, now, vec![u]));
                }
            }
            None if u.base_version == 0 => {
                // The robot's first delta starts from an empty grid: it is a snapshot already.
                r.sync = SyncState::Synced;
                r.health.deltas_applied += 1;
                if let Err(e) = self.mirror_from(robot, &u, "", now) {
                    self.count_apply_error(robot, &e, now);
                }
            }
            None => {
                let reason = if new_epoch {
                    ResyncReason::NewEpoch { epoch: u.epoch }
                } else {
                    ResyncReason::Join
                };
                actions.extend(self.start_resync(robot, reason, now, vec![u]));
            }
        }
        actions
    }

    fn count_apply_error(&mut self, robot: &str, e: &str, now: Instant) {
        let err = ProtocolError::Invalid {
            field: "tiles",
            what: e.to_string(),
        };
        self.decode_error(robot, Stream::MapDelta, &err, now);
    }

    /// A decoded, validated `map/snapshot` reply to `query`.
    pub fn on_snapshot(
        &mut self,
        robot: &str,
        query: QueryId,
        u: MapUpdate,
        now: Instant,
    ) -> Vec<Action> {
        self.robot_mut(robot, now);
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        let buffered = match &mut r.sync {
            SyncState::Resync {
                query: q, buffered, ..
            } if *q == query => std::mem::take(buffered),
            _ => {
                // An answer to a query we no longer wait for: the mirror has moved on.
                tracing::debug!("robot {robot}: ignoring a snapshot reply to an old query");
                return Vec::new();
            }
        };
        if r.is_old_epoch(u.epoch) {
            tracing::warn!(
                "robot {robot}: snapshot of ended epoch {} ignored; still waiting",
                u.epoch
            );
            if let SyncState::Resync { buffered: b, .. } = &mut r.sync {
                *b = buffered;
            }
            return Vec::new();
        }
        self.decide_onboard(robot, true, now);
        let (_, mut actions) = self.note_epoch(robot, u.epoch);
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        let index = match r.mirror_index(u.epoch) {
            Some(k) if u.version >= r.layers[k].version() => {
                self.apply_to_mirror(robot, k, &u, now).map(|_| k)
            }
            Some(k) => {
                // Same epoch, lower version: the robot restarted its map without a new epoch. Keep
                // what we had as its own layer and start over.
                tracing::warn!(
                    "robot {robot}: map version went back from {} to {} in epoch {}; keeping the old map as a layer",
                    r.layers[k].version(),
                    u.version,
                    u.epoch
                );
                r.layers[k].live = false;
                r.layers[k].name.push_str(" (before reset)");
                self.mirror_from(robot, &u, " (after reset)", now)
            }
            None => self.mirror_from(robot, &u, "", now),
        };
        let index = match index {
            Ok(k) => k,
            Err(e) => {
                self.count_apply_error(robot, &e, now);
                if let Some(r) = self.robots.get_mut(robot) {
                    r.sync = SyncState::Idle;
                }
                return actions;
            }
        };
        if let Some(r) = self.robots.get_mut(robot) {
            r.sync = SyncState::Synced;
            r.health.snapshots_applied += 1;
        }
        self.emit(now, robot, EventKind::Resynced { version: u.version });
        // Replay the deltas that arrived while the query was out.
        let mut rest: Vec<MapUpdate> = buffered
            .into_iter()
            .filter(|d| d.epoch == u.epoch)
            .collect();
        rest.sort_by_key(|d| d.base_version);
        for d in rest {
            let have = self
                .robots
                .get(robot)
                .and_then(|r| r.layers.get(index))
                .map_or(0, Layer::version);
            if d.version <= have {
                continue;
            }
            if d.base_version == have {
                if let Err(e) = self.apply_to_mirror(robot, index, &d, now) {
                    self.count_apply_error(robot, &e, now);
                }
                if let Some(r) = self.robots.get_mut(robot) {
                    r.health.deltas_applied += 1;
                }
            } else {
                let reason = ResyncReason::Gap {
                    expected: have,
                    got: d.base_version,
                };
                actions.extend(self.start_resync(robot, reason, now, Vec::new()));
                break;
            }
        }
        actions
    }

    /// A decoded, validated `pose`.
    pub fn on_pose(&mut self, robot: &str, p: PoseMsg, now: Instant) -> Vec<Action> {
        self.robot_mut(robot, now);
        let Some(r) = self.robots.get(robot) else {
            return Vec::new();
        };
        if r.is_old_epoch(p.epoch) {
            return Vec::new();
        }
        let (_, actions) = self.note_epoch(robot, p.epoch);
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        let t = r.track_mut(p.epoch);
        t.pose_seen = true;
        if push_newer(&mut t.path, p.timestamp, p.sensor_pose_in_map) {
            self.emit(now, robot, EventKind::PathUpdated);
        }
        actions
    }

    /// A decoded, validated `path` reply to `query`.
    pub fn on_path(
        &mut self,
        robot: &str,
        query: QueryId,
        p: PathMsg,
        now: Instant,
    ) -> Vec<Action> {
        self.robot_mut(robot, now);
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        if r.path_query != Some(query) {
            return Vec::new();
        }
        r.path_query = None;
        if r.is_old_epoch(p.epoch) {
            return Vec::new();
        }
        let (_, actions) = self.note_epoch(robot, p.epoch);
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        let t = r.track_mut(p.epoch);
        // The reply is the robot's whole path up to some instant; keep what we received after it.
        let last = p.poses.last().map(|q| q.timestamp);
        let mut merged: Trajectory = p.poses.iter().copied().collect();
        for q in t.path.poses() {
            if last.is_none_or(|l| q.timestamp > l) {
                merged.push(q.timestamp, q.pose);
            }
        }
        if !p.poses.is_empty() {
            t.pose_seen = true;
        }
        t.path = merged;
        self.emit(now, robot, EventKind::PathUpdated);
        actions
    }

    /// A `camera` sample of `payload_len` bytes, decoded by the caller with
    /// [`decode_camera_sample`] (the link's worker does it outside this state's lock; ask
    /// [`RobotState::camera_due`] whether to decode the picture).
    pub fn on_camera(
        &mut self,
        robot: &str,
        payload_len: usize,
        sample: Result<CameraSample, ProtocolError>,
        now: Instant,
    ) -> Vec<Action> {
        self.robot_mut(robot, now)
            .health
            .stream_mut(Stream::Camera)
            .record(now, payload_len);
        self.revision += 1;
        let sample = match sample {
            Ok(s) => s,
            Err(e) => {
                self.decode_error(robot, Stream::Camera, &e, now);
                return Vec::new();
            }
        };
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        if r.is_old_epoch(sample.msg.epoch) {
            return Vec::new();
        }
        match sample.pixels {
            None => r.camera_skipped += 1,
            Some(Ok((width, height, rgba))) => {
                r.camera_frames += 1;
                r.camera_decoded_at = Some(now);
                let msg = sample.msg;
                r.camera = Some(Arc::new(CameraFrame {
                    topic: protocol::key(robot, Stream::Camera),
                    seq: r.camera_frames,
                    stamp_s: msg.timestamp,
                    received: now,
                    width,
                    height,
                    rgba,
                    format: msg.format.to_ascii_lowercase(),
                    data: msg.data.into(),
                    robot_pose_in_map: Some(msg.robot_pose_in_map),
                }));
            }
            Some(Err(e)) => {
                let err = ProtocolError::Invalid {
                    field: "data",
                    what: e,
                };
                self.decode_error(robot, Stream::Camera, &err, now);
            }
        }
        Vec::new()
    }

    /// A decoded, validated `odom`.
    pub fn on_odom(&mut self, robot: &str, o: OdomMsg, now: Instant) -> Vec<Action> {
        self.robot_mut(robot, now).last_odom = Some(o);
        Vec::new()
    }

    /// A decoded, validated `scan`.
    pub fn on_scan(&mut self, robot: &str, s: ScanMsg, now: Instant) -> Vec<Action> {
        self.robot_mut(robot, now);
        let Some(r) = self.robots.get(robot) else {
            return Vec::new();
        };
        if r.is_old_epoch(s.epoch) {
            return Vec::new();
        }
        let (_, actions) = self.note_epoch(robot, s.epoch);
        let policy = self.config.fallback;
        let limit = self.config.pending_scan_limit;
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        let t = r.track_mut(s.epoch);
        if !t.pose_seen && push_newer(&mut t.path, s.timestamp, s.sensor_pose_in_map) {
            self.emit(now, robot, EventKind::PathUpdated);
        }
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        if r.first_scan_stamp.is_none() && s.timestamp.is_finite() {
            r.first_scan_stamp = Some(s.timestamp);
        }
        r.last_scan = Some(s.clone());
        let fallback = match (policy, r.fallback_on) {
            (FallbackPolicy::Always, _) => Some(true),
            (FallbackPolicy::Never, _) => Some(false),
            (FallbackPolicy::Auto, decided) => decided,
        };
        match fallback {
            Some(true) => {
                if r.fallback_on.is_none() {
                    r.fallback_on = Some(true);
                }
                self.feed_fallback(robot, &s, now);
            }
            Some(false) => {}
            None => {
                r.pending_scans.push(s);
                if r.pending_scans.len() >= limit {
                    tracing::info!(
                        "robot {robot}: no map and no info after {limit} scans; mapping its scans on the station"
                    );
                    self.decide_onboard(robot, false, now);
                }
            }
        }
        actions
    }

    fn feed_fallback(&mut self, robot: &str, s: &ScanMsg, now: Instant) {
        let (config, correction) = (self.config.fallback_mapper, self.config.pose_correction);
        let index = self.robots.get(robot).and_then(|r| {
            r.layers
                .iter()
                .rposition(|l| l.live && l.kind == LayerKind::Fallback && l.epoch == s.epoch)
        });
        let index = match index {
            Some(k) => k,
            None => {
                let mapper =
                    match CorrectedMapper::new(config, correction, ScanMatchConfig::default()) {
                        Ok(m) => m,
                        Err(e) => {
                            tracing::error!("fallback mapper settings are invalid: {e}");
                            return;
                        }
                    };
                self.new_layer(
                    robot,
                    LayerKind::Fallback,
                    s.epoch,
                    LayerGrid::Fallback(Box::new(mapper)),
                    "",
                    now,
                );
                self.robots
                    .get(robot)
                    .map_or(0, |r| r.layers.len().saturating_sub(1))
            }
        };
        let scan: LaserScan = s.to_scan();
        let Some(layer) = self
            .robots
            .get_mut(robot)
            .and_then(|r| r.layers.get_mut(index))
        else {
            return;
        };
        let LayerGrid::Fallback(mapper) = &mut layer.grid else {
            return;
        };
        mapper.insert_scan(&scan);
        let (id, version) = (layer.id, mapper.grid().version());
        self.emit(
            now,
            robot,
            EventKind::LayerUpdated {
                layer: id,
                kind: LayerKind::Fallback,
                version,
                scan_seq: Some(s.seq),
            },
        );
    }

    /// Counts a message the link had to drop because the station fell behind.
    pub fn on_overload_drop(&mut self, robot: &str, now: Instant) {
        let r = self.robot_mut(robot, now);
        if r.health.dropped_overload == 0 {
            tracing::warn!(
                "robot {robot}: station cannot keep up, dropping link messages (counted)"
            );
        }
        r.health.dropped_overload += 1;
    }

    /// When the robot was first heard of.
    pub fn first_seen(&self, robot: &str) -> Option<Instant> {
        self.robots.get(robot).map(|r| r.first_seen)
    }
}

#[cfg(test)]
mod tests;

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

use super::clock::{ClockConfig, ClockGuard, Verdict};
use super::fallback::FallbackLayer;
use super::health::{IdConflict, LinkHealth, bump};
use super::protocol::{
    self, CameraMsg, MapUpdate, OdomMsg, PathMsg, PoseMsg, ProtocolError, RobotInfo, ScanMsg,
    Stream,
};
use crate::mapping::camera::CameraFrame;
use crate::mapping::grid::{BeliefGrid, TILE_SIZE, TileIndex};
use crate::mapping::mapper::{Mapper, MapperConfig};
use crate::mapping::scan::LaserScan;
use crate::mapping::scanmatch::{
    CorrectedMapper, PoseCorrection, RebuildJob, RebuiltGrid, ScanMatchConfig,
};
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
    /// The matcher's and pose graph's settings for `scan-match` and `graph`.
    pub scan_match: ScanMatchConfig,
    /// A snapshot query without an answer is repeated after this long.
    pub snapshot_retry: Duration,
    /// Scans kept while it is not known yet whether a robot maps onboard (Auto policy); once full,
    /// the robot is taken as scans-only.
    pub pending_scan_limit: usize,
    /// Deltas buffered while a snapshot query is out.
    pub resync_buffer_limit: usize,
    /// Consecutive stale deltas that make the station suspect a map reset and resync.
    pub stale_resync_threshold: u32,
    /// Most robots one link keeps; messages of further ids are refused and counted.
    pub max_robots: usize,
    /// Most map tiles one robot may hold over all its layers (64 × 64 cells, 8 KiB each: the
    /// default is 128 MiB, about 4 km² at 25 cm or 0.17 km² at 5 cm).
    pub max_tiles_per_robot: usize,
    /// Most tiles one `map/delta` may carry (a scan touches a few dozen; snapshots are bounded by
    /// the per-robot cap instead).
    pub max_tiles_per_delta: usize,
    /// Widest extent of one layer, in tiles along x or y (1024 tiles: 65 536 cells, 3.3 km at
    /// 5 cm), so two far-apart tiles cannot make a map no export can draw.
    pub max_extent_tiles: i64,
    /// Payload bytes one robot may have waiting in the station's inbox.
    pub max_queued_bytes_per_robot: usize,
    /// Payload bytes all robots together may have waiting.
    pub max_queued_bytes: usize,
    /// Stamps far in the future of a robot's clock: allowance and confirmation of clock changes.
    pub clock: ClockConfig,
    /// After a map-cap refusal, how long the station stops asking that robot for snapshots.
    pub cap_backoff: Duration,
}

impl Default for StationConfig {
    fn default() -> Self {
        Self {
            fallback: FallbackPolicy::Auto,
            fallback_mapper: MapperConfig::default(),
            pose_correction: PoseCorrection::None,
            scan_match: ScanMatchConfig::default(),
            snapshot_retry: Duration::from_secs(2),
            pending_scan_limit: 64,
            resync_buffer_limit: 256,
            stale_resync_threshold: 3,
            max_robots: 64,
            max_tiles_per_robot: 16_384,
            max_tiles_per_delta: 2_048,
            max_extent_tiles: 1_024,
            max_queued_bytes_per_robot: 2 * protocol::MAX_MAP_FRAME_BYTES,
            max_queued_bytes: 4 * protocol::MAX_MAP_FRAME_BYTES,
            clock: ClockConfig::default(),
            cap_backoff: Duration::from_secs(30),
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

/// Why a map update was not applied.
#[derive(Clone, Debug, PartialEq)]
enum ApplyError {
    /// It does not fit the layer (a patch on another version, other resolution...).
    Invalid(String),
    /// It would grow the robot's map beyond its cap.
    Capped(String),
}

impl From<String> for ApplyError {
    fn from(s: String) -> Self {
        ApplyError::Invalid(s)
    }
}

/// Tile-index bounding box of a layer, for the extent cap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct TileBox {
    min: (i32, i32),
    max: (i32, i32),
}

impl TileBox {
    fn at(tx: i32, ty: i32) -> Self {
        Self {
            min: (tx, ty),
            max: (tx, ty),
        }
    }

    fn with(b: Option<Self>, tx: i32, ty: i32) -> Self {
        match b {
            None => Self::at(tx, ty),
            Some(b) => Self {
                min: (b.min.0.min(tx), b.min.1.min(ty)),
                max: (b.max.0.max(tx), b.max.1.max(ty)),
            },
        }
    }

    /// Tiles along the longer side.
    fn span(&self) -> i64 {
        let w = i64::from(self.max.0) - i64::from(self.min.0) + 1;
        let h = i64::from(self.max.1) - i64::from(self.min.1) + 1;
        w.max(h)
    }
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
    /// Several robots claim this id (`claimants` > 1), or the conflict ended (1).
    Conflict {
        /// How many answered.
        claimants: usize,
    },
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
    Fallback(Box<FallbackLayer>),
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
    tiles: Option<TileBox>,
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
            LayerGrid::Fallback(m) => m.mapper().mapper().config().max_belief,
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

    /// The fallback mapper's pose correction, for fallback layers.
    pub fn pose_correction(&self) -> Option<PoseCorrection> {
        match &self.grid {
            LayerGrid::Fallback(m) => Some(m.mapper().mode()),
            LayerGrid::Mirror { .. } => None,
        }
    }

    /// The fallback mapper, for fallback layers.
    pub fn fallback_mapper(&self) -> Option<&Mapper> {
        match &self.grid {
            LayerGrid::Fallback(m) => Some(m.mapper().mapper()),
            LayerGrid::Mirror { .. } => None,
        }
    }

    /// The fallback mapper with its pose correction, for fallback layers.
    pub fn corrected_mapper(&self) -> Option<&crate::mapping::scanmatch::CorrectedMapper> {
        match &self.grid {
            LayerGrid::Fallback(m) => Some(m.mapper()),
            LayerGrid::Mirror { .. } => None,
        }
    }

    /// For fallback layers with a pose correction: the poses the scans were mapped at (in
    /// `graph` mode the optimised ones), the path that matches this layer's map.
    pub fn corrected_path(&self) -> Option<&Trajectory> {
        match &self.grid {
            LayerGrid::Fallback(m) => m.corrected_path(),
            LayerGrid::Mirror { .. } => None,
        }
    }

    /// `graph` fallback layers: the pose graph's σ (m) of the first poses of
    /// [`Layer::corrected_path`], as of the last redraw; empty otherwise.
    pub fn position_sigmas(&self) -> &[f64] {
        match &self.grid {
            LayerGrid::Fallback(m) => m.position_sigmas(),
            LayerGrid::Mirror { .. } => &[],
        }
    }

    /// Bumped when the grid was replaced whole (a `graph` redraw from optimised poses): a copy
    /// made by tile versions must then be taken again whole. Always 0 for mirrors.
    pub fn grid_generation(&self) -> u64 {
        match &self.grid {
            LayerGrid::Fallback(m) => m.generation(),
            LayerGrid::Mirror { .. } => 0,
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
    clock: ClockGuard,
    /// A new epoch seen in messages, waiting for the robot's own info to confirm it.
    candidate_epoch: Option<u64>,
    /// When the latest info query went out, and the answers so far (replier, info).
    info_asked_at: Option<Instant>,
    info_answers: Vec<(Option<String>, RobotInfo)>,
    /// After a map-cap refusal: no snapshot queries until then.
    capped_until: Option<Instant>,
    /// Link health numbers.
    pub health: LinkHealth,
}

impl RobotState {
    fn new(id: &str, now: Instant, clock: ClockConfig) -> Self {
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
            clock: ClockGuard::new(clock),
            candidate_epoch: None,
            info_asked_at: None,
            info_answers: Vec::new(),
            capped_until: None,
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

    /// Two robots claim this id, if so.
    pub fn conflict(&self) -> Option<&IdConflict> {
        self.health.conflict.as_ref()
    }

    /// A new epoch seen but not (yet) confirmed by the robot's own info.
    pub fn unconfirmed_epoch(&self) -> Option<u64> {
        self.candidate_epoch
    }

    fn tile_count(&self) -> usize {
        self.layers.iter().map(|l| l.grid().tile_count()).sum()
    }

    fn capped(&self, now: Instant) -> bool {
        self.capped_until.is_some_and(|t| now < t)
    }

    /// Map data of two claimants with one epoch cannot be told apart: none of it is used.
    fn frozen(&self) -> bool {
        self.health
            .conflict
            .as_ref()
            .is_some_and(IdConflict::indistinguishable)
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
            // The live fallback mapper keeps no account of its poses' error yet.
            position_sigmas_m: Vec::new(),
        }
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

/// The robot id inside an info must be the key's.
fn check_info_id(robot: &str, info: &RobotInfo) -> Result<(), ProtocolError> {
    if info.robot_id == robot {
        return Ok(());
    }
    Err(ProtocolError::Invalid {
        field: "robot_id",
        what: format!(
            "{:?} does not match the key's robot {robot:?}",
            info.robot_id
        ),
    })
}

/// The distinct claimants among info answers: by Zenoh session when known, else by content.
fn claimants(answers: &[(Option<String>, RobotInfo)]) -> Vec<&RobotInfo> {
    let mut seen: Vec<(&Option<String>, &RobotInfo)> = Vec::new();
    for (replier, info) in answers {
        let same = seen.iter().any(|(r, i)| match (replier, r) {
            (Some(a), Some(b)) => a == b,
            _ => *i == info,
        });
        if !same {
            seen.push((replier, info));
        }
    }
    seen.into_iter().map(|(_, i)| i).collect()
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
    robots_refused: u64,
    refused_ids: std::collections::BTreeSet<String>,
}

/// How many refused robot ids are remembered for the operator.
const REFUSED_IDS_KEPT: usize = 16;

/// After this long, a single answer to an info query is taken as the only one (a dead peer that
/// never answers must not hold a restarted robot up until the query times out).
const INFO_GRACE: Duration = Duration::from_millis(500);

/// Outcome of checking a message's epoch.
enum Gate {
    /// The current epoch: use it.
    Current,
    /// An ended epoch: ignore it.
    Old,
    /// Refused (not confirmed yet); these queries confirm it.
    Refused(Vec<Action>),
    /// Adopted now (the robot's first epoch); these queries follow.
    Adopted(Vec<Action>),
}

/// A decoded message (or reply, with its query).
enum Decoded {
    Delta(MapUpdate),
    Snapshot(QueryId, MapUpdate),
    Pose(PoseMsg),
    Path(QueryId, PathMsg),
    Scan(ScanMsg),
    Odom(OdomMsg),
    Info(RobotInfo),
    InfoAnswer(QueryId, Option<String>, RobotInfo),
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
            robots_refused: 0,
            refused_ids: Default::default(),
        }
    }

    /// Messages refused because the link already had [`StationConfig::max_robots`] robots.
    pub fn robots_refused(&self) -> u64 {
        self.robots_refused
    }

    /// Some of the robot ids refused for that reason.
    pub fn refused_ids(&self) -> impl Iterator<Item = &str> {
        self.refused_ids.iter().map(String::as_str)
    }

    /// True when `id` is known or may still be added (the robots cap); counts a refusal if not.
    fn admit(&mut self, id: &str, now: Instant) -> bool {
        if self.robots.contains_key(id) {
            return true;
        }
        if self.robots.len() >= self.config.max_robots {
            if self.robots_refused == 0 {
                tracing::warn!(
                    "refusing robot {id:?}: this link already has {} robots (further refusals are counted)",
                    self.config.max_robots
                );
            }
            bump(&mut self.robots_refused);
            if self.refused_ids.len() < REFUSED_IDS_KEPT {
                self.refused_ids.insert(id.to_string());
            }
            self.revision = self.revision.wrapping_add(1);
            return false;
        }
        self.robot_mut(id, now);
        true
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
        bump(&mut self.unattributed_errors);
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
        self.next_query_id = self.next_query_id.wrapping_add(1);
        q
    }

    fn emit(&mut self, now: Instant, robot: &str, kind: EventKind) {
        self.revision = self.revision.wrapping_add(1);
        self.events.push(StationEvent {
            at: now,
            robot: robot.to_string(),
            kind,
        });
    }

    fn robot_mut(&mut self, id: &str, now: Instant) -> &mut RobotState {
        let clock = self.config.clock;
        self.robots
            .entry(id.to_string())
            .or_insert_with(|| RobotState::new(id, now, clock))
    }

    /// Counts a decode error: logged the first time per robot and stream, counted always.
    fn decode_error(&mut self, robot: &str, stream: Stream, err: &ProtocolError, now: Instant) {
        let r = self.robot_mut(robot, now);
        let h = r.health.stream_mut(stream);
        bump(&mut h.decode_errors);
        let first = h.decode_errors == 1;
        bump(&mut r.health.decode_errors);
        let text = format!("rescue/{robot}/{}: {err}", stream.suffix());
        if first {
            tracing::warn!(
                "{text} (message ignored; further errors on this stream are only counted)"
            );
        } else {
            tracing::debug!("{text}");
        }
        r.health.last_error = Some(text);
        self.revision = self.revision.wrapping_add(1);
    }

    /// A robot's liveliness token appeared or vanished.
    pub fn on_presence(&mut self, robot: &str, present: bool, now: Instant) -> Vec<Action> {
        if !self.admit(robot, now) {
            return Vec::new();
        }
        let r = self.robot_mut(robot, now);
        if r.health.present == present {
            return Vec::new();
        }
        r.health.present = present;
        bump(&mut r.health.presence_changes);
        self.emit(now, robot, EventKind::Presence { present });
        if !present {
            return Vec::new();
        }
        // Appeared (first contact, late join or reconnect): fetch what it has; any state we hold may
        // be behind.
        let mut actions = self.query_info_and_path(robot, now);
        let onboard = self.robots.get(robot).and_then(|r| r.onboard);
        if onboard != Some(false) {
            actions.extend(self.start_resync(robot, ResyncReason::Join, now, Vec::new()));
        }
        actions
    }

    fn query_info_and_path(&mut self, robot: &str, now: Instant) -> Vec<Action> {
        let mut actions = self.query_info(robot, now);
        let qp = self.query_id();
        if let Some(r) = self.robots.get_mut(robot) {
            r.path_query = Some(qp);
        }
        actions.push(Action::QueryPath {
            robot: robot.to_string(),
            query: qp,
        });
        actions
    }

    /// Asks the robot who it is. Every answer is collected ([`StationState::on_query_done`]
    /// decides): one answer confirms an epoch, two from different sessions are a conflict.
    fn query_info(&mut self, robot: &str, now: Instant) -> Vec<Action> {
        let qi = self.query_id();
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        r.info_query = Some(qi);
        r.info_asked_at = Some(now);
        r.info_answers.clear();
        vec![Action::QueryInfo {
            robot: robot.to_string(),
            query: qi,
        }]
    }

    /// Checks a message's epoch. A robot's first epoch is adopted from any message (a robot is
    /// often heard before its info); a *new* epoch while one is current only after the robot's
    /// own info answer confirms it, so one stray message cannot detach a robot.
    fn gate(&mut self, robot: &str, epoch: u64, now: Instant) -> Gate {
        let Some(r) = self.robots.get_mut(robot) else {
            return Gate::Refused(Vec::new());
        };
        if r.current_epoch() == Some(epoch) {
            return Gate::Current;
        }
        if r.epochs.contains(&epoch) {
            return Gate::Old;
        }
        if r.current_epoch().is_none() {
            let (_, actions) = self.note_epoch(robot, epoch);
            return Gate::Adopted(actions);
        }
        bump(&mut r.health.refused.unconfirmed_epoch);
        if r.candidate_epoch != Some(epoch) {
            tracing::info!(
                "robot {robot}: a message of epoch {epoch} (current {:?}); asking the robot before \
                 switching (messages of unconfirmed epochs are counted, not used)",
                r.current_epoch()
            );
            r.candidate_epoch = Some(epoch);
        }
        Gate::Refused(self.confirm(robot, now))
    }

    /// An info query to settle an unconfirmed epoch or info, unless one went out lately.
    fn confirm(&mut self, robot: &str, now: Instant) -> Vec<Action> {
        let retry = self.config.snapshot_retry;
        // At most one question per retry period, however many strays arrive.
        let recent = self.robots.get(robot).is_some_and(|r| {
            r.info_asked_at
                .is_some_and(|t| now.saturating_duration_since(t) < retry)
        });
        if recent {
            Vec::new()
        } else {
            self.query_info(robot, now)
        }
    }

    /// True when `stamp` (robot clock) is usable: not far in the future of the robot's clock.
    /// A refusal is counted; a rewind of the clock (the newest stamp was an outlier) drops the
    /// current path's poses stamped after it.
    fn stamp_ok(&mut self, robot: &str, stamp: f64, what: &str, now: Instant) -> bool {
        let Some(r) = self.robots.get_mut(robot) else {
            return false;
        };
        let allowance = r.clock.max_ahead_s();
        match r.clock.check(stamp, now) {
            Verdict::Accept => true,
            Verdict::Jumped { by_s } => {
                tracing::warn!("robot {robot}: its clock jumped {by_s:.1} s forward; following it");
                r.health.clock_jumps = r.clock.jumps.saturating_add(r.clock.rewinds);
                true
            }
            Verdict::Rewound { to } => {
                tracing::warn!(
                    "robot {robot}: its stamps are steadily behind the newest one; that one was an \
                     outlier (or the clock was set back): following the clock at {to:.3}"
                );
                r.health.clock_jumps = r.clock.jumps.saturating_add(r.clock.rewinds);
                let limit = to + allowance;
                if let Some(e) = r.current_epoch()
                    && let Some(t) = r.tracks.iter_mut().find(|t| t.epoch == e)
                {
                    let kept: Trajectory = t
                        .path
                        .poses()
                        .iter()
                        .filter(|p| p.timestamp <= limit)
                        .copied()
                        .collect();
                    t.path = kept;
                }
                self.emit(now, robot, EventKind::PathUpdated);
                true
            }
            Verdict::Refuse { ahead_s } => {
                bump(&mut r.health.refused.future_stamps);
                let text = format!(
                    "rescue/{robot}/{what}: stamp {stamp} is {ahead_s:.1} s beyond the robot's clock \
                     (+{allowance} s allowed); refused"
                );
                if r.health.refused.future_stamps == 1 {
                    tracing::warn!("{text} (further ones are only counted)");
                }
                r.health.last_error = Some(text);
                false
            }
        }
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
        bump(&mut r.health.resyncs);
        tracing::debug!("robot {robot}: resync ({reason:?})");
        self.emit(now, robot, EventKind::ResyncStarted(reason));
        vec![Action::QuerySnapshot {
            robot: robot.to_string(),
            query,
        }]
    }

    /// Repeats unanswered snapshot queries, settles info answers, re-checks conflicts; call it a
    /// few times a second.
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
                        && !r.capped(now)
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
        // One answer for a while: decide without waiting for a dead peer's timeout.
        let settle: Vec<(String, QueryId)> = self
            .robots
            .values()
            .filter_map(|r| {
                let q = r.info_query?;
                let old = r
                    .info_asked_at
                    .is_some_and(|t| now.saturating_duration_since(t) >= INFO_GRACE);
                (old && !r.info_answers.is_empty()).then(|| (r.id.clone(), q))
            })
            .collect();
        for (id, q) in settle {
            actions.extend(self.on_query_done(&id, Stream::Info, q, now));
        }
        // While two robots claim an id (or an epoch waits for confirmation), keep asking: the
        // conflict ends when only one answers.
        let recheck: Vec<String> = self
            .robots
            .values()
            .filter(|r| {
                (r.health.conflict.is_some() || r.candidate_epoch.is_some())
                    && r.health.present
                    && r.info_asked_at
                        .is_none_or(|t| now.saturating_duration_since(t) >= 2 * retry)
            })
            .map(|r| r.id.clone())
            .collect();
        for id in recheck {
            actions.extend(self.query_info(&id, now));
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
            // A camera frame alone never makes a robot appear (its info and map do): frames of a
            // robot this station does not know yet are dropped undecoded.
            if !self.robots.contains_key(robot) {
                return Vec::new();
            }
            let due = self.robots.get(robot).is_none_or(|r| r.camera_due(now));
            let sample = decode_camera_sample(payload, due);
            return self.on_camera(robot, payload.len(), sample, now);
        }
        let decoded = match stream {
            Stream::MapDelta => protocol::decode(stream, payload).map(Decoded::Delta),
            Stream::Pose => protocol::decode(stream, payload).map(Decoded::Pose),
            Stream::Scan => protocol::decode(stream, payload).map(Decoded::Scan),
            Stream::Odom => protocol::decode(stream, payload).map(Decoded::Odom),
            Stream::Info => protocol::decode(stream, payload).map(Decoded::Info),
            Stream::MapSnapshot
            | Stream::Path
            | Stream::Alive
            | Stream::CmdVel
            | Stream::Camera => Err(ProtocolError::Invalid {
                field: "key",
                what: format!("{} is not published, only queried", stream.suffix()),
            }),
        };
        self.deliver(robot, stream, payload.len(), decoded, now)
    }

    /// Health counts, then the decoded message's rule; garbage about a robot never heard of is
    /// counted as unattributed and creates no robot.
    fn deliver(
        &mut self,
        robot: &str,
        stream: Stream,
        len: usize,
        decoded: Result<Decoded, ProtocolError>,
        now: Instant,
    ) -> Vec<Action> {
        if !self.robots.contains_key(robot) {
            if let Err(e) = &decoded {
                if self.unattributed_errors == 0 {
                    tracing::warn!(
                        "ignoring an undecodable message about unknown robot {robot:?} on {}: {e} \
                         (further ones are counted)",
                        stream.suffix()
                    );
                }
                bump(&mut self.unattributed_errors);
                return Vec::new();
            }
            if !self.admit(robot, now) {
                return Vec::new();
            }
        }
        self.robot_mut(robot, now)
            .health
            .stream_mut(stream)
            .record(now, len);
        self.revision = self.revision.wrapping_add(1);
        let result = match decoded {
            Ok(Decoded::Delta(u)) => Ok(self.on_delta(robot, u, now)),
            Ok(Decoded::Snapshot(q, u)) => Ok(self.on_snapshot(robot, q, u, now)),
            Ok(Decoded::Pose(p)) => Ok(self.on_pose(robot, p, now)),
            Ok(Decoded::Path(q, p)) => Ok(self.on_path(robot, q, p, now)),
            Ok(Decoded::Scan(s)) => Ok(self.on_scan(robot, s, now)),
            Ok(Decoded::Odom(o)) => Ok(self.on_odom(robot, o, now)),
            Ok(Decoded::Info(i)) => self.on_info(robot, i, now),
            Ok(Decoded::InfoAnswer(q, replier, i)) => {
                self.on_info_answer(robot, q, replier, i, now)
            }
            Err(e) => Err(e),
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
        self.on_reply_from(robot, stream, query, None, payload, now)
    }

    /// A reply to one of our queries from the Zenoh session `replier` (when known): two
    /// different repliers answering for one robot are two robots claiming its id.
    pub fn on_reply_from(
        &mut self,
        robot: &str,
        stream: Stream,
        query: QueryId,
        replier: Option<String>,
        payload: &[u8],
        now: Instant,
    ) -> Vec<Action> {
        let decoded = match stream {
            Stream::MapSnapshot => {
                protocol::decode(stream, payload).map(|u| Decoded::Snapshot(query, u))
            }
            Stream::Path => protocol::decode(stream, payload).map(|p| Decoded::Path(query, p)),
            Stream::Info => {
                protocol::decode(stream, payload).map(|i| Decoded::InfoAnswer(query, replier, i))
            }
            _ => Err(ProtocolError::Invalid {
                field: "key",
                what: format!("{} is not a queryable", stream.suffix()),
            }),
        };
        self.deliver(robot, stream, payload.len(), decoded, now)
    }

    /// Counts a reply that came back on another key than the one asked (a peer answering for a
    /// robot it is not).
    pub fn on_wrong_reply_key(&mut self, robot: &str, asked: &str, got: &str, now: Instant) {
        if !self.robots.contains_key(robot) {
            return;
        }
        let r = self.robot_mut(robot, now);
        bump(&mut r.health.refused.wrong_reply_key);
        let text = format!("a reply to {asked} came on {got}: refused");
        if r.health.refused.wrong_reply_key == 1 {
            tracing::warn!("robot {robot}: {text} (further ones are counted)");
        }
        r.health.last_error = Some(text);
        self.revision = self.revision.wrapping_add(1);
    }

    /// The query `query` on `stream` is over: every answer is in (or it timed out).
    pub fn on_query_done(
        &mut self,
        robot: &str,
        stream: Stream,
        query: QueryId,
        now: Instant,
    ) -> Vec<Action> {
        if stream != Stream::Info {
            return Vec::new();
        }
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        if r.info_query != Some(query) {
            return Vec::new();
        }
        r.info_query = None;
        let answers = std::mem::take(&mut r.info_answers);
        self.decide_info(robot, answers, now)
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
        if r.candidate_epoch == Some(epoch) {
            r.candidate_epoch = None;
        }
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
            let qp = self.query_id();
            if let Some(r) = self.robots.get_mut(robot) {
                r.path_query = Some(qp);
            }
            actions.push(Action::QueryPath {
                robot: robot.to_string(),
                query: qp,
            });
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
        self.next_layer_id = self.next_layer_id.wrapping_add(1);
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
                tiles: None,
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

    /// A published `info` (or one decoded by another transport, e.g. a ROS 2 bridge). The first
    /// info of a robot is taken as it is; one that changes what the station knows (another epoch,
    /// another name or mapper) is only a reason to ask the robot itself.
    pub fn on_info(
        &mut self,
        robot: &str,
        info: RobotInfo,
        now: Instant,
    ) -> Result<Vec<Action>, ProtocolError> {
        if !self.admit(robot, now) {
            return Ok(Vec::new());
        }
        check_info_id(robot, &info)?;
        let Some(r) = self.robots.get_mut(robot) else {
            return Ok(Vec::new());
        };
        if r.info.as_ref() == Some(&info) {
            return Ok(Vec::new());
        }
        let first = r.info.is_none()
            && r.current_epoch().is_none_or(|e| e == info.epoch)
            && r.health.conflict.is_none();
        if first {
            return Ok(self.apply_info(robot, info, now));
        }
        if r.current_epoch() != Some(info.epoch) && !r.epochs.contains(&info.epoch) {
            return Ok(match self.gate(robot, info.epoch, now) {
                Gate::Refused(a) | Gate::Adopted(a) => a,
                Gate::Current | Gate::Old => Vec::new(),
            });
        }
        bump(&mut r.health.refused.unconfirmed_epoch);
        Ok(self.confirm(robot, now))
    }

    /// One answer to our info query `query`, from the Zenoh session `replier` when known.
    fn on_info_answer(
        &mut self,
        robot: &str,
        query: QueryId,
        replier: Option<String>,
        info: RobotInfo,
        now: Instant,
    ) -> Result<Vec<Action>, ProtocolError> {
        check_info_id(robot, &info)?;
        let Some(r) = self.robots.get_mut(robot) else {
            return Ok(Vec::new());
        };
        if r.info_query != Some(query) {
            tracing::debug!("robot {robot}: ignoring an answer to an old info query");
            return Ok(Vec::new());
        }
        r.info_answers.push((replier, info));
        // A second claimant is a conflict at once; one answer waits for the query to end.
        if claimants(&r.info_answers).len() > 1 {
            let answers = std::mem::take(&mut r.info_answers);
            r.info_query = None;
            return Ok(self.decide_info(robot, answers, now));
        }
        Ok(Vec::new())
    }

    /// Settles an info query: one claimant confirms its info (and its epoch, if the robot's token
    /// is there); two or more are a conflict, shown and not followed.
    fn decide_info(
        &mut self,
        robot: &str,
        answers: Vec<(Option<String>, RobotInfo)>,
        now: Instant,
    ) -> Vec<Action> {
        let distinct = claimants(&answers);
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        match distinct.as_slice() {
            [] => Vec::new(),
            [info] => {
                let info = (*info).clone();
                if let Some(c) = r.health.conflict.take() {
                    tracing::info!(
                        "robot {robot}: conflict over ({}); one robot answers now",
                        c.describe()
                    );
                    self.emit(now, robot, EventKind::Conflict { claimants: 1 });
                }
                let Some(r) = self.robots.get_mut(robot) else {
                    return Vec::new();
                };
                let epoch = info.epoch;
                let known = r.epochs.contains(&epoch);
                if known && r.current_epoch() != Some(epoch) {
                    // It says it is in an epoch that ended: nothing to follow.
                    return Vec::new();
                }
                if !known && r.current_epoch().is_some() && !r.health.present {
                    // A new epoch needs the robot's liveliness token too: wait for it.
                    r.candidate_epoch = Some(epoch);
                    return Vec::new();
                }
                if r.candidate_epoch.is_some_and(|c| c != epoch) {
                    tracing::info!(
                        "robot {robot}: its own info says epoch {epoch}; messages of epoch {:?} were strays",
                        r.candidate_epoch
                    );
                    r.candidate_epoch = None;
                }
                self.apply_info(robot, info, now)
            }
            many => {
                let mut epochs: Vec<u64> = many.iter().map(|i| i.epoch).collect();
                epochs.sort_unstable();
                epochs.dedup();
                let conflict = IdConflict {
                    claimants: many.len(),
                    epochs,
                };
                if r.health.conflict.as_ref() != Some(&conflict) {
                    tracing::warn!(
                        "robot {robot}: CONFLICT, {}; keeping what the station had, not switching \
                         between them (give each robot its own --robot-id)",
                        conflict.describe()
                    );
                    r.health.last_error = Some(format!("conflict: {}", conflict.describe()));
                    r.health.conflict = Some(conflict);
                    self.emit(
                        now,
                        robot,
                        EventKind::Conflict {
                            claimants: many.len(),
                        },
                    );
                }
                Vec::new()
            }
        }
    }

    /// Takes `info` as the robot's own: its epoch becomes current if new.
    fn apply_info(&mut self, robot: &str, info: RobotInfo, now: Instant) -> Vec<Action> {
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
        actions
    }

    /// Refuses an update that would grow the robot's map beyond its caps: its tiles over all
    /// layers, or the extent of the layer at `index` (a new one when `None`).
    fn cap_check(&self, robot: &str, index: Option<usize>, u: &MapUpdate) -> Result<(), String> {
        let Some(r) = self.robots.get(robot) else {
            return Ok(());
        };
        let layer = index.and_then(|k| r.layers.get(k));
        let fresh = u
            .tiles
            .iter()
            .filter(|t| {
                layer.is_none_or(|l| l.grid().tile(TileIndex { tx: t.tx, ty: t.ty }).is_none())
            })
            .count();
        let total = r.tile_count().saturating_add(fresh);
        if total > self.config.max_tiles_per_robot {
            return Err(format!(
                "{total} tiles would exceed the robot's cap of {} (64 × 64 cells each)",
                self.config.max_tiles_per_robot
            ));
        }
        let mut b = layer.and_then(|l| l.tiles);
        for t in &u.tiles {
            b = Some(TileBox::with(b, t.tx, t.ty));
        }
        if let Some(b) = b
            && b.span() > self.config.max_extent_tiles
        {
            return Err(format!(
                "the map would span {} tiles ({} cells), more than the cap of {} tiles",
                b.span(),
                b.span().saturating_mul(i64::from(TILE_SIZE)),
                self.config.max_extent_tiles
            ));
        }
        Ok(())
    }

    fn apply_to_mirror(
        &mut self,
        robot: &str,
        index: usize,
        u: &MapUpdate,
        now: Instant,
    ) -> Result<u64, ApplyError> {
        self.cap_check(robot, Some(index), u)
            .map_err(ApplyError::Capped)?;
        let Some(r) = self.robots.get_mut(robot) else {
            return Err("unknown robot".to_string().into());
        };
        let Some(layer) = r.layers.get_mut(index) else {
            return Err("unknown layer".to_string().into());
        };
        let LayerGrid::Mirror { grid, max_belief } = &mut layer.grid else {
            return Err("not a mirror".to_string().into());
        };
        u.apply_to(grid)
            .map_err(|e| ApplyError::Invalid(e.to_string()))?;
        *max_belief = u.max_belief;
        for t in &u.tiles {
            layer.tiles = Some(TileBox::with(layer.tiles, t.tx, t.ty));
        }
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
    ) -> Result<usize, ApplyError> {
        self.cap_check(robot, None, u).map_err(ApplyError::Capped)?;
        let grid = BeliefGrid::new(u.resolution).map_err(|e| ApplyError::Invalid(e.to_string()))?;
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

    /// Counts a failed application: a capped map backs off (no snapshot queries for a while, so
    /// a flood cannot make the station fetch huge maps over and over); anything else is a bad
    /// message. Returns true for the latter (the mirror may need a resync).
    fn apply_failed(&mut self, robot: &str, e: ApplyError, now: Instant) -> bool {
        match e {
            ApplyError::Invalid(what) => {
                self.count_apply_error(robot, &what, now);
                true
            }
            ApplyError::Capped(what) => {
                let backoff = self.config.cap_backoff;
                let r = self.robot_mut(robot, now);
                bump(&mut r.health.refused.map_cap);
                if r.health.refused.map_cap == 1 {
                    tracing::warn!(
                        "robot {robot}: map update refused: {what} (further refusals are counted)"
                    );
                }
                r.health.last_error = Some(format!("map update refused: {what}"));
                r.capped_until = Some(now + backoff);
                if matches!(r.sync, SyncState::Resync { .. }) {
                    r.sync = SyncState::Idle;
                }
                false
            }
        }
    }

    /// A decoded, validated `map/delta`.
    pub fn on_delta(&mut self, robot: &str, u: MapUpdate, now: Instant) -> Vec<Action> {
        if !self.admit(robot, now) {
            return Vec::new();
        }
        let max_tiles = self.config.max_tiles_per_delta;
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        if u.tiles.len() > max_tiles {
            bump(&mut r.health.refused.tiles_per_message);
            let text = format!(
                "rescue/{robot}/map/delta: {} tiles in one delta, at most {max_tiles}; refused",
                u.tiles.len()
            );
            if r.health.refused.tiles_per_message == 1 {
                tracing::warn!("{text} (further ones are counted)");
            }
            r.health.last_error = Some(text);
            return Vec::new();
        }
        if r.frozen() {
            bump(&mut r.health.refused.conflicting);
            return Vec::new();
        }
        let mut actions = match self.gate(robot, u.epoch, now) {
            Gate::Current => Vec::new(),
            Gate::Adopted(a) => a,
            Gate::Old => {
                if let Some(r) = self.robots.get_mut(robot) {
                    bump(&mut r.health.stale_deltas);
                }
                return Vec::new();
            }
            Gate::Refused(a) => return a,
        };
        self.decide_onboard(robot, true, now);
        let stale_threshold = self.config.stale_resync_threshold;
        let buffer_limit = self.config.resync_buffer_limit;
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        if let SyncState::Resync { buffered, .. } = &mut r.sync {
            if buffered.len() < buffer_limit {
                buffered.push(u);
            }
            return actions;
        }
        let capped = r.capped(now);
        match r.mirror_index(u.epoch) {
            Some(k) => {
                let have = r.layers[k].version();
                if u.base_version == have {
                    r.consecutive_stale = 0;
                    r.sync = SyncState::Synced;
                    match self.apply_to_mirror(robot, k, &u, now) {
                        Ok(_) => {
                            if let Some(r) = self.robots.get_mut(robot) {
                                bump(&mut r.health.deltas_applied);
                            }
                        }
                        Err(e) => {
                            if self.apply_failed(robot, e, now) {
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
                        }
                    }
                } else if u.version <= have {
                    bump(&mut r.health.stale_deltas);
                    r.consecutive_stale = r.consecutive_stale.saturating_add(1);
                    if r.consecutive_stale >= stale_threshold && !capped {
                        actions.extend(self.start_resync(
                            robot,
                            ResyncReason::StaleDeltas,
                            now,
                            Vec::new(),
                        ));
                    }
                } else if capped {
                    // The map is at its cap: no resync (its snapshot would be refused too).
                    bump(&mut r.health.refused.map_cap);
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
                    bump(&mut r.health.deltas_applied);
                    if let Err(e) = self.mirror_from(robot, &u, " (after reset)", now) {
                        self.apply_failed(robot, e, now);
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
                match self.mirror_from(robot, &u, "", now) {
                    Ok(_) => {
                        if let Some(r) = self.robots.get_mut(robot) {
                            bump(&mut r.health.deltas_applied);
                        }
                    }
                    Err(e) => {
                        self.apply_failed(robot, e, now);
                    }
                }
            }
            None if capped => bump(&mut r.health.refused.map_cap),
            None => {
                let reason = if r.epochs.len() > 1 {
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
        if !self.admit(robot, now) {
            return Vec::new();
        }
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        let waiting = matches!(&r.sync, SyncState::Resync { query: q, .. } if *q == query);
        if !waiting {
            // An answer to a query we no longer wait for: the mirror has moved on.
            tracing::debug!("robot {robot}: ignoring a snapshot reply to an old query");
            return Vec::new();
        }
        if r.frozen() {
            bump(&mut r.health.refused.conflicting);
            return Vec::new();
        }
        let mut actions = match self.gate(robot, u.epoch, now) {
            Gate::Current => Vec::new(),
            Gate::Adopted(a) => a,
            Gate::Old => {
                tracing::warn!(
                    "robot {robot}: snapshot of ended epoch {} ignored; still waiting",
                    u.epoch
                );
                return Vec::new();
            }
            // Not confirmed: keep waiting (the query is repeated); the info answer decides.
            Gate::Refused(a) => return a,
        };
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        let buffered = match &mut r.sync {
            SyncState::Resync { buffered, .. } => std::mem::take(buffered),
            _ => Vec::new(),
        };
        self.decide_onboard(robot, true, now);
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
                self.apply_failed(robot, e, now);
                if let Some(r) = self.robots.get_mut(robot) {
                    r.sync = SyncState::Idle;
                }
                return actions;
            }
        };
        if let Some(r) = self.robots.get_mut(robot) {
            r.sync = SyncState::Synced;
            r.capped_until = None;
            bump(&mut r.health.snapshots_applied);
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
                match self.apply_to_mirror(robot, index, &d, now) {
                    Ok(_) => {
                        if let Some(r) = self.robots.get_mut(robot) {
                            bump(&mut r.health.deltas_applied);
                        }
                    }
                    Err(e) => {
                        self.apply_failed(robot, e, now);
                        break;
                    }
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
        if !self.admit(robot, now) {
            return Vec::new();
        }
        let actions = match self.gate(robot, p.epoch, now) {
            Gate::Current => Vec::new(),
            Gate::Adopted(a) => a,
            Gate::Old => return Vec::new(),
            Gate::Refused(a) => return a,
        };
        if !self.stamp_ok(robot, p.timestamp, "pose", now) {
            return actions;
        }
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
        if !self.admit(robot, now) {
            return Vec::new();
        }
        let Some(r) = self.robots.get_mut(robot) else {
            return Vec::new();
        };
        if r.path_query != Some(query) {
            return Vec::new();
        }
        r.path_query = None;
        let actions = match self.gate(robot, p.epoch, now) {
            Gate::Current => Vec::new(),
            Gate::Adopted(a) => a,
            Gate::Old | Gate::Refused(_) => return Vec::new(),
        };
        // Poses far in the future of the robot's clock are dropped (counted), the rest kept.
        let mut poses = p.poses;
        if let Some(last) = poses.last().map(|q| q.timestamp)
            && self
                .robots
                .get(robot)
                .is_some_and(|r| r.clock.limit(now).is_none())
        {
            // Nothing heard yet: the reply sets the clock.
            self.stamp_ok(robot, last, "path", now);
        }
        let Some(r) = self.robots.get_mut(robot) else {
            return actions;
        };
        if let Some(limit) = r.clock.limit(now) {
            let before = poses.len();
            poses.retain(|q| q.timestamp <= limit);
            let dropped = (before - poses.len()) as u64;
            if dropped > 0 {
                r.health.refused.future_stamps =
                    r.health.refused.future_stamps.saturating_add(dropped);
                r.health.last_error = Some(format!(
                    "rescue/{robot}/path: {dropped} poses stamped beyond the robot's clock; refused"
                ));
            }
        }
        let t = r.track_mut(p.epoch);
        // The reply is the robot's whole path up to some instant; keep what we received after it.
        let last = poses.last().map(|q| q.timestamp);
        let mut merged: Trajectory = poses.iter().copied().collect();
        for q in t.path.poses() {
            if last.is_none_or(|l| q.timestamp > l) {
                merged.push(q.timestamp, q.pose);
            }
        }
        if !poses.is_empty() {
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
        self.revision = self.revision.wrapping_add(1);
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
        // Only the current run's frames: a camera frame never adopts an epoch (the robot's info
        // confirms one), so a stray frame cannot detach the real robot.
        if r.current_epoch() != Some(sample.msg.epoch) {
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
        if !self.admit(robot, now) {
            return Vec::new();
        }
        let actions = match self.gate(robot, o.epoch, now) {
            Gate::Current => Vec::new(),
            Gate::Adopted(a) => a,
            Gate::Old => return Vec::new(),
            Gate::Refused(a) => return a,
        };
        if self.stamp_ok(robot, o.reading.timestamp, "odom", now)
            && let Some(r) = self.robots.get_mut(robot)
        {
            r.last_odom = Some(o);
        }
        actions
    }

    /// A decoded, validated `scan`.
    pub fn on_scan(&mut self, robot: &str, s: ScanMsg, now: Instant) -> Vec<Action> {
        if !self.admit(robot, now) {
            return Vec::new();
        }
        let actions = match self.gate(robot, s.epoch, now) {
            Gate::Current => Vec::new(),
            Gate::Adopted(a) => a,
            Gate::Old => return Vec::new(),
            Gate::Refused(a) => return a,
        };
        if !self.stamp_ok(robot, s.timestamp, "scan", now) {
            return actions;
        }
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
        let (config, correction, match_config) = (
            self.config.fallback_mapper,
            self.config.pose_correction,
            self.config.scan_match,
        );
        let index = self.robots.get(robot).and_then(|r| {
            r.layers
                .iter()
                .rposition(|l| l.live && l.kind == LayerKind::Fallback && l.epoch == s.epoch)
        });
        // The tiles this scan may touch: around the sensor, out to the mapper's reliable range.
        let cell = s.sensor_pose_in_map;
        let reach = (config.reliable_distance / (config.resolution * f64::from(TILE_SIZE)))
            .ceil()
            .clamp(0.0, 1024.0) as i32
            + 1;
        let (cx, cy) = (
            (cell.x / (config.resolution * f64::from(TILE_SIZE))).floor(),
            (cell.y / (config.resolution * f64::from(TILE_SIZE))).floor(),
        );
        let lim =
            f64::from(crate::mapping::grid::MAX_CELL_INDEX >> crate::mapping::grid::TILE_SHIFT);
        if !(cx.abs() < lim && cy.abs() < lim) {
            // Out of the grid's range: the mapper would drop it anyway.
            return;
        }
        let (tx, ty) = (cx as i32, cy as i32);
        let existing = index.and_then(|k| self.robots.get(robot).and_then(|r| r.layers.get(k)));
        let b = TileBox::with(
            Some(TileBox::with(
                existing.and_then(|l| l.tiles),
                tx - reach,
                ty - reach,
            )),
            tx + reach,
            ty + reach,
        );
        let full = self
            .robots
            .get(robot)
            .is_some_and(|r| r.tile_count() >= self.config.max_tiles_per_robot);
        if full || b.span() > self.config.max_extent_tiles {
            let what = if full {
                format!(
                    "the robot's maps hold {} tiles already",
                    self.config.max_tiles_per_robot
                )
            } else {
                format!(
                    "a scan at ({:.0}, {:.0}) m would make the map span {} tiles (cap {})",
                    cell.x,
                    cell.y,
                    b.span(),
                    self.config.max_extent_tiles
                )
            };
            self.apply_failed(robot, ApplyError::Capped(what), now);
            return;
        }
        let index = match index {
            Some(k) => k,
            None => {
                let mapper = match CorrectedMapper::new(config, correction, match_config) {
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
                    LayerGrid::Fallback(Box::new(FallbackLayer::new(mapper))),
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
        layer.tiles = Some(b);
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
        if !self.robots.contains_key(robot) {
            bump(&mut self.unattributed_errors);
            return;
        }
        let r = self.robot_mut(robot, now);
        if r.health.dropped_overload == 0 {
            tracing::warn!(
                "robot {robot}: station cannot keep up, dropping link messages (counted)"
            );
        }
        bump(&mut r.health.dropped_overload);
    }

    /// Counts a message the link dropped because this robot already had too many bytes queued.
    pub fn on_queue_full(&mut self, robot: &str, n: u64, now: Instant) {
        if !self.robots.contains_key(robot) {
            self.unattributed_errors = self.unattributed_errors.saturating_add(n);
            return;
        }
        let r = self.robot_mut(robot, now);
        if r.health.refused.queue_bytes == 0 {
            tracing::warn!(
                "robot {robot}: too many bytes queued for the station, dropping its messages (counted)"
            );
        }
        r.health.refused.queue_bytes = r.health.refused.queue_bytes.saturating_add(n);
    }

    /// When the robot was first heard of.
    pub fn first_seen(&self, robot: &str) -> Option<Instant> {
        self.robots.get(robot).map(|r| r.first_seen)
    }

    /// `graph` fallback layers whose poses moved since their grid was drawn: the redraws to run
    /// off this state's lock (paced per layer, one out at a time), for
    /// [`StationState::install_rebuild`].
    pub fn take_rebuild_jobs(&mut self, now: Instant) -> Vec<(String, LayerId, RebuildJob)> {
        let mut jobs = Vec::new();
        for (id, r) in &mut self.robots {
            for layer in &mut r.layers {
                if let LayerGrid::Fallback(f) = &mut layer.grid
                    && let Some(job) = f.take_rebuild_job(now)
                {
                    jobs.push((id.clone(), layer.id, job));
                }
            }
        }
        jobs
    }

    /// Installs a redraw of a fallback layer made off the lock (see
    /// [`StationState::take_rebuild_jobs`]); a `None` grid means the redraw was lost. A layer
    /// that is gone meanwhile is skipped.
    pub fn install_rebuild(
        &mut self,
        robot: &str,
        layer_id: LayerId,
        rebuilt: Option<RebuiltGrid>,
        now: Instant,
    ) {
        let Some(layer) = self
            .robots
            .get_mut(robot)
            .and_then(|r| r.layers.iter_mut().find(|l| l.id == layer_id))
        else {
            return;
        };
        let LayerGrid::Fallback(f) = &mut layer.grid else {
            return;
        };
        let Some(rebuilt) = rebuilt else {
            f.rebuild_lost();
            return;
        };
        if f.install(rebuilt) {
            let version = f.grid().version();
            self.emit(
                now,
                robot,
                EventKind::LayerUpdated {
                    layer: layer_id,
                    kind: LayerKind::Fallback,
                    version,
                    scan_seq: None,
                },
            );
        }
    }

    /// Ends every fallback layer's run on this thread: in `graph` mode the final optimisation and
    /// redraw (for headless use: `map --connect --fallback` before it writes the map).
    pub fn finish_fallback_layers(&mut self) {
        for r in self.robots.values_mut() {
            for layer in &mut r.layers {
                if let LayerGrid::Fallback(f) = &mut layer.grid {
                    f.finish();
                }
            }
        }
        self.revision = self.revision.wrapping_add(1);
    }
}

#[cfg(test)]
mod tests;

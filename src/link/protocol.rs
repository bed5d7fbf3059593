//! The link vocabulary: key expressions, message structs and their wire codec.
//!
//! Every payload is one version byte ([`PROTOCOL_VERSION`]) followed by the message in postcard
//! (serde). Decoding checks the frame size for its stream before touching the bytes, refuses
//! trailing bytes, and validates every number a receiver would act on (finite poses, tile indices in
//! range, run lengths covering exactly one tile), so a malformed frame is an error value, never a
//! panic or a huge allocation. The format is documented in docs/PROTOCOL.md.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::mapping::geometry::Pose2;
use crate::mapping::grid::{
    BeliefGrid, GridDelta, MAX_CELL_INDEX, TILE_CELLS, TILE_SHIFT, TileData, TileIndex,
};
use crate::mapping::mapper::MapperConfig;
use crate::mapping::scan::{LaserScan, OdometryReading};
use crate::mapping::trajectory::{TimedPose, Trajectory};

/// Version byte that starts every payload. Bump it for any incompatible change.
pub const PROTOCOL_VERSION: u8 = 1;
/// First chunk of every key.
pub const KEY_PREFIX: &str = "rescue";
/// Longest robot id accepted (it is a key chunk, shown in the UI and used in file names).
pub const MAX_ROBOT_ID_LEN: usize = 64;
/// Most tiles one map message may carry (≈ 0.17 km² at 5 cm cells); bounds the decoded size.
pub const MAX_TILES_PER_MESSAGE: usize = 16_384;
/// Largest map message (`map/delta`, a `map/snapshot` reply). A whole tile run-length encodes to
/// 16 KiB at worst but a mapped one to 1-3 KiB, so this carries a building-scale map (4000 × 4000
/// cells: 3969 tiles) with room to spare, while one hostile frame cannot make a receiver buffer
/// a quarter of a gigabyte.
pub const MAX_MAP_FRAME_BYTES: usize = 64 * 1024 * 1024;
/// Highest map version accepted: a robot publishing ten deltas a second would need almost a
/// million years to get there, and counting on from it can never overflow.
pub const MAX_MAP_VERSION: u64 = 1 << 48;
/// Largest payload of any stream, which Zenoh's own maximum message size is set to on every
/// link session (its default, 1 GiB, would let a peer make us reassemble far more than the
/// protocol ever accepts): the largest per-stream limit of [`Stream::max_frame_bytes`] or a
/// camera frame, plus room for Zenoh's own framing.
pub const MAX_MESSAGE_BYTES: usize = {
    let mut max = MAX_CAMERA_FRAME_BYTES;
    let mut k = 0;
    while k < Stream::ALL.len() {
        let m = Stream::ALL[k].max_frame_bytes();
        if m > max {
            max = m;
        }
        k += 1;
    }
    max + 64 * 1024
};
/// Most beams one scan may carry.
pub const MAX_BEAMS: usize = 8_192;
/// Most poses a path reply may carry (≈ 90 h at 3 Hz).
pub const MAX_PATH_POSES: usize = 1_000_000;
/// Longest free-text field (names, models).
pub const MAX_TEXT_LEN: usize = 256;
/// A `cmd_vel` linear speed beyond this (m/s, either sign) is refused as absurd, not clamped: no
/// rescue robot drives that fast, so such a value is a bug or an attack. Below it, the robot clamps
/// to its own limits.
pub const MAX_CMD_LINEAR: f64 = 10.0;
/// A `cmd_vel` turn rate beyond this (rad/s, either sign) is refused as absurd.
pub const MAX_CMD_ANGULAR: f64 = 20.0;
/// Largest `camera` payload (a 320×240 JPEG is 10–30 KiB; this leaves room for 640×480).
pub const MAX_CAMERA_FRAME_BYTES: usize = 256 * 1024;
/// Largest camera image side, pixels.
pub const MAX_CAMERA_SIDE: u32 = 4096;

/// The streams (key suffixes) of one robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Stream {
    /// `info`: robot name, sensor and mapper config (publication and queryable).
    Info,
    /// `map/delta`: tiles changed since the previous delta (reliable).
    MapDelta,
    /// `map/snapshot`: queryable, the full grid.
    MapSnapshot,
    /// `pose`: timestamped sensor pose.
    Pose,
    /// `path`: queryable, every pose of the current epoch.
    Path,
    /// `scan`: laser scans (latest value, may be dropped).
    Scan,
    /// `odom`: wheel odometry and compass (latest value, may be dropped).
    Odom,
    /// `alive`: the liveliness token (presence); carries no payload.
    Alive,
    /// `cmd_vel`: velocity set-points from a station to the robot (teleoperation).
    CmdVel,
    /// `camera`: the robot's forward camera, compressed frames (latest value, may be dropped).
    Camera,
}

impl Stream {
    /// Every stream, in key order.
    pub const ALL: [Stream; 10] = [
        Stream::Info,
        Stream::MapDelta,
        Stream::MapSnapshot,
        Stream::Pose,
        Stream::Path,
        Stream::Scan,
        Stream::Odom,
        Stream::Alive,
        Stream::CmdVel,
        Stream::Camera,
    ];

    /// The key suffix after `rescue/<robot_id>/`.
    pub fn suffix(self) -> &'static str {
        match self {
            Stream::Info => "info",
            Stream::MapDelta => "map/delta",
            Stream::MapSnapshot => "map/snapshot",
            Stream::Pose => "pose",
            Stream::Path => "path",
            Stream::Scan => "scan",
            Stream::Odom => "odom",
            Stream::Alive => "alive",
            Stream::CmdVel => "cmd_vel",
            Stream::Camera => "camera",
        }
    }

    /// The stream a key suffix names.
    pub fn from_suffix(suffix: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.suffix() == suffix)
    }

    /// Largest payload accepted on this stream, checked before decoding.
    pub const fn max_frame_bytes(self) -> usize {
        match self {
            Stream::Info => 16 * 1024,
            Stream::MapDelta | Stream::MapSnapshot => MAX_MAP_FRAME_BYTES,
            Stream::Pose | Stream::Odom => 256,
            Stream::Path => 64 + MAX_PATH_POSES * 40,
            Stream::Scan => 256 + MAX_BEAMS * 5,
            Stream::Alive => 0,
            // seq + timestamp + two f64: 29 bytes at most; room for a future field or two.
            Stream::CmdVel => 64,
            Stream::Camera => MAX_CAMERA_FRAME_BYTES,
        }
    }

    /// Short label for logs and the UI.
    pub fn label(self) -> &'static str {
        self.suffix()
    }
}

/// The key of one stream of one robot: `rescue/<robot_id>/<suffix>`.
pub fn key(robot_id: &str, stream: Stream) -> String {
    format!("{KEY_PREFIX}/{robot_id}/{}", stream.suffix())
}

/// The key expression matching one stream of every robot (`rescue/*/<suffix>`), or of one robot.
pub fn key_expr(robot_id: Option<&str>, stream: Stream) -> String {
    key(robot_id.unwrap_or("*"), stream)
}

/// Splits a key into robot id and stream; `None` for keys outside the vocabulary.
pub fn parse_key(key: &str) -> Option<(&str, Stream)> {
    let rest = key.strip_prefix(KEY_PREFIX)?.strip_prefix('/')?;
    let (robot_id, suffix) = rest.split_once('/')?;
    validate_robot_id(robot_id).ok()?;
    Some((robot_id, Stream::from_suffix(suffix)?))
}

/// Checks a robot id: 1–64 characters of `A–Z a–z 0–9 _ -` (it becomes a key chunk, so no `/`, `*`,
/// `$`, `?` or `#`).
pub fn validate_robot_id(id: &str) -> Result<(), ProtocolError> {
    let ok = !id.is_empty()
        && id.len() <= MAX_ROBOT_ID_LEN
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(ProtocolError::BadRobotId(id.chars().take(80).collect()))
    }
}

/// Why a frame was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// No bytes at all.
    #[error("empty payload")]
    Empty,
    /// A version byte this build does not speak.
    #[error("protocol version {found} is not supported (this build speaks {PROTOCOL_VERSION})")]
    Version {
        /// The byte found.
        found: u8,
    },
    /// More bytes than the stream allows.
    #[error("{len} bytes exceed the {max}-byte limit of this stream")]
    TooLarge {
        /// Payload length.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// postcard could not decode the body.
    #[error("undecodable body: {0}")]
    Body(String),
    /// Bytes left over after the message.
    #[error("{0} trailing bytes after the message")]
    Trailing(usize),
    /// Decoded, but a field makes no sense; names the field.
    #[error("invalid {field}: {what}")]
    Invalid {
        /// Which field.
        field: &'static str,
        /// What is wrong with it.
        what: String,
    },
    /// A robot id that cannot be a key chunk.
    #[error("robot id {0:?} is not 1-64 characters of A-Z a-z 0-9 _ -")]
    BadRobotId(String),
    /// Encoding failed (only for values that cannot be serialised).
    #[error("cannot encode: {0}")]
    Encode(String),
}

fn invalid(field: &'static str, what: impl Into<String>) -> ProtocolError {
    ProtocolError::Invalid {
        field,
        what: what.into(),
    }
}

/// The laser as the robot describes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorInfo {
    /// Model name, e.g. "Hokuyo PB9-11".
    pub model: String,
    /// Beams per scan.
    pub beams: u32,
    /// Angle of the first beam relative to the sensor heading, radians.
    pub angle_min: f64,
    /// Angle between beams, radians.
    pub angle_increment: f64,
    /// Longest reading the sensor reports, metres.
    pub max_range_m: f64,
    /// Range beyond which readings are unreliable, metres.
    pub reliable_range_m: f64,
    /// Nominal scan rate, Hz.
    pub rate_hz: f64,
    /// Sensor mounting pose in the robot frame (`robot_from_sensor`).
    pub robot_from_sensor: Pose2,
}

/// `rescue/<id>/info`: who the robot is and how it maps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotInfo {
    /// The id in the keys.
    pub robot_id: String,
    /// Display name.
    pub name: String,
    /// True for a simulated robot.
    pub simulated: bool,
    /// The run (epoch) this robot is in; a restart with a fresh map takes a new epoch.
    pub epoch: u64,
    /// True when the robot runs its own mapper and publishes `map/delta`; false for robots that send
    /// only scans and odometry (the station maps them with its fallback mapper).
    pub onboard_mapper: bool,
    /// The laser.
    pub sensor: SensorInfo,
    /// The onboard mapper's numbers, when it has one.
    pub mapper: Option<MapperConfig>,
    /// Free text: software and version.
    pub software: String,
}

/// The cells of one tile in a map message.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TileCells {
    /// All 4096 cells, run-length encoded as in session files: `(u16 count, i16 value)`
    /// little-endian pairs covering the tile row-major (see [`crate::session::rle_encode`]).
    Rle(Vec<u8>),
    /// Only the cells that differ from the tile at the update's `base_version` (a tile the
    /// receiver does not have yet counts as all zeros): pairs of LEB128 varints `(gap, zigzag(value))`
    /// where `gap` is the cell offset minus the previous changed offset (the first counts from 0;
    /// offsets strictly increase). Valid only on top of exactly `base_version`, which the station's
    /// delta rule guarantees.
    Patch(Vec<u8>),
}

/// One tile of a map message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WireTile {
    /// Tile column (cells `i ∈ [64·tx, 64·tx+64)`).
    pub tx: i32,
    /// Tile row.
    pub ty: i32,
    /// The tile's change stamp in the robot's grid.
    pub version: u64,
    /// Its cells.
    pub cells: TileCells,
}

fn push_varint(out: &mut Vec<u8>, mut v: u32) {
    loop {
        let b = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

fn read_varint(bytes: &[u8], pos: &mut usize) -> Option<u32> {
    let mut v: u32 = 0;
    for shift in [0u32, 7, 14, 21, 28] {
        let b = *bytes.get(*pos)?;
        *pos += 1;
        v |= u32::from(b & 0x7f).checked_shl(shift)?;
        if b & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

/// Encodes the cells of `new` that differ from `old` as a [`TileCells::Patch`] body.
pub fn encode_patch(old: &[i16], new: &[i16]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut last = 0usize;
    for (k, (&a, &b)) in old.iter().zip(new).enumerate() {
        if a != b {
            push_varint(&mut out, (k - last) as u32);
            last = k;
            let v = i32::from(b);
            push_varint(&mut out, ((v << 1) ^ (v >> 31)) as u32);
        }
    }
    out
}

/// Applies a patch body to a tile's cells; `Err` names what is wrong, leaving `cells` unchanged.
pub fn apply_patch(cells: &mut [i16], patch: &[u8]) -> Result<(), String> {
    let changes = decode_patch(patch)?;
    for (k, v) in changes {
        match cells.get_mut(k) {
            Some(c) => *c = v,
            None => return Err(format!("cell offset {k} outside the tile")),
        }
    }
    Ok(())
}

fn decode_patch(patch: &[u8]) -> Result<Vec<(usize, i16)>, String> {
    let mut out = Vec::new();
    let mut pos = 0;
    let mut offset: Option<usize> = None;
    while pos < patch.len() {
        let gap = read_varint(patch, &mut pos).ok_or("truncated or overlong varint")? as usize;
        let z = read_varint(patch, &mut pos).ok_or("truncated or overlong varint")?;
        let k = match offset {
            None => gap,
            Some(_) if gap == 0 => return Err("repeated cell offset".into()),
            Some(o) => o + gap,
        };
        if k >= TILE_CELLS {
            return Err(format!("cell offset {k} outside the tile"));
        }
        let v = ((z >> 1) as i32) ^ -((z & 1) as i32);
        let v = i16::try_from(v).map_err(|_| format!("value {v} outside i16"))?;
        out.push((k, v));
        offset = Some(k);
    }
    Ok(out)
}

/// `rescue/<id>/map/delta` (and, with `base_version` 0 and whole tiles, the `map/snapshot`
/// reply): the tiles of the robot's grid that changed after `base_version`, as they are at
/// `version`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapUpdate {
    /// The robot's epoch.
    pub epoch: u64,
    /// Version the receiver must hold for this update to apply (0 = from an empty grid).
    pub base_version: u64,
    /// Version of the robot's grid once applied.
    pub version: u64,
    /// Cell size in metres.
    pub resolution: f64,
    /// The belief bound of the robot's mapper (for shading).
    pub max_belief: i16,
    /// Changed tiles, sorted by `(ty, tx)`, each at most once.
    pub tiles: Vec<WireTile>,
}

impl MapUpdate {
    /// An update with whole tiles (a snapshot when `delta` is `changes_since(0)`).
    pub fn from_delta(epoch: u64, max_belief: i16, delta: &GridDelta) -> MapUpdate {
        Self::build(epoch, max_belief, delta, None)
    }

    /// An update whose tiles are patches against `base` (the grid at `delta.from_version`), or
    /// whole tiles where that is smaller.
    pub fn from_delta_against(
        epoch: u64,
        max_belief: i16,
        delta: &GridDelta,
        base: &BeliefGrid,
    ) -> MapUpdate {
        Self::build(epoch, max_belief, delta, Some(base))
    }

    fn build(
        epoch: u64,
        max_belief: i16,
        delta: &GridDelta,
        base: Option<&BeliefGrid>,
    ) -> MapUpdate {
        let zeros = [0i16; TILE_CELLS];
        let tiles = delta
            .tiles
            .iter()
            .map(|t| {
                let rle = crate::session::rle_encode(&t.cells);
                let cells = match base {
                    Some(b) => {
                        let old = b.tile(t.index).map_or(&zeros, |x| x.cells());
                        let patch = encode_patch(old, &t.cells);
                        if patch.len() < rle.len() {
                            TileCells::Patch(patch)
                        } else {
                            TileCells::Rle(rle)
                        }
                    }
                    None => TileCells::Rle(rle),
                };
                WireTile {
                    tx: t.index.tx,
                    ty: t.index.ty,
                    version: t.version,
                    cells,
                }
            })
            .collect();
        MapUpdate {
            epoch,
            base_version: delta.from_version,
            version: delta.to_version,
            resolution: delta.resolution,
            max_belief,
            tiles,
        }
    }

    /// True when this applies to an empty grid.
    pub fn is_snapshot(&self) -> bool {
        self.base_version == 0
    }

    /// The whole tiles this update sets on top of `base` (which must be the receiver's grid at
    /// `base_version`; tiles it lacks count as zeros).
    pub fn to_grid_delta(&self, base: &BeliefGrid) -> Result<GridDelta, ProtocolError> {
        let mut tiles = Vec::with_capacity(self.tiles.len());
        for t in &self.tiles {
            let index = TileIndex { tx: t.tx, ty: t.ty };
            let cells = match &t.cells {
                TileCells::Rle(rle) => crate::session::rle_decode(rle).map_err(|covered| {
                    invalid(
                        "tiles.cells",
                        format!(
                            "tile ({}, {}) runs cover {covered} cells, expected {TILE_CELLS}",
                            t.tx, t.ty
                        ),
                    )
                })?,
                TileCells::Patch(p) => {
                    let mut cells = base
                        .tile(index)
                        .map_or_else(|| vec![0; TILE_CELLS], |x| x.cells().to_vec());
                    apply_patch(&mut cells, p).map_err(|e| {
                        invalid(
                            "tiles.cells",
                            format!("tile ({}, {}) patch: {e}", t.tx, t.ty),
                        )
                    })?;
                    cells
                }
            };
            tiles.push(TileData {
                index,
                version: t.version,
                cells,
            });
        }
        Ok(GridDelta {
            from_version: self.base_version,
            to_version: self.version,
            resolution: self.resolution,
            tiles,
        })
    }

    /// Applies the update to `grid`, which must be at `base_version` (or, for an update from an
    /// empty grid, anything: whole tiles replace). Changes nothing on error.
    pub fn apply_to(&self, grid: &mut BeliefGrid) -> Result<(), ProtocolError> {
        let patched = self
            .tiles
            .iter()
            .any(|t| matches!(t.cells, TileCells::Patch(_)));
        if patched && grid.version() != self.base_version {
            return Err(invalid(
                "base_version",
                format!(
                    "patches apply on version {}, the grid is at {}",
                    self.base_version,
                    grid.version()
                ),
            ));
        }
        let delta = self.to_grid_delta(grid)?;
        grid.apply_delta(&delta)
            .map_err(|e| invalid("tiles", e.to_string()))
    }

    /// Payload bytes of the tiles (the bulk of the frame).
    pub fn cell_bytes(&self) -> usize {
        self.tiles
            .iter()
            .map(|t| match &t.cells {
                TileCells::Rle(b) | TileCells::Patch(b) => b.len(),
            })
            .sum()
    }
}

/// `rescue/<id>/pose`: the sensor pose in the robot's map frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseMsg {
    /// The robot's epoch.
    pub epoch: u64,
    /// Robot time, seconds (Unix time for live robots).
    pub timestamp: f64,
    /// Sensor pose in the robot's map frame.
    pub sensor_pose_in_map: Pose2,
}

/// Reply of the `rescue/<id>/path` queryable: every pose of the epoch, oldest first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PathMsg {
    /// The robot's epoch.
    pub epoch: u64,
    /// The poses (sensor poses in the map frame).
    pub poses: Vec<TimedPose>,
}

/// `rescue/<id>/scan`: one laser scan with the pose it was taken at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanMsg {
    /// The robot's epoch.
    pub epoch: u64,
    /// Scan counter within the epoch (gaps show dropped scans).
    pub seq: u64,
    /// Robot time, seconds.
    pub timestamp: f64,
    /// Angle of the first beam relative to the sensor heading, radians.
    pub angle_min: f64,
    /// Angle between consecutive beams, radians.
    pub angle_increment: f64,
    /// Ranges in metres; non-finite or non-positive = no reading.
    pub ranges: Vec<f32>,
    /// Sensor pose in the robot's map frame (its own estimate).
    pub sensor_pose_in_map: Pose2,
    /// Raw wheel-odometry pose of the robot, when it has one.
    pub odom_pose: Option<Pose2>,
}

impl ScanMsg {
    /// Wraps a scan.
    pub fn from_scan(epoch: u64, seq: u64, scan: &LaserScan) -> ScanMsg {
        ScanMsg {
            epoch,
            seq,
            timestamp: scan.timestamp,
            angle_min: scan.angle_min,
            angle_increment: scan.angle_increment,
            ranges: scan.ranges.clone(),
            sensor_pose_in_map: scan.sensor_pose_in_map,
            odom_pose: scan.odom_pose,
        }
    }

    /// The scan as the mapper takes it.
    pub fn to_scan(&self) -> LaserScan {
        LaserScan {
            timestamp: self.timestamp,
            angle_min: self.angle_min,
            angle_increment: self.angle_increment,
            ranges: self.ranges.clone(),
            sensor_pose_in_map: self.sensor_pose_in_map,
            odom_pose: self.odom_pose,
        }
    }
}

/// `rescue/<id>/odom`: wheel odometry and compass.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdomMsg {
    /// The robot's epoch.
    pub epoch: u64,
    /// The reading (robot pose in the odometry frame, velocities, compass heading).
    pub reading: OdometryReading,
}

/// `rescue/<id>/cmd_vel`: one velocity set-point from a station (teleoperation). Stations publish
/// it at a fixed rate while the operator drives, one zero on release, a zero at once on STOP; the
/// robot stops by itself when set-points stop arriving (dead-man timeout, 0.5 s by default).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CmdVelMsg {
    /// Counter of the sending station (gaps show lost commands; each station counts on its own).
    pub seq: u64,
    /// Station time when sent, seconds since the Unix epoch (for logs; robots time the dead-man
    /// rule by arrival, never by this clock).
    pub timestamp: f64,
    /// Forward speed, m/s (negative = backwards), in the robot frame.
    pub linear: f64,
    /// Turn rate, rad/s, counter-clockwise positive.
    pub angular: f64,
}

impl CmdVelMsg {
    /// True for a stop command.
    pub fn is_zero(&self) -> bool {
        self.linear == 0.0 && self.angular == 0.0
    }
}

/// `rescue/<id>/camera`: one compressed frame of the robot's forward camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraMsg {
    /// The robot's epoch.
    pub epoch: u64,
    /// Frame counter within the epoch (gaps show dropped frames).
    pub seq: u64,
    /// Robot time of the exposure, seconds.
    pub timestamp: f64,
    /// `"jpeg"` (or `"png"`): how `data` is compressed.
    pub format: String,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Horizontal field of view, radians.
    pub hfov: f64,
    /// The robot's pose in its map frame (its own estimate) when the frame was taken.
    pub robot_pose_in_map: Pose2,
    /// The compressed image.
    pub data: Vec<u8>,
}

/// A message type of the link: its stream and its validation.
pub trait WireMessage: Serialize + DeserializeOwned {
    /// The stream it travels on (a snapshot reply uses [`Stream::MapSnapshot`] with [`MapUpdate`]).
    const STREAM: Stream;
    /// Checks every field a receiver acts on.
    fn validate(&self) -> Result<(), ProtocolError>;
}

fn check_finite(field: &'static str, v: f64) -> Result<(), ProtocolError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, format!("{v} is not finite")))
    }
}

fn check_pose(field: &'static str, p: &Pose2) -> Result<(), ProtocolError> {
    if p.is_finite() {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("pose ({}, {}, {}) is not finite", p.x, p.y, p.theta),
        ))
    }
}

fn check_text(field: &'static str, s: &str) -> Result<(), ProtocolError> {
    if s.len() > MAX_TEXT_LEN {
        Err(invalid(
            field,
            format!("{} bytes, at most {MAX_TEXT_LEN}", s.len()),
        ))
    } else {
        Ok(())
    }
}

impl WireMessage for RobotInfo {
    const STREAM: Stream = Stream::Info;
    fn validate(&self) -> Result<(), ProtocolError> {
        validate_robot_id(&self.robot_id)?;
        check_text("name", &self.name)?;
        check_text("software", &self.software)?;
        check_text("sensor.model", &self.sensor.model)?;
        let s = &self.sensor;
        for (field, v) in [
            ("sensor.angle_min", s.angle_min),
            ("sensor.angle_increment", s.angle_increment),
            ("sensor.max_range_m", s.max_range_m),
            ("sensor.reliable_range_m", s.reliable_range_m),
            ("sensor.rate_hz", s.rate_hz),
        ] {
            check_finite(field, v)?;
        }
        check_pose("sensor.robot_from_sensor", &s.robot_from_sensor)?;
        if s.beams as usize > MAX_BEAMS {
            return Err(invalid(
                "sensor.beams",
                format!("{} beams, at most {MAX_BEAMS}", s.beams),
            ));
        }
        if let Some(m) = &self.mapper {
            m.validate().map_err(|e| invalid("mapper", e.to_string()))?;
        }
        Ok(())
    }
}

impl WireMessage for MapUpdate {
    const STREAM: Stream = Stream::MapDelta;
    fn validate(&self) -> Result<(), ProtocolError> {
        if !(self.resolution.is_finite() && self.resolution >= 1e-3 && self.resolution <= 100.0) {
            return Err(invalid(
                "resolution",
                format!("{} m is outside [0.001, 100]", self.resolution),
            ));
        }
        if self.version < self.base_version {
            return Err(invalid(
                "version",
                format!(
                    "version {} is below base_version {}",
                    self.version, self.base_version
                ),
            ));
        }
        if self.version > MAX_MAP_VERSION {
            return Err(invalid(
                "version",
                format!(
                    "version {} is beyond {MAX_MAP_VERSION} (no mapper gets there)",
                    self.version
                ),
            ));
        }
        if self.max_belief <= 0 {
            return Err(invalid(
                "max_belief",
                format!("{} is not positive", self.max_belief),
            ));
        }
        if self.tiles.len() > MAX_TILES_PER_MESSAGE {
            return Err(invalid(
                "tiles",
                format!(
                    "{} tiles, at most {MAX_TILES_PER_MESSAGE}",
                    self.tiles.len()
                ),
            ));
        }
        let lim = MAX_CELL_INDEX >> TILE_SHIFT;
        let mut prev: Option<(i32, i32)> = None;
        for t in &self.tiles {
            if t.tx.unsigned_abs() > lim.unsigned_abs() || t.ty.unsigned_abs() > lim.unsigned_abs()
            {
                return Err(invalid(
                    "tiles.index",
                    format!("tile ({}, {}) is outside the grid", t.tx, t.ty),
                ));
            }
            if prev.is_some_and(|p| p >= (t.ty, t.tx)) {
                return Err(invalid(
                    "tiles.index",
                    format!("tile ({}, {}) out of order or repeated", t.tx, t.ty),
                ));
            }
            prev = Some((t.ty, t.tx));
            if t.version > self.version || (self.base_version > 0 && t.version <= self.base_version)
            {
                return Err(invalid(
                    "tiles.version",
                    format!(
                        "tile ({}, {}) stamped {} outside ({}, {}]",
                        t.tx, t.ty, t.version, self.base_version, self.version
                    ),
                ));
            }
            match &t.cells {
                TileCells::Rle(rle) => {
                    if rle.len() % 4 != 0 || rle.len() > 4 * TILE_CELLS {
                        return Err(invalid(
                            "tiles.cells",
                            format!("tile ({}, {}): {} run bytes", t.tx, t.ty, rle.len()),
                        ));
                    }
                    let covered: usize = rle
                        .chunks_exact(4)
                        .map(|c| usize::from(u16::from_le_bytes([c[0], c[1]])))
                        .sum();
                    if covered != TILE_CELLS {
                        return Err(invalid(
                            "tiles.cells",
                            format!(
                                "tile ({}, {}) runs cover {covered} cells, expected {TILE_CELLS}",
                                t.tx, t.ty
                            ),
                        ));
                    }
                }
                TileCells::Patch(p) => {
                    if p.len() > 6 * TILE_CELLS {
                        return Err(invalid(
                            "tiles.cells",
                            format!("tile ({}, {}): {} patch bytes", t.tx, t.ty, p.len()),
                        ));
                    }
                    decode_patch(p).map_err(|e| {
                        invalid(
                            "tiles.cells",
                            format!("tile ({}, {}) patch: {e}", t.tx, t.ty),
                        )
                    })?;
                }
            }
        }
        Ok(())
    }
}

impl WireMessage for PoseMsg {
    const STREAM: Stream = Stream::Pose;
    fn validate(&self) -> Result<(), ProtocolError> {
        check_finite("timestamp", self.timestamp)?;
        check_pose("sensor_pose_in_map", &self.sensor_pose_in_map)
    }
}

impl WireMessage for PathMsg {
    const STREAM: Stream = Stream::Path;
    fn validate(&self) -> Result<(), ProtocolError> {
        if self.poses.len() > MAX_PATH_POSES {
            return Err(invalid(
                "poses",
                format!("{} poses, at most {MAX_PATH_POSES}", self.poses.len()),
            ));
        }
        for p in &self.poses {
            check_finite("poses.timestamp", p.timestamp)?;
            check_pose("poses.pose", &p.pose)?;
        }
        Ok(())
    }
}

impl WireMessage for ScanMsg {
    const STREAM: Stream = Stream::Scan;
    fn validate(&self) -> Result<(), ProtocolError> {
        check_finite("timestamp", self.timestamp)?;
        check_finite("angle_min", self.angle_min)?;
        check_finite("angle_increment", self.angle_increment)?;
        if self.angle_min.abs() > 10.0 || self.angle_increment.abs() > 1.0 {
            return Err(invalid(
                "angle_increment",
                format!(
                    "angle_min {} / increment {} rad make no scan",
                    self.angle_min, self.angle_increment
                ),
            ));
        }
        if self.ranges.len() > MAX_BEAMS {
            return Err(invalid(
                "ranges",
                format!("{} beams, at most {MAX_BEAMS}", self.ranges.len()),
            ));
        }
        check_pose("sensor_pose_in_map", &self.sensor_pose_in_map)?;
        if let Some(p) = &self.odom_pose {
            check_pose("odom_pose", p)?;
        }
        Ok(())
    }
}

impl WireMessage for OdomMsg {
    const STREAM: Stream = Stream::Odom;
    fn validate(&self) -> Result<(), ProtocolError> {
        let r = &self.reading;
        check_finite("reading.timestamp", r.timestamp)?;
        check_pose("reading.pose", &r.pose)?;
        for (field, v) in [
            ("reading.linear_velocity", r.linear_velocity),
            ("reading.angular_velocity", r.angular_velocity),
            ("reading.compass_heading", r.compass_heading),
        ] {
            if let Some(v) = v {
                check_finite(field, v)?;
            }
        }
        Ok(())
    }
}

impl WireMessage for CmdVelMsg {
    const STREAM: Stream = Stream::CmdVel;
    fn validate(&self) -> Result<(), ProtocolError> {
        check_finite("timestamp", self.timestamp)?;
        check_finite("linear", self.linear)?;
        check_finite("angular", self.angular)?;
        if self.linear.abs() > MAX_CMD_LINEAR {
            return Err(invalid(
                "linear",
                format!("{} m/s is beyond ±{MAX_CMD_LINEAR}", self.linear),
            ));
        }
        if self.angular.abs() > MAX_CMD_ANGULAR {
            return Err(invalid(
                "angular",
                format!("{} rad/s is beyond ±{MAX_CMD_ANGULAR}", self.angular),
            ));
        }
        Ok(())
    }
}

impl WireMessage for CameraMsg {
    const STREAM: Stream = Stream::Camera;
    fn validate(&self) -> Result<(), ProtocolError> {
        check_finite("timestamp", self.timestamp)?;
        check_pose("robot_pose_in_map", &self.robot_pose_in_map)?;
        let format = self.format.to_ascii_lowercase();
        if !matches!(format.as_str(), "jpeg" | "png") {
            return Err(invalid(
                "format",
                format!(
                    "{:?} is not jpeg or png",
                    self.format.chars().take(32).collect::<String>()
                ),
            ));
        }
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_CAMERA_SIDE {
                return Err(invalid(
                    field,
                    format!("{v} pixels is outside 1..={MAX_CAMERA_SIDE}"),
                ));
            }
        }
        if !(self.hfov.is_finite() && self.hfov > 0.0 && self.hfov < std::f64::consts::TAU) {
            return Err(invalid(
                "hfov",
                format!("{} rad is not a field of view", self.hfov),
            ));
        }
        if self.data.is_empty() {
            return Err(invalid("data", "no image bytes"));
        }
        Ok(())
    }
}

/// Encodes a message: version byte + postcard.
pub fn encode<T: WireMessage>(msg: &T) -> Result<Vec<u8>, ProtocolError> {
    postcard::to_extend(msg, vec![PROTOCOL_VERSION])
        .map_err(|e| ProtocolError::Encode(e.to_string()))
}

/// Decodes and validates a message received on `stream` (pass [`Stream::MapSnapshot`] for snapshot
/// replies: same struct as a delta, its own size limit).
pub fn decode<T: WireMessage>(stream: Stream, bytes: &[u8]) -> Result<T, ProtocolError> {
    let max = stream.max_frame_bytes();
    if bytes.len() > max {
        return Err(ProtocolError::TooLarge {
            len: bytes.len(),
            max,
        });
    }
    let (&version, body) = bytes.split_first().ok_or(ProtocolError::Empty)?;
    if version != PROTOCOL_VERSION {
        return Err(ProtocolError::Version { found: version });
    }
    let (msg, rest): (T, &[u8]) =
        postcard::take_from_bytes(body).map_err(|e| ProtocolError::Body(e.to_string()))?;
    if !rest.is_empty() {
        return Err(ProtocolError::Trailing(rest.len()));
    }
    msg.validate()?;
    Ok(msg)
}

/// Converts a path to its wire form.
pub fn path_msg(epoch: u64, path: &Trajectory) -> PathMsg {
    PathMsg {
        epoch,
        poses: path.poses().to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::{BeliefGrid, CellIndex};

    fn sample_update() -> MapUpdate {
        let mut g = BeliefGrid::new(0.25).unwrap();
        g.set(CellIndex::new(3, 4), -30);
        g.set(CellIndex::new(-200, 70), 250);
        MapUpdate::from_delta(7, 250, &g.snapshot())
    }

    #[test]
    fn keys_round_trip() {
        for s in Stream::ALL {
            let k = key("sim-1", s);
            assert_eq!(parse_key(&k), Some(("sim-1", s)), "{k}");
        }
        assert_eq!(parse_key("rescue/a*b/pose"), None);
        assert_eq!(parse_key("other/sim/pose"), None);
        assert_eq!(parse_key("rescue/sim/nonsense"), None);
        assert!(validate_robot_id("").is_err());
        assert!(validate_robot_id("a/b").is_err());
        assert!(validate_robot_id(&"x".repeat(65)).is_err());
    }

    #[test]
    fn map_update_round_trips_cell_exact() {
        let u = sample_update();
        let bytes = encode(&u).unwrap();
        assert_eq!(bytes[0], PROTOCOL_VERSION);
        let back: MapUpdate = decode(Stream::MapSnapshot, &bytes).unwrap();
        assert_eq!(back, u);
        let mut g = BeliefGrid::new(0.25).unwrap();
        back.apply_to(&mut g).unwrap();
        assert_eq!(g.get(CellIndex::new(3, 4)), -30);
        assert_eq!(g.get(CellIndex::new(-200, 70)), 250);
        // Two mostly empty tiles travel in a few dozen bytes, not 2 × 8 KB.
        assert!(bytes.len() < 100, "{} bytes", bytes.len());
    }

    #[test]
    fn refuses_malformed_frames() {
        let good = encode(&sample_update()).unwrap();
        assert_eq!(
            decode::<MapUpdate>(Stream::MapDelta, &[]),
            Err(ProtocolError::Empty)
        );
        let mut wrong_version = good.clone();
        wrong_version[0] = 9;
        assert_eq!(
            decode::<MapUpdate>(Stream::MapDelta, &wrong_version),
            Err(ProtocolError::Version { found: 9 })
        );
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(
            decode::<MapUpdate>(Stream::MapDelta, &trailing),
            Err(ProtocolError::Trailing(1))
        );
        assert!(matches!(
            decode::<MapUpdate>(Stream::MapDelta, &good[..good.len() - 3]),
            Err(ProtocolError::Body(_))
        ));
        let big = vec![PROTOCOL_VERSION; Stream::Pose.max_frame_bytes() + 1];
        assert!(matches!(
            decode::<PoseMsg>(Stream::Pose, &big),
            Err(ProtocolError::TooLarge { .. })
        ));

        let mut u = sample_update();
        u.tiles[0].tx = i32::MAX;
        assert!(matches!(
            decode::<MapUpdate>(Stream::MapDelta, &encode(&u).unwrap()),
            Err(ProtocolError::Invalid {
                field: "tiles.index",
                ..
            })
        ));
        let mut u = sample_update();
        if let TileCells::Rle(r) = &mut u.tiles[1].cells {
            r.truncate(4);
        }
        assert!(matches!(
            decode::<MapUpdate>(Stream::MapDelta, &encode(&u).unwrap()),
            Err(ProtocolError::Invalid {
                field: "tiles.cells",
                ..
            })
        ));
        for bad_patch in [
            vec![0x80],
            vec![0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
            vec![5, 2, 0, 2],
            vec![0x80, 0x20, 2],
        ] {
            let mut u = sample_update();
            u.tiles[0].cells = TileCells::Patch(bad_patch.clone());
            assert!(
                matches!(
                    decode::<MapUpdate>(Stream::MapDelta, &encode(&u).unwrap()),
                    Err(ProtocolError::Invalid {
                        field: "tiles.cells",
                        ..
                    })
                ),
                "{bad_patch:?}"
            );
        }
        let mut u = sample_update();
        u.resolution = f64::NAN;
        assert!(decode::<MapUpdate>(Stream::MapDelta, &encode(&u).unwrap()).is_err());
        let mut u = sample_update();
        u.tiles.swap(0, 1);
        assert!(decode::<MapUpdate>(Stream::MapDelta, &encode(&u).unwrap()).is_err());

        let p = PoseMsg {
            epoch: 1,
            timestamp: 1.0,
            sensor_pose_in_map: Pose2::new(f64::NAN, 0.0, 0.0),
        };
        assert!(matches!(
            decode::<PoseMsg>(Stream::Pose, &encode(&p).unwrap()),
            Err(ProtocolError::Invalid {
                field: "sensor_pose_in_map",
                ..
            })
        ));
    }

    #[test]
    fn cmd_vel_round_trips_and_refuses_nonsense() {
        let c = CmdVelMsg {
            seq: 7,
            timestamp: 1.7e9,
            linear: 0.4,
            angular: -0.8,
        };
        let bytes = encode(&c).unwrap();
        assert!(bytes.len() <= Stream::CmdVel.max_frame_bytes());
        assert_eq!(decode::<CmdVelMsg>(Stream::CmdVel, &bytes), Ok(c));
        for (linear, angular, field) in [
            (f64::NAN, 0.0, "linear"),
            (0.0, f64::INFINITY, "angular"),
            (11.0, 0.0, "linear"),
            (0.0, -25.0, "angular"),
        ] {
            let bad = CmdVelMsg {
                linear,
                angular,
                ..c
            };
            assert!(
                matches!(
                    decode::<CmdVelMsg>(Stream::CmdVel, &encode(&bad).unwrap()),
                    Err(ProtocolError::Invalid { field: f, .. }) if f == field
                ),
                "{bad:?}"
            );
        }
        let mut trailing = bytes.clone();
        trailing.push(0);
        assert!(decode::<CmdVelMsg>(Stream::CmdVel, &trailing).is_err());
        assert!(decode::<CmdVelMsg>(Stream::CmdVel, &bytes[..bytes.len() - 1]).is_err());
        assert!(decode::<CmdVelMsg>(Stream::CmdVel, &[PROTOCOL_VERSION; 65]).is_err());
    }

    #[test]
    fn camera_frames_round_trip_and_refuse_nonsense() {
        let c = CameraMsg {
            epoch: 3,
            seq: 9,
            timestamp: 1.7e9,
            format: "jpeg".into(),
            width: 320,
            height: 240,
            hfov: 1.2,
            robot_pose_in_map: Pose2::new(1.0, 2.0, 0.5),
            data: vec![0xff, 0xd8, 0xff, 0xd9],
        };
        let bytes = encode(&c).unwrap();
        assert_eq!(decode::<CameraMsg>(Stream::Camera, &bytes), Ok(c.clone()));
        assert_eq!(parse_key("rescue/r1/camera"), Some(("r1", Stream::Camera)));
        for (bad, field) in [
            (
                CameraMsg {
                    format: "bmp".into(),
                    ..c.clone()
                },
                "format",
            ),
            (
                CameraMsg {
                    width: 0,
                    ..c.clone()
                },
                "width",
            ),
            (
                CameraMsg {
                    height: 5000,
                    ..c.clone()
                },
                "height",
            ),
            (
                CameraMsg {
                    data: Vec::new(),
                    ..c.clone()
                },
                "data",
            ),
            (
                CameraMsg {
                    timestamp: f64::NAN,
                    ..c.clone()
                },
                "timestamp",
            ),
        ] {
            assert!(
                matches!(
                    decode::<CameraMsg>(Stream::Camera, &encode(&bad).unwrap()),
                    Err(ProtocolError::Invalid { field: f, .. }) if f == field
                ),
                "{field}"
            );
        }
        // The size limit holds before decoding.
        let big = CameraMsg {
            data: vec![0; MAX_CAMERA_FRAME_BYTES],
            ..c
        };
        assert!(matches!(
            decode::<CameraMsg>(Stream::Camera, &encode(&big).unwrap()),
            Err(ProtocolError::TooLarge { .. })
        ));
    }

    #[test]
    fn patches_carry_only_changed_cells_and_apply_exactly() {
        let mut robot = BeliefGrid::new(0.05).unwrap();
        for k in 0..300 {
            robot.set(CellIndex::new(k, k / 3), -250);
        }
        let mut station = BeliefGrid::from_snapshot(&robot.snapshot()).unwrap();
        let base = robot.clone();
        let v = robot.begin_change();
        for k in 0..20 {
            robot.set_in_batch(CellIndex::new(k * 13, 2), 30, v);
        }
        let d = robot.changes_since(base.version());
        let whole = encode(&MapUpdate::from_delta(1, 250, &d)).unwrap();
        let patched = MapUpdate::from_delta_against(1, 250, &d, &base);
        assert!(
            patched
                .tiles
                .iter()
                .all(|t| matches!(t.cells, TileCells::Patch(_)))
        );
        let bytes = encode(&patched).unwrap();
        assert!(
            bytes.len() * 5 < whole.len(),
            "patch {} vs whole {}",
            bytes.len(),
            whole.len()
        );
        let back: MapUpdate = decode(Stream::MapDelta, &bytes).unwrap();
        // A patch refuses a grid at another version.
        let mut stale = BeliefGrid::new(0.05).unwrap();
        assert!(back.apply_to(&mut stale).is_err());
        back.apply_to(&mut station).unwrap();
        assert_eq!(station.first_difference(&robot), None);
        assert_eq!(station.version(), robot.version());
    }

    proptest::proptest! {
        /// The decoder takes any bytes on any stream without panicking.
        #[test]
        fn decoding_random_bytes_never_panics(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            for s in Stream::ALL {
                let _ = decode::<MapUpdate>(s, &bytes);
                let _ = decode::<ScanMsg>(s, &bytes);
                let _ = decode::<PoseMsg>(s, &bytes);
                let _ = decode::<OdomMsg>(s, &bytes);
                let _ = decode::<RobotInfo>(s, &bytes);
                let _ = decode::<PathMsg>(s, &bytes);
                let _ = decode::<CmdVelMsg>(s, &bytes);
                let _ = decode::<CameraMsg>(s, &bytes);
            }
        }

        /// Random mutations of a valid update either decode into something that applies cleanly
        /// or are refused; nothing panics.
        #[test]
        fn mutated_updates_are_refused_or_apply(pos in 0usize..4000, byte in proptest::num::u8::ANY, cut in 0usize..4000) {
            let mut robot = BeliefGrid::new(0.25).unwrap();
            for k in 0..50 {
                robot.set(CellIndex::new(k * 5 - 100, k), (k as i16 - 25) * 10);
            }
            let base = robot.clone();
            robot.set(CellIndex::new(3, 3), 99);
            let d = robot.changes_since(base.version());
            let mut bytes = encode(&MapUpdate::from_delta_against(1, 250, &d, &base)).unwrap();
            let n = bytes.len();
            bytes[pos % n] = byte;
            bytes.truncate(n - cut % n);
            if let Ok(u) = decode::<MapUpdate>(Stream::MapDelta, &bytes) {
                let mut g = base.clone();
                let _ = u.apply_to(&mut g);
            }
        }
    }

    #[test]
    fn absurd_length_prefixes_fail_without_allocating() {
        // A scan claiming 2^62 ranges in a 36-byte frame: epoch, seq, three f64, then the length.
        let mut bytes = vec![PROTOCOL_VERSION, 1, 1];
        bytes.extend_from_slice(&[0; 24]);
        bytes.extend_from_slice(&[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x3f]);
        assert!(matches!(
            decode::<ScanMsg>(Stream::Scan, &bytes),
            Err(ProtocolError::Body(_))
        ));
        // The same prefix on a sane scan decodes: the layout assumed above is right.
        let scan = ScanMsg {
            epoch: 1,
            seq: 1,
            timestamp: 0.0,
            angle_min: 0.0,
            angle_increment: 0.0,
            ranges: vec![1.0],
            sensor_pose_in_map: Pose2::default(),
            odom_pose: None,
        };
        let good = encode(&scan).unwrap();
        assert_eq!(&good[..27], &bytes[..27]);
    }
}

//! Link recording to MCAP, and reading it back.
//!
//! Every link message the station receives is written as one MCAP message: topic = the Zenoh key
//! (`rescue/<robot>/<stream>`), data = the payload exactly as received (version byte + postcard),
//! `log_time` = arrival (ns since the Unix epoch), `publish_time` = the robot's own timestamp where
//! the message has one. Each stream has a schema record describing its struct (encoding
//! `rescue-link-v1`, text); presence changes are recorded on `rescue/<robot>/alive` as one byte
//! (1 = appeared, 0 = vanished); snapshot / path / info replies are recorded on their keys with
//! channel metadata `kind = reply`. Format details: docs/PROTOCOL.md.
//!
//! Beside them, every recording carries standard ROS 2 channels (`ros2msg` schemas, CDR) that
//! Foxglove and the ROS tools show without a plugin: the station's map of each robot as
//! `nav_msgs/OccupancyGrid`, its path, scans, transforms, set-points, camera frames and the
//! operator's markers ([`standard`]; topics in docs/FORMATS.md). Readers of the link messages skip
//! them, so `map run.mcap` re-maps exactly as before, and older recordings without them still read.
//!
//! May use: `mapping`, `session`, `link`, `ros2` (message structs and schemas).

pub mod standard;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::link::protocol::{self, MapUpdate, OdomMsg, PROTOCOL_VERSION, PoseMsg, ScanMsg, Stream};
use crate::link::{RawKind, RawMessage};
use crate::mapping::scan::LaserScan;
use crate::ros2::record::ros2msg_schema;
use crate::session::annotations::Marker;
pub use standard::{StandardChannels, StandardMessage, StandardOptions};

/// MCAP message encoding of every link channel.
pub const MESSAGE_ENCODING: &str = "rescue-link-v1";
/// MCAP schema encoding (the schema data is a text description of the struct).
pub const SCHEMA_ENCODING: &str = "rescue-link-v1-text";
/// The MCAP magic that starts and ends a complete file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A channel of JSON messages outside the link (the station's own records, e.g. the operator's
/// marker edits): message encoding `json`, schema encoding `jsonschema`, as Foxglove reads them.
#[derive(Clone, Copy, Debug)]
pub struct JsonChannel<'a> {
    /// The topic, outside `rescue/<robot>/…` (e.g. `rescue_station/annotations`).
    pub topic: &'a str,
    /// Schema name.
    pub schema_name: &'a str,
    /// The JSON Schema of the messages.
    pub schema: &'a str,
}

/// Errors writing or reading recordings; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// File system trouble.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The MCAP library refused.
    #[error("{path}: {what}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        what: String,
    },
}

/// The struct behind each stream, as stored in the schema records.
pub fn schema_text(stream: Stream) -> &'static str {
    match stream {
        Stream::Info => {
            "RobotInfo { robot_id: String, name: String, simulated: bool, epoch: u64, onboard_mapper: bool, sensor: SensorInfo { model: String, beams: u32, angle_min: f64, angle_increment: f64, max_range_m: f64, reliable_range_m: f64, rate_hz: f64, robot_from_sensor: Pose2 }, mapper: Option<MapperConfig { max_belief: i16, min_belief: i16, increment: i16, decrement: i16, reliable_distance: f64, resolution: f64 }>, software: String }"
        }
        Stream::MapDelta | Stream::MapSnapshot => {
            "MapUpdate { epoch: u64, base_version: u64, version: u64, resolution: f64, max_belief: i16, tiles: Vec<WireTile { tx: i32, ty: i32, version: u64, cells: enum TileCells { Rle(Vec<u8>) /* (u16 count, i16 value) LE runs over 64x64 cells, row-major */, Patch(Vec<u8>) /* LEB128 (offset gap, zigzag value) pairs against the tile at base_version */ } }> }"
        }
        Stream::Pose => {
            "PoseMsg { epoch: u64, timestamp: f64, sensor_pose_in_map: Pose2 { x: f64, y: f64, theta: f64 } }"
        }
        Stream::Path => {
            "PathMsg { epoch: u64, poses: Vec<TimedPose { timestamp: f64, pose: Pose2 }> }"
        }
        Stream::Scan => {
            "ScanMsg { epoch: u64, seq: u64, timestamp: f64, angle_min: f64, angle_increment: f64, ranges: Vec<f32>, sensor_pose_in_map: Pose2, odom_pose: Option<Pose2> }"
        }
        Stream::Odom => {
            "OdomMsg { epoch: u64, reading: OdometryReading { timestamp: f64, pose: Pose2, linear_velocity: Option<f64>, angular_velocity: Option<f64>, compass_heading: Option<f64> } }"
        }
        Stream::Alive => "Presence: one byte, 1 = liveliness token appeared, 0 = vanished",
        Stream::CmdVel => "CmdVelMsg { seq: u64, timestamp: f64, linear: f64, angular: f64 }",
        Stream::Camera => {
            "CameraMsg { epoch: u64, seq: u64, timestamp: f64, format: String /* jpeg or png */, width: u32, height: u32, hfov: f64, robot_pose_in_map: Pose2, data: Vec<u8> /* the compressed image */ }"
        }
    }
}

fn ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The robot's timestamp of a payload, when its stream has one and it decodes.
fn robot_time(stream: Stream, payload: &[u8]) -> Option<f64> {
    match stream {
        Stream::Scan => protocol::decode::<ScanMsg>(stream, payload)
            .ok()
            .map(|m| m.timestamp),
        Stream::Pose => protocol::decode::<PoseMsg>(stream, payload)
            .ok()
            .map(|m| m.timestamp),
        Stream::Odom => protocol::decode::<OdomMsg>(stream, payload)
            .ok()
            .map(|m| m.reading.timestamp),
        Stream::CmdVel => protocol::decode::<protocol::CmdVelMsg>(stream, payload)
            .ok()
            .map(|m| m.timestamp),
        Stream::Camera => protocol::decode::<protocol::CameraMsg>(stream, payload)
            .ok()
            .map(|m| m.timestamp),
        _ => None,
    }
}

/// Counts of a finished recording.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecordStats {
    /// Link messages written.
    pub messages: u64,
    /// Link payload bytes written.
    pub bytes: u64,
    /// Messages on the standard ROS 2 channels.
    pub standard_messages: u64,
    /// Messages per topic (link keys and standard topics).
    pub per_topic: BTreeMap<String, u64>,
}

/// Writes link messages into an MCAP file, with the standard channels derived from them.
pub struct McapRecorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<Stream, u16>,
    channels: HashMap<(String, bool), u16>,
    sequence: u32,
    stats: RecordStats,
    standard: StandardChannels,
    ros_schemas: HashMap<&'static str, u16>,
    ros_channels: HashMap<String, (u16, u32)>,
}

impl McapRecorder {
    /// Creates (truncates) the file; the standard channels follow the default station rules.
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        Self::create_with(path, StandardOptions::default())
    }

    /// Creates (truncates) the file; the standard channels' maps follow `options` (pass the
    /// station's own config so the recorded map is the one the operator saw).
    pub fn create_with(path: &Path, options: StandardOptions) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // Small chunks: a recorder killed without finishing loses only the open chunk.
            .chunk_size(Some(128 * 1024))
            .profile("")
            .library(format!("rescue-station {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| RecordError::Mcap {
                path: path.to_path_buf(),
                what: e.to_string(),
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            stats: RecordStats::default(),
            standard: StandardChannels::new(options),
            ros_schemas: HashMap::new(),
            ros_channels: HashMap::new(),
        })
    }

    /// The state the standard channels' maps and paths come from.
    pub fn standard(&self) -> &StandardChannels {
        &self.standard
    }

    fn write_standard(&mut self, m: &StandardMessage) -> Result<(), RecordError> {
        let (channel_id, sequence) = match self.ros_channels.get(&m.topic) {
            Some(&c) => c,
            None => {
                let schema = match self.ros_schemas.get(m.ros_type) {
                    Some(&s) => s,
                    None => {
                        let text = ros2msg_schema(m.ros_type).ok_or_else(|| RecordError::Mcap {
                            path: self.path.clone(),
                            what: format!("no ros2msg definition of {}", m.ros_type),
                        })?;
                        let s = self
                            .writer
                            .add_schema(m.ros_type, "ros2msg", text.as_bytes())
                            .map_err(|e| self.mcap_err(e))?;
                        self.ros_schemas.insert(m.ros_type, s);
                        s
                    }
                };
                let mut metadata = BTreeMap::from([
                    ("offered_qos_profiles".to_string(), String::new()),
                    ("derived_from".to_string(), "rescue-link-v1".to_string()),
                ]);
                if let Some(r) = &m.robot {
                    metadata.insert("robot".to_string(), r.clone());
                }
                let c = self
                    .writer
                    .add_channel(schema, &m.topic, "cdr", &metadata)
                    .map_err(|e| self.mcap_err(e))?;
                (c, 0)
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time: m.log_time_ns,
            publish_time: m.publish_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, &m.cdr)
            .map_err(|e| self.mcap_err(e))?;
        self.ros_channels
            .insert(m.topic.clone(), (channel_id, sequence.wrapping_add(1)));
        self.stats.standard_messages += 1;
        *self.stats.per_topic.entry(m.topic.clone()).or_default() += 1;
        Ok(())
    }

    fn write_all_standard(&mut self, list: Vec<StandardMessage>) -> Result<(), RecordError> {
        for m in &list {
            self.write_standard(m)?;
        }
        Ok(())
    }

    /// Writes the operator's markers (victims, features) as a `MarkerArray` on
    /// [`standard::MARKERS_TOPIC`]; call it whenever they change.
    pub fn write_markers<'a>(
        &mut self,
        markers: impl IntoIterator<Item = &'a Marker>,
        at: SystemTime,
    ) -> Result<(), RecordError> {
        let list = self.standard.markers(markers, at);
        self.write_all_standard(list)
    }

    /// Writes one camera frame of `robot` (compressed bytes, `format` "jpeg" or "png", robot time
    /// `timestamp` in seconds) as a `sensor_msgs/CompressedImage`.
    pub fn write_camera(
        &mut self,
        robot: &str,
        timestamp: f64,
        format: &str,
        data: &[u8],
        received: SystemTime,
    ) -> Result<(), RecordError> {
        let list = self
            .standard
            .camera(robot, timestamp, format, data, received);
        self.write_all_standard(list)
    }

    fn mcap_err(&self, e: mcap::McapError) -> RecordError {
        RecordError::Mcap {
            path: self.path.clone(),
            what: e.to_string(),
        }
    }

    fn channel(&mut self, msg: &RawMessage) -> Result<u16, RecordError> {
        let reply = msg.kind == RawKind::Reply;
        if let Some(&id) = self.channels.get(&(msg.key.clone(), reply)) {
            return Ok(id);
        }
        let schema = match self.schemas.get(&msg.stream) {
            Some(&s) => s,
            None => {
                let name = format!("rescue_station.link.{:?}", msg.stream);
                let s = self
                    .writer
                    .add_schema(&name, SCHEMA_ENCODING, schema_text(msg.stream).as_bytes())
                    .map_err(|e| self.mcap_err(e))?;
                self.schemas.insert(msg.stream, s);
                s
            }
        };
        let metadata = BTreeMap::from([
            ("robot".to_string(), msg.robot.clone()),
            ("stream".to_string(), msg.stream.suffix().to_string()),
            (
                "kind".to_string(),
                if reply { "reply" } else { "sample" }.to_string(),
            ),
            ("protocol_version".to_string(), PROTOCOL_VERSION.to_string()),
        ]);
        let id = self
            .writer
            .add_channel(schema, &msg.key, MESSAGE_ENCODING, &metadata)
            .map_err(|e| self.mcap_err(e))?;
        self.channels.insert((msg.key.clone(), reply), id);
        Ok(id)
    }

    /// Writes one message.
    pub fn write(&mut self, msg: &RawMessage) -> Result<(), RecordError> {
        let channel_id = self.channel(msg)?;
        let presence;
        let data: &[u8] = match msg.kind {
            RawKind::PresenceUp => {
                presence = [1u8];
                &presence
            }
            RawKind::PresenceDown => {
                presence = [0u8];
                &presence
            }
            RawKind::Sample | RawKind::Reply => &msg.payload,
        };
        let log_time = ns(msg.received);
        let publish_time = robot_time(msg.stream, data)
            .filter(|t| t.is_finite() && *t > 0.0 && *t < 1e10)
            .map_or(log_time, |t| (t * 1e9) as u64);
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mcap_err(e))?;
        self.stats.messages += 1;
        self.stats.bytes += data.len() as u64;
        *self.stats.per_topic.entry(msg.key.clone()).or_default() += 1;
        let derived = self.standard.on_message(msg);
        self.write_all_standard(derived)
    }

    /// Writes one JSON message on a channel of the station's own (not a link message).
    pub fn write_json(
        &mut self,
        channel: JsonChannel<'_>,
        json: &[u8],
        log_time: SystemTime,
    ) -> Result<(), RecordError> {
        let key = (channel.topic.to_string(), false);
        let channel_id = match self.channels.get(&key) {
            Some(&id) => id,
            None => {
                let schema = self
                    .writer
                    .add_schema(channel.schema_name, "jsonschema", channel.schema.as_bytes())
                    .map_err(|e| self.mcap_err(e))?;
                let id = self
                    .writer
                    .add_channel(schema, channel.topic, "json", &BTreeMap::new())
                    .map_err(|e| self.mcap_err(e))?;
                self.channels.insert(key, id);
                id
            }
        };
        let t = ns(log_time);
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.writer
            .write_to_known_channel(&header, json)
            .map_err(|e| self.mcap_err(e))?;
        self.stats.messages += 1;
        self.stats.bytes += json.len() as u64;
        *self
            .stats
            .per_topic
            .entry(channel.topic.to_string())
            .or_default() += 1;
        Ok(())
    }

    /// Closes the open chunk and hands everything written so far to the operating system, so a
    /// recorder killed afterwards (even with SIGKILL) leaves a file that reads up to here.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush().map_err(|e| self.mcap_err(e))
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Counts so far.
    pub fn stats(&self) -> &RecordStats {
        &self.stats
    }

    /// Writes the last grids and paths, the summary, and closes the file.
    pub fn finish(mut self) -> Result<RecordStats, RecordError> {
        let last = self.standard.finish();
        self.write_all_standard(last)?;
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        Ok(self.stats)
    }
}

/// One message read back from a recording.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedMessage {
    /// Arrival time at the recorder, ns since the Unix epoch.
    pub log_time_ns: u64,
    /// The key.
    pub topic: String,
    /// Robot id (from the key).
    pub robot: String,
    /// Stream (from the key).
    pub stream: Stream,
    /// Sample, reply or presence.
    pub kind: RawKind,
    /// The payload as received (for presence: empty).
    pub payload: Vec<u8>,
}

/// A whole recording read back.
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// Messages in log-time order.
    pub messages: Vec<RecordedMessage>,
    /// Messages on topics outside the link vocabulary (skipped, except [`Recording::json`]).
    pub foreign_messages: u64,
    /// Messages on the standard ROS 2 channels (skipped: they are derived from the link ones).
    pub standard_messages: u64,
    /// Messages of the station's own JSON channels ([`McapRecorder::write_json`]): topic, log
    /// time (ns) and the JSON, in log-time order.
    pub json: Vec<(String, u64, Vec<u8>)>,
    /// Set when the file ends early (recorder killed): what the reader stopped at.
    pub truncated: Option<String>,
}

/// Reads every link message of an MCAP recording. A file cut short (recorder killed) yields the
/// messages before the cut and says where it stopped in [`Recording::truncated`].
pub fn read_recording(path: &Path) -> Result<Recording, RecordError> {
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let stream =
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
            .map_err(|e| RecordError::Mcap {
            path: path.to_path_buf(),
            what: format!("not an MCAP file: {e}"),
        })?;
    let mut rec = Recording::default();
    for (k, m) in stream.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                if k == 0 {
                    return Err(RecordError::Mcap {
                        path: path.to_path_buf(),
                        what: format!("cannot read the first message: {e}"),
                    });
                }
                rec.truncated = Some(format!("stopped after {k} messages: {e}"));
                break;
            }
        };
        if m.channel.message_encoding != MESSAGE_ENCODING {
            match m.channel.message_encoding.as_str() {
                "cdr" => rec.standard_messages += 1,
                "json" => {
                    rec.foreign_messages += 1;
                    rec.json
                        .push((m.channel.topic.clone(), m.log_time, m.data.to_vec()));
                }
                _ => rec.foreign_messages += 1,
            }
            continue;
        }
        let Some((robot, stream)) = protocol::parse_key(&m.channel.topic) else {
            rec.foreign_messages += 1;
            continue;
        };
        let reply = m.channel.metadata.get("kind").is_some_and(|k| k == "reply");
        let (kind, payload) = match stream {
            Stream::Alive => (
                if m.data.first() == Some(&1) {
                    RawKind::PresenceUp
                } else {
                    RawKind::PresenceDown
                },
                Vec::new(),
            ),
            _ if reply => (RawKind::Reply, m.data.to_vec()),
            _ => (RawKind::Sample, m.data.to_vec()),
        };
        rec.messages.push(RecordedMessage {
            log_time_ns: m.log_time,
            topic: m.channel.topic.clone(),
            robot: robot.to_string(),
            stream,
            kind,
            payload,
        });
    }
    if rec.truncated.is_none() && !bytes.ends_with(MCAP_MAGIC) {
        // Every chunk before the cut read cleanly, but the summary and footer are missing.
        rec.truncated = Some(format!(
            "the file ends without its footer after {} messages (the recorder was killed, or is still recording)",
            rec.messages.len()
        ));
    }
    if let Some(t) = &rec.truncated {
        tracing::warn!("{}: recording truncated: {t}", path.display());
    }
    rec.messages.sort_by_key(|m| m.log_time_ns);
    rec.json.sort_by_key(|j| j.1);
    Ok(rec)
}

/// The camera frames of `robot` in a recording, decoded (frames that do not decode are counted in
/// the second value and skipped), in arrival order.
pub fn camera_frames(rec: &Recording, robot: &str) -> (Vec<protocol::CameraMsg>, u64) {
    let mut frames = Vec::new();
    let mut errors = 0;
    for m in rec
        .messages
        .iter()
        .filter(|m| m.stream == Stream::Camera && m.robot == robot && m.kind == RawKind::Sample)
    {
        match protocol::decode::<protocol::CameraMsg>(Stream::Camera, &m.payload) {
            Ok(f) => frames.push(f),
            Err(_) => errors += 1,
        }
    }
    (frames, errors)
}

/// The scans of one robot in a recording.
#[derive(Clone, Debug, Default)]
pub struct RecordedScans {
    /// The robot they belong to.
    pub robot: String,
    /// The scans, in arrival order.
    pub scans: Vec<LaserScan>,
    /// Every robot id in the recording.
    pub robots: BTreeSet<String>,
    /// Scan payloads that did not decode (counted, skipped).
    pub decode_errors: u64,
    /// The first decode error, for the report.
    pub first_error: Option<String>,
    /// Epochs the scans came from, in order.
    pub epochs: Vec<u64>,
    /// See [`Recording::truncated`].
    pub truncated: Option<String>,
}

/// Why scans could not be taken from a recording.
#[derive(Debug, thiserror::Error)]
pub enum ScansError {
    /// Reading failed.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// Several robots and none chosen.
    #[error("{path}: holds scans of several robots ({robots}); choose one with --robot")]
    Ambiguous {
        /// The file.
        path: PathBuf,
        /// Their ids.
        robots: String,
    },
    /// The chosen robot is not there.
    #[error("{path}: no scans of robot {robot:?} (robots with scans: {robots})")]
    NoSuchRobot {
        /// The file.
        path: PathBuf,
        /// The one asked for.
        robot: String,
        /// The ones present.
        robots: String,
    },
}

/// Reads the laser scans of `robot` (or of the only robot) from a recording, for re-mapping.
pub fn read_scans(path: &Path, robot: Option<&str>) -> Result<RecordedScans, ScansError> {
    let rec = read_recording(path)?;
    scans_of(&rec, path, robot)
}

/// The laser scans of `robot` (or of the only robot) in a recording already read from `path`.
pub fn scans_of(
    rec: &Recording,
    path: &Path,
    robot: Option<&str>,
) -> Result<RecordedScans, ScansError> {
    let with_scans: BTreeSet<String> = rec
        .messages
        .iter()
        .filter(|m| m.stream == Stream::Scan)
        .map(|m| m.robot.clone())
        .collect();
    let list = || with_scans.iter().cloned().collect::<Vec<_>>().join(", ");
    let chosen = match robot {
        Some(r) if with_scans.contains(r) => r.to_string(),
        Some(r) => {
            return Err(ScansError::NoSuchRobot {
                path: path.to_path_buf(),
                robot: r.to_string(),
                robots: list(),
            });
        }
        None if with_scans.len() > 1 => {
            return Err(ScansError::Ambiguous {
                path: path.to_path_buf(),
                robots: list(),
            });
        }
        None => with_scans.iter().next().cloned().unwrap_or_default(),
    };
    let mut out = RecordedScans {
        robot: chosen.clone(),
        robots: rec.messages.iter().map(|m| m.robot.clone()).collect(),
        truncated: rec.truncated.clone(),
        ..RecordedScans::default()
    };
    for m in rec
        .messages
        .iter()
        .filter(|m| m.stream == Stream::Scan && m.robot == chosen)
    {
        match protocol::decode::<ScanMsg>(Stream::Scan, &m.payload) {
            Ok(s) => {
                if out.epochs.last() != Some(&s.epoch) {
                    out.epochs.push(s.epoch);
                }
                out.scans.push(s.to_scan());
            }
            Err(e) => {
                out.decode_errors += 1;
                if out.first_error.is_none() {
                    out.first_error = Some(format!("{} at {} ns: {e}", m.topic, m.log_time_ns));
                }
            }
        }
    }
    Ok(out)
}

/// The last snapshot reply of a robot in a recording, if any (what a replay starts from).
pub fn last_snapshot(rec: &Recording, robot: &str) -> Option<MapUpdate> {
    rec.messages
        .iter()
        .rev()
        .filter(|m| m.robot == robot && m.stream == Stream::MapSnapshot)
        .find_map(|m| protocol::decode::<MapUpdate>(Stream::MapSnapshot, &m.payload).ok())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::geometry::Pose2;

    fn raw(key: &str, kind: RawKind, payload: Vec<u8>) -> RawMessage {
        let (robot, stream) = protocol::parse_key(key).unwrap();
        RawMessage {
            key: key.into(),
            robot: robot.into(),
            stream,
            kind,
            payload,
            received: SystemTime::now(),
        }
    }

    fn scan(epoch: u64, seq: u64) -> Vec<u8> {
        protocol::encode(&ScanMsg {
            epoch,
            seq,
            timestamp: 1_700_000_000.0 + seq as f64,
            angle_min: -1.0,
            angle_increment: 0.5,
            ranges: vec![1.0, 2.0, 2.5, 0.5, 1.0],
            sensor_pose_in_map: Pose2::new(seq as f64 * 0.1, 0.0, 0.0),
            odom_pose: None,
        })
        .unwrap()
    }

    #[test]
    fn round_trip_keeps_every_message_and_the_scans() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("run.mcap");
        let mut r = McapRecorder::create(&p).unwrap();
        r.write(&raw("rescue/a/alive", RawKind::PresenceUp, vec![]))
            .unwrap();
        for k in 0..10 {
            r.write(&raw("rescue/a/scan", RawKind::Sample, scan(5, k)))
                .unwrap();
            r.write(&raw("rescue/b/scan", RawKind::Sample, scan(6, k)))
                .unwrap();
        }
        r.write(&raw("rescue/a/scan", RawKind::Sample, vec![9, 9, 9]))
            .unwrap();
        r.write(&raw("rescue/a/alive", RawKind::PresenceDown, vec![]))
            .unwrap();
        let stats = r.finish().unwrap();
        assert_eq!(stats.messages, 23);

        let rec = read_recording(&p).unwrap();
        assert_eq!(rec.messages.len(), 23);
        assert!(rec.truncated.is_none());
        assert_eq!(rec.messages[0].kind, RawKind::PresenceUp);
        assert_eq!(rec.messages.last().unwrap().kind, RawKind::PresenceDown);
        assert!(matches!(
            read_scans(&p, None),
            Err(ScansError::Ambiguous { .. })
        ));
        assert!(matches!(
            read_scans(&p, Some("zz")),
            Err(ScansError::NoSuchRobot { .. })
        ));
        let s = read_scans(&p, Some("a")).unwrap();
        assert_eq!(s.scans.len(), 10);
        assert_eq!(s.decode_errors, 1);
        assert_eq!(s.epochs, vec![5]);
        assert_eq!(
            s.scans[3].sensor_pose_in_map,
            Pose2::new(0.30000000000000004, 0.0, 0.0)
        );
    }

    #[test]
    fn recordings_carry_standard_channels_and_link_readers_skip_them() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("run.mcap");
        let mut r = McapRecorder::create(&p).unwrap();
        r.write(&raw("rescue/a/alive", RawKind::PresenceUp, vec![]))
            .unwrap();
        for k in 0..5 {
            r.write(&raw("rescue/a/scan", RawKind::Sample, scan(5, k)))
                .unwrap();
        }
        let stats = r.finish().unwrap();
        assert_eq!(stats.messages, 6);
        assert_eq!(stats.per_topic.get("/a/scan"), Some(&5));
        // Scans, one transform each (no pose stream), the mounting, the path at the end.
        assert!(stats.standard_messages > 5 + 5 + 1, "{stats:?}");
        let data = std::fs::read(&p).unwrap();
        let mut cdr_topics = BTreeSet::new();
        for m in mcap::MessageStream::new(&data).unwrap() {
            let m = m.unwrap();
            if m.channel.message_encoding == "cdr" {
                let schema = m.channel.schema.as_ref().unwrap();
                assert_eq!(schema.encoding, "ros2msg");
                cdr_topics.insert((m.channel.topic.clone(), schema.name.clone()));
            }
        }
        for want in [
            ("/a/scan", "sensor_msgs/msg/LaserScan"),
            ("/tf", "tf2_msgs/msg/TFMessage"),
            ("/tf_static", "tf2_msgs/msg/TFMessage"),
            ("/a/path", "nav_msgs/msg/Path"),
        ] {
            assert!(
                cdr_topics.contains(&(want.0.to_string(), want.1.to_string())),
                "{want:?} in {cdr_topics:?}"
            );
        }
        let rec = read_recording(&p).unwrap();
        assert_eq!(rec.messages.len(), 6);
        assert_eq!(rec.foreign_messages, 0);
        assert_eq!(rec.standard_messages, stats.standard_messages);
        assert_eq!(read_scans(&p, None).unwrap().scans.len(), 5);
    }

    /// A recording as this station wrote them before the standard channels (link channels only)
    /// still reads and re-maps.
    #[test]
    fn recordings_without_standard_channels_still_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("old.mcap");
        let mut w = mcap::WriteOptions::new()
            .profile("")
            .create(BufWriter::new(File::create(&p).unwrap()))
            .unwrap();
        let schema = w
            .add_schema(
                "rescue_station.link.Scan",
                SCHEMA_ENCODING,
                schema_text(Stream::Scan).as_bytes(),
            )
            .unwrap();
        let meta = BTreeMap::from([("kind".to_string(), "sample".to_string())]);
        let ch = w
            .add_channel(schema, "rescue/old/scan", MESSAGE_ENCODING, &meta)
            .unwrap();
        for k in 0..7 {
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: k as u32,
                log_time: 1_000 + k,
                publish_time: 1_000 + k,
            };
            w.write_to_known_channel(&header, &scan(3, k)).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        let s = read_scans(&p, None).unwrap();
        assert_eq!((s.robot.as_str(), s.scans.len()), ("old", 7));
        assert_eq!(read_recording(&p).unwrap().standard_messages, 0);
    }

    #[test]
    fn a_cut_file_yields_what_precedes_the_cut_and_garbage_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("run.mcap");
        let mut r = McapRecorder::create(&p).unwrap();
        // Incompressible ranges, so that the file spans many chunks.
        let mut x: u32 = 1;
        for k in 0..2000 {
            let ranges = (0..200)
                .map(|_| {
                    x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (x >> 8) as f32 / 1e6
                })
                .collect();
            let msg = ScanMsg {
                epoch: 5,
                seq: k,
                timestamp: k as f64,
                angle_min: -1.0,
                angle_increment: 0.01,
                ranges,
                sensor_pose_in_map: Pose2::default(),
                odom_pose: None,
            };
            r.write(&raw(
                "rescue/a/scan",
                RawKind::Sample,
                protocol::encode(&msg).unwrap(),
            ))
            .unwrap();
        }
        r.finish().unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let rec = read_recording(&cut).unwrap();
        assert!(rec.truncated.is_some());
        assert!(
            !rec.messages.is_empty() && rec.messages.len() < 2000,
            "{}",
            rec.messages.len()
        );

        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"this is not an mcap file at all").unwrap();
        let e = read_recording(&junk).unwrap_err();
        assert!(e.to_string().contains("junk.mcap"), "{e}");
    }
}

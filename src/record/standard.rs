//! Standard ROS 2 channels beside the raw link messages, so Foxglove, Lichtblick, the `mcap`
//! tools and `ros2 bag` show a recording without a plugin.
//!
//! [`StandardChannels`] watches the raw link messages a recorder writes and derives, per robot
//! (namespace `/<ns>` = the robot id as a ROS name, [`ros_namespace`]):
//!
//! | topic | type | what |
//! | --- | --- | --- |
//! | `/<ns>/map` | `nav_msgs/msg/OccupancyGrid` | the robot's own map as the station mirrors it; whole grid, at most once per [`StandardOptions::grid_period_ns`], at once on every resync and new layer, and once more at the end |
//! | `/<ns>/fallback_map` | `nav_msgs/msg/OccupancyGrid` | the station's fallback map of a scans-only robot, same rules |
//! | `/<ns>/path` | `nav_msgs/msg/Path` | the robot's path (its laser's track, as the station draws it), same rate |
//! | `/<ns>/scan` | `sensor_msgs/msg/LaserScan` | every scan, in frame `<ns>/laser` |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | `<ns>/map → <ns>/base_link` at every pose (or scan of a robot without poses) |
//! | `/tf_static` | `tf2_msgs/msg/TFMessage` | `<ns>/base_link → <ns>/laser`, the laser mounting from the robot's info |
//! | `/<ns>/cmd_vel` | `geometry_msgs/msg/Twist` | teleoperation set-points seen on the link |
//! | `/<ns>/camera/compressed` | `sensor_msgs/msg/CompressedImage` | camera frames ([`StandardChannels::camera`]) |
//! | `/rescue_station/markers` | `visualization_msgs/msg/MarkerArray` | the operator's victims and features ([`StandardChannels::markers`]) |
//!
//! All frames of one robot hang from `<ns>/map`, so choosing that display frame in Foxglove's 3D
//! panel shows map, path, scans, robot and markers together. Robots' maps are never merged: each
//! robot has its own root frame.
//!
//! The map is the station's own: the raw messages go through a [`StationState`] exactly as in the
//! station (same delta and resync rules, same fallback mapper), and its grids become OccupancyGrids
//! with the trinary convention of [`crate::mapping::occupancy`] (belief > 0 → 100, < 0 → 0,
//! 0 → −1). Plain state: no file, no thread; the recorder writes what it returns.

use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::link::protocol::{self, CameraMsg, CmdVelMsg, PoseMsg, RobotInfo, ScanMsg, Stream};
use crate::link::station::{Action, EventKind, QueryId};
use crate::link::{LayerKind, RawKind, RawMessage, StationConfig, StationState};
use crate::mapping::geometry::Pose2;
use crate::mapping::grid::BeliefGrid;
use crate::mapping::occupancy::OccupancyMap;
use crate::mapping::trajectory::Trajectory;
use crate::ros2::keys::{
    COMPRESSED_IMAGE, KnownType, LASER_SCAN, MARKER_ARRAY, OCCUPANCY_GRID, PATH, TF_MESSAGE, TWIST,
};
use crate::ros2::markers::marker_array;
use crate::ros2::msgs::{self, CdrError, Header, Quaternion, RosMessage, Time, Vector3};
use crate::session::annotations::Marker;

/// Topic of the transforms.
pub const TF_TOPIC: &str = "/tf";
/// Topic of the static transforms.
pub const TF_STATIC_TOPIC: &str = "/tf_static";
/// Topic of the operator's markers.
pub const MARKERS_TOPIC: &str = "/rescue_station/markers";

/// How the standard channels are derived.
#[derive(Clone, Debug)]
pub struct StandardOptions {
    /// The station rules the maps are mirrored with (fallback policy, fallback mapper numbers):
    /// give the station's own so the recorded map is the one the operator saw.
    pub station: StationConfig,
    /// Least time between two whole grids (or paths) of one robot, by arrival time, outside
    /// resyncs: 1 s.
    pub grid_period_ns: u64,
}

impl Default for StandardOptions {
    fn default() -> Self {
        Self {
            station: StationConfig::default(),
            grid_period_ns: 1_000_000_000,
        }
    }
}

/// One message for a standard channel.
#[derive(Clone, Debug, PartialEq)]
pub struct StandardMessage {
    /// ROS topic.
    pub topic: String,
    /// ROS type (`pkg/msg/Type`).
    pub ros_type: &'static str,
    /// CDR bytes with the encapsulation header.
    pub cdr: Vec<u8>,
    /// Arrival of the link message it was derived from, ns since the Unix epoch.
    pub log_time_ns: u64,
    /// The robot's time of the data, ns since the Unix epoch (the log time when unknown).
    pub publish_time_ns: u64,
    /// The robot it belongs to (None for the operator's markers).
    pub robot: Option<String>,
}

/// The robot id as a ROS name token: characters other than `A–Z a–z 0–9 _` become `_`, and a
/// leading digit gets an `r` in front (ROS names may not start with one). Frames and topics of
/// the robot use it; the channel metadata keeps the id itself.
pub fn ros_namespace(robot_id: &str) -> String {
    let mut s: String = robot_id
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    if s.is_empty() || s.starts_with(|c: char| c.is_ascii_digit()) {
        s.insert(0, 'r');
    }
    s
}

/// The map frame of a robot (`<ns>/map`): the root of its transforms.
pub fn map_frame(robot_id: &str) -> String {
    format!("{}/map", ros_namespace(robot_id))
}

fn base_frame(robot_id: &str) -> String {
    format!("{}/base_link", ros_namespace(robot_id))
}

fn laser_frame(robot_id: &str) -> String {
    format!("{}/laser", ros_namespace(robot_id))
}

fn topic(robot_id: &str, name: &str) -> String {
    format!("/{}/{name}", ros_namespace(robot_id))
}

fn ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Robot seconds → ns, for times that can be one (positive, finite, before 2286).
fn robot_ns(t: f64) -> Option<u64> {
    (t.is_finite() && t > 0.0 && t < 1e10).then_some((t * 1e9) as u64)
}

fn stamp(t: f64) -> Time {
    Time::from_secs_f64(t)
}

fn pose_msg(p: &Pose2) -> msgs::Pose {
    msgs::Pose {
        position: Vector3 {
            x: p.x,
            y: p.y,
            z: 0.0,
        },
        orientation: Quaternion::from_yaw(p.theta),
    }
}

fn transform(parent: String, child: String, t: f64, p: &Pose2) -> msgs::TransformStamped {
    msgs::TransformStamped {
        header: Header {
            stamp: stamp(t),
            frame_id: parent,
        },
        child_frame_id: child,
        transform: msgs::Transform {
            translation: Vector3 {
                x: p.x,
                y: p.y,
                z: 0.0,
            },
            rotation: Quaternion::from_yaw(p.theta),
        },
    }
}

/// A belief grid as a `nav_msgs/OccupancyGrid` in `frame` (None for a grid with nothing known).
pub fn occupancy_grid(grid: &BeliefGrid, frame: &str, t: f64) -> Option<msgs::OccupancyGrid> {
    let m = OccupancyMap::from_grid(grid)?;
    Some(msgs::OccupancyGrid {
        header: Header {
            stamp: stamp(t),
            frame_id: frame.to_string(),
        },
        info: msgs::MapMetaData {
            map_load_time: stamp(t),
            resolution: m.resolution as f32,
            width: m.width,
            height: m.height,
            origin: pose_msg(&Pose2::new(m.origin.0, m.origin.1, 0.0)),
        },
        data: msgs::Int8Array(m.data),
    })
}

/// A trajectory as a `nav_msgs/Path` in `frame`.
pub fn path_msg(path: &Trajectory, frame: &str, t: f64) -> msgs::Path {
    msgs::Path {
        header: Header {
            stamp: stamp(t),
            frame_id: frame.to_string(),
        },
        poses: path
            .poses()
            .iter()
            .map(|p| msgs::PoseStamped {
                header: Header {
                    stamp: stamp(p.timestamp),
                    frame_id: frame.to_string(),
                },
                pose: pose_msg(&p.pose),
            })
            .collect(),
    }
}

/// A link scan as a `sensor_msgs/LaserScan` in `frame`. Readings that are no reading on the link
/// (non-finite or ≤ 0) fall below `range_min`, which is how ROS tools skip a beam.
pub fn laser_scan(s: &ScanMsg, frame: &str, info: Option<&RobotInfo>) -> msgs::LaserScan {
    let n = s.ranges.len();
    let longest = s
        .ranges
        .iter()
        .copied()
        .filter(|r| r.is_finite())
        .fold(0.0f32, f32::max);
    let range_max = info.map_or(longest, |i| (i.sensor.max_range_m as f32).max(longest));
    let scan_time = info
        .map(|i| i.sensor.rate_hz)
        .filter(|r| r.is_finite() && *r > 0.0)
        .map_or(0.0, |r| (1.0 / r) as f32);
    msgs::LaserScan {
        header: Header {
            stamp: stamp(s.timestamp),
            frame_id: frame.to_string(),
        },
        angle_min: s.angle_min as f32,
        angle_max: (s.angle_min + s.angle_increment * n.saturating_sub(1) as f64) as f32,
        angle_increment: s.angle_increment as f32,
        time_increment: 0.0,
        scan_time,
        range_min: 1e-3,
        range_max,
        ranges: s.ranges.clone(),
        intensities: Vec::new(),
    }
}

/// What was last written for one robot.
#[derive(Debug, Default)]
struct RobotOut {
    /// Per map kind: (layer, version) last written and when.
    grids: HashMap<LayerKindKey, (u64, u64, u64)>,
    /// Map kinds whose grid changed since.
    grid_dirty: HashMap<LayerKindKey, bool>,
    /// Written at once, whatever the rate (resync, new layer).
    grid_forced: HashMap<LayerKindKey, bool>,
    path_dirty: bool,
    path_written_ns: Option<u64>,
    /// The laser mounting last written to `/tf_static`.
    mounting: Option<Pose2>,
    /// Epochs in which `pose` messages arrived (then scans add no transform).
    pose_epochs: Vec<u64>,
    /// Latest robot time seen, for the headers of grids and paths.
    robot_time: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum LayerKindKey {
    Onboard,
    Fallback,
}

impl LayerKindKey {
    fn of(kind: LayerKind) -> Self {
        match kind {
            LayerKind::Onboard => Self::Onboard,
            LayerKind::Fallback => Self::Fallback,
        }
    }

    fn kind(self) -> LayerKind {
        match self {
            Self::Onboard => LayerKind::Onboard,
            Self::Fallback => LayerKind::Fallback,
        }
    }

    fn topic(self) -> &'static str {
        match self {
            Self::Onboard => "map",
            Self::Fallback => "fallback_map",
        }
    }
}

/// Where an encoded message goes.
struct Target<'a> {
    topic: String,
    ty: &'static KnownType,
    log_time_ns: u64,
    robot_time: Option<f64>,
    robot: Option<&'a str>,
}

/// Derives the standard channels from the raw link messages (see the module docs).
pub struct StandardChannels {
    options: StandardOptions,
    state: StationState,
    /// The query each robot's state waits on, per stream, so that replies find it.
    awaiting: HashMap<(String, Stream), QueryId>,
    robots: BTreeMap<String, RobotOut>,
    last_log_ns: u64,
    encode_errors: u64,
}

impl StandardChannels {
    /// Starts with no robot known.
    pub fn new(options: StandardOptions) -> Self {
        let state = StationState::new(options.station.clone());
        Self {
            options,
            state,
            awaiting: HashMap::new(),
            robots: BTreeMap::new(),
            last_log_ns: 0,
            encode_errors: 0,
        }
    }

    /// The station state the maps and paths come from (what the recording shows).
    pub fn state(&self) -> &StationState {
        &self.state
    }

    /// Messages that could not be encoded (counted, logged once; the raw message is kept anyway).
    pub fn encode_errors(&self) -> u64 {
        self.encode_errors
    }

    fn encode<T: RosMessage>(&mut self, out: &mut Vec<StandardMessage>, to: Target, value: &T) {
        match msgs::encode(value) {
            Ok(cdr) => out.push(StandardMessage {
                topic: to.topic,
                ros_type: to.ty.ros_name,
                cdr,
                log_time_ns: to.log_time_ns,
                publish_time_ns: to.robot_time.and_then(robot_ns).unwrap_or(to.log_time_ns),
                robot: to.robot.map(str::to_string),
            }),
            Err(e) => self.encode_error(&to.topic, &e),
        }
    }

    fn encode_error(&mut self, topic: &str, e: &CdrError) {
        if self.encode_errors == 0 {
            tracing::warn!(
                "recording: cannot encode a {topic} message ({e}); its raw link message is kept (further ones are counted)"
            );
        }
        self.encode_errors += 1;
    }

    /// Takes one raw link message (as the recorder writes it) and returns the standard messages it
    /// gives now.
    pub fn on_message(&mut self, msg: &RawMessage) -> Vec<StandardMessage> {
        let log_ns = ns(msg.received);
        self.last_log_ns = self.last_log_ns.max(log_ns);
        let now = Instant::now();
        let robot = msg.robot.as_str();
        let actions = match msg.kind {
            RawKind::PresenceUp => self.state.on_presence(robot, true, now),
            RawKind::PresenceDown => self.state.on_presence(robot, false, now),
            RawKind::Reply => {
                let query = self
                    .awaiting
                    .get(&(msg.robot.clone(), msg.stream))
                    .copied()
                    .unwrap_or(0);
                let mut actions = self
                    .state
                    .on_reply(robot, msg.stream, query, &msg.payload, now);
                // A recording holds the replies, not when each query ended: a recorded info
                // reply is taken as the whole answer (the live station waits for the query's end
                // before it believes an info, to see a second claimant of the id).
                if msg.stream == Stream::Info {
                    actions.extend(self.state.on_query_done(robot, Stream::Info, query, now));
                }
                actions
            }
            RawKind::Sample => self.state.on_sample(robot, msg.stream, &msg.payload, now),
        };
        for a in actions {
            let (r, stream, q) = match a {
                Action::QuerySnapshot { robot, query } => (robot, Stream::MapSnapshot, query),
                Action::QueryPath { robot, query } => (robot, Stream::Path, query),
                Action::QueryInfo { robot, query } => (robot, Stream::Info, query),
            };
            self.awaiting.insert((r, stream), q);
        }
        let mut out = Vec::new();
        self.robots.entry(msg.robot.clone()).or_default();
        for e in self.state.drain_events() {
            self.on_event(&e.robot, &e.kind);
        }
        if msg.kind == RawKind::Sample {
            self.sample_messages(msg, log_ns, &mut out);
        }
        self.mounting_message(robot, log_ns, &mut out);
        self.due_maps(robot, log_ns, false, &mut out);
        out
    }

    fn on_event(&mut self, robot: &str, kind: &EventKind) {
        let r = self.robots.entry(robot.to_string()).or_default();
        match kind {
            EventKind::LayerUpdated { kind, .. } => {
                r.grid_dirty.insert(LayerKindKey::of(*kind), true);
            }
            EventKind::LayerAdded { layer } => {
                let kind = self
                    .state
                    .robot(robot)
                    .and_then(|s| s.layer(*layer))
                    .map(|l| LayerKindKey::of(l.kind()));
                if let Some(k) = kind {
                    r.grid_dirty.insert(k, true);
                    r.grid_forced.insert(k, true);
                }
            }
            EventKind::Resynced { .. } => {
                r.grid_dirty.insert(LayerKindKey::Onboard, true);
                r.grid_forced.insert(LayerKindKey::Onboard, true);
            }
            EventKind::PathUpdated => r.path_dirty = true,
            EventKind::Presence { .. }
            | EventKind::ResyncStarted(_)
            | EventKind::Info
            | EventKind::Conflict { .. } => {}
        }
    }

    /// Scans, transforms and set-points carried by a sample.
    fn sample_messages(&mut self, msg: &RawMessage, log_ns: u64, out: &mut Vec<StandardMessage>) {
        let robot = msg.robot.as_str();
        let current = self.state.robot(robot).and_then(|r| r.current_epoch());
        match msg.stream {
            Stream::Scan => {
                let Ok(s) = protocol::decode::<ScanMsg>(Stream::Scan, &msg.payload) else {
                    return;
                };
                if current != Some(s.epoch) {
                    return;
                }
                let info = self.state.robot(robot).and_then(|r| r.info()).cloned();
                let scan = laser_scan(&s, &laser_frame(robot), info.as_ref());
                self.note_time(robot, s.timestamp);
                self.encode(
                    out,
                    Target {
                        topic: topic(robot, "scan"),
                        ty: &LASER_SCAN,
                        log_time_ns: log_ns,
                        robot_time: Some(s.timestamp),
                        robot: Some(robot),
                    },
                    &scan,
                );
                let posed = self
                    .robots
                    .get(robot)
                    .is_some_and(|r| r.pose_epochs.contains(&s.epoch));
                if !posed {
                    self.pose_transform(robot, s.timestamp, &s.sensor_pose_in_map, log_ns, out);
                }
            }
            Stream::Pose => {
                let Ok(p) = protocol::decode::<PoseMsg>(Stream::Pose, &msg.payload) else {
                    return;
                };
                if current != Some(p.epoch) {
                    return;
                }
                let r = self.robots.entry(robot.to_string()).or_default();
                if !r.pose_epochs.contains(&p.epoch) {
                    r.pose_epochs.push(p.epoch);
                }
                self.note_time(robot, p.timestamp);
                self.pose_transform(robot, p.timestamp, &p.sensor_pose_in_map, log_ns, out);
            }
            Stream::CmdVel => {
                let Ok(c) = protocol::decode::<CmdVelMsg>(Stream::CmdVel, &msg.payload) else {
                    return;
                };
                let twist = msgs::Twist {
                    linear: Vector3 {
                        x: c.linear,
                        y: 0.0,
                        z: 0.0,
                    },
                    angular: Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: c.angular,
                    },
                };
                self.encode(
                    out,
                    Target {
                        topic: topic(robot, "cmd_vel"),
                        ty: &TWIST,
                        log_time_ns: log_ns,
                        robot_time: Some(c.timestamp),
                        robot: Some(robot),
                    },
                    &twist,
                );
            }
            // Camera frames of the native link (a sim's or robot's forward camera) become
            // `CompressedImage`s, so a recording shows what the operator saw.
            Stream::Camera => {
                let Ok(c) = protocol::decode::<CameraMsg>(Stream::Camera, &msg.payload) else {
                    return;
                };
                if current != Some(c.epoch) {
                    return;
                }
                let at = UNIX_EPOCH + Duration::from_nanos(log_ns);
                out.extend(self.camera(robot, c.timestamp, &c.format, &c.data, at));
            }
            _ => {}
        }
    }

    fn note_time(&mut self, robot: &str, t: f64) {
        if t.is_finite() {
            let r = self.robots.entry(robot.to_string()).or_default();
            r.robot_time = r.robot_time.max(t);
        }
    }

    /// `robot_from_sensor` from the robot's info (identity until it is known).
    fn mounting(&self, robot: &str) -> Pose2 {
        self.state
            .robot(robot)
            .and_then(|r| r.info())
            .map(|i| i.sensor.robot_from_sensor)
            .filter(Pose2::is_finite)
            .unwrap_or_default()
    }

    /// `<ns>/map → <ns>/base_link` for a sensor pose in the map.
    fn pose_transform(
        &mut self,
        robot: &str,
        t: f64,
        sensor_in_map: &Pose2,
        log_ns: u64,
        out: &mut Vec<StandardMessage>,
    ) {
        if !sensor_in_map.is_finite() {
            return;
        }
        let map_from_robot = sensor_in_map.compose(&self.mounting(robot).inverse());
        let tf = msgs::TfMessage {
            transforms: vec![transform(
                map_frame(robot),
                base_frame(robot),
                t,
                &map_from_robot,
            )],
        };
        self.encode(
            out,
            Target {
                topic: TF_TOPIC.to_string(),
                ty: &TF_MESSAGE,
                log_time_ns: log_ns,
                robot_time: Some(t),
                robot: Some(robot),
            },
            &tf,
        );
    }

    /// `/tf_static` for the laser mounting, the first time and whenever the info changes it.
    fn mounting_message(&mut self, robot: &str, log_ns: u64, out: &mut Vec<StandardMessage>) {
        let mounting = self.mounting(robot);
        let Some(r) = self.robots.get_mut(robot) else {
            return;
        };
        if r.mounting == Some(mounting) {
            return;
        }
        r.mounting = Some(mounting);
        let t = r.robot_time;
        let tf = msgs::TfMessage {
            transforms: vec![transform(
                base_frame(robot),
                laser_frame(robot),
                t,
                &mounting,
            )],
        };
        self.encode(
            out,
            Target {
                topic: TF_STATIC_TOPIC.to_string(),
                ty: &TF_MESSAGE,
                log_time_ns: log_ns,
                robot_time: None,
                robot: Some(robot),
            },
            &tf,
        );
    }

    /// Whole grids and paths that are due (all that changed, with `flush`).
    fn due_maps(&mut self, robot: &str, log_ns: u64, flush: bool, out: &mut Vec<StandardMessage>) {
        let period = self.options.grid_period_ns;
        let due = |last: Option<u64>| {
            last.is_none_or(|l| log_ns < l || log_ns.saturating_sub(l) >= period)
        };
        for key in [LayerKindKey::Onboard, LayerKindKey::Fallback] {
            let Some(r) = self.robots.get(robot) else {
                return;
            };
            if !r.grid_dirty.get(&key).copied().unwrap_or(false) {
                continue;
            }
            let forced = r.grid_forced.get(&key).copied().unwrap_or(false);
            let last = r.grids.get(&key).map(|g| g.2);
            if !(flush || forced || due(last)) {
                continue;
            }
            let t = r.robot_time;
            let layer = self
                .state
                .robot(robot)
                .and_then(|s| s.current_layer(key.kind()))
                .map(|l| {
                    (
                        l.id(),
                        l.version(),
                        occupancy_grid(l.grid(), &map_frame(robot), t),
                    )
                });
            let Some(r) = self.robots.get_mut(robot) else {
                return;
            };
            r.grid_dirty.insert(key, false);
            r.grid_forced.insert(key, false);
            let Some((id, version, grid)) = layer else {
                continue;
            };
            if r.grids
                .get(&key)
                .is_some_and(|g| (g.0, g.1) == (id, version))
            {
                continue;
            }
            r.grids.insert(key, (id, version, log_ns));
            if let Some(g) = grid {
                self.encode(
                    out,
                    Target {
                        topic: topic(robot, key.topic()),
                        ty: &OCCUPANCY_GRID,
                        log_time_ns: log_ns,
                        robot_time: Some(t),
                        robot: Some(robot),
                    },
                    &g,
                );
            }
        }
        let Some(r) = self.robots.get(robot) else {
            return;
        };
        if r.path_dirty && (flush || due(r.path_written_ns)) {
            let t = r.robot_time;
            let path = self
                .state
                .robot(robot)
                .and_then(|s| s.current_path())
                .map(|p| path_msg(p, &map_frame(robot), t));
            if let Some(r) = self.robots.get_mut(robot) {
                r.path_dirty = false;
                r.path_written_ns = Some(log_ns);
            }
            if let Some(p) = path {
                self.encode(
                    out,
                    Target {
                        topic: topic(robot, "path"),
                        ty: &PATH,
                        log_time_ns: log_ns,
                        robot_time: Some(t),
                        robot: Some(robot),
                    },
                    &p,
                );
            }
        }
    }

    /// Everything that changed since it was last written, whatever the rate: call once at the
    /// end of a recording so that its last grid and path are the station's final ones.
    pub fn finish(&mut self) -> Vec<StandardMessage> {
        let mut out = Vec::new();
        let log_ns = self.last_log_ns.max(ns(SystemTime::now()));
        let robots: Vec<String> = self.robots.keys().cloned().collect();
        for r in robots {
            self.due_maps(&r, log_ns, true, &mut out);
        }
        out
    }

    /// The operator's markers as one `MarkerArray` on [`MARKERS_TOPIC`] (a full picture: it
    /// starts with `DELETEALL`), each marker in the map frame of the robot it was placed on
    /// (`map` when it names none).
    pub fn markers<'a>(
        &mut self,
        markers: impl IntoIterator<Item = &'a Marker>,
        at: SystemTime,
    ) -> Vec<StandardMessage> {
        let log_ns = ns(at);
        let t = log_ns as f64 * 1e-9;
        let mut by_frame: BTreeMap<String, Vec<&Marker>> = BTreeMap::new();
        for m in markers {
            let frame = m
                .robot_id
                .as_deref()
                .map_or_else(|| "map".to_string(), map_frame);
            by_frame.entry(frame).or_default().push(m);
        }
        let mut all = marker_array(std::iter::empty(), "map", t);
        for (frame, ms) in by_frame {
            // Each group's own DELETEALL is dropped: one at the start clears everything.
            all.markers
                .extend(marker_array(ms, &frame, t).markers.into_iter().skip(1));
        }
        let mut out = Vec::new();
        self.encode(
            &mut out,
            Target {
                topic: MARKERS_TOPIC.to_string(),
                ty: &MARKER_ARRAY,
                log_time_ns: log_ns,
                robot_time: None,
                robot: None,
            },
            &all,
        );
        out
    }

    /// One camera frame of a robot (compressed bytes as the camera sent them, `format` "jpeg" or
    /// "png") as `sensor_msgs/CompressedImage` on `/<ns>/camera/compressed`, frame `<ns>/camera`.
    pub fn camera(
        &mut self,
        robot: &str,
        timestamp: f64,
        format: &str,
        data: &[u8],
        received: SystemTime,
    ) -> Vec<StandardMessage> {
        let img = msgs::CompressedImage {
            header: Header {
                stamp: stamp(timestamp),
                frame_id: format!("{}/camera", ros_namespace(robot)),
            },
            format: format.to_string(),
            data: msgs::ByteArray(data.to_vec()),
        };
        let mut out = Vec::new();
        self.encode(
            &mut out,
            Target {
                topic: topic(robot, "camera/compressed"),
                ty: &COMPRESSED_IMAGE,
                log_time_ns: ns(received),
                robot_time: Some(timestamp),
                robot: Some(robot),
            },
            &img,
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::protocol::{MapUpdate, SensorInfo, encode};
    use crate::mapping::grid::CellIndex;
    use crate::mapping::mapper::MapperConfig;

    fn at(ms: u64) -> SystemTime {
        UNIX_EPOCH + Duration::from_secs(1_700_000_000) + Duration::from_millis(ms)
    }

    fn raw(robot: &str, stream: Stream, kind: RawKind, payload: Vec<u8>, ms: u64) -> RawMessage {
        RawMessage {
            key: protocol::key(robot, stream),
            robot: robot.into(),
            stream,
            kind,
            payload,
            received: at(ms),
        }
    }

    fn info(id: &str, onboard: bool) -> Vec<u8> {
        encode(&RobotInfo {
            robot_id: id.into(),
            name: id.into(),
            simulated: true,
            epoch: 5,
            onboard_mapper: onboard,
            sensor: SensorInfo {
                model: "test".into(),
                beams: 3,
                angle_min: -0.5,
                angle_increment: 0.5,
                max_range_m: 4.0,
                reliable_range_m: 3.0,
                rate_hz: 4.0,
                robot_from_sensor: Pose2::new(0.2, 0.0, 0.0),
            },
            mapper: onboard.then(MapperConfig::default),
            software: "test".into(),
        })
        .unwrap()
    }

    fn scan(seq: u64, pose: Pose2) -> Vec<u8> {
        encode(&ScanMsg {
            epoch: 5,
            seq,
            timestamp: 100.0 + seq as f64,
            angle_min: -0.5,
            angle_increment: 0.5,
            ranges: vec![1.0, f32::NAN, 2.0],
            sensor_pose_in_map: pose,
            odom_pose: None,
        })
        .unwrap()
    }

    fn of<'a>(out: &'a [StandardMessage], topic: &str) -> Vec<&'a StandardMessage> {
        out.iter().filter(|m| m.topic == topic).collect()
    }

    #[test]
    fn robot_ids_become_ros_names() {
        assert_eq!(ros_namespace("sim"), "sim");
        assert_eq!(ros_namespace("robot-2"), "robot_2");
        assert_eq!(ros_namespace("7up"), "r7up");
        assert_eq!(map_frame("a-b"), "a_b/map");
    }

    #[test]
    fn whole_grids_at_most_once_a_second_at_once_on_resync_and_the_last_at_the_end() {
        let mut sc = StandardChannels::new(StandardOptions::default());
        let mut out = Vec::new();
        out.extend(sc.on_message(&raw("r", Stream::Alive, RawKind::PresenceUp, vec![], 0)));
        out.extend(sc.on_message(&raw("r", Stream::Info, RawKind::Reply, info("r", true), 10)));
        let mut grid = BeliefGrid::new(0.25).unwrap();
        grid.set(CellIndex::new(0, 0), 50);
        grid.set(CellIndex::new(1, 0), -50);
        let snap = encode(&MapUpdate::from_delta(5, 250, &grid.snapshot())).unwrap();
        out.extend(sc.on_message(&raw("r", Stream::MapSnapshot, RawKind::Reply, snap, 100)));
        assert_eq!(of(&out, "/r/map").len(), 1, "the resync is written at once");
        // Deltas every 100 ms for 2 s: one whole grid per second at most.
        for k in 1..=20 {
            let before = grid.version();
            grid.set(CellIndex::new(k, 3), 40);
            let d = encode(&MapUpdate::from_delta(5, 250, &grid.changes_since(before))).unwrap();
            out.extend(sc.on_message(&raw(
                "r",
                Stream::MapDelta,
                RawKind::Sample,
                d,
                100 + 100 * k as u64,
            )));
        }
        let grids = of(&out, "/r/map");
        assert_eq!(grids.len(), 3, "resync at 0.1 s, then 1.1 s and 2.1 s");
        for w in grids.windows(2) {
            assert!(w[1].log_time_ns - w[0].log_time_ns >= 1_000_000_000);
        }
        // Nothing due yet for the last deltas; the end writes the final grid.
        grid.set(CellIndex::new(-4, -4), 90);
        let before = grid.version() - 1;
        let d = encode(&MapUpdate::from_delta(5, 250, &grid.changes_since(before))).unwrap();
        out.extend(sc.on_message(&raw("r", Stream::MapDelta, RawKind::Sample, d, 2150)));
        let fin = sc.finish();
        let last = of(&fin, "/r/map");
        assert_eq!(last.len(), 1);
        let g: msgs::OccupancyGrid = msgs::decode(&last[0].cdr).unwrap();
        let want = OccupancyMap::from_grid(&grid).unwrap();
        assert_eq!((g.info.width, g.info.height), (want.width, want.height));
        assert_eq!(g.data.0, want.data);
        assert_eq!(
            (g.info.origin.position.x, g.info.origin.position.y),
            (want.origin.0, want.origin.1)
        );
        assert_eq!(g.header.frame_id, "r/map");
        assert!(sc.finish().is_empty(), "nothing new: nothing written twice");
        // The laser mounting went to /tf_static once the info was known.
        let statics = of(&out, TF_STATIC_TOPIC);
        let tf: msgs::TfMessage = msgs::decode(&statics.last().unwrap().cdr).unwrap();
        assert_eq!(tf.transforms[0].child_frame_id, "r/laser");
        assert_eq!(tf.transforms[0].transform.translation.x, 0.2);
    }

    #[test]
    fn scans_of_a_robot_without_a_mapper_give_scans_transforms_and_the_fallback_map() {
        let mut sc = StandardChannels::new(StandardOptions::default());
        let mut out = Vec::new();
        out.extend(sc.on_message(&raw(
            "s",
            Stream::Info,
            RawKind::Sample,
            info("s", false),
            0,
        )));
        let sensor = Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        for k in 0..5 {
            out.extend(sc.on_message(&raw(
                "s",
                Stream::Scan,
                RawKind::Sample,
                scan(k, sensor),
                100 * k,
            )));
        }
        out.extend(sc.finish());
        let scans = of(&out, "/s/scan");
        assert_eq!(scans.len(), 5);
        let s: msgs::LaserScan = msgs::decode(&scans[0].cdr).unwrap();
        assert_eq!(s.header.frame_id, "s/laser");
        assert_eq!((s.angle_min, s.angle_max, s.range_max), (-0.5, 0.5, 4.0));
        assert!(s.ranges[1].is_nan(), "no reading stays no reading");
        assert_eq!(s.scan_time, 0.25);
        assert_eq!(scans[0].publish_time_ns, 100_000_000_000);
        // No pose stream: each scan places the robot; base = sensor ∘ mounting⁻¹.
        let tfs = of(&out, TF_TOPIC);
        assert_eq!(tfs.len(), 5);
        let tf: msgs::TfMessage = msgs::decode(&tfs[0].cdr).unwrap();
        let t = &tf.transforms[0];
        assert_eq!(
            (t.header.frame_id.as_str(), t.child_frame_id.as_str()),
            ("s/map", "s/base_link")
        );
        assert!((t.transform.translation.x - 1.0).abs() < 1e-12);
        assert!((t.transform.translation.y - 1.8).abs() < 1e-12);
        let fallback = of(&out, "/s/fallback_map");
        assert!(!fallback.is_empty());
        assert!(of(&out, "/s/map").is_empty());
        let g: msgs::OccupancyGrid = msgs::decode(&fallback.last().unwrap().cdr).unwrap();
        let station = sc.state().robot("s").unwrap();
        let want =
            OccupancyMap::from_grid(station.current_layer(LayerKind::Fallback).unwrap().grid())
                .unwrap();
        assert_eq!(g.data.0, want.data);
        let paths = of(&out, "/s/path");
        let p: msgs::Path = msgs::decode(&paths.last().unwrap().cdr).unwrap();
        assert_eq!(p.poses.len(), 5);
        assert_eq!(p.header.frame_id, "s/map");
    }

    #[test]
    fn markers_go_to_their_robots_map_frames() {
        use crate::session::annotations::{Annotations, Edit};
        let mut a = Annotations::new();
        let now = chrono::Utc::now();
        for (x, robot) in [(1.0, Some("a")), (2.0, Some("b-1")), (3.0, None)] {
            a.apply(
                Edit::AddVictim {
                    x,
                    y: 0.0,
                    robot_id: robot.map(str::to_string),
                },
                now,
            )
            .unwrap();
        }
        let mut sc = StandardChannels::new(StandardOptions::default());
        let out = sc.markers(a.markers(), at(0));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].topic, MARKERS_TOPIC);
        let arr: msgs::MarkerArray = msgs::decode(&out[0].cdr).unwrap();
        assert_eq!(arr.markers[0].action, msgs::ACTION_DELETEALL);
        assert_eq!(
            arr.markers
                .iter()
                .filter(|m| m.action == msgs::ACTION_DELETEALL)
                .count(),
            1
        );
        let frame_of = |x: f64| {
            arr.markers
                .iter()
                .find(|m| m.ns == "victims" && m.pose.position.x == x)
                .map(|m| m.header.frame_id.clone())
        };
        assert_eq!(frame_of(1.0).as_deref(), Some("a/map"));
        assert_eq!(frame_of(2.0).as_deref(), Some("b_1/map"));
        assert_eq!(frame_of(3.0).as_deref(), Some("map"));
    }

    #[test]
    fn camera_frames_and_set_points_are_standard_messages() {
        let mut sc = StandardChannels::new(StandardOptions::default());
        let out = sc.camera("c", 12.5, "jpeg", &[0xff, 0xd8, 0xff], at(0));
        let img: msgs::CompressedImage = msgs::decode(&out[0].cdr).unwrap();
        assert_eq!(out[0].topic, "/c/camera/compressed");
        assert_eq!(
            (img.format.as_str(), &img.data.0[..]),
            ("jpeg", &[0xff, 0xd8, 0xff][..])
        );
        assert_eq!(img.header.frame_id, "c/camera");
        let cmd = encode(&CmdVelMsg {
            seq: 1,
            timestamp: 5.0,
            linear: 0.3,
            angular: -0.2,
        })
        .unwrap();
        let out = sc.on_message(&raw("c", Stream::CmdVel, RawKind::Sample, cmd, 10));
        let tw: msgs::Twist = msgs::decode(&of(&out, "/c/cmd_vel")[0].cdr).unwrap();
        assert_eq!((tw.linear.x, tw.angular.z), (0.3, -0.2));
        // Garbage on a stream is the link's business: no standard message, no panic.
        let out = sc.on_message(&raw("c", Stream::Scan, RawKind::Sample, vec![1, 2, 3], 20));
        assert!(of(&out, "/c/scan").is_empty());
    }
}

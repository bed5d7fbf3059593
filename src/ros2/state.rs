//! The station's view of one ROS 2 robot, as plain state (no Zenoh in here, so every rule is testable
//! with bytes): presence from liveliness tokens, per-topic health, the transform tree, the fallback
//! mapper fed from `/scan`, the robot's own `/map` (+ `/map_updates`) as a layer, and its `Path`.
//!
//! Scans wait up to [`Ros2Config::scan_wait`] for the transform at their stamp (odometry often
//! arrives just after the scan it belongs to); after that they are placed with the nearest sample
//! within the tf tolerance, or dropped and counted.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::mapping::camera::CameraFrame;
use crate::mapping::mapper::{ConfigError, Mapper, MapperConfig};
use crate::mapping::scan::LaserScan;
use crate::mapping::scanmatch::{
    CorrectedMapper, CorrectionStats, PoseCorrection, RebuildJob, RebuiltGrid, ScanMatchConfig,
    ScanMatchError,
};
use crate::mapping::trajectory::Trajectory;

use super::convert::{RosMapLayer, scan_from_ros, trajectory_from_path};
use super::keys::{self, EntityKind, KeyError, KeyFormat, KnownType, Naming};
use super::msgs;
use super::tf::{TfBuffer, TfError, planar};

/// What a subscribed topic is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// `sensor_msgs/LaserScan`.
    Scan,
    /// `nav_msgs/Odometry`.
    Odom,
    /// `tf2_msgs/TFMessage`, dynamic.
    Tf,
    /// `tf2_msgs/TFMessage`, static (latched).
    TfStatic,
    /// `nav_msgs/OccupancyGrid` (latched).
    Map,
    /// `map_msgs/OccupancyGridUpdate`.
    MapUpdates,
    /// `nav_msgs/Path`.
    Path,
    /// `sensor_msgs/CompressedImage`: the operator's camera.
    Camera,
}

impl Role {
    /// Every role.
    pub const ALL: [Role; 8] = [
        Role::Scan,
        Role::Odom,
        Role::Tf,
        Role::TfStatic,
        Role::Map,
        Role::MapUpdates,
        Role::Path,
        Role::Camera,
    ];

    /// The message type.
    pub fn known_type(self) -> KnownType {
        match self {
            Role::Scan => keys::LASER_SCAN,
            Role::Odom => keys::ODOMETRY,
            Role::Tf | Role::TfStatic => keys::TF_MESSAGE,
            Role::Map => keys::OCCUPANCY_GRID,
            Role::MapUpdates => keys::OCCUPANCY_GRID_UPDATE,
            Role::Path => keys::PATH,
            Role::Camera => keys::COMPRESSED_IMAGE,
        }
    }

    /// Latched topics, fetched from the publisher's history on late join.
    pub fn is_latched(self) -> bool {
        matches!(self, Role::Map | Role::TfStatic)
    }
}

/// Default camera topic: image_transport's compressed stream of the usual camera name.
pub const DEFAULT_CAMERA_TOPIC: &str = "camera/image_raw/compressed";
/// Camera frames are decoded at most this often; the others are counted and skipped (a person
/// cannot use more, and decoding must not starve the scans).
pub const CAMERA_MIN_PERIOD: Duration = Duration::from_millis(66);

/// A camera message's picture, decoded.
#[derive(Clone, Debug)]
pub struct CameraPixels {
    /// The sender's stamp, seconds.
    pub stamp_s: f64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGBA, row-major from the top-left.
    pub rgba: Vec<u8>,
    /// `jpeg` or `png`.
    pub format: String,
    /// The compressed image as received (evidence for the operator's markers).
    pub data: std::sync::Arc<[u8]>,
}

/// Decodes a `sensor_msgs/CompressedImage` payload down to its pixels; the error names what failed.
pub fn decode_camera(payload: &[u8]) -> Result<CameraPixels, String> {
    let img = msgs::decode::<msgs::CompressedImage>(payload).map_err(|e| e.to_string())?;
    let (width, height, rgba) =
        crate::mapping::camera::decode(&img.format, &img.data.0).map_err(|e| e.to_string())?;
    let format = crate::mapping::camera::normalized_format(&img.format, &img.data.0).to_string();
    Ok(CameraPixels {
        stamp_s: img.header.stamp.as_secs_f64(),
        width,
        height,
        rgba,
        format,
        data: img.data.0.into(),
    })
}

/// Topic names, relative ones resolved under the namespace (`scan` → `/robot1/scan`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicNames {
    /// LaserScan topic.
    pub scan: String,
    /// Odometry topic.
    pub odom: String,
    /// Dynamic transforms.
    pub tf: String,
    /// Static transforms.
    pub tf_static: String,
    /// The robot's map.
    pub map: String,
    /// Partial map updates.
    pub map_updates: String,
    /// The robot's path.
    pub path: String,
    /// The camera (`sensor_msgs/CompressedImage`).
    pub camera: String,
}

impl Default for TopicNames {
    fn default() -> Self {
        Self {
            scan: "scan".into(),
            odom: "odom".into(),
            tf: "tf".into(),
            tf_static: "tf_static".into(),
            map: "map".into(),
            map_updates: "map_updates".into(),
            path: "path".into(),
            camera: DEFAULT_CAMERA_TOPIC.into(),
        }
    }
}

impl TopicNames {
    /// The name configured for a role.
    pub fn get(&self, role: Role) -> &str {
        match role {
            Role::Scan => &self.scan,
            Role::Odom => &self.odom,
            Role::Tf => &self.tf,
            Role::TfStatic => &self.tf_static,
            Role::Map => &self.map,
            Role::MapUpdates => &self.map_updates,
            Role::Path => &self.path,
            Role::Camera => &self.camera,
        }
    }
}

/// How to reach and interpret one ROS 2 robot.
#[derive(Clone, Debug)]
pub struct Ros2Config {
    /// Key layout and domain.
    pub naming: Naming,
    /// Robot namespace (`/robot1`, or empty).
    pub namespace: String,
    /// Topic names.
    pub topics: TopicNames,
    /// Frame the fallback map and the path are built in.
    pub fixed_frame: String,
    /// Fallback mapper settings.
    pub mapper: MapperConfig,
    /// How the fallback mapper places scans: at the tf pose, or corrected by scan matching.
    pub pose_correction: PoseCorrection,
    /// How long a scan may wait for its transform.
    pub scan_wait: Duration,
    /// Scans held at most while waiting (older ones are placed or dropped first).
    pub pending_limit: usize,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            naming: Naming {
                format: KeyFormat::RmwZenoh,
                domain: 0,
            },
            namespace: String::new(),
            topics: TopicNames::default(),
            fixed_frame: "odom".into(),
            mapper: MapperConfig::default(),
            pose_correction: PoseCorrection::None,
            scan_wait: Duration::from_millis(500),
            pending_limit: 64,
        }
    }
}

impl Ros2Config {
    /// The full ROS name of a role's topic.
    pub fn topic(&self, role: Role) -> Result<String, KeyError> {
        keys::resolve_topic(&self.namespace, self.topics.get(role))
    }

    /// The station-side id of this robot: `ros2:<namespace>` (or `ros2:/`).
    pub fn robot_id(&self) -> String {
        let ns = self.namespace.trim_end_matches('/');
        if ns.is_empty() {
            "ros2:/".to_string()
        } else if ns.starts_with('/') {
            format!("ros2:{ns}")
        } else {
            format!("ros2:/{ns}")
        }
    }
}

/// Health of one subscribed topic, shown like a native robot's streams.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TopicHealth {
    /// Full ROS name.
    pub topic: String,
    /// Messages received.
    pub messages: u64,
    /// Payload bytes received.
    pub bytes: u64,
    /// Messages that did not decode (or were refused: bad sizes, frames).
    pub decode_errors: u64,
    /// Messages lost, from gaps in rmw_zenoh's per-publisher sequence numbers.
    pub lost: u64,
    /// Live publishers announced by liveliness tokens.
    pub publishers: usize,
    /// Set when a publisher announces another type on this topic.
    pub type_mismatch: Option<String>,
    /// Last error, for the operator.
    pub last_error: Option<String>,
    /// Transforms or odometry stamped far in the future of the robot's clock: refused.
    pub future_stamps: u64,
    #[serde(skip)]
    last_at: Option<Instant>,
    #[serde(skip)]
    last_seq: BTreeMap<[u8; 16], i64>,
}

impl TopicHealth {
    /// Time since the last message.
    pub fn age(&self, now: Instant) -> Option<Duration> {
        self.last_at.map(|t| now.saturating_duration_since(t))
    }
}

/// Counters of the scan pipeline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ScanCounters {
    /// Scans inserted into the fallback map.
    pub inserted: u64,
    /// Scans dropped: no transform to the fixed frame at their stamp.
    pub no_transform: u64,
    /// Scans dropped because too many were waiting.
    pub overflow: u64,
}

/// Events the GUI / CLI may want to report once.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Ros2Event {
    /// First publisher of our topics appeared, or the last one left.
    Presence(bool),
    /// A full `/map` arrived (count so far).
    MapReceived(u64),
}

/// One ROS 2 robot as the station sees it.
pub struct Ros2Robot {
    config: Ros2Config,
    topics: BTreeMap<Role, String>,
    health: BTreeMap<Role, TopicHealth>,
    publishers: BTreeSet<String>,
    tf: TfBuffer,
    pending: VecDeque<(Instant, msgs::LaserScan)>,
    mapper: crate::link::fallback::FallbackLayer,
    path: Trajectory,
    robot_path: Option<Trajectory>,
    map: Option<RosMapLayer>,
    last_scan: Option<LaserScan>,
    camera: Option<std::sync::Arc<CameraFrame>>,
    camera_frames: u64,
    camera_skipped: u64,
    counters: ScanCounters,
    bad_tokens: u64,
    events: Vec<Ros2Event>,
    revision: u64,
    /// The robot's clock as `/tf` and odometry stamps show it: one sample stamped far ahead must
    /// not prune the transform history (`crate::link::clock`).
    clock: crate::link::clock::ClockGuard,
}

/// Errors building the state.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    /// A topic name.
    #[error(transparent)]
    Name(#[from] KeyError),
    /// Mapper settings.
    #[error(transparent)]
    Mapper(#[from] ConfigError),
    /// Pose-correction settings.
    #[error(transparent)]
    PoseCorrection(#[from] ScanMatchError),
}

impl Ros2Robot {
    /// Fresh state for a robot.
    pub fn new(config: Ros2Config) -> Result<Self, StateError> {
        let mut topics = BTreeMap::new();
        let mut health = BTreeMap::new();
        for role in Role::ALL {
            let t = config.topic(role)?;
            health.insert(
                role,
                TopicHealth {
                    topic: t.clone(),
                    ..TopicHealth::default()
                },
            );
            topics.insert(role, t);
        }
        Ok(Self {
            mapper: crate::link::fallback::FallbackLayer::new(CorrectedMapper::new(
                config.mapper,
                config.pose_correction,
                ScanMatchConfig::default(),
            )?),
            config,
            topics,
            health,
            publishers: BTreeSet::new(),
            clock: crate::link::clock::ClockGuard::default(),
            tf: TfBuffer::new(),
            pending: VecDeque::new(),
            path: Trajectory::new(),
            robot_path: None,
            map: None,
            last_scan: None,
            camera: None,
            camera_frames: 0,
            camera_skipped: 0,
            counters: ScanCounters::default(),
            bad_tokens: 0,
            events: Vec::new(),
            revision: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Ros2Config {
        &self.config
    }

    /// Full topic name of a role.
    pub fn topic(&self, role: Role) -> &str {
        self.topics.get(&role).map(String::as_str).unwrap_or("")
    }

    /// Bumped on every change (for views that redraw on change).
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Whether any publisher of our topics is alive.
    pub fn is_present(&self) -> bool {
        !self.publishers.is_empty()
    }

    /// Per-topic health.
    pub fn health(&self) -> &BTreeMap<Role, TopicHealth> {
        &self.health
    }

    /// Scan counters.
    pub fn scan_counters(&self) -> ScanCounters {
        self.counters
    }

    /// Liveliness tokens we could not parse.
    pub fn bad_tokens(&self) -> u64 {
        self.bad_tokens
    }

    /// The fallback mapper (fed from `/scan`).
    pub fn mapper(&self) -> &Mapper {
        self.mapper.mapper().mapper()
    }

    /// The fallback mapper with its pose correction.
    pub fn corrected_mapper(&self) -> &crate::mapping::scanmatch::CorrectedMapper {
        self.mapper.mapper()
    }

    /// `graph`: the pose graph's σ (m) of the first poses of [`Ros2Robot::path`], as of the last
    /// redraw; empty in the other modes.
    pub fn position_sigmas(&self) -> &[f64] {
        self.mapper.position_sigmas()
    }

    /// Bumped when a `graph` redraw replaced the fallback grid and the path: copies of them must
    /// be taken whole.
    pub fn grid_generation(&self) -> u64 {
        self.mapper.generation()
    }

    /// A `graph` redraw of the fallback map to run off this state's lock, when one is due.
    pub fn take_rebuild_job(&mut self, now: Instant) -> Option<RebuildJob> {
        self.mapper.take_rebuild_job(now)
    }

    /// Ends the run: in `graph` mode the final optimisation and redraw on this thread, and the
    /// path becomes the final optimised one.
    pub fn finish_mapping(&mut self) {
        self.mapper.finish();
        self.revision += 1;
    }

    /// Installs a redraw from [`Ros2Robot::take_rebuild_job`] (`None`: it was lost); the path
    /// becomes the optimised one.
    pub fn install_rebuild(&mut self, rebuilt: Option<RebuiltGrid>) {
        let Some(rebuilt) = rebuilt else {
            self.mapper.rebuild_lost();
            return;
        };
        if self.mapper.install(rebuilt) {
            self.revision += 1;
        }
    }

    /// The fallback mapper's pose-correction counts (scans matched, fallen back).
    pub fn correction(&self) -> &CorrectionStats {
        self.mapper.stats()
    }

    /// Sensor poses of the inserted scans, in the fixed frame.
    pub fn path(&self) -> &Trajectory {
        // With a correction, the poses the fallback mapper placed the scans at (`graph`: the
        // optimised ones); without, the transforms' poses.
        self.mapper.corrected_path().unwrap_or(&self.path)
    }

    /// The robot's own path (last `nav_msgs/Path`).
    pub fn robot_path(&self) -> Option<&Trajectory> {
        self.robot_path.as_ref()
    }

    /// The robot's own map.
    pub fn map(&self) -> Option<&RosMapLayer> {
        self.map.as_ref()
    }

    /// The last scan placed in the fallback map (sensor pose in the fixed frame), for the view's
    /// laser overlay.
    pub fn last_scan(&self) -> Option<&LaserScan> {
        self.last_scan.as_ref()
    }

    /// The newest decoded camera frame.
    pub fn camera(&self) -> Option<&std::sync::Arc<CameraFrame>> {
        self.camera.as_ref()
    }

    /// Camera frames decoded / skipped by the rate limit.
    pub fn camera_counts(&self) -> (u64, u64) {
        (self.camera_frames, self.camera_skipped)
    }

    /// Takes the events since the last call.
    pub fn drain_events(&mut self) -> Vec<Ros2Event> {
        std::mem::take(&mut self.events)
    }

    /// Which role a full topic name plays, if any.
    pub fn role_of(&self, full_topic: &str) -> Option<Role> {
        self.topics
            .iter()
            .find(|(_, t)| t.as_str() == full_topic)
            .map(|(r, _)| *r)
    }

    /// A liveliness token appeared (`alive`) or went away.
    pub fn on_token(&mut self, key: &str, alive: bool) {
        let entity = match keys::parse_token(key) {
            Ok(e) => e,
            Err(e) => {
                self.bad_tokens += 1;
                tracing::debug!("{e}");
                return;
            }
        };
        if entity.format != self.config.naming.format
            || entity.kind != EntityKind::Publisher
            || entity
                .domain
                .is_some_and(|d| d != self.config.naming.domain)
        {
            return;
        }
        let Some(topic) = &entity.topic else { return };
        let Some(role) = self.role_of(&topic.name) else {
            return;
        };
        let was_present = self.is_present();
        if alive {
            self.publishers.insert(key.to_string());
        } else {
            self.publishers.remove(key);
        }
        let expected = role.known_type().ros_name;
        let count = self
            .publishers
            .iter()
            .filter_map(|k| keys::parse_token(k).ok())
            .filter(|e| e.topic.as_ref().is_some_and(|t| t.name == topic.name))
            .count();
        if let Some(h) = self.health.get_mut(&role) {
            h.publishers = count;
            if alive && topic.type_name != expected {
                let msg = format!(
                    "{} is published as {}, expected {expected}",
                    topic.name, topic.type_name
                );
                tracing::warn!("{msg}");
                h.type_mismatch = Some(msg);
            }
        }
        if was_present != self.is_present() {
            self.events.push(Ros2Event::Presence(self.is_present()));
        }
        self.revision += 1;
    }

    fn error(&mut self, role: Role, what: String) {
        tracing::debug!("{}: {what}", self.topic(role));
        if let Some(h) = self.health.get_mut(&role) {
            h.decode_errors = h.decode_errors.saturating_add(1);
            h.last_error = Some(what);
        }
        self.revision += 1;
    }

    /// One message on a role's topic: payload CDR bytes and rmw_zenoh attachment, if any.
    pub fn on_sample(
        &mut self,
        role: Role,
        payload: &[u8],
        attachment: Option<&[u8]>,
        now: Instant,
    ) {
        self.account(role, payload, attachment, now);
        if role == Role::Camera {
            let pixels = self.camera_due(now).then(|| decode_camera(payload));
            self.store_camera(pixels, now);
            return;
        }
        if let Err(e) = self.decode_into(role, payload, now) {
            self.error(role, e.to_string());
        }
        self.place_scans(now);
    }

    /// True when the next camera frame would be shown (the rest are skipped undecoded, see
    /// [`CAMERA_MIN_PERIOD`]).
    pub fn camera_due(&self, now: Instant) -> bool {
        self.camera
            .as_ref()
            .is_none_or(|f| now.saturating_duration_since(f.received) >= CAMERA_MIN_PERIOD)
    }

    /// A camera message whose image the caller decoded (or skipped: `None`) without holding this
    /// state's lock, as the worker does: decoding a picture takes milliseconds.
    pub fn on_camera_sample(
        &mut self,
        payload: &[u8],
        attachment: Option<&[u8]>,
        now: Instant,
        pixels: Option<Result<CameraPixels, String>>,
    ) {
        self.account(Role::Camera, payload, attachment, now);
        self.store_camera(pixels, now);
    }

    fn store_camera(&mut self, pixels: Option<Result<CameraPixels, String>>, now: Instant) {
        match pixels {
            None => self.camera_skipped += 1,
            Some(Ok(p)) => {
                self.camera_frames += 1;
                self.camera = Some(std::sync::Arc::new(CameraFrame {
                    topic: self.topic(Role::Camera).to_string(),
                    seq: self.camera_frames,
                    stamp_s: p.stamp_s,
                    received: now,
                    width: p.width,
                    height: p.height,
                    rgba: p.rgba,
                    format: p.format,
                    data: p.data,
                    robot_pose_in_map: None,
                }));
            }
            Some(Err(e)) => self.error(Role::Camera, e),
        }
    }

    /// Health numbers of one message: count, bytes, age, sequence gaps.
    fn account(&mut self, role: Role, payload: &[u8], attachment: Option<&[u8]>, now: Instant) {
        if let Some(h) = self.health.get_mut(&role) {
            h.messages = h.messages.saturating_add(1);
            h.bytes = h.bytes.saturating_add(payload.len() as u64);
            h.last_at = Some(now);
            if let Some(a) = attachment.and_then(keys::Attachment::parse)
                && let Some(prev) = h.last_seq.insert(a.gid, a.sequence_number)
            {
                // Hostile sequence numbers (i64::MIN, then i64::MAX) must not overflow the count.
                let gap = a.sequence_number.saturating_sub(prev);
                if gap > 1 {
                    h.lost = h.lost.saturating_add(gap.unsigned_abs() - 1);
                }
            }
        }
        self.revision += 1;
    }

    /// Decodes and applies one message (the camera's goes through [`Ros2Robot::store_camera`]).
    fn decode_into(
        &mut self,
        role: Role,
        payload: &[u8],
        now: Instant,
    ) -> Result<(), msgs::CdrError> {
        match role {
            Role::Camera => Ok(()),
            Role::Scan => msgs::decode::<msgs::LaserScan>(payload).map(|s| {
                self.pending.push_back((now, s));
                if self.pending.len() > self.config.pending_limit {
                    self.pending.pop_front();
                    self.counters.overflow += 1;
                }
            }),
            Role::Odom => msgs::decode::<msgs::Odometry>(payload).map(|o| {
                if !self.stamp_ok(role, o.header.stamp.as_secs_f64(), now) {
                    return;
                }
                if self.tf.insert_odometry(&o) == super::tf::Insert::Rejected {
                    self.error(role, "odometry pose is not finite".into());
                }
            }),
            Role::Tf | Role::TfStatic => msgs::decode::<msgs::TfMessage>(payload).map(|mut m| {
                if role == Role::Tf {
                    // Static transforms hold for all time, whatever their stamp.
                    m.transforms
                        .retain(|t| self.stamp_ok(role, t.header.stamp.as_secs_f64(), now));
                }
                let rejected = self.tf.insert_message(&m, role == Role::TfStatic);
                if rejected > 0 {
                    self.error(
                        role,
                        format!("{rejected} unusable transforms in one message"),
                    );
                }
            }),
            Role::Map => msgs::decode::<msgs::OccupancyGrid>(payload).map(|g| {
                let r = match &mut self.map {
                    Some(layer) => layer.replace(&g),
                    None => RosMapLayer::from_msg(&g, self.config.mapper.max_belief).map(|l| {
                        self.map = Some(l);
                    }),
                };
                match r {
                    Ok(()) => {
                        let n = self.map.as_ref().map_or(0, RosMapLayer::maps_received);
                        self.events.push(Ros2Event::MapReceived(n));
                    }
                    Err(e) => self.error(role, e.to_string()),
                }
            }),
            Role::MapUpdates => msgs::decode::<msgs::OccupancyGridUpdate>(payload).map(|u| {
                let r = match &mut self.map {
                    Some(layer) => layer.apply_update(&u),
                    None => Err(super::convert::MapError::NoMap),
                };
                if let Err(e) = r {
                    self.error(role, e.to_string());
                }
            }),
            Role::Path => msgs::decode::<msgs::Path>(payload).map(|p| {
                self.robot_path = Some(trajectory_from_path(&p));
            }),
        }
    }

    /// True when a dynamic transform's stamp is not far in the future of the robot's clock;
    /// refusals are counted on the topic. A rewind (the newest stamp was an outlier) drops the
    /// samples it left in the tree.
    fn stamp_ok(&mut self, role: Role, stamp: f64, now: Instant) -> bool {
        use crate::link::clock::Verdict;
        let allowance = self.clock.max_ahead_s();
        match self.clock.check(stamp, now) {
            Verdict::Accept | Verdict::Jumped { .. } => true,
            Verdict::Rewound { to } => {
                tracing::warn!(
                    "{}: stamps are steadily behind the newest one; it was an outlier, dropping what came with it",
                    self.topic(role)
                );
                self.tf.forget_after(to + allowance);
                true
            }
            Verdict::Refuse { ahead_s } => {
                let topic = self.topic(role).to_string();
                if let Some(h) = self.health.get_mut(&role) {
                    h.future_stamps = h.future_stamps.saturating_add(1);
                    if h.future_stamps == 1 {
                        tracing::warn!(
                            "{topic}: refused a stamp {ahead_s:.1} s beyond the robot's clock (further ones are counted)"
                        );
                    }
                    h.last_error = Some(format!(
                        "stamp {stamp} is {ahead_s:.1} s beyond the robot's clock: refused"
                    ));
                }
                false
            }
        }
    }

    /// Places waiting scans whose transform is known; after `scan_wait`, with the nearest sample or
    /// not at all.
    fn place_scans(&mut self, now: Instant) {
        while let Some((arrived, scan)) = self.pending.front() {
            let stamp = scan.header.stamp.as_secs_f64();
            let waited_out = now.saturating_duration_since(*arrived) >= self.config.scan_wait;
            // Hold the scan while its stamp is newer than the newest odometry we have (the odometry
            // for it is probably on its way), unless it has waited long enough.
            let ahead = self
                .tf
                .newest_stamp_on_chain(&self.config.fixed_frame, &scan.header.frame_id)
                .is_some_and(|newest| newest < stamp);
            if ahead && !waited_out {
                return;
            }
            let lookup = self
                .tf
                .lookup(&self.config.fixed_frame, &scan.header.frame_id, stamp);
            match lookup {
                Ok(t) => {
                    let Some((_, scan)) = self.pending.pop_front() else {
                        return;
                    };
                    let sensor = planar(&t);
                    let ls = scan_from_ros(&scan, sensor, None);
                    let out = self.mapper.insert_scan(&ls);
                    // With a correction the fallback layer keeps the path itself.
                    if out.insert.scans_rejected == 0 && self.mapper.corrected_path().is_none() {
                        self.path.push(ls.timestamp, out.pose);
                    }
                    self.counters.inserted += 1;
                    // The overlay draws the scan where the map put it.
                    let mut ls = ls;
                    ls.sensor_pose_in_map = out.pose;
                    self.last_scan = Some(ls);
                }
                Err(e) if waited_out => {
                    self.pending.pop_front();
                    self.counters.no_transform += 1;
                    let what = match e {
                        TfError::NotConnected { .. }
                        | TfError::NoSampleAt { .. }
                        | TfError::Loop(_) => e.to_string(),
                    };
                    if let Some(h) = self.health.get_mut(&Role::Scan) {
                        h.last_error = Some(what);
                    }
                }
                Err(_) => return,
            }
        }
    }

    /// Time passes: places or drops scans that waited long enough.
    pub fn tick(&mut self, now: Instant) {
        let before = self.pending.len();
        self.place_scans(now);
        if self.pending.len() != before {
            self.revision += 1;
        }
    }

    /// Places every waiting scan now (end of a headless run).
    pub fn flush(&mut self) {
        let far = Instant::now() + self.config.scan_wait + Duration::from_secs(1);
        self.place_scans(far);
    }

    /// Scans waiting for their transform.
    pub fn pending_scans(&self) -> usize {
        self.pending.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::msgs::{self, Header, Time};

    fn robot() -> Ros2Robot {
        Ros2Robot::new(Ros2Config {
            namespace: "/r1".into(),
            ..Ros2Config::default()
        })
        .unwrap()
    }

    fn odom(t: f64, x: f64) -> Vec<u8> {
        let mut o = msgs::Odometry {
            header: Header {
                stamp: Time::from_secs_f64(t),
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            ..msgs::Odometry::default()
        };
        o.pose.pose.position.x = x;
        msgs::encode(&o).unwrap()
    }

    fn scan(t: f64) -> Vec<u8> {
        msgs::encode(&msgs::LaserScan {
            header: Header {
                stamp: Time::from_secs_f64(t),
                frame_id: "base_link".into(),
            },
            angle_increment: 0.1,
            range_max: 10.0,
            ranges: vec![1.0; 5],
            ..msgs::LaserScan::default()
        })
        .unwrap()
    }

    #[test]
    fn a_scan_waits_for_its_odometry() {
        let mut r = robot();
        let t0 = Instant::now();
        r.on_sample(Role::Odom, &odom(10.0, 0.0), None, t0);
        r.on_sample(Role::Scan, &scan(10.5), None, t0);
        assert_eq!(r.pending_scans(), 1, "newer than the newest odometry: held");
        r.on_sample(Role::Odom, &odom(11.0, 1.0), None, t0);
        assert_eq!(r.scan_counters().inserted, 1);
        let p = r.path().last().unwrap();
        assert!(
            (p.x - 0.5).abs() < 1e-9,
            "interpolated at the scan's stamp: {p:?}"
        );
        // No odometry ever reaches this one: dropped after the wait, and counted.
        r.on_sample(Role::Scan, &scan(50.0), None, t0);
        r.tick(t0 + Duration::from_secs(1));
        assert_eq!(r.scan_counters().no_transform, 1);
        assert_eq!(r.pending_scans(), 0);
    }

    fn tf(t: f64, x: f64) -> Vec<u8> {
        let mut ts = msgs::TransformStamped {
            header: Header {
                stamp: Time::from_secs_f64(t),
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            ..msgs::TransformStamped::default()
        };
        ts.transform.translation.x = x;
        ts.transform.rotation.w = 1.0;
        msgs::encode(&msgs::TfMessage {
            transforms: vec![ts],
        })
        .unwrap()
    }

    #[test]
    fn one_tf_sample_stamped_far_ahead_does_not_prune_the_robots_transforms() {
        let mut r = robot();
        let t0 = Instant::now();
        let at = |k: u32| t0 + Duration::from_millis(100 * u64::from(k));
        let stamp = |k: u32| 1000.0 + 0.1 * f64::from(k);
        for k in 0..20 {
            r.on_sample(Role::Tf, &tf(stamp(k), f64::from(k) * 0.1), None, at(k));
        }
        // One sample from a year ahead: before, it became the newest and pruned everything older
        // than it minus 10 s, so no scan could be placed again.
        r.on_sample(Role::Tf, &tf(stamp(20) + 3.2e7, 9.0), None, at(20));
        for k in 21..40 {
            r.on_sample(Role::Tf, &tf(stamp(k), f64::from(k) * 0.1), None, at(k));
        }
        r.on_sample(Role::Scan, &scan(stamp(35)), None, at(40));
        r.tick(at(41));
        assert_eq!(r.scan_counters().inserted, 1, "{:?}", r.scan_counters());
        let p = r.path().last().unwrap();
        assert!(
            (p.x - 3.5).abs() < 1e-6,
            "placed on the true transform: {p:?}"
        );
        assert_eq!(r.health()[&Role::Tf].future_stamps, 1);
    }

    #[test]
    fn presence_and_type_checks_come_from_tokens() {
        let mut r = robot();
        let pub_scan = "@ros2_lv/0/abc/0/11/MP/%/%r1/driver/%r1%scan/sensor_msgs::msg::dds_::LaserScan_/RIHS01_x/::,:,:,:,,";
        let wrong = "@ros2_lv/0/abc/0/12/MP/%/%r1/driver/%r1%odom/sensor_msgs::msg::dds_::Imu_/RIHS01_y/::,:,:,:,,";
        let other_domain = "@ros2_lv/3/abc/0/13/MP/%/%r1/driver/%r1%map/nav_msgs::msg::dds_::OccupancyGrid_/RIHS01_z/::,:,:,:,,";
        r.on_token(other_domain, true);
        assert!(!r.is_present());
        r.on_token(pub_scan, true);
        r.on_token(wrong, true);
        r.on_token("@ros2_lv/garbage", true);
        assert!(r.is_present());
        assert_eq!(r.health()[&Role::Scan].publishers, 1);
        assert!(r.health()[&Role::Odom].type_mismatch.is_some());
        assert_eq!(r.bad_tokens(), 1);
        r.on_token(pub_scan, false);
        r.on_token(wrong, false);
        assert!(!r.is_present());
        assert_eq!(
            r.drain_events(),
            vec![Ros2Event::Presence(true), Ros2Event::Presence(false)]
        );
    }

    #[test]
    fn sequence_gaps_count_as_lost_and_bad_payloads_as_errors() {
        let mut r = robot();
        let now = Instant::now();
        let att = |seq| {
            keys::Attachment {
                sequence_number: seq,
                source_timestamp_ns: 0,
                gid: [1; 16],
            }
            .to_bytes()
        };
        r.on_sample(Role::Odom, &odom(1.0, 0.0), Some(&att(1)), now);
        r.on_sample(Role::Odom, &odom(2.0, 0.0), Some(&att(5)), now);
        r.on_sample(Role::Odom, &[0, 1, 0, 0, 9], Some(&att(6)), now);
        let h = &r.health()[&Role::Odom];
        assert_eq!((h.messages, h.lost, h.decode_errors), (3, 3, 1));
        assert!(
            h.last_error
                .as_deref()
                .is_some_and(|e| e.contains("nav_msgs/msg/Odometry"))
        );
        r.on_sample(
            Role::MapUpdates,
            &msgs::encode(&msgs::OccupancyGridUpdate::default()).unwrap(),
            None,
            now,
        );
        assert_eq!(
            r.health()[&Role::MapUpdates].decode_errors,
            1,
            "update before any map"
        );
    }
}

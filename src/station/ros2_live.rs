//! A ROS 2 robot in the station window: the [`Ros2Source`] of one robot on the station's own Zenoh
//! session, copied into [`AppState`] each frame like the native link ([`crate::station::live`]), and the
//! operator's markers published back as a latched `MarkerArray`.
//!
//! The robot appears as `ros2:/<namespace>` with up to two map layers: the station's fallback map
//! of its `/scan` (in the fixed frame, `odom` by default) and the robot's own `/map` (in that map's
//! frame). The path follows the layer shown: the robot's `nav_msgs/Path` with its `/map`, the
//! station's scan poses with the fallback map.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use crate::link::zenoh_cfg::Endpoints;
use crate::session::LayerSource;
use crate::session::annotations::Marker;
use crate::station::app_state::{AppState, LiveLayer, NoticeLevel, RobotHealth, StreamHealth};

use crate::ros2::markers::MarkerPublisher;
use crate::ros2::source::lock;
use crate::ros2::state::{Role, Ros2Event};
use crate::ros2::{Ros2Config, Ros2Error, Ros2Robot, Ros2Source, open_session};

/// Name of the station's fallback-mapper layer of a ROS 2 robot.
pub const FALLBACK_LAYER: &str = "fallback (/scan)";
/// Where rmw_zenoh's router listens by default: the station connects there when `--ros2` is given
/// without an endpoint.
pub const DEFAULT_ROUTER: &str = "tcp/127.0.0.1:7447";
/// Default topic of the operator's markers.
pub const DEFAULT_MARKERS_TOPIC: &str = "/rescue_station/victims";

/// Checks a markers topic: a full ROS name (`/rescue_station/victims`). Returns it trimmed.
pub fn check_markers_topic(topic: &str) -> Result<String, String> {
    let t = topic.trim();
    if t.starts_with('/') && t.len() > 1 && !t.contains(char::is_whitespace) {
        Ok(t.to_string())
    } else {
        Err(format!(
            "{t:?} is not a full ROS topic name like {DEFAULT_MARKERS_TOPIC}"
        ))
    }
}

/// How often health numbers are refreshed (they move continuously; people read them slowly).
const HEALTH_PERIOD: Duration = Duration::from_millis(500);
/// Markers are republished at most this often while the operator edits.
const MARKERS_MIN_PERIOD: Duration = Duration::from_millis(200);

/// What the station needs to reach one ROS 2 robot.
#[derive(Clone, Debug)]
pub struct Ros2LiveConfig {
    /// The Zenoh session's endpoints (the rmw_zenoh router, or the robot's bridge).
    pub endpoints: Endpoints,
    /// The robot: key format, domain, namespace, topics, fixed frame, mapper.
    pub robot: Ros2Config,
    /// Full topic name for the operator's markers (`MarkerArray`); `None` publishes nothing.
    pub markers_topic: Option<String>,
    /// Teleoperation: set-points as `geometry_msgs/Twist` on this topic (relative names resolve
    /// under the namespace).
    pub cmd_vel_topic: String,
    /// Send `TwistStamped` (frame `base_link`) instead of `Twist`.
    pub cmd_vel_stamped: bool,
}

/// One ROS 2 robot feeding the station.
pub struct Ros2Live {
    source: Ros2Source,
    markers: Option<MarkerPublisher>,
    robot_id: String,
    endpoint: String,
    security: crate::link::zenoh_cfg::LinkSecurity,
    fallback_layer: Option<usize>,
    /// The fallback grid's generation last copied (see [`Ros2Robot::grid_generation`]).
    grid_generation: u64,
    /// The path whose account the view holds: the robot's own (true) or the fallback's, and the
    /// fallback's generation then (its account changes only with a redraw).
    account_of: Option<(bool, u64)>,
    /// Frames in a row the copy was skipped because the source's worker held the state.
    busy_frames: u32,
    map_layer: Option<usize>,
    revision: Option<u64>,
    health_at: Option<Instant>,
    rates: BTreeMap<Role, (Instant, u64, f64)>,
    scans_seen: u64,
    markers_sent: Option<(u64, Instant)>,
    cmd_vel_topic: String,
    cmd_vel_stamped: bool,
    naming: crate::ros2::keys::Naming,
    cmd_vel: Option<crate::ros2::cmd_vel::TwistPublisher>,
    // Last: the subscribers and the publisher above must be undeclared before it closes.
    _session: zenoh::Session,
}

impl Ros2Live {
    /// Opens a Zenoh session and subscribes to the robot's topics (and declares the markers
    /// publisher).
    pub fn start(config: Ros2LiveConfig) -> Result<Self, Ros2Error> {
        let session = open_session(&config.endpoints)?;
        let robot_id = config.robot.robot_id();
        let naming = config.robot.naming.clone();
        let cmd_vel_topic =
            crate::ros2::keys::resolve_topic(&config.robot.namespace, &config.cmd_vel_topic)
                .map_err(|e| Ros2Error::Config(format!("cmd_vel topic: {e}")))?;
        let robot = Ros2Robot::new(config.robot)?;
        let source = Ros2Source::start(&session, robot, None)?;
        let markers = match &config.markers_topic {
            Some(topic) => Some(MarkerPublisher::new(&session, &naming, topic)?),
            None => None,
        };
        let mut endpoint = crate::station::live::describe(&config.endpoints);
        endpoint.insert_str(0, "ROS 2 ");
        Ok(Self {
            source,
            markers,
            robot_id,
            endpoint,
            security: config.endpoints.security(),
            fallback_layer: None,
            grid_generation: 0,
            account_of: None,
            busy_frames: 0,
            map_layer: None,
            revision: None,
            health_at: None,
            rates: BTreeMap::new(),
            scans_seen: 0,
            markers_sent: None,
            cmd_vel_topic,
            cmd_vel_stamped: config.cmd_vel_stamped,
            naming,
            cmd_vel: None,
            _session: session,
        })
    }

    /// The station-side robot id (`ros2:/robot1`).
    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    /// Where the session connects, for the status bar.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// How the session is protected (the UNSECURED LINK badge).
    pub fn security(&self) -> crate::link::zenoh_cfg::LinkSecurity {
        self.security
    }

    /// The topic the markers go to, if any.
    pub fn markers_topic(&self) -> Option<&str> {
        self.markers.as_ref().map(MarkerPublisher::topic)
    }

    /// Publishes one teleoperation set-point on the robot's `cmd_vel` (the publisher is declared on
    /// the first one, so robots nobody drives see no extra publisher).
    pub fn send_command(
        &mut self,
        twist: crate::station::teleop::Twist,
    ) -> Result<(), crate::station::teleop::SinkError> {
        let publisher = match &mut self.cmd_vel {
            Some(p) => p,
            None => {
                let p = crate::ros2::cmd_vel::TwistPublisher::new(
                    &self._session,
                    &self.naming,
                    &self.cmd_vel_topic,
                    self.cmd_vel_stamped,
                    "base_link",
                )
                .map_err(|e| crate::station::teleop::SinkError::new(e.to_string()))?;
                self.cmd_vel.insert(p)
            }
        };
        publisher
            .publish(twist.linear, twist.angular)
            .map_err(|e| crate::station::teleop::SinkError::new(e.to_string()))
    }

    /// Robots present / known (one robot per source).
    pub fn presence(&self) -> (usize, usize) {
        (usize::from(lock(self.source.state()).is_present()), 1)
    }

    /// Copies what changed into `state` and publishes the markers when they changed. Returns true
    /// (more may arrive at any time).
    pub fn pump(&mut self, state: &mut AppState) -> bool {
        let now = Instant::now();
        let health_due = self.health_at.is_none_or(|t| now - t >= HEALTH_PERIOD);
        {
            let shared = self.source.state().clone();
            let Some(mut robot) =
                crate::station::live::lock_unless_busy(&shared, &mut self.busy_frames)
            else {
                return true;
            };
            for e in robot.drain_events() {
                let (level, text) = match e {
                    Ros2Event::Presence(true) => (
                        NoticeLevel::Info,
                        format!("ROS 2 robot {} is on the link", self.robot_id),
                    ),
                    Ros2Event::Presence(false) => (
                        NoticeLevel::Warning,
                        format!(
                            "ROS 2 robot {} LOST: its publishers are gone",
                            self.robot_id
                        ),
                    ),
                    Ros2Event::MapReceived(1) => (
                        NoticeLevel::Info,
                        format!("ROS 2 robot {}: /map received", self.robot_id),
                    ),
                    Ros2Event::MapReceived(_) => continue,
                };
                state.notify(level, text);
            }
            if health_due || self.revision != Some(robot.revision()) {
                self.revision = Some(robot.revision());
                let first_robot = state.robots.is_empty();
                self.sync(&robot, state);
                if health_due {
                    self.health_at = Some(now);
                    let dropped = self.source.dropped();
                    let health = self.health(&robot, now, dropped);
                    let view = state.robot_entry(&self.robot_id, &self.robot_id);
                    view.health = health;
                }
                if first_robot && !state.robots.is_empty() {
                    state.select_robot(0);
                    state.follow = true;
                }
            }
        }
        self.publish_markers(state, now);
        true
    }

    fn sync(&mut self, robot: &Ros2Robot, state: &mut AppState) {
        let view = state.robot_entry(&self.robot_id, &self.robot_id);
        let max_belief = robot.config().mapper.max_belief;
        // Layers are found by name and kind every time: opening a session rebuilds the robot list.
        self.fallback_layer = None;
        // A `graph` redraw replaced the fallback grid and path: both are taken whole.
        let redrawn = self.grid_generation != robot.grid_generation();
        self.grid_generation = robot.grid_generation();
        if robot.scan_counters().inserted > 0 {
            let k = upsert_layer(
                &mut view.layers,
                FALLBACK_LAYER,
                LayerSource::Fallback,
                max_belief,
                robot.mapper().grid(),
            );
            if let Some(l) = view.layers.get_mut(k) {
                if redrawn {
                    l.replace_grid(robot.mapper().grid().clone());
                }
                l.correction = robot.correction().summary(robot.config().pose_correction);
            }
            self.fallback_layer = Some(k);
        }
        self.map_layer = None;
        if let Some(map) = robot.map() {
            let name = format!("{} (robot)", robot.topic(Role::Map));
            let k = upsert_layer(
                &mut view.layers,
                &name,
                LayerSource::Ros,
                max_belief,
                map.grid(),
            );
            self.map_layer = Some(k);
        }
        // Until the operator picks a layer, show the robot's own map once it has one.
        if !view.layer_chosen
            && let Some(k) = self.map_layer.or(self.fallback_layer)
        {
            view.shown_layer = k;
        }
        let on_robot_map = self.map_layer.is_some() && Some(view.shown_layer) == self.map_layer;
        let (path, sigmas, own) = match robot.robot_path() {
            Some(p) if on_robot_map => (p, &[][..], true),
            _ => {
                if redrawn {
                    view.path = robot.path().clone();
                }
                (robot.path(), robot.position_sigmas(), false)
            }
        };
        view.sync_path(path);
        // `graph`: the pose graph's account of the fallback path, so the map view dots where the
        // path may be off; the robot's own path has none. Copied when it can have changed.
        let account_of = Some((own, self.grid_generation));
        if self.account_of != account_of {
            self.account_of = account_of;
            view.position_sigmas_m = sigmas.to_vec();
        }
        if let Some(frame) = robot.camera()
            && view.camera.as_ref().is_none_or(|f| f.seq != frame.seq)
        {
            view.camera = Some(frame.clone());
        }
        let inserted = robot.scan_counters().inserted;
        if inserted != self.scans_seen
            && let Some(s) = robot.last_scan()
        {
            self.scans_seen = inserted;
            view.note_scan(s.clone());
        }
        // The robot's present on its own clock, for the evidence of markers dropped now (not
        // recorded by the flight recorder: no recording to go back to).
        let latest = view
            .latest_scan
            .as_ref()
            .map(|s| s.timestamp)
            .into_iter()
            .chain(view.path.poses().last().map(|p| p.timestamp))
            .filter(|t| t.is_finite())
            .fold(None, |a: Option<f64>, t| Some(a.map_or(t, |a| a.max(t))));
        view.timeline = latest.map(|time_s| crate::station::app_state::Timeline {
            time_s,
            offset_s: None,
            recording: None,
            replay: false,
        });
    }

    fn health(&mut self, robot: &Ros2Robot, now: Instant, dropped: u64) -> RobotHealth {
        let mut streams = Vec::new();
        let mut decode_errors = robot.bad_tokens() + dropped;
        for (role, h) in robot.health() {
            decode_errors += h.decode_errors;
            // Rate over the last health period, smoothed a little.
            let rate = match self.rates.get(role) {
                Some(&(t, n, r)) => {
                    let dt = now.saturating_duration_since(t).as_secs_f64();
                    if dt > 0.0 {
                        let fresh = h.messages.saturating_sub(n) as f64 / dt;
                        0.5 * r + 0.5 * fresh
                    } else {
                        r
                    }
                }
                None => 0.0,
            };
            self.rates.insert(*role, (now, h.messages, rate));
            // Topics nobody publishes and that never spoke are noise in the panel.
            if h.messages == 0 && h.publishers == 0 {
                continue;
            }
            streams.push(StreamHealth {
                name: h.topic.clone(),
                last_message_age_s: h.age(now).map(|d| d.as_secs_f64()),
                rate_hz: rate,
            });
        }
        RobotHealth {
            present: Some(robot.is_present()),
            streams,
            resyncs: 0,
            decode_errors,
        }
    }

    /// The frame the operator's markers are in: that of the layer they see for this robot.
    fn markers_frame(&self, state: &AppState) -> String {
        let robot = lock(self.source.state());
        let shown = state
            .robots
            .iter()
            .find(|r| r.id == self.robot_id)
            .map(|r| r.shown_layer);
        match robot.map() {
            Some(map) if shown.is_some() && shown == self.map_layer => map.frame_id().to_string(),
            _ => robot.config().fixed_frame.clone(),
        }
    }

    fn publish_markers(&mut self, state: &AppState, now: Instant) {
        if self.markers.is_none() {
            return;
        }
        let changes = state.changes();
        let due = match self.markers_sent {
            None => true,
            Some((c, at)) => c != changes && now - at >= MARKERS_MIN_PERIOD,
        };
        if !due {
            return;
        }
        let frame = self.markers_frame(state);
        let mine: Vec<&Marker> = state
            .annotations()
            .markers()
            .iter()
            .filter(|m| m.robot_id.as_deref().is_none_or(|r| r == self.robot_id))
            .collect();
        let Some(publisher) = self.markers.as_mut() else {
            return;
        };
        match publisher.publish(mine, &frame) {
            Ok(()) => self.markers_sent = Some((changes, now)),
            Err(e) => {
                tracing::warn!("cannot publish markers on {}: {e}", publisher.topic());
                // Try again later rather than every frame.
                self.markers_sent = Some((changes.wrapping_sub(1), now));
            }
        }
    }
}

/// Index of the layer called `name` from `source`, created if missing, with `grid`'s news copied.
fn upsert_layer(
    layers: &mut Vec<LiveLayer>,
    name: &str,
    source: LayerSource,
    max_belief: i16,
    grid: &crate::mapping::grid::BeliefGrid,
) -> usize {
    let k = match layers
        .iter()
        .position(|l| l.name == name && l.source == source)
    {
        Some(k) => k,
        None => {
            layers.push(LiveLayer::new(name, source, max_belief, grid.clone()));
            layers.len() - 1
        }
    };
    if let Some(l) = layers.get_mut(k) {
        l.sync_from(grid);
    }
    k
}

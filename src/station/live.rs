//! The live source: the station end of the Zenoh robot link, optionally with the built-in simulated
//! robot running in-process and reached through the real link on loopback.
//!
//! The link's worker thread keeps a [`StationState`](crate::link::station::StationState) behind a
//! mutex; each frame [`LiveSource::pump`] locks it briefly and copies into [`AppState::robots`]
//! only what changed: tiles newer than our copy of each layer, new path poses, the latest scan,
//! and (twice a second) the health numbers.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use crate::link::station::ResyncReason;
use crate::link::zenoh_cfg::Endpoints;
use crate::link::{
    EventKind, LayerId, LayerKind, LinkConfig, LinkError, RobotState, StationConfig, StationEvent,
    StationLink,
};
use crate::session::LayerSource;
use crate::sim::{SimConfig, SimError, SimHandle};
use crate::station::app_state::{AppState, NoticeLevel, RobotHealth, RobotView, StreamHealth};

/// Why the live source could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The station link failed.
    #[error("robot link")]
    Link(#[from] LinkError),
    /// The simulated robot failed.
    #[error("simulated robot")]
    Sim(#[from] SimError),
}

/// How often link health (ages, rates) is copied: the numbers move continuously, the operator
/// reads them at human speed.
const HEALTH_PERIOD: Duration = Duration::from_millis(500);

/// Frames in a row the window may skip copying from a live state whose worker holds its lock
/// before it waits for it after all (so a busy link cannot starve the view).
const MAX_BUSY_FRAMES: u32 = 10;

/// How long a frame waits for a held state before it skips the copy.
const BUSY_GRACE: Duration = Duration::from_millis(2);

/// The state's lock for this frame's copy, unless its worker holds it for longer than
/// [`BUSY_GRACE`]: a scan that closes a loop can hold it for tens of milliseconds (matching,
/// closure search, optimisation), and the window should not wait that out; the copy is made on
/// a later frame. After [`MAX_BUSY_FRAMES`] skipped frames it waits.
pub(crate) fn lock_unless_busy<'a, T>(
    m: &'a std::sync::Mutex<T>,
    busy_frames: &mut u32,
) -> Option<std::sync::MutexGuard<'a, T>> {
    use std::sync::TryLockError;
    // A routine batch holds the lock for microseconds: that much is waited out.
    let grace = Instant::now() + BUSY_GRACE;
    let mut attempt = m.try_lock();
    while matches!(attempt, Err(TryLockError::WouldBlock)) && Instant::now() < grace {
        std::thread::sleep(Duration::from_micros(100));
        attempt = m.try_lock();
    }
    match attempt {
        Ok(g) => {
            *busy_frames = 0;
            Some(g)
        }
        Err(TryLockError::Poisoned(e)) => {
            *busy_frames = 0;
            Some(e.into_inner())
        }
        Err(TryLockError::WouldBlock) if *busy_frames < MAX_BUSY_FRAMES => {
            *busy_frames += 1;
            None
        }
        Err(TryLockError::WouldBlock) => {
            *busy_frames = 0;
            Some(m.lock().unwrap_or_else(std::sync::PoisonError::into_inner))
        }
    }
}

/// The live link, and the simulated robot when the station runs one.
pub struct LiveSource {
    link: StationLink,
    sim: Option<SimHandle>,
    endpoint: String,
    security: crate::link::zenoh_cfg::LinkSecurity,
    events: std::sync::mpsc::Receiver<StationEvent>,
    /// Per link layer: its index in the robot's view and the grid generation last copied.
    layers: HashMap<(String, LayerId), (usize, u64)>,
    /// Per robot: which path was copied last (a fallback layer's corrected path and its grid
    /// generation, or the robot's own), so a switch or a redraw replaces it whole.
    path_from: HashMap<String, Option<(LayerId, u64)>>,
    revision: Option<u64>,
    health_at: Option<Instant>,
    scan_seen: HashMap<String, (u64, u64)>,
    commands: Option<crate::link::NativeCommandSink>,
    robots_generation: u64,
    recording: Option<std::path::PathBuf>,
    first_stamps: HashMap<String, f64>,
    /// Frames in a row the copy was skipped because the link's worker held the state.
    busy_frames: u32,
}

impl LiveSource {
    /// Connects to (or listens for) real robots.
    pub fn connect(endpoints: Endpoints, station: StationConfig) -> Result<Self, LiveError> {
        let endpoint = describe(&endpoints);
        let security = endpoints.security();
        let link = StationLink::start(LinkConfig {
            endpoints,
            robot: None,
            station,
        })?;
        Ok(Self::with(link, None, endpoint, security))
    }

    /// Starts the built-in simulated robot listening on a free loopback port (the OS picks it) and
    /// connects the station to it through the real link ([`crate::sim::spawn_loopback`]).
    pub fn simulated(sim: SimConfig, station: StationConfig) -> Result<Self, LiveError> {
        let (sim, link) = crate::sim::spawn_loopback(sim, station)?;
        let endpoint = sim
            .locators()
            .first()
            .cloned()
            .unwrap_or_else(|| "loopback".into());
        // Its own process, loopback only: nobody else can reach it.
        let security = crate::link::zenoh_cfg::LinkSecurity::Loopback;
        Ok(Self::with(link, Some(sim), endpoint, security))
    }

    fn with(
        link: StationLink,
        sim: Option<SimHandle>,
        endpoint: String,
        security: crate::link::zenoh_cfg::LinkSecurity,
    ) -> Self {
        let events = link.subscribe();
        Self {
            link,
            sim,
            endpoint,
            security,
            events,
            layers: HashMap::new(),
            path_from: HashMap::new(),
            revision: None,
            health_at: None,
            scan_seen: HashMap::new(),
            commands: None,
            robots_generation: 0,
            recording: None,
            first_stamps: HashMap::new(),
            busy_frames: 0,
        }
    }

    /// Every raw message of this link from now on, for the flight recorder.
    pub fn tap(&self) -> std::sync::mpsc::Receiver<crate::link::RawMessage> {
        self.link.tap()
    }

    /// The flight recording this link is being recorded into (markers dropped on its robots
    /// name it, with the moment's offset into it).
    pub fn set_recording(&mut self, path: Option<std::path::PathBuf>) {
        self.recording = path;
        self.first_stamps.clear();
        self.revision = None;
    }

    /// Where the link connects or listens, for the status bar.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// How the link is protected (the UNSECURED LINK badge).
    pub fn security(&self) -> crate::link::zenoh_cfg::LinkSecurity {
        self.security
    }

    /// True when robot `robot_id` is (or was) on this link.
    pub fn knows_robot(&self, robot_id: &str) -> bool {
        self.link.lock_state().robot(robot_id).is_some()
    }

    /// Publishes one teleoperation set-point to `robot_id` (`rescue/<id>/cmd_vel`).
    pub fn send_command(
        &mut self,
        robot_id: &str,
        twist: crate::station::teleop::Twist,
    ) -> Result<(), crate::station::teleop::SinkError> {
        use crate::station::teleop::CommandSink;
        let session = self.link.session().clone();
        self.commands
            .get_or_insert_with(|| crate::link::NativeCommandSink::new(session))
            .send(robot_id, twist)
    }

    /// The built-in simulated robot's id and who drives it (AUTO / MANUAL), when there is one.
    pub fn sim_mode(&self) -> Option<(&str, crate::sim::PilotMode)> {
        self.sim.as_ref().map(|s| (s.robot_id(), s.pilot_mode()))
    }

    /// True when the station runs its own simulated robot.
    pub fn is_simulated(&self) -> bool {
        self.sim.is_some()
    }

    /// Robots present on the link / known.
    pub fn presence(&self) -> (usize, usize) {
        let st = self.link.lock_state();
        let present = st.robots().values().filter(|r| r.health.present).count();
        (present, st.robots().len())
    }

    /// Copies what changed into `state`. Returns true (the link always may bring more).
    pub fn pump(&mut self, state: &mut AppState) -> bool {
        for e in self.events.try_iter() {
            if let Some((level, text)) = describe_event(&e) {
                state.notify(level, text);
            }
        }
        if state.robots_generation() != self.robots_generation {
            // A session replaced the robot list: our layer indexes point into the old one.
            self.robots_generation = state.robots_generation();
            self.layers.clear();
            self.path_from.clear();
            self.scan_seen.clear();
            self.revision = None;
        }
        let now = Instant::now();
        let health_due = self.health_at.is_none_or(|t| now - t >= HEALTH_PERIOD);
        let shared = self.link.state();
        let Some(st) = lock_unless_busy(&shared, &mut self.busy_frames) else {
            return true;
        };
        if !health_due && self.revision == Some(st.revision()) {
            return true;
        }
        self.revision = Some(st.revision());
        if health_due {
            self.health_at = Some(now);
        }
        let first_robot = state.robots.is_empty();
        for (id, robot) in st.robots() {
            let view = state.robot_entry(id, robot.name());
            sync_robot(
                view,
                robot,
                &mut self.layers,
                &mut self.path_from,
                &mut self.scan_seen,
            );
            if health_due {
                view.health = health(robot, now);
            }
            view.timeline = timeline(robot, self.recording.as_deref(), &mut self.first_stamps);
        }
        drop(st);
        if first_robot && !state.robots.is_empty() {
            state.select_robot(0);
            state.follow = true;
        }
        true
    }
}

/// "tcp/…, listening on tcp/…": where a session connects and listens, for the status bar.
pub fn describe(e: &Endpoints) -> String {
    let mut parts: Vec<String> = e.connect.clone();
    parts.extend(e.listen.iter().map(|l| format!("listening on {l}")));
    if let Some(f) = &e.config_file {
        parts.push(format!("config {}", f.display()));
    }
    if parts.is_empty() {
        "zenoh defaults".into()
    } else {
        parts.join(", ")
    }
}

fn describe_event(e: &StationEvent) -> Option<(NoticeLevel, String)> {
    let r = &e.robot;
    Some(match &e.kind {
        EventKind::Presence { present: true } => {
            (NoticeLevel::Info, format!("robot {r} is on the link"))
        }
        EventKind::Presence { present: false } => (
            NoticeLevel::Warning,
            format!("robot {r} LOST: its liveliness token is gone"),
        ),
        // A join resync is routine; the others mean the robot's map and ours went out of step.
        EventKind::ResyncStarted(reason) if *reason != ResyncReason::Join => (
            NoticeLevel::Info,
            format!("robot {r}: map resync ({reason:?})"),
        ),
        _ => return None,
    })
}

fn sync_robot(
    view: &mut RobotView,
    robot: &RobotState,
    index: &mut HashMap<(String, LayerId), (usize, u64)>,
    path_from: &mut HashMap<String, Option<(LayerId, u64)>>,
    scan_seen: &mut HashMap<String, (u64, u64)>,
) {
    view.name = robot.name().to_string();
    if let Some(info) = robot.info() {
        view.simulated = info.simulated;
    }
    for layer in robot.layers() {
        let key = (robot.id().to_string(), layer.id());
        let k = match index.get(&key) {
            Some(&(k, _)) if k < view.layers.len() => k,
            _ => {
                let source = match layer.kind() {
                    LayerKind::Onboard => LayerSource::Onboard {
                        epoch: layer.epoch(),
                    },
                    LayerKind::Fallback => LayerSource::Fallback,
                };
                let Ok(grid) = crate::mapping::grid::BeliefGrid::new(layer.grid().resolution())
                else {
                    continue;
                };
                view.layers.push(crate::station::app_state::LiveLayer::new(
                    layer.name(),
                    source,
                    layer.max_belief(),
                    grid,
                ));
                let k = view.layers.len() - 1;
                index.insert(key.clone(), (k, layer.grid_generation()));
                k
            }
        };
        let Some(l) = view.layers.get_mut(k) else {
            continue;
        };
        l.correction = layer
            .pose_correction()
            .zip(layer.fallback_correction())
            .and_then(|(mode, stats)| stats.summary(mode));
        // A `graph` redraw replaced the grid: tile versions say nothing about the new one.
        let copied = index.get(&key).map(|&(_, g)| g);
        if copied != Some(layer.grid_generation()) {
            l.replace_grid(layer.grid().clone());
            index.insert(key, (k, layer.grid_generation()));
        } else {
            l.sync_from(layer.grid());
        }
    }
    // Until the operator picks a map, show the robot's current one: its own grid, else the
    // station's fallback mapper.
    if !view.layer_chosen {
        let current = robot
            .current_layer(LayerKind::Onboard)
            .or_else(|| robot.current_layer(LayerKind::Fallback));
        if let Some(&(k, _)) = current.and_then(|l| index.get(&(robot.id().to_string(), l.id()))) {
            view.shown_layer = k;
        }
    }
    // The path that matches the map shown: a corrected fallback layer's own poses, else the
    // robot's.
    let shown = robot.layers().iter().find(|l| {
        index
            .get(&(robot.id().to_string(), l.id()))
            .is_some_and(|&(k, _)| k == view.shown_layer)
    });
    let (path, from, sigmas) = match shown.and_then(|l| Some((l, l.corrected_path()?))) {
        Some((l, p)) => (
            Some(p),
            Some((l.id(), l.grid_generation())),
            l.position_sigmas(),
        ),
        None => (robot.current_path(), None, &[][..]),
    };
    if let Some(path) = path {
        let before = path_from.insert(robot.id().to_string(), from);
        if before.is_some_and(|b| b != from) {
            view.path = path.clone();
        }
        view.sync_path(path);
        // The account changes with a redraw (a new generation) or with the path shown.
        if before != Some(from) {
            view.position_sigmas_m = sigmas.to_vec();
        }
    }
    if let Some(frame) = robot.camera()
        && view
            .camera
            .as_ref()
            .is_none_or(|f| !std::sync::Arc::ptr_eq(f, frame))
    {
        view.camera = Some(frame.clone());
    }
    if let Some(s) = robot.last_scan() {
        let seen = scan_seen.get(robot.id()).copied();
        if seen != Some((s.epoch, s.seq)) {
            scan_seen.insert(robot.id().to_string(), (s.epoch, s.seq));
            view.note_scan(s.to_scan());
        }
    }
}

/// The robot's present on its own clock (its latest scan or pose), and how far that is into the
/// flight recording (from the first stamp seen since recording began).
fn timeline(
    robot: &RobotState,
    recording: Option<&std::path::Path>,
    first_stamps: &mut HashMap<String, f64>,
) -> Option<crate::station::app_state::Timeline> {
    let scan = robot.last_scan().map(|s| s.timestamp);
    let pose = robot
        .current_path()
        .and_then(|p| p.poses().last().map(|p| p.timestamp));
    let time_s = match (scan, pose) {
        (Some(a), Some(b)) => a.max(b),
        (a, b) => a.or(b)?,
    };
    if !time_s.is_finite() {
        return None;
    }
    // The recording's replay counts from the robot's first scan in it: the first this link got
    // (the recorder taps the link from its start).
    let offset_s = recording.map(|_| {
        let first = match robot.first_scan_stamp() {
            Some(f) => f,
            None => *first_stamps.entry(robot.id().to_string()).or_insert(time_s),
        };
        (time_s - first).max(0.0)
    });
    Some(crate::station::app_state::Timeline {
        time_s,
        offset_s,
        recording: recording.map(std::path::Path::to_path_buf),
        replay: false,
    })
}

fn health(robot: &RobotState, now: Instant) -> RobotHealth {
    let h = robot.health.summary(now);
    RobotHealth {
        present: Some(h.present),
        streams: h
            .streams
            .iter()
            .filter(|(name, _)| name.as_str() != "alive")
            .map(|(name, s)| StreamHealth {
                name: name.clone(),
                last_message_age_s: s.age_s,
                rate_hz: s.rate_hz,
            })
            .collect(),
        resyncs: h.resyncs,
        decode_errors: h.decode_errors,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_simulated_robot_reaches_the_station_through_the_link() {
        let sim = SimConfig {
            time_scale: 4.0,
            ..SimConfig::default()
        };
        let mut live = LiveSource::simulated(sim, StationConfig::default()).unwrap();
        assert!(live.is_simulated() && live.endpoint().starts_with("tcp/127.0.0.1:"));
        let mut state = AppState::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            live.pump(&mut state);
            let ready = state.robot().is_some_and(|r| {
                r.shown().is_some_and(|l| l.grid.tile_count() > 0)
                    && r.path.len() > 3
                    && r.latest_scan.is_some()
                    && r.health.present == Some(true)
                    && r.health
                        .streams
                        .iter()
                        .any(|s| s.name == "scan" && s.rate_hz > 0.0)
            });
            if ready {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "no map from the simulated robot within 30 s"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        // Stop the robot, let the last messages land, then our copy must equal the link's, cell
        // for cell.
        drop(live.sim.take());
        std::thread::sleep(Duration::from_millis(500));
        live.health_at = None;
        live.pump(&mut state);
        let r = state.robot().unwrap();
        assert_eq!(r.id, "sim");
        assert!(r.simulated);
        assert_eq!(
            r.health.present,
            Some(false),
            "a stopped robot is shown as lost"
        );
        assert!(
            state.notices.iter().any(|n| n.text.contains("LOST")),
            "{:?}",
            state.notices
        );
        assert!(state.follow, "a new live robot is followed");
        let st = live.link.lock_state();
        let robot = st.robot("sim").unwrap();
        let onboard = robot.current_layer(LayerKind::Onboard).unwrap();
        let shown = r.shown().unwrap();
        assert!(
            matches!(shown.source, LayerSource::Onboard { .. }),
            "the robot's own map is shown"
        );
        assert_eq!(shown.grid.first_difference(onboard.grid()), None);
        assert_eq!(r.path.len(), robot.current_path().unwrap().len());
    }

    #[test]
    fn opening_a_session_does_not_pour_live_tiles_into_its_saved_layers() {
        let sim = SimConfig {
            time_scale: 4.0,
            ..SimConfig::default()
        };
        let mut live = LiveSource::simulated(sim, StationConfig::default()).unwrap();
        let mut state = AppState::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        let has_map = |state: &AppState| {
            state
                .robot()
                .is_some_and(|r| r.shown().is_some_and(|l| l.grid.tile_count() > 0))
        };
        while !has_map(&state) {
            assert!(Instant::now() < deadline, "no map from the simulated robot");
            live.pump(&mut state);
            std::thread::sleep(Duration::from_millis(50));
        }
        // A saved session in which robot "sim" has one fallback layer with a single cell.
        let mut saved = AppState::new();
        let mut g = crate::mapping::grid::BeliefGrid::new(0.25).unwrap();
        g.set(crate::mapping::grid::CellIndex::new(3, 4), 77);
        saved.robot_entry("sim", "Simulated robot").layers.push(
            crate::station::app_state::LiveLayer::new(
                "fallback",
                LayerSource::Fallback,
                250,
                g.clone(),
            ),
        );
        state.open_session(
            crate::session::Loaded {
                session: saved.to_session(),
                warnings: Vec::new(),
            },
            None,
        );
        for _ in 0..10 {
            std::thread::sleep(Duration::from_millis(100));
            live.pump(&mut state);
        }
        let r = state.robot().unwrap();
        assert_eq!(r.layers[0].source, LayerSource::Fallback);
        assert_eq!(
            r.layers[0].grid.first_difference(&g),
            None,
            "the saved layer is untouched"
        );
        assert!(
            r.layers
                .iter()
                .any(|l| matches!(l.source, LayerSource::Onboard { .. }) && l.grid.tile_count() > 0),
            "the live map comes back as its own layer"
        );
    }

    #[test]
    fn with_the_fallback_mapper_both_maps_are_offered_and_the_operator_choice_sticks() {
        let sim = SimConfig {
            time_scale: 4.0,
            ..SimConfig::default()
        };
        let station = StationConfig {
            fallback: crate::link::FallbackPolicy::Always,
            ..StationConfig::default()
        };
        let mut live = LiveSource::simulated(sim, station).unwrap();
        let mut state = AppState::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        let has = |state: &AppState, fallback: bool| {
            state.robot().is_some_and(|r| {
                r.layers.iter().any(|l| {
                    matches!(l.source, LayerSource::Fallback) == fallback && l.grid.tile_count() > 0
                })
            })
        };
        while !(has(&state, true) && has(&state, false)) {
            assert!(
                Instant::now() < deadline,
                "no onboard and fallback maps within 30 s"
            );
            live.pump(&mut state);
            std::thread::sleep(Duration::from_millis(50));
        }
        let r = state.robot().unwrap();
        assert!(
            matches!(r.shown().unwrap().source, LayerSource::Onboard { .. }),
            "the robot's own map is shown first"
        );
        let fallback = r
            .layers
            .iter()
            .position(|l| matches!(l.source, LayerSource::Fallback))
            .unwrap();
        state.select_layer(fallback);
        for _ in 0..5 {
            std::thread::sleep(Duration::from_millis(100));
            live.pump(&mut state);
        }
        let r = state.robot().unwrap();
        assert_eq!(r.shown_layer, fallback, "the operator's choice is kept");
    }

    #[test]
    fn a_live_graph_redraw_reaches_the_window_with_its_optimised_path() {
        // The reference robot with its odometry drift turned up, its scans only, 20× real time:
        // the loop closes within seconds.
        let sim = SimConfig {
            time_scale: 20.0,
            seed: 7,
            scans_only: true,
            camera: None,
            wait_for_station: Some(Duration::from_secs(10)),
            odometry: crate::sim::robot::OdometryModel {
                translation_noise: 0.1,
                rotation_noise: 0.1,
                turn_slip: 0.1,
                compass_noise_rad: 10f64.to_radians(),
                ..crate::sim::robot::OdometryModel::default()
            },
            ..SimConfig::default()
        };
        let station = StationConfig {
            fallback: crate::link::FallbackPolicy::Always,
            pose_correction: crate::mapping::scanmatch::PoseCorrection::Graph,
            ..StationConfig::default()
        };
        let mut live = LiveSource::simulated(sim, station).unwrap();
        let mut state = AppState::new();
        let deadline = Instant::now() + Duration::from_secs(120);
        let redraws = |live: &LiveSource| {
            let st = live.link.lock_state();
            st.robot("sim")
                .and_then(|r| r.current_layer(LayerKind::Fallback))
                .map_or(0, |l| l.grid_generation())
        };
        while redraws(&live) < 2 {
            assert!(
                Instant::now() < deadline,
                "no graph redraw from the simulated robot's loop within 120 s"
            );
            live.pump(&mut state);
            std::thread::sleep(Duration::from_millis(50));
        }
        // Copy once more with nothing changing in between, then the window holds the link's
        // redrawn map cell for cell, and the path the map was drawn at.
        drop(live.sim.take());
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            live.health_at = None;
            live.pump(&mut state);
            let st = live.link.lock_state();
            if Some(st.revision()) != live.revision {
                drop(st);
                assert!(Instant::now() < deadline, "the link never settled");
                std::thread::sleep(Duration::from_millis(100));
                continue;
            }
            let layer = st
                .robot("sim")
                .unwrap()
                .current_layer(LayerKind::Fallback)
                .unwrap();
            let r = state.robot().unwrap();
            let shown = r.shown().unwrap();
            assert_eq!(shown.source, LayerSource::Fallback);
            assert!(shown.generation > 0, "the redrawn grid was taken whole");
            assert_eq!(shown.grid.first_difference(layer.grid()), None);
            let closures = layer.fallback_correction().unwrap().closures_accepted;
            assert!(closures > 0);
            // The operator reads what the correction did.
            let said = shown.correction.as_deref().unwrap();
            assert!(
                said.starts_with("pose graph:")
                    && said.contains(&format!("{closures} loop closures")),
                "{said}"
            );
            let corrected = layer.corrected_path().unwrap();
            assert_eq!(
                r.path.poses(),
                corrected.poses(),
                "the path follows the optimised poses"
            );
            // With the pose graph's account of how sure those poses are, as of the redraw.
            assert!(!r.position_sigmas_m.is_empty());
            assert_eq!(r.position_sigmas_m, layer.position_sigmas());
            assert_ne!(
                Some(corrected),
                st.robot("sim").unwrap().current_path(),
                "…which are not the robot's own"
            );
            break;
        }
    }

    #[test]
    fn the_copy_skips_frames_while_the_worker_holds_the_state_then_waits() {
        let m = std::sync::Arc::new(std::sync::Mutex::new(7));
        let mut busy = 0;
        assert_eq!(lock_unless_busy(&m, &mut busy).map(|g| *g), Some(7));
        let (held_tx, held_rx) = std::sync::mpsc::channel();
        let worker = {
            let m = m.clone();
            std::thread::spawn(move || {
                let mut g = m.lock().unwrap();
                held_tx.send(()).unwrap();
                std::thread::sleep(Duration::from_millis(300));
                *g = 8;
            })
        };
        held_rx.recv().unwrap();
        for frame in 1..=MAX_BUSY_FRAMES {
            assert!(lock_unless_busy(&m, &mut busy).is_none());
            assert_eq!(busy, frame);
        }
        // Then it waits for the worker rather than skip another frame.
        assert_eq!(lock_unless_busy(&m, &mut busy).map(|g| *g), Some(8));
        assert_eq!(busy, 0);
        worker.join().unwrap();
    }
}

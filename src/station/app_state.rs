//! The station's plain state: the session being worked on (mission, annotations, robots and their
//! maps), the operator's tool and selection, and the view. No GUI types in here: the egui layer in
//! `ui` layer reads this state and changes it only through the functions below, which are tested
//! without a window.

use std::path::PathBuf;

use chrono::{DateTime, Utc};

use crate::mapping::geometry::Pose2;
use crate::mapping::grid::BeliefGrid;
use crate::mapping::render::ColorScheme;
use crate::mapping::scan::LaserScan;
use crate::mapping::trajectory::Trajectory;
use crate::session::annotations::{
    Annotations, Edit, EditError, FeatureKind, Marker, MarkerId, VictimStatus,
};
use crate::session::{EncodedGrid, LayerSource, Loaded, MapLayer, Mission, RobotRecord, Session};
use crate::station::view::{MapBox, ScreenRect, ViewTransform};

/// What a click on the map does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Tool {
    /// Select and drag markers, pan the map.
    #[default]
    Select,
    /// Drop the next numbered victim.
    Victim,
    /// Drop a feature marker of [`AppState::feature_kind`].
    Feature,
}

impl Tool {
    /// Button label with its shortcut.
    pub fn label(self) -> &'static str {
        match self {
            Tool::Select => "Select (Esc)",
            Tool::Victim => "Victim (V)",
            Tool::Feature => "Feature (F)",
        }
    }
}

/// One map layer as the station holds it: a live grid plus what it is.
#[derive(Clone, Debug)]
pub struct LiveLayer {
    /// Human name ("onboard", "fallback", ...).
    pub name: String,
    /// Where the data comes from.
    pub source: LayerSource,
    /// Belief bound, for shading.
    pub max_belief: i16,
    /// The grid.
    pub grid: BeliefGrid,
    /// Bumped whenever the grid is replaced rather than updated (replay seek, robot restart), so
    /// caches of its tiles know to start over instead of trusting version stamps.
    pub generation: u64,
    /// A live fallback layer's pose correction so far, for the operator ("pose graph: … loop
    /// closures …"); not saved.
    pub correction: Option<String>,
}

impl LiveLayer {
    /// A new layer around a grid.
    pub fn new(
        name: impl Into<String>,
        source: LayerSource,
        max_belief: i16,
        grid: BeliefGrid,
    ) -> Self {
        Self {
            name: name.into(),
            source,
            max_belief,
            grid,
            generation: 0,
            correction: None,
        }
    }

    /// Replaces the grid wholesale (a new run of the data), invalidating caches.
    pub fn replace_grid(&mut self, grid: BeliefGrid) {
        self.grid = grid;
        self.generation += 1;
    }

    /// Brings the grid up to `source` by copying only the tiles changed since our version. If
    /// `source` went backwards (it was restarted) the grid is replaced instead.
    pub fn sync_from(&mut self, source: &BeliefGrid) {
        if source.version() < self.grid.version() || source.resolution() != self.grid.resolution() {
            self.replace_grid(source.clone());
            return;
        }
        if source.version() == self.grid.version() {
            return;
        }
        let delta = source.changes_since(self.grid.version());
        if self.grid.apply_delta(&delta).is_err() {
            // Cannot happen for a delta of a same-resolution grid; fall back to a full copy anyway.
            self.replace_grid(source.clone());
        }
    }

    /// The layer as stored in a session file.
    pub fn to_map_layer(&self) -> MapLayer {
        MapLayer {
            name: self.name.clone(),
            source: self.source.clone(),
            max_belief: self.max_belief,
            grid: EncodedGrid::encode(&self.grid),
        }
    }
}

/// Rate and age of one incoming stream of a robot (scans, map, pose...).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StreamHealth {
    /// Stream name.
    pub name: String,
    /// Seconds since its last message, `None` if none arrived yet.
    pub last_message_age_s: Option<f64>,
    /// Messages per second over the last few seconds.
    pub rate_hz: f64,
}

/// What the link knows about a robot's connection.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RobotHealth {
    /// `Some(true)` while the robot is present on the link, `None` when not a live robot.
    pub present: Option<bool>,
    /// Per stream.
    pub streams: Vec<StreamHealth>,
    /// Times the station asked the robot for a full map because deltas did not line up.
    pub resyncs: u64,
    /// Messages that could not be decoded.
    pub decode_errors: u64,
}

/// Where a robot is on its timeline at the moment: what a marker dropped now records.
#[derive(Clone, Debug, PartialEq)]
pub struct Timeline {
    /// The robot's clock, seconds: the stamp of its latest message (live), or the replay's
    /// position on the log's clock.
    pub time_s: f64,
    /// Seconds since the start of [`Timeline::recording`], where its replay shows this moment.
    pub offset_s: Option<f64>,
    /// The flight recording, MCAP recording or log this moment is in.
    pub recording: Option<PathBuf>,
    /// True during a replay: camera frames are matched by their stamps, not their arrival.
    pub replay: bool,
}

/// A robot as the station shows it.
#[derive(Clone, Debug)]
pub struct RobotView {
    /// Link id (`rescue/<id>/...`), or a name for logs and restored sessions.
    pub id: String,
    /// Display name.
    pub name: String,
    /// True for the built-in simulated robot.
    pub simulated: bool,
    /// The robot's map layers (its own grid, the station's fallback mapper, restored copies).
    pub layers: Vec<LiveLayer>,
    /// Index in `layers` of the one shown.
    pub shown_layer: usize,
    /// True once the operator picked the layer (sources then stop choosing the current one).
    pub layer_chosen: bool,
    /// The robot's path.
    pub path: Trajectory,
    /// The pose graph's σ of each pose of `path`, when the path came from a `graph` run's
    /// session (see [`RobotRecord::position_sigmas_m`]); kept so that a saved session and its
    /// exports still say how sure the positions are.
    pub position_sigmas_m: Vec<f64>,
    /// Start (entry) pose; defaults to the first path pose.
    pub start: Option<Pose2>,
    /// The latest laser scan, for the rays overlay.
    pub latest_scan: Option<LaserScan>,
    /// When each 1 m square was last touched by one of the scans the window saw (View → Searched
    /// area); set through [`RobotView::note_scan`].
    pub coverage: crate::mapping::coverage::Coverage,
    /// The newest camera frame, for robots that stream one (shared: frames are large).
    pub camera: Option<std::sync::Arc<crate::mapping::camera::CameraFrame>>,
    /// Link health; empty for logs and sessions.
    pub health: RobotHealth,
    /// Where the robot is on its timeline now (live robots, replays).
    pub timeline: Option<Timeline>,
    /// For the replay of a recording: the recorded robot's id. Its markers are drawn on this map
    /// too (the replay maps the same scans in the same frame).
    pub frame_of: Option<String>,
}

impl RobotView {
    /// A robot with nothing known yet.
    pub fn new(id: impl Into<String>, name: impl Into<String>) -> Self {
        Self {
            id: id.into(),
            name: name.into(),
            simulated: false,
            layers: Vec::new(),
            shown_layer: 0,
            layer_chosen: false,
            path: Trajectory::new(),
            position_sigmas_m: Vec::new(),
            start: None,
            latest_scan: None,
            coverage: crate::mapping::coverage::Coverage::new(
                crate::mapping::mapper::MapperConfig::default().reliable_distance,
            ),
            camera: None,
            health: RobotHealth::default(),
            timeline: None,
            frame_of: None,
        }
    }

    /// For each pose of the path, whether the pose graph's 3σ of it is beyond
    /// [`crate::export::briefing::UNSURE_POSITION_M`] (the map view dots those stretches, as the
    /// exports do). A replay's account covers the path as of its last redraw: the poses mapped
    /// since have none yet and count as not unsure. All false when the account is longer than
    /// the path (it belongs to another one).
    pub fn unsure_poses(&self) -> Vec<bool> {
        crate::export::briefing::unsure_poses(&self.position_sigmas_m, self.path.len())
    }

    /// Takes `scan` as the robot's latest (the rays overlay) and counts the squares its beams
    /// touched as searched. A scan older than the coverage's newest means the timeline went back
    /// (a replay seek, a restarted log): the coverage starts over, so ages stay true.
    pub fn note_scan(&mut self, scan: LaserScan) {
        if self
            .coverage
            .latest_time()
            .is_some_and(|t| scan.timestamp + 1e-6 < t)
        {
            self.coverage.clear();
        }
        self.coverage.add_scan(&scan);
        self.latest_scan = Some(scan);
    }

    /// Brings `path` in: appends the new poses of the same run, or replaces ours when the source's
    /// is another run (its first pose differs) or shorter (restarted); sets the start if unset.
    pub fn sync_path(&mut self, path: &Trajectory) {
        let poses = path.poses();
        let same_run = self.path.poses().first().map(|p| p.pose) == poses.first().map(|p| p.pose);
        if !same_run || self.path.len() > poses.len() {
            self.path = path.clone();
        } else {
            for p in poses.iter().skip(self.path.len()) {
                self.path.push(p.timestamp, p.pose);
            }
        }
        if self.start.is_none() {
            self.start = path.start();
        }
    }

    /// The layer shown, if any.
    pub fn shown(&self) -> Option<&LiveLayer> {
        self.layers
            .get(self.shown_layer)
            .or_else(|| self.layers.first())
    }

    /// The layer with a given name, created empty (at `resolution`, bound `max_belief`) if missing.
    pub fn layer_mut(
        &mut self,
        name: &str,
        source: LayerSource,
        resolution: f64,
        max_belief: i16,
    ) -> Option<&mut LiveLayer> {
        if let Some(k) = self.layers.iter().position(|l| l.name == name) {
            return self.layers.get_mut(k);
        }
        let grid = BeliefGrid::new(resolution).ok()?;
        self.layers
            .push(LiveLayer::new(name, source, max_belief, grid));
        self.layers.last_mut()
    }

    /// Latest known pose: the end of the path, else the latest scan's sensor pose.
    pub fn pose(&self) -> Option<Pose2> {
        self.path
            .last()
            .or_else(|| self.latest_scan.as_ref().map(|s| s.sensor_pose_in_map))
    }

    /// Start pose: recorded, else the first path pose.
    pub fn start_pose(&self) -> Option<Pose2> {
        self.start.or_else(|| self.path.start())
    }

    /// The robot as stored in a session file.
    pub fn to_record(&self) -> RobotRecord {
        RobotRecord {
            id: self.id.clone(),
            name: self.name.clone(),
            simulated: self.simulated,
            layers: self.layers.iter().map(LiveLayer::to_map_layer).collect(),
            path: self.path.clone(),
            // It may cover only the first poses (those of the last redraw); never more than the
            // path has.
            position_sigmas_m: if self.position_sigmas_m.len() <= self.path.len() {
                self.position_sigmas_m.clone()
            } else {
                Vec::new()
            },
            start: self.start_pose(),
        }
    }

    /// A robot from a session record; undecodable layers are reported and skipped.
    pub fn from_record(rec: &RobotRecord, warnings: &mut Vec<String>) -> Self {
        let mut r = RobotView::new(rec.id.clone(), rec.name.clone());
        r.simulated = rec.simulated;
        r.path = rec.path.clone();
        r.position_sigmas_m = rec.position_sigmas_m.clone();
        r.start = rec.start;
        for (k, layer) in rec.layers.iter().enumerate() {
            match layer.grid.decode() {
                Ok(grid) => r.layers.push(LiveLayer::new(
                    layer.name.clone(),
                    layer.source.clone(),
                    layer.max_belief,
                    grid,
                )),
                Err(e) => {
                    warnings.push(format!("robot {} layer {k} ({}): {e}", rec.id, layer.name))
                }
            }
        }
        r
    }
}

/// How loud a notice is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoticeLevel {
    /// Something happened (saved, restored).
    Info,
    /// Something was repaired or skipped; nothing lost.
    Warning,
    /// Something failed.
    Error,
}

/// A message for the operator, shown until dismissed.
#[derive(Clone, Debug, PartialEq)]
pub struct Notice {
    /// How loud.
    pub level: NoticeLevel,
    /// The text.
    pub text: String,
}

/// What a click on the map did.
#[derive(Debug, PartialEq)]
pub enum ClickOutcome {
    /// Selected an existing marker.
    Selected(MarkerId),
    /// Dropped a new marker (and selected it).
    Dropped(MarkerId),
    /// Cleared the selection.
    Deselected,
    /// The edit was refused.
    Refused(EditError),
}

/// How many points from a marker's centre still hit it.
pub const MARKER_HIT_POINTS: f64 = 16.0;

/// The whole plain state of the station.
#[derive(Debug)]
pub struct AppState {
    /// Mission metadata.
    pub mission: Mission,
    /// The operator's markers (change them only through the functions here, so autosave sees it).
    annotations: Annotations,
    /// Robots, in order of appearance.
    pub robots: Vec<RobotView>,
    /// Prior maps shown under every robot's map.
    pub base_layers: Vec<LiveLayer>,
    /// Index of the robot whose map is shown.
    pub selected_robot: usize,
    /// Current tool.
    pub tool: Tool,
    /// What the feature tool drops.
    pub feature_kind: FeatureKind,
    /// Selected marker.
    pub selection: Option<MarkerId>,
    /// Marker waiting for the operator to confirm its deletion.
    pub pending_delete: Option<MarkerId>,
    /// The map view.
    pub view: ViewTransform,
    /// Keep the selected robot centred.
    pub follow: bool,
    /// Belief colours.
    pub scheme: ColorScheme,
    /// Draw the latest scan's rays.
    pub show_rays: bool,
    /// Draw the 1 m grid.
    pub show_grid: bool,
    /// Draw the routes to the victims (planned by [`crate::station::route_worker::RouteWorker`]).
    pub show_routes: bool,
    /// Clearance the routes keep from occupied cells, metres (View menu; the export's default).
    pub route_clearance_m: f64,
    /// Draw the searched area: each 1 m square coloured by how long ago a beam last touched it.
    pub show_coverage: bool,
    /// "Searched 412 m², 63 % of the map's bounding area", refreshed at most once a second
    /// ([`AppState::refresh_searched`]).
    pub searched_summary: Option<(std::time::Instant, String)>,
    /// The routes of the shown layer, as last planned.
    pub routes: Vec<crate::station::route_worker::ShownRoute>,
    /// Map point under the pointer, for the status bar.
    pub cursor_in_map: Option<[f64; 2]>,
    /// The map viewport of the last frame (for fit and centre without a frame at hand).
    pub last_viewport: Option<ScreenRect>,
    /// A fit was asked for before the map was ever drawn: redo it once the viewport is known.
    pub fit_pending: bool,
    /// File the session was opened from or last saved to.
    pub session_path: Option<PathBuf>,
    /// Messages for the operator.
    pub notices: Vec<Notice>,
    /// Counts every change that must reach the autosave (annotations, mission).
    changes: u64,
    /// `changes` at the last save or open.
    saved_changes: u64,
    /// Bumped when the robot list is replaced (a session opened): sources must not trust indexes
    /// into it they kept from before.
    robots_generation: u64,
}

impl Default for AppState {
    fn default() -> Self {
        Self::new()
    }
}

impl AppState {
    /// An empty station.
    pub fn new() -> Self {
        Self {
            mission: Mission::default(),
            annotations: Annotations::new(),
            robots: Vec::new(),
            base_layers: Vec::new(),
            selected_robot: 0,
            tool: Tool::Select,
            feature_kind: FeatureKind::Hazard,
            selection: None,
            pending_delete: None,
            view: ViewTransform::default(),
            follow: false,
            scheme: ColorScheme::Seed,
            show_rays: false,
            show_grid: true,
            show_routes: false,
            route_clearance_m: crate::mapping::routes::DEFAULT_CLEARANCE_M,
            show_coverage: false,
            searched_summary: None,
            routes: Vec::new(),
            cursor_in_map: None,
            last_viewport: None,
            fit_pending: false,
            session_path: None,
            notices: Vec::new(),
            changes: 0,
            robots_generation: 0,
            saved_changes: 0,
        }
    }

    /// The annotations (read only; edit through [`AppState::edit`] and friends).
    pub fn annotations(&self) -> &Annotations {
        &self.annotations
    }

    /// Grows each time the robot list is replaced (see [`AppState::open_session`]).
    pub fn robots_generation(&self) -> u64 {
        self.robots_generation
    }

    /// A number that grows on every change the autosave must write.
    pub fn changes(&self) -> u64 {
        self.changes
    }

    /// True when there are changes not saved to [`AppState::session_path`].
    pub fn is_dirty(&self) -> bool {
        self.changes != self.saved_changes
    }

    /// Records a change made directly to a public field that is saved (the mission).
    pub fn touch(&mut self) {
        self.changes += 1;
    }

    /// Marks the current state as saved.
    pub fn mark_saved(&mut self, path: PathBuf) {
        self.session_path = Some(path);
        self.saved_changes = self.changes;
    }

    /// Adds a notice for the operator.
    pub fn notify(&mut self, level: NoticeLevel, text: impl Into<String>) {
        let text = text.into();
        match level {
            NoticeLevel::Error => tracing::error!("{text}"),
            NoticeLevel::Warning => tracing::warn!("{text}"),
            NoticeLevel::Info => tracing::info!("{text}"),
        }
        self.notices.push(Notice { level, text });
        // An operator does not read a hundred messages; keep the latest.
        if self.notices.len() > 20 {
            self.notices.remove(0);
        }
    }

    /// The robot whose map is shown.
    pub fn robot(&self) -> Option<&RobotView> {
        self.robots
            .get(self.selected_robot)
            .or_else(|| self.robots.first())
    }

    /// Index of a robot by id.
    pub fn robot_index(&self, id: &str) -> Option<usize> {
        self.robots.iter().position(|r| r.id == id)
    }

    /// The robot with this id, added (named `name`) if new.
    pub fn robot_entry(&mut self, id: &str, name: &str) -> &mut RobotView {
        let k = match self.robot_index(id) {
            Some(k) => k,
            None => {
                self.robots.push(RobotView::new(id, name));
                self.robots.len() - 1
            }
        };
        // `k` is a valid index: found above or just pushed.
        &mut self.robots[k]
    }

    /// Selects the robot whose map is shown.
    pub fn select_robot(&mut self, index: usize) {
        if index < self.robots.len() {
            self.selected_robot = index;
        }
    }

    /// Shows another layer of the selected robot.
    pub fn select_layer(&mut self, layer: usize) {
        let k = self.selected_robot;
        if let Some(r) = self.robots.get_mut(k)
            && layer < r.layers.len()
        {
            r.shown_layer = layer;
            r.layer_chosen = true;
        }
    }

    fn robot_id(&self) -> Option<String> {
        self.robot().map(|r| r.id.clone())
    }

    /// Markers drawn on the current map: those seen from the shown robot (or, in the replay of a
    /// recording, from the robot recorded), and those tied to none. (Robots have their own map
    /// frames, so another robot's markers would land in the wrong place.)
    pub fn visible_markers(&self) -> impl Iterator<Item = &Marker> {
        let id = self.robot().map(|r| r.id.as_str());
        let recorded = self.robot().and_then(|r| r.frame_of.as_deref());
        self.annotations.markers().iter().filter(move |m| {
            m.robot_id.is_none()
                || m.robot_id.as_deref() == id
                || (recorded.is_some() && m.robot_id.as_deref() == recorded)
        })
    }

    /// Applies an annotation edit; every annotation change goes through here (or undo/redo).
    pub fn edit(&mut self, edit: Edit, now: DateTime<Utc>) -> Result<MarkerId, EditError> {
        let r = self.annotations.apply(edit, now);
        if r.is_ok() {
            self.changes += 1;
        }
        r
    }

    /// Drops the next numbered victim at a map point, seen from the shown robot, and selects it.
    pub fn drop_victim_at(
        &mut self,
        point_in_map: [f64; 2],
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        let robot_id = self.robot_id();
        let id = self.edit(
            Edit::AddVictim {
                x: point_in_map[0],
                y: point_in_map[1],
                robot_id,
            },
            now,
        )?;
        self.attach_evidence(id, now);
        self.select(Some(id));
        Ok(id)
    }

    /// Gives a marker just dropped the shown robot's evidence (time, pose, recording, a fresh
    /// camera frame), in the same undo step as the drop.
    fn attach_evidence(&mut self, id: MarkerId, now: DateTime<Utc>) {
        let Some(robot) = self.robot() else {
            return;
        };
        let evidence = crate::station::evidence::capture(robot, std::time::Instant::now());
        if evidence.is_empty() {
            return;
        }
        let edit = Edit::SetEvidence {
            id,
            evidence: Some(Box::new(evidence)),
        };
        if let Err(e) = self.annotations.amend(edit, now) {
            tracing::warn!("evidence not kept: {e}");
        }
        self.changes += 1;
    }

    /// Replaces a marker's evidence (one undo step).
    pub fn set_evidence(
        &mut self,
        id: MarkerId,
        evidence: Option<crate::session::annotations::Evidence>,
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        self.edit(
            Edit::SetEvidence {
                id,
                evidence: evidence.map(Box::new),
            },
            now,
        )
    }

    /// Replaces a marker's picture with the shown robot's current camera frame (e.g. a better
    /// view found in the replay), keeping the rest of its evidence. Says why when there is none.
    pub fn use_current_frame(&mut self, id: MarkerId, now: DateTime<Utc>) -> Result<(), String> {
        let frame = self
            .robot()
            .and_then(|r| r.camera.clone())
            .ok_or("no camera frame to use")?;
        let picture =
            crate::station::evidence::picture_from_frame(&frame).map_err(|e| e.to_string())?;
        let mut evidence = self
            .annotations
            .get(id)
            .ok_or("no such marker")?
            .evidence
            .clone()
            .unwrap_or_default();
        evidence.picture = Some(picture);
        self.set_evidence(id, Some(evidence), now)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }

    /// Drops a feature marker of the current feature kind at a map point and selects it.
    pub fn drop_feature_at(
        &mut self,
        point_in_map: [f64; 2],
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        let robot_id = self.robot_id();
        let id = self.edit(
            Edit::AddFeature {
                feature: self.feature_kind.clone(),
                x: point_in_map[0],
                y: point_in_map[1],
                robot_id,
            },
            now,
        )?;
        self.attach_evidence(id, now);
        self.select(Some(id));
        Ok(id)
    }

    /// The visible marker under a map point, within `radius_m`.
    pub fn marker_at(&self, point_in_map: [f64; 2], radius_m: f64) -> Option<MarkerId> {
        // Like `Annotations::hit_test`, but among the markers drawn on this map only.
        self.visible_markers()
            .map(|m| (m.id, (m.x - point_in_map[0]).hypot(m.y - point_in_map[1])))
            .filter(|&(_, d)| d <= radius_m)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(id, _)| id)
    }

    /// A click on the map with the current tool. A click on an existing marker always selects it
    /// (so a victim is never dropped twice on the same spot by a double click).
    pub fn click_map(
        &mut self,
        point_in_map: [f64; 2],
        hit_radius_m: f64,
        now: DateTime<Utc>,
    ) -> ClickOutcome {
        if let Some(id) = self.marker_at(point_in_map, hit_radius_m) {
            self.select(Some(id));
            return ClickOutcome::Selected(id);
        }
        let dropped = match self.tool {
            Tool::Select => {
                self.select(None);
                return ClickOutcome::Deselected;
            }
            Tool::Victim => self.drop_victim_at(point_in_map, now),
            Tool::Feature => self.drop_feature_at(point_in_map, now),
        };
        match dropped {
            Ok(id) => ClickOutcome::Dropped(id),
            Err(e) => ClickOutcome::Refused(e),
        }
    }

    /// Selects a marker (or none), closing any note edit in progress as one undo step.
    pub fn select(&mut self, id: Option<MarkerId>) {
        if self.selection != id {
            self.annotations.seal_note_edit();
        }
        self.selection = id.filter(|id| self.annotations.get(*id).is_some());
    }

    /// The selected marker.
    pub fn selected_marker(&self) -> Option<&Marker> {
        self.selection.and_then(|id| self.annotations.get(id))
    }

    /// Replaces a marker's note. Consecutive calls for one marker are one undo step until
    /// [`AppState::finish_note_edit`].
    pub fn set_note(
        &mut self,
        id: MarkerId,
        note: String,
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        self.edit(Edit::SetNote { id, note }, now)
    }

    /// The operator left the note field: the next note change is a new undo step.
    pub fn finish_note_edit(&mut self) {
        self.annotations.seal_note_edit();
    }

    /// Moves a marker (one undo step).
    pub fn move_marker(
        &mut self,
        id: MarkerId,
        point_in_map: [f64; 2],
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        self.edit(
            Edit::Move {
                id,
                x: point_in_map[0],
                y: point_in_map[1],
            },
            now,
        )
    }

    /// Changes what a feature marker marks.
    pub fn set_feature(
        &mut self,
        id: MarkerId,
        feature: FeatureKind,
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        self.edit(Edit::SetFeature { id, feature }, now)
    }

    /// Sets (or clears, `None`) a victim's condition.
    pub fn set_victim_status(
        &mut self,
        id: MarkerId,
        status: Option<VictimStatus>,
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        self.edit(Edit::SetVictimStatus { id, status }, now)
    }

    /// Sets how many persons a victim marker stands for.
    pub fn set_persons(
        &mut self,
        id: MarkerId,
        persons: u32,
        now: DateTime<Utc>,
    ) -> Result<MarkerId, EditError> {
        self.edit(Edit::SetPersons { id, persons }, now)
    }

    /// Recomputes the searched-area line of the shown layer when it is over a second old (a census
    /// of the grid: too dear for every frame at building scale).
    pub fn refresh_searched(&mut self, now: std::time::Instant) {
        if self
            .searched_summary
            .as_ref()
            .is_some_and(|(t, _)| now.saturating_duration_since(*t).as_secs_f64() < 1.0)
        {
            return;
        }
        let text = self.robot().and_then(|r| r.shown()).map(|l| {
            let a = crate::mapping::coverage::searched_area(&l.grid);
            format!(
                "Searched {:.0} m², {:.0} % of the map's bounding area",
                a.observed_m2,
                100.0 * a.fraction
            )
        });
        self.searched_summary = text.map(|t| (now, t));
    }

    /// Asks for confirmation before deleting a marker.
    pub fn request_delete(&mut self, id: MarkerId) {
        if self.annotations.get(id).is_some() {
            self.pending_delete = Some(id);
        }
    }

    /// The operator confirmed: deletes the pending marker.
    pub fn confirm_delete(&mut self, now: DateTime<Utc>) -> Option<MarkerId> {
        let id = self.pending_delete.take()?;
        self.edit(Edit::Delete { id }, now).ok()?;
        if self.selection == Some(id) {
            self.selection = None;
        }
        Some(id)
    }

    /// The operator changed their mind.
    pub fn cancel_delete(&mut self) {
        self.pending_delete = None;
    }

    /// Undoes the last annotation change.
    pub fn undo(&mut self) -> bool {
        let done = self.annotations.undo();
        if done {
            self.changes += 1;
            self.drop_stale_selection();
        }
        done
    }

    /// Redoes the last undone annotation change.
    pub fn redo(&mut self) -> bool {
        let done = self.annotations.redo();
        if done {
            self.changes += 1;
            self.drop_stale_selection();
        }
        done
    }

    fn drop_stale_selection(&mut self) {
        if let Some(id) = self.selection
            && self.annotations.get(id).is_none()
        {
            self.selection = None;
        }
        if let Some(id) = self.pending_delete
            && self.annotations.get(id).is_none()
        {
            self.pending_delete = None;
        }
    }

    /// Centres the view on a marker and selects it; shows the robot it was seen from.
    pub fn center_on_marker(&mut self, id: MarkerId) {
        let Some(m) = self.annotations.get(id) else {
            return;
        };
        let (x, y) = (m.x, m.y);
        // Stay on this map when it shows the marker (the replay of its robot's recording).
        let shown_here = self.visible_markers().any(|v| v.id == id);
        if !shown_here && let Some(k) = m.robot_id.as_deref().and_then(|r| self.robot_index(r)) {
            self.selected_robot = k;
        }
        self.follow = false;
        self.view.center_on([x, y]);
        self.select(Some(id));
    }

    /// What "fit to map" shows: the known cells of the shown layer, the path and the visible markers.
    pub fn map_extent(&self) -> Option<MapBox> {
        let mut b: Option<MapBox> = None;
        let mut add = |o: Option<MapBox>| {
            if let Some(o) = o {
                b = Some(match b {
                    None => o,
                    Some(b) => b.union(o),
                });
            }
        };
        let layers = self
            .base_layers
            .iter()
            .chain(self.robot().and_then(|r| r.shown()));
        for layer in layers {
            if let Some((lo, hi)) = layer.grid.known_bounds() {
                let a = layer.grid.cell_min_corner_in_map(lo);
                let c = layer.grid.cell_min_corner_in_map(hi);
                let r = layer.grid.resolution();
                add(Some(MapBox {
                    min: [a.0, a.1],
                    max: [c.0 + r, c.1 + r],
                }));
            }
        }
        if let Some(r) = self.robot() {
            add(MapBox::around(
                r.path.poses().iter().map(|p| [p.pose.x, p.pose.y]),
            ));
        }
        add(MapBox::around(self.visible_markers().map(|m| [m.x, m.y])));
        b
    }

    /// Fits the view to [`AppState::map_extent`] in `viewport` (or the last one drawn).
    pub fn fit_to_map(&mut self, viewport: Option<ScreenRect>) {
        let known = viewport.or(self.last_viewport);
        self.fit_pending = known.is_none();
        let vp = known.unwrap_or(ScreenRect::new([0.0, 0.0], [800.0, 600.0]));
        if let Some(b) = self.map_extent() {
            self.view = ViewTransform::fit(&vp, b, 24.0);
        }
        self.follow = false;
    }

    /// Follow mode: centres on the shown robot's latest pose.
    pub fn apply_follow(&mut self) {
        if self.follow
            && let Some(p) = self.robot().and_then(RobotView::pose)
        {
            self.view.center_on([p.x, p.y]);
        }
    }

    /// A map point relative to the shown robot's start pose (axes of the map frame), in metres.
    pub fn from_start(&self, point_in_map: [f64; 2]) -> [f64; 2] {
        let s = self
            .robot()
            .and_then(RobotView::start_pose)
            .unwrap_or_default();
        [point_in_map[0] - s.x, point_in_map[1] - s.y]
    }

    /// The whole session (maps included), as Save writes it.
    pub fn to_session(&self) -> Session {
        Session {
            mission: self.mission.clone(),
            annotations: self.annotations.clone(),
            robots: self.robots.iter().map(RobotView::to_record).collect(),
            base_layers: self
                .base_layers
                .iter()
                .map(LiveLayer::to_map_layer)
                .collect(),
            // What the window's scans searched, for the briefing's coverage page.
            coverage: self
                .robots
                .iter()
                .filter(|r| !r.coverage.is_empty())
                .map(|r| crate::session::RobotCoverage {
                    robot_id: r.id.clone(),
                    coverage: r.coverage.snapshot(),
                })
                .collect(),
            ..Session::default()
        }
    }

    /// The session without map layers and paths: what the autosave writes on every annotation
    /// change (small, so cheap to write each time).
    pub fn to_light_session(&self) -> Session {
        Session {
            mission: self.mission.clone(),
            annotations: self.annotations.clone(),
            robots: self
                .robots
                .iter()
                .map(|r| RobotRecord {
                    id: r.id.clone(),
                    name: r.name.clone(),
                    simulated: r.simulated,
                    layers: Vec::new(),
                    path: Trajectory::new(),
                    position_sigmas_m: Vec::new(),
                    start: r.start_pose(),
                })
                .collect(),
            ..Session::default()
        }
    }

    /// Replaces everything with a loaded session (File → Open). Warnings become notices.
    pub fn open_session(&mut self, loaded: Loaded, path: Option<PathBuf>) {
        let Loaded { session, warnings } = loaded;
        let mut warnings = warnings;
        self.mission = session.mission;
        self.annotations = session.annotations;
        self.robots = session
            .robots
            .iter()
            .map(|r| RobotView::from_record(r, &mut warnings))
            .collect();
        for rc in &session.coverage {
            // Load already dropped what does not decode; a robot of no record keeps none.
            if let (Some(r), Ok((c, _))) = (
                self.robots.iter_mut().find(|r| r.id == rc.robot_id),
                crate::mapping::coverage::Coverage::from_snapshot(&rc.coverage),
            ) {
                r.coverage = c;
            }
        }
        self.base_layers = decode_layers(&session.base_layers, &mut warnings);
        self.robots_generation += 1;
        self.selected_robot = 0;
        self.selection = None;
        self.pending_delete = None;
        self.follow = false;
        self.changes += 1;
        self.saved_changes = self.changes;
        self.session_path = path;
        for w in warnings {
            self.notify(NoticeLevel::Warning, w);
        }
    }

    /// Brings back a session after a crash while a source may already be feeding robots: the
    /// annotations and mission replace ours; stored layers of a robot that is live again are added
    /// beside its live layers (named "… (restored)"), other robots are added as they were.
    pub fn restore_session(&mut self, loaded: Loaded) {
        let Loaded {
            session,
            mut warnings,
        } = loaded;
        self.mission = session.mission;
        self.annotations = session.annotations;
        self.session_path = None;
        for rec in &session.robots {
            let restored = RobotView::from_record(rec, &mut warnings);
            match self.robot_index(&rec.id) {
                Some(k) => {
                    if let Some(live) = self.robots.get_mut(k) {
                        for mut layer in restored.layers {
                            layer.name = format!("{} (restored)", layer.name);
                            live.layers.push(layer);
                        }
                        if live.start.is_none() {
                            live.start = restored.start;
                        }
                    }
                }
                None => self.robots.push(restored),
            }
        }
        self.base_layers
            .extend(decode_layers(&session.base_layers, &mut warnings));
        self.selection = None;
        self.pending_delete = None;
        // Restored work is not saved to a file yet.
        self.changes += 1;
        for w in warnings {
            self.notify(NoticeLevel::Warning, w);
        }
    }
}

fn decode_layers(layers: &[MapLayer], warnings: &mut Vec<String>) -> Vec<LiveLayer> {
    layers
        .iter()
        .enumerate()
        .filter_map(|(k, l)| match l.grid.decode() {
            Ok(grid) => Some(LiveLayer::new(
                l.name.clone(),
                l.source.clone(),
                l.max_belief,
                grid,
            )),
            Err(e) => {
                warnings.push(format!("base layer {k} ({}): {e}", l.name));
                None
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::CellIndex;
    use crate::session::annotations::MarkerKind;

    fn t(s: i64) -> DateTime<Utc> {
        DateTime::from_timestamp(1_760_000_000 + s, 0).unwrap()
    }

    fn with_robot() -> AppState {
        let mut s = AppState::new();
        let r = s.robot_entry("sim1", "Simulated robot");
        r.simulated = true;
        let mut g = BeliefGrid::new(0.25).unwrap();
        g.set(CellIndex::new(0, 0), 250);
        g.set(CellIndex::new(39, 19), -250);
        r.layers.push(LiveLayer::new(
            "onboard",
            LayerSource::Onboard { epoch: 1 },
            250,
            g,
        ));
        r.path.push(0.0, Pose2::new(1.0, 1.0, 0.0));
        r.path.push(1.0, Pose2::new(2.0, 1.5, 0.3));
        s
    }

    #[test]
    fn an_account_of_the_first_poses_dots_them_and_a_foreign_one_nothing() {
        let mut r = RobotView::new("r", "r");
        for k in 0..5 {
            r.path
                .push(f64::from(k), Pose2::new(f64::from(k), 0.0, 0.0));
        }
        assert_eq!(r.unsure_poses(), vec![false; 5], "no account");
        // As of the last redraw, three poses: the last of them beyond 1 m (3σ).
        r.position_sigmas_m = vec![0.1, 0.2, 0.4];
        assert_eq!(r.unsure_poses(), vec![false, false, true, false, false]);
        assert_eq!(
            r.to_record().position_sigmas_m.len(),
            3,
            "saved as far as it goes"
        );
        r.position_sigmas_m = vec![0.5; 5];
        assert_eq!(r.to_record().position_sigmas_m.len(), 5);
        // Longer than the path: another path's account.
        r.position_sigmas_m = vec![0.5; 6];
        assert_eq!(r.unsure_poses(), vec![false; 5]);
    }

    #[test]
    fn victim_tool_drops_numbered_victims_and_selects_them() {
        let mut s = with_robot();
        s.tool = Tool::Victim;
        let a = s.click_map([3.0, 4.0], 0.3, t(0));
        let ClickOutcome::Dropped(v1) = a else {
            panic!("{a:?}")
        };
        assert_eq!(s.selection, Some(v1));
        let m = s.annotations().get(v1).unwrap();
        assert_eq!((m.x, m.y, m.robot_id.as_deref()), (3.0, 4.0, Some("sim1")));
        assert_eq!(m.victim_number(), Some(1));
        // Clicking on it again selects rather than stacking a second victim.
        assert_eq!(
            s.click_map([3.1, 4.0], 0.3, t(1)),
            ClickOutcome::Selected(v1)
        );
        let ClickOutcome::Dropped(v2) = s.click_map([6.0, 4.0], 0.3, t(2)) else {
            panic!()
        };
        assert_eq!(s.annotations().get(v2).unwrap().victim_number(), Some(2));
        assert!(s.is_dirty());
        // Select tool on empty map clears the selection.
        s.tool = Tool::Select;
        assert_eq!(
            s.click_map([-10.0, -10.0], 0.3, t(3)),
            ClickOutcome::Deselected
        );
        assert_eq!(s.selection, None);
        // Feature tool drops the chosen feature.
        s.tool = Tool::Feature;
        s.feature_kind = FeatureKind::Stairs;
        let ClickOutcome::Dropped(f) = s.click_map([0.0, 9.0], 0.3, t(4)) else {
            panic!()
        };
        assert_eq!(
            s.annotations().get(f).unwrap().kind,
            MarkerKind::Feature {
                feature: FeatureKind::Stairs
            }
        );
        assert!(matches!(
            s.click_map([f64::NAN, 0.0], 0.3, t(5)),
            ClickOutcome::Refused(EditError::BadPosition(..))
        ));
    }

    #[test]
    fn delete_needs_confirmation_and_undo_brings_it_back() {
        let mut s = with_robot();
        let v = s.drop_victim_at([1.0, 1.0], t(0)).unwrap();
        s.request_delete(v);
        assert_eq!(s.pending_delete, Some(v));
        s.cancel_delete();
        assert!(s.annotations().get(v).is_some());
        s.request_delete(v);
        assert_eq!(s.confirm_delete(t(1)), Some(v));
        assert!(s.annotations().get(v).is_none());
        assert_eq!(s.selection, None);
        assert!(s.undo());
        assert!(s.annotations().get(v).is_some());
        assert!(s.redo());
        assert!(s.annotations().get(v).is_none());
        assert_eq!(s.confirm_delete(t(2)), None, "nothing pending");
    }

    #[test]
    fn undo_of_a_drop_clears_the_selection() {
        let mut s = with_robot();
        let v = s.drop_victim_at([1.0, 1.0], t(0)).unwrap();
        s.set_note(v, "conscious".into(), t(1)).unwrap();
        s.set_note(v, "conscious, trapped".into(), t(2)).unwrap();
        s.finish_note_edit();
        s.set_note(v, "conscious, trapped leg".into(), t(3))
            .unwrap();
        assert!(s.undo());
        assert_eq!(s.annotations().get(v).unwrap().note, "conscious, trapped");
        assert!(s.undo());
        assert_eq!(s.annotations().get(v).unwrap().note, "");
        assert!(s.undo());
        assert_eq!(s.selection, None);
        assert!(!s.undo());
    }

    #[test]
    fn markers_of_other_robots_are_not_drawn_on_this_map() {
        let mut s = with_robot();
        s.robot_entry("r2", "Second");
        let a = s.drop_victim_at([1.0, 1.0], t(0)).unwrap();
        s.select_robot(1);
        let b = s.drop_victim_at([1.0, 1.0], t(1)).unwrap();
        let shown: Vec<_> = s.visible_markers().map(|m| m.id).collect();
        assert_eq!(shown, vec![b]);
        assert_eq!(s.marker_at([1.0, 1.0], 0.5), Some(b));
        // Centring on a marker of the other robot switches to that robot's map.
        s.center_on_marker(a);
        assert_eq!(s.selected_robot, 0);
        assert_eq!(s.view.center_in_map, [1.0, 1.0]);
        assert_eq!(s.selection, Some(a));
    }

    #[test]
    fn fit_and_follow_and_from_start() {
        let mut s = with_robot();
        let vp = ScreenRect::new([0.0, 0.0], [800.0, 600.0]);
        s.fit_to_map(Some(vp));
        let vis = s.view.visible_map_box(&vp);
        // Known cells span x 0..10 m, y 0..5 m.
        assert!(vis.min[0] <= 0.0 && vis.max[0] >= 10.0 && vis.min[1] <= 0.0 && vis.max[1] >= 5.0);
        // Asked before any frame: done again once the viewport is known.
        let mut early = with_robot();
        early.fit_to_map(None);
        assert!(early.fit_pending);
        early.fit_to_map(Some(vp));
        assert!(!early.fit_pending);
        assert_eq!(early.view, s.view);
        s.follow = true;
        s.apply_follow();
        assert_eq!(s.view.center_in_map, [2.0, 1.5]);
        assert_eq!(s.from_start([4.0, 0.0]), [3.0, -1.0]);
    }

    fn frame(stamp: f64, shade: u8) -> std::sync::Arc<crate::mapping::camera::CameraFrame> {
        let img = image::RgbImage::from_pixel(32, 24, image::Rgb([shade, 40, 200]));
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
            .encode_image(&img)
            .unwrap();
        std::sync::Arc::new(
            crate::mapping::camera::CameraFrame::decode_from(
                "rescue/sim1/camera",
                1,
                stamp,
                std::time::Instant::now(),
                "jpeg",
                std::sync::Arc::from(jpeg),
            )
            .unwrap(),
        )
    }

    #[test]
    fn a_drop_keeps_the_robots_evidence_in_the_same_undo_step() {
        let mut s = with_robot();
        // A robot of a saved session (no present): no evidence.
        let v0 = s.drop_victim_at([1.0, 1.0], t(0)).unwrap();
        assert_eq!(s.annotations().get(v0).unwrap().evidence, None);
        let r = &mut s.robots[0];
        r.timeline = Some(Timeline {
            time_s: 1.2,
            offset_s: Some(1.2),
            recording: Some("/rec/a.mcap".into()),
            replay: false,
        });
        r.camera = Some(frame(1.1, 200));
        let v = s.drop_victim_at([3.0, 1.0], t(1)).unwrap();
        let e = s.annotations().get(v).unwrap().evidence.clone().unwrap();
        assert_eq!(e.time, Some(1.2));
        assert_eq!(e.pose, Some(Pose2::new(2.0, 1.5, 0.3)));
        assert_eq!(e.recording.as_deref(), Some("/rec/a.mcap"));
        let p = e.picture.clone().unwrap();
        assert_eq!(p.jpeg, s.robots[0].camera.as_ref().unwrap().data.to_vec());
        // Another frame replaces the picture (its own undo step), the moment stays.
        s.robots[0].camera = Some(frame(5.0, 20));
        s.use_current_frame(v, t(2)).unwrap();
        let e2 = s.annotations().get(v).unwrap().evidence.clone().unwrap();
        assert_eq!(
            (e2.time, e2.picture.as_ref().map(|p| p.time)),
            (Some(1.2), Some(5.0))
        );
        assert!(s.undo());
        assert_eq!(s.annotations().get(v).unwrap().evidence, Some(e));
        assert!(s.undo());
        assert!(
            s.annotations().get(v).is_none(),
            "the drop and its evidence went together"
        );
        // Features get evidence too.
        s.tool = Tool::Feature;
        let ClickOutcome::Dropped(f) = s.click_map([6.0, 6.0], 0.3, t(3)) else {
            panic!()
        };
        assert!(s.annotations().get(f).unwrap().evidence.is_some());
    }

    #[test]
    fn a_replayed_recording_shows_the_recorded_robots_markers() {
        let mut s = with_robot();
        let v = s.drop_victim_at([1.0, 1.0], t(0)).unwrap();
        s.robot_entry("mcap:run.mcap", "run.mcap (sim1)");
        s.select_robot(1);
        assert!(s.visible_markers().all(|m| m.id != v));
        s.robots[1].frame_of = Some("sim1".into());
        assert!(s.visible_markers().any(|m| m.id == v));
    }

    #[test]
    fn session_round_trip_keeps_everything() {
        let mut s = with_robot();
        s.mission.name = "Yellow arena".into();
        let v = s.drop_victim_at([1.0, 2.0], t(0)).unwrap();
        s.set_note(v, "two lines\nof note".into(), t(1)).unwrap();
        let json = s.to_session().to_json();
        let loaded =
            Session::from_json_bytes(json.as_bytes(), std::path::Path::new("x.json")).unwrap();
        let mut o = AppState::new();
        o.open_session(loaded, Some("x.json".into()));
        assert!(!o.is_dirty());
        assert_eq!(o.mission.name, "Yellow arena");
        assert_eq!(o.annotations().markers(), s.annotations().markers());
        assert_eq!(o.robots.len(), 1);
        let (a, b) = (&o.robots[0].layers[0].grid, &s.robots[0].layers[0].grid);
        assert_eq!(a.first_difference(b), None);
        assert_eq!(o.robots[0].path, s.robots[0].path);
        // Numbers continue after a reload.
        let w = o.drop_victim_at([0.0, 0.0], t(2)).unwrap();
        assert_eq!(o.annotations().get(w).unwrap().victim_number(), Some(2));
        // The light session carries the annotations but no maps.
        let light = s.to_light_session();
        assert_eq!(light.annotations.markers().len(), 1);
        assert!(light.robots[0].layers.is_empty() && light.robots[0].path.is_empty());
    }

    #[test]
    fn session_json_follows_the_formats_doc() {
        // Read a saved session the way docs/FORMATS.md tells other tools to.
        use base64::Engine;
        let mut s = with_robot();
        let v = s.drop_victim_at([1.5, -2.0], t(0)).unwrap();
        s.set_note(v, "under the stairs".into(), t(1)).unwrap();
        let json: serde_json::Value = serde_json::from_str(&s.to_session().to_json()).unwrap();
        assert_eq!(json["format"], "rescue-station-session");
        let m = &json["annotations"]["markers"][0];
        assert_eq!(
            (m["kind"]["type"].as_str(), m["kind"]["number"].as_u64()),
            (Some("victim"), Some(1))
        );
        assert_eq!((m["x"].as_f64(), m["y"].as_f64()), (Some(1.5), Some(-2.0)));
        assert_eq!(m["note"], "under the stairs");
        assert_eq!(m["robot_id"], "sim1");
        let robot = &json["robots"][0];
        assert_eq!(robot["path"]["poses"][1]["pose"]["x"].as_f64(), Some(2.0));
        let grid = &robot["layers"][0]["grid"];
        assert_eq!(grid["resolution"].as_f64(), Some(0.25));
        // Cell (39, 19) = -250 lives in tile (0, 0) at offset 19·64 + 39.
        let tile = grid["tiles"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["tx"] == 0 && t["ty"] == 0)
            .unwrap();
        let raw = base64::engine::general_purpose::STANDARD
            .decode(tile["rle"].as_str().unwrap())
            .unwrap();
        let mut cells = Vec::new();
        for run in raw.chunks_exact(4) {
            let count = u16::from_le_bytes([run[0], run[1]]);
            let belief = i16::from_le_bytes([run[2], run[3]]);
            cells.extend(std::iter::repeat_n(belief, usize::from(count)));
        }
        assert_eq!(cells.len(), 4096);
        assert_eq!(cells[19 * 64 + 39], -250);
        assert_eq!(cells[0], 250);
    }

    #[test]
    fn restore_adds_layers_beside_live_ones() {
        let mut s = with_robot();
        let v = s.drop_victim_at([1.0, 2.0], t(0)).unwrap();
        let saved = s.to_session();
        let mut live = with_robot();
        live.restore_session(Loaded {
            session: saved,
            warnings: vec![],
        });
        assert!(live.annotations().get(v).is_some());
        let names: Vec<_> = live.robots[0]
            .layers
            .iter()
            .map(|l| l.name.as_str())
            .collect();
        assert_eq!(names, ["onboard", "onboard (restored)"]);
        assert!(live.is_dirty());
    }

    #[test]
    fn layer_sync_copies_changes_and_handles_restarts() {
        let mut src = BeliefGrid::new(0.25).unwrap();
        src.set(CellIndex::new(1, 1), 10);
        let mut l = LiveLayer::new(
            "fallback",
            LayerSource::Fallback,
            250,
            BeliefGrid::new(0.25).unwrap(),
        );
        l.sync_from(&src);
        assert_eq!(l.grid.first_difference(&src), None);
        assert_eq!(l.generation, 0);
        src.set(CellIndex::new(500, 1), -10);
        l.sync_from(&src);
        assert_eq!(l.grid.first_difference(&src), None);
        // Restarted source: a fresh grid with a lower version replaces ours.
        let mut fresh = BeliefGrid::new(0.25).unwrap();
        fresh.set(CellIndex::new(2, 2), 5);
        l.sync_from(&fresh);
        assert_eq!(l.grid.first_difference(&fresh), None);
        assert_eq!(l.generation, 1);
    }
}

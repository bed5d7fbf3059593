//! The export model: one plain description of what every export draws (PDF briefing, annotated PNG,
//! RoboCup GeoTIFF, victims CSV, nav2 map), built from a [`Session`] or from a headless mapping run, so
//! the outputs can never disagree with each other.
//!
//! Positions are kept in the map frame; [`ExportModel::from_reference`] gives the "metres from the
//! entry point" the rescue team reads: the offset along the map axes (x right, y up on the printed
//! map) from the reference point, which is the first robot's start pose when known.

use chrono::{DateTime, Utc};

use crate::mapping::coverage::{Coverage, SearchedArea, searched_area};
use crate::mapping::geometry::Pose2;
use crate::mapping::grid::{BeliefGrid, CellIndex, TILE_SHIFT, TILE_SIZE};
use crate::mapping::routes::{NoRoute, Route, RouteConfig, plan_routes};
use crate::mapping::trajectory::Trajectory;
use crate::session::annotations::{FeatureKind, MarkerId, MarkerKind, Picture, VictimStatus};
use crate::session::{MapLayer, Mission, Session};

use super::ExportError;

/// Belief bound used when no layer says otherwise (the mapper's default).
pub const DEFAULT_MAX_BELIEF: i16 = 250;
/// Resolution of an export with no map layer at all.
pub const DEFAULT_RESOLUTION: f64 = 0.25;

/// One robot as the exports show it.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotTrack {
    /// Link id.
    pub id: String,
    /// Display name (falls back to the id).
    pub name: String,
    /// Path in the map frame, oldest first.
    pub path: Vec<Pose2>,
    /// Start (entry) pose, if known.
    pub start: Option<Pose2>,
    /// First and last path timestamp (seconds: log time or the robot's clock).
    pub time_range_s: Option<(f64, f64)>,
    /// How far each pose of `path` may be off (one standard deviation of its position, metres,
    /// relative to the start) as the pose graph of a `graph` run believes it, from the first
    /// pose; it may cover only the first poses (a live run saved between two redraws of its
    /// graph: the poses mapped since have none yet). Empty when no such account was kept (the
    /// robot's own map, other modes), and never longer than `path`.
    pub position_sigmas_m: Vec<f64>,
}

/// A path stretch whose position is less sure than this (3σ, metres) is drawn apart: a rescue
/// team should not trust it to the room.
pub const UNSURE_POSITION_M: f64 = 1.0;

/// How sure the map's positions are, from the pose graph's account (see
/// [`RobotTrack::position_sigmas_m`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PositionCertainty {
    /// Median over the path of the position's 3σ, metres.
    pub typical_m: f64,
    /// Largest 3σ on the path, metres.
    pub worst_m: f64,
    /// Share of the path's poses beyond [`UNSURE_POSITION_M`].
    pub unsure_share: f64,
}

impl PositionCertainty {
    /// Of the position σ (m, one per pose) of one or more paths; `None` when there is none.
    pub fn of(sigmas: &[f64]) -> Option<Self> {
        let mut three_sigma: Vec<f64> = sigmas
            .iter()
            .map(|s| 3.0 * s)
            .filter(|s| s.is_finite())
            .collect();
        three_sigma.sort_by(f64::total_cmp);
        let n = three_sigma.len();
        Some(Self {
            typical_m: *three_sigma.get(n / 2)?,
            worst_m: *three_sigma.last()?,
            unsure_share: three_sigma
                .iter()
                .filter(|&&s| s > UNSURE_POSITION_M)
                .count() as f64
                / n as f64,
        })
    }
}

impl RobotTrack {
    /// For each pose of the path, whether its 3σ is beyond [`UNSURE_POSITION_M`] (all false when
    /// the track has no account).
    pub fn unsure_poses(&self) -> Vec<bool> {
        unsure_poses(&self.position_sigmas_m, self.path.len())
    }
}

/// For each of a path's `poses`, whether its 3σ (from `sigmas`, one per pose from the first) is
/// beyond [`UNSURE_POSITION_M`]. Poses past the end of `sigmas` have no account and count as not
/// unsure; a `sigmas` longer than the path belongs to another one: all false.
pub fn unsure_poses(sigmas: &[f64], poses: usize) -> Vec<bool> {
    if sigmas.len() > poses {
        return vec![false; poses];
    }
    let mut flags: Vec<bool> = sigmas.iter().map(|s| 3.0 * s > UNSURE_POSITION_M).collect();
    flags.resize(poses, false);
    flags
}

/// `sigmas` if it can be an account of a path of `poses` poses (not longer), else none.
fn account_of(sigmas: &[f64], poses: usize) -> Vec<f64> {
    if sigmas.len() <= poses {
        sigmas.to_vec()
    } else {
        Vec::new()
    }
}

/// A victim marker as exported.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VictimEntry {
    /// Victim number (as on the map).
    pub number: u32,
    /// Map-frame x (m).
    pub x: f64,
    /// Map-frame y (m).
    pub y: f64,
    /// When the operator marked it.
    pub found: DateTime<Utc>,
    /// The operator's note, may be multi-line.
    pub note: String,
    /// Robot the operator was watching.
    pub robot_id: Option<String>,
    /// When it was seen on the robot's clock (the marker's evidence), seconds.
    pub seen: Option<f64>,
    /// How far into its recording that was, seconds.
    pub seen_offset_s: Option<f64>,
    /// The camera picture it was marked on.
    pub picture: Option<Picture>,
    /// Condition; `None` = not set.
    pub status: Option<VictimStatus>,
    /// Persons the marker stands for.
    pub persons: u32,
    /// The map layer it was placed on, if recorded.
    pub layer: Option<String>,
    /// The marker in the session (for the review before handover).
    pub marker: Option<MarkerId>,
}

impl VictimEntry {
    /// When it was seen, `HH:MM:SS`: the robot's clock in UTC when that is a Unix time, else the
    /// time into the recording; when neither is known, when the operator marked it (UTC).
    pub fn seen_clock(&self) -> String {
        match (self.seen, self.seen_offset_s) {
            (Some(t), _) if t > 1e9 && t < 1e11 => {
                DateTime::<Utc>::from_timestamp_millis((t * 1e3) as i64)
                    .unwrap_or(self.found)
                    .format("%H:%M:%S")
                    .to_string()
            }
            (_, Some(o)) if o.is_finite() => format_hms(o),
            _ => self.found.format("%H:%M:%S").to_string(),
        }
    }
}

/// `HH:MM:SS` of a duration in seconds (negative and non-finite ones count as 0).
pub fn format_hms(seconds: f64) -> String {
    let s = if seconds.is_finite() {
        seconds.max(0.0).round() as u64
    } else {
        0
    };
    format!("{:02}:{:02}:{:02}", s / 3600, (s / 60) % 60, s % 60)
}

/// Where routes start: an entry/exit marker, or the reference robot's start.
#[derive(Clone, Debug, PartialEq)]
pub struct RouteEntry {
    /// How the briefing names it: `E` (the start) or the marker's label (`F3`).
    pub label: String,
    /// Map-frame position.
    pub point_in_map: [f64; 2],
}

/// The route to one victim.
#[derive(Clone, Debug, PartialEq)]
pub struct VictimRoute {
    /// Victim number.
    pub number: u32,
    /// The route, or why there is none.
    pub outcome: Result<Route, NoRoute>,
}

impl VictimRoute {
    /// "Victim 3: 14.2 m from the entry" / "Victim 3: no route through searched space".
    pub fn describe(&self, entries: &[RouteEntry]) -> String {
        match &self.outcome {
            Ok(r) => {
                let from = match entries.get(r.entry) {
                    Some(e) if entries.len() > 1 || e.label != "E" => {
                        format!("from entry {}", e.label)
                    }
                    _ => "from the entry".to_string(),
                };
                let standoff = if r.standoff_m > 0.05 {
                    format!(" (route ends {:.1} m from the victim)", r.standoff_m)
                } else {
                    String::new()
                };
                format!(
                    "Victim {}: {:.1} m {from}{standoff}",
                    self.number, r.length_m
                )
            }
            Err(why) => format!("Victim {}: {}", self.number, why.describe()),
        }
    }
}

/// A feature marker as exported, with the label printed next to it on the map (`F1`, `F2`, ...).
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureEntry {
    /// Map label, `F` + position in creation order.
    pub label: String,
    /// What it marks.
    pub kind: FeatureKind,
    /// Map-frame x (m).
    pub x: f64,
    /// Map-frame y (m).
    pub y: f64,
    /// When the operator marked it.
    pub found: DateTime<Utc>,
    /// The operator's note.
    pub note: String,
    /// Robot the operator was watching.
    pub robot_id: Option<String>,
}

/// What positions are measured from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reference {
    /// The first robot's start pose: the entry point the rescue team walks in from.
    Entry(Pose2),
    /// No start pose is known: the map frame's origin.
    MapOrigin,
}

impl Reference {
    /// The reference point in the map frame.
    pub fn point_in_map(self) -> (f64, f64) {
        match self {
            Reference::Entry(p) => (p.x, p.y),
            Reference::MapOrigin => (0.0, 0.0),
        }
    }

    /// "entry point E" or "map origin", for captions.
    pub fn describe(self) -> &'static str {
        match self {
            Reference::Entry(_) => "entry point E",
            Reference::MapOrigin => "map origin (entry unknown)",
        }
    }
}

/// Which layer of each robot an export draws.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum LayerChoice {
    /// Every robot's newest layer (what the station shows by default).
    #[default]
    Newest,
    /// Exactly these `(robot id, layer index)` pairs, as the map view shows them; robots not listed
    /// contribute no map (their paths and markers are still drawn).
    Shown(Vec<(String, usize)>),
}

/// Everything an export draws. Build it with [`ExportModel::from_session`] or
/// [`ExportModel::from_map_run`], or fill it in directly.
#[derive(Clone, Debug)]
pub struct ExportModel {
    /// Mission metadata for title blocks and RoboCup file names.
    pub mission: Mission,
    /// The map: prior layers with the live map(s) over them.
    pub grid: BeliefGrid,
    /// Belief bound of `grid` (full intensity).
    pub max_belief: i16,
    /// Names of the layers composited into `grid`, bottom first.
    pub layer_names: Vec<String>,
    /// Robots, their paths and start poses.
    pub robots: Vec<RobotTrack>,
    /// Victims, by number.
    pub victims: Vec<VictimEntry>,
    /// Features, in creation order.
    pub features: Vec<FeatureEntry>,
    /// Direction of north in the map frame (radians, CCW from +x), when a compass reference is known.
    pub north_in_map: Option<f64>,
    /// When the export was made (title blocks, CSV header); passed in so outputs are reproducible.
    pub exported: DateTime<Utc>,
    /// Where routes start (entry/exit markers, else the reference start).
    pub route_entries: Vec<RouteEntry>,
    /// One route per victim, in the order of `victims` (empty when there are no victims).
    pub routes: Vec<VictimRoute>,
    /// The settings the routes were planned with.
    pub route_config: RouteConfig,
    /// Why routes could not be planned at all, if so.
    pub route_note: Option<String>,
    /// Last-observed times of the map's squares, when scans were recorded.
    pub coverage: Option<Coverage>,
    /// Cells observed and the share of the bounding area.
    pub searched: SearchedArea,
    /// Time range of the data shown (path and scan timestamps, seconds: log time or robot clock).
    pub data_time_s: Option<(f64, f64)>,
    /// The layer drawn for each robot: `(robot id, layer name)`.
    pub shown_layers: Vec<(String, String)>,
}

impl ExportModel {
    /// The model of a session: the chosen layers composited over the session's base (prior) layers,
    /// every robot's path, and all markers.
    pub fn from_session(
        session: &Session,
        choice: &LayerChoice,
        exported: DateTime<Utc>,
    ) -> Result<Self, ExportError> {
        let mut layers: Vec<(String, &MapLayer)> = session
            .base_layers
            .iter()
            .map(|l| (format!("{} (prior)", l.name), l))
            .collect();
        let mut shown_layers = Vec::new();
        for robot in &session.robots {
            let chosen: Vec<&MapLayer> = match choice {
                LayerChoice::Newest => robot.layers.last().into_iter().collect(),
                LayerChoice::Shown(list) => list
                    .iter()
                    .filter(|(id, _)| *id == robot.id)
                    .filter_map(|(_, k)| robot.layers.get(*k))
                    .collect(),
            };
            for l in chosen {
                layers.push((format!("{} ({})", l.name, robot.id), l));
                shown_layers.push((robot.id.clone(), l.name.clone()));
            }
        }
        let top = layers.iter().rev().map(|(_, l)| l).next();
        let resolution = top.map_or(DEFAULT_RESOLUTION, |l| l.grid.resolution);
        let max_belief = top.map_or(DEFAULT_MAX_BELIEF, |l| l.max_belief.max(1));
        let mut grid = BeliefGrid::new(resolution).map_err(|e| ExportError::Layer {
            layer: "composite".into(),
            what: e.to_string(),
        })?;
        let mut layer_names = Vec::new();
        for (name, layer) in layers {
            let src = layer.grid.decode().map_err(|e| ExportError::Layer {
                layer: name.clone(),
                what: e.to_string(),
            })?;
            composite_over(&mut grid, max_belief, &src, layer.max_belief.max(1));
            layer_names.push(name);
        }
        let robots = session
            .robots
            .iter()
            .map(|r| RobotTrack {
                id: r.id.clone(),
                name: if r.name.trim().is_empty() {
                    r.id.clone()
                } else {
                    r.name.clone()
                },
                path: r.path.poses().iter().map(|p| p.pose).collect(),
                start: r.start.or_else(|| r.path.start()),
                time_range_s: path_times(&r.path),
                // An account longer than the path is another path's: none.
                position_sigmas_m: account_of(&r.position_sigmas_m, r.path.len()),
            })
            .collect();
        let victims = session
            .annotations
            .victims()
            .into_iter()
            .filter_map(|m| match m.kind {
                MarkerKind::Victim { number } => Some(VictimEntry {
                    number,
                    x: m.x,
                    y: m.y,
                    found: m.created,
                    note: m.note.clone(),
                    robot_id: m.robot_id.clone(),
                    seen: m.evidence.as_ref().and_then(|e| e.time),
                    seen_offset_s: m.evidence.as_ref().and_then(|e| e.offset_s),
                    picture: m.evidence.as_ref().and_then(|e| e.picture.clone()),
                    status: m.status,
                    persons: m.person_count(),
                    layer: m.layer.clone(),
                    marker: Some(m.id),
                }),
                MarkerKind::Feature { .. } => None,
            })
            .collect();
        let features = session
            .annotations
            .features()
            .into_iter()
            .enumerate()
            .filter_map(|(k, m)| match &m.kind {
                MarkerKind::Feature { feature } => Some(FeatureEntry {
                    label: format!("F{}", k + 1),
                    kind: feature.clone(),
                    x: m.x,
                    y: m.y,
                    found: m.created,
                    note: m.note.clone(),
                    robot_id: m.robot_id.clone(),
                }),
                MarkerKind::Victim { .. } => None,
            })
            .collect();
        let mut coverage: Option<Coverage> = None;
        for rc in &session.coverage {
            if let Ok((c, _)) = Coverage::from_snapshot(&rc.coverage) {
                match &mut coverage {
                    Some(all) => all.merge(&c),
                    None => coverage = Some(c),
                }
            }
        }
        let searched = searched_area(&grid);
        let mut model = Self {
            mission: session.mission.clone(),
            grid,
            max_belief,
            layer_names,
            robots,
            victims,
            features,
            north_in_map: session
                .mission
                .north_deg
                .filter(|d| d.is_finite())
                .map(f64::to_radians),
            exported,
            route_entries: Vec::new(),
            routes: Vec::new(),
            route_config: RouteConfig::default(),
            route_note: None,
            coverage,
            searched,
            data_time_s: None,
            shown_layers,
        };
        model.data_time_s = model.data_time_range();
        model.plan_routes(RouteConfig::default());
        Ok(model)
    }

    /// Plans (again) the route to every victim with `config`: from every entry/exit marker, or
    /// from the reference start when the operator set none. A failure to plan at all (settings,
    /// a map too large) is kept in [`ExportModel::route_note`], never lost silently.
    pub fn plan_routes(&mut self, config: RouteConfig) {
        self.route_config = config;
        let markers: Vec<RouteEntry> = self
            .features
            .iter()
            .filter(|f| f.kind == FeatureKind::Entry)
            .map(|f| RouteEntry {
                label: f.label.clone(),
                point_in_map: [f.x, f.y],
            })
            .collect();
        self.route_entries = if markers.is_empty() {
            match self.reference() {
                Reference::Entry(p) => vec![RouteEntry {
                    label: "E".into(),
                    point_in_map: [p.x, p.y],
                }],
                Reference::MapOrigin => Vec::new(),
            }
        } else {
            markers
        };
        self.route_note = None;
        if self.victims.is_empty() {
            self.routes.clear();
            return;
        }
        let entries: Vec<[f64; 2]> = self.route_entries.iter().map(|e| e.point_in_map).collect();
        let targets: Vec<[f64; 2]> = self.victims.iter().map(|v| [v.x, v.y]).collect();
        match plan_routes(&self.grid, &entries, &targets, &config) {
            Ok(plan) => {
                self.routes = self
                    .victims
                    .iter()
                    .zip(plan.routes)
                    .map(|(v, outcome)| VictimRoute {
                        number: v.number,
                        outcome,
                    })
                    .collect();
            }
            Err(e) => {
                tracing::warn!("routes not planned: {e}");
                self.route_note = Some(format!("Routes were not planned: {e}"));
                self.routes.clear();
            }
        }
    }

    /// The route to a victim, by number.
    pub fn route_of(&self, number: u32) -> Option<&VictimRoute> {
        self.routes.iter().find(|r| r.number == number)
    }

    /// First and last timestamp of the data shown: robot paths and coverage.
    pub fn data_time_range(&self) -> Option<(f64, f64)> {
        let mut range: Option<(f64, f64)> = None;
        let mut add = |t: f64| {
            if t.is_finite() {
                range = Some(match range {
                    None => (t, t),
                    Some((a, b)) => (a.min(t), b.max(t)),
                });
            }
        };
        for (a, b) in self.robots.iter().filter_map(|r| r.time_range_s) {
            add(a);
            add(b);
        }
        if let Some((a, b)) = self.coverage.as_ref().and_then(Coverage::time_range) {
            add(a);
            add(b);
        }
        range
    }

    /// The pose graph's account of the map run's path (see [`RobotTrack::position_sigmas_m`]),
    /// one σ per path pose; ignored when longer than the path.
    pub fn with_position_sigmas(mut self, sigmas: Vec<f64>) -> Self {
        if let Some(r) = self.robots.first_mut() {
            r.position_sigmas_m = account_of(&sigmas, r.path.len());
        }
        self
    }

    /// Of the poses of the paths that have an account, the share it covers (1 when it covers
    /// them all); `None` without one.
    pub fn position_account_coverage(&self) -> Option<f64> {
        let (covered, total) = self
            .robots
            .iter()
            .filter(|r| !r.position_sigmas_m.is_empty())
            .fold((0, 0), |(c, t), r| {
                (c + r.position_sigmas_m.len(), t + r.path.len())
            });
        (total > 0).then(|| covered as f64 / total as f64)
    }

    /// How sure the positions are over every path with an account; `None` without one.
    pub fn position_certainty(&self) -> Option<PositionCertainty> {
        let sigmas: Vec<f64> = self
            .robots
            .iter()
            .filter(|r| r.position_sigmas_m.len() <= r.path.len())
            .flat_map(|r| r.position_sigmas_m.iter().copied())
            .collect();
        PositionCertainty::of(&sigmas)
    }

    /// The 3σ of the position of the map at `(x, y)` (map frame): that of the path pose nearest
    /// it, among the paths with an account. `None` without one.
    pub fn position_uncertainty_at(&self, x: f64, y: f64) -> Option<f64> {
        self.robots
            .iter()
            .filter(|r| r.position_sigmas_m.len() <= r.path.len())
            .flat_map(|r| r.path.iter().zip(&r.position_sigmas_m))
            .map(|(p, s)| ((p.x - x).hypot(p.y - y), 3.0 * s))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, s)| s)
    }

    /// The model of a headless mapping run (`rescue-station map LOG`): one robot, its path, no
    /// markers. `name` names the robot and the layer (e.g. the log file name).
    pub fn from_map_run(
        grid: BeliefGrid,
        max_belief: i16,
        path: &Trajectory,
        name: &str,
        exported: DateTime<Utc>,
    ) -> Self {
        let mission = Mission {
            name: format!("Map of {name}"),
            started: None,
            ..Mission::default()
        };
        let mut model = Self {
            mission,
            grid,
            max_belief: max_belief.max(1),
            layer_names: vec![format!("fallback mapper ({name})")],
            robots: vec![RobotTrack {
                id: name.to_string(),
                name: name.to_string(),
                path: path.poses().iter().map(|p| p.pose).collect(),
                start: path.start(),
                time_range_s: path_times(path),
                position_sigmas_m: Vec::new(),
            }],
            victims: Vec::new(),
            features: Vec::new(),
            north_in_map: None,
            exported,
            route_entries: Vec::new(),
            routes: Vec::new(),
            route_config: RouteConfig::default(),
            route_note: None,
            coverage: None,
            searched: SearchedArea::default(),
            data_time_s: None,
            shown_layers: vec![(name.to_string(), format!("fallback mapper ({name})"))],
        };
        model.searched = searched_area(&model.grid);
        model.data_time_s = model.data_time_range();
        model.plan_routes(RouteConfig::default());
        model
    }

    /// Adds the coverage of the run's scans (data time range and the coverage page follow).
    pub fn with_coverage(mut self, coverage: Option<Coverage>) -> Self {
        self.coverage = coverage.filter(|c| !c.is_empty());
        self.data_time_s = self.data_time_range();
        self
    }

    /// What positions are measured from: the first robot (in session order) with a known start.
    pub fn reference(&self) -> Reference {
        self.robots
            .iter()
            .find_map(|r| r.start)
            .map_or(Reference::MapOrigin, Reference::Entry)
    }

    /// Offset `(Δx, Δy)` in metres of a map point from the reference point, along the map axes.
    pub fn from_reference(&self, x_in_map: f64, y_in_map: f64) -> (f64, f64) {
        let (rx, ry) = self.reference().point_in_map();
        (x_in_map - rx, y_in_map - ry)
    }

    /// The mission name, or a placeholder that says it is missing.
    pub fn title(&self) -> String {
        let t = self.mission.name.trim();
        if t.is_empty() {
            "Unnamed mission".into()
        } else {
            t.to_string()
        }
    }

    /// Every point an export must show: path poses, starts and markers (map frame).
    pub fn points_of_interest(&self) -> Vec<(f64, f64)> {
        let mut pts = Vec::new();
        for r in &self.robots {
            pts.extend(r.path.iter().map(|p| (p.x, p.y)));
            pts.extend(r.start.iter().map(|p| (p.x, p.y)));
        }
        pts.extend(self.victims.iter().map(|v| (v.x, v.y)));
        pts.extend(self.features.iter().map(|f| (f.x, f.y)));
        pts.retain(|(x, y)| x.is_finite() && y.is_finite());
        pts
    }

    /// Map-frame bounding box `(x_min, y_min, x_max, y_max)` of the known cells and every point of
    /// interest; `None` when there is nothing at all.
    pub fn extent_in_map(&self) -> Option<(f64, f64, f64, f64)> {
        let mut b: Option<(f64, f64, f64, f64)> = None;
        let mut add = |x: f64, y: f64| {
            b = Some(match b {
                None => (x, y, x, y),
                Some((x0, y0, x1, y1)) => (x0.min(x), y0.min(y), x1.max(x), y1.max(y)),
            });
        };
        if let Some((lo, hi)) = self.grid.known_bounds() {
            let (x0, y0) = self.grid.cell_min_corner_in_map(lo);
            let (x1, y1) = self
                .grid
                .cell_min_corner_in_map(CellIndex::new(hi.i + 1, hi.j + 1));
            add(x0, y0);
            add(x1, y1);
        }
        for (x, y) in self.points_of_interest() {
            add(x, y);
        }
        b
    }
}

/// First and last timestamp of a path.
fn path_times(path: &Trajectory) -> Option<(f64, f64)> {
    let first = path.poses().first()?.timestamp;
    let last = path.poses().last()?.timestamp;
    (first.is_finite() && last.is_finite()).then_some((first.min(last), first.max(last)))
}

/// A nav2 map (YAML + image) as a prior layer to show under the live map, e.g. a floor plan:
/// occupied = `max_belief`, free = −`max_belief`, unknown left out.
pub fn prior_layer_from_nav2(
    yaml: &std::path::Path,
    max_belief: i16,
) -> Result<MapLayer, ExportError> {
    let map = super::nav2::read_map_yaml(yaml)?;
    let grid = map
        .to_grid(max_belief.max(1))
        .ok_or_else(|| ExportError::Layer {
            layer: yaml.display().to_string(),
            what: format!("resolution {} is not usable", map.resolution),
        })?;
    let name = yaml.file_stem().map_or_else(
        || "prior map".to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    Ok(MapLayer {
        name,
        source: crate::session::LayerSource::Prior,
        max_belief: max_belief.max(1),
        grid: crate::session::EncodedGrid::encode(&grid),
    })
}

/// Writes every non-zero cell of `src` (bound `src_max`) into `dst` (bound `dst_max`), rescaling
/// beliefs to `dst`'s bound; where resolutions differ each `dst` cell samples `src` at its centre.
/// Later layers win: this is how the live map covers a prior floor plan.
pub fn composite_over(dst: &mut BeliefGrid, dst_max: i16, src: &BeliefGrid, src_max: i16) {
    let scale = |v: i16| -> i16 {
        let s = i32::from(v) * i32::from(dst_max.max(1)) / i32::from(src_max.max(1));
        s.clamp(-i32::from(i16::MAX), i32::from(i16::MAX)) as i16
    };
    let version = dst.begin_change();
    if src.resolution() == dst.resolution() {
        for tile in src.tiles() {
            let base = tile.index().min_cell();
            for (off, &v) in tile.cells().iter().enumerate() {
                if v != 0 {
                    let c = CellIndex::new(
                        base.i + (off as i32 & (TILE_SIZE - 1)),
                        base.j + (off as i32 >> TILE_SHIFT),
                    );
                    dst.set_in_batch(c, scale(v), version);
                }
            }
        }
        return;
    }
    let Some((lo, hi)) = src.known_bounds() else {
        return;
    };
    let (x0, y0) = src.cell_min_corner_in_map(lo);
    let (x1, y1) = src.cell_min_corner_in_map(CellIndex::new(hi.i + 1, hi.j + 1));
    let (Some(dlo), Some(dhi)) = (dst.cell_from_world(x0, y0), dst.cell_from_world(x1, y1)) else {
        return;
    };
    for j in dlo.j..=dhi.j {
        for i in dlo.i..=dhi.i {
            let c = CellIndex::new(i, j);
            let (cx, cy) = dst.world_from_cell(c);
            if let Some(sc) = src.cell_from_world(cx, cy) {
                let v = src.get(sc);
                if v != 0 {
                    dst.set_in_batch(c, scale(v), version);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::annotations::Edit;
    use crate::session::{EncodedGrid, LayerSource, RobotRecord};

    fn layer(name: &str, g: &BeliefGrid, max: i16) -> MapLayer {
        MapLayer {
            name: name.into(),
            source: LayerSource::Prior,
            max_belief: max,
            grid: EncodedGrid::encode(g),
        }
    }

    #[test]
    fn live_map_covers_the_prior_and_resolutions_are_reconciled() {
        let mut prior = BeliefGrid::new(0.5).unwrap();
        prior.set(CellIndex::new(0, 0), 100); // covers [0, 0.5)² → live cells (0..2, 0..2)
        prior.set(CellIndex::new(4, 0), -100);
        let mut live = BeliefGrid::new(0.25).unwrap();
        live.set(CellIndex::new(1, 1), -250);
        let mut s = Session::default();
        s.base_layers.push(layer("plan", &prior, 100));
        s.robots.push(RobotRecord {
            id: "r1".into(),
            layers: vec![
                layer("old", &BeliefGrid::new(0.25).unwrap(), 250),
                layer("onboard", &live, 250),
            ],
            start: Some(Pose2::new(1.0, 2.0, 0.0)),
            ..RobotRecord::default()
        });
        let now = DateTime::from_timestamp(1_760_000_000, 0).unwrap();
        let v = s
            .annotations
            .apply(
                Edit::AddVictim {
                    x: 4.0,
                    y: 6.0,
                    robot_id: None,
                },
                now,
            )
            .unwrap();
        s.annotations
            .apply(
                Edit::SetNote {
                    id: v,
                    note: "n".into(),
                },
                now,
            )
            .unwrap();
        s.annotations
            .apply(
                Edit::AddFeature {
                    feature: FeatureKind::Hazard,
                    x: 0.0,
                    y: 0.0,
                    robot_id: None,
                },
                now,
            )
            .unwrap();
        let m = ExportModel::from_session(&s, &LayerChoice::Newest, now).unwrap();
        assert_eq!(m.grid.resolution(), 0.25);
        assert_eq!(m.max_belief, 250);
        assert_eq!(
            m.grid.get(CellIndex::new(0, 0)),
            250,
            "prior occupied rescaled to the live bound"
        );
        assert_eq!(m.grid.get(CellIndex::new(1, 1)), -250, "live map wins");
        assert_eq!(
            m.grid.get(CellIndex::new(9, 1)),
            -250,
            "prior free cell, fine resampling"
        );
        assert_eq!(
            m.layer_names,
            vec!["plan (prior)".to_string(), "onboard (r1)".to_string()]
        );
        assert_eq!(m.reference(), Reference::Entry(Pose2::new(1.0, 2.0, 0.0)));
        assert_eq!(m.from_reference(4.0, 6.0), (3.0, 4.0));
        assert_eq!(m.victims.len(), 1);
        assert_eq!(m.features[0].label, "F1");
        assert_eq!(
            m.north_in_map, None,
            "north unknown unless the mission says"
        );
        s.mission.north_deg = Some(30.0);
        let with_north = ExportModel::from_session(&s, &LayerChoice::Newest, now).unwrap();
        assert_eq!(with_north.north_in_map, Some(30f64.to_radians()));
        s.mission.north_deg = None;
        // Choosing the empty old layer drops the live map but keeps the prior.
        let m2 = ExportModel::from_session(&s, &LayerChoice::Shown(vec![("r1".into(), 0)]), now)
            .unwrap();
        assert_eq!(m2.grid.get(CellIndex::new(1, 1)), 250);
    }

    #[test]
    fn the_model_can_go_to_a_worker_thread() {
        fn send_sync<T: Send + Sync + 'static>() {}
        send_sync::<ExportModel>();
    }

    #[test]
    fn the_pose_graphs_account_says_how_sure_positions_are() {
        let mut t = Trajectory::new();
        for k in 0..10 {
            t.push(f64::from(k), Pose2::new(f64::from(k), 0.0, 0.0));
        }
        let plain =
            ExportModel::from_map_run(BeliefGrid::new(0.1).unwrap(), 250, &t, "r", Utc::now());
        assert_eq!(
            plain.position_certainty(),
            None,
            "no account, nothing claimed"
        );
        assert_eq!(plain.position_uncertainty_at(3.0, 0.0), None);
        assert_eq!(plain.robots[0].unsure_poses(), vec![false; 10]);
        // σ growing along the path: 3σ passes 1 m after pose 6.
        let sigmas: Vec<f64> = (0..10).map(|k| 0.05 * f64::from(k)).collect();
        let m = plain.clone().with_position_sigmas(sigmas);
        let c = m.position_certainty().unwrap();
        assert!((c.worst_m - 1.35).abs() < 1e-9);
        assert!((c.typical_m - 0.75).abs() < 1e-9);
        assert!((c.unsure_share - 0.3).abs() < 1e-9);
        let unsure = m.robots[0].unsure_poses();
        assert_eq!(unsure.iter().position(|&u| u), Some(7));
        // Where a victim lies: the nearest pose's 3σ.
        assert!((m.position_uncertainty_at(2.1, 0.4).unwrap() - 0.3).abs() < 1e-9);
        assert_eq!(m.position_account_coverage(), Some(1.0));
        // An account of the first poses only (a live run saved between redraws) speaks for them.
        let part = plain.clone().with_position_sigmas(vec![0.1, 0.1, 0.4]);
        assert_eq!(part.position_account_coverage(), Some(0.3));
        assert_eq!(
            part.robots[0].unsure_poses().iter().filter(|&&u| u).count(),
            1
        );
        assert!((part.position_certainty().unwrap().worst_m - 1.2).abs() < 1e-9);
        // One longer than the path is another path's: dropped, here and from a session.
        let wrong = plain.with_position_sigmas(vec![0.1; 11]);
        assert_eq!(wrong.position_certainty(), None);
        assert_eq!(wrong.position_account_coverage(), None);
        let mut s = Session::default();
        s.robots.push(RobotRecord {
            id: "r".into(),
            path: t.clone(),
            position_sigmas_m: vec![0.1; 11],
            ..RobotRecord::default()
        });
        let from_session = ExportModel::from_session(&s, &LayerChoice::Newest, Utc::now()).unwrap();
        assert!(from_session.robots[0].position_sigmas_m.is_empty());
        s.robots[0].position_sigmas_m = vec![0.1; 10];
        let text = serde_json::to_string(&s).unwrap();
        let back: Session = serde_json::from_str(&text).unwrap();
        let from_session =
            ExportModel::from_session(&back, &LayerChoice::Newest, Utc::now()).unwrap();
        assert_eq!(from_session.robots[0].position_sigmas_m, vec![0.1; 10]);
        // A session without the field still reads (older files), with no account.
        let mut old: serde_json::Value = serde_json::from_str(&text).unwrap();
        old["robots"][0]
            .as_object_mut()
            .unwrap()
            .remove("position_sigmas_m");
        let old: Session = serde_json::from_value(old).unwrap();
        assert!(old.robots[0].position_sigmas_m.is_empty());
    }

    #[test]
    fn map_run_model_measures_from_the_start() {
        let mut t = Trajectory::new();
        t.push(0.0, Pose2::new(-3.0, 1.0, 0.5));
        t.push(1.0, Pose2::new(0.0, 1.0, 0.5));
        let m = ExportModel::from_map_run(
            BeliefGrid::new(0.1).unwrap(),
            250,
            &t,
            "intel.clf",
            Utc::now(),
        );
        assert_eq!(m.from_reference(0.0, 0.0), (3.0, -1.0));
        let (x0, _, x1, _) = m.extent_in_map().unwrap();
        assert_eq!((x0, x1), (-3.0, 0.0));
        assert!(
            ExportModel::from_map_run(
                BeliefGrid::new(0.1).unwrap(),
                250,
                &Trajectory::new(),
                "x",
                Utc::now()
            )
            .extent_in_map()
            .is_none()
        );
    }
}

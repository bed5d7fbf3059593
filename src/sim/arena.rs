//! Arenas for the simulated robot: line-segment walls, timed doors, glass panels, victims, a start
//! pose and a waypoint route, read from JSON (format in docs/ARENA.md), and ray casting against them.
//!
//! All coordinates are in the arena (ground-truth world) frame, metres.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::Pose2;

/// The `format` field of every arena file.
pub const ARENA_FORMAT: &str = "rescue-station-arena";
/// The arena format version this build reads.
pub const ARENA_VERSION: u32 = 1;
/// Most segments an arena may have (keeps ray casting cheap and files sane).
pub const MAX_SEGMENTS: usize = 20_000;

/// The default arena (`assets/arenas/yellow.json`), built in.
pub const YELLOW_ARENA_JSON: &str = include_str!("../../assets/arenas/yellow.json");

/// A line segment `[x1, y1, x2, y2]`.
pub type Segment = [f64; 4];

/// A door: a wall segment that is closed for `closed_s` of every `period_s`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Door {
    /// The door leaf.
    pub segment: Segment,
    /// Cycle length, seconds.
    pub period_s: f64,
    /// Closed part of each cycle, seconds (closed during `[0, closed_s)` of the cycle).
    pub closed_s: f64,
    /// Shifts the cycle: at time `t` the cycle position is `(t + phase_s) mod period_s`.
    #[serde(default)]
    pub phase_s: f64,
}

impl Door {
    /// True when the door is closed at simulation time `t`.
    pub fn is_closed(&self, t: f64) -> bool {
        (t + self.phase_s).rem_euclid(self.period_s) < self.closed_s
    }
}

/// How a laser sees a glass panel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GlassBehaviour {
    /// Beams pass through as if it were not there.
    Transparent,
    /// Beams pass through, but each one returns a spurious short reading (uniform between 0.1 m
    /// and the panel) with this probability.
    Spurious {
        /// Probability per beam, 0–1.
        probability: f64,
    },
}

/// A glass panel: solid for the robot, mostly invisible to the laser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Glass {
    /// The panel.
    pub segment: Segment,
    /// What the laser makes of it.
    pub behaviour: GlassBehaviour,
}

/// Radius of a victim that the laser sees as a small obstacle ([`VictimLaser::Obstacle`]), metres.
pub const VICTIM_OBSTACLE_RADIUS_M: f64 = 0.12;
/// Longest hazmat text on a sign.
pub const MAX_HAZMAT_CHARS: usize = 16;

/// What the laser makes of a victim.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VictimLaser {
    /// Not there for the laser (a sign on the floor or a wall, a person lying down): only the
    /// camera finds it.
    #[default]
    Invisible,
    /// A small round obstacle ([`VICTIM_OBSTACLE_RADIUS_M`]) for the laser and the robot, as a
    /// RoboCup victim box is.
    Obstacle,
}

/// A victim: ground truth for demos and scoring, and a sign the simulated camera sees (a numbered
/// victim sign, or a hazmat label).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Victim {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// Label (free text, not shown on the sign).
    #[serde(default)]
    pub label: String,
    /// The number on its sign; default: its position among the arena's numbered victims, from 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub number: Option<u32>,
    /// Show a hazmat label with this text (e.g. `"2"`, `"TOXIC"`) instead of a numbered sign:
    /// up to 16 characters of A–Z, 0–9, space, `-` and `.`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hazmat: Option<String>,
    /// Invisible to the laser (default) or a small obstacle.
    #[serde(default)]
    pub laser: VictimLaser,
}

/// What a victim's sign shows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Sign {
    /// A victim sign with its number.
    Victim(u32),
    /// A hazmat diamond with its text (upper case).
    Hazmat(String),
}

/// An arena as stored in its JSON file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// Always [`ARENA_FORMAT`].
    pub format: String,
    /// [`ARENA_VERSION`].
    pub version: u32,
    /// Human name.
    #[serde(default)]
    pub name: String,
    /// Fixed walls.
    pub walls: Vec<Segment>,
    /// Timed doors.
    #[serde(default)]
    pub doors: Vec<Door>,
    /// Glass panels.
    #[serde(default)]
    pub glass: Vec<Glass>,
    /// Victims.
    #[serde(default)]
    pub victims: Vec<Victim>,
    /// Where the robot starts (ground truth; also the origin of its odometry estimate).
    pub start: Pose2,
    /// Waypoints the route pilot drives, in a loop.
    #[serde(default)]
    pub route: Vec<[f64; 2]>,
}

/// Why an arena file was refused; names the element.
#[derive(Debug, thiserror::Error)]
pub enum ArenaError {
    /// Cannot read the file.
    #[error("{path}")]
    Io {
        /// File.
        path: String,
        /// Error.
        source: std::io::Error,
    },
    /// Not JSON or not the arena shape (serde names line and column).
    #[error("{path}: not a valid arena file")]
    Json {
        /// File.
        path: String,
        /// Error.
        source: serde_json::Error,
    },
    /// Parsed, but an element makes no sense.
    #[error("{path}: {what}")]
    Invalid {
        /// File.
        path: String,
        /// What and where.
        what: String,
    },
}

/// The opaque surface a ray met first: a wall or a closed door, and where along it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    /// Distance along the ray, metres.
    pub distance: f64,
    /// Wall or door, and its index in [`Arena::walls`] / [`Arena::doors`].
    pub surface: Surface,
    /// Distance from the segment's first end to the hit, metres (for textures).
    pub along_m: f64,
    /// Direction of the segment, radians (for shading).
    pub segment_angle: f64,
}

/// Which kind of opaque surface.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// `walls[k]`.
    Wall(usize),
    /// `doors[k]` (closed at the time of the cast).
    Door(usize),
}

/// What a beam hit first among opaque things, and the glass it crossed on the way.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RayHit {
    /// Distance to the first wall or closed door, if within range.
    pub opaque: Option<f64>,
    /// Glass panels crossed before that (distance, panel index), nearest first.
    pub glass: Vec<(f64, usize)>,
}

impl Arena {
    /// The built-in yellow arena.
    pub fn yellow() -> Arena {
        // The asset is checked by a test; a broken build-time asset is a programming error.
        Arena::from_json(YELLOW_ARENA_JSON, "assets/arenas/yellow.json").unwrap_or_else(|e| {
            tracing::error!("built-in arena is broken: {e}");
            Arena::empty()
        })
    }

    fn empty() -> Arena {
        Arena {
            format: ARENA_FORMAT.into(),
            version: ARENA_VERSION,
            name: "empty".into(),
            walls: Vec::new(),
            doors: Vec::new(),
            glass: Vec::new(),
            victims: Vec::new(),
            start: Pose2::default(),
            route: Vec::new(),
        }
    }

    /// Loads and validates an arena file.
    pub fn load(path: &Path) -> Result<Arena, ArenaError> {
        let text = std::fs::read_to_string(path).map_err(|source| ArenaError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Arena::from_json(&text, &path.display().to_string())
    }

    /// Parses and validates arena JSON; `path` only names it in errors.
    pub fn from_json(text: &str, path: &str) -> Result<Arena, ArenaError> {
        let arena: Arena = serde_json::from_str(text).map_err(|source| ArenaError::Json {
            path: path.to_string(),
            source,
        })?;
        arena.validate().map_err(|what| ArenaError::Invalid {
            path: path.to_string(),
            what,
        })?;
        Ok(arena)
    }

    fn validate(&self) -> Result<(), String> {
        if self.format != ARENA_FORMAT {
            return Err(format!(
                "`format` is {:?}, expected {ARENA_FORMAT:?}",
                self.format
            ));
        }
        if self.version != ARENA_VERSION {
            return Err(format!(
                "arena version {} is not supported (this build reads {ARENA_VERSION})",
                self.version
            ));
        }
        let n = self.walls.len() + self.doors.len() + self.glass.len();
        if n > MAX_SEGMENTS {
            return Err(format!("{n} segments, at most {MAX_SEGMENTS}"));
        }
        let seg_ok = |s: &Segment| {
            s.iter().all(|v| v.is_finite() && v.abs() < 1e5)
                && (s[2] - s[0]).hypot(s[3] - s[1]) > 1e-3
        };
        for (k, s) in self.walls.iter().enumerate() {
            if !seg_ok(s) {
                return Err(format!(
                    "walls[{k}] {s:?} is not a finite segment longer than 1 mm"
                ));
            }
        }
        for (k, d) in self.doors.iter().enumerate() {
            if !seg_ok(&d.segment) {
                return Err(format!(
                    "doors[{k}].segment {:?} is not a finite segment longer than 1 mm",
                    d.segment
                ));
            }
            if !(d.period_s.is_finite() && d.period_s > 0.0) {
                return Err(format!(
                    "doors[{k}].period_s must be a positive number of seconds, got {}",
                    d.period_s
                ));
            }
            if !(d.closed_s.is_finite() && (0.0..=d.period_s).contains(&d.closed_s)) {
                return Err(format!(
                    "doors[{k}].closed_s must lie in [0, period_s], got {}",
                    d.closed_s
                ));
            }
            if !d.phase_s.is_finite() {
                return Err(format!("doors[{k}].phase_s must be finite"));
            }
        }
        for (k, g) in self.glass.iter().enumerate() {
            if !seg_ok(&g.segment) {
                return Err(format!(
                    "glass[{k}].segment {:?} is not a finite segment longer than 1 mm",
                    g.segment
                ));
            }
            if let GlassBehaviour::Spurious { probability } = g.behaviour
                && !(0.0..=1.0).contains(&probability)
            {
                return Err(format!(
                    "glass[{k}].behaviour.spurious.probability must lie in [0, 1], got {probability}"
                ));
            }
        }
        for (k, v) in self.victims.iter().enumerate() {
            if !(v.x.is_finite() && v.y.is_finite() && v.x.abs() < 1e5 && v.y.abs() < 1e5) {
                return Err(format!("victims[{k}] position is not finite"));
            }
            if let Some(h) = &v.hazmat {
                let ok = (1..=MAX_HAZMAT_CHARS).contains(&h.chars().count())
                    && h.chars()
                        .all(|c| c.is_ascii_alphanumeric() || matches!(c, ' ' | '-' | '.'));
                if !ok || h.trim().is_empty() {
                    return Err(format!(
                        "victims[{k}].hazmat {h:?} must be 1-{MAX_HAZMAT_CHARS} characters of A-Z, 0-9, space, - and ."
                    ));
                }
            }
            if v.number.is_some_and(|n| n > 9999) {
                return Err(format!(
                    "victims[{k}].number must be at most 9999 (it is painted on a sign)"
                ));
            }
        }
        if !self.start.is_finite() {
            return Err("start pose is not finite".into());
        }
        for (k, w) in self.route.iter().enumerate() {
            if !(w[0].is_finite() && w[1].is_finite()) {
                return Err(format!("route[{k}] is not finite"));
            }
        }
        Ok(())
    }

    /// Every segment that stops the robot at time `t`: walls, closed doors, glass.
    pub fn solid_segments(&self, t: f64) -> impl Iterator<Item = &Segment> {
        self.walls
            .iter()
            .chain(
                self.doors
                    .iter()
                    .filter(move |d| d.is_closed(t))
                    .map(|d| &d.segment),
            )
            .chain(self.glass.iter().map(|g| &g.segment))
    }

    /// Distance from a point to the nearest solid thing at time `t` (segments, and victims that
    /// are obstacles); infinite in an empty arena.
    pub fn clearance(&self, x: f64, y: f64, t: f64) -> f64 {
        let victims = self
            .obstacle_victims()
            .map(|v| ((v.x - x).hypot(v.y - y) - VICTIM_OBSTACLE_RADIUS_M).max(0.0));
        self.solid_segments(t)
            .map(|s| point_segment_distance(x, y, s))
            .chain(victims)
            .fold(f64::INFINITY, f64::min)
    }

    fn obstacle_victims(&self) -> impl Iterator<Item = &Victim> {
        self.victims
            .iter()
            .filter(|v| v.laser == VictimLaser::Obstacle)
    }

    /// What each victim's sign shows: hazmat text, or its number (given, else its position
    /// among the numbered victims, from 1).
    pub fn signs(&self) -> Vec<Sign> {
        let mut next = 0u32;
        self.victims
            .iter()
            .map(|v| match &v.hazmat {
                Some(h) => Sign::Hazmat(h.trim().to_ascii_uppercase()),
                None => {
                    next += 1;
                    Sign::Victim(v.number.unwrap_or(next))
                }
            })
            .collect()
    }

    /// The nearest wall or closed door along a ray from `(x, y)` at heading `angle`, within
    /// `max_range`, at time `t` (victims and glass are not surfaces: the camera draws them apart).
    pub fn cast_surface(
        &self,
        x: f64,
        y: f64,
        angle: f64,
        max_range: f64,
        t: f64,
    ) -> Option<SurfaceHit> {
        let (dy, dx) = angle.sin_cos();
        let walls = self
            .walls
            .iter()
            .enumerate()
            .map(|(k, s)| (Surface::Wall(k), s));
        let doors = self
            .doors
            .iter()
            .enumerate()
            .filter(|(_, d)| d.is_closed(t))
            .map(|(k, d)| (Surface::Door(k), &d.segment));
        let mut best: Option<SurfaceHit> = None;
        for (surface, s) in walls.chain(doors) {
            if let Some(d) = ray_segment(x, y, dx, dy, s)
                && d <= max_range
                && best.is_none_or(|b| d < b.distance)
            {
                let (hx, hy) = (x + d * dx, y + d * dy);
                best = Some(SurfaceHit {
                    distance: d,
                    surface,
                    along_m: (hx - s[0]).hypot(hy - s[1]),
                    segment_angle: (s[3] - s[1]).atan2(s[2] - s[0]),
                });
            }
        }
        best
    }

    /// Casts a ray from `(x, y)` at heading `angle` up to `max_range` at time `t`.
    pub fn cast(&self, x: f64, y: f64, angle: f64, max_range: f64, t: f64) -> RayHit {
        let (dy, dx) = angle.sin_cos();
        let mut opaque: Option<f64> = None;
        let opaque_segments = self.walls.iter().chain(
            self.doors
                .iter()
                .filter(|d| d.is_closed(t))
                .map(|d| &d.segment),
        );
        for s in opaque_segments {
            if let Some(d) = ray_segment(x, y, dx, dy, s)
                && d <= max_range
                && opaque.is_none_or(|o| d < o)
            {
                opaque = Some(d);
            }
        }
        for v in self.obstacle_victims() {
            if let Some(d) = ray_circle(x, y, dx, dy, v.x, v.y, VICTIM_OBSTACLE_RADIUS_M)
                && d <= max_range
                && opaque.is_none_or(|o| d < o)
            {
                opaque = Some(d);
            }
        }
        let limit = opaque.unwrap_or(max_range);
        let mut glass: Vec<(f64, usize)> = self
            .glass
            .iter()
            .enumerate()
            .filter_map(|(k, g)| {
                ray_segment(x, y, dx, dy, &g.segment)
                    .filter(|&d| d < limit)
                    .map(|d| (d, k))
            })
            .collect();
        glass.sort_by(|a, b| a.0.total_cmp(&b.0));
        RayHit { opaque, glass }
    }

    /// Bounding box of all segments: (min x, min y, max x, max y).
    pub fn bounds(&self) -> Option<(f64, f64, f64, f64)> {
        let mut b: Option<(f64, f64, f64, f64)> = None;
        for s in self
            .walls
            .iter()
            .chain(self.doors.iter().map(|d| &d.segment))
            .chain(self.glass.iter().map(|g| &g.segment))
        {
            for (x, y) in [(s[0], s[1]), (s[2], s[3])] {
                b = Some(match b {
                    None => (x, y, x, y),
                    Some((x0, y0, x1, y1)) => (x0.min(x), y0.min(y), x1.max(x), y1.max(y)),
                });
            }
        }
        b
    }
}

/// Distance along the ray `(x, y) + d·(dx, dy)` (unit direction) to segment `s`, if it hits.
pub fn ray_segment(x: f64, y: f64, dx: f64, dy: f64, s: &Segment) -> Option<f64> {
    let (ex, ey) = (s[2] - s[0], s[3] - s[1]);
    let denom = dx * ey - dy * ex;
    if denom.abs() < 1e-12 {
        return None;
    }
    let (wx, wy) = (s[0] - x, s[1] - y);
    let d = (wx * ey - wy * ex) / denom;
    let u = (wx * dy - wy * dx) / denom;
    (d > 1e-9 && (0.0..=1.0).contains(&u)).then_some(d)
}

/// Distance along the ray `(x, y) + d·(dx, dy)` (unit direction) to a circle, if it hits from
/// outside.
pub fn ray_circle(x: f64, y: f64, dx: f64, dy: f64, cx: f64, cy: f64, r: f64) -> Option<f64> {
    let (wx, wy) = (cx - x, cy - y);
    let along = wx * dx + wy * dy;
    let miss2 = wx * wx + wy * wy - along * along;
    let r2 = r * r;
    if miss2 > r2 {
        return None;
    }
    let d = along - (r2 - miss2).sqrt();
    (d > 1e-9).then_some(d)
}

/// Distance from a point to a segment.
pub fn point_segment_distance(x: f64, y: f64, s: &Segment) -> f64 {
    let (ex, ey) = (s[2] - s[0], s[3] - s[1]);
    let len2 = ex * ex + ey * ey;
    let u = if len2 > 0.0 {
        (((x - s[0]) * ex + (y - s[1]) * ey) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (x - (s[0] + u * ex)).hypot(y - (s[1] + u * ey))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_arena_is_valid_and_about_ten_metres() {
        let a = Arena::from_json(YELLOW_ARENA_JSON, "yellow.json").unwrap();
        let (x0, y0, x1, y1) = a.bounds().unwrap();
        assert!((x1 - x0 - 10.0).abs() < 0.5 && (y1 - y0 - 10.0).abs() < 0.5);
        assert!(!a.doors.is_empty() && !a.victims.is_empty() && a.route.len() > 4);
        assert!(
            a.glass
                .iter()
                .any(|g| g.behaviour == GlassBehaviour::Transparent)
        );
        assert!(
            a.glass
                .iter()
                .any(|g| matches!(g.behaviour, GlassBehaviour::Spurious { .. }))
        );
        assert!(
            a.clearance(a.start.x, a.start.y, 0.0) > 0.3,
            "start pose inside a wall"
        );
    }

    #[test]
    fn rays_hit_the_nearest_wall_and_see_through_glass() {
        let a = Arena::from_json(
            r#"{"format":"rescue-station-arena","version":1,"walls":[[2,-1,2,1],[4,-1,4,1]],
                "glass":[{"segment":[1,-1,1,1],"behaviour":"transparent"}],
                "doors":[{"segment":[3,-1,3,1],"period_s":10,"closed_s":4}],
                "start":{"x":0,"y":0,"theta":0}}"#,
            "t",
        )
        .unwrap();
        let h = a.cast(0.0, 0.0, 0.0, 10.0, 0.0);
        assert!((h.opaque.unwrap() - 2.0).abs() < 1e-9);
        assert_eq!(h.glass.len(), 1);
        assert!((h.glass[0].0 - 1.0).abs() < 1e-9);
        assert_eq!(
            a.cast(0.0, 0.0, std::f64::consts::PI, 10.0, 0.0).opaque,
            None
        );
        assert_eq!(
            a.cast(0.0, 0.0, 0.0, 1.5, 0.0).opaque,
            None,
            "beyond max range"
        );
        // The door is closed in [0, 4) of every 10 s.
        let h = a.cast(2.5, 0.0, 0.0, 10.0, 1.0);
        assert!((h.opaque.unwrap() - 0.5).abs() < 1e-9);
        let h = a.cast(2.5, 0.0, 0.0, 10.0, 5.0);
        assert!((h.opaque.unwrap() - 1.5).abs() < 1e-9);
        assert!(
            (a.clearance(0.5, 0.0, 0.0) - 0.5).abs() < 1e-9,
            "glass stops the robot"
        );
    }

    #[test]
    fn victims_carry_signs_and_obstacles_stop_the_laser_and_the_robot() {
        let a = Arena::from_json(
            r#"{"format":"rescue-station-arena","version":1,"walls":[[5,-5,5,5]],
                "victims":[{"x":2,"y":0},{"x":3,"y":1,"hazmat":"toxic"},
                           {"x":2,"y":2,"laser":"obstacle","number":9},{"x":1,"y":3}],
                "start":{"x":0,"y":0,"theta":0}}"#,
            "t",
        )
        .unwrap();
        assert_eq!(
            a.signs(),
            vec![
                Sign::Victim(1),
                Sign::Hazmat("TOXIC".into()),
                Sign::Victim(9),
                Sign::Victim(3)
            ]
        );
        // An invisible victim lets the beam through to the wall; an obstacle stops it.
        let h = a.cast(0.0, 0.0, 0.0, 10.0, 0.0);
        assert!((h.opaque.unwrap() - 5.0).abs() < 1e-9);
        let h = a.cast(0.0, 2.0, 0.0, 10.0, 0.0);
        assert!((h.opaque.unwrap() - (2.0 - VICTIM_OBSTACLE_RADIUS_M)).abs() < 1e-9);
        assert!((a.clearance(1.5, 2.0, 0.0) - (0.5 - VICTIM_OBSTACLE_RADIUS_M)).abs() < 1e-9);
        // The invisible victim at (2, 0) is no obstacle: the nearest thing is the box at (2, 2).
        assert!(
            (a.clearance(1.5, 0.0, 0.0) - (0.5f64.hypot(2.0) - VICTIM_OBSTACLE_RADIUS_M)).abs()
                < 1e-9
        );
        assert_eq!(ray_circle(0.0, 0.0, 1.0, 0.0, 2.0, 0.5, 0.4), None);
        // The camera's cast names the surface and where on it.
        let s = a.cast_surface(0.0, 1.0, 0.0, 10.0, 0.0).unwrap();
        assert_eq!(s.surface, Surface::Wall(0));
        assert!((s.distance - 5.0).abs() < 1e-9 && (s.along_m - 6.0).abs() < 1e-9);
        let e = Arena::from_json(
            r#"{"format":"rescue-station-arena","version":1,"walls":[[5,-5,5,5]],
                "victims":[{"x":2,"y":0,"hazmat":"no/slash"}],"start":{"x":0,"y":0,"theta":0}}"#,
            "h.json",
        )
        .unwrap_err();
        assert!(e.to_string().contains("victims[0].hazmat"), "{e}");
    }

    #[test]
    fn bad_arenas_name_the_element() {
        let e = Arena::from_json(
            r#"{"format":"rescue-station-arena","version":1,"walls":[[0,0,1,0]],
                "doors":[{"segment":[0,0,1,1],"period_s":0,"closed_s":1}],"start":{"x":0,"y":0,"theta":0}}"#,
            "bad.json",
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("bad.json") && e.to_string().contains("doors[0].period_s"),
            "{e}"
        );
        let e = Arena::from_json(
            r#"{"format":"rescue-station-arena","version":1,"walls":[[0,0,0,0]],"start":{"x":0,"y":0,"theta":0}}"#,
            "z.json",
        )
        .unwrap_err();
        assert!(e.to_string().contains("walls[0]"), "{e}");
        let e = Arena::from_json("{\"format\": 1", "c.json").unwrap_err();
        let said = crate::report::chain(&e);
        assert!(said.contains("c.json") && said.contains("line 1"), "{said}");
    }
}

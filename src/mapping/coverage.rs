//! What was searched, and how long ago: the "last observed" time of 1 m squares, fed from laser
//! scans (sensor pose + beams), and the share of the map's bounding area that was observed.
//!
//! # Spaces
//! `square_in_map` ([`Square`]): the map frame's metre squares, `(i, j)` covering
//! `[i, i+1) × [j, j+1)` metres (the GeoTIFF checkerboard uses the same squares).
//!
//! # What counts as observed
//! The fallback mapper's rule (the seed's Algorithm 1): a beam whose reading is shorter than the
//! reliable distance touches every square its segment, sensor to end point, passes through
//! (end square included); readings at or beyond the reliable distance, and non-finite or
//! non-positive ones, touch nothing — the map learns nothing from them either. Times are the scans'
//! own timestamps (log time, or the robot's clock on the link), so ages are measured against the
//! newest scan seen ([`Coverage::latest_time`]), never the wall clock: a replay at 10× ages its
//! squares in log time.
//!
//! Pure: the station feeds it from the scans it has (fallback mapper, replay, a live robot's
//! latest scan), exports draw it.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::Pose2;
use crate::mapping::grid::BeliefGrid;
use crate::mapping::scan::LaserScan;

/// Side of a coverage square, metres.
pub const SQUARE_M: f64 = 1.0;
/// Most squares kept (a 4 km² site); beyond it new squares are not added (ages still update).
pub const MAX_SQUARES: usize = 4_000_000;

/// A metre square of the map frame: `[i, i+1) × [j, j+1)` metres.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Square {
    /// Column (map x, metres, floored).
    pub i: i32,
    /// Row (map y, metres, floored).
    pub j: i32,
}

impl Square {
    /// The square holding a map point; `None` for non-finite or absurd coordinates.
    pub fn containing(x_in_map: f64, y_in_map: f64) -> Option<Square> {
        let (fi, fj) = ((x_in_map / SQUARE_M).floor(), (y_in_map / SQUARE_M).floor());
        let lim = 1e8;
        (fi.abs() < lim && fj.abs() < lim).then_some(Square {
            i: fi as i32,
            j: fj as i32,
        })
    }

    /// Map-frame lower-left corner.
    pub fn min_corner_in_map(self) -> [f64; 2] {
        [f64::from(self.i) * SQUARE_M, f64::from(self.j) * SQUARE_M]
    }
}

/// The squares one scan has stamped so far: a dense window around the robot, which holds every
/// square its reliable beams can reach.
struct ScanSquares {
    i0: i64,
    j0: i64,
    side: i64,
    stamped: Vec<bool>,
}

impl ScanSquares {
    fn around(x_in_map: f64, y_in_map: f64, reliable_m: f64) -> Self {
        // Capped so an absurd range costs no memory; squares beyond are just stamped again.
        let r = (reliable_m / SQUARE_M).ceil().clamp(0.0, 256.0) as i64 + 1;
        let centre = Square::containing(x_in_map, y_in_map).unwrap_or(Square { i: 0, j: 0 });
        let side = 2 * r + 1;
        Self {
            i0: i64::from(centre.i) - r,
            j0: i64::from(centre.j) - r,
            side,
            stamped: vec![false; (side * side) as usize],
        }
    }

    /// True the first time a square is asked about (and for squares outside the window, which
    /// a reliable beam cannot reach: they are simply stamped again).
    fn first_time(&mut self, sq: Square) -> bool {
        let (u, v) = (i64::from(sq.i) - self.i0, i64::from(sq.j) - self.j0);
        if !(0..self.side).contains(&u) || !(0..self.side).contains(&v) {
            return true;
        }
        match self.stamped.get_mut((v * self.side + u) as usize) {
            Some(done) if !*done => {
                *done = true;
                true
            }
            Some(_) => false,
            None => true,
        }
    }
}

/// Last-observed times of the squares beams touched.
#[derive(Clone, Debug, PartialEq)]
pub struct Coverage {
    reliable_m: f64,
    last_seen: HashMap<Square, f64>,
    latest: Option<f64>,
    scans: u64,
}

/// The stored form of a [`Coverage`] (session files): `[i, j, t]` per square, oldest first.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CoverageSnapshot {
    /// Side of the squares, metres (always [`SQUARE_M`] for now; kept so a finer grid can come).
    pub square_m: f64,
    /// Reliable distance of the beams that were counted, metres.
    pub reliable_m: f64,
    /// Timestamp of the newest scan fed, seconds.
    pub latest: Option<f64>,
    /// Scans fed.
    pub scans: u64,
    /// `(i, j, last observed time)` per square.
    pub squares: Vec<(i32, i32, f64)>,
}

impl Coverage {
    /// Empty; beams shorter than `reliable_m` count (the mapper's reliable distance).
    pub fn new(reliable_m: f64) -> Self {
        Self {
            reliable_m: if reliable_m.is_finite() && reliable_m > 0.0 {
                reliable_m
            } else {
                crate::mapping::mapper::MapperConfig::default().reliable_distance
            },
            last_seen: HashMap::new(),
            latest: None,
            scans: 0,
        }
    }

    /// Forgets everything (a replay restarted).
    pub fn clear(&mut self) {
        self.last_seen.clear();
        self.latest = None;
        self.scans = 0;
    }

    /// Adds a scan at its own sensor pose.
    pub fn add_scan(&mut self, scan: &LaserScan) {
        self.add_scan_at(scan, scan.sensor_pose_in_map);
    }

    /// Adds a scan taken at `sensor_pose_in_map` (the pose the mapper used, e.g. a corrected one).
    /// Scans with a non-finite pose or time are ignored.
    pub fn add_scan_at(&mut self, scan: &LaserScan, sensor_pose_in_map: Pose2) {
        let t = scan.timestamp;
        if !(t.is_finite() && sensor_pose_in_map.is_finite()) {
            return;
        }
        self.scans += 1;
        self.latest = Some(self.latest.map_or(t, |l| l.max(t)));
        let p = sensor_pose_in_map;
        // Every beam starts in the robot's square and neighbouring beams cross the same squares:
        // stamp each square once per scan (the time is the same) instead of once per beam.
        let mut seen = ScanSquares::around(p.x, p.y, self.reliable_m);
        for (k, &range) in scan.ranges.iter().enumerate() {
            let range = f64::from(range);
            if !(range.is_finite() && range > 0.0 && range < self.reliable_m) {
                continue;
            }
            let a = p.theta + scan.beam_angle(k);
            if !a.is_finite() {
                continue;
            }
            let end = [p.x + range * a.cos(), p.y + range * a.sin()];
            self.touch_segment([p.x, p.y], end, t, &mut seen);
        }
    }

    /// Stamps every square the segment passes through (Amanatides–Woo on the metre squares).
    fn touch_segment(&mut self, from: [f64; 2], to: [f64; 2], t: f64, seen: &mut ScanSquares) {
        let (Some(mut sq), Some(last)) = (
            Square::containing(from[0], from[1]),
            Square::containing(to[0], to[1]),
        ) else {
            return;
        };
        let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
        let step_i = if dx > 0.0 { 1 } else { -1 };
        let step_j = if dy > 0.0 { 1 } else { -1 };
        let next_edge = |p: f64, c: i32, step: i32| {
            if step > 0 {
                f64::from(c + 1) * SQUARE_M - p
            } else {
                p - f64::from(c) * SQUARE_M
            }
        };
        let mut t_max_i = if dx == 0.0 {
            f64::INFINITY
        } else {
            next_edge(from[0], sq.i, step_i) / dx.abs()
        };
        let mut t_max_j = if dy == 0.0 {
            f64::INFINITY
        } else {
            next_edge(from[1], sq.j, step_j) / dy.abs()
        };
        let t_delta_i = if dx == 0.0 {
            f64::INFINITY
        } else {
            SQUARE_M / dx.abs()
        };
        let t_delta_j = if dy == 0.0 {
            f64::INFINITY
        } else {
            SQUARE_M / dy.abs()
        };
        let steps = (last.i - sq.i).unsigned_abs() + (last.j - sq.j).unsigned_abs();
        if seen.first_time(sq) {
            self.stamp(sq, t);
        }
        for _ in 0..steps {
            if t_max_i < t_max_j {
                sq.i += step_i;
                t_max_i += t_delta_i;
            } else {
                sq.j += step_j;
                t_max_j += t_delta_j;
            }
            if seen.first_time(sq) {
                self.stamp(sq, t);
            }
        }
    }

    fn stamp(&mut self, sq: Square, t: f64) {
        let full = self.last_seen.len() >= MAX_SQUARES;
        match self.last_seen.get_mut(&sq) {
            Some(old) => *old = old.max(t),
            None if !full => {
                self.last_seen.insert(sq, t);
            }
            None => {}
        }
    }

    /// Takes in another coverage (another robot's, or a restored copy): the newer time wins per
    /// square.
    pub fn merge(&mut self, other: &Coverage) {
        for (&sq, &t) in &other.last_seen {
            self.stamp(sq, t);
        }
        self.scans += other.scans;
        self.latest = match (self.latest, other.latest) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
    }

    /// Timestamp of the newest scan fed (the "now" ages are measured from).
    pub fn latest_time(&self) -> Option<f64> {
        self.latest
    }

    /// Scans fed so far.
    pub fn scans(&self) -> u64 {
        self.scans
    }

    /// Squares touched so far.
    pub fn len(&self) -> usize {
        self.last_seen.len()
    }

    /// True before any beam touched a square.
    pub fn is_empty(&self) -> bool {
        self.last_seen.is_empty()
    }

    /// When a beam last touched a square.
    pub fn last_seen(&self, sq: Square) -> Option<f64> {
        self.last_seen.get(&sq).copied()
    }

    /// Seconds between the newest scan and the last beam in a square (never negative).
    pub fn age_s(&self, sq: Square) -> Option<f64> {
        let t = self.last_seen(sq)?;
        Some((self.latest.unwrap_or(t) - t).max(0.0))
    }

    /// Every square with its age in seconds, in no particular order.
    pub fn ages(&self) -> impl Iterator<Item = (Square, f64)> + '_ {
        let now = self.latest.unwrap_or(0.0);
        self.last_seen
            .iter()
            .map(move |(&s, &t)| (s, (now - t).max(0.0)))
    }

    /// Oldest and newest last-observed times.
    pub fn time_range(&self) -> Option<(f64, f64)> {
        self.last_seen.values().fold(None, |acc, &t| {
            Some(match acc {
                None => (t, t),
                Some((a, b)) => (a.min(t), b.max(t)),
            })
        })
    }

    /// The stored form, squares sorted by time then position (so files are reproducible).
    pub fn snapshot(&self) -> CoverageSnapshot {
        let mut squares: Vec<(i32, i32, f64)> =
            self.last_seen.iter().map(|(s, &t)| (s.i, s.j, t)).collect();
        squares.sort_by(|a, b| a.2.total_cmp(&b.2).then((a.0, a.1).cmp(&(b.0, b.1))));
        CoverageSnapshot {
            square_m: SQUARE_M,
            reliable_m: self.reliable_m,
            latest: self.latest,
            scans: self.scans,
            squares,
        }
    }

    /// Back from the stored form; squares with a non-finite time are left out and counted.
    pub fn from_snapshot(s: &CoverageSnapshot) -> Result<(Self, usize), String> {
        if s.square_m != SQUARE_M {
            return Err(format!(
                "coverage squares of {} m are not supported (this build uses {SQUARE_M} m)",
                s.square_m
            ));
        }
        let mut c = Coverage::new(s.reliable_m);
        let mut dropped = 0;
        for &(i, j, t) in &s.squares {
            if t.is_finite() && c.last_seen.len() < MAX_SQUARES {
                c.stamp(Square { i, j }, t);
            } else {
                dropped += 1;
            }
        }
        c.scans = s.scans;
        c.latest = s
            .latest
            .filter(|t| t.is_finite())
            .or(c.time_range().map(|r| r.1));
        Ok((c, dropped))
    }
}

/// How much of a map was observed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SearchedArea {
    /// Cells with a belief (free or occupied).
    pub observed_cells: u64,
    /// Their area, m².
    pub observed_m2: f64,
    /// Area of the bounding box of the observed cells, m².
    pub bounding_m2: f64,
    /// `observed / bounding`, 0..=1 (0 for an empty map).
    pub fraction: f64,
}

/// Cells observed and the share of the map's bounding area they cover.
pub fn searched_area(grid: &BeliefGrid) -> SearchedArea {
    let c = grid.census();
    let cell = grid.resolution() * grid.resolution();
    let observed = c.free + c.occupied;
    let bounding = observed + c.unknown_in_bounds;
    SearchedArea {
        observed_cells: observed,
        observed_m2: observed as f64 * cell,
        bounding_m2: bounding as f64 * cell,
        fraction: if bounding == 0 {
            0.0
        } else {
            observed as f64 / bounding as f64
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::CellIndex;

    fn scan(t: f64, pose: Pose2, ranges: Vec<f32>) -> LaserScan {
        LaserScan {
            timestamp: t,
            angle_min: 0.0,
            angle_increment: std::f64::consts::FRAC_PI_2,
            ranges,
            sensor_pose_in_map: pose,
            odom_pose: None,
        }
    }

    #[test]
    fn a_scan_stamps_the_same_squares_as_its_beams_one_by_one() {
        // 361 beams over a full turn, 0.2–29.9 m, from a pose off the square corners: the
        // per-scan de-duplication must give exactly what feeding each beam alone gives.
        let pose = Pose2::new(-3.37, 7.81, 0.4);
        let ranges: Vec<f32> = (0..361)
            .map(|k| 0.2 + (k * 37 % 297) as f32 * 0.1)
            .collect();
        let whole = LaserScan {
            angle_min: -std::f64::consts::PI,
            angle_increment: std::f64::consts::TAU / 360.0,
            ..scan(5.0, pose, ranges.clone())
        };
        let mut together = Coverage::new(30.0);
        together.add_scan(&whole);
        let mut apart = Coverage::new(30.0);
        for (k, &r) in ranges.iter().enumerate() {
            let mut one = whole.clone();
            one.angle_min = whole.angle_min + whole.angle_increment * k as f64;
            one.ranges = vec![r];
            apart.add_scan(&one);
        }
        let sorted = |c: &Coverage| {
            let mut v: Vec<(Square, f64)> = c.ages().collect();
            v.sort_by_key(|a| a.0);
            v
        };
        assert!(sorted(&together).len() > 500);
        assert_eq!(sorted(&together), sorted(&apart));
    }

    #[test]
    fn beams_stamp_the_squares_they_cross_and_ages_follow_the_newest_scan() {
        let mut c = Coverage::new(3.0);
        // Beam along +x from (0.5, 0.5), 2.2 m: squares (0,0), (1,0), (2,0). Beam along +y, 1.0 m:
        // (0,0) and (0,1). A 3.5 m beam (beyond reliable) and a NaN touch nothing.
        c.add_scan(&scan(
            10.0,
            Pose2::new(0.5, 0.5, 0.0),
            vec![2.2, 1.0, 3.5, f32::NAN],
        ));
        let mut got: Vec<Square> = c.ages().map(|(s, _)| s).collect();
        got.sort();
        let want = [(0, 0), (0, 1), (1, 0), (2, 0)].map(|(i, j)| Square { i, j });
        assert_eq!(got, want);
        assert_eq!(c.latest_time(), Some(10.0));
        // 30 s later another beam re-observes (2, 0) only.
        c.add_scan(&scan(40.0, Pose2::new(2.5, 0.5, 0.0), vec![0.3]));
        assert_eq!(c.age_s(Square { i: 2, j: 0 }), Some(0.0));
        assert_eq!(c.age_s(Square { i: 0, j: 1 }), Some(30.0));
        assert_eq!(c.age_s(Square { i: 5, j: 5 }), None);
        // A diagonal beam crosses every square on its way, 4-connected.
        let mut d = Coverage::new(30.0);
        d.add_scan(&scan(
            1.0,
            Pose2::new(0.5, 0.2, std::f64::consts::FRAC_PI_4),
            vec![4.0],
        ));
        let mut sq: Vec<Square> = d.ages().map(|(s, _)| s).collect();
        sq.sort();
        for w in sq.windows(2) {
            assert!(w[0] != w[1]);
        }
        let end = Square::containing(0.5 + 4.0 * 0.5f64.sqrt(), 0.2 + 4.0 * 0.5f64.sqrt()).unwrap();
        assert!(sq.contains(&end) && sq.contains(&Square { i: 0, j: 0 }));
        assert_eq!(
            sq.len() as i32,
            end.i + end.j + 1,
            "4-connected chain: one square per step"
        );
        // Bad input is ignored.
        d.add_scan(&scan(f64::NAN, Pose2::new(0.0, 0.0, 0.0), vec![1.0]));
        d.add_scan(&scan(2.0, Pose2::new(f64::INFINITY, 0.0, 0.0), vec![1.0]));
        assert_eq!(d.scans(), 1);
    }

    #[test]
    fn snapshots_round_trip() {
        let mut c = Coverage::new(3.0);
        c.add_scan(&scan(5.0, Pose2::new(-3.5, 7.2, 1.0), vec![2.0, 2.5, 0.7]));
        c.add_scan(&scan(9.0, Pose2::new(-1.5, 7.2, 2.0), vec![1.0]));
        let s = c.snapshot();
        let json = serde_json::to_string(&s).unwrap();
        let back: CoverageSnapshot = serde_json::from_str(&json).unwrap();
        let (d, dropped) = Coverage::from_snapshot(&back).unwrap();
        assert_eq!(dropped, 0);
        assert_eq!(d, c);
        let mut bad = s.clone();
        bad.square_m = 0.5;
        assert!(Coverage::from_snapshot(&bad).is_err());
    }

    #[test]
    fn searched_area_counts_observed_cells_in_the_bounding_box() {
        let mut g = BeliefGrid::new(0.5).unwrap();
        g.set(CellIndex::new(0, 0), -10);
        g.set(CellIndex::new(3, 1), 20);
        // Bounding box 4 × 2 cells = 8 cells of 0.25 m², 2 observed.
        let a = searched_area(&g);
        assert_eq!(a.observed_cells, 2);
        assert!((a.observed_m2 - 0.5).abs() < 1e-12);
        assert!((a.bounding_m2 - 2.0).abs() < 1e-12);
        assert!((a.fraction - 0.25).abs() < 1e-12);
        assert_eq!(searched_area(&BeliefGrid::new(0.5).unwrap()).fraction, 0.0);
    }
}

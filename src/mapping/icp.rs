//! Point-to-line ICP of a scan against the raw end points of another.
//!
//! Each end point of the scan is pulled onto the line through its nearest reference point and
//! that point's neighbours in the reference scan (Censi 2008, point-to-line ICP), with a robust
//! (Cauchy) kernel, by Gauss–Newton from a guess. ICP only converges locally, so the guess must be
//! good to a few centimetres. [`crate::mapping::jitter`] uses it to measure how far a trajectory's
//! poses agree with its own scans.
//!
//! Tried as a refinement of `graph`'s grid matches (against the 10 previous scans) and not kept:
//! chaining scan to scan drifts more than matching a local map (docs/scan-matching.md).

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::scanmatch::matcher::solve3;

/// One reference end point with the normal of the wall it lies on, map frame.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Surfel {
    point: (f64, f64),
    normal: (f64, f64),
}

/// The numbers of the refinement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpSettings {
    /// Correspondences farther than this (metres) are not used.
    pub max_distance: f64,
    /// Scale of the robust (Cauchy) kernel on the point-to-line distance, metres.
    pub kernel: f64,
    /// The refinement is dropped if it moves the guess by more than this (metres)...
    pub max_shift_m: f64,
    /// ...or turns it by more than this (radians).
    pub max_turn_rad: f64,
}

/// Aligning one scan onto another started where a trajectory puts them (`pose-jitter`, `graph`'s
/// end-of-run alignment): correspondences within 0.2 m, a robust kernel of 2 cm, and no more than
/// 0.3 m or 6° of correction (beyond that the pair is refused: ICP found another wall, or the
/// trajectory is broken there).
pub const SCAN_TO_SCAN: IcpSettings = IcpSettings {
    max_distance: 0.2,
    kernel: 0.02,
    max_shift_m: 0.3,
    max_turn_rad: 0.1,
};

/// A reference scan's end points with normals, binned on a grid of `CELL` metres over their
/// bounding box for nearest-neighbour lookups.
#[derive(Clone, Debug, Default)]
pub struct ReferenceScan {
    /// The surfels, ordered by cell (row-major over the box).
    flat: Vec<Surfel>,
    /// Cell `k`'s surfels are `flat[starts[k]..starts[k + 1]]`.
    starts: Vec<u32>,
    /// Cell of the box's lower corner.
    origin: (i32, i32),
    /// Cells across and down the box.
    size: (usize, usize),
}

/// Bin size, metres: at least `max_distance`, so a 3×3 block holds every candidate.
const CELL: f64 = 0.25;
/// End points farther than this from the sensor (metres) are left out of a reference.
const MAX_REACH_M: f64 = 200.0;
/// Neighbours (either side, in scan order) used to fit a point's line.
const NEIGHBOURS: usize = 3;
/// A neighbour farther than this from the point is on another surface.
const NEIGHBOUR_RADIUS: f64 = 0.2;

/// What the refinement found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpResult {
    /// The refined sensor pose, map frame.
    pub pose: Pose2,
    /// Points with a correspondence at the last iteration.
    pub matched: usize,
    /// Robust RMS point-to-line distance at the last iteration, metres.
    pub rms: f64,
    /// `JᵀWJ` of the last iteration over (x, y, θ), map frame, θ about the sensor: how well the
    /// walls pin each direction (a corridor hardly pins the translation along it).
    pub curvature: [[f64; 3]; 3],
}

fn cell_of(p: (f64, f64)) -> (i32, i32) {
    // Saturating casts: a non-finite or absurd point lands in a cell no box holds.
    ((p.0 / CELL).floor() as i32, (p.1 / CELL).floor() as i32)
}

/// Normals of the points of one scan (in scan order), from the scatter of their neighbours in
/// the scan; points on no clear line (corners, clutter, isolated returns) get none.
fn surfels(points_in_map: &[(f64, f64)]) -> Vec<Surfel> {
    let n = points_in_map.len();
    let mut out = Vec::with_capacity(n);
    for (k, &p) in points_in_map.iter().enumerate() {
        let lo = k.saturating_sub(NEIGHBOURS);
        let hi = (k + NEIGHBOURS + 1).min(n);
        let near: Vec<(f64, f64)> = points_in_map
            .get(lo..hi)
            .unwrap_or(&[])
            .iter()
            .copied()
            .filter(|q| (q.0 - p.0).hypot(q.1 - p.1) < NEIGHBOUR_RADIUS)
            .collect();
        if near.len() < 3 {
            continue;
        }
        let m = near.len() as f64;
        let (mx, my) = near
            .iter()
            .fold((0.0, 0.0), |(a, b), q| (a + q.0 / m, b + q.1 / m));
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for q in &near {
            let (dx, dy) = (q.0 - mx, q.1 - my);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        // Eigen-decomposition of the 2×2 scatter: the normal is the minor axis.
        let tr = sxx + syy;
        let det = sxx * syy - sxy * sxy;
        let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
        let (l_max, l_min) = (0.5 * tr + disc, 0.5 * tr - disc);
        if l_max.is_nan() || l_max <= 0.0 || l_min > 0.05 * l_max {
            continue;
        }
        // Major axis direction: angle of the principal component.
        let phi = 0.5 * (2.0 * sxy).atan2(sxx - syy);
        let normal = (-phi.sin(), phi.cos());
        out.push(Surfel { point: p, normal });
    }
    out
}

impl ReferenceScan {
    /// The reference made of a scan's sensor-frame end points (in scan order) seen from `pose`
    /// (map frame).
    pub fn new(points_in_sensor: &[(f64, f64)], pose: &Pose2) -> Self {
        // Beyond `MAX_REACH_M` end points are too sparse to fit a wall, and the box stays bounded
        // (at most 1600 × 1600 bins) whatever the ranges.
        let in_map: Vec<(f64, f64)> = points_in_sensor
            .iter()
            .filter(|&&(x, y)| x.hypot(y) <= MAX_REACH_M)
            .map(|&(x, y)| pose.transform_point(x, y))
            .collect();
        let surfels = surfels(&in_map);
        let cells: Vec<(i32, i32)> = surfels.iter().map(|s| cell_of(s.point)).collect();
        let (Some(lo_i), Some(lo_j), Some(hi_i), Some(hi_j)) = (
            cells.iter().map(|c| c.0).min(),
            cells.iter().map(|c| c.1).min(),
            cells.iter().map(|c| c.0).max(),
            cells.iter().map(|c| c.1).max(),
        ) else {
            return Self::default();
        };
        let size = (
            (i64::from(hi_i) - i64::from(lo_i) + 1) as usize,
            (i64::from(hi_j) - i64::from(lo_j) + 1) as usize,
        );
        let slot = |c: (i32, i32)| (c.1 - lo_j) as usize * size.0 + (c.0 - lo_i) as usize;
        // Counting sort of the surfels by cell.
        let mut starts = vec![0u32; size.0 * size.1 + 1];
        for &c in &cells {
            if let Some(n) = starts.get_mut(slot(c) + 1) {
                *n += 1;
            }
        }
        for k in 1..starts.len() {
            let before = starts.get(k - 1).copied().unwrap_or(0);
            if let Some(n) = starts.get_mut(k) {
                *n += before;
            }
        }
        let mut next = starts.clone();
        let mut flat = surfels.clone();
        for (s, &c) in surfels.iter().zip(&cells) {
            if let Some(n) = next.get_mut(slot(c))
                && let Some(place) = flat.get_mut(*n as usize)
            {
                *place = *s;
                *n += 1;
            }
        }
        Self {
            flat,
            starts,
            origin: (lo_i, lo_j),
            size,
        }
    }

    /// The surfels of cell `c`, none outside the box.
    fn cell(&self, c: (i32, i32)) -> &[Surfel] {
        let (i, j) = (
            i64::from(c.0) - i64::from(self.origin.0),
            i64::from(c.1) - i64::from(self.origin.1),
        );
        if i < 0 || j < 0 || i as usize >= self.size.0 || j as usize >= self.size.1 {
            return &[];
        }
        let k = j as usize * self.size.0 + i as usize;
        match (self.starts.get(k), self.starts.get(k + 1)) {
            (Some(&a), Some(&b)) => self.flat.get(a as usize..b as usize).unwrap_or(&[]),
            _ => &[],
        }
    }

    fn nearest(&self, p: (f64, f64), max_d2: f64) -> Option<&Surfel> {
        let (ci, cj) = cell_of(p);
        let mut best: Option<(f64, &Surfel)> = None;
        for dj in -1..=1 {
            for di in -1..=1 {
                for s in self.cell((ci.saturating_add(di), cj.saturating_add(dj))) {
                    let d2 = (s.point.0 - p.0).powi(2) + (s.point.1 - p.1).powi(2);
                    if d2 < max_d2 && best.is_none_or(|(b, _)| d2 < b) {
                        best = Some((d2, s));
                    }
                }
            }
        }
        best.map(|(_, s)| s)
    }

    /// Refines `guess` (sensor pose, map frame) so that `points_in_sensor` lie on the reference
    /// scan's walls. `None` when the reference is empty, too few points find a wall, the problem
    /// is degenerate, or the result strays beyond the settings' limits from the guess.
    pub fn refine(
        &self,
        points_in_sensor: &[(f64, f64)],
        guess: &Pose2,
        s: &IcpSettings,
    ) -> Option<IcpResult> {
        if self.flat.is_empty() {
            return None;
        }
        let min_matched = (points_in_sensor.len() / 3).max(30);
        let max_d2 = s.max_distance.min(CELL).powi(2);
        let mut pose = *guess;
        let mut matched = 0;
        let mut rms = f64::INFINITY;
        let mut curvature = [[0.0f64; 3]; 3];
        for _ in 0..20 {
            let (sn, cs) = pose.theta.sin_cos();
            // Normal equations of (dx, dy, dθ), θ applied about the sensor.
            let mut h = [[0.0f64; 3]; 3];
            let mut g = [0.0f64; 3];
            let (mut wsum, mut w_r2) = (0.0, 0.0);
            matched = 0;
            for &(px, py) in points_in_sensor {
                let q = (pose.x + cs * px - sn * py, pose.y + sn * px + cs * py);
                let Some(sf) = self.nearest(q, max_d2) else {
                    continue;
                };
                let (nx, ny) = sf.normal;
                let r = nx * (q.0 - sf.point.0) + ny * (q.1 - sf.point.1);
                let w = 1.0 / (1.0 + (r / s.kernel).powi(2));
                let j = [nx, ny, -nx * (q.1 - pose.y) + ny * (q.0 - pose.x)];
                for ((row, ga), ja) in h.iter_mut().zip(g.iter_mut()).zip(j) {
                    *ga += w * ja * r;
                    for (hab, jb) in row.iter_mut().zip(j) {
                        *hab += w * ja * jb;
                    }
                }
                wsum += w;
                w_r2 += w * r * r;
                matched += 1;
            }
            if matched < min_matched {
                return None;
            }
            rms = (w_r2 / wsum.max(f64::MIN_POSITIVE)).sqrt();
            curvature = h;
            let d = solve3(&h, &g)?;
            pose = Pose2::new(
                pose.x - d[0],
                pose.y - d[1],
                normalize_angle(pose.theta - d[2]),
            );
            if d[0].hypot(d[1]) < 1e-5 && d[2].abs() < 1e-6 {
                break;
            }
        }
        let moved = guess.between(&pose);
        if !pose.is_finite()
            || moved.x.hypot(moved.y) > s.max_shift_m
            || moved.theta.abs() > s.max_turn_rad
        {
            return None;
        }
        Some(IcpResult {
            pose,
            matched,
            rms,
            curvature,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mapping::scan::LaserScan;

    /// A wall segment: its two ends, map frame.
    pub(crate) type Wall = ((f64, f64), (f64, f64));

    /// Range along the ray from `o` at angle `a` to the nearest of `walls`, if any.
    pub(crate) fn cast(o: (f64, f64), a: f64, walls: &[Wall]) -> Option<f64> {
        let (dx, dy) = (a.cos(), a.sin());
        walls
            .iter()
            .filter_map(|&((x1, y1), (x2, y2))| {
                let (ex, ey) = (x2 - x1, y2 - y1);
                let den = dx * ey - dy * ex;
                if den.abs() < 1e-12 {
                    return None;
                }
                let t = ((x1 - o.0) * ey - (y1 - o.1) * ex) / den;
                let u = ((x1 - o.0) * dy - (y1 - o.1) * dx) / den;
                (t > 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
            })
            .min_by(f64::total_cmp)
    }

    fn scan_at(pose: &Pose2, walls: &[Wall]) -> LaserScan {
        let n = 361;
        let angle_min = -std::f64::consts::FRAC_PI_2;
        let angle_increment = std::f64::consts::PI / (n - 1) as f64;
        let ranges = (0..n)
            .map(|k| {
                let a = pose.theta + angle_min + angle_increment * k as f64;
                cast((pose.x, pose.y), a, walls).map_or(f32::INFINITY, |r| r as f32)
            })
            .collect();
        LaserScan {
            timestamp: 0.0,
            angle_min,
            angle_increment,
            ranges,
            sensor_pose_in_map: *pose,
            odom_pose: None,
        }
    }

    fn settings() -> IcpSettings {
        IcpSettings {
            max_distance: 0.2,
            kernel: 0.02,
            max_shift_m: 0.25,
            max_turn_rad: 0.1,
        }
    }

    /// A 10 m × 6 m room with a box in it.
    pub(crate) fn room() -> Vec<Wall> {
        let mut w = vec![
            ((-2.0, -3.0), (8.0, -3.0)),
            ((8.0, -3.0), (8.0, 3.0)),
            ((8.0, 3.0), (-2.0, 3.0)),
            ((-2.0, 3.0), (-2.0, -3.0)),
        ];
        w.extend([
            ((3.0, 0.5), (4.0, 0.5)),
            ((4.0, 0.5), (4.0, 1.5)),
            ((4.0, 1.5), (3.0, 1.5)),
            ((3.0, 1.5), (3.0, 0.5)),
        ]);
        w
    }

    #[test]
    fn recovers_a_known_motion_from_a_rough_guess() {
        let walls = room();
        let a = Pose2::new(0.0, 0.0, 0.1);
        let b = Pose2::new(0.35, 0.04, 0.2);
        let sa = scan_at(&a, &walls);
        let reference = ReferenceScan::new(&sa.end_points_in_sensor(0.1, 20.0), &a);
        let sb = scan_at(&b, &walls);
        let guess = Pose2::new(b.x + 0.04, b.y - 0.03, b.theta + 0.02);
        let r = reference
            .refine(&sb.end_points_in_sensor(0.1, 20.0), &guess, &settings())
            .expect("converges");
        assert!(
            (r.pose.x - b.x).hypot(r.pose.y - b.y) < 0.002,
            "{:?}",
            r.pose
        );
        assert!((r.pose.theta - b.theta).abs() < 0.001, "{:?}", r.pose);
        assert!(r.rms < 0.005 && r.matched > 200, "{r:?}");
    }

    #[test]
    fn no_reference_and_strays_give_none() {
        let walls = room();
        let a = Pose2::new(0.0, 0.0, 0.0);
        let pts = scan_at(&a, &walls).end_points_in_sensor(0.1, 20.0);
        let empty = ReferenceScan::default();
        assert!(empty.refine(&pts, &a, &settings()).is_none());
        let reference = ReferenceScan::new(&pts, &a);
        let tight = IcpSettings {
            max_shift_m: 0.01,
            ..settings()
        };
        // The guess is 5 cm off: the fix moves it further than the limit allows.
        assert!(
            reference
                .refine(&pts, &Pose2::new(0.05, 0.0, 0.0), &tight)
                .is_none()
        );
        let nan = Pose2::new(f64::NAN, 0.0, 0.0);
        assert!(reference.refine(&pts, &nan, &settings()).is_none());
    }
}

//! Loop-closure search: one scan against a likelihood field made from older scans, by
//! branch-and-bound correlative matching (Olson 2009, "Real-time correlative scan matching"; the
//! bound of Hess et al. 2016, "Real-time loop closure in 2D LIDAR SLAM", Cartographer), then a
//! sub-cell refinement.
//!
//! The field is a grid of `resolution` cells whose value is `exp(−d²/2σ²)` for the distance `d` from
//! the cell centre to the nearest end point of the older scans (0 beyond 3σ). A pose scores the mean
//! value under the scan's end points, in [0, 1]. The search is exhaustive in effect over a window
//! of translations (in steps of one cell) and headings (in steps small enough that the farthest
//! point moves by at most one cell), but explores it as a tree: for each heading the translations
//! are split in squares of 2^h cells, and a square is bounded by the field max-pooled over 2^h × 2^h
//! cells (precomputed per depth), which is at least the score of any translation inside it. A square
//! whose bound is below the best complete score found so far is never opened. The answer is the
//! exact optimum of the discretised problem; Levenberg–Marquardt on the bilinearly interpolated
//! field then refines it below a cell.

use crate::mapping::geometry::{Pose2, normalize_angle};

use super::grid::floor_i32;

/// The likelihood field of a set of end points, with its max-pooled copies for the bound.
#[derive(Clone, Debug)]
pub struct LikelihoodField {
    resolution: f64,
    /// Cell index of the first column / row of the tables.
    i0: i32,
    j0: i32,
    width: i32,
    height: i32,
    /// `levels[h][(j − j0)·width + (i − i0)]` = max of level 0 over `[i, i + 2^h) × [j, j + 2^h)`.
    levels: Vec<Vec<f32>>,
}

/// Buffers a run of field builds reuses: a search's field is a few hundred thousand cells per
/// level, and allocating them afresh for every search made page faults a tenth of `graph` mode's
/// time on mit-csail.clf.
#[derive(Debug, Default)]
pub struct FieldScratch {
    nearest_d2: Vec<f64>,
    rows: Vec<f32>,
    /// Level tables of fields given back with [`LikelihoodField::recycle`].
    spare: Vec<Vec<f32>>,
}

/// A copy starts empty: the buffers hold nothing worth copying.
impl Clone for FieldScratch {
    fn clone(&self) -> Self {
        Self::default()
    }
}

/// The outcome of a search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosureMatch {
    /// Best sensor pose in the field's frame.
    pub pose: Pose2,
    /// Mean field value under the points at that pose (after refinement, interpolated), in [0, 1].
    pub score: f64,
    /// Score of the discretised optimum the refinement started from.
    pub search_score: f64,
    /// Gauss–Newton curvature of the refined cost `1/N Σ (1 − M)²` (x, y, θ): how sharply the
    /// field pins each direction. A corridor pins across it, hardly along it.
    pub curvature: [[f64; 3]; 3],
}

impl LikelihoodField {
    /// The field of `points_in_map` (end points of older scans in the map frame), `sigma_m` wide,
    /// with max-pooled levels for windows of up to 2^`depth` cells. `None` without points or when the
    /// points span more than `max_cells` cells (a runaway extent).
    pub fn new(
        points_in_map: &[(f64, f64)],
        resolution: f64,
        sigma_m: f64,
        depth: u32,
        max_cells: usize,
    ) -> Option<Self> {
        Self::new_in(
            points_in_map,
            resolution,
            sigma_m,
            depth,
            max_cells,
            &mut FieldScratch::default(),
        )
    }

    /// [`Self::new`] with buffers from `scratch` (the same field).
    pub fn new_in(
        points_in_map: &[(f64, f64)],
        resolution: f64,
        sigma_m: f64,
        depth: u32,
        max_cells: usize,
        scratch: &mut FieldScratch,
    ) -> Option<Self> {
        if points_in_map.is_empty()
            || !(resolution.is_finite() && resolution > 0.0)
            || !(sigma_m.is_finite() && sigma_m > 0.0)
        {
            return None;
        }
        let inv = 1.0 / resolution;
        let reach = (3.0 * sigma_m * inv).ceil() as i32;
        let pad = (1i32 << depth.min(12)) - 1;
        let (mut lo_i, mut lo_j, mut hi_i, mut hi_j) = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
        for &(x, y) in points_in_map {
            let (u, v) = (x * inv, y * inv);
            if !(u.abs() < 1e8 && v.abs() < 1e8) {
                continue;
            }
            let (i, j) = (floor_i32(u), floor_i32(v));
            lo_i = lo_i.min(i);
            lo_j = lo_j.min(j);
            hi_i = hi_i.max(i);
            hi_j = hi_j.max(j);
        }
        if lo_i > hi_i {
            return None;
        }
        // Room for the kernel on both sides, and on the low side for the max-pool squares that start
        // before the first cell.
        let i0 = lo_i - reach - pad;
        let j0 = lo_j - reach - pad;
        let width = hi_i + reach - i0 + 1;
        let height = hi_j + reach - j0 + 1;
        let cells = (width as usize).checked_mul(height as usize)?;
        if cells > max_cells {
            return None;
        }
        let two_s2 = 2.0 * sigma_m * sigma_m;
        // Kernel values by squared cell offset from the point's cell centre are not exact (the point
        // is anywhere in its cell), so evaluate the true distance for each cell of the stamp. A
        // cell's value is the largest kernel over the points, and the kernel (rounded to f32 too)
        // falls with the distance: keeping the nearest point's squared distance and taking one
        // exponential per cell at the end gives the same values with far fewer exponentials.
        let nearest_d2 = &mut scratch.nearest_d2;
        nearest_d2.clear();
        nearest_d2.resize(cells, f64::INFINITY);
        let limit = 9.0 * sigma_m * sigma_m;
        let mut dx2: Vec<f64> = Vec::with_capacity((2 * reach + 1) as usize);
        for &(x, y) in points_in_map {
            let (u, v) = (x * inv, y * inv);
            if !(u.abs() < 1e8 && v.abs() < 1e8) {
                continue;
            }
            let (ci, cj) = (floor_i32(u), floor_i32(v));
            // The squared x distances of the stamp's columns, once per point rather than per cell
            // (the same operations, so the same bits).
            dx2.clear();
            dx2.extend((-reach..=reach).map(|di| {
                let cx = (f64::from(ci + di) + 0.5) * resolution;
                (cx - x) * (cx - x)
            }));
            for dj in -reach..=reach {
                let j = cj + dj;
                let cy = (f64::from(j) + 0.5) * resolution;
                let dy2 = (cy - y) * (cy - y);
                let row = ((j - j0) * width + (ci - reach - i0)) as usize;
                let Some(cells) = nearest_d2.get_mut(row..row + dx2.len()) else {
                    continue;
                };
                for (c, &dx2) in cells.iter_mut().zip(&dx2) {
                    let d2 = dx2 + dy2;
                    if d2 <= limit && d2 < *c {
                        *c = d2;
                    }
                }
            }
        }
        // Cells no point reaches stay at infinity: exp(-inf) = 0.
        let mut base = scratch.spare.pop().unwrap_or_default();
        base.clear();
        base.extend(nearest_d2.iter().map(|&d2| {
            if d2.is_finite() {
                (-d2 / two_s2).exp() as f32
            } else {
                0.0
            }
        }));
        let mut levels = vec![base];
        let w = width as usize;
        for h in 1..=depth.min(12) {
            let Some(prev) = levels.last() else {
                break;
            };
            let mut next = scratch.spare.pop().unwrap_or_default();
            max_pool(prev, w, 1usize << (h - 1), &mut scratch.rows, &mut next);
            levels.push(next);
        }
        Some(Self {
            resolution,
            i0,
            j0,
            width,
            height,
            levels,
        })
    }

    /// Cell size, metres.
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// Gives the field's tables back to `scratch` for the next [`Self::new_in`].
    pub fn recycle(self, scratch: &mut FieldScratch) {
        scratch.spare.extend(self.levels);
    }

    /// Deepest max-pooled level.
    pub fn depth(&self) -> u32 {
        (self.levels.len() as u32).saturating_sub(1)
    }

    /// Value of a cell at a level, 0 outside.
    #[inline(always)]
    fn value(&self, level: &[f32], i: i32, j: i32) -> f32 {
        let (a, b) = (i.wrapping_sub(self.i0), j.wrapping_sub(self.j0));
        if a < 0 || b < 0 || a >= self.width || b >= self.height {
            return 0.0;
        }
        level
            .get((b * self.width + a) as usize)
            .copied()
            .unwrap_or(0.0)
    }

    /// Bicubic (Catmull–Rom) interpolation between cell centres of the base level, with its
    /// gradient per metre. Bilinear interpolation would put every maximum on a cell centre (it is
    /// piecewise linear), which biases a match by up to half a cell; the cubic peaks where the
    /// sampled ridge does.
    pub fn interpolate(&self, x_in_map: f64, y_in_map: f64) -> (f64, f64, f64) {
        let Some(level) = self.levels.first() else {
            return (0.0, 0.0, 0.0);
        };
        let inv = 1.0 / self.resolution;
        let u = x_in_map * inv - 0.5;
        let v = y_in_map * inv - 0.5;
        let (i, j) = (floor_i32(u), floor_i32(v));
        let (wu, du) = cubic_weights(u - f64::from(i));
        let (wv, dv) = cubic_weights(v - f64::from(j));
        let (mut value, mut grad_u, mut grad_v) = (0.0, 0.0, 0.0);
        for (b, (&wb, &db)) in wv.iter().zip(&dv).enumerate() {
            let (mut row, mut row_du) = (0.0, 0.0);
            for (a, (&wa, &da)) in wu.iter().zip(&du).enumerate() {
                let m = f64::from(self.value(level, i + a as i32 - 1, j + b as i32 - 1));
                row += wa * m;
                row_du += da * m;
            }
            value += wb * row;
            grad_u += wb * row_du;
            grad_v += db * row;
        }
        (value, grad_u * inv, grad_v * inv)
    }

    /// Mean interpolated value under sensor-frame `points` at `pose`.
    pub fn score(&self, points: &[(f64, f64)], pose: &Pose2) -> f64 {
        if points.is_empty() {
            return 0.0;
        }
        let (s, c) = pose.theta.sin_cos();
        let total: f64 = points
            .iter()
            .map(|&(px, py)| {
                self.interpolate(pose.x + c * px - s * py, pose.y + s * px + c * py)
                    .0
            })
            .sum();
        total / points.len() as f64
    }

    /// Branch-and-bound search of sensor-frame `points` around `center`: translations within
    /// ±`linear_window_m`, headings within ±`angular_window_rad`. Returns the best discretised pose if
    /// it scores at least `min_score`, refined below a cell.
    pub fn search(
        &self,
        points: &[(f64, f64)],
        center: &Pose2,
        linear_window_m: f64,
        angular_window_rad: f64,
        min_score: f64,
    ) -> Option<ClosureMatch> {
        if points.is_empty() || !center.is_finite() {
            return None;
        }
        let res = self.resolution;
        let inv = 1.0 / res;
        let n_lin = (linear_window_m.max(0.0) * inv).ceil().min(4096.0) as i32;
        let d_max = points
            .iter()
            .map(|&(x, y)| x.hypot(y))
            .fold(0.0f64, f64::max)
            .max(res);
        // The farthest point moves by at most one cell between neighbouring headings.
        let step = (1.0 - res * res / (2.0 * d_max * d_max))
            .clamp(-1.0, 1.0)
            .acos()
            .max(1e-4);
        let n_ang = (angular_window_rad.max(0.0) / step).ceil().min(2000.0) as i32;
        let depth = self.depth().min(12);
        let top = 1i32 << depth;
        // Discretised scans: the cells of the points for each heading at the window's centre.
        let scans: Vec<(f64, Vec<(i32, i32)>)> = (-n_ang..=n_ang)
            .map(|k| {
                let theta = center.theta + f64::from(k) * step;
                let (s, c) = theta.sin_cos();
                let cells = points
                    .iter()
                    .map(|&(px, py)| {
                        (
                            floor_i32((center.x + c * px - s * py) * inv),
                            floor_i32((center.y + s * px + c * py) * inv),
                        )
                    })
                    .collect();
                (theta, cells)
            })
            .collect();
        let n = points.len() as f32;
        let score_at = |scan: usize, x: i32, y: i32, h: u32| -> f32 {
            let (Some(level), Some((_, cells))) = (self.levels.get(h as usize), scans.get(scan))
            else {
                return 0.0;
            };
            let total: f32 = cells
                .iter()
                .map(|&(i, j)| self.value(level, i + x, j + y))
                .sum();
            total / n
        };
        let mut roots: Vec<Candidate> = Vec::new();
        for scan in 0..scans.len() {
            let mut x = -n_lin;
            while x <= n_lin {
                let mut y = -n_lin;
                while y <= n_lin {
                    roots.push(Candidate {
                        scan,
                        x,
                        y,
                        score: score_at(scan, x, y, depth),
                    });
                    y += top;
                }
                x += top;
            }
        }
        let mut best = Candidate {
            scan: 0,
            x: 0,
            y: 0,
            score: min_score as f32,
        };
        let mut found = false;
        branch(&mut roots, depth, n_lin, &score_at, &mut best, &mut found);
        if !found {
            return None;
        }
        let theta = scans.get(best.scan)?.0;
        let start = Pose2::new(
            center.x + f64::from(best.x) * res,
            center.y + f64::from(best.y) * res,
            normalize_angle(theta),
        );
        let (pose, curvature) = self.refine(points, &start);
        let score = self.score(points, &pose);
        // The refinement only polishes: if it wandered to something worse, keep the grid answer.
        let (pose, score) = if score >= self.score(points, &start) {
            (pose, score)
        } else {
            (start, self.score(points, &start))
        };
        Some(ClosureMatch {
            pose,
            score,
            search_score: f64::from(best.score),
            curvature,
        })
    }

    /// Levenberg–Marquardt on `1/N Σ (1 − M(T sᵢ))²` from `start`; returns the pose and the
    /// Gauss–Newton curvature `JᵀJ / N` there.
    pub fn refine(&self, points: &[(f64, f64)], start: &Pose2) -> (Pose2, [[f64; 3]; 3]) {
        let mut pose = *start;
        let mut lambda = 1e-3;
        let mut current = self.normal_equations(points, &pose);
        for _ in 0..20 {
            let (h, g, cost) = &current;
            let mut damped = *h;
            for (a, row) in damped.iter_mut().enumerate() {
                row[a] += lambda * h[a][a].max(1e-9);
            }
            let Some(d) = super::matcher::solve3(&damped, g) else {
                break;
            };
            let candidate = Pose2::new(
                pose.x + d[0],
                pose.y + d[1],
                normalize_angle(pose.theta + d[2]),
            );
            let next = self.normal_equations(points, &candidate);
            if next.2 < *cost {
                pose = candidate;
                current = next;
                lambda = (lambda * 0.25).max(1e-7);
                if d[0].hypot(d[1]) < 1e-5 && d[2].abs() < 1e-6 {
                    break;
                }
            } else {
                lambda *= 8.0;
                if lambda > 1e4 {
                    break;
                }
            }
        }
        (pose, current.0)
    }

    fn normal_equations(
        &self,
        points: &[(f64, f64)],
        pose: &Pose2,
    ) -> ([[f64; 3]; 3], [f64; 3], f64) {
        let (s, c) = pose.theta.sin_cos();
        let mut h = [[0.0f64; 3]; 3];
        let mut g = [0.0f64; 3];
        let mut cost = 0.0;
        for &(px, py) in points {
            let wx = pose.x + c * px - s * py;
            let wy = pose.y + s * px + c * py;
            let (m, dmx, dmy) = self.interpolate(wx, wy);
            let j = [dmx, dmy, dmx * (-s * px - c * py) + dmy * (c * px - s * py)];
            let r = 1.0 - m;
            cost += r * r;
            for ((row, ga), ja) in h.iter_mut().zip(g.iter_mut()).zip(j) {
                *ga += ja * r;
                for (hab, jb) in row.iter_mut().zip(j) {
                    *hab += ja * jb;
                }
            }
        }
        let inv_n = 1.0 / points.len().max(1) as f64;
        for (row, ga) in h.iter_mut().zip(g.iter_mut()) {
            *ga *= inv_n;
            for v in row.iter_mut() {
                *v *= inv_n;
            }
        }
        (h, g, cost * inv_n)
    }
}

/// One max-pooled level: each cell takes the largest of the `s`-apart square of four cells that it
/// is the low corner of in `prev` (a `width`-wide row-major grid), with 0 beyond the grid. Done as
/// two passes (along rows, then between rows) over whole rows, which the compiler vectorises (with
/// the stamping, the per-cell form was 13 % of `graph` mode's time on mit-csail.clf). Max is exact,
/// so the values are the same. The level goes into `next`; `rows` holds the first pass.
fn max_pool(prev: &[f32], width: usize, s: usize, rows: &mut Vec<f32>, next: &mut Vec<f32>) {
    rows.clear();
    next.clear();
    if width == 0 {
        return;
    }
    for row in prev.chunks_exact(width) {
        let split = width.saturating_sub(s);
        let (head, tail) = row.split_at(split);
        rows.extend(
            head.iter()
                .zip(row.get(s..).unwrap_or_default())
                .map(|(&a, &b)| a.max(b)),
        );
        // The last `s` cells' partners lie beyond the row, where the field is 0, and no value is
        // below 0: they keep their own.
        rows.extend_from_slice(tail);
    }
    let shift = s.saturating_mul(width).min(rows.len());
    let (lower, last) = rows.split_at(rows.len() - shift);
    next.extend(lower.iter().zip(&rows[shift..]).map(|(&a, &b)| a.max(b)));
    next.extend_from_slice(last);
}

/// Catmull–Rom weights of the samples at −1, 0, 1, 2 for a fraction `t` in [0, 1), and their
/// derivatives in `t`.
fn cubic_weights(t: f64) -> ([f64; 4], [f64; 4]) {
    let (t2, t3) = (t * t, t * t * t);
    (
        [
            0.5 * (-t3 + 2.0 * t2 - t),
            0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
            0.5 * (-3.0 * t3 + 4.0 * t2 + t),
            0.5 * (t3 - t2),
        ],
        [
            0.5 * (-3.0 * t2 + 4.0 * t - 1.0),
            0.5 * (9.0 * t2 - 10.0 * t),
            0.5 * (-9.0 * t2 + 8.0 * t + 1.0),
            0.5 * (3.0 * t2 - 2.0 * t),
        ],
    )
}

/// A square of translations at one heading, with its bound (or exact score at depth 0).
#[derive(Clone, Copy, Debug)]
struct Candidate {
    scan: usize,
    x: i32,
    y: i32,
    score: f32,
}

/// Depth-first branch and bound over `candidates` at `depth`.
fn branch(
    candidates: &mut [Candidate],
    depth: u32,
    n_lin: i32,
    score_at: &dyn Fn(usize, i32, i32, u32) -> f32,
    best: &mut Candidate,
    found: &mut bool,
) {
    candidates.sort_unstable_by(|a, b| b.score.total_cmp(&a.score));
    for c in candidates.iter() {
        if c.score <= best.score {
            break;
        }
        if depth == 0 {
            *best = *c;
            *found = true;
            continue;
        }
        let half = 1i32 << (depth - 1);
        let mut children: Vec<Candidate> = Vec::with_capacity(4);
        for (dx, dy) in [(0, 0), (half, 0), (0, half), (half, half)] {
            let (x, y) = (c.x + dx, c.y + dy);
            if x > n_lin || y > n_lin {
                continue;
            }
            children.push(Candidate {
                scan: c.scan,
                x,
                y,
                score: score_at(c.scan, x, y, depth - 1),
            });
        }
        branch(&mut children, depth - 1, n_lin, score_at, best, found);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_takes_the_largest_of_each_square_with_zero_beyond_the_grid() {
        // A per-cell reference, as the pyramid was first built.
        fn reference(prev: &[f32], width: usize, s: usize) -> Vec<f32> {
            let height = prev.len() / width;
            let at = |i: usize, j: usize| {
                if i < width && j < height {
                    prev[j * width + i]
                } else {
                    0.0
                }
            };
            let mut out = vec![0.0; prev.len()];
            for j in 0..height {
                for i in 0..width {
                    out[j * width + i] = at(i, j)
                        .max(at(i + s, j))
                        .max(at(i, j + s))
                        .max(at(i + s, j + s));
                }
            }
            out
        }
        // Deterministic values in [0, 1), some exactly 0.
        let mut state = 12345u32;
        for (width, height) in [(1usize, 1usize), (3, 5), (7, 2), (16, 16), (33, 9)] {
            let prev: Vec<f32> = (0..width * height)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    let v = (state >> 8) as f32 / (1u32 << 24) as f32;
                    if v < 0.2 { 0.0 } else { v }
                })
                .collect();
            for s in [1usize, 2, 4, 8, 64] {
                let (mut rows, mut next) = (Vec::new(), vec![9.0; 3]);
                max_pool(&prev, width, s, &mut rows, &mut next);
                assert_eq!(
                    next,
                    reference(&prev, width, s),
                    "{width}×{height}, s = {s}"
                );
            }
        }
        let (mut rows, mut next) = (Vec::new(), vec![1.0]);
        max_pool(&[], 0, 1, &mut rows, &mut next);
        assert!(next.is_empty());
    }

    /// End points along the walls of an L-shaped room with a few pillars, every 2 cm.
    fn room_points() -> Vec<(f64, f64)> {
        let segs = [
            ((0.0, 0.0), (10.0, 0.0)),
            ((10.0, 0.0), (10.0, 4.0)),
            ((10.0, 4.0), (4.0, 4.0)),
            ((4.0, 4.0), (4.0, 9.0)),
            ((4.0, 9.0), (0.0, 9.0)),
            ((0.0, 9.0), (0.0, 0.0)),
            ((6.0, 1.5), (6.5, 2.0)),
            ((1.5, 6.0), (2.0, 6.0)),
        ];
        let mut out = Vec::new();
        for ((x1, y1), (x2, y2)) in segs {
            let (x1, x2): (f64, f64) = (x1, x2);
            let len: f64 = (x2 - x1).hypot(y2 - y1);
            let n = (len / 0.02).ceil() as usize;
            for k in 0..=n {
                let t = k as f64 / n as f64;
                out.push((x1 + t * (x2 - x1), y1 + t * (y2 - y1)));
            }
        }
        out
    }

    /// The room's points seen from `pose`, in the sensor frame (all of them: no occlusion needed
    /// for the field test), every `stride`-th.
    fn points_from(pose: &Pose2, stride: usize) -> Vec<(f64, f64)> {
        let inv = pose.inverse();
        room_points()
            .into_iter()
            .step_by(stride)
            .map(|(x, y)| inv.transform_point(x, y))
            .collect()
    }

    #[test]
    fn branch_and_bound_finds_a_far_off_pose_and_refines_it() {
        let field = LikelihoodField::new(&room_points(), 0.05, 0.05, 6, 10_000_000).unwrap();
        let truth = Pose2::new(2.03, 2.51, 0.37);
        let pts = points_from(&truth, 7);
        // Start 1.2 m and 8° away.
        let guess = Pose2::new(truth.x + 0.9, truth.y - 0.8, truth.theta + 0.14);
        let m = field.search(&pts, &guess, 1.5, 0.2, 0.5).unwrap();
        let e = truth.between(&m.pose);
        assert!(
            e.x.hypot(e.y) < 0.01 && e.theta.abs() < 0.003,
            "error {e:?} {m:?}"
        );
        assert!(m.score > 0.9, "{m:?}");
        // The bound never prunes the optimum: same answer as an exhaustive search of the same grid.
        let plain = LikelihoodField::new(&room_points(), 0.05, 0.05, 0, 10_000_000).unwrap();
        let exhaustive = plain.search(&pts, &guess, 1.5, 0.2, 0.5).unwrap();
        assert!(
            (exhaustive.search_score - m.search_score).abs() < 1e-5,
            "{exhaustive:?} vs {m:?}"
        );
    }

    #[test]
    fn a_window_that_misses_the_pose_finds_nothing_good() {
        let field = LikelihoodField::new(&room_points(), 0.05, 0.05, 5, 10_000_000).unwrap();
        let truth = Pose2::new(2.0, 2.5, 0.4);
        let pts = points_from(&truth, 5);
        let far = Pose2::new(7.5, 2.0, 0.4);
        assert!(field.search(&pts, &far, 0.5, 0.05, 0.8).is_none());
        // A runaway extent is refused.
        assert!(
            LikelihoodField::new(&[(0.0, 0.0), (1e4, 1e4)], 0.05, 0.05, 5, 1_000_000).is_none()
        );
        assert!(LikelihoodField::new(&[], 0.05, 0.05, 5, 1_000_000).is_none());
    }

    #[test]
    fn a_corridor_pins_across_and_not_along() {
        // Two long parallel walls.
        let mut pts = Vec::new();
        for k in 0..1000 {
            let x = f64::from(k) * 0.02;
            pts.push((x, 0.0));
            pts.push((x, 2.0));
        }
        let field = LikelihoodField::new(&pts, 0.05, 0.05, 4, 10_000_000).unwrap();
        let truth = Pose2::new(10.0, 1.0, 0.0);
        let scan: Vec<(f64, f64)> = pts
            .iter()
            .filter(|p| (p.0 - 10.0).abs() < 3.0)
            .step_by(3)
            .map(|&(x, y)| truth.inverse().transform_point(x, y))
            .collect();
        let (_, c) = field.refine(&scan, &Pose2::new(10.0, 1.01, 0.0));
        assert!(
            c[1][1] > 100.0 * c[0][0].max(1e-9),
            "across {} along {}: {c:?}",
            c[1][1],
            c[0][0]
        );
    }
}

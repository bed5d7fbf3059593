//! Scan-to-map matching in two stages.
//!
//! 1. A correlative search (Olson 2009, "Real-time correlative scan matching") around each initial
//!    guess on one coarse level: headings within ±`search_angle`, optionally translations; the best
//!    score wins. It finds the basin when the odometry's turn is several degrees off.
//! 2. Multi-resolution Levenberg–Marquardt on bilinearly interpolated occupancy probability (the cost
//!    of Kohlbrecher et al. 2011, "A flexible and scalable SLAM system with full 3D motion
//!    estimation", hector_mapping), regularised towards the search result as in Cartographer's Ceres
//!    scan matcher. Cost over the sensor pose ξ = (x, y, θ) in the map frame, at each level from the
//!    coarsest to the finest:
//!
//! ```text
//! E(ξ) = 1/N · Σᵢ (1 − M(T_ξ · sᵢ))²  +  w_t² · |t − t₀|²  +  w_θ² · (θ − θ₀)²
//! ```
//!
//! where `sᵢ` are the scan end points in the sensor frame, `T_ξ` maps them to the map frame, `M` is
//! the level's occupancy probability interpolated bilinearly between cell centres (on `graph`'s
//! coarse levels, the likelihood field of the end points: [`ScanMatcher::for_local_map`]), and
//! `(t₀, θ₀)` the search result. Each step solves the damped 3×3 normal equations and is kept
//! only if it lowers `E`; coarse levels widen the basin (a level of cell size `r` pulls from about
//! `r` away), the finest gives the precision.

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::grid::CellIndex;
use crate::mapping::scan::LaserScan;

use super::grid::{LOG_ODDS_SCALE, ProbGrid, UpdateModel, cell_at, floor_i32};
use super::{ScanMatchConfig, ScanMatchError};

/// Result of matching one scan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchResult {
    /// Sensor pose in the map frame that best explains the scan.
    pub pose: Pose2,
    /// Mean interpolated occupancy probability of the end points at the finest level, in [0, 1]:
    /// near 1 when every point lands on a wall the map already knows.
    pub score: f64,
    /// Gauss–Newton steps taken over all levels.
    pub iterations: usize,
    /// How firmly the scan pins the translation, at the finest level: `JᵀJ` of the map term over
    /// (x, y) in the map frame, summed over the end points, heading marginalised out (Schur
    /// complement). Its eigenvectors are the directions the scan constrains most and least: along
    /// a corridor, the second eigenvalue is near zero; fewer or shorter beams make both smaller.
    pub translation_information: [[f64; 2]; 2],
}

/// The numbers of one match that may differ from scan to scan (the `graph` mode sizes them from
/// the odometry's expected error of the step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tuning {
    /// See [`ScanMatchConfig::translation_weight`].
    pub translation_weight: f64,
    /// See [`ScanMatchConfig::rotation_weight`].
    pub rotation_weight: f64,
    /// See [`ScanMatchConfig::search_translation`].
    pub search_translation: f64,
    /// The correlative search's motion prior, if any (see
    /// [`ScanMatchConfig::search_prior_weight`]).
    pub prior: Option<SearchPrior>,
}

/// A Gaussian motion prior on the correlative search: a pose `z` expected errors from the
/// candidate it searches around scores `exp(−weight·z²/2)` times what the map gives it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchPrior {
    /// Expected translation error, metres (> 0).
    pub sigma_m: f64,
    /// Expected heading error, radians (> 0).
    pub sigma_rad: f64,
    /// `κ`.
    pub weight: f64,
}

impl SearchPrior {
    /// The factor for an offset of `d` from the candidate with standard deviation `sigma`.
    fn factor(&self, d: f64, sigma: f64) -> f64 {
        (-0.5 * self.weight * (d / sigma).powi(2)).exp()
    }
}

impl Tuning {
    /// The configured numbers.
    pub fn of(config: &ScanMatchConfig) -> Self {
        Self {
            translation_weight: config.translation_weight,
            rotation_weight: config.rotation_weight,
            search_translation: config.search_translation,
            prior: None,
        }
    }
}

/// The matcher: its multi-resolution occupancy map and the Gauss–Newton search.
#[derive(Clone, Debug)]
pub struct ScanMatcher {
    config: ScanMatchConfig,
    /// `levels[0]` is the finest, each next one twice as coarse.
    levels: Vec<ProbGrid>,
    inserted_scans: u64,
    last_insert_pose: Option<Pose2>,
}

impl ScanMatcher {
    /// A matcher with an empty map, occupancy on every level (`scan-match` mode).
    pub fn new(config: ScanMatchConfig) -> Result<Self, ScanMatchError> {
        Self::with_fields_from(config, u32::MAX)
    }

    /// A matcher for `graph`'s local maps: from level `local_field_from_level` up, a likelihood
    /// field of the end points instead of occupancy
    /// (see [`ScanMatchConfig::local_field_from_level`]).
    pub fn for_local_map(config: ScanMatchConfig) -> Result<Self, ScanMatchError> {
        Self::with_fields_from(config, config.local_field_from_level)
    }

    fn with_fields_from(config: ScanMatchConfig, first_field: u32) -> Result<Self, ScanMatchError> {
        config.validate()?;
        let model = UpdateModel {
            hit: fixed_point(config.hit_log_odds),
            miss: -fixed_point(config.miss_log_odds),
            clamp_free: fixed_point(config.min_log_odds),
            clamp_occupied: fixed_point(config.max_log_odds),
        };
        let levels = (0..config.levels)
            .map(|k| {
                let resolution = config.resolution * f64::from(1u32 << k);
                if k >= first_field {
                    return ProbGrid::likelihood_field(resolution, config.local_field_sigma_cells);
                }
                let track_birth = config.relocalize_every > 0 && k == config.search_level;
                ProbGrid::new(resolution, model, track_birth)
            })
            .collect();
        Ok(Self {
            config,
            levels,
            inserted_scans: 0,
            last_insert_pose: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ScanMatchConfig {
        &self.config
    }

    /// Scans inserted into the matcher's map so far.
    pub fn inserted_scans(&self) -> u64 {
        self.inserted_scans
    }

    /// Tiles allocated over all levels (memory: about 10 bytes per cell, 4096 cells per tile).
    pub fn tile_count(&self) -> usize {
        self.levels.iter().map(ProbGrid::tile_count).sum()
    }

    /// The end points of the beams usable for matching, in the sensor frame: finite ranges in
    /// `[min_range, max_range)` (see [`LaserScan::end_points_in_sensor`]).
    pub fn points_in_sensor(&self, scan: &LaserScan) -> Vec<(f64, f64)> {
        scan.end_points_in_sensor(self.config.min_range, self.config.max_range)
    }

    /// Aligns sensor-frame points to the map. `candidates` are initial guesses (the odometry
    /// prediction first, then alternatives such as a constant-velocity guess): the correlative
    /// search runs around each and the best-scoring result is refined by Gauss–Newton, regularised
    /// towards that search result. `None` when no candidate is usable (non-finite, or outside the
    /// addressable grid).
    pub fn match_points(&self, points: &[(f64, f64)], candidates: &[Pose2]) -> Option<MatchResult> {
        self.match_points_tuned(points, candidates, &Tuning::of(&self.config))
    }

    /// [`ScanMatcher::match_points`] with per-match numbers.
    pub fn match_points_tuned(
        &self,
        points: &[(f64, f64)],
        candidates: &[Pose2],
        tuning: &Tuning,
    ) -> Option<MatchResult> {
        let first = candidates.iter().find(|c| c.is_finite())?;
        if points.is_empty() {
            return None;
        }
        let radius = self.config.max_range + self.config.max_correction_m;
        let mut pose = *first;
        if self.config.search_angle > 0.0 {
            let level = self
                .levels
                .get(self.config.search_level as usize)
                .or(self.levels.last())?;
            // The search only has to find the basin: an even subsample of the points will do.
            let sparse = subsample(points, self.config.search_points);
            let t_step = 2.0 * self.config.resolution;
            let mut searched: Vec<Pose2> = Vec::with_capacity(candidates.len());
            let mut best: Option<(f64, Pose2)> = None;
            for c in candidates.iter().filter(|c| c.is_finite()) {
                // A candidate within half a search step of one already searched adds nothing.
                let near = |d: &Pose2| {
                    (d.x - c.x).hypot(d.y - c.y) < 0.5 * t_step
                        && normalize_angle(d.theta - c.theta).abs()
                            < 0.5 * self.config.search_angle_step
                };
                if searched.iter().any(near) {
                    continue;
                }
                searched.push(*c);
                let Some(window) = level.window(c.x, c.y, radius + 2.0 * level.resolution()) else {
                    continue;
                };
                let found = self.correlative_search(level, &window, &sparse, c, tuning);
                if best.is_none_or(|b| found.0 > b.0) {
                    best = Some(found);
                }
            }
            pose = best?.1;
        }
        let (pose, iterations) = self.refine(points, &pose, self.levels.len(), tuning)?;
        let finest = self.levels.first()?;
        let window = finest.window(
            pose.x,
            pose.y,
            self.config.max_range + 2.0 * finest.resolution(),
        )?;
        let (s, c) = pose.theta.sin_cos();
        let mut total = 0.0;
        let mut h = [[0.0f64; 3]; 3];
        for &(px, py) in points {
            let (m, dmx, dmy) =
                finest.interpolate(&window, pose.x + c * px - s * py, pose.y + s * px + c * py);
            total += m;
            let j = [dmx, dmy, dmx * (-s * px - c * py) + dmy * (c * px - s * py)];
            for (row, ja) in h.iter_mut().zip(j) {
                for (hab, jb) in row.iter_mut().zip(j) {
                    *hab += ja * jb;
                }
            }
        }
        let n = points.len() as f64;
        let [[hxx, hxy, hxt], [_, hyy, hyt], [_, _, htt]] = h;
        let (gx, gy) = if htt > 1e-12 {
            (hxt / htt, hyt / htt)
        } else {
            (0.0, 0.0)
        };
        let translation_information = [
            [hxx - gx * hxt, hxy - gx * hyt],
            [hxy - gy * hxt, hyy - gy * hyt],
        ];
        Some(MatchResult {
            pose,
            score: total / n,
            iterations,
            translation_information,
        })
    }

    /// Levenberg–Marquardt from `start`, regularised towards it, over the levels below `top`
    /// (coarsest first). Returns the pose and the number of steps tried.
    fn refine(
        &self,
        points: &[(f64, f64)],
        start: &Pose2,
        top: usize,
        tuning: &Tuning,
    ) -> Option<(Pose2, usize)> {
        let radius = self.config.max_range + self.config.max_correction_m;
        let prediction = start;
        let mut pose = *start;
        let mut iterations = 0;
        for level in self.levels.iter().take(top).rev() {
            let window = level.window(
                prediction.x,
                prediction.y,
                radius + 2.0 * level.resolution(),
            )?;
            // Levenberg–Marquardt: plain Gauss–Newton on a bilinear surface overshoots and can
            // oscillate by a cell from side to side; a step is kept only if it lowers the cost.
            let mut lambda = 1e-2;
            let mut current =
                self.normal_equations(level, &window, points, &pose, prediction, tuning);
            for _ in 0..self.config.iterations {
                iterations += 1;
                let (h, g, cost) = &current;
                let mut damped = *h;
                for (a, row) in damped.iter_mut().enumerate() {
                    row[a] += lambda * h[a][a].max(1e-9);
                }
                let Some(d) = solve3(&damped, g) else {
                    break;
                };
                let candidate = Pose2::new(
                    pose.x + d[0],
                    pose.y + d[1],
                    normalize_angle(pose.theta + d[2]),
                );
                let next =
                    self.normal_equations(level, &window, points, &candidate, prediction, tuning);
                if next.2 < *cost {
                    pose = candidate;
                    current = next;
                    lambda = (lambda * 0.25).max(1e-6);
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
        }
        Some((pose, iterations))
    }

    /// Re-anchors a matched scan to the *old* map: the cells of the search level that became
    /// occupied at least `relocalize_age` scans ago. Searches headings within ±`relocalize_angle`
    /// and translations within ±`relocalize_window` (steps of the search level's cell) around `pose`;
    /// if the best candidate scores at least `relocalize_gain` times what `pose` scores against that
    /// old map, and at least `relocalize_min_score` per point, it is refined on the finer levels
    /// and returned.
    ///
    /// Why: drift accumulated on a long loop brings the robot back to known ground with an error
    /// (0.5–1 m on mit-csail.clf) beyond what the per-scan search covers; scoring only what was
    /// mapped before the loop, the one alignment that explains it stands out, and the rest of the
    /// run continues in the frame of the first visit instead of drawing a second copy of it.
    pub fn relocalize(&self, points: &[(f64, f64)], pose: &Pose2) -> Option<Pose2> {
        let cfg = &self.config;
        let top = cfg.search_level as usize;
        let level = self.levels.get(top)?;
        let born_by = level.scans_inserted().checked_sub(cfg.relocalize_age)?;
        if born_by == 0 || !pose.is_finite() || points.is_empty() {
            return None;
        }
        let sparse = subsample(points, cfg.relocalize_points);
        let res = level.resolution();
        let window = level.window(
            pose.x,
            pose.y,
            cfg.max_range + cfg.relocalize_window + 2.0 * res,
        )?;
        let inv = 1.0 / res;
        let n_a = (cfg.relocalize_angle / cfg.search_angle_step).floor() as i32;
        let n_t = (cfg.relocalize_window / res).floor() as i32;
        let mut rotated: Vec<(f64, f64)> = Vec::with_capacity(sparse.len());
        let mut current = 0.0;
        let mut best = (f64::NEG_INFINITY, *pose);
        for k in (0..=2 * n_a).map(|m| if m % 2 == 1 { (m + 1) / 2 } else { -(m / 2) }) {
            let theta = pose.theta + f64::from(k) * cfg.search_angle_step;
            let (s, c) = theta.sin_cos();
            rotated.clear();
            rotated.extend(
                sparse
                    .iter()
                    .map(|&(px, py)| (c * px - s * py, s * px + c * py)),
            );
            for ti in -n_t..=n_t {
                for tj in -n_t..=n_t {
                    let x = pose.x + f64::from(ti) * res;
                    let y = pose.y + f64::from(tj) * res;
                    let score: f64 = rotated
                        .iter()
                        .map(|&(rx, ry)| {
                            let cell = cell_at((x + rx) * inv, (y + ry) * inv);
                            f64::from(level.probability_born_by(&window, cell, born_by))
                        })
                        .sum();
                    if k == 0 && ti == 0 && tj == 0 {
                        current = score;
                    }
                    if score > best.0 {
                        best = (score, Pose2::new(x, y, normalize_angle(theta)));
                    }
                }
            }
        }
        let n = sparse.len() as f64;
        if best.0 < cfg.relocalize_min_score * n || best.0 < cfg.relocalize_gain * current {
            return None;
        }
        self.refine(points, &best.1, top, &Tuning::of(cfg))
            .map(|(p, _)| p)
    }

    /// Exhaustive search around the prediction on the coarsest level: headings within
    /// ±`search_angle` in steps of `search_angle_step`, translations within ±`search_translation` in
    /// steps of the finest cell size × 2; the score of a candidate is the sum of the occupancy
    /// probabilities of the cells its end points fall in (Olson 2009, "Real-time correlative scan
    /// matching", without the multi-resolution bound: the window is small). Ties go to the candidate
    /// nearest the prediction. Gauss–Newton then refines from the winner, so the search only has to
    /// land in the right basin; it is what recovers the heading when the odometry's turn is several
    /// degrees off.
    fn correlative_search(
        &self,
        level: &ProbGrid,
        window: &super::grid::Window,
        points: &[(f64, f64)],
        prediction: &Pose2,
        tuning: &Tuning,
    ) -> (f64, Pose2) {
        let cfg = &self.config;
        let n_a = (cfg.search_angle / cfg.search_angle_step).floor() as i32;
        let t_step = 2.0 * cfg.resolution;
        let n_t = (tuning.search_translation / t_step)
            .floor()
            .clamp(0.0, 50.0) as i32;
        let inv = 1.0 / level.resolution();
        let mut best = (f64::NEG_INFINITY, *prediction);
        let mut rotated: Vec<(f64, f64)> = Vec::with_capacity(points.len());
        // Every pose scores the same cells again and again: copy the disc they can fall in into a
        // dense patch once, when it is smaller than the lookups it saves (the tiled lookup is
        // several dependent loads; the patch read is one).
        let reach =
            points.iter().map(|&(x, y)| x.hypot(y)).fold(0.0, f64::max) + f64::from(n_t) * t_step;
        let lookups = (2 * n_a + 1) as usize * ((2 * n_t + 1) as usize).pow(2) * points.len();
        let patch = DensePatch::around(level, window, prediction, reach, lookups / 2);
        let xs: Vec<f64> = (-n_t..=n_t)
            .map(|ti| prediction.x + f64::from(ti) * t_step)
            .collect();
        let ys: Vec<f64> = (-n_t..=n_t)
            .map(|tj| prediction.y + f64::from(tj) * t_step)
            .collect();
        // A probability is at most 1 (the largest translation factor is 1, at the candidate).
        let upper_bound = points.len() as f64;
        // The prior's factor of each translation step (the same for columns and rows).
        let factors: Vec<f64> = (-n_t..=n_t)
            .map(|t| {
                tuning
                    .prior
                    .map_or(1.0, |p| p.factor(f64::from(t) * t_step, p.sigma_m))
            })
            .collect();
        let (mut cols, mut rows, mut scores): (Vec<i32>, Vec<i32>, Vec<f64>) =
            (Vec::new(), Vec::new(), Vec::new());
        // Angles in the order 0, +1, −1, +2, … so that strict improvement keeps the nearest on ties.
        for k in (0..=2 * n_a).map(|m| if m % 2 == 1 { (m + 1) / 2 } else { -(m / 2) }) {
            let heading_factor = tuning.prior.map_or(1.0, |p| {
                p.factor(f64::from(k) * cfg.search_angle_step, p.sigma_rad)
            });
            // No pose at this heading can score more than every point at probability 1 times
            // the prior's largest factor here: once that cannot beat the best, skip the heading
            // (the result is the same; with the prior most headings of a straight step go).
            if upper_bound * heading_factor <= best.0 {
                continue;
            }
            let theta = prediction.theta + f64::from(k) * cfg.search_angle_step;
            let (s, c) = theta.sin_cos();
            rotated.clear();
            rotated.extend(
                points
                    .iter()
                    .map(|&(px, py)| (c * px - s * py, s * px + c * py)),
            );
            // Points outermost: each point's columns and rows for every translation are found
            // once, and every pose's sum still adds its points in order.
            let width = (2 * n_t + 1) as usize;
            scores.clear();
            scores.resize(width * width, 0.0);
            for &(rx, ry) in &rotated {
                cols.clear();
                cols.extend(xs.iter().map(|&x| floor_i32((x + rx) * inv)));
                rows.clear();
                rows.extend(ys.iter().map(|&y| floor_i32((y + ry) * inv)));
                for (row_scores, &ci) in scores.chunks_exact_mut(width).zip(&cols) {
                    for (score, &cj) in row_scores.iter_mut().zip(&rows) {
                        let cell = CellIndex::new(ci, cj);
                        *score += f64::from(match &patch {
                            Some(p) => p.probability(cell),
                            None => level.probability(window, cell),
                        });
                    }
                }
            }
            for ((row_scores, &x), &fx) in scores.chunks_exact(width).zip(&xs).zip(&factors) {
                for ((&score, &y), &fy) in row_scores.iter().zip(&ys).zip(&factors) {
                    // The prior is separable: one factor per column, row and heading.
                    let score = score * fx * fy * heading_factor;
                    if score > best.0 {
                        best = (score, Pose2::new(x, y, normalize_angle(theta)));
                    }
                }
            }
        }
        best
    }

    /// The Gauss–Newton normal equations `(H, g)` of the cost in the module docs at `pose`, and the
    /// cost itself.
    fn normal_equations(
        &self,
        level: &ProbGrid,
        window: &super::grid::Window,
        points: &[(f64, f64)],
        pose: &Pose2,
        prediction: &Pose2,
        tuning: &Tuning,
    ) -> ([[f64; 3]; 3], [f64; 3], f64) {
        let (s, c) = pose.theta.sin_cos();
        let mut h = [[0.0f64; 3]; 3];
        let mut g = [0.0f64; 3];
        let mut cost = 0.0;
        for &(px, py) in points {
            let wx = pose.x + c * px - s * py;
            let wy = pose.y + s * px + c * py;
            let (m, dmx, dmy) = level.interpolate(window, wx, wy);
            // ∂(map point)/∂θ = (−s·px − c·py, c·px − s·py).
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
        let wt2 = tuning.translation_weight * tuning.translation_weight;
        let wr2 = tuning.rotation_weight * tuning.rotation_weight;
        for (row, ga) in h.iter_mut().zip(g.iter_mut()) {
            *ga *= inv_n;
            for hab in row.iter_mut() {
                *hab *= inv_n;
            }
        }
        let (ex, ey) = (pose.x - prediction.x, pose.y - prediction.y);
        let et = normalize_angle(pose.theta - prediction.theta);
        cost = cost * inv_n + wt2 * (ex * ex + ey * ey) + wr2 * et * et;
        h[0][0] += wt2;
        h[1][1] += wt2;
        h[2][2] += wr2;
        g[0] -= wt2 * ex;
        g[1] -= wt2 * ey;
        g[2] -= wr2 * et;
        (h, g, cost)
    }

    /// Inserts sensor-frame points seen from `pose` into every level, unless the sensor has moved less
    /// than `map_update_distance` and turned less than `map_update_angle` since the last insertion
    /// (the first scan is always inserted). Returns whether it inserted.
    pub fn insert_points(&mut self, points: &[(f64, f64)], pose: &Pose2) -> bool {
        if !pose.is_finite() {
            return false;
        }
        if let Some(last) = self.last_insert_pose {
            let d = last.between(pose);
            if d.x.hypot(d.y) < self.config.map_update_distance
                && d.theta.abs() < self.config.map_update_angle
            {
                return false;
            }
        }
        let (s, c) = pose.theta.sin_cos();
        let ends: Vec<(f64, f64)> = points
            .iter()
            .map(|&(px, py)| (pose.x + c * px - s * py, pose.y + s * px + c * py))
            .collect();
        let mut inserted = false;
        for level in &mut self.levels {
            let radius =
                self.config.max_range + (2.0 + level.insert_margin_cells()) * level.resolution();
            if let Some(mut window) = level.window(pose.x, pose.y, radius) {
                level.insert(&mut window, (pose.x, pose.y), &ends);
                inserted = true;
            }
        }
        if inserted {
            self.inserted_scans += 1;
            self.last_insert_pose = Some(*pose);
        }
        inserted
    }
}

/// An even subsample of at most `n` points (at least one).
fn subsample(points: &[(f64, f64)], n: u32) -> Vec<(f64, f64)> {
    let n = n.max(1) as usize;
    if points.len() > n {
        (0..n)
            .filter_map(|k| points.get(k * points.len() / n).copied())
            .collect()
    } else {
        points.to_vec()
    }
}

/// Log-odds in nats to the grid's fixed point (config validation keeps it in range).
fn fixed_point(nats: f64) -> i16 {
    (nats * LOG_ODDS_SCALE)
        .round()
        .clamp(1.0, f64::from(i16::MAX / 2)) as i16
}

/// Solves the symmetric 3×3 system `h·x = g` by Cramer's rule; `None` when (nearly) singular.
pub(crate) fn solve3(h: &[[f64; 3]; 3], g: &[f64; 3]) -> Option<[f64; 3]> {
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(h);
    let scale = h[0][0].abs().max(h[1][1].abs()).max(h[2][2].abs());
    if !(det.is_finite() && scale > 0.0 && det.abs() > 1e-12 * scale * scale * scale) {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = *h;
        for row in 0..3 {
            m[row][k] = g[row];
        }
        *xk = det3(&m) / det;
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// A dense copy of a square of one level's probabilities (see [`ScanMatcher::correlative_search`]).
struct DensePatch {
    /// Cell of `cells[0]`.
    origin: CellIndex,
    /// Side, cells.
    side: i32,
    cells: Vec<f32>,
}

impl DensePatch {
    /// The square of cells within `reach` metres of `centre`, if it holds at most `budget` cells.
    fn around(
        level: &ProbGrid,
        window: &super::grid::Window,
        centre: &Pose2,
        reach: f64,
        budget: usize,
    ) -> Option<Self> {
        let inv = 1.0 / level.resolution();
        let lo = cell_at(
            (centre.x - reach) * inv - 1.0,
            (centre.y - reach) * inv - 1.0,
        );
        let hi = cell_at(
            (centre.x + reach) * inv + 1.0,
            (centre.y + reach) * inv + 1.0,
        );
        let side = (hi.i - lo.i + 1).max(hi.j - lo.j + 1);
        if side <= 0 || (side as usize).saturating_mul(side as usize) > budget {
            return None;
        }
        let mut cells = Vec::with_capacity(side as usize * side as usize);
        for j in 0..side {
            for i in 0..side {
                cells.push(level.probability(window, CellIndex::new(lo.i + i, lo.j + j)));
            }
        }
        Some(Self {
            origin: lo,
            side,
            cells,
        })
    }

    /// The probability of `cell`, as [`ProbGrid::probability`] gives it.
    #[inline]
    fn probability(&self, cell: CellIndex) -> f32 {
        let (i, j) = (cell.i - self.origin.i, cell.j - self.origin.j);
        if i < 0 || j < 0 || i >= self.side || j >= self.side {
            return super::grid::UNKNOWN_PROBABILITY;
        }
        self.cells
            .get((j * self.side + i) as usize)
            .copied()
            .unwrap_or(super::grid::UNKNOWN_PROBABILITY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_a_featureless_corridor_the_prior_keeps_the_predicted_position() {
        // Two long walls 2 m apart along x, seen from the middle: nothing pins the position
        // along the corridor, so every x in the search window scores the same.
        let walls: Vec<(f64, f64)> = (-140..=140)
            .flat_map(|k| {
                let x = f64::from(k) * 0.05 + 0.013;
                [(x, 1.0), (x, -1.0)]
            })
            .collect();
        let config = ScanMatchConfig::default();
        let mut m = ScanMatcher::new(config).unwrap();
        for _ in 0..5 {
            m.insert_points(&walls, &Pose2::default());
        }
        let prediction = Pose2::new(0.3, 0.02, 0.0);
        let mut tuning = Tuning::of(&config);
        tuning.search_translation = 0.4;
        let plain = m
            .match_points_tuned(&walls, &[prediction], &tuning)
            .unwrap();
        tuning.prior = Some(SearchPrior {
            sigma_m: 0.2,
            sigma_rad: 0.05,
            weight: 1.0,
        });
        let with_prior = m
            .match_points_tuned(&walls, &[prediction], &tuning)
            .unwrap();
        // Across the corridor the walls decide either way.
        assert!(plain.pose.y.abs() < 0.03, "{:?}", plain.pose);
        assert!(with_prior.pose.y.abs() < 0.03, "{:?}", with_prior.pose);
        // Along it, the map alone takes the first of the tied poses, at the window's edge; the
        // prior keeps the prediction.
        assert!(
            (plain.pose.x - prediction.x).abs() > 0.2,
            "{:?}",
            plain.pose
        );
        assert!(
            (with_prior.pose.x - prediction.x).abs() < 0.05,
            "{:?}",
            with_prior.pose
        );
    }

    #[test]
    fn solve3_solves_and_refuses_singular_systems() {
        let h = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let x_true = [0.3, -1.2, 2.0];
        let g: Vec<f64> = (0..3)
            .map(|r| (0..3).map(|c| h[r][c] * x_true[c]).sum())
            .collect();
        let x = solve3(&h, &[g[0], g[1], g[2]]).unwrap();
        for k in 0..3 {
            assert!((x[k] - x_true[k]).abs() < 1e-12);
        }
        assert!(
            solve3(
                &[[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]],
                &[1.0, 1.0, 1.0]
            )
            .is_none()
        );
        assert!(solve3(&[[0.0; 3]; 3], &[0.0; 3]).is_none());
    }
}

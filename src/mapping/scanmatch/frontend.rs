//! The front end of `--pose-correction graph`: scan-to-local-map matching that can say no.
//!
//! - **Local maps** ([`LocalMaps`]): the scan is matched against a map of the last
//!   `local_map_scans` scans only, not against everything mapped so far, so that the front end's
//!   error stays local drift, which the pose graph corrects; an old map seen again after a long loop
//!   is the back end's business (a loop closure), not a pull on the current match. Two maps overlap
//!   as in Cartographer: the older one (between half and all of `local_map_scans` scans) is matched
//!   against, both receive the scan, and when the older one is full it is dropped and a fresh one
//!   starts. Their finest level is occupancy; the coarser ones, where the correlative search runs,
//!   hold likelihood fields of the end points (`local_field_from_level`).
//! - **The refusal guard** ([`OdometryNoise`], [`judge`]): a match is compared with the odometry's
//!   prediction. The odometry's expected error grows with the motion,
//!   `σ_t = odometry_sigma_m + odometry_sigma_per_m·|Δt| + odometry_sigma_per_rad·|Δθ|` and
//!   `σ_θ = odometry_sigma_rad + odometry_sigma_rad_per_rad·|Δθ| + odometry_sigma_rad_per_m·|Δt|`;
//!   a match further than `refuse_beyond_sigmas` of those from every candidate of the prediction,
//!   or scoring below `refuse_below_score`, is refused and the prediction is used instead (and the
//!   scan is kept out of the local map: it disagrees with it).

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::scan::LaserScan;

use std::collections::VecDeque;

use super::matcher::{MatchResult, ScanMatcher, SearchPrior, Tuning};
use super::{ScanMatchConfig, ScanMatchError};

/// The odometry's expected error for a motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryNoise {
    /// Translation σ, metres.
    pub sigma_m: f64,
    /// Heading σ, radians.
    pub sigma_rad: f64,
}

impl OdometryNoise {
    /// No error (nothing carried).
    pub const ZERO: Self = Self {
        sigma_m: 0.0,
        sigma_rad: 0.0,
    };

    /// The expected error of the odometry over `motion` (relative pose).
    pub fn of(motion: &Pose2, c: &ScanMatchConfig) -> Self {
        let t = motion.x.hypot(motion.y);
        let r = normalize_angle(motion.theta).abs();
        Self {
            sigma_m: c.odometry_sigma_m + c.odometry_sigma_per_m * t + c.odometry_sigma_per_rad * r,
            sigma_rad: c.odometry_sigma_rad
                + c.odometry_sigma_rad_per_rad * r
                + c.odometry_sigma_rad_per_m * t,
        }
    }

    /// Two independent errors in sequence: the variances add.
    pub fn then(&self, other: &Self) -> Self {
        Self {
            sigma_m: self.sigma_m.hypot(other.sigma_m),
            sigma_rad: self.sigma_rad.hypot(other.sigma_rad),
        }
    }
}

/// The guard's verdict on one match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Verdict {
    /// Accepted; the candidate it is closest to, and that candidate's expected odometry error.
    Accept {
        /// Index of the nearest candidate.
        candidate: usize,
        /// Its expected error.
        noise: OdometryNoise,
    },
    /// Refused: it disagrees with every candidate beyond its expected error, by this many σ.
    Disagrees {
        /// Distance to the nearest candidate in units of its σ (the larger of translation and
        /// heading).
        sigmas: f64,
    },
    /// Refused: its score is below `refuse_below_score`.
    PoorScore,
}

/// The match numbers for a step whose odometry error is expected to be `noise` (see
/// [`ScanMatchConfig::search_sigmas`]).
pub fn tuning(noise: &OdometryNoise, c: &ScanMatchConfig) -> Tuning {
    let fixed = Tuning::of(c);
    if c.search_sigmas <= 0.0 {
        return fixed;
    }
    Tuning {
        translation_weight: fixed.translation_weight
            * (c.odometry_sigma_m / noise.sigma_m.max(1e-9)).min(1.0),
        rotation_weight: fixed.rotation_weight
            * (c.odometry_sigma_rad / noise.sigma_rad.max(1e-9)).min(1.0),
        search_translation: fixed
            .search_translation
            .max(c.search_sigmas * noise.sigma_m)
            .min(c.max_correction_m),
        prior: (c.search_prior_weight > 0.0).then(|| SearchPrior {
            sigma_m: noise.sigma_m.max(1e-9),
            sigma_rad: noise.sigma_rad.max(1e-9),
            weight: c.search_prior_weight,
        }),
    }
}

/// Judges a match against the prediction's candidates; `previous` is the pose of the previous scan
/// (the motion of each candidate from it sets its expected error), `typical_score` the median
/// score of recent accepted matches (if any), `carried` the error the previous pose already has
/// beyond the local map's (the odometry steps taken since the last accepted match; see
/// [`OdometryNoise::then`]).
pub fn judge(
    m: &MatchResult,
    candidates: &[Pose2],
    previous: &Pose2,
    typical_score: Option<f64>,
    carried: &OdometryNoise,
    c: &ScanMatchConfig,
) -> Verdict {
    let floor = typical_score.map_or(c.refuse_below_score, |t| {
        (t * c.refuse_below_relative_score).max(c.refuse_below_score)
    });
    if m.score < floor {
        return Verdict::PoorScore;
    }
    let mut best: Option<(f64, usize, OdometryNoise)> = None;
    for (k, cand) in candidates.iter().enumerate() {
        let noise = carried.then(&OdometryNoise::of(&previous.between(cand), c));
        let d = cand.between(&m.pose);
        let z = (d.x.hypot(d.y) / noise.sigma_m.max(1e-9))
            .max(normalize_angle(d.theta).abs() / noise.sigma_rad.max(1e-9));
        // The fixed caps of the incremental matcher stay in force too.
        if d.x.hypot(d.y) > c.max_correction_m
            || normalize_angle(d.theta).abs() > c.max_correction_rad
        {
            continue;
        }
        if best.is_none_or(|b| z < b.0) {
            best = Some((z, k, noise));
        }
    }
    match best {
        Some((z, candidate, noise)) if z <= c.refuse_beyond_sigmas => {
            Verdict::Accept { candidate, noise }
        }
        Some((z, _, _)) => Verdict::Disagrees { sigmas: z },
        None => Verdict::Disagrees {
            sigmas: f64::INFINITY,
        },
    }
}

/// Scores of the accepted matches remembered for [`LocalMaps::typical_score`].
const SCORE_HISTORY: usize = 50;

/// Two overlapping maps of the latest scans (see the module docs), with the guard's memory.
#[derive(Clone, Debug)]
pub struct LocalMaps {
    config: ScanMatchConfig,
    /// Oldest first; each with the number of scans it holds.
    maps: Vec<(ScanMatcher, u32)>,
    scores: VecDeque<f64>,
    refusals_in_a_row: u32,
}

impl LocalMaps {
    /// Empty maps.
    pub fn new(config: ScanMatchConfig) -> Result<Self, ScanMatchError> {
        // Re-anchoring to an old map is the pose graph's job here: no birth stamps needed.
        let config = ScanMatchConfig {
            relocalize_every: 0,
            ..config
        };
        Ok(Self {
            maps: vec![(ScanMatcher::for_local_map(config)?, 0)],
            config,
            scores: VecDeque::with_capacity(SCORE_HISTORY),
            refusals_in_a_row: 0,
        })
    }

    /// The median score of the recent accepted matches.
    pub fn typical_score(&self) -> Option<f64> {
        if self.scores.len() < 5 {
            return None;
        }
        let mut v: Vec<f64> = self.scores.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied()
    }

    /// Records an accepted match's score.
    pub fn accepted(&mut self, score: f64) {
        if self.scores.len() >= SCORE_HISTORY {
            self.scores.pop_front();
        }
        self.scores.push_back(score);
        self.refusals_in_a_row = 0;
    }

    /// Records a refusal; true when that makes `refusals_before_reset` in a row: the maps are then
    /// emptied (the caller inserts the scan at the prediction, which starts them afresh).
    pub fn refused(&mut self) -> bool {
        self.refusals_in_a_row += 1;
        if self.refusals_in_a_row < self.config.refusals_before_reset.max(1) {
            return false;
        }
        self.refusals_in_a_row = 0;
        if let Ok(m) = ScanMatcher::for_local_map(self.config) {
            self.maps = vec![(m, 0)];
        }
        self.scores.clear();
        true
    }

    /// The matcher the next scan is matched against (the older map).
    pub fn matcher(&self) -> Option<&ScanMatcher> {
        self.maps.first().map(|(m, _)| m)
    }

    /// End points usable for matching, sensor frame.
    pub fn points_in_sensor(&self, scan: &LaserScan) -> Vec<(f64, f64)> {
        self.matcher()
            .map(|m| m.points_in_sensor(scan))
            .unwrap_or_default()
    }

    /// Matches against the older map.
    pub fn match_points(
        &self,
        points: &[(f64, f64)],
        candidates: &[Pose2],
        tuning: &Tuning,
    ) -> Option<MatchResult> {
        self.matcher()?
            .match_points_tuned(points, candidates, tuning)
    }

    /// Inserts a scan into both maps, and rolls them over.
    pub fn insert(&mut self, points: &[(f64, f64)], pose: &Pose2) {
        let per = self.config.local_map_scans.max(2);
        for (m, n) in &mut self.maps {
            if m.insert_points(points, pose) {
                *n += 1;
            }
        }
        let oldest = self.maps.first().map_or(0, |(_, n)| *n);
        if self.maps.len() == 1 && oldest >= per / 2 {
            if let Ok(m) = ScanMatcher::for_local_map(self.config) {
                self.maps.push((m, 0));
            }
        } else if oldest >= per && self.maps.len() > 1 {
            self.maps.remove(0);
            if let Ok(m) = ScanMatcher::for_local_map(self.config) {
                self.maps.push((m, 0));
            }
        }
    }

    /// Tiles allocated (memory: see [`ScanMatcher::tile_count`]).
    pub fn tile_count(&self) -> usize {
        self.maps.iter().map(|(m, _)| m.tile_count()).sum()
    }
}

/// The end points kept for loop closing: within `closure_max_range`, thinned so that no two are
/// closer than half a closure cell (dense walls near the sensor add nothing but cost).
pub fn closure_points(points: &[(f64, f64)], c: &ScanMatchConfig) -> Vec<(f64, f64)> {
    let min_gap = 0.5 * c.closure_resolution;
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(points.len());
    for &(x, y) in points {
        if x.hypot(y) > c.closure_max_range {
            continue;
        }
        if out
            .last()
            .is_some_and(|&(px, py)| (px - x).hypot(py - y) < min_gap)
        {
            continue;
        }
        out.push((x, y));
    }
    out
}

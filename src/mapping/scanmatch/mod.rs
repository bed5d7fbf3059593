//! Pose correction for the embedded fallback mapper: each scan is aligned to the map built so far,
//! starting from the odometry prediction, before it is inserted.
//!
//! - [`PoseCorrection::None`] (the default) is the seed's odometry-only mapper, unchanged: every scan
//!   goes to [`Mapper::insert_scan`] at the pose it carries.
//! - [`PoseCorrection::ScanMatch`] predicts the pose from the odometry (the motion between the poses
//!   the previous and the current scan carry, applied to the previous *corrected* pose; a compass /
//!   odometry fusion upstream is therefore kept as the prediction; frozen odometry is bridged, see
//!   [`predict`]), aligns the scan to the matcher's own map with [`ScanMatcher`] (heading search,
//!   then multi-resolution Levenberg–Marquardt, see [`matcher`]), re-anchors it to the old map when
//!   a loop brings the robot back ([`ScanMatcher::relocalize`]), and inserts the scan into the
//!   belief grid at the corrected pose with [`Mapper::insert_scan_at`]. A scan that cannot be
//!   matched falls back to the prediction and is counted in [`CorrectionStats`].
//!
//! The matcher keeps its own occupancy grid ([`grid`]) rather than reading the belief grid: the
//! belief grid only takes readings under the reliable distance (3 m) in ±10 steps, which is the
//! seed's definition of the operator's map, while matching is far more precise with every return the
//! scanner gives (walls 10–20 m away pin the heading) and with a probability it can interpolate.
//! Returns at or beyond [`ScanMatchConfig::max_range`] (40 m by default; the scanner's no-return
//! value, 81.91 m in the Carmen logs, is above it) are not used for matching.
//!
//! Method, parameters and the figures on the benchmark logs: `docs/scan-matching.md`.

pub mod closure;
pub mod graph;
pub mod grid;
pub mod matcher;
pub mod predict;

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::grid::BeliefGrid;
use crate::mapping::mapper::{ConfigError, InsertStats, Mapper, MapperConfig};
use crate::mapping::scan::LaserScan;

pub use matcher::{MatchResult, ScanMatcher};
pub use predict::{Prediction, Predictor};

/// Which pose the mapper inserts a scan at.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseCorrection {
    /// The pose the scan carries (odometry, or the robot's own fusion): the seed's mapper, exactly.
    #[default]
    None,
    /// The odometry prediction corrected by scan-to-map matching.
    ScanMatch,
}

impl PoseCorrection {
    /// Every mode, in menu order (for the GUI's mapper settings).
    pub const ALL: [PoseCorrection; 2] = [PoseCorrection::None, PoseCorrection::ScanMatch];

    /// The name used on the command line and in settings files.
    pub fn as_str(self) -> &'static str {
        match self {
            PoseCorrection::None => "none",
            PoseCorrection::ScanMatch => "scan-match",
        }
    }

    /// A short human label for menus.
    pub fn label(self) -> &'static str {
        match self {
            PoseCorrection::None => "Odometry only",
            PoseCorrection::ScanMatch => "Scan matching",
        }
    }
}

impl fmt::Display for PoseCorrection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A pose-correction name that is not one of [`PoseCorrection::ALL`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("unknown pose correction {0:?}: expected \"none\" or \"scan-match\"")]
pub struct UnknownPoseCorrection(pub String);

impl FromStr for PoseCorrection {
    type Err = UnknownPoseCorrection;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        PoseCorrection::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| UnknownPoseCorrection(s.to_owned()))
    }
}

/// The matcher's numbers. Every field has a default (missing fields in a JSON file take it).
///
/// The defaults were chosen on mit-csail.clf (SICK LMS, 361 beams over 180°, poor odometry heading):
/// see the figures in `docs/scan-matching.md`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanMatchConfig {
    /// Cell size of the matcher's finest level, metres. Default 0.05.
    pub resolution: f64,
    /// Number of resolution levels, each twice as coarse as the previous (1–6). Default 3
    /// (0.05, 0.1, 0.2 m): the coarsest pulls a scan in from about 0.2 m away.
    pub levels: u32,
    /// Returns shorter than this are ignored (robot body, dirt on the window), metres. Default 0.1.
    pub min_range: f64,
    /// Returns at or beyond this are ignored for matching and for the matcher's map, metres.
    /// Default 40: far walls pin the heading, and a scanner's no-return value (81.91 m in Carmen
    /// logs of SICK scanners) stays out.
    pub max_range: f64,
    /// Fewer usable returns than this and the scan is not matched (it falls back to the
    /// prediction). Default 40.
    pub min_points: u32,
    /// Largest number of Gauss–Newton steps per level (a level stops earlier once a step is
    /// below 10 µm and 1 µrad). Default 10.
    pub iterations: u32,
    /// Weight `w_t` pulling the translation towards the search result (1/m; see [`matcher`]).
    /// Default 5: along a corridor the map cannot tell how far the robot went and the odometry
    /// can (with 0.5, Duke's loop5 shrinks to 68 % of its length).
    pub translation_weight: f64,
    /// Weight `w_θ` pulling the heading towards the search result (1/rad). Default 2.
    pub rotation_weight: f64,
    /// Half-width of the heading search that precedes Gauss–Newton, radians; 0 disables the search.
    /// Default 0.35 (20°): on mit-csail.clf the odometry misjudges a 0.2 s turn by up to 24°.
    pub search_angle: f64,
    /// Heading step of that search, radians. Default 0.0087 (0.5°).
    pub search_angle_step: f64,
    /// Half-width of the translation part of the search, metres, in steps of twice the finest cell.
    /// Default 0: the odometry's translation is good to a few centimetres, which Gauss–Newton
    /// covers; each step costs a full heading search.
    pub search_translation: f64,
    /// Level the search scores on (0 = finest). Default 2 (0.2 m cells): a blunt score finds the
    /// basin more reliably than a sharp one.
    pub search_level: u32,
    /// Largest number of end points the search scores (an even subsample; Gauss–Newton uses all).
    /// Default 400.
    pub search_points: u32,
    /// While the odometry repeats itself (frozen), a constant-velocity guess is also tried for up
    /// to this many consecutive scans (see [`predict`]). Default 8.
    pub max_extrapolated_scans: u32,
    /// Also try a constant-velocity guess when the odometry is fresh. Default true: it rescues the
    /// scans whose odometry turn is far off.
    pub velocity_hypothesis: bool,
    /// Log-odds (nats) added to a cell where a return ends. Default 0.6 (p = 0.65).
    pub hit_log_odds: f64,
    /// Log-odds (nats) removed from a cell a beam crosses. Default 0.3 (p = 0.43).
    pub miss_log_odds: f64,
    /// Occupied clamp, nats: a wall can be forgotten after `max/miss` crossings. Default 3.5.
    pub max_log_odds: f64,
    /// Free clamp (magnitude), nats: a free cell turns occupied after a few hits. Default 2.
    pub min_log_odds: f64,
    /// A match that moves the pose farther than this from every candidate is rejected (falls back
    /// to the prediction), metres. Default 0.5.
    pub max_correction_m: f64,
    /// Same for the heading, radians. Default 0.5 (29°).
    pub max_correction_rad: f64,
    /// The matcher's map is updated only after the sensor moved this far since the last update,
    /// metres (or turned `map_update_angle`); 0 updates with every scan. Default 0.
    pub map_update_distance: f64,
    /// See `map_update_distance`, radians. Default 0.
    pub map_update_angle: f64,
    /// Every this many scans, a matched scan is also checked against the old map for a loop
    /// (see [`ScanMatcher::relocalize`]); 0 never. Default 10 (2 s at 5 Hz).
    pub relocalize_every: u32,
    /// Cells occupied for at least this many scans count as the old map. Default 300 (about a
    /// minute at 5 Hz): the robot cannot have drifted far from what it mapped more recently.
    pub relocalize_age: u32,
    /// Half-width of the translation window of that check, metres. Default 1.
    pub relocalize_window: f64,
    /// Half-width of its heading window, radians. Default 0.05 (3°).
    pub relocalize_angle: f64,
    /// End points it scores (an even subsample). Default 100.
    pub relocalize_points: u32,
    /// The best candidate must score at least this per point (sum of old-map probabilities over
    /// the points, divided by their number). Default 0.6: most of the scan must land on old walls.
    /// On mit-csail.clf 0.4 also accepts false jumps of up to 1.5 m, 0.7 misses loops.
    pub relocalize_min_score: f64,
    /// It must also score at least this many times what the matched pose scores. Default 1.5.
    pub relocalize_gain: f64,
}

impl Default for ScanMatchConfig {
    fn default() -> Self {
        Self {
            resolution: 0.05,
            levels: 3,
            min_range: 0.1,
            max_range: 40.0,
            min_points: 40,
            iterations: 10,
            translation_weight: 5.0,
            rotation_weight: 2.0,
            search_angle: 0.35,
            search_angle_step: 0.0087,
            search_translation: 0.0,
            search_level: 2,
            search_points: 400,
            max_extrapolated_scans: 8,
            velocity_hypothesis: true,
            hit_log_odds: 0.6,
            miss_log_odds: 0.3,
            max_log_odds: 3.5,
            min_log_odds: 2.0,
            max_correction_m: 0.5,
            max_correction_rad: 0.5,
            map_update_distance: 0.0,
            map_update_angle: 0.0,
            relocalize_every: 10,
            relocalize_age: 300,
            relocalize_window: 1.0,
            relocalize_angle: 0.05,
            relocalize_points: 100,
            relocalize_min_score: 0.6,
            relocalize_gain: 1.5,
        }
    }
}

/// Errors of the pose-correcting mapper's construction.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScanMatchError {
    /// A matcher number outside its range.
    #[error("scan matcher setting `{field}` = {value} is out of range ({expected})")]
    BadSetting {
        /// Field name, as in [`ScanMatchConfig`].
        field: &'static str,
        /// The value given.
        value: f64,
        /// What is accepted.
        expected: &'static str,
    },
    /// The belief mapper's own settings.
    #[error(transparent)]
    Mapper(#[from] ConfigError),
}

impl ScanMatchConfig {
    /// Checks every number.
    pub fn validate(&self) -> Result<(), ScanMatchError> {
        let check = |field: &'static str, value: f64, ok: bool, expected: &'static str| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(ScanMatchError::BadSetting {
                    field,
                    value,
                    expected,
                })
            }
        };
        let r = self.resolution;
        check("resolution", r, (0.005..=1.0).contains(&r), "0.005 to 1 m")?;
        let l = f64::from(self.levels);
        check("levels", l, (1..=6).contains(&self.levels), "1 to 6")?;
        check("min_range", self.min_range, self.min_range >= 0.0, "≥ 0 m")?;
        check(
            "max_range",
            self.max_range,
            self.max_range > self.min_range && self.max_range <= 200.0 && self.max_range / r <= 1e5,
            "above min_range, at most 200 m and 100 000 cells",
        )?;
        check("min_points", f64::from(self.min_points), true, "any")?;
        let it = self.iterations;
        check(
            "iterations",
            f64::from(it),
            (1..=100).contains(&it),
            "1 to 100",
        )?;
        for (field, v) in [
            ("translation_weight", self.translation_weight),
            ("rotation_weight", self.rotation_weight),
        ] {
            check(field, v, (0.0..=1e6).contains(&v), "0 to 1e6")?;
        }
        let a = self.search_angle;
        check(
            "search_angle",
            a,
            (0.0..=std::f64::consts::PI).contains(&a),
            "0 to π",
        )?;
        let st = self.search_angle_step;
        check(
            "search_angle_step",
            st,
            st >= 1e-4 && a / st <= 1000.0,
            "≥ 0.0001 rad, ≤ 1000 steps per side",
        )?;
        let sl = self.search_level;
        check(
            "search_level",
            f64::from(sl),
            sl < self.levels,
            "below `levels`",
        )?;
        let sp = self.search_points;
        check("search_points", f64::from(sp), sp >= 1, "≥ 1")?;
        let t = self.search_translation;
        check(
            "search_translation",
            t,
            t >= 0.0 && t / (2.0 * r) <= 50.0,
            "≥ 0 m, ≤ 50 steps per side",
        )?;
        for (field, v) in [
            ("hit_log_odds", self.hit_log_odds),
            ("miss_log_odds", self.miss_log_odds),
            ("max_log_odds", self.max_log_odds),
            ("min_log_odds", self.min_log_odds),
        ] {
            check(field, v, (0.01..=100.0).contains(&v), "0.01 to 100 nats")?;
        }
        check(
            "max_correction_m",
            self.max_correction_m,
            self.max_correction_m > 0.0,
            "> 0 m",
        )?;
        let a = self.max_correction_rad;
        check(
            "max_correction_rad",
            a,
            a > 0.0 && a <= std::f64::consts::PI,
            "0 to π",
        )?;
        check(
            "map_update_distance",
            self.map_update_distance,
            self.map_update_distance >= 0.0,
            "≥ 0 m",
        )?;
        let a = self.map_update_angle;
        check("map_update_angle", a, a >= 0.0, "≥ 0 rad")?;
        let w = self.relocalize_window;
        check(
            "relocalize_window",
            w,
            w >= 0.0 && w / (r * 4.0) <= 100.0,
            "≥ 0 m, ≤ 100 steps per side",
        )?;
        let a = self.relocalize_angle;
        check(
            "relocalize_angle",
            a,
            a >= 0.0 && a / st <= 100.0,
            "≥ 0 rad, ≤ 100 steps per side",
        )?;
        let sp = self.relocalize_points;
        check("relocalize_points", f64::from(sp), sp >= 1, "≥ 1")?;
        let m = self.relocalize_min_score;
        check(
            "relocalize_min_score",
            m,
            (0.0..=1.0).contains(&m),
            "0 to 1",
        )?;
        let g = self.relocalize_gain;
        check("relocalize_gain", g, g >= 1.0, "≥ 1")?;
        Ok(())
    }
}

/// How the pose of one scan was obtained.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CorrectionKind {
    /// Pose correction is off: the scan's own pose was used.
    Disabled,
    /// The first scan of a run (nothing to match against): its own pose, which anchors the map.
    First,
    /// Matched; the mean occupancy probability of its end points after matching.
    Matched {
        /// See [`MatchResult::score`].
        score: f64,
    },
    /// Matched, then re-anchored to the part of the map made long ago (a loop closed; see
    /// [`ScanMatcher::relocalize`]).
    Relocalized,
    /// Too few usable returns to match (e.g. glass walls, open space): the prediction.
    TooFewReturns {
        /// Usable returns found.
        returns: usize,
    },
    /// The match went farther from the prediction than allowed, or did not converge: the prediction.
    Diverged,
    /// The scan's pose is not finite or out of range: not inserted (the mapper rejects it).
    Rejected,
}

/// What inserting one scan did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanOutcome {
    /// The sensor pose the scan was inserted at (for the path and `--poses-out`).
    pub pose: Pose2,
    /// How that pose was obtained.
    pub kind: CorrectionKind,
    /// What the belief-grid insertion did.
    pub insert: InsertStats,
}

/// Counts over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CorrectionStats {
    /// Scans seen.
    pub scans: u64,
    /// Scans aligned by the matcher.
    pub matched: u64,
    /// Scans that fell back to the prediction for too few usable returns.
    pub fell_back_few_returns: u64,
    /// Scans that fell back to the prediction because the match was rejected.
    pub fell_back_diverged: u64,
    /// Scans with a non-finite or absurd pose (not inserted).
    pub rejected: u64,
    /// Matched scans then re-anchored to the old map (loops closed).
    pub relocalized: u64,
}

impl CorrectionStats {
    /// Scans that fell back to the prediction, for any reason.
    pub fn fell_back(&self) -> u64 {
        self.fell_back_few_returns + self.fell_back_diverged
    }
}

/// The fallback mapper with optional pose correction: owns the belief [`Mapper`], the prediction and
/// (in [`PoseCorrection::ScanMatch`] mode) the [`ScanMatcher`].
#[derive(Clone, Debug)]
pub struct CorrectedMapper {
    mapper: Mapper,
    mode: PoseCorrection,
    matcher: Option<ScanMatcher>,
    predictor: Predictor,
    stats: CorrectionStats,
}

impl CorrectedMapper {
    /// A mapper in the given mode; `match_config` is only used (and validated) for
    /// [`PoseCorrection::ScanMatch`].
    pub fn new(
        mapper_config: MapperConfig,
        mode: PoseCorrection,
        match_config: ScanMatchConfig,
    ) -> Result<Self, ScanMatchError> {
        let mapper = Mapper::new(mapper_config)?;
        let matcher = match mode {
            PoseCorrection::None => None,
            PoseCorrection::ScanMatch => Some(ScanMatcher::new(match_config)?),
        };
        Ok(Self {
            mapper,
            mode,
            matcher,
            predictor: Predictor::new(),
            stats: CorrectionStats::default(),
        })
    }

    /// The mode.
    pub fn mode(&self) -> PoseCorrection {
        self.mode
    }

    /// The belief mapper (grid, config, insertion stats).
    pub fn mapper(&self) -> &Mapper {
        &self.mapper
    }

    /// The belief grid built so far.
    pub fn grid(&self) -> &BeliefGrid {
        self.mapper.grid()
    }

    /// Takes the belief mapper out.
    pub fn into_mapper(self) -> Mapper {
        self.mapper
    }

    /// The matcher, in scan-match mode.
    pub fn matcher(&self) -> Option<&ScanMatcher> {
        self.matcher.as_ref()
    }

    /// Counts so far.
    pub fn stats(&self) -> &CorrectionStats {
        &self.stats
    }

    /// The initial guesses for a scan (see [`predict`]); the first is the odometry's.
    pub fn predict(&self, scan: &LaserScan) -> Prediction {
        let (max_extrapolated, always_velocity) = self.matcher.as_ref().map_or((0, false), |m| {
            (
                m.config().max_extrapolated_scans,
                m.config().velocity_hypothesis,
            )
        });
        self.predictor.predict(
            scan.timestamp,
            &scan.sensor_pose_in_map,
            max_extrapolated,
            always_velocity,
        )
    }

    /// Corrects (per the mode) and inserts one scan.
    pub fn insert_scan(&mut self, scan: &LaserScan) -> ScanOutcome {
        self.stats.scans += 1;
        let input = scan.sensor_pose_in_map;
        let prediction = self.predict(scan);
        let Some(matcher) = self.matcher.as_mut() else {
            let insert = self.mapper.insert_scan(scan);
            if insert.scans_rejected > 0 {
                self.stats.rejected += 1;
            }
            return ScanOutcome {
                pose: scan.sensor_pose_in_map,
                kind: CorrectionKind::Disabled,
                insert,
            };
        };
        if !input.is_finite() {
            self.stats.rejected += 1;
            let insert = self.mapper.insert_scan_at(&input, scan);
            return ScanOutcome {
                pose: input,
                kind: CorrectionKind::Rejected,
                insert,
            };
        }
        let primary = prediction.primary();
        let points = matcher.points_in_sensor(scan);
        let (pose, kind) = if self.predictor.is_empty() {
            (primary, CorrectionKind::First)
        } else if points.len() < matcher.config().min_points as usize {
            (
                primary,
                CorrectionKind::TooFewReturns {
                    returns: points.len(),
                },
            )
        } else {
            let cfg = matcher.config();
            let within = |m: &MatchResult| {
                prediction.candidates.iter().any(|c| {
                    (m.pose.x - c.x).hypot(m.pose.y - c.y) <= cfg.max_correction_m
                        && normalize_angle(m.pose.theta - c.theta).abs() <= cfg.max_correction_rad
                })
            };
            match matcher.match_points(&points, &prediction.candidates) {
                Some(m) if within(&m) => {
                    let every = u64::from(cfg.relocalize_every);
                    let relocalized = (every > 0 && self.stats.scans.is_multiple_of(every))
                        .then(|| matcher.relocalize(&points, &m.pose))
                        .flatten();
                    match relocalized {
                        Some(pose) => {
                            self.stats.relocalized += 1;
                            (pose, CorrectionKind::Relocalized)
                        }
                        None => (m.pose, CorrectionKind::Matched { score: m.score }),
                    }
                }
                _ => (primary, CorrectionKind::Diverged),
            }
        };
        let insert = self.mapper.insert_scan_at(&pose, scan);
        if insert.scans_rejected > 0 {
            self.stats.rejected += 1;
            return ScanOutcome {
                pose,
                kind: CorrectionKind::Rejected,
                insert,
            };
        }
        match kind {
            CorrectionKind::Matched { .. } | CorrectionKind::Relocalized => self.stats.matched += 1,
            CorrectionKind::TooFewReturns { .. } => self.stats.fell_back_few_returns += 1,
            CorrectionKind::Diverged => self.stats.fell_back_diverged += 1,
            _ => {}
        }
        // A rejected match says the map and the scan disagree: keep the scan out of the matcher's map.
        if kind != CorrectionKind::Diverged {
            matcher.insert_points(&points, &pose);
        }
        self.predictor.accept(scan.timestamp, input, pose);
        ScanOutcome { pose, kind, insert }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Wall segments of a 12 m × 8 m room with furniture, shifted and turned off the grid axes so
    /// that no wall lies on a cell boundary.
    fn room() -> Vec<((f64, f64), (f64, f64))> {
        let place = Pose2::new(0.0137, 0.0213, 0.1);
        let walls = [
            ((0.0, 0.0), (12.0, 0.0)),
            ((12.0, 0.0), (12.0, 8.0)),
            ((12.0, 8.0), (0.0, 8.0)),
            ((0.0, 8.0), (0.0, 0.0)),
            ((3.0, 2.0), (4.2, 2.0)),
            ((4.2, 2.0), (4.2, 3.5)),
            ((8.0, 5.0), (9.5, 5.6)),
            ((6.0, 7.0), (6.0, 8.0)),
            ((9.0, 1.0), (10.0, 1.5)),
        ];
        walls
            .iter()
            .map(|&(a, b)| {
                (
                    place.transform_point(a.0, a.1),
                    place.transform_point(b.0, b.1),
                )
            })
            .collect()
    }

    /// A 361-beam, 180° scan of `room()` from `truth`, ±1 cm deterministic range noise, carrying
    /// `carried` as its pose (the odometry).
    fn scan_from(truth: &Pose2, carried: Pose2, seed: u32, t: f64) -> LaserScan {
        let mut state = u64::from(seed).wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut noise = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02
        };
        let segs = room();
        let angle_min = -std::f64::consts::FRAC_PI_2;
        let angle_increment = std::f64::consts::PI / 360.0;
        let ranges = (0..361)
            .map(|k| {
                let a = truth.theta + angle_min + angle_increment * f64::from(k);
                let (dy, dx) = a.sin_cos();
                let mut best = 81.91f64;
                for &((x1, y1), (x2, y2)) in &segs {
                    let (ex, ey) = (x2 - x1, y2 - y1);
                    let den = dx * ey - dy * ex;
                    if den.abs() < 1e-12 {
                        continue;
                    }
                    let (wx, wy) = (x1 - truth.x, y1 - truth.y);
                    let along = (wx * ey - wy * ex) / den;
                    let on_seg = (wx * dy - wy * dx) / den;
                    if along > 0.0 && (0.0..=1.0).contains(&on_seg) {
                        best = best.min(along);
                    }
                }
                let n = noise();
                (if best < 80.0 { best + n } else { best }) as f32
            })
            .collect();
        LaserScan {
            timestamp: t,
            angle_min,
            angle_increment,
            ranges,
            sensor_pose_in_map: carried,
            odom_pose: Some(carried),
        }
    }

    fn mapper_config() -> MapperConfig {
        MapperConfig {
            resolution: 0.05,
            ..MapperConfig::default()
        }
    }

    #[test]
    fn the_matcher_recovers_a_pose_from_a_poor_guess() {
        // A weak translation prior lets the map decide (the default trusts the odometry's
        // translation more, see below).
        let weak = ScanMatchConfig {
            translation_weight: 0.5,
            ..ScanMatchConfig::default()
        };
        let mut m = ScanMatcher::new(weak).unwrap();
        for k in 0..6 {
            let p = Pose2::new(5.0 + 0.2 * f64::from(k), 3.3, 0.3 + 0.1 * f64::from(k));
            let s = scan_from(&p, p, k, 0.0);
            m.insert_points(&m.points_in_sensor(&s), &p);
        }
        let truth = Pose2::new(5.6, 3.45, 0.55);
        let s = scan_from(&truth, truth, 99, 0.0);
        let pts = m.points_in_sensor(&s);
        for (dx, dy, dth) in [
            (0.0, 0.0, 0.0),
            (0.08, -0.06, 0.0),
            (-0.05, 0.1, 0.12),
            (0.1, 0.0, -0.25),
        ] {
            let guess = Pose2::new(truth.x + dx, truth.y + dy, truth.theta + dth);
            let r = m.match_points(&pts, &[guess]).unwrap();
            let e = truth.between(&r.pose);
            assert!(
                e.x.hypot(e.y) < 0.01 && e.theta.abs() < 0.2f64.to_radians(),
                "from {guess:?}: error {e:?}"
            );
            assert!(r.score > 0.5, "score {}", r.score);
        }
        // The default prior: a heading far off is still found; a translation error is mostly
        // corrected (the prior keeps a fraction of it, by design).
        let mut m = ScanMatcher::new(ScanMatchConfig::default()).unwrap();
        for k in 0..6 {
            let p = Pose2::new(5.0 + 0.2 * f64::from(k), 3.3, 0.3 + 0.1 * f64::from(k));
            let s = scan_from(&p, p, k, 0.0);
            m.insert_points(&m.points_in_sensor(&s), &p);
        }
        for (dx, dy, dth) in [(0.0, 0.0, 0.0), (0.03, -0.02, 0.0), (0.0, 0.0, 0.3)] {
            let guess = Pose2::new(truth.x + dx, truth.y + dy, truth.theta + dth);
            let r = m.match_points(&pts, &[guess]).unwrap();
            let e = truth.between(&r.pose);
            assert!(
                e.x.hypot(e.y) < 0.015 && e.theta.abs() < 0.2f64.to_radians(),
                "default, from {guess:?}: error {e:?}"
            );
        }
    }

    #[test]
    fn none_mode_is_the_seeds_mapper_exactly() {
        let mut plain = Mapper::new(mapper_config()).unwrap();
        let mut corrected = CorrectedMapper::new(
            mapper_config(),
            PoseCorrection::None,
            ScanMatchConfig::default(),
        )
        .unwrap();
        for k in 0..20 {
            let truth = Pose2::new(4.0 + 0.1 * f64::from(k), 3.0, 0.05 * f64::from(k));
            // Odometry 2 cm and 1° off: none mode must keep it as is.
            let carried = Pose2::new(truth.x + 0.02, truth.y, truth.theta + 0.017);
            let s = scan_from(&truth, carried, k, f64::from(k));
            let a = plain.insert_scan(&s);
            let b = corrected.insert_scan(&s);
            assert_eq!(b.pose, carried);
            assert_eq!(b.kind, CorrectionKind::Disabled);
            assert_eq!(a, b.insert);
        }
        assert_eq!(plain.grid().first_difference(corrected.grid()), None);
        assert_eq!(plain.grid().version(), corrected.grid().version());
        assert!(corrected.matcher().is_none());
        assert_eq!(corrected.stats().matched, 0);
    }

    /// A loop through the room with odometry that over-turns by 1.5° and over-runs by 3 % a step.
    fn drifting_run(
        config: ScanMatchConfig,
    ) -> (Vec<Pose2>, Vec<Pose2>, Vec<Pose2>, CorrectionStats) {
        let mut mapper =
            CorrectedMapper::new(mapper_config(), PoseCorrection::ScanMatch, config).unwrap();
        let (mut truth_path, mut odo_path, mut out) = (Vec::new(), Vec::new(), Vec::new());
        let mut odo = Pose2::new(3.0, 4.5, -0.3);
        let mut prev_truth: Option<Pose2> = None;
        for k in 0..120 {
            let a = std::f64::consts::TAU * f64::from(k) / 120.0;
            let truth = Pose2::new(6.0 - 3.0 * a.cos(), 4.5 - 1.8 * a.sin(), -0.3 + a);
            if let Some(p) = prev_truth {
                let d = p.between(&truth);
                odo = odo.compose(&Pose2::new(1.03 * d.x, 1.03 * d.y, d.theta + 0.026));
            }
            prev_truth = Some(truth);
            let o = mapper.insert_scan(&scan_from(&truth, odo, k, 0.2 * f64::from(k)));
            truth_path.push(truth);
            odo_path.push(odo);
            out.push(o.pose);
        }
        let stats = *mapper.stats();
        (truth_path, odo_path, out, stats)
    }

    #[test]
    fn scan_matching_removes_odometry_drift_on_a_loop() {
        let (truth, odo, corrected, stats) = drifting_run(ScanMatchConfig::default());
        let err = |path: &[Pose2]| {
            path.iter()
                .zip(&truth)
                .map(|(p, t)| {
                    let e = t.between(p);
                    (e.x.hypot(e.y), e.theta.abs())
                })
                .fold((0.0f64, 0.0f64), |m, e| (m.0.max(e.0), m.1.max(e.1)))
        };
        let (odo_t, odo_r) = err(&odo);
        let (sm_t, sm_r) = err(&corrected);
        assert!(
            odo_t > 1.0 && odo_r > 1.0,
            "the odometry drifts: {odo_t} m, {odo_r} rad"
        );
        assert!(
            sm_t < 0.03 && sm_r < 1.5f64.to_radians(),
            "corrected: {sm_t} m, {sm_r} rad"
        );
        let mean_r = corrected
            .iter()
            .zip(&truth)
            .map(|(p, t)| t.between(p).theta.abs())
            .sum::<f64>()
            / truth.len() as f64;
        assert!(
            mean_r < 0.2f64.to_radians(),
            "mean heading error {} deg",
            mean_r.to_degrees()
        );
        // Back at the start, the loop closes: last scan against first.
        let (Some(t0), Some(t1), Some(c0), Some(c1)) = (
            truth.first(),
            truth.last(),
            corrected.first(),
            corrected.last(),
        ) else {
            unreachable!("120 scans");
        };
        let e = t0.between(t1).between(&c0.between(c1));
        assert!(
            e.x.hypot(e.y) < 0.02 && e.theta.abs() < 0.3f64.to_radians(),
            "loop error {e:?}"
        );
        assert_eq!(stats.scans, 120);
        assert_eq!(
            stats.matched, 119,
            "every scan but the first is matched: {stats:?}"
        );
    }

    #[test]
    fn a_scan_without_enough_returns_falls_back_to_the_prediction() {
        let mut m = CorrectedMapper::new(
            mapper_config(),
            PoseCorrection::ScanMatch,
            ScanMatchConfig::default(),
        )
        .unwrap();
        let p0 = Pose2::new(5.0, 4.0, 0.2);
        let first = m.insert_scan(&scan_from(&p0, p0, 1, 0.0));
        assert_eq!(first.kind, CorrectionKind::First);
        // Glass everywhere: only 10 returns, the rest "no return".
        let p1 = Pose2::new(5.2, 4.0, 0.25);
        let mut s = scan_from(&p1, p1, 2, 0.2);
        for (k, r) in s.ranges.iter_mut().enumerate() {
            if k % 36 != 0 {
                *r = 81.91;
            }
        }
        let prediction = m.predict(&s).primary();
        let o = m.insert_scan(&s);
        assert_eq!(o.kind, CorrectionKind::TooFewReturns { returns: 11 });
        assert_eq!(o.pose, prediction);
        assert_eq!(
            (m.stats().fell_back_few_returns, m.stats().fell_back()),
            (1, 1)
        );
        // Non-finite pose: rejected, nothing inserted, counted.
        let tiles = m.grid().tile_count();
        let version = m.grid().version();
        let mut bad = scan_from(&p1, p1, 3, 0.4);
        bad.sensor_pose_in_map.theta = f64::NAN;
        assert_eq!(m.insert_scan(&bad).kind, CorrectionKind::Rejected);
        assert_eq!(
            (m.grid().tile_count(), m.grid().version()),
            (tiles, version)
        );
        assert_eq!(m.stats().rejected, 1);
    }

    #[test]
    fn a_match_too_far_from_the_prediction_is_rejected() {
        let config = ScanMatchConfig {
            max_correction_m: 0.01,
            translation_weight: 0.5,
            velocity_hypothesis: false,
            ..ScanMatchConfig::default()
        };
        let mut m =
            CorrectedMapper::new(mapper_config(), PoseCorrection::ScanMatch, config).unwrap();
        let p0 = Pose2::new(5.0, 4.0, 0.2);
        m.insert_scan(&scan_from(&p0, p0, 1, 0.0));
        // Odometry 10 cm off: the matcher would move 10 cm, more than the 1 cm allowed.
        let truth = Pose2::new(5.3, 4.0, 0.2);
        let s = scan_from(&truth, Pose2::new(5.4, 4.0, 0.2), 2, 0.2);
        let prediction = m.predict(&s).primary();
        let o = m.insert_scan(&s);
        assert_eq!(o.kind, CorrectionKind::Diverged);
        assert_eq!(o.pose, prediction);
        assert_eq!(m.stats().fell_back_diverged, 1);
        assert_eq!(
            m.matcher().map(ScanMatcher::inserted_scans),
            Some(1),
            "kept out of the matcher's map"
        );
    }

    #[test]
    fn settings_parse_validate_and_name_the_bad_field() {
        assert!(ScanMatchConfig::default().validate().is_ok());
        let partial: ScanMatchConfig = serde_json::from_str(r#"{"max_range": 25.0}"#).unwrap();
        assert_eq!(
            partial,
            ScanMatchConfig {
                max_range: 25.0,
                ..ScanMatchConfig::default()
            }
        );
        assert!(serde_json::from_str::<ScanMatchConfig>(r#"{"max_rnage": 25.0}"#).is_err());
        let base = ScanMatchConfig::default();
        for (bad, field) in [
            (
                ScanMatchConfig {
                    resolution: 0.0,
                    ..base
                },
                "resolution",
            ),
            (ScanMatchConfig { levels: 0, ..base }, "levels"),
            (
                ScanMatchConfig {
                    max_range: f64::NAN,
                    ..base
                },
                "max_range",
            ),
            (
                ScanMatchConfig {
                    max_range: 0.05,
                    ..base
                },
                "max_range",
            ),
            (
                ScanMatchConfig {
                    search_level: 3,
                    ..base
                },
                "search_level",
            ),
            (
                ScanMatchConfig {
                    search_angle_step: 0.0,
                    ..base
                },
                "search_angle_step",
            ),
            (
                ScanMatchConfig {
                    translation_weight: -1.0,
                    ..base
                },
                "translation_weight",
            ),
            (
                ScanMatchConfig {
                    hit_log_odds: f64::INFINITY,
                    ..base
                },
                "hit_log_odds",
            ),
            (
                ScanMatchConfig {
                    iterations: 0,
                    ..base
                },
                "iterations",
            ),
        ] {
            match CorrectedMapper::new(mapper_config(), PoseCorrection::ScanMatch, bad) {
                Err(ScanMatchError::BadSetting { field: f, .. }) => assert_eq!(f, field),
                Err(e) => panic!("{field}: unexpected error {e}"),
                Ok(_) => panic!("{field}: accepted"),
            }
        }
        // The odometry-only mode does not look at the matcher settings.
        let bad = ScanMatchConfig { levels: 0, ..base };
        assert!(CorrectedMapper::new(mapper_config(), PoseCorrection::None, bad).is_ok());
    }

    #[test]
    fn pose_correction_names_round_trip() {
        for m in PoseCorrection::ALL {
            assert_eq!(m.as_str().parse::<PoseCorrection>(), Ok(m));
            assert_eq!(m.to_string(), m.as_str());
            assert!(!m.label().is_empty());
        }
        assert_eq!(PoseCorrection::default(), PoseCorrection::None);
        let e = "scanmatch".parse::<PoseCorrection>().unwrap_err();
        assert!(e.to_string().contains("scan-match"), "{e}");
        assert_eq!(
            serde_json::to_string(&PoseCorrection::ScanMatch).unwrap(),
            "\"scan-match\""
        );
    }
}

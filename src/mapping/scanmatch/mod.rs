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
pub mod frontend;
pub mod fusion;
pub mod graph;
pub mod grid;
pub mod matcher;
pub mod predict;
pub mod slam;

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::grid::BeliefGrid;
use crate::mapping::mapper::{ConfigError, InsertStats, Mapper, MapperConfig};
use crate::mapping::scan::LaserScan;

use frontend::{LocalMaps, OdometryNoise};
pub use matcher::{MatchResult, ScanMatcher};
pub use predict::{Prediction, Predictor};
use slam::GraphSlam;

/// The warm-up is mapped again (see `warm_up_replay_odometry_weight`) only when it holds at most
/// this many scans: about 0.3 s of matching on the thread that inserts, which live is the
/// fallback worker, holding the station's lock. The 20 fresh steps of a robot that drives off
/// take 20–40 scans; more means it stood still first, and those scans gain nothing from it.
const WARM_UP_REPLAY_MAX_SCANS: usize = 100;

/// Which pose the mapper inserts a scan at.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseCorrection {
    /// The pose the scan carries (odometry, or the robot's own fusion): the seed's mapper, exactly.
    #[default]
    None,
    /// The odometry prediction corrected by scan-to-map matching.
    ScanMatch,
    /// Scan-to-local-map matching that can refuse, as the nodes of a pose graph whose loop
    /// closures are found, verified and optimised ([`slam`]); the belief grid is rebuilt from the
    /// optimised poses.
    Graph,
}

impl PoseCorrection {
    /// Every mode, in menu order (for the GUI's mapper settings).
    pub const ALL: [PoseCorrection; 3] = [
        PoseCorrection::None,
        PoseCorrection::ScanMatch,
        PoseCorrection::Graph,
    ];

    /// The name used on the command line and in settings files.
    pub fn as_str(self) -> &'static str {
        match self {
            PoseCorrection::None => "none",
            PoseCorrection::ScanMatch => "scan-match",
            PoseCorrection::Graph => "graph",
        }
    }

    /// A short human label for menus.
    pub fn label(self) -> &'static str {
        match self {
            PoseCorrection::None => "Odometry only",
            PoseCorrection::ScanMatch => "Scan matching",
            PoseCorrection::Graph => "Scan matching + loop closing",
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
#[error("unknown pose correction {0:?}: expected \"none\", \"scan-match\" or \"graph\"")]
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

    // --- `graph` mode: the front end (see [`frontend`]) ---
    /// Scans per local map the front end matches against (two overlap; see [`frontend`]).
    /// Default 100.
    pub local_map_scans: u32,
    /// The local maps' levels from this one up (0 is the finest, `resolution`; each next is twice
    /// as coarse) hold a likelihood field of the scans' end points instead of occupancy: each cell
    /// the largest `exp(−d²/2σ²)` of its distance `d` to an end point, σ `local_field_sigma_cells`
    /// of the level's cells, and no misses. Default 1: the coarse levels, where the correlative
    /// search runs (occupancy at 0.2 m scores a pose half a metre back in a corridor about as well
    /// as the right one). The finest stays occupancy: the fusion's reference scan information
    /// (`fusion::REFERENCE_INFORMATION`) was measured on it, and a field there cost the two-lap
    /// test room its accuracy. `levels` or more: occupancy everywhere, as before 18 Dec 2026.
    pub local_field_from_level: u32,
    /// See `local_field_from_level`; cells of the level. Default 0.5.
    pub local_field_sigma_cells: f64,
    /// A scan becomes a graph node once the sensor moved this far since the last node, metres (or
    /// turned `node_min_angle`); scans in between are attached to the last node. Default 0.02.
    pub node_min_distance: f64,
    /// See `node_min_distance`, radians. Default 0.01.
    pub node_min_angle: f64,
    /// The odometry's expected translation error per step: this base (metres), plus
    /// `odometry_sigma_per_m` per metre travelled and `odometry_sigma_per_rad` (metres) per radian
    /// turned. Defaults 0.03, 0.2, 0.1 (generous: mit-csail.clf's odometry misjudges turns by
    /// several degrees, and none of its matches is refused).
    pub odometry_sigma_m: f64,
    /// See `odometry_sigma_m`.
    pub odometry_sigma_per_m: f64,
    /// See `odometry_sigma_m`.
    pub odometry_sigma_per_rad: f64,
    /// The odometry's expected heading error per step: this base (radians), plus
    /// `odometry_sigma_rad_per_rad` per radian turned and `odometry_sigma_rad_per_m` per metre.
    /// Defaults 0.035 (2°), 0.3, 0.087 (5°/m).
    pub odometry_sigma_rad: f64,
    /// See `odometry_sigma_rad`.
    pub odometry_sigma_rad_per_rad: f64,
    /// See `odometry_sigma_rad`.
    pub odometry_sigma_rad_per_m: f64,
    /// A match farther than this many expected odometry errors from every candidate of the
    /// prediction is refused (the prediction is used). Default 4.
    pub refuse_beyond_sigmas: f64,
    /// A match whose score (mean map probability under its end points) is below this is refused.
    /// Default 0.1.
    pub refuse_below_score: f64,
    /// A match scoring below this fraction of the median score of the last 50 accepted matches is
    /// refused. Default 0.5. (Scores depend on the map's density: on mit-csail.clf, 5 scans per
    /// second, the median is 0.72 and the poorest 0.39; on the Intel corrected log, a scan every
    /// 3 s, the median is 0.35.)
    pub refuse_below_relative_score: f64,
    /// After this many refusals in a row the local maps are started afresh from the prediction
    /// (the old ones no longer overlap what the robot sees). Default 3.
    pub refusals_before_reset: u32,
    /// The translation search of a match spans this many expected odometry errors of the step
    /// (at most `max_correction_m`), and the weights pulling it towards the prediction shrink as
    /// that error grows (`translation_weight` and `rotation_weight` hold at the base errors
    /// `odometry_sigma_m` and `odometry_sigma_rad`). Default 2; 0 keeps the fixed numbers.
    pub search_sigmas: f64,
    /// Weight `κ` of the motion prior in that search: each pose's score is multiplied by
    /// `exp(−κ·z²/2)`, `z²` its squared distance from the candidate in expected odometry errors
    /// (translation and heading, as in Olson's correlative matcher). Default 0.5; 0 scores the
    /// map alone. Without it the search's blunt score lets a near-tie far from the prediction
    /// win: on the Intel log with 10 % odometry noise, 30 one-metre corridor steps were matched
    /// at about half their length, and the map shrank by 1.9 % (see docs/scan-matching.md).
    pub search_prior_weight: f64,
    /// Standard deviation of a matched step's translation in the pose graph: this base (metres)
    /// plus `matched_sigma_per_m` per metre of the step. Defaults 0.01, 0.02.
    pub matched_sigma_m: f64,
    /// See `matched_sigma_m`.
    pub matched_sigma_per_m: f64,
    /// Standard deviation of a matched step's heading: this base (radians) plus
    /// `matched_sigma_rad_per_rad` per radian turned. Defaults 0.005, 0.02.
    pub matched_sigma_rad: f64,
    /// See `matched_sigma_rad`.
    pub matched_sigma_rad_per_rad: f64,
    /// Fuse each accepted match with the odometry, weighted by the odometry's error as learnt from
    /// the run (see [`fusion`]); false takes every accepted match as it is. Default true: on a
    /// robot with good odometry the matcher's own errors would otherwise add up to a trajectory
    /// worse than the odometry's.
    pub fuse_odometry: bool,

    // --- `graph` mode: loop closing (see [`slam`]) ---
    /// A closure search runs every this many new nodes; 0 never. Default 2 (with 5, the Intel
    /// drift cases' far pairs were 6 % worse on average: fewer closures to hold the map).
    pub closure_every: u32,
    /// Only nodes at least this much travel behind the newest one are searched, metres. Default 10.
    pub closure_min_travel_m: f64,
    /// Old nodes are searched when their estimate lies within the search window plus this far from
    /// the newest one's, metres. Default 3.
    pub closure_reach_m: f64,
    /// Half-width of the translation window: this base (metres) plus `closure_window_per_m` per
    /// metre travelled since the last accepted closure, at most `closure_window_max_m`. Defaults
    /// 0.3, 0.05, 4.
    pub closure_window_m: f64,
    /// See `closure_window_m`.
    pub closure_window_per_m: f64,
    /// See `closure_window_m`.
    pub closure_window_max_m: f64,
    /// Half-width of the heading window: this base (radians) plus `closure_angle_per_m` per metre
    /// since the last accepted closure, at most `closure_angle_max_rad`. Defaults 0.2, 0.005, 0.5.
    /// The base is wide because closures onto a stretch that shares a heading error keep the
    /// window from growing: at 0.05 a 10° error could never be found again (docs/scan-matching.md).
    pub closure_angle_rad: f64,
    /// See `closure_angle_rad`.
    pub closure_angle_per_m: f64,
    /// See `closure_angle_rad`.
    pub closure_angle_max_rad: f64,
    /// Cell size of the likelihood field the search matches against, metres. Default 0.05.
    pub closure_resolution: f64,
    /// Width σ of that field around each old end point, metres. Default 0.05.
    pub closure_field_sigma_m: f64,
    /// End points farther than this are not used for loop closing, metres. Default 20.
    pub closure_max_range: f64,
    /// End points of the newest node the search scores (an even subsample; the refinement uses all).
    /// Default 200.
    pub closure_points: u32,
    /// A closure match must score at least this (mean field value under its points). Default 0.5.
    pub closure_min_score: f64,
    /// Old nodes making one search's field, at most (the nearest of a chain). Default 30.
    pub closure_nodes: u32,
    /// Chains of old nodes (visits) searched per search, nearest first. Default 2.
    pub closure_chains: u32,
    /// A candidate not confirmed within this many searches is rejected. Default 15: 30 nodes at
    /// `closure_every` 2, as 6 searches were at 5 (with 6, the simulated loop's closures expired
    /// before a partner `closure_confirm_travel_m` on came, and it stayed 0.27 m wrong).
    pub closure_pending: u32,
    /// A pending candidate confirms a new one only when their query nodes are at least this much
    /// travel apart, metres. Default 2: matches from one pass along a corridor share that pass's
    /// drift, so they agree with each other whatever it is (searching every 2 nodes, mit-csail.clf
    /// started 20 or 30 scans in came out 0.11 and 0.12 m wrong with 0.5 m, 0.035 and 0.037 m
    /// with 2).
    pub closure_confirm_travel_m: f64,
    /// Two closures agree (or a closure agrees with the graph) when they differ by at most this,
    /// metres, plus `closure_agree_per_m` per metre travelled between them. Defaults 0.1, 0.01.
    pub closure_agree_m: f64,
    /// See `closure_agree_m`.
    pub closure_agree_per_m: f64,
    /// The same for the heading: radians, plus `closure_agree_rad_per_m` per metre. Defaults 0.02,
    /// 0.001.
    pub closure_agree_rad: f64,
    /// See `closure_agree_rad`.
    pub closure_agree_rad_per_m: f64,
    /// Standard deviation of a closure edge's translation, metres (along the directions its field
    /// pins; weaker along a corridor). Default 0.03.
    pub closure_sigma_m: f64,
    /// Standard deviation of a closure edge's heading, radians. Default 0.01.
    pub closure_sigma_rad: f64,
    /// Width of the closures' Cauchy kernel, in standard deviations. Default 4: at 2, closures
    /// that agreed with each other on a 1 m correction, at four places of mit-csail.clf started
    /// 30 scans in, pulled too weakly to move the graph and were all disowned (0.093 m instead of
    /// 0.036 m on its relations).
    pub closure_kernel: f64,
    /// A closure whose χ² stays above this after optimisation is removed (rejected). Default 100.
    pub closure_outlier_chi2: f64,
    /// Largest number of Levenberg–Marquardt steps per optimisation. Default 20.
    pub optimize_iterations: u32,
    /// Once the odometry's error is first known, the scans so far are mapped again fused with it
    /// when the fusion leans on the odometry at least this much: the median weight it gives the
    /// odometry over the steps seen, the lower of translation and heading (0 to 1; above 1
    /// never). Default 0.8: Intel with 0.1 % or 1 % drift added gives 0.98, with 10 % 0.1, CSAIL
    /// 0.02.
    pub warm_up_replay_odometry_weight: f64,
    /// The end-of-run alignment ([`slam::GraphSlam::refine`]): each graph node's scan is aligned
    /// by point-to-line ICP onto the scans of up to this many older nodes near it (the nearest
    /// first), each alignment an edge, and the graph optimised again; 0 turns it off. Default 8
    /// (re-cast Intel drift seeds 5–16, far-apart pairs: 0.064 m; 4: 0.072 m; off: 0.100 m).
    pub refine_partners: u32,
    /// Partners lie within this distance of the node, metres. Default 5.
    pub refine_radius_m: f64,
    /// Partners are at least this many nodes before the node (1: any older node). Default 1.
    pub refine_min_gap: u32,
    /// Standard deviation of an alignment edge's translation, metres (along the directions the
    /// walls pin; weaker along a corridor). Default 0.02 (0.04: far-apart pairs 0.069 m).
    pub refine_sigma_m: f64,
    /// Standard deviation of its heading, radians. Default 0.003 (0.006 with 0.04 m above).
    pub refine_sigma_rad: f64,
    /// Rounds of alignment and optimisation. Default 1 (2 gave the same to 0.2 mm).
    pub refine_rounds: u32,
    /// End points of a node the alignment uses (an even subsample of its loop-closing points).
    /// Default 200 (400: the same on CSAIL and Intel, 1.5 times the time).
    pub refine_points: u32,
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
            local_map_scans: 100,
            local_field_from_level: 1,
            local_field_sigma_cells: 0.5,
            node_min_distance: 0.02,
            node_min_angle: 0.01,
            odometry_sigma_m: 0.03,
            odometry_sigma_per_m: 0.2,
            odometry_sigma_per_rad: 0.1,
            odometry_sigma_rad: 0.035,
            odometry_sigma_rad_per_rad: 0.3,
            odometry_sigma_rad_per_m: 0.087,
            refuse_beyond_sigmas: 4.0,
            refuse_below_score: 0.1,
            refuse_below_relative_score: 0.5,
            refusals_before_reset: 3,
            search_sigmas: 2.0,
            search_prior_weight: 0.5,
            matched_sigma_m: 0.01,
            matched_sigma_per_m: 0.02,
            matched_sigma_rad: 0.005,
            matched_sigma_rad_per_rad: 0.02,
            fuse_odometry: true,
            closure_every: 2,
            closure_min_travel_m: 10.0,
            closure_reach_m: 3.0,
            closure_window_m: 0.3,
            closure_window_per_m: 0.05,
            closure_window_max_m: 4.0,
            closure_angle_rad: 0.2,
            closure_angle_per_m: 0.005,
            closure_angle_max_rad: 0.5,
            closure_resolution: 0.05,
            closure_field_sigma_m: 0.05,
            closure_max_range: 20.0,
            closure_points: 200,
            closure_min_score: 0.5,
            closure_nodes: 30,
            closure_chains: 2,
            closure_pending: 15,
            closure_confirm_travel_m: 2.0,
            closure_agree_m: 0.1,
            closure_agree_per_m: 0.01,
            closure_agree_rad: 0.02,
            closure_agree_rad_per_m: 0.001,
            closure_sigma_m: 0.03,
            closure_sigma_rad: 0.01,
            closure_kernel: 4.0,
            closure_outlier_chi2: 100.0,
            optimize_iterations: 20,
            warm_up_replay_odometry_weight: 0.8,
            refine_partners: 8,
            refine_radius_m: 5.0,
            refine_min_gap: 1,
            refine_sigma_m: 0.02,
            refine_sigma_rad: 0.003,
            refine_rounds: 1,
            refine_points: 200,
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
        let n = self.local_map_scans;
        check(
            "local_map_scans",
            f64::from(n),
            (2..=100_000).contains(&n),
            "2 to 100 000",
        )?;
        let f = self.local_field_sigma_cells;
        check(
            "local_field_sigma_cells",
            f,
            (0.1..=4.0).contains(&f),
            "0.1 to 4 cells",
        )?;
        for (field, v) in [
            ("node_min_distance", self.node_min_distance),
            ("node_min_angle", self.node_min_angle),
            ("odometry_sigma_per_m", self.odometry_sigma_per_m),
            ("odometry_sigma_per_rad", self.odometry_sigma_per_rad),
            (
                "odometry_sigma_rad_per_rad",
                self.odometry_sigma_rad_per_rad,
            ),
            ("odometry_sigma_rad_per_m", self.odometry_sigma_rad_per_m),
            ("matched_sigma_per_m", self.matched_sigma_per_m),
            ("matched_sigma_rad_per_rad", self.matched_sigma_rad_per_rad),
            ("closure_min_travel_m", self.closure_min_travel_m),
            ("closure_confirm_travel_m", self.closure_confirm_travel_m),
            ("closure_reach_m", self.closure_reach_m),
            ("closure_window_per_m", self.closure_window_per_m),
            ("closure_angle_per_m", self.closure_angle_per_m),
            ("closure_agree_per_m", self.closure_agree_per_m),
            ("closure_agree_rad_per_m", self.closure_agree_rad_per_m),
        ] {
            check(field, v, (0.0..=1e4).contains(&v), "0 to 10 000")?;
        }
        for (field, v) in [
            ("odometry_sigma_m", self.odometry_sigma_m),
            ("odometry_sigma_rad", self.odometry_sigma_rad),
            ("matched_sigma_m", self.matched_sigma_m),
            ("matched_sigma_rad", self.matched_sigma_rad),
            ("closure_sigma_m", self.closure_sigma_m),
            ("closure_sigma_rad", self.closure_sigma_rad),
            ("closure_agree_m", self.closure_agree_m),
            ("closure_agree_rad", self.closure_agree_rad),
            ("refuse_beyond_sigmas", self.refuse_beyond_sigmas),
            ("closure_kernel", self.closure_kernel),
            ("closure_outlier_chi2", self.closure_outlier_chi2),
        ] {
            check(field, v, v > 1e-6 && v <= 1e6, "above 1e-6, at most 1e6")?;
        }
        let sc = self.refuse_below_score;
        check(
            "refuse_below_score",
            sc,
            (0.0..=1.0).contains(&sc),
            "0 to 1",
        )?;
        let sc = self.refuse_below_relative_score;
        check(
            "refuse_below_relative_score",
            sc,
            (0.0..=1.0).contains(&sc),
            "0 to 1",
        )?;
        let n = self.refusals_before_reset;
        check("refusals_before_reset", f64::from(n), n >= 1, "≥ 1")?;
        let ss = self.search_sigmas;
        check("search_sigmas", ss, (0.0..=10.0).contains(&ss), "0 to 10")?;
        let kappa = self.search_prior_weight;
        check(
            "search_prior_weight",
            kappa,
            (0.0..=100.0).contains(&kappa),
            "0 to 100",
        )?;
        let sc = self.closure_min_score;
        check(
            "closure_min_score",
            sc,
            sc > 0.0 && sc <= 1.0,
            "above 0, at most 1",
        )?;
        let cr = self.closure_resolution;
        check(
            "closure_resolution",
            cr,
            (0.01..=1.0).contains(&cr),
            "0.01 to 1 m",
        )?;
        let fs = self.closure_field_sigma_m;
        check(
            "closure_field_sigma_m",
            fs,
            fs >= 0.25 * cr && fs <= 10.0 * cr,
            "0.25 to 10 closure cells",
        )?;
        let w = self.closure_window_m;
        check("closure_window_m", w, w >= 0.0, "≥ 0 m")?;
        let wm = self.closure_window_max_m;
        check(
            "closure_window_max_m",
            wm,
            wm >= w && wm / cr <= 2000.0,
            "at least closure_window_m, at most 2000 closure cells",
        )?;
        let a = self.closure_angle_rad;
        check(
            "closure_angle_rad",
            a,
            (0.0..=std::f64::consts::PI).contains(&a),
            "0 to π",
        )?;
        let am = self.closure_angle_max_rad;
        check(
            "closure_angle_max_rad",
            am,
            am >= a && am <= std::f64::consts::PI,
            "closure_angle_rad to π",
        )?;
        let w = self.warm_up_replay_odometry_weight;
        check(
            "warm_up_replay_odometry_weight",
            w,
            (0.0..=1e4).contains(&w),
            "0 to 1 (above 1: never)",
        )?;
        let mr = self.closure_max_range;
        check(
            "closure_max_range",
            mr,
            mr > 0.0 && mr <= 200.0,
            "above 0, at most 200 m",
        )?;
        let rr = self.refine_radius_m;
        check(
            "refine_radius_m",
            rr,
            rr > 0.0 && rr <= 100.0,
            "above 0, at most 100 m",
        )?;
        let rs = self.refine_sigma_m;
        check(
            "refine_sigma_m",
            rs,
            rs > 0.0 && rs <= 10.0,
            "above 0, at most 10 m",
        )?;
        let ra = self.refine_sigma_rad;
        check(
            "refine_sigma_rad",
            ra,
            ra > 0.0 && ra <= std::f64::consts::PI,
            "above 0, at most π",
        )?;
        // 0 turns the alignment off.
        for (field, v) in [
            ("refine_partners", self.refine_partners),
            ("refine_rounds", self.refine_rounds),
        ] {
            check(field, f64::from(v), v <= 100_000, "0 to 100 000")?;
        }
        for (field, v) in [
            ("refine_min_gap", self.refine_min_gap),
            ("refine_points", self.refine_points),
            ("closure_points", self.closure_points),
            ("closure_nodes", self.closure_nodes),
            ("closure_chains", self.closure_chains),
            ("closure_pending", self.closure_pending),
            ("optimize_iterations", self.optimize_iterations),
        ] {
            check(
                field,
                f64::from(v),
                (1..=100_000).contains(&v),
                "1 to 100 000",
            )?;
        }
        check("closure_every", f64::from(self.closure_every), true, "any")?;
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
    /// `graph` mode: the match was refused by the guard (see [`frontend`]): the prediction.
    Refused {
        /// Why.
        reason: Refusal,
    },
    /// The scan's pose is not finite or out of range: not inserted (the mapper rejects it).
    Rejected,
}

/// Why the guard refused a match.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refusal {
    /// It disagrees with the odometry beyond the odometry's expected error, by this many σ.
    Disagrees {
        /// Distance from the nearest candidate, in its σ.
        sigmas: f64,
    },
    /// Its score is below `refuse_below_score`.
    PoorScore {
        /// The score.
        score: f64,
    },
}

/// What inserting one scan did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanOutcome {
    /// The sensor pose the scan was inserted at (for the path and `--poses-out`). In `graph` mode
    /// the estimate at insertion time: later optimisations move it (see
    /// [`CorrectedMapper::trajectory`]).
    pub pose: Pose2,
    /// How that pose was obtained.
    pub kind: CorrectionKind,
    /// What the belief-grid insertion did.
    pub insert: InsertStats,
}

/// Counts over a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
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
    /// `graph`: matches refused because they disagreed with the odometry beyond its expected error.
    #[serde(default)]
    pub refused_disagreement: u64,
    /// `graph`: matches refused for a poor score.
    #[serde(default)]
    pub refused_score: u64,
    /// `graph`: loop-closure searches run.
    #[serde(default)]
    pub closure_searches: u64,
    /// `graph`: loop closures accepted into the pose graph.
    #[serde(default)]
    pub closures_accepted: u64,
    /// `graph`: loop-closure matches rejected (unconfirmed, inconsistent, or outvoted).
    #[serde(default)]
    pub closures_rejected: u64,
    /// `graph`: pose-graph optimisations.
    #[serde(default)]
    pub optimizations: u64,
    /// `graph`: nodes of the pose graph.
    #[serde(default)]
    pub graph_nodes: u64,
    /// `graph`: edges of the end-of-run alignment (each node's scan aligned onto its older
    /// neighbours'; 0 before the end of the run, or with `refine_partners` 0).
    #[serde(default)]
    pub alignment_edges: u64,
    /// `graph`: times the belief grid was rebuilt from optimised poses.
    #[serde(default)]
    pub grid_rebuilds: u64,
    /// `graph`: matched scans fused with the odometry (see [`fusion`]); the others were taken as
    /// matched (before the odometry's error was learnt, or bridging a stalled odometry).
    #[serde(default)]
    pub fused_with_odometry: u64,
    /// `graph`: fused steps whose odometry translation was taken for a glitch, the match deciding
    /// (constant velocity backed it; see [`fusion`]).
    #[serde(default)]
    pub odometry_glitches: u64,
    /// `graph`: times the start of the run was mapped again once the odometry's error was known
    /// (0 or 1; see `warm_up_replay_odometry_weight`).
    #[serde(default)]
    pub warm_up_replays: u64,
    /// `graph`: the matcher's error as the fusion last learnt it, relative to the configured
    /// `matched_sigma_m` and `matched_sigma_rad` (translation, heading; see [`fusion`]); `None`
    /// until it is learnt.
    #[serde(default)]
    pub fusion_matcher_scale: Option<[f64; 2]>,
}

impl CorrectionStats {
    /// Scans that fell back to the prediction, for any reason.
    pub fn fell_back(&self) -> u64 {
        self.fell_back_few_returns + self.fell_back_diverged + self.refused()
    }

    /// Matches refused, by the guard (`graph`) or for moving too far from the prediction.
    pub fn refused(&self) -> u64 {
        self.refused_disagreement + self.refused_score
    }

    /// One line for an operator: what the correction did to this map so far (`None` without a
    /// correction).
    pub fn summary(&self, mode: PoseCorrection) -> Option<String> {
        match mode {
            PoseCorrection::None => None,
            PoseCorrection::ScanMatch => Some(format!(
                "scan matching: {} of {} scans matched",
                self.matched, self.scans
            )),
            PoseCorrection::Graph => Some(format!(
                "pose graph: {} of {} scans matched, {} loop closures, redrawn {}×",
                self.matched, self.scans, self.closures_accepted, self.grid_rebuilds
            )),
        }
    }
}

/// The `graph` mode's state: front end, back end and every scan (to rebuild the belief grid).
#[derive(Clone, Debug)]
struct GraphState {
    local: LocalMaps,
    slam: GraphSlam,
    /// Every scan inserted, in order (the rebuild re-inserts them at their optimised poses).
    scans: Vec<Arc<LaserScan>>,
    /// Pose of the previous scan in the front end's frame.
    previous_local: Option<Pose2>,
    /// How far the odometry is to be believed, learnt from the accepted matches.
    odometry_quality: fusion::OdometryQuality,
    /// The error of `previous_local` against the local maps: the odometry steps taken since the
    /// last accepted match (zero right after one).
    carried: OdometryNoise,
    /// `slam.generation()` the belief grid was last built at.
    grid_built_at: u64,
    /// The warm-up has been mapped again with the odometry's error known (see
    /// [`CorrectedMapper::replay_warm_up`]).
    warm_up_replayed: bool,
    /// The warm-up is being mapped again: its steps are in `odometry_quality` already.
    replaying: bool,
    /// Bumped when the warm-up is mapped again: a redraw from before belongs to another graph.
    epoch: u64,
}

/// A redraw of the belief grid from optimised poses, detached from its [`CorrectedMapper`] so it
/// can run off the thread that owns the mapper.
#[derive(Clone, Debug)]
pub struct RebuildJob {
    /// The empty mapper the scans are drawn into.
    mapper: Mapper,
    scans: Vec<(Pose2, Arc<LaserScan>)>,
    scans_taken: usize,
    generation: u64,
    epoch: u64,
}

/// The outcome of a [`RebuildJob`], for [`CorrectedMapper::install`].
#[derive(Clone, Debug)]
pub struct RebuiltGrid {
    mapper: Mapper,
    scans_taken: usize,
    generation: u64,
    epoch: u64,
}

impl RebuildJob {
    /// Maps every scan at its optimised pose into an empty grid with the seed's Algorithm 1.
    pub fn run(self) -> RebuiltGrid {
        let mut mapper = self.mapper;
        for (pose, scan) in &self.scans {
            mapper.insert_scan_at(pose, scan);
        }
        RebuiltGrid {
            mapper,
            scans_taken: self.scans_taken,
            generation: self.generation,
            epoch: self.epoch,
        }
    }
}

/// The fallback mapper with optional pose correction: owns the belief [`Mapper`], the prediction and
/// (in [`PoseCorrection::ScanMatch`] mode) the [`ScanMatcher`], or (in [`PoseCorrection::Graph`]
/// mode) the local maps and the pose graph.
#[derive(Clone, Debug)]
pub struct CorrectedMapper {
    mapper: Mapper,
    mode: PoseCorrection,
    matcher: Option<ScanMatcher>,
    graph: Option<Box<GraphState>>,
    predictor: Predictor,
    stats: CorrectionStats,
    /// Bumped each time the belief grid is replaced by a rebuild.
    grid_generation: u64,
}

impl CorrectedMapper {
    /// A mapper in the given mode; `match_config` is only used (and validated) for
    /// [`PoseCorrection::ScanMatch`] and [`PoseCorrection::Graph`].
    pub fn new(
        mapper_config: MapperConfig,
        mode: PoseCorrection,
        match_config: ScanMatchConfig,
    ) -> Result<Self, ScanMatchError> {
        let mapper = Mapper::new(mapper_config)?;
        let (matcher, graph) = match mode {
            PoseCorrection::None => (None, None),
            PoseCorrection::ScanMatch => (Some(ScanMatcher::new(match_config)?), None),
            PoseCorrection::Graph => {
                match_config.validate()?;
                let state = GraphState {
                    local: LocalMaps::new(match_config)?,
                    slam: GraphSlam::new(match_config),
                    scans: Vec::new(),
                    previous_local: None,
                    odometry_quality: fusion::OdometryQuality::new(),
                    carried: OdometryNoise::ZERO,
                    grid_built_at: 0,
                    warm_up_replayed: false,
                    replaying: false,
                    epoch: 0,
                };
                (None, Some(Box::new(state)))
            }
        };
        Ok(Self {
            mapper,
            mode,
            matcher,
            graph,
            predictor: Predictor::new(),
            stats: CorrectionStats::default(),
            grid_generation: 0,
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

    /// Takes the belief mapper out (in `graph` mode call [`CorrectedMapper::finish`] first for the
    /// map of the optimised poses).
    pub fn into_mapper(self) -> Mapper {
        self.mapper
    }

    /// The matcher: in scan-match mode the whole-map one, in graph mode the local map matched
    /// against.
    pub fn matcher(&self) -> Option<&ScanMatcher> {
        self.matcher
            .as_ref()
            .or_else(|| self.graph.as_ref().and_then(|g| g.local.matcher()))
    }

    /// The pose graph, in graph mode.
    pub fn pose_graph(&self) -> Option<&graph::PoseGraph> {
        self.graph.as_ref().map(|g| g.slam.graph())
    }

    /// Counts so far.
    pub fn stats(&self) -> &CorrectionStats {
        &self.stats
    }

    /// Bumped each time the belief grid was replaced by a rebuild from optimised poses: a consumer
    /// that copies tiles by version must then start over.
    pub fn grid_generation(&self) -> u64 {
        self.grid_generation
    }

    /// The trajectory of the scans inserted so far as the mapper now believes it: in `graph` mode
    /// the optimised poses (they move when loops close), otherwise `None` (the poses never change
    /// after insertion: [`ScanOutcome::pose`] is final).
    pub fn trajectory(&self) -> Option<Vec<crate::mapping::trajectory::TimedPose>> {
        let g = self.graph.as_ref()?;
        Some(
            g.scans
                .iter()
                .enumerate()
                .filter_map(|(k, s)| {
                    Some(crate::mapping::trajectory::TimedPose {
                        timestamp: s.timestamp,
                        pose: g.slam.scan_pose(k)?,
                    })
                })
                .collect(),
        )
    }

    /// `graph` mode: how far each inserted scan's pose may be off as the pose graph believes it
    /// (see [`slam::GraphSlam::scan_sigmas`]), in the order of [`CorrectedMapper::trajectory`].
    /// `None` in the other modes, which keep no such account, and when the graph cannot say.
    pub fn pose_sigmas(&self) -> Option<Vec<slam::PoseSigma>> {
        self.graph.as_ref()?.slam.scan_sigmas()
    }

    /// The positions' σ (m) of [`CorrectedMapper::pose_sigmas`], for the map views and exports;
    /// empty when there is no account.
    pub fn position_sigmas_m(&self) -> Vec<f64> {
        self.pose_sigmas()
            .map(|v| v.iter().map(|s| s.position_m).collect())
            .unwrap_or_default()
    }

    /// True when optimisations moved the poses since the belief grid was built (graph mode):
    /// [`CorrectedMapper::rebuild`] would redraw it.
    pub fn needs_rebuild(&self) -> bool {
        self.graph
            .as_ref()
            .is_some_and(|g| g.slam.generation() != g.grid_built_at)
    }

    /// Rebuilds the belief grid from the optimised poses with the seed's Algorithm 1 (graph mode;
    /// nothing otherwise). Every scan is inserted again, in order, into an empty grid; the
    /// grid generation is bumped so consumers take the new grid whole.
    pub fn rebuild(&mut self) {
        if let Some(job) = self.rebuild_job() {
            let rebuilt = job.run();
            self.install(rebuilt);
        }
    }

    /// What a rebuild from the optimised poses needs, taken out so it can run on another thread
    /// ([`RebuildJob::run`], then [`CorrectedMapper::install`]); `None` outside graph mode.
    /// Cheap: the scans are shared, not copied.
    pub fn rebuild_job(&self) -> Option<RebuildJob> {
        let g = self.graph.as_ref()?;
        let scans = g
            .scans
            .iter()
            .enumerate()
            .filter_map(|(k, s)| Some((g.slam.scan_pose(k)?, s.clone())))
            .collect();
        // The settings were validated when this mapper was made.
        let mut mapper = Mapper::new(*self.mapper.config()).ok()?;
        // The new grid's versions go on from the old one's, so they never go backwards.
        mapper.raise_version(self.mapper.grid().version());
        Some(RebuildJob {
            mapper,
            scans,
            scans_taken: g.scans.len(),
            generation: g.slam.generation(),
            epoch: g.epoch,
        })
    }

    /// Installs a grid rebuilt by [`RebuildJob::run`] from this mapper's
    /// [`CorrectedMapper::rebuild_job`]. Scans inserted since the job was taken are drawn into it
    /// too, at their current poses, so nothing is lost; if the graph moved again meanwhile,
    /// [`CorrectedMapper::needs_rebuild`] stays true. A grid from a job of another run (more scans
    /// than this mapper has, other settings), from before the warm-up was mapped again, or older
    /// than the grid in place is refused and `false` returned.
    pub fn install(&mut self, rebuilt: RebuiltGrid) -> bool {
        let Some(g) = self.graph.as_mut() else {
            return false;
        };
        // Another run's (or graph's) grid, or one older than the grid it would replace (a redraw
        // that was still out when a newer one was installed).
        if rebuilt.scans_taken > g.scans.len()
            || *rebuilt.mapper.config() != *self.mapper.config()
            || rebuilt.generation < g.grid_built_at
            || rebuilt.epoch != g.epoch
        {
            return false;
        }
        let mut fresh = rebuilt.mapper;
        for (k, scan) in g.scans.iter().enumerate().skip(rebuilt.scans_taken) {
            if let Some(pose) = g.slam.scan_pose(k) {
                fresh.insert_scan_at(&pose, scan);
            }
        }
        self.mapper = fresh;
        g.grid_built_at = rebuilt.generation;
        self.grid_generation += 1;
        self.stats.grid_rebuilds += 1;
        true
    }

    /// Ends a run: in graph mode a last optimisation, the end-of-run alignment
    /// ([`slam::GraphSlam::refine`]) and, if poses moved, the rebuild. The map,
    /// [`CorrectedMapper::trajectory`] and the stats are then final.
    pub fn finish(&mut self) {
        if let Some(g) = self.graph.as_mut() {
            if g.slam.stats().closures_accepted > 0 {
                g.slam.optimize();
            }
            self.stats.alignment_edges = g.slam.refine();
            self.sync_graph_stats();
        }
        if self.needs_rebuild() {
            self.rebuild();
        }
    }

    fn sync_graph_stats(&mut self) {
        if let Some(g) = self.graph.as_ref() {
            let s = g.slam.stats();
            self.stats.closure_searches = s.closure_searches;
            self.stats.closures_accepted = s.closures_accepted;
            self.stats.closures_rejected = s.closures_rejected;
            self.stats.optimizations = s.optimizations;
            self.stats.graph_nodes = s.nodes;
        }
    }

    /// The initial guesses for a scan (see [`predict`]); the first is the odometry's.
    pub fn predict(&self, scan: &LaserScan) -> Prediction {
        let config = self
            .matcher
            .as_ref()
            .map(ScanMatcher::config)
            .or_else(|| self.graph.as_ref().map(|g| g.slam.config()));
        let (max_extrapolated, always_velocity) = config.map_or((0, false), |c| {
            (c.max_extrapolated_scans, c.velocity_hypothesis)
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
        if self.graph.is_some() {
            let outcome = self.insert_graph(scan, &prediction);
            return self.replay_warm_up(outcome);
        }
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

    /// `graph` mode, once the odometry's error is first known ([`fusion::MIN_STEPS`] fresh steps):
    /// if the fusion then leans on the odometry (`warm_up_replay_odometry_weight`), maps the scans
    /// so far again from scratch (local maps, graph, belief grid), now fused with it. Until then
    /// each match was taken as it was, so the start of a run followed the matcher even on a robot
    /// whose odometry is far better. Where the matcher is the better guide the replay would change
    /// little and is skipped, and so is a start of over [`WARM_UP_REPLAY_MAX_SCANS`] scans (a
    /// robot that stood still for minutes): the replay runs on the thread that inserts. Returns
    /// the outcome of the last scan as mapped again.
    fn replay_warm_up(&mut self, outcome: ScanOutcome) -> ScanOutcome {
        let Some(g) = self.graph.as_mut() else {
            return outcome;
        };
        if g.warm_up_replayed || g.odometry_quality.len() < fusion::MIN_STEPS {
            return outcome;
        }
        g.warm_up_replayed = true;
        let cfg = *g.slam.config();
        let leans_on_odometry = g
            .odometry_quality
            .odometry_weight(&cfg)
            .is_some_and(|(t, h)| t.min(h) >= cfg.warm_up_replay_odometry_weight);
        if !leans_on_odometry || g.scans.len() > WARM_UP_REPLAY_MAX_SCANS {
            return outcome;
        }
        // Both made before anything is taken apart, so a failure leaves the run as it was.
        let (Ok(local), Ok(mut fresh)) = (LocalMaps::new(cfg), Mapper::new(*self.mapper.config()))
        else {
            return outcome;
        };
        let scans = std::mem::take(&mut g.scans);
        g.local = local;
        g.slam = GraphSlam::new(cfg);
        g.previous_local = None;
        g.carried = OdometryNoise::ZERO;
        g.grid_built_at = 0;
        g.replaying = true;
        g.epoch += 1;
        fresh.raise_version(self.mapper.grid().version());
        self.mapper = fresh;
        self.grid_generation += 1;
        self.predictor = Predictor::new();
        let kept = self.stats;
        self.stats = CorrectionStats {
            scans: kept.scans,
            // Scans with absurd poses are not kept, so not mapped again: their count stays.
            rejected: kept.rejected,
            grid_rebuilds: kept.grid_rebuilds + 1,
            warm_up_replays: kept.warm_up_replays + 1,
            ..CorrectionStats::default()
        };
        let mut last = outcome;
        for scan in &scans {
            let prediction = self.predict(scan);
            last = self.insert_graph(scan, &prediction);
        }
        if let Some(g) = self.graph.as_mut() {
            g.replaying = false;
        }
        last
    }

    /// `graph` mode: front end (local maps, guard), back end (pose graph), belief grid.
    fn insert_graph(&mut self, scan: &LaserScan, prediction: &Prediction) -> ScanOutcome {
        let input = scan.sensor_pose_in_map;
        let Some(g) = self.graph.as_mut() else {
            return ScanOutcome {
                pose: input,
                kind: CorrectionKind::Rejected,
                insert: InsertStats::default(),
            };
        };
        // Out-of-range poses are the belief mapper's call, as in the other modes.
        let absurd = !input.is_finite()
            || self
                .mapper
                .grid()
                .cell_from_world(input.x, input.y)
                .is_none();
        if absurd {
            self.stats.rejected += 1;
            let insert = self.mapper.insert_scan_at(&input, scan);
            return ScanOutcome {
                pose: input,
                kind: CorrectionKind::Rejected,
                insert,
            };
        }
        let cfg = *g.slam.config();
        let primary = prediction.primary();
        let points = g.local.points_in_sensor(scan);
        let previous = g.previous_local;
        // The odometry's expected error over this step: it sizes the search, and it is the error
        // of the step whenever the odometry's pose is taken instead of a match.
        let odometry_noise = OdometryNoise::of(
            &previous.map_or(Pose2::default(), |p| p.between(&primary)),
            &cfg,
        );
        // A fresh odometry step (not bridging a stall) is fused with its match (see [`fusion`]).
        let fresh =
            cfg.fuse_odometry && prediction.odometry_accounts == 1 && !prediction.odometry_stalled;
        let mut fused_noise = None;
        let (local, kind) = match previous {
            None => (primary, CorrectionKind::First),
            Some(_) if points.len() < cfg.min_points as usize => (
                primary,
                CorrectionKind::TooFewReturns {
                    returns: points.len(),
                },
            ),
            Some(prev) => {
                // After refused steps the prediction carries their odometry error too: the
                // search and the guard widen by it, so the match that puts things right after
                // a slip (an odometry freeze's catch-up turn on mit-csail.clf) is in reach.
                let tuning = frontend::tuning(&g.carried.then(&odometry_noise), &cfg);
                match g
                    .local
                    .match_points(&points, &prediction.candidates, &tuning)
                {
                    None => (primary, CorrectionKind::Diverged),
                    Some(m) => {
                        let typical = g.local.typical_score();
                        let verdict = frontend::judge(
                            &m,
                            prediction.judged(),
                            &prev,
                            typical,
                            &g.carried,
                            &cfg,
                        );
                        match verdict {
                            frontend::Verdict::Accept { .. } => {
                                g.local.accepted(m.score);
                                let pose = if fresh {
                                    let info = m.translation_information;
                                    let velocity = prediction.velocity();
                                    if !g.replaying {
                                        g.odometry_quality.observe(
                                            &prev, &primary, &m.pose, &info, velocity, &cfg,
                                        );
                                    }
                                    let f = g
                                        .odometry_quality
                                        .fuse(&prev, &primary, &m.pose, &info, velocity, &cfg);
                                    if f.match_weight != (1.0, 1.0) {
                                        self.stats.fused_with_odometry += 1;
                                    }
                                    if f.glitch {
                                        self.stats.odometry_glitches += 1;
                                    }
                                    self.stats.fusion_matcher_scale = g
                                        .odometry_quality
                                        .learnt_matcher_scale()
                                        .map(|(t, h)| [t, h]);
                                    fused_noise = Some(f.noise);
                                    f.pose
                                } else {
                                    m.pose
                                };
                                (pose, CorrectionKind::Matched { score: m.score })
                            }
                            frontend::Verdict::Disagrees { sigmas } => (
                                primary,
                                CorrectionKind::Refused {
                                    reason: Refusal::Disagrees { sigmas },
                                },
                            ),
                            frontend::Verdict::PoorScore => (
                                primary,
                                CorrectionKind::Refused {
                                    reason: Refusal::PoorScore { score: m.score },
                                },
                            ),
                        }
                    }
                }
            }
        };
        let step = match kind {
            CorrectionKind::Matched { .. } => {
                let n = fused_noise.unwrap_or_else(|| {
                    let d = previous.map_or(Pose2::default(), |p| p.between(&local));
                    fusion::matched_noise(&d, &cfg)
                });
                slam::StepQuality {
                    sigma_m: n.sigma_m,
                    sigma_rad: n.sigma_rad,
                    odometry: false,
                }
            }
            // Every other kind takes the prediction (`local == primary`). Its edge has the
            // odometry's error as learnt from the run, once that is known: with the configured
            // (generous) one, a refused step of a precise odometry was the weak link the closures
            // bent the graph at (steps 3.5 cm off on Intel with 0.1 % drift).
            _ => {
                let motion = previous.map_or(Pose2::default(), |p| p.between(&primary));
                let learnt = fresh
                    .then(|| g.odometry_quality.uncalibrated_noise(&motion, &cfg))
                    .flatten();
                let n = learnt.unwrap_or(odometry_noise);
                slam::StepQuality {
                    sigma_m: n.sigma_m,
                    sigma_rad: n.sigma_rad,
                    odometry: true,
                }
            }
        };
        match kind {
            CorrectionKind::Matched { .. } => self.stats.matched += 1,
            CorrectionKind::TooFewReturns { .. } => self.stats.fell_back_few_returns += 1,
            CorrectionKind::Diverged => self.stats.fell_back_diverged += 1,
            CorrectionKind::Refused {
                reason: Refusal::Disagrees { .. },
            } => self.stats.refused_disagreement += 1,
            CorrectionKind::Refused {
                reason: Refusal::PoorScore { .. },
            } => self.stats.refused_score += 1,
            _ => {}
        }
        // A refused or diverged match says the map and the scan disagree: keep it out of the map,
        // unless the refusals go on (the map no longer overlaps the scans): then start afresh.
        let refused = matches!(
            kind,
            CorrectionKind::Refused { .. } | CorrectionKind::Diverged
        );
        let restarted = refused && g.local.refused();
        let keep_out = refused && !restarted;
        g.carried = match kind {
            CorrectionKind::Matched { .. } | CorrectionKind::First => OdometryNoise::ZERO,
            // Fresh maps start at this pose: nothing to be wrong against yet.
            _ if restarted => OdometryNoise::ZERO,
            _ => g.carried.then(&odometry_noise),
        };
        if !keep_out {
            g.local.insert(&points, &local);
        }
        let pose = g
            .slam
            .add_scan(local, step, frontend::closure_points(&points, &cfg));
        g.previous_local = Some(local);
        g.scans.push(Arc::new(scan.clone()));
        self.predictor.accept(scan.timestamp, input, local);
        self.sync_graph_stats();
        // The grid stays as stale as it was: this scan is drawn at its current pose, the older
        // ones wait for the next redraw if the graph moved since the grid was built.
        let insert = self.mapper.insert_scan_at(&pose, scan);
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
        for (truth, odo, scan) in laps(120) {
            let o = mapper.insert_scan(&scan);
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

    /// Two laps of the room's loop in graph mode, odometry over-turning by 1.5° and over-running by
    /// 3 % a step.
    /// `scans` steps round an ellipse in the room (120 a lap) with a 3 % over-run and a 1.5°
    /// over-turn a step: the scans, with the true and odometry poses.
    fn laps(scans: u32) -> Vec<(Pose2, Pose2, LaserScan)> {
        let mut odo = Pose2::new(3.0, 4.5, -0.3);
        let mut prev_truth: Option<Pose2> = None;
        (0..scans)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k) / 120.0;
                let truth = Pose2::new(6.0 - 3.0 * a.cos(), 4.5 - 1.8 * a.sin(), -0.3 + a);
                if let Some(p) = prev_truth {
                    let d = p.between(&truth);
                    odo = odo.compose(&Pose2::new(1.03 * d.x, 1.03 * d.y, d.theta + 0.026));
                }
                prev_truth = Some(truth);
                (truth, odo, scan_from(&truth, odo, k, 0.2 * f64::from(k)))
            })
            .collect()
    }

    fn graph_mapper() -> CorrectedMapper {
        CorrectedMapper::new(
            mapper_config(),
            PoseCorrection::Graph,
            ScanMatchConfig::default(),
        )
        .unwrap()
    }

    fn graph_run() -> (Vec<Pose2>, Vec<Pose2>, CorrectedMapper) {
        let mut mapper = graph_mapper();
        let (mut truth_path, mut odo_path) = (Vec::new(), Vec::new());
        for (truth, odo, scan) in laps(240) {
            mapper.insert_scan(&scan);
            truth_path.push(truth);
            odo_path.push(odo);
        }
        mapper.finish();
        (truth_path, odo_path, mapper)
    }

    /// The grid drawn by the seed's mapper at the mapper's current poses.
    fn drawn_at_current_poses(mapper: &CorrectedMapper, scans: &[LaserScan]) -> BeliefGrid {
        let mut drawn = Mapper::new(mapper_config()).unwrap();
        for (scan, p) in scans.iter().zip(mapper.trajectory().unwrap()) {
            drawn.insert_scan_at(&p.pose, scan);
        }
        drawn.into_grid()
    }

    #[test]
    fn a_redraw_taken_out_is_installed_with_the_scans_that_came_after_it() {
        let laps = laps(240);
        let mut mapper = graph_mapper();
        let mut scans = Vec::new();
        let (mut stale_seen, mut installed) = (0, 0);
        let mut jobs: Vec<RebuildJob> = Vec::new();
        for (_, _, scan) in &laps {
            let was_stale = mapper.needs_rebuild();
            let generation = mapper.pose_graph().map(|_| mapper.grid_generation());
            mapper.insert_scan(scan);
            scans.push(scan.clone());
            // A grid that was stale stays stale until it is redrawn, whatever comes after.
            assert!(
                !was_stale || mapper.needs_rebuild(),
                "a redraw was forgotten"
            );
            assert_eq!(generation, Some(mapper.grid_generation()));
            if mapper.needs_rebuild() {
                stale_seen += 1;
                // Taken out now, drawn "elsewhere" after the next scan arrives.
                if let Some(job) = jobs.pop() {
                    assert!(mapper.install(job.run()));
                    installed += 1;
                }
                jobs.push(mapper.rebuild_job().unwrap());
            }
        }
        assert!(stale_seen > 0 && installed > 0, "{:?}", mapper.stats());
        // The last job, with the scans after it drawn in: the map of the current poses if the
        // graph did not move since the job was taken.
        let job = jobs.pop().unwrap();
        assert!(mapper.install(job.run()));
        assert!(!mapper.needs_rebuild());
        assert_eq!(
            mapper
                .grid()
                .first_difference(&drawn_at_current_poses(&mapper, &scans)),
            None
        );
        // A redraw older than the grid in place is refused.
        mapper.rebuild();
        let before = mapper.grid_generation();
        let stale = RebuiltGrid {
            generation: 0,
            ..mapper.rebuild_job().unwrap().run()
        };
        assert!(!mapper.install(stale));
        assert_eq!(mapper.grid_generation(), before);
    }

    #[test]
    fn with_exact_odometry_the_warm_up_is_mapped_again_on_the_odometry() {
        // The two-lap room driven with exact odometry: until the odometry's error is known the
        // matches are taken as they are (range noise ±1 cm), then the start is mapped again.
        let run = |weight: f64| {
            let config = ScanMatchConfig {
                warm_up_replay_odometry_weight: weight,
                ..ScanMatchConfig::default()
            };
            let mut mapper =
                CorrectedMapper::new(mapper_config(), PoseCorrection::Graph, config).unwrap();
            let mut truth_path = Vec::new();
            let mut early_job = None;
            for (k, (truth, _, scan)) in laps(60).into_iter().enumerate() {
                let scan = LaserScan {
                    sensor_pose_in_map: truth,
                    ..scan
                };
                mapper.insert_scan(&scan);
                truth_path.push(truth);
                if k == 5 {
                    early_job = mapper.rebuild_job();
                }
            }
            let trajectory = mapper.trajectory().unwrap();
            // Error of each step against the truth, over the warm-up (the first 20 steps).
            let steps: Vec<f64> = trajectory
                .windows(2)
                .zip(truth_path.windows(2))
                .take(fusion::MIN_STEPS)
                .map(|(p, t)| {
                    let e = t[0].between(&t[1]).between(&p[0].pose.between(&p[1].pose));
                    e.x.hypot(e.y)
                })
                .collect();
            let mean = steps.iter().sum::<f64>() / steps.len() as f64;
            (mapper, mean, early_job.unwrap())
        };
        let (mut replayed, replayed_error, early) = run(0.8);
        let (kept, kept_error, _) = run(2.0);
        assert_eq!(replayed.stats().warm_up_replays, 1);
        assert_eq!(kept.stats().warm_up_replays, 0);
        assert!(
            replayed_error < 0.5 * kept_error && replayed_error < 0.001,
            "warm-up steps off by {replayed_error} m mapped again, {kept_error} m as matched"
        );
        // A redraw taken out before the replay belongs to the graph it replaced.
        assert!(!replayed.install(early.run()));
    }

    #[test]
    fn a_refused_step_of_good_odometry_keeps_the_learnt_error_in_the_graph() {
        // Exact odometry around the room; scan 40 was taken 1.2 m away and turned by 40°.
        let mut m = graph_mapper();
        let mut step = None;
        let mut previous: Option<Pose2> = None;
        for (k, (truth, _, scan)) in laps(60).into_iter().enumerate() {
            let scan = if k == 40 {
                let away = Pose2::new(truth.x - 0.8, truth.y + 0.9, truth.theta + 0.7);
                scan_from(&away, truth, 500, scan.timestamp)
            } else {
                LaserScan {
                    sensor_pose_in_map: truth,
                    ..scan
                }
            };
            let o = m.insert_scan(&scan);
            if k == 40 {
                assert!(matches!(o.kind, CorrectionKind::Refused { .. }), "{o:?}");
                step = previous.map(|p| p.between(&truth));
            }
            previous = Some(truth);
        }
        let step = step.unwrap();
        let edges: Vec<_> = m
            .pose_graph()
            .unwrap()
            .edges()
            .iter()
            .filter(|e| e.kind == graph::EdgeKind::Odometry)
            .collect();
        assert_eq!(edges.len(), 1, "{:?}", m.stats());
        // σ from the edge's information; the configured odometry error is generous on purpose.
        let sigma = 1.0 / edges[0].information[0][0].sqrt();
        let configured = OdometryNoise::of(&step, &ScanMatchConfig::default()).sigma_m;
        assert!(
            sigma < 0.1 * configured,
            "the refused step's edge: σ {sigma} m, configured {configured} m"
        );
    }

    #[test]
    fn graph_mode_closes_the_loop_and_redraws_the_map_from_the_optimised_poses() {
        let (truth, odo, mapper) = graph_run();
        let stats = *mapper.stats();
        let poses: Vec<Pose2> = mapper
            .trajectory()
            .unwrap()
            .iter()
            .map(|p| p.pose)
            .collect();
        assert_eq!(poses.len(), truth.len());
        // Relative error between every pair of scans (the frame of the first scan is the
        // odometry's, so absolute poses are compared through their relations to the first one).
        let rel_err = |path: &[Pose2]| {
            let mut worst = (0.0f64, 0.0f64);
            for i in (0..truth.len()).step_by(7) {
                for j in (i + 1..truth.len()).step_by(5) {
                    let e = truth[i]
                        .between(&truth[j])
                        .between(&path[i].between(&path[j]));
                    worst = (worst.0.max(e.x.hypot(e.y)), worst.1.max(e.theta.abs()));
                }
            }
            worst
        };
        let (odo_t, odo_r) = rel_err(&odo);
        let (g_t, g_r) = rel_err(&poses);
        assert!(
            odo_t > 1.0 && odo_r > 1.0,
            "the odometry drifts: {odo_t} m, {odo_r} rad"
        );
        assert!(
            g_t < 0.05 && g_r < 1.0f64.to_radians(),
            "graph: {g_t} m, {} deg; {stats:?}",
            g_r.to_degrees()
        );
        assert_eq!(stats.scans, 240);
        assert!(stats.matched >= 230, "{stats:?}");
        assert!(stats.graph_nodes > 100, "{stats:?}");
        assert!(stats.closure_searches > 0, "{stats:?}");
        assert!(
            stats.closures_accepted > 0,
            "the second lap closes loops: {stats:?}"
        );
        assert!(stats.optimizations > 0, "{stats:?}");
        // The belief grid is the seed's mapper run at the final poses, scan for scan.
        let mut expected = Mapper::new(mapper_config()).unwrap();
        for (k, p) in poses.iter().enumerate() {
            let a = std::f64::consts::TAU * k as f64 / 120.0;
            let t = Pose2::new(6.0 - 3.0 * a.cos(), 4.5 - 1.8 * a.sin(), -0.3 + a);
            let s = scan_from(&t, *p, k as u32, 0.2 * k as f64);
            expected.insert_scan_at(p, &s);
        }
        assert_eq!(expected.grid().first_difference(mapper.grid()), None);
        assert!(!mapper.needs_rebuild());
    }

    #[test]
    fn the_guard_refuses_a_match_that_disagrees_with_the_odometry() {
        let mut m = CorrectedMapper::new(
            mapper_config(),
            PoseCorrection::Graph,
            ScanMatchConfig::default(),
        )
        .unwrap();
        let mut last = Pose2::default();
        for k in 0..10 {
            let p = Pose2::new(5.0 + 0.1 * f64::from(k), 4.0, 0.2);
            let o = m.insert_scan(&scan_from(&p, p, k, 0.2 * f64::from(k)));
            assert!(
                matches!(
                    o.kind,
                    CorrectionKind::First | CorrectionKind::Matched { .. }
                ),
                "{:?}",
                o.kind
            );
            last = p;
        }
        // The odometry says 10 cm ahead; the scan was taken 1.2 m away and turned by 40°.
        let claimed = Pose2::new(last.x + 0.1, last.y, last.theta);
        let truth = Pose2::new(last.x - 0.8, last.y + 0.9, last.theta + 0.7);
        let s = scan_from(&truth, claimed, 50, 2.0);
        let prediction = m.predict(&s).primary();
        let o = m.insert_scan(&s);
        assert!(
            matches!(o.kind, CorrectionKind::Refused { .. }),
            "{:?}",
            o.kind
        );
        // The pose comes back through the pose graph's frame: equal up to rounding.
        let d = prediction.between(&o.pose);
        assert!(
            d.x.hypot(d.y) < 1e-9 && d.theta.abs() < 1e-9,
            "a refused match keeps the odometry's pose: {:?} vs {prediction:?}",
            o.pose
        );
        assert_eq!(m.stats().refused(), 1);
        assert_eq!(m.stats().matched, 9);
        assert!(m.stats().fell_back() >= 1);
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
                    local_field_sigma_cells: 0.0,
                    ..base
                },
                "local_field_sigma_cells",
            ),
            (
                ScanMatchConfig {
                    warm_up_replay_odometry_weight: f64::NAN,
                    ..base
                },
                "warm_up_replay_odometry_weight",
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
            (
                ScanMatchConfig {
                    search_prior_weight: f64::NAN,
                    ..base
                },
                "search_prior_weight",
            ),
            (
                ScanMatchConfig {
                    search_prior_weight: -0.5,
                    ..base
                },
                "search_prior_weight",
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

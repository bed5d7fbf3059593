//! How far to believe the odometry, learnt from the run itself, and the match fused with it.
//!
//! The refusal guard ([`super::frontend::judge`]) compares a match with the odometry's *configured*
//! error, which is generous on purpose (mit-csail.clf's odometry misjudges turns by degrees). On a
//! robot whose odometry is good, that lets every match through, and the matcher's own small errors
//! (a few centimetres per step, more in corridors, where it favours poses that keep the scan on
//! mapped ground) add up to a trajectory worse than the odometry it started from.
//!
//! So the front end learns the odometry's real error from the residuals `r` between the odometry's
//! pose and the accepted matches of fresh odometry steps (the last [`WINDOW`]), and fuses each new
//! match with the odometry by it:
//!
//! - **The match's shape and size.** The matcher's error is the configured one
//!   (`matched_sigma_*`) along the direction the scan pins best, for a scan whose information
//!   there (`λ` of the scan's `JᵀJ` summed over its points) is
//!   [`REFERENCE_INFORMATION`], larger in translation as `1/√information` for a scan that pins
//!   less (fewer or shorter beams: the simulated PB9-11's 91 beams to 4 m have half the Intel
//!   log's; the heading's error is left as configured), and up to
//!   [`MAX_ANISOTROPY`] times that in variance along the direction it pins least. In a corridor
//!   the odometry decides the position along it.
//! - **Calibration.** The odometry's distance and turn scale errors are the median ratios of the
//!   residuals along the motion and in heading, kept only when they stand out of their own noise
//!   ([`Calibration`]); the odometry is corrected by them before anything else.
//! - **The odometry's variance**, per translation component (measured along the firm direction)
//!   and for the heading, is modelled as
//!
//!   ```text
//!   σ_odometry²   = a² + b²·d² + c²·θ²        σ_odometry,θ² = a_θ² + b_θ²·θ² + c_θ²·d²
//!   ```
//!
//!   for a step of length `d` and turn `θ`. The squares are fitted (residual² less the matcher's
//!   variance) by non-negative weighted least squares, twice, leaving out steps beyond three σ of
//!   the previous estimate (the first is the configured model scaled by the median ratio), and the
//!   fit is then rescaled so that its median matches the residuals' (the matcher's errors have
//!   heavy tails, and a mean would count them as the odometry's).
//! - **The matcher's own error.** The configured growth with the step (`matched_sigma_per_m`,
//!   `matched_sigma_rad_per_rad`) is a cautious bound, and it is what the odometry's fit, the
//!   slip test below and the guard use. The weights of the fusion use the matcher's error as
//!   the run shows it: the step-independent terms (`matched_sigma_m`, `matched_sigma_rad`,
//!   scaled by the scan's information as above) times a learnt factor. The factor is taken
//!   where the odometry cannot err much: the steps whose fitted odometry variance is at most
//!   [`ODOMETRY_SHARE`] of that matcher variance (a turn in place for the translation, a straight
//!   drive for the heading, every step of a good odometry). It is the factor at which their
//!   residuals, against both errors together, have a Gaussian's median, within
//!   [`MIN_MATCHER_SCALE`] ..= [`MAX_MATCHER_SCALE`]; 1 when fewer than [`MIN_STEPS`] such steps
//!   are in the window. On the re-cast Intel scans (exact truth) the matcher's step error
//!   hardly grows with the step (median 7 mm at turns in place, 8 mm on 0.5 m and longer
//!   drives; 3.3 mrad whether turning or not), where the configured model says 11 and 30 mm,
//!   5 and 15 mrad: with it, a poor odometry kept a tenth of the weight of every drive and
//!   every turn, and its noise went into the map.
//! - **Fusion.** The step is the information-weighted mean of the calibrated odometry's pose and
//!   the match (translation in the map frame with both covariances, heading separately), and its
//!   pose-graph edge gets the fused σ. A residual beyond three σ of both errors together is an
//!   odometry slip: the odometry's variance grows to explain it, and the match wins.
//! - **Glitches.** A slip grows the odometry's variance only to the edge of three σ, so where the
//!   match's own error is large (few beams, a corridor) the odometry still has most of the say.
//!   That is right for a matcher error, wrong for an odometry sampled off the scan's time
//!   (mit-csail.clf: a step of 0.37 m where the robot moved 0.23 m, the next one short by as
//!   much). The constant-velocity guess tells them apart: when the match lies within
//!   [`VELOCITY_BACKS_MATCH`] of the residual from it, and the odometry misses it by more than
//!   [`ODOMETRY_MISSES_VELOCITY`] times its own typical miss of it, the odometry's variance grows
//!   to the whole residual, and the match decides. Only a firm match may overrule the odometry so:
//!   one whose scan pins the pose at least as well as a typical Intel scan
//!   ([`REFERENCE_INFORMATION`]), in every direction (`PINNED_RATIO`); the simulated PB9-11's 91
//!   beams to 4 m never do, and on them the rule cost a drifting loop its closure. On a robot
//!   whose odometry is good the match lies near the odometry and the rule never fires. The odometry's miss is measured against its
//!   own usual one, not the match's: the guess carries the previous steps forward, so where the
//!   matcher errs the same way step after step (short in Duke's corridors) the guess errs with
//!   it and would back it.
//!
//! Good odometry keeps the trajectory on the odometry; poor odometry leaves it to the matcher, as
//! before.

use std::collections::VecDeque;

use crate::mapping::geometry::{Pose2, normalize_angle};

use super::ScanMatchConfig;
use super::frontend::OdometryNoise;

/// Steps the estimate is taken over (the latest).
pub const WINDOW: usize = 200;
/// Steps needed before the estimate is used; until then the match is taken as it is.
pub const MIN_STEPS: usize = 20;
/// Steps shorter than this do not count for the along-track calibration, metres.
const CALIBRATION_MIN_DISTANCE: f64 = 0.05;
/// Turns smaller than this do not count for the turn calibration, radians.
const CALIBRATION_MIN_TURN: f64 = 0.02;
/// The estimated odometry error is at least this fraction of the configured model (0.3 %: the
/// drift check's good odometry, 0.1 % per step, is then believed to about its own error; at 1 %
/// the matcher's learnt error outweighed it).
pub const MIN_FRACTION: f64 = 0.003;
/// The matcher's translation variance along the direction a scan pins least is at most this many
/// times the configured one (a corridor pins nothing along itself; the odometry then decides).
pub const MAX_ANISOTROPY: f64 = 400.0;
/// A step whose residual is beyond this χ² (3 σ) of the odometry's and matcher's errors together
/// is an odometry slip (see [`OdometryQuality::fuse`]).
const OUTLIER_Z2: f64 = 9.0;
/// A slip is an odometry glitch when the match lies within this fraction of the residual from
/// the constant-velocity guess (see the module docs).
pub const VELOCITY_BACKS_MATCH: f64 = 0.5;
/// ... and the odometry misses that guess by more than this many times its median miss of it
/// over the recent steps (how well constant velocity and this odometry agree, at this scan rate).
pub const ODOMETRY_MISSES_VELOCITY: f64 = 4.0;
/// A match pins the translation in every direction when its variance along the weakest is at most
/// this many times that along the firmest.
const PINNED_RATIO: f64 = 4.0;
/// The matcher's learnt error is at least this fraction of its configured step-independent
/// terms (σ ratio).
pub const MIN_MATCHER_SCALE: f64 = 0.25;
/// ... and at most this multiple.
pub const MAX_MATCHER_SCALE: f64 = 4.0;
/// Steps whose fitted odometry variance is at most this fraction of the matcher's
/// step-independent variance measure the matcher's own error.
pub const ODOMETRY_SHARE: f64 = 0.25;
/// Median of `r²/σ²` for a 1-D Gaussian (χ² with 1 degree of freedom).
const MEDIAN_CHI2_1: f64 = 0.454_936_423_119_572_8;

/// The configured error of a matched step over `motion`: per translation component and heading.
pub fn matched_noise(motion: &Pose2, c: &ScanMatchConfig) -> OdometryNoise {
    OdometryNoise {
        sigma_m: c.matched_sigma_m + c.matched_sigma_per_m * motion.x.hypot(motion.y),
        sigma_rad: c.matched_sigma_rad
            + c.matched_sigma_rad_per_rad * normalize_angle(motion.theta).abs(),
    }
}

/// The configured error of a matched step without its growth with the step.
fn flat_noise(c: &ScanMatchConfig) -> OdometryNoise {
    OdometryNoise {
        sigma_m: c.matched_sigma_m,
        sigma_rad: c.matched_sigma_rad,
    }
}

/// One step fused: the pose, and its error for the pose graph.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fused {
    /// The step's pose (front-end frame).
    pub pose: Pose2,
    /// Its translation σ, metres, and heading σ, radians.
    pub noise: OdometryNoise,
    /// The weight the match got, translation and heading (1: the match as it is).
    pub match_weight: (f64, f64),
    /// The odometry's translation was taken for a glitch (see the module docs).
    pub glitch: bool,
}

/// One fresh step as observed: the odometry's motion and the match's residual from it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Step {
    /// The odometry's motion, previous scan's frame.
    motion: Pose2,
    /// `odometry.between(matched)`: the residual, in the odometry pose's frame.
    residual: Pose2,
    /// The direction the scan pins best, in the odometry pose's frame (unit vector).
    firm: (f64, f64),
    /// The scan pins both directions (its information is at most 4:1), so the residual along the
    /// motion says how far the odometry over- or under-runs.
    pinned: bool,
    /// The matcher's configured variances at this step, translation (per component) and heading.
    match_var: (f64, f64),
    /// The same without the growth with the step (`matched_sigma_m`, `matched_sigma_rad`).
    flat_var: (f64, f64),
}

impl Step {
    fn d(&self) -> f64 {
        self.motion.x.hypot(self.motion.y)
    }

    fn turn(&self) -> f64 {
        normalize_angle(self.motion.theta)
    }
}

/// The direction of an odometry step `motion` (previous scan's frame) in the frame of the pose it
/// ends at (unit vector), if it moved.
fn direction_of(motion: &Pose2) -> Option<(f64, f64)> {
    let d = motion.x.hypot(motion.y);
    if d < 1e-9 {
        return None;
    }
    let (s, c) = (-normalize_angle(motion.theta)).sin_cos();
    let (ux, uy) = (motion.x / d, motion.y / d);
    Some((c * ux - s * uy, s * ux + c * uy))
}

/// The odometry's systematic error: it runs `1 + translation` times the true distance and turns
/// `1 + heading` times the true turn. Median ratios of the residuals, so that wrong matches do
/// not move it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Calibration {
    /// Relative along-track error (the matcher's distance over the odometry's, less one).
    pub translation: f64,
    /// Relative turn error.
    pub heading: f64,
}

impl Calibration {
    /// The largest correction believed, either way.
    const LIMIT: f64 = 0.25;

    fn of(steps: &VecDeque<Step>) -> Self {
        // The median, kept only when it stands out of its own noise (three standard errors, from
        // the median absolute deviation): good odometry is not to be "corrected" by the matcher's
        // small biases.
        let median = |mut v: Vec<f64>| {
            if v.len() < MIN_STEPS {
                return 0.0;
            }
            let mid = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                v.get(v.len() / 2).copied().unwrap_or(0.0)
            };
            let m = mid(&mut v);
            let mut dev: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
            let standard_error = 1.4826 * mid(&mut dev) * 1.2533 / (v.len() as f64).sqrt();
            if m.abs() <= 3.0 * standard_error {
                return 0.0;
            }
            m.clamp(-Self::LIMIT, Self::LIMIT)
        };
        let translation = median(
            steps
                .iter()
                .filter(|s| s.pinned && s.d() >= CALIBRATION_MIN_DISTANCE)
                .filter_map(|s| {
                    let (ux, uy) = direction_of(&s.motion)?;
                    Some((s.residual.x * ux + s.residual.y * uy) / s.d())
                })
                .collect(),
        );
        let heading = median(
            steps
                .iter()
                .filter(|s| s.turn().abs() >= CALIBRATION_MIN_TURN)
                .map(|s| normalize_angle(s.residual.theta) / s.turn())
                .collect(),
        );
        Self {
            translation,
            heading,
        }
    }

    /// The correction to add to an odometry step `motion`, in the odometry pose's frame.
    fn correction(&self, motion: &Pose2) -> Pose2 {
        let (ux, uy) = direction_of(motion).unwrap_or((0.0, 0.0));
        let along = self.translation * motion.x.hypot(motion.y);
        Pose2::new(
            along * ux,
            along * uy,
            self.heading * normalize_angle(motion.theta),
        )
    }
}

/// One step's evidence for the variance fit: its motion and the residual's squares (after the
/// calibration), less the matcher's share.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sample {
    /// Step length, metres.
    d: f64,
    /// Turn, radians (absolute).
    theta: f64,
    /// `(r·e)² − σ_match²`, m², with `e` the direction the scan pins best (the odometry's
    /// variance per translation component, one draw).
    translation: f64,
    /// `r_θ² − σ_match,θ²`, rad².
    heading: f64,
    /// The matcher's variances at this step (for the outlier test).
    match_var: (f64, f64),
}

/// A fitted variance model `v = p₀ + p₁·u₁² + p₂·u₂²` (all `p ≥ 0`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct VarianceModel([f64; 3]);

impl VarianceModel {
    fn at(&self, u1: f64, u2: f64) -> f64 {
        self.0[0] + self.0[1] * u1 * u1 + self.0[2] * u2 * u2
    }
}

/// Non-negative weighted least squares of `y ≈ p·x` over the subsets of the three regressors
/// (few enough to try them all): the feasible fit with the least weighted residual.
fn nnls3(rows: &[([f64; 3], f64, f64)]) -> VarianceModel {
    let mut best: Option<(f64, [f64; 3])> = None;
    for mask in 1u8..8 {
        let idx: Vec<usize> = (0..3).filter(|k| mask & (1 << k) != 0).collect();
        let n = idx.len();
        let mut a = [[0.0f64; 3]; 3];
        let mut b = [0.0f64; 3];
        for (x, y, w) in rows {
            for (i, &ki) in idx.iter().enumerate() {
                b[i] += w * x[ki] * y;
                for (j, &kj) in idx.iter().enumerate() {
                    a[i][j] += w * x[ki] * x[kj];
                }
            }
        }
        let Some(sol) = solve(&a, &b, n) else {
            continue;
        };
        if sol.iter().take(n).any(|&p| !(p >= 0.0 && p.is_finite())) {
            continue;
        }
        let mut p = [0.0; 3];
        for (i, &ki) in idx.iter().enumerate() {
            p[ki] = sol[i];
        }
        let sse: f64 = rows
            .iter()
            .map(|(x, y, w)| w * (y - (p[0] * x[0] + p[1] * x[1] + p[2] * x[2])).powi(2))
            .sum();
        if best.is_none_or(|(e, _)| sse < e) {
            best = Some((sse, p));
        }
    }
    VarianceModel(best.map_or([0.0; 3], |(_, p)| p))
}

/// Solves the leading `n`×`n` block of `a·x = b` (Gaussian elimination with partial pivoting).
fn solve(a: &[[f64; 3]; 3], b: &[f64; 3], n: usize) -> Option<[f64; 3]> {
    let n = n.min(3);
    let mut m = *a;
    let mut v = *b;
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[pivot][col].abs() < 1e-300 {
            return None;
        }
        m.swap(col, pivot);
        v.swap(col, pivot);
        for row in col + 1..n {
            let f = m[row][col] / m[col][col];
            let pivot_row = m[col];
            for (x, p) in m[row].iter_mut().zip(pivot_row).take(n).skip(col) {
                *x -= f * p;
            }
            v[row] -= f * v[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..n).rev() {
        let tail: f64 = (row + 1..n).map(|k| m[row][k] * x[k]).sum();
        x[row] = (v[row] - tail) / m[row][row];
    }
    Some(x)
}

/// The running estimate of the odometry's error (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct OdometryQuality {
    /// Oldest first, at most [`WINDOW`].
    steps: VecDeque<Step>,
    /// The odometry's systematic error, from `steps`.
    calibration: Calibration,
    /// The fit over `steps`, once there are [`MIN_STEPS`] of them.
    fitted: Option<(VarianceModel, VarianceModel)>,
    /// The matcher's error relative to its configured step-independent terms, translation and
    /// heading (σ ratios), from the same fit.
    matcher_scale: Option<(f64, f64)>,
    /// How far the odometry was from the constant-velocity guess at each accepted match, metres
    /// (the latest, at most [`WINDOW`]).
    velocity_misses: VecDeque<f64>,
}

impl OdometryQuality {
    /// No steps seen.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records an accepted match of a fresh odometry step (`previous` the previous scan's pose,
    /// `odometry` the odometry's account of this one, `matched` the match, `information` its
    /// [`MatchResult::translation_information`](super::MatchResult::translation_information))
    /// and refits. `velocity` is the constant-velocity guess for the scan, if one was made.
    pub fn observe(
        &mut self,
        previous: &Pose2,
        odometry: &Pose2,
        matched: &Pose2,
        information: &[[f64; 2]; 2],
        velocity: Option<&Pose2>,
        c: &ScanMatchConfig,
    ) {
        let motion = previous.between(odometry);
        let shape = MatchShape::of(information);
        let m = scaled(matched_noise(&motion, c), shape.strong);
        // The firm direction, turned from the map frame into the odometry pose's.
        let (sn, cs) = (-odometry.theta).sin_cos();
        let (fx, fy) = shape.firm;
        let step = Step {
            motion,
            residual: odometry.between(matched),
            firm: (cs * fx - sn * fy, sn * fx + cs * fy),
            pinned: shape.ratio <= PINNED_RATIO,
            match_var: (m.sigma_m.powi(2), m.sigma_rad.powi(2)),
            flat_var: {
                let f = scaled(flat_noise(c), shape.strong);
                (f.sigma_m.powi(2), f.sigma_rad.powi(2))
            },
        };
        if !(step.residual.is_finite() && motion.is_finite()) {
            return;
        }
        // Standing still, both agree on nothing: such steps would only pull the medians down.
        if step.d() < c.node_min_distance && step.turn().abs() < c.node_min_angle {
            return;
        }
        if let Some(miss) = velocity
            .map(|v| distance(odometry, v))
            .filter(|m| m.is_finite())
        {
            if self.velocity_misses.len() >= WINDOW {
                self.velocity_misses.pop_front();
            }
            self.velocity_misses.push_back(miss);
        }
        if self.steps.len() >= WINDOW {
            self.steps.pop_front();
        }
        self.steps.push_back(step);
        self.calibration = Calibration::of(&self.steps);
        let fit = (self.steps.len() >= MIN_STEPS).then(|| self.fit(c));
        self.fitted = fit.map(|(t, h, _)| (t, h));
        self.matcher_scale = fit.map(|(_, _, k)| k);
    }

    /// The matcher's error relative to its configured step-independent terms
    /// (`matched_sigma_m`, `matched_sigma_rad`), translation and heading (σ ratios,
    /// [`MIN_MATCHER_SCALE`] ..= [`MAX_MATCHER_SCALE`]; see the module docs); 1 until the
    /// estimate exists.
    pub fn matcher_scale(&self) -> (f64, f64) {
        self.matcher_scale.unwrap_or((1.0, 1.0))
    }

    /// [`OdometryQuality::matcher_scale`], `None` until it is learnt.
    pub fn learnt_matcher_scale(&self) -> Option<(f64, f64)> {
        self.matcher_scale
    }

    /// The odometry's systematic error as estimated so far (zero until [`MIN_STEPS`] steps).
    pub fn calibration(&self) -> Calibration {
        self.calibration
    }

    /// The evidence for the variance fit: each step's residual after the calibration.
    fn samples(&self) -> Vec<Sample> {
        self.steps
            .iter()
            .map(|s| {
                let k = self.calibration.correction(&s.motion);
                // Residual from the calibrated odometry (small angles: corrections add).
                let (rx, ry) = (s.residual.x - k.x, s.residual.y - k.y);
                let along = rx * s.firm.0 + ry * s.firm.1;
                Sample {
                    d: s.d(),
                    theta: s.turn().abs(),
                    translation: along * along - s.match_var.0,
                    heading: normalize_angle(s.residual.theta - k.theta).powi(2) - s.match_var.1,
                    match_var: s.match_var,
                }
            })
            .collect()
    }

    /// Fits both odometry models and the matcher's scale (see the module docs).
    fn fit(&self, c: &ScanMatchConfig) -> (VarianceModel, VarianceModel, (f64, f64)) {
        let (t, h) = self.fit_odometry(c);
        let scale = (
            self.matcher_scale_of(&t, &h, c, true),
            self.matcher_scale_of(&t, &h, c, false),
        );
        (t, h, scale)
    }

    /// The matcher's σ relative to its step-independent configured one, in translation or
    /// heading, given the odometry's fitted model: the factor at which the residuals of the
    /// steps where the odometry's share is small (at most [`ODOMETRY_SHARE`] of that matcher
    /// variance) have the median a Gaussian's would. Its excess over the configured error is
    /// mostly in the odometry's fit already (which is against the configured matcher), so above
    /// 1 it shows only where the odometry is good, and there the odometry decides anyway.
    fn matcher_scale_of(
        &self,
        t: &VarianceModel,
        h: &VarianceModel,
        c: &ScanMatchConfig,
        translation: bool,
    ) -> f64 {
        // (residual², step-independent matcher variance, odometry variance) of the qualifying
        // steps.
        let rows: Vec<(f64, f64, f64)> = self
            .steps
            .iter()
            .filter_map(|s| {
                let k = self.calibration.correction(&s.motion);
                let o = floored_noise(t, h, &s.motion, c);
                let (r2, mv, ov) = if translation {
                    let (rx, ry) = (s.residual.x - k.x, s.residual.y - k.y);
                    let along = rx * s.firm.0 + ry * s.firm.1;
                    (along * along, s.flat_var.0, o.sigma_m.powi(2))
                } else {
                    let r = normalize_angle(s.residual.theta - k.theta);
                    (r * r, s.flat_var.1, o.sigma_rad.powi(2))
                };
                (ov <= ODOMETRY_SHARE * mv && r2.is_finite()).then_some((r2, mv, ov))
            })
            .collect();
        if rows.len() < MIN_STEPS {
            return 1.0;
        }
        // The median of r²/(k²·σ_m² + σ_o²) falls as k grows: bisect for MEDIAN_CHI2_1. Once per
        // scan, 32 medians: selected, not sorted.
        let mut z = Vec::with_capacity(rows.len());
        let mut median_at = |k2: f64| {
            z.clear();
            z.extend(
                rows.iter()
                    .map(|(r2, mv, ov)| r2 / (k2 * mv + ov).max(1e-30)),
            );
            let mid = z.len() / 2;
            z.select_nth_unstable_by(mid, f64::total_cmp);
            z.get(mid).copied().unwrap_or(0.0)
        };
        let (mut lo, mut hi) = (MIN_MATCHER_SCALE.powi(2), MAX_MATCHER_SCALE.powi(2));
        if median_at(hi) >= MEDIAN_CHI2_1 {
            return MAX_MATCHER_SCALE;
        }
        if median_at(lo) <= MEDIAN_CHI2_1 {
            return MIN_MATCHER_SCALE;
        }
        for _ in 0..30 {
            let mid = 0.5 * (lo + hi);
            if median_at(mid) > MEDIAN_CHI2_1 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        (0.5 * (lo + hi)).sqrt()
    }

    /// Fits both odometry models, against the matcher's configured error.
    fn fit_odometry(&self, c: &ScanMatchConfig) -> (VarianceModel, VarianceModel) {
        let samples = self.samples();
        // The model's inputs for one step: (u₁, u₂, odometry variance draw, matcher variance).
        let pick = |s: &Sample, translation: bool| {
            if translation {
                (s.d, s.theta, s.translation, s.match_var.0)
            } else {
                (s.theta, s.d, s.heading, s.match_var.1)
            }
        };
        let configured = |s: &Sample, translation: bool| {
            let f = OdometryNoise::of(&Pose2::new(s.d, 0.0, s.theta), c);
            (if translation { f.sigma_m } else { f.sigma_rad }).powi(2)
        };
        let one = |translation: bool| {
            // A robust start: the configured model scaled by the median ratio (the median of a
            // Gaussian's squared residual is `MEDIAN_CHI2` of its variance).
            let median_chi2 = MEDIAN_CHI2_1;
            let median_scale = |shape: &dyn Fn(&Sample) -> f64| {
                let mut ratios: Vec<f64> = samples
                    .iter()
                    .map(|s| {
                        let (_, _, y, mv) = pick(s, translation);
                        let floor = MIN_FRACTION * MIN_FRACTION * configured(s, translation);
                        ((y + mv) / median_chi2 - mv) / shape(s).max(floor)
                    })
                    .collect();
                ratios.sort_by(f64::total_cmp);
                ratios
                    .get(ratios.len() / 2)
                    .copied()
                    .unwrap_or(1.0)
                    .max(0.0)
            };
            let k2 = median_scale(&|s| configured(s, translation));
            let mut prior: Vec<f64> = samples
                .iter()
                .map(|s| k2 * configured(s, translation))
                .collect();
            let mut model = VarianceModel::default();
            for _ in 0..2 {
                let rows: Vec<([f64; 3], f64, f64)> = samples
                    .iter()
                    .zip(&prior)
                    .filter_map(|(s, &p)| {
                        let (u1, u2, y, mv) = pick(s, translation);
                        let v = p.max(0.0) + mv;
                        // Beyond three σ of the current model: a wrong match, left out.
                        (y + mv <= 9.0 * v).then_some((
                            [1.0, u1 * u1, u2 * u2],
                            y,
                            1.0 / (v * v).max(1e-30),
                        ))
                    })
                    .collect();
                model = nnls3(&rows);
                prior = samples
                    .iter()
                    .map(|s| {
                        let (u1, u2, _, _) = pick(s, translation);
                        model.at(u1, u2)
                    })
                    .collect();
            }
            // The shape from the fit, the scale from the median again: the matcher's errors have
            // heavier tails than a Gaussian, and a mean counts them as the odometry's.
            let k2 = median_scale(&|s| {
                let (u1, u2, _, _) = pick(s, translation);
                model.at(u1, u2)
            });
            VarianceModel(model.0.map(|p| p * k2))
        };
        (one(true), one(false))
    }

    /// Steps recorded (at most [`WINDOW`]).
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// How much the fusion leans on the odometry over the recorded steps: the median of the
    /// odometry's weight in translation and in heading (0: the match decides, 1: the odometry);
    /// `None` until the estimate exists.
    pub fn odometry_weight(&self, c: &ScanMatchConfig) -> Option<(f64, f64)> {
        self.fitted?;
        let mut t = Vec::with_capacity(self.steps.len());
        let mut h = Vec::with_capacity(self.steps.len());
        let (kt, kh) = self.matcher_scale();
        for s in &self.steps {
            let o = self.noise(&s.motion, c)?;
            let (ot, oh) = (o.sigma_m.powi(2), o.sigma_rad.powi(2));
            let (mt, mh) = (s.flat_var.0 * kt * kt, s.flat_var.1 * kh * kh);
            t.push(mt / (mt + ot).max(1e-18));
            h.push(mh / (mh + oh).max(1e-18));
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied()
        };
        Some((median(&mut t)?, median(&mut h)?))
    }

    /// True when no step is recorded.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// The odometry's estimated error over `motion`; `None` until [`MIN_STEPS`] steps are
    /// recorded. Never below [`MIN_FRACTION`] of the configured model: the odometry is never
    /// believed exact.
    pub fn noise(&self, motion: &Pose2, c: &ScanMatchConfig) -> Option<OdometryNoise> {
        let (t, h) = self.fitted.as_ref()?;
        Some(floored_noise(t, h, motion, c))
    }

    /// The error of the odometry's own, uncorrected account of a step over `motion`: the
    /// estimated error ([`OdometryQuality::noise`]) with the calibration's correction added, as
    /// the step it is taken for has not had it. `None` until [`MIN_STEPS`] steps are recorded.
    pub fn uncalibrated_noise(&self, motion: &Pose2, c: &ScanMatchConfig) -> Option<OdometryNoise> {
        let n = self.noise(motion, c)?;
        let k = self.calibration.correction(motion);
        Some(OdometryNoise {
            sigma_m: n.sigma_m.hypot(k.x.hypot(k.y)),
            sigma_rad: n.sigma_rad.hypot(normalize_angle(k.theta)),
        })
    }

    /// Fuses the match with the odometry's account of the step (see the module docs). Until the
    /// estimate exists, the match is taken as it is, with the matched step's configured error.
    pub fn fuse(
        &self,
        previous: &Pose2,
        odometry: &Pose2,
        matched: &Pose2,
        information: &[[f64; 2]; 2],
        velocity: Option<&Pose2>,
        c: &ScanMatchConfig,
    ) -> Fused {
        let shape = MatchShape::of(information);
        let configured = scaled(matched_noise(&previous.between(matched), c), shape.strong);
        let m = match self.matcher_scale {
            Some((kt, kh)) => {
                let f = scaled(flat_noise(c), shape.strong);
                OdometryNoise {
                    sigma_m: f.sigma_m * kt,
                    sigma_rad: f.sigma_rad * kh,
                }
            }
            None => configured,
        };
        let motion = previous.between(odometry);
        let odometry = &odometry.compose(&self.calibration.correction(&motion));
        let Some(o) = self.noise(&motion, c) else {
            return Fused {
                pose: *matched,
                noise: m,
                match_weight: (1.0, 1.0),
                glitch: false,
            };
        };
        // Translation, map frame: Σ_o = σ_o²·I, Σ_m from the match's shape; W = Σ_o (Σ_o + Σ_m)⁻¹.
        let sm = shape.covariance(m.sigma_m.powi(2));
        let (rx, ry) = (matched.x - odometry.x, matched.y - odometry.y);
        let sum_with =
            |ot2: f64, sm: &[[f64; 2]; 2]| [[ot2 + sm[0][0], sm[0][1]], [sm[1][0], ot2 + sm[1][1]]];
        let mut ot2 = o.sigma_m.powi(2);
        let mut glitch = false;
        // A residual beyond three σ of both errors together means one of them is an outlier. The
        // guard has already found the match plausible and the match's own shape is in Σ_m: it is
        // the odometry that slipped, so its variance grows to explain the residual (a Huber-like
        // kernel on the odometry's side), all of it when constant velocity backs the match. The
        // test is against the configured matcher error: the matcher's tails are heavier than the
        // learnt σ, which describes its typical step, and on a good odometry they would slip it.
        {
            let sum = sum_with(ot2, &shape.covariance(configured.sigma_m.powi(2)));
            let det = sum[0][0] * sum[1][1] - sum[0][1] * sum[1][0];
            if det > 1e-30 {
                let z2 =
                    (sum[1][1] * rx * rx - 2.0 * sum[0][1] * rx * ry + sum[0][0] * ry * ry) / det;
                if z2 > OUTLIER_Z2 {
                    ot2 *= z2 / OUTLIER_Z2;
                    let firm = shape.strong >= REFERENCE_INFORMATION && shape.ratio <= PINNED_RATIO;
                    glitch = firm && self.odometry_glitched(odometry, matched, velocity);
                    if glitch {
                        ot2 = ot2.max(0.5 * (rx * rx + ry * ry));
                    }
                }
            }
        }
        let sum = sum_with(ot2, &sm);
        let det = sum[0][0] * sum[1][1] - sum[0][1] * sum[1][0];
        let (wx, wy, fused_trace) = if det > 1e-30 {
            let inv = [
                [sum[1][1] / det, -sum[0][1] / det],
                [-sum[1][0] / det, sum[0][0] / det],
            ];
            // W·r = Σ_o·S⁻¹·r, and the fused covariance Σ_o − Σ_o S⁻¹ Σ_o.
            let (sx, sy) = (
                inv[0][0] * rx + inv[0][1] * ry,
                inv[1][0] * rx + inv[1][1] * ry,
            );
            let trace = 2.0 * ot2 - ot2 * ot2 * (inv[0][0] + inv[1][1]);
            (ot2 * sx, ot2 * sy, trace)
        } else {
            (rx, ry, 2.0 * m.sigma_m.powi(2))
        };
        let (mut or2, mr2) = (o.sigma_rad.powi(2), m.sigma_rad.powi(2));
        let rt2 = normalize_angle(matched.theta - odometry.theta).powi(2);
        let z2 = rt2 / (or2 + configured.sigma_rad.powi(2)).max(1e-18);
        if z2 > OUTLIER_Z2 {
            // The heading's variance grows at least to where the residual is at three σ: scaled
            // alone, the tiny variance of an odometry that has only been seen driving straight
            // would stay tiny at its first turn, take the turn (3-6° off on the issue's drift)
            // and give the graph an edge too firm to bend. (In translation the same costs a good
            // odometry its accuracy: the matcher's tails there would slip it.)
            or2 = (or2 * z2 / OUTLIER_Z2).max(rt2 / OUTLIER_Z2 - configured.sigma_rad.powi(2));
        }
        let wr = or2 / (or2 + mr2).max(1e-18);
        let pose = Pose2::new(
            odometry.x + wx,
            odometry.y + wy,
            normalize_angle(odometry.theta + wr * normalize_angle(matched.theta - odometry.theta)),
        );
        let wt = if rx.hypot(ry) > 1e-12 {
            (wx * rx + wy * ry) / (rx * rx + ry * ry)
        } else {
            ot2 / (ot2 + m.sigma_m.powi(2)).max(1e-18)
        };
        Fused {
            pose,
            noise: OdometryNoise {
                sigma_m: (0.5 * fused_trace).max(0.0).sqrt(),
                sigma_rad: (or2 * mr2 / (or2 + mr2).max(1e-18)).sqrt(),
            },
            match_weight: (wt, wr),
            glitch,
        }
    }

    /// Whether an odometry pose that slipped from `matched` is a glitch: the constant-velocity
    /// guess backs the match, and the odometry misses that guess by far more than usual.
    fn odometry_glitched(
        &self,
        odometry: &Pose2,
        matched: &Pose2,
        velocity: Option<&Pose2>,
    ) -> bool {
        let Some(v) = velocity else {
            return false;
        };
        if self.velocity_misses.len() < MIN_STEPS {
            return false;
        }
        let mut misses: Vec<f64> = self.velocity_misses.iter().copied().collect();
        misses.sort_by(f64::total_cmp);
        let Some(&typical) = misses.get(misses.len() / 2) else {
            return false;
        };
        distance(matched, v) < VELOCITY_BACKS_MATCH * distance(matched, odometry)
            && distance(odometry, v) > ODOMETRY_MISSES_VELOCITY * typical
    }
}

/// The odometry's error over `motion` by the fitted models `t` (translation) and `h` (heading),
/// never below [`MIN_FRACTION`] of the configured model.
fn floored_noise(
    t: &VarianceModel,
    h: &VarianceModel,
    motion: &Pose2,
    c: &ScanMatchConfig,
) -> OdometryNoise {
    let d = motion.x.hypot(motion.y);
    let theta = normalize_angle(motion.theta).abs();
    let floor = OdometryNoise::of(motion, c);
    OdometryNoise {
        sigma_m: t.at(d, theta).sqrt().max(MIN_FRACTION * floor.sigma_m),
        sigma_rad: h.at(theta, d).sqrt().max(MIN_FRACTION * floor.sigma_rad),
    }
}

/// Distance between two poses' positions, metres.
fn distance(a: &Pose2, b: &Pose2) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

/// The scan information (the larger eigenvalue of `translation_information`, summed over the
/// points) at which the configured match error holds: the median on the Intel corrected log (180
/// beams over 180°, to 50 m).
pub const REFERENCE_INFORMATION: f64 = 7600.0;

/// The configured match error for a scan whose information along its firm direction is `strong`:
/// a scan that pins the pose less (fewer or shorter beams) has a larger translation error, as
/// `1/√information`. (Scaling the heading's too cost the synthetic loop test its 1° bound.)
fn scaled(m: OdometryNoise, strong: f64) -> OdometryNoise {
    let factor = if strong > 0.0 {
        (REFERENCE_INFORMATION / strong).max(1.0).sqrt()
    } else {
        1.0
    };
    OdometryNoise {
        sigma_m: m.sigma_m * factor,
        sigma_rad: m.sigma_rad,
    }
}

/// The shape of a match's translation uncertainty, from its information matrix.
#[derive(Clone, Copy, Debug, PartialEq)]
struct MatchShape {
    /// Unit vector the scan pins best (map frame).
    firm: (f64, f64),
    /// Variance along the perpendicular, relative to along `firm` (1 ..= [`MAX_ANISOTROPY`]).
    ratio: f64,
    /// The information along `firm` (the larger eigenvalue); 0 when there is none.
    strong: f64,
}

impl MatchShape {
    fn of(information: &[[f64; 2]; 2]) -> Self {
        let a = information[0][0];
        let b = 0.5 * (information[0][1] + information[1][0]);
        let c = information[1][1];
        let mean = 0.5 * (a + c);
        let diff = (0.5 * (a - c)).hypot(b);
        let (strong, weak) = (mean + diff, mean - diff);
        if !(strong.is_finite() && weak.is_finite()) || strong <= 0.0 {
            return Self {
                firm: (1.0, 0.0),
                ratio: 1.0,
                strong: 0.0,
            };
        }
        let phi = 0.5 * (2.0 * b).atan2(a - c);
        Self {
            firm: (phi.cos(), phi.sin()),
            ratio: (strong / weak.max(strong / MAX_ANISOTROPY)).clamp(1.0, MAX_ANISOTROPY),
            strong,
        }
    }

    /// The covariance for variance `var` along the firm direction.
    fn covariance(&self, var: f64) -> [[f64; 2]; 2] {
        let (ex, ey) = self.firm;
        let (px, py) = (-ey, ex);
        let weak = var * self.ratio;
        [
            [
                var * ex * ex + weak * px * px,
                var * ex * ey + weak * px * py,
            ],
            [
                var * ex * ey + weak * px * py,
                var * ey * ey + weak * py * py,
            ],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A match that pins both directions equally, with the reference information.
    const ISOTROPIC: [[f64; 2]; 2] = [[REFERENCE_INFORMATION, 0.0], [0.0, REFERENCE_INFORMATION]];

    /// Deterministic standard-normal values (Box–Muller on two low-discrepancy sequences).
    fn jitter(i: usize) -> f64 {
        let u = ((i as f64 + 0.5) * 0.618_033_988_749_895).fract();
        let v = ((i as f64 + 0.5) * 0.754_877_666_246_692_7).fract();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn run(odometry_error_m: f64, match_error_m: f64) -> (OdometryQuality, ScanMatchConfig) {
        let c = ScanMatchConfig::default();
        let mut q = OdometryQuality::new();
        let mut previous = Pose2::default();
        for i in 0..100 {
            let truth = previous.compose(&Pose2::new(0.5, 0.0, 0.0));
            let odometry = truth.compose(&Pose2::new(
                odometry_error_m * jitter(i),
                odometry_error_m * jitter(i + 7),
                0.0,
            ));
            let matched = truth.compose(&Pose2::new(
                match_error_m * jitter(i + 13),
                match_error_m * jitter(i + 29),
                0.0,
            ));
            q.observe(&previous, &odometry, &matched, &ISOTROPIC, None, &c);
            previous = truth;
        }
        (q, c)
    }

    #[test]
    fn good_odometry_keeps_the_step_on_the_odometry() {
        // Odometry errors of 1 mm, matcher errors of 2 cm (its configured error at 0.5 m).
        let (q, c) = run(0.001, 0.02);
        let n = q
            .noise(&Pose2::new(0.5, 0.0, 0.0), &c)
            .expect("enough steps");
        assert!(n.sigma_m < 0.005, "{n:?}");
        let previous = Pose2::default();
        let odometry = Pose2::new(0.5, 0.0, 0.0);
        let matched = Pose2::new(0.45, 0.03, 0.0);
        let fused = q.fuse(&previous, &odometry, &matched, &ISOTROPIC, None, &c);
        assert!(fused.match_weight.0 < 0.1, "{fused:?}");
        assert!((fused.pose.x - 0.5).abs() < 0.005, "{fused:?}");
        assert!(fused.noise.sigma_m < matched_noise(&odometry, &c).sigma_m);
    }

    #[test]
    fn poor_odometry_leaves_the_step_to_the_matcher() {
        // Odometry errors of 10 cm per half metre, matcher errors of 1 cm.
        let (q, c) = run(0.1, 0.01);
        let n = q
            .noise(&Pose2::new(0.5, 0.0, 0.0), &c)
            .expect("enough steps");
        assert!((n.sigma_m - 0.1).abs() < 0.03, "{n:?}");
        let fused = q.fuse(
            &Pose2::default(),
            &Pose2::new(0.5, 0.0, 0.0),
            &Pose2::new(0.4, 0.05, 0.0),
            &ISOTROPIC,
            None,
            &c,
        );
        assert!(fused.match_weight.0 > 0.8, "{fused:?}");
        assert!((fused.pose.x - 0.4).abs() < 0.02, "{fused:?}");
    }

    #[test]
    fn a_systematic_over_run_and_over_turn_are_calibrated_out() {
        // The odometry reads 3 % too far and turns 10 % too much; the matcher has 5 mm of noise.
        let c = ScanMatchConfig::default();
        let mut q = OdometryQuality::new();
        let mut previous = Pose2::default();
        let step = Pose2::new(0.5, 0.0, 0.1);
        for i in 0..100 {
            let truth = previous.compose(&step);
            let odometry = previous.compose(&Pose2::new(0.5 * 1.03, 0.0, 0.11));
            let matched = truth.compose(&Pose2::new(0.005 * jitter(i), 0.005 * jitter(i + 3), 0.0));
            q.observe(&previous, &odometry, &matched, &ISOTROPIC, None, &c);
            previous = truth;
        }
        let k = q.calibration();
        assert!((k.translation - (1.0 / 1.03 - 1.0)).abs() < 0.005, "{k:?}");
        assert!((k.heading - (0.1 / 0.11 - 1.0)).abs() < 0.01, "{k:?}");
        // The next step: the fused pose follows the calibrated odometry, i.e. the truth.
        let odometry = previous.compose(&Pose2::new(0.5 * 1.03, 0.0, 0.11));
        let truth = previous.compose(&step);
        let fused = q.fuse(&previous, &odometry, &truth, &ISOTROPIC, None, &c);
        let e = truth.between(&fused.pose);
        assert!(e.x.hypot(e.y) < 0.003 && e.theta.abs() < 0.002, "{e:?}");
        // Good odometry is not "corrected" by the matcher's noise.
        let (q, _) = run(0.001, 0.02);
        assert_eq!(q.calibration(), Calibration::default());
    }

    #[test]
    fn an_odometry_glitch_that_constant_velocity_exposes_is_left_to_the_match() {
        // Good odometry (1 mm), matches good to 1 cm, constant velocity that predicts them to
        // about 1 cm: steps of 0.23 m at a steady speed.
        let c = ScanMatchConfig::default();
        let mut q = OdometryQuality::new();
        let mut previous = Pose2::default();
        let step = Pose2::new(0.23, 0.0, 0.0);
        let off = |p: &Pose2, sigma: f64, i: usize| {
            p.compose(&Pose2::new(sigma * jitter(i), sigma * jitter(i + 7), 0.0))
        };
        for i in 0..100 {
            let truth = previous.compose(&step);
            let (odometry, matched) = (off(&truth, 0.001, i), off(&truth, 0.01, i + 13));
            let velocity = off(&truth, 0.005, i + 41);
            q.observe(
                &previous,
                &odometry,
                &matched,
                &ISOTROPIC,
                Some(&velocity),
                &c,
            );
            previous = truth;
        }
        // The odometry, sampled off the scan's time, reads 0.37 m; the match and constant
        // velocity agree on 0.23 m.
        let truth = previous.compose(&step);
        let odometry = previous.compose(&Pose2::new(0.37, 0.0, 0.0));
        let glitched = q.fuse(&previous, &odometry, &truth, &ISOTROPIC, Some(&truth), &c);
        assert!(glitched.glitch, "{glitched:?}");
        assert!(distance(&glitched.pose, &truth) < 0.01, "{glitched:?}");
        // Without constant velocity's word the slip grows the odometry's variance only to 3 σ,
        // and the odometry keeps most of its say.
        let slipped = q.fuse(&previous, &odometry, &truth, &ISOTROPIC, None, &c);
        assert!(!slipped.glitch, "{slipped:?}");
        assert!(distance(&slipped.pose, &truth) > 0.05, "{slipped:?}");
        // A match 0.14 m off good odometry that constant velocity does not back is a matcher
        // error: the odometry keeps the step.
        let wrong = truth.compose(&Pose2::new(-0.14, 0.0, 0.0));
        let kept = q.fuse(&previous, &truth, &wrong, &ISOTROPIC, Some(&truth), &c);
        assert!(!kept.glitch, "{kept:?}");
        assert!(distance(&kept.pose, &truth) < 0.01, "{kept:?}");
    }

    /// Poor odometry (10 % of every step and turn) and a matcher with `match_m` / `match_rad` of
    /// error, on steps like Intel's: two 0.8 m drives (turning 0.01 rad) to every half-radian
    /// turn in place (that moves 3 cm).
    fn run_mixed(match_m: f64, match_rad: f64) -> (OdometryQuality, ScanMatchConfig, Pose2) {
        let c = ScanMatchConfig::default();
        let mut q = OdometryQuality::new();
        let mut rng = crate::mapping::drift::SplitMix64::new(13);
        let mut previous = Pose2::default();
        for i in 0..200 {
            let step = if i % 3 == 0 {
                Pose2::new(0.03, 0.0, 0.5)
            } else {
                Pose2::new(0.8, 0.0, 0.1)
            };
            let truth = previous.compose(&step);
            let d = step.x.hypot(step.y);
            let odometry = previous.compose(&Pose2::new(
                step.x + 0.1 * d * rng.normal(),
                step.y + 0.1 * d * rng.normal(),
                step.theta + 0.1 * step.theta.abs() * rng.normal(),
            ));
            let matched = truth.compose(&Pose2::new(
                match_m * rng.normal(),
                match_m * rng.normal(),
                match_rad * rng.normal(),
            ));
            q.observe(&previous, &odometry, &matched, &ISOTROPIC, None, &c);
            previous = truth;
        }
        (q, c, previous)
    }

    #[test]
    fn the_matchers_own_error_is_learnt_where_the_odometry_cannot_err() {
        // The matcher is 2.5 times better than configured (1 cm): the turns in place, where the
        // odometry's translation error is 3 mm, show it. No step shows its heading error alone
        // (every drive turns a little), so that stays as configured.
        let (q, c, previous) = run_mixed(0.004, 0.002);
        let (kt, kh) = q.matcher_scale();
        assert!((kt - 0.4).abs() < 0.1, "{kt}");
        assert_eq!(kh, 1.0);
        // So a poor odometry gets its due share of a drive, under 1 % (σ 0.4 cm against 8 cm),
        // not the 10 % the configured 1 cm + 2 cm/m would give it.
        let odometry = previous.compose(&Pose2::new(0.8, 0.0, 0.1));
        let matched = previous.compose(&Pose2::new(0.75, 0.03, 0.1));
        let fused = q.fuse(&previous, &odometry, &matched, &ISOTROPIC, None, &c);
        assert!(fused.match_weight.0 > 0.97, "{fused:?}");
        // A matcher worse than configured: its excess at the turns is taken for the odometry's
        // (the odometry's fit is against the configured matcher), the scale stays 1, and the
        // odometry keeps more of its say.
        let (worse, _, _) = run_mixed(0.02, 0.002);
        assert_eq!(worse.matcher_scale(), (1.0, 1.0));
        let leaned = worse.fuse(&previous, &odometry, &matched, &ISOTROPIC, None, &c);
        assert!(leaned.match_weight.0 < fused.match_weight.0, "{leaned:?}");
        // Good odometry: every step shows the matcher alone, and its scale is learnt either way
        // (1 cm configured without the growth with the step), while the odometry keeps the step.
        let (worse, _) = run(0.001, 0.02);
        assert!(
            (worse.matcher_scale().0 - 2.0).abs() < 0.5,
            "{:?}",
            worse.matcher_scale()
        );
        let (q, c) = run(0.001, 0.004);
        let (kt, _) = q.matcher_scale();
        assert!((kt - 0.4).abs() < 0.1, "{kt}");
        let fused = q.fuse(
            &Pose2::default(),
            &Pose2::new(0.5, 0.0, 0.0),
            &Pose2::new(0.49, 0.005, 0.0),
            &ISOTROPIC,
            None,
            &c,
        );
        assert!(fused.match_weight.0 < 0.1, "{fused:?}");
    }

    #[test]
    fn a_first_turn_after_straight_driving_is_not_left_to_the_odometry() {
        // Good odometry seen only driving straight: its heading error there is nil, so its
        // learnt heading error at a turn is the floor. The first turn reads 3° too far, and the
        // match (2 mrad of error on the drives) has it right.
        let c = ScanMatchConfig::default();
        let mut q = OdometryQuality::new();
        let mut rng = crate::mapping::drift::SplitMix64::new(5);
        let mut previous = Pose2::default();
        for _ in 0..60 {
            let truth = previous.compose(&Pose2::new(0.5, 0.0, 0.0));
            let odometry = truth.compose(&Pose2::new(0.001 * rng.normal(), 0.0, 0.0));
            let matched = truth.compose(&Pose2::new(
                0.004 * rng.normal(),
                0.004 * rng.normal(),
                0.002 * rng.normal(),
            ));
            q.observe(&previous, &odometry, &matched, &ISOTROPIC, None, &c);
            previous = truth;
        }
        let truth = previous.compose(&Pose2::new(0.0, 0.0, 0.5));
        let odometry = previous.compose(&Pose2::new(0.0, 0.0, 0.5 + 3f64.to_radians()));
        let fused = q.fuse(&previous, &odometry, &truth, &ISOTROPIC, None, &c);
        let off = normalize_angle(fused.pose.theta - truth.theta).abs();
        assert!(
            off < 0.5f64.to_radians(),
            "{}° off: {fused:?}",
            off.to_degrees()
        );
        // And the graph edge is not so firm that the closures could not bend it.
        assert!(fused.noise.sigma_rad > 0.001, "{fused:?}");
    }

    #[test]
    fn until_enough_steps_the_match_is_taken_as_it_is() {
        let c = ScanMatchConfig::default();
        let mut q = OdometryQuality::new();
        let (p, o, m) = (
            Pose2::default(),
            Pose2::new(0.5, 0.0, 0.0),
            Pose2::new(0.45, 0.01, 0.01),
        );
        for _ in 1..MIN_STEPS {
            q.observe(&p, &o, &m, &ISOTROPIC, None, &c);
        }
        assert_eq!(q.noise(&o, &c), None);
        assert_eq!(q.fuse(&p, &o, &m, &ISOTROPIC, None, &c).pose, m);
        q.observe(&p, &o, &m, &ISOTROPIC, None, &c);
        assert!(q.noise(&o, &c).is_some());
    }
}

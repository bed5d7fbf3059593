//! How far a trajectory's poses disagree with its own scans, pose by pose
//! (`rescue-station pose-jitter`).
//!
//! Each scan is aligned onto the scan `gap` before it by point-to-line ICP
//! ([`crate::mapping::icp`]), started where the trajectory puts them; what ICP then does to the
//! later pose (heading, and position in the map frame) is the pair's *correction*. If every pose
//! carries an independent error `e_k` of standard deviation σ, the correction of the pair
//! (k, k+g) is `e_k − e_{k+g}` plus ICP's own error, so the corrections of the pairs (k, k+g) and
//! (k+g, k+2g), which share the pose k+g, have covariance `−σ²`: σ is measured without knowing
//! ICP's own error, as long as that is independent from pair to pair. (A scan whose own points
//! pull it one way, e.g. a scan distorted by the robot's motion during the sweep, counts as that
//! pose's error: no single pose is right for it, and a trajectory that follows the scans exactly
//! disagrees with the given one by just this σ.)
//!
//! Why it matters: a *reference* trajectory with jitter puts a floor under every estimate scored
//! against it that follows the scans. A relation between two poses `d` metres apart is turned by
//! the first pose's heading, so a heading error of σ costs about `0.8·σ·d` on it; the positions'
//! jitter adds about `1.8·σ` (two poses, two axes). On the Intel corrected log, the truth of the
//! drift-added check, the heading jitters by 0.30–0.39° and the position by 1.2–1.4 cm per axis:
//! the same jitter added to exact poses scores 0.021–0.026 m on that check's nearby pairs and
//! 0.067–0.086 m on its far-apart pairs (docs/scan-matching.md).

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::icp::{ReferenceScan, SCAN_TO_SCAN};

/// A scan's end points (sensor frame, scan order) and the pose a trajectory gives it.
#[derive(Clone, Debug, PartialEq)]
pub struct PosedScan {
    /// End points in the sensor frame, in scan order.
    pub points_in_sensor: Vec<(f64, f64)>,
    /// Sensor pose in the map frame.
    pub pose: Pose2,
}

/// The measurement for one gap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseJitter {
    /// Scans between the two of each pair (1: consecutive scans).
    pub gap: usize,
    /// Pairs ICP aligned.
    pub pairs: usize,
    /// Pairs ICP could not align within [`SCAN_TO_SCAN`] (too little overlap, a corridor along its
    /// length, or a correction beyond its limits).
    pub refused: usize,
    /// Root mean square of the heading corrections, radians.
    pub heading_correction_rms_rad: f64,
    /// Root mean square of the position corrections (their length), metres.
    pub position_correction_rms_m: f64,
    /// Pairs of aligned pairs that share a pose (the covariances' sample).
    pub shared: usize,
    /// Covariance of the heading corrections of the pairs that share a pose, rad².
    pub heading_covariance_rad2: f64,
    /// Covariance of the position corrections (map frame) of the pairs that share a pose, summed
    /// over x and y, m².
    pub position_covariance_m2: f64,
}

impl PoseJitter {
    /// σ of each pose's own heading error, radians (0 when the covariance is not negative: no
    /// jitter to see).
    pub fn heading_sd_rad(&self) -> f64 {
        (-self.heading_covariance_rad2).max(0.0).sqrt()
    }

    /// σ of each pose's own position error, per axis, metres (0 as for the heading).
    pub fn position_sd_m(&self) -> f64 {
        (-0.5 * self.position_covariance_m2).max(0.0).sqrt()
    }
}

/// What ICP moved the later pose of a pair by, map frame: x, y (metres) and heading (radians).
type Correction = [f64; 3];

/// Measures the jitter at `gap` (≥ 1) over `scans`, consecutive in time. `None` when fewer than
/// 10 pairs sharing a pose were aligned: too little to say anything.
///
/// The position corrections are in the map frame: the earlier scan stays where the trajectory
/// put it, so the later pose's correction holds the earlier pose's error with one sign and its own
/// with the other, as the heading's does.
pub fn pose_jitter(scans: &[PosedScan], gap: usize) -> Option<PoseJitter> {
    let gap = gap.max(1);
    let corrections: Vec<Option<Correction>> = scans
        .iter()
        .zip(scans.iter().skip(gap))
        .map(|(a, b)| correction(a, b))
        .collect();
    let aligned: Vec<Correction> = corrections.iter().flatten().copied().collect();
    let pairs = aligned.len();
    let shared_pairs: Vec<(Correction, Correction)> = corrections
        .iter()
        .zip(corrections.iter().skip(gap))
        .filter_map(|(a, b)| Some(((*a)?, (*b)?)))
        .collect();
    let shared = shared_pairs.len();
    if shared < 10 {
        return None;
    }
    let covariance = |k: usize| {
        let n = shared as f64;
        let at = |c: &Correction| c.get(k).copied().unwrap_or(0.0);
        let (ma, mb) = shared_pairs
            .iter()
            .fold((0.0, 0.0), |(x, y), (a, b)| (x + at(a) / n, y + at(b) / n));
        shared_pairs
            .iter()
            .map(|(a, b)| (at(a) - ma) * (at(b) - mb))
            .sum::<f64>()
            / n
    };
    let mean_square =
        |f: &dyn Fn(&Correction) -> f64| aligned.iter().map(f).sum::<f64>() / pairs.max(1) as f64;
    Some(PoseJitter {
        gap,
        pairs,
        refused: corrections.len() - pairs,
        heading_correction_rms_rad: mean_square(&|&[_, _, t]| t * t).sqrt(),
        position_correction_rms_m: mean_square(&|&[x, y, _]| x * x + y * y).sqrt(),
        shared,
        heading_covariance_rad2: covariance(2),
        position_covariance_m2: covariance(0) + covariance(1),
    })
}

/// What ICP does to `later`'s pose when its points are aligned onto `earlier`'s.
fn correction(earlier: &PosedScan, later: &PosedScan) -> Option<Correction> {
    if !(earlier.pose.is_finite() && later.pose.is_finite()) {
        return None;
    }
    let r = ReferenceScan::new(&earlier.points_in_sensor, &earlier.pose).refine(
        &later.points_in_sensor,
        &later.pose,
        &SCAN_TO_SCAN,
    )?;
    Some([
        r.pose.x - later.pose.x,
        r.pose.y - later.pose.y,
        normalize_angle(r.pose.theta - later.pose.theta),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::drift::SplitMix64;
    use crate::mapping::icp::tests::{Wall, cast};

    /// Where the room lies in the map: off the axes.
    const PLACE: Pose2 = Pose2 {
        x: 0.31,
        y: -0.17,
        theta: 0.2,
    };

    /// Walls of a 14 m × 9 m room with furniture clear of [`lap`]'s path.
    fn walls() -> Vec<Wall> {
        [
            ((0.0, 0.0), (14.0, 0.0)),
            ((14.0, 0.0), (14.0, 9.0)),
            ((14.0, 9.0), (0.0, 9.0)),
            ((0.0, 9.0), (0.0, 0.0)),
            ((1.5, 1.0), (3.0, 1.0)),
            ((3.0, 1.0), (3.0, 2.0)),
            ((9.5, 7.5), (11.0, 8.2)),
            ((7.0, 7.8), (7.0, 9.0)),
            ((10.0, 1.0), (11.2, 1.9)),
            ((2.0, 6.5), (3.0, 7.5)),
        ]
        .iter()
        .map(|&(a, b)| {
            (
                PLACE.transform_point(a.0, a.1),
                PLACE.transform_point(b.0, b.1),
            )
        })
        .collect()
    }

    /// 181 beams over 180° from `truth`, with 1 cm (σ) range noise.
    fn points_from(truth: &Pose2, rng: &mut SplitMix64) -> Vec<(f64, f64)> {
        let segs = walls();
        (0..181)
            .filter_map(|k| {
                let a = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * f64::from(k) / 180.0;
                let range = cast((truth.x, truth.y), truth.theta + a, &segs)?;
                let r = range + 0.01 * rng.normal();
                let (s, c) = a.sin_cos();
                Some((r * c, r * s))
            })
            .collect()
    }

    /// Scans in [`lap`]: enough that the covariances' sampling error stays near 5 %.
    const LAP_SCANS: u32 = 1200;

    /// A lap of the room, scans 1–2 cm and 0.3° apart, with each pose off by independent errors:
    /// σ `jitter_deg` in heading and `jitter_m` along each axis.
    fn lap(jitter_deg: f64, jitter_m: f64) -> Vec<PosedScan> {
        let mut rng = SplitMix64::new(7);
        (0..LAP_SCANS)
            .map(|k| {
                let phase = f64::from(k) / f64::from(LAP_SCANS) * std::f64::consts::TAU;
                let truth = PLACE.compose(&Pose2::new(
                    7.0 + 3.5 * phase.cos(),
                    4.5 + 2.2 * phase.sin(),
                    phase + std::f64::consts::FRAC_PI_2,
                ));
                let points_in_sensor = points_from(&truth, &mut rng);
                let (ex, ey) = (jitter_m * rng.normal(), jitter_m * rng.normal());
                let et = jitter_deg.to_radians() * rng.normal();
                PosedScan {
                    points_in_sensor,
                    pose: Pose2::new(
                        truth.x + ex,
                        truth.y + ey,
                        normalize_angle(truth.theta + et),
                    ),
                }
            })
            .collect()
    }

    #[test]
    fn the_jitter_added_to_exact_poses_is_found_at_every_gap() {
        for gap in 1..=3 {
            let clean = pose_jitter(&lap(0.0, 0.0), gap).expect("enough pairs");
            let noisy = pose_jitter(&lap(0.5, 0.01), gap).expect("enough pairs");
            assert!(
                clean.pairs > 1190 - gap && noisy.pairs > 1190 - gap,
                "{clean:?} {noisy:?}"
            );
            assert!(clean.heading_sd_rad().to_degrees() < 0.1, "{clean:?}");
            assert!(clean.position_sd_m() < 0.002, "{clean:?}");
            let heading = noisy.heading_sd_rad().to_degrees();
            assert!(
                (0.4..0.6).contains(&heading),
                "gap {gap}: {heading:.3}° {noisy:?}"
            );
            let position = noisy.position_sd_m();
            assert!(
                (0.008..0.012).contains(&position),
                "gap {gap}: {position:.4} m {noisy:?}"
            );
            // The corrections themselves carry two poses' errors and ICP's.
            assert!(
                noisy.heading_correction_rms_rad.to_degrees() > 0.6,
                "{noisy:?}"
            );
            assert!(noisy.position_correction_rms_m > 0.016, "{noisy:?}");
        }
    }

    #[test]
    fn too_few_scans_or_broken_poses_say_nothing() {
        let lap = lap(0.0, 0.0);
        assert!(pose_jitter(lap.get(..8).unwrap_or_default(), 1).is_none());
        let broken: Vec<PosedScan> = lap
            .iter()
            .map(|s| PosedScan {
                pose: Pose2::new(f64::NAN, 0.0, 0.0),
                ..s.clone()
            })
            .collect();
        assert!(pose_jitter(&broken, 1).is_none());
    }
}

//! How far a trajectory's headings disagree with its own scans, pose by pose
//! (`rescue-station heading-jitter`).
//!
//! Each scan is aligned onto the scan `gap` before it by point-to-line ICP
//! ([`crate::mapping::icp`]), started at the relative pose the trajectory gives them; the heading
//! ICP adds is the pair's *correction*. If every pose's heading carries an independent error `e_k` of standard deviation
//! σ, the correction of the pair (k, k+g) is `e_k − e_{k+g}` plus ICP's own error, so the
//! corrections of the pairs (k, k+g) and (k+g, k+2g), which share the pose k+g, have covariance
//! `−σ²`: σ is measured without knowing ICP's own error, as long as that is independent from pair
//! to pair. (A scan whose own points pull its heading one way, e.g. a scan distorted by the robot's
//! motion during the sweep, counts as that pose's error: no single heading is right for it.)
//!
//! Why it matters: a relation between two poses `d` metres apart is turned by the first pose's
//! heading, so a heading error of σ costs about `0.8·σ·d` on it. A *reference* trajectory with
//! heading jitter puts that floor under every estimate scored against it: on the Intel corrected
//! log (the truth of the drift-added check) the jitter is 0.30–0.39°: the same jitter added to the
//! exact poses scores 0.06–0.08 m on that check's far-apart pairs (docs/scan-matching.md).

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::icp::{IcpSettings, ReferenceScans};

/// What ICP is allowed to do to a pair: a robust kernel of 2 cm, and no more than 0.3 m or 6° of
/// correction (beyond that the pair is refused: ICP found another wall, or the trajectory is
/// broken there).
pub const ICP_SETTINGS: IcpSettings = IcpSettings {
    max_distance: 0.2,
    kernel: 0.02,
    max_shift_m: 0.3,
    max_turn_rad: 0.1,
};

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
pub struct HeadingJitter {
    /// Scans between the two of each pair (1: consecutive scans).
    pub gap: usize,
    /// Pairs ICP aligned.
    pub pairs: usize,
    /// Pairs ICP could not align within [`ICP_SETTINGS`] (too little overlap, a corridor along its
    /// length, or a correction beyond its limits).
    pub refused: usize,
    /// Root mean square of the heading corrections, radians.
    pub correction_rms_rad: f64,
    /// Pairs of aligned pairs that share a pose (the covariance's sample).
    pub shared: usize,
    /// Covariance of the corrections of the pairs that share a pose, rad².
    pub shared_covariance_rad2: f64,
}

impl HeadingJitter {
    /// σ of each pose's own heading error, radians (0 when the covariance is not negative: no
    /// jitter to see).
    pub fn jitter_sd_rad(&self) -> f64 {
        (-self.shared_covariance_rad2).max(0.0).sqrt()
    }
}

/// Measures the jitter at `gap` (≥ 1) over `scans`, consecutive in time. `None` when fewer than
/// 10 pairs sharing a pose were aligned: too little to say anything.
pub fn heading_jitter(scans: &[PosedScan], gap: usize) -> Option<HeadingJitter> {
    let gap = gap.max(1);
    let corrections: Vec<Option<f64>> = scans
        .iter()
        .zip(scans.iter().skip(gap))
        .map(|(a, b)| correction(a, b))
        .collect();
    let aligned: Vec<f64> = corrections.iter().flatten().copied().collect();
    let pairs = aligned.len();
    let shared_pairs: Vec<(f64, f64)> = corrections
        .iter()
        .zip(corrections.iter().skip(gap))
        .filter_map(|(a, b)| Some(((*a)?, (*b)?)))
        .collect();
    let shared = shared_pairs.len();
    if shared < 10 {
        return None;
    }
    let n = shared as f64;
    let (ma, mb) = shared_pairs
        .iter()
        .fold((0.0, 0.0), |(x, y), &(a, b)| (x + a / n, y + b / n));
    let covariance = shared_pairs
        .iter()
        .map(|&(a, b)| (a - ma) * (b - mb))
        .sum::<f64>()
        / n;
    let rms = (aligned.iter().map(|c| c * c).sum::<f64>() / pairs.max(1) as f64).sqrt();
    Some(HeadingJitter {
        gap,
        pairs,
        refused: corrections.len() - pairs,
        correction_rms_rad: rms,
        shared,
        shared_covariance_rad2: covariance,
    })
}

/// The heading ICP adds to `later`'s pose when its points are aligned onto `earlier`'s.
fn correction(earlier: &PosedScan, later: &PosedScan) -> Option<f64> {
    if !(earlier.pose.is_finite() && later.pose.is_finite()) {
        return None;
    }
    let mut reference = ReferenceScans::default();
    reference.push(&earlier.points_in_sensor, &earlier.pose, 1);
    let r = reference.refine(&later.points_in_sensor, &later.pose, &ICP_SETTINGS)?;
    Some(normalize_angle(r.pose.theta - later.pose.theta))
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

    /// A lap of the room, 300 scans 4–5 cm and 1–2° apart, with each pose's heading off by an
    /// independent error of σ `jitter_deg` (the positions are exact).
    fn lap(jitter_deg: f64) -> Vec<PosedScan> {
        let mut rng = SplitMix64::new(7);
        (0..300)
            .map(|k| {
                let phase = f64::from(k) / 300.0 * std::f64::consts::TAU;
                let truth = PLACE.compose(&Pose2::new(
                    7.0 + 3.5 * phase.cos(),
                    4.5 + 2.2 * phase.sin(),
                    phase + std::f64::consts::FRAC_PI_2,
                ));
                let points_in_sensor = points_from(&truth, &mut rng);
                let error = jitter_deg.to_radians() * rng.normal();
                PosedScan {
                    points_in_sensor,
                    pose: Pose2::new(truth.x, truth.y, normalize_angle(truth.theta + error)),
                }
            })
            .collect()
    }

    #[test]
    fn the_jitter_added_to_exact_headings_is_found_at_every_gap() {
        for gap in 1..=3 {
            let clean = heading_jitter(&lap(0.0), gap).expect("enough pairs");
            let noisy = heading_jitter(&lap(0.5), gap).expect("enough pairs");
            assert!(
                clean.pairs > 290 - gap && noisy.pairs > 290 - gap,
                "{clean:?} {noisy:?}"
            );
            assert!(clean.jitter_sd_rad().to_degrees() < 0.1, "{clean:?}");
            let found = noisy.jitter_sd_rad().to_degrees();
            assert!(
                (0.4..0.6).contains(&found),
                "gap {gap}: {found:.3}° {noisy:?}"
            );
            // The corrections themselves carry two poses' errors and ICP's.
            assert!(noisy.correction_rms_rad.to_degrees() > 0.6, "{noisy:?}");
        }
    }

    #[test]
    fn too_few_scans_or_broken_poses_say_nothing() {
        let lap = lap(0.0);
        assert!(heading_jitter(lap.get(..8).unwrap_or_default(), 1).is_none());
        let broken: Vec<PosedScan> = lap
            .iter()
            .map(|s| PosedScan {
                pose: Pose2::new(f64::NAN, 0.0, 0.0),
                ..s.clone()
            })
            .collect();
        assert!(heading_jitter(&broken, 1).is_none());
    }
}

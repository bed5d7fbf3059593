//! Wheel-odometry drift added to a corrected log, and the reference relations that score a run on
//! it: a check of pose correction on data whose truth is known.
//!
//! A SLAM-corrected log (its poses are the reference) becomes a log with drifting odometry: the
//! motion between consecutive scans, `d = (dx, dy, dθ)` in the frame of the earlier scan, is
//! replaced by
//!
//! ```text
//! dx' = dx + σ_t·n₁,  dy' = dy + σ_t·n₂,        σ_t = translation_noise · √(dx² + dy²)
//! dθ' = dθ·(1 + rotation_scale_error) + σ_θ·n₃,  σ_θ = rotation_noise · |dθ|
//! ```
//!
//! with `nᵢ` independent standard normal draws, and the drifted poses are chained from the first
//! reference pose. The defaults (10 % translation and rotation noise, 3 % rotation scale error) are
//! those of issue 13. The draws come from a SplitMix64 generator seeded with [`DriftModel::seed`],
//! so a seed gives the same log on every machine and every version of this crate.
//!
//! The reference relations (the [`Relation`] format of [`crate::mapping::eval`], so that
//! `eval-relations` scores them) are taken from the corrected poses:
//! - **nearby** pairs ([`nearby_relations`]): every pair of consecutive scans, and every pair of
//!   scans less than `max_travel_m` of travel apart (default 1 m): the local error;
//! - **far-apart** pairs ([`far_relations`]): pairs drawn at random among the scans at least
//!   `min_travel_m` of travel apart (default 10 m): the global error.

use crate::mapping::eval::Relation;
use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::scan::LaserScan;
use crate::mapping::trajectory::TimedPose;

/// How much drift to add.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriftModel {
    /// σ of each translation component per step, as a fraction of the step's length. Default 0.1.
    pub translation_noise: f64,
    /// σ of the heading change per step, as a fraction of the step's turn. Default 0.1.
    pub rotation_noise: f64,
    /// Systematic error of every turn, relative (0.03: turns read 3 % too large). Default 0.03.
    pub rotation_scale_error: f64,
    /// Seed of the draws.
    pub seed: u64,
}

impl Default for DriftModel {
    fn default() -> Self {
        Self {
            translation_noise: 0.10,
            rotation_noise: 0.10,
            rotation_scale_error: 0.03,
            seed: 1,
        }
    }
}

/// A model number that cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("drift setting `{field}` = {value} is out of range ({expected})")]
pub struct DriftError {
    /// The field.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
    /// What is accepted.
    pub expected: &'static str,
}

impl DriftModel {
    /// Checks the numbers (each finite, noise in [0, 1], scale error in (−1, 1)).
    pub fn validate(&self) -> Result<(), DriftError> {
        for (field, value) in [
            ("translation_noise", self.translation_noise),
            ("rotation_noise", self.rotation_noise),
        ] {
            if !(value.is_finite() && (0.0..=1.0).contains(&value)) {
                return Err(DriftError {
                    field,
                    value,
                    expected: "0 to 1",
                });
            }
        }
        let s = self.rotation_scale_error;
        if !(s.is_finite() && s > -1.0 && s < 1.0) {
            return Err(DriftError {
                field: "rotation_scale_error",
                value: s,
                expected: "between −1 and 1",
            });
        }
        Ok(())
    }
}

/// SplitMix64 (Steele et al. 2014): tiny, seedable, and fixed by its definition.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Uniform integer in `0..n` (`n` > 0).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f64) as usize).min(n.saturating_sub(1))
    }
}

/// The scans of a corrected log with drift added to the motion between consecutive scans (see the
/// module docs). The drifted pose replaces both the sensor pose and the odometry pose of each scan;
/// ranges and timestamps are unchanged. Scans whose reference pose is not finite keep it (the
/// mapper will refuse them) and do not advance the drift.
pub fn add_drift(scans: &[LaserScan], model: &DriftModel) -> Vec<LaserScan> {
    let mut rng = SplitMix64::new(model.seed);
    let mut out = Vec::with_capacity(scans.len());
    let mut prev: Option<(Pose2, Pose2)> = None;
    for s in scans {
        let truth = s.sensor_pose_in_map;
        let drifted = match prev {
            _ if !truth.is_finite() => truth,
            None => truth,
            Some((prev_truth, prev_drifted)) => {
                let d = prev_truth.between(&truth);
                let sigma_t = model.translation_noise * d.x.hypot(d.y);
                let sigma_r = model.rotation_noise * d.theta.abs();
                let noisy = Pose2::new(
                    d.x + sigma_t * rng.normal(),
                    d.y + sigma_t * rng.normal(),
                    normalize_angle(
                        d.theta * (1.0 + model.rotation_scale_error) + sigma_r * rng.normal(),
                    ),
                );
                prev_drifted.compose(&noisy)
            }
        };
        if truth.is_finite() {
            prev = Some((truth, drifted));
        }
        out.push(LaserScan {
            sensor_pose_in_map: drifted,
            odom_pose: Some(drifted),
            ..s.clone()
        });
    }
    out
}

/// Travelled distance from the first pose to each pose.
fn travel(truth: &[TimedPose]) -> Vec<f64> {
    let mut acc = 0.0;
    let mut out = Vec::with_capacity(truth.len());
    for (k, p) in truth.iter().enumerate() {
        if let Some(q) = k.checked_sub(1).and_then(|j| truth.get(j)) {
            let d = (p.pose.x - q.pose.x).hypot(p.pose.y - q.pose.y);
            if d.is_finite() {
                acc += d;
            }
        }
        out.push(acc);
    }
    out
}

fn relation(a: &TimedPose, b: &TimedPose) -> Relation {
    Relation {
        t1: a.timestamp,
        t2: b.timestamp,
        delta: a.pose.between(&b.pose),
    }
}

/// Relations between consecutive scans and between scans less than `max_travel_m` of travel apart.
pub fn nearby_relations(truth: &[TimedPose], max_travel_m: f64) -> Vec<Relation> {
    let along = travel(truth);
    let mut out = Vec::new();
    for i in 0..truth.len() {
        for j in i + 1..truth.len() {
            let (Some(a), Some(b), Some(ta), Some(tb)) =
                (truth.get(i), truth.get(j), along.get(i), along.get(j))
            else {
                break;
            };
            if j > i + 1 && tb - ta >= max_travel_m {
                break;
            }
            if a.pose.is_finite() && b.pose.is_finite() {
                out.push(relation(a, b));
            }
        }
    }
    out
}

/// `count` relations between scans drawn at random (seeded) among the pairs at least
/// `min_travel_m` of travel apart; fewer when the log has no such pairs.
pub fn far_relations(
    truth: &[TimedPose],
    min_travel_m: f64,
    count: usize,
    seed: u64,
) -> Vec<Relation> {
    let along = travel(truth);
    let n = truth.len();
    let mut rng = SplitMix64::new(seed ^ 0xF00D_F00D_F00D_F00D);
    let mut out = Vec::with_capacity(count);
    if n < 2 {
        return out;
    }
    // Rejection sampling, bounded: a log with few far pairs yields fewer relations, not a hang.
    let mut tries = 0usize;
    while out.len() < count && tries < count.saturating_mul(200) {
        tries += 1;
        let (i, j) = (rng.below(n), rng.below(n));
        let (i, j) = (i.min(j), i.max(j));
        let (Some(a), Some(b), Some(ta), Some(tb)) =
            (truth.get(i), truth.get(j), along.get(i), along.get(j))
        else {
            continue;
        };
        if tb - ta >= min_travel_m && a.pose.is_finite() && b.pose.is_finite() {
            out.push(relation(a, b));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(t: f64, pose: Pose2) -> LaserScan {
        LaserScan {
            timestamp: t,
            angle_min: -1.0,
            angle_increment: 0.5,
            ranges: vec![1.0, 2.0, 3.0, 4.0, 5.0],
            sensor_pose_in_map: pose,
            odom_pose: Some(pose),
        }
    }

    fn circle(n: usize) -> Vec<LaserScan> {
        (0..n)
            .map(|k| {
                let a = k as f64 * 0.1;
                scan(k as f64, Pose2::new(5.0 * a.cos(), 5.0 * a.sin(), a + 1.5))
            })
            .collect()
    }

    #[test]
    fn drift_is_seeded_and_follows_the_model() {
        let scans = circle(200);
        let model = DriftModel::default();
        let a = add_drift(&scans, &model);
        assert_eq!(a.len(), scans.len());
        assert_eq!(a[0].sensor_pose_in_map, scans[0].sensor_pose_in_map);
        assert_eq!(a, add_drift(&scans, &model), "same seed, same log");
        let b = add_drift(&scans, &DriftModel { seed: 2, ..model });
        assert_ne!(a, b);
        for (d, s) in a.iter().zip(&scans) {
            assert_eq!((d.timestamp, &d.ranges), (s.timestamp, &s.ranges));
            assert_eq!(d.odom_pose, Some(d.sensor_pose_in_map));
        }
        // The increments: turns 3 % too large on average, with ~10 % spread.
        let (mut ratio, mut spread) = (Vec::new(), Vec::new());
        for k in 1..scans.len() {
            let t = scans[k - 1]
                .sensor_pose_in_map
                .between(&scans[k].sensor_pose_in_map);
            let d = a[k - 1]
                .sensor_pose_in_map
                .between(&a[k].sensor_pose_in_map);
            ratio.push(d.theta / t.theta);
            spread.push((d.x - t.x) / t.x.hypot(t.y));
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let std = |v: &[f64]| {
            let m = mean(v);
            (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt()
        };
        assert!((mean(&ratio) - 1.03).abs() < 0.02, "{}", mean(&ratio));
        assert!((std(&ratio) - 0.1).abs() < 0.03, "{}", std(&ratio));
        assert!((std(&spread) - 0.1).abs() < 0.03, "{}", std(&spread));
        // No drift: the reference itself.
        let none = DriftModel {
            translation_noise: 0.0,
            rotation_noise: 0.0,
            rotation_scale_error: 0.0,
            seed: 9,
        };
        for (d, s) in add_drift(&scans, &none).iter().zip(&scans) {
            let e = s.sensor_pose_in_map.between(&d.sensor_pose_in_map);
            assert!(e.x.hypot(e.y) < 1e-9 && e.theta.abs() < 1e-9);
        }
        assert!(
            DriftModel {
                translation_noise: -0.1,
                ..model
            }
            .validate()
            .is_err()
        );
        assert!(
            DriftModel {
                rotation_scale_error: f64::NAN,
                ..model
            }
            .validate()
            .is_err()
        );
        assert!(model.validate().is_ok());
    }

    #[test]
    fn relations_pair_nearby_and_far_apart_scans() {
        let truth: Vec<TimedPose> = circle(200)
            .iter()
            .map(|s| TimedPose {
                timestamp: s.timestamp,
                pose: s.sensor_pose_in_map,
            })
            .collect();
        // Steps of 0.5 m: consecutive pairs and pairs two steps apart (1.0 m is not < 1 m... the
        // chord is just under 1 m of arc).
        let near = nearby_relations(&truth, 1.0);
        assert!(near.len() >= 199, "{}", near.len());
        assert!(near.iter().all(|r| r.t2 - r.t1 <= 2.0));
        let first = near[0];
        let expected = truth[0].pose.between(&truth[1].pose);
        assert_eq!((first.t1, first.t2, first.delta), (0.0, 1.0, expected));
        let far = far_relations(&truth, 10.0, 300, 4);
        assert_eq!(far.len(), 300);
        assert!(
            far.iter().all(|r| r.t2 - r.t1 >= 19.0),
            "at least 10 m apart"
        );
        assert_eq!(far, far_relations(&truth, 10.0, 300, 4));
        assert!(far_relations(&truth, 1e6, 10, 4).is_empty());
    }
}

//! Trajectory files and the relations metric of Kümmerle et al. 2009 ("On measuring the accuracy of
//! SLAM algorithms", Autonomous Robots 27(4)).
//!
//! # Files
//! - **Poses** (`--poses-out`, read by `eval-relations`): one line per scan, `timestamp x y theta`
//!   (seconds as in the input log, metres, radians), `#` comments and blank lines ignored. Lines of
//!   eight numbers are read as TUM (`t x y z qx qy qz qw`, yaw taken from the quaternion), so the
//!   `--trajectory-tum` output evaluates the same.
//! - **Relations** (`*.relations` of the benchmark): `t1 t2 dx dy dz droll dpitch dyaw`, the
//!   reference pose at `t2` seen from the pose at `t1` (metres, radians). The planar part
//!   `(dx, dy, dyaw)` is used; `dz`, `droll` and `dpitch` are zero in 2-D benchmarks.
//!
//! # Metric
//! For each relation whose two timestamps both have a pose within `tolerance` seconds (nearest pose
//! in time): `δ = x₁⁻¹ ∘ x₂` is the estimated relative pose and `δ*` the reference one, the error is
//! `e = δ*⁻¹ ∘ δ`, the translational error is `|trans(e)|` (metres; equal to `|t_δ − t_δ*|`) and the
//! rotational error `|rot(e)|` (wrapped to [0, π], reported in degrees). The report gives the mean and
//! the standard deviation (population, 1/N) of these absolute errors over the relations used, as the
//! benchmark's published figures do, plus the mean squared errors (Kümmerle's ε).
//!
//! The report also checks the reference itself ([`Sideways`]): how much it and the estimate move
//! sideways on the relations where the robot drives straight.

use std::fmt::Write as _;
use std::path::PathBuf;

use serde::Serialize;

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::trajectory::TimedPose;

/// Default timestamp tolerance: relations print 5 decimals and logs 6, so matching timestamps differ
/// by at most 5 µs; 1 ms is far below the scan period of any laser.
pub const DEFAULT_TOLERANCE_S: f64 = 1e-3;

/// Errors reading trajectory and relation files.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The file could not be read.
    #[error("cannot read {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A line that is not what the format says.
    #[error("{file}:{line}: {message}")]
    Parse {
        /// File name as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

/// One reference relation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Relation {
    /// Timestamp of the first pose, seconds.
    pub t1: f64,
    /// Timestamp of the second pose, seconds.
    pub t2: f64,
    /// Reference pose at `t2` in the frame of the pose at `t1`.
    pub delta: Pose2,
}

/// The error of one relation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RelationError {
    /// First timestamp of the relation.
    pub t1: f64,
    /// Second timestamp of the relation.
    pub t2: f64,
    /// Translational error, metres.
    pub translation_m: f64,
    /// Absolute rotational error, degrees.
    pub rotation_deg: f64,
}

/// Mean, standard deviation (population), maximum and mean square of a set of absolute errors.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Mean of the absolute errors.
    pub mean: f64,
    /// Standard deviation of the absolute errors (1/N).
    pub std: f64,
    /// Largest error.
    pub max: f64,
    /// Mean of the squared errors (Kümmerle's ε).
    pub mean_square: f64,
}

impl ErrorStats {
    /// Stats of a list; all zero when it is empty.
    pub fn of(values: impl Iterator<Item = f64> + Clone) -> Self {
        let n = values.clone().count();
        if n == 0 {
            return Self::default();
        }
        let nf = n as f64;
        let mean = values.clone().sum::<f64>() / nf;
        let var = values.clone().map(|v| (v - mean) * (v - mean)).sum::<f64>() / nf;
        Self {
            mean,
            std: var.sqrt(),
            max: values.clone().fold(0.0, f64::max),
            mean_square: values.map(|v| v * v).sum::<f64>() / nf,
        }
    }
}

/// The result of evaluating a trajectory against relations.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RelationsReport {
    /// Relations in the file.
    pub relations: usize,
    /// Relations evaluated (both timestamps found).
    pub used: usize,
    /// Relations skipped because a timestamp had no pose within the tolerance.
    pub unmatched: usize,
    /// Translational errors, metres.
    pub translation_m: ErrorStats,
    /// Rotational errors, degrees.
    pub rotation_deg: ErrorStats,
    /// Every evaluated relation, in file order.
    pub errors: Vec<RelationError>,
    /// Sideways motion on the straight relations, when there are enough of them.
    pub straight_sideways: Option<Sideways>,
}

/// Sideways motion on the *straight* relations: the reference turns less than
/// [`STRAIGHT_MAX_TURN_RAD`] and goes at least [`STRAIGHT_MIN_FORWARD_M`] forward, within
/// [`STRAIGHT_MAX_SECONDS`]. A robot on wheels does not move sideways while driving straight, so
/// what the reference shows there beyond the estimate is most likely noise of the reference: no
/// trajectory can match it more closely. On MIT CSAIL the reference's σ is 0.016 m, against
/// 0.0026 m for the odometry and 0.005–0.007 m for `graph` (see docs/scan-matching.md).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Sideways {
    /// Straight relations among those evaluated.
    pub relations: usize,
    /// Standard deviation (1/N) of the reference's sideways component, metres.
    pub reference_sd_m: f64,
    /// Standard deviation (1/N) of the estimate's sideways component, metres.
    pub estimate_sd_m: f64,
}

/// Largest turn of a straight relation, radians (about 1.1°).
pub const STRAIGHT_MAX_TURN_RAD: f64 = 0.02;
/// Least forward motion of a straight relation, metres.
pub const STRAIGHT_MIN_FORWARD_M: f64 = 0.1;
/// Longest time between the two poses of a straight relation, seconds (a loop's relation can
/// join two passes side by side).
pub const STRAIGHT_MAX_SECONDS: f64 = 2.0;
/// Fewer straight relations than this give no [`Sideways`].
const STRAIGHT_MIN_COUNT: usize = 10;

impl Sideways {
    /// True when the reference moves sideways more than twice as much as the estimate: its
    /// noise, not the estimate's, is then what the sideways error is made of.
    pub fn reference_looks_noisy(&self) -> bool {
        self.reference_sd_m > 2.0 * self.estimate_sd_m
    }

    /// From `(seconds apart, reference, estimate)` relative poses; `None` with too few straight
    /// ones.
    fn of(pairs: &[(f64, Pose2, Pose2)]) -> Option<Self> {
        let straight: Vec<(Pose2, Pose2)> = pairs
            .iter()
            .filter(|(dt, r, _)| {
                dt.abs() <= STRAIGHT_MAX_SECONDS
                    && normalize_angle(r.theta).abs() < STRAIGHT_MAX_TURN_RAD
                    && r.x >= STRAIGHT_MIN_FORWARD_M
            })
            .map(|&(_, r, e)| (r, e))
            .collect();
        if straight.len() < STRAIGHT_MIN_COUNT {
            return None;
        }
        // ErrorStats takes any values, signed ones too: its `std` is theirs.
        let sd = |f: fn(&(Pose2, Pose2)) -> f64| ErrorStats::of(straight.iter().map(f)).std;
        Some(Self {
            relations: straight.len(),
            reference_sd_m: sd(|(r, _)| r.y),
            estimate_sd_m: sd(|(_, e)| e.y),
        })
    }
}

/// Evaluates `poses` (any order) against `relations`; see the module docs for the metric.
pub fn evaluate_relations(
    poses: &[TimedPose],
    relations: &[Relation],
    tolerance_s: f64,
) -> RelationsReport {
    let mut sorted: Vec<TimedPose> = poses.to_vec();
    sorted.sort_by(|a, b| a.timestamp.total_cmp(&b.timestamp));
    let mut errors = Vec::with_capacity(relations.len());
    let mut pairs = Vec::with_capacity(relations.len());
    for rel in relations {
        let (Some(p1), Some(p2)) = (
            nearest(&sorted, rel.t1, tolerance_s),
            nearest(&sorted, rel.t2, tolerance_s),
        ) else {
            continue;
        };
        let estimate = p1.between(&p2);
        pairs.push((rel.t2 - rel.t1, rel.delta, estimate));
        let e = rel.delta.between(&estimate);
        errors.push(RelationError {
            t1: rel.t1,
            t2: rel.t2,
            translation_m: e.x.hypot(e.y),
            rotation_deg: normalize_angle(e.theta).abs().to_degrees(),
        });
    }
    RelationsReport {
        relations: relations.len(),
        used: errors.len(),
        unmatched: relations.len() - errors.len(),
        translation_m: ErrorStats::of(errors.iter().map(|e| e.translation_m)),
        rotation_deg: ErrorStats::of(errors.iter().map(|e| e.rotation_deg)),
        errors,
        straight_sideways: Sideways::of(&pairs),
    }
}

/// The pose nearest in time to `t` in a time-sorted list, if within `tolerance_s`.
pub fn nearest(sorted: &[TimedPose], t: f64, tolerance_s: f64) -> Option<Pose2> {
    let k = sorted.partition_point(|p| p.timestamp < t);
    let candidates = [k.checked_sub(1).and_then(|i| sorted.get(i)), sorted.get(k)];
    candidates
        .into_iter()
        .flatten()
        .filter(|p| (p.timestamp - t).abs() <= tolerance_s)
        .min_by(|a, b| (a.timestamp - t).abs().total_cmp(&(b.timestamp - t).abs()))
        .map(|p| p.pose)
}

/// Splits a line into finite numbers, or says which field is not one.
fn numbers(text: &str, file: &str, line: usize) -> Result<Vec<f64>, EvalError> {
    text.split_whitespace()
        .enumerate()
        .map(|(k, tok)| match tok.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(EvalError::Parse {
                file: file.to_owned(),
                line,
                message: format!(
                    "field {} is not a finite number: {:?}",
                    k + 1,
                    truncate(tok)
                ),
            }),
        })
        .collect()
}

fn truncate(tok: &str) -> String {
    tok.chars().take(40).collect()
}

/// Content lines (1-based number, text), skipping blank lines and `#` comments.
fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Parses a `.relations` file's text; `file` names it in errors.
pub fn parse_relations(text: &str, file: &str) -> Result<Vec<Relation>, EvalError> {
    content_lines(text)
        .map(|(line, l)| {
            let v = numbers(l, file, line)?;
            match *v.as_slice() {
                [t1, t2, dx, dy, _dz, _droll, _dpitch, dyaw] => Ok(Relation {
                    t1,
                    t2,
                    delta: Pose2::new(dx, dy, normalize_angle(dyaw)),
                }),
                _ => Err(EvalError::Parse {
                    file: file.to_owned(),
                    line,
                    message: format!(
                        "expected 8 numbers `t1 t2 dx dy dz droll dpitch dyaw`, found {}",
                        v.len()
                    ),
                }),
            }
        })
        .collect()
}

/// Parses a poses file's text (`timestamp x y theta`, or TUM lines); `file` names it in errors.
pub fn parse_poses(text: &str, file: &str) -> Result<Vec<TimedPose>, EvalError> {
    content_lines(text)
        .map(|(line, l)| {
            let v = numbers(l, file, line)?;
            match *v.as_slice() {
                [timestamp, x, y, theta] => Ok(TimedPose {
                    timestamp,
                    pose: Pose2::new(x, y, normalize_angle(theta)),
                }),
                [timestamp, x, y, _z, qx, qy, qz, qw] => {
                    let theta = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
                    Ok(TimedPose {
                        timestamp,
                        pose: Pose2::new(x, y, theta),
                    })
                }
                _ => Err(EvalError::Parse {
                    file: file.to_owned(),
                    line,
                    message: format!(
                        "expected `timestamp x y theta` (4 numbers) or TUM `t x y z qx qy qz qw` (8), found {}",
                        v.len()
                    ),
                }),
            }
        })
        .collect()
}

/// The poses file text: `timestamp x y theta` per line, timestamps with 6 decimals (µs, as Carmen
/// logs print them), positions with 6 (µm), headings with 9.
pub fn format_poses(poses: &[TimedPose]) -> String {
    let mut s =
        String::from("# timestamp x y theta (s, m, m, rad; sensor pose in the map frame)\n");
    for p in poses {
        let _ = writeln!(
            s,
            "{:.6} {:.6} {:.6} {:.9}",
            p.timestamp, p.pose.x, p.pose.y, p.pose.theta
        );
    }
    s
}

/// The relations text (`t1 t2 dx dy dz droll dpitch dyaw` per line, as the benchmark files are),
/// timestamps with 6 decimals, translations with 6, headings with 9.
pub fn format_relations(relations: &[Relation]) -> String {
    let mut s = String::from("# t1 t2 dx dy dz droll dpitch dyaw (s, m, rad)\n");
    for r in relations {
        let _ = writeln!(
            s,
            "{:.6} {:.6} {:.6} {:.6} 0 0 0 {:.9}",
            r.t1, r.t2, r.delta.x, r.delta.y, r.delta.theta
        );
    }
    s
}

/// The TUM trajectory text (`t x y z qx qy qz qw`, z = 0, rotation about +z), as read by evo and
/// the TUM benchmark tools.
pub fn format_tum(poses: &[TimedPose]) -> String {
    let mut s = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for p in poses {
        let (qz, qw) = (0.5 * p.pose.theta).sin_cos();
        let _ = writeln!(
            s,
            "{:.6} {:.6} {:.6} 0 0 0 {:.9} {:.9}",
            p.timestamp, p.pose.x, p.pose.y, qz, qw
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tp(t: f64, x: f64, y: f64, th: f64) -> TimedPose {
        TimedPose {
            timestamp: t,
            pose: Pose2::new(x, y, th),
        }
    }

    /// A robot driving straight along x; the reference's relations between consecutive poses
    /// wobble sideways by ±2 cm, the estimate's do not.
    #[test]
    fn sideways_check_sees_a_reference_that_moves_sideways_on_straight_runs() {
        let poses: Vec<TimedPose> = (0..40)
            .map(|k| tp(f64::from(k), 0.3 * f64::from(k), 0.0, 0.0))
            .collect();
        let mut relations: Vec<Relation> = (0..39)
            .map(|k| Relation {
                t1: f64::from(k),
                t2: f64::from(k + 1),
                delta: Pose2::new(0.3, if k % 2 == 0 { 0.02 } else { -0.02 }, 0.0),
            })
            .collect();
        // Neither a turning relation, nor one too short, nor one over a long time counts.
        relations.push(Relation {
            t1: 0.0,
            t2: 1.0,
            delta: Pose2::new(0.3, 0.5, 0.1),
        });
        relations.push(Relation {
            t1: 0.0,
            t2: 1.0,
            delta: Pose2::new(0.05, 0.5, 0.0),
        });
        relations.push(Relation {
            t1: 0.0,
            t2: 30.0,
            delta: Pose2::new(9.0, 0.5, 0.0),
        });
        let r = evaluate_relations(&poses, &relations, DEFAULT_TOLERANCE_S);
        let s = r.straight_sideways.expect("39 straight relations");
        assert_eq!(s.relations, 39);
        assert!((s.reference_sd_m - 0.02).abs() < 1e-3, "{s:?}");
        assert!(s.estimate_sd_m < 1e-12, "{s:?}");
        // Too few straight relations: no verdict.
        let few = evaluate_relations(
            &poses,
            relations.get(..5).unwrap_or(&[]),
            DEFAULT_TOLERANCE_S,
        );
        assert_eq!(few.straight_sideways, None);
    }

    /// A hand-made case: three poses, relations worked out on paper.
    #[test]
    fn hand_made_case() {
        use std::f64::consts::FRAC_PI_2;
        // Pose 1 at the origin facing +y; pose 2 one metre ahead (map (0, 1)), turned 90° left;
        // pose 3 two metres further along its heading (map (-2, 1)), no turn.
        let poses = [
            tp(10.0, 0.0, 0.0, FRAC_PI_2),
            tp(11.0, 0.0, 1.0, std::f64::consts::PI),
            tp(12.0, -2.0, 1.0, std::f64::consts::PI),
        ];
        // Exact relation 1→2: 1 m ahead, +90°. Relation 2→3 given 0.1 m too long and 2° off.
        // Relation 1→3: seen from pose 1, pose 3 is 1 m ahead and 2 m to the left, heading +90°;
        // the reference says (1, 2.1) and 90°: 0.1 m off, 0°. A relation whose t2 is 2 ms away from any
        // pose is skipped.
        let text = "# t1 t2 dx dy dz droll dpitch dyaw\n\
            10.000001 11.0 1.0 0.0 0 0 0 1.5707963267948966\n\
            \n\
            11.0 12.000004 2.1 0.0 0 0 0 0.03490658503988659\n\
            10.0 12.0 1.0 2.1 0 0 0 1.5707963267948966\n\
            10.0 12.002 1.0 2.0 0 0 0 1.5707963267948966\n";
        let rel = parse_relations(text, "hand.relations").unwrap();
        assert_eq!(rel.len(), 4);
        let r = evaluate_relations(&poses, &rel, DEFAULT_TOLERANCE_S);
        assert_eq!((r.relations, r.used, r.unmatched), (4, 3, 1));
        let e: Vec<(f64, f64)> = r
            .errors
            .iter()
            .map(|e| (e.translation_m, e.rotation_deg))
            .collect();
        assert!(e[0].0 < 1e-12 && e[0].1 < 1e-9, "{e:?}");
        assert!(
            (e[1].0 - 0.1).abs() < 1e-9 && (e[1].1 - 2.0).abs() < 1e-9,
            "{e:?}"
        );
        assert!((e[2].0 - 0.1).abs() < 1e-9 && e[2].1 < 1e-9, "{e:?}");
        let m = 0.2 / 3.0;
        assert!((r.translation_m.mean - m).abs() < 1e-9);
        let std = ((m * m + 2.0 * (0.1 - m) * (0.1 - m)) / 3.0).sqrt();
        assert!((r.translation_m.std - std).abs() < 1e-9);
        assert!((r.rotation_deg.mean - 2.0 / 3.0).abs() < 1e-9);
        assert!((r.translation_m.max - 0.1).abs() < 1e-9);
        assert!((r.translation_m.mean_square - 0.02 / 3.0).abs() < 1e-9);
    }

    #[test]
    fn poses_and_tum_files_round_trip_and_evaluate_the_same() {
        let poses: Vec<TimedPose> = (0..20)
            .map(|k| {
                let t = 1_134_864_629.895182 + 0.2 * f64::from(k);
                tp(
                    t,
                    576.5 + 0.1 * f64::from(k),
                    -2.0,
                    normalize_angle(-2.9 + 0.4 * f64::from(k)),
                )
            })
            .collect();
        let a = parse_poses(&format_poses(&poses), "a").unwrap();
        let b = parse_poses(&format_tum(&poses), "b").unwrap();
        for ((p, q), r) in poses.iter().zip(&a).zip(&b) {
            assert!(
                (p.timestamp - q.timestamp).abs() < 1e-6
                    && (p.timestamp - r.timestamp).abs() < 1e-6
            );
            assert!(p.pose.between(&q.pose).theta.abs() < 1e-8);
            assert!(p.pose.between(&r.pose).theta.abs() < 1e-8);
            assert!((p.pose.x - r.pose.x).abs() < 1e-6);
        }
        let rel = [Relation {
            t1: poses[2].timestamp,
            t2: poses[9].timestamp,
            delta: poses[2].pose.between(&poses[9].pose),
        }];
        for set in [&a, &b] {
            let r = evaluate_relations(set, &rel, DEFAULT_TOLERANCE_S);
            assert_eq!(r.used, 1);
            assert!(r.translation_m.mean < 1e-5 && r.rotation_deg.mean < 1e-5);
        }
    }

    #[test]
    fn bad_lines_name_file_line_and_field() {
        let err = parse_relations("1 2 3 4 5 6 7 8\n1 2 3 x 5 6 7 8\n", "r.relations").unwrap_err();
        assert_eq!(
            err.to_string(),
            "r.relations:2: field 4 is not a finite number: \"x\""
        );
        let err = parse_relations("1 2 3\n", "r.relations").unwrap_err();
        assert!(
            err.to_string()
                .starts_with("r.relations:1: expected 8 numbers"),
            "{err}"
        );
        let err = parse_poses("# c\n1 2 3 NaN\n", "p.txt").unwrap_err();
        assert_eq!(
            err.to_string(),
            "p.txt:2: field 4 is not a finite number: \"NaN\""
        );
        let err = parse_poses("1 2 3 4 5\n", "p.txt").unwrap_err();
        assert!(err.to_string().contains("found 5"), "{err}");
    }

    #[test]
    fn empty_inputs_give_an_empty_report() {
        let r = evaluate_relations(&[], &[], DEFAULT_TOLERANCE_S);
        assert_eq!((r.used, r.unmatched), (0, 0));
        assert_eq!(r.translation_m, ErrorStats::default());
    }
}

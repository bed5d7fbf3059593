//! The motion prediction that seeds the matcher: odometry first, with care for stale odometry.
//!
//! The prediction for a scan is the odometry motion since the previous scan applied to the previous
//! *corrected* pose. Real logs also show the odometry freezing for a few scans while the robot keeps
//! moving, then jumping by the whole motion at once (mit-csail.clf: 87 scans repeat the previous
//! odometry pose, in runs of 1 to 32; one 5-scan freeze hides a 69° turn). Applied scan by scan, the
//! jump would be counted on top of what the matcher already recovered during the freeze. So:
//! - while the odometry repeats itself, the prediction is the previous pose, and the motion of the
//!   last two scans carried forward (constant velocity) is offered as an alternative;
//! - when it moves again, the prediction is its whole motion since the last scan at which it was
//!   fresh, applied to that scan's corrected pose; the scan-by-scan delta and constant velocity are
//!   offered as alternatives.
//!
//! The matcher's correlative search tries every candidate and keeps the best-scoring one.

use crate::mapping::geometry::Pose2;

/// One accepted scan: when, what the input said, where it was inserted.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sample {
    timestamp: f64,
    input: Pose2,
    pose: Pose2,
}

/// Initial guesses for one scan: the primary one (used when the scan cannot be matched) first.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    /// Candidates, primary first; never empty.
    pub candidates: Vec<Pose2>,
    /// The input pose repeats the previous scan's exactly (odometry not updated).
    pub odometry_stalled: bool,
    /// How many of the leading candidates are the odometry's own account of the motion; the rest
    /// are extrapolations (constant velocity). A match is judged against these only: a guess that
    /// agrees with the matcher is no evidence that the match is right. While the odometry is
    /// stalled it says nothing, and every candidate counts.
    pub odometry_accounts: usize,
}

impl Prediction {
    /// The primary candidate: the odometry's account of the motion.
    pub fn primary(&self) -> Pose2 {
        self.candidates.first().copied().unwrap_or_default()
    }

    /// The constant-velocity guess, when it is offered beside the odometry's accounts of the
    /// motion (not while the odometry is stalled: then every candidate counts as one).
    pub fn velocity(&self) -> Option<&Pose2> {
        self.candidates.get(self.odometry_accounts)
    }

    /// The candidates a match is judged against (see [`Prediction::odometry_accounts`]).
    pub fn judged(&self) -> &[Pose2] {
        let n = self
            .odometry_accounts
            .clamp(1, self.candidates.len().max(1));
        self.candidates.get(..n).unwrap_or(&self.candidates)
    }
}

/// Motion history of the accepted scans.
#[derive(Clone, Debug, Default)]
pub struct Predictor {
    last: Option<Sample>,
    before_last: Option<Sample>,
    /// The last scan whose input pose differed from its predecessor's.
    anchor: Option<Sample>,
    /// Consecutive accepted scans, up to the last, whose input repeated the previous one.
    stalled_run: u32,
}

impl Predictor {
    /// An empty history: the first prediction is the input pose itself.
    pub fn new() -> Self {
        Self::default()
    }

    /// True before the first accepted scan.
    pub fn is_empty(&self) -> bool {
        self.last.is_none()
    }

    /// Candidates for a scan taken at `timestamp` with input pose `input`. Constant velocity is only
    /// offered for up to `max_extrapolated` consecutive stalled scans, and always if `always_velocity`.
    pub fn predict(
        &self,
        timestamp: f64,
        input: &Pose2,
        max_extrapolated: u32,
        always_velocity: bool,
    ) -> Prediction {
        let Some(last) = self.last else {
            return Prediction {
                candidates: vec![*input],
                odometry_stalled: false,
                odometry_accounts: 1,
            };
        };
        let stalled = *input == last.input;
        let by_delta = last.pose.compose(&last.input.between(input));
        let velocity = self.constant_velocity(timestamp);
        let mut candidates = Vec::with_capacity(3);
        let odometry_accounts;
        if stalled {
            candidates.push(by_delta);
            if self.stalled_run < max_extrapolated {
                candidates.extend(velocity);
            }
            odometry_accounts = candidates.len();
        } else if let Some(anchor) = self.anchor.filter(|_| self.stalled_run > 0) {
            candidates.push(anchor.pose.compose(&anchor.input.between(input)));
            candidates.push(by_delta);
            odometry_accounts = 2;
            candidates.extend(velocity);
        } else {
            candidates.push(by_delta);
            odometry_accounts = 1;
            if always_velocity {
                candidates.extend(velocity);
            }
        }
        Prediction {
            candidates,
            odometry_stalled: stalled,
            odometry_accounts,
        }
    }

    /// The motion between the last two accepted scans, scaled to the time since the last one.
    fn constant_velocity(&self, timestamp: f64) -> Option<Pose2> {
        let (a, b) = (self.before_last?, self.last?);
        let step = a.pose.between(&b.pose);
        let dt_prev = b.timestamp - a.timestamp;
        let dt = timestamp - b.timestamp;
        // Timestamps out of order or missing: assume the same period.
        let scale = if dt_prev > 0.0 && dt > 0.0 {
            (dt / dt_prev).min(3.0)
        } else {
            1.0
        };
        let p = b.pose.compose(&Pose2::new(
            step.x * scale,
            step.y * scale,
            step.theta * scale,
        ));
        p.is_finite().then_some(p)
    }

    /// Records an accepted scan.
    pub fn accept(&mut self, timestamp: f64, input: Pose2, pose: Pose2) {
        let sample = Sample {
            timestamp,
            input,
            pose,
        };
        let fresh = self.last.is_none_or(|l| l.input != input);
        if fresh {
            self.anchor = Some(sample);
            self.stalled_run = 0;
        } else {
            self.stalled_run = self.stalled_run.saturating_add(1);
        }
        self.before_last = self.last;
        self.last = Some(sample);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn odometry_delta_is_applied_to_the_corrected_pose() {
        let mut p = Predictor::new();
        assert_eq!(
            p.predict(0.0, &Pose2::new(5.0, 5.0, 1.0), 4, false)
                .candidates,
            vec![Pose2::new(5.0, 5.0, 1.0)]
        );
        // The matcher moved the first scan to the origin; odometry then says 1 m ahead.
        p.accept(0.0, Pose2::new(5.0, 5.0, 0.0), Pose2::new(0.0, 0.0, 0.5));
        let pred = p.predict(0.2, &Pose2::new(6.0, 5.0, 0.0), 4, false);
        assert!(!pred.odometry_stalled);
        assert_eq!(pred.candidates.len(), 1);
        let c = pred.primary();
        assert!((c.x - 0.5f64.cos()).abs() < 1e-12 && (c.y - 0.5f64.sin()).abs() < 1e-12);
        assert!((c.theta - 0.5).abs() < 1e-12);
    }

    #[test]
    fn only_the_odometrys_own_accounts_are_judged_against() {
        let mut p = Predictor::new();
        p.accept(0.0, Pose2::new(0.0, 0.0, 0.0), Pose2::new(0.0, 0.0, 0.0));
        p.accept(0.2, Pose2::new(0.1, 0.0, 0.0), Pose2::new(0.1, 0.0, 0.0));
        // Fresh odometry with the velocity guess offered: it is searched, not judged against.
        let fresh = p.predict(0.4, &Pose2::new(0.3, 0.0, 0.0), 4, true);
        assert_eq!(fresh.candidates.len(), 2);
        assert_eq!(fresh.judged(), &fresh.candidates[..1]);
        // Stalled odometry says nothing: every candidate counts.
        let stalled = p.predict(0.4, &Pose2::new(0.1, 0.0, 0.0), 4, true);
        assert!(stalled.odometry_stalled);
        assert_eq!(stalled.judged(), &stalled.candidates[..]);
    }

    #[test]
    fn a_stall_is_bridged_and_its_jump_counted_once() {
        let mut p = Predictor::new();
        let odo = |th: f64| Pose2::new(0.0, 0.0, th);
        // Turning 0.1 rad per scan, the matcher agreeing.
        p.accept(0.0, odo(0.0), odo(0.0));
        p.accept(0.2, odo(0.1), odo(0.1));
        // Odometry freezes for two scans while the robot keeps turning (the matcher finds it).
        let pred = p.predict(0.4, &odo(0.1), 4, false);
        assert!(pred.odometry_stalled);
        assert_eq!(pred.candidates.len(), 2);
        assert!(
            (pred.candidates[0].theta - 0.1).abs() < 1e-12,
            "zero motion first"
        );
        assert!(
            (pred.candidates[1].theta - 0.2).abs() < 1e-12,
            "constant velocity offered"
        );
        p.accept(0.4, odo(0.1), odo(0.2));
        p.accept(0.6, odo(0.1), odo(0.3));
        // Odometry resumes with the whole turn at once: 0.1 → 0.4.
        let pred = p.predict(0.8, &odo(0.4), 4, false);
        assert!(!pred.odometry_stalled);
        assert!(
            (pred.primary().theta - 0.4).abs() < 1e-12,
            "motion since the anchor, once"
        );
        assert!(
            (pred.candidates[1].theta - 0.6).abs() < 1e-12,
            "the double-counted delta"
        );
        assert!(
            (pred.candidates[2].theta - 0.4).abs() < 1e-12,
            "constant velocity"
        );
        p.accept(0.8, odo(0.4), odo(0.4));
        assert_eq!(p.predict(1.0, &odo(0.5), 4, false).candidates.len(), 1);
    }

    #[test]
    fn extrapolation_stops_after_the_limit() {
        let mut p = Predictor::new();
        p.accept(0.0, Pose2::new(0.0, 0.0, 0.0), Pose2::new(0.0, 0.0, 0.0));
        p.accept(0.2, Pose2::new(0.1, 0.0, 0.0), Pose2::new(0.1, 0.0, 0.0));
        for k in 0..3 {
            p.accept(
                0.4 + 0.2 * f64::from(k),
                Pose2::new(0.1, 0.0, 0.0),
                Pose2::new(0.1, 0.0, 0.0),
            );
        }
        let pred = p.predict(1.2, &Pose2::new(0.1, 0.0, 0.0), 2, false);
        assert_eq!(pred.candidates.len(), 1);
    }
}

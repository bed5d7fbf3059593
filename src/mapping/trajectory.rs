//! The robot's path: timestamped sensor poses in the map frame.

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::Pose2;

/// A pose with its timestamp (seconds, as the source gives it).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimedPose {
    /// Seconds.
    pub timestamp: f64,
    /// Pose in the map frame.
    pub pose: Pose2,
}

/// A path, oldest first. The first pose is the start (entry point) of the run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    poses: Vec<TimedPose>,
}

impl Trajectory {
    /// An empty path.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a pose; non-finite poses are refused (returns false) so one bad message cannot
    /// poison every later drawing or export.
    pub fn push(&mut self, timestamp: f64, pose: Pose2) -> bool {
        if !(pose.is_finite() && timestamp.is_finite()) {
            return false;
        }
        self.poses.push(TimedPose { timestamp, pose });
        true
    }

    /// The poses, oldest first.
    pub fn poses(&self) -> &[TimedPose] {
        &self.poses
    }

    /// Start pose, if any.
    pub fn start(&self) -> Option<Pose2> {
        self.poses.first().map(|p| p.pose)
    }

    /// Latest pose, if any.
    pub fn last(&self) -> Option<Pose2> {
        self.poses.last().map(|p| p.pose)
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Total travelled distance in metres.
    pub fn length_m(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| match w {
                [a, b] => (b.pose.x - a.pose.x).hypot(b.pose.y - a.pose.y),
                _ => 0.0,
            })
            .sum()
    }
}

impl FromIterator<TimedPose> for Trajectory {
    fn from_iter<I: IntoIterator<Item = TimedPose>>(iter: I) -> Self {
        let mut t = Trajectory::new();
        for p in iter {
            t.push(p.timestamp, p.pose);
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_non_finite_and_measures_length() {
        let mut t = Trajectory::new();
        assert!(t.push(0.0, Pose2::new(0.0, 0.0, 0.0)));
        assert!(!t.push(1.0, Pose2::new(f64::NAN, 0.0, 0.0)));
        assert!(t.push(2.0, Pose2::new(3.0, 4.0, 0.0)));
        assert_eq!(t.len(), 2);
        assert!((t.length_m() - 5.0).abs() < 1e-12);
        assert_eq!(t.start(), Some(Pose2::default()));
    }
}

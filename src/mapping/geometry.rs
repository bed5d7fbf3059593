//! Plain 2-D geometry shared by every module: poses and angle helpers.
//!
//! Frames used across the crate (names follow `thing_in_frame`):
//! - **map** (a.k.a. world): the robot's odometry / map frame, metres, x right, y up, angles CCW from +x.
//!   Log poses and link poses are given in it. The start pose of a run is recorded separately so the UI can
//!   show positions "from the start" without moving the frame.
//! - **robot**: the robot base frame; **sensor**: the laser frame (beam angles are relative to its heading).
//! - **grid**: integer cell indices, see [`crate::mapping::grid`].

use serde::{Deserialize, Serialize};

/// A planar rigid pose (x, y in metres, `theta` in radians, CCW from +x).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    /// x in metres.
    pub x: f64,
    /// y in metres.
    pub y: f64,
    /// Heading in radians, CCW from +x.
    pub theta: f64,
}

impl Pose2 {
    /// Builds a pose.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }

    /// Composition `self ∘ other`: if `self` is `a_from_b` and `other` is `b_from_c`, returns `a_from_c`.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: self.x + c * other.x - s * other.y,
            y: self.y + s * other.x + c * other.y,
            theta: normalize_angle(self.theta + other.theta),
        }
    }

    /// Inverse transform: if `self` is `a_from_b`, returns `b_from_a`.
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: -c * self.x - s * self.y,
            y: s * self.x - c * self.y,
            theta: normalize_angle(-self.theta),
        }
    }

    /// Relative pose of `other` seen from `self` (`self⁻¹ ∘ other`).
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse().compose(other)
    }

    /// Maps a point given in this pose's local frame into the parent frame.
    pub fn transform_point(&self, x: f64, y: f64) -> (f64, f64) {
        let (s, c) = self.theta.sin_cos();
        (self.x + c * x - s * y, self.y + s * x + c * y)
    }
}

/// Wraps an angle to (-π, π].
pub fn normalize_angle(a: f64) -> f64 {
    if !a.is_finite() {
        return a;
    }
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

/// A velocity command: linear m/s, angular rad/s.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Forward speed, m/s.
    pub linear: f64,
    /// Turn rate, rad/s (CCW positive).
    pub angular: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_inverse_is_identity() {
        let a = Pose2::new(1.0, -2.0, 0.7);
        let id = a.compose(&a.inverse());
        assert!(id.x.abs() < 1e-12 && id.y.abs() < 1e-12 && id.theta.abs() < 1e-12);
    }

    #[test]
    fn between_recovers_relative_motion() {
        let a = Pose2::new(3.0, 1.0, 1.2);
        let d = Pose2::new(0.5, 0.1, -0.3);
        let b = a.compose(&d);
        let r = a.between(&b);
        assert!(
            (r.x - d.x).abs() < 1e-12
                && (r.y - d.y).abs() < 1e-12
                && (r.theta - d.theta).abs() < 1e-12
        );
    }

    #[test]
    fn normalize_wraps() {
        assert!((normalize_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((normalize_angle(-0.5) + 0.5).abs() < 1e-12);
    }
}

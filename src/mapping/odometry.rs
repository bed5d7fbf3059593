//! Wheel odometry integration with magnetic-compass heading correction during turns.
//!
//! Why: a skid-steering robot's wheels slip mostly while it turns, so the wheel-derived heading drifts
//! in turns and is good on straights. A magnetic compass has no drift but is disturbed by steel in
//! buildings. [`OdometryFusion`] therefore trusts the wheels for translation and, while turning only,
//! pulls the heading toward the compass with a complementary filter, rejecting readings that jump.
//!
//! Model, per update with time step `dt`:
//! 1. **Predict** from the wheels: a twist `(v, w)`, differential-drive wheel distances, or the relative
//!    motion between two absolute odometry poses. Twist/wheel increments use midpoint heading
//!    integration (`x += ds·cos(θ + dθ/2)`); pose increments are composed exactly.
//! 2. **Correct** the heading when a compass reading is given, [`OdometryConfig::use_compass`] is set and
//!    the turn rate `|dθ/dt|` exceeds [`OdometryConfig::turn_rate_threshold`]: the innovation
//!    `e = wrap(compass + compass_offset − θ)` is rejected if `|e| > max_innovation` (disturbed compass),
//!    otherwise `θ += k·e` with `k = clamp(compass_gain·dt, 0, 1)`.
//!
//! The compass heading is expected in the odometry/map frame (CCW from +x, as in
//! [`OdometryReading::compass_heading`]); [`OdometryConfig::compass_offset`] absorbs the mounting
//! offset and magnetic declination. Non-finite inputs are rejected and leave the state untouched.

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::scan::OdometryReading;

/// Parameters of the odometry/compass fusion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OdometryConfig {
    /// Turn rate (rad/s, absolute) above which the robot counts as turning, so the compass is used.
    pub turn_rate_threshold: f64,
    /// Fraction of the compass innovation applied per second while turning (1/s). The per-update gain
    /// `compass_gain · dt` is clamped to [0, 1]; 2.0 halves a heading error in about 0.35 s.
    pub compass_gain: f64,
    /// Added to every compass reading to express it in the odometry frame (rad): sensor mounting
    /// offset plus magnetic declination.
    pub compass_offset: f64,
    /// Largest accepted difference between compass and predicted heading (rad); a reading farther
    /// away is treated as magnetically disturbed and rejected.
    pub max_innovation: f64,
    /// Whether compass readings are used at all.
    pub use_compass: bool,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self {
            turn_rate_threshold: 0.2,
            compass_gain: 2.0,
            compass_offset: 0.0,
            max_innovation: 0.6,
            use_compass: true,
        }
    }
}

/// Rejected odometry input. The fusion state is unchanged when an update returns one.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum OdometryError {
    /// An input value is NaN or infinite.
    #[error("non-finite odometry input {what} = {value}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// The time step is negative.
    #[error("negative odometry time step {dt} s")]
    NegativeDt {
        /// The time step, seconds.
        dt: f64,
    },
    /// The wheel base is not positive.
    #[error("wheel base must be positive, got {wheel_base} m")]
    BadWheelBase {
        /// The wheel base, metres.
        wheel_base: f64,
    },
}

/// What happened to the compass reading of one update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CompassOutcome {
    /// No compass reading was given.
    NoReading,
    /// [`OdometryConfig::use_compass`] is off.
    Disabled,
    /// The reading was NaN or infinite and was dropped (the motion was still applied).
    Invalid,
    /// The robot was not turning (or the turn rate was unknown), so the compass was not trusted.
    NotTurning,
    /// The reading was farther than [`OdometryConfig::max_innovation`] from the prediction.
    Rejected {
        /// Compass minus predicted heading, rad.
        innovation: f64,
    },
    /// The heading was corrected.
    Accepted {
        /// Compass minus predicted heading, rad.
        innovation: f64,
        /// Heading change applied, rad.
        correction: f64,
    },
}

/// Counters of an [`OdometryFusion`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FusionStats {
    /// Successful updates.
    pub updates: u64,
    /// Updates rejected with an [`OdometryError`].
    pub invalid_updates: u64,
    /// Compass readings that corrected the heading.
    pub compass_accepted: u64,
    /// Compass readings rejected as disturbed (beyond `max_innovation`).
    pub compass_rejected: u64,
    /// Compass readings ignored because the robot was not turning.
    pub compass_ignored_not_turning: u64,
    /// Non-finite compass readings dropped.
    pub compass_invalid: u64,
}

/// Fuses wheel odometry with compass headings into a robot pose in the odometry frame.
#[derive(Clone, Debug)]
pub struct OdometryFusion {
    config: OdometryConfig,
    /// Fused robot pose in the odometry frame.
    robot_pose_in_odom: Pose2,
    /// Previous absolute reading, the reference for [`OdometryFusion::update_pose`].
    last_reading: Option<OdometryReading>,
    /// The next first absolute reading sets the pose (nothing has placed the robot yet).
    adopt_first_reading: bool,
    turning: bool,
    stats: FusionStats,
}

impl OdometryFusion {
    /// Starts at the origin; the first [`OdometryFusion::update_pose`] reading sets the pose.
    pub fn new(config: OdometryConfig) -> Self {
        Self {
            config,
            robot_pose_in_odom: Pose2::default(),
            last_reading: None,
            adopt_first_reading: true,
            turning: false,
            stats: FusionStats::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &OdometryConfig {
        &self.config
    }

    /// Fused robot pose in the odometry frame.
    pub fn pose(&self) -> Pose2 {
        self.robot_pose_in_odom
    }

    /// Whether the last update counted as a turn.
    pub fn is_turning(&self) -> bool {
        self.turning
    }

    /// Counters.
    pub fn stats(&self) -> FusionStats {
        self.stats
    }

    /// Places the robot at `robot_pose_in_odom`; the next absolute reading is only a motion reference.
    /// A non-finite pose is rejected.
    pub fn reset(&mut self, robot_pose_in_odom: Pose2) -> Result<(), OdometryError> {
        check_pose(&robot_pose_in_odom)?;
        self.robot_pose_in_odom = Pose2::new(
            robot_pose_in_odom.x,
            robot_pose_in_odom.y,
            normalize_angle(robot_pose_in_odom.theta),
        );
        self.last_reading = None;
        self.adopt_first_reading = false;
        self.turning = false;
        Ok(())
    }

    /// Integrates a body twist: `v` m/s forward, `w` rad/s CCW, over `dt` seconds, then applies the
    /// compass heading (rad, odometry frame before `compass_offset`) if given.
    pub fn update_twist(
        &mut self,
        dt: f64,
        v: f64,
        w: f64,
        compass_heading: Option<f64>,
    ) -> Result<CompassOutcome, OdometryError> {
        let checked = check_dt(dt)
            .and(check_finite("v", v))
            .and(check_finite("w", w));
        self.count(checked)?;
        // Once motion has been integrated, a later first reading must not teleport the robot.
        self.adopt_first_reading = false;
        self.integrate_arc(v * dt, w * dt);
        Ok(self.finish_step(dt, Some(w), compass_heading))
    }

    /// Integrates a differential-drive step: the left and right wheels travelled `d_left` / `d_right`
    /// metres (forward positive) in `dt` seconds, wheels `wheel_base` metres apart.
    pub fn update_wheels(
        &mut self,
        dt: f64,
        d_left: f64,
        d_right: f64,
        wheel_base: f64,
        compass_heading: Option<f64>,
    ) -> Result<CompassOutcome, OdometryError> {
        let checked = check_dt(dt)
            .and(check_finite("d_left", d_left))
            .and(check_finite("d_right", d_right))
            .and(if wheel_base.is_finite() && wheel_base > 0.0 {
                Ok(())
            } else {
                Err(OdometryError::BadWheelBase { wheel_base })
            });
        self.count(checked)?;
        self.adopt_first_reading = false;
        let d_theta = (d_right - d_left) / wheel_base;
        self.integrate_arc((d_left + d_right) / 2.0, d_theta);
        let rate = (dt > 0.0).then(|| d_theta / dt);
        Ok(self.finish_step(dt, rate, compass_heading))
    }

    /// Applies the motion between the previous absolute odometry reading and `reading` (robot poses
    /// in the odometry frame, e.g. Carmen `ODOM`), plus its compass heading.
    ///
    /// The first reading sets the pose unless [`OdometryFusion::reset`] or a twist/wheel update has
    /// placed the robot already. The time step is the timestamp difference; when it is not positive
    /// (duplicate or backwards timestamps) the motion is still applied but the compass is not used,
    /// since no turn rate can be derived.
    pub fn update_pose(
        &mut self,
        reading: &OdometryReading,
    ) -> Result<CompassOutcome, OdometryError> {
        let checked = check_pose(&reading.pose).and(check_finite("timestamp", reading.timestamp));
        self.count(checked)?;
        let Some(previous) = self.last_reading.replace(*reading) else {
            if self.adopt_first_reading {
                self.robot_pose_in_odom = Pose2::new(
                    reading.pose.x,
                    reading.pose.y,
                    normalize_angle(reading.pose.theta),
                );
                self.adopt_first_reading = false;
            }
            self.turning = false;
            // No motion yet, so no turn rate: the compass cannot be judged.
            return Ok(self.compass_outcome_without_turn(reading.compass_heading));
        };
        // Relative motion in the previous robot frame, re-applied on the fused (corrected) pose.
        let delta = previous.pose.between(&reading.pose);
        self.robot_pose_in_odom = self.robot_pose_in_odom.compose(&delta);
        let dt = reading.timestamp - previous.timestamp;
        if dt > 0.0 {
            Ok(self.finish_step(dt, Some(delta.theta / dt), reading.compass_heading))
        } else {
            self.turning = false;
            Ok(self.compass_outcome_without_turn(reading.compass_heading))
        }
    }

    /// Counts a validation result; on error the state is left as it is.
    fn count(&mut self, checked: Result<(), OdometryError>) -> Result<(), OdometryError> {
        match checked {
            Ok(()) => {
                self.stats.updates += 1;
                Ok(())
            }
            Err(e) => {
                self.stats.invalid_updates += 1;
                tracing::debug!("rejected odometry update: {e}");
                Err(e)
            }
        }
    }

    /// Midpoint integration of a step of `ds` metres along the heading while turning by `d_theta`.
    fn integrate_arc(&mut self, ds: f64, d_theta: f64) {
        let p = &mut self.robot_pose_in_odom;
        let mid = p.theta + d_theta / 2.0;
        p.x += ds * mid.cos();
        p.y += ds * mid.sin();
        p.theta = normalize_angle(p.theta + d_theta);
    }

    /// Compass correction after a predicted step of `dt` seconds at turn rate `rate` (rad/s).
    fn finish_step(
        &mut self,
        dt: f64,
        rate: Option<f64>,
        compass_heading: Option<f64>,
    ) -> CompassOutcome {
        self.turning = rate.is_some_and(|w| w.abs() > self.config.turn_rate_threshold);
        let Some(compass) = compass_heading else {
            return CompassOutcome::NoReading;
        };
        if !self.config.use_compass {
            return CompassOutcome::Disabled;
        }
        if !compass.is_finite() {
            self.stats.compass_invalid += 1;
            return CompassOutcome::Invalid;
        }
        if !self.turning {
            self.stats.compass_ignored_not_turning += 1;
            return CompassOutcome::NotTurning;
        }
        let theta = self.robot_pose_in_odom.theta;
        let innovation = normalize_angle(compass + self.config.compass_offset - theta);
        // A NaN innovation (NaN offset) or a NaN limit (bad config) rejects the reading.
        let limit = self.config.max_innovation;
        if innovation.is_nan() || limit.is_nan() || innovation.abs() > limit {
            self.stats.compass_rejected += 1;
            return CompassOutcome::Rejected { innovation };
        }
        let gain = self.config.compass_gain * dt;
        let gain = if gain.is_finite() {
            gain.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let correction = gain * innovation;
        self.robot_pose_in_odom.theta = normalize_angle(theta + correction);
        self.stats.compass_accepted += 1;
        CompassOutcome::Accepted {
            innovation,
            correction,
        }
    }

    /// Outcome for a compass reading that arrives when no turn rate is known.
    fn compass_outcome_without_turn(&mut self, compass_heading: Option<f64>) -> CompassOutcome {
        self.finish_step(0.0, None, compass_heading)
    }
}

fn check_finite(what: &'static str, value: f64) -> Result<(), OdometryError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(OdometryError::NonFinite { what, value })
    }
}

fn check_dt(dt: f64) -> Result<(), OdometryError> {
    check_finite("dt", dt)?;
    if dt < 0.0 {
        Err(OdometryError::NegativeDt { dt })
    } else {
        Ok(())
    }
}

fn check_pose(pose: &Pose2) -> Result<(), OdometryError> {
    check_finite("x", pose.x)
        .and(check_finite("y", pose.y))
        .and(check_finite("theta", pose.theta))
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use super::*;

    fn angle_diff(a: f64, b: f64) -> f64 {
        normalize_angle(a - b).abs()
    }

    #[test]
    fn straight_driving_integrates_exactly() {
        let mut f = OdometryFusion::new(OdometryConfig::default());
        f.reset(Pose2::new(1.0, 2.0, 0.5)).unwrap();
        for _ in 0..100 {
            f.update_twist(0.1, 0.8, 0.0, None).unwrap();
        }
        let p = f.pose();
        let dist = 100.0 * 0.1 * 0.8;
        assert!((p.x - (1.0 + dist * 0.5f64.cos())).abs() < 1e-9);
        assert!((p.y - (2.0 + dist * 0.5f64.sin())).abs() < 1e-9);
        assert!((p.theta - 0.5).abs() < 1e-12);

        let mut w = OdometryFusion::new(OdometryConfig::default());
        for _ in 0..10 {
            w.update_wheels(0.1, 0.05, 0.05, 0.4, None).unwrap();
        }
        assert!((w.pose().x - 0.5).abs() < 1e-12 && w.pose().y.abs() < 1e-12);
        assert_eq!(w.stats().updates, 10);
    }

    #[test]
    fn arc_closes_a_circle() {
        // Midpoint integration of a constant twist stays on the circle: after 2π of turning the robot is
        // back at the start (within the chord/arc difference of the small steps).
        let mut f = OdometryFusion::new(OdometryConfig::default());
        let steps = 1000;
        let dt = 2.0 * PI / steps as f64;
        for _ in 0..steps {
            f.update_twist(dt, 1.0, 1.0, None).unwrap();
        }
        let p = f.pose();
        assert!(p.x.abs() < 1e-3 && p.y.abs() < 1e-3, "{p:?}");
        assert!(angle_diff(p.theta, 0.0) < 1e-9);
    }

    #[test]
    fn slipping_rotation_is_corrected_toward_compass() {
        // Pure rotation at 1 rad/s for 2.5 s; the wheels under-report the rotation by 10 %.
        let wheel_base = 0.5;
        let dt = 0.02;
        let true_rate = 1.0;
        let mut fused = OdometryFusion::new(OdometryConfig::default());
        let mut raw = OdometryFusion::new(OdometryConfig {
            use_compass: false,
            ..OdometryConfig::default()
        });
        let mut true_theta = 0.0;
        for _ in 0..125 {
            true_theta += true_rate * dt;
            let d = 0.9 * true_rate * dt * wheel_base / 2.0;
            let compass = Some(normalize_angle(true_theta));
            fused.update_wheels(dt, -d, d, wheel_base, compass).unwrap();
            raw.update_wheels(dt, -d, d, wheel_base, compass).unwrap();
        }
        let raw_err = angle_diff(raw.pose().theta, true_theta);
        let fused_err = angle_diff(fused.pose().theta, true_theta);
        assert!((raw_err - 0.25).abs() < 1e-9, "raw error {raw_err}");
        // A complementary filter with gain 2/s lags a 0.1 rad/s drift by about 0.05 rad.
        assert!(fused_err < 0.07, "fused error {fused_err}");
        assert_eq!(fused.stats().compass_accepted, 125);
        assert_eq!(raw.stats().compass_accepted, 0);
        // Pure rotation: no translation.
        assert!(fused.pose().x.abs() < 1e-12 && fused.pose().y.abs() < 1e-12);
    }

    #[test]
    fn compass_ignored_while_driving_straight() {
        let mut f = OdometryFusion::new(OdometryConfig::default());
        for _ in 0..50 {
            let outcome = f.update_twist(0.1, 1.0, 0.05, Some(0.4)).unwrap();
            assert_eq!(outcome, CompassOutcome::NotTurning);
        }
        assert!(!f.is_turning());
        assert!((f.pose().theta - 0.25).abs() < 1e-12);
        assert_eq!(f.stats().compass_ignored_not_turning, 50);
        assert_eq!(f.stats().compass_accepted, 0);
    }

    #[test]
    fn outlier_compass_reading_is_rejected_and_counted() {
        let mut f = OdometryFusion::new(OdometryConfig::default());
        let outcome = f.update_twist(0.1, 0.0, 1.0, Some(0.1 + 1.0)).unwrap();
        assert!(
            matches!(outcome, CompassOutcome::Rejected { innovation } if (innovation - 1.0).abs() < 1e-12)
        );
        assert!((f.pose().theta - 0.1).abs() < 1e-12, "heading untouched");
        let outcome = f.update_twist(0.1, 0.0, 1.0, Some(0.25)).unwrap();
        assert!(matches!(outcome, CompassOutcome::Accepted { .. }));
        let s = f.stats();
        assert_eq!((s.compass_rejected, s.compass_accepted), (1, 1));
    }

    #[test]
    fn heading_wraps_across_pi() {
        let mut f = OdometryFusion::new(OdometryConfig {
            compass_gain: 10.0, // full correction in 0.1 s
            ..OdometryConfig::default()
        });
        f.reset(Pose2::new(0.0, 0.0, 3.0)).unwrap();
        // Turning CCW across +π: prediction 3.0 + 0.1 = 3.1; compass says -3.1 (= 3.183): innovation
        // +0.083, not -6.2.
        let outcome = f.update_twist(0.1, 0.0, 1.0, Some(-3.1)).unwrap();
        let CompassOutcome::Accepted { innovation, .. } = outcome else {
            panic!("expected acceptance, got {outcome:?}");
        };
        assert!((innovation - (2.0 * PI - 6.2)).abs() < 1e-9);
        let theta = f.pose().theta;
        assert!((-PI..=PI).contains(&theta));
        assert!(angle_diff(theta, -3.1) < 1e-9, "theta {theta}");
        // Keep turning: heading stays normalized.
        for _ in 0..100 {
            f.update_twist(0.1, 0.0, 1.0, None).unwrap();
        }
        assert!((-PI..=PI).contains(&f.pose().theta));
        assert!(angle_diff(f.pose().theta, -3.1 + 10.0) < 1e-9);
    }

    #[test]
    fn non_finite_inputs_are_rejected_without_corrupting_state() {
        let mut f = OdometryFusion::new(OdometryConfig::default());
        f.update_twist(1.0, 1.0, 0.0, None).unwrap();
        let before = f.pose();
        assert!(f.update_twist(f64::NAN, 1.0, 0.0, None).is_err());
        assert!(f.update_twist(0.1, f64::INFINITY, 0.0, None).is_err());
        assert!(f.update_twist(0.1, 1.0, f64::NAN, None).is_err());
        assert!(f.update_twist(-0.1, 1.0, 0.0, None).is_err());
        assert!(f.update_wheels(0.1, f64::NAN, 0.0, 0.5, None).is_err());
        assert!(f.update_wheels(0.1, 0.1, 0.1, 0.0, None).is_err());
        assert!(f.update_wheels(0.1, 0.1, 0.1, f64::NAN, None).is_err());
        let nan_reading = OdometryReading {
            timestamp: 1.0,
            pose: Pose2::new(f64::NAN, 0.0, 0.0),
            linear_velocity: None,
            angular_velocity: None,
            compass_heading: None,
        };
        assert!(f.update_pose(&nan_reading).is_err());
        assert!(f.reset(Pose2::new(0.0, f64::NAN, 0.0)).is_err());
        assert_eq!(f.pose(), before);
        // `reset` is not an update, so its rejection is not counted.
        assert_eq!(f.stats().invalid_updates, 8);
        assert_eq!(f.stats().updates, 1);
        // A NaN compass only drops the compass reading; the motion is applied.
        let outcome = f.update_twist(1.0, 0.0, 1.0, Some(f64::NAN)).unwrap();
        assert_eq!(outcome, CompassOutcome::Invalid);
        assert!(f.pose().is_finite() && (f.pose().theta - 1.0).abs() < 1e-12);
        assert_eq!(f.stats().compass_invalid, 1);
    }

    #[test]
    fn nan_config_never_corrupts_heading() {
        let mut f = OdometryFusion::new(OdometryConfig {
            compass_gain: f64::NAN,
            compass_offset: f64::NAN,
            max_innovation: f64::NAN,
            ..OdometryConfig::default()
        });
        let outcome = f.update_twist(0.1, 0.0, 1.0, Some(0.1)).unwrap();
        assert!(matches!(outcome, CompassOutcome::Rejected { .. }));
        assert!(f.pose().is_finite());
    }

    #[test]
    fn absolute_poses_drive_relative_motion_and_compass() {
        let reading = |t: f64, pose: Pose2, compass: Option<f64>| OdometryReading {
            timestamp: t,
            pose,
            linear_velocity: None,
            angular_velocity: None,
            compass_heading: compass,
        };
        let mut f = OdometryFusion::new(OdometryConfig {
            compass_gain: 10.0,
            ..OdometryConfig::default()
        });
        // The first reading places the robot.
        f.update_pose(&reading(0.0, Pose2::new(5.0, 1.0, 0.0), Some(0.0)))
            .unwrap();
        assert_eq!(f.pose(), Pose2::new(5.0, 1.0, 0.0));
        // Drive 1 m forward: straight, compass ignored.
        let out = f
            .update_pose(&reading(1.0, Pose2::new(6.0, 1.0, 0.0), Some(0.3)))
            .unwrap();
        assert_eq!(out, CompassOutcome::NotTurning);
        assert!((f.pose().x - 6.0).abs() < 1e-12);
        // Turn in place by 0.5 rad in 0.1 s; the compass says 0.6 and wins (gain clamped to 1).
        let out = f
            .update_pose(&reading(1.1, Pose2::new(6.0, 1.0, 0.5), Some(0.6)))
            .unwrap();
        assert!(matches!(out, CompassOutcome::Accepted { .. }), "{out:?}");
        assert!((f.pose().theta - 0.6).abs() < 1e-12);
        // Then 1 m forward in the odometry's robot frame goes along the corrected heading.
        f.update_pose(&reading(
            2.1,
            Pose2::new(6.0 + 0.5f64.cos(), 1.0 + 0.5f64.sin(), 0.5),
            None,
        ))
        .unwrap();
        let p = f.pose();
        assert!(
            (p.x - (6.0 + 0.6f64.cos())).abs() < 1e-9 && (p.y - (1.0 + 0.6f64.sin())).abs() < 1e-9
        );
        // Duplicate timestamps: motion applied, compass not judged.
        let out = f
            .update_pose(&reading(
                2.1,
                Pose2::new(6.0 + 0.5f64.cos(), 1.0 + 0.5f64.sin(), 1.0),
                Some(0.0),
            ))
            .unwrap();
        assert_eq!(out, CompassOutcome::NotTurning);
        assert!((f.pose().theta - 1.1).abs() < 1e-12);
    }

    #[test]
    fn config_roundtrips_through_serde_with_defaults() {
        let c: OdometryConfig = serde_json::from_str(r#"{"compass_gain": 1.5}"#).unwrap();
        assert_eq!(c.compass_gain, 1.5);
        assert_eq!(c.max_innovation, OdometryConfig::default().max_innovation);
        let back: OdometryConfig =
            serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }
}

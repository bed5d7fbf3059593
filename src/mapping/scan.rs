//! Sensor readings as every input (log, link, ROS 2) delivers them to the mapper.

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::Pose2;

/// One planar laser scan with the sensor pose at which it was taken.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// Timestamp in seconds (as in the source: log time, or Unix time from the link).
    pub timestamp: f64,
    /// Angle of the first beam relative to the sensor heading, radians.
    pub angle_min: f64,
    /// Angle between consecutive beams, radians (positive = CCW).
    pub angle_increment: f64,
    /// Ranges in metres, in scan order. Non-finite or non-positive values are "no reading".
    pub ranges: Vec<f32>,
    /// Sensor (laser) pose in the map frame when the scan was taken.
    pub sensor_pose_in_map: Pose2,
    /// Raw odometry pose of the robot, when the source gives one separately (Carmen FLASER odom fields).
    pub odom_pose: Option<Pose2>,
}

impl LaserScan {
    /// Angle of beam `k` relative to the sensor heading.
    pub fn beam_angle(&self, k: usize) -> f64 {
        self.angle_min + self.angle_increment * k as f64
    }

    /// The end points of the beams with ranges in `[min_range, max_range)`, in the sensor frame
    /// and in scan order. NaN, infinite and no-return readings (e.g. 81.91 m in Carmen logs, above
    /// any sensible `max_range`) are left out.
    pub fn end_points_in_sensor(&self, min_range: f64, max_range: f64) -> Vec<(f64, f64)> {
        self.ranges
            .iter()
            .enumerate()
            .filter_map(|(k, &r)| {
                let r = f64::from(r);
                // NaN fails both comparisons.
                if !(r >= min_range && r < max_range) {
                    return None;
                }
                let (s, c) = self.beam_angle(k).sin_cos();
                let p = (r * c, r * s);
                (p.0.is_finite() && p.1.is_finite()).then_some(p)
            })
            .collect()
    }
}

/// One wheel-odometry reading (optionally with a compass heading), robot pose in the odometry frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdometryReading {
    /// Timestamp in seconds.
    pub timestamp: f64,
    /// Robot pose in the odometry frame integrated by the robot's wheel encoders.
    pub pose: Pose2,
    /// Translational velocity m/s, if known.
    pub linear_velocity: Option<f64>,
    /// Rotational velocity rad/s, if known.
    pub angular_velocity: Option<f64>,
    /// Magnetic compass heading (radians, CCW from the map's +x), if the robot has one.
    pub compass_heading: Option<f64>,
}

//! DP-SLAM text logs (e.g. Duke `loop5.log`): alternating `Odometry x y theta` and `Laser n r1..rn`
//! lines, keywords case-insensitive.
//!
//! The format has no timestamps ("every pair of ODOMETRY and LASER readings are synchronized, with
//! ODOMETRY printed first"), so they are synthesized from the index: the k-th `Odometry` line
//! (0-based) and the `Laser` line after it get timestamp `k` seconds ([`DPSLAM_TIME_STEP`] per pair).
//! These are sequence numbers, not real time.
//!
//! Beams start at -90° and step 1° (DP-SLAM's fixed assumption, 181 beams for 180°). The sensor pose
//! is the pose of the preceding `Odometry` line (DP-SLAM puts the laser at the robot centre); it is
//! also reported as `odom_pose` because DP-SLAM odometry is raw.

use std::f64::consts::PI;

use super::{LineError, LogEvent, Parsed, parse_count, parse_pose, parse_ranges};
use crate::mapping::geometry::Pose2;
use crate::mapping::scan::{LaserScan, OdometryReading};

/// Synthesized time between consecutive `Odometry` lines, seconds.
pub const DPSLAM_TIME_STEP: f64 = 1.0;

/// The last odometry pose and how many `Odometry` lines were seen.
#[derive(Clone, Debug, Default)]
pub(super) struct State {
    last_pose: Option<Pose2>,
    odometry_lines: u64,
}

impl State {
    /// Timestamp of the current Odometry/Laser pair.
    fn pair_timestamp(&self) -> f64 {
        self.odometry_lines.saturating_sub(1) as f64 * DPSLAM_TIME_STEP
    }

    /// Parses one non-comment line (`tokens` is non-empty).
    pub(super) fn parse_line(&mut self, tokens: &[&str]) -> Result<Parsed, LineError> {
        let keyword = tokens.first().copied().unwrap_or_default();
        if keyword.eq_ignore_ascii_case("odometry") {
            const MSG: &str = "Odometry";
            if tokens.len() > 4 {
                return Err(LineError::TooManyFields {
                    message: MSG.to_owned(),
                    expected: 4,
                    found: tokens.len(),
                });
            }
            let pose = parse_pose(tokens, 1, MSG)?;
            self.last_pose = Some(pose);
            self.odometry_lines += 1;
            Ok(Parsed::Event(LogEvent::Odometry(OdometryReading {
                timestamp: self.pair_timestamp(),
                pose,
                linear_velocity: None,
                angular_velocity: None,
                compass_heading: None,
            })))
        } else if keyword.eq_ignore_ascii_case("laser") {
            const MSG: &str = "Laser";
            let n = parse_count(tokens, 1, MSG)?;
            let available = tokens.len().saturating_sub(2);
            if available != n {
                return Err(LineError::CountMismatch {
                    message: MSG.to_owned(),
                    what: "ranges",
                    declared: n,
                    available,
                    expected: format!("expected exactly {n} ranges"),
                });
            }
            let ranges = parse_ranges(tokens, 2, n, MSG)?;
            let pose = self.last_pose.ok_or(LineError::LaserWithoutPose)?;
            Ok(Parsed::Event(LogEvent::Scan(LaserScan {
                timestamp: self.pair_timestamp(),
                angle_min: -PI / 2.0,
                angle_increment: 1f64.to_radians(),
                ranges,
                sensor_pose_in_map: pose,
                odom_pose: Some(pose),
            })))
        } else {
            Ok(Parsed::Ignored)
        }
    }
}

//! Carmen log lines: `FLASER`, `ROBOTLASER1`, `ODOM`, `PARAM`; every other message type is ignored.
//!
//! Formats (fields separated by whitespace):
//! - `FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp [ipc_hostname [logger_timestamp]]`:
//!   `x y theta` is the laser pose (→ `sensor_pose_in_map`), the odom fields the robot's raw odometry.
//!   Beams span 180° from -90°, step π/(n-1) for odd n and π/n for even n (Carmen's convention),
//!   unless `PARAM laser_front_laser_fov` and `PARAM laser_front_laser_resolution` (or the newer
//!   `laser_laser1_*` names) were seen: then `angle_min = -fov/2`, `angle_increment = resolution`.
//! - `ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r1..rn m e1..em
//!   laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv forward_safety side_safety turn_axis
//!   timestamp [hostname [logger_timestamp]]`: angles in radians as given.
//! - `ODOM x y theta tv rv accel ipc_timestamp [ipc_hostname [logger_timestamp]]`.
//! - `PARAM name value ...`: the value is the third field (Carmen values have no spaces).
//!
//! The trailing hostname / logger timestamp are optional because older loggers omitted them; the
//! pose fields follow the ranges positionally, so a range count that does not match the line is an
//! error rather than a silent column shift.

use std::f64::consts::{PI, TAU};

use super::{
    LineError, LogEvent, Parsed, field, parse_count, parse_finite, parse_pose, parse_ranges,
};
use crate::mapping::scan::{LaserScan, OdometryReading};

/// Fields after the ranges of a FLASER line: two poses and the IPC timestamp, then optionally the
/// hostname and the logger timestamp.
const FLASER_TAIL_MIN: usize = 7;
const FLASER_TAIL_MAX: usize = 9;
/// Fields after the remissions of a ROBOTLASER1 line (two poses, five velocity / safety fields,
/// the timestamp), then optionally the hostname and the logger timestamp.
const ROBOTLASER_TAIL_MIN: usize = 12;
const ROBOTLASER_TAIL_MAX: usize = 14;

/// Laser geometry learnt from `PARAM` and `ROBOTLASER1` lines, applied to the lines that follow.
#[derive(Clone, Debug, Default)]
pub(super) struct State {
    /// Front laser field of view, radians.
    front_fov: Option<f64>,
    /// Front laser angular resolution, radians.
    front_resolution: Option<f64>,
    /// `PARAM robot_front_laser_max`, metres.
    param_max_range: Option<f64>,
    /// `maximum_range` of the latest ROBOTLASER1, metres.
    robotlaser_max_range: Option<f64>,
}

impl State {
    /// The laser's no-return maximum, if the log stated one.
    pub(super) fn max_range(&self) -> Option<f64> {
        self.robotlaser_max_range.or(self.param_max_range)
    }

    /// Parses one non-comment line (`tokens` is non-empty).
    pub(super) fn parse_line(&mut self, tokens: &[&str]) -> Result<Parsed, LineError> {
        let keyword = tokens.first().copied().unwrap_or_default();
        let is = |k: &str| keyword.eq_ignore_ascii_case(k);
        if is("FLASER") {
            self.parse_flaser(tokens)
                .map(|s| Parsed::Event(LogEvent::Scan(s)))
        } else if is("ROBOTLASER1") {
            self.parse_robotlaser1(tokens)
                .map(|s| Parsed::Event(LogEvent::Scan(s)))
        } else if is("ODOM") {
            parse_odom(tokens).map(|o| Parsed::Event(LogEvent::Odometry(o)))
        } else if is("PARAM") {
            let name = field(tokens, 1, "PARAM")?;
            let value = field(tokens, 2, "PARAM")?;
            self.learn_param(name, value);
            Ok(Parsed::Event(LogEvent::Param {
                name: name.to_owned(),
                value: value.to_owned(),
            }))
        } else {
            Ok(Parsed::Ignored)
        }
    }

    /// Beam geometry `(angle_min, angle_increment)` for an `n`-beam FLASER.
    fn flaser_angles(&self, n: usize) -> (f64, f64) {
        if let (Some(fov), Some(resolution)) = (self.front_fov, self.front_resolution) {
            return (-fov / 2.0, resolution);
        }
        let increment = match n {
            0 | 1 => 0.0,
            n if n % 2 == 1 => PI / (n - 1) as f64,
            n => PI / n as f64,
        };
        (-PI / 2.0, increment)
    }

    fn parse_flaser(&self, tokens: &[&str]) -> Result<LaserScan, LineError> {
        const MSG: &str = "FLASER";
        let n = parse_count(tokens, 1, MSG)?;
        let available = tokens.len().saturating_sub(2);
        if available < n + FLASER_TAIL_MIN || available > n + FLASER_TAIL_MAX {
            return Err(LineError::CountMismatch {
                message: MSG.to_owned(),
                what: "ranges",
                declared: n,
                available,
                expected: format!(
                    "expected {n} ranges + {FLASER_TAIL_MIN}..{FLASER_TAIL_MAX} pose/time fields"
                ),
            });
        }
        let ranges = parse_ranges(tokens, 2, n, MSG)?;
        let tail = 2 + n;
        let sensor_pose_in_map = parse_pose(tokens, tail, MSG)?;
        let odom_pose = parse_pose(tokens, tail + 3, MSG)?;
        let timestamp = parse_finite(tokens, tail + 6, MSG, "timestamp")?;
        let (angle_min, angle_increment) = self.flaser_angles(n);
        Ok(LaserScan {
            timestamp,
            angle_min,
            angle_increment,
            ranges,
            sensor_pose_in_map,
            odom_pose: Some(odom_pose),
        })
    }

    fn parse_robotlaser1(&mut self, tokens: &[&str]) -> Result<LaserScan, LineError> {
        const MSG: &str = "ROBOTLASER1";
        let angle_min = parse_finite(tokens, 2, MSG, "start angle")?;
        // Field 4 (fov) is implied by start angle, resolution and count, so it is not needed.
        let angle_increment = parse_finite(tokens, 4, MSG, "angular resolution")?;
        let max_range = parse_finite(tokens, 5, MSG, "maximum range")?;
        let n = parse_count(tokens, 8, MSG)?;
        let after_n = tokens.len().saturating_sub(9);
        // At least: the ranges, the remission count and the fixed tail.
        if after_n < n + 1 + ROBOTLASER_TAIL_MIN {
            return Err(LineError::CountMismatch {
                message: MSG.to_owned(),
                what: "ranges",
                declared: n,
                available: after_n,
                expected: format!(
                    "expected {n} ranges + remission count + at least {ROBOTLASER_TAIL_MIN} pose/time fields"
                ),
            });
        }
        let ranges = parse_ranges(tokens, 9, n, MSG)?;
        let m_idx = 9 + n;
        let m = parse_count(tokens, m_idx, MSG)?;
        let after_m = tokens.len().saturating_sub(m_idx + 1);
        if after_m < m + ROBOTLASER_TAIL_MIN || after_m > m + ROBOTLASER_TAIL_MAX {
            return Err(LineError::CountMismatch {
                message: MSG.to_owned(),
                what: "remissions",
                declared: m,
                available: after_m,
                expected: format!(
                    "expected {m} remissions + {ROBOTLASER_TAIL_MIN}..{ROBOTLASER_TAIL_MAX} pose/time fields"
                ),
            });
        }
        // Remission values are not used; the count check above keeps the columns aligned.
        let tail = m_idx + 1 + m;
        let sensor_pose_in_map = parse_pose(tokens, tail, MSG)?;
        let robot_pose = parse_pose(tokens, tail + 3, MSG)?;
        let timestamp = parse_finite(tokens, tail + 11, MSG, "timestamp")?;
        if max_range > 0.0 {
            self.robotlaser_max_range = Some(max_range);
        }
        Ok(LaserScan {
            timestamp,
            angle_min,
            angle_increment,
            ranges,
            sensor_pose_in_map,
            odom_pose: Some(robot_pose),
        })
    }

    /// Remembers the laser parameters that change how later lines are interpreted.
    fn learn_param(&mut self, name: &str, value: &str) {
        let number = value
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0);
        match name {
            "laser_front_laser_fov" | "laser_laser1_fov" => {
                // Carmen configs write the fov in degrees (180) but some logs in radians (3.14159);
                // no laser has a fov above 2π rad, so larger values must be degrees.
                self.front_fov = number.map(|v| if v > TAU + 1e-3 { v.to_radians() } else { v });
                if self.front_fov.is_none() {
                    tracing::warn!("ignoring unusable laser fov PARAM {name} = {value:?}");
                }
            }
            "laser_front_laser_resolution" | "laser_laser1_resolution" => {
                // Always degrees in Carmen (0.25, 0.5, 1.0).
                self.front_resolution = number.filter(|v| *v <= 180.0).map(f64::to_radians);
                if self.front_resolution.is_none() {
                    tracing::warn!("ignoring unusable laser resolution PARAM {name} = {value:?}");
                }
            }
            "robot_front_laser_max" => self.param_max_range = number,
            _ => {}
        }
    }
}

fn parse_odom(tokens: &[&str]) -> Result<OdometryReading, LineError> {
    const MSG: &str = "ODOM";
    // keyword + x y theta tv rv accel ipc_timestamp [hostname [logger_timestamp]]
    if tokens.len() > 10 {
        return Err(LineError::TooManyFields {
            message: MSG.to_owned(),
            expected: 10,
            found: tokens.len(),
        });
    }
    let pose = parse_pose(tokens, 1, MSG)?;
    let tv = parse_finite(tokens, 4, MSG, "velocity")?;
    let rv = parse_finite(tokens, 5, MSG, "velocity")?;
    // accel (field 7) is not used.
    let timestamp = parse_finite(tokens, 7, MSG, "timestamp")?;
    Ok(OdometryReading {
        timestamp,
        pose,
        linear_velocity: Some(tv),
        angular_velocity: Some(rv),
        compass_heading: None,
    })
}

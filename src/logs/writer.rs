//! Writing scans back as a Carmen log (`FLASER` lines), e.g. a corrected log with drift added
//! (`rescue-station drift`), so that every command that reads logs can read it.

use std::f64::consts::PI;
use std::fmt::Write as _;

use crate::mapping::scan::LaserScan;

/// The beam geometry the Carmen reader assumes for an `n`-beam `FLASER` without `PARAM` lines:
/// 180° from −90°.
fn default_geometry(n: usize) -> (f64, f64) {
    let increment = match n {
        0 | 1 => 0.0,
        n if n % 2 == 1 => PI / (n - 1) as f64,
        n => PI / n as f64,
    };
    (-PI / 2.0, increment)
}

/// The text of a Carmen log holding `scans` as `FLASER` lines (`FLASER n r1..rn x y theta odom_x
/// odom_y odom_theta timestamp host logger_timestamp`), after a comment `header` (one `#` line per
/// line of it). When the first scan's beam geometry is not the one the reader assumes for its beam
/// count, `PARAM laser_front_laser_fov` / `laser_front_laser_resolution` lines state it (a FLASER
/// line has no field for it). Ranges keep every digit of their `f32`, poses 6 decimals (µm),
/// headings 9, timestamps 6 (µs).
pub fn format_carmen(scans: &[LaserScan], header: &str) -> String {
    let mut s = String::new();
    for line in header.lines() {
        let _ = writeln!(s, "# {line}");
    }
    if let Some(first) = scans.first() {
        let (min, inc) = default_geometry(first.ranges.len());
        let fov = -2.0 * first.angle_min;
        if (first.angle_min - min).abs() > 1e-9 || (first.angle_increment - inc).abs() > 1e-9 {
            let _ = writeln!(s, "PARAM laser_front_laser_fov {fov:.9} nohost 0");
            let _ = writeln!(
                s,
                "PARAM laser_front_laser_resolution {:.9} nohost 0",
                first.angle_increment.to_degrees()
            );
        }
    }
    for scan in scans {
        let _ = write!(s, "FLASER {}", scan.ranges.len());
        for r in &scan.ranges {
            let _ = write!(s, " {r}");
        }
        let p = scan.sensor_pose_in_map;
        let o = scan.odom_pose.unwrap_or(p);
        let _ = writeln!(
            s,
            " {:.6} {:.6} {:.9} {:.6} {:.6} {:.9} {:.6} rescue-station {:.6}",
            p.x, p.y, p.theta, o.x, o.y, o.theta, scan.timestamp, scan.timestamp
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logs::{LogEvent, LogOptions, LogReader};
    use crate::mapping::geometry::Pose2;

    fn read_back(text: String) -> Vec<LaserScan> {
        let reader = LogReader::from_reader(
            "written.log",
            std::io::Cursor::new(text.into_bytes()),
            None,
            LogOptions::default(),
        )
        .unwrap();
        reader
            .map(|e| e.unwrap())
            .filter_map(|e| match e {
                LogEvent::Scan(s) => Some(s),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn written_scans_read_back_as_they_were() {
        let (min, inc) = default_geometry(181);
        let scans: Vec<LaserScan> = (0..3)
            .map(|k| LaserScan {
                timestamp: 1_134_864_629.895_182 + f64::from(k) * 0.2,
                angle_min: min,
                angle_increment: inc,
                ranges: (0..181).map(|b| 0.27 + b as f32 * 0.013).collect(),
                sensor_pose_in_map: Pose2::new(576.536_523, 0.106_594, -2.255_213 + f64::from(k)),
                odom_pose: Some(Pose2::new(1.0, 2.0, 0.5)),
            })
            .collect();
        let back = read_back(format_carmen(&scans, "drift added\nseed 1"));
        assert_eq!(back.len(), 3);
        for (a, b) in scans.iter().zip(&back) {
            assert_eq!(a.ranges, b.ranges);
            assert!((a.timestamp - b.timestamp).abs() < 1e-6);
            let d = a.sensor_pose_in_map.between(&b.sensor_pose_in_map);
            assert!(d.x.hypot(d.y) < 1e-6 && d.theta.abs() < 1e-8);
            assert_eq!(b.odom_pose.map(|p| p.x), Some(1.0));
            assert!((a.angle_increment - b.angle_increment).abs() < 1e-12);
        }
        // A geometry the reader would not guess is stated in PARAM lines.
        let odd = LaserScan {
            angle_min: -1.0,
            angle_increment: 0.01,
            ..scans[0].clone()
        };
        let back = read_back(format_carmen(&[odd], ""));
        assert!((back[0].angle_min + 1.0).abs() < 1e-8);
        assert!((back[0].angle_increment - 0.01).abs() < 1e-8);
    }
}

//! Scans re-cast from a corrected log's own map, so that its poses are exactly right for them:
//! a truth without the reference's own error (`rescue-station drift --recast`).
//!
//! The drift check scores a run against the corrected log's poses, but those are a SLAM result
//! and disagree with their own scans: on the Intel log its headings jitter by 0.3–0.4° against
//! them, and at turns in place they are 0.6° rms off what ICP of consecutive scans says (ICP's own
//! error there is 0.15°). A method that follows the scans is charged for that. Here the world is
//! rasterised from the log's end points at its poses (a cell is a wall when at least
//! [`RecastSettings::min_hits`] end points fall in it), and every beam that returned in the log
//! is cast again from the scan's pose through that world (an exact grid traversal, Amanatides &
//! Woo), its range the distance at which it enters the first wall cell, plus seeded Gaussian
//! noise. A beam that had no return keeps none; one that finds no wall now gets none either. The
//! building, the route, the beams' geometry and which beams return are the log's; only the
//! disagreement between poses and scans is gone.

use crate::mapping::drift::SplitMix64;
use crate::mapping::scan::LaserScan;

/// How the scans are re-cast.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecastSettings {
    /// World cell size, metres. Default 0.05.
    pub resolution: f64,
    /// End points a cell needs to be a wall (fewer: a passing person, a stray return). Default 3.
    pub min_hits: u32,
    /// Beams at or beyond this range (metres) build no wall and are not cast. Default 20.
    pub max_range: f64,
    /// σ of the Gaussian noise added to each range, metres. Default 0.01.
    pub range_noise_m: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for RecastSettings {
    fn default() -> Self {
        Self {
            resolution: 0.05,
            min_hits: 3,
            max_range: 20.0,
            range_noise_m: 0.01,
            seed: 1,
        }
    }
}

/// Largest world rasterised, cells (100 MB of end-point counts): 7000 × 7000 at 5 cm is 350 m
/// square.
pub const MAX_CELLS: usize = 50_000_000;

/// Shorter readings are not returns (a zero is "no reading" in many logs).
const MIN_RANGE: f64 = 0.01;

/// Why the scans cannot be re-cast.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RecastError {
    /// A setting outside its range.
    #[error("recast setting `{field}` = {value} is out of range ({expected})")]
    BadSetting {
        /// The setting.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is accepted.
        expected: &'static str,
    },
    /// No scan has a return below `max_range` at a finite pose: there is no world to cast in.
    #[error("no end points below {max_range} m at a finite pose: nothing to build a world from")]
    Empty {
        /// The setting.
        max_range: f64,
    },
    /// The end points span more cells than [`MAX_CELLS`].
    #[error(
        "the log's end points span {width} × {height} cells of {resolution} m, over the limit of {MAX_CELLS}"
    )]
    TooLarge {
        /// Cells across.
        width: usize,
        /// Cells up.
        height: usize,
        /// The cell size.
        resolution: f64,
    },
}

impl RecastSettings {
    fn validate(&self) -> Result<(), RecastError> {
        let bad = |field, value, expected| RecastError::BadSetting {
            field,
            value,
            expected,
        };
        if !(self.resolution.is_finite() && (0.005..=1.0).contains(&self.resolution)) {
            return Err(bad("resolution", self.resolution, "0.005 to 1 m"));
        }
        if self.min_hits == 0 {
            return Err(bad("min_hits", 0.0, "at least 1"));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0 && self.max_range <= 1000.0) {
            return Err(bad("max_range", self.max_range, "above 0, at most 1000 m"));
        }
        if !(self.range_noise_m.is_finite() && (0.0..=1.0).contains(&self.range_noise_m)) {
            return Err(bad("range_noise_m", self.range_noise_m, "0 to 1 m"));
        }
        Ok(())
    }
}

/// The world: a dense grid of end-point counts; a cell with `min_hits` or more is a wall.
struct World {
    origin: (f64, f64),
    resolution: f64,
    width: usize,
    height: usize,
    hits: Vec<u16>,
    min_hits: u32,
}

impl World {
    fn build(scans: &[LaserScan], s: &RecastSettings) -> Result<Self, RecastError> {
        let points: Vec<(f64, f64)> = scans
            .iter()
            .filter(|scan| scan.sensor_pose_in_map.is_finite())
            .flat_map(|scan| {
                let pose = scan.sensor_pose_in_map;
                scan.end_points_in_sensor(MIN_RANGE, s.max_range)
                    .into_iter()
                    .map(move |(x, y)| pose.transform_point(x, y))
            })
            .collect();
        let (mut lo, mut hi) = (
            (f64::INFINITY, f64::INFINITY),
            (f64::NEG_INFINITY, f64::NEG_INFINITY),
        );
        // The sensors too: a ray that starts outside the world would find nothing.
        let sensors = scans
            .iter()
            .map(|scan| scan.sensor_pose_in_map)
            .filter(|pose| pose.is_finite())
            .map(|pose| (pose.x, pose.y));
        for (x, y) in points.iter().copied().chain(sensors) {
            lo = (lo.0.min(x), lo.1.min(y));
            hi = (hi.0.max(x), hi.1.max(y));
        }
        if points.is_empty() {
            return Err(RecastError::Empty {
                max_range: s.max_range,
            });
        }
        // A margin of a few cells, so that no wall touches the edge.
        let margin = 4.0 * s.resolution;
        let origin = (lo.0 - margin, lo.1 - margin);
        let cells = |span: f64| (span / s.resolution).ceil() as usize + 1;
        let (width, height) = (
            cells(hi.0 - lo.0 + 2.0 * margin),
            cells(hi.1 - lo.1 + 2.0 * margin),
        );
        if width.saturating_mul(height) > MAX_CELLS {
            return Err(RecastError::TooLarge {
                width,
                height,
                resolution: s.resolution,
            });
        }
        let mut hits = vec![0u16; width * height];
        for &(x, y) in &points {
            let i = ((x - origin.0) / s.resolution).floor() as usize;
            let j = ((y - origin.1) / s.resolution).floor() as usize;
            if let Some(h) = hits.get_mut(j * width + i) {
                *h = h.saturating_add(1);
            }
        }
        Ok(Self {
            origin,
            resolution: s.resolution,
            width,
            height,
            hits,
            min_hits: s.min_hits,
        })
    }

    fn is_wall(&self, i: i64, j: i64) -> Option<bool> {
        if i < 0 || j < 0 || i as usize >= self.width || j as usize >= self.height {
            return None;
        }
        let hits = self.hits.get(j as usize * self.width + i as usize)?;
        Some(u32::from(*hits) >= self.min_hits)
    }

    /// Distance from `from` along the unit direction `dir` at which the ray enters the first wall
    /// cell (the cell it starts in does not count), if it does so before `max_range`.
    fn cast(&self, from: (f64, f64), dir: (f64, f64), max_range: f64) -> Option<f64> {
        let r = self.resolution;
        let (gx, gy) = ((from.0 - self.origin.0) / r, (from.1 - self.origin.1) / r);
        let (mut i, mut j) = (gx.floor() as i64, gy.floor() as i64);
        let step = |d: f64| if d > 0.0 { 1 } else { -1 };
        let (si, sj) = (step(dir.0), step(dir.1));
        // Distance (metres) to the first vertical / horizontal cell boundary, and between them.
        let first = |g: f64, cell: i64, d: f64| {
            if d.abs() < 1e-12 {
                f64::INFINITY
            } else if d > 0.0 {
                ((cell + 1) as f64 - g) * r / d
            } else {
                (g - cell as f64) * r / -d
            }
        };
        let (mut tx, mut ty) = (first(gx, i, dir.0), first(gy, j, dir.1));
        let delta = |d: f64| {
            if d.abs() < 1e-12 {
                f64::INFINITY
            } else {
                r / d.abs()
            }
        };
        let (dx, dy) = (delta(dir.0), delta(dir.1));
        loop {
            let t = if tx < ty {
                i += si;
                let t = tx;
                tx += dx;
                t
            } else {
                j += sj;
                let t = ty;
                ty += dy;
                t
            };
            if t >= max_range {
                return None;
            }
            match self.is_wall(i, j) {
                Some(true) => return Some(t),
                Some(false) => {}
                // Left the world: nothing beyond.
                None => return None,
            }
        }
    }
}

/// The scans re-cast through the world their own end points make (see the module docs): poses,
/// timestamps and beam geometry unchanged. A beam that returned below `max_range` gets the range
/// at which it now meets a wall, plus noise; a beam that did not return keeps its reading; a beam
/// that now meets no wall gets the largest range of the log (a no-return, as the log writes them).
pub fn recast_scans(
    scans: &[LaserScan],
    settings: &RecastSettings,
) -> Result<Vec<LaserScan>, RecastError> {
    settings.validate()?;
    let world = World::build(scans, settings)?;
    let no_return = scans
        .iter()
        .flat_map(|s| s.ranges.iter().copied())
        .filter(|r| r.is_finite())
        .fold(settings.max_range as f32, f32::max);
    let mut rng = SplitMix64::new(settings.seed);
    let out = scans
        .iter()
        .map(|scan| {
            let pose = scan.sensor_pose_in_map;
            if !pose.is_finite() {
                return scan.clone();
            }
            let ranges = scan
                .ranges
                .iter()
                .enumerate()
                .map(|(k, &r)| {
                    let returned = r.is_finite()
                        && f64::from(r) >= MIN_RANGE
                        && f64::from(r) < settings.max_range;
                    if !returned {
                        return r;
                    }
                    let a = pose.theta + scan.beam_angle(k);
                    // One draw per returned beam whether or not it hits, so that the noise of a
                    // beam does not depend on the others'.
                    let noise = settings.range_noise_m * rng.normal();
                    match world.cast((pose.x, pose.y), (a.cos(), a.sin()), settings.max_range) {
                        Some(t) => (t + noise).max(0.0) as f32,
                        None => no_return,
                    }
                })
                .collect();
            LaserScan {
                ranges,
                ..scan.clone()
            }
        })
        .collect();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::geometry::Pose2;

    /// A scan from `pose` in a square room with walls at ±2 m, 361 beams over 180° (end points
    /// under 2 cm apart on the walls, so that they leave no holes), one beam pointing nowhere (a
    /// no-return at 81.91 m).
    fn room_scan(pose: Pose2) -> LaserScan {
        let n = 361;
        let angle_min = -std::f64::consts::FRAC_PI_2;
        let inc = std::f64::consts::PI / (n - 1) as f64;
        let ranges = (0..n)
            .map(|k| {
                if k == 180 {
                    return 81.91;
                }
                let a = pose.theta + angle_min + inc * k as f64;
                let (c, s) = (a.cos(), a.sin());
                let tx = if c > 0.0 {
                    (2.0 - pose.x) / c
                } else {
                    (-2.0 - pose.x) / c
                };
                let ty = if s > 0.0 {
                    (2.0 - pose.y) / s
                } else {
                    (-2.0 - pose.y) / s
                };
                tx.min(ty) as f32
            })
            .collect();
        LaserScan {
            timestamp: 0.0,
            angle_min,
            angle_increment: inc,
            ranges,
            sensor_pose_in_map: pose,
            odom_pose: Some(pose),
        }
    }

    fn room() -> Vec<LaserScan> {
        (0..20)
            .map(|k| {
                let k = f64::from(k);
                room_scan(Pose2::new(-1.0 + 0.1 * k, 0.05 * k - 0.5, 0.3 * k))
            })
            .collect()
    }

    #[test]
    fn recast_ranges_meet_the_walls_the_scans_saw() {
        let scans = room();
        let settings = RecastSettings {
            range_noise_m: 0.0,
            ..RecastSettings::default()
        };
        let recast = recast_scans(&scans, &settings).unwrap();
        assert_eq!(recast.len(), scans.len());
        // Each error measured across the wall the beam meets: a wall is the cells its end points
        // fall in, so a ray meets it up to one cell early (the beam grazing it, more along it).
        let mut across = Vec::new();
        for (a, b) in scans.iter().zip(&recast) {
            assert_eq!(a.sensor_pose_in_map, b.sensor_pose_in_map);
            assert_eq!(a.ranges.len(), b.ranges.len());
            // The no-return stays one.
            assert_eq!(b.ranges[180], 81.91);
            let pose = a.sensor_pose_in_map;
            for (k, (&r, &q)) in a.ranges.iter().zip(&b.ranges).enumerate() {
                if k == 180 {
                    continue;
                }
                let angle = pose.theta + a.beam_angle(k);
                let (c, s) = (angle.cos(), angle.sin());
                // The wall met: the one whose coordinate the end point reaches (±2 m).
                let (x, y) = (pose.x + f64::from(r) * c, pose.y + f64::from(r) * s);
                let normal = if x.abs() > y.abs() { c.abs() } else { s.abs() };
                across.push((f64::from(q) - f64::from(r)).abs() * normal);
            }
        }
        across.sort_by(f64::total_cmp);
        let mean = across.iter().sum::<f64>() / across.len() as f64;
        let p99 = across[across.len() * 99 / 100];
        assert!(mean < 0.03, "mean {mean}");
        assert!(p99 <= 0.051, "99th percentile {p99}");
    }

    #[test]
    fn the_noise_is_seeded_and_of_the_size_asked() {
        let scans = room();
        let exact = recast_scans(
            &scans,
            &RecastSettings {
                range_noise_m: 0.0,
                ..RecastSettings::default()
            },
        )
        .unwrap();
        let noisy = |seed| {
            recast_scans(
                &scans,
                &RecastSettings {
                    range_noise_m: 0.01,
                    seed,
                    ..RecastSettings::default()
                },
            )
            .unwrap()
        };
        assert_eq!(noisy(7), noisy(7));
        assert_ne!(noisy(7), noisy(8));
        let d: Vec<f64> = exact
            .iter()
            .zip(&noisy(7))
            .flat_map(|(a, b)| a.ranges.iter().zip(&b.ranges))
            .map(|(&a, &b)| f64::from(b) - f64::from(a))
            .filter(|d| *d != 0.0)
            .collect();
        let sd = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
        assert!((0.008..0.012).contains(&sd), "σ {sd}");
    }

    #[test]
    fn bad_settings_and_empty_logs_are_refused_by_name() {
        let scans = room();
        let err = recast_scans(
            &scans,
            &RecastSettings {
                resolution: 0.0,
                ..RecastSettings::default()
            },
        )
        .unwrap_err();
        assert!(err.to_string().contains("`resolution`"), "{err}");
        let far: Vec<LaserScan> = scans
            .iter()
            .map(|s| LaserScan {
                ranges: vec![81.91; s.ranges.len()],
                ..s.clone()
            })
            .collect();
        assert!(matches!(
            recast_scans(&far, &RecastSettings::default()),
            Err(RecastError::Empty { .. })
        ));
        let huge = vec![
            room_scan(Pose2::new(0.0, 0.0, 0.0)),
            LaserScan {
                sensor_pose_in_map: Pose2::new(5000.0, 5000.0, 0.0),
                ..room_scan(Pose2::new(0.0, 0.0, 0.0))
            },
        ];
        assert!(matches!(
            recast_scans(&huge, &RecastSettings::default()),
            Err(RecastError::TooLarge { .. })
        ));
    }
}

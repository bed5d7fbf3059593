//! ROS messages → the station's own types: laser scans for the fallback mapper, occupancy grids for
//! a map layer, paths for the trajectory.
//!
//! # OccupancyGrid → belief shading
//! ROS cells hold an occupancy probability in percent (0 free … 100 occupied) or -1 (unknown). The
//! layer stores them as beliefs on the station's scale: `belief = round((p − 50) · max_belief / 50)`,
//! so 0 % is fully free (−max, bright green), 100 % fully occupied (+max, bright red), and the
//! intensity grows with the robot's certainty. -1, 50 % (even odds: no information) and any value
//! outside -1..=100 (counted as invalid) are belief 0, drawn black like every unknown cell. The raw
//! int8 cells are kept alongside, so saving the robot's map (`--robot-map`) loses nothing but the
//! 50 % / unknown distinction of the trinary nav2 format.

use crate::mapping::geometry::Pose2;
use crate::mapping::grid::{BeliefGrid, CellIndex};
use crate::mapping::occupancy::OccupancyMap;
use crate::mapping::scan;
use crate::mapping::trajectory::Trajectory;

use super::msgs;
use super::tf::{PlanarSensor, Transform3, planar};

/// A ROS scan as the mapper takes it, at a sensor pose in the fixed frame.
///
/// Beams outside `[range_min, range_max)` become NaN ("no reading"): REP 117 drivers report no
/// return as ±inf or as a value past `range_max`, and some as exactly `range_max`. The reliable
/// distance is the mapper's own cut and applies after this. Bounds that are not finite or not
/// positive are ignored (some drivers leave them 0). An upside-down laser ([`PlanarSensor::flipped`])
/// has its beam angles mirrored so the beams land where they really point.
pub fn scan_from_ros(
    msg: &msgs::LaserScan,
    sensor: PlanarSensor,
    odom_pose: Option<Pose2>,
) -> scan::LaserScan {
    let lo = f64::from(msg.range_min);
    let hi = f64::from(msg.range_max);
    let lo = if lo.is_finite() && lo > 0.0 { lo } else { 0.0 };
    let hi = if hi.is_finite() && hi > 0.0 {
        hi
    } else {
        f64::INFINITY
    };
    let ranges = msg
        .ranges
        .iter()
        .map(|&r| {
            let rd = f64::from(r);
            if rd.is_finite() && rd >= lo && rd < hi {
                r
            } else {
                f32::NAN
            }
        })
        .collect();
    let (angle_min, angle_increment) = if sensor.flipped {
        (-f64::from(msg.angle_min), -f64::from(msg.angle_increment))
    } else {
        (f64::from(msg.angle_min), f64::from(msg.angle_increment))
    };
    scan::LaserScan {
        timestamp: msg.header.stamp.as_secs_f64(),
        angle_min,
        angle_increment,
        ranges,
        sensor_pose_in_map: sensor.pose,
        odom_pose,
    }
}

/// Belief of one ROS occupancy value (see module docs); `None` for values outside -1..=100.
pub fn belief_from_occupancy(value: i8, max_belief: i16) -> Option<i16> {
    match value {
        -1 => Some(0),
        0..=100 => {
            let b = (i32::from(value) - 50) * i32::from(max_belief);
            // Round half away from zero, so the mapping is symmetric about 50 %.
            let r = if b >= 0 { (b + 25) / 50 } else { (b - 25) / 50 };
            Some(r as i16)
        }
        _ => None,
    }
}

/// A metre value read from f32 as the decimal the robot most likely meant (0.05, not
/// 0.0500000007): the grid's cell boundaries then fall where the robot's do.
fn f64_from_f32_decimal(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

/// Why a map message was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MapError {
    /// Resolution not usable.
    #[error("map resolution {0} is not a positive number of metres")]
    Resolution(f32),
    /// `data` does not hold width × height cells.
    #[error("map is {width}×{height} but carries {len} cells")]
    Size {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Cells found.
        len: usize,
    },
    /// Origin not finite.
    #[error("map origin is not a finite pose")]
    Origin,
    /// Update before any map.
    #[error("map update before any map arrived")]
    NoMap,
    /// Update window outside the map.
    #[error("update window {width}×{height} at ({x}, {y}) is outside the {map_w}×{map_h} map")]
    Window {
        /// Window x.
        x: i32,
        /// Window y.
        y: i32,
        /// Window width.
        width: u32,
        /// Window height.
        height: u32,
        /// Map width.
        map_w: u32,
        /// Map height.
        map_h: u32,
    },
}

/// The robot's own map, as a station layer: the raw cells and their beliefs.
#[derive(Clone, Debug)]
pub struct RosMapLayer {
    raw: OccupancyMap,
    /// `map_from_grid_origin`: pose of cell (0,0)'s corner in the map's frame.
    origin: Pose2,
    frame_id: String,
    grid: BeliefGrid,
    max_belief: i16,
    invalid_cells: u64,
    maps: u64,
    updates: u64,
}

impl RosMapLayer {
    /// Builds the layer from a full map.
    pub fn from_msg(msg: &msgs::OccupancyGrid, max_belief: i16) -> Result<Self, MapError> {
        let info = &msg.info;
        let resolution = f64_from_f32_decimal(info.resolution);
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(MapError::Resolution(info.resolution));
        }
        let cells = u64::from(info.width) * u64::from(info.height);
        if cells != msg.data.0.len() as u64 {
            return Err(MapError::Size {
                width: info.width,
                height: info.height,
                len: msg.data.0.len(),
            });
        }
        let origin_t = Transform3::from_pose(&info.origin).ok_or(MapError::Origin)?;
        let origin = planar(&origin_t).pose;
        let grid =
            BeliefGrid::new(resolution).map_err(|_| MapError::Resolution(info.resolution))?;
        let mut layer = Self {
            raw: OccupancyMap {
                resolution,
                origin: (origin.x, origin.y),
                width: info.width,
                height: info.height,
                data: msg.data.0.clone(),
            },
            origin,
            frame_id: msg.header.frame_id.clone(),
            grid,
            max_belief,
            invalid_cells: 0,
            maps: 1,
            updates: 0,
        };
        layer.refresh(0, 0, info.width, info.height);
        Ok(layer)
    }

    /// Replaces the map with a new full one (keeps the counters).
    pub fn replace(&mut self, msg: &msgs::OccupancyGrid) -> Result<(), MapError> {
        let mut fresh = Self::from_msg(msg, self.max_belief)?;
        fresh.maps = self.maps + 1;
        fresh.updates = self.updates;
        *self = fresh;
        Ok(())
    }

    /// Applies a partial update (`map_msgs/OccupancyGridUpdate`), validated before anything changes.
    pub fn apply_update(&mut self, u: &msgs::OccupancyGridUpdate) -> Result<(), MapError> {
        let window = || MapError::Window {
            x: u.x,
            y: u.y,
            width: u.width,
            height: u.height,
            map_w: self.raw.width,
            map_h: self.raw.height,
        };
        let (Ok(x), Ok(y)) = (u32::try_from(u.x), u32::try_from(u.y)) else {
            return Err(window());
        };
        if u64::from(x) + u64::from(u.width) > u64::from(self.raw.width)
            || u64::from(y) + u64::from(u.height) > u64::from(self.raw.height)
        {
            return Err(window());
        }
        if u64::from(u.width) * u64::from(u.height) != u.data.0.len() as u64 {
            return Err(MapError::Size {
                width: u.width,
                height: u.height,
                len: u.data.0.len(),
            });
        }
        let w = self.raw.width as usize;
        for row in 0..u.height as usize {
            let src = row * u.width as usize;
            let dst = (y as usize + row) * w + x as usize;
            if let (Some(s), Some(d)) = (
                u.data.0.get(src..src + u.width as usize),
                self.raw.data.get_mut(dst..dst + u.width as usize),
            ) {
                d.copy_from_slice(s);
            }
        }
        self.updates += 1;
        self.refresh(x, y, u.width, u.height);
        Ok(())
    }

    /// Recomputes the beliefs of a window of raw cells, as one change batch.
    fn refresh(&mut self, x0: u32, y0: u32, w: u32, h: u32) {
        let version = self.grid.begin_change();
        let r = self.raw.resolution;
        for y in y0..y0.saturating_add(h).min(self.raw.height) {
            for x in x0..x0.saturating_add(w).min(self.raw.width) {
                let v = self.raw.get(x, y).unwrap_or(-1);
                let b = match belief_from_occupancy(v, self.max_belief) {
                    Some(b) => b,
                    None => {
                        self.invalid_cells += 1;
                        0
                    }
                };
                let (cx, cy) = self
                    .origin
                    .transform_point((f64::from(x) + 0.5) * r, (f64::from(y) + 0.5) * r);
                if let Some(c) = self.grid.cell_from_world(cx, cy) {
                    self.grid.set_in_batch(c, b, version);
                }
            }
        }
    }

    /// The beliefs, in the map message's frame.
    pub fn grid(&self) -> &BeliefGrid {
        &self.grid
    }

    /// The raw ROS cells (origin yaw dropped: see [`RosMapLayer::origin`]).
    pub fn occupancy(&self) -> &OccupancyMap {
        &self.raw
    }

    /// Pose of cell (0,0)'s corner in the map frame.
    pub fn origin(&self) -> Pose2 {
        self.origin
    }

    /// The map's frame (`map`).
    pub fn frame_id(&self) -> &str {
        &self.frame_id
    }

    /// Cells with values outside -1..=100 seen so far.
    pub fn invalid_cells(&self) -> u64 {
        self.invalid_cells
    }

    /// Full maps received.
    pub fn maps_received(&self) -> u64 {
        self.maps
    }

    /// Updates applied.
    pub fn updates_applied(&self) -> u64 {
        self.updates
    }

    /// The grid cell holding raw cell (x, y), for checks.
    pub fn cell_of(&self, x: u32, y: u32) -> Option<CellIndex> {
        let r = self.raw.resolution;
        let (cx, cy) = self
            .origin
            .transform_point((f64::from(x) + 0.5) * r, (f64::from(y) + 0.5) * r);
        self.grid.cell_from_world(cx, cy)
    }
}

/// A `nav_msgs/Path` as a trajectory (poses projected on the plane; bad poses skipped).
pub fn trajectory_from_path(path: &msgs::Path) -> Trajectory {
    let mut t = Trajectory::new();
    for p in &path.poses {
        if let Some(tr) = Transform3::from_pose(&p.pose) {
            t.push(p.header.stamp.as_secs_f64(), planar(&tr).pose);
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_msg(w: u32, h: u32, data: Vec<i8>) -> msgs::OccupancyGrid {
        msgs::OccupancyGrid {
            header: msgs::Header {
                frame_id: "map".into(),
                ..msgs::Header::default()
            },
            info: msgs::MapMetaData {
                resolution: 0.05,
                width: w,
                height: h,
                origin: msgs::Pose {
                    position: msgs::Point {
                        x: -1.0,
                        y: -0.5,
                        z: 0.0,
                    },
                    ..msgs::Pose::default()
                },
                ..msgs::MapMetaData::default()
            },
            data: msgs::Int8Array(data),
        }
    }

    #[test]
    fn occupancy_maps_onto_the_belief_scale() {
        assert_eq!(belief_from_occupancy(-1, 250), Some(0));
        assert_eq!(belief_from_occupancy(0, 250), Some(-250));
        assert_eq!(belief_from_occupancy(100, 250), Some(250));
        assert_eq!(belief_from_occupancy(50, 250), Some(0));
        assert_eq!(belief_from_occupancy(75, 250), Some(125));
        assert_eq!(belief_from_occupancy(25, 250), Some(-125));
        assert_eq!(belief_from_occupancy(51, 100), Some(2));
        assert_eq!(belief_from_occupancy(49, 100), Some(-2));
        assert_eq!(belief_from_occupancy(101, 250), None);
        assert_eq!(belief_from_occupancy(-7, 250), None);
    }

    #[test]
    fn grid_and_updates_land_cell_for_cell() {
        let data: Vec<i8> = (0..12).map(|k| [0, 100, -1, 30][k % 4]).collect();
        let mut layer = RosMapLayer::from_msg(&grid_msg(4, 3, data.clone()), 250).unwrap();
        assert_eq!(layer.grid().resolution(), 0.05);
        assert_eq!(layer.occupancy().data, data);
        let c00 = layer.cell_of(0, 0).unwrap();
        assert_eq!(c00, CellIndex::new(-20, -10));
        assert_eq!(layer.grid().get(c00), -250);
        assert_eq!(layer.grid().get(layer.cell_of(1, 0).unwrap()), 250);
        let u = msgs::OccupancyGridUpdate {
            x: 1,
            y: 1,
            width: 2,
            height: 2,
            data: msgs::Int8Array(vec![100, 100, 0, 120]),
            ..msgs::OccupancyGridUpdate::default()
        };
        layer.apply_update(&u).unwrap();
        assert_eq!(layer.occupancy().get(1, 1), Some(100));
        assert_eq!(layer.occupancy().get(2, 2), Some(120));
        assert_eq!(layer.grid().get(layer.cell_of(2, 1).unwrap()), 250);
        assert_eq!(layer.grid().get(layer.cell_of(2, 2).unwrap()), 0);
        assert_eq!(layer.invalid_cells(), 1);
        let before = layer.occupancy().clone();
        let outside = msgs::OccupancyGridUpdate {
            x: 3,
            y: 0,
            width: 2,
            height: 1,
            data: msgs::Int8Array(vec![0, 0]),
            ..msgs::OccupancyGridUpdate::default()
        };
        assert!(matches!(
            layer.apply_update(&outside),
            Err(MapError::Window { .. })
        ));
        let short = msgs::OccupancyGridUpdate {
            width: 2,
            height: 1,
            data: msgs::Int8Array(vec![0]),
            ..msgs::OccupancyGridUpdate::default()
        };
        assert!(matches!(
            layer.apply_update(&short),
            Err(MapError::Size { .. })
        ));
        assert_eq!(layer.occupancy(), &before);
    }

    #[test]
    fn bad_maps_are_refused() {
        assert!(matches!(
            RosMapLayer::from_msg(&grid_msg(4, 3, vec![0; 11]), 250),
            Err(MapError::Size { .. })
        ));
        let mut m = grid_msg(1, 1, vec![0]);
        m.info.resolution = 0.0;
        assert!(RosMapLayer::from_msg(&m, 250).is_err());
        m.info.resolution = 0.1;
        m.info.origin.position.x = f64::NAN;
        assert_eq!(RosMapLayer::from_msg(&m, 250).err(), Some(MapError::Origin));
    }

    #[test]
    fn scans_honour_the_range_bounds_and_flip() {
        let msg = msgs::LaserScan {
            angle_min: -1.0,
            angle_increment: 0.5,
            range_min: 0.1,
            range_max: 4.0,
            ranges: vec![0.05, 0.1, 2.0, 4.0, 7.0, f32::INFINITY, f32::NAN, -1.0],
            ..msgs::LaserScan::default()
        };
        let s = scan_from_ros(
            &msg,
            PlanarSensor {
                pose: Pose2::new(1.0, 2.0, 0.5),
                flipped: false,
            },
            None,
        );
        let valid: Vec<bool> = s.ranges.iter().map(|r| r.is_finite()).collect();
        assert_eq!(
            valid,
            [false, true, true, false, false, false, false, false]
        );
        assert_eq!(s.sensor_pose_in_map, Pose2::new(1.0, 2.0, 0.5));
        let f = scan_from_ros(
            &msg,
            PlanarSensor {
                pose: Pose2::default(),
                flipped: true,
            },
            None,
        );
        assert_eq!((f.angle_min, f.angle_increment), (1.0, -0.5));
        let unbounded = msgs::LaserScan {
            ranges: vec![50.0],
            ..msgs::LaserScan::default()
        };
        assert!(
            scan_from_ros(
                &unbounded,
                PlanarSensor {
                    pose: Pose2::default(),
                    flipped: false
                },
                None
            )
            .ranges[0]
                .is_finite()
        );
    }
}

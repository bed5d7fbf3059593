//! The ROS occupancy convention (`nav_msgs/OccupancyGrid`, nav2 maps): a belief grid seen as
//! unknown / free / occupied, and back. Used by the nav2 export, the ROS 2 `/map` layer and
//! recordings.

use crate::mapping::grid::{BeliefGrid, CellIndex};

/// A ROS-style occupancy map: `data` row-major from the BOTTOM row (as `nav_msgs/OccupancyGrid`),
/// values -1 unknown, 0 free, 100 occupied.
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyMap {
    /// Metres per cell.
    pub resolution: f64,
    /// Map-frame position of the lower-left corner of cell (0, 0).
    pub origin: (f64, f64),
    /// Cells per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Row-major from the bottom row.
    pub data: Vec<i8>,
}

impl OccupancyMap {
    /// The trinary view of a belief grid over its known bounds.
    pub fn from_grid(grid: &BeliefGrid) -> Option<Self> {
        let (lo, hi) = grid.known_bounds()?;
        let width = (hi.i - lo.i + 1) as u32;
        let height = (hi.j - lo.j + 1) as u32;
        let mut data = Vec::with_capacity(width as usize * height as usize);
        for j in lo.j..=hi.j {
            for i in lo.i..=hi.i {
                let b = grid.get(CellIndex::new(i, j));
                data.push(match b.signum() {
                    1 => 100,
                    -1 => 0,
                    _ => -1,
                });
            }
        }
        let (ox, oy) = grid.cell_min_corner_in_map(lo);
        Some(Self {
            resolution: grid.resolution(),
            origin: (ox, oy),
            width,
            height,
            data,
        })
    }

    /// Value at column `x`, row `y` from the bottom.
    pub fn get(&self, x: u32, y: u32) -> Option<i8> {
        if x >= self.width || y >= self.height {
            return None;
        }
        self.data
            .get(y as usize * self.width as usize + x as usize)
            .copied()
    }

    /// A belief grid with occupied = `max_belief`, free = −`max_belief`, unknown untouched. Cells are
    /// placed by their centres, so an origin that is not a multiple of the resolution still lands each
    /// cell in exactly one grid cell.
    pub fn to_grid(&self, max_belief: i16) -> Option<BeliefGrid> {
        let mut g = BeliefGrid::new(self.resolution).ok()?;
        let v = g.begin_change();
        for y in 0..self.height {
            for x in 0..self.width {
                let val = match self.get(x, y) {
                    Some(100) => max_belief,
                    Some(0) => -max_belief,
                    Some(p) if p > 0 => ((i32::from(p) * i32::from(max_belief)) / 100) as i16,
                    _ => continue,
                };
                let cx = self.origin.0 + (f64::from(x) + 0.5) * self.resolution;
                let cy = self.origin.1 + (f64::from(y) + 0.5) * self.resolution;
                if let Some(c) = g.cell_from_world(cx, cy) {
                    g.set_in_batch(c, val, v);
                }
            }
        }
        Some(g)
    }
}

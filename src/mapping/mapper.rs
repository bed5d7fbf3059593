//! The fallback mapper: the seed's Algorithm 1, exactly.
//!
//! For each beam, in scan order, whose range is shorter than the reliable distance: the cell where
//! the beam ends gains `increment` (capped at `max_belief`), then every other cell the segment
//! sensor→end crosses loses `decrement` (floored at `min_belief`), each cell once per beam. Readings
//! at or beyond the reliable distance, NaN, infinite, negative or zero are discarded and counted.
//!
//! The traversal is exact (Amanatides & Woo 1987): it visits precisely the cells whose interior the
//! segment passes through, in order, as a 4-connected chain from the sensor's cell to the end cell.
//! Its x/y decision is made on `err = fx·|dy| − fy·|dx|` (the sign of `t_max_x − t_max_y` scaled by
//! `|dx|·|dy|`), and the step counts are fixed beforehand, so rounding can never end the walk
//! anywhere but in the end cell.
//!
//! Speed (profiled 18 Dec 2026 with `perf` on `scripts/bench-vs-ref.sh`'s logs): the cell loop
//! of `trace_beam` costs 1.3 ns per cell on the synthetic log and 1.55 ns on MIT CSAIL with 3 m
//! beams, no more than the C++ reference's loop. What is left of the gap (ratio 1.13–1.32) is per
//! beam: about 35–45 ns for the walk's set-up and its tile crossings, and the beam's direction,
//! `sin_cos(θ + beam angle)` (15–30 ns, a fifth of the insertion time on CSAIL). The reference
//! turns a per-scan table of beam directions by the heading instead, which can round differently:
//! it changed no cell on the four logs tried (synthetic, CSAIL at 3 m and 30 m, Intel; 3.45 M
//! beams), but gives `cos` = 0.0 where `sin_cos` gives 6.1e-17 (e.g. heading 3π/4, beam −π/4), so
//! it is not the seed's algorithm. With it the ratios were still 1.12–1.18.
//! Profiled again on both binaries (18 Dec 2026, synthetic log): the loop takes 1.39 ns per cell
//! here and 1.41 ns in the reference; outside it, 55 ns per beam here (`sincos` 15, the walk's
//! set-up and tile crossings 34, the scan loop 6) against 32 ns there. `sin_cos` is already one
//! `sincos` call (LLVM pairs the two), and glibc's result can only be had by calling it: a
//! faster formula, however accurate, rounds differently somewhere.
//!
//! The cell loop is bound by branch mispredictions, not by the f64 add chain. In C, on the
//! synthetic log: two beams walked in one loop took 0.53–0.57 s against 0.39–0.52 s for one at a
//! time (one run). In a second run, the loop without the branch (select instead) took 0.76–0.80 s
//! one beam at a time and 0.53–0.59 s two at a time, against 0.52–0.54 s for the branch. Even
//! many lanes of the branch-free walk would need an order of the beams that provably changes no
//! cell: the seed updates each beam's cells before the next beam's, and a hit and a miss on one
//! cell do not commute near the bounds (±250). Larger tiles (128 cells) were slower (0.52–0.73 s
//! against 0.44–0.68 s); fewer tile crossings are not the missing time. Compiling for the CPU
//! (`-C target-cpu=native`, as the reference is built) did not help either: 1.19 / 1.33 / 1.35
//! against 1.14 / 1.23 / 1.34 for the baseline build in the same run.

use serde::{Deserialize, Serialize};

use crate::mapping::geometry::Pose2;
use crate::mapping::grid::{
    BeliefGrid, CellIndex, GridError, MAX_CELL_INDEX, TILE_CELLS, TILE_SIZE, TileWindow,
};
use crate::mapping::scan::LaserScan;

/// The mapper's numbers. Defaults are the seed's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MapperConfig {
    /// Largest belief (fully occupied). Default 250.
    pub max_belief: i16,
    /// Smallest belief (fully free). Default -250.
    pub min_belief: i16,
    /// Added to the cell where a beam ends. Default 10.
    pub increment: i16,
    /// Subtracted from every other cell a beam crosses. Default 10.
    pub decrement: i16,
    /// Readings at or beyond this range (metres) are discarded. Default 3.0.
    pub reliable_distance: f64,
    /// Cell size in metres. Default 0.25.
    pub resolution: f64,
}

impl Default for MapperConfig {
    fn default() -> Self {
        Self {
            max_belief: 250,
            min_belief: -250,
            increment: 10,
            decrement: 10,
            reliable_distance: 3.0,
            resolution: 0.25,
        }
    }
}

/// A mapper configuration that makes no sense.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// Bounds must straddle 0.
    #[error("belief bounds must satisfy min < 0 < max, got min {min}, max {max}")]
    Bounds {
        /// min_belief.
        min: i16,
        /// max_belief.
        max: i16,
    },
    /// Steps must be positive.
    #[error("increment and decrement must be positive, got {increment} and {decrement}")]
    Steps {
        /// increment.
        increment: i16,
        /// decrement.
        decrement: i16,
    },
    /// Reliable distance not usable.
    #[error("reliable distance must be a finite positive number of metres, got {0}")]
    Reliable(f64),
    /// Grid resolution not usable.
    #[error(transparent)]
    Grid(#[from] GridError),
    /// A beam would span an absurd number of cells.
    #[error(
        "reliable distance {reliable} m at {resolution} m cells is over a million cells per beam"
    )]
    BeamTooLong {
        /// reliable_distance.
        reliable: f64,
        /// resolution.
        resolution: f64,
    },
}

impl MapperConfig {
    /// Checks the numbers.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.min_belief < 0 && self.max_belief > 0) {
            return Err(ConfigError::Bounds {
                min: self.min_belief,
                max: self.max_belief,
            });
        }
        if self.increment <= 0 || self.decrement <= 0 {
            return Err(ConfigError::Steps {
                increment: self.increment,
                decrement: self.decrement,
            });
        }
        if !(self.reliable_distance.is_finite() && self.reliable_distance > 0.0) {
            return Err(ConfigError::Reliable(self.reliable_distance));
        }
        BeliefGrid::new(self.resolution)?;
        if self.reliable_distance / self.resolution > 1e6 {
            return Err(ConfigError::BeamTooLong {
                reliable: self.reliable_distance,
                resolution: self.resolution,
            });
        }
        Ok(())
    }
}

/// What one scan insertion did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct InsertStats {
    /// Beams that updated the grid.
    pub beams_used: u64,
    /// Beams discarded (≥ reliable distance, NaN, ≤ 0).
    pub beams_discarded: u64,
    /// Cell updates made (end cells + crossed cells).
    pub cells_updated: u64,
    /// Scans rejected whole because their pose was not finite or out of range.
    pub scans_rejected: u64,
}

impl InsertStats {
    /// Adds another insertion's counts.
    pub fn accumulate(&mut self, o: &InsertStats) {
        self.beams_used += o.beams_used;
        self.beams_discarded += o.beams_discarded;
        self.cells_updated += o.cells_updated;
        self.scans_rejected += o.scans_rejected;
    }
}

/// The fallback mapper: a config and the grid it writes.
#[derive(Clone, Debug)]
pub struct Mapper {
    config: MapperConfig,
    grid: BeliefGrid,
    stats: InsertStats,
    scans: u64,
    scratch: InsertScratch,
}

impl Mapper {
    /// A mapper with an empty grid.
    pub fn new(config: MapperConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self {
            grid: BeliefGrid::new(config.resolution)?,
            config,
            stats: InsertStats::default(),
            scans: 0,
            scratch: InsertScratch::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MapperConfig {
        &self.config
    }

    /// The grid built so far.
    pub fn grid(&self) -> &BeliefGrid {
        &self.grid
    }

    /// See [`BeliefGrid::raise_version`].
    pub fn raise_version(&mut self, version: u64) {
        self.grid.raise_version(version);
    }

    /// Takes the grid out, leaving an empty one.
    pub fn into_grid(self) -> BeliefGrid {
        self.grid
    }

    /// Cumulative counts over every insertion.
    pub fn stats(&self) -> &InsertStats {
        &self.stats
    }

    /// Scans inserted (including rejected ones).
    pub fn scans(&self) -> u64 {
        self.scans
    }

    /// Inserts a scan at the sensor pose it carries.
    pub fn insert_scan(&mut self, scan: &LaserScan) -> InsertStats {
        self.insert_scan_at(&scan.sensor_pose_in_map, scan)
    }

    /// Inserts a scan at a given sensor pose (e.g. one corrected by scan matching).
    pub fn insert_scan_at(&mut self, sensor_pose_in_map: &Pose2, scan: &LaserScan) -> InsertStats {
        self.scans += 1;
        let s = insert_scan_with(
            &mut self.grid,
            &self.config,
            sensor_pose_in_map,
            scan,
            &mut self.scratch,
        );
        self.stats.accumulate(&s);
        s
    }
}

/// Inserts one scan into `grid` with Algorithm 1 as one change batch. `config` must be valid.
///
/// [`Mapper`] keeps [`InsertScratch`] between scans (beam directions are reused while the heading
/// stays the same); this function starts from empty scratch. Both give the same cells.
pub fn insert_scan(
    grid: &mut BeliefGrid,
    config: &MapperConfig,
    sensor_pose_in_map: &Pose2,
    scan: &LaserScan,
) -> InsertStats {
    insert_scan_with(
        grid,
        config,
        sensor_pose_in_map,
        scan,
        &mut InsertScratch::default(),
    )
}

/// What a mapper keeps between scans to insert faster; it never changes a result.
#[derive(Clone, Debug, Default)]
pub struct InsertScratch {
    /// `(theta, angle_min, angle_increment)` bits the directions were computed for.
    directions_key: Option<(u64, u64, u64)>,
    /// `(sin, cos)` of each beam's map-frame angle, filled on first use.
    directions: Vec<Option<(f64, f64)>>,
    /// The tile window's table.
    slots: Vec<u32>,
}

impl InsertScratch {
    /// Forgets the directions unless they were computed for this heading and beam geometry.
    fn directions_for(&mut self, theta: f64, scan: &LaserScan) {
        let key = (
            theta.to_bits(),
            scan.angle_min.to_bits(),
            scan.angle_increment.to_bits(),
        );
        if self.directions_key != Some(key) || self.directions.len() != scan.ranges.len() {
            self.directions.clear();
            self.directions.resize(scan.ranges.len(), None);
            self.directions_key = Some(key);
        }
    }
}

/// [`insert_scan`] with scratch kept by the caller.
pub fn insert_scan_with(
    grid: &mut BeliefGrid,
    config: &MapperConfig,
    sensor_pose_in_map: &Pose2,
    scan: &LaserScan,
    scratch: &mut InsertScratch,
) -> InsertStats {
    let mut stats = InsertStats::default();
    let inv_r = 1.0 / grid.resolution();
    let x0 = sensor_pose_in_map.x * inv_r;
    let y0 = sensor_pose_in_map.y * inv_r;
    // Keep every cell a beam can reach inside the addressable range, so no index arithmetic overflows.
    let reach = config.reliable_distance * inv_r + 2.0;
    let lim = f64::from(MAX_CELL_INDEX) - reach;
    if !(sensor_pose_in_map.is_finite()
        && x0.abs() < lim
        && y0.abs() < lim
        && scan.angle_min.is_finite()
        && scan.angle_increment.is_finite())
    {
        stats.scans_rejected = 1;
        stats.beams_discarded = scan.ranges.len() as u64;
        return stats;
    }
    let version = grid.begin_change();
    let start = BeamStart::new(x0, y0);
    let theta = sensor_pose_in_map.theta;
    scratch.directions_for(theta, scan);
    let steps = Steps::of(config);
    let InsertScratch {
        directions, slots, ..
    } = scratch;
    // reach < 2^28 (validated config, checked pose), so the radius fits an i32.
    let mut window = grid.window(version, start.cell, reach.ceil() as i32, slots);
    for (k, (&range, direction)) in scan.ranges.iter().zip(directions.iter_mut()).enumerate() {
        let range = f64::from(range);
        // NaN fails every comparison, so it is discarded here too.
        if !(range > 0.0 && range < config.reliable_distance) {
            stats.beams_discarded += 1;
            continue;
        }
        let (s, c) = *direction.get_or_insert_with(|| (theta + scan.beam_angle(k)).sin_cos());
        let x1 = x0 + range * c * inv_r;
        let y1 = y0 + range * s * inv_r;
        stats.cells_updated += trace_beam(&mut window, &steps, &start, x1, y1);
        stats.beams_used += 1;
    }
    stats
}

/// The plain version of [`insert_scan`]: beam by beam, cell by cell through
/// [`for_each_crossed_cell`] and [`BeliefGrid::set_in_batch`]. It is the executable specification
/// of Algorithm 1: the tests require the fast path to produce the same cells, tile order, tile
/// stamps and counts as this, and the benchmark reports how much faster the fast path is.
pub fn reference_insert_scan(
    grid: &mut BeliefGrid,
    config: &MapperConfig,
    sensor_pose_in_map: &Pose2,
    scan: &LaserScan,
) -> InsertStats {
    let mut stats = InsertStats::default();
    let inv_r = 1.0 / grid.resolution();
    let x0 = sensor_pose_in_map.x * inv_r;
    let y0 = sensor_pose_in_map.y * inv_r;
    let reach = config.reliable_distance * inv_r + 2.0;
    let lim = f64::from(MAX_CELL_INDEX) - reach;
    if !(sensor_pose_in_map.is_finite()
        && x0.abs() < lim
        && y0.abs() < lim
        && scan.angle_min.is_finite()
        && scan.angle_increment.is_finite())
    {
        stats.scans_rejected = 1;
        stats.beams_discarded = scan.ranges.len() as u64;
        return stats;
    }
    let version = grid.begin_change();
    for (k, &range) in scan.ranges.iter().enumerate() {
        let range = f64::from(range);
        if !(range > 0.0 && range < config.reliable_distance) {
            stats.beams_discarded += 1;
            continue;
        }
        let (s, c) = (sensor_pose_in_map.theta + scan.beam_angle(k)).sin_cos();
        let x1 = x0 + range * c * inv_r;
        let y1 = y0 + range * s * inv_r;
        let end = CellIndex::new(x1.floor() as i32, y1.floor() as i32);
        let hit = grid
            .get(end)
            .saturating_add(config.increment)
            .min(config.max_belief);
        grid.set_in_batch(end, hit, version);
        stats.cells_updated += 1;
        for_each_crossed_cell(x0, y0, x1, y1, |cell| {
            let miss = grid
                .get(cell)
                .saturating_sub(config.decrement)
                .max(config.min_belief);
            grid.set_in_batch(cell, miss, version);
            stats.cells_updated += 1;
        });
        stats.beams_used += 1;
    }
    stats
}

/// Calls `f(cell)` for every cell the segment (x0,y0)→(x1,y1) (in cell units) crosses, from the start
/// cell up to but excluding the end cell, and returns the end cell. This is the traversal the mapper
/// uses; it is public so tools and tests can see exactly which cells a beam touches.
pub fn for_each_crossed_cell(
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
    mut f: impl FnMut(CellIndex),
) -> CellIndex {
    let w = Walk::new(x0, y0, x1, y1);
    let end = w.end;
    let mut w = w;
    for _ in 0..w.remaining {
        f(w.cell);
        w.step();
    }
    end
}

/// Exact grid walk state (see module docs).
struct Walk {
    cell: CellIndex,
    end: CellIndex,
    step_i: i32,
    step_j: i32,
    adx: f64,
    ady: f64,
    err: f64,
    left_i: u32,
    left_j: u32,
    remaining: u32,
}

impl Walk {
    #[inline(always)]
    fn new(x0: f64, y0: f64, x1: f64, y1: f64) -> Self {
        let i0 = x0.floor();
        let j0 = y0.floor();
        let i1 = x1.floor();
        let j1 = y1.floor();
        let dx = x1 - x0;
        let dy = y1 - y0;
        let (step_i, fx) = if dx > 0.0 {
            (1, i0 + 1.0 - x0)
        } else {
            (-1, x0 - i0)
        };
        let (step_j, fy) = if dy > 0.0 {
            (1, j0 + 1.0 - y0)
        } else {
            (-1, y0 - j0)
        };
        let adx = dx.abs();
        let ady = dy.abs();
        let left_i = (i1 - i0).abs() as u32;
        let left_j = (j1 - j0).abs() as u32;
        Self {
            cell: CellIndex::new(i0 as i32, j0 as i32),
            end: CellIndex::new(i1 as i32, j1 as i32),
            step_i,
            step_j,
            adx,
            ady,
            err: fx * ady - fy * adx,
            left_i,
            left_j,
            remaining: left_i + left_j,
        }
    }

    /// Moves to the next cell: along x when the next x boundary comes first (`err < 0`), unless the
    /// x steps are used up; never more steps in an axis than the end cell allows.
    #[inline(always)]
    fn step(&mut self) {
        if self.decide() {
            self.cell.i += self.step_i;
        } else {
            self.cell.j += self.step_j;
        }
    }

    /// The decision of [`Walk::step`] without moving `cell`: true for a step along x.
    #[inline(always)]
    fn decide(&mut self) -> bool {
        let go_i = self.left_j == 0 || (self.err < 0.0 && self.left_i > 0);
        if go_i {
            self.err += self.ady;
            self.left_i -= 1;
        } else {
            self.err -= self.adx;
            self.left_j -= 1;
        }
        go_i
    }
}

/// `floor(x)` for |x| < 2^51, bit for bit (an integer-valued f64, NaN for NaN). Adding and
/// removing 1.5·2^52 rounds to an integer; one compare corrects to the floor. Baseline x86-64 has
/// no rounding instruction, so `f64::floor` is a libm call, and a saturating `as` cast is longer.
#[inline(always)]
fn floor_small(x: f64) -> f64 {
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let r = (x + ROUND) - ROUND;
    if r > x { r - 1.0 } else { r }
}

/// The sensor end of every beam of a scan, computed once.
struct BeamStart {
    x0: f64,
    y0: f64,
    i0: f64,
    j0: f64,
    cell: CellIndex,
}

impl BeamStart {
    fn new(x0: f64, y0: f64) -> Self {
        let (i0, j0) = (floor_small(x0), floor_small(y0));
        Self {
            x0,
            y0,
            i0,
            j0,
            cell: CellIndex::new(i0 as i32, j0 as i32),
        }
    }
}

/// The belief steps, widened once for the inner loop.
struct Steps {
    max: i32,
    min: i32,
    inc: i32,
    dec: i32,
}

impl Steps {
    fn of(config: &MapperConfig) -> Self {
        Self {
            max: i32::from(config.max_belief),
            min: i32::from(config.min_belief),
            inc: i32::from(config.increment),
            dec: i32::from(config.decrement),
        }
    }
}

/// Applies one beam from the scan's sensor cell to `(x1, y1)` (cell units); returns the number of
/// cell updates.
///
/// The walk is the one of [`Walk`], decision for decision: `err` is the same f64 sequence and a
/// step goes along x exactly when `err < 0` while both axes have steps left. It runs inside one
/// tile at a time: each axis gets a cap, the steps left before the walk leaves the tile or the axis
/// runs out, and the loop only breaks when a cap is used up. Once an axis has no steps left the
/// rest of the beam is a straight line along the other one (the guard in [`Walk::step`]); setting
/// `err` to ±∞ makes the same loop take that branch every time, so the tail needs no loop of its own.
#[inline(never)]
fn trace_beam(
    window: &mut TileWindow<'_>,
    steps: &Steps,
    start: &BeamStart,
    x1: f64,
    y1: f64,
) -> u64 {
    let BeamStart { x0, y0, i0, j0, .. } = *start;
    let i1 = floor_small(x1);
    let j1 = floor_small(y1);
    let dx = x1 - x0;
    let dy = y1 - y0;
    let (di, fx) = if dx > 0.0 {
        (1, i0 + 1.0 - x0)
    } else {
        (-1, x0 - i0)
    };
    let (dj, fy) = if dy > 0.0 {
        (1, j0 + 1.0 - y0)
    } else {
        (-1, y0 - j0)
    };
    let adx = dx.abs();
    let ady = dy.abs();
    // As in Walk::new (a NaN end point gives 0 steps).
    let mut left_i = (i1 - i0).abs() as u32;
    let mut left_j = (j1 - j0).abs() as u32;
    let mut err = fx * ady - fy * adx;

    // The end cell first, as the seed does.
    let (end_tile, end_off) = CellIndex::new(i1 as i32, j1 as i32).tile_and_offset();
    if let Some(cells) = window.cells_mut(end_tile) {
        let c = &mut cells[end_off & (TILE_CELLS - 1)];
        *c = (i32::from(*c) + steps.inc).min(steps.max) as i16;
    }
    let n = left_i + left_j;
    if n == 0 {
        return 1;
    }
    let (min, dec) = (steps.min, steps.dec);
    let (mut ci, mut cj) = (start.cell.i, start.cell.j);
    let dj_off = dj * TILE_SIZE;
    let edge_i = if di > 0 { TILE_SIZE - 1 } else { 0 };
    let edge_j = if dj > 0 { TILE_SIZE - 1 } else { 0 };
    loop {
        if left_i == 0 {
            err = f64::INFINITY;
        } else if left_j == 0 {
            err = f64::NEG_INFINITY;
        }
        let (tile, off) = CellIndex::new(ci, cj).tile_and_offset();
        let Some(cells) = window.cells_mut(tile) else {
            return u64::from(n - left_i - left_j) + 1;
        };
        let room_i = (edge_i - (ci & (TILE_SIZE - 1))).unsigned_abs() + 1;
        let room_j = (edge_j - (cj & (TILE_SIZE - 1))).unsigned_abs() + 1;
        // An exhausted axis is never stepped, so its cap (1) is never used up.
        let cap_i = if left_i == 0 { 1 } else { left_i.min(room_i) };
        let cap_j = if left_j == 0 { 1 } else { left_j.min(room_j) };
        let (mut a, mut b) = (cap_i, cap_j);
        let mut off = off as i32;
        loop {
            debug_assert!((0..TILE_CELLS as i32).contains(&off));
            // SAFETY: `off` starts inside the tile, and the caps end the loop before a step
            // could take it over the tile's edge in either axis (`room_i`, `room_j`), so it
            // stays in 0..TILE_CELLS. (The masked index cost ~2 % of the whole insertion.)
            let c = unsafe { cells.get_unchecked_mut(off as usize) };
            *c = (i32::from(*c) - dec).max(min) as i16;
            if err < 0.0 {
                err += ady;
                off += di;
                a -= 1;
                if a == 0 {
                    break;
                }
            } else {
                err -= adx;
                off += dj_off;
                b -= 1;
                if b == 0 {
                    break;
                }
            }
        }
        let (steps_i, steps_j) = (cap_i - a, cap_j - b);
        left_i -= steps_i;
        left_j -= steps_j;
        ci += di * steps_i as i32;
        cj += dj * steps_j as i32;
        if left_i == 0 && left_j == 0 {
            return u64::from(n) + 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::HashSet;

    fn scan_one(range: f32, angle: f64) -> LaserScan {
        LaserScan {
            timestamp: 0.0,
            angle_min: angle,
            angle_increment: 0.0,
            ranges: vec![range],
            sensor_pose_in_map: Pose2::default(),
            odom_pose: None,
        }
    }

    /// A beam along +x from the centre of cell (0,0): 1.1 m ends in cell (4,0) at 0.25 m.
    fn door_scan(range: f32) -> LaserScan {
        let mut s = scan_one(range, 0.0);
        s.sensor_pose_in_map = Pose2::new(0.125, 0.125, 0.0);
        s
    }

    #[test]
    fn defaults_are_the_seeds() {
        let c = MapperConfig::default();
        assert_eq!(
            (c.max_belief, c.min_belief, c.increment, c.decrement),
            (250, -250, 10, 10)
        );
        assert_eq!((c.reliable_distance, c.resolution), (3.0, 0.25));
        assert!(c.validate().is_ok());
    }

    #[test]
    fn hit_cell_saturates_at_max() {
        let mut m = Mapper::new(MapperConfig::default()).unwrap();
        let end = CellIndex::new(4, 0);
        for k in 0..30 {
            m.insert_scan(&door_scan(1.1));
            assert_eq!(m.grid().get(end), ((k + 1) * 10).min(250) as i16);
        }
        assert_eq!(m.grid().get(end), 250);
        // Crossed cells floor at MIN.
        assert_eq!(m.grid().get(CellIndex::new(0, 0)), -250);
        assert_eq!(m.grid().get(CellIndex::new(3, 0)), -250);
        assert_eq!(m.grid().get(CellIndex::new(5, 0)), 0);
    }

    #[test]
    fn closed_door_takes_exactly_fifty_readings_and_back() {
        let mut m = Mapper::new(MapperConfig::default()).unwrap();
        let door = CellIndex::new(4, 0);
        // Door open: the beam passes through the doorway cell and ends behind it.
        for _ in 0..40 {
            m.insert_scan(&door_scan(2.1));
        }
        assert_eq!(m.grid().get(door), -250, "open doorway fully free");
        // Door closes: the beam now ends in the doorway cell.
        for k in 1..=50 {
            m.insert_scan(&door_scan(1.1));
            let v = m.grid().get(door);
            if k < 50 {
                assert!(
                    v < 250,
                    "after {k} readings the door is not yet fully occupied ({v})"
                );
            }
        }
        assert_eq!(m.grid().get(door), 250, "fully occupied after exactly 50");
        for _ in 0..50 {
            m.insert_scan(&door_scan(2.1));
        }
        assert_eq!(m.grid().get(door), -250, "and back after 50 more");
    }

    #[test]
    fn unreliable_and_invalid_readings_change_nothing() {
        let mut m = Mapper::new(MapperConfig::default()).unwrap();
        let mut s = door_scan(3.0);
        s.ranges = vec![3.0, 3.5, 81.83, f32::NAN, -1.0, 0.0, f32::INFINITY];
        let st = m.insert_scan(&s);
        assert_eq!(st.beams_used, 0);
        assert_eq!(st.beams_discarded, 7);
        assert_eq!(m.grid().census().free + m.grid().census().occupied, 0);
        // Just under the reliable distance is used.
        let mut s2 = door_scan(2.99);
        s2.ranges = vec![2.99];
        assert_eq!(m.insert_scan(&s2).beams_used, 1);
    }

    #[test]
    fn non_finite_pose_is_rejected_whole() {
        let mut m = Mapper::new(MapperConfig::default()).unwrap();
        let mut s = door_scan(1.0);
        s.sensor_pose_in_map.x = f64::NAN;
        let st = m.insert_scan(&s);
        assert_eq!(st.scans_rejected, 1);
        assert_eq!(m.grid().tile_count(), 0);
        s.sensor_pose_in_map.x = 1e300;
        assert_eq!(m.insert_scan(&s).scans_rejected, 1);
    }

    #[test]
    fn bad_configs_are_refused() {
        let base = MapperConfig::default();
        for bad in [
            MapperConfig {
                min_belief: 5,
                ..base
            },
            MapperConfig {
                increment: 0,
                ..base
            },
            MapperConfig {
                reliable_distance: f64::NAN,
                ..base
            },
            MapperConfig {
                resolution: 0.0,
                ..base
            },
            MapperConfig {
                resolution: 1e-9,
                ..base
            },
        ] {
            assert!(Mapper::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn configurable_numbers_are_used() {
        let cfg = MapperConfig {
            max_belief: 100,
            min_belief: -30,
            increment: 40,
            decrement: 7,
            reliable_distance: 1.5,
            resolution: 0.1,
        };
        let mut m = Mapper::new(cfg).unwrap();
        let mut s = scan_one(1.0, 0.0);
        s.sensor_pose_in_map = Pose2::new(0.05, 0.05, 0.0);
        for _ in 0..3 {
            m.insert_scan(&s);
        }
        assert_eq!(m.grid().get(CellIndex::new(10, 0)), 100);
        assert_eq!(m.grid().get(CellIndex::new(2, 0)), -21);
        s.ranges = vec![1.6];
        assert_eq!(m.insert_scan(&s).beams_used, 0);
    }

    /// Length of the part of segment p0→p1 inside cell (i, j) grown by `grow` on each side
    /// (Liang–Barsky clip), `None` when they do not meet.
    fn clip(x0: f64, y0: f64, x1: f64, y1: f64, i: i32, j: i32, grow: f64) -> Option<f64> {
        let (dx, dy) = (x1 - x0, y1 - y0);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for (p, q) in [
            (-dx, x0 - f64::from(i) + grow),
            (dx, f64::from(i) + 1.0 + grow - x0),
            (-dy, y0 - f64::from(j) + grow),
            (dy, f64::from(j) + 1.0 + grow - y0),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    return None;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
        (t1 >= t0).then(|| (t1 - t0) * (dx * dx + dy * dy).sqrt())
    }

    proptest! {
        #[test]
        fn traversal_matches_brute_force(
            x0 in -20.0f64..20.0, y0 in -20.0f64..20.0,
            x1 in -20.0f64..20.0, y1 in -20.0f64..20.0,
        ) {
            let mut visited = Vec::new();
            let end = for_each_crossed_cell(x0, y0, x1, y1, |c| visited.push(c));
            prop_assert_eq!(end, CellIndex::new(x1.floor() as i32, y1.floor() as i32));
            visited.push(end);
            // Each cell once, 4-connected chain.
            let set: HashSet<_> = visited.iter().copied().collect();
            prop_assert_eq!(set.len(), visited.len());
            for w in visited.windows(2) {
                prop_assert_eq!((w[0].i - w[1].i).abs() + (w[0].j - w[1].j).abs(), 1);
            }
            // Every visited cell touches the segment (closed cell, tolerance for vertex passes);
            // every cell whose interior the segment really crosses is visited.
            let eps = 1e-9;
            for c in &visited {
                prop_assert!(clip(x0, y0, x1, y1, c.i, c.j, eps).is_some(),
                    "visited {:?} which the segment does not touch", c);
            }
            let (lo_i, hi_i) = (x0.min(x1).floor() as i32, x0.max(x1).floor() as i32);
            let (lo_j, hi_j) = (y0.min(y1).floor() as i32, y0.max(y1).floor() as i32);
            for i in lo_i..=hi_i {
                for j in lo_j..=hi_j {
                    if clip(x0, y0, x1, y1, i, j, 0.0).is_some_and(|len| len > eps) {
                        prop_assert!(set.contains(&CellIndex::new(i, j)), "missed ({}, {})", i, j);
                    }
                }
            }
        }

        #[test]
        fn no_cell_updated_twice_per_beam(
            x in -5.0f64..5.0, y in -5.0f64..5.0, th in -4.0f64..4.0,
            ranges in proptest::collection::vec(0.01f32..2.99, 1..40),
        ) {
            // With increment 1 and decrement 1 from an empty grid, a single beam leaves every crossed
            // cell at exactly -1 and the end cell at exactly +1: a cell updated twice would show ±2.
            let cfg = MapperConfig { increment: 1, decrement: 1, ..MapperConfig::default() };
            for (k, &r) in ranges.iter().enumerate() {
                let mut g = BeliefGrid::new(cfg.resolution).unwrap();
                let scan = LaserScan { timestamp: 0.0, angle_min: th + k as f64 * 0.1, angle_increment: 0.0,
                    ranges: vec![r], sensor_pose_in_map: Pose2::new(x, y, 0.0), odom_pose: None };
                let st = insert_scan(&mut g, &cfg, &scan.sensor_pose_in_map, &scan);
                let c = g.census();
                prop_assert_eq!(c.occupied, 1);
                prop_assert_eq!(c.free + c.occupied, st.cells_updated);
                for t in g.tiles() {
                    for &v in t.cells().iter() {
                        prop_assert!((-1..=1).contains(&v));
                    }
                }
            }
        }
    }

    /// Tile order with stamps: the fast path must allocate and stamp exactly like the reference.
    fn tile_stamps(g: &BeliefGrid) -> Vec<(crate::mapping::grid::TileIndex, u64)> {
        g.tiles().map(|t| (t.index(), t.version())).collect()
    }

    /// Inserts `scans` with the fast path (one Mapper, scratch kept between scans, as in a run) and
    /// with the reference, and requires the same grid, tile order, stamps and counts.
    fn assert_same_as_reference(config: MapperConfig, scans: &[LaserScan]) {
        let mut fast = Mapper::new(config).unwrap();
        let mut plain = BeliefGrid::new(config.resolution).unwrap();
        for scan in scans {
            let a = fast.insert_scan(scan);
            let b = reference_insert_scan(&mut plain, &config, &scan.sensor_pose_in_map, scan);
            assert_eq!(a, b, "counts for scan at {:?}", scan.sensor_pose_in_map);
        }
        assert_eq!(fast.grid().first_difference(&plain), None);
        assert_eq!(tile_stamps(fast.grid()), tile_stamps(&plain));
        assert_eq!(fast.grid().version(), plain.version());
    }

    /// A coordinate that often sits exactly on a cell line, a cell centre or a tile edge.
    fn coordinate(res: f64) -> impl Strategy<Value = f64> {
        (
            -3000i32..3000,
            prop_oneof![Just(0.0), Just(0.5), Just(0.999_999), 0.0f64..1.0],
            prop_oneof![Just(1i32), Just(64)],
        )
            .prop_map(move |(n, f, m)| (f64::from(n * m) + f) * res)
    }

    fn angle() -> impl Strategy<Value = f64> {
        prop_oneof![
            (-8i32..8).prop_map(|k| f64::from(k) * std::f64::consts::FRAC_PI_4),
            -4.0f64..4.0,
        ]
    }

    fn range(res: f64, reliable: f64) -> impl Strategy<Value = f32> {
        prop_oneof![
            4 => (0.0f64..reliable * 1.1).prop_map(|r| r as f32),
            2 => (1u32..200).prop_map(move |k| (f64::from(k) * res) as f32),
            1 => Just(reliable as f32),
            1 => prop_oneof![Just(0.0f32), Just(-1.0), Just(f32::NAN), Just(f32::INFINITY)],
        ]
    }

    fn tricky_case() -> impl Strategy<Value = (MapperConfig, Vec<LaserScan>)> {
        (
            prop_oneof![Just(0.05), Just(0.1), Just(0.25), Just(1.0 / 3.0)],
            prop_oneof![Just(1.0), Just(3.0), Just(30.0)],
            prop_oneof![Just((10i16, 10i16)), Just((1, 1)), Just((37, 5))],
            prop_oneof![Just((250i16, -250i16)), Just((100, -30))],
        )
            .prop_flat_map(|(res, reliable, (increment, decrement), (max, min))| {
                let config = MapperConfig {
                    max_belief: max,
                    min_belief: min,
                    increment,
                    decrement,
                    reliable_distance: reliable,
                    resolution: res,
                };
                let scan = (
                    coordinate(res),
                    coordinate(res),
                    angle(),
                    angle(),
                    prop_oneof![
                        Just(0.0),
                        Just(std::f64::consts::FRAC_PI_4),
                        Just(std::f64::consts::PI / 180.0),
                        -0.1f64..0.1
                    ],
                    proptest::collection::vec(range(res, reliable), 1..40),
                )
                    .prop_map(
                        |(x, y, theta, angle_min, angle_increment, ranges)| LaserScan {
                            timestamp: 0.0,
                            angle_min,
                            angle_increment,
                            ranges,
                            sensor_pose_in_map: Pose2::new(x, y, theta),
                            odom_pose: None,
                        },
                    );
                (Just(config), proptest::collection::vec(scan, 1..5))
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]

        #[test]
        fn fast_path_equals_the_reference((config, scans) in tricky_case()) {
            assert_same_as_reference(config, &scans);
        }

        #[test]
        fn floor_small_is_floor(x in prop_oneof![
            -1e15f64..1e15,
            (-1_000_000i64..1_000_000).prop_map(|k| k as f64),
            (-1_000_000i64..1_000_000).prop_map(|k| k as f64 - 1e-9),
            (-1_000_000i64..1_000_000).prop_map(|k| k as f64 + 0.5),
        ]) {
            prop_assert_eq!(floor_small(x), x.floor());
        }
    }

    #[test]
    fn floor_small_edge_values() {
        for x in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0 - f64::EPSILON,
            -f64::MIN_POSITIVE,
            2f64.powi(50) + 0.5,
        ] {
            assert_eq!(floor_small(x), x.floor(), "{x}");
        }
        assert!(floor_small(f64::NAN).is_nan());
    }

    #[test]
    fn heading_cache_follows_the_heading() {
        // Same heading twice (cached directions), then another heading and another beam geometry.
        let config = MapperConfig {
            resolution: 0.05,
            reliable_distance: 30.0,
            ..MapperConfig::default()
        };
        let scan = |x: f64, theta: f64, angle_min: f64, n: usize| LaserScan {
            timestamp: 0.0,
            angle_min,
            angle_increment: 0.004,
            ranges: (0..n).map(|k| 5.0 + (k % 7) as f32).collect(),
            sensor_pose_in_map: Pose2::new(x, 1.0, theta),
            odom_pose: None,
        };
        assert_same_as_reference(
            config,
            &[
                scan(0.3, 0.5, -1.0, 300),
                scan(0.8, 0.5, -1.0, 300),
                scan(0.8, 0.5, -1.0, 200),
                scan(0.8, 0.51, -1.0, 200),
                scan(0.8, 0.51, -0.9, 200),
            ],
        );
    }

    #[test]
    fn long_beams_far_from_the_origin_equal_the_reference() {
        // 30 m beams at 5 cm over many tiles, far out in negative coordinates, in every direction.
        let config = MapperConfig {
            resolution: 0.05,
            reliable_distance: 30.0,
            ..MapperConfig::default()
        };
        let scans: Vec<LaserScan> = (0..6)
            .map(|k| LaserScan {
                timestamp: f64::from(k),
                angle_min: -std::f64::consts::PI,
                angle_increment: std::f64::consts::TAU / 1440.0,
                ranges: (0..1440)
                    .map(|b| 0.5 + ((b * 37 + k * 11) % 590) as f32 * 0.05)
                    .collect(),
                sensor_pose_in_map: Pose2::new(
                    -5000.0 + 3.2 * f64::from(k),
                    -7000.0,
                    0.1 * f64::from(k),
                ),
                odom_pose: None,
            })
            .collect();
        assert_same_as_reference(config, &scans);
    }

    #[test]
    fn a_beam_walks_through_tile_boundaries() {
        let cfg = MapperConfig {
            resolution: 0.05,
            reliable_distance: 30.0,
            ..MapperConfig::default()
        };
        let mut m = Mapper::new(cfg).unwrap();
        let mut s = scan_one(20.0, 0.3);
        s.sensor_pose_in_map = Pose2::new(-1.0, -1.0, 0.0);
        let st = m.insert_scan(&s);
        let c = m.grid().census();
        assert_eq!(c.free + c.occupied, st.cells_updated);
        assert!(m.grid().tile_count() >= 6);
        let (ex, ey) = (-1.0 + 20.0 * 0.3f64.cos(), -1.0 + 20.0 * 0.3f64.sin());
        assert_eq!(m.grid().get(m.grid().cell_from_world(ex, ey).unwrap()), 10);
    }
}

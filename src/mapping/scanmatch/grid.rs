//! The matcher's own occupancy grid: one resolution level of log-odds cells with a probability per cell.
//!
//! Separate from the belief grid on purpose: the belief grid is the seed's Algorithm 1 (readings
//! < 3 m, ±10 steps) and must stay exact, while matching wants long beams and a probability it can
//! interpolate. Cells use the same `cell_in_grid` convention as [`crate::mapping::grid`] (cell `(i, j)` covers
//! `[i·r, (i+1)·r) × [j·r, (j+1)·r)`) and the same 64×64 tiles, allocated on first touch.
//!
//! Reads and writes of one scan go through a `Window`: a dense table of the tiles around the
//! sensor, looked up once per scan, so the per-cell cost is a shift and an index instead of a hash.
//!
//! A level can instead hold a likelihood field of the end points (`ProbGrid::likelihood_field`):
//! each cell the largest `exp(−d²/2σ²)` over the end points inserted, `d` the distance from its
//! centre, and no misses; never below what an unobserved cell reads. `graph`'s local maps use it
//! on their coarse levels, where the correlative search runs: occupancy at 0.2 m scores a pose
//! half a metre back in a corridor about as well as the right one, a field of the walls' end
//! points much less so.

use std::collections::HashMap;
use std::hash::BuildHasherDefault;

use crate::mapping::grid::{
    CellIndex, MAX_CELL_INDEX, TILE_CELLS, TILE_SHIFT, TileHasher, TileIndex,
};
use crate::mapping::mapper::for_each_crossed_cell;

/// Log-odds are stored as `i16` in units of 1/`LOG_ODDS_SCALE` nat.
pub(crate) const LOG_ODDS_SCALE: f64 = 100.0;

/// Slot value meaning "tile not allocated".
const NO_TILE: u32 = u32::MAX;

/// What matching reads for a cell never observed: low, like free space, so that end points are not
/// drawn into unexplored space. (hector_mapping reads 0.5 there; on mit-csail.clf a low value halves
/// the heading error of a match against a map made from a single scan, whose far walls are dotted.)
pub(crate) const UNKNOWN_PROBABILITY: f32 = 0.1;

/// `⌊v⌋` as an `i32` (saturating; NaN gives 0). `f64::floor` is a libm call on baseline x86-64, and
/// the matcher floors two coordinates per end point per candidate pose.
#[inline(always)]
pub(crate) fn floor_i32(v: f64) -> i32 {
    let t = v as i32;
    if f64::from(t) > v { t - 1 } else { t }
}

/// The cell holding a point given in cell units (map coordinates divided by the resolution).
#[inline(always)]
pub(crate) fn cell_at(u: f64, v: f64) -> CellIndex {
    CellIndex::new(floor_i32(u), floor_i32(v))
}

/// How one scan updates the cells (fixed-point log-odds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct UpdateModel {
    /// Added to a cell where a beam ends.
    pub hit: i16,
    /// Added (negative) to a cell a beam crosses.
    pub miss: i16,
    /// Log-odds are clamped to `[-clamp_free, clamp_occupied]`.
    pub clamp_free: i16,
    /// See `clamp_free`.
    pub clamp_occupied: i16,
}

#[derive(Clone)]
struct ProbTile {
    /// Occupancy probability of each cell, derived from `log_odds` (what matching reads).
    probability: Box<[f32; TILE_CELLS]>,
    log_odds: Box<[i16; TILE_CELLS]>,
    /// Number of the last scan that updated the cell, so a scan updates each cell at most once.
    stamp: Box<[u32; TILE_CELLS]>,
    /// Number of the scan that first made the cell occupied (0 = never), when the level tracks it.
    born: Option<Box<[u32; TILE_CELLS]>>,
}

impl ProbTile {
    fn new(track_birth: bool) -> Self {
        Self {
            probability: Box::new([UNKNOWN_PROBABILITY; TILE_CELLS]),
            log_odds: Box::new([0; TILE_CELLS]),
            stamp: Box::new([0; TILE_CELLS]),
            born: track_birth.then(|| Box::new([0; TILE_CELLS])),
        }
    }
}

/// The tiles around one scan, as a dense table of slots into [`ProbGrid`]'s tile list.
#[derive(Clone, Debug)]
pub(crate) struct Window {
    tx0: i32,
    ty0: i32,
    w: i32,
    h: i32,
    slots: Vec<u32>,
}

impl Window {
    /// Slot index of a tile in the table, `None` outside the window.
    #[inline(always)]
    fn slot_index(&self, tile: TileIndex) -> Option<usize> {
        let dx = tile.tx.wrapping_sub(self.tx0);
        let dy = tile.ty.wrapping_sub(self.ty0);
        if dx < 0 || dy < 0 || dx >= self.w || dy >= self.h {
            return None;
        }
        Some((dy * self.w + dx) as usize)
    }
}

/// One level of the matcher's occupancy grid.
#[derive(Clone)]
pub(crate) struct ProbGrid {
    resolution: f64,
    tiles: Vec<ProbTile>,
    lookup: HashMap<TileIndex, u32, BuildHasherDefault<TileHasher>>,
    /// Probability of each clamped log-odds value, indexed by `log_odds + clamp_free`.
    probability_of: Vec<f32>,
    model: UpdateModel,
    /// Number of the scan being inserted (1 for the first), also the clock of `born`.
    scan_stamp: u32,
    track_birth: bool,
    /// A likelihood field of end points with this σ (cells) instead of occupancy.
    field_sigma_cells: Option<f64>,
}

// A summary: the cells would flood any log that prints a station state.
impl std::fmt::Debug for ProbGrid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProbGrid")
            .field("resolution", &self.resolution)
            .field("tiles", &self.tiles.len())
            .field("scan_stamp", &self.scan_stamp)
            .finish_non_exhaustive()
    }
}

impl ProbGrid {
    /// An empty level. `resolution` must be finite and positive, the model's clamps positive.
    /// With `track_birth`, each cell also remembers when it first became occupied (see
    /// [`ProbGrid::probability_born_by`]).
    pub fn new(resolution: f64, model: UpdateModel, track_birth: bool) -> Self {
        let probability_of = (-i32::from(model.clamp_free)..=i32::from(model.clamp_occupied))
            .map(|l| {
                let l = f64::from(l) / LOG_ODDS_SCALE;
                (1.0 / (1.0 + (-l).exp())) as f32
            })
            .collect();
        Self {
            resolution,
            tiles: Vec::new(),
            lookup: HashMap::default(),
            probability_of,
            model,
            scan_stamp: 0,
            track_birth,
            field_sigma_cells: None,
        }
    }

    /// An empty level holding a likelihood field of the end points, σ `sigma_cells` cells (finite
    /// and positive; see the module docs). Cells away from every end point read as never observed.
    pub fn likelihood_field(resolution: f64, sigma_cells: f64) -> Self {
        let model = UpdateModel {
            hit: 0,
            miss: 0,
            clamp_free: 0,
            clamp_occupied: 0,
        };
        Self {
            field_sigma_cells: Some(sigma_cells),
            ..Self::new(resolution, model, false)
        }
    }

    /// Number of scans inserted so far (the clock of the birth stamps).
    pub fn scans_inserted(&self) -> u32 {
        self.scan_stamp
    }

    /// Cell size in metres.
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// Number of allocated tiles.
    pub fn tile_count(&self) -> usize {
        self.tiles.len()
    }

    /// The tiles covering the square of half-side `radius_m` around a map-frame point, `None` when
    /// that square leaves the addressable grid (absurd pose).
    pub fn window(&self, x_in_map: f64, y_in_map: f64, radius_m: f64) -> Option<Window> {
        let inv = 1.0 / self.resolution;
        let lo_i = ((x_in_map - radius_m) * inv).floor();
        let lo_j = ((y_in_map - radius_m) * inv).floor();
        let hi_i = ((x_in_map + radius_m) * inv).floor();
        let hi_j = ((y_in_map + radius_m) * inv).floor();
        let lim = f64::from(MAX_CELL_INDEX);
        if !(lo_i > -lim && lo_j > -lim && hi_i < lim && hi_j < lim) {
            return None;
        }
        let tx0 = (lo_i as i32) >> TILE_SHIFT;
        let ty0 = (lo_j as i32) >> TILE_SHIFT;
        let w = ((hi_i as i32) >> TILE_SHIFT) - tx0 + 1;
        let h = ((hi_j as i32) >> TILE_SHIFT) - ty0 + 1;
        let mut slots = Vec::with_capacity((w * h) as usize);
        for ty in ty0..ty0 + h {
            for tx in tx0..tx0 + w {
                slots.push(
                    self.lookup
                        .get(&TileIndex { tx, ty })
                        .copied()
                        .unwrap_or(NO_TILE),
                );
            }
        }
        Some(Window {
            tx0,
            ty0,
            w,
            h,
            slots,
        })
    }

    /// Occupancy probability of a cell seen through a window; unknown outside it.
    #[inline(always)]
    pub fn probability(&self, window: &Window, cell: CellIndex) -> f32 {
        let (tile, off) = cell.tile_and_offset();
        window
            .slot_index(tile)
            .and_then(|k| window.slots.get(k))
            .and_then(|&slot| self.tiles.get(slot as usize))
            .and_then(|t| t.probability.get(off))
            .copied()
            .unwrap_or(UNKNOWN_PROBABILITY)
    }

    /// Bilinear interpolation of the probability at a map-frame point, with its gradient in the map
    /// frame (per metre). Samples sit at cell centres, as in hector_mapping.
    #[inline]
    pub fn interpolate(&self, window: &Window, x_in_map: f64, y_in_map: f64) -> (f64, f64, f64) {
        let inv = 1.0 / self.resolution;
        let u = x_in_map * inv - 0.5;
        let v = y_in_map * inv - 0.5;
        let (i, j) = (floor_i32(u), floor_i32(v));
        let (a, b) = (u - f64::from(i), v - f64::from(j));
        let pb = |i: i32, j: i32| f64::from(self.probability(window, CellIndex::new(i, j)));
        let m00 = pb(i, j);
        let m10 = pb(i + 1, j);
        let m01 = pb(i, j + 1);
        let m11 = pb(i + 1, j + 1);
        let value = (1.0 - b) * ((1.0 - a) * m00 + a * m10) + b * ((1.0 - a) * m01 + a * m11);
        let d_u = (1.0 - b) * (m10 - m00) + b * (m11 - m01);
        let d_v = (1.0 - a) * (m01 - m00) + a * (m11 - m10);
        (value, d_u * inv, d_v * inv)
    }

    /// Inserts one scan: every end cell gains `hit` once, then every other cell the beams cross
    /// loses `miss` once (a cell already updated by this scan is left alone, so grazing beams do not
    /// erode walls). `sensor_in_map` and `ends_in_map` are map-frame points; `window` must come from
    /// [`ProbGrid::window`] around the sensor with a radius covering every end point.
    /// On a likelihood-field level, raises the field around every end point instead (the sensor
    /// is not used).
    pub fn insert(
        &mut self,
        window: &mut Window,
        sensor_in_map: (f64, f64),
        ends_in_map: &[(f64, f64)],
    ) {
        if let Some(sigma) = self.field_sigma_cells {
            self.insert_field(window, sigma, ends_in_map);
            return;
        }
        self.scan_stamp = self.scan_stamp.wrapping_add(1);
        if self.scan_stamp == 0 {
            // Wrapped after 4 billion scans: forget the stamps rather than skip a cell by mistake.
            for t in &mut self.tiles {
                t.stamp.fill(0);
                if let Some(b) = t.born.as_mut() {
                    b.fill(0);
                }
            }
            self.scan_stamp = 1;
        }
        let inv = 1.0 / self.resolution;
        let (sx, sy) = (sensor_in_map.0 * inv, sensor_in_map.1 * inv);
        let hit = self.model.hit;
        // The tile of the cell updated last and its slot: a beam's cells come in runs of one
        // tile, so most cells skip the tile lookup. Valid for the whole scan (tiles only get added).
        let mut last = None;
        for &(ex, ey) in ends_in_map {
            let cell = cell_at(ex * inv, ey * inv);
            self.update_cell(window, cell, hit, &mut last);
        }
        let miss = self.model.miss;
        for &(ex, ey) in ends_in_map {
            for_each_crossed_cell(sx, sy, ex * inv, ey * inv, |cell| {
                self.update_cell(window, cell, miss, &mut last);
            });
        }
    }

    /// How far beyond its end points (cells) an insertion writes: the window given to
    /// [`ProbGrid::insert`] must reach that far.
    pub fn insert_margin_cells(&self) -> f64 {
        self.field_sigma_cells
            .map_or(0.0, |sigma| (3.0 * sigma).ceil())
    }

    /// The likelihood field's insertion: every cell within 3 σ of an end point takes the larger
    /// of its value and `exp(−d²/2σ²)`.
    fn insert_field(&mut self, window: &mut Window, sigma_cells: f64, ends_in_map: &[(f64, f64)]) {
        self.scan_stamp = self.scan_stamp.wrapping_add(1);
        let inv = 1.0 / self.resolution;
        // σ is validated (≤ 4 cells), so the square stays small.
        let reach = (3.0 * sigma_cells).ceil() as i32;
        let (limit, two_var) = (
            9.0 * sigma_cells * sigma_cells,
            2.0 * sigma_cells * sigma_cells,
        );
        let mut last = None;
        for &(ex, ey) in ends_in_map {
            let (u, v) = (ex * inv, ey * inv);
            let centre = cell_at(u, v);
            for j in centre.j - reach..=centre.j + reach {
                let dv = f64::from(j) + 0.5 - v;
                for i in centre.i - reach..=centre.i + reach {
                    let du = f64::from(i) + 0.5 - u;
                    let d2 = du * du + dv * dv;
                    if d2 > limit {
                        continue;
                    }
                    let q = (-d2 / two_var).exp() as f32;
                    if let Some((t, off)) = self.tile_for(window, CellIndex::new(i, j), &mut last)
                        && let Some(p) = self
                            .tiles
                            .get_mut(t as usize)
                            .and_then(|t| t.probability.get_mut(off))
                        && q > *p
                    {
                        *p = q;
                    }
                }
            }
        }
    }

    /// The slot of a cell's tile (allocated on first touch) and the cell's offset in it; `None`
    /// outside the window. `last` caches the previous cell's tile.
    #[inline]
    fn tile_for(
        &mut self,
        window: &mut Window,
        cell: CellIndex,
        last: &mut Option<(TileIndex, u32)>,
    ) -> Option<(u32, usize)> {
        let (tile, off) = cell.tile_and_offset();
        let slot = match *last {
            Some((t, slot)) if t == tile => slot,
            _ => {
                let k = window.slot_index(tile)?;
                let slot = window.slots.get_mut(k)?;
                if *slot == NO_TILE {
                    let new_slot = u32::try_from(self.tiles.len()).ok()?;
                    self.tiles.push(ProbTile::new(self.track_birth));
                    self.lookup.insert(tile, new_slot);
                    *slot = new_slot;
                }
                *last = Some((tile, *slot));
                *slot
            }
        };
        Some((slot, off))
    }

    /// Adds `delta` to a cell's log-odds unless this scan already updated it.
    #[inline]
    fn update_cell(
        &mut self,
        window: &mut Window,
        cell: CellIndex,
        delta: i16,
        last: &mut Option<(TileIndex, u32)>,
    ) {
        let Some((slot, off)) = self.tile_for(window, cell, last) else {
            return;
        };
        let stamp = self.scan_stamp;
        let (lo, hi) = (-self.model.clamp_free, self.model.clamp_occupied);
        let Some(t) = self.tiles.get_mut(slot as usize) else {
            return;
        };
        let (Some(s), Some(l), Some(p)) = (
            t.stamp.get_mut(off),
            t.log_odds.get_mut(off),
            t.probability.get_mut(off),
        ) else {
            return;
        };
        if *s == stamp {
            return;
        }
        *s = stamp;
        *l = l.saturating_add(delta).clamp(lo, hi);
        let index = i32::from(*l) - i32::from(lo);
        if let Some(&q) = self.probability_of.get(index as usize) {
            *p = q;
        }
        if *l > 0
            && let Some(b) = t.born.as_mut().and_then(|b| b.get_mut(off))
            && *b == 0
        {
            *b = stamp;
        }
    }

    /// Occupancy probability of a cell if it first became occupied at or before scan `scan`, else 0:
    /// the map as it was known then, minus what was free. 0 everywhere on a level without birth
    /// tracking.
    #[inline(always)]
    pub fn probability_born_by(&self, window: &Window, cell: CellIndex, scan: u32) -> f32 {
        let (tile, off) = cell.tile_and_offset();
        let Some(t) = window
            .slot_index(tile)
            .and_then(|k| window.slots.get(k))
            .and_then(|&slot| self.tiles.get(slot as usize))
        else {
            return 0.0;
        };
        match t.born.as_ref().and_then(|b| b.get(off)) {
            Some(&b) if b != 0 && b <= scan => t.probability.get(off).copied().unwrap_or(0.0),
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> UpdateModel {
        UpdateModel {
            hit: 85,
            miss: -40,
            clamp_free: 200,
            clamp_occupied: 350,
        }
    }

    #[test]
    fn fast_floor_matches_floor() {
        for v in [
            -2.5, -2.0, -1e-12, -0.0, 0.0, 0.3, 1.0, 1.999_999, 7e8, -7e8,
        ] {
            assert_eq!(floor_i32(v), v.floor() as i32, "{v}");
        }
        assert_eq!(cell_at(-0.5, 3.2), CellIndex::new(-1, 3));
    }

    #[test]
    fn a_beam_marks_its_end_occupied_and_its_path_free() {
        let mut g = ProbGrid::new(0.1, model(), false);
        let mut w = g.window(0.0, 0.0, 2.0).unwrap();
        g.insert(&mut w, (0.05, 0.05), &[(1.05, 0.05)]);
        let w = g.window(0.0, 0.0, 2.0).unwrap();
        let end = g.probability(&w, CellIndex::new(10, 0));
        let path = g.probability(&w, CellIndex::new(5, 0));
        let beyond = g.probability(&w, CellIndex::new(11, 0));
        assert!((f64::from(end) - 1.0 / (1.0 + (-0.85f64).exp())).abs() < 1e-6);
        assert!((f64::from(path) - 1.0 / (1.0 + 0.4f64.exp())).abs() < 1e-6);
        assert_eq!(beyond, UNKNOWN_PROBABILITY);
        // Negative coordinates live in other tiles and work the same.
        let mut w = g.window(-3.0, -3.0, 2.0).unwrap();
        g.insert(&mut w, (-3.05, -3.05), &[(-4.55, -3.05)]);
        let w = g.window(-3.0, -3.0, 2.0).unwrap();
        assert!(g.probability(&w, CellIndex::new(-46, -31)) > 0.6);
        assert!(g.probability(&w, CellIndex::new(-35, -31)) < 0.45);
    }

    #[test]
    fn a_likelihood_field_peaks_at_its_end_points_and_keeps_the_nearest() {
        let sigma = 0.5;
        let mut g = ProbGrid::likelihood_field(0.1, sigma);
        assert_eq!(g.insert_margin_cells(), 2.0);
        let mut w = g.window(0.0, 0.0, 2.0).unwrap();
        // An end point at the centre of cell (10, 0), another a quarter cell off (−10, 3).
        g.insert(&mut w, (0.05, 0.05), &[(1.05, 0.05), (-0.925, 0.35)]);
        let w = g.window(0.0, 0.0, 2.0).unwrap();
        let p = |i: i32, j: i32| f64::from(g.probability(&w, CellIndex::new(i, j)));
        let expect = |d2: f64| (-d2 / (2.0 * sigma * sigma)).exp();
        assert!((p(10, 0) - 1.0).abs() < 1e-6);
        assert!((p(11, 0) - expect(1.0)).abs() < 1e-6);
        // exp(−4) is below what an unobserved cell reads: the field never goes under that.
        assert!(expect(2.0) < f64::from(UNKNOWN_PROBABILITY));
        assert_eq!(
            g.probability(&w, CellIndex::new(11, 1)),
            UNKNOWN_PROBABILITY
        );
        assert!((p(-10, 3) - expect(0.25 * 0.25 + 0.0)).abs() < 1e-6);
        // Beyond 3 σ nothing is written, and the path to the sensor is not touched (no misses).
        assert_eq!(
            g.probability(&w, CellIndex::new(12, 0)),
            UNKNOWN_PROBABILITY
        );
        assert_eq!(g.probability(&w, CellIndex::new(5, 0)), UNKNOWN_PROBABILITY);
        // A later end point farther away does not lower a cell; a nearer one raises it.
        let mut w = g.window(0.0, 0.0, 2.0).unwrap();
        g.insert(&mut w, (0.05, 0.05), &[(1.25, 0.05)]);
        let w = g.window(0.0, 0.0, 2.0).unwrap();
        let p = |i: i32, j: i32| f64::from(g.probability(&w, CellIndex::new(i, j)));
        assert!((p(10, 0) - 1.0).abs() < 1e-6);
        assert!((p(11, 0) - expect(1.0)).abs() < 1e-6);
        assert!((p(12, 0) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn each_cell_is_updated_once_per_scan_and_hits_win() {
        let mut g = ProbGrid::new(0.1, model(), false);
        let mut w = g.window(0.0, 0.0, 3.0).unwrap();
        // Two beams through the same cells, one ending where the other passes.
        g.insert(&mut w, (0.05, 0.05), &[(1.05, 0.05), (2.05, 0.05)]);
        let w2 = g.window(0.0, 0.0, 3.0).unwrap();
        let l = |g: &ProbGrid, i: i32| {
            let (t, off) = CellIndex::new(i, 0).tile_and_offset();
            g.tiles[g.lookup[&t] as usize].log_odds[off]
        };
        assert_eq!(l(&g, 10), 85, "hit, not hit then miss");
        assert_eq!(l(&g, 3), -40, "one miss although two beams cross");
        assert!(g.probability(&w2, CellIndex::new(20, 0)) > 0.6);
        // Saturation at the clamps.
        for _ in 0..20 {
            g.insert(&mut w, (0.05, 0.05), &[(1.05, 0.05)]);
        }
        assert_eq!(l(&g, 10), 350);
        assert_eq!(l(&g, 3), -200);
    }

    #[test]
    fn birth_stamps_tell_old_walls_from_new_ones() {
        let mut g = ProbGrid::new(0.1, model(), true);
        let mut w = g.window(0.0, 0.0, 3.0).unwrap();
        g.insert(&mut w, (0.05, 0.05), &[(1.05, 0.05)]);
        g.insert(&mut w, (0.05, 0.05), &[(0.05, 2.05)]);
        let w = g.window(0.0, 0.0, 3.0).unwrap();
        let (old, new) = (CellIndex::new(10, 0), CellIndex::new(0, 20));
        assert_eq!(g.scans_inserted(), 2);
        assert!(g.probability_born_by(&w, old, 1) > 0.6);
        assert_eq!(g.probability_born_by(&w, new, 1), 0.0, "born at scan 2");
        assert!(g.probability_born_by(&w, new, 2) > 0.6);
        assert_eq!(
            g.probability_born_by(&w, CellIndex::new(5, 0), 2),
            0.0,
            "free, never occupied"
        );
        let plain = ProbGrid::new(0.1, model(), false);
        let w = plain.window(0.0, 0.0, 1.0).unwrap();
        assert_eq!(plain.probability_born_by(&w, old, 10), 0.0);
    }

    #[test]
    fn interpolation_is_bilinear_between_cell_centres() {
        let mut g = ProbGrid::new(1.0, model(), false);
        let mut w = g.window(0.0, 0.0, 4.0).unwrap();
        // Cell (2, 0) occupied from a sensor far enough that (1, 0) is free.
        g.insert(&mut w, (0.5, 0.5), &[(2.5, 0.5)]);
        let w = g.window(0.0, 0.0, 4.0).unwrap();
        let p_free = f64::from(g.probability(&w, CellIndex::new(1, 0)));
        let p_occ = f64::from(g.probability(&w, CellIndex::new(2, 0)));
        let (v, dx, dy) = g.interpolate(&w, 2.0, 0.5);
        assert!((v - 0.5 * (p_free + p_occ)).abs() < 1e-9);
        assert!((dx - (p_occ - p_free)).abs() < 1e-9);
        // Row j = 1 is unknown: the y slope is the mean step up to it.
        let u = f64::from(UNKNOWN_PROBABILITY);
        assert!((dy - 0.5 * ((u - p_free) + (u - p_occ))).abs() < 1e-9);
        let (v, _, _) = g.interpolate(&w, 2.5, 0.5);
        assert!((v - p_occ).abs() < 1e-9);
    }

    #[test]
    fn absurd_windows_are_refused_and_outside_reads_are_unknown() {
        let g = ProbGrid::new(0.05, model(), false);
        assert!(g.window(1e12, 0.0, 10.0).is_none());
        assert!(g.window(f64::NAN, 0.0, 10.0).is_none());
        let w = g.window(0.0, 0.0, 1.0).unwrap();
        assert_eq!(
            g.probability(&w, CellIndex::new(100_000, 0)),
            UNKNOWN_PROBABILITY
        );
    }
}

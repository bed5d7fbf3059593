//! The belief grid: an unbounded, tiled grid of integer beliefs with change tracking.
//!
//! # Spaces
//! - `cell_in_grid` ([`CellIndex`]): integer indices `(i, j)`. Cell `(i, j)` covers
//!   `[i·r, (i+1)·r) × [j·r, (j+1)·r)` of the map frame, `r` = [`BeliefGrid::resolution`] metres.
//!   So `cell_from_world(x, y) = (⌊x/r⌋, ⌊y/r⌋)` and `world_from_cell(i, j)` is the cell centre
//!   `((i+½)·r, (j+½)·r)`. `i` grows with map x, `j` with map y.
//! - `tile_in_grid` ([`TileIndex`]): `(⌊i/64⌋, ⌊j/64⌋)`; a tile holds 64×64 cells, row-major by `j`.
//!
//! # Values
//! Each cell is an `i16` belief: 0 = no information, negative = free, positive = occupied.
//! Bounds and steps come from the mapper config; the grid itself only stores numbers.
//!
//! # Growth and change tracking
//! Tiles are allocated on first touch, in any direction, so a run is never clipped. Every write
//! happens inside a change batch ([`BeliefGrid::begin_change`]) that bumps the grid version and
//! stamps the touched tiles with it; [`BeliefGrid::changes_since`] returns every tile stamped after a
//! version, and [`BeliefGrid::apply_delta`] replays such a delta exactly (cells, tile stamps, version).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use serde::{Deserialize, Serialize};

/// log2 of the tile side.
pub const TILE_SHIFT: u32 = 6;
/// Tile side in cells.
pub const TILE_SIZE: i32 = 1 << TILE_SHIFT;
/// Cells per tile.
pub const TILE_CELLS: usize = (TILE_SIZE * TILE_SIZE) as usize;
/// Largest |cell index| the grid accepts (≈ 13 000 km at 5 cm): keeps every index sum inside i32.
pub const MAX_CELL_INDEX: i32 = 1 << 28;

const TILE_MASK: i32 = TILE_SIZE - 1;

/// Errors of grid construction and delta application.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GridError {
    /// Resolution not finite or not positive.
    #[error("grid resolution must be a finite positive number of metres, got {0}")]
    BadResolution(f64),
    /// A delta made for another resolution.
    #[error("delta resolution {delta} m does not match the grid's {grid} m")]
    ResolutionMismatch {
        /// Resolution of the grid.
        grid: f64,
        /// Resolution in the delta.
        delta: f64,
    },
    /// A tile payload without exactly 64×64 cells.
    #[error("tile ({tx}, {ty}) carries {len} cells, expected {TILE_CELLS}")]
    BadTileLength {
        /// Tile x index.
        tx: i32,
        /// Tile y index.
        ty: i32,
        /// Number of cells found.
        len: usize,
    },
    /// A tile index outside the addressable range.
    #[error("tile ({tx}, {ty}) is outside the addressable grid")]
    TileOutOfRange {
        /// Tile x index.
        tx: i32,
        /// Tile y index.
        ty: i32,
    },
    /// A delta whose versions go backwards.
    #[error("delta versions go backwards: from {from} to {to}")]
    BadVersions {
        /// Base version.
        from: u64,
        /// Target version.
        to: u64,
    },
}

/// Integer cell index in the grid (`cell_in_grid`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct CellIndex {
    /// Column, grows with map x.
    pub i: i32,
    /// Row, grows with map y.
    pub j: i32,
}

impl CellIndex {
    /// Builds a cell index.
    pub const fn new(i: i32, j: i32) -> Self {
        Self { i, j }
    }

    /// The tile holding this cell and the cell's offset inside the tile's cell array.
    pub fn tile_and_offset(self) -> (TileIndex, usize) {
        (
            TileIndex {
                tx: self.i >> TILE_SHIFT,
                ty: self.j >> TILE_SHIFT,
            },
            (((self.j & TILE_MASK) << TILE_SHIFT) | (self.i & TILE_MASK)) as usize,
        )
    }
}

/// Tile index (`tile_in_grid`): the tile `(tx, ty)` holds cells `i ∈ [64·tx, 64·tx+64)`, `j` likewise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TileIndex {
    /// Tile column.
    pub tx: i32,
    /// Tile row.
    pub ty: i32,
}

impl TileIndex {
    /// Index of the tile's lower-left cell.
    pub fn min_cell(self) -> CellIndex {
        CellIndex::new(self.tx << TILE_SHIFT, self.ty << TILE_SHIFT)
    }

    fn in_range(self) -> bool {
        let lim = MAX_CELL_INDEX >> TILE_SHIFT;
        self.tx.abs() <= lim && self.ty.abs() <= lim
    }
}

/// One allocated tile: 64×64 beliefs, row-major (`offset = (j mod 64)·64 + (i mod 64)`).
#[derive(Clone, Debug, PartialEq)]
pub struct Tile {
    index: TileIndex,
    version: u64,
    cells: Box<[i16; TILE_CELLS]>,
}

impl Tile {
    fn new(index: TileIndex) -> Self {
        Self {
            index,
            version: 0,
            cells: Box::new([0; TILE_CELLS]),
        }
    }

    /// Which tile this is.
    pub fn index(&self) -> TileIndex {
        self.index
    }

    /// The grid version of the last change batch that touched this tile.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The beliefs, row-major.
    pub fn cells(&self) -> &[i16; TILE_CELLS] {
        &self.cells
    }
}

/// A set of whole tiles changed between two grid versions: what the link sends and what
/// incremental rendering consumes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridDelta {
    /// Version the receiver must be at for this delta to apply on top (0 = full snapshot).
    pub from_version: u64,
    /// Version of the grid once applied.
    pub to_version: u64,
    /// Cell size in metres.
    pub resolution: f64,
    /// The changed tiles, whole, sorted by index.
    pub tiles: Vec<TileData>,
}

/// One tile's payload in a [`GridDelta`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TileData {
    /// Which tile.
    pub index: TileIndex,
    /// The tile's change stamp in the source grid.
    pub version: u64,
    /// 4096 beliefs, row-major.
    pub cells: Vec<i16>,
}

/// Counts of cells by class, see [`BeliefGrid::census`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GridCensus {
    /// Cells with belief < 0.
    pub free: u64,
    /// Cells with belief > 0.
    pub occupied: u64,
    /// Cells with belief 0 inside the bounding box of the known cells.
    pub unknown_in_bounds: u64,
}

/// Multiplicative hash for tile indices: the mapper looks a tile up on every tile crossing of every
/// beam, and SipHash would cost more than the cells of a short beam.
#[derive(Default, Clone, Copy)]
pub struct TileHasher(u64);

impl Hasher for TileHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(*b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_i32(&mut self, v: i32) {
        self.0 = (self.0.rotate_left(32) ^ u64::from(v as u32)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

type TileMap = HashMap<TileIndex, usize, BuildHasherDefault<TileHasher>>;

/// The unbounded belief grid.
#[derive(Clone, Debug)]
pub struct BeliefGrid {
    resolution: f64,
    version: u64,
    tiles: Vec<Tile>,
    lookup: TileMap,
}

impl BeliefGrid {
    /// An empty grid with cells of `resolution` metres.
    pub fn new(resolution: f64) -> Result<Self, GridError> {
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(GridError::BadResolution(resolution));
        }
        Ok(Self {
            resolution,
            version: 0,
            tiles: Vec::new(),
            lookup: TileMap::default(),
        })
    }

    /// Cell size in metres.
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// Version of the last change batch (0 = never changed).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Lets the versions of later changes continue above `version` (a grid that replaces another
    /// keeps its consumers' versions going forward); nothing if the grid is past it already.
    pub fn raise_version(&mut self, version: u64) {
        self.version = self.version.max(version);
    }

    /// Starts a change batch: bumps the version and returns it, to stamp the tiles written in it.
    pub fn begin_change(&mut self) -> u64 {
        self.version += 1;
        self.version
    }

    /// `cell_from_world`: the cell containing the map-frame point, or `None` for non-finite or
    /// out-of-range coordinates.
    pub fn cell_from_world(&self, x_in_map: f64, y_in_map: f64) -> Option<CellIndex> {
        let fi = (x_in_map / self.resolution).floor();
        let fj = (y_in_map / self.resolution).floor();
        let lim = f64::from(MAX_CELL_INDEX);
        if !(fi.abs() < lim && fj.abs() < lim) {
            return None;
        }
        Some(CellIndex::new(fi as i32, fj as i32))
    }

    /// `world_from_cell`: the map-frame centre of a cell.
    pub fn world_from_cell(&self, cell: CellIndex) -> (f64, f64) {
        (
            (f64::from(cell.i) + 0.5) * self.resolution,
            (f64::from(cell.j) + 0.5) * self.resolution,
        )
    }

    /// Map-frame lower-left corner of a cell.
    pub fn cell_min_corner_in_map(&self, cell: CellIndex) -> (f64, f64) {
        (
            f64::from(cell.i) * self.resolution,
            f64::from(cell.j) * self.resolution,
        )
    }

    /// Belief of a cell (0 where no tile is allocated).
    pub fn get(&self, cell: CellIndex) -> i16 {
        let (t, off) = cell.tile_and_offset();
        self.tile(t)
            .and_then(|tile| tile.cells.get(off).copied())
            .unwrap_or(0)
    }

    /// The tile at an index, if allocated.
    pub fn tile(&self, index: TileIndex) -> Option<&Tile> {
        self.lookup.get(&index).and_then(|&k| self.tiles.get(k))
    }

    /// All allocated tiles, in allocation order.
    pub fn tiles(&self) -> impl Iterator<Item = &Tile> {
        self.tiles.iter()
    }

    /// Number of allocated tiles.
    pub fn tile_count(&self) -> usize {
        self.tiles.len()
    }

    /// Number of allocated cells (tiles × 4096).
    pub fn allocated_cells(&self) -> usize {
        self.tiles.len() * TILE_CELLS
    }

    /// Heap bytes held by the grid (tiles, their headers and the lookup table), for the memory budget.
    pub fn memory_bytes(&self) -> usize {
        let tiles = self.tiles.capacity() * std::mem::size_of::<Tile>()
            + self.tiles.len() * std::mem::size_of::<[i16; TILE_CELLS]>();
        // hashbrown: one key/value slot plus one control byte per bucket, buckets ≈ capacity·8/7.
        let slot = std::mem::size_of::<(TileIndex, usize)>() + 1;
        tiles + self.lookup.capacity() * slot * 8 / 7
    }

    /// Mutable cells of a tile stamped with `version`, allocating it on first touch.
    /// `None` only for a tile outside the addressable range.
    pub fn tile_cells_mut(
        &mut self,
        index: TileIndex,
        version: u64,
    ) -> Option<&mut [i16; TILE_CELLS]> {
        let k = match self.lookup.get(&index) {
            Some(&k) => k,
            None => {
                if !index.in_range() {
                    return None;
                }
                self.tiles.push(Tile::new(index));
                let k = self.tiles.len() - 1;
                self.lookup.insert(index, k);
                k
            }
        };
        let tile = self.tiles.get_mut(k)?;
        tile.version = version;
        Some(&mut tile.cells)
    }

    /// A writer for the change batch `version` that finds the tiles within `radius` cells of
    /// `center` through a dense table instead of the hash map (see [`TileWindow`]). `slots` is
    /// scratch space kept by the caller between batches.
    pub fn window<'g>(
        &'g mut self,
        version: u64,
        center: CellIndex,
        radius: i32,
        slots: &'g mut Vec<u32>,
    ) -> TileWindow<'g> {
        let r = radius.clamp(0, WINDOW_MAX_TILES / 2 * TILE_SIZE);
        let lo = |c: i32| c.saturating_sub(r) >> TILE_SHIFT;
        let hi = |c: i32| c.saturating_add(r) >> TILE_SHIFT;
        let (tx0, ty0) = (lo(center.i), lo(center.j));
        let w = (hi(center.i) - tx0 + 1) as u32;
        let h = (hi(center.j) - ty0 + 1) as u32;
        slots.clear();
        slots.resize((w * h) as usize, NO_SLOT);
        TileWindow {
            grid: self,
            version,
            tx0,
            ty0,
            w,
            h,
            slots,
        }
    }

    /// Sets one cell inside a fresh change batch (tests, tools and imports; the mapper writes tiles
    /// directly). Returns false if the cell is outside the addressable range.
    pub fn set(&mut self, cell: CellIndex, belief: i16) -> bool {
        let v = self.begin_change();
        self.set_in_batch(cell, belief, v)
    }

    /// Sets one cell within the change batch `version` (see [`BeliefGrid::begin_change`]).
    pub fn set_in_batch(&mut self, cell: CellIndex, belief: i16, version: u64) -> bool {
        let (t, off) = cell.tile_and_offset();
        match self.tile_cells_mut(t, version) {
            Some(cells) => {
                if let Some(c) = cells.get_mut(off) {
                    *c = belief;
                }
                true
            }
            None => false,
        }
    }

    /// Every tile changed after `version`, whole, sorted by tile index; `changes_since(0)` is a full
    /// snapshot.
    pub fn changes_since(&self, version: u64) -> GridDelta {
        let mut tiles: Vec<TileData> = self
            .tiles
            .iter()
            .filter(|t| t.version > version)
            .map(|t| TileData {
                index: t.index,
                version: t.version,
                cells: t.cells.to_vec(),
            })
            .collect();
        tiles.sort_by_key(|t| (t.index.ty, t.index.tx));
        GridDelta {
            from_version: version,
            to_version: self.version,
            resolution: self.resolution,
            tiles,
        }
    }

    /// A full snapshot (all tiles), equivalent to `changes_since(0)`.
    pub fn snapshot(&self) -> GridDelta {
        self.changes_since(0)
    }

    /// Applies a delta: the delta's tiles replace ours whole, with their stamps, and the grid takes the
    /// delta's version. Validates everything before changing anything.
    pub fn apply_delta(&mut self, delta: &GridDelta) -> Result<(), GridError> {
        if delta.resolution != self.resolution {
            return Err(GridError::ResolutionMismatch {
                grid: self.resolution,
                delta: delta.resolution,
            });
        }
        if delta.to_version < delta.from_version {
            return Err(GridError::BadVersions {
                from: delta.from_version,
                to: delta.to_version,
            });
        }
        for t in &delta.tiles {
            if t.cells.len() != TILE_CELLS {
                return Err(GridError::BadTileLength {
                    tx: t.index.tx,
                    ty: t.index.ty,
                    len: t.cells.len(),
                });
            }
            if !t.index.in_range() {
                return Err(GridError::TileOutOfRange {
                    tx: t.index.tx,
                    ty: t.index.ty,
                });
            }
        }
        for t in &delta.tiles {
            if let Some(cells) = self.tile_cells_mut(t.index, t.version) {
                cells.copy_from_slice(&t.cells);
            }
        }
        self.version = delta.to_version;
        Ok(())
    }

    /// Builds a grid from a full snapshot.
    pub fn from_snapshot(delta: &GridDelta) -> Result<Self, GridError> {
        let mut g = Self::new(delta.resolution)?;
        g.apply_delta(delta)?;
        Ok(g)
    }

    /// Bounding box (inclusive min, inclusive max) of the cells with non-zero belief.
    pub fn known_bounds(&self) -> Option<(CellIndex, CellIndex)> {
        let mut b: Option<(CellIndex, CellIndex)> = None;
        for tile in &self.tiles {
            let base = tile.index.min_cell();
            // A tile inside the bounds found so far cannot move them: skip its cells (most tiles
            // of a large map, which makes "fit to map" cheap at building scale).
            if let Some((lo, hi)) = b
                && base.i >= lo.i
                && base.j >= lo.j
                && base.i + TILE_MASK <= hi.i
                && base.j + TILE_MASK <= hi.j
            {
                continue;
            }
            for (off, &v) in tile.cells.iter().enumerate() {
                if v == 0 {
                    continue;
                }
                let c = CellIndex::new(
                    base.i + (off as i32 & TILE_MASK),
                    base.j + (off as i32 >> TILE_SHIFT),
                );
                b = Some(match b {
                    None => (c, c),
                    Some((lo, hi)) => (
                        CellIndex::new(lo.i.min(c.i), lo.j.min(c.j)),
                        CellIndex::new(hi.i.max(c.i), hi.j.max(c.j)),
                    ),
                });
            }
        }
        b
    }

    /// Counts free, occupied and (inside the known bounding box) unknown cells.
    pub fn census(&self) -> GridCensus {
        let mut c = GridCensus::default();
        for tile in &self.tiles {
            for &v in tile.cells.iter() {
                if v < 0 {
                    c.free += 1;
                } else if v > 0 {
                    c.occupied += 1;
                }
            }
        }
        if let Some((lo, hi)) = self.known_bounds() {
            let area = (i64::from(hi.i - lo.i) + 1) * (i64::from(hi.j - lo.j) + 1);
            c.unknown_in_bounds = (area as u64).saturating_sub(c.free + c.occupied);
        }
        c
    }

    /// First cell (in tile order) where two grids differ, as `(cell, ours, theirs)`; `None` when they
    /// hold the same beliefs everywhere (unallocated cells count as 0). Used to check cell-exact sync.
    pub fn first_difference(&self, other: &BeliefGrid) -> Option<(CellIndex, i16, i16)> {
        let check = |a: &BeliefGrid, b: &BeliefGrid, swap: bool| {
            for tile in &a.tiles {
                let base = tile.index.min_cell();
                for (off, &v) in tile.cells.iter().enumerate() {
                    let c = CellIndex::new(
                        base.i + (off as i32 & TILE_MASK),
                        base.j + (off as i32 >> TILE_SHIFT),
                    );
                    let w = b.get(c);
                    if v != w {
                        return Some(if swap { (c, w, v) } else { (c, v, w) });
                    }
                }
            }
            None
        };
        if self.resolution != other.resolution {
            return Some((CellIndex::new(0, 0), 0, 0));
        }
        check(self, other, false).or_else(|| check(other, self, true))
    }
}

/// Largest window side in tiles (a 65×65 table of 4-byte slots, 17 KB): 4096 cells, 200 m at 5 cm.
const WINDOW_MAX_TILES: i32 = 64;
const NO_SLOT: u32 = u32::MAX;

/// The tiles around one point, for one change batch: what the mapper writes a scan through.
///
/// A scan's beams all start at the sensor and reach at most the reliable distance, so every tile
/// they touch lies in a small square around it. The window keeps, for each tile of that square,
/// its slot in the grid once the batch has touched it: a tile costs one hash look-up per scan
/// instead of one per beam and tile crossing. The first touch goes through
/// [`BeliefGrid::tile_cells_mut`], so tiles are allocated in the same order and stamped with the
/// same version as without the window; tiles outside the square take that path every time.
pub struct TileWindow<'g> {
    grid: &'g mut BeliefGrid,
    version: u64,
    tx0: i32,
    ty0: i32,
    w: u32,
    h: u32,
    slots: &'g mut Vec<u32>,
}

impl TileWindow<'_> {
    /// The cells of a tile, allocated and stamped with the batch's version on first touch;
    /// `None` only for a tile outside the addressable range.
    #[inline(always)]
    pub fn cells_mut(&mut self, index: TileIndex) -> Option<&mut [i16; TILE_CELLS]> {
        let k = self.slot_index(index);
        let slot = k
            .and_then(|k| self.slots.get(k).copied())
            .unwrap_or(NO_SLOT) as usize;
        if slot < self.grid.tiles.len() {
            return self.grid.tiles.get_mut(slot).map(|t| &mut *t.cells);
        }
        self.first_touch(index, k)
    }

    #[inline(always)]
    fn slot_index(&self, index: TileIndex) -> Option<usize> {
        let u = index.tx.wrapping_sub(self.tx0) as u32;
        let v = index.ty.wrapping_sub(self.ty0) as u32;
        (u < self.w && v < self.h).then(|| (v * self.w + u) as usize)
    }

    #[cold]
    #[inline(never)]
    fn first_touch(
        &mut self,
        index: TileIndex,
        k: Option<usize>,
    ) -> Option<&mut [i16; TILE_CELLS]> {
        self.grid.tile_cells_mut(index, self.version)?;
        let slot = *self.grid.lookup.get(&index)?;
        if let Some(entry) = k.and_then(|k| self.slots.get_mut(k)) {
            *entry = u32::try_from(slot).unwrap_or(NO_SLOT);
        }
        self.grid.tiles.get_mut(slot).map(|t| &mut *t.cells)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_touches_tiles_like_the_grid_does() {
        // Same cells, allocation order and stamps through the window (inside and outside its
        // square) as through tile_cells_mut.
        let touches = [
            (0, 0),
            (-3, 2),
            (40, 40),
            (0, 0),
            (1, -1),
            (-3, 2),
            (-200, 5),
        ];
        let mut direct = BeliefGrid::new(0.05).unwrap();
        let v = direct.begin_change();
        for (k, &(tx, ty)) in touches.iter().enumerate() {
            direct.tile_cells_mut(TileIndex { tx, ty }, v).unwrap()[k] += 1;
        }
        let mut windowed = BeliefGrid::new(0.05).unwrap();
        let v = windowed.begin_change();
        let mut slots = Vec::new();
        let mut w = windowed.window(v, CellIndex::new(10, 10), 400, &mut slots);
        for (k, &(tx, ty)) in touches.iter().enumerate() {
            w.cells_mut(TileIndex { tx, ty }).unwrap()[k] += 1;
        }
        assert!(
            w.cells_mut(TileIndex {
                tx: i32::MAX,
                ty: 0
            })
            .is_none()
        );
        let order = |g: &BeliefGrid| {
            g.tiles()
                .map(|t| (t.index(), t.version()))
                .collect::<Vec<_>>()
        };
        assert_eq!(order(&windowed), order(&direct));
        assert_eq!(windowed.first_difference(&direct), None);
    }

    #[test]
    fn transforms_follow_the_documented_convention() {
        let g = BeliefGrid::new(0.25).unwrap();
        assert_eq!(g.cell_from_world(0.0, 0.0), Some(CellIndex::new(0, 0)));
        assert_eq!(g.cell_from_world(0.2499, 0.25), Some(CellIndex::new(0, 1)));
        assert_eq!(
            g.cell_from_world(-0.01, -0.25),
            Some(CellIndex::new(-1, -1))
        );
        assert_eq!(g.world_from_cell(CellIndex::new(-1, 2)), (-0.125, 0.625));
        assert_eq!(g.cell_from_world(f64::NAN, 0.0), None);
        assert_eq!(g.cell_from_world(1e12, 0.0), None);
        for &(x, y) in &[(3.3, -7.9), (-0.001, 100.2), (12.5, 12.5)] {
            let c = g.cell_from_world(x, y).unwrap();
            let (cx, cy) = g.world_from_cell(c);
            assert_eq!(g.cell_from_world(cx, cy), Some(c));
        }
    }

    #[test]
    fn grows_in_every_direction() {
        let mut g = BeliefGrid::new(0.05).unwrap();
        let far = [
            CellIndex::new(-100_000, 5),
            CellIndex::new(100_000, -70_000),
            CellIndex::new(0, 0),
            CellIndex::new(-1, -1),
        ];
        for (k, &c) in far.iter().enumerate() {
            assert!(g.set(c, k as i16 + 1));
        }
        for (k, &c) in far.iter().enumerate() {
            assert_eq!(g.get(c), k as i16 + 1);
        }
        assert_eq!(g.tile_count(), 4);
        assert_eq!(g.get(CellIndex::new(7, 7)), 0);
        assert!(!g.set(CellIndex::new(i32::MAX, 0), 1));
    }

    #[test]
    fn memory_stays_within_two_and_a_half_bytes_per_cell() {
        let mut g = BeliefGrid::new(0.05).unwrap();
        let v = g.begin_change();
        for tx in -20..20 {
            for ty in -20..20 {
                g.tile_cells_mut(TileIndex { tx, ty }, v).unwrap()[0] = 1;
            }
        }
        let per_cell = g.memory_bytes() as f64 / g.allocated_cells() as f64;
        assert!(per_cell <= 2.5, "{per_cell} bytes per cell");
    }

    #[test]
    fn deltas_round_trip_exactly() {
        let mut a = BeliefGrid::new(0.25).unwrap();
        let mut b = BeliefGrid::new(0.25).unwrap();
        a.set(CellIndex::new(3, 4), -10);
        a.set(CellIndex::new(-300, 4), 250);
        b.apply_delta(&a.changes_since(b.version())).unwrap();
        assert_eq!(a.first_difference(&b), None);
        let v = a.version();
        a.set(CellIndex::new(3, 4), -20);
        a.set(CellIndex::new(1000, 1000), 7);
        let d = a.changes_since(v);
        assert_eq!(d.tiles.len(), 2, "only the touched tiles travel");
        b.apply_delta(&d).unwrap();
        assert_eq!(a.first_difference(&b), None);
        assert_eq!(b.version(), a.version());
        // A relay built from b forwards exactly what a would send.
        assert_eq!(b.changes_since(v), a.changes_since(v));
        assert_eq!(
            BeliefGrid::from_snapshot(&a.snapshot())
                .unwrap()
                .first_difference(&a),
            None
        );
    }

    #[test]
    fn bad_deltas_change_nothing() {
        let mut a = BeliefGrid::new(0.25).unwrap();
        a.set(CellIndex::new(1, 1), 5);
        let before = a.clone();
        let mut d = a.snapshot();
        d.tiles.push(TileData {
            index: TileIndex { tx: 9, ty: 9 },
            version: 1,
            cells: vec![1; 3],
        });
        assert!(matches!(
            a.apply_delta(&d),
            Err(GridError::BadTileLength { .. })
        ));
        let mut d2 = a.snapshot();
        d2.resolution = 0.1;
        assert!(a.apply_delta(&d2).is_err());
        let mut d3 = a.snapshot();
        d3.tiles[0].index.tx = i32::MAX;
        assert!(a.apply_delta(&d3).is_err());
        assert_eq!(a.first_difference(&before), None);
        assert_eq!(a.version(), before.version());
    }

    #[test]
    fn census_counts_classes() {
        let mut g = BeliefGrid::new(0.25).unwrap();
        g.set(CellIndex::new(0, 0), -3);
        g.set(CellIndex::new(2, 1), 4);
        let c = g.census();
        assert_eq!((c.free, c.occupied, c.unknown_in_bounds), (1, 1, 4));
        assert_eq!(
            g.known_bounds(),
            Some((CellIndex::new(0, 0), CellIndex::new(2, 1)))
        );
    }
}

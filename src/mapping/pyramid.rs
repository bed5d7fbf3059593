//! Coarser views of a belief grid, for drawing a whole building at once.
//!
//! Level `k` has one value ("texel") per 2^k × 2^k cells: level 0 is the grid itself, level 1 is
//! computed from the cells when needed, levels [`FIRST_STORED_LEVEL`]..=[`MAX_LEVEL`] are kept
//! here and updated tile by tile as the grid changes. A texel is the cells' [`coarse`] value:
//! the strongest "occupied" if any cell is occupied, otherwise the most free one, 0 only if every
//! cell is unknown. Walls therefore never vanish when zoomed out (an average would fade a 5 cm wall
//! to nothing at 1 m per pixel), and the rule is associative, so each level is computed from the
//! one below in 2 × 2 blocks and a tile change costs one pass over its 4096 cells plus a few
//! texels per level.
//!
//! # Spaces
//! `texel_in_level` `(x, y)` at level `k` covers cells `i ∈ [x·2^k, (x+1)·2^k)`, `j` likewise
//! (`x = i >> k`). Values are stored in blocks of [`BLOCK_SIDE`]² texels, row-major by `y`
//! (`offset = (y mod 256)·256 + (x mod 256)`), block `(bx, by)` = `(x >> 8, y >> 8)`.

use std::collections::HashMap;

use crate::mapping::grid::{TILE_CELLS, TILE_SHIFT, TILE_SIZE, Tile, TileHasher};

/// log2 of a block's side in texels.
pub const BLOCK_SHIFT: u32 = 8;
/// A block's side in texels.
pub const BLOCK_SIDE: usize = 1 << BLOCK_SHIFT;
/// Texels per block.
pub const BLOCK_TEXELS: usize = BLOCK_SIDE * BLOCK_SIDE;
/// The finest level kept here (4 × 4 cells per texel); finer levels come from the cells.
pub const FIRST_STORED_LEVEL: u32 = 2;
/// The coarsest level: one texel per 4096 × 4096 cells (205 m at 5 cm).
pub const MAX_LEVEL: u32 = 12;

const BLOCK_MASK: i32 = BLOCK_SIDE as i32 - 1;

/// The coarse value of two cells or texels (see the module docs). Associative and commutative,
/// so any grouping of a set of cells gives the same texel.
#[inline(always)]
pub fn coarse(a: i16, b: i16) -> i16 {
    let hi = a.max(b);
    if hi > 0 { hi } else { a.min(b) }
}

/// Reduces one tile's cells by `2^shift` (1 ≤ shift ≤ 6) into `out`, a row-major view of
/// `64 >> shift` rows of `64 >> shift` texels with `stride` texels between rows, row 0 = lowest `j`.
pub fn reduce_tile(cells: &[i16; TILE_CELLS], shift: u32, out: &mut [i16], stride: usize) {
    let side = TILE_SIZE as usize;
    let f = 1usize << shift;
    let n = side >> shift;
    for ty in 0..n {
        let Some(row_out) = out.get_mut(ty * stride..ty * stride + n) else {
            return;
        };
        // Fold the f cell rows of this texel row into one, then each f-wide group of that row.
        let mut acc = [0i16; TILE_SIZE as usize];
        if let Some(first) = cells.get(ty * f * side..ty * f * side + side) {
            acc.copy_from_slice(first);
        }
        for r in 1..f {
            let start = (ty * f + r) * side;
            if let Some(row) = cells.get(start..start + side) {
                for (a, &c) in acc.iter_mut().zip(row) {
                    *a = coarse(*a, c);
                }
            }
        }
        for (tx, t) in row_out.iter_mut().enumerate() {
            *t = acc[tx * f..tx * f + f]
                .iter()
                .copied()
                .reduce(coarse)
                .unwrap_or(0);
        }
    }
}

/// Index of a block of one level.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BlockIndex {
    /// Block column: texels `x ∈ [256·bx, 256·bx + 256)`.
    pub bx: i32,
    /// Block row.
    pub by: i32,
}

type Blocks =
    HashMap<BlockIndex, Box<[i16; BLOCK_TEXELS]>, std::hash::BuildHasherDefault<TileHasher>>;

/// Levels [`FIRST_STORED_LEVEL`]..=[`MAX_LEVEL`] of one grid.
#[derive(Clone, Debug, Default)]
pub struct BeliefPyramid {
    levels: Vec<Blocks>,
}

impl BeliefPyramid {
    /// An empty pyramid (every texel unknown).
    pub fn new() -> Self {
        Self {
            levels: (FIRST_STORED_LEVEL..=MAX_LEVEL)
                .map(|_| Blocks::default())
                .collect(),
        }
    }

    /// Forgets everything (the grid was replaced).
    pub fn clear(&mut self) {
        for l in &mut self.levels {
            l.clear();
        }
    }

    /// Brings every stored level up to date with `tile`'s cells: the tile's 16 × 16 texels of level
    /// 2 from its cells, then at each coarser level the texels over the tile from the level below.
    pub fn update_tile(&mut self, tile: &Tile) {
        let t = tile.index();
        let k0 = FIRST_STORED_LEVEL;
        // The tile's footprint at level 2: 16 × 16 texels from (tx·16, ty·16).
        let side = (TILE_SIZE >> k0) as usize;
        let (x0, y0) = (t.tx << (TILE_SHIFT - k0), t.ty << (TILE_SHIFT - k0));
        let mut texels = [0i16; (TILE_SIZE as usize >> 2) * (TILE_SIZE as usize >> 2)];
        reduce_tile(tile.cells(), k0, &mut texels, side);
        if let Some(block) = self.block_mut(k0, x0, y0) {
            let (ox, oy) = ((x0 & BLOCK_MASK) as usize, (y0 & BLOCK_MASK) as usize);
            for (r, row) in texels.chunks_exact(side).enumerate() {
                let start = (oy + r) * BLOCK_SIDE + ox;
                if let Some(dst) = block.get_mut(start..start + side) {
                    dst.copy_from_slice(row);
                }
            }
        }
        // Coarser levels: the footprint halves (at least one texel), each texel from 2 × 2 below.
        // A tile's footprint lies inside one block at every level, so each level reads one block.
        let (mut lo_x, mut lo_y) = (x0, y0);
        let (mut hi_x, mut hi_y) = (x0 + side as i32 - 1, y0 + side as i32 - 1);
        for k in 1..self.levels.len() {
            let (below, above) = self.levels.split_at_mut(k);
            let (Some(below), Some(above)) = (below.last(), above.first_mut()) else {
                break;
            };
            let child_index = BlockIndex {
                bx: lo_x >> BLOCK_SHIFT,
                by: lo_y >> BLOCK_SHIFT,
            };
            let Some(child) = below.get(&child_index) else {
                break;
            };
            (lo_x, lo_y, hi_x, hi_y) = (lo_x >> 1, lo_y >> 1, hi_x >> 1, hi_y >> 1);
            let parent = above
                .entry(BlockIndex {
                    bx: lo_x >> BLOCK_SHIFT,
                    by: lo_y >> BLOCK_SHIFT,
                })
                .or_insert_with(|| Box::new([0; BLOCK_TEXELS]));
            // The children of texel (x, y) are (2x, 2y) .. (2x+1, 2y+1), all inside `child`
            // (the footprint below, rounded out to even texels, stays in its block).
            let at = |x: i32, y: i32| {
                child
                    .get(((y & BLOCK_MASK) as usize) * BLOCK_SIDE + (x & BLOCK_MASK) as usize)
                    .copied()
                    .unwrap_or(0)
            };
            for y in lo_y..=hi_y {
                for x in lo_x..=hi_x {
                    let v = coarse(
                        coarse(at(2 * x, 2 * y), at(2 * x + 1, 2 * y)),
                        coarse(at(2 * x, 2 * y + 1), at(2 * x + 1, 2 * y + 1)),
                    );
                    if let Some(t) = parent.get_mut(
                        ((y & BLOCK_MASK) as usize) * BLOCK_SIDE + (x & BLOCK_MASK) as usize,
                    ) {
                        *t = v;
                    }
                }
            }
        }
    }

    /// The texel `(x, y)` of a stored level (0 where nothing was ever stored).
    pub fn texel(&self, level: u32, x: i32, y: i32) -> i16 {
        let b = BlockIndex {
            bx: x >> BLOCK_SHIFT,
            by: y >> BLOCK_SHIFT,
        };
        self.block(level, b)
            .and_then(|blk| {
                blk.get(((y & BLOCK_MASK) as usize) * BLOCK_SIDE + (x & BLOCK_MASK) as usize)
                    .copied()
            })
            .unwrap_or(0)
    }

    /// A block of a stored level, row-major by `y`, if any of its texels was ever stored.
    pub fn block(&self, level: u32, index: BlockIndex) -> Option<&[i16; BLOCK_TEXELS]> {
        let k = level.checked_sub(FIRST_STORED_LEVEL)? as usize;
        self.levels.get(k)?.get(&index).map(|b| &**b)
    }

    fn block_mut(&mut self, level: u32, x: i32, y: i32) -> Option<&mut [i16; BLOCK_TEXELS]> {
        let k = level.checked_sub(FIRST_STORED_LEVEL)? as usize;
        let index = BlockIndex {
            bx: x >> BLOCK_SHIFT,
            by: y >> BLOCK_SHIFT,
        };
        let blocks = self.levels.get_mut(k)?;
        Some(
            &mut **blocks
                .entry(index)
                .or_insert_with(|| Box::new([0; BLOCK_TEXELS])),
        )
    }

    /// Heap bytes held (blocks and their tables).
    pub fn memory_bytes(&self) -> usize {
        let slot = std::mem::size_of::<(BlockIndex, usize)>() + 1;
        self.levels
            .iter()
            .map(|l| {
                l.len() * std::mem::size_of::<[i16; BLOCK_TEXELS]>() + l.capacity() * slot * 8 / 7
            })
            .sum()
    }

    /// Blocks stored, all levels.
    pub fn block_count(&self) -> usize {
        self.levels.iter().map(|l| l.len()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::{BeliefGrid, CellIndex, TileIndex};
    use proptest::prelude::*;

    /// The texel computed straight from the grid's cells.
    fn brute(grid: &BeliefGrid, level: u32, x: i32, y: i32) -> i16 {
        let n = 1i32 << level;
        let mut v: Option<i16> = None;
        for j in y * n..(y + 1) * n {
            for i in x * n..(x + 1) * n {
                let c = grid.get(CellIndex::new(i, j));
                v = Some(v.map_or(c, |v| coarse(v, c)));
            }
        }
        v.unwrap_or(0)
    }

    #[test]
    fn coarse_keeps_walls_then_free_space() {
        assert_eq!(coarse(-250, 10), 10);
        assert_eq!(coarse(0, -3), -3);
        assert_eq!(coarse(0, 0), 0);
        assert_eq!(coarse(40, 250), 250);
        assert_eq!(coarse(-20, -250), -250);
    }

    proptest! {
        #[test]
        fn coarse_is_associative_and_commutative(a in any::<i16>(), b in any::<i16>(), c in any::<i16>()) {
            prop_assert_eq!(coarse(a, b), coarse(b, a));
            prop_assert_eq!(coarse(coarse(a, b), c), coarse(a, coarse(b, c)));
        }

        #[test]
        fn every_level_is_the_reduction_of_the_cells(
            cells in proptest::collection::vec(((-300i32..300), (-300i32..300), -250i16..=250), 1..60),
        ) {
            let mut g = BeliefGrid::new(0.05).unwrap();
            for &(i, j, v) in &cells {
                g.set(CellIndex::new(i, j), v);
            }
            let mut p = BeliefPyramid::new();
            for t in g.tiles() {
                p.update_tile(t);
            }
            // Check a window of texels at each level around the cells (small levels sampled).
            for level in FIRST_STORED_LEVEL..=6 {
                for &(i, j, _) in cells.iter().take(5) {
                    let (x, y) = (i >> level, j >> level);
                    prop_assert_eq!(p.texel(level, x, y), brute(&g, level, x, y), "level {} at ({}, {})", level, x, y);
                }
            }
            // Coarse levels: the texels holding everything equal the reduction of all cells.
            let all = g.tiles().flat_map(|t| t.cells().iter().copied()).reduce(coarse).unwrap_or(0);
            let top: i16 = [(-1, -1), (0, -1), (-1, 0), (0, 0)]
                .iter()
                .map(|&(x, y)| p.texel(MAX_LEVEL, x, y))
                .reduce(coarse)
                .unwrap_or(0);
            prop_assert_eq!(top, all);
        }
    }

    #[test]
    fn updates_follow_changes() {
        let mut g = BeliefGrid::new(0.05).unwrap();
        g.set(CellIndex::new(5, 5), -100);
        let mut p = BeliefPyramid::new();
        for t in g.tiles() {
            p.update_tile(t);
        }
        assert_eq!(p.texel(2, 1, 1), -100);
        assert_eq!(p.texel(8, 0, 0), -100);
        g.set(CellIndex::new(6, 6), 30);
        let t = g.tile(TileIndex { tx: 0, ty: 0 }).unwrap();
        p.update_tile(t);
        assert_eq!(p.texel(2, 1, 1), 30, "a wall wins");
        assert_eq!(p.texel(MAX_LEVEL, 0, 0), 30);
        assert_eq!(p.texel(2, 40, 40), 0, "elsewhere unknown");
    }

    #[test]
    fn reduce_tile_by_two_matches_brute_force() {
        let mut g = BeliefGrid::new(0.05).unwrap();
        for k in 0..200 {
            g.set(
                CellIndex::new((k * 7) % 64, (k * 13) % 64),
                (k as i16 % 50) - 25,
            );
        }
        let t = g.tile(TileIndex { tx: 0, ty: 0 }).unwrap();
        let mut out = vec![0i16; 32 * 32];
        reduce_tile(t.cells(), 1, &mut out, 32);
        for y in 0..32 {
            for x in 0..32 {
                assert_eq!(out[y * 32 + x], brute(&g, 1, x as i32, y as i32));
            }
        }
    }
}

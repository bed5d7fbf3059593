//! Routes from the entry to each victim through searched space, for the rescue team's briefing.
//!
//! # The rule
//! A cell is **passable** iff its belief is < 0 (seen free) and no cell with belief > 0 (seen
//! occupied) lies within the clearance, measured as the Euclidean distance between cell centres
//! (`≤ clearance`, default [`DEFAULT_CLEARANCE_M`]). Unknown cells (belief 0) are not passable but
//! do not inflate: a route never enters space nobody has seen, but it may run along its edge.
//! Routes are 8-connected, each step costing 1 or √2 cells × resolution; a diagonal step is only
//! taken when both cells it passes between are passable too (a person cannot squeeze through the
//! corner where two blocked cells touch). A victim (or an entry) on a cell that is not passable is
//! reached at the nearest passable cell within [`DEFAULT_REACH_M`] of it (centre distance); of
//! several equally near ones the one with the shorter route wins, and one that no route reaches
//! gives way to a farther one that a route does reach.
//!
//! # How
//! The grid is copied into a dense window around its free tiles. Clearance is exact and linear in
//! the window's size, whatever the clearance: a column pass gives each cell its vertical distance
//! `g` to the nearest occupied cell (two sweeps), then a row pass marks every cell `x` for which some
//! `x'` in its row has `(x − x')² + g(x')² ≤ K` (`K` = clearance² in cells²) — each `x'` blocks the
//! interval `x' ± ⌊√(K − g(x')²)⌋`, and two sweeps with a running reach mark the union. Shortest
//! paths are Dijkstra with a bucket queue (Dial) on integer step costs 70 and 99 (99/70 is √2 to
//! 5·10⁻⁵), from every entry at once, stopping once every victim's candidate cells are settled; the
//! reported length is exact for the path found (steps counted, × 1 or √2 × resolution). The search
//! is bound by memory latency, so a cell's state is two bytes (parent step and distance modulo
//! 4096, which decides every comparison the queue needs) and the queue prefetches the rows of the
//! cells it will settle next. A settled cell relaxes only the steps its parent's route does not
//! already dominate (the table `KEEP`): three of eight on open floor, with the same distances.
//!
//! Pure: no I/O, no threads. The station runs it on a worker thread; `benches/routes.rs` times it on a
//! 2000×2000-cell map (target ≤ 100 ms; 82 ms on the 2-core machine of 18 Dec 2026, 109 ms before
//! the pruning).

use crate::mapping::grid::{BeliefGrid, CellIndex, TILE_SHIFT, TILE_SIZE, TileIndex};

/// Default clearance from occupied cells, metres (`--route-clearance`).
pub const DEFAULT_CLEARANCE_M: f64 = 0.3;
/// How far from a victim (or entry) on a cell that is not passable the route may end (or start).
pub const DEFAULT_REACH_M: f64 = 1.0;
/// Largest clearance accepted, metres (beyond it no building has a passable corridor).
pub const MAX_CLEARANCE_M: f64 = 5.0;
/// Largest planning window, cells (about 4 bytes of working memory per cell at the peak, 64 MB).
pub const MAX_PLAN_CELLS: usize = 16_000_000;

/// Cost of an orthogonal step in the queue's integer units.
const ORTHO: u32 = 70;
/// Cost of a diagonal step: 99/70 = 1.41429 ≈ √2.
const DIAG: u32 = 99;
/// Buckets of the circular queue: more than the largest step cost.
const BUCKETS: usize = DIAG as usize + 1;
/// State of a cell the search has not reached (and of every cell that is not passable).
const UNREACHED: SearchState = SearchState::MAX;

/// Planner settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RouteConfig {
    /// Clearance from occupied cells, metres (≥ 0).
    pub clearance_m: f64,
    /// How far from a victim or entry the route may end or start when its own cell is not passable.
    pub reach_m: f64,
}

impl Default for RouteConfig {
    fn default() -> Self {
        Self {
            clearance_m: DEFAULT_CLEARANCE_M,
            reach_m: DEFAULT_REACH_M,
        }
    }
}

impl RouteConfig {
    /// Checks the numbers.
    pub fn validate(&self) -> Result<(), RouteError> {
        if !(self.clearance_m.is_finite() && (0.0..=MAX_CLEARANCE_M).contains(&self.clearance_m)) {
            return Err(RouteError::BadClearance(self.clearance_m));
        }
        if !(self.reach_m.is_finite() && (0.0..=10.0).contains(&self.reach_m)) {
            return Err(RouteError::BadReach(self.reach_m));
        }
        Ok(())
    }
}

/// Why no plan could be made at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RouteError {
    /// Clearance out of range.
    #[error("route clearance must be between 0 and {MAX_CLEARANCE_M} m, got {0}")]
    BadClearance(f64),
    /// Reach out of range.
    #[error("route reach must be between 0 and 10 m, got {0}")]
    BadReach(f64),
    /// The searched space spans more cells than the planner takes.
    #[error(
        "the searched space spans {cells} cells, more than the {MAX_PLAN_CELLS} routes are planned on"
    )]
    TooLarge {
        /// Cells in the window.
        cells: usize,
    },
}

/// One route, entry to victim.
#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    /// Index of the entry (in the list given) the route starts from.
    pub entry: usize,
    /// The route as a polyline of cell centres in the map frame, entry first; only the corners.
    pub points_in_map: Vec<[f64; 2]>,
    /// Length along the route, metres.
    pub length_m: f64,
    /// Where the route ends (a cell centre) in the map frame.
    pub end_in_map: [f64; 2],
    /// Distance from that end to the victim, metres (0 when the victim's own cell is passable).
    pub standoff_m: f64,
}

/// Why a victim has no route.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoRoute {
    /// No entry lies on or near passable space.
    NoEntry,
    /// No passable cell within reach of the victim.
    NotNearSearchedSpace,
    /// Passable cells near the victim, but none connected to an entry.
    Disconnected,
}

impl NoRoute {
    /// Why, for people.
    pub fn describe(self) -> &'static str {
        match self {
            NoRoute::NoEntry => {
                "no route through searched space (the entry is not on searched free space)"
            }
            NoRoute::NotNearSearchedSpace => {
                "no route through searched space (no passable searched cell within reach)"
            }
            NoRoute::Disconnected => "no route through searched space",
        }
    }
}

/// Where an entry was attached to the passable space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EntryAttach {
    /// The cell centre routes from this entry start at, `None` when no passable cell is in reach.
    pub start_in_map: Option<[f64; 2]>,
}

/// Numbers about one plan.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlanStats {
    /// Cells in the planning window.
    pub window_cells: usize,
    /// Passable cells.
    pub passable_cells: usize,
    /// Cells whose shortest distance was settled.
    pub settled_cells: usize,
}

/// The outcome of one planning run.
#[derive(Clone, Debug, PartialEq)]
pub struct RoutePlan {
    /// Per entry given.
    pub entries: Vec<EntryAttach>,
    /// Per target given, in the same order.
    pub routes: Vec<Result<Route, NoRoute>>,
    /// Counters.
    pub stats: PlanStats,
}

/// The passability of a window of a grid, with its shortest-path machinery.
///
/// The search is bound by memory latency (the front's cells are scattered, and each settled cell
/// reads its eight neighbours), so its per-cell state is two bytes, see [`SearchState`]: 8.5 MB on
/// a 2000² map, where a packed 8-byte node took 34 MB. `moves` is read once per settled cell.
struct Window {
    /// Cell index of the window's element 0.
    min: CellIndex,
    w: usize,
    h: usize,
    resolution: f64,
    /// Per cell, row-major: 1 if passable, else 0.
    passable: Vec<u8>,
    /// Per cell: bit `d` set means the step `STEPS[d]` from here is allowed (target passable; for a
    /// diagonal, both cells beside it passable too).
    moves: Vec<u8>,
    /// Per cell: the search's state.
    state: Vec<SearchState>,
    /// Exact distances (step units) of the wanted cells the search settled.
    reached: std::collections::HashMap<usize, u32>,
}

/// A cell's state in the search, 16 bits: `UNREACHED`; or tentative, the parent step in bits 12–14
/// and the distance modulo 4096 in bits 0–11 (a tentative distance is always within 99 of the
/// distance being settled, so the residue decides every comparison); or settled (bit 15), the
/// parent step kept and bit 11 marking a source.
type SearchState = u16;
const SETTLED: SearchState = 0x8000;
const SOURCE: SearchState = 0x0800;
const RESIDUE: SearchState = 0x0FFF;
const PARENT_SHIFT: u32 = 12;

/// Neighbour offsets `(di, dj)`: 0..4 orthogonal, 4..8 diagonal.
const STEPS: [(i32, i32); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (-1, 1),
    (1, -1),
    (-1, -1),
];

/// Cost of the step `STEPS[dir]`.
const fn step_cost(dir: usize) -> u32 {
    if dir < 4 { ORTHO } else { DIAG }
}

/// `KEEP[parent][moves]`: the steps out of a cell reached by the step `STEPS[parent]` that can
/// still improve a neighbour; the others are dominated by a route through the parent.
///
/// A step `t` out of `c` (reached from `p = c − s`) to `n` is left out when the parent's own
/// route reaches `n` at no greater cost through cells that settle before `c`: `n` is `p` itself;
/// `n` is a neighbour of `p` and the step `p → n` is allowed; or `n` is two steps from `p` by
/// way of a cell `q` with `cost(p → q) < cost(s)` and both steps allowed. Whether a cell is
/// passable is taken only from what `c`'s own `moves` prove (a set bit, or the sides of a set
/// diagonal), so the rule is conservative. Every route length stays exactly what a plain Dijkstra
/// over all eight steps gives (each skipped relaxation is one that could not be strictly
/// better); only which of several equally short parents a cell keeps may differ. On open floor
/// a settled cell looks at three neighbours instead of eight.
static KEEP: [[u8; 256]; 8] = keep_table();

const fn keep_table() -> [[u8; 256]; 8] {
    let mut table = [[0u8; 256]; 8];
    let mut s = 0;
    while s < 8 {
        let mut m = 0;
        while m < 256 {
            let mut keep = 0u8;
            let mut t = 0;
            while t < 8 {
                if m & (1 << t) != 0 && !dominated(s, t, m as u8) {
                    keep |= 1 << t;
                }
                t += 1;
            }
            table[s][m] = keep;
            m += 1;
        }
        s += 1;
    }
    table
}

/// The direction whose step is `(dx, dy)`, if any.
const fn dir_of(dx: i32, dy: i32) -> Option<usize> {
    let mut d = 0;
    while d < 8 {
        if STEPS[d].0 == dx && STEPS[d].1 == dy {
            return Some(d);
        }
        d += 1;
    }
    None
}

/// Whether `moves` (of `c`, reached by `STEPS[s]`) proves the cell at `c + (dx, dy)` passable.
const fn known_passable(s: usize, moves: u8, dx: i32, dy: i32) -> bool {
    // `c` itself, and its parent, are passable.
    if (dx == 0 && dy == 0) || (dx == -STEPS[s].0 && dy == -STEPS[s].1) {
        return true;
    }
    let mut d = 0;
    while d < 8 {
        if moves & (1 << d) != 0 {
            let (ex, ey) = STEPS[d];
            // A set bit proves its target; a set diagonal also proves the two cells beside it.
            if (ex == dx && ey == dy)
                || (d >= 4 && ((ex == dx && dy == 0) || (ex == 0 && ey == dy)))
            {
                return true;
            }
        }
        d += 1;
    }
    false
}

/// Whether the step `from → from + (dx, dy)` (from and to given relative to `c`) is proved allowed.
const fn step_allowed(s: usize, moves: u8, from: (i32, i32), dx: i32, dy: i32) -> bool {
    let to = (from.0 + dx, from.1 + dy);
    if !known_passable(s, moves, to.0, to.1) {
        return false;
    }
    // A diagonal also needs both cells beside it.
    dx == 0
        || dy == 0
        || (known_passable(s, moves, from.0 + dx, from.1)
            && known_passable(s, moves, from.0, from.1 + dy))
}

/// See [`KEEP`]: whether the step `STEPS[t]` out of a cell reached by `STEPS[s]` is dominated.
const fn dominated(s: usize, t: usize, moves: u8) -> bool {
    let (sx, sy) = STEPS[s];
    let (tx, ty) = STEPS[t];
    let through_c = step_cost(s) + step_cost(t);
    // Positions relative to c: the parent p = −s, the neighbour n = t.
    let p = (-sx, -sy);
    let (ax, ay) = (sx + tx, sy + ty);
    if ax == 0 && ay == 0 {
        return true;
    }
    if let Some(direct) = dir_of(ax, ay) {
        return step_cost(direct) <= through_c && step_allowed(s, moves, p, ax, ay);
    }
    // Two steps from p: by way of q = p + u, q ≠ c, settling before c.
    let mut u = 0;
    while u < 8 {
        let (ux, uy) = STEPS[u];
        let q = (p.0 + ux, p.1 + uy);
        if u != s
            && step_cost(u) < step_cost(s)
            && let Some(v) = dir_of(ax - ux, ay - uy)
            && step_cost(u) + step_cost(v) <= through_c
            && step_allowed(s, moves, p, ux, uy)
            && step_allowed(s, moves, q, STEPS[v].0, STEPS[v].1)
        {
            return true;
        }
        u += 1;
    }
    false
}

impl Window {
    /// The window around every tile holding a free cell, widened by the clearance (occupied cells
    /// farther out cannot block a free one); `None` when the grid has no free cell.
    fn build(grid: &BeliefGrid, config: &RouteConfig) -> Result<Option<Window>, RouteError> {
        let r = grid.resolution();
        // K: clearance² in cells², rounded so a centre exactly at the clearance counts as within.
        let k = ((config.clearance_m / r).powi(2) + 1e-9).floor() as i64;
        let reach = isqrt(k);
        let mut bounds: Option<(TileIndex, TileIndex)> = None;
        for tile in grid.tiles() {
            if tile.cells().iter().any(|&v| v < 0) {
                let t = tile.index();
                bounds = Some(match bounds {
                    None => (t, t),
                    Some((lo, hi)) => (
                        TileIndex {
                            tx: lo.tx.min(t.tx),
                            ty: lo.ty.min(t.ty),
                        },
                        TileIndex {
                            tx: hi.tx.max(t.tx),
                            ty: hi.ty.max(t.ty),
                        },
                    ),
                });
            }
        }
        let Some((lo, hi)) = bounds else {
            return Ok(None);
        };
        // The margin also keeps every passable cell one cell away from the window's edge, so its
        // eight neighbours are inside.
        let margin = reach.saturating_add(1);
        let i0 = (i64::from(lo.tx) << TILE_SHIFT) - margin;
        let j0 = (i64::from(lo.ty) << TILE_SHIFT) - margin;
        let i1 = ((i64::from(hi.tx) + 1) << TILE_SHIFT) + margin;
        let j1 = ((i64::from(hi.ty) + 1) << TILE_SHIFT) + margin;
        let (w, h) = ((i1 - i0) as usize, (j1 - j0) as usize);
        let cells = w.saturating_mul(h);
        if cells > MAX_PLAN_CELLS {
            return Err(RouteError::TooLarge { cells });
        }
        let min = CellIndex::new(i0 as i32, j0 as i32);
        // Cell classes: 0 unknown, 1 free, 2 occupied.
        let mut class = filled(cells, 0u8);
        for tile in grid.tiles() {
            let base = tile.index().min_cell();
            let (ti, tj) = (i64::from(base.i) - i0, i64::from(base.j) - j0);
            let ts = i64::from(TILE_SIZE);
            if ti + ts <= 0 || tj + ts <= 0 || ti >= w as i64 || tj >= h as i64 {
                continue;
            }
            for row in 0..TILE_SIZE as usize {
                let y = tj + row as i64;
                if y < 0 || y >= h as i64 {
                    continue;
                }
                let x_from = (-ti).max(0) as usize;
                let x_to = (w as i64 - ti).min(ts) as usize;
                let t0 = row * TILE_SIZE as usize;
                let d0 = y as usize * w + (ti + x_from as i64) as usize;
                let (Some(src), Some(dst)) = (
                    tile.cells().get(t0 + x_from..t0 + x_to),
                    class.get_mut(d0..d0 + (x_to - x_from)),
                ) else {
                    continue;
                };
                for (c, &v) in dst.iter_mut().zip(src) {
                    *c = u8::from(v < 0) | u8::from(v > 0) << 1;
                }
            }
        }
        let passable = clearance_mask(&class, w, h, k, reach);
        drop(class);
        let moves = moves_of(&passable, w, h);
        Ok(Some(Window {
            min,
            w,
            h,
            resolution: r,
            passable,
            moves,
            state: filled(cells, UNREACHED),
            reached: std::collections::HashMap::new(),
        }))
    }

    fn index_of(&self, c: CellIndex) -> Option<usize> {
        let x = i64::from(c.i) - i64::from(self.min.i);
        let y = i64::from(c.j) - i64::from(self.min.j);
        (x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h)
            .then(|| y as usize * self.w + x as usize)
    }

    fn cell_of(&self, k: usize) -> CellIndex {
        CellIndex::new(
            self.min.i + (k % self.w) as i32,
            self.min.j + (k / self.w) as i32,
        )
    }

    fn centre_of(&self, k: usize) -> [f64; 2] {
        let c = self.cell_of(k);
        [
            (f64::from(c.i) + 0.5) * self.resolution,
            (f64::from(c.j) + 0.5) * self.resolution,
        ]
    }

    fn is_passable(&self, k: usize) -> bool {
        self.passable.get(k).is_some_and(|&p| p == 1)
    }

    /// Passable cells whose centre lies within `reach_m` of a map point, nearest first.
    fn candidates(&self, p: [f64; 2], reach_m: f64) -> Vec<(usize, f64)> {
        let r = self.resolution;
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Vec::new();
        }
        let ci = (p[0] / r).floor();
        let cj = (p[1] / r).floor();
        let span = (reach_m / r).ceil() + 1.0;
        let mut out = Vec::new();
        let lim = f64::from(i32::MAX / 2);
        if ci.abs() > lim || cj.abs() > lim {
            return out;
        }
        let (ci, cj, span) = (ci as i64, cj as i64, span as i64);
        for j in (cj - span)..=(cj + span) {
            for i in (ci - span)..=(ci + span) {
                let Some(k) = i32::try_from(i)
                    .ok()
                    .zip(i32::try_from(j).ok())
                    .and_then(|(i, j)| self.index_of(CellIndex::new(i, j)))
                else {
                    continue;
                };
                if !self.is_passable(k) {
                    continue;
                }
                let c = self.centre_of(k);
                let d = (c[0] - p[0]).hypot(c[1] - p[1]);
                // The point's own cell always counts, whatever the reach.
                let own = i == ci && j == cj;
                if d <= reach_m + 1e-9 || own {
                    out.push((k, if own { 0.0 } else { d }));
                }
            }
        }
        out.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        out
    }

    /// Dijkstra from `sources` until every cell of `wanted` is settled (or nothing is left); the
    /// parents stay in `state`, the wanted cells' distances in `reached`. Returns the number of
    /// cells settled.
    fn search(&mut self, sources: &[usize], wanted: &[usize]) -> usize {
        // Wanted cells as a bitset: checked once per settled cell, and local along the front.
        let mut wanted_bits = filled(self.state.len().div_ceil(64), 0u64);
        let mut missing = 0usize;
        for &k in wanted {
            if let Some(word) = wanted_bits.get_mut(k / 64) {
                let bit = 1u64 << (k % 64);
                if *word & bit == 0 {
                    *word |= bit;
                    missing += 1;
                }
            }
        }
        let mut buckets: Vec<Vec<u32>> = (0..BUCKETS).map(|_| Vec::new()).collect();
        let mut queued = 0usize;
        for &s in sources {
            if let Some(st) = self.state.get_mut(s)
                && *st == UNREACHED
            {
                // Residue 0, no parent: settled as a source when its bucket is worked on.
                *st = 0;
                if let Some(b) = buckets.get_mut(0) {
                    b.push(s as u32);
                    queued += 1;
                }
            }
        }
        let w = self.w as isize;
        let offsets: [isize; 8] = STEPS.map(|(di, dj)| di as isize + dj as isize * w);
        let mut settled = 0usize;
        let mut d: u32 = 0;
        'outer: while queued > 0 {
            let slot = d as usize % BUCKETS;
            let Some(mut bucket) = buckets.get_mut(slot).map(std::mem::take) else {
                break;
            };
            let residue = (d as SearchState) & RESIDUE;
            // Everything pushed while this bucket is worked on lands in later buckets (every step
            // costs ≥ 70 < BUCKETS), so taking it whole is safe; the next one (d + 1) is
            // complete already, and is taken too so its first cells can be prefetched while this
            // bucket's last ones are worked on (a bucket holds a dozen cells or so).
            let next_slot = (slot + 1) % BUCKETS;
            let next = buckets
                .get_mut(next_slot)
                .map(std::mem::take)
                .unwrap_or_default();
            for (i, &c) in bucket.iter().enumerate() {
                queued -= 1;
                // The bucket's cells are scattered over the front: ask for a later one's rows now,
                // so its state is in cache when its turn comes.
                let ahead = bucket
                    .get(i + PREFETCH_AHEAD)
                    .or_else(|| next.get((i + PREFETCH_AHEAD).wrapping_sub(bucket.len())));
                if let Some(&ahead) = ahead {
                    let ahead = ahead as usize;
                    prefetch(&self.state, ahead.wrapping_sub(self.w));
                    prefetch(&self.state, ahead);
                    prefetch(&self.state, ahead + self.w);
                    prefetch(&self.moves, ahead);
                }
                let c = c as usize;
                let Some(st) = self.state.get_mut(c) else {
                    continue;
                };
                // A cell is queued again each time it improves; the first (smallest) settles it.
                if *st & SETTLED != 0 || *st & RESIDUE != residue {
                    continue;
                }
                *st = SETTLED | (*st & !RESIDUE);
                // Only sources are at distance 0 (every step costs ≥ 70).
                if d == 0 {
                    *st |= SOURCE;
                }
                settled += 1;
                if missing > 0
                    && let Some(word) = wanted_bits.get_mut(c / 64)
                    && *word & (1u64 << (c % 64)) != 0
                {
                    *word &= !(1u64 << (c % 64));
                    self.reached.insert(c, d);
                    missing -= 1;
                    if missing == 0 {
                        break 'outer;
                    }
                }
                let mut moves = self.moves.get(c).copied().unwrap_or(0);
                if d != 0 {
                    let parent = usize::from((*st >> PARENT_SHIFT) & 7);
                    moves = KEEP
                        .get(parent)
                        .and_then(|row| row.get(usize::from(moves)))
                        .copied()
                        .unwrap_or(moves);
                }
                while moves != 0 {
                    let dir = moves.trailing_zeros() as usize;
                    moves &= moves - 1;
                    let cost = step_cost(dir);
                    let Some(nb) = offsets
                        .get(dir)
                        .and_then(|&off| usize::try_from(c as isize + off).ok())
                    else {
                        continue;
                    };
                    let Some(n) = self.state.get_mut(nb) else {
                        continue;
                    };
                    let better = if *n == UNREACHED {
                        true
                    } else if *n & SETTLED != 0 {
                        false
                    } else {
                        // Tentative: its distance is d + ahead, 0 ≤ ahead ≤ 99.
                        let ahead = u32::from((*n & RESIDUE).wrapping_sub(residue) & RESIDUE);
                        cost < ahead
                    };
                    if better {
                        let nd = d.saturating_add(cost);
                        *n = (dir as SearchState) << PARENT_SHIFT | (nd as SearchState & RESIDUE);
                        if let Some(b) = buckets.get_mut(nd as usize % BUCKETS) {
                            b.push(nb as u32);
                            queued += 1;
                        }
                    }
                }
            }
            // Hand the emptied buffer back, keeping its capacity, and the next bucket.
            bucket.clear();
            if let Some(b) = buckets.get_mut(slot) {
                *b = bucket;
            }
            if let Some(b) = buckets.get_mut(next_slot) {
                *b = next;
            }
            d = match d.checked_add(1) {
                Some(d) => d,
                None => break,
            };
        }
        settled
    }

    /// The distance (step units) of a wanted cell, if the search reached it.
    fn dist(&self, k: usize) -> Option<u32> {
        self.reached.get(&k).copied()
    }

    /// The path from a source to `goal` (settled), as window indices, source first.
    fn backtrack(&self, goal: usize) -> Vec<usize> {
        let w = self.w as isize;
        let mut path = vec![goal];
        let mut c = goal;
        // A path never visits a cell twice; the bound only guards against an inconsistent state.
        for _ in 0..self.state.len() {
            let Some(&st) = self.state.get(c) else {
                break;
            };
            if st & SETTLED == 0 || st & SOURCE != 0 {
                break;
            }
            let dir = usize::from((st >> PARENT_SHIFT) & 7);
            let Some(&(di, dj)) = STEPS.get(dir) else {
                break;
            };
            let Ok(prev) = usize::try_from(c as isize - (di as isize + dj as isize * w)) else {
                break;
            };
            path.push(prev);
            c = prev;
        }
        path.reverse();
        path
    }
}

/// How many queue entries ahead [`Window::search`] prefetches.
const PREFETCH_AHEAD: usize = 8;

/// Hints the CPU to bring `slice[k]` into cache (nothing when `k` is out of range or the target
/// has no prefetch instruction). A hint only: it cannot fault and changes no result.
#[inline(always)]
fn prefetch<T>(slice: &[T], k: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(v) = slice.get(k) {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: `sse` is part of the x86_64 baseline, and a prefetch of a pointer taken from a
        // live reference reads nothing and cannot fault.
        unsafe { _mm_prefetch::<_MM_HINT_T0>((v as *const T).cast::<i8>()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (slice, k);
}

/// A vector of `len` copies of `value` whose pages the kernel is asked to back with huge pages
/// where it can: the search reads cells scattered over tens of megabytes, and with 4 KiB pages
/// most of its time went to page-table walks. Only a hint: the contents are the same either way.
fn filled<T: Copy>(len: usize, value: T) -> Vec<T> {
    let mut v: Vec<T> = Vec::with_capacity(len);
    advise_huge_pages(
        v.as_mut_ptr().cast::<u8>(),
        len.saturating_mul(size_of::<T>()),
    );
    v.resize(len, value);
    v
}

/// `madvise(MADV_HUGEPAGE)` on the whole 2 MiB pages inside an allocation not yet touched.
#[cfg(target_os = "linux")]
fn advise_huge_pages(ptr: *mut u8, bytes: usize) {
    const HUGE: usize = 2 << 20;
    let from = (ptr as usize).next_multiple_of(HUGE);
    let to = (ptr as usize).saturating_add(bytes) / HUGE * HUGE;
    if to > from {
        // SAFETY: the range lies inside one live allocation of ours; MADV_HUGEPAGE changes how
        // its pages are backed, never their contents, and its failure is harmless.
        unsafe {
            libc::madvise(from as *mut libc::c_void, to - from, libc::MADV_HUGEPAGE);
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_huge_pages(_ptr: *mut u8, _bytes: usize) {}

/// Integer square root (floor).
fn isqrt(k: i64) -> i64 {
    if k <= 0 {
        return 0;
    }
    let mut r = (k as f64).sqrt() as i64;
    while r * r > k {
        r -= 1;
    }
    while (r + 1) * (r + 1) <= k {
        r += 1;
    }
    r
}

/// The passable mask: free cells with no occupied cell within `√k` cells (centre to centre).
///
/// Written as whole-row slice operations so the compiler vectorises them: the window is millions
/// of cells and this runs on every plan.
fn clearance_mask(class: &[u8], w: usize, h: usize, k: i64, reach: i64) -> Vec<u8> {
    let cap = u16::try_from(reach.saturating_add(1)).unwrap_or(u16::MAX);
    // Column pass: g = vertical distance (cells) to the nearest occupied cell, capped.
    let mut g = filled(w * h, cap);
    for y in 0..h {
        let (above, rest) = g.split_at_mut(y * w);
        let (Some(row), Some(crow)) = (rest.get_mut(..w), class.get(y * w..(y + 1) * w)) else {
            continue;
        };
        match above.get(above.len().saturating_sub(w)..).filter(|_| y > 0) {
            Some(up) => {
                for ((gv, &c), &u) in row.iter_mut().zip(crow).zip(up) {
                    *gv = if c == 2 {
                        0
                    } else {
                        u.saturating_add(1).min(cap)
                    };
                }
            }
            None => {
                for (gv, &c) in row.iter_mut().zip(crow) {
                    *gv = if c == 2 { 0 } else { cap };
                }
            }
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        let (head, below) = g.split_at_mut((y + 1) * w);
        let (Some(row), Some(down)) = (head.get_mut(y * w..), below.get(..w)) else {
            continue;
        };
        for (gv, &b) in row.iter_mut().zip(down) {
            *gv = (*gv).min(b.saturating_add(1));
        }
    }
    // Row pass: x' with g(x') = gv blocks x' ± half[gv].
    let half: Vec<i64> = (0..=i64::from(cap))
        .map(|gv| if gv <= reach { isqrt(k - gv * gv) } else { -1 })
        .collect();
    let mut passable = filled(w * h, 0u8);
    for ((grow, prow), crow) in g
        .chunks_exact(w)
        .zip(passable.chunks_exact_mut(w))
        .zip(class.chunks_exact(w))
    {
        // Forward: the farthest right any x' ≤ x blocks ("blocked" is 2 for now).
        let mut right = i64::MIN;
        for (x, (&gv, p)) in grow.iter().zip(prow.iter_mut()).enumerate() {
            if gv < cap {
                let hw = half.get(usize::from(gv)).copied().unwrap_or(-1);
                right = right.max(x as i64 + hw);
            }
            *p = if right >= x as i64 { 2 } else { 0 };
        }
        // Backward: the farthest left any x' ≥ x blocks.
        let mut left = i64::MAX;
        for (x, ((&gv, p), &c)) in grow.iter().zip(prow.iter_mut()).zip(crow).enumerate().rev() {
            if gv < cap {
                let hw = half.get(usize::from(gv)).copied().unwrap_or(-1);
                if hw >= 0 {
                    left = left.min(x as i64 - hw);
                }
            }
            let blocked = *p == 2 || left <= x as i64;
            *p = u8::from(!blocked && c == 1);
        }
    }
    passable
}

/// The allowed steps of every cell of a window. Cells on the window's edge are never passable (the
/// window has a margin), so every step stays inside.
fn moves_of(passable: &[u8], w: usize, h: usize) -> Vec<u8> {
    let mut moves = filled(w * h, 0u8);
    for y in 1..h.saturating_sub(1) {
        let (Some(s), Some(mid), Some(n), Some(out)) = (
            passable.get((y - 1) * w..y * w),
            passable.get(y * w..(y + 1) * w),
            passable.get((y + 1) * w..(y + 2) * w),
            moves.get_mut(y * w..(y + 1) * w),
        ) else {
            continue;
        };
        // Windows of three cells [x − 1, x, x + 1] in the rows below, at and above x; the values
        // are 0 or 1, so the rule is plain bit arithmetic.
        for (((m, sw), c), nw) in out
            .iter_mut()
            .skip(1)
            .zip(s.windows(3))
            .zip(mid.windows(3))
            .zip(n.windows(3))
        {
            let (&[sw, s, se], &[wst, p, e], &[nw, n, ne]) = (sw, c, nw) else {
                continue;
            };
            // Bits in the order of STEPS: E, W, N, S, NE, NW, SE, SW.
            let bits = e
                | wst << 1
                | n << 2
                | s << 3
                | (e & n & ne) << 4
                | (wst & n & nw) << 5
                | (e & s & se) << 6
                | (wst & s & sw) << 7;
            *m = bits & 0u8.wrapping_sub(p);
        }
    }
    moves
}

/// Plans a route from the nearest entry to each target. Entries and targets are map-frame points;
/// the plan has one result per target, in order.
pub fn plan_routes(
    grid: &BeliefGrid,
    entries_in_map: &[[f64; 2]],
    targets_in_map: &[[f64; 2]],
    config: &RouteConfig,
) -> Result<RoutePlan, RouteError> {
    config.validate()?;
    let Some(mut win) = Window::build(grid, config)? else {
        return Ok(RoutePlan {
            entries: vec![EntryAttach { start_in_map: None }; entries_in_map.len()],
            routes: vec![Err(NoRoute::NoEntry); targets_in_map.len()],
            stats: PlanStats::default(),
        });
    };
    let mut stats = PlanStats {
        window_cells: win.w * win.h,
        passable_cells: win.passable.iter().filter(|&&p| p == 1).count(),
        settled_cells: 0,
    };
    // Each entry starts at its nearest passable cell within reach.
    let starts: Vec<Option<usize>> = entries_in_map
        .iter()
        .map(|&p| win.candidates(p, config.reach_m).first().map(|&(k, _)| k))
        .collect();
    let entries = starts
        .iter()
        .map(|s| EntryAttach {
            start_in_map: s.map(|k| win.centre_of(k)),
        })
        .collect();
    let sources: Vec<usize> = starts.iter().flatten().copied().collect();
    let candidates: Vec<Vec<(usize, f64)>> = targets_in_map
        .iter()
        .map(|&p| win.candidates(p, config.reach_m))
        .collect();
    if sources.is_empty() {
        let routes = candidates
            .iter()
            .map(|c| {
                Err(if c.is_empty() {
                    NoRoute::NotNearSearchedSpace
                } else {
                    NoRoute::NoEntry
                })
            })
            .collect();
        return Ok(RoutePlan {
            entries,
            routes,
            stats,
        });
    }
    let wanted: Vec<usize> = candidates.iter().flatten().map(|&(k, _)| k).collect();
    stats.settled_cells = win.search(&sources, &wanted);
    let routes = targets_in_map
        .iter()
        .zip(&candidates)
        .map(|(&target, cands)| {
            if cands.is_empty() {
                return Err(NoRoute::NotNearSearchedSpace);
            }
            // Nearest reachable candidate; equally near ones by route length.
            let best = cands
                .iter()
                .filter_map(|&(k, d)| win.dist(k).map(|v| (k, d, v)))
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.2.cmp(&b.2)).then(a.0.cmp(&b.0)));
            let Some((goal, standoff, _)) = best else {
                return Err(NoRoute::Disconnected);
            };
            let cells = win.backtrack(goal);
            let entry = cells
                .first()
                .and_then(|s| starts.iter().position(|&e| e == Some(*s)))
                .unwrap_or(0);
            let (points, length) = polyline(&win, &cells);
            let end = win.centre_of(goal);
            let standoff = if standoff == 0.0 {
                0.0
            } else {
                (end[0] - target[0]).hypot(end[1] - target[1])
            };
            Ok(Route {
                entry,
                points_in_map: points,
                length_m: length,
                end_in_map: end,
                standoff_m: standoff,
            })
        })
        .collect();
    Ok(RoutePlan {
        entries,
        routes,
        stats,
    })
}

/// The corners of a cell path and its exact length (steps of 1 and √2 cells).
fn polyline(win: &Window, cells: &[usize]) -> (Vec<[f64; 2]>, f64) {
    let mut points = Vec::new();
    let (mut ortho, mut diag) = (0u64, 0u64);
    let mut last_step: Option<(i32, i32)> = None;
    for (n, &k) in cells.iter().enumerate() {
        let c = win.cell_of(k);
        if let Some(&next) = cells.get(n + 1) {
            let nc = win.cell_of(next);
            let step = (nc.i - c.i, nc.j - c.j);
            if step.0 != 0 && step.1 != 0 {
                diag += 1;
            } else {
                ortho += 1;
            }
            if last_step != Some(step) {
                points.push(win.centre_of(k));
            }
            last_step = Some(step);
        } else {
            points.push(win.centre_of(k));
        }
    }
    let length = (ortho as f64 + diag as f64 * std::f64::consts::SQRT_2) * win.resolution;
    (points, length)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid from rows of characters, top row first: `.` free, `#` occupied, ` ` unknown.
    fn grid(rows: &[&str], r: f64) -> BeliefGrid {
        let mut g = BeliefGrid::new(r).unwrap();
        let v = g.begin_change();
        let h = rows.len() as i32;
        for (row, line) in rows.iter().enumerate() {
            for (i, ch) in line.chars().enumerate() {
                let b = match ch {
                    '.' => -100,
                    '#' => 100,
                    _ => 0,
                };
                if b != 0 {
                    g.set_in_batch(CellIndex::new(i as i32, h - 1 - row as i32), b, v);
                }
            }
        }
        g
    }

    fn centre(i: i32, j: i32, r: f64) -> [f64; 2] {
        [(f64::from(i) + 0.5) * r, (f64::from(j) + 0.5) * r]
    }

    /// A window over a given passability (edges kept impassable), for the search alone.
    fn window_of(passable: Vec<u8>, w: usize, h: usize) -> Window {
        let moves = moves_of(&passable, w, h);
        Window {
            min: CellIndex::new(0, 0),
            w,
            h,
            resolution: 1.0,
            state: vec![UNREACHED; w * h],
            passable,
            moves,
            reached: std::collections::HashMap::new(),
        }
    }

    /// Plain Dijkstra over every allowed step: the distances the pruned search must match.
    fn reference_distances(win: &Window, sources: &[usize]) -> Vec<Option<u32>> {
        use std::cmp::Reverse;
        let mut dist = vec![None; win.w * win.h];
        let mut heap = std::collections::BinaryHeap::new();
        for &s in sources {
            heap.push(Reverse((0u32, s)));
        }
        while let Some(Reverse((d, c))) = heap.pop() {
            if dist[c].is_some() {
                continue;
            }
            dist[c] = Some(d);
            for (dir, &(di, dj)) in STEPS.iter().enumerate() {
                if win.moves[c] & (1 << dir) != 0 {
                    let n = (c as isize + di as isize + dj as isize * win.w as isize) as usize;
                    if dist[n].is_none() {
                        heap.push(Reverse((d + step_cost(dir), n)));
                    }
                }
            }
        }
        dist
    }

    #[test]
    fn the_pruned_search_gives_every_cell_the_distance_of_a_full_dijkstra() {
        let mut seed = 0x5eed_u64;
        let mut rand = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let mut compared = 0usize;
        for case in 0..60 {
            let (w, h) = (40 + case % 7, 30 + case % 5);
            // Obstacle densities from open floor to a maze of specks and bars.
            let density = (case % 6) as u64 * 8;
            let mut passable = vec![0u8; w * h];
            for y in 1..h - 1 {
                for x in 1..w - 1 {
                    passable[y * w + x] = u8::from(rand() % 100 >= density);
                }
            }
            for _ in 0..case % 9 {
                // Walls with gaps: the shapes that force a route round a corner.
                let (x, y) = (1 + rand() as usize % (w - 2), 1 + rand() as usize % (h - 2));
                let len = 3 + rand() as usize % 15;
                let horizontal = rand() % 2 == 0;
                for k in 0..len {
                    let (xi, yi) = if horizontal { (x + k, y) } else { (x, y + k) };
                    if xi < w - 1 && yi < h - 1 {
                        passable[yi * w + xi] = 0;
                    }
                }
            }
            let cells: Vec<usize> = (0..w * h).filter(|&k| passable[k] == 1).collect();
            if cells.is_empty() {
                continue;
            }
            let sources: Vec<usize> = (0..1 + case % 3)
                .map(|_| cells[rand() as usize % cells.len()])
                .collect();
            let mut win = window_of(passable, w, h);
            let expected = reference_distances(&win, &sources);
            win.search(&sources, &cells);
            for &k in &cells {
                assert_eq!(win.dist(k), expected[k], "case {case}, cell {k}");
                if let Some(d) = expected[k] {
                    // The parents found spell a route of exactly that cost.
                    let path = win.backtrack(k);
                    let cost: u32 = path
                        .windows(2)
                        .map(|p| {
                            let step = p[1] as isize - p[0] as isize;
                            let dir = STEPS
                                .iter()
                                .position(|&(di, dj)| {
                                    di as isize + dj as isize * w as isize == step
                                })
                                .unwrap();
                            assert!(
                                win.moves[p[0]] & (1 << dir) != 0,
                                "case {case}: a step not allowed"
                            );
                            step_cost(dir)
                        })
                        .sum();
                    assert_eq!(cost, d, "case {case}, cell {k}");
                    assert!(sources.contains(&path[0]));
                    compared += 1;
                }
            }
        }
        assert!(compared > 50_000, "{compared}");
    }

    #[test]
    fn clearance_is_exact_against_brute_force() {
        // Random-ish walls; every free cell's passability against a direct disc scan.
        let mut g = BeliefGrid::new(0.1).unwrap();
        let v = g.begin_change();
        let mut seed = 12345u64;
        for j in -40..60 {
            for i in -30..90 {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let roll = (seed >> 33) % 100;
                let b = if roll < 4 {
                    100
                } else if roll < 90 {
                    -50
                } else {
                    0
                };
                g.set_in_batch(CellIndex::new(i, j), b, v);
            }
        }
        for clearance in [0.0, 0.1, 0.15, 0.3, 0.45] {
            let cfg = RouteConfig {
                clearance_m: clearance,
                ..RouteConfig::default()
            };
            let win = Window::build(&g, &cfg).unwrap().unwrap();
            let rad = (clearance / 0.1).ceil() as i32 + 1;
            for j in -40..60 {
                for i in -30..90 {
                    let c = CellIndex::new(i, j);
                    let mut blocked = g.get(c) >= 0;
                    for dj in -rad..=rad {
                        for di in -rad..=rad {
                            let d = (f64::from(di) * 0.1).hypot(f64::from(dj) * 0.1);
                            if d <= clearance + 1e-9 && g.get(CellIndex::new(i + di, j + dj)) > 0 {
                                blocked = true;
                            }
                        }
                    }
                    let k = win.index_of(c).unwrap();
                    assert_eq!(
                        win.is_passable(k),
                        !blocked,
                        "cell ({i}, {j}) at clearance {clearance}"
                    );
                }
            }
        }
    }

    /// Two rooms split by a wall with two doors: `open` says which doors are open.
    fn two_doors(open: [bool; 2], r: f64) -> BeliefGrid {
        // j = 5 (near door, on the straight line) and j = 1 (far door); the wall is column 15.
        let h = 11;
        let rows: Vec<String> = (0..h)
            .map(|row| {
                let j = h - 1 - row;
                (0..30)
                    .map(|i| {
                        let door = (j == 5 && open[0]) || (j == 1 && open[1]);
                        if i == 15 && !door { '#' } else { '.' }
                    })
                    .collect()
            })
            .collect();
        let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
        grid(&rows, r)
    }

    #[test]
    fn a_door_that_closes_lengthens_the_route_then_cuts_it() {
        let r = 0.25;
        let cfg = RouteConfig {
            clearance_m: 0.0,
            ..RouteConfig::default()
        };
        let plan = |open| {
            plan_routes(
                &two_doors(open, r),
                &[centre(2, 5, r)],
                &[centre(27, 5, r)],
                &cfg,
            )
            .unwrap()
            .routes
            .remove(0)
        };
        // Both doors open: straight through the near one, 25 cells.
        let straight = plan([true, true]).unwrap().length_m;
        assert!((straight - 25.0 * r).abs() < 1e-9, "{straight}");
        // The near door closes: round by the far one. Entering a door is straight (corners are
        // not cut): 17 straight + 8 diagonal steps.
        let round = plan([false, true]).unwrap().length_m;
        let expected = (17.0 + 8.0 * std::f64::consts::SQRT_2) * r;
        assert!((round - expected).abs() <= r, "{round} vs {expected}");
        // Both closed: the victim is behind a wall with no opening.
        assert_eq!(plan([false, false]).unwrap_err(), NoRoute::Disconnected);
    }

    #[test]
    fn straight_and_diagonal_lengths_are_exact() {
        let r = 0.25;
        let rows: Vec<String> = (0..30).map(|_| ".".repeat(40)).collect();
        let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
        let g = grid(&rows, r);
        let cfg = RouteConfig {
            clearance_m: 0.0,
            ..RouteConfig::default()
        };
        let plan = plan_routes(
            &g,
            &[centre(2, 2, r)],
            &[centre(22, 2, r), centre(12, 12, r), centre(32, 7, r)],
            &cfg,
        )
        .unwrap();
        let len = |k: usize| plan.routes[k].as_ref().unwrap().length_m;
        assert!((len(0) - 20.0 * r).abs() < 1e-9, "{}", len(0));
        assert!((len(1) - 10.0 * std::f64::consts::SQRT_2 * r).abs() < 1e-9);
        // 30 across, 5 up: 5 diagonal + 25 straight steps (octile distance).
        let octile = (25.0 + 5.0 * std::f64::consts::SQRT_2) * r;
        assert!((len(2) - octile).abs() < 1e-9, "{} vs {octile}", len(2));
        let straight = plan.routes[0].as_ref().unwrap();
        assert_eq!(
            straight.points_in_map.len(),
            2,
            "a straight route has two corners"
        );
        assert_eq!(straight.standoff_m, 0.0);
        assert_eq!(plan.entries[0].start_in_map, Some(centre(2, 2, r)));
    }

    #[test]
    fn unknown_blocks_but_does_not_inflate_and_walls_do() {
        let r = 0.1;
        // A corridor 7 cells high: walls at rows 0 and 8 of the picture, unknown on the right of a
        // free strip.
        let rows = [
            "##############################",
            "..............................",
            "..............................",
            "..............................",
            "..............................",
            "..............................",
            "...............               ",
            "##############################",
        ];
        let g = grid(&rows, r);
        // Clearance 0.3: rows 1..=3 from each wall are blocked (centres 0.1, 0.2, 0.3 away).
        let cfg = RouteConfig {
            clearance_m: 0.3,
            ..RouteConfig::default()
        };
        let win = Window::build(&g, &cfg).unwrap().unwrap();
        let pass = |i: i32, j: i32| win.is_passable(win.index_of(CellIndex::new(i, j)).unwrap());
        // Picture row 0 is j = 7 (wall), row 7 is j = 0 (wall): free rows j = 1..=6, each at most
        // 3 cells (0.3 m) from a wall, so none passes.
        for j in 1..=6 {
            assert!(!pass(5, j), "row {j}");
        }
        // With 0.2 m only the middle rows j = 3, 4 stay; the unknown cells next to j = 1 do not
        // inflate the free cells beside them.
        let cfg = RouteConfig {
            clearance_m: 0.2,
            ..RouteConfig::default()
        };
        let win = Window::build(&g, &cfg).unwrap().unwrap();
        let pass = |i: i32, j: i32| win.is_passable(win.index_of(CellIndex::new(i, j)).unwrap());
        assert!(pass(5, 3) && pass(5, 4) && !pass(5, 2) && !pass(5, 5));
        assert!(
            pass(20, 3) && pass(20, 4),
            "unknown at j = 1 does not block j = 3"
        );
        assert!(!pass(20, 1), "unknown is not passable");
    }

    #[test]
    fn victims_off_passable_space_are_reached_within_a_metre_or_not_at_all() {
        let r = 0.25;
        // A room with an internal wall; a victim in the wall, one deep in unknown space, one in
        // a closed pocket, one outside everything.
        let rows = [
            "########################",
            "#......................#",
            "#......................#",
            "#......................#",
            "#...........#..........#",
            "#...........#..........#",
            "#......................#",
            "#......................#",
            "########################",
            "                        ",
            "                        ",
            "                        ",
            "                        ",
            "#######                 ",
            "#.....#                 ",
            "#.....#                 ",
            "#.....#                 ",
            "#######                 ",
        ];
        let g = grid(&rows, r);
        let cfg = RouteConfig {
            clearance_m: 0.25,
            ..RouteConfig::default()
        };
        let h = rows.len() as i32;
        let at = |i: i32, row: i32| centre(i, h - 1 - row, r);
        let plan = plan_routes(
            &g,
            &[at(3, 4)],
            &[at(12, 4), at(12, 11), at(3, 15), at(40, 40)],
            &cfg,
        )
        .unwrap();
        let in_wall = plan.routes[0].as_ref().unwrap();
        assert!(
            in_wall.standoff_m > 0.0 && in_wall.standoff_m <= 1.0,
            "{}",
            in_wall.standoff_m
        );
        // Clearance 0.25 m = one cell: the wall's orthogonal neighbours are blocked, its diagonal
        // ones (√2 cells away) are the nearest passable cells.
        let diag = std::f64::consts::SQRT_2 * r;
        assert!(
            (in_wall.standoff_m - diag).abs() < 1e-9,
            "{}",
            in_wall.standoff_m
        );
        assert_eq!(plan.routes[1], Err(NoRoute::NotNearSearchedSpace));
        assert_eq!(plan.routes[2], Err(NoRoute::Disconnected));
        assert_eq!(plan.routes[3], Err(NoRoute::NotNearSearchedSpace));
        // No entry on passable space: every reachable-looking victim says so.
        let plan = plan_routes(&g, &[at(20, 12)], &[at(5, 5)], &cfg).unwrap();
        assert_eq!(plan.entries[0].start_in_map, None);
        assert_eq!(plan.routes[0], Err(NoRoute::NoEntry));
    }

    #[test]
    fn the_nearest_entry_serves_each_victim_and_corners_are_not_cut() {
        let r = 0.5;
        let rows = [
            "....................",
            "....................",
            "....................",
        ];
        let g = grid(&rows, r);
        let cfg = RouteConfig {
            clearance_m: 0.0,
            ..RouteConfig::default()
        };
        let plan = plan_routes(
            &g,
            &[centre(0, 1, r), centre(19, 1, r)],
            &[centre(3, 1, r), centre(17, 1, r)],
            &cfg,
        )
        .unwrap();
        assert_eq!(plan.routes[0].as_ref().unwrap().entry, 0);
        assert_eq!(plan.routes[1].as_ref().unwrap().entry, 1);
        // Picture row 0 is j = 2: (2, 2) occupied; row 1 is j = 1: (1, 1) occupied. From (2, 1)
        // to (1, 2) the diagonal would pass between them; every other diagonal here passes an
        // occupied cell too, so the route goes round by six straight steps.
        let rows = ["..#", ".#.", "..."];
        let g = grid(&rows, 1.0);
        let plan = plan_routes(&g, &[[2.5, 1.5]], &[[1.5, 2.5]], &cfg).unwrap();
        let route = plan.routes[0].as_ref().unwrap();
        assert!((route.length_m - 6.0).abs() < 1e-9, "{}", route.length_m);
    }

    #[test]
    fn bad_settings_and_empty_maps() {
        let g = BeliefGrid::new(0.25).unwrap();
        for c in [f64::NAN, -0.1, 6.0] {
            let cfg = RouteConfig {
                clearance_m: c,
                ..RouteConfig::default()
            };
            assert!(matches!(
                plan_routes(&g, &[], &[], &cfg),
                Err(RouteError::BadClearance(_))
            ));
        }
        let plan = plan_routes(&g, &[[0.0, 0.0]], &[[1.0, 1.0]], &RouteConfig::default()).unwrap();
        assert_eq!(plan.routes, vec![Err(NoRoute::NoEntry)]);
        let plan = plan_routes(
            &grid(&["...."], 0.25),
            &[[f64::NAN, 0.0]],
            &[[0.1, 0.1]],
            &RouteConfig::default(),
        )
        .unwrap();
        assert_eq!(plan.entries[0].start_in_map, None);
    }
}

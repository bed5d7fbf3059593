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
//! reported length is exact for the path found (steps counted, × 1 or √2 × resolution).
//!
//! Pure: no I/O, no threads. The station runs it on a worker thread; `benches/routes.rs` times it on a
//! 2000×2000-cell map (target ≤ 100 ms).

use crate::mapping::grid::{BeliefGrid, CellIndex, TILE_SHIFT, TILE_SIZE, TileIndex};

/// Default clearance from occupied cells, metres (`--route-clearance`).
pub const DEFAULT_CLEARANCE_M: f64 = 0.3;
/// How far from a victim (or entry) on a cell that is not passable the route may end (or start).
pub const DEFAULT_REACH_M: f64 = 1.0;
/// Largest clearance accepted, metres (beyond it no building has a passable corridor).
pub const MAX_CLEARANCE_M: f64 = 5.0;
/// Largest planning window, cells (≈ 100 MB of working memory at the peak).
pub const MAX_PLAN_CELLS: usize = 16_000_000;

/// Cost of an orthogonal step in the queue's integer units.
const ORTHO: u32 = 70;
/// Cost of a diagonal step: 99/70 = 1.41429 ≈ √2.
const DIAG: u32 = 99;
/// Buckets of the circular queue: more than the largest step cost.
const BUCKETS: usize = DIAG as usize + 1;
/// No parent (a source, or not reached).
const NO_PARENT: u8 = u8::MAX;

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
struct Window {
    /// Cell index of the window's element 0.
    min: CellIndex,
    w: usize,
    h: usize,
    resolution: f64,
    /// Per cell, row-major.
    nodes: Vec<Node>,
}

/// Everything the search needs of one cell, packed so that visiting a cell touches one cache line.
#[derive(Clone, Copy, Debug)]
struct Node {
    /// Shortest distance found, in step units (`u32::MAX`: not reached).
    dist: u32,
    /// Bit `d` set: the step `STEPS[d]` from here is allowed (target passable; for a diagonal, both
    /// cells beside it passable too).
    moves: u8,
    /// [`PASSABLE`], [`WANTED`].
    flags: u8,
    /// The step that reached this cell ([`NO_PARENT`] for sources and unreached cells).
    parent: u8,
}

/// The cell is passable.
const PASSABLE: u8 = 1;
/// The search stops once no cell carries this (victims' candidate cells).
const WANTED: u8 = 2;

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
        let mut class = vec![0u8; cells];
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
                let src = &tile.cells()[row * TILE_SIZE as usize..(row + 1) * TILE_SIZE as usize];
                let x_from = (-ti).max(0) as usize;
                let x_to = (w as i64 - ti).min(ts) as usize;
                let dst_row = y as usize * w;
                for (dx, &v) in src.iter().enumerate().take(x_to).skip(x_from) {
                    let x = (ti + dx as i64) as usize;
                    if let Some(c) = class.get_mut(dst_row + x) {
                        *c = if v < 0 {
                            1
                        } else if v > 0 {
                            2
                        } else {
                            0
                        };
                    }
                }
            }
        }
        let passable = clearance_mask(&class, w, h, k, reach);
        drop(class);
        let nodes = with_moves(&passable, w, h);
        Ok(Some(Window {
            min,
            w,
            h,
            resolution: r,
            nodes,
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
        self.nodes.get(k).is_some_and(|n| n.flags & PASSABLE != 0)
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
    /// distances and parents stay in the nodes. Returns the number of cells settled.
    fn search(&mut self, sources: &[usize], wanted: &[usize]) -> usize {
        let mut missing = 0usize;
        for &k in wanted {
            if let Some(n) = self.nodes.get_mut(k)
                && n.flags & WANTED == 0
            {
                n.flags |= WANTED;
                missing += 1;
            }
        }
        let mut buckets: Vec<Vec<u32>> = (0..BUCKETS).map(|_| Vec::new()).collect();
        let mut queued = 0usize;
        for &s in sources {
            if let Some(n) = self.nodes.get_mut(s)
                && n.dist != 0
            {
                n.dist = 0;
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
            // Everything pushed while this bucket is worked on lands in later buckets (every step
            // costs ≥ 70 < BUCKETS), so taking it whole is safe.
            for &c in &bucket {
                queued -= 1;
                let c = c as usize;
                let Some(node) = self.nodes.get_mut(c) else {
                    continue;
                };
                if node.dist != d {
                    continue;
                }
                settled += 1;
                if node.flags & WANTED != 0 {
                    node.flags &= !WANTED;
                    missing -= 1;
                    if missing == 0 {
                        break 'outer;
                    }
                }
                let mut moves = node.moves;
                while moves != 0 {
                    let dir = moves.trailing_zeros() as usize;
                    moves &= moves - 1;
                    let cost = if dir < 4 { ORTHO } else { DIAG };
                    let nd = d.saturating_add(cost);
                    let Some(nb) = offsets
                        .get(dir)
                        .and_then(|&off| usize::try_from(c as isize + off).ok())
                    else {
                        continue;
                    };
                    if let Some(n) = self.nodes.get_mut(nb)
                        && nd < n.dist
                    {
                        n.dist = nd;
                        n.parent = dir as u8;
                        if let Some(b) = buckets.get_mut(nd as usize % BUCKETS) {
                            b.push(nb as u32);
                            queued += 1;
                        }
                    }
                }
            }
            // Hand the emptied buffer back, keeping its capacity.
            bucket.clear();
            if let Some(b) = buckets.get_mut(slot) {
                *b = bucket;
            }
            d = match d.checked_add(1) {
                Some(d) => d,
                None => break,
            };
        }
        settled
    }

    fn dist(&self, k: usize) -> Option<u32> {
        self.nodes.get(k).map(|n| n.dist).filter(|&d| d != u32::MAX)
    }

    /// The path from a source to `goal` (settled), as window indices, source first.
    fn backtrack(&self, goal: usize) -> Vec<usize> {
        let w = self.w as isize;
        let mut path = vec![goal];
        let mut c = goal;
        // A path never visits a cell twice; the bound only guards against a corrupt parent.
        for _ in 0..self.nodes.len() {
            let Some(dir) = self.nodes.get(c).map(|n| n.parent) else {
                break;
            };
            let Some(&(di, dj)) = STEPS.get(usize::from(dir)) else {
                break;
            };
            let prev = c as isize - (di as isize + dj as isize * w);
            let Ok(prev) = usize::try_from(prev) else {
                break;
            };
            path.push(prev);
            c = prev;
        }
        path.reverse();
        path
    }
}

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
fn clearance_mask(class: &[u8], w: usize, h: usize, k: i64, reach: i64) -> Vec<u8> {
    let cap = u16::try_from(reach.saturating_add(1)).unwrap_or(u16::MAX);
    // Column pass: g = vertical distance (cells) to the nearest occupied cell, capped.
    let mut g = vec![cap; w * h];
    for y in 0..h {
        let row = y * w;
        for x in 0..w {
            let k = row + x;
            let v = if class.get(k) == Some(&2) {
                0
            } else if y == 0 {
                cap
            } else {
                g.get(k - w).map_or(cap, |&a| a.saturating_add(1).min(cap))
            };
            if let Some(c) = g.get_mut(k) {
                *c = v;
            }
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        let row = y * w;
        for x in 0..w {
            let k = row + x;
            let below = g.get(k + w).map_or(cap, |&a| a.saturating_add(1).min(cap));
            if let Some(c) = g.get_mut(k)
                && below < *c
            {
                *c = below;
            }
        }
    }
    // Row pass: x' with g(x') = gv blocks x' ± half[gv].
    let half: Vec<i64> = (0..=i64::from(cap))
        .map(|gv| if gv <= reach { isqrt(k - gv * gv) } else { -1 })
        .collect();
    let mut passable = vec![0u8; w * h];
    for y in 0..h {
        let row = y * w;
        let (Some(grow), Some(prow), Some(crow)) = (
            g.get(row..row + w),
            passable.get_mut(row..row + w),
            class.get(row..row + w),
        ) else {
            continue;
        };
        // Forward: the farthest right any x' ≤ x blocks.
        let mut right = i64::MIN;
        for (x, (&gv, p)) in grow.iter().zip(prow.iter_mut()).enumerate() {
            let hw = half.get(usize::from(gv)).copied().unwrap_or(-1);
            if hw >= 0 {
                right = right.max(x as i64 + hw);
            }
            // Mark "blocked" as 2 for now.
            *p = if right >= x as i64 { 2 } else { 0 };
        }
        // Backward: the farthest left any x' ≥ x blocks.
        let mut left = i64::MAX;
        for x in (0..w).rev() {
            let gv = grow.get(x).copied().unwrap_or(cap);
            let hw = half.get(usize::from(gv)).copied().unwrap_or(-1);
            if hw >= 0 {
                left = left.min(x as i64 - hw);
            }
            if let Some(p) = prow.get_mut(x) {
                let blocked = *p == 2 || left <= x as i64;
                *p = u8::from(!blocked && crow.get(x) == Some(&1));
            }
        }
    }
    passable
}

/// The nodes of a window: passability and the allowed steps of every cell. Cells on the window's
/// edge are never passable (the window has a margin), so every step stays inside.
fn with_moves(passable: &[u8], w: usize, h: usize) -> Vec<Node> {
    let mut nodes = vec![
        Node {
            dist: u32::MAX,
            moves: 0,
            flags: 0,
            parent: NO_PARENT,
        };
        w * h
    ];
    let p = |k: usize| passable.get(k).is_some_and(|&v| v == 1);
    for y in 1..h.saturating_sub(1) {
        let row = y * w;
        for x in 1..w.saturating_sub(1) {
            let k = row + x;
            if !p(k) {
                continue;
            }
            let (e, wst, n, s) = (p(k + 1), p(k - 1), p(k + w), p(k - w));
            // Bits in the order of STEPS: E, W, N, S, NE, NW, SE, SW.
            let moves = u8::from(e)
                | u8::from(wst) << 1
                | u8::from(n) << 2
                | u8::from(s) << 3
                | u8::from(e && n && p(k + w + 1)) << 4
                | u8::from(wst && n && p(k + w - 1)) << 5
                | u8::from(e && s && p(k - w + 1)) << 6
                | u8::from(wst && s && p(k - w - 1)) << 7;
            if let Some(node) = nodes.get_mut(k) {
                node.flags = PASSABLE;
                node.moves = moves;
            }
        }
    }
    nodes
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
        passable_cells: win.nodes.iter().filter(|n| n.flags & PASSABLE != 0).count(),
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

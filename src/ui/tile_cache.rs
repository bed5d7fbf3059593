//! GPU textures of a belief grid at building scale: a pyramid of levels, chunks built on demand,
//! texture memory bounded.
//!
//! The map is drawn at the pyramid level that matches the zoom ([`level_for_zoom`]: one texel
//! per 0.7–1.4 screen pixel), from chunks of 256 × 256 texels: level 0 is one cell per texel
//! (4 × 4 tiles per chunk), level `k` one texel per 2^k × 2^k cells ([`crate::mapping::pyramid`],
//! walls win over free space, so they stay visible zoomed out). So however large the map, a view
//! needs about as many texels as the screen has pixels, and only the chunks of the level drawn are
//! uploaded.
//!
//! Work per frame is bounded:
//! - **Changes**: tiles stamped after the last sync are queued; each frame brings queued tiles
//!   into the pyramid and re-colours their part of every resident chunk (one sub-region upload
//!   per chunk) for at most [`SYNC_BUDGET`]. A scan touches a few hundred tiles, well within it;
//!   opening a 100 M-cell map spreads its 24 000 tiles over a few dozen frames.
//! - **New chunks** (pan, zoom, first frame) are built nearest-first for at most
//!   [`BUILD_BUDGET`]; until then the area shows a coarse background level, kept resident, that
//!   covers the whole map in a few chunks.
//! - **Memory**: chunks not drawn recently are dropped, least recently drawn first, once the
//!   textures exceed the budget ([`DEFAULT_TEXTURE_BUDGET`]); chunks drawn in the current frame are
//!   never dropped, so the bound is the budget or what one screen needs, whichever is larger.
//!
//! Colours come from [`ColorScheme`], the same function the exports use.

use std::collections::{HashMap, HashSet, VecDeque};
use std::time::{Duration, Instant};

use egui::{Color32, ColorImage, Context, Painter, Pos2, Rect, TextureHandle, TextureOptions};

use crate::mapping::grid::{BeliefGrid, TILE_SHIFT, TILE_SIZE, TileIndex};
use crate::mapping::pyramid::{
    BLOCK_SHIFT, BLOCK_SIDE, BeliefPyramid, BlockIndex, FIRST_STORED_LEVEL, MAX_LEVEL, reduce_tile,
};
use crate::mapping::render::ColorScheme;
use crate::station::app_state::LiveLayer;
use crate::station::view::{ScreenRect, ViewTransform};

/// Texels per chunk side.
pub const CHUNK_TEXELS: usize = BLOCK_SIDE;
/// GPU bytes of one chunk texture (RGBA8).
pub const CHUNK_BYTES: usize = CHUNK_TEXELS * CHUNK_TEXELS * 4;
/// Texture memory kept per layer before chunks that are not on screen are dropped.
pub const DEFAULT_TEXTURE_BUDGET: usize = 64 << 20;
/// CPU time per frame for bringing changed tiles into the pyramid and the textures.
pub const SYNC_BUDGET: Duration = Duration::from_micros(1500);
/// CPU time per frame for building chunks that came into view.
pub const BUILD_BUDGET: Duration = Duration::from_micros(1500);

const TILE_TEXELS: usize = TILE_SIZE as usize;
const CHUNK_MASK: i32 = CHUNK_TEXELS as i32 - 1;

/// Cells stay crisp squares when zoomed in; a level is minified by at most 1.4, averaged.
const TEXTURE_OPTIONS: TextureOptions = TextureOptions {
    magnification: egui::TextureFilter::Nearest,
    minification: egui::TextureFilter::Linear,
    wrap_mode: egui::TextureWrapMode::ClampToEdge,
    mipmap_mode: None,
};

/// The pyramid level drawn at a zoom: the one whose texel is closest to a screen pixel (in
/// log scale), so a texel covers 0.7–1.4 pixels; 0 when cells are larger than that.
pub fn level_for_zoom(points_per_metre: f64, resolution: f64, pixels_per_point: f32) -> u32 {
    let cells_per_pixel = 1.0 / (resolution * points_per_metre * f64::from(pixels_per_point));
    if !(cells_per_pixel.is_finite() && cells_per_pixel > 0.0) {
        return 0;
    }
    cells_per_pixel
        .log2()
        .round()
        .clamp(0.0, f64::from(MAX_LEVEL)) as u32
}

/// A chunk: texels `x ∈ [256·cx, 256·cx + 256)`, `y` likewise, of pyramid level `level`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
struct ChunkKey {
    level: u32,
    cx: i32,
    cy: i32,
}

impl ChunkKey {
    /// The chunk of `level` holding tile `t`, and the tile's texels in it (half-open).
    fn of_tile(level: u32, t: TileIndex) -> (Self, TexelRect) {
        let (x0, y0) = (t.tx << TILE_SHIFT, t.ty << TILE_SHIFT);
        let (lx, ly) = (x0 >> level, y0 >> level);
        let (hx, hy) = ((x0 + TILE_SIZE - 1) >> level, (y0 + TILE_SIZE - 1) >> level);
        let key = Self {
            level,
            cx: lx >> BLOCK_SHIFT,
            cy: ly >> BLOCK_SHIFT,
        };
        let rect = TexelRect {
            x0: lx & CHUNK_MASK,
            y0: ly & CHUNK_MASK,
            x1: (hx & CHUNK_MASK) + 1,
            y1: (hy & CHUNK_MASK) + 1,
        };
        (key, rect)
    }

    /// Map-frame extent `[min_x, min_y, max_x, max_y]` in metres.
    fn extent_m(self, resolution: f64) -> [f64; 4] {
        let side = (CHUNK_TEXELS as f64) * f64::from(1u32 << self.level) * resolution;
        let (x, y) = (f64::from(self.cx) * side, f64::from(self.cy) * side);
        [x, y, x + side, y + side]
    }

    /// The tiles under this chunk (levels 0 and 1 only): first tile and tiles per side.
    fn tiles(self) -> (TileIndex, i32) {
        let per_side = (CHUNK_TEXELS as i32 >> TILE_SHIFT) << self.level;
        (
            TileIndex {
                tx: self.cx * per_side,
                ty: self.cy * per_side,
            },
            per_side,
        )
    }
}

/// Texels of a chunk, half-open, `y` up (map orientation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct TexelRect {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

impl TexelRect {
    const FULL: Self = Self {
        x0: 0,
        y0: 0,
        x1: CHUNK_TEXELS as i32,
        y1: CHUNK_TEXELS as i32,
    };

    fn union(self, o: Self) -> Self {
        Self {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }

    fn width(self) -> usize {
        (self.x1 - self.x0).max(0) as usize
    }

    fn height(self) -> usize {
        (self.y1 - self.y0).max(0) as usize
    }
}

struct Chunk {
    texture: TextureHandle,
    last_drawn: u64,
    dirty: Option<TexelRect>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct CacheKey {
    generation: u64,
    scheme: ColorScheme,
    max_belief: i16,
    resolution: f64,
}

/// Counters for the status bar and the benchmark.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TileCacheStats {
    /// Tiles brought into the pyramid and the textures by the last [`TileCache::sync`].
    pub tiles_uploaded_last_sync: usize,
    /// Tiles brought in since the cache was (re)built.
    pub tiles_uploaded_total: u64,
    /// Changed tiles still queued (a large map being opened).
    pub tiles_pending: usize,
    /// Texels uploaded by the last sync and paint (re-coloured regions and new chunks).
    pub texels_uploaded_last_frame: usize,
    /// Chunk textures alive.
    pub chunks: usize,
    /// Chunks drawn by the last paint (background included).
    pub chunks_drawn: usize,
    /// Chunks built by the last paint.
    pub chunks_built_last_paint: usize,
    /// Visible chunks still waiting to be built after the last paint.
    pub chunks_waiting: usize,
    /// Pyramid level drawn by the last paint.
    pub level: u32,
    /// GPU texture bytes held (chunks × 256 KiB).
    pub texture_bytes: usize,
    /// Most texture bytes held at once since the cache was (re)built.
    pub texture_bytes_peak: usize,
    /// CPU bytes of the pyramid.
    pub pyramid_bytes: usize,
}

/// The textures of one map layer.
pub struct TileCache {
    key: Option<CacheKey>,
    synced_version: u64,
    pyramid: BeliefPyramid,
    pending: VecDeque<TileIndex>,
    queued: HashSet<TileIndex>,
    /// Bounding box of the grid's tiles, inclusive.
    tile_bounds: Option<(TileIndex, TileIndex)>,
    chunks: HashMap<ChunkKey, Chunk>,
    lut: Vec<Color32>,
    frame: u64,
    budget: usize,
    stats: TileCacheStats,
}

impl Default for TileCache {
    fn default() -> Self {
        Self::new()
    }
}

impl TileCache {
    /// An empty cache with the default texture budget.
    pub fn new() -> Self {
        Self::with_budget(DEFAULT_TEXTURE_BUDGET)
    }

    /// An empty cache that keeps at most `bytes` of textures beyond what the screen shows.
    pub fn with_budget(bytes: usize) -> Self {
        Self {
            key: None,
            synced_version: 0,
            pyramid: BeliefPyramid::new(),
            pending: VecDeque::new(),
            queued: HashSet::new(),
            tile_bounds: None,
            chunks: HashMap::new(),
            lut: Vec::new(),
            frame: 0,
            budget: bytes,
            stats: TileCacheStats::default(),
        }
    }

    /// Counters.
    pub fn stats(&self) -> TileCacheStats {
        self.stats
    }

    /// Queues the tiles of `layer` changed since the last call and brings as many queued tiles as
    /// [`SYNC_BUDGET`] allows into the pyramid and the resident chunks. A new grid generation,
    /// scheme or bound starts over. Returns the number of tiles brought in.
    pub fn sync(&mut self, _ctx: &Context, layer: &LiveLayer, scheme: ColorScheme) -> usize {
        let key = CacheKey {
            generation: layer.generation,
            scheme,
            max_belief: layer.max_belief,
            resolution: layer.grid.resolution(),
        };
        if self.key != Some(key) {
            self.chunks.clear();
            self.pyramid.clear();
            self.pending.clear();
            self.queued.clear();
            self.tile_bounds = None;
            self.synced_version = 0;
            self.stats = TileCacheStats::default();
            self.lut = build_lut(scheme, layer.max_belief);
            self.key = Some(key);
        }
        let grid = &layer.grid;
        if grid.version() != self.synced_version {
            let since = self.synced_version;
            for tile in grid.tiles().filter(|t| t.version() > since) {
                let t = tile.index();
                if self.queued.insert(t) {
                    self.pending.push_back(t);
                }
                self.tile_bounds = Some(match self.tile_bounds {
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
            self.synced_version = grid.version();
        }
        let started = Instant::now();
        let mut done = 0;
        while let Some(t) = self.pending.pop_front() {
            self.queued.remove(&t);
            if let Some(tile) = grid.tile(t) {
                self.pyramid.update_tile(tile);
            }
            for level in 0..=MAX_LEVEL {
                let (key, rect) = ChunkKey::of_tile(level, t);
                if let Some(chunk) = self.chunks.get_mut(&key) {
                    chunk.dirty = Some(chunk.dirty.map_or(rect, |d| d.union(rect)));
                }
            }
            done += 1;
            if done % 32 == 0 && started.elapsed() >= SYNC_BUDGET {
                break;
            }
        }
        let mut texels = 0;
        let dirty: Vec<(ChunkKey, TexelRect)> = self
            .chunks
            .iter_mut()
            .filter_map(|(k, c)| c.dirty.take().map(|d| (*k, d)))
            .collect();
        // A changed chunk not drawn in the last frame is dropped rather than re-coloured: the
        // work stays proportional to what is on screen, and it is rebuilt if it comes back.
        let background = self.tile_bounds.map(background_level);
        for (key, rect) in dirty {
            let drawn = self
                .chunks
                .get(&key)
                .is_some_and(|c| c.last_drawn >= self.frame);
            if !drawn && Some(key.level) != background {
                self.chunks.remove(&key);
                continue;
            }
            let image = self.image(grid, key, rect);
            texels += rect.width() * rect.height();
            if let Some(chunk) = self.chunks.get_mut(&key) {
                let top = CHUNK_TEXELS - rect.y1 as usize;
                chunk
                    .texture
                    .set_partial([rect.x0 as usize, top], image, TEXTURE_OPTIONS);
            }
        }
        self.stats.tiles_uploaded_last_sync = done;
        self.stats.tiles_uploaded_total += done as u64;
        self.stats.tiles_pending = self.pending.len();
        self.stats.texels_uploaded_last_frame = texels;
        self.stats.pyramid_bytes = self.pyramid.memory_bytes();
        done
    }

    /// Draws the part of the layer in view: the background level first, then the chunks of the
    /// level for this zoom, building missing ones nearest-first within [`BUILD_BUDGET`].
    pub fn paint(
        &mut self,
        painter: &Painter,
        layer: &LiveLayer,
        view: &ViewTransform,
        viewport: &ScreenRect,
    ) {
        self.frame += 1;
        self.stats.chunks_drawn = 0;
        self.stats.chunks_built_last_paint = 0;
        self.stats.chunks_waiting = 0;
        let (Some(key), Some(bounds)) = (self.key, self.tile_bounds) else {
            return;
        };
        let res = key.resolution;
        let ctx = painter.ctx().clone();
        let level = level_for_zoom(view.points_per_metre, res, ctx.pixels_per_point());
        self.stats.level = level;
        let visible = view.visible_map_box(viewport);
        let background = level.max(background_level(bounds));

        let mut drawn: Vec<ChunkKey> = Vec::new();
        // The background: a few chunks covering the whole map, always kept, built at once.
        for key in chunks_over(bounds, background, None, res) {
            if self.has_data(&layer.grid, key) && self.ensure(&ctx, &layer.grid, key) {
                drawn.push(key);
            }
        }
        if level < background {
            let mut missing = Vec::new();
            for key in chunks_over(bounds, level, Some(&visible), res) {
                if self.chunks.contains_key(&key) {
                    drawn.push(key);
                } else if self.has_data(&layer.grid, key) {
                    missing.push(key);
                }
            }
            // Nearest to the centre of the view first.
            let centre = [
                (visible.min[0] + visible.max[0]) / 2.0,
                (visible.min[1] + visible.max[1]) / 2.0,
            ];
            let dist = |k: &ChunkKey| {
                let e = k.extent_m(res);
                let (x, y) = ((e[0] + e[2]) / 2.0, (e[1] + e[3]) / 2.0);
                (x - centre[0]).powi(2) + (y - centre[1]).powi(2)
            };
            missing.sort_by(|a, b| dist(a).total_cmp(&dist(b)));
            let started = Instant::now();
            for (k, key) in missing.iter().enumerate() {
                if k > 0 && started.elapsed() >= BUILD_BUDGET {
                    self.stats.chunks_waiting = missing.len() - k;
                    ctx.request_repaint();
                    break;
                }
                if self.ensure(&ctx, &layer.grid, *key) {
                    drawn.push(*key);
                }
            }
        }
        let uv = Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0));
        for key in &drawn {
            let Some(chunk) = self.chunks.get_mut(key) else {
                continue;
            };
            chunk.last_drawn = self.frame;
            let e = key.extent_m(res);
            if e[2] < visible.min[0]
                || e[0] > visible.max[0]
                || e[3] < visible.min[1]
                || e[1] > visible.max[1]
            {
                continue;
            }
            let top_left = view.screen_from_map(viewport, [e[0], e[3]]);
            let bottom_right = view.screen_from_map(viewport, [e[2], e[1]]);
            let rect = Rect::from_min_max(
                Pos2::new(top_left[0] as f32, top_left[1] as f32),
                Pos2::new(bottom_right[0] as f32, bottom_right[1] as f32),
            );
            painter.image(chunk.texture.id(), rect, uv, Color32::WHITE);
            self.stats.chunks_drawn += 1;
        }
        self.evict(background);
        self.stats.chunks = self.chunks.len();
        self.stats.texture_bytes = self.chunks.len() * CHUNK_BYTES;
        self.stats.texture_bytes_peak = self.stats.texture_bytes_peak.max(self.stats.texture_bytes);
    }

    /// Drops the least recently drawn chunks beyond the budget; never the background level or a
    /// chunk drawn in this frame.
    fn evict(&mut self, background: u32) {
        let budget_chunks = self.budget / CHUNK_BYTES;
        if self.chunks.len() <= budget_chunks {
            return;
        }
        let mut old: Vec<(u64, ChunkKey)> = self
            .chunks
            .iter()
            .filter(|(k, c)| c.last_drawn < self.frame && k.level != background)
            .map(|(k, c)| (c.last_drawn, *k))
            .collect();
        old.sort_unstable_by_key(|(t, _)| *t);
        let excess = self.chunks.len() - budget_chunks;
        for (_, key) in old.into_iter().take(excess) {
            self.chunks.remove(&key);
        }
    }

    /// Whether any cell under the chunk is stored (levels 0 and 1: a tile; coarser: a block).
    fn has_data(&self, grid: &BeliefGrid, key: ChunkKey) -> bool {
        if key.level >= FIRST_STORED_LEVEL {
            return self
                .pyramid
                .block(
                    key.level,
                    BlockIndex {
                        bx: key.cx,
                        by: key.cy,
                    },
                )
                .is_some();
        }
        let (first, n) = key.tiles();
        (0..n).any(|dy| {
            (0..n).any(|dx| {
                grid.tile(TileIndex {
                    tx: first.tx + dx,
                    ty: first.ty + dy,
                })
                .is_some()
            })
        })
    }

    /// Makes sure the chunk has a texture (building it now); false if it cannot be made.
    fn ensure(&mut self, ctx: &Context, grid: &BeliefGrid, key: ChunkKey) -> bool {
        if self.chunks.contains_key(&key) {
            return true;
        }
        let image = self.image(grid, key, TexelRect::FULL);
        let texture = ctx.load_texture(
            format!("map-L{}-{}-{}", key.level, key.cx, key.cy),
            image,
            TEXTURE_OPTIONS,
        );
        self.chunks.insert(
            key,
            Chunk {
                texture,
                last_drawn: self.frame,
                dirty: None,
            },
        );
        self.stats.chunks_built_last_paint += 1;
        self.stats.texels_uploaded_last_frame += CHUNK_TEXELS * CHUNK_TEXELS;
        true
    }

    /// The colours of `rect` of a chunk, image row 0 = the rect's top (highest `y`).
    fn image(&self, grid: &BeliefGrid, key: ChunkKey, rect: TexelRect) -> ColorImage {
        let (w, h) = (rect.width(), rect.height());
        let mut beliefs = vec![0i16; w * h];
        self.beliefs(grid, key, rect, &mut beliefs);
        let max = (self.lut.len() / 2) as i32;
        let mut pixels = vec![Color32::BLACK; w * h];
        for (r, row) in beliefs.chunks_exact(w.max(1)).enumerate() {
            let image_row = h - 1 - r;
            if let Some(out) = pixels.get_mut(image_row * w..(image_row + 1) * w) {
                for (px, &b) in out.iter_mut().zip(row) {
                    let k = (i32::from(b).clamp(-max, max) + max) as usize;
                    *px = self.lut.get(k).copied().unwrap_or(Color32::BLACK);
                }
            }
        }
        ColorImage::new([w, h], pixels)
    }

    /// The beliefs of `rect` of a chunk into `out` (row-major, row 0 = lowest `y`).
    fn beliefs(&self, grid: &BeliefGrid, key: ChunkKey, rect: TexelRect, out: &mut [i16]) {
        let w = rect.width();
        if key.level >= FIRST_STORED_LEVEL {
            let Some(block) = self.pyramid.block(
                key.level,
                BlockIndex {
                    bx: key.cx,
                    by: key.cy,
                },
            ) else {
                return;
            };
            for (r, y) in (rect.y0..rect.y1).enumerate() {
                let start = y as usize * CHUNK_TEXELS + rect.x0 as usize;
                if let (Some(src), Some(dst)) =
                    (block.get(start..start + w), out.get_mut(r * w..(r + 1) * w))
                {
                    dst.copy_from_slice(src);
                }
            }
            return;
        }
        // Levels 0 and 1: from the tiles under the rect.
        let shift = key.level;
        let tile_texels = (TILE_TEXELS >> shift) as i32;
        let (first, _) = key.tiles();
        let mut reduced = [0i16; TILE_TEXELS * TILE_TEXELS / 4];
        for ty in rect.y0 / tile_texels..(rect.y1 + tile_texels - 1) / tile_texels {
            for tx in rect.x0 / tile_texels..(rect.x1 + tile_texels - 1) / tile_texels {
                let Some(tile) = grid.tile(TileIndex {
                    tx: first.tx + tx,
                    ty: first.ty + ty,
                }) else {
                    continue;
                };
                let src: &[i16] = if shift == 0 {
                    tile.cells()
                } else {
                    reduce_tile(tile.cells(), shift, &mut reduced, tile_texels as usize);
                    &reduced
                };
                // The tile's texels [tx·n, tx·n + n) clipped to the rect.
                let (bx, by) = (tx * tile_texels, ty * tile_texels);
                let (x0, x1) = (rect.x0.max(bx), rect.x1.min(bx + tile_texels));
                let (y0, y1) = (rect.y0.max(by), rect.y1.min(by + tile_texels));
                let n = (x1 - x0).max(0) as usize;
                for y in y0..y1 {
                    let s = ((y - by) * tile_texels + (x0 - bx)) as usize;
                    let d = ((y - rect.y0) as usize) * w + (x0 - rect.x0) as usize;
                    if let (Some(src), Some(dst)) = (src.get(s..s + n), out.get_mut(d..d + n)) {
                        dst.copy_from_slice(src);
                    }
                }
            }
        }
    }

    #[cfg(test)]
    fn color_of(&self, belief: i16) -> Color32 {
        let max = self.lut.len() / 2;
        let k = (i32::from(belief).clamp(-(max as i32), max as i32) + max as i32) as usize;
        self.lut.get(k).copied().unwrap_or(Color32::BLACK)
    }
}

/// The coarsest level worth a background: the smallest at which the map spans at most two
/// chunks per side (so at most 3 × 3 chunks whatever its size), at least [`FIRST_STORED_LEVEL`].
fn background_level(bounds: (TileIndex, TileIndex)) -> u32 {
    let (lo, hi) = bounds;
    let span_cells = (i64::from(hi.tx - lo.tx).max(i64::from(hi.ty - lo.ty)) + 1) << TILE_SHIFT;
    (FIRST_STORED_LEVEL..=MAX_LEVEL)
        .find(|&l| span_cells <= (2 * CHUNK_TEXELS as i64) << l)
        .unwrap_or(MAX_LEVEL)
}

/// The chunks of `level` over the tile bounds, clipped to `visible` (a map box) when given.
fn chunks_over(
    bounds: (TileIndex, TileIndex),
    level: u32,
    visible: Option<&crate::station::view::MapBox>,
    resolution: f64,
) -> Vec<ChunkKey> {
    let (lo, hi) = bounds;
    let shift = BLOCK_SHIFT + level;
    let cell_lo = (lo.tx << TILE_SHIFT, lo.ty << TILE_SHIFT);
    let cell_hi = (
        (hi.tx << TILE_SHIFT) + TILE_SIZE - 1,
        (hi.ty << TILE_SHIFT) + TILE_SIZE - 1,
    );
    let (mut cx0, mut cy0) = (cell_lo.0 >> shift, cell_lo.1 >> shift);
    let (mut cx1, mut cy1) = (cell_hi.0 >> shift, cell_hi.1 >> shift);
    if let Some(v) = visible {
        let side = (CHUNK_TEXELS as f64) * f64::from(1u32 << level) * resolution;
        let clamp = |m: f64| (m / side).floor().clamp(-1e9, 1e9) as i32;
        cx0 = cx0.max(clamp(v.min[0]));
        cy0 = cy0.max(clamp(v.min[1]));
        cx1 = cx1.min(clamp(v.max[0]));
        cy1 = cy1.min(clamp(v.max[1]));
    }
    let mut out = Vec::new();
    for cy in cy0..=cy1 {
        for cx in cx0..=cx1 {
            out.push(ChunkKey { level, cx, cy });
        }
    }
    out
}

/// Colour of every belief in `-max..=max` (beyond the bound the colours saturate, exactly as
/// [`ColorScheme::color`] does).
fn build_lut(scheme: ColorScheme, max_belief: i16) -> Vec<Color32> {
    let max = i32::from(max_belief.max(1));
    (-max..=max)
        .map(|b| {
            let [r, g, bl] = scheme.color(b as i16, max_belief);
            Color32::from_rgb(r, g, bl)
        })
        .collect()
}

/// Tile caches of several layers, keyed by (robot id, layer name). Caches of layers not drawn for a
/// while are dropped, freeing their textures.
#[derive(Default)]
pub struct TileCaches {
    caches: HashMap<(String, String), (TileCache, u64)>,
    frame: u64,
}

/// Frames a cache survives without being drawn (about a minute at 60 fps): switching back and forth
/// between robots stays instant, forgotten layers give their memory back.
const KEEP_FRAMES: u64 = 3600;

impl TileCaches {
    /// The cache of a layer, created if missing.
    pub fn get(&mut self, robot: &str, layer: &str) -> &mut TileCache {
        let frame = self.frame;
        let entry = self
            .caches
            .entry((robot.to_string(), layer.to_string()))
            .or_insert_with(|| (TileCache::new(), frame));
        entry.1 = frame;
        &mut entry.0
    }

    /// Ends a frame: drops caches unused for a long time.
    pub fn end_frame(&mut self) {
        self.frame += 1;
        let frame = self.frame;
        self.caches
            .retain(|_, (_, used)| frame - *used <= KEEP_FRAMES);
    }

    /// Number of live caches.
    pub fn len(&self) -> usize {
        self.caches.len()
    }

    /// True when there is none.
    pub fn is_empty(&self) -> bool {
        self.caches.is_empty()
    }

    /// GPU texture bytes held by all caches.
    pub fn texture_bytes(&self) -> usize {
        self.caches
            .values()
            .map(|(c, _)| c.stats().texture_bytes)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::{BeliefGrid, CellIndex};
    use crate::mapping::pyramid::coarse;
    use crate::session::LayerSource;

    fn coarse_of(values: impl IntoIterator<Item = i16>) -> i16 {
        values.into_iter().reduce(coarse).unwrap_or(0)
    }

    #[test]
    fn lut_matches_the_shared_colour_function() {
        let lut = build_lut(ColorScheme::Seed, 250);
        assert_eq!(lut.len(), 501);
        let mut cache = TileCache::new();
        cache.lut = lut;
        for b in [-300i16, -250, -125, -1, 0, 1, 77, 250, i16::MAX, i16::MIN] {
            let [r, g, bl] = ColorScheme::Seed.color(b, 250);
            assert_eq!(cache.color_of(b), Color32::from_rgb(r, g, bl), "belief {b}");
        }
    }

    #[test]
    fn level_follows_the_zoom() {
        // 5 cm cells: 20 px per metre is one cell per pixel.
        assert_eq!(level_for_zoom(20.0, 0.05, 1.0), 0);
        assert_eq!(level_for_zoom(400.0, 0.05, 1.0), 0, "zoomed in");
        assert_eq!(level_for_zoom(10.0, 0.05, 1.0), 1);
        assert_eq!(level_for_zoom(20.0, 0.05, 2.0), 0, "hi-dpi: more pixels");
        assert_eq!(level_for_zoom(20.0 / 64.0, 0.05, 1.0), 6);
        assert_eq!(level_for_zoom(1e-9, 0.05, 1.0), MAX_LEVEL);
        assert_eq!(level_for_zoom(0.0, 0.05, 1.0), 0);
    }

    #[test]
    fn tiles_map_to_their_chunk_and_texels_at_every_level() {
        let t = TileIndex { tx: -1, ty: 5 };
        let (k, r) = ChunkKey::of_tile(0, t);
        assert_eq!((k.cx, k.cy), (-1, 1));
        assert_eq!(
            r,
            TexelRect {
                x0: 192,
                y0: 64,
                x1: 256,
                y1: 128
            }
        );
        let (k, r) = ChunkKey::of_tile(1, t);
        assert_eq!((k.cx, k.cy), (-1, 0));
        assert_eq!(
            r,
            TexelRect {
                x0: 224,
                y0: 160,
                x1: 256,
                y1: 192
            }
        );
        let (k, r) = ChunkKey::of_tile(9, t);
        assert_eq!((k.cx, k.cy), (-1, 0));
        assert_eq!(r.width() * r.height(), 1);
    }

    #[test]
    fn background_covers_the_map_in_few_chunks() {
        let b = (TileIndex { tx: -10, ty: -3 }, TileIndex { tx: 150, ty: 40 });
        let l = background_level(b);
        let n = chunks_over(b, l, None, 0.05).len();
        assert!(n <= 9, "{n} background chunks at level {l}");
        assert!(l >= FIRST_STORED_LEVEL);
    }

    fn layer_with(cells: &[(i32, i32, i16)]) -> LiveLayer {
        let mut g = BeliefGrid::new(0.05).unwrap();
        for &(i, j, v) in cells {
            g.set(CellIndex::new(i, j), v);
        }
        LiveLayer::new("t", LayerSource::Fallback, 250, g)
    }

    #[test]
    fn only_changed_tiles_are_synced() {
        let ctx = Context::default();
        // Three tiles, two of them in the same chunk, one far away (negative indices).
        let mut layer = layer_with(&[(0, 0, 250), (70, 3, -250), (-2000, -900, 100)]);
        let mut cache = TileCache::new();
        assert_eq!(cache.sync(&ctx, &layer, ColorScheme::Seed), 3);
        assert_eq!(
            cache.sync(&ctx, &layer, ColorScheme::Seed),
            0,
            "nothing changed"
        );
        layer.grid.set(CellIndex::new(1, 1), 5);
        assert_eq!(
            cache.sync(&ctx, &layer, ColorScheme::Seed),
            1,
            "one tile changed"
        );
        // A scheme switch starts over.
        assert_eq!(cache.sync(&ctx, &layer, ColorScheme::Robocup), 3);
        // So does a replaced grid.
        let grid = layer.grid.clone();
        layer.replace_grid(grid);
        assert_eq!(cache.sync(&ctx, &layer, ColorScheme::Robocup), 3);
    }

    #[test]
    fn level_zero_and_one_texels_come_from_the_cells() {
        let layer = layer_with(&[
            (0, 0, 250),
            (63, 63, -250),
            (64, 0, -40),
            (65, 1, 30),
            (-1, -1, -7),
        ]);
        let mut cache = TileCache::new();
        cache.sync(&Context::default(), &layer, ColorScheme::Seed);
        let key0 = ChunkKey {
            level: 0,
            cx: 0,
            cy: 0,
        };
        let mut b = vec![0i16; 256 * 256];
        cache.beliefs(&layer.grid, key0, TexelRect::FULL, &mut b);
        assert_eq!(
            (b[0], b[63 * 256 + 63], b[64], b[256 + 65]),
            (250, -250, -40, 30)
        );
        let key1 = ChunkKey {
            level: 1,
            cx: 0,
            cy: 0,
        };
        cache.beliefs(&layer.grid, key1, TexelRect::FULL, &mut b);
        assert_eq!(b[0], 250);
        assert_eq!(b[32], coarse_of([-40, 0, 0, 30]), "a wall wins");
        assert_eq!(b[31 * 256 + 31], -250);
        // Image rows are flipped: the top row is the highest y.
        let img = cache.image(
            &layer.grid,
            key0,
            TexelRect {
                x0: 0,
                y0: 0,
                x1: 2,
                y1: 64,
            },
        );
        assert_eq!(
            img.pixels[63 * 2],
            Color32::from_rgb(255, 0, 0),
            "bottom-left = last row"
        );
        // Negative chunk.
        let keyn = ChunkKey {
            level: 0,
            cx: -1,
            cy: -1,
        };
        cache.beliefs(&layer.grid, keyn, TexelRect::FULL, &mut b);
        assert_eq!(b[255 * 256 + 255], -7);
    }

    /// A sub-region upload: where in the texture, and the pixels.
    type PartialUpload = ([usize; 2], std::sync::Arc<ColorImage>);

    /// Runs frames of one layer's cache through a real egui context, as the map view does.
    struct Harness {
        ctx: Context,
        viewport: ScreenRect,
        frame: u64,
    }

    impl Harness {
        fn new(w: f64, h: f64) -> Self {
            Self {
                ctx: Context::default(),
                viewport: ScreenRect::new([0.0, 0.0], [w, h]),
                frame: 0,
            }
        }

        /// One frame; returns the texture changes it sent to the GPU: the partial uploads, as
        /// (position, image), and the number of changes of any kind.
        fn frame(
            &mut self,
            cache: &mut TileCache,
            layer: &LiveLayer,
            view: &ViewTransform,
        ) -> (Vec<PartialUpload>, usize) {
            self.frame += 1;
            let size = egui::vec2(self.viewport.width() as f32, self.viewport.height() as f32);
            let input = egui::RawInput {
                screen_rect: Some(Rect::from_min_size(Pos2::ZERO, size)),
                time: Some(self.frame as f64 / 60.0),
                ..Default::default()
            };
            let viewport = self.viewport;
            let mut delta = self
                .ctx
                .run_ui(input, |ui| {
                    cache.sync(ui.ctx(), layer, ColorScheme::Seed);
                    cache.paint(ui.painter(), layer, view, &viewport);
                })
                .textures_delta;
            let count = delta.set.values().map(|d| d.len()).sum::<usize>() + delta.free.len();
            let partial = delta
                .set
                .values()
                .flatten()
                .filter_map(|d| {
                    let egui::ImageData::Color(img) = &d.image;
                    d.pos.map(|p| (p, img.clone()))
                })
                .collect();
            // No GPU here: the changes are looked at, not applied.
            delta.clear();
            (partial, count)
        }

        /// Frames until nothing is queued or waiting (at most `max`); returns the frames run.
        fn settle(
            &mut self,
            cache: &mut TileCache,
            layer: &LiveLayer,
            view: &ViewTransform,
            max: usize,
        ) -> usize {
            for n in 1..=max {
                let _ = self.frame(cache, layer, view);
                let s = cache.stats();
                if s.tiles_pending == 0 && s.chunks_waiting == 0 {
                    return n;
                }
            }
            panic!("not settled after {max} frames: {:?}", cache.stats());
        }
    }

    fn view_at(centre: [f64; 2], points_per_metre: f64) -> ViewTransform {
        let mut v = ViewTransform {
            points_per_metre,
            ..ViewTransform::default()
        };
        v.center_on(centre);
        v
    }

    #[test]
    fn a_change_recolours_only_its_part_of_the_drawn_chunks() {
        let mut layer = layer_with(&[(0, 0, -100), (200, 200, -100)]);
        let mut cache = TileCache::new();
        let mut h = Harness::new(800.0, 600.0);
        // 20 points per metre at 5 cm: one cell per pixel, level 0.
        let view = view_at([5.0, 5.0], 20.0);
        h.settle(&mut cache, &layer, &view, 50);
        assert_eq!(cache.stats().level, 0);
        assert!(cache.stats().chunks_drawn >= 2, "{:?}", cache.stats());

        layer.grid.set(CellIndex::new(5, 5), 250);
        let (uploads, count) = h.frame(&mut cache, &layer, &view);
        assert_eq!(cache.stats().tiles_uploaded_last_sync, 1);
        let red = cache.color_of(250);
        // The level-0 chunk: the tile's 64 × 64 texels, top row = highest y.
        let (pos, img) = uploads
            .iter()
            .find(|(_, img)| img.size == [64, 64])
            .expect("a 64 x 64 upload of the changed tile");
        assert_eq!(*pos, [0, CHUNK_TEXELS - 64]);
        assert_eq!(img.pixels[(63 - 5) * 64 + 5], red);
        assert_eq!(img.pixels[(63 - 6) * 64 + 5], cache.color_of(0));
        // The background level (2: 4 × 4 cells per texel): the tile's 16 × 16 texels.
        let (pos, img) = uploads
            .iter()
            .find(|(_, img)| img.size == [16, 16])
            .expect("a 16 x 16 upload in the background level");
        assert_eq!(*pos, [0, CHUNK_TEXELS - 16]);
        assert_eq!(
            img.pixels[(15 - 1) * 16 + 1],
            red,
            "the wall wins in its texel"
        );
        assert_eq!(img.pixels[15 * 16], cache.color_of(-100));
        assert_eq!(count, 2, "nothing else is uploaded");
        // Nothing changed: nothing uploaded.
        assert_eq!(h.frame(&mut cache, &layer, &view).1, 0);
    }

    #[test]
    fn zoomed_out_a_building_needs_few_chunks_of_a_coarse_level() {
        // The corners of a 10 000 × 10 000-cell map (500 m at 5 cm), a wall in free space.
        let mut cells = vec![
            (0, 0, -50),
            (9999, 9999, -50),
            (0, 9999, -50),
            (9999, 0, -50),
        ];
        for i in 4990..5010 {
            cells.push((i, 5000, -200));
        }
        cells.push((5000, 5001, 250));
        let layer = layer_with(&cells);
        let mut cache = TileCache::new();
        let mut h = Harness::new(800.0, 600.0);
        let bounds = crate::station::view::MapBox {
            min: [0.0, 0.0],
            max: [500.0, 500.0],
        };
        let view = ViewTransform::fit(&h.viewport, bounds, 0.0);
        h.settle(&mut cache, &layer, &view, 100);
        let s = cache.stats();
        let level = level_for_zoom(view.points_per_metre, 0.05, 1.0);
        assert_eq!(s.level, level);
        assert!(level >= 4, "level {level}");
        // One texel per screen pixel or so: a handful of 256 x 256 chunks, whatever the map size.
        assert!(s.chunks <= 16, "{s:?}");
        assert!(s.texture_bytes <= 16 * CHUNK_BYTES, "{s:?}");
        // The 5 cm wall is still there at 2^level cells per texel.
        let x = 5000 >> level;
        let key = ChunkKey {
            level,
            cx: x >> BLOCK_SHIFT,
            cy: x >> BLOCK_SHIFT,
        };
        let mut b = vec![0i16; CHUNK_TEXELS * CHUNK_TEXELS];
        cache.beliefs(&layer.grid, key, TexelRect::FULL, &mut b);
        let at = ((5001 >> level) & CHUNK_MASK) as usize * CHUNK_TEXELS + (x & CHUNK_MASK) as usize;
        assert_eq!(b[at], 250);
    }

    #[test]
    fn texture_memory_stays_within_the_budget_while_panning() {
        // 32 x 32 tiles (2048 cells, 102 m): 64 level-0 chunks in all.
        let mut g = BeliefGrid::new(0.05).unwrap();
        let v = g.begin_change();
        for ty in 0..32 {
            for tx in 0..32 {
                let cells = g.tile_cells_mut(TileIndex { tx, ty }, v).unwrap();
                for (k, c) in cells.iter_mut().enumerate() {
                    *c = if k % 61 == 0 { 200 } else { -80 };
                }
            }
        }
        let layer = LiveLayer::new("t", LayerSource::Fallback, 250, g);
        let budget_chunks = 4;
        let mut cache = TileCache::with_budget(budget_chunks * CHUNK_BYTES);
        let mut h = Harness::new(300.0, 300.0);
        // A 300-pixel view spans at most 3 x 3 level-0 chunks; the background (level 2) is 2 x 2.
        let bound = budget_chunks.max(9 + 4);
        let mut seen = HashSet::new();
        for row in 0..8 {
            for col in 0..8 {
                let centre = [(col as f64 + 0.5) * 12.8, (row as f64 + 0.5) * 12.8];
                let view = view_at(centre, 20.0);
                h.settle(&mut cache, &layer, &view, 200);
                let s = cache.stats();
                assert_eq!(s.level, 0);
                assert!(s.chunks <= bound, "{s:?} at {centre:?}");
                assert!(s.texture_bytes_peak <= bound * CHUNK_BYTES, "{s:?}");
                seen.extend(cache.chunks.keys().filter(|k| k.level == 0).copied());
            }
        }
        assert_eq!(seen.len(), 64, "every chunk was shown at some point");
        assert!(cache.stats().chunks < 64, "old chunks were dropped");
    }
}

//! GPU textures of a belief grid, updated incrementally.
//!
//! The grid is cut into chunks of 8×8 tiles (512×512 cells); each chunk is one 512×512 texture, far
//! below any GPU's texture size limit, so maps of any size work. Each frame only the tiles whose
//! version stamp is newer than the last sync are recoloured and uploaded, as 64×64 sub-region
//! updates of their chunk's texture: a frame in which a scan arrives uploads a handful of tiles,
//! never the whole map. Drawing is one textured rectangle per visible chunk.
//!
//! Colours come from [`ColorScheme`], the same function the exports use.

use std::collections::HashMap;

use egui::{Color32, ColorImage, Context, Painter, Pos2, Rect, TextureHandle, TextureOptions};

use crate::mapping::grid::{TILE_SIZE, TileIndex};
use crate::mapping::render::ColorScheme;
use crate::station::app_state::LiveLayer;
use crate::station::view::{ScreenRect, ViewTransform};

/// Tiles per chunk side.
pub const CHUNK_TILES: i32 = 8;
/// Texels per chunk side.
pub const CHUNK_TEXELS: usize = (CHUNK_TILES * TILE_SIZE) as usize;
const TILE_TEXELS: usize = TILE_SIZE as usize;

/// Cells stay crisp squares when zoomed in; zoomed out they are averaged rather than aliased.
const TEXTURE_OPTIONS: TextureOptions = TextureOptions {
    magnification: egui::TextureFilter::Nearest,
    minification: egui::TextureFilter::Linear,
    wrap_mode: egui::TextureWrapMode::ClampToEdge,
    mipmap_mode: None,
};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
struct ChunkIndex {
    cx: i32,
    cy: i32,
}

impl ChunkIndex {
    fn of(t: TileIndex) -> Self {
        Self {
            cx: t.tx.div_euclid(CHUNK_TILES),
            cy: t.ty.div_euclid(CHUNK_TILES),
        }
    }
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
    /// Tiles uploaded by the last [`TileCache::sync`].
    pub tiles_uploaded_last_sync: usize,
    /// Tiles uploaded since the cache was (re)built.
    pub tiles_uploaded_total: u64,
    /// Chunk textures alive.
    pub chunks: usize,
    /// Chunks drawn by the last paint.
    pub chunks_drawn: usize,
}

/// The textures of one map layer.
pub struct TileCache {
    key: Option<CacheKey>,
    synced_version: u64,
    chunks: HashMap<ChunkIndex, TextureHandle>,
    lut: Vec<Color32>,
    scratch: Vec<Color32>,
    stats: TileCacheStats,
}

impl Default for TileCache {
    fn default() -> Self {
        Self::new()
    }
}

impl TileCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self {
            key: None,
            synced_version: 0,
            chunks: HashMap::new(),
            lut: Vec::new(),
            scratch: vec![Color32::BLACK; TILE_TEXELS * TILE_TEXELS],
            stats: TileCacheStats::default(),
        }
    }

    /// Counters.
    pub fn stats(&self) -> TileCacheStats {
        self.stats
    }

    /// Uploads the tiles of `layer` changed since the last call. A new grid generation, scheme or
    /// bound rebuilds everything. Returns the number of tiles uploaded.
    pub fn sync(&mut self, ctx: &Context, layer: &LiveLayer, scheme: ColorScheme) -> usize {
        let key = CacheKey {
            generation: layer.generation,
            scheme,
            max_belief: layer.max_belief,
            resolution: layer.grid.resolution(),
        };
        if self.key != Some(key) {
            self.chunks.clear();
            self.synced_version = 0;
            self.stats = TileCacheStats::default();
            self.lut = build_lut(scheme, layer.max_belief);
            self.key = Some(key);
        }
        let grid = &layer.grid;
        let mut uploaded = 0;
        if grid.version() != self.synced_version {
            let unknown = self.color_of(0);
            let since = self.synced_version;
            for tile in grid.tiles().filter(|t| t.version() > since) {
                self.color_tile(tile.cells());
                let index = tile.index();
                let chunk = ChunkIndex::of(index);
                let texture = self.chunks.entry(chunk).or_insert_with(|| {
                    ctx.load_texture(
                        format!("map-chunk-{}-{}", chunk.cx, chunk.cy),
                        ColorImage::filled([CHUNK_TEXELS, CHUNK_TEXELS], unknown),
                        TEXTURE_OPTIONS,
                    )
                });
                // Row 0 of the texture is the chunk's top edge (highest j): tiles further up the
                // map sit nearer the top of the texture.
                let lx = (index.tx - chunk.cx * CHUNK_TILES) as usize;
                let ly = (CHUNK_TILES - 1 - (index.ty - chunk.cy * CHUNK_TILES)) as usize;
                let image = ColorImage::new([TILE_TEXELS, TILE_TEXELS], self.scratch.clone());
                texture.set_partial([lx * TILE_TEXELS, ly * TILE_TEXELS], image, TEXTURE_OPTIONS);
                uploaded += 1;
            }
            self.synced_version = grid.version();
        }
        self.stats.tiles_uploaded_last_sync = uploaded;
        self.stats.tiles_uploaded_total += uploaded as u64;
        self.stats.chunks = self.chunks.len();
        uploaded
    }

    fn color_of(&self, belief: i16) -> Color32 {
        let max = self.lut.len() / 2;
        let k = (i32::from(belief).clamp(-(max as i32), max as i32) + max as i32) as usize;
        self.lut.get(k).copied().unwrap_or(Color32::BLACK)
    }

    /// Colours one tile into `scratch`, flipping rows so image row 0 is the tile's top (j = 63).
    fn color_tile(&mut self, cells: &[i16]) {
        let max = (self.lut.len() / 2) as i32;
        for (row_in_tile, cells_row) in cells.chunks_exact(TILE_TEXELS).enumerate() {
            let image_row = TILE_TEXELS - 1 - row_in_tile;
            let Some(out) = self
                .scratch
                .get_mut(image_row * TILE_TEXELS..(image_row + 1) * TILE_TEXELS)
            else {
                continue;
            };
            for (px, &b) in out.iter_mut().zip(cells_row) {
                let k = (i32::from(b).clamp(-max, max) + max) as usize;
                *px = self.lut.get(k).copied().unwrap_or(Color32::BLACK);
            }
        }
    }

    /// Draws the visible chunks.
    pub fn paint(&mut self, painter: &Painter, view: &ViewTransform, viewport: &ScreenRect) {
        let Some(key) = self.key else {
            return;
        };
        let chunk_m = CHUNK_TEXELS as f64 * key.resolution;
        let visible = view.visible_map_box(viewport);
        let uv = Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0));
        let mut drawn = 0;
        for (c, texture) in &self.chunks {
            let min_x = f64::from(c.cx) * chunk_m;
            let min_y = f64::from(c.cy) * chunk_m;
            let (max_x, max_y) = (min_x + chunk_m, min_y + chunk_m);
            if max_x < visible.min[0]
                || min_x > visible.max[0]
                || max_y < visible.min[1]
                || min_y > visible.max[1]
            {
                continue;
            }
            let top_left = view.screen_from_map(viewport, [min_x, max_y]);
            let bottom_right = view.screen_from_map(viewport, [max_x, min_y]);
            let rect = Rect::from_min_max(
                Pos2::new(top_left[0] as f32, top_left[1] as f32),
                Pos2::new(bottom_right[0] as f32, bottom_right[1] as f32),
            );
            painter.image(texture.id(), rect, uv, Color32::WHITE);
            drawn += 1;
        }
        self.stats.chunks_drawn = drawn;
    }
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapping::grid::{BeliefGrid, CellIndex};
    use crate::session::LayerSource;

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
    fn only_changed_tiles_are_uploaded() {
        let ctx = Context::default();
        let mut g = BeliefGrid::new(0.05).unwrap();
        // Three tiles, two of them in the same chunk, one far away (negative indices).
        g.set(CellIndex::new(0, 0), 250);
        g.set(CellIndex::new(70, 3), -250);
        g.set(CellIndex::new(-2000, -900), 100);
        let mut layer = LiveLayer::new("t", LayerSource::Fallback, 250, g);
        let mut cache = TileCache::new();
        assert_eq!(cache.sync(&ctx, &layer, ColorScheme::Seed), 3);
        assert_eq!(cache.stats().chunks, 2);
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
        // A scheme switch recolours everything.
        assert_eq!(cache.sync(&ctx, &layer, ColorScheme::Robocup), 3);
        // So does a replaced grid.
        let grid = layer.grid.clone();
        layer.replace_grid(grid);
        assert_eq!(cache.sync(&ctx, &layer, ColorScheme::Robocup), 3);
    }

    #[test]
    fn tiles_land_at_their_place_in_the_chunk_texture() {
        assert_eq!(
            ChunkIndex::of(TileIndex { tx: -1, ty: 8 }),
            ChunkIndex { cx: -1, cy: 1 }
        );
        let mut cache = TileCache::new();
        cache.lut = build_lut(ColorScheme::Seed, 250);
        let mut cells = vec![0i16; 4096];
        cells[0] = 250; // cell (0,0): bottom-left of the tile
        cells[4095] = -250; // cell (63,63): top-right
        cache.color_tile(&cells);
        assert_eq!(
            cache.scratch[63 * 64],
            Color32::from_rgb(255, 0, 0),
            "bottom-left = last row"
        );
        assert_eq!(
            cache.scratch[63],
            Color32::from_rgb(0, 255, 0),
            "top-right = first row"
        );
    }
}

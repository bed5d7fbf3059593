//! Rasterising the belief grid: the shared base of the PNG outputs.
//!
//! Spaces: `pixel_in_image` has its origin at the top-left corner, x right, y down, one cell =
//! `pixels_per_cell` pixels; map +y is image up. [`RasterView`] owns the transforms.

use image::{Rgb, RgbImage};

use crate::mapping::geometry::Pose2;
use crate::mapping::grid::{BeliefGrid, CellIndex, TILE_SHIFT, TILE_SIZE};
use crate::mapping::render::{self, ColorScheme};

/// Which part of the grid becomes which pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterView {
    /// Lowest cell drawn (bottom-left).
    pub min_cell: CellIndex,
    /// Highest cell drawn, inclusive (top-right).
    pub max_cell: CellIndex,
    /// Pixels per cell side.
    pub pixels_per_cell: u32,
    /// Cell size in metres.
    pub resolution: f64,
}

/// Largest raster side we agree to allocate (pixels): a corrupt pose should not ask for terabytes.
pub const MAX_RASTER_SIDE: u32 = 30_000;

impl RasterView {
    /// The known part of the grid plus `margin_m` on each side, also covering `extra` points
    /// (path, markers). Falls back to the 10 m × 10 m around the origin for an empty grid.
    pub fn covering(
        grid: &BeliefGrid,
        margin_m: f64,
        extra: &[(f64, f64)],
        pixels_per_cell: u32,
    ) -> Self {
        let r = grid.resolution();
        let mut lo_hi = grid.known_bounds();
        for &(x, y) in extra {
            if let Some(c) = grid.cell_from_world(x, y) {
                lo_hi = Some(match lo_hi {
                    None => (c, c),
                    Some((lo, hi)) => (
                        CellIndex::new(lo.i.min(c.i), lo.j.min(c.j)),
                        CellIndex::new(hi.i.max(c.i), hi.j.max(c.j)),
                    ),
                });
            }
        }
        let (lo, hi) = lo_hi.unwrap_or_else(|| {
            let h = (5.0 / r).ceil() as i32;
            (CellIndex::new(-h, -h), CellIndex::new(h - 1, h - 1))
        });
        let m = (margin_m / r).ceil().max(0.0) as i32;
        let mut view = Self {
            min_cell: CellIndex::new(lo.i - m, lo.j - m),
            max_cell: CellIndex::new(hi.i + m, hi.j + m),
            pixels_per_cell: pixels_per_cell.max(1),
            resolution: r,
        };
        view.limit_size();
        view
    }

    /// Shrinks pixels-per-cell (then the extent) so neither side exceeds [`MAX_RASTER_SIDE`].
    fn limit_size(&mut self) {
        let cells = self.width_cells().max(self.height_cells()).max(1);
        while self.pixels_per_cell > 1 && cells * self.pixels_per_cell > MAX_RASTER_SIDE {
            self.pixels_per_cell -= 1;
        }
        let limit = MAX_RASTER_SIDE as i32;
        if self.width_cells() > MAX_RASTER_SIDE {
            self.max_cell.i = self.min_cell.i + limit - 1;
        }
        if self.height_cells() > MAX_RASTER_SIDE {
            self.max_cell.j = self.min_cell.j + limit - 1;
        }
    }

    fn width_cells(&self) -> u32 {
        (i64::from(self.max_cell.i) - i64::from(self.min_cell.i) + 1).clamp(1, i64::from(u32::MAX))
            as u32
    }

    fn height_cells(&self) -> u32 {
        (i64::from(self.max_cell.j) - i64::from(self.min_cell.j) + 1).clamp(1, i64::from(u32::MAX))
            as u32
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width_cells() * self.pixels_per_cell
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height_cells() * self.pixels_per_cell
    }

    /// Pixels per metre.
    pub fn pixels_per_metre(&self) -> f64 {
        f64::from(self.pixels_per_cell) / self.resolution
    }

    /// Map-frame position of the image's bottom-left corner (the nav2 / world-file origin).
    pub fn origin_in_map(&self) -> (f64, f64) {
        (
            f64::from(self.min_cell.i) * self.resolution,
            f64::from(self.min_cell.j) * self.resolution,
        )
    }

    /// `pixel_from_world`: continuous pixel coordinates of a map point.
    pub fn pixel_from_world(&self, x_in_map: f64, y_in_map: f64) -> (f64, f64) {
        let (ox, oy) = self.origin_in_map();
        let s = self.pixels_per_metre();
        (
            (x_in_map - ox) * s,
            f64::from(self.height()) - (y_in_map - oy) * s,
        )
    }

    /// `world_from_pixel`: map point at continuous pixel coordinates.
    pub fn world_from_pixel(&self, px: f64, py: f64) -> (f64, f64) {
        let (ox, oy) = self.origin_in_map();
        let s = self.pixels_per_metre();
        (ox + px / s, oy + (f64::from(self.height()) - py) / s)
    }
}

/// Draws the beliefs of every cell in the view; unallocated cells take the unknown colour.
pub fn render_beliefs(
    grid: &BeliefGrid,
    max_belief: i16,
    scheme: ColorScheme,
    view: &RasterView,
) -> RgbImage {
    let unknown = scheme.color(0, max_belief);
    let mut img = RgbImage::from_pixel(view.width(), view.height(), Rgb(unknown));
    let ppc = view.pixels_per_cell;
    let h_cells = i64::from(view.height() / ppc);
    for tile in grid.tiles() {
        let base = tile.index().min_cell();
        if base.i > view.max_cell.i
            || base.j > view.max_cell.j
            || base.i + TILE_SIZE <= view.min_cell.i
            || base.j + TILE_SIZE <= view.min_cell.j
        {
            continue;
        }
        for (off, &belief) in tile.cells().iter().enumerate() {
            if belief == 0 {
                continue;
            }
            let i = base.i + (off as i32 & (TILE_SIZE - 1));
            let j = base.j + (off as i32 >> TILE_SHIFT);
            if i < view.min_cell.i
                || i > view.max_cell.i
                || j < view.min_cell.j
                || j > view.max_cell.j
            {
                continue;
            }
            let col = (i - view.min_cell.i) as u32;
            let row = (h_cells - 1 - i64::from(j - view.min_cell.j)) as u32;
            let c = Rgb(scheme.color(belief, max_belief));
            for dy in 0..ppc {
                for dx in 0..ppc {
                    img.put_pixel(col * ppc + dx, row * ppc + dy, c);
                }
            }
        }
    }
    img
}

/// Draws grid lines every `spacing_m` metres of the map frame (lines at multiples of the spacing).
pub fn draw_grid_lines(img: &mut RgbImage, view: &RasterView, spacing_m: f64, color: render::Rgb) {
    if !(spacing_m.is_finite() && spacing_m > 0.0) {
        return;
    }
    let (x_lo, y_lo) = view.world_from_pixel(0.0, f64::from(view.height()));
    let (x_hi, y_hi) = view.world_from_pixel(f64::from(view.width()), 0.0);
    let (w, h) = (img.width(), img.height());
    let mut k = (x_lo / spacing_m).ceil();
    while k * spacing_m < x_hi {
        let (px, _) = view.pixel_from_world(k * spacing_m, 0.0);
        let px = px.round() as i64;
        if (0..i64::from(w)).contains(&px) {
            for y in 0..h {
                img.put_pixel(px as u32, y, Rgb(color));
            }
        }
        k += 1.0;
    }
    let mut k = (y_lo / spacing_m).ceil();
    while k * spacing_m < y_hi {
        let (_, py) = view.pixel_from_world(0.0, k * spacing_m);
        let py = py.round() as i64;
        if (0..i64::from(h)).contains(&py) {
            for x in 0..w {
                img.put_pixel(x, py as u32, Rgb(color));
            }
        }
        k += 1.0;
    }
}

/// Plots a filled disc (clipped to the image).
pub fn fill_disc(img: &mut RgbImage, cx: f64, cy: f64, radius: f64, color: render::Rgb) {
    let r2 = radius * radius;
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    let x0 = ((cx - radius).floor() as i64).max(0);
    let x1 = ((cx + radius).ceil() as i64).min(w - 1);
    let y0 = ((cy - radius).floor() as i64).max(0);
    let y1 = ((cy + radius).ceil() as i64).min(h - 1);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
            if dx * dx + dy * dy <= r2 {
                img.put_pixel(x as u32, y as u32, Rgb(color));
            }
        }
    }
}

/// Draws a thick line segment between pixel positions.
pub fn draw_line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), width: f64, color: render::Rgb) {
    let len = (b.0 - a.0).hypot(b.1 - a.1);
    if !len.is_finite() || len > 1e6 {
        return;
    }
    let steps = (len * 2.0).ceil().max(1.0) as usize;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        fill_disc(
            img,
            a.0 + (b.0 - a.0) * t,
            a.1 + (b.1 - a.1) * t,
            (width / 2.0).max(0.5),
            color,
        );
    }
}

/// Draws a path (map-frame poses) as a polyline.
pub fn draw_path(
    img: &mut RgbImage,
    view: &RasterView,
    path: &[Pose2],
    width: f64,
    color: render::Rgb,
) {
    for w in path.windows(2) {
        if let [a, b] = w {
            draw_line(
                img,
                view.pixel_from_world(a.x, a.y),
                view.pixel_from_world(b.x, b.y),
                width,
                color,
            );
        }
    }
}

/// The plain map picture of `rescue-station map --png`: seed colours, 1 m grid, path in blue, start
/// marked with a white ring.
pub fn plain_map_image(
    grid: &BeliefGrid,
    max_belief: i16,
    path: &[Pose2],
    pixels_per_cell: u32,
) -> (RgbImage, RasterView) {
    let extra: Vec<(f64, f64)> = path.iter().map(|p| (p.x, p.y)).collect();
    let view = RasterView::covering(grid, 1.0, &extra, pixels_per_cell);
    let mut img = render_beliefs(grid, max_belief, ColorScheme::Seed, &view);
    draw_grid_lines(&mut img, &view, 1.0, render::GRID_LINE);
    let width = (view.pixels_per_metre() * 0.06).max(1.5);
    draw_path(&mut img, &view, path, width, render::PATH_BLUE);
    if let Some(s) = path.first() {
        let (px, py) = view.pixel_from_world(s.x, s.y);
        let r = (view.pixels_per_metre() * 0.2).max(5.0);
        fill_disc(&mut img, px, py, r, [255, 255, 255]);
        fill_disc(&mut img, px, py, r * 0.6, render::PATH_BLUE);
    }
    (img, view)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_land_on_their_cells() {
        let mut g = BeliefGrid::new(0.25).unwrap();
        g.set(CellIndex::new(0, 0), 250);
        g.set(CellIndex::new(3, -2), -125);
        let view = RasterView::covering(&g, 0.0, &[], 2);
        assert_eq!(view.min_cell, CellIndex::new(0, -2));
        assert_eq!((view.width(), view.height()), (8, 6));
        let img = render_beliefs(&g, 250, ColorScheme::Seed, &view);
        // Cell (0,0) is the top row of this view (j = 0 is the highest row).
        assert_eq!(img.get_pixel(0, 0).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(7, 5).0, [0, 128, 0]);
        assert_eq!(img.get_pixel(3, 3).0, [0, 0, 0]);
        let (px, py) = view.pixel_from_world(0.1, 0.1);
        assert!(px < 2.0 && py < 2.0);
        let (x, y) = view.world_from_pixel(px, py);
        assert!((x - 0.1).abs() < 1e-9 && (y - 0.1).abs() < 1e-9);
    }

    #[test]
    fn absurd_extent_is_bounded() {
        let mut g = BeliefGrid::new(0.05).unwrap();
        g.set(CellIndex::new(-5_000_000, 0), 1);
        g.set(CellIndex::new(5_000_000, 0), 1);
        let view = RasterView::covering(&g, 0.0, &[], 4);
        assert!(view.width() <= MAX_RASTER_SIDE && view.height() <= MAX_RASTER_SIDE);
    }
}

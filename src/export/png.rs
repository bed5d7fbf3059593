//! The annotated PNG: the PDF's map page as one image (title block, map with grid, path, entry,
//! numbered markers, legend, scale bar, orientation), at a chosen number of pixels per map cell.
//!
//! Cells land on whole pixels: cell `(i, j)` covers exactly `pixels_per_cell²` pixels, found with
//! [`MapPlacement::to_canvas`] on the returned [`MapPage`]. The output depends on the model only
//! (no timestamps in the file), so the same model gives the same bytes.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::briefing::ExportModel;
use super::canvas::{RasterCanvas, Rect};
use super::fonts::fonts;
use super::mappage::{LEGEND_H, MIN_PAGE_W, MapPage, MapPlacement, TITLE_H, draw_map_page};
use super::raster::MAX_RASTER_SIDE;
use super::{ExportError, write_file};

/// Options of the PNG export.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PngOptions {
    /// Pixels per map cell side; `None` = about 20 pixels per metre (at least 1).
    pub pixels_per_cell: Option<u32>,
}

/// Largest pixels-per-cell accepted (a typo of 1000 should not allocate gigabytes).
pub const MAX_PIXELS_PER_CELL: u32 = 64;

/// Largest PNG accepted, in pixels (≈ 750 MB of RGB while drawing).
pub const MAX_PNG_PIXELS: f64 = 250e6;

/// Map margin around everything drawn, metres.
const MARGIN_M: f64 = 1.0;

/// About 20 pixels per metre.
pub fn default_pixels_per_cell(resolution: f64) -> u32 {
    ((20.0 * resolution).round() as u32).clamp(1, MAX_PIXELS_PER_CELL)
}

/// Lays the page out: which cells, how big, where.
pub fn layout(model: &ExportModel, opts: &PngOptions) -> Result<MapPage, ExportError> {
    let r = model.grid.resolution();
    let mut ppc = opts
        .pixels_per_cell
        .unwrap_or_else(|| default_pixels_per_cell(r));
    if ppc == 0 || ppc > MAX_PIXELS_PER_CELL {
        return Err(ExportError::Invalid(format!(
            "pixels per cell must be between 1 and {MAX_PIXELS_PER_CELL}, got {ppc}"
        )));
    }
    let (x0, y0, x1, y1) = model.extent_in_map().unwrap_or((-5.0, -5.0, 5.0, 5.0));
    let i_lo = ((x0 - MARGIN_M) / r).floor();
    let i_hi = ((x1 + MARGIN_M) / r).ceil();
    let j_lo = ((y0 - MARGIN_M) / r).floor();
    let j_hi = ((y1 + MARGIN_M) / r).ceil();
    let (cols, rows) = (i_hi - i_lo, j_hi - j_lo);
    let side_limit = f64::from(MAX_RASTER_SIDE) * 0.9;
    while ppc > 1 && cols.max(rows) * f64::from(ppc) > side_limit {
        ppc -= 1;
    }
    if cols.max(rows) > side_limit {
        return Err(ExportError::Invalid(format!(
            "the map spans {cols}×{rows} cells: too large for a PNG (at most {side_limit} a side)"
        )));
    }
    let ppc_f = f64::from(ppc);
    let (map_w, map_h) = (cols * ppc_f, rows * ppc_f);
    // Text scale: the page is laid out like a 560-point-wide sheet.
    let u = ((map_w / f64::from(MIN_PAGE_W)).min(map_h / 400.0)).clamp(1.6, 8.0) as f32;
    let margin = (20.0 * u).round();
    // Pad narrow or short maps with cells so the legend and title fit.
    let min_w = f64::from((MIN_PAGE_W * u).ceil() - 2.0 * margin);
    let pad_cols = ((min_w - map_w) / ppc_f).ceil().max(0.0);
    let min_h = f64::from(150.0 * u);
    let pad_rows = ((min_h - map_h) / ppc_f).ceil().max(0.0);
    let i_lo = i_lo - (pad_cols / 2.0).floor();
    let cols = cols + pad_cols;
    let j_hi = j_hi + (pad_rows / 2.0).floor();
    let rows = rows + pad_rows;
    let title_h = (TITLE_H * u).round();
    let legend_h = (LEGEND_H * u).round();
    let width = cols * ppc_f + 2.0 * f64::from(margin);
    let height = rows * ppc_f + f64::from(title_h + legend_h);
    if width * height > MAX_PNG_PIXELS {
        return Err(ExportError::Invalid(format!(
            "a {width}×{height} PNG is too large; use a smaller --pixels-per-cell (now {ppc})"
        )));
    }
    let map = MapPlacement {
        rect: Rect::new(
            margin,
            title_h,
            (cols * ppc_f) as f32,
            (rows * ppc_f) as f32,
        ),
        x0: i_lo * r,
        y1: j_hi * r,
        s: ppc_f / r,
    };
    Ok(MapPage {
        page: Rect::new(0.0, 0.0, width as f32, height as f32),
        u,
        map,
        scale_statement: format!(
            "1 m = {} px  ({ppc} px per {r} m cell)",
            trim_number(ppc_f / r)
        ),
        page_label: None,
        snap_to_pixels: true,
        kind: super::mappage::PageKind::Briefing,
    })
}

fn trim_number(v: f64) -> String {
    let s = format!("{v:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Renders the annotated map page.
pub fn render_png(
    model: &ExportModel,
    opts: &PngOptions,
    progress: &mut dyn FnMut(f32),
) -> Result<(RgbImage, MapPage), ExportError> {
    let page = layout(model, opts)?;
    let fonts = fonts()?;
    let img = RgbImage::from_pixel(page.page.w as u32, page.page.h as u32, Rgb([255, 255, 255]));
    let mut canvas = RasterCanvas::new(img, fonts);
    draw_map_page(&mut canvas, fonts, model, &page, &mut |f| progress(f * 0.8));
    Ok((canvas.img, page))
}

/// Encodes an RGB image as PNG bytes.
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, ExportError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|source| ExportError::Image {
        what: "PNG",
        source,
    })?;
    Ok(bytes)
}

/// Renders and writes the annotated PNG; returns its layout (to find cells in it).
pub fn write_png(
    model: &ExportModel,
    opts: &PngOptions,
    path: &Path,
    progress: &mut dyn FnMut(f32),
) -> Result<MapPage, ExportError> {
    let (img, page) = render_png(model, opts, progress)?;
    let bytes = encode_png(&img)?;
    drop(img);
    write_file(path, &bytes)?;
    progress(1.0);
    Ok(page)
}

//! The RoboCup Rescue map: a TIFF drawn the way hector_geotiff draws the league's maps, plus the
//! `.tfw` world file and the `_victims.csv` beside it.
//!
//! Drawing (colours from hector_geotiff's `geotiff_writer.cpp`): 1 m checkerboard background
//! (226,226,227)/(237,237,238) where the map is unknown; free cells (255,255,255) with 0.5 m grid lines
//! (190,190,191) over free space only; occupied cells (0,40,120); path (120,0,240); start arrow
//! (255,200,0); victims as red (240,10,10) discs of radius 0.175 m with white numbers; hazards as
//! orange diamonds; a 1 m scale mark and x/y axes in (0,50,140) in the top-left margin, with the file
//! name. Margins: 3 m left and top, 1 m right and bottom, on whole metres of the map frame, so the
//! checkerboard squares are the map frame's metre squares.
//!
//! Unlike hector (which turns the map so map x points up), the image is not rotated: map x right,
//! map y up, and the world file says so. Cell classes use the RoboCup view's trinary rule of
//! [`crate::mapping::render::ColorScheme::Robocup`] (past a quarter of the belief bound).
//!
//! World file: pixel size, 0, 0, −pixel size, then the map-frame centre of the top-left pixel.
//! File names: `<competition>_<team>_<mission>` with every character that some filesystem refuses
//! (`<>:"/\|?*`, control characters, spaces) replaced by `-`; hector's own names carry a `HH:MM:SS`
//! suffix whose colons break on Windows, so none is added.

use std::fmt::Write as _;
use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use tiff::encoder::{Compression, TiffEncoder, colortype};

use super::briefing::ExportModel;
use super::canvas::{Canvas, RasterCanvas, Rect, Shape};
use super::csv::victims_csv;
use super::fonts::{Fonts, Weight, fonts};
use super::mappage::{MapPlacement, entry_arrow};
use super::raster::MAX_RASTER_SIDE;
use super::{ExportError, write_file};
use crate::mapping::grid::{CellIndex, TILE_SHIFT, TILE_SIZE};
use crate::mapping::render::{self, ColorScheme};
use crate::session::Mission;
use crate::session::annotations::FeatureKind;

/// Checkerboard, darker square.
pub const CHECKER_DARK: render::Rgb = [226, 226, 227];
/// Checkerboard, lighter square.
pub const CHECKER_LIGHT: render::Rgb = [237, 237, 238];
/// Free space.
pub const FREE: render::Rgb = render::ROBOCUP_FREE;
/// Grid lines over free space.
pub const FREE_GRID: render::Rgb = [190, 190, 191];
/// Walls and obstacles.
pub const OCCUPIED: render::Rgb = render::ROBOCUP_OCCUPIED;
/// Robot path.
pub const PATH: render::Rgb = [120, 0, 240];
/// Start arrow.
pub const START: render::Rgb = [255, 200, 0];
/// Victim discs.
pub const VICTIM: render::Rgb = [240, 10, 10];
/// Hazard diamonds.
pub const HAZARD: render::Rgb = [255, 140, 0];
/// Other features (not part of the league style).
pub const OTHER_FEATURE: render::Rgb = [0, 170, 200];
/// Scale mark and axes.
pub const SCALE: render::Rgb = [0, 50, 140];
/// Victim disc radius (m).
pub const VICTIM_RADIUS_M: f64 = 0.175;

/// Largest GeoTIFF drawn, in pixels (≈ 750 MB of RGB).
pub const MAX_GEOTIFF_PIXELS: f64 = 250e6;

/// Options of the GeoTIFF export.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GeotiffOptions {
    /// Pixels per map cell; `None` = hector's 60 pixels per metre (3 per 5 cm cell), at least 3.
    pub pixels_per_cell: Option<u32>,
}

/// The files one GeoTIFF export writes.
#[derive(Clone, Debug, PartialEq)]
pub struct GeotiffFiles {
    /// The image.
    pub tif: PathBuf,
    /// Its world file.
    pub tfw: PathBuf,
    /// The league victims CSV.
    pub victims_csv: PathBuf,
}

/// How the map sits in the image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeotiffLayout {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Map-frame x of the image's left edge (whole metres).
    pub x0: f64,
    /// Map-frame y of the image's top edge (whole metres).
    pub y1: f64,
    /// Pixels per metre.
    pub pixels_per_metre: f64,
}

impl GeotiffLayout {
    /// `pixel_from_world`: continuous pixel coordinates of a map point.
    pub fn pixel_from_world(&self, x_in_map: f64, y_in_map: f64) -> (f64, f64) {
        (
            (x_in_map - self.x0) * self.pixels_per_metre,
            (self.y1 - y_in_map) * self.pixels_per_metre,
        )
    }

    fn placement(&self) -> MapPlacement {
        MapPlacement {
            rect: Rect::new(0.0, 0.0, self.width as f32, self.height as f32),
            x0: self.x0,
            y1: self.y1,
            s: self.pixels_per_metre,
        }
    }

    /// The `.tfw` world file text.
    pub fn world_file(&self) -> String {
        let px = 1.0 / self.pixels_per_metre;
        let mut s = String::new();
        let _ = write!(
            s,
            "{px:.10}\n{:.10}\n{:.10}\n{:.10}\n{:.10}\n{:.10}\n",
            0.0,
            0.0,
            -px,
            self.x0 + px / 2.0,
            self.y1 - px / 2.0
        );
        s
    }
}

/// Replaces characters that break file names somewhere with `-`, collapses runs, trims.
fn sanitize(part: &str) -> String {
    let mut out = String::new();
    for c in part.chars() {
        let ok = c.is_alphanumeric() || c == '-' || c == '.';
        let c = if ok { c } else { '-' };
        if c == '-' && out.ends_with('-') {
            continue;
        }
        out.push(c);
    }
    out.trim_matches(|c| c == '-' || c == '.')
        .chars()
        .take(60)
        .collect()
}

/// `<competition>_<team>_<mission>`, sanitised; empty parts are left out; `rescue-map` when all are.
pub fn robocup_base_name(mission: &Mission) -> String {
    let parts: Vec<String> = [&mission.competition, &mission.team, &mission.name]
        .iter()
        .map(|p| sanitize(p))
        .filter(|p| !p.is_empty())
        .collect();
    let name = if parts.is_empty() {
        "rescue-map".to_string()
    } else {
        parts.join("_")
    };
    // Windows refuses device names even with an extension.
    const RESERVED: [&str; 22] = [
        "CON", "PRN", "AUX", "NUL", "COM1", "COM2", "COM3", "COM4", "COM5", "COM6", "COM7", "COM8",
        "COM9", "LPT1", "LPT2", "LPT3", "LPT4", "LPT5", "LPT6", "LPT7", "LPT8", "LPT9",
    ];
    if RESERVED.iter().any(|r| r.eq_ignore_ascii_case(&name)) {
        format!("{name}-map")
    } else {
        name
    }
}

/// Default pixels per cell: 60 px per metre, at least 3 per cell.
pub fn default_pixels_per_cell(resolution: f64) -> u32 {
    ((60.0 * resolution).round() as u32).clamp(3, 64)
}

/// Lays the image out.
pub fn layout(model: &ExportModel, opts: &GeotiffOptions) -> Result<GeotiffLayout, ExportError> {
    let r = model.grid.resolution();
    let ppc = opts
        .pixels_per_cell
        .unwrap_or_else(|| default_pixels_per_cell(r));
    if ppc == 0 || ppc > 64 {
        return Err(ExportError::Invalid(format!(
            "pixels per cell must be between 1 and 64, got {ppc}"
        )));
    }
    let (x0, y0, x1, y1) = model.extent_in_map().unwrap_or((0.0, 0.0, 1.0, 1.0));
    let (ix0, iy0) = (x0.floor() - 3.0, y0.floor() - 1.0);
    let (ix1, iy1) = (x1.ceil() + 1.0, y1.ceil() + 3.0);
    let mut ppm = f64::from(ppc) / r;
    let (w_m, h_m) = (ix1 - ix0, iy1 - iy0);
    let limit = f64::from(MAX_RASTER_SIDE);
    let fits =
        |ppm: f64| w_m.max(h_m) * ppm <= limit && w_m * h_m * ppm * ppm <= MAX_GEOTIFF_PIXELS;
    // Fewer pixels per cell for huge maps, but never fewer than one.
    let mut k = ppc;
    while !fits(ppm) && k > 1 {
        k -= 1;
        ppm = f64::from(k) / r;
    }
    if !fits(ppm) {
        return Err(ExportError::Invalid(format!(
            "the map spans {w_m} m × {h_m} m: too large for a GeoTIFF"
        )));
    }
    Ok(GeotiffLayout {
        width: ((ix1 - ix0) * ppm).round() as u32,
        height: ((iy1 - iy0) * ppm).round() as u32,
        x0: ix0,
        y1: iy1,
        pixels_per_metre: ppm,
    })
}

/// Draws the league map.
pub fn render_geotiff(
    model: &ExportModel,
    lay: &GeotiffLayout,
    title: &str,
    progress: &mut dyn FnMut(f32),
) -> Result<RgbImage, ExportError> {
    let fonts = fonts()?;
    let ppm = lay.pixels_per_metre;
    // Checkerboard of map-frame metre squares.
    let mut img = RgbImage::from_fn(lay.width, lay.height, |px, py| {
        let mx = (lay.x0 + (f64::from(px) + 0.5) / ppm).floor() as i64;
        let my = (lay.y1 - (f64::from(py) + 0.5) / ppm).floor() as i64;
        Rgb(if (mx + my).rem_euclid(2) == 0 {
            CHECKER_DARK
        } else {
            CHECKER_LIGHT
        })
    });
    progress(0.1);
    // Cells: free and occupied only; unknown shows the checkerboard.
    let g = &model.grid;
    let r = g.resolution();
    for tile in g.tiles() {
        let base = tile.index().min_cell();
        for (off, &b) in tile.cells().iter().enumerate() {
            let color = ColorScheme::Robocup.color(b, model.max_belief);
            if color == render::ROBOCUP_UNKNOWN {
                continue;
            }
            let c = CellIndex::new(
                base.i + (off as i32 & (TILE_SIZE - 1)),
                base.j + (off as i32 >> TILE_SHIFT),
            );
            let (cx0, cy0) = g.cell_min_corner_in_map(c);
            let (px0, py1) = lay.pixel_from_world(cx0, cy0);
            let (px1, py0) = lay.pixel_from_world(cx0 + r, cy0 + r);
            let (px0, px1) = (
                px0.round().max(0.0) as u32,
                (px1.round().max(0.0) as u32).min(lay.width),
            );
            let (py0, py1) = (
                py0.round().max(0.0) as u32,
                (py1.round().max(0.0) as u32).min(lay.height),
            );
            for py in py0..py1 {
                for px in px0..px1 {
                    img.put_pixel(px, py, Rgb(color));
                }
            }
        }
    }
    progress(0.3);
    // 0.5 m grid over free space only.
    let step = 0.5 * ppm;
    let mut k = 1.0;
    while k * step < f64::from(lay.width) {
        let px = (k * step).round() as u32;
        for py in 0..lay.height {
            if px < lay.width && img.get_pixel(px, py).0 == FREE {
                img.put_pixel(px, py, Rgb(FREE_GRID));
            }
        }
        k += 1.0;
    }
    let mut k = 1.0;
    while k * step < f64::from(lay.height) {
        let py = (k * step).round() as u32;
        for px in 0..lay.width {
            if py < lay.height && img.get_pixel(px, py).0 == FREE {
                img.put_pixel(px, py, Rgb(FREE_GRID));
            }
        }
        k += 1.0;
    }
    progress(0.4);
    let mut canvas = RasterCanvas::new(img, fonts);
    let map = lay.placement();
    let line_w = (3.0 * ppm / 60.0).max(2.0) as f32;
    for robot in &model.robots {
        let pts: Vec<(f32, f32)> = robot.path.iter().map(|p| map.to_canvas(p.x, p.y)).collect();
        if pts.len() > 1 {
            canvas.stroke(&Shape::polyline(&pts), line_w, PATH);
        }
    }
    for robot in &model.robots {
        if let Some(p) = robot.start {
            let (cx, cy) = map.to_canvas(p.x, p.y);
            canvas.fill(&entry_arrow(cx, cy, p.theta, (0.3 * ppm) as f32), START);
        }
    }
    let rad = (VICTIM_RADIUS_M * ppm) as f32;
    for f in &model.features {
        let (cx, cy) = map.to_canvas(f.x, f.y);
        let (shape, color) = match f.kind {
            FeatureKind::Hazard => (
                Shape::diamond(cx, cy, rad * std::f32::consts::SQRT_2),
                HAZARD,
            ),
            _ => (
                Shape::rect(Rect::new(cx - rad, cy - rad, 2.0 * rad, 2.0 * rad)),
                OTHER_FEATURE,
            ),
        };
        canvas.fill(&shape, color);
        let number = f.label.trim_start_matches('F');
        centred(
            &mut canvas,
            fonts,
            cx,
            cy,
            label_size(number, ppm),
            number,
            [0, 0, 0],
        );
    }
    for v in &model.victims {
        let (cx, cy) = map.to_canvas(v.x, v.y);
        canvas.fill(&Shape::circle(cx, cy, rad), VICTIM);
        let n = v.number.to_string();
        centred(
            &mut canvas,
            fonts,
            cx,
            cy,
            label_size(&n, ppm),
            &n,
            [255, 255, 255],
        );
    }
    progress(0.45);
    draw_scale_mark(&mut canvas, fonts, ppm as f32, title);
    Ok(canvas.img)
}

/// hector's text sizes: 0.3 m for one character, half that for longer labels.
fn label_size(label: &str, ppm: f64) -> f32 {
    (if label.chars().count() < 2 {
        0.3 * ppm
    } else {
        0.17 * ppm
    }) as f32
}

fn centred(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    cx: f32,
    cy: f32,
    size: f32,
    s: &str,
    col: render::Rgb,
) {
    let w = fonts.width(Weight::Bold, size, s);
    let cap = fonts.cap_height(Weight::Bold, size);
    c.text(cx - w / 2.0, cy + cap / 2.0, size, Weight::Bold, s, col);
}

/// The 1 m scale mark, x/y axes and file name in the top-left 3 m margin.
fn draw_scale_mark(c: &mut dyn Canvas, fonts: &Fonts, m: f32, title: &str) {
    let w = (m / 40.0).max(1.5);
    let line = |c: &mut dyn Canvas, a: (f32, f32), b: (f32, f32)| {
        c.stroke(&Shape::polyline(&[a, b]), w, SCALE)
    };
    // 1 m bar with end ticks.
    let (bx, by) = (1.2 * m, 1.0 * m);
    line(c, (bx, by), (bx + m, by));
    line(c, (bx, by - 0.1 * m), (bx, by + 0.1 * m));
    line(c, (bx + m, by - 0.1 * m), (bx + m, by + 0.1 * m));
    let size = 0.25 * m;
    let lw = fonts.width(Weight::Regular, size, "1m");
    c.text(
        bx + m / 2.0 - lw / 2.0,
        by + 0.4 * m,
        size,
        Weight::Regular,
        "1m",
        SCALE,
    );
    // Axes: x right, y up, 1 m each.
    let (ox, oy) = (0.6 * m, 2.7 * m);
    let a = 0.15 * m;
    line(c, (ox, oy), (ox + m, oy));
    line(c, (ox + m, oy), (ox + m - a, oy - a));
    line(c, (ox + m, oy), (ox + m - a, oy + a));
    line(c, (ox, oy), (ox, oy - m));
    line(c, (ox, oy - m), (ox - a, oy - m + a));
    line(c, (ox, oy - m), (ox + a, oy - m + a));
    c.text(
        ox + m + 0.1 * m,
        oy + 0.1 * m,
        size,
        Weight::Regular,
        "x",
        SCALE,
    );
    c.text(
        ox - 0.08 * m,
        oy - m - 0.15 * m,
        size,
        Weight::Regular,
        "y",
        SCALE,
    );
    c.text(0.2 * m, 0.45 * m, 0.22 * m, Weight::Regular, title, SCALE);
}

/// Where the side files of a `.tif` go.
pub fn side_files(tif: &Path) -> GeotiffFiles {
    let stem = tif
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "map".into());
    GeotiffFiles {
        tif: tif.to_path_buf(),
        tfw: tif.with_extension("tfw"),
        victims_csv: tif.with_file_name(format!("{stem}_victims.csv")),
    }
}

/// Encodes RGB pixels as an LZW-compressed TIFF (the compression hector's Qt writer uses).
///
/// Written in one call: in tiff 0.11 `ImageEncoder::write_strip` alone does not switch the writer
/// to the configured compression (only `write_data` does), so strip-wise writing would store raw
/// strips under an LZW tag. Progress is therefore reported before and after.
pub fn encode_tiff(
    img: &RgbImage,
    path: &Path,
    progress: &mut dyn FnMut(f32),
) -> Result<Vec<u8>, ExportError> {
    let terr = |source| ExportError::Tiff {
        path: path.to_path_buf(),
        source,
    };
    progress(0.0);
    let mut buf = Cursor::new(Vec::new());
    TiffEncoder::new(&mut buf)
        .map_err(terr)?
        .with_compression(Compression::Lzw)
        .write_image::<colortype::RGB8>(img.width(), img.height(), img.as_raw())
        .map_err(terr)?;
    progress(1.0);
    Ok(buf.into_inner())
}

/// Writes the GeoTIFF, its world file and the victims CSV. `out` is the `.tif` path, or an existing
/// directory to write `<competition>_<team>_<mission>.tif` into.
pub fn write_geotiff(
    model: &ExportModel,
    opts: &GeotiffOptions,
    out: &Path,
    progress: &mut dyn FnMut(f32),
) -> Result<GeotiffFiles, ExportError> {
    let tif = if out.is_dir() {
        out.join(format!("{}.tif", robocup_base_name(&model.mission)))
    } else if out.extension().is_none() {
        out.with_extension("tif")
    } else {
        out.to_path_buf()
    };
    let files = side_files(&tif);
    let lay = layout(model, opts)?;
    let title = tif
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let img = render_geotiff(model, &lay, &title, &mut |f| progress(f * 0.5))?;
    let bytes = encode_tiff(&img, &tif, &mut |f| progress(0.5 + f * 0.45))?;
    drop(img);
    write_file(&tif, &bytes)?;
    write_file(&files.tfw, lay.world_file().as_bytes())?;
    write_file(&files.victims_csv, victims_csv(model).as_bytes())?;
    progress(1.0);
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names_survive_every_filesystem() {
        let m = Mission {
            competition: "RoboCup 2026".into(),
            team: "Hector/Darmstadt".into(),
            name: "Final: run 2?".into(),
            ..Mission::default()
        };
        assert_eq!(
            robocup_base_name(&m),
            "RoboCup-2026_Hector-Darmstadt_Final-run-2"
        );
        assert_eq!(robocup_base_name(&Mission::default()), "rescue-map");
        let m = Mission {
            name: "con".into(),
            ..Mission::default()
        };
        assert_eq!(robocup_base_name(&m), "con-map");
        let f = side_files(Path::new("/tmp/a_b_c.tif"));
        assert_eq!(f.tfw, Path::new("/tmp/a_b_c.tfw"));
        assert_eq!(f.victims_csv, Path::new("/tmp/a_b_c_victims.csv"));
    }

    #[test]
    fn world_file_names_the_top_left_pixel_centre() {
        let lay = GeotiffLayout {
            width: 100,
            height: 50,
            x0: -3.0,
            y1: 7.0,
            pixels_per_metre: 20.0,
        };
        let lines: Vec<f64> = lay
            .world_file()
            .lines()
            .map(|l| l.parse().unwrap())
            .collect();
        assert_eq!(lines, vec![0.05, 0.0, 0.0, -0.05, -2.975, 6.975]);
        assert_eq!(lay.pixel_from_world(-3.0, 7.0), (0.0, 0.0));
    }

    #[test]
    fn tiff_round_trips_losslessly() {
        let img = RgbImage::from_fn(300, 200, |x, y| {
            Rgb([(x % 7) as u8 * 30, ((x / 60 + y / 60) % 2) as u8 * 200, 5])
        });
        let bytes = encode_tiff(&img, Path::new("p.tif"), &mut |_| {}).unwrap();
        let mut dec = tiff::decoder::Decoder::new(Cursor::new(&bytes)).unwrap();
        let tiff::decoder::DecodingResult::U8(raw) = dec.read_image().unwrap() else {
            panic!("8-bit samples expected");
        };
        assert_eq!(raw, img.into_raw());
        assert!(
            bytes.len() < 300 * 200 * 3 / 4,
            "LZW compresses flat colours: {}",
            bytes.len()
        );
    }
}

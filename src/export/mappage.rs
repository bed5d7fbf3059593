//! The map page, laid out once for the PDF briefing (page 1) and the annotated PNG: title block,
//! the map in seed colours with a grid through the entry point, robot paths, entry arrow, numbered
//! victim markers and labelled feature markers, then a legend band with the colour key, scale bar,
//! scale statement and orientation arrow.
//!
//! Sizes are in multiples of `u`, the canvas size of one typographic point: 1 in the PDF, a few
//! pixels in the PNG, so both look alike.

use image::RgbImage;

use super::briefing::{ExportModel, Reference};
use super::canvas::{Canvas, Rect, Shape};
use super::fonts::{Fonts, Weight};
use super::raster::{RasterView, render_beliefs};
use crate::mapping::geometry::Pose2;
use crate::mapping::grid::CellIndex;
use crate::mapping::render::{self, ColorScheme, Rgb};
use crate::session::annotations::FeatureKind;

/// Victim marker fill.
pub const VICTIM_FILL: Rgb = [255, 255, 255];
/// Victim marker ring: magenta, a colour the seed shading never uses (it only has pure red and
/// pure green shades), so a victim cannot be mistaken for a wall.
pub const VICTIM_RING: Rgb = [210, 0, 210];
/// Hazard marker fill.
pub const HAZARD_FILL: Rgb = [255, 140, 0];
/// Other feature marker fill.
pub const FEATURE_FILL: Rgb = [0, 200, 230];
/// Entry / start arrow (the RoboCup start-arrow yellow).
pub const ENTRY_FILL: Rgb = [255, 200, 0];
/// Path colours, robot by robot.
pub const PATH_COLORS: [Rgb; 4] = [
    render::PATH_BLUE,
    [0, 225, 255],
    [255, 255, 255],
    [255, 170, 0],
];
/// Ink.
pub const BLACK: Rgb = [0, 0, 0];
/// Paper.
pub const WHITE: Rgb = [255, 255, 255];
/// Secondary text.
pub const GREY_TEXT: Rgb = [70, 70, 70];

/// Victim marker radius in `u` (3 mm on paper).
pub const VICTIM_RADIUS: f32 = 8.5;
/// Feature marker half-size in `u`.
pub const FEATURE_RADIUS: f32 = 6.5;
/// Height of the title block in `u`.
pub const TITLE_H: f32 = 50.0;
/// Height of the legend band in `u`.
pub const LEGEND_H: f32 = 78.0;
/// Narrowest page the legend fits, in `u`.
pub const MIN_PAGE_W: f32 = 560.0;

/// Where the map frame lands on the canvas: `point_on_canvas = rect.top-left + (x − x0, y1 − y)·s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapPlacement {
    /// The map area on the canvas.
    pub rect: Rect,
    /// Map-frame x of the area's left edge (m).
    pub x0: f64,
    /// Map-frame y of the area's top edge (m).
    pub y1: f64,
    /// Canvas units per metre.
    pub s: f64,
}

impl MapPlacement {
    /// `canvas_from_map`.
    pub fn to_canvas(&self, x_in_map: f64, y_in_map: f64) -> (f32, f32) {
        (
            self.rect.x + ((x_in_map - self.x0) * self.s) as f32,
            self.rect.y + ((self.y1 - y_in_map) * self.s) as f32,
        )
    }

    /// `map_from_canvas`.
    pub fn to_map(&self, px: f32, py: f32) -> (f64, f64) {
        (
            self.x0 + f64::from(px - self.rect.x) / self.s,
            self.y1 - f64::from(py - self.rect.y) / self.s,
        )
    }

    /// Map-frame extent of the area `(x0, y0, x1, y1)`.
    pub fn extent(&self) -> (f64, f64, f64, f64) {
        let (x1, y0) = self.to_map(self.rect.right(), self.rect.bottom());
        (self.x0, y0, x1, self.y1)
    }
}

/// A laid-out map page.
#[derive(Clone, Debug, PartialEq)]
pub struct MapPage {
    /// The whole page.
    pub page: Rect,
    /// Canvas size of one point.
    pub u: f32,
    /// The map area and its transform.
    pub map: MapPlacement,
    /// "Scale 1:200 on A4 …" or "1 m = 16 px".
    pub scale_statement: String,
    /// Text at the bottom right of the title block, e.g. "Page 1 of 3".
    pub page_label: Option<String>,
    /// Raster output: put grid lines on whole pixels (crisp, and never across a cell's centre).
    pub snap_to_pixels: bool,
}

/// Largest side of the belief raster of a page; beyond it cells are sampled (a printed page shows
/// no more than a few thousand pixels across).
pub const MAX_BELIEF_RASTER_SIDE: u32 = 8000;

/// The belief raster (one pixel per cell) covering a placement, and where it goes on the canvas.
pub fn belief_raster(model: &ExportModel, map: &MapPlacement) -> (RgbImage, Rect) {
    let g = &model.grid;
    let r = g.resolution();
    let (x0, y0, x1, y1) = map.extent();
    let lo = CellIndex::new((x0 / r).floor() as i32, (y0 / r).floor() as i32);
    // A cell whose lower edge is exactly on the area's far edge is outside it.
    let hi = CellIndex::new(
        ((x1 / r).ceil() as i32 - 1).max(lo.i),
        ((y1 / r).ceil() as i32 - 1).max(lo.j),
    );
    let cols = i64::from(hi.i) - i64::from(lo.i) + 1;
    let rows = i64::from(hi.j) - i64::from(lo.j) + 1;
    let limit = i64::from(MAX_BELIEF_RASTER_SIDE);
    let img = if cols <= limit && rows <= limit {
        let view = RasterView {
            min_cell: lo,
            max_cell: hi,
            pixels_per_cell: 1,
            resolution: r,
        };
        render_beliefs(g, model.max_belief, ColorScheme::Seed, &view)
    } else {
        // More cells than any page can show: sample one cell per pixel instead of allocating them all.
        let (w, h) = (cols.min(limit), rows.min(limit));
        RgbImage::from_fn(w as u32, h as u32, |px, py| {
            let i = i64::from(lo.i) + (i64::from(px) * cols + cols / 2) / w;
            let j = i64::from(hi.j) - (i64::from(py) * rows + rows / 2) / h;
            let cell = CellIndex::new(i as i32, j as i32);
            image::Rgb(ColorScheme::Seed.color(g.get(cell), model.max_belief))
        })
    };
    let (left, top) = map.to_canvas(f64::from(lo.i) * r, f64::from(hi.j + 1) * r);
    let (right, bottom) = map.to_canvas(f64::from(hi.i + 1) * r, f64::from(lo.j) * r);
    (img, Rect::new(left, top, right - left, bottom - top))
}

/// Grid spacing (m): 1 m unless the squares would be under `min_units` canvas units wide.
pub fn grid_spacing(s: f64, min_units: f64) -> f64 {
    [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0]
        .into_iter()
        .find(|&d| d * s >= min_units)
        .unwrap_or(100.0)
}

/// Truncates a line with an ellipsis so it fits `max_w`.
pub fn fit_line(fonts: &Fonts, weight: Weight, size: f32, text: &str, max_w: f32) -> String {
    if fonts.width(weight, size, text) <= max_w {
        return text.to_string();
    }
    let mut s: String = text.to_string();
    while !s.is_empty() && fonts.width(weight, size, &format!("{s}…")) > max_w {
        s.pop();
    }
    format!("{}…", s.trim_end())
}

/// Formats a UTC time for people: `2026-05-01 14:03 UTC`.
pub fn format_time(t: chrono::DateTime<chrono::Utc>) -> String {
    t.format("%Y-%m-%d %H:%M UTC").to_string()
}

/// Centred text.
fn text_centred(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    (cx, baseline): (f32, f32),
    size: f32,
    w: Weight,
    s: &str,
    col: Rgb,
) {
    let width = fonts.width(w, size, s);
    c.text(cx - width / 2.0, baseline, size, w, s, col);
}

/// Text with a filled box behind it (labels on the map must read on any background).
fn boxed_label(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    x: f32,
    baseline: f32,
    size: f32,
    s: &str,
    u: f32,
) {
    let w = fonts.width(Weight::Bold, size, s);
    let cap = fonts.cap_height(Weight::Bold, size);
    c.fill(
        &Shape::rect(Rect::new(
            x - 1.2 * u,
            baseline - cap - 1.2 * u,
            w + 2.4 * u,
            cap + 2.4 * u,
        )),
        WHITE,
    );
    c.text(x, baseline, size, Weight::Bold, s, BLACK);
}

/// The hector_geotiff start arrow: tip ahead, two barbs behind, notched at the pose; `t` = tip
/// distance. Returned in canvas space around `(cx, cy)` for heading `theta` (map frame, CCW).
pub fn entry_arrow(cx: f32, cy: f32, theta: f64, t: f32) -> Shape {
    let pts = [
        (t, 0.0),
        (-t * 0.5, -t * 0.5),
        (0.0, 0.0),
        (-t * 0.5, t * 0.5),
    ];
    let (s, co) = (theta.sin() as f32, theta.cos() as f32);
    let canvas: Vec<(f32, f32)> = pts
        .iter()
        .map(|&(px, py)| (cx + px * co - py * s, cy - (px * s + py * co)))
        .collect();
    Shape::polygon(&canvas)
}

/// Draws a victim marker (white disc, magenta ring, bold number).
pub fn victim_marker(c: &mut dyn Canvas, fonts: &Fonts, cx: f32, cy: f32, r: f32, number: u32) {
    c.fill(&Shape::circle(cx, cy, r), VICTIM_RING);
    c.fill(&Shape::circle(cx, cy, r * 0.76), VICTIM_FILL);
    let label = number.to_string();
    let size = match label.len() {
        0..=1 => r * 1.15,
        2 => r * 0.95,
        _ => r * 0.72,
    };
    let cap = fonts.cap_height(Weight::Bold, size);
    text_centred(
        c,
        fonts,
        (cx, cy + cap / 2.0),
        size,
        Weight::Bold,
        &label,
        BLACK,
    );
}

/// Draws a feature marker: an orange diamond for hazards, a cyan square otherwise, with its label.
pub fn feature_marker(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    (cx, cy): (f32, f32),
    r: f32,
    kind: &FeatureKind,
    label: &str,
    u: f32,
) {
    let (outer, inner, fill) = match kind {
        FeatureKind::Hazard => (
            Shape::diamond(cx, cy, r * 1.25),
            Shape::diamond(cx, cy, r * 1.25 - 0.8 * u),
            HAZARD_FILL,
        ),
        _ => (
            Shape::rect(Rect::new(cx - r, cy - r, 2.0 * r, 2.0 * r)),
            Shape::rect(Rect::new(
                cx - r + 0.8 * u,
                cy - r + 0.8 * u,
                2.0 * r - 1.6 * u,
                2.0 * r - 1.6 * u,
            )),
            FEATURE_FILL,
        ),
    };
    c.fill(&outer, BLACK);
    c.fill(&inner, fill);
    let size = if label.len() <= 2 { r * 0.8 } else { r * 0.62 };
    let cap = fonts.cap_height(Weight::Bold, size);
    text_centred(
        c,
        fonts,
        (cx, cy + cap / 2.0),
        size,
        Weight::Bold,
        label,
        BLACK,
    );
}

/// Draws the whole map page.
pub fn draw_map_page(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    model: &ExportModel,
    page: &MapPage,
    progress: &mut dyn FnMut(f32),
) {
    let u = page.u;
    c.fill(&Shape::rect(page.page), WHITE);
    draw_title_block(c, fonts, model, page);
    progress(0.05);
    draw_map_area(c, fonts, model, page, progress);
    draw_legend(c, fonts, model, page);
    // Frame around the map.
    c.stroke(&Shape::rect(page.map.rect), 0.9 * u, BLACK);
    progress(1.0);
}

fn draw_title_block(c: &mut dyn Canvas, fonts: &Fonts, model: &ExportModel, page: &MapPage) {
    let u = page.u;
    let x = page.page.x + 20.0 * u;
    let w = page.page.w - 40.0 * u;
    let top = page.page.y + 8.0 * u;
    let right_w = 150.0 * u;
    let title = fit_line(
        fonts,
        Weight::Bold,
        15.0 * u,
        &format!("Rescue map: {}", model.title()),
        w - right_w,
    );
    c.text(x, top + 15.0 * u, 15.0 * u, Weight::Bold, &title, BLACK);
    let robots: Vec<&str> = model.robots.iter().map(|r| r.name.as_str()).collect();
    let m = &model.mission;
    let line2 = format!(
        "Robot{}: {}   ·   Operator: {}   ·   Mission start: {}",
        if robots.len() == 1 { "" } else { "s" },
        if robots.is_empty() {
            "none".to_string()
        } else {
            robots.join(", ")
        },
        if m.operator.trim().is_empty() {
            "not recorded"
        } else {
            m.operator.trim()
        },
        m.started.map_or("not recorded".to_string(), format_time),
    );
    c.text(
        x,
        top + 28.0 * u,
        8.0 * u,
        Weight::Regular,
        &fit_line(fonts, Weight::Regular, 8.0 * u, &line2, w - right_w),
        BLACK,
    );
    let line3 = format!(
        "Exported {}   ·   map {} m cells ({})",
        format_time(model.exported),
        model.grid.resolution(),
        if model.layer_names.is_empty() {
            "no map layer".to_string()
        } else {
            model.layer_names.join(" under ")
        },
    );
    c.text(
        x,
        top + 38.0 * u,
        7.0 * u,
        Weight::Regular,
        &fit_line(fonts, Weight::Regular, 7.0 * u, &line3, w - right_w),
        GREY_TEXT,
    );
    let counts = format!(
        "Victims: {}   Features: {}",
        model.victims.len(),
        model.features.len()
    );
    let cw = fonts.width(Weight::Bold, 10.0 * u, &counts);
    c.text(
        x + w - cw,
        top + 15.0 * u,
        10.0 * u,
        Weight::Bold,
        &counts,
        BLACK,
    );
    if let Some(label) = &page.page_label {
        let lw = fonts.width(Weight::Regular, 8.0 * u, label);
        c.text(
            x + w - lw,
            top + 28.0 * u,
            8.0 * u,
            Weight::Regular,
            label,
            BLACK,
        );
    }
}

fn draw_map_area(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    model: &ExportModel,
    page: &MapPage,
    progress: &mut dyn FnMut(f32),
) {
    let u = page.u;
    let map = &page.map;
    c.push_clip(map.rect);
    c.fill(
        &Shape::rect(map.rect),
        ColorScheme::Seed.color(0, model.max_belief),
    );
    let (img, rect) = belief_raster(model, map);
    progress(0.4);
    c.image(&img, rect);
    drop(img);
    progress(0.6);
    // Grid through the reference point.
    let (rx, ry) = model.reference().point_in_map();
    let spacing = grid_spacing(map.s, f64::from(5.0 * u));
    let (x0, y0, x1, y1) = map.extent();
    let snap = page.snap_to_pixels;
    // Dense grids get hairlines so they do not darken the map.
    let weight = if spacing * map.s < f64::from(12.0 * u) {
        0.25
    } else {
        0.4
    };
    let line_w = if snap {
        (0.4 * u).round().max(1.0)
    } else {
        weight * u
    };
    let start = |p: f32, w: f32| if snap { p.round() } else { p - w / 2.0 };
    let mut k = ((x0 - rx) / spacing).ceil();
    while rx + k * spacing <= x1 {
        let (px, _) = map.to_canvas(rx + k * spacing, 0.0);
        c.fill(
            &Shape::rect(Rect::new(start(px, line_w), map.rect.y, line_w, map.rect.h)),
            render::GRID_LINE,
        );
        k += 1.0;
    }
    let mut k = ((y0 - ry) / spacing).ceil();
    while ry + k * spacing <= y1 {
        let (_, py) = map.to_canvas(0.0, ry + k * spacing);
        c.fill(
            &Shape::rect(Rect::new(map.rect.x, start(py, line_w), map.rect.w, line_w)),
            render::GRID_LINE,
        );
        k += 1.0;
    }
    // Paths, thinned to what the canvas can show.
    for (n, robot) in model.robots.iter().enumerate() {
        let color = PATH_COLORS
            .get(n % PATH_COLORS.len())
            .copied()
            .unwrap_or(render::PATH_BLUE);
        let pts = thin_path(&robot.path, map, 0.5 * u);
        if pts.len() > 1 {
            c.stroke(&Shape::polyline(&pts), 1.4 * u, color);
        }
    }
    progress(0.75);
    // Edge numbers: metres from the reference every 5 grid squares.
    let label_step = spacing * 5.0;
    let size = 6.0 * u;
    let mut k = ((x0 - rx) / label_step).ceil();
    while rx + k * label_step <= x1 {
        let (px, _) = map.to_canvas(rx + k * label_step, 0.0);
        let s = signed_metres(k * label_step);
        let w = fonts.width(Weight::Bold, size, &s);
        if px - w / 2.0 > map.rect.x + 2.0 * u && px + w / 2.0 < map.rect.right() - 2.0 * u {
            boxed_label(
                c,
                fonts,
                px - w / 2.0,
                map.rect.bottom() - 2.5 * u,
                size,
                &s,
                u,
            );
        }
        k += 1.0;
    }
    let mut k = ((y0 - ry) / label_step).ceil();
    while ry + k * label_step <= y1 {
        let (_, py) = map.to_canvas(0.0, ry + k * label_step);
        let s = signed_metres(k * label_step);
        let cap = fonts.cap_height(Weight::Bold, size);
        if py - cap > map.rect.y + 4.0 * u && py < map.rect.bottom() - 12.0 * u {
            boxed_label(c, fonts, map.rect.x + 2.5 * u, py + cap / 2.0, size, &s, u);
        }
        k += 1.0;
    }
    // Entry arrows (every robot's start; the reference one is labelled E).
    let reference = model.reference();
    for robot in &model.robots {
        if let Some(p) = robot.start {
            draw_entry(
                c,
                fonts,
                map,
                p,
                u,
                matches!(reference, Reference::Entry(e) if e == p),
            );
        }
    }
    let r = VICTIM_RADIUS * u;
    for f in &model.features {
        let (cx, cy) = map.to_canvas(f.x, f.y);
        feature_marker(c, fonts, (cx, cy), FEATURE_RADIUS * u, &f.kind, &f.label, u);
    }
    for v in &model.victims {
        let (cx, cy) = map.to_canvas(v.x, v.y);
        victim_marker(c, fonts, cx, cy, r, v.number);
    }
    c.pop_clip();
}

fn draw_entry(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    map: &MapPlacement,
    p: Pose2,
    u: f32,
    label: bool,
) {
    let (cx, cy) = map.to_canvas(p.x, p.y);
    let t = 11.0 * u;
    c.fill(&entry_arrow(cx, cy, p.theta, t + 1.6 * u), BLACK);
    c.fill(&entry_arrow(cx, cy, p.theta, t), ENTRY_FILL);
    if label {
        // Put the E on the side away from the heading.
        let (dx, dy) = (-(p.theta.cos() as f32), p.theta.sin() as f32);
        let size = 9.0 * u;
        let w = fonts.width(Weight::Bold, size, "E");
        let cap = fonts.cap_height(Weight::Bold, size);
        let (lx, ly) = (cx + dx * 12.0 * u, cy + dy * 12.0 * u);
        boxed_label(c, fonts, lx - w / 2.0, ly + cap / 2.0, size, "E", u);
    }
}

fn signed_metres(v: f64) -> String {
    let v = if v.abs() < 1e-9 { 0.0 } else { v };
    if v == 0.0 {
        "0".into()
    } else {
        format!("{v:+}").replace('-', "−")
    }
}

/// Path poses on the canvas, dropping those closer than `min_step` to the last kept one.
fn thin_path(path: &[Pose2], map: &MapPlacement, min_step: f32) -> Vec<(f32, f32)> {
    let mut out: Vec<(f32, f32)> = Vec::new();
    for (k, p) in path.iter().enumerate() {
        let q = map.to_canvas(p.x, p.y);
        let keep = match out.last() {
            None => true,
            Some(&(x, y)) => (q.0 - x).hypot(q.1 - y) >= min_step || k + 1 == path.len(),
        };
        if keep && q.0.is_finite() && q.1.is_finite() {
            out.push(q);
        }
    }
    out
}

fn draw_legend(c: &mut dyn Canvas, fonts: &Fonts, model: &ExportModel, page: &MapPage) {
    let u = page.u;
    let x = page.page.x + 20.0 * u;
    let top = page.map.rect.bottom() + 8.0 * u;
    let size = 7.2 * u;
    let row = 14.0 * u;
    let col_w = 122.0 * u;
    let sw = Rect::new(0.0, 0.0, 14.0 * u, 9.0 * u);
    // Column 1: map colours.
    let max = model.max_belief;
    let swatches: [(Rgb, &str); 3] = [
        (ColorScheme::Seed.color(-max, max), "Free (green)"),
        (ColorScheme::Seed.color(max, max), "Occupied / wall (red)"),
        (ColorScheme::Seed.color(0, max), "Unknown (black)"),
    ];
    for (k, (col, label)) in swatches.iter().enumerate() {
        let y = top + k as f32 * row;
        let r = Rect::new(x, y, sw.w, sw.h);
        c.fill(&Shape::rect(r), *col);
        c.stroke(&Shape::rect(r), 0.5 * u, BLACK);
        c.text(
            x + sw.w + 4.0 * u,
            y + 7.5 * u,
            size,
            Weight::Regular,
            label,
            BLACK,
        );
    }
    c.text(
        x,
        top + 3.0 * row + 6.0 * u,
        6.2 * u,
        Weight::Regular,
        "Brighter = more certain",
        GREY_TEXT,
    );
    // Column 2: drawn items.
    let x2 = x + col_w;
    let cy = |k: usize| top + k as f32 * row + sw.h / 2.0;
    let path_label = if model.robots.len() > 1 {
        "Robot paths (colour per robot)"
    } else {
        "Robot path"
    };
    c.fill(
        &Shape::rect(Rect::new(x2 - 2.0 * u, top - 2.0 * u, 20.0 * u, 4.0 * row)),
        BLACK,
    );
    c.stroke(
        &Shape::polyline(&[(x2 + 1.0 * u, cy(0)), (x2 + 15.0 * u, cy(0))]),
        1.6 * u,
        PATH_COLORS[0],
    );
    c.text(
        x2 + 22.0 * u,
        cy(0) + 2.6 * u,
        size,
        Weight::Regular,
        path_label,
        BLACK,
    );
    c.fill(&entry_arrow(x2 + 7.0 * u, cy(1), 0.0, 8.0 * u), ENTRY_FILL);
    c.text(
        x2 + 22.0 * u,
        cy(1) + 2.6 * u,
        size,
        Weight::Regular,
        "Entry E (arrow = start heading)",
        BLACK,
    );
    victim_marker(c, fonts, x2 + 8.0 * u, cy(2), 5.5 * u, 1);
    c.text(
        x2 + 22.0 * u,
        cy(2) + 2.6 * u,
        size,
        Weight::Regular,
        "Victim and its number",
        BLACK,
    );
    feature_marker(
        c,
        fonts,
        (x2 + 4.0 * u, cy(3)),
        4.5 * u,
        &FeatureKind::Hazard,
        "F",
        u,
    );
    feature_marker(
        c,
        fonts,
        (x2 + 13.0 * u, cy(3)),
        4.0 * u,
        &FeatureKind::Stairs,
        "F",
        u,
    );
    c.text(
        x2 + 22.0 * u,
        cy(3) + 2.6 * u,
        size,
        Weight::Regular,
        "Hazard / other feature (F-number)",
        BLACK,
    );
    // Column 3: scale bar, statements.
    let x3 = x2 + 158.0 * u;
    let bar_metres = [0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0]
        .into_iter()
        .rev()
        .find(|&m| m * page.map.s <= f64::from(110.0 * u))
        .unwrap_or(0.5);
    let bar_w = (bar_metres * page.map.s) as f32;
    let by = top + 6.0 * u;
    let half = bar_w / 2.0;
    c.fill(&Shape::rect(Rect::new(x3, by, half, 4.0 * u)), BLACK);
    c.fill(&Shape::rect(Rect::new(x3 + half, by, half, 4.0 * u)), WHITE);
    c.stroke(
        &Shape::rect(Rect::new(x3, by, bar_w, 4.0 * u)),
        0.6 * u,
        BLACK,
    );
    let lbl = |v: f64| {
        if v.fract() == 0.0 {
            format!("{v:.0}")
        } else {
            format!("{v}")
        }
    };
    c.text(
        x3 - 2.0 * u,
        by + 12.0 * u,
        6.5 * u,
        Weight::Regular,
        "0",
        BLACK,
    );
    text_centred(
        c,
        fonts,
        (x3 + half, by + 12.0 * u),
        6.5 * u,
        Weight::Regular,
        &lbl(bar_metres / 2.0),
        BLACK,
    );
    c.text(
        x3 + bar_w - 2.0 * u,
        by + 12.0 * u,
        6.5 * u,
        Weight::Regular,
        &format!("{} m", lbl(bar_metres)),
        BLACK,
    );
    let spacing = grid_spacing(page.map.s, f64::from(5.0 * u));
    let reference = model.reference();
    let statements = [
        (Weight::Bold, page.scale_statement.clone()),
        (
            Weight::Regular,
            format!(
                "Grid: {} m squares, lines through {}",
                lbl(spacing),
                match reference {
                    Reference::Entry(_) => "E",
                    Reference::MapOrigin => "the map origin",
                }
            ),
        ),
        (
            Weight::Regular,
            format!(
                "Edge numbers and tables: metres from {}",
                reference.describe()
            ),
        ),
        (
            Weight::Regular,
            "(x to the right, y up, as drawn)".to_string(),
        ),
    ];
    let avail = page.page.right() - 20.0 * u - x3 - 60.0 * u;
    for (k, (w, s)) in statements.iter().enumerate() {
        let s = fit_line(fonts, *w, 6.8 * u, s, avail);
        c.text(
            x3,
            by + 24.0 * u + k as f32 * 10.0 * u,
            6.8 * u,
            *w,
            &s,
            BLACK,
        );
    }
    // Orientation arrow, far right.
    let ox = page.page.right() - 40.0 * u;
    let oy = top + 30.0 * u;
    draw_orientation(c, fonts, ox, oy, u, model.north_in_map);
}

/// An arrow from `(ox, oy)` towards map-frame `angle` (CCW from +x), labelled at its tip.
fn axis_arrow(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    (ox, oy): (f32, f32),
    angle: f64,
    u: f32,
    label: &str,
) {
    let len = 20.0 * u;
    let (dx, dy) = (angle.cos() as f32, -(angle.sin() as f32));
    let tip = (ox + dx * len, oy + dy * len);
    c.stroke(
        &Shape::polyline(&[(ox, oy), (tip.0 - dx * 4.0 * u, tip.1 - dy * 4.0 * u)]),
        1.4 * u,
        BLACK,
    );
    let (nx, ny) = (-dy, dx);
    c.fill(
        &Shape::polygon(&[
            tip,
            (
                tip.0 - dx * 7.0 * u + nx * 3.2 * u,
                tip.1 - dy * 7.0 * u + ny * 3.2 * u,
            ),
            (
                tip.0 - dx * 7.0 * u - nx * 3.2 * u,
                tip.1 - dy * 7.0 * u - ny * 3.2 * u,
            ),
        ]),
        BLACK,
    );
    let size = 8.0 * u;
    let cap = fonts.cap_height(Weight::Bold, size);
    text_centred(
        c,
        fonts,
        (tip.0 + dx * 6.0 * u, tip.1 + dy * 6.0 * u + cap / 2.0),
        size,
        Weight::Bold,
        label,
        BLACK,
    );
}

fn draw_orientation(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    ox: f32,
    oy: f32,
    u: f32,
    north: Option<f64>,
) {
    match north {
        Some(n) => {
            axis_arrow(c, fonts, (ox, oy), n, u, "N");
            text_centred(
                c,
                fonts,
                (ox, oy + 16.0 * u),
                6.2 * u,
                Weight::Regular,
                "North (compass)",
                BLACK,
            );
        }
        None => {
            let origin = (ox - 10.0 * u, oy + 4.0 * u);
            axis_arrow(c, fonts, origin, 0.0, u, "x");
            axis_arrow(c, fonts, origin, std::f64::consts::FRAC_PI_2, u, "y");
            text_centred(
                c,
                fonts,
                (ox, oy + 16.0 * u),
                6.2 * u,
                Weight::Regular,
                "Map frame, ",
                BLACK,
            );
            text_centred(
                c,
                fonts,
                (ox, oy + 24.0 * u),
                6.2 * u,
                Weight::Regular,
                "north unknown",
                BLACK,
            );
        }
    }
}

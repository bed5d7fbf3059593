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
use super::symbols::{
    AGE_COLORS, AGE_LABELS, ROUTE_COLOR, age_class, feature_symbol, outline_at, status_badge,
};
use crate::mapping::coverage::Square;
use crate::mapping::geometry::Pose2;
use crate::mapping::grid::CellIndex;
use crate::mapping::render::{self, ColorScheme, Rgb};
use crate::session::annotations::{FeatureKind, VictimStatus};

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
/// Height of the title block in `u` (four lines: title and incident, prepared by and when, the
/// data's time range, the map's cells and searched area: NWCG's STANDL).
pub const TITLE_H: f32 = 62.0;
/// Height of the legend band in `u` (colour key, drawn items, scale, orientation; then a strip of
/// the feature symbols and victim statuses on the map).
pub const LEGEND_H: f32 = 104.0;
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
    /// What the page shows.
    pub kind: PageKind,
}

/// The kinds of map page.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PageKind {
    /// The briefing's map: beliefs, paths, routes, markers.
    #[default]
    Briefing,
    /// The searched area: the map greyed, each metre square coloured by when a beam last touched
    /// it, paths and victims for orientation.
    Coverage,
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

/// The coverage page's raster: the belief raster in grey, each observed metre square tinted with
/// the colour of its age class.
pub fn coverage_raster(model: &ExportModel, map: &MapPlacement) -> (RgbImage, Rect) {
    let (mut img, rect) = belief_raster(model, map);
    let (w, h) = img.dimensions();
    if w == 0 || h == 0 {
        return (img, rect);
    }
    let sx = f64::from(rect.w) / f64::from(w);
    let sy = f64::from(rect.h) / f64::from(h);
    for (px, py, p) in img.enumerate_pixels_mut() {
        let grey = ((u16::from(p.0[0]) * 3 + u16::from(p.0[1]) * 5 + u16::from(p.0[2]) * 2) / 10)
            .min(255) as u8;
        // Dim the map so the age colours stand out, keep walls lighter than free space.
        let base = 40 + grey / 2;
        let (cx, cy) = (
            rect.x + ((f64::from(px) + 0.5) * sx) as f32,
            rect.y + ((f64::from(py) + 0.5) * sy) as f32,
        );
        let (x, y) = map.to_map(cx, cy);
        let tint = model
            .coverage
            .as_ref()
            .and_then(|c| Square::containing(x, y).and_then(|sq| c.age_s(sq)))
            .and_then(|age| AGE_COLORS.get(age_class(age)).copied());
        p.0 = match tint {
            Some(c) => [
                ((u16::from(c[0]) * 3 + u16::from(base) * 2) / 5) as u8,
                ((u16::from(c[1]) * 3 + u16::from(base) * 2) / 5) as u8,
                ((u16::from(c[2]) * 3 + u16::from(base) * 2) / 5) as u8,
            ],
            None => [base, base, base],
        };
    }
    (img, rect)
}

/// "2026-05-01 14:03:22–14:37:10 UTC" for the data's time range, or the robot clock's seconds when
/// the timestamps are not calendar times (a log that counts from zero).
pub fn format_data_time(range: Option<(f64, f64)>) -> String {
    let Some((a, b)) = range else {
        return "not recorded".into();
    };
    // Unix times between 2000 and 2100: the clock of a robot or a logging PC.
    let calendar = |t: f64| (946_684_800.0..4_102_444_800.0).contains(&t);
    let to_utc = |t: f64| chrono::DateTime::from_timestamp(t.floor() as i64, 0);
    if calendar(a)
        && calendar(b)
        && let (Some(ta), Some(tb)) = (to_utc(a), to_utc(b))
    {
        return if ta.date_naive() == tb.date_naive() {
            format!(
                "{}–{} UTC",
                ta.format("%Y-%m-%d %H:%M:%S"),
                tb.format("%H:%M:%S")
            )
        } else {
            format!(
                "{} UTC to {} UTC",
                ta.format("%Y-%m-%d %H:%M:%S"),
                tb.format("%Y-%m-%d %H:%M:%S")
            )
        };
    }
    format!(
        "robot clock {a:.1} s to {b:.1} s ({:.0} s of data)",
        (b - a).max(0.0)
    )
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

/// Draws a victim marker (white disc, magenta ring, bold number), its status badge (upper right:
/// `L` green alive and responsive, `L` orange alive and unresponsive, `D` deceased, `?` unknown;
/// none while not set) and, for several persons, `×N` (lower right).
#[allow(clippy::too_many_arguments)]
pub fn victim_marker_with_status(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    (cx, cy): (f32, f32),
    r: f32,
    number: u32,
    status: Option<VictimStatus>,
    persons: u32,
) {
    victim_marker(c, fonts, cx, cy, r, number);
    if let Some((letter, colour)) = status_badge(status) {
        let (bx, by, br) = (cx + 0.85 * r, cy - 0.85 * r, 0.48 * r);
        c.fill(&Shape::circle(bx, by, br * 1.18), WHITE);
        c.fill(&Shape::circle(bx, by, br), colour);
        let size = br * 1.35;
        let cap = fonts.cap_height(Weight::Bold, size);
        text_centred(
            c,
            fonts,
            (bx, by + cap / 2.0),
            size,
            Weight::Bold,
            letter,
            WHITE,
        );
    }
    if persons > 1 {
        let label = format!("×{persons}");
        let size = 0.75 * r;
        let w = fonts.width(Weight::Bold, size, &label);
        let cap = fonts.cap_height(Weight::Bold, size);
        let (x, base) = (cx + 0.7 * r, cy + 0.9 * r + cap / 2.0);
        c.fill(
            &Shape::rect(Rect::new(
                x - 0.12 * r,
                base - cap - 0.12 * r,
                w + 0.24 * r,
                cap + 0.24 * r,
            )),
            WHITE,
        );
        c.text(x, base, size, Weight::Bold, &label, BLACK);
    }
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

/// Draws a feature marker: its kind's symbol ([`super::symbols`]) outlined in black, with its
/// label inside.
pub fn feature_marker(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    (cx, cy): (f32, f32),
    r: f32,
    kind: &FeatureKind,
    label: &str,
    u: f32,
) {
    let sym = feature_symbol(kind);
    c.fill(&Shape::polygon(&outline_at(&sym, (cx, cy), r, 0.0)), BLACK);
    c.fill(
        &Shape::polygon(&outline_at(&sym, (cx, cy), r, 0.8 * u)),
        sym.fill,
    );
    if label.is_empty() {
        return;
    }
    let size = if label.len() <= 2 { r * 0.8 } else { r * 0.62 };
    let cap = fonts.cap_height(Weight::Bold, size);
    let (lx, ly) = (cx + sym.label_at.0 * r, cy + sym.label_at.1 * r);
    text_centred(
        c,
        fonts,
        (lx, ly + cap / 2.0),
        size,
        Weight::Bold,
        label,
        sym.ink,
    );
}

/// Splits a polyline into dashes of `on` canvas units separated by gaps of `off`.
pub fn dashes(points: &[(f32, f32)], on: f32, off: f32) -> Vec<Vec<(f32, f32)>> {
    let mut out: Vec<Vec<(f32, f32)>> = Vec::new();
    let mut cur: Vec<(f32, f32)> = Vec::new();
    let (mut drawing, mut left) = (true, on);
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b.0 - a.0).hypot(b.1 - a.1);
        if !(len.is_finite() && len > 0.0) {
            continue;
        }
        let mut pos = 0.0f32;
        if drawing && cur.is_empty() {
            cur.push(a);
        }
        while len - pos > left {
            pos += left;
            let f = pos / len;
            let p = (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
            if drawing {
                cur.push(p);
                out.push(std::mem::take(&mut cur));
            } else {
                cur.push(p);
            }
            drawing = !drawing;
            left = if drawing { on } else { off };
        }
        left -= len - pos;
        if drawing {
            cur.push(b);
        } else {
            cur.clear();
        }
    }
    if cur.len() > 1 {
        out.push(cur);
    }
    out
}

/// The point halfway along a polyline.
fn halfway(points: &[(f32, f32)]) -> Option<(f32, f32)> {
    let seg = |w: &[(f32, f32)]| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1);
    let total: f32 = points.windows(2).map(seg).sum();
    let mut left = total / 2.0;
    for w in points.windows(2) {
        let l = seg(w);
        if l >= left && l > 0.0 {
            let f = left / l;
            return Some((
                w[0].0 + (w[1].0 - w[0].0) * f,
                w[0].1 + (w[1].1 - w[0].1) * f,
            ));
        }
        left -= l;
    }
    points.first().copied()
}

/// Draws the routes to the victims: dashed yellow over a black casing, each labelled with the
/// victim's number and its length halfway along.
fn draw_routes(c: &mut dyn Canvas, fonts: &Fonts, model: &ExportModel, map: &MapPlacement, u: f32) {
    for vr in &model.routes {
        let Ok(route) = &vr.outcome else { continue };
        let pts: Vec<(f32, f32)> = route
            .points_in_map
            .iter()
            .map(|p| map.to_canvas(p[0], p[1]))
            .collect();
        if pts.len() < 2 {
            continue;
        }
        c.stroke(&Shape::polyline(&pts), 3.4 * u, BLACK);
        for dash in dashes(&pts, 5.0 * u, 3.0 * u) {
            c.stroke(&Shape::polyline(&dash), 1.9 * u, ROUTE_COLOR);
        }
        if let Some((hx, hy)) = halfway(&pts) {
            let label = format!("{}: {:.1} m", vr.number, route.length_m);
            let size = 6.0 * u;
            let w = fonts.width(Weight::Bold, size, &label);
            let cap = fonts.cap_height(Weight::Bold, size);
            let (x, base) = (hx + 3.0 * u, hy - 3.0 * u);
            let bg = Rect::new(
                x - 1.2 * u,
                base - cap - 1.2 * u,
                w + 2.4 * u,
                cap + 2.4 * u,
            );
            c.fill(&Shape::rect(bg), ROUTE_COLOR);
            c.stroke(&Shape::rect(bg), 0.5 * u, BLACK);
            c.text(x, base, size, Weight::Bold, &label, BLACK);
        }
    }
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

/// "not recorded" for an empty field, so the page says it is missing rather than hiding it.
fn or_missing(s: &str) -> &str {
    let t = s.trim();
    if t.is_empty() { "not recorded" } else { t }
}

fn draw_title_block(c: &mut dyn Canvas, fonts: &Fonts, model: &ExportModel, page: &MapPage) {
    let u = page.u;
    let x = page.page.x + 20.0 * u;
    let w = page.page.w - 40.0 * u;
    let top = page.page.y + 8.0 * u;
    let right_w = 170.0 * u;
    let m = &model.mission;
    let heading = match page.kind {
        PageKind::Briefing => "Rescue map",
        PageKind::Coverage => "Searched area",
    };
    let title = fit_line(
        fonts,
        Weight::Bold,
        15.0 * u,
        &format!("{heading}: {}", model.title()),
        w - right_w,
    );
    c.text(x, top + 15.0 * u, 15.0 * u, Weight::Bold, &title, BLACK);
    let incident = format!("Incident {}", or_missing(&m.incident_id));
    let incident = fit_line(fonts, Weight::Bold, 10.0 * u, &incident, right_w - 10.0 * u);
    let iw = fonts.width(Weight::Bold, 10.0 * u, &incident);
    c.text(
        x + w - iw,
        top + 15.0 * u,
        10.0 * u,
        Weight::Bold,
        &incident,
        BLACK,
    );
    let robots: Vec<&str> = model.robots.iter().map(|r| r.name.as_str()).collect();
    let line2 = format!(
        "Prepared by {}   ·   Prepared {}   ·   Robot{}: {}",
        or_missing(&m.operator),
        format_time(model.exported),
        if robots.len() == 1 { "" } else { "s" },
        if robots.is_empty() {
            "none".to_string()
        } else {
            robots.join(", ")
        },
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
        "Data shown: {}   ·   Mission start: {}",
        format_data_time(model.data_time_s),
        m.started.map_or("not recorded".to_string(), format_time),
    );
    c.text(
        x,
        top + 39.0 * u,
        8.0 * u,
        Weight::Regular,
        &fit_line(fonts, Weight::Regular, 8.0 * u, &line3, w - right_w),
        BLACK,
    );
    let sa = &model.searched;
    let line4 = format!(
        "Map: {} m cells ({})   ·   Searched: {:.0} m² observed, {:.0} % of the map's bounding area",
        model.grid.resolution(),
        if model.layer_names.is_empty() {
            "no map layer".to_string()
        } else {
            model.layer_names.join(" under ")
        },
        sa.observed_m2,
        sa.fraction * 100.0,
    );
    c.text(
        x,
        top + 49.0 * u,
        7.0 * u,
        Weight::Regular,
        &fit_line(fonts, Weight::Regular, 7.0 * u, &line4, w - 60.0 * u),
        GREY_TEXT,
    );
    let persons: u32 = model.victims.iter().map(|v| v.persons).sum();
    let counts = if persons as usize == model.victims.len() {
        format!(
            "Victims: {}   Features: {}",
            model.victims.len(),
            model.features.len()
        )
    } else {
        format!(
            "Victims: {} ({persons} persons)   Features: {}",
            model.victims.len(),
            model.features.len()
        )
    };
    let cw = fonts.width(Weight::Bold, 8.5 * u, &counts);
    c.text(
        x + w - cw,
        top + 28.0 * u,
        8.5 * u,
        Weight::Bold,
        &counts,
        BLACK,
    );
    if let Some(label) = &page.page_label {
        let lw = fonts.width(Weight::Regular, 8.0 * u, label);
        c.text(
            x + w - lw,
            top + 39.0 * u,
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
    let (img, rect) = match page.kind {
        PageKind::Briefing => belief_raster(model, map),
        PageKind::Coverage => coverage_raster(model, map),
    };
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
        // Stretches the pose graph is not sure of to the metre are dotted: the path is there,
        // but the team should not trust where it is to the room.
        for (unsure, pts) in thin_path_runs(&robot.path, &robot.unsure_poses(), map, 0.5 * u) {
            if pts.len() < 2 {
                continue;
            }
            if unsure {
                for dot in dashes(&pts, 1.0 * u, 2.2 * u) {
                    c.stroke(&Shape::polyline(&dot), 1.6 * u, color);
                }
            } else {
                c.stroke(&Shape::polyline(&pts), 1.4 * u, color);
            }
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
    if page.kind == PageKind::Briefing {
        draw_routes(c, fonts, model, map, u);
    }
    let r = VICTIM_RADIUS * u;
    for f in &model.features {
        let (cx, cy) = map.to_canvas(f.x, f.y);
        feature_marker(c, fonts, (cx, cy), FEATURE_RADIUS * u, &f.kind, &f.label, u);
    }
    for v in &model.victims {
        let (cx, cy) = map.to_canvas(v.x, v.y);
        victim_marker_with_status(c, fonts, (cx, cy), r, v.number, v.status, v.persons);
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

/// Path poses on the canvas, dropping those closer than `min_step` to the last kept one, in runs
/// of poses with the same `flags` entry (a pose without one counts as false); consecutive runs
/// share their joining point so that the drawn path has no gap.
fn thin_path_runs(
    path: &[Pose2],
    flags: &[bool],
    map: &MapPlacement,
    min_step: f32,
) -> Vec<(bool, Vec<(f32, f32)>)> {
    let mut runs: Vec<(bool, Vec<(f32, f32)>)> = Vec::new();
    for (k, p) in path.iter().enumerate() {
        let q = map.to_canvas(p.x, p.y);
        if !(q.0.is_finite() && q.1.is_finite()) {
            continue;
        }
        let flag = flags.get(k).copied().unwrap_or(false);
        match runs.last_mut() {
            Some((f, pts)) if *f == flag => {
                let far = pts
                    .last()
                    .is_none_or(|&(x, y)| (q.0 - x).hypot(q.1 - y) >= min_step);
                if far || k + 1 == path.len() {
                    pts.push(q);
                }
            }
            Some((_, pts)) => {
                let joint = pts.last().copied();
                runs.push((flag, joint.into_iter().chain([q]).collect()));
            }
            None => runs.push((flag, vec![q])),
        }
    }
    runs
}

fn draw_legend(c: &mut dyn Canvas, fonts: &Fonts, model: &ExportModel, page: &MapPage) {
    let u = page.u;
    let x = page.page.x + 20.0 * u;
    let top = page.map.rect.bottom() + 8.0 * u;
    let size = 7.2 * u;
    let row = 14.0 * u;
    let col_w = 122.0 * u;
    let sw = Rect::new(0.0, 0.0, 14.0 * u, 9.0 * u);
    let swatch = |c: &mut dyn Canvas, (sx, sy): (f32, f32), col: Rgb, label: &str| {
        let r = Rect::new(sx, sy, sw.w, sw.h);
        c.fill(&Shape::rect(r), col);
        c.stroke(&Shape::rect(r), 0.5 * u, BLACK);
        c.text(
            sx + sw.w + 4.0 * u,
            sy + 7.5 * u,
            size,
            Weight::Regular,
            label,
            BLACK,
        );
    };
    let x2 = x + col_w;
    match page.kind {
        PageKind::Briefing => {
            // Column 1: map colours.
            let max = model.max_belief;
            let swatches: [(Rgb, &str); 3] = [
                (ColorScheme::Seed.color(-max, max), "Free (green)"),
                (ColorScheme::Seed.color(max, max), "Occupied / wall (red)"),
                (ColorScheme::Seed.color(0, max), "Unknown (black)"),
            ];
            for (k, (col, label)) in swatches.iter().enumerate() {
                swatch(c, (x, top + k as f32 * row), *col, label);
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
            draw_legend_items(c, fonts, model, (x2, top), row, sw.h, u);
        }
        PageKind::Coverage => {
            // Columns 1 and 2: the age classes, then what was searched.
            for (k, (col, label)) in AGE_COLORS.iter().zip(AGE_LABELS).enumerate() {
                let (cx, cy) = if k < 3 {
                    (x, top + k as f32 * row)
                } else {
                    (x2, top + (k - 3) as f32 * row)
                };
                swatch(c, (cx, cy), *col, label);
            }
            swatch(c, (x2, top + 2.0 * row), [90, 90, 90], "never observed");
            let as_of = match model.coverage.as_ref().and_then(|c| c.latest_time()) {
                Some(t) => format!(
                    "Last observed: age at the end of the data ({})",
                    format_data_time(Some((t, t)))
                        .split('–')
                        .next()
                        .unwrap_or("")
                ),
                None => "Last observed: no scans were recorded with this map".to_string(),
            };
            let sa = &model.searched;
            for (k, line) in [
                as_of,
                format!(
                    "Observed: {} cells, {:.0} m², {:.0} % of the map's bounding area",
                    sa.observed_cells,
                    sa.observed_m2,
                    sa.fraction * 100.0
                ),
            ]
            .iter()
            .enumerate()
            {
                c.text(
                    x,
                    top + 3.0 * row + 6.0 * u + k as f32 * 8.5 * u,
                    6.2 * u,
                    Weight::Regular,
                    &fit_line(
                        fonts,
                        Weight::Regular,
                        6.2 * u,
                        line,
                        2.0 * col_w + 30.0 * u,
                    ),
                    GREY_TEXT,
                );
            }
        }
    }
    draw_symbol_strip(c, fonts, model, page, top + 4.0 * row + 12.0 * u);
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

/// Column 2 of the briefing legend: path, route, entry, victim.
fn draw_legend_items(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    model: &ExportModel,
    (x2, top): (f32, f32),
    row: f32,
    swatch_h: f32,
    u: f32,
) {
    let size = 7.2 * u;
    let cy = |k: usize| top + k as f32 * row + swatch_h / 2.0;
    let unsure = model
        .robots
        .iter()
        .any(|r| r.unsure_poses().contains(&true));
    let off = format!("{} m", super::briefing::UNSURE_POSITION_M);
    let path_labels: Vec<String> = match (model.robots.len() > 1, unsure) {
        (true, false) => vec!["Robot paths (colour per robot)".into()],
        (false, false) => vec!["Robot path".into()],
        (true, true) => vec![
            format!("Robot paths (colour per robot; dotted: may be off > {off})"),
            format!("Robot paths (dotted: may be off > {off})"),
            format!("Paths (dotted: off > {off})"),
        ],
        (false, true) => vec![
            format!("Robot path (dotted: position may be off > {off})"),
            format!("Robot path (dotted: may be off > {off})"),
            format!("Path (dotted: off > {off})"),
        ],
    };
    let path_labels: Vec<&str> = path_labels.iter().map(String::as_str).collect();
    c.fill(
        &Shape::rect(Rect::new(x2 - 2.0 * u, top - 2.0 * u, 20.0 * u, 4.0 * row)),
        BLACK,
    );
    c.stroke(
        &Shape::polyline(&[(x2 + 1.0 * u, cy(0)), (x2 + 15.0 * u, cy(0))]),
        1.6 * u,
        PATH_COLORS[0],
    );
    let route = [(x2 + 1.0 * u, cy(1)), (x2 + 15.0 * u, cy(1))];
    for dash in dashes(&route, 5.0 * u, 3.0 * u) {
        c.stroke(&Shape::polyline(&dash), 1.9 * u, ROUTE_COLOR);
    }
    c.fill(&entry_arrow(x2 + 7.0 * u, cy(2), 0.0, 8.0 * u), ENTRY_FILL);
    victim_marker(c, fonts, x2 + 8.0 * u, cy(3), 5.5 * u, 1);
    let entry_label: &[&str] = match model.route_entries.first() {
        Some(e) if e.label != "E" => &[
            "Entry E (start); routes from the entry markers",
            "Entry E; routes from entry markers",
        ],
        _ => &[
            "Entry E (arrow = start heading)",
            "Entry E (arrow = heading)",
        ],
    };
    // Column 3 starts 158 u right of column 2; a label must end before it (the scale bar's
    // numbers sit there). The longer wording where it fits, else a shorter one.
    let max_w = 158.0 * u - 22.0 * u - 6.0 * u;
    for (k, labels) in [
        &path_labels[..],
        &[
            "Route to victim n, its length (searched space)",
            "Route to victim n, its length",
        ],
        entry_label,
        &[
            "Victim and its number (badge: status)",
            "Victim n (badge: status)",
        ],
    ]
    .iter()
    .enumerate()
    {
        c.text(
            x2 + 22.0 * u,
            cy(k) + 2.6 * u,
            size,
            Weight::Regular,
            &first_that_fits(fonts, Weight::Regular, size, labels, max_w),
            BLACK,
        );
    }
}

/// The first of `options` (longest wording first) that fits in `max_w`, else the last one cut
/// to fit.
fn first_that_fits(
    fonts: &Fonts,
    weight: Weight,
    size: f32,
    options: &[&str],
    max_w: f32,
) -> String {
    options
        .iter()
        .find(|o| fonts.width(weight, size, o) <= max_w)
        .map_or_else(
            || {
                fit_line(
                    fonts,
                    weight,
                    size,
                    options.last().copied().unwrap_or(""),
                    max_w,
                )
            },
            |o| (*o).to_string(),
        )
}

/// The strip under the legend: the symbol of every feature kind on the map, then the victim
/// status badges. Flows over two lines at most.
fn draw_symbol_strip(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    model: &ExportModel,
    page: &MapPage,
    y: f32,
) {
    let u = page.u;
    let x0 = page.page.x + 20.0 * u;
    let right = page.page.right() - 20.0 * u;
    let size = 6.6 * u;
    let line_h = 11.0 * u;
    let mut kinds: Vec<FeatureKind> = Vec::new();
    for f in &model.features {
        let k = match &f.kind {
            FeatureKind::Other(_) => FeatureKind::Other(String::new()),
            k => k.clone(),
        };
        if !kinds.contains(&k) {
            kinds.push(k);
        }
    }
    kinds.sort_by_key(|k| {
        super::symbols::legend_kinds()
            .iter()
            .position(|l| l == k)
            .unwrap_or(usize::MAX)
    });
    enum Item {
        Feature(FeatureKind),
        Status(VictimStatus),
        Text(&'static str),
    }
    let mut items: Vec<Item> = Vec::new();
    if !kinds.is_empty() {
        items.push(Item::Text("Features:"));
        items.extend(kinds.into_iter().map(Item::Feature));
    }
    if !model.victims.is_empty() {
        items.push(Item::Text("Victim status:"));
        items.extend(VictimStatus::ALL.into_iter().map(Item::Status));
        items.push(Item::Text("(no badge: not set)"));
    }
    let (mut cx, mut line) = (x0, 0);
    for item in items {
        let label = match &item {
            Item::Feature(FeatureKind::Other(_)) => "Other (labelled)".to_string(),
            Item::Feature(k) => k.label().to_string(),
            Item::Status(s) => s.label().to_string(),
            Item::Text(t) => (*t).to_string(),
        };
        let bold = matches!(item, Item::Text(t) if t.ends_with(':'));
        let weight = if bold { Weight::Bold } else { Weight::Regular };
        let icon = if matches!(item, Item::Text(_)) {
            0.0
        } else {
            11.0 * u
        };
        let w = icon + fonts.width(weight, size, &label) + 8.0 * u;
        if cx + w > right && cx > x0 {
            line += 1;
            cx = x0;
            if line > 1 {
                break;
            }
        }
        let base = y + line as f32 * line_h;
        let mid = base - 2.4 * u;
        match &item {
            Item::Feature(k) => feature_marker(c, fonts, (cx + 4.5 * u, mid), 3.6 * u, k, "", u),
            Item::Status(st) => {
                if let Some((letter, colour)) = status_badge(Some(*st)) {
                    c.fill(&Shape::circle(cx + 4.5 * u, mid, 4.0 * u), colour);
                    let cap = fonts.cap_height(Weight::Bold, 5.6 * u);
                    text_centred(
                        c,
                        fonts,
                        (cx + 4.5 * u, mid + cap / 2.0),
                        5.6 * u,
                        Weight::Bold,
                        letter,
                        WHITE,
                    );
                }
            }
            Item::Text(_) => {}
        }
        c.text(cx + icon, base, size, weight, &label, BLACK);
        cx += w;
    }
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

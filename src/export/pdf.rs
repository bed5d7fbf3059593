//! The PDF briefing for the rescue team (krilla).
//!
//! Page 1: the map page of [`super::mappage`], fitted to the paper (portrait or landscape, whichever
//! shows the map larger) at a standard scale 1:N that is printed on the page. Following pages: the
//! victims table (number, position in metres from the entry point, time found, robot, note) and the
//! features table; long notes wrap, rows flow across pages with the header repeated, and a row
//! taller than a page is continued on the next one.
//!
//! All text is real text in the embedded (subsetted) DejaVu Sans, so `pdftotext` extracts it.
//! Space: PDF points, origin top-left (krilla's convention), y down.

use std::path::Path;
use std::sync::Arc;

use chrono::{Datelike, Timelike};
use image::RgbImage;
use krilla::Document;
use krilla::color::rgb;
use krilla::geom::{PathBuilder, Point, Size, Transform};
use krilla::image::{BitsPerComponent, CustomImage, Image, ImageColorspace};
use krilla::metadata::{DateTime, Metadata};
use krilla::num::NormalizedF32;
use krilla::page::PageSettings;
use krilla::paint::{Fill, FillRule, LineCap, LineJoin, Stroke};
use krilla::surface::Surface;
use krilla::text::{Font, TextDirection};

use super::briefing::{ExportModel, Reference};
use super::canvas::{Canvas, Rect, Seg, Shape};
use super::fonts::{BOLD_TTF, Fonts, REGULAR_TTF, Weight, fonts};
use super::mappage::{self, LEGEND_H, MapPage, MapPlacement, TITLE_H, draw_map_page, fit_line};
use super::{ExportError, Paper, write_file};
use crate::mapping::render::Rgb;

/// Options of the PDF briefing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PdfOptions {
    /// Paper size.
    pub paper: Paper,
    /// Add the searched-area page (last-observed ages) after the map page.
    pub coverage_page: bool,
}

/// One PDF point in metres (1/72 in).
const METRES_PER_POINT: f64 = 0.0254 / 72.0;
/// Space around the map's content, metres.
const MAP_MARGIN_M: f64 = 0.5;

/// The standard scale denominators tried: 1, 1.5, 2, 2.5, 3, 4, 5, 7.5 × 10ᵏ from 1:10 on — round
/// numbers a reader can work with (1 cm on paper = 3 m at 1:300).
fn scale_candidates() -> impl Iterator<Item = u64> {
    (1..8u32).flat_map(|e| [10u64, 15, 20, 25, 30, 40, 50, 75].map(move |m| m * 10u64.pow(e) / 10))
}

/// The smallest standard scale 1:N at which `extent_m` fits in `area` points.
fn fit_scale(extent_w_m: f64, extent_h_m: f64, area_w_pt: f64, area_h_pt: f64) -> u64 {
    let needed = (extent_w_m / (area_w_pt * METRES_PER_POINT))
        .max(extent_h_m / (area_h_pt * METRES_PER_POINT));
    let mut all: Vec<u64> = scale_candidates().collect();
    all.sort_unstable();
    all.into_iter()
        .find(|&n| n as f64 >= needed)
        .unwrap_or(100_000_000)
}

/// Lays out page 1 for a paper size: orientation, scale and the map's placement.
pub fn map_page_layout(model: &ExportModel, paper: Paper) -> (MapPage, u64) {
    let (pw, ph) = paper.size_pt();
    let (x0, y0, x1, y1) = model.extent_in_map().unwrap_or((-5.0, -5.0, 5.0, 5.0));
    let (ew, eh) = (x1 - x0 + 2.0 * MAP_MARGIN_M, y1 - y0 + 2.0 * MAP_MARGIN_M);
    let area = |w: f32, h: f32| {
        Rect::new(
            20.0,
            TITLE_H + 8.0,
            w - 40.0,
            h - TITLE_H - 8.0 - LEGEND_H - 4.0,
        )
    };
    let portrait = area(pw, ph);
    let landscape = area(ph, pw);
    let n_p = fit_scale(ew, eh, f64::from(portrait.w), f64::from(portrait.h));
    let n_l = fit_scale(ew, eh, f64::from(landscape.w), f64::from(landscape.h));
    let (page, rect, n) = if n_l < n_p {
        (Rect::new(0.0, 0.0, ph, pw), landscape, n_l)
    } else {
        (Rect::new(0.0, 0.0, pw, ph), portrait, n_p)
    };
    let s = 1.0 / (n as f64 * METRES_PER_POINT);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let map = MapPlacement {
        rect,
        x0: cx - f64::from(rect.w) / s / 2.0,
        y1: cy + f64::from(rect.h) / s / 2.0,
        s,
    };
    let page = MapPage {
        page,
        u: 1.0,
        map,
        scale_statement: format!("Scale 1:{n} on {} · print at actual size", paper.label()),
        page_label: None,
        snap_to_pixels: false,
        kind: mappage::PageKind::Briefing,
    };
    (page, n)
}

/// An RGB image handed to krilla without an alpha channel.
#[derive(Clone, Hash)]
struct RgbPixels {
    data: Arc<Vec<u8>>,
    width: u32,
    height: u32,
}

impl CustomImage for RgbPixels {
    fn color_channel(&self) -> &[u8] {
        &self.data
    }
    fn alpha_channel(&self) -> Option<&[u8]> {
        None
    }
    fn bits_per_component(&self) -> BitsPerComponent {
        BitsPerComponent::Eight
    }
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
    fn icc_profile(&self) -> Option<&[u8]> {
        None
    }
    fn color_space(&self) -> ImageColorspace {
        ImageColorspace::Rgb
    }
}

/// The PDF backend of [`Canvas`].
struct PdfCanvas<'s, 'p> {
    surface: &'s mut Surface<'p>,
    regular: Font,
    bold: Font,
}

fn paint(c: Rgb) -> krilla::paint::Paint {
    rgb::Color::new(c[0], c[1], c[2]).into()
}

fn krilla_path(shape: &Shape) -> Option<krilla::geom::Path> {
    let mut pb = PathBuilder::new();
    for seg in &shape.segs {
        match *seg {
            Seg::Move(x, y) => pb.move_to(x, y),
            Seg::Line(x, y) => pb.line_to(x, y),
            Seg::Cubic(a, b, c, d, e, f) => pb.cubic_to(a, b, c, d, e, f),
            Seg::Close => pb.close(),
        }
    }
    pb.finish()
}

impl Canvas for PdfCanvas<'_, '_> {
    fn fill(&mut self, shape: &Shape, color: Rgb) {
        if let Some(p) = krilla_path(shape) {
            self.surface.set_stroke(None);
            self.surface.set_fill(Some(Fill {
                paint: paint(color),
                opacity: NormalizedF32::ONE,
                rule: FillRule::NonZero,
            }));
            self.surface.draw_path(&p);
        }
    }

    fn stroke(&mut self, shape: &Shape, width: f32, color: Rgb) {
        if let Some(p) = krilla_path(shape) {
            self.surface.set_fill(None);
            self.surface.set_stroke(Some(Stroke {
                paint: paint(color),
                width,
                line_cap: LineCap::Round,
                line_join: LineJoin::Round,
                ..Stroke::default()
            }));
            self.surface.draw_path(&p);
            self.surface.set_stroke(None);
        }
    }

    fn text(&mut self, x: f32, baseline: f32, size: f32, weight: Weight, text: &str, color: Rgb) {
        let line = super::fonts::clean_text(text).replace('\n', " ");
        if line.trim().is_empty() {
            return;
        }
        let font = match weight {
            Weight::Regular => self.regular.clone(),
            Weight::Bold => self.bold.clone(),
        };
        self.surface.set_stroke(None);
        self.surface.set_fill(Some(Fill {
            paint: paint(color),
            opacity: NormalizedF32::ONE,
            rule: FillRule::NonZero,
        }));
        self.surface.draw_text(
            Point::from_xy(x, baseline),
            font,
            size,
            &line,
            false,
            TextDirection::Auto,
        );
    }

    fn image(&mut self, img: &RgbImage, rect: Rect) {
        let (w, h) = img.dimensions();
        let Some(size) = Size::from_wh(rect.w, rect.h) else {
            return;
        };
        if w == 0 || h == 0 {
            return;
        }
        let pixels = RgbPixels {
            data: Arc::new(img.as_raw().clone()),
            width: w,
            height: h,
        };
        let Ok(image) = Image::from_custom(pixels, false) else {
            return;
        };
        self.surface
            .push_transform(&Transform::from_translate(rect.x, rect.y));
        self.surface.draw_image(image, size);
        self.surface.pop();
    }

    fn jpeg(&mut self, jpeg: &[u8], rect: Rect) {
        let Some(size) = Size::from_wh(rect.w, rect.h) else {
            return;
        };
        // Embedded as it is (DCTDecode): the picture in the briefing is the frame, byte for byte.
        match Image::from_jpeg(krilla::Data::from(jpeg.to_vec()), true) {
            Ok(image) => {
                self.surface
                    .push_transform(&Transform::from_translate(rect.x, rect.y));
                self.surface.draw_image(image, size);
                self.surface.pop();
            }
            Err(e) => tracing::warn!("picture not embedded: {e}"),
        }
    }

    fn push_clip(&mut self, rect: Rect) {
        if let Some(p) = krilla_path(&Shape::rect(rect)) {
            self.surface.push_clip_path(&p, &FillRule::NonZero);
        }
    }

    fn pop_clip(&mut self) {
        self.surface.pop();
    }
}

/// Body text size of the tables.
const BODY: f32 = 8.5;
/// Line height of the tables.
const LEADING: f32 = 11.0;
/// Page margin of the table pages.
const MARGIN: f32 = 40.0;
/// Vertical padding inside a table row.
const PAD: f32 = 3.0;

/// Horizontal alignment in a column.
#[derive(Clone, Copy, PartialEq)]
enum Align {
    Left,
    Right,
}

/// A table column.
struct Column {
    title: &'static str,
    width: f32,
    align: Align,
}

/// One table row: the lines of each cell, and a picture in one of its columns.
struct Row {
    cells: Vec<Vec<String>>,
    /// Column, the JPEG, and its width and height on the page (points).
    picture: Option<(usize, Vec<u8>, f32, f32)>,
}

impl Row {
    fn text_row(cells: Vec<Vec<String>>) -> Self {
        Self {
            cells,
            picture: None,
        }
    }

    fn lines(&self) -> usize {
        let text = self.cells.iter().map(Vec::len).max().unwrap_or(1).max(1);
        let picture = self
            .picture
            .as_ref()
            .map_or(0, |(_, _, _, h)| ((h + 2.0) / LEADING).ceil() as usize);
        text.max(picture)
    }
}

/// Width of a victim's picture in the table, points (its height follows the aspect).
const PICTURE_W: f32 = 74.0;

/// What goes on a table page, top to bottom.
enum Block {
    Heading(String),
    Text(String),
    /// One line of a list, no extra space after it.
    Line(String),
    Header(usize),
    /// Table, row, first line, line count.
    Row(usize, usize, usize, usize),
}

struct Table {
    columns: Vec<Column>,
    rows: Vec<Row>,
}

fn metres(v: f64) -> String {
    format!("{v:.1}").replace('-', "−")
}

/// A 3σ position uncertainty, metres: `±0.12`, `±1.4`.
fn plus_minus(v: f64) -> String {
    if v < 1.0 {
        format!("±{v:.2}")
    } else {
        format!("±{v:.1}")
    }
}

/// What the briefing says of how sure the positions are (`graph` runs), a line each.
fn certainty_lines(model: &ExportModel) -> Option<Vec<String>> {
    let c = model.position_certainty()?;
    let mut lines = vec![
        format!(
            "Every position on the map and in the tables is given relative to the entry point. The \
             pose graph of the mapping run puts them within {} m (typical) and {} m (worst) of \
             where they are shown (three standard deviations of its own estimate).",
            plus_minus(c.typical_m),
            plus_minus(c.worst_m)
        ),
        "Under each victim's distance: that figure where the victim is. A mistake the graph \
         does not know of (a wall matched onto the wrong one) is not in it."
            .to_string(),
    ];
    if let Some(covered) = model.position_account_coverage().filter(|&c| c < 1.0) {
        lines.push(format!(
            "These figures cover the first {:.0} % of the path: the rest was mapped after the pose \
             graph last redrew the map, and has no figure yet.",
            (100.0 * covered).floor()
        ));
    }
    if c.unsure_share > 0.0 {
        lines.push(format!(
            "{:.0} % of the path may be off by more than {} m: it is dotted on the map. Do not \
             trust those parts to the room.",
            (100.0 * c.unsure_share).max(1.0),
            super::briefing::UNSURE_POSITION_M
        ));
    }
    Some(lines)
}

/// The display name of a robot id ("—" when none is recorded).
fn robot_name(model: &ExportModel, id: Option<&str>) -> String {
    match id {
        None => "—".into(),
        Some(id) => model
            .robots
            .iter()
            .find(|r| r.id == id)
            .map_or_else(|| id.to_string(), |r| r.name.clone()),
    }
}

fn build_tables(fonts: &Fonts, model: &ExportModel, text_w: f32) -> [Table; 2] {
    let wrap = |s: &str, w: f32| fonts.wrap(Weight::Regular, BODY, s, w - 6.0);
    let found = |t: chrono::DateTime<chrono::Utc>| {
        vec![
            t.format("%H:%M:%S").to_string(),
            t.format("%Y-%m-%d").to_string(),
        ]
    };
    let dist = |dx: f64, dy: f64| metres(dx.hypot(dy));
    let fixed = 28.0 + 3.0 * 46.0 + 60.0 + 52.0;
    // Victims: their picture beside the number, and when they were seen rather than marked.
    let picture_col = PICTURE_W + 6.0;
    let victims_fixed = 28.0 + picture_col + 3.0 * 40.0 + 62.0 + 52.0;
    let seen = |v: &super::briefing::VictimEntry| {
        let mut lines = vec![v.seen_clock()];
        // Under a live robot's clock time, how far into its recording that was.
        if v.seen.is_some_and(|t| t > 1e9)
            && let Some(o) = v.seen_offset_s
        {
            lines.push(format!("run {}", super::briefing::format_hms(o)));
        }
        lines.push(v.found.format("%Y-%m-%d").to_string());
        lines
    };
    let victims = Table {
        columns: vec![
            Column {
                title: "No.",
                width: 28.0,
                align: Align::Left,
            },
            Column {
                title: "Picture",
                width: picture_col,
                align: Align::Left,
            },
            Column {
                title: "Δx (m)",
                width: 40.0,
                align: Align::Right,
            },
            Column {
                title: "Δy (m)",
                width: 40.0,
                align: Align::Right,
            },
            Column {
                title: "Dist. (m)",
                width: 40.0,
                align: Align::Right,
            },
            Column {
                title: "Seen (UTC)",
                width: 62.0,
                align: Align::Left,
            },
            Column {
                title: "Robot",
                width: 52.0,
                align: Align::Left,
            },
            Column {
                title: "Note",
                width: text_w - victims_fixed,
                align: Align::Left,
            },
        ],
        rows: model
            .victims
            .iter()
            .map(|v| {
                let (dx, dy) = model.from_reference(v.x, v.y);
                // Condition and head count first: what the team reads before the note.
                let condition = match v.status {
                    Some(s) => s.label().to_string(),
                    None => "status not set".to_string(),
                };
                let persons = if v.persons > 1 {
                    format!(" · {} persons", v.persons)
                } else {
                    String::new()
                };
                let note = if v.note.trim().is_empty() {
                    format!("[{condition}{persons}]")
                } else {
                    format!("[{condition}{persons}] {}", v.note)
                };
                let picture = v.picture.as_ref().filter(|p| p.width > 0).map(|p| {
                    let h = PICTURE_W * p.height as f32 / p.width as f32;
                    (1, p.jpeg.clone(), PICTURE_W, h.min(PICTURE_W * 1.5))
                });
                Row {
                    cells: vec![
                        vec![v.number.to_string()],
                        if picture.is_some() {
                            Vec::new()
                        } else {
                            vec!["—".to_string()]
                        },
                        vec![metres(dx)],
                        vec![metres(dy)],
                        // Under the distance, how sure the map is there (3σ of the pose graph).
                        std::iter::once(dist(dx, dy))
                            .chain(model.position_uncertainty_at(v.x, v.y).map(plus_minus))
                            .collect(),
                        seen(v),
                        wrap(&robot_name(model, v.robot_id.as_deref()), 52.0),
                        wrap(&note, text_w - victims_fixed),
                    ],
                    picture,
                }
            })
            .collect(),
    };
    let features = Table {
        columns: vec![
            Column {
                title: "ID",
                width: 28.0,
                align: Align::Left,
            },
            Column {
                title: "Kind",
                width: 60.0,
                align: Align::Left,
            },
            Column {
                title: "Δx (m)",
                width: 46.0,
                align: Align::Right,
            },
            Column {
                title: "Δy (m)",
                width: 46.0,
                align: Align::Right,
            },
            Column {
                title: "Dist. (m)",
                width: 46.0,
                align: Align::Right,
            },
            Column {
                title: "Found (UTC)",
                width: 60.0,
                align: Align::Left,
            },
            Column {
                title: "Note",
                width: text_w - (fixed - 52.0 + 60.0),
                align: Align::Left,
            },
        ],
        rows: model
            .features
            .iter()
            .map(|f| {
                let (dx, dy) = model.from_reference(f.x, f.y);
                let note = if f.note.trim().is_empty() {
                    "—".to_string()
                } else {
                    f.note.clone()
                };
                Row::text_row(vec![
                    vec![f.label.clone()],
                    wrap(f.kind.label(), 60.0),
                    vec![metres(dx)],
                    vec![metres(dy)],
                    vec![dist(dx, dy)],
                    found(f.found),
                    wrap(&note, text_w - (fixed - 52.0 + 60.0)),
                ])
            })
            .collect(),
    };
    [victims, features]
}

/// Splits the tables into pages of blocks.
fn plan_pages(
    tables: &[Table; 2],
    model: &ExportModel,
    certainty: &[String],
    page_h: f32,
) -> Vec<Vec<Block>> {
    let top = MARGIN + 10.0;
    let bottom = page_h - MARGIN - 24.0;
    let header_h = LEADING + 2.0 * PAD;
    // Lines a row can have on a page holding only the table header.
    let capacity =
        (((bottom - top - 26.0 - header_h - 2.0 * PAD) / LEADING).floor() as usize).max(3);
    let mut pages: Vec<Vec<Block>> = vec![Vec::new()];
    let mut y = top;
    if !certainty.is_empty()
        && let Some(p) = pages.last_mut()
    {
        p.push(Block::Heading("How sure the positions are".into()));
        y += 26.0;
        for line in certainty {
            p.push(Block::Line(line.clone()));
            y += LEADING;
        }
        y += 14.0;
    }
    if !model.victims.is_empty() {
        let mut lines: Vec<String> = model
            .routes
            .iter()
            .map(|r| r.describe(&model.route_entries))
            .collect();
        if let Some(note) = &model.route_note {
            lines.push(note.clone());
        }
        lines.push(format!(
            "Through searched free space only, at least {} m from anything occupied (cell centres), never through unknown space.",
            model.route_config.clearance_m
        ));
        if let Some(p) = pages.last_mut() {
            p.push(Block::Heading(format!(
                "Routes to the victims ({})",
                model.routes.len()
            )));
        }
        y += 26.0;
        for line in lines {
            if y + LEADING > bottom {
                pages.push(vec![Block::Heading(
                    "Routes to the victims, continued".into(),
                )]);
                y = top + 26.0;
            }
            if let Some(p) = pages.last_mut() {
                p.push(Block::Line(line));
            }
            y += LEADING;
        }
        y += 14.0;
    }
    let headings = [
        (
            format!("Victims ({})", model.victims.len()),
            "No victims were marked.",
        ),
        (
            format!("Features ({})", model.features.len()),
            "No features were marked.",
        ),
    ];
    for (t, (table, (heading, none))) in tables.iter().zip(headings.iter()).enumerate() {
        // A heading needs room for itself, the header and one line.
        if y + 26.0 + header_h + LEADING + 2.0 * PAD > bottom && y > top {
            pages.push(Vec::new());
            y = top;
        }
        if let Some(p) = pages.last_mut() {
            p.push(Block::Heading(heading.clone()));
        }
        y += 26.0;
        if table.rows.is_empty() {
            if let Some(p) = pages.last_mut() {
                p.push(Block::Text((*none).to_string()));
            }
            y += LEADING + 14.0;
            continue;
        }
        if let Some(p) = pages.last_mut() {
            p.push(Block::Header(t));
        }
        y += header_h;
        for (r, row) in table.rows.iter().enumerate() {
            let mut first = 0;
            let total = row.lines();
            while first < total {
                let room = ((bottom - y - 2.0 * PAD) / LEADING).floor().max(0.0) as usize;
                let rest = total - first;
                // Rows move whole to the next page; only a row taller than a whole page is split.
                let take = if rest <= room {
                    rest
                } else if rest > capacity && room >= 3 {
                    room
                } else {
                    0
                };
                if take == 0 {
                    pages.push(vec![
                        Block::Heading(format!("{heading}, continued")),
                        Block::Header(t),
                    ]);
                    y = top + 26.0 + header_h;
                    continue;
                }
                if let Some(p) = pages.last_mut() {
                    p.push(Block::Row(t, r, first, take));
                }
                y += take as f32 * LEADING + 2.0 * PAD;
                first += take;
            }
        }
        y += 14.0;
    }
    pages
}

/// Renders the briefing to PDF bytes.
pub fn pdf_bytes(
    model: &ExportModel,
    opts: &PdfOptions,
    progress: &mut dyn FnMut(f32),
) -> Result<Vec<u8>, ExportError> {
    let fonts = fonts()?;
    let regular = Font::new(REGULAR_TTF.into(), 0).ok_or(ExportError::Font)?;
    let bold = Font::new(BOLD_TTF.into(), 0).ok_or(ExportError::Font)?;
    let (pw, ph) = opts.paper.size_pt();
    let text_w = pw - 2.0 * MARGIN;
    let tables = build_tables(fonts, model, text_w);
    // The certainty paragraphs, wrapped to the text width (a line each on the page).
    let certainty: Vec<String> = certainty_lines(model)
        .unwrap_or_default()
        .iter()
        .flat_map(|l| fonts.wrap(Weight::Regular, BODY, l, text_w))
        .collect();
    let pages = plan_pages(&tables, model, &certainty, ph);
    let map_pages = if opts.coverage_page { 2 } else { 1 };
    let total = pages.len() + map_pages;
    let mut doc = Document::new();
    let exported = model.exported;
    let created = DateTime::new(exported.year().clamp(0, 9999) as u16)
        .month(exported.month() as u8)
        .day(exported.day() as u8)
        .hour(exported.hour() as u8)
        .minute(exported.minute() as u8)
        .second(exported.second() as u8)
        .utc_offset_hour(0)
        .utc_offset_minute(0);
    doc.set_metadata(
        Metadata::new()
            .title(format!("Rescue map: {}", model.title()))
            .creator("Rescue Station".into())
            .creation_date(created)
            .language("en".into()),
    );
    // Page 1: the map.
    let (mut layout, _) = map_page_layout(model, opts.paper);
    layout.page_label = Some(format!("Page 1 of {total}"));
    let settings = PageSettings::from_wh(layout.page.w, layout.page.h)
        .ok_or_else(|| ExportError::Pdf("bad page size".into()))?;
    {
        let mut page = doc.start_page_with(settings.clone());
        let mut surface = page.surface();
        let mut canvas = PdfCanvas {
            surface: &mut surface,
            regular: regular.clone(),
            bold: bold.clone(),
        };
        draw_map_page(&mut canvas, fonts, model, &layout, &mut |f| {
            progress(f * 0.5 / map_pages as f32)
        });
        surface.finish();
        page.finish();
    }
    if opts.coverage_page {
        let mut cov = layout.clone();
        cov.kind = mappage::PageKind::Coverage;
        cov.page_label = Some(format!("Page 2 of {total}"));
        let mut page = doc.start_page_with(settings.clone());
        let mut surface = page.surface();
        let mut canvas = PdfCanvas {
            surface: &mut surface,
            regular: regular.clone(),
            bold: bold.clone(),
        };
        draw_map_page(&mut canvas, fonts, model, &cov, &mut |f| {
            progress(0.25 + f * 0.25)
        });
        surface.finish();
        page.finish();
    }
    // Table pages.
    let settings =
        PageSettings::from_wh(pw, ph).ok_or_else(|| ExportError::Pdf("bad page size".into()))?;
    for (k, blocks) in pages.iter().enumerate() {
        let mut page = doc.start_page_with(settings.clone());
        let mut surface = page.surface();
        let mut canvas = PdfCanvas {
            surface: &mut surface,
            regular: regular.clone(),
            bold: bold.clone(),
        };
        draw_table_page(
            &mut canvas,
            fonts,
            model,
            &tables,
            blocks,
            (pw, ph),
            k + 1 + map_pages,
            total,
        );
        surface.finish();
        page.finish();
        progress(0.5 + 0.2 * (k + 1) as f32 / pages.len() as f32);
    }
    let bytes = doc
        .finish()
        .map_err(|e| ExportError::Pdf(format!("{e:?}")))?;
    progress(1.0);
    Ok(bytes)
}

/// Writes the briefing PDF.
pub fn write_pdf(
    model: &ExportModel,
    opts: &PdfOptions,
    path: &Path,
    progress: &mut dyn FnMut(f32),
) -> Result<(), ExportError> {
    let bytes = pdf_bytes(model, opts, &mut |f| progress(f * 0.98))?;
    write_file(path, &bytes)?;
    progress(1.0);
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn draw_table_page(
    c: &mut dyn Canvas,
    fonts: &Fonts,
    model: &ExportModel,
    tables: &[Table; 2],
    blocks: &[Block],
    (pw, ph): (f32, f32),
    number: usize,
    total: usize,
) {
    let x = MARGIN;
    let text_w = pw - 2.0 * MARGIN;
    let mut y = MARGIN + 10.0;
    let grey_line: Rgb = [170, 170, 170];
    for block in blocks {
        match block {
            Block::Heading(h) => {
                c.text(x, y + 14.0, 13.0, Weight::Bold, h, mappage::BLACK);
                y += 26.0;
            }
            Block::Text(t) => {
                c.text(x, y + BODY, BODY, Weight::Regular, t, mappage::BLACK);
                y += LEADING + 14.0;
            }
            Block::Line(t) => {
                let t = fit_line(fonts, Weight::Regular, BODY, t, text_w);
                c.text(x, y + BODY, BODY, Weight::Regular, &t, mappage::BLACK);
                y += LEADING;
            }
            Block::Header(t) => {
                let Some(table) = tables.get(*t) else {
                    continue;
                };
                let h = LEADING + 2.0 * PAD;
                c.fill(&Shape::rect(Rect::new(x, y, text_w, h)), [225, 225, 225]);
                let mut cx = x;
                for col in &table.columns {
                    let tw = fonts.width(Weight::Bold, 8.0, col.title);
                    let tx = if col.align == Align::Right {
                        cx + col.width - 3.0 - tw
                    } else {
                        cx + 3.0
                    };
                    c.text(
                        tx,
                        y + PAD + 8.5,
                        8.0,
                        Weight::Bold,
                        col.title,
                        mappage::BLACK,
                    );
                    cx += col.width;
                }
                y += h;
            }
            Block::Row(t, r, first, count) => {
                let (Some(table), Some(row)) =
                    (tables.get(*t), tables.get(*t).and_then(|t| t.rows.get(*r)))
                else {
                    continue;
                };
                let h = *count as f32 * LEADING + 2.0 * PAD;
                if r % 2 == 1 {
                    c.fill(&Shape::rect(Rect::new(x, y, text_w, h)), [244, 244, 244]);
                }
                // The picture goes with the row's first part (a row split across pages repeats
                // only its text).
                if let Some((pc, jpeg, pw, ph)) = &row.picture
                    && *first == 0
                {
                    let px = x + table.columns.iter().take(*pc).map(|c| c.width).sum::<f32>();
                    c.jpeg(jpeg, Rect::new(px + 3.0, y + PAD + 1.0, *pw, *ph));
                }
                let mut cx = x;
                for (ci, (col, lines)) in table.columns.iter().zip(&row.cells).enumerate() {
                    // The first column names the row: bold, and marked on the pages that continue it.
                    let weight = if ci == 0 {
                        Weight::Bold
                    } else {
                        Weight::Regular
                    };
                    if ci == 0 && *first > 0 {
                        let label = lines
                            .first()
                            .map_or(String::new(), |n| format!("{n} (cont.)"));
                        c.text(
                            cx + 3.0,
                            y + PAD + 8.5,
                            7.0,
                            Weight::Regular,
                            &label,
                            mappage::GREY_TEXT,
                        );
                        cx += col.width;
                        continue;
                    }
                    for (k, line) in lines.iter().skip(*first).take(*count).enumerate() {
                        let tw = fonts.width(weight, BODY, line);
                        let tx = if col.align == Align::Right {
                            cx + col.width - 3.0 - tw
                        } else {
                            cx + 3.0
                        };
                        c.text(
                            tx,
                            y + PAD + 8.5 + k as f32 * LEADING,
                            BODY,
                            weight,
                            line,
                            mappage::BLACK,
                        );
                    }
                    cx += col.width;
                }
                y += h;
                c.fill(&Shape::rect(Rect::new(x, y - 0.4, text_w, 0.4)), grey_line);
            }
        }
    }
    // Footer.
    let fy = ph - MARGIN + 4.0;
    c.fill(
        &Shape::rect(Rect::new(x, fy - 12.0, text_w, 0.5)),
        grey_line,
    );
    let left = fit_line(
        fonts,
        Weight::Regular,
        7.5,
        &format!("Rescue map: {}", model.title()),
        text_w - 80.0,
    );
    c.text(x, fy, 7.5, Weight::Regular, &left, mappage::GREY_TEXT);
    let right = format!("Page {number} of {total}");
    let rw = fonts.width(Weight::Regular, 7.5, &right);
    c.text(
        x + text_w - rw,
        fy,
        7.5,
        Weight::Regular,
        &right,
        mappage::GREY_TEXT,
    );
    let note = match model.reference() {
        Reference::Entry(_) => {
            "Δx, Δy: metres from entry point E (yellow arrow on page 1) along the map axes: x to the right, y up."
        }
        Reference::MapOrigin => {
            "Δx, Δy: metres from the map origin (no entry point recorded): x to the right, y up on page 1."
        }
    };
    c.text(x, fy + 10.0, 7.0, Weight::Regular, note, mappage::GREY_TEXT);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scales_are_standard_and_fit() {
        // 40 m across 500 pt (176 mm) needs at least 1:227 → 1:250.
        assert_eq!(fit_scale(40.0, 10.0, 500.0, 700.0), 250);
        assert_eq!(fit_scale(5.0, 5.0, 500.0, 700.0), 30);
        let list: Vec<u64> = scale_candidates().collect();
        assert!(
            list.contains(&200)
                && list.contains(&250)
                && list.contains(&300)
                && list.contains(&2500)
        );
        assert!(list.windows(2).all(|w| w[0] < w[1]));
    }
}

//! Drawing primitives shared by the PDF and raster exports, so the map page is laid out once and
//! drawn by either backend: filled and stroked shapes, text, images, rectangular clips.
//!
//! Space: `point_on_canvas`, origin at the top-left corner, x right, y down, in the backend's unit
//! (PDF points, or pixels). [`RasterCanvas`] is the anti-aliased raster backend (coverage
//! accumulation from `ab_glyph_rasterizer`, glyph outlines from `ab_glyph`); the PDF backend lives
//! in [`super::pdf`].

use ab_glyph::{Font, PxScale, point};
use ab_glyph_rasterizer::Rasterizer;
use image::RgbImage;

use super::fonts::{Fonts, Weight, clean_text};
use crate::mapping::render::Rgb;

/// An axis-aligned rectangle on the canvas.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rect {
    /// Left edge.
    pub x: f32,
    /// Top edge.
    pub y: f32,
    /// Width.
    pub w: f32,
    /// Height.
    pub h: f32,
}

impl Rect {
    /// Builds a rectangle.
    pub const fn new(x: f32, y: f32, w: f32, h: f32) -> Self {
        Self { x, y, w, h }
    }

    /// Right edge.
    pub fn right(&self) -> f32 {
        self.x + self.w
    }

    /// Bottom edge.
    pub fn bottom(&self) -> f32 {
        self.y + self.h
    }

    /// Overlap of two rectangles (zero-sized when disjoint).
    pub fn intersect(&self, o: &Rect) -> Rect {
        let x = self.x.max(o.x);
        let y = self.y.max(o.y);
        let r = self.right().min(o.right());
        let b = self.bottom().min(o.bottom());
        Rect::new(x, y, (r - x).max(0.0), (b - y).max(0.0))
    }
}

/// One path segment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Seg {
    /// Starts a sub-path.
    Move(f32, f32),
    /// Straight line to.
    Line(f32, f32),
    /// Cubic Bézier with two control points, to.
    Cubic(f32, f32, f32, f32, f32, f32),
    /// Closes the sub-path.
    Close,
}

/// A path: sub-paths of lines and cubic curves. Filled with the non-zero rule.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Shape {
    /// The segments.
    pub segs: Vec<Seg>,
}

/// Cubic Bézier constant for a quarter circle.
const KAPPA: f32 = 0.552_284_8;

impl Shape {
    /// A closed polygon.
    pub fn polygon(pts: &[(f32, f32)]) -> Self {
        let mut segs = Vec::with_capacity(pts.len() + 1);
        for (k, &(x, y)) in pts.iter().enumerate() {
            segs.push(if k == 0 {
                Seg::Move(x, y)
            } else {
                Seg::Line(x, y)
            });
        }
        if !pts.is_empty() {
            segs.push(Seg::Close);
        }
        Self { segs }
    }

    /// An open polyline (for strokes).
    pub fn polyline(pts: &[(f32, f32)]) -> Self {
        let mut segs = Vec::with_capacity(pts.len());
        for (k, &(x, y)) in pts.iter().enumerate() {
            segs.push(if k == 0 {
                Seg::Move(x, y)
            } else {
                Seg::Line(x, y)
            });
        }
        Self { segs }
    }

    /// A rectangle.
    pub fn rect(r: Rect) -> Self {
        Self::polygon(&[
            (r.x, r.y),
            (r.right(), r.y),
            (r.right(), r.bottom()),
            (r.x, r.bottom()),
        ])
    }

    /// A circle from four cubic curves.
    pub fn circle(cx: f32, cy: f32, r: f32) -> Self {
        let k = r * KAPPA;
        Self {
            segs: vec![
                Seg::Move(cx + r, cy),
                Seg::Cubic(cx + r, cy + k, cx + k, cy + r, cx, cy + r),
                Seg::Cubic(cx - k, cy + r, cx - r, cy + k, cx - r, cy),
                Seg::Cubic(cx - r, cy - k, cx - k, cy - r, cx, cy - r),
                Seg::Cubic(cx + k, cy - r, cx + r, cy - k, cx + r, cy),
                Seg::Close,
            ],
        }
    }

    /// A square standing on a corner, `r` from centre to corner.
    pub fn diamond(cx: f32, cy: f32, r: f32) -> Self {
        Self::polygon(&[(cx, cy - r), (cx + r, cy), (cx, cy + r), (cx - r, cy)])
    }

    /// Flattens into closed-or-open polylines (curves into `n` pieces each) with a flag telling
    /// whether each sub-path was closed.
    pub fn flatten(&self, n: usize) -> Vec<(Vec<(f32, f32)>, bool)> {
        let mut out: Vec<(Vec<(f32, f32)>, bool)> = Vec::new();
        let mut cur: Vec<(f32, f32)> = Vec::new();
        for seg in &self.segs {
            match *seg {
                Seg::Move(x, y) => {
                    if cur.len() > 1 {
                        out.push((std::mem::take(&mut cur), false));
                    }
                    cur.clear();
                    cur.push((x, y));
                }
                Seg::Line(x, y) => cur.push((x, y)),
                Seg::Cubic(x1, y1, x2, y2, x, y) => {
                    let (x0, y0) = cur.last().copied().unwrap_or((x1, y1));
                    for s in 1..=n.max(1) {
                        let t = s as f32 / n.max(1) as f32;
                        let u = 1.0 - t;
                        let a = u * u * u;
                        let b = 3.0 * u * u * t;
                        let c = 3.0 * u * t * t;
                        let d = t * t * t;
                        cur.push((
                            a * x0 + b * x1 + c * x2 + d * x,
                            a * y0 + b * y1 + c * y2 + d * y,
                        ));
                    }
                }
                Seg::Close => {
                    if cur.len() > 1 {
                        out.push((std::mem::take(&mut cur), true));
                    }
                    cur.clear();
                }
            }
        }
        if cur.len() > 1 {
            out.push((cur, false));
        }
        out
    }

    /// Bounding box of the points and control points.
    pub fn bounds(&self) -> Option<Rect> {
        let mut b: Option<(f32, f32, f32, f32)> = None;
        let mut add = |x: f32, y: f32| {
            b = Some(match b {
                None => (x, y, x, y),
                Some((a, c, d, e)) => (a.min(x), c.min(y), d.max(x), e.max(y)),
            });
        };
        for seg in &self.segs {
            match *seg {
                Seg::Move(x, y) | Seg::Line(x, y) => add(x, y),
                Seg::Cubic(x1, y1, x2, y2, x, y) => {
                    add(x1, y1);
                    add(x2, y2);
                    add(x, y);
                }
                Seg::Close => {}
            }
        }
        b.map(|(x0, y0, x1, y1)| Rect::new(x0, y0, x1 - x0, y1 - y0))
    }
}

/// Where drawing goes: the PDF page or a raster image.
pub trait Canvas {
    /// Fills a shape (non-zero rule).
    fn fill(&mut self, shape: &Shape, color: Rgb);
    /// Strokes a shape's outline with round joins and caps.
    fn stroke(&mut self, shape: &Shape, width: f32, color: Rgb);
    /// Draws one line of text with its baseline starting at `(x, baseline)`, em size `size`.
    fn text(&mut self, x: f32, baseline: f32, size: f32, weight: Weight, text: &str, color: Rgb);
    /// Draws an image stretched over `rect`, pixels kept sharp (no interpolation).
    fn image(&mut self, img: &RgbImage, rect: Rect);
    /// Draws a JPEG photo over `rect` (smoothly scaled). The PDF embeds the JPEG as it is; the
    /// default decodes it and draws the pixels. A JPEG that does not decode draws nothing.
    fn jpeg(&mut self, jpeg: &[u8], rect: Rect) {
        match image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg) {
            Ok(img) => self.image(&img.to_rgb8(), rect),
            Err(e) => tracing::warn!("picture not drawn: {e}"),
        }
    }
    /// Restricts drawing to a rectangle until the matching [`Canvas::pop_clip`].
    fn push_clip(&mut self, rect: Rect);
    /// Ends the innermost clip.
    fn pop_clip(&mut self);
}

/// The raster backend: draws anti-aliased into an RGB image.
pub struct RasterCanvas<'f> {
    /// The image drawn into.
    pub img: RgbImage,
    fonts: &'f Fonts,
    clips: Vec<Rect>,
}

/// Largest area (pixels) rasterised in one coverage buffer; longer strokes go piece by piece.
const MAX_BUFFER_PIXELS: f32 = 1_048_576.0;

impl<'f> RasterCanvas<'f> {
    /// A canvas over an image.
    pub fn new(img: RgbImage, fonts: &'f Fonts) -> Self {
        Self {
            img,
            fonts,
            clips: Vec::new(),
        }
    }

    /// The drawable area: the image, cut by every clip.
    fn clip(&self) -> Rect {
        let full = Rect::new(0.0, 0.0, self.img.width() as f32, self.img.height() as f32);
        self.clips.iter().fold(full, |acc, c| acc.intersect(c))
    }

    /// Blends `color` over pixel `(x, y)` with coverage `a`.
    fn blend(&mut self, x: i64, y: i64, color: Rgb, a: f32) {
        if a <= 0.0 || x < 0 || y < 0 {
            return;
        }
        let a = a.min(1.0);
        if let Some(p) = self.img.get_pixel_mut_checked(x as u32, y as u32) {
            for (dst, &src) in p.0.iter_mut().zip(color.iter()) {
                let v = f32::from(*dst) * (1.0 - a) + f32::from(src) * a;
                *dst = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// Rasterises polygons (lists of closed point loops) with coverage accumulation and blends them.
    fn fill_loops(&mut self, loops: &[Vec<(f32, f32)>], color: Rgb) {
        let mut bb: Option<(f32, f32, f32, f32)> = None;
        for p in loops.iter().flatten() {
            if !(p.0.is_finite() && p.1.is_finite()) {
                return;
            }
            bb = Some(match bb {
                None => (p.0, p.1, p.0, p.1),
                Some((a, b, c, d)) => (a.min(p.0), b.min(p.1), c.max(p.0), d.max(p.1)),
            });
        }
        let Some((x0, y0, x1, y1)) = bb else {
            return;
        };
        let clip = self.clip();
        if x1 < clip.x || y1 < clip.y || x0 > clip.right() || y0 > clip.bottom() {
            return;
        }
        // The coverage buffer spans the whole shape: coverage accumulates along each row from the
        // shape's left edge, so geometry outside the clip still matters; only blending is clipped.
        let (bx, by) = (x0.floor(), y0.floor());
        let bw = ((x1.ceil() - bx) as usize).max(1) + 1;
        let bh = ((y1.ceil() - by) as usize).max(1) + 1;
        if (bw as f32) * (bh as f32) > 16.0 * MAX_BUFFER_PIXELS {
            tracing::warn!("shape of {bw}×{bh} pixels skipped: too large to rasterise");
            return;
        }
        let (cx0, cy0) = (clip.x.floor() as i64, clip.y.floor() as i64);
        let (cx1, cy1) = (clip.right().ceil() as i64, clip.bottom().ceil() as i64);
        let mut r = Rasterizer::new(bw, bh);
        for lp in loops {
            for k in 0..lp.len() {
                let (ax, ay) = lp[k];
                let (cx, cy) = lp[(k + 1) % lp.len()];
                r.draw_line(point(ax - bx, ay - by), point(cx - bx, cy - by));
            }
        }
        let mut hits: Vec<(i64, i64, f32)> = Vec::new();
        r.for_each_pixel_2d(|x, y, a| {
            let (px, py) = (bx as i64 + i64::from(x), by as i64 + i64::from(y));
            if a > 0.0 && px >= cx0 && px < cx1 && py >= cy0 && py < cy1 {
                hits.push((px, py, a));
            }
        });
        for (px, py, a) in hits {
            self.blend(px, py, color, a);
        }
    }

    /// Outline of a thick segment (a rectangle around it), counter-clockwise.
    fn segment_quad(a: (f32, f32), b: (f32, f32), half: f32) -> Option<Vec<(f32, f32)>> {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = dx.hypot(dy);
        if !(len.is_finite() && len > 1e-6) {
            return None;
        }
        let (nx, ny) = (-dy / len * half, dx / len * half);
        Some(vec![
            (a.0 + nx, a.1 + ny),
            (b.0 + nx, b.1 + ny),
            (b.0 - nx, b.1 - ny),
            (a.0 - nx, a.1 - ny),
        ])
    }

    /// A polygon approximating a disc, in the same orientation as [`Self::segment_quad`].
    fn disc_loop(c: (f32, f32), r: f32) -> Vec<(f32, f32)> {
        let n = ((r * 2.0).ceil() as usize).clamp(8, 48);
        (0..n)
            .map(|k| {
                let t = -(k as f32) / n as f32 * std::f32::consts::TAU;
                (c.0 + r * t.cos(), c.1 + r * t.sin())
            })
            .collect()
    }
}

/// Orients a loop so its signed area is positive (coverage of overlapping pieces then adds up
/// instead of cancelling).
fn orient_positive(mut lp: Vec<(f32, f32)>) -> Vec<(f32, f32)> {
    let mut area = 0.0;
    for k in 0..lp.len() {
        let (ax, ay) = lp[k];
        let (bx, by) = lp[(k + 1) % lp.len()];
        area += ax * by - bx * ay;
    }
    if area < 0.0 {
        lp.reverse();
    }
    lp
}

/// The rectangle a shape is, if it is exactly an axis-aligned rectangle.
fn as_axis_rect(shape: &Shape) -> Option<Rect> {
    let pts: Vec<(f32, f32)> = match shape.segs.as_slice() {
        [
            Seg::Move(a, b),
            Seg::Line(c, d),
            Seg::Line(e, f),
            Seg::Line(g, h),
            Seg::Close,
        ] => {
            vec![(*a, *b), (*c, *d), (*e, *f), (*g, *h)]
        }
        _ => return None,
    };
    let xs: Vec<f32> = pts.iter().map(|p| p.0).collect();
    let ys: Vec<f32> = pts.iter().map(|p| p.1).collect();
    let aligned = (pts[0].1 == pts[1].1
        && pts[1].0 == pts[2].0
        && pts[2].1 == pts[3].1
        && pts[3].0 == pts[0].0)
        || (pts[0].0 == pts[1].0
            && pts[1].1 == pts[2].1
            && pts[2].0 == pts[3].0
            && pts[3].1 == pts[0].1);
    if !aligned {
        return None;
    }
    let x0 = xs.iter().copied().fold(f32::INFINITY, f32::min);
    let x1 = xs.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let y0 = ys.iter().copied().fold(f32::INFINITY, f32::min);
    let y1 = ys.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    Some(Rect::new(x0, y0, x1 - x0, y1 - y0))
}

impl RasterCanvas<'_> {
    /// Fills an axis-aligned rectangle with exact per-pixel area coverage (big areas stay cheap).
    fn fill_rect(&mut self, r: Rect, color: Rgb) {
        let a = self.clip().intersect(&r);
        if a.w <= 0.0 || a.h <= 0.0 {
            return;
        }
        let (px0, py0) = (a.x.floor() as i64, a.y.floor() as i64);
        let (px1, py1) = (a.right().ceil() as i64, a.bottom().ceil() as i64);
        for py in py0..py1 {
            let cy = ((py + 1) as f32).min(a.bottom()) - (py as f32).max(a.y);
            for px in px0..px1 {
                let cx = ((px + 1) as f32).min(a.right()) - (px as f32).max(a.x);
                self.blend(px, py, color, cx * cy);
            }
        }
    }
}

impl Canvas for RasterCanvas<'_> {
    fn fill(&mut self, shape: &Shape, color: Rgb) {
        if let Some(r) = as_axis_rect(shape) {
            self.fill_rect(r, color);
            return;
        }
        let loops: Vec<Vec<(f32, f32)>> = shape.flatten(16).into_iter().map(|(p, _)| p).collect();
        self.fill_loops(&loops, color);
    }

    fn stroke(&mut self, shape: &Shape, width: f32, color: Rgb) {
        let half = (width / 2.0).max(0.5);
        for (pts, closed) in shape.flatten(16) {
            let mut segs: Vec<((f32, f32), (f32, f32))> = pts
                .windows(2)
                .filter_map(|w| match w {
                    [a, b] => Some((*a, *b)),
                    _ => None,
                })
                .collect();
            if closed && let (Some(&first), Some(&last)) = (pts.first(), pts.last()) {
                segs.push((last, first));
            }
            // Group consecutive pieces into buffers of bounded size, each rasterised at once so
            // overlaps at the joins do not blend twice.
            let mut group: Vec<Vec<(f32, f32)>> = Vec::new();
            let mut gb: Option<(f32, f32, f32, f32)> = None;
            for (a, b) in segs {
                let (x0, y0) = (a.0.min(b.0) - half, a.1.min(b.1) - half);
                let (x1, y1) = (a.0.max(b.0) + half, a.1.max(b.1) + half);
                let merged = match gb {
                    None => (x0, y0, x1, y1),
                    Some((p, q, r, s)) => (p.min(x0), q.min(y0), r.max(x1), s.max(y1)),
                };
                if (merged.2 - merged.0) * (merged.3 - merged.1) > MAX_BUFFER_PIXELS
                    && !group.is_empty()
                {
                    self.fill_loops(&group, color);
                    group.clear();
                    gb = Some((x0, y0, x1, y1));
                } else {
                    gb = Some(merged);
                }
                if let Some(q) = Self::segment_quad(a, b, half) {
                    group.push(orient_positive(q));
                }
                if half > 0.75 {
                    group.push(orient_positive(Self::disc_loop(b, half)));
                }
            }
            if let (Some(&first), false, true) = (pts.first(), closed, half > 0.75) {
                group.push(orient_positive(Self::disc_loop(first, half)));
            }
            if !group.is_empty() {
                self.fill_loops(&group, color);
            }
        }
    }

    fn text(&mut self, x: f32, baseline: f32, size: f32, weight: Weight, text: &str, color: Rgb) {
        let fonts = self.fonts;
        let font = fonts.font(weight);
        let upem = font.units_per_em().unwrap_or(2048.0);
        let scale = PxScale::from(size * font.height_unscaled() / upem);
        let clip = self.clip();
        let line = clean_text(text).replace('\n', " ");
        for (gid, gx) in fonts.layout_line(weight, size, &line) {
            let glyph = gid.with_scale_and_position(scale, point(x + gx, baseline));
            let Some(outlined) = font.outline_glyph(glyph) else {
                continue;
            };
            let b = outlined.px_bounds();
            let mut hits: Vec<(i64, i64, f32)> = Vec::new();
            outlined.draw(|gx, gy, a| {
                let px = b.min.x as i64 + i64::from(gx);
                let py = b.min.y as i64 + i64::from(gy);
                let inside = (px as f32) >= clip.x.floor()
                    && (px as f32) < clip.right().ceil()
                    && (py as f32) >= clip.y.floor()
                    && (py as f32) < clip.bottom().ceil();
                if inside {
                    hits.push((px, py, a));
                }
            });
            for (px, py, a) in hits {
                self.blend(px, py, color, a);
            }
        }
    }

    fn image(&mut self, img: &RgbImage, rect: Rect) {
        if img.width() == 0 || img.height() == 0 || rect.w <= 0.0 || rect.h <= 0.0 {
            return;
        }
        let area = self.clip().intersect(&rect);
        let sx = f64::from(img.width()) / f64::from(rect.w);
        let sy = f64::from(img.height()) / f64::from(rect.h);
        let (x0, y0) = (area.x.round() as u32, area.y.round() as u32);
        let (x1, y1) = (area.right().round() as u32, area.bottom().round() as u32);
        for py in y0..y1.min(self.img.height()) {
            let v = ((f64::from(py) + 0.5 - f64::from(rect.y)) * sy).floor();
            let Some(srow) = (v >= 0.0).then_some(v as u32).filter(|&v| v < img.height()) else {
                continue;
            };
            for px in x0..x1.min(self.img.width()) {
                let u = ((f64::from(px) + 0.5 - f64::from(rect.x)) * sx).floor();
                if u < 0.0 || u >= f64::from(img.width()) {
                    continue;
                }
                let c = *img.get_pixel(u as u32, srow);
                self.img.put_pixel(px, py, c);
            }
        }
    }

    fn push_clip(&mut self, rect: Rect) {
        self.clips.push(rect);
    }

    fn pop_clip(&mut self) {
        self.clips.pop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::export::fonts::fonts;
    use image::Rgb as Px;

    fn canvas() -> RasterCanvas<'static> {
        RasterCanvas::new(
            RgbImage::from_pixel(100, 60, Px([0, 0, 0])),
            fonts().unwrap(),
        )
    }

    #[test]
    fn fills_are_anti_aliased_and_exact_inside() {
        let mut c = canvas();
        c.fill(&Shape::circle(30.0, 30.0, 10.0), [255, 0, 0]);
        assert_eq!(c.img.get_pixel(30, 30).0, [255, 0, 0]);
        assert_eq!(c.img.get_pixel(45, 30).0, [0, 0, 0]);
        let edge = c.img.get_pixel(39, 30).0[0];
        assert!(edge > 0, "edge pixel partly covered");
        c.fill(&Shape::rect(Rect::new(60.0, 10.0, 10.0, 10.0)), [0, 255, 0]);
        assert_eq!(c.img.get_pixel(60, 10).0, [0, 255, 0]);
        assert_eq!(c.img.get_pixel(70, 10).0, [0, 0, 0]);
    }

    #[test]
    fn strokes_cover_their_width_and_clips_hold() {
        let mut c = canvas();
        c.push_clip(Rect::new(0.0, 0.0, 50.0, 60.0));
        c.stroke(
            &Shape::polyline(&[(5.0, 20.5), (95.0, 20.5)]),
            3.0,
            [0, 0, 255],
        );
        c.pop_clip();
        assert_eq!(c.img.get_pixel(20, 20).0, [0, 0, 255]);
        assert_eq!(c.img.get_pixel(20, 24).0, [0, 0, 0]);
        assert_eq!(c.img.get_pixel(70, 20).0, [0, 0, 0], "clipped");
        // A polyline with a sharp turn: the join is covered once, fully.
        c.stroke(
            &Shape::polyline(&[(10.0, 40.0), (30.0, 40.0), (10.0, 41.0)]),
            4.0,
            [255, 255, 255],
        );
        assert_eq!(c.img.get_pixel(29, 40).0, [255, 255, 255]);
    }

    #[test]
    fn text_draws_ink_near_its_baseline() {
        let mut c = canvas();
        c.text(5.0, 40.0, 20.0, Weight::Bold, "42", [255, 255, 255]);
        let ink: Vec<(u32, u32)> = c
            .img
            .enumerate_pixels()
            .filter(|(_, _, p)| p.0[0] > 128)
            .map(|(x, y, _)| (x, y))
            .collect();
        assert!(ink.len() > 50);
        assert!(
            ink.iter()
                .all(|&(x, y)| (5..40).contains(&x) && (24..=41).contains(&y)),
            "{ink:?}"
        );
    }

    #[test]
    fn images_scale_by_nearest_pixel() {
        let mut c = canvas();
        let mut src = RgbImage::new(2, 1);
        src.put_pixel(1, 0, Px([9, 9, 9]));
        c.image(&src, Rect::new(10.0, 10.0, 8.0, 4.0));
        assert_eq!(c.img.get_pixel(13, 12).0, [0, 0, 0]);
        assert_eq!(c.img.get_pixel(14, 12).0, [9, 9, 9]);
        assert_eq!(c.img.get_pixel(18, 12).0, [0, 0, 0], "outside the rect");
    }
}

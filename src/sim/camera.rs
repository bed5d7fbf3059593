//! The simulated robot's forward camera: a first-person view of the arena by column ray casting
//! (walls, doors, glass, floor and ceiling shaded by distance), with the arena's victims as signs
//! standing on the floor — a numbered victim sign or a hazmat label — drawn as depth-tested
//! billboards, so a sign behind a wall stays hidden. Frames are encoded as JPEG for the link's
//! `camera` stream (docs/PROTOCOL.md).
//!
//! Camera frame: x forward, y left, z up; the image's column 0 is the left edge, row 0 the top.
//! Distances are perpendicular to the image plane ("depth"), as a pinhole camera sees them.

use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::arena::{Arena, GlassBehaviour, Sign, Surface};
use crate::mapping::geometry::Pose2;

/// Height of walls and doors, metres (a RoboCup arena's walls are about 1.2 m).
pub const WALL_HEIGHT_M: f64 = 1.2;
/// Height of the hall's ceiling above the arena floor, metres.
pub const CEILING_HEIGHT_M: f64 = 2.4;
/// Width and height of a victim sign's plate, metres.
pub const SIGN_SIZE_M: f64 = 0.3;
/// Height of the plate's lower edge above the floor, metres (it stands on a post).
pub const SIGN_BOTTOM_M: f64 = 0.2;
/// Colour of a victim sign's border: magenta, which nothing else in the arena has.
pub const VICTIM_SIGN_RGB: [u8; 3] = [230, 20, 200];
/// Colour of a hazmat label's diamond.
pub const HAZMAT_RGB: [u8; 3] = [255, 130, 0];
/// The camera sees no further (metres): the hall's far walls are closer than this.
const MAX_VIEW_M: f64 = 40.0;

/// The camera: image size, optics, mounting and rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Horizontal field of view, radians.
    pub hfov_rad: f64,
    /// Height of the lens above the floor, metres.
    pub height_m: f64,
    /// Mounting pose on the robot (x forward, y left, heading).
    pub robot_from_camera: Pose2,
    /// Frames per second (simulated time).
    pub rate_hz: f64,
    /// JPEG quality, 1–100.
    pub jpeg_quality: u8,
}

impl Default for CameraModel {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            hfov_rad: 70f64.to_radians(),
            height_m: 0.3,
            robot_from_camera: Pose2::new(0.12, 0.0, 0.0),
            rate_hz: 5.0,
            jpeg_quality: 80,
        }
    }
}

/// Why a camera model or frame was refused.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A setting makes no sense.
    #[error("camera settings: {0}")]
    Config(String),
    /// The JPEG encoder failed.
    #[error("cannot encode the camera frame as JPEG: {0}")]
    Encode(String),
}

impl CameraModel {
    /// Checks the numbers.
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |what: String| Err(CameraError::Config(what));
        if !(16..=1920).contains(&self.width) || !(16..=1080).contains(&self.height) {
            return bad(format!(
                "image size {}×{} is outside 16×16 … 1920×1080",
                self.width, self.height
            ));
        }
        if !(self.hfov_rad.is_finite() && self.hfov_rad > 0.1 && self.hfov_rad < 3.0) {
            return bad(format!(
                "field of view {} rad is outside (0.1, 3)",
                self.hfov_rad
            ));
        }
        if !(self.height_m.is_finite() && self.height_m > 0.01 && self.height_m < WALL_HEIGHT_M) {
            return bad(format!(
                "lens height {} m is outside (0.01, {WALL_HEIGHT_M})",
                self.height_m
            ));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 60.0) {
            return bad(format!("rate {} Hz is outside (0, 60]", self.rate_hz));
        }
        if !self.robot_from_camera.is_finite() {
            return bad("mounting pose is not finite".into());
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad(format!(
                "JPEG quality {} is outside 1–100",
                self.jpeg_quality
            ));
        }
        Ok(())
    }

    /// Focal length in pixels (square pixels).
    pub fn focal_px(&self) -> f64 {
        f64::from(self.width) / 2.0 / (self.hfov_rad / 2.0).tan()
    }
}

/// What a rendered frame shows, for tests and ground truth.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderReport {
    /// For each arena victim (by index), the pixels of its sign left visible in the frame.
    pub victim_pixels: Vec<u32>,
}

impl RenderReport {
    /// True when victim `k`'s sign shows with at least `min_pixels` pixels.
    pub fn shows(&self, k: usize, min_pixels: u32) -> bool {
        self.victim_pixels.get(k).is_some_and(|&n| n >= min_pixels)
    }
}

fn shade(c: [u8; 3], k: f64) -> [u8; 3] {
    c.map(|v| (f64::from(v) * k).clamp(0.0, 255.0) as u8)
}

fn mix(a: [u8; 3], b: [u8; 3], alpha: f64) -> [u8; 3] {
    let mut out = [0u8; 3];
    for (o, (x, y)) in out.iter_mut().zip(a.iter().zip(b)) {
        *o = (f64::from(*x) * (1.0 - alpha) + f64::from(y) * alpha).clamp(0.0, 255.0) as u8;
    }
    out
}

/// Light falls off with distance (a robot's own lamp in a dark building).
fn fog(distance_m: f64) -> f64 {
    1.0 / (1.0 + 0.09 * distance_m.max(0.0))
}

/// Renders what the camera at `camera_in_arena` (ground truth) sees at time `t`.
pub fn render(
    model: &CameraModel,
    arena: &Arena,
    camera_in_arena: &Pose2,
    t: f64,
) -> (RgbImage, RenderReport) {
    let (w, h) = (model.width, model.height);
    let (wf, hf) = (f64::from(w), f64::from(h));
    let f = model.focal_px();
    let cam_h = model.height_m;
    let (cx, cy, th) = (camera_in_arena.x, camera_in_arena.y, camera_in_arena.theta);
    let (sin_t, cos_t) = th.sin_cos();
    let mut img = RgbImage::new(w, h);
    // Depth of every pixel, for the signs and the glass.
    let mut depth = vec![f64::INFINITY; (w * h) as usize];
    let horizon = hf / 2.0;
    let row_of = |height_m: f64, z: f64| horizon - f * (height_m - cam_h) / z;
    let mut glass_columns: Vec<Vec<(f64, usize)>> = Vec::with_capacity(w as usize);

    for col in 0..w {
        let sx = wf / 2.0 - (f64::from(col) + 0.5);
        let rel = (sx / f).atan();
        let cos_rel = rel.cos();
        let angle = th + rel;
        let (dy, dx) = angle.sin_cos();
        let hit = arena.cast_surface(cx, cy, angle, MAX_VIEW_M, t);
        let wall_z = hit.map_or(f64::INFINITY, |s| s.distance * cos_rel);
        let (top, bottom) = if wall_z.is_finite() {
            (row_of(WALL_HEIGHT_M, wall_z), row_of(0.0, wall_z))
        } else {
            (horizon, horizon)
        };
        for row in 0..h {
            let y = f64::from(row) + 0.5;
            let k = (row * w + col) as usize;
            let (color, z) = if y >= top && y < bottom && wall_z.is_finite() {
                let Some(s) = hit else { continue };
                let z = wall_z;
                let height_here = cam_h + (horizon - y) * z / f;
                let base = match s.surface {
                    Surface::Wall(_) => {
                        // Plywood sheets 1.22 m wide: dark seams give a sense of motion.
                        let seam = (s.along_m / 1.22).fract();
                        let skirting = height_here < 0.06;
                        if !(0.012..=0.988).contains(&seam) || skirting {
                            [120, 105, 85]
                        } else {
                            [206, 188, 152]
                        }
                    }
                    Surface::Door(_) => {
                        let frame = s.along_m < 0.05 || height_here > WALL_HEIGHT_M - 0.05;
                        if frame { [90, 45, 25] } else { [160, 78, 40] }
                    }
                };
                // One light from a fixed direction: walls facing it are brighter.
                let facing = 0.72 + 0.28 * (s.segment_angle - 0.6).sin().abs();
                (shade(base, facing * fog(s.distance)), z)
            } else if y >= horizon {
                // The floor: depth from the row, checkered 0.5 m plates.
                let z = f * cam_h / (y - horizon).max(1e-6);
                let d = z / cos_rel;
                let (px, py) = (cx + d * dx, cy + d * dy);
                let checker = ((px / 0.5).floor() + (py / 0.5).floor()).rem_euclid(2.0) < 1.0;
                let base = if checker {
                    [112, 104, 92]
                } else {
                    [124, 116, 103]
                };
                (shade(base, fog(d)), z)
            } else {
                // The hall's ceiling above the walls.
                let z = f * (CEILING_HEIGHT_M - cam_h) / (horizon - y).max(1e-6);
                (shade([78, 82, 92], fog(z / cos_rel)), z)
            };
            img.put_pixel(col, row, image::Rgb(color));
            if let Some(slot) = depth.get_mut(k) {
                *slot = z;
            }
        }
        // Glass panels nearer than the wall, as depths in this column.
        let mut glass: Vec<(f64, usize)> = arena
            .glass
            .iter()
            .enumerate()
            .filter_map(|(g, pane)| {
                super::arena::ray_segment(cx, cy, dx, dy, &pane.segment)
                    .filter(|&d| d * cos_rel < wall_z)
                    .map(|d| (d * cos_rel, g))
            })
            .collect();
        glass.sort_by(|a, b| b.0.total_cmp(&a.0));
        glass_columns.push(glass);
    }

    // Victim signs, far to near, depth-tested per pixel.
    let signs = arena.signs();
    let mut order: Vec<(usize, f64, f64)> = arena
        .victims
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let (rx, ry) = (v.x - cx, v.y - cy);
            (k, rx * cos_t + ry * sin_t, -rx * sin_t + ry * cos_t)
        })
        .filter(|&(_, fwd, _)| fwd > 0.05)
        .collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut owner: Vec<Option<usize>> = vec![None; (w * h) as usize];
    for &(k, fwd, left) in &order {
        let Some(sign) = signs.get(k) else { continue };
        let centre = wf / 2.0 - f * left / fwd;
        let half = f * SIGN_SIZE_M / 2.0 / fwd;
        let plate_top = row_of(SIGN_BOTTOM_M + SIGN_SIZE_M, fwd);
        let plate_bottom = row_of(SIGN_BOTTOM_M, fwd);
        let foot = row_of(0.0, fwd);
        let c0 = (centre - half).floor().max(0.0) as u32;
        let c1 = ((centre + half).ceil().max(0.0) as u32).min(w);
        let r0 = plate_top.floor().max(0.0) as u32;
        let r1 = (foot.ceil().max(0.0) as u32).min(h);
        for col in c0..c1 {
            let u = (f64::from(col) + 0.5 - (centre - half)) / (2.0 * half);
            if !(0.0..1.0).contains(&u) {
                continue;
            }
            for row in r0..r1 {
                let y = f64::from(row) + 0.5;
                let color = if y < plate_top {
                    None
                } else if y < plate_bottom {
                    sign_pixel(sign, u, (y - plate_top) / (plate_bottom - plate_top))
                } else if (u - 0.5).abs() < 0.06 {
                    Some([60, 60, 64])
                } else {
                    None
                };
                let Some(color) = color else { continue };
                let i = (row * w + col) as usize;
                if let (Some(z), Some(o)) = (depth.get_mut(i), owner.get_mut(i))
                    && fwd < *z
                {
                    img.put_pixel(col, row, image::Rgb(shade(color, fog(fwd).max(0.55))));
                    *z = fwd;
                    *o = (y < plate_bottom).then_some(k);
                }
            }
        }
    }

    // Glass over whatever is behind it: a faint blue tint and a bright top edge.
    for (col, glass) in glass_columns.iter().enumerate() {
        for &(z, g) in glass {
            let top = row_of(WALL_HEIGHT_M, z);
            let bottom = row_of(0.0, z);
            let tint = match arena.glass.get(g).map(|p| p.behaviour) {
                Some(GlassBehaviour::Spurious { .. }) => [170, 190, 200],
                _ => [150, 200, 235],
            };
            let r0 = top.floor().max(0.0) as u32;
            let r1 = (bottom.ceil().max(0.0) as u32).min(h);
            for row in r0..r1 {
                let i = row as usize * w as usize + col;
                if depth.get(i).is_none_or(|&d| d <= z) {
                    continue;
                }
                let p = img.get_pixel(col as u32, row);
                let edge = f64::from(row) + 0.5 - top < 2.0;
                let alpha = if edge { 0.7 } else { 0.22 };
                img.put_pixel(col as u32, row, image::Rgb(mix(p.0, tint, alpha)));
            }
        }
    }

    let mut report = RenderReport {
        victim_pixels: vec![0; arena.victims.len()],
    };
    for k in owner.into_iter().flatten() {
        if let Some(n) = report.victim_pixels.get_mut(k) {
            *n += 1;
        }
    }
    (img, report)
}

/// The colour of a sign at `(u, v)` on its plate (0..1 left to right, top to bottom); `None`
/// where the plate is see-through (around a hazmat diamond's text there is none: it is opaque).
fn sign_pixel(sign: &Sign, u: f64, v: f64) -> Option<[u8; 3]> {
    const WHITE: [u8; 3] = [245, 245, 240];
    const BLACK: [u8; 3] = [15, 15, 15];
    match sign {
        Sign::Victim(number) => {
            let border = 0.16;
            if u < border || u > 1.0 - border || v < border || v > 1.0 - border {
                return Some(VICTIM_SIGN_RGB);
            }
            // The number fills the white middle.
            let iu = (u - border) / (1.0 - 2.0 * border);
            let iv = (v - border) / (1.0 - 2.0 * border);
            let ink = text_ink(&number.to_string(), iu, iv, 0.78);
            Some(if ink { BLACK } else { WHITE })
        }
        Sign::Hazmat(text) => {
            // An orange diamond with a black rim on a white plate.
            let d = (u - 0.5).abs() + (v - 0.5).abs();
            if d > 0.5 {
                return Some(WHITE);
            }
            if d > 0.45 {
                return Some(BLACK);
            }
            let ink = text_ink(text, (u - 0.2) / 0.6, (v - 0.32) / 0.36, 1.0);
            Some(if ink { BLACK } else { HAZMAT_RGB })
        }
    }
}

/// True where `text` (centred in the unit square, glyphs at most `height` of it) has ink at
/// `(u, v)`.
fn text_ink(text: &str, u: f64, v: f64, height: f64) -> bool {
    let chars: Vec<char> = text.chars().collect();
    if chars.is_empty() || !(0.0..1.0).contains(&u) || !(0.0..1.0).contains(&v) {
        return false;
    }
    // Glyphs are 5×7 cells with one cell of spacing: scale so the line fits both ways.
    let cells_w = chars.len() as f64 * 6.0 - 1.0;
    let cell = (height / 7.0).min(1.0 / cells_w);
    let (w, h) = (cells_w * cell, 7.0 * cell);
    let (x0, y0) = ((1.0 - w) / 2.0, (1.0 - h) / 2.0);
    let (gx, gy) = ((u - x0) / cell, (v - y0) / cell);
    if !(0.0..cells_w).contains(&gx) || !(0.0..7.0).contains(&gy) {
        return false;
    }
    let (k, cx) = ((gx / 6.0) as usize, (gx % 6.0) as usize);
    if cx >= 5 {
        return false;
    }
    let Some(&c) = chars.get(k) else {
        return false;
    };
    glyph(c)
        .get(gy as usize)
        .is_some_and(|row| row & (0x10 >> cx) != 0)
}

/// A 5×7 bitmap glyph (rows top to bottom, bit 4 = leftmost column) for A–Z, 0–9 and `-` `.`;
/// anything else is blank.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0e, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0e],
        '1' => [0x04, 0x0c, 0x04, 0x04, 0x04, 0x04, 0x0e],
        '2' => [0x0e, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1f],
        '3' => [0x1f, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0e],
        '4' => [0x02, 0x06, 0x0a, 0x12, 0x1f, 0x02, 0x02],
        '5' => [0x1f, 0x10, 0x1e, 0x01, 0x01, 0x11, 0x0e],
        '6' => [0x06, 0x08, 0x10, 0x1e, 0x11, 0x11, 0x0e],
        '7' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0e, 0x11, 0x11, 0x0e, 0x11, 0x11, 0x0e],
        '9' => [0x0e, 0x11, 0x11, 0x0f, 0x01, 0x02, 0x0c],
        'A' => [0x0e, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11],
        'B' => [0x1e, 0x11, 0x11, 0x1e, 0x11, 0x11, 0x1e],
        'C' => [0x0e, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0e],
        'D' => [0x1c, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1c],
        'E' => [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x1f],
        'F' => [0x1f, 0x10, 0x10, 0x1e, 0x10, 0x10, 0x10],
        'G' => [0x0e, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0f],
        'H' => [0x11, 0x11, 0x11, 0x1f, 0x11, 0x11, 0x11],
        'I' => [0x0e, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0e],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0c],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1f],
        'M' => [0x11, 0x1b, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0e, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e],
        'P' => [0x1e, 0x11, 0x11, 0x1e, 0x10, 0x10, 0x10],
        'Q' => [0x0e, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0d],
        'R' => [0x1e, 0x11, 0x11, 0x1e, 0x14, 0x12, 0x11],
        'S' => [0x0f, 0x10, 0x10, 0x0e, 0x01, 0x01, 0x1e],
        'T' => [0x1f, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0e],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0a, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0a],
        'X' => [0x11, 0x11, 0x0a, 0x04, 0x0a, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0a, 0x04, 0x04, 0x04],
        'Z' => [0x1f, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1f],
        '-' => [0x00, 0x00, 0x00, 0x1f, 0x00, 0x00, 0x00],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0c, 0x0c],
        _ => [0; 7],
    }
}

/// Encodes a frame as baseline JPEG.
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>, CameraError> {
    let mut out = Vec::with_capacity(32 * 1024);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
        .encode_image(img)
        .map_err(|e| CameraError::Encode(e.to_string()))?;
    Ok(out)
}

/// True for a pixel of a victim sign's magenta border, after JPEG: what a test (or a person)
/// looks for in a frame.
pub fn is_victim_magenta(rgb: [u8; 3]) -> bool {
    let [r, g, b] = rgb.map(i32::from);
    r > 150 && b > 120 && g < 110 && r - g > 90 && b - g > 70
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corridor(extra_walls: &str, victims: &str) -> Arena {
        Arena::from_json(
            &format!(
                r#"{{"format":"rescue-station-arena","version":1,
                "walls":[[-1,-1.5,6,-1.5],[-1,1.5,6,1.5],[6,-1.5,6,1.5],[-1,-1.5,-1,1.5]{extra_walls}],
                "victims":[{victims}],
                "start":{{"x":0,"y":0,"theta":0}}}}"#
            ),
            "corridor",
        )
        .unwrap()
    }

    fn magenta(img: &RgbImage) -> usize {
        img.pixels().filter(|p| is_victim_magenta(p.0)).count()
    }

    #[test]
    fn a_sign_ahead_is_seen_and_a_wall_hides_it() {
        let model = CameraModel::default();
        let open = corridor("", r#"{"x":2.0,"y":0.0}"#);
        let (img, report) = render(&model, &open, &Pose2::default(), 0.0);
        assert!(report.shows(0, 300), "{report:?}");
        // The sign is in the middle of the picture, around the horizon.
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
        for (x, y, p) in img.enumerate_pixels() {
            if is_victim_magenta(p.0) {
                sx += f64::from(x);
                sy += f64::from(y);
                n += 1.0;
            }
        }
        assert!(n > 200.0, "{n} magenta pixels");
        assert!((sx / n - 160.0).abs() < 4.0 && (sy / n - 100.0).abs() < 25.0);
        let blocked = corridor(r#",[1.0,-1.5,1.0,1.5]"#, r#"{"x":2.0,"y":0.0}"#);
        let (img, report) = render(&model, &blocked, &Pose2::default(), 0.0);
        assert_eq!(report.victim_pixels, vec![0]);
        assert_eq!(magenta(&img), 0);
        // Behind the camera: not seen either.
        let behind = corridor("", r#"{"x":-0.8,"y":0.0}"#);
        assert_eq!(
            render(&model, &behind, &Pose2::default(), 0.0)
                .1
                .victim_pixels,
            vec![0]
        );
        // A victim off to the side is out of the 70° view.
        let aside = corridor("", r#"{"x":0.5,"y":1.2}"#);
        assert_eq!(
            render(&model, &aside, &Pose2::default(), 0.0)
                .1
                .victim_pixels,
            vec![0]
        );
    }

    #[test]
    fn numbers_and_hazmat_labels_are_painted() {
        let model = CameraModel::default();
        let a = corridor("", r#"{"x":1.0,"y":0.0,"number":7}"#);
        let (img, _) = render(&model, &a, &Pose2::default(), 0.0);
        // Black ink of the "7" inside the sign's white middle.
        let dark = img
            .enumerate_pixels()
            .filter(|(x, y, p)| (120..200).contains(x) && (40..160).contains(y) && p.0[0] < 40)
            .count();
        assert!(dark > 100, "{dark} dark pixels");
        let h = corridor("", r#"{"x":1.0,"y":0.0,"hazmat":"2"}"#);
        assert_eq!(h.signs(), vec![Sign::Hazmat("2".into())]);
        let (img, report) = render(&model, &h, &Pose2::default(), 0.0);
        assert!(report.shows(0, 300));
        let orange = img
            .pixels()
            .filter(|p| p.0[0] > 220 && (90..170).contains(&p.0[1]) && p.0[2] < 60)
            .count();
        assert!(orange > 300, "{orange} orange pixels");
        assert_eq!(magenta(&img), 0, "a hazmat label is not a victim sign");
        assert!(text_ink("1", 0.5, 0.5, 0.8));
        assert!(!text_ink("1", 0.02, 0.5, 0.8));
    }

    #[test]
    fn the_route_of_the_default_arena_shows_every_sign() {
        use crate::sim::robot::{
            ManualLimits, OdometryModel, PilotKind, SensorModel, SimWorld, WorldParams,
        };
        let arena = Arena::yellow();
        let mut world = SimWorld::new(
            arena.clone(),
            WorldParams {
                speed: 0.3,
                seed: 1,
                pilot: PilotKind::Route,
                mapper: None,
                sensor: SensorModel::hokuyo_pb9_11(),
                odometry: OdometryModel::default(),
                clock_origin_unix: 0.0,
                manual: ManualLimits::default(),
            },
        )
        .unwrap();
        let model = CameraModel::default();
        let mut best = vec![0u32; arena.victims.len()];
        let mut best_frame: Vec<Option<RgbImage>> = vec![None; arena.victims.len()];
        let mut next = 0.0;
        // One loop of the route takes about four minutes at 0.3 m/s.
        while world.time() < 300.0 {
            world.step();
            if world.time() < next {
                continue;
            }
            next += 0.5;
            let pose = world.truth().compose(&model.robot_from_camera);
            let (img, report) = render(&model, &arena, &pose, world.time());
            for (k, &n) in report.victim_pixels.iter().enumerate() {
                if n > best[k] {
                    best[k] = n;
                    best_frame[k] = Some(img.clone());
                }
            }
        }
        // Pictures for people to look at (target/tmp, not checked in).
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/tmp");
        if std::fs::create_dir_all(&dir).is_ok() {
            for (k, img) in best_frame.iter().enumerate() {
                if let Some(img) = img {
                    let _ = img.save(dir.join(format!("sim-camera-victim-{}.png", k + 1)));
                }
            }
        }
        for (k, n) in best.iter().enumerate() {
            assert!(
                *n >= 150,
                "sign {} ({:?}) never showed well on the route: at most {n} pixels ({best:?})",
                k + 1,
                arena.victims[k].label
            );
        }
    }

    #[test]
    fn frames_encode_as_jpeg_that_decodes_to_the_same_picture() {
        let model = CameraModel::default();
        model.validate().unwrap();
        let a = Arena::yellow();
        let start = a.start.compose(&model.robot_from_camera);
        let (img, _) = render(&model, &a, &start, 0.0);
        let jpeg = encode_jpeg(&img, model.jpeg_quality).unwrap();
        assert!(jpeg.len() < 64 * 1024, "{} bytes", jpeg.len());
        let (w, h, rgba) = crate::mapping::camera::decode("jpeg", &jpeg).unwrap();
        assert_eq!((w, h), (320, 240));
        let diff: u64 = img
            .pixels()
            .zip(rgba.chunks_exact(4))
            .map(|(a, b)| {
                (0..3)
                    .map(|c| u64::from(a.0[c].abs_diff(b[c])))
                    .sum::<u64>()
            })
            .sum();
        assert!(
            diff / (320 * 240 * 3) < 6,
            "mean error {}",
            diff / (320 * 240 * 3)
        );
        let bad = CameraModel {
            hfov_rad: 0.0,
            ..CameraModel::default()
        };
        assert!(bad.validate().is_err());
    }
}

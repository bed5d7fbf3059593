//! The map view's transform between the map frame and the screen: pure math, no GUI types.
//!
//! # Spaces
//! - `point_in_map`: metres, x right, y **up** (see [`crate::mapping::geometry`]).
//! - `point_in_screen`: GUI points (logical pixels), x right, y **down**, in the window's coordinates.
//!   The viewport is the screen rectangle the map is drawn into.
//!
//! The transform is a uniform scale plus a y flip: the map point [`ViewTransform::center_in_map`]
//! is drawn at the viewport's centre, one metre spans [`ViewTransform::points_per_metre`] points.
//! Markers, paths and tiles are all placed through it, so they stay anchored in the map frame
//! whatever the view does.

use serde::{Deserialize, Serialize};

/// Closest zoom: 2000 points per metre (a 5 cm cell is 100 points wide).
pub const MAX_POINTS_PER_METRE: f64 = 2000.0;
/// Farthest zoom: 0.05 points per metre (a 20 km wide building fits on a laptop screen).
pub const MIN_POINTS_PER_METRE: f64 = 0.05;
/// Zoom of a new view: 1 m = 40 points.
pub const DEFAULT_POINTS_PER_METRE: f64 = 40.0;

/// An axis-aligned rectangle in screen points (`min` is the top-left corner).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScreenRect {
    /// Top-left corner.
    pub min: [f64; 2],
    /// Bottom-right corner.
    pub max: [f64; 2],
}

impl ScreenRect {
    /// A rectangle from its corners.
    pub const fn new(min: [f64; 2], max: [f64; 2]) -> Self {
        Self { min, max }
    }

    /// Width in points (never negative).
    pub fn width(&self) -> f64 {
        (self.max[0] - self.min[0]).max(0.0)
    }

    /// Height in points (never negative).
    pub fn height(&self) -> f64 {
        (self.max[1] - self.min[1]).max(0.0)
    }

    /// Centre point.
    pub fn center(&self) -> [f64; 2] {
        [
            0.5 * (self.min[0] + self.max[0]),
            0.5 * (self.min[1] + self.max[1]),
        ]
    }

    /// True if the point is inside (edges included).
    pub fn contains(&self, p: [f64; 2]) -> bool {
        p[0] >= self.min[0] && p[0] <= self.max[0] && p[1] >= self.min[1] && p[1] <= self.max[1]
    }
}

/// A map-frame axis-aligned box (metres): `min` is the lower-left corner.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapBox {
    /// Lower-left corner (smallest x and y).
    pub min: [f64; 2],
    /// Upper-right corner.
    pub max: [f64; 2],
}

impl MapBox {
    /// The smallest box holding every finite point; `None` when there is none.
    pub fn around(points: impl IntoIterator<Item = [f64; 2]>) -> Option<Self> {
        let mut b: Option<MapBox> = None;
        for p in points {
            if !(p[0].is_finite() && p[1].is_finite()) {
                continue;
            }
            b = Some(match b {
                None => MapBox { min: p, max: p },
                Some(b) => b.including(p),
            });
        }
        b
    }

    /// This box grown to include a point.
    pub fn including(self, p: [f64; 2]) -> Self {
        MapBox {
            min: [self.min[0].min(p[0]), self.min[1].min(p[1])],
            max: [self.max[0].max(p[0]), self.max[1].max(p[1])],
        }
    }

    /// The union of two boxes.
    pub fn union(self, o: MapBox) -> Self {
        self.including(o.min).including(o.max)
    }
}

/// Where the map is and how big, on the screen.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewTransform {
    /// The map point drawn at the viewport's centre (metres).
    pub center_in_map: [f64; 2],
    /// Screen points per metre of map.
    pub points_per_metre: f64,
}

impl Default for ViewTransform {
    fn default() -> Self {
        Self {
            center_in_map: [0.0, 0.0],
            points_per_metre: DEFAULT_POINTS_PER_METRE,
        }
    }
}

impl ViewTransform {
    /// `screen_from_map`: where a map point is drawn in `viewport`.
    pub fn screen_from_map(&self, viewport: &ScreenRect, point_in_map: [f64; 2]) -> [f64; 2] {
        let c = viewport.center();
        let s = self.points_per_metre;
        [
            c[0] + (point_in_map[0] - self.center_in_map[0]) * s,
            c[1] - (point_in_map[1] - self.center_in_map[1]) * s,
        ]
    }

    /// `map_from_screen`: the map point under a screen point of `viewport`.
    pub fn map_from_screen(&self, viewport: &ScreenRect, point_in_screen: [f64; 2]) -> [f64; 2] {
        let c = viewport.center();
        let s = self.points_per_metre;
        [
            self.center_in_map[0] + (point_in_screen[0] - c[0]) / s,
            self.center_in_map[1] - (point_in_screen[1] - c[1]) / s,
        ]
    }

    /// Moves the map with the pointer: the content follows a drag of `delta_in_screen` points.
    pub fn pan_by_screen(&mut self, delta_in_screen: [f64; 2]) {
        if !(delta_in_screen[0].is_finite() && delta_in_screen[1].is_finite()) {
            return;
        }
        let s = self.points_per_metre;
        self.center_in_map[0] -= delta_in_screen[0] / s;
        self.center_in_map[1] += delta_in_screen[1] / s;
    }

    /// Zooms by `factor` (> 1 = closer) keeping the map point under `anchor_in_screen` where it is
    /// (zoom around the cursor). The zoom is clamped to
    /// [`MIN_POINTS_PER_METRE`]..=[`MAX_POINTS_PER_METRE`]; absurd factors are ignored.
    pub fn zoom_around(&mut self, viewport: &ScreenRect, anchor_in_screen: [f64; 2], factor: f64) {
        if !(factor.is_finite() && factor > 0.0) {
            return;
        }
        let anchor_in_map = self.map_from_screen(viewport, anchor_in_screen);
        self.points_per_metre =
            (self.points_per_metre * factor).clamp(MIN_POINTS_PER_METRE, MAX_POINTS_PER_METRE);
        // Put the anchor's map point back under the anchor.
        let moved = self.screen_from_map(viewport, anchor_in_map);
        self.pan_by_screen([
            anchor_in_screen[0] - moved[0],
            anchor_in_screen[1] - moved[1],
        ]);
    }

    /// The view that shows `bounds` whole inside `viewport`, centred, leaving `margin_points` free
    /// on each side. A degenerate box (one point) keeps the default zoom.
    pub fn fit(viewport: &ScreenRect, bounds: MapBox, margin_points: f64) -> Self {
        let w_m = (bounds.max[0] - bounds.min[0]).abs();
        let h_m = (bounds.max[1] - bounds.min[1]).abs();
        let w_pt = (viewport.width() - 2.0 * margin_points).max(1.0);
        let h_pt = (viewport.height() - 2.0 * margin_points).max(1.0);
        let scale = if w_m < 1e-9 && h_m < 1e-9 {
            DEFAULT_POINTS_PER_METRE
        } else {
            (w_pt / w_m.max(1e-9)).min(h_pt / h_m.max(1e-9))
        };
        Self {
            center_in_map: [
                0.5 * (bounds.min[0] + bounds.max[0]),
                0.5 * (bounds.min[1] + bounds.max[1]),
            ],
            points_per_metre: if scale.is_finite() {
                scale.clamp(MIN_POINTS_PER_METRE, MAX_POINTS_PER_METRE)
            } else {
                DEFAULT_POINTS_PER_METRE
            },
        }
    }

    /// Centres the view on a map point (follow-robot, centre-on-marker); non-finite points are ignored.
    pub fn center_on(&mut self, point_in_map: [f64; 2]) {
        if point_in_map[0].is_finite() && point_in_map[1].is_finite() {
            self.center_in_map = point_in_map;
        }
    }

    /// The part of the map frame visible in `viewport`.
    pub fn visible_map_box(&self, viewport: &ScreenRect) -> MapBox {
        let a = self.map_from_screen(viewport, viewport.min);
        let b = self.map_from_screen(viewport, viewport.max);
        MapBox {
            min: [a[0].min(b[0]), a[1].min(b[1])],
            max: [a[0].max(b[0]), a[1].max(b[1])],
        }
    }
}

/// A scale bar length: the largest 1-2-5 × 10ⁿ metres that spans at most `max_points` on screen.
/// Returns `(metres, points)`.
pub fn scale_bar(points_per_metre: f64, max_points: f64) -> (f64, f64) {
    if !(points_per_metre.is_finite() && points_per_metre > 0.0 && max_points > 0.0) {
        return (1.0, 0.0);
    }
    let max_m = max_points / points_per_metre;
    let mut best = 1e-3;
    let mut decade = 1e-3;
    while decade <= 1e6 {
        for m in [1.0, 2.0, 5.0] {
            let len = m * decade;
            if len <= max_m {
                best = len;
            }
        }
        decade *= 10.0;
    }
    (best, best * points_per_metre)
}

/// Spacing of the map's grid lines: 1 m squares once they are at least `min_points` apart,
/// otherwise 10 m, 100 m, ... so the lines never turn into a solid wash.
pub fn grid_spacing_m(points_per_metre: f64, min_points: f64) -> f64 {
    let mut spacing = 1.0;
    while spacing * points_per_metre < min_points && spacing < 1e6 {
        spacing *= 10.0;
    }
    spacing
}

/// A length for people: "35 cm", "2.4 m", "1.2 km".
pub fn format_length(metres: f64) -> String {
    let a = metres.abs();
    if a < 1.0 {
        format!("{:.0} cm", metres * 100.0)
    } else if a < 1000.0 {
        if (metres - metres.round()).abs() < 1e-9 {
            format!("{metres:.0} m")
        } else {
            format!("{metres:.1} m")
        }
    } else {
        format!("{:.1} km", metres / 1000.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vp() -> ScreenRect {
        ScreenRect::new([100.0, 50.0], [900.0, 650.0])
    }

    fn close(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9
    }

    #[test]
    fn screen_and_map_are_inverse_and_y_flips() {
        let v = ViewTransform {
            center_in_map: [3.0, -2.0],
            points_per_metre: 25.0,
        };
        assert!(close(v.screen_from_map(&vp(), [3.0, -2.0]), [500.0, 350.0]));
        // One metre up in the map is 25 points up (smaller y) on screen.
        assert!(close(v.screen_from_map(&vp(), [3.0, -1.0]), [500.0, 325.0]));
        for p in [[0.0, 0.0], [-7.5, 12.25], [1e4, -3e3]] {
            let s = v.screen_from_map(&vp(), p);
            assert!(close(v.map_from_screen(&vp(), s), p));
        }
    }

    #[test]
    fn zoom_keeps_the_point_under_the_cursor() {
        let mut v = ViewTransform::default();
        let cursor = [250.0, 120.0];
        let before = v.map_from_screen(&vp(), cursor);
        v.zoom_around(&vp(), cursor, 1.7);
        assert!((v.points_per_metre - 68.0).abs() < 1e-9);
        assert!(close(v.map_from_screen(&vp(), cursor), before));
        v.zoom_around(&vp(), cursor, 0.25);
        assert!(close(v.map_from_screen(&vp(), cursor), before));
        // Clamped, and the anchor still holds at the clamp.
        v.zoom_around(&vp(), cursor, 1e9);
        assert_eq!(v.points_per_metre, MAX_POINTS_PER_METRE);
        assert!(close(v.map_from_screen(&vp(), cursor), before));
        let keep = v;
        v.zoom_around(&vp(), cursor, f64::NAN);
        v.zoom_around(&vp(), cursor, -2.0);
        assert_eq!(v, keep);
    }

    #[test]
    fn pan_moves_content_with_the_pointer() {
        let mut v = ViewTransform::default();
        let p = [1.0, 1.0];
        let s0 = v.screen_from_map(&vp(), p);
        v.pan_by_screen([30.0, -12.0]);
        let s1 = v.screen_from_map(&vp(), p);
        assert!(close([s1[0] - s0[0], s1[1] - s0[1]], [30.0, -12.0]));
    }

    #[test]
    fn fit_shows_the_whole_box() {
        let b = MapBox {
            min: [-10.0, 0.0],
            max: [30.0, 10.0],
        };
        let v = ViewTransform::fit(&vp(), b, 20.0);
        // 40 m wide into 760 points, 10 m high into 560: width limits.
        assert!((v.points_per_metre - 19.0).abs() < 1e-9);
        let vis = v.visible_map_box(&vp());
        assert!(vis.min[0] <= -10.0 + 1e-9 && vis.max[0] >= 30.0 - 1e-9);
        assert!(vis.min[1] <= 0.0 && vis.max[1] >= 10.0);
        let one = ViewTransform::fit(
            &vp(),
            MapBox {
                min: [2.0, 2.0],
                max: [2.0, 2.0],
            },
            20.0,
        );
        assert_eq!(one.points_per_metre, DEFAULT_POINTS_PER_METRE);
        assert_eq!(one.center_in_map, [2.0, 2.0]);
    }

    #[test]
    fn scale_bar_uses_round_lengths() {
        assert_eq!(scale_bar(40.0, 150.0).0, 2.0);
        assert_eq!(scale_bar(40.0, 200.0).0, 5.0);
        assert_eq!(scale_bar(0.1, 150.0).0, 1000.0);
        assert_eq!(scale_bar(1000.0, 150.0).0, 0.1);
        let (m, pts) = scale_bar(33.0, 120.0);
        assert!(pts <= 120.0 && (pts - m * 33.0).abs() < 1e-9);
        assert_eq!(grid_spacing_m(40.0, 6.0), 1.0);
        assert_eq!(grid_spacing_m(2.0, 6.0), 10.0);
        assert_eq!(grid_spacing_m(0.05, 6.0), 1000.0);
        assert_eq!(format_length(0.5), "50 cm");
        assert_eq!(format_length(2.0), "2 m");
        assert_eq!(format_length(2500.0), "2.5 km");
    }

    #[test]
    fn map_box_ignores_non_finite_points() {
        let b = MapBox::around([[1.0, 2.0], [f64::NAN, 0.0], [-3.0, 5.0]]).unwrap();
        assert_eq!(
            b,
            MapBox {
                min: [-3.0, 2.0],
                max: [1.0, 5.0]
            }
        );
        assert!(MapBox::around([[f64::INFINITY, 0.0]]).is_none());
    }
}

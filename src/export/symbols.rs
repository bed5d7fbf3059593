//! Marker symbols shared by the map view and every export, so a feature looks the same on the
//! screen, the PDF, the PNG and the GeoTIFF: one outline per feature kind (distinct shapes, not only
//! colours, for readers who cannot tell the colours apart), its fill and the ink of the label drawn
//! inside; and the victim-status badge (INSARAG victim marking: `L` live, `D` deceased).
//!
//! Space: `point_in_symbol`, a unit frame centred on the marker, x right, y **down** (canvas and
//! screen alike), scaled by the marker's radius.

use crate::mapping::render::Rgb;
use crate::session::annotations::{FeatureKind, VictimStatus};

/// How a marker is drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct Symbol {
    /// Convex outline in `point_in_symbol` (multiply by the radius, add the centre).
    pub outline: &'static [(f32, f32)],
    /// Fill colour.
    pub fill: Rgb,
    /// Colour of the label drawn inside.
    pub ink: Rgb,
    /// Where the label's centre goes, in `point_in_symbol` (a triangle's label sits low).
    pub label_at: (f32, f32),
}

const SQUARE: &[(f32, f32)] = &[(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
const DIAMOND: &[(f32, f32)] = &[(0.0, -1.25), (1.25, 0.0), (0.0, 1.25), (-1.25, 0.0)];
const TRIANGLE_UP: &[(f32, f32)] = &[(0.0, -1.35), (1.3, 0.95), (-1.3, 0.95)];
const TRIANGLE_DOWN: &[(f32, f32)] = &[(-1.3, -0.95), (1.3, -0.95), (0.0, 1.35)];
const HEXAGON: &[(f32, f32)] = &[
    (1.2, 0.0),
    (0.6, -1.04),
    (-0.6, -1.04),
    (-1.2, 0.0),
    (-0.6, 1.04),
    (0.6, 1.04),
];
const OCTAGON: &[(f32, f32)] = &[
    (0.46, -1.11),
    (1.11, -0.46),
    (1.11, 0.46),
    (0.46, 1.11),
    (-0.46, 1.11),
    (-1.11, 0.46),
    (-1.11, -0.46),
    (-0.46, -1.11),
];
/// A house pointing up: the way in.
const PENTAGON: &[(f32, f32)] = &[
    (0.0, -1.35),
    (1.1, -0.35),
    (1.1, 1.0),
    (-1.1, 1.0),
    (-1.1, -0.35),
];
/// Leaning like a lightning bolt.
const PARALLELOGRAM: &[(f32, f32)] = &[(-0.55, -1.0), (1.35, -1.0), (0.55, 1.0), (-1.35, 1.0)];
/// A heap of rubble: wide at the bottom.
const TRAPEZOID: &[(f32, f32)] = &[(-0.65, -0.95), (0.65, -0.95), (1.35, 0.95), (-1.35, 0.95)];
/// A stairwell: tall.
const TALL: &[(f32, f32)] = &[(-0.8, -1.3), (0.8, -1.3), (0.8, 1.3), (-0.8, 1.3)];

const BLACK: Rgb = [0, 0, 0];
const WHITE: Rgb = [255, 255, 255];

/// The symbol of a feature kind.
pub fn feature_symbol(kind: &FeatureKind) -> Symbol {
    let (outline, fill, ink, label_at) = match kind {
        FeatureKind::Entry => (PENTAGON, [0, 165, 70], WHITE, (0.0, 0.15)),
        FeatureKind::Hazard => (DIAMOND, [255, 140, 0], BLACK, (0.0, 0.0)),
        FeatureKind::Fire => (TRIANGLE_UP, [230, 40, 20], WHITE, (0.0, 0.3)),
        FeatureKind::Gas => (HEXAGON, [250, 215, 0], BLACK, (0.0, 0.0)),
        FeatureKind::Water => (TRIANGLE_DOWN, [30, 110, 230], WHITE, (0.0, -0.3)),
        FeatureKind::Electrical => (PARALLELOGRAM, [150, 70, 230], WHITE, (0.0, 0.0)),
        FeatureKind::Collapse => (TRAPEZOID, [150, 95, 50], WHITE, (0.0, 0.05)),
        FeatureKind::Stairs => (TALL, [100, 180, 255], BLACK, (0.0, 0.0)),
        FeatureKind::Blocked => (OCTAGON, [160, 0, 0], WHITE, (0.0, 0.0)),
        FeatureKind::Other(_) => (SQUARE, [0, 200, 230], BLACK, (0.0, 0.0)),
    };
    Symbol {
        outline,
        fill,
        ink,
        label_at,
    }
}

/// The outline of a symbol on a canvas or screen: centred at `(cx, cy)`, radius `r`, shrunk by
/// `inset` (same unit) towards the centre (the fill inside a black border).
pub fn outline_at(symbol: &Symbol, (cx, cy): (f32, f32), r: f32, inset: f32) -> Vec<(f32, f32)> {
    let k = ((r - inset) / r.max(f32::EPSILON)).max(0.0);
    symbol
        .outline
        .iter()
        .map(|&(x, y)| (cx + x * r * k, cy + y * r * k))
        .collect()
}

/// Every feature kind a legend may show, with the `Other` square standing for all free labels.
pub fn legend_kinds() -> Vec<FeatureKind> {
    let mut v: Vec<FeatureKind> = FeatureKind::CHOICES.to_vec();
    v.push(FeatureKind::Other(String::new()));
    v
}

/// The badge a victim marker carries for its status: letter and colour (`None`: status not set,
/// no badge, and the review before handover asks for it).
pub fn status_badge(status: Option<VictimStatus>) -> Option<(&'static str, Rgb)> {
    status.map(|s| match s {
        VictimStatus::AliveResponsive => ("L", [0, 150, 60]),
        VictimStatus::AliveUnresponsive => ("L", [230, 120, 0]),
        VictimStatus::Deceased => ("D", [20, 20, 20]),
        VictimStatus::Unknown => ("?", [110, 110, 110]),
    })
}

/// Route colour on maps: a yellow that neither the seed shading (pure reds and greens) nor the
/// path blues use; drawn dashed over a black casing so it reads on any background.
pub const ROUTE_COLOR: Rgb = [255, 225, 0];

/// Colours of the "last observed" ages, fresh to old (viridis steps, readable on the greyed map).
pub const AGE_COLORS: [Rgb; 5] = [
    [253, 231, 37],
    [94, 201, 98],
    [33, 145, 140],
    [59, 82, 139],
    [68, 1, 84],
];
/// Upper bounds (seconds) of the first four age classes; the last class is everything older.
pub const AGE_BOUNDS_S: [f64; 4] = [60.0, 300.0, 900.0, 3600.0];

/// The age class of a "last observed" age, 0 (fresh) to 4 (over an hour).
pub fn age_class(age_s: f64) -> usize {
    AGE_BOUNDS_S
        .iter()
        .position(|&b| age_s < b)
        .unwrap_or(AGE_BOUNDS_S.len())
}

/// Labels of the age classes, for legends.
pub const AGE_LABELS: [&str; 5] = ["< 1 min", "1–5 min", "5–15 min", "15–60 min", "> 1 h"];

#[cfg(test)]
mod tests {
    use super::*;

    fn convex(pts: &[(f32, f32)]) -> bool {
        let n = pts.len();
        let mut sign = 0.0f32;
        for k in 0..n {
            let (a, b, c) = (pts[k], pts[(k + 1) % n], pts[(k + 2) % n]);
            let cross = (b.0 - a.0) * (c.1 - b.1) - (b.1 - a.1) * (c.0 - b.0);
            if cross != 0.0 {
                if sign != 0.0 && cross.signum() != sign {
                    return false;
                }
                sign = cross.signum();
            }
        }
        true
    }

    #[test]
    fn every_kind_has_its_own_convex_shape_or_colour() {
        let kinds = legend_kinds();
        for (a, ka) in kinds.iter().enumerate() {
            let sa = feature_symbol(ka);
            assert!(
                convex(sa.outline),
                "{ka:?} outline is convex (the map view fills convex polygons only)"
            );
            for kb in kinds.iter().skip(a + 1) {
                let sb = feature_symbol(kb);
                assert!(sa.outline != sb.outline, "{ka:?} and {kb:?} share a shape");
                assert!(sa.fill != sb.fill, "{ka:?} and {kb:?} share a colour");
            }
        }
        assert_eq!(age_class(0.0), 0);
        assert_eq!(age_class(60.0), 1);
        assert_eq!(age_class(3599.0), 3);
        assert_eq!(age_class(1e9), 4);
        assert_eq!(status_badge(None), None);
    }
}

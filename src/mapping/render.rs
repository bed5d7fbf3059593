//! Belief → colour, shared by the map view and every raster export so they can never disagree.

use serde::{Deserialize, Serialize};

/// An 8-bit RGB colour.
pub type Rgb = [u8; 3];

/// How beliefs are coloured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ColorScheme {
    /// The seed's: free = green, occupied = red, no information = black, intensity ∝ |belief| / MAX.
    #[default]
    Seed,
    /// RoboCup / hector_geotiff style: unknown light grey, free white, occupied dark blue; a cell is
    /// drawn occupied or free once its belief passes a quarter of the bound (hector's trinary view).
    Robocup,
}

impl ColorScheme {
    /// Human-readable name.
    pub fn label(self) -> &'static str {
        match self {
            ColorScheme::Seed => "Seed (green free / red occupied)",
            ColorScheme::Robocup => "RoboCup (white free / blue occupied)",
        }
    }

    /// Colour of one belief.
    #[inline]
    pub fn color(self, belief: i16, max_belief: i16) -> Rgb {
        match self {
            ColorScheme::Seed => seed_color(belief, max_belief),
            ColorScheme::Robocup => robocup_color(belief, max_belief),
        }
    }
}

/// The seed's shading: green channel ∝ free belief, red ∝ occupied belief, black when unknown.
/// Intensity = round(255 · |belief| / max), clamped to 255.
#[inline]
pub fn seed_color(belief: i16, max_belief: i16) -> Rgb {
    let level = intensity(belief, max_belief);
    match belief.signum() {
        1 => [level, 0, 0],
        -1 => [0, level, 0],
        _ => [0, 0, 0],
    }
}

/// 0..=255 intensity of a belief relative to the bound.
#[inline]
pub fn intensity(belief: i16, max_belief: i16) -> u8 {
    let max = i32::from(max_belief.max(1));
    let mag = i32::from(belief).abs().min(max);
    ((mag * 255 + max / 2) / max) as u8
}

/// RoboCup unknown, light grey (the lighter of hector's checkerboard shades).
pub const ROBOCUP_UNKNOWN: Rgb = [237, 237, 238];
/// RoboCup free.
pub const ROBOCUP_FREE: Rgb = [255, 255, 255];
/// RoboCup occupied.
pub const ROBOCUP_OCCUPIED: Rgb = [0, 40, 120];

fn robocup_color(belief: i16, max_belief: i16) -> Rgb {
    let q = i32::from(max_belief.max(1)) / 4;
    let b = i32::from(belief);
    if b > q {
        ROBOCUP_OCCUPIED
    } else if b < -q {
        ROBOCUP_FREE
    } else {
        ROBOCUP_UNKNOWN
    }
}

/// Path colour in seed-style views (blue).
pub const PATH_BLUE: Rgb = [40, 110, 255];
/// 1 m grid lines over the seed shading: dim enough not to read as a wall or free space.
pub const GRID_LINE: Rgb = [70, 70, 70];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_colors_are_proportional() {
        assert_eq!(seed_color(0, 250), [0, 0, 0]);
        assert_eq!(seed_color(250, 250), [255, 0, 0]);
        assert_eq!(seed_color(-250, 250), [0, 255, 0]);
        assert_eq!(seed_color(125, 250), [128, 0, 0]);
        assert_eq!(seed_color(-10, 250), [0, 10, 0]);
        assert_eq!(seed_color(i16::MAX, 250), [255, 0, 0]);
        assert_eq!(seed_color(i16::MIN, 250), [0, 255, 0]);
    }

    #[test]
    fn robocup_scheme_is_trinary() {
        assert_eq!(ColorScheme::Robocup.color(250, 250), ROBOCUP_OCCUPIED);
        assert_eq!(ColorScheme::Robocup.color(-250, 250), ROBOCUP_FREE);
        assert_eq!(ColorScheme::Robocup.color(0, 250), ROBOCUP_UNKNOWN);
    }
}

//! The fonts every export uses: DejaVu Sans and DejaVu Sans Bold, embedded in the binary (so exports
//! work from any directory) and shipped in `assets/fonts/` with their licence (Bitstream Vera /
//! DejaVu, `assets/fonts/LICENSE-DejaVu.txt`).
//!
//! Measuring and wrapping happen here, with the fonts' own advance widths and kerning, so the PDF
//! (which embeds the font) and the raster exports (which draw glyph outlines) lay text out alike.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, GlyphId};

use super::ExportError;

/// DejaVu Sans, regular.
pub static REGULAR_TTF: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// DejaVu Sans, bold.
pub static BOLD_TTF: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-Bold.ttf");

/// Font weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Weight {
    /// Body text.
    Regular,
    /// Headings, numbers on markers.
    Bold,
}

/// The two parsed fonts.
#[derive(Debug)]
pub struct Fonts {
    regular: FontRef<'static>,
    bold: FontRef<'static>,
}

/// The embedded fonts, parsed once.
pub fn fonts() -> Result<&'static Fonts, ExportError> {
    static FONTS: OnceLock<Option<Fonts>> = OnceLock::new();
    FONTS
        .get_or_init(|| {
            Some(Fonts {
                regular: FontRef::try_from_slice(REGULAR_TTF).ok()?,
                bold: FontRef::try_from_slice(BOLD_TTF).ok()?,
            })
        })
        .as_ref()
        .ok_or(ExportError::Font)
}

/// Characters the layout replaces before measuring or drawing: tabs and other control characters
/// would draw as boxes.
pub fn clean_text(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c == '\t' || (c.is_control() && c != '\n') {
                ' '
            } else {
                c
            }
        })
        .collect()
}

impl Fonts {
    /// The font of a weight.
    pub fn font(&self, weight: Weight) -> &FontRef<'static> {
        match weight {
            Weight::Regular => &self.regular,
            Weight::Bold => &self.bold,
        }
    }

    /// Units per em of a weight's font (the two share the value, 2048).
    fn upem(&self, weight: Weight) -> f32 {
        self.font(weight).units_per_em().unwrap_or(2048.0)
    }

    /// Glyph ids and pen x positions (for an em size `size`, starting at 0) of a single line.
    pub fn layout_line(&self, weight: Weight, size: f32, text: &str) -> Vec<(GlyphId, f32)> {
        let font = self.font(weight);
        let k = size / self.upem(weight);
        let mut out = Vec::with_capacity(text.len());
        let mut x = 0.0;
        let mut prev: Option<GlyphId> = None;
        for c in text.chars() {
            let g = font.glyph_id(c);
            if let Some(p) = prev {
                x += font.kern_unscaled(p, g) * k;
            }
            out.push((g, x));
            x += font.h_advance_unscaled(g) * k;
            prev = Some(g);
        }
        out
    }

    /// Width of a single line of text at em size `size`.
    pub fn width(&self, weight: Weight, size: f32, text: &str) -> f32 {
        let font = self.font(weight);
        let k = size / self.upem(weight);
        let mut w = 0.0;
        let mut prev: Option<GlyphId> = None;
        for c in text.chars() {
            let g = font.glyph_id(c);
            if let Some(p) = prev {
                w += font.kern_unscaled(p, g) * k;
            }
            w += font.h_advance_unscaled(g) * k;
            prev = Some(g);
        }
        w
    }

    /// Height above the baseline of capital letters and digits (for centring numbers in markers).
    pub fn cap_height(&self, weight: Weight, size: f32) -> f32 {
        // ab_glyph puts the glyph top (font units, y up) in `bounds.min.y`; DejaVu digits: 1493 / 2048 em.
        let font = self.font(weight);
        let g = font.glyph_id('0');
        let h = font.outline(g).map(|o| o.bounds.min.y).unwrap_or(1493.0);
        h / self.upem(weight) * size
    }

    /// Wraps text into lines no wider than `max_width`: explicit line breaks are kept, lines break
    /// at spaces, and a word wider than the line is split between characters.
    pub fn wrap(&self, weight: Weight, size: f32, text: &str, max_width: f32) -> Vec<String> {
        let text = clean_text(text);
        let mut lines = Vec::new();
        for para in text.split('\n') {
            let mut line = String::new();
            for word in para.split(' ').filter(|w| !w.is_empty()) {
                let candidate = if line.is_empty() {
                    word.to_string()
                } else {
                    format!("{line} {word}")
                };
                if self.width(weight, size, &candidate) <= max_width {
                    line = candidate;
                    continue;
                }
                if !line.is_empty() {
                    lines.push(std::mem::take(&mut line));
                }
                // The word alone: split it if it is wider than a line.
                let mut piece = String::new();
                for c in word.chars() {
                    piece.push(c);
                    if self.width(weight, size, &piece) > max_width && piece.chars().count() > 1 {
                        piece.pop();
                        lines.push(std::mem::take(&mut piece));
                        piece.push(c);
                    }
                }
                line = piece;
            }
            lines.push(line);
        }
        lines
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_fonts_parse_and_measure() {
        let f = fonts().unwrap();
        let w1 = f.width(Weight::Regular, 10.0, "Victim 12");
        assert!(w1 > 30.0 && w1 < 60.0, "{w1}");
        assert!(f.width(Weight::Bold, 10.0, "Victim 12") > w1);
        assert!((f.width(Weight::Regular, 20.0, "Victim 12") - 2.0 * w1).abs() < 1e-3);
        let ch = f.cap_height(Weight::Bold, 10.0);
        assert!(ch > 6.5 && ch < 8.0, "{ch}");
    }

    #[test]
    fn wrapping_keeps_breaks_and_splits_long_words() {
        let f = fonts().unwrap();
        let lines = f.wrap(
            Weight::Regular,
            10.0,
            "conscious, leg trapped under a table\n\nsecond\tpara",
            80.0,
        );
        assert!(lines.len() >= 4, "{lines:?}");
        assert!(
            lines
                .iter()
                .all(|l| f.width(Weight::Regular, 10.0, l) <= 80.0)
        );
        assert!(lines.contains(&String::new()), "blank line kept: {lines:?}");
        assert_eq!(lines.last().map(String::as_str), Some("second para"));
        let long = "x".repeat(200);
        let lines = f.wrap(Weight::Regular, 10.0, &long, 50.0);
        assert!(lines.len() > 3);
        assert_eq!(lines.concat(), long);
    }
}

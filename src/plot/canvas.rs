//! A plotters drawing backend over an RGB8 buffer that draws its own text with
//! `ab_glyph` and a font compiled into the binary (egui's Ubuntu Light, from
//! `epaint_default_fonts`). So plots need no system font, fontconfig or freetype, and
//! draw the same on a bare machine as on a desktop; and glyphs are placed by their
//! real bearings and kerning (plotters' own `ab_glyph` text ignores the bearings,
//! which spaces letters unevenly).

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
use plotters::style::text_anchor::{HPos, VPos};
use plotters_backend::{BackendColor, BackendCoord, BackendTextStyle, DrawingBackend, DrawingErrorKind};
use std::convert::Infallible;
use std::sync::OnceLock;

/// The built-in font, parsed once.
fn font() -> &'static FontRef<'static> {
    static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(epaint_default_fonts::UBUNTU_LIGHT).expect("the font compiled into mvrefine is a valid TrueType file"))
}

/// Draws into `rgb` (row-major, 3 bytes a pixel, `size.0` × `size.1`), which keeps
/// what it held before: callers may paint images first and draw text over them.
pub(crate) struct Canvas<'a> {
    rgb: &'a mut [u8],
    size: (u32, u32),
}

impl<'a> Canvas<'a> {
    /// Panics if `rgb` is not `size.0 · size.1 · 3` bytes (a caller's bug).
    pub(crate) fn new(rgb: &'a mut [u8], size: (u32, u32)) -> Canvas<'a> {
        assert_eq!(rgb.len(), size.0 as usize * size.1 as usize * 3, "Canvas: buffer size");
        Canvas { rgb, size }
    }

    fn blend(&mut self, (x, y): BackendCoord, rgb: (u8, u8, u8), alpha: f64) {
        if x < 0 || y < 0 || x >= self.size.0 as i32 || y >= self.size.1 as i32 || alpha <= 0.0 {
            return;
        }
        let i = 3 * (y as usize * self.size.0 as usize + x as usize);
        let a = alpha.min(1.0);
        for (dst, src) in self.rgb[i..i + 3].iter_mut().zip([rgb.0, rgb.1, rgb.2]) {
            *dst = (f64::from(src) * a + f64::from(*dst) * (1.0 - a)).round() as u8;
        }
    }

    /// Draws `text` at `size` px with its top-left corner at `pos`.
    pub(crate) fn text(&mut self, text: &str, size: f64, pos: BackendCoord, rgb: (u8, u8, u8)) {
        self.glyphs(text, size, pos, (HPos::Left, VPos::Top), |(x, y)| (x, y), rgb, 1.0);
    }

    /// Lays `text` out on one line and draws each glyph's coverage, the box anchored
    /// at `pos` by `anchor` and rotated by `rotate` (offsets from the anchor).
    #[allow(clippy::too_many_arguments)]
    fn glyphs(&mut self, text: &str, size: f64, pos: BackendCoord, anchor: (HPos, VPos), rotate: impl Fn((i32, i32)) -> (i32, i32), rgb: (u8, u8, u8), alpha: f64) {
        let (width, height) = text_size(text, size);
        let dx = match anchor.0 {
            HPos::Left => 0,
            HPos::Center => -(width as i32) / 2,
            HPos::Right => -(width as i32),
        };
        let dy = match anchor.1 {
            VPos::Top => 0,
            VPos::Center => -(height as i32) / 2,
            VPos::Bottom => -(height as i32),
        };
        let scaled = font().as_scaled(PxScale::from(size as f32));
        let (mut caret, mut previous) = (0.0f32, None);
        for c in text.chars() {
            let id = scaled.glyph_id(c);
            if let Some(p) = previous {
                caret += scaled.kern(p, id);
            }
            previous = Some(id);
            let glyph = id.with_scale_and_position(scaled.scale(), ab_glyph::point(caret, scaled.ascent()));
            caret += scaled.h_advance(id);
            if let Some(outline) = scaled.outline_glyph(glyph) {
                let bounds = outline.px_bounds();
                let (left, top) = (bounds.min.x as i32, bounds.min.y as i32);
                outline.draw(|gx, gy, coverage| {
                    let (ox, oy) = rotate((left + gx as i32 + dx, top + gy as i32 + dy));
                    self.blend((pos.0 + ox, pos.1 + oy), rgb, alpha * f64::from(coverage));
                });
            }
        }
    }
}

/// The width (advances and kerning) and height (ascent − descent) of `text`, px.
fn text_size(text: &str, size: f64) -> (u32, u32) {
    let scaled = font().as_scaled(PxScale::from(size as f32));
    let (mut width, mut previous) = (0.0f32, None);
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = previous {
            width += scaled.kern(p, id);
        }
        previous = Some(id);
        width += scaled.h_advance(id);
    }
    (width.ceil().max(0.0) as u32, scaled.height().ceil() as u32)
}

impl DrawingBackend for Canvas<'_> {
    type ErrorType = Infallible;

    fn get_size(&self) -> (u32, u32) {
        self.size
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Infallible>> {
        Ok(())
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Infallible>> {
        Ok(())
    }

    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> Result<(), DrawingErrorKind<Infallible>> {
        self.blend(point, color.rgb, color.alpha);
        Ok(())
    }

    fn draw_text<S: BackendTextStyle>(&mut self, text: &str, style: &S, pos: BackendCoord) -> Result<(), DrawingErrorKind<Infallible>> {
        let (color, anchor, transform) = (style.color(), style.anchor(), style.transform());
        self.glyphs(text, style.size(), pos, (anchor.h_pos, anchor.v_pos), |(x, y)| transform.transform(x, y), color.rgb, color.alpha);
        Ok(())
    }

    fn estimate_text_size<S: BackendTextStyle>(&self, text: &str, style: &S) -> Result<(u32, u32), DrawingErrorKind<Infallible>> {
        Ok(text_size(text, style.size()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_drawn_inside_its_estimated_box() {
        let (w, h) = (120u32, 40u32);
        let mut rgb = vec![255u8; (w * h * 3) as usize];
        let (tw, th) = text_size("iMAE (1/m)", 16.0);
        assert!(tw > 40 && tw < 110 && (14..=22).contains(&th), "{tw}×{th}");
        Canvas::new(&mut rgb, (w, h)).text("iMAE (1/m)", 16.0, (5, 5), (0, 0, 0));
        let dark: Vec<(u32, u32)> = (0..w * h).filter(|&i| rgb[3 * i as usize] < 128).map(|i| (i % w, i / w)).collect();
        assert!(dark.len() > 50, "glyphs are drawn");
        assert!(dark.iter().all(|&(x, y)| x >= 5 && x < 5 + tw + 1 && y >= 4 && y < 5 + th + 1), "inside the box");
    }
}

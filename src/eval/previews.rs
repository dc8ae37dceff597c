//! Per-view error previews: |d* − d_hq| beside |d_lq − d_hq| on one colour scale, so
//! a glance shows where the network fixed the mesh and where it made things worse.
//! Pixels with no high-quality surface (outside V) are grey; the colour bar under the
//! panels states the scale.

use crate::plot::canvas::Canvas;
use crate::plot::encode_png;
use crate::data::preview::idepth_rgb;
use crate::error::{Error, Result};

/// What one preview needs: a view's three inverse-depth images (row-major, H × W).
pub(crate) struct PreviewView {
    /// File stem, e.g. `000018_left`.
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub pred: Vec<f32>,
    pub lq: Vec<f32>,
    pub hq: Vec<f32>,
}

const MARGIN: usize = 10;
const GAP: usize = 12;
const CAPTION: usize = 26;
const BAR: usize = 14;
const GREY: [u8; 3] = [128, 128, 128];
/// The top of the colour scale: this quantile of both panels' errors together, so a
/// few gross outliers do not wash the rest out (larger errors take the top colour).
const SCALE_QUANTILE: f64 = 0.99;

/// The shared scale (m⁻¹) of a view's two error maps.
pub(crate) fn scale_of(view: &PreviewView) -> f32 {
    let mut errors: Vec<f32> = Vec::new();
    for ((&p, &l), &h) in view.pred.iter().zip(&view.lq).zip(&view.hq) {
        if h > 0.0 {
            errors.push((p - h).abs());
            errors.push((l - h).abs());
        }
    }
    errors.retain(|e| e.is_finite());
    if errors.is_empty() {
        return 1e-3;
    }
    errors.sort_by(f32::total_cmp);
    let k = ((errors.len() - 1) as f64 * SCALE_QUANTILE).round() as usize;
    let q = errors[k];
    if q > 0.0 { q } else { errors[errors.len() - 1].max(1e-6) }
}

/// The error map |a − hq| in colours (turbo, 0 to `scale`), grey outside V, each
/// pixel repeated `zoom` × `zoom` times.
fn error_panel(a: &[f32], hq: &[f32], width: usize, scale: f32, zoom: usize) -> Vec<[u8; 3]> {
    // idepth_rgb maps (0, scale] through turbo and paints 0 black: keep errors positive.
    let values: Vec<f32> = a.iter().zip(hq).map(|(&a, &h)| (a - h).abs().max(f32::MIN_POSITIVE)).collect();
    let rgb = idepth_rgb(&values, Some(scale));
    let height = a.len() / width;
    let mut out = vec![GREY; width * zoom * height * zoom];
    for y in 0..height * zoom {
        for x in 0..width * zoom {
            let i = (y / zoom) * width + x / zoom;
            if hq[i] > 0.0 {
                out[y * width * zoom + x] = [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]];
            }
        }
    }
    out
}

/// The preview of one view as PNG bytes; `model` names the corrected panel.
pub(crate) fn error_preview_png(view: &PreviewView, model: &str) -> Result<Vec<u8>> {
    let (w, h) = (view.width, view.height);
    let hw = w * h;
    if w == 0 || view.pred.len() != hw || view.lq.len() != hw || view.hq.len() != hw {
        return Err(Error::Internal(format!("preview {}: images of {} / {} / {} pixels for {w}×{h}", view.name, view.pred.len(), view.lq.len(), view.hq.len())));
    }
    let scale = scale_of(view);
    // Small views are enlarged so the captions fit and the pixels are visible.
    let zoom = (288 / w).max(1);
    let (pw, ph) = (w * zoom, h * zoom);
    let width = 2 * MARGIN + 2 * pw + GAP;
    let bar_top = MARGIN + CAPTION + ph + GAP;
    let height = bar_top + BAR + CAPTION + MARGIN;
    let mut rgb = vec![255u8; width * height * 3];
    let mut put = |x: usize, y: usize, c: [u8; 3]| rgb[3 * (y * width + x)..3 * (y * width + x) + 3].copy_from_slice(&c);
    let top = MARGIN + CAPTION;
    for (k, a) in [&view.pred, &view.lq].into_iter().enumerate() {
        let left = MARGIN + k * (pw + GAP);
        for (i, c) in error_panel(a, &view.hq, w, scale, zoom).into_iter().enumerate() {
            put(left + i % pw, top + i / pw, c);
        }
    }
    // The colour bar: 0 at the left to `scale` (and above) at the right.
    let bar_width = 2 * pw + GAP;
    let ramp: Vec<f32> = (0..bar_width).map(|x| (scale * x as f32 / (bar_width - 1).max(1) as f32).max(f32::MIN_POSITIVE)).collect();
    let ramp_rgb = idepth_rgb(&ramp, Some(scale));
    for y in bar_top..bar_top + BAR {
        for x in 0..bar_width {
            put(MARGIN + x, y, [ramp_rgb[3 * x], ramp_rgb[3 * x + 1], ramp_rgb[3 * x + 2]]);
        }
    }
    let mut canvas = Canvas::new(&mut rgb, (width as u32, height as u32));
    let (caption, below) = ((MARGIN + 4) as i32, (bar_top + BAR + 4) as i32);
    canvas.text(&format!("|d* − d_hq|: {model}"), 17.0, (MARGIN as i32, caption), (0, 0, 0));
    canvas.text("|d_lq − d_hq|: uncorrected", 17.0, ((MARGIN + pw + GAP) as i32, caption), (0, 0, 0));
    canvas.text("0", 16.0, (MARGIN as i32, below), (0, 0, 0));
    canvas.text(&format!("colour scale 0 to {scale:.4} 1/m (and above); grey: no high-quality surface"), 16.0, ((MARGIN + bar_width / 5) as i32, below), (0, 0, 0));
    encode_png(width as u32, height as u32, &rgb).map_err(|e| Error::Internal(format!("preview {}: cannot encode PNG: {e}", view.name)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_ignores_the_worst_percent_and_outside_pixels_are_grey() {
        let n = 200;
        let hq = vec![0.5f32; n];
        let mut lq: Vec<f32> = (0..n).map(|i| 0.5 + 0.001 * i as f32 / n as f32).collect();
        lq[0] = 100.0;
        let mut view = PreviewView { name: "v".into(), width: 20, height: 10, pred: hq.clone(), lq, hq };
        assert!(scale_of(&view) < 0.0011, "{}", scale_of(&view));
        view.hq[5] = 0.0;
        let panel = error_panel(&view.pred, &view.hq, 20, 1.0, 2);
        assert_eq!(panel.len(), 4 * n);
        assert_eq!(panel[10], GREY, "pixel 5 at zoom 2 starts at column 10");
        assert_ne!(panel[0], GREY);
        let png = error_preview_png(&view, "m").unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}

//! PNG previews of views: inverse depth through a colour map (turbo), error maps
//! (signed, blue–white–red), written atomically.

use crate::error::{Error, Result};
use std::path::Path;

/// Google's Turbo colour map, as a polynomial fit (Mikhailov 2019), t in [0, 1].
pub fn turbo(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.13572138 + t * (4.61539260 + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261 + t * (2.19418839 + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330 + t * (12.64194608 + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    [r, g, b].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Inverse depth as colours, 0 (no surface) black; `max` sets the top of the scale
/// (None: the image's largest value).
pub fn idepth_rgb(idepth: &[f32], max: Option<f32>) -> Vec<u8> {
    let top = max.unwrap_or_else(|| idepth.iter().cloned().fold(0.0, f32::max)).max(1e-6);
    idepth.iter().flat_map(|&d| if d > 0.0 { turbo(f64::from(d / top)) } else { [0, 0, 0] }).collect()
}

/// Signed errors as colours: blue (−scale) through white (0) to red (+scale); pixels
/// outside `valid` grey.
pub fn error_rgb(error: &[f32], valid: &[bool], scale: f32) -> Vec<u8> {
    error
        .iter()
        .zip(valid)
        .flat_map(|(&e, &v)| {
            if !v {
                return [96, 96, 96];
            }
            let t = (e / scale.max(1e-12)).clamp(-1.0, 1.0);
            let fade = |x: f32| ((1.0 - x.abs()) * 255.0).round() as u8;
            if t >= 0.0 { [255, fade(t), fade(t)] } else { [fade(t), fade(t), 255] }
        })
        .collect()
}

/// Writes an 8-bit RGB PNG, atomically.
pub fn write_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    if rgb.len() != width * height * 3 {
        return Err(Error::file(path, format!("{} bytes for a {width}x{height} RGB image", rgb.len())));
    }
    crate::files::write_atomically_with(path, |w| {
        let mut encoder = png::Encoder::new(w, width as u32, height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(io_error)?;
        writer.write_image_data(rgb).map_err(io_error)?;
        writer.finish().map_err(io_error)
    })
}

/// The encoder's error as I/O: the file's own error as it is (so that a full disk is
/// said as such), anything else wrapped.
fn io_error(e: png::EncodingError) -> std::io::Error {
    match e {
        png::EncodingError::IoError(e) => e,
        other => std::io::Error::other(other),
    }
}

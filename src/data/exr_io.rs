//! Views as OpenEXR files: one layer of named channels, f32 features and u32 ids,
//! written atomically (temporary file, synced, renamed) and read back with checks that
//! name the file and the channel.

use crate::error::{Error, Result};
use exr::prelude::*;
use std::path::Path;

/// One channel's samples, row-major H × W.
#[derive(Clone, Debug, PartialEq)]
pub enum Samples {
    F32(Vec<f32>),
    U32(Vec<u32>),
}

impl Samples {
    fn len(&self) -> usize {
        match self {
            Samples::F32(v) => v.len(),
            Samples::U32(v) => v.len(),
        }
    }
}

fn file_error(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::file(path, message)
}

/// Writes `channels` (name, samples of `width × height`) to `path`.
pub fn write(path: &Path, width: usize, height: usize, channels: Vec<(&str, Samples)>) -> Result<()> {
    let mut list: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    for (name, samples) in channels {
        if samples.len() != width * height {
            return Err(file_error(path, format!("channel {name}: {} samples for a {width}x{height} image", samples.len())));
        }
        let flat = match samples {
            Samples::F32(v) => FlatSamples::F32(v),
            Samples::U32(v) => FlatSamples::U32(v),
        };
        list.push(AnyChannel::new(name, flat));
    }
    let layer = Layer::new((width, height), LayerAttributes::default(), Encoding::FAST_LOSSLESS, AnyChannels::sort(list));
    // Written like every other file: temporary, synced, renamed. One thread: the parallel
    // encoder writes blocks in the order they finish, so the same image would not always
    // give the same bytes.
    crate::files::write_atomically_with(path, |w| Image::from_layer(layer).write().non_parallel().to_buffered(w).map_err(io_error))
}

/// The encoder's error as I/O: the file's own error as it is (so that a full disk is
/// said as such), anything else wrapped.
fn io_error(e: exr::error::Error) -> std::io::Error {
    match e {
        exr::error::Error::Io(e) => e,
        other => std::io::Error::other(other),
    }
}

/// A file read by [`read`]: its size and the channels asked for, in the order asked.
#[derive(Debug)]
pub struct ExrImage {
    pub width: usize,
    pub height: usize,
    pub channels: Vec<Samples>,
}

/// Reads `path` and returns the channels named in `wanted` (with the kind each must
/// have). A missing channel, one of another kind, or an unreadable or truncated file
/// is an error naming the file and the channel.
pub fn read(path: &Path, wanted: &[(&str, bool)]) -> Result<ExrImage> {
    // The header first: its sizes are checked before the decoder allocates for them.
    // One read of the file, then both passes from memory (view files are small).
    let bytes = crate::files::read_regular(path, "EXR view")?;
    let file_len = bytes.len() as u64;
    let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(&bytes[..]), false)
        .map_err(|e| file_error(path, format!("not a readable EXR file (truncated or corrupt?): {e}")))?;
    let side = crate::geometry::camera::MAX_IMAGE_SIDE as usize;
    if let Some(h) = meta.headers.iter().find(|h| h.layer_size.width() > side || h.layer_size.height() > side) {
        return Err(file_error(path, format!("an image of {}x{} pixels: expected at most {side} on a side", h.layer_size.width(), h.layer_size.height())));
    }
    // A few corrupt header bytes must not make the reader allocate gigabytes either: the
    // samples must fit what a file of this size could hold.
    for header in meta.headers.iter() {
        let (w, h) = (header.layer_size.width(), header.layer_size.height());
        let bytes = (w as u64) * (h as u64) * (header.channels.bytes_per_pixel as u64);
        if bytes > file_len.max(1).saturating_mul(MAX_EXPANSION) {
            return Err(file_error(path, format!("an image of {w}x{h} pixels ({bytes} bytes of samples) cannot come from a file of {file_len} bytes: truncated or corrupt")));
        }
    }
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(&bytes[..]))
        .map_err(|e| file_error(path, format!("not a readable EXR file (truncated or corrupt?): {e}")))?;
    let layer = &image.layer_data;
    let (width, height) = (layer.size.width(), layer.size.height());
    let mut channels = Vec::new();
    for &(name, is_u32) in wanted {
        let channel = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name.to_string() == name)
            .ok_or_else(|| file_error(path, format!("missing EXR channel `{name}`")))?;
        channels.push(match (&channel.sample_data, is_u32) {
            (FlatSamples::F32(v), false) => {
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(file_error(path, format!("channel `{name}`: sample {} (row {}, column {}) is {}; expected finite values", i, i / width.max(1), i % width.max(1), v[i])));
                }
                Samples::F32(v.clone())
            }
            (FlatSamples::U32(v), true) => Samples::U32(v.clone()),
            (_, true) => return Err(file_error(path, format!("channel `{name}`: expected u32 samples"))),
            (_, false) => return Err(file_error(path, format!("channel `{name}`: expected f32 samples"))),
        });
    }
    Ok(ExrImage { width, height, channels })
}

/// Largest ratio of decoded sample bytes to file bytes accepted: above any lossless
/// EXR compression (deflate, the best, stays under 1032:1).
const MAX_EXPANSION: u64 = 1100;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_round_trip_and_missing_ones_are_named() {
        let dir = std::env::temp_dir().join(format!("mvrefine-exr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("view.exr");
        let d: Vec<f32> = (0..12).map(|i| i as f32 * 0.5).collect();
        let ids: Vec<u32> = (0..12).map(|i| i * 1000 + 7).collect();
        write(&path, 4, 3, vec![("idepth", Samples::F32(d.clone())), ("id", Samples::U32(ids.clone()))]).unwrap();
        let back = read(&path, &[("idepth", false), ("id", true)]).unwrap();
        assert_eq!((back.width, back.height), (4, 3));
        assert_eq!(back.channels, vec![Samples::F32(d), Samples::U32(ids)]);
        let err = read(&path, &[("normal.X", false)]).err().expect("missing channel").to_string();
        assert!(err.contains("view.exr") && err.contains("missing EXR channel `normal.X`"), "{err}");
        assert!(read(&path, &[("id", false)]).is_err(), "wrong kind");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        assert!(read(&path, &[("idepth", false)]).unwrap_err().to_string().contains("truncated"));
        assert!(write(&path, 4, 4, vec![("idepth", Samples::F32(vec![0.0; 12]))]).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}

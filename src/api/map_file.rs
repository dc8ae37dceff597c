//! A [`Map`]'s file: safetensors, written atomically, holding every block fused (packed
//! as the device stores them: `coords` i32 [N, 3], `voxels` u32 [N, 1024]) and the
//! views of the locations the consistency window still needs (`L{n}V{v}.idepth`,
//! `.fallback` f32 [h, w], `.color` f32 [h, w, 3]), with a JSON header in the
//! metadata (`mvrefine`: format, options, counts, the locations' cameras, a checksum
//! of every tensor's bytes). Loading checks all of it before making the map: a
//! truncated, corrupted or foreign file is an error naming the file and what was
//! wrong. A loaded map holds its blocks on the host; they return to the device as
//! views reach them, so a loaded map fuses what it would have fused had it never been
//! saved.

use super::map::{Map, MapOptions, MapState};
use super::{check_cameras, Camera, Engine};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use crate::refine::consistency::Kept;
use crate::refine::fusion::{Entry, FusionView, Tsdf, Window};
use crate::refine::tsdf::{PackedBlocks, BLOCK_WORDS};
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::hash::Hasher;
use std::path::Path;

const FORMAT: &str = "mvrefine-map-1";
/// Block coordinates a volume holds (21 bits a coordinate in the device's keys).
const MAX_BLOCK_COORDINATE: i32 = 1 << 20;

#[derive(Serialize, Deserialize)]
struct Header {
    format: String,
    options: MapOptions,
    added: usize,
    fused: usize,
    surface_pixels: usize,
    kept_pixels: usize,
    blocks: usize,
    locations: Vec<SavedLocation>,
    /// FNV-1a (64 bits, hex) of every tensor's bytes, in the order of `tensor_names`.
    checksum: String,
}

#[derive(Serialize, Deserialize)]
struct SavedLocation {
    number: usize,
    views: Vec<SavedView>,
}

#[derive(Serialize, Deserialize)]
struct SavedView {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    world_from_camera: [f64; 16],
    fallback: bool,
    color: bool,
}

fn view_name(location: usize, view: usize, what: &str) -> String {
    format!("L{location}V{view}.{what}")
}

/// Every tensor a header names, in checksum order, with its dtype and shape.
fn tensor_names(header: &Header) -> Vec<(String, Dtype, Vec<usize>)> {
    let n = header.blocks;
    let mut names = vec![("coords".to_string(), Dtype::I32, vec![n, 3]), ("voxels".to_string(), Dtype::U32, vec![n, BLOCK_WORDS])];
    for l in &header.locations {
        for (v, view) in l.views.iter().enumerate() {
            let hw = vec![view.height as usize, view.width as usize];
            names.push((view_name(l.number, v, "idepth"), Dtype::F32, hw.clone()));
            if view.fallback {
                names.push((view_name(l.number, v, "fallback"), Dtype::F32, hw.clone()));
            }
            if view.color {
                names.push((view_name(l.number, v, "color"), Dtype::F32, vec![hw[0], hw[1], 3]));
            }
        }
    }
    names
}

fn checksum<'a>(parts: impl Iterator<Item = &'a [u8]>) -> String {
    let mut h = fnv::FnvHasher::default();
    for p in parts {
        h.write(p);
    }
    format!("{:016x}", h.finish())
}

impl Map {
    /// Writes the map to `path` atomically (a temporary, then renamed: a process killed
    /// while writing leaves the previous file as it was).
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::files::check_output_file(path)?;
        let state = self.state();
        let blocks = {
            let _ctx = self.engine.context();
            state.tsdf.packed()?
        };
        let coords: Vec<i32> = blocks.coords.iter().flatten().copied().collect();
        let mut data: Vec<(String, &[u8])> = vec![("coords".into(), bytemuck::cast_slice(&coords)), ("voxels".into(), bytemuck::cast_slice(&blocks.words))];
        let mut locations = Vec::new();
        for e in state.window.entries() {
            let mut views = Vec::new();
            for (v, view) in e.views.iter().enumerate() {
                let k = view.intrinsics;
                let world_from_camera = std::array::from_fn(|i| view.world_from_camera[i / 4][i % 4]);
                views.push(SavedView { width: k.width, height: k.height, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy, world_from_camera, fallback: view.fallback.is_some(), color: view.color.is_some() });
                data.push((view_name(e.number, v, "idepth"), bytemuck::cast_slice(&view.idepth)));
                if let Some(f) = &view.fallback {
                    data.push((view_name(e.number, v, "fallback"), bytemuck::cast_slice(f)));
                }
                if let Some(c) = &view.color {
                    data.push((view_name(e.number, v, "color"), bytemuck::cast_slice(c)));
                }
            }
            locations.push(SavedLocation { number: e.number, views });
        }
        let Kept { surface, kept } = state.tsdf.kept;
        let mut header = Header { format: FORMAT.into(), options: state.options, added: state.window.added(), fused: state.window.fused(), surface_pixels: surface, kept_pixels: kept, blocks: blocks.len(), locations, checksum: String::new() };
        header.checksum = checksum(data.iter().map(|(_, d)| *d));
        let shapes = tensor_names(&header);
        let views = shapes
            .iter()
            .zip(&data)
            .map(|((name, dtype, shape), (_, bytes))| TensorView::new(*dtype, shape.clone(), bytes).map(|t| (name.clone(), t)).map_err(|e| Error::file(path, format!("tensor {name}: {e}"))))
            .collect::<Result<Vec<_>>>()?;
        let metadata = HashMap::from([("mvrefine".to_string(), serde_json::to_string(&header).unwrap_or_default())]);
        let bytes = safetensors::serialize(views, Some(metadata)).map_err(|e| Error::file(path, format!("cannot serialise the map: {e}")))?;
        crate::files::write_atomically(path, &bytes)
    }

    /// A map [`save`](Self::save) wrote, on `engine`'s device; everything is checked
    /// first (the error names the file and what was wrong).
    pub fn load(engine: &Engine, path: &Path) -> Result<Map> {
        let bytes = crate::files::read_regular(path, "map file")?;
        let bad = |m: String| Error::file(path, m);
        let file = SafeTensors::deserialize(&bytes).map_err(|e| bad(format!("not a complete map file (safetensors): {e}")))?;
        let (_, metadata) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(format!("not a complete map file (safetensors): {e}")))?;
        let text = metadata.metadata().as_ref().and_then(|m| m.get("mvrefine")).ok_or_else(|| bad("no `mvrefine` header in the metadata: not a map file".into()))?;
        let header: Header = serde_json::from_str(text).map_err(|e| bad(format!("header: {}", crate::error::shorten(e))))?;
        if header.format != FORMAT {
            return Err(bad(format!("header field `format`: expected {FORMAT:?}, got {:?}", header.format)));
        }
        header.options.validate().map_err(|e| bad(format!("header field `options`: {e}")))?;
        let names = tensor_names(&header);
        if file.len() != names.len() {
            return Err(bad(format!("{} tensors, expected the {} the header names", file.len(), names.len())));
        }
        let mut data = Vec::new();
        for (name, dtype, shape) in &names {
            let t = file.tensor(name).map_err(|_| bad(format!("tensor `{name}` is missing")))?;
            if t.dtype() != *dtype || t.shape() != shape.as_slice() {
                return Err(bad(format!("tensor `{name}`: {:?} {:?}, expected {dtype:?} {shape:?}", t.dtype(), t.shape())));
            }
            data.push(t.data());
        }
        if checksum(data.iter().copied()) != header.checksum {
            return Err(bad("the tensors' checksum is not the header's: the file is corrupt".into()));
        }
        let blocks = blocks_of(&header, data[0], data[1]).map_err(bad)?;
        let window = window_of(&header, &data[2..]).map_err(bad)?;
        let mut tsdf = Tsdf::new(&engine.context(), header.options.voxel, header.options.truncation())?;
        tsdf.host = blocks;
        tsdf.kept = Kept { surface: header.surface_pixels, kept: header.kept_pixels };
        Ok(Map::of(engine, MapState { options: header.options, tsdf, window }))
    }
}

/// The saved blocks, checked: coordinates in range, none twice.
fn blocks_of(header: &Header, coords: &[u8], voxels: &[u8]) -> std::result::Result<PackedBlocks, String> {
    let coords: Vec<i32> = coords.chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().expect("4 bytes"))).collect();
    let coords: Vec<[i32; 3]> = coords.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    if let Some(c) = coords.iter().find(|c| c.iter().any(|v| v.abs() >= MAX_BLOCK_COORDINATE)) {
        return Err(format!("tensor `coords`: block {c:?} is beyond ±2^20 blocks"));
    }
    let mut sorted = coords.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!("tensor `coords`: block {:?} appears twice", w[0]));
    }
    let words = voxels.chunks_exact(4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes"))).collect();
    debug_assert_eq!(coords.len(), header.blocks);
    Ok(PackedBlocks { coords, words })
}

/// The saved window, checked: consecutive locations ending at the last added, valid
/// cameras, finite depth.
fn window_of(header: &Header, data: &[&[u8]]) -> std::result::Result<Window<()>, String> {
    let (added, fused, reach) = (header.added, header.fused, header.options.consistency_window as usize);
    if fused > added {
        return Err(format!("header: {fused} locations fused of {added} added"));
    }
    let first = fused.saturating_sub(reach).min(added);
    let numbers: Vec<usize> = header.locations.iter().map(|l| l.number).collect();
    if numbers != (first..added).collect::<Vec<_>>() {
        return Err(format!("header field `locations`: numbers {numbers:?}, expected {first}..{added} (the window of {fused} fused of {added})"));
    }
    let floats = |b: &[u8]| -> Vec<f32> { b.chunks_exact(4).map(|x| f32::from_le_bytes(x.try_into().expect("4 bytes"))).collect() };
    let mut next = data.iter();
    let mut entries = Vec::new();
    for l in &header.locations {
        if l.views.is_empty() {
            return Err(format!("location {}: no view", l.number));
        }
        let cameras: Vec<Camera> = l.views.iter().map(|v| Camera::new(Intrinsics { fx: v.fx, fy: v.fy, cx: v.cx, cy: v.cy, width: v.width, height: v.height }, v.world_from_camera)).collect();
        check_cameras(&cameras).map_err(|e| format!("location {}: {e}", l.number))?;
        let mut views = Vec::new();
        for (v, (saved, camera)) in l.views.iter().zip(&cameras).enumerate() {
            let mut take = |present: bool| present.then(|| floats(next.next().expect("tensor_names lists one a plane")));
            let (idepth, fallback) = (take(true).unwrap_or_default(), take(saved.fallback));
            let color = take(saved.color).map(|c| c.chunks_exact(3).map(|x| [x[0], x[1], x[2]]).collect::<Vec<[f32; 3]>>());
            let depth_ok = |d: &f32| d.is_finite() && *d >= 0.0;
            if !idepth.iter().chain(fallback.iter().flatten()).all(depth_ok) || !color.iter().flatten().flatten().all(|c| (0.0..=1.0).contains(c)) {
                return Err(format!("location {} view {v}: a depth that is not finite and ≥ 0, or a colour outside [0, 1]", l.number));
            }
            views.push(FusionView { intrinsics: camera.intrinsics, world_from_camera: camera.pose(), idepth, fallback, color });
        }
        entries.push(Entry { number: l.number, views, extra: () });
    }
    Ok(Window::restored(header.options.rule(), entries, added, fused))
}

//! Binary formats: safetensors (checkpoints and `forward` inputs), EXR views, and the
//! `.npy` arrays of golden cases.

use super::{fuzz, outcome, put, scratch, Invariants, Outcome};
use std::path::Path;
use mvrefine::dev::harness::golden::{read_npy, Array, ArrayData};
use mvrefine::data::exr_io::{self, ExrImage, Samples};
use mvrefine::model::arch::{INPUT_CHANNELS, SIZE_MULTIPLE};
use mvrefine::model::io::{check_rigid, ForwardInput};
use mvrefine::nn::checkpoint;
use proptest::prelude::*;
use safetensors::tensor::{Dtype, TensorView};
use std::collections::HashMap;

// ------------------------------------------------------------------------ safetensors

const DIMS: &[u64] = &[0, 1, 1, 2, 3, 4, 8, 16, 1 << 20, 1 << 32, 1 << 62, u64::MAX];
const DTYPES: &[&str] = &["F32", "F32", "U32", "F64", "F16", "BF16", "I64", "U8", "BOOL", "F8_E4M3", "F4", "X"];

/// One header entry: name, dtype, shape and (begin, end) offsets, or consistent offsets.
type Entry = (String, &'static str, Vec<u64>, Option<(u64, u64)>);

fn entry(names: &'static [&'static str]) -> impl Strategy<Value = Entry> {
    let offsets = prop_oneof![3 => Just(None), 1 => (prop::sample::select(DIMS), prop::sample::select(DIMS)).prop_map(Some)];
    (prop::sample::select(names), prop::sample::select(DTYPES), prop::collection::vec(prop::sample::select(DIMS), 0..6), offsets)
        .prop_map(|(n, d, s, o)| (n.to_string(), d, s, o))
}

fn dtype_size(dtype: &str) -> u64 {
    match dtype {
        "F64" | "I64" => 8,
        "F32" | "U32" => 4,
        "F16" | "BF16" => 2,
        _ => 1,
    }
}

/// Safetensors files built by hand (so names may repeat): random names, dtypes,
/// shapes (up to 2^64), offsets, metadata, header lengths and body lengths.
fn safetensors_structured(names: &'static [&'static str]) -> impl Strategy<Value = Vec<u8>> {
    let metadata = prop::option::of(prop::collection::vec(
        (prop::sample::select(&["format", "step", "config", "x"][..]), prop::sample::select(&["mvrefine-checkpoint-1", "7", "-1", "{}", "{", "18446744073709551616", ""][..])),
        0..4,
    ));
    let header_len = prop_oneof![4 => Just(None), 1 => prop::sample::select(DIMS).prop_map(Some)];
    let body = prop_oneof![3 => Just(0i64), 1 => -64i64..64];
    (prop::collection::vec(entry(names), 0..6), metadata, header_len, body).prop_map(|(entries, metadata, header_len, body)| {
        let mut fields = Vec::new();
        if let Some(m) = metadata {
            let kv: Vec<String> = m.iter().map(|(k, v)| format!("{k:?}:{v:?}")).collect();
            fields.push(format!("\"__metadata__\":{{{}}}", kv.join(",")));
        }
        let mut at = 0u64;
        for (name, dtype, shape, offsets) in &entries {
            let size = shape.iter().try_fold(dtype_size(dtype), |a, &d| a.checked_mul(d)).unwrap_or(u64::MAX).min(1 << 16);
            let (a, b) = offsets.unwrap_or((at, at + size));
            at = at.max(b.min(1 << 16));
            fields.push(format!("{name:?}:{{\"dtype\":\"{dtype}\",\"shape\":{shape:?},\"data_offsets\":[{a},{b}]}}"));
        }
        let header = format!("{{{}}}", fields.join(","));
        let mut bytes = header_len.unwrap_or(header.len() as u64).to_le_bytes().to_vec();
        bytes.extend(header.as_bytes());
        bytes.resize((bytes.len() as i64 + at as i64 + body).max(0) as usize, 0x3f);
        bytes
    })
}

impl Invariants for ForwardInput {
    /// Shapes consistent with B, V, H, W; sides multiples of SIZE_MULTIPLE; features
    /// finite; K of the pinhole form with positive focal lengths; poses rigid.
    fn check(&self) -> Result<(), String> {
        let (n, hw) = (self.locations * self.views, self.height * self.width);
        if n == 0 || hw == 0 || !self.height.is_multiple_of(SIZE_MULTIPLE) || !self.width.is_multiple_of(SIZE_MULTIPLE) {
            return Err(format!("size {}×{}×{}×{}", self.locations, self.views, self.height, self.width));
        }
        if self.features.len() != n * INPUT_CHANNELS * hw || self.ids.len() != n * hw || self.intrinsics.len() != n || self.poses.len() != n {
            return Err("tensor lengths disagree with B, V, H, W".into());
        }
        if self.features.iter().any(|x| !x.is_finite()) || self.intrinsics.iter().any(|k| !(k.iter().all(|v| v.is_finite()) && k[0] > 0.0 && k[1] > 0.0)) {
            return Err("features or intrinsics not finite".into());
        }
        self.poses.iter().try_for_each(check_rigid)
    }
}

fn forward_seed() -> Vec<u8> {
    let (b, v, h, w) = (1, 2, SIZE_MULTIPLE, SIZE_MULTIPLE);
    let n = b * v;
    let identity = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let input = ForwardInput {
        locations: b,
        views: v,
        height: h,
        width: w,
        features: (0..n * INPUT_CHANNELS * h * w).map(|i| (i % 7) as f32 * 0.25).collect(),
        ids: (0..n * h * w).map(|i| (i % 5) as u32).collect(),
        intrinsics: vec![[20.0, 20.0, 7.5, 7.5]; n],
        poses: vec![identity; n],
    };
    let dir = scratch("forward-seed");
    let path = dir.path().join("in.safetensors");
    input.write(&path).unwrap();
    std::fs::read(&path).unwrap()
}

/// `mvrefine forward --input in.safetensors`.
pub fn parse_forward_input(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(ForwardInput::read(&put(dir, "in.safetensors", bytes)))
}

#[test]
fn forward_input() {
    let names: &'static [&'static str] = &["features", "ids", "K", "poses", "features", "x", ""];
    fuzz("forward_input", vec![forward_seed()], Some(safetensors_structured(names).boxed()), parse_forward_input);
}

/// The parameters the checkpoint target loads against.
fn shapes() -> Vec<(String, Vec<usize>)> {
    vec![("a.weight".into(), vec![2, 3]), ("a.bias".into(), vec![3])]
}

fn checkpoint_seed(moments: bool) -> Vec<u8> {
    let data: Vec<Vec<u8>> = shapes().iter().map(|(_, d)| (0..d.iter().product::<usize>()).flat_map(|i| (i as f32).to_le_bytes()).collect()).collect();
    let mut views = Vec::new();
    for ((name, dims), bytes) in shapes().iter().zip(&data) {
        let prefixes: &[&str] = if moments { &["", "optimizer.m.", "optimizer.v."] } else { &[""] };
        for p in prefixes {
            views.push((format!("{p}{name}"), TensorView::new(Dtype::F32, dims.clone(), bytes).unwrap()));
        }
    }
    let metadata = HashMap::from([
        ("format".to_string(), checkpoint::FORMAT.to_string()),
        ("step".to_string(), "12".to_string()),
        ("config".to_string(), "{\"preset\":\"tiny\"}".to_string()),
    ]);
    safetensors::serialize(views, Some(metadata)).unwrap()
}

/// The host side of `mvrefine train --resume` / `forward --weights`: the tensors of a
/// checkpoint checked against [`shapes`].
pub fn parse_checkpoint(dir: &Path, bytes: &[u8]) -> Outcome {
    let shapes = shapes();
    let read = checkpoint::read_tensors(&put(dir, "c.safetensors", bytes), bytes, &shapes).map(|(_, data)| {
        let per = if data.len() == shapes.len() { 1 } else { 3 };
        let sizes_agree = data.len() == per * shapes.len() && data.iter().enumerate().all(|(i, d)| d.len() == 4 * shapes[i / per].1.iter().product::<usize>());
        Checked(if sizes_agree { Ok(()) } else { Err(format!("{} tensors of sizes {:?}", data.len(), data.iter().map(|d| d.len()).collect::<Vec<_>>())) })
    });
    outcome(read)
}

/// A checkpoint's config, read from its header alone (`mvrefine forward --weights`).
pub fn parse_checkpoint_config(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(checkpoint::read_config(&put(dir, "c.safetensors", bytes)).map(|_| ()))
}

const CHECKPOINT_NAMES: &[&str] = &["a.weight", "a.bias", "optimizer.m.a.weight", "optimizer.v.a.bias", "a.weight", "b", "optimizer.x"];

#[test]
fn checkpoint() {
    fuzz("checkpoint", vec![checkpoint_seed(false), checkpoint_seed(true)], Some(safetensors_structured(CHECKPOINT_NAMES).boxed()), parse_checkpoint);
}

#[test]
fn checkpoint_config() {
    fuzz("checkpoint_config", vec![checkpoint_seed(true)], Some(safetensors_structured(CHECKPOINT_NAMES).boxed()), parse_checkpoint_config);
}

/// A check made inside the parse closure.
struct Checked(Result<(), String>);

impl Invariants for Checked {
    fn check(&self) -> Result<(), String> {
        self.0.clone()
    }
}

impl Invariants for () {
    fn check(&self) -> Result<(), String> {
        Ok(())
    }
}

// -------------------------------------------------------------------------------- EXR

fn exr_seed(encoding: exr::prelude::Encoding) -> Vec<u8> {
    use exr::prelude::*;
    let (w, h) = (5, 3);
    let depth: Vec<f32> = (0..w * h).map(|i| i as f32 * 0.5).collect();
    let ids: Vec<u32> = (0..w * h).map(|i| i as u32 * 1000 + 7).collect();
    let mut list: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    list.push(AnyChannel::new("idepth", FlatSamples::F32(depth)));
    list.push(AnyChannel::new("id", FlatSamples::U32(ids)));
    let channels = AnyChannels::sort(list);
    let image = Image::from_layer(Layer::new((w, h), LayerAttributes::default(), encoding, channels));
    let mut bytes = std::io::Cursor::new(Vec::new());
    image.write().to_buffered(&mut bytes).unwrap();
    bytes.into_inner()
}

const WINDOWS: &[&[u8]] = &[b"dataWindow", b"displayWindow"];
const BOX_VALUES: &[i32] = &[0, 1, 2, 4, -1, -2, 63, 64, 1 << 12, 1 << 15, 1 << 16, 1 << 20, 1 << 30, i32::MAX, i32::MIN, i32::MAX - 1];

/// Seeds whose data or display window is replaced by random corners (huge, negative,
/// inverted), optionally with the chunk offsets cut.
fn exr_structured(seeds: Vec<Vec<u8>>) -> impl Strategy<Value = Vec<u8>> {
    let window = prop::array::uniform4(prop::sample::select(BOX_VALUES));
    (prop::sample::select(seeds), prop::sample::select(WINDOWS), window, prop::option::of(any::<prop::sample::Index>())).prop_map(
        |(mut bytes, name, window, cut)| {
            let key = [name, b"\0box2i\0"].concat();
            if let Some(at) = bytes.windows(key.len()).position(|w| w == key) {
                let start = at + key.len() + 4;
                for (k, v) in window.iter().enumerate() {
                    bytes[start + 4 * k..start + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
            if let Some(i) = cut {
                bytes.truncate(i.index(bytes.len() + 1));
            }
            bytes
        },
    )
}

impl Invariants for ExrImage {
    /// The channels asked for, each of width × height samples of the kind asked.
    fn check(&self) -> Result<(), String> {
        let kinds_ok = self.channels.len() == 2 && matches!(self.channels[0], Samples::F32(_)) && matches!(self.channels[1], Samples::U32(_));
        let lens_ok = self.channels.iter().all(|c| match c {
            Samples::F32(v) => v.len() == self.width * self.height,
            Samples::U32(v) => v.len() == self.width * self.height,
        });
        if !(kinds_ok && lens_ok) {
            return Err(format!("channels disagree with the {}×{} size or the kinds asked", self.width, self.height));
        }
        Ok(())
    }
}

/// A high-quality view of a dataset (`mvrefine train` reads them).
pub fn parse_exr(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(exr_io::read(&put(dir, "view.exr", bytes), &mvrefine::data::dataset::HQ_CHANNELS))
}

#[test]
fn exr() {
    use exr::prelude::Encoding;
    let seeds = vec![exr_seed(Encoding::FAST_LOSSLESS), exr_seed(Encoding::UNCOMPRESSED), exr_seed(Encoding::SMALL_LOSSLESS)];
    fuzz("exr", seeds.clone(), Some(exr_structured(seeds).boxed()), parse_exr);
}

// -------------------------------------------------------------------------------- npy

fn npy(descr: &str, fortran: bool, shape: &str, body: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}", if fortran { "True" } else { "False" });
    while (header.len() + 11) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend((header.len() as u16).to_le_bytes());
    bytes.extend(header.as_bytes());
    bytes.extend(body);
    bytes
}

/// `.npy` files with random dtypes, orders, shapes (up to 2^64, overflowing products)
/// and body lengths.
fn npy_structured() -> impl Strategy<Value = Vec<u8>> {
    let descr = prop::sample::select(&["<f4", "<u4", "<f8", ">f4", "|u1", "<i4", "<c8", "O", "x"][..]);
    let shape = prop::collection::vec(prop::sample::select(DIMS), 0..5).prop_map(|d| match d.len() {
        1 => format!("({},)", d[0]),
        _ => format!("({})", d.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")),
    });
    (descr, any::<bool>(), shape, prop::collection::vec(any::<u8>(), 0..256)).prop_map(|(d, f, s, body)| npy(d, f, &s, &body))
}

impl Invariants for Array {
    fn check(&self) -> Result<(), String> {
        let len = match &self.data {
            ArrayData::F32(v) => v.len(),
            ArrayData::U32(v) => v.len(),
        };
        if self.dims.iter().product::<usize>() != len {
            return Err(format!("shape {:?} for {len} elements", self.dims));
        }
        Ok(())
    }
}

/// An array of a golden case (`mvrefine golden DIR`).
pub fn parse_npy(dir: &Path, bytes: &[u8]) -> Outcome {
    outcome(read_npy(&put(dir, "x.npy", bytes)))
}

#[test]
fn npy_array() {
    let floats: Vec<u8> = (0..12).flat_map(|i| (i as f32).to_le_bytes()).collect();
    let ids: Vec<u8> = (0..6u32).flat_map(u32::to_le_bytes).collect();
    let seeds = vec![npy("<f4", false, "(3, 4)", &floats), npy("<u4", false, "(6,)", &ids), npy("<f4", false, "()", &floats[..4])];
    fuzz("npy", seeds, Some(npy_structured().boxed()), parse_npy);
}


//! The forward command's files: an input safetensors file holding one batch
//! (`features` f32 [B,V,8,H,W], `ids` u32 [B,V,1,H,W], `K` f32 [B,V,3,3], `poses` f32
//! [B,V,4,4] world_from_camera) and an output file (`delta`, `idepth` f32
//! [B,V,1,H,W]). Every tensor is checked before anything is computed; errors name the
//! file, the tensor and what was expected.

use super::arch::{INPUT_CHANNELS, SIZE_MULTIPLE};
use super::geometry::Pose;
use super::network::Batch;
use crate::error::{Error, Result};
use crate::vk::Context;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use std::collections::HashMap;
use std::path::Path;

/// The input tensors, as read from the file (host side).
#[derive(Clone, Debug)]
pub struct ForwardInput {
    pub locations: usize,
    pub views: usize,
    pub height: usize,
    pub width: usize,
    pub features: Vec<f32>,
    pub ids: Vec<u32>,
    pub intrinsics: Vec<[f64; 4]>,
    pub poses: Vec<Pose>,
}

const NAMES: [&str; 4] = ["features", "ids", "K", "poses"];

fn file_error(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::file(path, message)
}

/// Largest deviation from a rotation's orthonormality accepted in a pose (f32 input).
const RIGID_TOLERANCE: f64 = 1e-3;

impl ForwardInput {
    pub fn read(path: &Path) -> Result<ForwardInput> {
        let bytes = crate::files::read_bytes(path, "safetensors input")?;
        let file = SafeTensors::deserialize(&bytes).map_err(|e| file_error(path, format!("not a complete safetensors file: {e}")))?;
        let mut unknown: Vec<String> = file.names().into_iter().filter(|n| !NAMES.contains(n)).map(str::to_string).collect();
        if !unknown.is_empty() {
            unknown.sort();
            return Err(file_error(path, format!("unknown tensors {} (expected exactly: {})", unknown.join(", "), NAMES.join(", "))));
        }
        let get = |name: &str, dtype: Dtype, rank_tail: &[Option<usize>]| -> Result<TensorView<'_>> {
            let t = file.tensor(name).map_err(|_| file_error(path, format!("tensor `{name}` is missing (expected: {})", NAMES.join(", "))))?;
            if t.dtype() != dtype {
                return Err(file_error(path, format!("tensor `{name}`: dtype {:?}, expected {dtype:?}", t.dtype())));
            }
            let shape = t.shape();
            let expected: Vec<String> = ["B".to_string(), "V".to_string()].into_iter().chain(rank_tail.iter().map(|d| d.map_or("?".to_string(), |d| d.to_string()))).collect();
            let fits = shape.len() == 2 + rank_tail.len() && rank_tail.iter().zip(&shape[2..]).all(|(want, &got)| want.is_none_or(|w| w == got));
            if !fits {
                return Err(file_error(path, format!("tensor `{name}`: shape {shape:?}, expected [{}]", expected.join(", "))));
            }
            Ok(t)
        };
        let features = get("features", Dtype::F32, &[Some(INPUT_CHANNELS), None, None])?;
        let (b, v, h, w) = (features.shape()[0], features.shape()[1], features.shape()[3], features.shape()[4]);
        if b == 0 || v == 0 || h == 0 || w == 0 {
            return Err(file_error(path, format!("tensor `features`: shape {:?} has an empty dimension", features.shape())));
        }
        if h % SIZE_MULTIPLE != 0 || w % SIZE_MULTIPLE != 0 {
            return Err(file_error(path, format!("tensor `features`: H×W = {h}×{w}, expected sides that are multiples of {SIZE_MULTIPLE}")));
        }
        let agree = |name: &str, t: &TensorView<'_>, tail: &[usize]| -> Result<()> {
            let want: Vec<usize> = [b, v].iter().chain(tail).copied().collect();
            if t.shape() != want {
                return Err(file_error(path, format!("tensor `{name}`: shape {:?}, expected {want:?} (B, V, H, W of `features`)", t.shape())));
            }
            Ok(())
        };
        let ids = get("ids", Dtype::U32, &[Some(1), None, None])?;
        agree("ids", &ids, &[1, h, w])?;
        let k = get("K", Dtype::F32, &[Some(3), Some(3)])?;
        agree("K", &k, &[3, 3])?;
        let poses = get("poses", Dtype::F32, &[Some(4), Some(4)])?;
        agree("poses", &poses, &[4, 4])?;

        let features: Vec<f32> = bytemuck::pod_collect_to_vec(features.data());
        if let Some(i) = features.iter().position(|x| !x.is_finite()) {
            return Err(file_error(path, format!("tensor `features`: element {i} is {} (expected finite values)", features[i])));
        }
        let ids: Vec<u32> = bytemuck::pod_collect_to_vec(ids.data());
        let k: Vec<f32> = bytemuck::pod_collect_to_vec(k.data());
        let poses: Vec<f32> = bytemuck::pod_collect_to_vec(poses.data());
        let mut intrinsics = Vec::with_capacity(b * v);
        let mut rigid = Vec::with_capacity(b * v);
        for view in 0..b * v {
            let m: Vec<f64> = k[9 * view..9 * view + 9].iter().map(|&x| f64::from(x)).collect();
            let form = m.iter().all(|x| x.is_finite()) && m[0] > 0.0 && m[4] > 0.0 && m[1] == 0.0 && m[3] == 0.0 && m[6] == 0.0 && m[7] == 0.0 && m[8] == 1.0;
            if !form {
                return Err(file_error(path, format!("tensor `K`, view {view}: {m:?} is not [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")));
            }
            intrinsics.push([m[0], m[4], m[2], m[5]]);
            let p: Pose = std::array::from_fn(|r| std::array::from_fn(|c| f64::from(poses[16 * view + 4 * r + c])));
            check_rigid(&p).map_err(|why| file_error(path, format!("tensor `poses`, view {view}: not a rigid world_from_camera transform ({why})")))?;
            rigid.push(p);
        }
        Ok(ForwardInput { locations: b, views: v, height: h, width: w, features, ids, intrinsics, poses: rigid })
    }

    /// Writes the batch in the input format (what other tools and the tests feed
    /// `mvrefine forward`), atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let (b, v, h, w) = (self.locations, self.views, self.height, self.width);
        let k: Vec<f32> = self.intrinsics.iter().flat_map(|&[fx, fy, cx, cy]| [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0].map(|x| x as f32)).collect();
        let poses: Vec<f32> = self.poses.iter().flat_map(|p| p.iter().flatten().map(|&x| x as f32).collect::<Vec<_>>()).collect();
        let tensors: Vec<(&str, Dtype, Vec<usize>, &[u8])> = vec![
            ("features", Dtype::F32, vec![b, v, INPUT_CHANNELS, h, w], bytemuck::cast_slice(&self.features)),
            ("ids", Dtype::U32, vec![b, v, 1, h, w], bytemuck::cast_slice(&self.ids)),
            ("K", Dtype::F32, vec![b, v, 3, 3], bytemuck::cast_slice(&k)),
            ("poses", Dtype::F32, vec![b, v, 4, 4], bytemuck::cast_slice(&poses)),
        ];
        let views = tensors
            .iter()
            .map(|(name, dtype, dims, data)| TensorView::new(*dtype, dims.clone(), data).map(|t| (*name, t)).map_err(|e| file_error(path, format!("tensor {name}: {e}"))))
            .collect::<Result<Vec<_>>>()?;
        let serialized = safetensors::serialize(views, None).map_err(|e| file_error(path, format!("cannot serialise: {e}")))?;
        crate::files::write_atomically(path, &serialized)
    }

    /// The batch on the device.
    pub fn upload(&self, ctx: &Context) -> Result<Batch> {
        let n = self.locations * self.views;
        let features = ctx.tensor_from_f32(&[n, INPUT_CHANNELS, self.height, self.width], &self.features)?;
        let ids = ctx.tensor_from_u32(&[n, 1, self.height, self.width], &self.ids)?;
        Batch::new(ctx, self.locations, self.views, features, ids, self.intrinsics.clone(), self.poses.clone())
    }
}

/// Whether `p` is rigid: finite, last row (0, 0, 0, 1), rotation orthonormal with
/// determinant +1 (within [`RIGID_TOLERANCE`]).
pub fn check_rigid(p: &Pose) -> std::result::Result<(), String> {
    if p.iter().flatten().any(|x| !x.is_finite()) {
        return Err("a value is not finite".into());
    }
    if p[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("last row {:?}, expected [0, 0, 0, 1]", p[3]));
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| p[k][i] * p[k][j]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > RIGID_TOLERANCE {
                return Err(format!("rotation columns {i} and {j}: dot product {dot:.6}, expected {want}"));
            }
        }
    }
    let r = |i: usize, j: usize| p[i][j];
    let det = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1)) - r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0)) + r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0));
    if det < 0.0 {
        return Err(format!("rotation determinant {det:.6}, expected +1 (a reflection)"));
    }
    Ok(())
}

/// Writes `delta` and `idepth` ([B, V, 1, H, W]) to `path` atomically.
pub fn write_output(path: &Path, dims: [usize; 5], delta: &[f32], idepth: &[f32]) -> Result<()> {
    let bytes: Vec<(&str, &[u8])> = vec![("delta", bytemuck::cast_slice(delta)), ("idepth", bytemuck::cast_slice(idepth))];
    let views = bytes
        .iter()
        .map(|(name, data)| TensorView::new(Dtype::F32, dims.to_vec(), data).map(|t| (*name, t)).map_err(|e| file_error(path, format!("tensor {name}: {e}"))))
        .collect::<Result<Vec<_>>>()?;
    let metadata = HashMap::from([("format".to_string(), "mvrefine-forward-output-1".to_string())]);
    let serialized = safetensors::serialize(views, Some(metadata)).map_err(|e| file_error(path, format!("cannot serialise: {e}")))?;
    crate::files::write_atomically(path, &serialized)
}

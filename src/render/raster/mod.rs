//! Rasterisation of mesh features on the device: a visibility pass (per triangle,
//! clipped at the near plane, an atomic minimum of depth and triangle index per pixel)
//! and a resolve pass (per pixel, the winner's inverse depth, colour, normal, area and
//! id). The mesh is uploaded once, in chunks that each fit the device's storage-buffer
//! range, and can then be rendered from any number of cameras in one submission.

use super::ids::triangle_id;
use crate::error::{bad_argument, mismatch, Error, Result};
use crate::geometry::Intrinsics;
use crate::kernels::{ids, KernelId};
use crate::ops::fill::fill_range_bits;
use crate::tensor::{DType, Tensor};
use crate::vk::{Context, Recorder};

#[cfg(feature = "dev")]
pub(crate) mod checks;

/// Channels of a rendered view, in MODEL.md's order.
pub const FEATURES: usize = 8;
pub const CHANNEL_NAMES: [&str; FEATURES] = ["idepth", "R", "G", "B", "normal.X", "normal.Y", "normal.Z", "area"];

/// A pinhole camera in DESIGN.md's conventions (OpenCV axes, pixel (i, j) centred at
/// (u, v) = (j, i)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterCamera {
    pub intrinsics: Intrinsics,
    /// The 3×4 rigid transform from world to camera coordinates (the inverse of the
    /// pose `world_from_camera`).
    pub camera_from_world: [[f64; 4]; 3],
    pub near: f64,
    pub far: f64,
}

/// Checks clip distances (`--near`, `--far`): finite, 0 < near < far.
pub fn check_clip(near: f64, far: f64) -> Result<()> {
    if !(near > 0.0 && far > near && far.is_finite()) {
        return Err(Error::InvalidArgument(format!("camera: expected clip distances 0 < near < far (--near, --far), finite, got near {near} far {far}")));
    }
    Ok(())
}

impl RasterCamera {
    /// From a `world_from_camera` pose (row-major 4×4, rigid).
    pub fn from_pose(intrinsics: Intrinsics, world_from_camera: [[f64; 4]; 4], near: f64, far: f64) -> RasterCamera {
        let r = world_from_camera;
        let mut m = [[0.0; 4]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = r[j][i]; // Rᵀ
            }
            m[i][3] = -(0..3).map(|k| r[k][i] * r[k][3]).sum::<f64>(); // −Rᵀ t
        }
        RasterCamera { intrinsics, camera_from_world: m, near, far }
    }

    fn validate(&self) -> Result<()> {
        self.intrinsics.validate().map_err(|e| Error::InvalidArgument(format!("camera: {e}")))?;
        if !self.camera_from_world.iter().flatten().all(|v| v.is_finite()) {
            return Err(Error::InvalidArgument(format!("camera: the pose has a NaN or infinite entry: {:?}", self.camera_from_world)));
        }
        check_clip(self.near, self.far)
    }

    fn to_camera(&self, w: [f64; 3]) -> [f64; 3] {
        let m = &self.camera_from_world;
        std::array::from_fn(|i| m[i][0] * w[0] + m[i][1] * w[1] + m[i][2] * w[2] + m[i][3])
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct Push for RASTER_ATOMIC64, RASTER_DEPTH32, RASTER_INDEX32, RESOLVE_ATOMIC64, RESOLVE_INDEX32 {
        camera_from_world_row0: [f32; 4],
        camera_from_world_row1: [f32; 4],
        camera_from_world_row2: [f32; 4],
        fx: f32,
        fy: f32,
        cx: f32,
        cy: f32,
        width: u32,
        height: u32,
        near_z: f32,
        far_z: f32,
        count: u32,
        base: u32,
        view: u32,
        block_rows: u32,
        block_cols: u32,
        block_base: u32,
        _pad: [u32; 2],
    }
}

/// Most loop iterations the visibility kernel may spend on one of a triangle's (at
/// most two, after clipping) projected pieces. llvmpipe silently ends every loop of an
/// invocation after 65535 iterations in all (`LP_MAX_TGSI_LOOP_ITERATIONS`, see
/// kernels/include/common.glsl); a block of r × c pixels costs r·(c + 2) + 1.
const BLOCK_ITERATIONS: usize = 30_000;
/// Widest block: wider images are split into columns of blocks too.
const BLOCK_COLS_MAX: usize = 1024;

/// The blocks the visibility pass splits a triangle's bounding box into, for an image
/// of `h` × `w`: (rows, columns) of a block and how many blocks cover the image. At the
/// model's 96 × 288 one block covers the image, so each triangle is one invocation.
fn raster_blocks(h: usize, w: usize) -> (usize, usize, usize) {
    let cols = w.clamp(1, BLOCK_COLS_MAX);
    let rows = (BLOCK_ITERATIONS / (cols + 2)).clamp(1, h.max(1));
    (rows, cols, h.div_ceil(rows) * w.div_ceil(cols))
}

struct Chunk {
    /// 9 floats per triangle: its world-space vertices.
    triangles: Tensor,
    colors: Tensor,
    ids: Tensor,
    base: u32,
    count: u32,
}

/// A mesh on the device, ready to render.
pub struct GpuMesh {
    chunks: Vec<Chunk>,
    pub triangle_count: usize,
}

/// Bytes per triangle in the largest of a chunk's buffers (9 f32).
const TRIANGLE_BYTES: u64 = 36;

impl GpuMesh {
    /// Uploads a mesh (per-vertex positions and colours, triangles as vertex indices),
    /// split into chunks that fit the device's storage-buffer range.
    pub fn upload(ctx: &Context, positions: &[[f32; 3]], colors: &[[f32; 3]], triangles: &[[u32; 3]]) -> Result<GpuMesh> {
        let per_chunk = (ctx.info().max_storage_buffer_range / TRIANGLE_BYTES).min(1 << 22) as usize;
        GpuMesh::upload_in_chunks(ctx, positions, colors, triangles, per_chunk)
    }

    /// [`upload`](Self::upload) with at most `per_chunk` triangles a chunk.
    pub fn upload_in_chunks(ctx: &Context, positions: &[[f32; 3]], colors: &[[f32; 3]], triangles: &[[u32; 3]], per_chunk: usize) -> Result<GpuMesh> {
        if positions.len() != colors.len() {
            return Err(mismatch("mesh", "number of colours", positions.len(), colors.len()));
        }
        if triangles.is_empty() {
            return Err(Error::InvalidArgument("mesh: no triangles to render".into()));
        }
        if triangles.len() >= u32::MAX as usize {
            return Err(bad_argument("mesh: number of triangles", "at most 2^32 - 2 (what can be rendered)", triangles.len()));
        }
        // Corners, colours (9 f32 each) and the id: known before the first chunk goes up.
        ctx.ensure_fits(&format!("a mesh of {} triangles", triangles.len()), triangles.len() as u64 * 19 * 4)?;
        let mut chunks = Vec::new();
        for (c, part) in triangles.chunks(per_chunk.max(1)).enumerate() {
            let mut xyz = Vec::with_capacity(part.len() * 9);
            let mut rgb = Vec::with_capacity(part.len() * 9);
            let mut tri_ids = Vec::with_capacity(part.len());
            for (k, t) in part.iter().enumerate() {
                let mut corners = [[0.0f32; 3]; 3];
                for (corner, &index) in corners.iter_mut().zip(t) {
                    let v = *positions.get(index as usize).ok_or_else(|| {
                        Error::InvalidArgument(format!("mesh: triangle {} uses vertex {index}, but there are {}", c * per_chunk + k, positions.len()))
                    })?;
                    *corner = v;
                    xyz.extend(v);
                    rgb.extend(colors[index as usize]);
                }
                tri_ids.push(triangle_id(corners[0], corners[1], corners[2]));
            }
            chunks.push(Chunk {
                triangles: ctx.tensor_from_f32(&[xyz.len()], &xyz)?,
                colors: ctx.tensor_from_f32(&[rgb.len()], &rgb)?,
                ids: ctx.tensor_from_u32(&[tri_ids.len()], &tri_ids)?,
                base: (c * per_chunk) as u32,
                count: part.len() as u32,
            });
        }
        Ok(GpuMesh { chunks, triangle_count: triangles.len() })
    }

    pub fn chunk_count(&self) -> usize {
        self.chunks.len()
    }
}

/// Which visibility kernels to use: one 64-bit atomic where the device has it, else
/// two 32-bit passes (same result).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Visibility {
    Atomic64,
    TwoPass32,
}

impl Visibility {
    pub fn best(ctx_info: &crate::vk::DeviceInfo) -> Visibility {
        if ctx_info.int64_atomics && ctx_info.shader_int64 { Visibility::Atomic64 } else { Visibility::TwoPass32 }
    }
}

/// Records the rendering of `mesh` from `camera` into view `view` of `features`
/// ([N, 8, H, W] f32) and `ids` ([N, 1, H, W] u32).
pub fn render(rec: &mut Recorder<'_>, mesh: &GpuMesh, camera: &RasterCamera, features: &Tensor, ids_out: &Tensor, view: usize) -> Result<()> {
    let visibility = Visibility::best(rec.device_info());
    render_with(rec, mesh, camera, features, ids_out, view, visibility)
}

pub fn render_with(
    rec: &mut Recorder<'_>,
    mesh: &GpuMesh,
    camera: &RasterCamera,
    features: &Tensor,
    ids_out: &Tensor,
    view: usize,
    visibility: Visibility,
) -> Result<()> {
    camera.validate()?;
    let k = &camera.intrinsics;
    let (h, w) = (k.height as usize, k.width as usize);
    features.expect_dtype("render", DType::F32)?;
    ids_out.expect_dtype("render", DType::U32)?;
    let dims = features.dims();
    if dims.len() != 4 || dims[1] != FEATURES || dims[2] != h || dims[3] != w || view >= dims[0] {
        return Err(mismatch("render", "features shape", format!("[N > {view}, {FEATURES}, {h}, {w}]"), features.shape()));
    }
    if ids_out.dims() != [dims[0], 1, h, w] {
        return Err(mismatch("render", "ids shape", format!("[{}, 1, {h}, {w}]", dims[0]), ids_out.shape()));
    }
    let hw = h * w;
    let m = &camera.camera_from_world;
    let row = |i: usize| std::array::from_fn(|j| m[i][j] as f32);
    let mut push = Push {
        camera_from_world_row0: row(0),
        camera_from_world_row1: row(1),
        camera_from_world_row2: row(2),
        fx: k.fx as f32,
        fy: k.fy as f32,
        cx: k.cx as f32,
        cy: k.cy as f32,
        width: k.width,
        height: k.height,
        near_z: camera.near as f32,
        far_z: camera.far as f32,
        count: 0,
        base: 0,
        view: view as u32,
        block_rows: 0,
        block_cols: 0,
        block_base: 0,
        _pad: [0; 2],
    };
    let (block_rows, block_cols, blocks) = raster_blocks(h, w);
    let max_z = rec.device_info().max_workgroup_count[2] as usize;
    // Clear the view (0 = background) and the visibility buffer (all ones = empty).
    fill_range_bits(rec, features, view * FEATURES * hw, FEATURES * hw, 0)?;
    fill_range_bits(rec, ids_out, view * hw, hw, 0)?;
    let groups = |rec: &Recorder<'_>, kernel: KernelId, n: u32| crate::ops::grid(rec, u64::from(n).div_ceil(u64::from(crate::ops::workgroup_width(kernel))));
    // The resolve passes (one block: every invocation is one pixel) and the visibility
    // passes (`blocks` blocks of each triangle, at most max_z a dispatch).
    let mut dispatch = |rec: &mut Recorder<'_>, kernel: KernelId, chunk: &Chunk, bindings: &[&Tensor], n: u32, blocks: usize| -> Result<()> {
        push.count = chunk.count;
        push.base = chunk.base;
        push.block_rows = block_rows as u32;
        push.block_cols = block_cols as u32;
        let [x, y, _] = groups(rec, kernel, n)?;
        for base in (0..blocks).step_by(max_z) {
            push.block_base = base as u32;
            rec.dispatch(kernel, bindings, bytemuck::bytes_of(&push), [x, y, (blocks - base).min(max_z) as u32])?;
        }
        Ok(())
    };
    match visibility {
        Visibility::Atomic64 => {
            let vis = rec.tensor(&[2 * hw], DType::U32)?;
            fill_range_bits(rec, &vis, 0, 2 * hw, u32::MAX)?;
            for c in &mesh.chunks {
                dispatch(rec, ids::RASTER_ATOMIC64, c, &[&c.triangles, &vis], c.count, blocks)?;
            }
            for c in &mesh.chunks {
                dispatch(rec, ids::RESOLVE_ATOMIC64, c, &[&c.triangles, &c.colors, &c.ids, &vis, features, ids_out], hw as u32, 1)?;
            }
        }
        Visibility::TwoPass32 => {
            let depth = rec.tensor(&[hw], DType::U32)?;
            let index = rec.tensor(&[hw], DType::U32)?;
            fill_range_bits(rec, &depth, 0, hw, u32::MAX)?;
            fill_range_bits(rec, &index, 0, hw, u32::MAX)?;
            for c in &mesh.chunks {
                dispatch(rec, ids::RASTER_DEPTH32, c, &[&c.triangles, &depth], c.count, blocks)?;
            }
            for c in &mesh.chunks {
                dispatch(rec, ids::RASTER_INDEX32, c, &[&c.triangles, &depth, &index], c.count, blocks)?;
            }
            for c in &mesh.chunks {
                dispatch(rec, ids::RESOLVE_INDEX32, c, &[&c.triangles, &c.colors, &c.ids, &index, features, ids_out], hw as u32, 1)?;
            }
        }
    }
    Ok(())
}

/// The f64 reference of one view: per pixel, every triangle's plane is intersected
/// with the pixel's ray; the nearest hit inside the triangle with near ≤ z ≤ far wins
/// (ties: the smaller index). Returns the features (8 × H × W), the ids, and for each
/// pixel whether it is ambiguous: within `margin` of a triangle edge, or of a depth
/// tie, where f32 arithmetic may legitimately decide the other way.
pub fn reference(camera: &RasterCamera, positions: &[[f32; 3]], colors: &[[f32; 3]], triangles: &[[u32; 3]], margin: f64) -> (Vec<f64>, Vec<u32>, Vec<bool>) {
    let k = &camera.intrinsics;
    let (h, w) = (k.height as usize, k.width as usize);
    let hw = h * w;
    let mut features = vec![0.0; FEATURES * hw];
    let mut tri_ids = vec![0u32; hw];
    let mut ambiguous = vec![false; hw];
    let cam: Vec<[[f64; 3]; 3]> =
        triangles.iter().map(|t| t.map(|i| camera.to_camera(positions[i as usize].map(f64::from)))).collect();
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for i in 0..h {
        for j in 0..w {
            let r = [(j as f64 - k.cx) / k.fx, (i as f64 - k.cy) / k.fy, 1.0];
            let mut best: Option<(f64, usize, [f64; 3])> = None;
            let mut hits = Vec::new();
            for (t, v) in cam.iter().enumerate() {
                let n = cross(sub(v[1], v[0]), sub(v[2], v[0]));
                let (denom, d, nn) = (dot(n, r), dot(n, v[0]), dot(n, n));
                if denom == 0.0 || nn == 0.0 {
                    continue;
                }
                let z = d / denom;
                let x = r.map(|c| c * z);
                let b = [dot(cross(sub(v[1], x), sub(v[2], x)), n) / nn, dot(cross(sub(v[2], x), sub(v[0], x)), n) / nn];
                let b = [b[0], b[1], 1.0 - b[0] - b[1]];
                // Distance to an edge in pixels, roughly: barycentric × the triangle's
                // projected size is not needed — a relative margin on b is enough for
                // random test meshes of unit-sized triangles.
                let min_b = b.iter().cloned().fold(f64::INFINITY, f64::min);
                let near_edge = min_b.abs() < margin || (z - camera.near).abs() < margin || (z - camera.far).abs() < margin;
                if min_b >= 0.0 && z >= camera.near && z <= camera.far {
                    hits.push((z, near_edge));
                    if best.is_none_or(|(bz, _, _)| z < bz) {
                        best = Some((z, t, b));
                    }
                } else if near_edge && z > 0.0 {
                    hits.push((z, true));
                }
            }
            let p = i * w + j;
            if let Some((z, t, b)) = best {
                // Ambiguous if a near-edge candidate could be in front, or a depth tie.
                ambiguous[p] = hits.iter().any(|&(hz, edge)| (edge && hz <= z * (1.0 + margin)) || (hz != z && (hz - z).abs() < margin * z));
                let v = cam[t];
                let n = cross(sub(v[1], v[0]), sub(v[2], v[0]));
                let nn = dot(n, n);
                let x = r.map(|c| c * z);
                let mut normal = n.map(|c| c / nn.sqrt());
                if dot(normal, x) > 0.0 {
                    normal = normal.map(|c| -c);
                }
                let color: [f64; 3] =
                    std::array::from_fn(|ch| (0..3).map(|k| b[k] * f64::from(colors[triangles[t][k] as usize][ch])).sum());
                let values = [1.0 / z, color[0], color[1], color[2], normal[0], normal[1], normal[2], 0.5 * nn.sqrt()];
                for (c, value) in values.into_iter().enumerate() {
                    features[c * hw + p] = value;
                }
                let tri = triangles[t].map(|i| positions[i as usize]);
                tri_ids[p] = triangle_id(tri[0], tri[1], tri[2]);
            } else {
                ambiguous[p] = hits.iter().any(|&(_, edge)| edge);
            }
        }
    }
    (features, tri_ids, ambiguous)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raster_blocks_bound_the_loop_iterations_and_cover_the_image() {
        for &(h, w) in &[(1, 1), (96, 288), (1, 100_000), (100_000, 1), (2048, 2048), (1201, 2500), (7, 13), (65535, 65535)] {
            let (rows, cols, blocks) = raster_blocks(h, w);
            // Two pieces a triangle, each at most a block: rows + 1 outer and cols + 1
            // inner iterations a row, plus the main function's short loops.
            assert!(2 * (rows * (cols + 2) + 1) + 8 <= 60_100, "{h}x{w}: {rows}x{cols}");
            assert!(rows * h.div_ceil(rows) >= h && cols * w.div_ceil(cols) >= w && blocks == h.div_ceil(rows) * w.div_ceil(cols));
        }
        assert_eq!(raster_blocks(96, 288).2, 1, "the model's views are one block");
    }
}

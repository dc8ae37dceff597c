//! The launches of the TSDF kernels: creating and growing the block pool and hash
//! table, allocation of a view's blocks (redone after growing), and integration.

use super::{DepthView, Volume, BLOCK_SIDE, BLOCK_VOXELS};
use crate::error::{Error, Result};
use crate::kernels::ids;
use crate::ops::{copy, fill};
use crate::tensor::{DType, Tensor};
use crate::vk::Context;

/// Linear probes per insertion (`MAX_PROBES` in kernels/refine/tsdf_common.glsl).
const MAX_PROBES: usize = 64;
/// Times one view may grow the volume before integration gives up.
const MAX_GROWTHS: usize = 16;

/// The push constants both view kernels start with: the pose rows (world_from_camera
/// for allocation, camera_from_world for integration), fx fy cx cy, the image size, the
/// smallest inverse depth and τ.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ViewPush {
    rows: [[f32; 4]; 3],
    intrinsics: [f32; 4],
    width: u32,
    height: u32,
    min_idepth: f32,
    truncation: f32,
}

impl ViewPush {
    fn new(view: &DepthView<'_>, rows: &[[f64; 4]], truncation: f32) -> ViewPush {
        ViewPush {
            rows: std::array::from_fn(|r| std::array::from_fn(|c| rows[r][c] as f32)),
            intrinsics: [view.fx as f32, view.fy as f32, view.cx as f32, view.cy as f32],
            width: view.width as u32,
            height: view.height as u32,
            min_idepth: view.min_idepth(),
            truncation,
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct AllocatePush {
    view: ViewPush,
    inv_block: f32,
    table_mask: u32,
    capacity: u32,
    max_steps: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct IntegratePush {
    view: ViewPush,
    voxel_size: f32,
    blocks: u32,
    max_weight: u32,
    has_colour: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RehashPush {
    blocks: u32,
    table_mask: u32,
}

/// The camera_from_world rows of a world_from_camera pose (rigid inverse in f64).
pub(crate) fn camera_from_world(m: &[[f64; 4]; 4]) -> [[f64; 4]; 3] {
    let mut out = [[0.0; 4]; 3];
    for r in 0..3 {
        for c in 0..3 {
            out[r][c] = m[c][r];
        }
        out[r][3] = -(0..3).map(|k| m[k][r] * m[k][3]).sum::<f64>();
    }
    out
}

/// The most blocks one pixel's segment can cross: on each axis at most
/// ceil(extent) + 1 cells, with the extent of 2τ along the longest ray of the image.
pub(crate) fn max_steps(view: &DepthView<'_>, truncation: f64, block: f64) -> usize {
    let corner = |j: f64, i: f64| (1.0 + ((j - view.cx) / view.fx).powi(2) + ((i - view.cy) / view.fy).powi(2)).sqrt();
    let (w, h) = ((view.width - 1) as f64, (view.height - 1) as f64);
    let longest = [corner(0.0, 0.0), corner(w, 0.0), corner(0.0, h), corner(w, h)].into_iter().fold(1.0, f64::max);
    let extent = 2.0 * truncation * longest / block;
    3 * (extent.ceil() as usize + 1) + 1
}

impl Volume {
    /// As [`Volume::new`], with a pool of `blocks` blocks at first (at least 1).
    pub fn with_capacity(ctx: &Context, voxel_size: f32, truncation: f32, blocks: usize) -> Result<Volume> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(Error::Invalid(format!("--voxel must be > 0 and finite (metres), got {voxel_size}")));
        }
        if !(truncation.is_finite() && truncation >= voxel_size) {
            return Err(Error::Invalid(format!(
                "--truncation must be finite and >= --voxel ({voxel_size} m), got {truncation}"
            )));
        }
        let capacity = blocks.max(1).next_power_of_two();
        let (keys, coords, voxels) = Volume::buffers(ctx, capacity)?;
        let counter = ctx.tensor_from_u32(&[4], &[0; 4])?;
        let mut rec = ctx.recorder()?;
        fill::fill_u32(&mut rec, &keys, 0)?;
        fill::fill_u32(&mut rec, &voxels, 0)?;
        rec.submit()?;
        Ok(Volume { voxel_size, truncation, max_weight: Volume::DEFAULT_MAX_WEIGHT, capacity, blocks: 0, keys, coords, voxels, counter })
    }

    /// Uninitialised keys (two slots per block), coordinates and voxels for `capacity` blocks.
    fn buffers(ctx: &Context, capacity: usize) -> Result<(Tensor, Tensor, Tensor)> {
        let words = 2 * BLOCK_VOXELS * capacity;
        if words > u32::MAX as usize {
            return Err(Error::Invalid(format!("tsdf volume: {capacity} blocks exceed the 2^32 words one tensor holds")));
        }
        Ok((ctx.tensor(&[4 * capacity], DType::U32)?, ctx.tensor(&[3 * capacity], DType::U32)?, ctx.tensor(&[words], DType::U32)?))
    }

    /// Grows pool and table to hold at least `wanted` blocks (at least doubling): the
    /// first min(blocks, capacity) blocks are kept (later ones never got a slot) and
    /// the table is rebuilt from their coordinates.
    fn grow(&mut self, ctx: &Context, wanted: usize) -> Result<()> {
        let capacity = (2 * self.capacity).max((wanted + wanted / 4).next_power_of_two());
        let kept = self.blocks.min(self.capacity);
        log::debug!("tsdf: growing the pool from {} to {capacity} blocks ({wanted} wanted, {kept} kept)", self.capacity);
        let (keys, coords, voxels) = Volume::buffers(ctx, capacity)?;
        self.counter.upload_u32(&[kept as u32, 0, 0, 0])?;
        let mut rec = ctx.recorder()?;
        fill::fill_u32(&mut rec, &keys, 0)?;
        let kept_words = 2 * BLOCK_VOXELS * kept;
        fill::fill_range_bits(&mut rec, &voxels, kept_words, voxels.numel() - kept_words, 0)?;
        if kept > 0 {
            copy::copy_range(&mut rec, &self.coords, 0, &coords, 0, 3 * kept)?;
            copy::copy_range(&mut rec, &self.voxels, 0, &voxels, 0, kept_words)?;
            let push = RehashPush { blocks: kept as u32, table_mask: (2 * capacity - 1) as u32 };
            crate::ops::elementwise(&mut rec, ids::TSDF_REHASH, &[&coords, &keys, &self.counter], bytemuck::bytes_of(&push), push.blocks)?;
        }
        rec.submit()?;
        if self.counter.download_u32()?[1] != 0 {
            return Err(Error::Invalid(format!("tsdf volume: a probe sequence of the rebuilt table exceeds {MAX_PROBES}")));
        }
        (self.keys, self.coords, self.voxels, self.capacity, self.blocks) = (keys, coords, voxels, capacity, kept);
        Ok(())
    }

    /// Fuses one view: allocates the blocks its depth lands in (growing the volume
    /// where needed), then integrates it into every allocated voxel it sees.
    pub fn integrate(&mut self, ctx: &Context, view: &DepthView<'_>) -> Result<()> {
        view.validate()?;
        let n = view.width * view.height;
        let block = f64::from(self.voxel_size) * BLOCK_SIDE as f64;
        let steps = max_steps(view, f64::from(self.truncation), block);
        crate::ops::loop_budget("tsdf_allocate", || format!("truncation {} m over blocks of {block} m", self.truncation), (steps + 1) * (MAX_PROBES + 1))?;
        let depth = ctx.tensor_from_f32(&[n], view.idepth)?;
        let colour = match view.color {
            Some(c) => ctx.tensor_from_f32(&[3 * n], bytemuck::cast_slice(c))?,
            None => ctx.tensor(&[4], DType::F32)?,
        };
        let mut growths = 0;
        loop {
            let push = AllocatePush {
                view: ViewPush::new(view, &view.world_from_camera[..3], self.truncation),
                inv_block: (1.0 / block) as f32,
                table_mask: (2 * self.capacity - 1) as u32,
                capacity: self.capacity as u32,
                max_steps: steps as u32,
            };
            self.counter.upload_u32(&[self.blocks as u32, 0, 0, 0])?;
            let mut rec = ctx.recorder()?;
            crate::ops::elementwise(&mut rec, ids::TSDF_ALLOCATE, &[&depth, &self.keys, &self.coords, &self.counter], bytemuck::bytes_of(&push), n as u32)?;
            rec.submit()?;
            let counter = self.counter.download_u32()?;
            let wanted = counter[0] as usize;
            self.blocks = wanted;
            if wanted <= self.capacity && counter[1] == 0 {
                break;
            }
            growths += 1;
            if growths > MAX_GROWTHS {
                return Err(Error::Invalid(format!("tsdf volume: still full after growing {MAX_GROWTHS} times ({wanted} blocks wanted)")));
            }
            self.grow(ctx, wanted.max(self.capacity + 1))?;
        }
        if self.blocks == 0 {
            return Ok(());
        }
        let voxels = self.blocks * BLOCK_VOXELS;
        let push = IntegratePush {
            view: ViewPush::new(view, &camera_from_world(&view.world_from_camera), self.truncation),
            voxel_size: self.voxel_size,
            blocks: self.blocks as u32,
            max_weight: self.max_weight,
            has_colour: u32::from(view.color.is_some()),
        };
        let mut rec = ctx.recorder()?;
        crate::ops::elementwise(&mut rec, ids::TSDF_INTEGRATE, &[&depth, &colour, &self.coords, &self.voxels], bytemuck::bytes_of(&push), voxels as u32)?;
        rec.submit()
    }
}

//! The launches of the TSDF kernels: creating and growing the paged block pool and the
//! hash table, allocation of a view's blocks (redone after growing) with its touched
//! list, and integration of the touched blocks, page by page.

use super::{Blocks, DepthView, PackedBlocks, Volume, BLOCK_SIDE, BLOCK_VOXELS, BLOCK_WORDS};
use crate::error::{bad_argument, Error, Result};
use crate::kernels::ids;
use crate::ops::{copy, fill};
use crate::tensor::{DType, Tensor};
use crate::vk::Context;

/// Linear probes per insertion (`MAX_PROBES` in kernels/refine/tsdf_common.glsl).
const MAX_PROBES: usize = 64;
/// Times one view may grow the volume before integration gives up.
const MAX_GROWTHS: usize = 16;

crate::push_constants! {
    /// The push constants both view kernels start with: the pose rows (world_from_camera
    /// for allocation, camera_from_world for integration), fx fy cx cy, the image size, the
    /// smallest inverse depth and τ.
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct ViewPush {
        row0: [f32; 4],
        row1: [f32; 4],
        row2: [f32; 4],
        intrinsics: [f32; 4],
        width: u32,
        height: u32,
        min_idepth: f32,
        truncation: f32,
    }
}

impl ViewPush {
    fn new(view: &DepthView<'_>, rows: &[[f64; 4]], truncation: f32) -> ViewPush {
        let row = |r: usize| std::array::from_fn(|c| rows[r][c] as f32);
        ViewPush {
            row0: row(0),
            row1: row(1),
            row2: row(2),
            intrinsics: [view.fx as f32, view.fy as f32, view.cx as f32, view.cy as f32],
            width: view.width as u32,
            height: view.height as u32,
            min_idepth: view.min_idepth(),
            truncation,
        }
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct AllocatePush for TSDF_ALLOCATE {
        view: ViewPush,
        inv_block: f32,
        table_mask: u32,
        capacity: u32,
        max_steps: u32,
        stamp: u32,
        /// The kernel's block is a whole number of vec4s.
        _padding: [u32; 3],
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct IntegratePush for TSDF_INTEGRATE {
        view: ViewPush,
        voxel_size: f32,
        count: u32,
        max_weight: u32,
        has_colour: u32,
        first: u32,
        page_base: u32,
        _padding: [u32; 2],
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct TouchedPush for TSDF_TOUCHED {
        count: u32,
    }
}

crate::push_constants! {
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    struct RehashPush for TSDF_REHASH {
        blocks: u32,
        table_mask: u32,
    }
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
    /// As [`Volume::new`], with a pool of `blocks` blocks at first (at least 1) in pages
    /// of [`Volume::default_page_blocks`].
    pub fn with_capacity(ctx: &Context, voxel_size: f32, truncation: f32, blocks: usize) -> Result<Volume> {
        Volume::with_page_blocks(ctx, voxel_size, truncation, blocks, Volume::default_page_blocks(ctx))
    }

    /// Blocks per page by default: [`Volume::MAX_PAGE_BLOCKS`] (128 MiB of voxels), or
    /// fewer where one storage binding holds less (the largest power of two that fits).
    pub fn default_page_blocks(ctx: &Context) -> usize {
        let fit = (ctx.info().max_storage_buffer_range / super::BLOCK_VOXEL_BYTES as u64).max(1);
        let fit = 1usize << (63 - fit.leading_zeros());
        fit.min(Volume::MAX_PAGE_BLOCKS)
    }

    /// As [`Volume::with_capacity`], with pages of `page_blocks` blocks (a power of two
    /// whose voxels fit one storage binding). Results do not depend on the page size;
    /// small pages are for tests of the paging.
    pub fn with_page_blocks(ctx: &Context, voxel_size: f32, truncation: f32, blocks: usize, page_blocks: usize) -> Result<Volume> {
        if !(voxel_size.is_finite() && voxel_size > 0.0) {
            return Err(bad_argument("--voxel", "> 0 and finite (metres)", voxel_size.to_string()));
        }
        if !(truncation.is_finite() && truncation >= voxel_size) {
            return Err(bad_argument("--truncation", format!("finite and >= --voxel ({voxel_size} m)"), truncation.to_string()));
        }
        let range = ctx.info().max_storage_buffer_range;
        if !page_blocks.is_power_of_two() || (page_blocks * super::BLOCK_VOXEL_BYTES) as u64 > range {
            return Err(Error::InvalidArgument(format!(
                "tsdf volume: pages of {page_blocks} blocks must be a power of two of at most {} blocks (one storage binding of {range} bytes)",
                range / super::BLOCK_VOXEL_BYTES as u64
            )));
        }
        let capacity = capacity_for(blocks, page_blocks);
        let table = Table::new(ctx, capacity)?;
        let counter = ctx.tensor_from_u32(&[4], &[0; 4])?;
        let mut pages = Vec::new();
        let mut rec = ctx.recorder()?;
        while pages.len() * page_blocks < capacity {
            pages.push(new_page(ctx, &mut rec, capacity.min(page_blocks))?);
        }
        rec.submit()?;
        Ok(Volume {
            voxel_size,
            truncation,
            max_weight: Volume::DEFAULT_MAX_WEIGHT,
            page_blocks,
            capacity,
            blocks: 0,
            stamp: 0,
            touched_blocks: 0,
            table,
            coords: ctx.tensor(&[3 * capacity], DType::U32)?,
            touched: ctx.tensor(&[capacity], DType::U32)?,
            pages,
            counter,
        })
    }

    /// Grows the pool to hold at least `wanted` blocks: to at least twice its size while
    /// it is one partial page (reallocated and copied, at most one page), then by at
    /// least a quarter in whole new pages (the voxels already there stay where they
    /// are). The first min(blocks, capacity) blocks are kept (later ones never got a
    /// slot); the coordinates move to a larger buffer and the table is rebuilt from them.
    /// Everything new is allocated before anything changes: where the device is full
    /// the volume stays as it was.
    fn grow(&mut self, ctx: &Context, wanted: usize) -> Result<()> {
        let p = self.page_blocks;
        let target = wanted + wanted / 4;
        let capacity = if self.capacity < p { capacity_for(target.max(2 * self.capacity), p) } else { capacity_for(target.max(self.capacity + self.capacity / 4), p) };
        let kept = self.blocks.min(self.capacity);
        log::debug!("tsdf: growing the pool from {} to {capacity} blocks ({wanted} wanted, {kept} kept)", self.capacity);
        let table = Table::new(ctx, capacity)?;
        let coords = ctx.tensor(&[3 * capacity], DType::U32)?;
        let touched = ctx.tensor(&[capacity], DType::U32)?;
        self.counter.upload_u32(&[kept as u32, 0, 0, 0])?;
        let mut rec = ctx.recorder()?;
        // The one partial page: a larger copy of it replaces it.
        let first = if self.capacity < p { Some(new_page(ctx, &mut rec, capacity.min(p))?) } else { None };
        let mut added = Vec::new();
        while (self.pages.len() + added.len()) * p < capacity {
            added.push(new_page(ctx, &mut rec, p)?);
        }
        if let (Some(page), true) = (&first, kept > 0) {
            copy::copy_range(&mut rec, &self.pages[0], 0, page, 0, BLOCK_WORDS * kept)?;
        }
        if kept > 0 {
            copy::copy_range(&mut rec, &self.coords, 0, &coords, 0, 3 * kept)?;
            table.rehash(&mut rec, &coords, &self.counter, kept)?;
        }
        rec.submit()?;
        if self.counter.download_u32()?[1] != 0 {
            return Err(Error::Internal(format!("tsdf volume: a probe sequence of the rebuilt table exceeds {MAX_PROBES}")));
        }
        if let Some(page) = first {
            self.pages[0] = page;
        }
        self.pages.extend(added);
        (self.table, self.coords, self.touched, self.capacity, self.blocks) = (table, coords, touched, capacity, kept);
        Ok(())
    }

    /// Takes the blocks `gone` picks (by block coordinates) off the device and returns
    /// them, decoded and sorted by coordinates; the other blocks stay, compacted to the
    /// front of the pool in their order, and the table is rebuilt from them. The pool
    /// keeps its capacity, so the device holds what the most blocks ever live at once
    /// need. Evict a block only once no later view can reach it, or
    /// [`restore`](Self::restore) it before a view reaches it again: a block reached
    /// again would be allocated anew and fused apart from its evicted copy.
    pub fn evict(&mut self, ctx: &Context, gone: impl Fn([i32; 3]) -> bool) -> Result<Blocks> {
        Ok(self.evict_packed(ctx, gone)?.decode(self.voxel_size))
    }

    /// [`evict`](Self::evict) with the blocks as the device stores them, in pool order.
    pub fn evict_packed(&mut self, ctx: &Context, gone: impl Fn([i32; 3]) -> bool) -> Result<PackedBlocks> {
        let mut kept = self.download_packed()?;
        let out = kept.split_off(gone);
        if out.is_empty() {
            return Ok(out);
        }
        // The new table first: where it does not fit, nothing has changed.
        let table = Table::new(ctx, self.capacity)?;
        self.store(ctx, table, &kept)?;
        Ok(out)
    }

    /// Puts blocks taken off the device ([`evict_packed`](Self::evict_packed), or a
    /// saved volume's) back, after the blocks there (growing the pool where needed).
    /// None may be on the device already. Where the device is full the volume stays as
    /// it was.
    pub fn restore(&mut self, ctx: &Context, blocks: &PackedBlocks) -> Result<()> {
        if blocks.is_empty() {
            return Ok(());
        }
        let before = self.blocks;
        let mut all = self.download_packed()?;
        all.append(blocks.clone());
        let result = (|| {
            if all.len() > self.capacity {
                self.grow(ctx, all.len())?;
            }
            let table = Table::new(ctx, self.capacity)?;
            self.store(ctx, table, &all)
        })();
        if result.is_err() {
            self.roll_back(ctx, before)?;
        }
        result
    }

    /// Makes `blocks` the volume's blocks, at the front of the pool in their order
    /// (every other voxel record 0, never observed, as a new block expects its voxels),
    /// with `table` rebuilt from them.
    fn store(&mut self, ctx: &Context, table: Table, blocks: &PackedBlocks) -> Result<()> {
        let p = self.page_blocks;
        let mut coords = vec![0u32; 3 * self.capacity];
        for (i, c) in blocks.coords.iter().enumerate() {
            coords[3 * i..3 * i + 3].copy_from_slice(&c.map(|v| v as u32));
        }
        self.coords.upload_u32(&coords)?;
        for (k, page) in self.pages.iter().enumerate() {
            let mut data = vec![0u32; page.numel()];
            let first = (k * p).min(blocks.len());
            let last = ((k + 1) * p).min(blocks.len());
            data[..(last - first) * BLOCK_WORDS].copy_from_slice(&blocks.words[first * BLOCK_WORDS..last * BLOCK_WORDS]);
            page.upload_u32(&data)?;
        }
        self.counter.upload_u32(&[blocks.len() as u32, 0, 0, 0])?;
        if !blocks.is_empty() {
            let mut rec = ctx.recorder()?;
            table.rehash(&mut rec, &self.coords, &self.counter, blocks.len())?;
            rec.submit()?;
            if self.counter.download_u32()?[1] != 0 {
                return Err(Error::Internal(format!("tsdf volume: a probe sequence of the rebuilt table exceeds {MAX_PROBES}")));
            }
        }
        (self.table, self.blocks) = (table, blocks.len());
        Ok(())
    }

    /// Forgets the blocks allocated after the first `blocks` (whose voxels no view has
    /// integrated yet: they are still 0) and rebuilds the table from the first ones in
    /// place, allocating nothing: the volume of before a failed call.
    fn roll_back(&mut self, ctx: &Context, blocks: usize) -> Result<()> {
        let mut rec = ctx.recorder()?;
        fill::fill_u32(&mut rec, &self.table.keys, 0)?;
        rec.submit()?;
        self.counter.upload_u32(&[blocks as u32, 0, 0, 0])?;
        if blocks > 0 {
            let mut rec = ctx.recorder()?;
            self.table.rehash(&mut rec, &self.coords, &self.counter, blocks)?;
            rec.submit()?;
        }
        self.blocks = blocks;
        Ok(())
    }

    /// A new stamp for an allocation pass (the table's stamps are cleared when they
    /// would wrap).
    fn next_stamp(&mut self, ctx: &Context) -> Result<u32> {
        if self.stamp == u32::MAX {
            let mut rec = ctx.recorder()?;
            fill::fill_u32(&mut rec, &self.table.stamps, 0)?;
            rec.submit()?;
            self.stamp = 0;
        }
        self.stamp += 1;
        Ok(self.stamp)
    }

    /// Fuses one view: allocates the blocks its depth lands in (growing the volume
    /// where needed) and lists the blocks its segments reach, then integrates it into
    /// the voxels of those blocks (one dispatch per page they lie in).
    pub fn integrate(&mut self, ctx: &Context, view: &DepthView<'_>) -> Result<()> {
        self.integrate_all(ctx, std::slice::from_ref(view))
    }

    /// Fuses `views` in order, as [`integrate`](Self::integrate) of each would, all or
    /// none: every view's blocks are allocated (and listed) first, and only then
    /// integrated, so a view that does not fit the device leaves the volume as it was.
    pub fn integrate_all(&mut self, ctx: &Context, views: &[DepthView<'_>]) -> Result<()> {
        let block = f64::from(self.voxel_size) * BLOCK_SIDE as f64;
        for view in views {
            view.validate()?;
            let steps = max_steps(view, f64::from(self.truncation), block);
            crate::ops::loop_budget("tsdf_allocate", || format!("truncation {} m over blocks of {block} m", self.truncation), (steps + 1) * (MAX_PROBES + 1))?;
        }
        let before = self.blocks;
        let prepared = (|| views.iter().map(|view| self.allocate(ctx, view)).collect::<Result<Vec<_>>>())();
        let prepared = match prepared {
            Ok(p) => p,
            Err(e) => {
                self.roll_back(ctx, before)?;
                return Err(e);
            }
        };
        for (view, prepared) in views.iter().zip(&prepared) {
            self.integrate_touched(ctx, view, prepared)?;
        }
        self.touched_blocks = prepared.last().map_or(0, |p| p.indices.len());
        Ok(())
    }

    /// The allocation pass of one view (growing the pool where needed) and its sorted
    /// list of touched blocks, with the view's depth and colour on the device.
    fn allocate(&mut self, ctx: &Context, view: &DepthView<'_>) -> Result<Prepared> {
        let n = view.width * view.height;
        let block = f64::from(self.voxel_size) * BLOCK_SIDE as f64;
        let steps = max_steps(view, f64::from(self.truncation), block);
        let depth = ctx.tensor_from_f32(&[n], view.idepth)?;
        let colour = match view.color {
            Some(c) => ctx.tensor_from_f32(&[3 * n], bytemuck::cast_slice(c))?,
            None => ctx.tensor(&[4], DType::F32)?,
        };
        let mut growths = 0;
        let touched = loop {
            let push = AllocatePush {
                view: ViewPush::new(view, &view.world_from_camera[..3], self.truncation),
                inv_block: (1.0 / block) as f32,
                table_mask: (self.table.slots() - 1) as u32,
                capacity: self.capacity as u32,
                max_steps: steps as u32,
                stamp: self.next_stamp(ctx)?,
                _padding: [0; 3],
            };
            self.counter.upload_u32(&[self.blocks as u32, 0, 0, 0])?;
            let mut rec = ctx.recorder()?;
            let t = &self.table;
            crate::ops::elementwise(
                &mut rec,
                ids::TSDF_ALLOCATE,
                &[&depth, &t.keys, &self.coords, &self.counter, &t.slot_block, &t.stamps, &self.touched],
                bytemuck::bytes_of(&push),
                n as u32,
            )?;
            rec.submit()?;
            let counter = self.counter.download_u32()?;
            let wanted = counter[0] as usize;
            self.blocks = wanted;
            if wanted <= self.capacity && counter[1] == 0 {
                break counter[2] as usize;
            }
            growths += 1;
            if growths > MAX_GROWTHS {
                return Err(Error::Internal(format!("tsdf volume: still full after growing {MAX_GROWTHS} times ({wanted} blocks wanted)")));
            }
            self.grow(ctx, wanted.max(self.capacity + 1))?;
        };
        if touched == 0 {
            return Ok(Prepared { depth, colour, list: None, indices: Vec::new() });
        }
        // The touched slots' pool indices, sorted on the host: grouped by page (and
        // in memory order within a page).
        let list = ctx.tensor(&[touched], DType::U32)?;
        let mut rec = ctx.recorder()?;
        let push = TouchedPush { count: touched as u32 };
        crate::ops::elementwise(&mut rec, ids::TSDF_TOUCHED, &[&self.touched, &self.table.slot_block, &list], bytemuck::bytes_of(&push), push.count)?;
        rec.submit()?;
        let mut indices = list.download_u32()?;
        indices.sort_unstable();
        list.upload_u32(&indices)?;
        Ok(Prepared { depth, colour, list: Some(list), indices })
    }

    /// The integration pass of one allocated view: one dispatch per page its touched
    /// blocks lie in (pool indices stay where they are when the pool grows).
    fn integrate_touched(&self, ctx: &Context, view: &DepthView<'_>, prepared: &Prepared) -> Result<()> {
        let Some(list) = &prepared.list else { return Ok(()) };
        let (indices, touched) = (&prepared.indices, prepared.indices.len());
        let view_push = ViewPush::new(view, &camera_from_world(&view.world_from_camera), self.truncation);
        let mut rec = ctx.recorder()?;
        let mut first = 0;
        while first < touched {
            let page = indices[first] as usize / self.page_blocks;
            let end = first + indices[first..].partition_point(|&b| (b as usize) / self.page_blocks == page);
            let push = IntegratePush {
                view: view_push,
                voxel_size: self.voxel_size,
                count: (end - first) as u32,
                max_weight: self.max_weight,
                has_colour: u32::from(view.color.is_some()),
                first: first as u32,
                page_base: (page * self.page_blocks) as u32,
                _padding: [0; 2],
            };
            let voxels = (end - first) * BLOCK_VOXELS;
            crate::ops::elementwise(&mut rec, ids::TSDF_INTEGRATE, &[&prepared.depth, &prepared.colour, &self.coords, list, &self.pages[page]], bytemuck::bytes_of(&push), voxels as u32)?;
            first = end;
        }
        rec.submit()
    }
}

/// One view allocated and ready to integrate: its depth and colour on the device and
/// its touched blocks' pool indices, sorted (on the device too, where there are any).
struct Prepared {
    depth: Tensor,
    colour: Tensor,
    list: Option<Tensor>,
    indices: Vec<u32>,
}

/// The capacity that holds `blocks` (at least 1): a power of two up to one page, then
/// whole pages.
fn capacity_for(blocks: usize, page_blocks: usize) -> usize {
    let blocks = blocks.max(1);
    if blocks <= page_blocks {
        blocks.next_power_of_two()
    } else {
        blocks.div_ceil(page_blocks) * page_blocks
    }
}

/// A zeroed page of `blocks` blocks' voxels.
fn new_page(ctx: &Context, rec: &mut crate::vk::Recorder<'_>, blocks: usize) -> Result<Tensor> {
    let page = ctx.tensor(&[2 * BLOCK_VOXELS * blocks], DType::U32)?;
    fill::fill_u32(rec, &page, 0)?;
    Ok(page)
}

/// The block hash table: `slots` (a power of two ≥ 2 · capacity) 64-bit keys with each
/// slot's pool index and stamp.
pub(super) struct Table {
    /// u64 keys as pairs of u32, `[2 · slots]`; 0 = empty.
    pub(super) keys: Tensor,
    /// `[slots]`: the pool index of the slot's block.
    pub(super) slot_block: Tensor,
    /// `[slots]`: the stamp of the last allocation pass that reached the slot's block.
    pub(super) stamps: Tensor,
}

impl Table {
    /// An empty table for `capacity` blocks (keys and stamps zeroed in a submission of
    /// their own).
    fn new(ctx: &Context, capacity: usize) -> Result<Table> {
        let slots = (2 * capacity).next_power_of_two();
        let range = ctx.info().max_storage_buffer_range;
        if 8 * slots as u64 > range {
            return Err(Error::InvalidArgument(format!(
                "tsdf volume: {capacity} blocks need a hash table of {slots} slots ({} MiB), more than one storage binding ({} MiB) holds",
                (8 * slots) >> 20,
                range >> 20
            )));
        }
        let table = Table { keys: ctx.tensor(&[2 * slots], DType::U32)?, slot_block: ctx.tensor(&[slots], DType::U32)?, stamps: ctx.tensor(&[slots], DType::U32)? };
        let mut rec = ctx.recorder()?;
        fill::fill_u32(&mut rec, &table.keys, 0)?;
        fill::fill_u32(&mut rec, &table.stamps, 0)?;
        rec.submit()?;
        Ok(table)
    }

    pub(super) fn slots(&self) -> usize {
        self.slot_block.numel()
    }

    pub(super) fn tensors(&self) -> [&Tensor; 3] {
        [&self.keys, &self.slot_block, &self.stamps]
    }

    /// Inserts the first `blocks` blocks of `coords` (counter[1] set if a probe
    /// sequence is too long).
    fn rehash(&self, rec: &mut crate::vk::Recorder<'_>, coords: &Tensor, counter: &Tensor, blocks: usize) -> Result<()> {
        let push = RehashPush { blocks: blocks as u32, table_mask: (self.slots() - 1) as u32 };
        crate::ops::elementwise(rec, ids::TSDF_REHASH, &[coords, &self.keys, counter, &self.slot_block], bytemuck::bytes_of(&push), push.blocks)
    }
}

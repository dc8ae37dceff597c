//! TSDF fusion of depth views into a sparse, block-hashed volume on the device, and
//! surface extraction on the host.
//!
//! # Algorithm
//!
//! [`Volume::integrate`] fuses one [`DepthView`] in two kernel passes
//! (kernels/refine/):
//!
//! 1. **Allocation** (`tsdf_allocate.comp`, one invocation per pixel): for each pixel
//!    with a surface (d > 0, and z = 1/d ≤ the view's max depth), the ray segment
//!    between depths max(z − τ, 0) and z + τ is walked block by block (a 3-D DDA), and
//!    every 8×8×8-voxel block it crosses is inserted into a hash table of packed
//!    64-bit block keys (open addressing, linear probing, `atomicCompSwap`). A new key
//!    takes the next index of the block pool from an atomic counter and records it in
//!    its slot. The host reads the counter back: if the pool (or a probe sequence)
//!    overflowed, it grows the pool (see Memory) and rebuilds the table from the pool's
//!    coordinates (`tsdf_rehash.comp`), and runs the allocation of that view again
//!    (inserting a key that is already there changes nothing).
//!
//!    The same pass lists the blocks the view reaches, each once: every slot has a u32
//!    stamp, each allocation pass has a new one, and an invocation whose segment
//!    crosses a block (found or inserted) exchanges the slot's stamp for the pass's
//!    (`atomicExchange`); the one invocation that changes it appends the slot to the
//!    touched list (an atomic counter, read back with the others). `tsdf_touched.comp`
//!    turns the listed slots into pool indices (the invocation that finds a key cannot
//!    wait for its inserter's write of the index, so this is a pass of its own); the
//!    host downloads them (4 bytes a touched block), sorts them, which groups them by
//!    page, and uploads the sorted list.
//! 2. **Integration** (`tsdf_integrate.comp`, one dispatch per page that holds touched
//!    blocks, one invocation per voxel of its touched blocks): the voxel centre
//!    (g + 0.5)·voxel_size is taken into the camera and projected; the nearest pixel
//!    (floor(u + 0.5), floor(v + 0.5)) gives z = 1/d and sdf = z − z_voxel (depth along
//!    the optical axis, projective). Voxels behind the camera, outside the image, on
//!    pixels without depth, or with sdf < −τ are left alone; otherwise
//!    tsdf = min(1, sdf/τ) joins the running average t ← (t·w + tsdf)/(w + 1),
//!    w ← min(w + 1, max weight), and the pixel's colour joins the colour's running
//!    average the same way (views without colour leave the colour as it is).
//!
//! A view's cost is therefore proportional to its pixels and the blocks its truncation
//! band reaches, not to the volume. As in voxel hashing (Nießner et al. 2013), a view
//! updates only the blocks its segments [z − τ, z + τ] cross: blocks that earlier views
//! allocated and that this view sees only as free space in front of its surface (or
//! whose voxels it would reach through a neighbouring pixel's projection without a
//! segment crossing the block) keep their values; the free space a view sees is not
//! carved out of blocks it does not reach. The f64 reference ([`reference`]) integrates
//! each view into exactly the blocks its segments meet, so the check compares like for
//! like.
//!
//! [`Volume::evict`] takes the blocks a caller names (`refine`: those no later view of
//! the trajectory can reach) off the device and compacts the rest; the evicted blocks,
//! merged back with [`Blocks::merged`], give the very volume and mesh an unevicted run
//! gives (tests/tsdf.rs), while the device holds only the blocks near the trajectory's
//! current stretch. A block reached again after its eviction would be fused twice; the
//! merge refuses that.
//!
//! [`stream::SurfaceStream`] meshes evicted blocks as they leave, once every block
//! their cubes read is final, straight into a PLY file (`refine`'s `mesh.ply`): the
//! same surface as the whole volume's, while the host holds only the blocks along the
//! border of what is meshed.
//!
//! [`Volume::extract_mesh`] downloads the blocks and runs
//! [`marching_tetrahedra::marching_tetrahedra`] on the host: the zero level set, with
//! vertex colours, indexed and welded by edge, closed wherever the surface is closed
//! and observed.
//!
//! # Memory
//!
//! Everything is proportional to the blocks allocated, never to a bounding box:
//!
//! | buffer | layout | bytes |
//! |---|---|---|
//! | voxel pages | page k: `[page blocks, 512]` records (blocks k·P + 0..P, P = [`Volume::page_blocks`]) of two u32: word 0 = tsdf as i16 (round(tsdf·32767)) in bits 0–15, weight u16 in bits 16–31; word 1 = r, g, b as u8 (round(c·255)) in bits 0–23 | 8 per voxel, 4096 per block |
//! | coordinates | `[capacity, 3]` i32 block coordinates (block b holds voxels 8·b + 0..8 on each axis) | 12 per block |
//! | touched list | `[capacity]` u32 table slots of the last allocation pass's blocks | 4 per block |
//! | hash table | `[slots]` u64 keys (bit 63 set, 21 bits per coordinate, 0 = empty), `[slots]` u32 pool indices, `[slots]` u32 stamps; slots = (2·capacity) rounded up to a power of two | 16 per slot, 32 per block |
//! | counter | blocks, overflow flag, touched blocks | 16 |
//!
//! so **4144 bytes per block of capacity** (8.09 per voxel) where the capacity is a
//! power of two, and up to 32 bytes per block more where the table's rounding is up to
//! 4 slots a block ([`Volume::device_bytes`] is exact). The capacity starts at
//! [`Volume::INITIAL_CAPACITY`] blocks. While it is below one page, the pool is one
//! page of a power of two blocks that at least doubles when it is exceeded (to 1.25×
//! the blocks a view asked for, rounded up to a power of two; its blocks are copied,
//! at most one page). From one page on, growth adds whole pages, at least a quarter of
//! the capacity and 1.25× the blocks asked for: the voxels already allocated stay
//! where they are; the coordinates (12 bytes a block) are copied and the table is
//! rebuilt from them. A page is at most [`Volume::MAX_PAGE_BLOCKS`] (32768 blocks,
//! 128 MiB) and at most what one storage binding holds (`maxStorageBufferRange`);
//! [`Volume::with_page_blocks`] picks smaller pages (tests). The hash table stays one
//! binding of 8 bytes a slot: with a 128 MiB binding (lavapipe) up to 2^24 slots, so
//! 8 M blocks (32 GiB of voxels); beyond that device memory runs out first on the
//! devices here. Block coordinates must stay within ±2^20 (segments further out are
//! skipped). The stored tsdf has a resolution of τ/32767 and the colour of 1/255; as in
//! other integer-storage TSDFs, once the weight is large an update smaller than half a
//! quantum times the weight leaves the stored value as it was.
//!
//! # Scale
//!
//! `street_measurement` in tests/tsdf.rs (ignored by default; `cargo test --release
//! --test tsdf -- --ignored --nocapture street`): a synthetic street generated on the
//! host (ground, facades at ±6 m, 12 m high, parked 4 × 1.8 × 1.5 m boxes every 8 m),
//! 200 exact-depth views of 96×288 (f = 144 px, 0.5 m apart along the 100 m path,
//! looking along the street, max depth 15 m, with colour), voxel 0.02 m, τ 0.06 m.
//! 2026-12-20, lavapipe (llvmpipe, LLVM 15) on 2 CPU cores shared with other work,
//! validation off, two runs:
//!
//! | | |
//! |---|---|
//! | blocks | 151 249 (capacity 196 608 in 6 pages of 32 768) |
//! | device bytes | 779 MiB (8.2 MB per metre of path, the last view's 15 m beyond the path and the spare capacity included) |
//! | growth along the street (50 → 100 m) | 1406 blocks a metre, 5.8 MB a metre |
//! | blocks a view reaches | 8861 on average (4.5 M voxels) |
//! | integrate per view (host-timed, all passes and transfers) | 200 ms (views 0–49: 191, 150–199: 203); 306 ms (322, 303) in a run on a busier machine |
//!
//! The time per view stays flat while the volume grows 25-fold; integrating every
//! allocated block, as before, would have had the last view update 151 k blocks instead
//! of about 9 k. A 500 m street at this rate: 151 k + 400 × 1406 ≈ 714 k blocks ≈ 2.75 GiB
//! (plus up to a quarter of spare capacity): it does **not** fit in 2 GiB. 2 GiB holds
//! about 518 k blocks, so about 360 m of such a street, less (down to about 290 m)
//! where the last growth leaves its quarter of spare capacity.
//!
//! # Determinism
//!
//! The set of blocks and every voxel's value are deterministic: the allocation's
//! outcome is a set (whatever the order of insertions), so is the touched list (each
//! block once, sorted on the host), and each voxel is read and written by exactly one
//! invocation per view, with no floating-point atomics. The page size changes nothing
//! but where a block's voxels lie (tests/tsdf.rs compares pages of 4 blocks with one
//! page, bit for bit). Which
//! pool index (memory slot) a block gets depends on scheduling, so [`Volume::download`]
//! sorts blocks by their coordinates, and the mesh is deterministic.
//!
//! The hash table needs 64-bit buffer atomics (`shaderInt64` and
//! `shaderBufferInt64Atomics`, which lavapipe and the desktop GPUs have); on a device
//! without them integration fails with [`crate::Error::MissingFeature`].
//!
//! The f64 reference of allocation and integration is in [`reference`]; its check
//! (`tsdf` rows of kernel-test) compares the device volume with it.

#[cfg(feature = "dev")]
pub(crate) mod checks;
pub mod integrate;
pub mod marching_tetrahedra;
pub mod reference;
pub mod stream;

use crate::error::{bad_argument, Error, Result};
use crate::geometry::camera::{check_rigid, mat4_from_rows, Intrinsics, ORTHONORMAL_TOLERANCE};
use crate::render::mesh::Mesh;
use crate::tensor::Tensor;

/// Voxels along each side of a block.
pub const BLOCK_SIDE: usize = 8;
/// Voxels in a block.
pub const BLOCK_VOXELS: usize = BLOCK_SIDE * BLOCK_SIDE * BLOCK_SIDE;
/// Bytes of one voxel record on the device.
pub const VOXEL_BYTES: usize = 8;
/// Device bytes of one block's voxels (a page holds whole blocks).
pub const BLOCK_VOXEL_BYTES: usize = BLOCK_VOXELS * VOXEL_BYTES;
/// Device bytes per block of capacity where the table has two slots a block (capacity a
/// power of two): voxels, coordinates, a touched-list entry and two hash slots of a
/// key, a pool index and a stamp.
pub const BLOCK_BYTES: usize = BLOCK_VOXEL_BYTES + 12 + 4 + 2 * (8 + 4 + 4);
/// Quantisation of the stored tsdf (i16).
pub const TSDF_SCALE: f64 = 32767.0;
/// Quantisation of the stored colour (u8).
pub const COLOR_SCALE: f64 = 255.0;

/// One depth view to fuse. Pixel (row i, column j) has its centre at (u, v) = (j, i).
#[derive(Clone, Copy, Debug)]
pub struct DepthView<'a> {
    pub width: usize,
    pub height: usize,
    /// Inverse depth 1/z (m⁻¹), row-major `[height, width]`; 0 = no surface.
    pub idepth: &'a [f32],
    /// Colour in [0, 1], row-major `[height, width]`, if the view has one.
    pub color: Option<&'a [[f32; 3]]>,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Camera-to-world pose, metres, row-major 4×4 (OpenCV camera axes).
    pub world_from_camera: [[f64; 4]; 4],
    /// Pixels further than this (z > max depth, metres) are ignored.
    pub max_depth: Option<f64>,
}

impl DepthView<'_> {
    /// Checks sizes, intrinsics, the pose and the max depth; the message names the field.
    pub fn validate(&self) -> Result<()> {
        let invalid = |m: String| Err(Error::InvalidArgument(format!("tsdf view: {m}")));
        let k = Intrinsics { fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, width: self.width as u32, height: self.height as u32 };
        if let Err(m) = k.validate() {
            return invalid(m);
        }
        let n = self.width * self.height;
        if n > u32::MAX as usize / 4 {
            return invalid(format!("{}×{} pixels are too many", self.width, self.height));
        }
        if self.idepth.len() != n {
            return invalid(format!("idepth has {} values, expected width × height = {n}", self.idepth.len()));
        }
        if let Some(c) = self.color {
            if c.len() != n {
                return invalid(format!("color has {} pixels, expected width × height = {n}", c.len()));
            }
        }
        let rows: Vec<f64> = self.world_from_camera.iter().flatten().copied().collect();
        if let Err(m) = check_rigid(&mat4_from_rows(&rows.try_into().expect("16 entries")), ORTHONORMAL_TOLERANCE) {
            return invalid(format!("world_from_camera: {m}"));
        }
        if let Some(m) = self.max_depth {
            if !(m > 0.0) {
                return invalid(format!("max_depth must be > 0 (or None), got {m}"));
            }
        }
        Ok(())
    }

    /// The smallest inverse depth used (1 / max depth in f32, or 0): the device and the
    /// reference compare each pixel's f32 d with this same f32 value.
    pub fn min_idepth(&self) -> f32 {
        self.max_depth.map_or(0.0, |m| (1.0 / m) as f32)
    }
}

/// One decoded voxel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Voxel {
    /// Truncated signed distance / τ, in [−1, 1] (positive in front of the surface).
    pub tsdf: f32,
    /// Observations averaged (0 = never observed), capped at the volume's max weight.
    pub weight: u32,
    pub color: [f32; 3],
}

impl Voxel {
    /// Decodes the device's 8-byte record (see the module docs).
    pub fn unpack(words: [u32; 2]) -> Voxel {
        let q = (words[0] & 0xFFFF) as u16 as i16;
        let c = |shift: u32| ((words[1] >> shift) & 255) as f32 / COLOR_SCALE as f32;
        Voxel { tsdf: f32::from(q) / TSDF_SCALE as f32, weight: words[0] >> 16, color: [c(0), c(8), c(16)] }
    }
}

/// The allocated blocks of a volume on the host, sorted by block coordinates.
#[derive(Clone, Debug, Default)]
pub struct Blocks {
    pub voxel_size: f32,
    /// Block coordinates; block b holds the voxels 8·b + (0..8) on each axis.
    pub coords: Vec<[i32; 3]>,
    /// `BLOCK_VOXELS` voxels per block, voxel (x, y, z) of a block at x + 8·(y + 8·z).
    pub voxels: Vec<Voxel>,
}

impl Blocks {
    /// Blocks of one volume taken at different times ([`Volume::evict`], then
    /// [`Volume::download`]) as one, sorted by coordinates; none may appear twice.
    pub fn merged(parts: Vec<Blocks>) -> Result<Blocks> {
        let voxel_size = parts.first().map_or(0.0, |b| b.voxel_size);
        let mut all: Vec<([i32; 3], usize, usize)> = parts.iter().enumerate().flat_map(|(k, b)| b.coords.iter().enumerate().map(move |(i, &c)| (c, k, i))).collect();
        all.sort_unstable();
        if let Some(w) = all.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(Error::Internal(format!("tsdf volume: block {:?} was fused twice (reached again after it was evicted)", w[0].0)));
        }
        let voxels = all.iter().flat_map(|&(_, k, i)| parts[k].block(i).iter().copied()).collect();
        Ok(Blocks { voxel_size, coords: all.into_iter().map(|(c, _, _)| c).collect(), voxels })
    }

    /// The voxels of block `b`.
    pub fn block(&self, b: usize) -> &[Voxel] {
        &self.voxels[b * BLOCK_VOXELS..(b + 1) * BLOCK_VOXELS]
    }
}

/// Blocks as the device stores them (two u32 words a voxel, see the module docs), in
/// no particular order: what [`Volume::evict_packed`] takes off the device and
/// [`Volume::restore`] puts back, at the device's 4 KiB a block.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PackedBlocks {
    pub coords: Vec<[i32; 3]>,
    /// `2 · BLOCK_VOXELS` words a block, block b's at `2 · BLOCK_VOXELS · b`.
    pub words: Vec<u32>,
}

/// Words of one packed block.
pub const BLOCK_WORDS: usize = 2 * BLOCK_VOXELS;

impl PackedBlocks {
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Host bytes the blocks' coordinates and voxels take.
    pub fn bytes(&self) -> u64 {
        (self.coords.len() * 12 + self.words.len() * 4) as u64
    }

    pub fn block_words(&self, b: usize) -> &[u32] {
        &self.words[b * BLOCK_WORDS..(b + 1) * BLOCK_WORDS]
    }

    pub fn push(&mut self, coord: [i32; 3], words: &[u32]) {
        self.coords.push(coord);
        self.words.extend_from_slice(words);
    }

    pub fn append(&mut self, other: PackedBlocks) {
        self.coords.extend(other.coords);
        self.words.extend(other.words);
    }

    /// Moves the blocks `pick` chooses out, into blocks of their own (the rest keep
    /// their order).
    pub fn split_off(&mut self, pick: impl Fn([i32; 3]) -> bool) -> PackedBlocks {
        let out = self.picked(&pick);
        *self = self.picked(|c| !pick(c));
        out
    }

    /// A copy of the blocks `pick` chooses, in their order.
    pub fn picked(&self, pick: impl Fn([i32; 3]) -> bool) -> PackedBlocks {
        let mut out = PackedBlocks::default();
        for (b, &c) in self.coords.iter().enumerate().filter(|(_, &c)| pick(c)) {
            out.push(c, self.block_words(b));
        }
        out
    }

    /// The blocks decoded and sorted by coordinates.
    pub fn decode(&self, voxel_size: f32) -> Blocks {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by_key(|&b| self.coords[b]);
        let coords = order.iter().map(|&b| self.coords[b]).collect();
        let voxels = order.iter().flat_map(|&b| self.block_words(b).chunks_exact(2).map(|w| Voxel::unpack([w[0], w[1]]))).collect();
        Blocks { voxel_size, coords, voxels }
    }
}

/// A sparse TSDF volume on the device: a hash table of blocks and a pool of 8×8×8
/// voxel blocks in pages (see the module docs for the layout).
pub struct Volume {
    voxel_size: f32,
    truncation: f32,
    max_weight: u32,
    /// Blocks a full page holds (a power of two).
    page_blocks: usize,
    /// Blocks the pool holds: one page of a power of two ≤ `page_blocks` blocks, or
    /// whole pages.
    capacity: usize,
    /// Blocks allocated (≤ capacity).
    blocks: usize,
    /// The stamp of the last allocation pass.
    stamp: u32,
    /// Blocks the last integrated view reached.
    touched_blocks: usize,
    table: integrate::Table,
    /// `[3 · capacity]` i32.
    coords: Tensor,
    /// `[capacity]`: the table slots of the blocks the last allocation pass reached.
    touched: Tensor,
    /// Page k holds the voxels of blocks k · page_blocks + (0..page_blocks),
    /// `[2 · 512 · page blocks]` each.
    pages: Vec<Tensor>,
    /// `[4]`: blocks, overflow flag, touched blocks.
    counter: Tensor,
}

impl Volume {
    /// Blocks the pool holds at first (4 MiB).
    pub const INITIAL_CAPACITY: usize = 1024;
    /// Default cap of the running average's weight.
    pub const DEFAULT_MAX_WEIGHT: u32 = 255;
    /// Blocks a page holds at most by default (128 MiB of voxels).
    pub const MAX_PAGE_BLOCKS: usize = 32768;

    /// An empty volume of voxels of `voxel_size` metres with truncation `truncation`
    /// metres (τ ≥ voxel size).
    pub fn new(ctx: &crate::Context, voxel_size: f32, truncation: f32) -> Result<Volume> {
        Volume::with_capacity(ctx, voxel_size, truncation, Volume::INITIAL_CAPACITY)
    }

    pub fn voxel_size(&self) -> f32 {
        self.voxel_size
    }

    pub fn truncation(&self) -> f32 {
        self.truncation
    }

    pub fn max_weight(&self) -> u32 {
        self.max_weight
    }

    /// Caps the running average's weight (1 ..= 65535; default 255): with a cap of W an
    /// observation moves the average by at least 1/(W + 1) of its difference.
    pub fn set_max_weight(&mut self, max_weight: u32) -> Result<()> {
        if !(1..=65535).contains(&max_weight) {
            return Err(bad_argument("--max-weight", "1..=65535", max_weight.to_string()));
        }
        self.max_weight = max_weight;
        Ok(())
    }

    /// Blocks allocated so far.
    pub fn block_count(&self) -> usize {
        self.blocks
    }

    /// Blocks the pool holds before it next grows.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Blocks the last [`Volume::integrate`] reached (and integrated).
    pub fn touched_blocks(&self) -> usize {
        self.touched_blocks
    }

    /// Blocks a full page of the pool holds.
    pub fn page_blocks(&self) -> usize {
        self.page_blocks
    }

    /// Pages (voxel buffers) of the pool.
    pub fn page_count(&self) -> usize {
        self.pages.len()
    }

    /// Slots of the hash table (a power of two ≥ 2 · capacity).
    pub fn table_slots(&self) -> usize {
        self.table.slots()
    }

    /// Device memory the volume holds: voxel pages, coordinates, touched list, hash
    /// table (keys, pool indices, stamps), counter. (A view's depth, colour and sorted
    /// touched list live only while it is integrated.)
    pub fn device_bytes(&self) -> u64 {
        let fixed = [&self.coords, &self.touched, &self.counter].into_iter().chain(self.table.tensors());
        fixed.chain(&self.pages).map(|t| t.bytes()).sum()
    }

    /// The allocated blocks, downloaded and sorted by block coordinates.
    pub fn download(&self) -> Result<Blocks> {
        Ok(self.download_packed()?.decode(self.voxel_size))
    }

    /// The allocated blocks as the device stores them, in pool order.
    pub fn download_packed(&self) -> Result<PackedBlocks> {
        let mut out = PackedBlocks::default();
        if self.blocks == 0 {
            return Ok(out);
        }
        let coords = self.coords.download_u32()?;
        let pages = self.pages.iter().map(|p| p.download_u32()).collect::<Result<Vec<_>>>()?;
        out.coords = (0..self.blocks).map(|b| [coords[3 * b] as i32, coords[3 * b + 1] as i32, coords[3 * b + 2] as i32]).collect();
        out.words.reserve(self.blocks * BLOCK_WORDS);
        for b in 0..self.blocks {
            let (page, at) = (b / self.page_blocks, b % self.page_blocks);
            out.words.extend_from_slice(&pages[page][at * BLOCK_WORDS..(at + 1) * BLOCK_WORDS]);
        }
        Ok(out)
    }

    /// The zero level set of the volume with vertex colours (marching tetrahedra on
    /// the downloaded blocks, see [`marching_tetrahedra`]).
    pub fn extract_mesh(&self) -> Result<Mesh> {
        Ok(marching_tetrahedra::marching_tetrahedra(&self.download()?))
    }
}

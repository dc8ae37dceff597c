//! The surface of a volume meshed while it is fused: blocks that leave the device for
//! good are meshed as soon as every block their cubes read is final, and the triangles
//! go straight to a PLY file ([`PlyStream`]), so the host holds only the blocks along
//! the border between what is meshed and what is not, never the whole volume.
//!
//! A cube of marching tetrahedra belongs to the block of its lowest corner and reads
//! that block and its neighbours at +x, +y, +z and their diagonals; a block is meshed
//! once those are all *final*: evicted, or never to be allocated (no later view reaches
//! them). A block (and the welded vertices on edges that start in it) is let go once it
//! is meshed and so is every block whose cubes read it (its neighbours at −x, −y, −z
//! and their diagonals), or those are final and hold nothing. The vertices, triangles
//! and their orientation are those [`marching_tetrahedra`](super::marching_tetrahedra)
//! gives for the whole volume at once, in another order (tests/tsdf.rs compares them).

use super::marching_tetrahedra::Mesher;
use super::{PackedBlocks, Voxel};
use crate::error::{Error, Result};
use crate::render::ply_write::PlyStream;
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// Offsets of the neighbours whose voxels a block's cubes read (itself excluded).
const READ: [[i32; 3]; 7] = [[1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]];

/// An evicted block not let go yet.
struct Held {
    voxels: Vec<Voxel>,
    meshed: bool,
}

/// A volume's surface streamed into a PLY file as its blocks become final.
pub struct SurfaceStream {
    mesher: Mesher,
    held: HashMap<[i32; 3], Held>,
    /// Every block taken in (12 bytes a block beside the 4 KiB it had): a block reached
    /// again after it was meshed is refused, not meshed twice.
    taken: HashSet<[i32; 3]>,
    out: PlyStream,
    /// The most blocks held at once.
    most_held: usize,
}

fn offset(c: [i32; 3], o: [i32; 3], sign: i32) -> [i32; 3] {
    [c[0] + sign * o[0], c[1] + sign * o[1], c[2] + sign * o[2]]
}

impl SurfaceStream {
    /// A stream of the surface of voxels of `voxel_size` metres into `path` (written at
    /// [`finish`](Self::finish)).
    pub fn create(path: &Path, voxel_size: f32) -> Result<SurfaceStream> {
        Ok(SurfaceStream { mesher: Mesher::new(voxel_size), held: HashMap::new(), taken: HashSet::new(), out: PlyStream::mesh(path)?, most_held: 0 })
    }

    /// The most blocks held on the host at once (4 KiB of voxels each, decoded 10 KiB).
    pub fn most_held(&self) -> usize {
        self.most_held
    }

    /// Takes blocks that will never change again, and meshes what is ready.
    /// `is_final(c)` says whether block c (allocated or not) is final: none of the
    /// views still to come reaches it. It must hold for every block given, now and in
    /// later calls, and for every block it held for before; every final block still
    /// allocated must be among those given (the ones not given are taken as never
    /// allocated). A block given twice is an error (it was reached again after it was
    /// evicted).
    pub fn take(&mut self, blocks: PackedBlocks, is_final: impl Fn([i32; 3]) -> bool) -> Result<()> {
        let mut fresh = HashSet::with_capacity(blocks.len());
        if let Some(c) = blocks.coords.iter().find(|&&c| self.taken.contains(&c) || !fresh.insert(c)) {
            return Err(Error::InvalidArgument(format!("tsdf volume: block {c:?} was fused twice (reached again after it was evicted)")));
        }
        self.taken.extend(fresh);
        for (b, &c) in blocks.coords.iter().enumerate() {
            let voxels = blocks.block_words(b).chunks_exact(2).map(|w| Voxel::unpack([w[0], w[1]])).collect();
            self.held.insert(c, Held { voxels, meshed: false });
        }
        self.most_held = self.most_held.max(self.held.len());
        // Sorted, so that the file's order does not depend on the hash map's.
        let mut ready: Vec<[i32; 3]> = self.held.iter().filter(|(&c, h)| !h.meshed && READ.iter().all(|&o| is_final(offset(c, o, 1)))).map(|(&c, _)| c).collect();
        ready.sort_unstable();
        for &c in &ready {
            let held = &self.held;
            self.mesher.mesh_block(c, |n| held.get(&n).map(|h| &h.voxels[..]), &mut self.out)?;
            self.held.get_mut(&c).expect("a held block").meshed = true;
        }
        // A block no cube still to mesh reads: those that read it are meshed, or final
        // and never allocated (a final block not held is meshed and let go, or empty).
        let done = |m: [i32; 3]| is_final(m) && self.held.get(&m).is_none_or(|h| h.meshed);
        let gone: Vec<[i32; 3]> = self.held.iter().filter(|(&c, h)| h.meshed && READ.iter().all(|&o| done(offset(c, o, -1)))).map(|(&c, _)| c).collect();
        for c in gone {
            self.held.remove(&c);
            self.mesher.forget(c);
        }
        Ok(())
    }

    /// Meshes the `rest` of the volume (the blocks never evicted) and writes the file;
    /// its vertices and triangles. A volume without a surface is not written
    /// (`Ok((_, 0))`).
    pub fn finish(mut self, rest: PackedBlocks) -> Result<(usize, usize)> {
        self.take(rest, |_| true)?;
        debug_assert!(self.held.is_empty(), "every block is meshed and let go once all are final");
        let counts = (self.out.vertex_count(), self.out.triangle_count());
        if counts.1 > 0 {
            self.out.finish()?;
        }
        Ok(counts)
    }
}

//! Surface extraction on the host: **marching tetrahedra** (not marching cubes) over
//! the downloaded blocks.
//!
//! Each cube of eight neighbouring voxel centres (its lowest corner owns it, so every
//! cube is visited once, also where it straddles blocks: the corners are looked up in
//! the neighbouring blocks) is split into six tetrahedra around its diagonal (Kuhn /
//! Freudenthal split). The split is the same in every cube, so two cubes split their
//! shared face along the same diagonal and the tetrahedra are one conforming
//! triangulation of the lattice: the zero level set, linear in each tetrahedron, has no
//! cracks and no ambiguous cases, and a closed, fully observed surface gives a closed
//! mesh (every edge shared by exactly two triangles). Cubes with an unobserved corner
//! (weight 0, or in a block not allocated) are skipped, which leaves the surface open
//! there. Vertices are welded by the lattice edge they lie on, so the mesh is indexed
//! with shared vertices; colours are interpolated like positions. Triangles face the
//! positive side (free space, towards the cameras). The output depends only on the
//! blocks (sorted by coordinates), so it is deterministic.

use super::{Blocks, Voxel, BLOCK_SIDE, BLOCK_VOXELS};
use crate::error::Result;
use crate::render::mesh::Mesh;
use std::collections::HashMap;

/// Cube corner c is at offset (c & 1, (c >> 1) & 1, (c >> 2) & 1). The tetrahedra are
/// the paths 0 → e_a → e_a + e_b → 7 over the permutations (a, b, ·) of the axes.
const TETRAHEDRA: [[usize; 4]; 6] = [[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]];

fn corner_offset(c: usize) -> [i32; 3] {
    [(c & 1) as i32, ((c >> 1) & 1) as i32, ((c >> 2) & 1) as i32]
}

/// A lattice edge between two voxels (global voxel coordinates, smaller first).
type EdgeKey = ([i32; 3], [i32; 3]);

/// Where [`Mesher`] puts the surface: vertices (each given once, numbered in order from
/// 0) and triangles of those numbers.
pub trait MeshSink {
    /// Appends a vertex and returns its number.
    fn vertex(&mut self, position: [f32; 3], color: [f32; 3]) -> Result<u32>;
    fn triangle(&mut self, t: [u32; 3]) -> Result<()>;
}

impl MeshSink for Mesh {
    fn vertex(&mut self, position: [f32; 3], color: [f32; 3]) -> Result<u32> {
        self.positions.push(position);
        self.colors.push(color);
        Ok(self.positions.len() as u32 - 1)
    }

    fn triangle(&mut self, t: [u32; 3]) -> Result<()> {
        self.triangles.push(t);
        Ok(())
    }
}

/// A vertex already given to the sink: its number, and its position (which orients the
/// triangles that use it).
#[derive(Clone, Copy)]
struct Welded {
    index: u32,
    position: [f32; 3],
}

/// Marching tetrahedra block by block ([`Mesher::mesh_block`]), welding vertices by the
/// lattice edge they lie on. The welded vertices are kept by the block of their edge's
/// smaller end, so that a caller that meshes a volume in pieces can let go of those no
/// cube still to be meshed can reach ([`Mesher::forget`]).
pub struct Mesher {
    voxel_size: f32,
    vertices: HashMap<[i32; 3], HashMap<EdgeKey, Welded>>,
}

/// The block of voxel `g` (global voxel coordinates).
fn block_of(g: [i32; 3]) -> [i32; 3] {
    g.map(|v| v.div_euclid(BLOCK_SIDE as i32))
}

impl Mesher {
    pub fn new(voxel_size: f32) -> Mesher {
        Mesher { voxel_size, vertices: HashMap::new() }
    }

    fn centre(&self, g: [i32; 3]) -> [f32; 3] {
        g.map(|v| (v as f32 + 0.5) * self.voxel_size)
    }

    /// Lets go of the vertices on edges whose smaller end is in block `coord`: the
    /// cubes that contain such an edge are owned by that block and its neighbours at
    /// −x, −y, −z and their diagonals, and the caller has meshed them all (or knows
    /// they hold no surface).
    pub fn forget(&mut self, coord: [i32; 3]) {
        self.vertices.remove(&coord);
    }

    /// The vertex on the edge between voxels `a` and `b` (values of opposite signs).
    fn vertex(&mut self, sink: &mut dyn MeshSink, (ga, va): ([i32; 3], &Voxel), (gb, vb): ([i32; 3], &Voxel)) -> Result<Welded> {
        // Interpolated from the smaller end, so that every tetrahedron sharing the edge
        // computes the same bits.
        let ((ga, va), (gb, vb)) = if ga < gb { ((ga, va), (gb, vb)) } else { ((gb, vb), (ga, va)) };
        let key = (ga, gb);
        if let Some(&w) = self.vertices.get(&block_of(ga)).and_then(|m| m.get(&key)) {
            return Ok(w);
        }
        let t = va.tsdf / (va.tsdf - vb.tsdf);
        let (pa, pb) = (self.centre(ga), self.centre(gb));
        let lerp = |a: f32, b: f32| a + t * (b - a);
        let position = std::array::from_fn(|k| lerp(pa[k], pb[k]));
        let index = sink.vertex(position, std::array::from_fn(|k| lerp(va.color[k], vb.color[k]).clamp(0.0, 1.0)))?;
        let w = Welded { index, position };
        self.vertices.entry(block_of(ga)).or_default().insert(key, w);
        Ok(w)
    }

    /// A triangle facing along `outward`.
    fn triangle(sink: &mut dyn MeshSink, v: [Welded; 3], outward: [f32; 3]) -> Result<()> {
        let p = v.map(|w| w.position);
        let mut t = v.map(|w| w.index);
        let (e1, e2) = (sub(p[1], p[0]), sub(p[2], p[0]));
        let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
        if n[0] * outward[0] + n[1] * outward[1] + n[2] * outward[2] < 0.0 {
            t.swap(1, 2);
        }
        sink.triangle(t)
    }

    /// The level set within one tetrahedron of corners (global coordinates, voxel).
    fn tetrahedron(&mut self, sink: &mut dyn MeshSink, corners: [([i32; 3], &Voxel); 4]) -> Result<()> {
        let (inside, outside): (Vec<_>, Vec<_>) = corners.iter().copied().partition(|(_, v)| v.tsdf < 0.0);
        if inside.is_empty() || outside.is_empty() {
            return Ok(());
        }
        let mean = |s: &[([i32; 3], &Voxel)]| -> [f32; 3] {
            let mut m = [0.0; 3];
            for (g, _) in s {
                for k in 0..3 {
                    m[k] += g[k] as f32 / s.len() as f32;
                }
            }
            m
        };
        let outward = sub(mean(&outside), mean(&inside));
        match (inside.len(), outside.len()) {
            (1, 3) | (3, 1) => {
                let (lone, rest) = if inside.len() == 1 { (inside[0], &outside) } else { (outside[0], &inside) };
                let t = [self.vertex(sink, lone, rest[0])?, self.vertex(sink, lone, rest[1])?, self.vertex(sink, lone, rest[2])?];
                Self::triangle(sink, t, outward)
            }
            _ => {
                let (a, b, c, d) = (inside[0], inside[1], outside[0], outside[1]);
                let q = [self.vertex(sink, a, c)?, self.vertex(sink, a, d)?, self.vertex(sink, b, d)?, self.vertex(sink, b, c)?];
                Self::triangle(sink, [q[0], q[1], q[2]], outward)?;
                Self::triangle(sink, [q[0], q[2], q[3]], outward)
            }
        }
    }

    /// The cubes block `coord` owns (those whose lowest corner is one of its voxels),
    /// into `sink`. `block(c)` gives the voxels of block c where it is allocated: this
    /// block's and those of its neighbours at +x, +y, +z and their diagonals are read.
    pub fn mesh_block<'a>(&mut self, coord: [i32; 3], block: impl Fn([i32; 3]) -> Option<&'a [Voxel]>, sink: &mut dyn MeshSink) -> Result<()> {
        let side = BLOCK_SIDE as i32;
        // The block and its neighbours at +x, +y, +z and the diagonals, by corner offset.
        let neighbours: [Option<&[Voxel]>; 8] = std::array::from_fn(|n| block(add(coord, corner_offset(n))));
        let Some(own) = neighbours[0] else { return Ok(()) };
        for l in 0..BLOCK_VOXELS {
            let local = [(l % BLOCK_SIDE) as i32, (l / BLOCK_SIDE % BLOCK_SIDE) as i32, (l / (BLOCK_SIDE * BLOCK_SIDE)) as i32];
            if own[l].weight == 0 {
                continue;
            }
            let mut corners: [([i32; 3], &Voxel); 8] = [([0; 3], &own[l]); 8];
            let mut observed = true;
            for (c, corner) in corners.iter_mut().enumerate() {
                let at = add(local, corner_offset(c));
                let which = usize::from(at[0] == side) | usize::from(at[1] == side) << 1 | usize::from(at[2] == side) << 2;
                let Some(block) = neighbours[which] else {
                    observed = false;
                    break;
                };
                let w = at.map(|v| (v % side) as usize);
                let voxel = &block[w[0] + BLOCK_SIDE * (w[1] + BLOCK_SIDE * w[2])];
                if voxel.weight == 0 {
                    observed = false;
                    break;
                }
                *corner = (std::array::from_fn(|k| coord[k] * side + at[k]), voxel);
            }
            if !observed {
                continue;
            }
            let negative = corners.iter().filter(|(_, v)| v.tsdf < 0.0).count();
            if negative == 0 || negative == 8 {
                continue;
            }
            for tet in TETRAHEDRA {
                self.tetrahedron(sink, tet.map(|c| corners[c]))?;
            }
        }
        Ok(())
    }
}

fn add(a: [i32; 3], b: [i32; 3]) -> [i32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The zero level set of `blocks` as an indexed mesh with vertex colours (may be
/// empty: no triangles where nothing crosses zero).
pub fn marching_tetrahedra(blocks: &Blocks) -> Mesh {
    let index: HashMap<[i32; 3], usize> = blocks.coords.iter().enumerate().map(|(b, &c)| (c, b)).collect();
    let mut mesh = Mesh { positions: Vec::new(), colors: Vec::new(), triangles: Vec::new() };
    let mut mesher = Mesher::new(blocks.voxel_size);
    for &coord in &blocks.coords {
        mesher.mesh_block(coord, |c| index.get(&c).map(|&b| blocks.block(b)), &mut mesh).expect("a mesh in memory takes every vertex");
    }
    mesh
}

/// Edges (vertex pairs) of `mesh` not shared by exactly two triangles: empty for a
/// closed mesh.
pub fn open_edges(mesh: &Mesh) -> Vec<(u32, u32)> {
    let mut count: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut open: Vec<(u32, u32)> = count.into_iter().filter(|&(_, n)| n != 2).map(|(e, _)| e).collect();
    open.sort_unstable();
    open
}

/// Total triangle area of `mesh` (m²).
pub fn area(mesh: &Mesh) -> f64 {
    mesh.triangles
        .iter()
        .map(|t| {
            let p = t.map(|i| mesh.positions[i as usize].map(f64::from));
            let (e1, e2) = ([p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]], [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]]);
            let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
            0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blocks `coords` with voxel values from `f(global voxel)`, all observed.
    fn blocks(voxel_size: f32, coords: &[[i32; 3]], mut f: impl FnMut([i32; 3]) -> f32) -> Blocks {
        let mut out = Blocks { voxel_size, coords: coords.to_vec(), voxels: Vec::new() };
        for c in coords {
            for l in 0..BLOCK_VOXELS {
                let g = [c[0] * 8 + (l % 8) as i32, c[1] * 8 + (l / 8 % 8) as i32, c[2] * 8 + (l / 64) as i32];
                out.voxels.push(Voxel { tsdf: f(g), weight: 1, color: [0.5; 3] });
            }
        }
        out
    }

    #[test]
    fn random_signs_inside_a_positive_border_give_a_closed_mesh() {
        // Every ambiguous face and cube configuration occurs; the level set is enclosed
        // by the border, across the two blocks' shared face.
        let mut s = 12345u64;
        let b = blocks(0.1, &[[0, 0, 0], [1, 0, 0]], |g| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let border = g[0] == 0 || g[0] == 15 || g[1] == 0 || g[1] == 7 || g[2] == 0 || g[2] == 7;
            if border { 1.0 } else { ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0 }
        });
        let mesh = marching_tetrahedra(&b);
        assert!(mesh.triangles.len() > 1000, "{} triangles", mesh.triangles.len());
        assert_eq!(open_edges(&mesh), Vec::<(u32, u32)>::new());
        // Welded: every vertex is used by several triangles.
        assert!(mesh.positions.len() < mesh.triangles.len());
        assert_eq!(marching_tetrahedra(&b).positions, mesh.positions, "deterministic");
    }

    #[test]
    fn an_exact_sphere_distance_gives_a_closed_sphere_and_an_unobserved_block_opens_it() {
        let (voxel, r) = (0.05f32, 0.3f32);
        let coords: Vec<[i32; 3]> = (0..8).map(|c| [-(c & 1), -((c >> 1) & 1), -((c >> 2) & 1)]).collect();
        let f = |g: [i32; 3]| {
            let p = g.map(|v| (v as f32 + 0.5) * voxel);
            ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - r) / (3.0 * voxel)
        };
        let mesh = marching_tetrahedra(&blocks(voxel, &coords, f));
        assert!(open_edges(&mesh).is_empty());
        for p in &mesh.positions {
            let e = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - r;
            assert!(e.abs() < 0.1 * voxel, "vertex {p:?} is {e} m off");
        }
        let a = area(&mesh) / (4.0 * std::f64::consts::PI * f64::from(r * r));
        assert!((a - 1.0).abs() < 0.03, "area ratio {a}");
        // Without one octant's block the surface is open at its border.
        let mesh = marching_tetrahedra(&blocks(voxel, &coords[1..], f));
        assert!(!open_edges(&mesh).is_empty());
    }
}

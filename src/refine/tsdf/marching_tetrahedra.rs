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

struct Builder {
    voxel_size: f32,
    mesh: Mesh,
    vertices: HashMap<EdgeKey, u32>,
}

impl Builder {
    fn centre(&self, g: [i32; 3]) -> [f32; 3] {
        g.map(|v| (v as f32 + 0.5) * self.voxel_size)
    }

    /// The vertex on the edge between voxels `a` and `b` (values of opposite signs).
    fn vertex(&mut self, (ga, va): ([i32; 3], &Voxel), (gb, vb): ([i32; 3], &Voxel)) -> u32 {
        let key = if ga < gb { (ga, gb) } else { (gb, ga) };
        if let Some(&i) = self.vertices.get(&key) {
            return i;
        }
        // Interpolated from the smaller end, so that both tetrahedra sharing the edge
        // compute the same bits.
        let ((ga, va), (gb, vb)) = if ga < gb { ((ga, va), (gb, vb)) } else { ((gb, vb), (ga, va)) };
        let t = va.tsdf / (va.tsdf - vb.tsdf);
        let (pa, pb) = (self.centre(ga), self.centre(gb));
        let lerp = |a: f32, b: f32| a + t * (b - a);
        let index = self.mesh.positions.len() as u32;
        self.mesh.positions.push(std::array::from_fn(|k| lerp(pa[k], pb[k])));
        self.mesh.colors.push(std::array::from_fn(|k| lerp(va.color[k], vb.color[k]).clamp(0.0, 1.0)));
        self.vertices.insert(key, index);
        index
    }

    /// A triangle facing along `outward`.
    fn triangle(&mut self, mut t: [u32; 3], outward: [f32; 3]) {
        let p = t.map(|i| self.mesh.positions[i as usize]);
        let (e1, e2) = (sub(p[1], p[0]), sub(p[2], p[0]));
        let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
        if n[0] * outward[0] + n[1] * outward[1] + n[2] * outward[2] < 0.0 {
            t.swap(1, 2);
        }
        self.mesh.triangles.push(t);
    }

    /// The level set within one tetrahedron of corners (global coordinates, voxel).
    fn tetrahedron(&mut self, corners: [([i32; 3], &Voxel); 4]) {
        let (inside, outside): (Vec<_>, Vec<_>) = corners.iter().copied().partition(|(_, v)| v.tsdf < 0.0);
        if inside.is_empty() || outside.is_empty() {
            return;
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
                let t = [self.vertex(lone, rest[0]), self.vertex(lone, rest[1]), self.vertex(lone, rest[2])];
                self.triangle(t, outward);
            }
            _ => {
                let (a, b, c, d) = (inside[0], inside[1], outside[0], outside[1]);
                let q = [self.vertex(a, c), self.vertex(a, d), self.vertex(b, d), self.vertex(b, c)];
                self.triangle([q[0], q[1], q[2]], outward);
                self.triangle([q[0], q[2], q[3]], outward);
            }
        }
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The zero level set of `blocks` as an indexed mesh with vertex colours (may be
/// empty: no triangles where nothing crosses zero).
pub fn marching_tetrahedra(blocks: &Blocks) -> Mesh {
    let index: HashMap<[i32; 3], usize> = blocks.coords.iter().enumerate().map(|(b, &c)| (c, b)).collect();
    let mut builder = Builder { voxel_size: blocks.voxel_size, mesh: Mesh { positions: Vec::new(), colors: Vec::new(), triangles: Vec::new() }, vertices: HashMap::new() };
    let side = BLOCK_SIDE as i32;
    for (b, &coord) in blocks.coords.iter().enumerate() {
        // The block and its neighbours at +x, +y, +z and the diagonals, by corner offset.
        let neighbours: [Option<&[Voxel]>; 8] = std::array::from_fn(|n| {
            let o = corner_offset(n);
            index.get(&[coord[0] + o[0], coord[1] + o[1], coord[2] + o[2]]).map(|&nb| blocks.block(nb))
        });
        let own = blocks.block(b);
        for l in 0..BLOCK_VOXELS {
            let local = [(l % BLOCK_SIDE) as i32, (l / BLOCK_SIDE % BLOCK_SIDE) as i32, (l / (BLOCK_SIDE * BLOCK_SIDE)) as i32];
            if own[l].weight == 0 {
                continue;
            }
            let mut corners: [([i32; 3], &Voxel); 8] = [([0; 3], &own[l]); 8];
            let mut observed = true;
            for (c, corner) in corners.iter_mut().enumerate() {
                let o = corner_offset(c);
                let at = [local[0] + o[0], local[1] + o[1], local[2] + o[2]];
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
                builder.tetrahedron(tet.map(|c| corners[c]));
            }
        }
    }
    builder.mesh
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

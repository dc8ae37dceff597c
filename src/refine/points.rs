//! Depth views back to world points: every pixel with a surface (d > 0, z = 1/d within
//! the view's max depth) back-projected to x = P·(z·K⁻¹(u, v, 1)) with its colour and
//! its normal (the rendered camera-frame normal rotated into the world), then
//! voxel-downsampled: one point per occupied voxel, the mean of the points that fell
//! in it (the normal re-normalised). Memory grows with the occupied voxels, not with
//! the views; `refine` takes the voxels no later view reaches out as it goes
//! ([`PointCloud::take_points`]) and streams them to the file, so the host holds those
//! near the trajectory's current stretch.

use super::tsdf::{DepthView, BLOCK_SIDE};
use crate::error::{bad_argument, mismatch, Result};
use crate::render::ply_write::PlyStream;
use std::collections::HashMap;
use std::path::Path;

#[derive(Clone, Copy, Default)]
struct Cell {
    position: [f64; 3],
    color: [f64; 3],
    normal: [f64; 3],
    count: u64,
}

/// A voxel-downsampled point cloud with colours and normals.
pub struct PointCloud {
    voxel: f64,
    /// The occupied voxels by the block of 8×8×8 voxels they lie in (the TSDF's blocks
    /// at the same voxel size: block b holds the voxels 8·b + (0..8) on each axis), so
    /// that a block's points leave together.
    blocks: HashMap<[i64; 3], HashMap<[i64; 3], Cell>>,
    /// Occupied voxels held, and taken out.
    held: usize,
    taken: usize,
}

/// Points of a cloud, sorted by voxel (deterministic whatever the order of views).
pub struct Points {
    pub positions: Vec<[f32; 3]>,
    pub colors: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
}

impl PointCloud {
    /// An empty cloud downsampled at `voxel` metres.
    pub fn new(voxel: f64) -> Result<PointCloud> {
        if !(voxel.is_finite() && voxel > 0.0) {
            return Err(bad_argument("--voxel", "> 0 and finite (metres)", voxel.to_string()));
        }
        Ok(PointCloud { voxel, blocks: HashMap::new(), held: 0, taken: 0 })
    }

    /// Occupied voxels so far (held and taken out).
    pub fn len(&self) -> usize {
        self.held + self.taken
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Adds the surface points of `view`; `normals` are camera-frame unit normals per
    /// pixel (row-major), if the view has them.
    pub fn add_view(&mut self, view: &DepthView<'_>, normals: Option<&[[f32; 3]]>) -> Result<()> {
        view.validate()?;
        if normals.is_some_and(|n| n.len() != view.idepth.len()) {
            return Err(mismatch("point cloud", "number of normals", format!("one a pixel, {}", view.idepth.len()), normals.map_or(0, <[_]>::len)));
        }
        let p = &view.world_from_camera;
        let max_depth = view.max_depth.unwrap_or(f64::INFINITY);
        for (i, &d) in view.idepth.iter().enumerate() {
            let z = 1.0 / f64::from(d);
            if !(d > 0.0 && z <= max_depth) {
                continue;
            }
            let (u, v) = ((i % view.width) as f64, (i / view.width) as f64);
            let c = [z * (u - view.cx) / view.fx, z * (v - view.cy) / view.fy, z];
            let world: [f64; 3] = std::array::from_fn(|r| p[r][0] * c[0] + p[r][1] * c[1] + p[r][2] * c[2] + p[r][3]);
            if !world.iter().all(|x| x.is_finite()) {
                continue;
            }
            let key = world.map(|x| (x / self.voxel).floor() as i64);
            let block = self.blocks.entry(key.map(|k| k.div_euclid(BLOCK_SIDE as i64))).or_default();
            let cell = block.entry(key).or_insert_with(|| {
                self.held += 1;
                Cell::default()
            });
            let color = view.color.map_or([0.5; 3], |c| c[i]);
            let n = normals.map_or([0.0; 3], |n| n[i]);
            for k in 0..3 {
                cell.position[k] += world[k];
                cell.color[k] += f64::from(color[k]);
                cell.normal[k] += (0..3).map(|c| p[k][c] * f64::from(n[c])).sum::<f64>();
            }
            cell.count += 1;
        }
        Ok(())
    }

    /// Every point still held (none taken out), sorted by voxel: the cloud of the Python
    /// module's `PointCloud`, which never streams.
    pub fn points(&self) -> Points {
        let mut cells: Vec<(&[i64; 3], &Cell)> = self.blocks.values().flatten().collect();
        cells.sort_unstable_by_key(|&(key, _)| *key);
        Points::averaged(cells.into_iter().map(|(_, cell)| cell))
    }

    /// [`PointCloud::points`] as a PLY file, written atomically.
    pub fn write_ply(&self, path: &Path) -> Result<()> {
        let p = self.points();
        crate::render::write_point_cloud_ply(path, &p.positions, &p.colors, Some(&p.normals))
    }

    /// Takes out the points of the blocks `pick` chooses (by block coordinates, as the
    /// TSDF's), sorted by voxel.
    pub fn take_points(&mut self, pick: impl Fn([i32; 3]) -> bool) -> Points {
        let chosen: Vec<[i64; 3]> = self.blocks.keys().filter(|b| pick(b.map(|v| v as i32))).copied().collect();
        let mut cells: Vec<([i64; 3], Cell)> = chosen.iter().flat_map(|b| self.blocks.remove(b).unwrap_or_default()).collect();
        cells.sort_unstable_by_key(|&(key, _)| key);
        (self.held, self.taken) = (self.held - cells.len(), self.taken + cells.len());
        Points::averaged(cells.iter().map(|(_, cell)| cell))
    }
}

impl Points {
    /// Each voxel's point: the means of what fell in it, its normal made unit.
    fn averaged<'a>(cells: impl ExactSizeIterator<Item = &'a Cell>) -> Points {
        let mut out = Points { positions: Vec::with_capacity(cells.len()), colors: Vec::with_capacity(cells.len()), normals: Vec::with_capacity(cells.len()) };
        for cell in cells {
            let mean = |v: [f64; 3]| v.map(|x| (x / cell.count as f64) as f32);
            let length = cell.normal.iter().map(|x| x * x).sum::<f64>().sqrt();
            out.positions.push(mean(cell.position));
            out.colors.push(mean(cell.color).map(|c| c.clamp(0.0, 1.0)));
            out.normals.push(if length > 0.0 { cell.normal.map(|x| (x / length) as f32) } else { [0.0; 3] });
        }
        out
    }

    /// Appends the points to a point-cloud stream.
    pub fn write_to(&self, out: &mut PlyStream) -> Result<()> {
        for ((p, n), c) in self.positions.iter().zip(&self.normals).zip(&self.colors) {
            out.point(*p, *n, *c)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view<'a>(idepth: &'a [f32], color: &'a [[f32; 3]], pose: [[f64; 4]; 4]) -> DepthView<'a> {
        DepthView { width: 4, height: 2, idepth, color: Some(color), fx: 2.0, fy: 2.0, cx: 1.5, cy: 0.5, world_from_camera: pose, max_depth: Some(10.0) }
    }

    #[test]
    fn back_projects_into_the_world_and_averages_per_voxel() {
        // A camera at (1, 2, 3) looking along the world's +z: pixel (0, 0) at depth 2.
        let pose = [[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]];
        let mut idepth = [0.0f32; 8];
        idepth[0] = 0.5;
        idepth[7] = 0.01; // 100 m: beyond the max depth
        let color = [[0.2, 0.4, 0.6]; 8];
        let normals = [[0.0, 0.0, -1.0]; 8];
        let mut cloud = PointCloud::new(0.5).unwrap();
        cloud.add_view(&view(&idepth, &color, pose), Some(&normals)).unwrap();
        cloud.add_view(&view(&idepth, &color, pose), Some(&normals)).unwrap();
        let held = cloud.points();
        let p = cloud.take_points(|_| true);
        assert_eq!(p.positions.len(), 1);
        assert_eq!((held.positions, held.colors, held.normals), (p.positions.clone(), p.colors.clone(), p.normals.clone()), "what is held is what is taken");
        // u = 0, v = 0: x = 2·(0 − 1.5)/2 = −1.5, y = 2·(0 − 0.5)/2 = −0.5.
        assert_eq!(p.positions[0], [-0.5, 1.5, 5.0]);
        assert_eq!(p.colors[0], [0.2, 0.4, 0.6]);
        assert_eq!(p.normals[0], [0.0, 0.0, -1.0]);
        assert_eq!((cloud.len(), cloud.take_points(|_| true).positions.len()), (1, 0), "taken out, still counted");
        assert!(PointCloud::new(0.0).is_err() && PointCloud::new(f64::NAN).is_err());
    }
}

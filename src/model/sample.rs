//! A synthetic batch with real geometry, for tests and benchmarks: each location's
//! views are cameras a few decimetres apart looking at a wall (the plane z = 5 m of
//! the world), tiled into triangles whose ids are a hash of the tile, so that views
//! see the same triangles where they overlap; the top rows of every view see nothing
//! (id 0, inverse depth 0). Colours vary smoothly across the wall.

use super::arch::INPUT_CHANNELS;
use super::geometry::Pose;
use super::io::ForwardInput;

const WALL_Z: f64 = 5.0;
const TILE: f64 = 0.25;

/// A camera of location `b`, view `v`: a small rotation about y and x and an offset.
fn pose(b: usize, v: usize) -> Pose {
    let (ay, ax) = (0.04 * v as f64 - 0.05, 0.02 * ((v + b) % 3) as f64 - 0.02);
    let (cy, sy, cx, sx) = (ay.cos(), ay.sin(), ax.cos(), ax.sin());
    // R = R_y · R_x
    let r = [[cy, sy * sx, sy * cx], [0.0, cx, -sx], [-sy, cy * sx, cy * cx]];
    let t = [0.3 * v as f64 + 0.7 * b as f64, 0.05 * (v % 2) as f64, 0.1 * v as f64];
    [[r[0][0], r[0][1], r[0][2], t[0]], [r[1][0], r[1][1], r[1][2], t[1]], [r[2][0], r[2][1], r[2][2], t[2]], [0.0, 0.0, 0.0, 1.0]]
}

fn tile_id(x: f64, y: f64, upper: bool) -> u32 {
    let (i, j) = ((x / TILE).floor() as i64, (y / TILE).floor() as i64);
    let h = (i.wrapping_mul(73_856_093) ^ j.wrapping_mul(19_349_663) ^ (i64::from(upper) * 83_492_791)) as u64;
    (h.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as u32 | 1
}

/// `locations` × `views` views of `height` × `width` (fx = fy = 0.8·width, centred).
pub fn wall(locations: usize, views: usize, height: usize, width: usize) -> ForwardInput {
    let f = 0.8 * width as f64;
    let k = [f, f, (width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0];
    let hw = height * width;
    let n = locations * views;
    let (mut features, mut ids) = (vec![0.0f32; n * INPUT_CHANNELS * hw], vec![0u32; n * hw]);
    let mut poses = Vec::new();
    for b in 0..locations {
        for v in 0..views {
            let p = pose(b, v);
            let view = b * views + v;
            let plane = &mut features[view * INPUT_CHANNELS * hw..(view + 1) * INPUT_CHANNELS * hw];
            for i in (height / 6)..height {
                for j in 0..width {
                    let d = [(j as f64 - k[2]) / k[0], (i as f64 - k[3]) / k[1], 1.0];
                    let rd: [f64; 3] = std::array::from_fn(|r| (0..3).map(|c| p[r][c] * d[c]).sum());
                    let t = (WALL_Z - p[2][3]) / rd[2];
                    let (x, y) = (p[0][3] + t * rd[0], p[1][3] + t * rd[1]);
                    let (fx, fy) = ((x / TILE).fract().abs(), (y / TILE).fract().abs());
                    let px = i * width + j;
                    // Low-quality inverse depth: the wall's, with a ripple the network would correct.
                    plane[px] = (1.0 / t * (1.0 + 0.02 * (3.0 * x).sin())) as f32;
                    plane[hw + px] = (0.5 + 0.4 * (1.3 * x).sin()) as f32;
                    plane[2 * hw + px] = (0.5 + 0.4 * (0.7 * y + 1.0).cos()) as f32;
                    plane[3 * hw + px] = (0.5 + 0.3 * (x + y).sin()) as f32;
                    // The wall's normal (0, 0, -1) in the camera frame: -Rᵀ·e_z.
                    for c in 0..3 {
                        plane[(4 + c) * hw + px] = -p[2][c] as f32;
                    }
                    plane[7 * hw + px] = (TILE * TILE / 2.0) as f32;
                    ids[view * hw + px] = tile_id(x, y, fx + fy > 1.0);
                }
            }
            poses.push(p);
        }
    }
    ForwardInput { locations, views, height, width, features, ids, intrinsics: vec![k; n], poses }
}

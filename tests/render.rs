//! The rasteriser beyond the kernel-test rows: clipping at the near plane, both faces,
//! determinism, chunking, both visibility paths agreeing, errors.

mod common;

use mvrefine::render::raster::{self, GpuMesh, RasterCamera, Visibility, FEATURES};
use mvrefine::{Context, DType};

const IDENTITY: [[f64; 4]; 4] = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

fn camera(w: u32, h: u32) -> RasterCamera {
    let f = f64::from(w) / 2.0;
    let k = mvrefine::geometry::Intrinsics { fx: f, fy: f, cx: f64::from(w - 1) / 2.0, cy: f64::from(h - 1) / 2.0, width: w, height: h };
    RasterCamera::from_pose(k, IDENTITY, 0.1, 50.0)
}

fn render(ctx: &Context, mesh: &GpuMesh, cam: &RasterCamera, visibility: Visibility) -> (Vec<f32>, Vec<u32>) {
    let (h, w) = (cam.intrinsics.height as usize, cam.intrinsics.width as usize);
    let features = ctx.tensor(&[1, FEATURES, h, w], DType::F32).unwrap();
    let ids = ctx.tensor(&[1, 1, h, w], DType::U32).unwrap();
    let mut rec = ctx.recorder().unwrap();
    raster::render_with(&mut rec, mesh, cam, &features, &ids, 0, visibility).unwrap();
    rec.submit().unwrap();
    (features.download_f32().unwrap(), ids.download_u32().unwrap())
}

/// A grid of small triangles on a wavy surface in front of the camera, plus one big
/// triangle that crosses the near plane (one vertex behind the camera).
fn scene() -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let (mut positions, mut colors, mut triangles) = (Vec::new(), Vec::new(), Vec::new());
    let n = 24;
    for i in 0..=n {
        for j in 0..=n {
            let (x, y) = (-7.0 + 14.0 * j as f32 / n as f32, -5.0 + 10.0 * i as f32 / n as f32);
            positions.push([x, y, 6.0 + 0.5 * (x * 1.3).sin() * (y * 0.7).cos()]);
            colors.push([j as f32 / n as f32, i as f32 / n as f32, 0.5]);
        }
    }
    for i in 0..n as u32 {
        for j in 0..n as u32 {
            let a = i * (n as u32 + 1) + j;
            // Alternate the winding: both faces must render.
            if (i + j) % 2 == 0 {
                triangles.push([a, a + 1, a + n as u32 + 1]);
            } else {
                triangles.push([a + n as u32 + 1, a + 1, a]);
            }
            triangles.push([a + 1, a + n as u32 + 2, a + n as u32 + 1]);
        }
    }
    let k = positions.len() as u32;
    positions.extend([[-1.0, 1.5, -1.0], [1.0, 1.5, -1.0], [0.0, 1.5, 4.0]]); // a floor-like triangle from behind the camera
    colors.extend([[1.0, 0.0, 0.0]; 3]);
    triangles.push([k, k + 1, k + 2]);
    (positions, colors, triangles)
}

#[test]
fn near_plane_crossing_triangles_are_clipped_not_dropped_and_both_faces_render() {
    let ctx = common::context();
    let (positions, colors, triangles) = scene();
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    let cam = camera(64, 48);
    let (features, ids) = render(&ctx, &mesh, &cam, Visibility::best(ctx.info()));
    let (want, want_ids, ambiguous) = raster::reference(&cam, &positions, &colors, &triangles, 1e-4);
    let hw = 64 * 48;
    let covered = ids.iter().filter(|&&id| id != 0).count();
    assert!(covered > hw / 2, "the surface covers most of the image: {covered} of {hw}");
    let floor_id = mvrefine::render::ids::triangle_id(positions[positions.len() - 3], positions[positions.len() - 2], positions[positions.len() - 1]);
    let floor_pixels = ids.iter().filter(|&&id| id == floor_id).count();
    assert!(floor_pixels > 50, "the triangle crossing the near plane is drawn ({floor_pixels} pixels)");
    let mismatches: Vec<usize> = (0..hw).filter(|&p| ids[p] != want_ids[p] && !ambiguous[p]).collect();
    assert!(mismatches.is_empty(), "pixels with another triangle than the reference: {mismatches:?}");
    let agree = (0..hw).filter(|&p| ids[p] == want_ids[p]).count();
    assert!(agree * 100 >= hw * 99, "ids agree on {agree} of {hw} pixels");
    for p in (0..hw).filter(|&p| ids[p] == want_ids[p] && ids[p] != 0) {
        let (got, expected) = (f64::from(features[p]), want[p]);
        assert!((got - expected).abs() <= 1e-5 + 1e-4 * expected.abs(), "idepth at {p}: {got} vs {expected}");
    }
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn rendering_is_deterministic_across_runs_chunkings_and_visibility_paths() {
    let ctx = common::context();
    let (positions, colors, triangles) = scene();
    let whole = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    let chunked = GpuMesh::upload_in_chunks(&ctx, &positions, &colors, &triangles, 100).unwrap();
    assert_eq!(whole.chunk_count(), 1);
    assert_eq!(chunked.chunk_count(), triangles.len().div_ceil(100));
    let cam = camera(64, 48);
    let first = render(&ctx, &whole, &cam, Visibility::best(ctx.info()));
    assert_eq!(render(&ctx, &whole, &cam, Visibility::best(ctx.info())), first, "same run twice");
    assert_eq!(render(&ctx, &chunked, &cam, Visibility::best(ctx.info())), first, "chunked");
    assert_eq!(render(&ctx, &whole, &cam, Visibility::TwoPass32), first, "the 32-bit fallback gives the same views");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn bad_meshes_and_cameras_are_errors() {
    let ctx = common::context();
    let (positions, colors, _) = scene();
    let err = GpuMesh::upload(&ctx, &positions, &colors, &[[0, 1, 1_000_000]]).err().expect("an out-of-range index").to_string();
    assert!(err.contains("triangle 0") && err.contains("1000000"), "{err}");
    assert!(GpuMesh::upload(&ctx, &positions, &colors, &[]).is_err());
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &[[0, 1, 2]]).unwrap();
    let mut cam = camera(16, 8);
    cam.near = -1.0;
    let features = ctx.tensor(&[1, FEATURES, 8, 16], DType::F32).unwrap();
    let ids = ctx.tensor(&[1, 1, 8, 16], DType::U32).unwrap();
    let mut rec = ctx.recorder().unwrap();
    assert!(raster::render(&mut rec, &mesh, &cam, &features, &ids, 0).unwrap_err().to_string().contains("near"));
    let cam = camera(16, 9);
    assert!(raster::render(&mut rec, &mesh, &cam, &features, &ids, 0).unwrap_err().to_string().contains("shape"));
}

#[test]
fn a_mesh_of_five_million_triangles_renders_in_chunks() {
    let ctx = common::context();
    // A 1600 × 1563 grid of quads (5.0 M triangles) filling the view at z = 5.
    let (nx, ny) = (1600u32, 1563u32);
    let mut positions = Vec::with_capacity(((nx + 1) * (ny + 1)) as usize);
    for i in 0..=ny {
        for j in 0..=nx {
            positions.push([-6.0 + 12.0 * j as f32 / nx as f32, -4.0 + 8.0 * i as f32 / ny as f32, 5.0 + 0.001 * (j % 7) as f32]);
        }
    }
    let colors = vec![[0.5f32; 3]; positions.len()];
    let triangles = common::grid_triangles(nx, ny);
    assert!(triangles.len() >= 5_000_000);
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    assert!(mesh.chunk_count() >= 2, "5 M triangles do not fit one 128 MiB binding: {} chunk(s)", mesh.chunk_count());
    let cam = camera(96, 64);
    let (features, ids) = render(&ctx, &mesh, &cam, Visibility::best(ctx.info()));
    let hw = 96 * 64;
    assert!(ids.iter().all(|&id| id != 0), "the grid covers the whole view");
    // The bottom rows see triangles of the last chunk: their depth is right.
    let bottom = &features[hw - 96..hw];
    assert!(bottom.iter().all(|&d| (d - 0.2).abs() < 1e-3), "inverse depth 1/5 m: {:?}", &bottom[..4]);
    common::assert_no_validation_messages(&ctx);
}

/// A plane z = 4 + 0.5·x (in the camera frame of an identity pose) as two triangles.
fn plane() -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let z = |x: f32| 4.0 + 0.5 * x;
    let positions = vec![[-20.0, -20.0, z(-20.0)], [20.0, -20.0, z(20.0)], [20.0, 20.0, z(20.0)], [-20.0, 20.0, z(-20.0)]];
    (positions, vec![[0.5; 3]; 4], vec![[0, 1, 2], [0, 2, 3]])
}

#[test]
fn a_plane_renders_the_closed_form_inverse_depth_and_exact_ids() {
    let ctx = common::context();
    let (positions, colors, triangles) = plane();
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    let cam = camera(64, 48);
    let (features, ids) = render(&ctx, &mesh, &cam, Visibility::best(ctx.info()));
    let k = cam.intrinsics;
    let id = |t: usize| mvrefine::render::ids::triangle_id(positions[triangles[t][0] as usize], positions[triangles[t][1] as usize], positions[triangles[t][2] as usize]);
    for i in 0..48 {
        for j in 0..64 {
            // Ray (x', y', 1)·z meets z = 4 + 0.5·x' z: 1/z = (1 − 0.5·x') / 4.
            let xr = (j as f64 - k.cx) / k.fx;
            let want = (1.0 - 0.5 * xr) / 4.0;
            let got = f64::from(features[i * 64 + j]);
            assert!((got - want).abs() <= 1e-5 * want, "pixel ({i}, {j}): {got} vs {want}");
            // The diagonal from (−20,−20) to (20,20) splits the two triangles.
            let yr = (i as f64 - k.cy) / k.fy;
            let (x, y) = (xr / want, yr / want);
            if (x - y).abs() > 1e-3 {
                assert_eq!(ids[i * 64 + j], if x > y { id(0) } else { id(1) }, "pixel ({i}, {j})");
            }
        }
    }
}

#[test]
fn equal_depth_overlaps_go_to_the_smaller_index_and_a_camera_inside_a_box_sees_walls_everywhere() {
    let ctx = common::context();
    // Two coincident triangles, red (index 0) and blue (index 1, other winding): the
    // smaller index must win every pixel, on both visibility paths.
    let red = [[-5.0, -5.0, 3.0], [5.0, -5.0, 3.0], [0.0, 5.0, 3.0]];
    let blue = [[-5.0, -5.0, 3.0], [0.0, 5.0, 3.0], [5.0, -5.0, 3.0]];
    let all: Vec<[f32; 3]> = red.iter().chain(&blue).copied().collect();
    let colors: Vec<[f32; 3]> = [[[1.0, 0.0, 0.0]; 3], [[0.0, 0.0, 1.0]; 3]].concat();
    let mesh = GpuMesh::upload(&ctx, &all, &colors, &[[0, 1, 2], [3, 4, 5]]).unwrap();
    let cam = camera(32, 24);
    let hw = 32 * 24;
    for visibility in [Visibility::best(ctx.info()), Visibility::TwoPass32] {
        let (features, ids) = render(&ctx, &mesh, &cam, visibility);
        let covered: Vec<usize> = (0..hw).filter(|&p| ids[p] != 0).collect();
        assert!(covered.len() > hw / 4);
        for &p in &covered {
            let (r, b) = (features[hw + p], features[3 * hw + p]);
            assert!(r > 0.9999 && b.abs() < 1e-6, "pixel {p} ({visibility:?}): the red triangle wins, got r {r} b {b}");
        }
    }
    // A camera inside a closed box: every pixel sees a wall, at the right depth.
    let (mut positions, mut triangles) = (Vec::new(), Vec::new());
    for (axis, sign) in [(0, -1.0f32), (0, 1.0), (1, -1.0), (1, 1.0), (2, -1.0), (2, 1.0)] {
        let base = positions.len() as u32;
        for (a, b) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let mut v = [0.0f32; 3];
            v[axis] = 3.0 * sign;
            v[(axis + 1) % 3] = 3.0 * a;
            v[(axis + 2) % 3] = 3.0 * b;
            positions.push(v);
        }
        triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
    }
    let mesh = GpuMesh::upload(&ctx, &positions, &vec![[0.5; 3]; positions.len()], &triangles).unwrap();
    let (features, ids) = render(&ctx, &mesh, &cam, Visibility::best(ctx.info()));
    assert!(ids[..32 * 24].iter().all(|&id| id != 0), "a wall in every direction");
    let (want, _, _) = raster::reference(&cam, &positions, &vec![[0.5; 3]; positions.len()], &triangles, 0.0);
    for p in 0..32 * 24 {
        assert!((f64::from(features[p]) - want[p]).abs() <= 1e-5 * want[p], "pixel {p}: {} vs {}", features[p], want[p]);
    }
}

#[test]
fn a_random_mesh_agrees_with_the_f64_reference_on_999_in_1000_pixels() {
    let ctx = common::context();
    // 400 random triangles in front of the camera, some crossing the near plane.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    };
    let mut positions = Vec::new();
    for _ in 0..400 {
        let c = [4.0 * next(), 3.0 * next(), 4.0 + 3.5 * next()];
        for _ in 0..3 {
            positions.push([c[0] + next(), c[1] + next(), c[2] + next()]);
        }
    }
    let triangles: Vec<[u32; 3]> = (0..400).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    let colors = vec![[0.5f32; 3]; positions.len()];
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    let cam = camera(160, 120);
    let (_, ids) = render(&ctx, &mesh, &cam, Visibility::best(ctx.info()));
    let (_, want_ids, ambiguous) = raster::reference(&cam, &positions, &colors, &triangles, 1e-4);
    let hw = 160 * 120;
    let agree = (0..hw).filter(|&p| ids[p] == want_ids[p]).count();
    let unexplained = (0..hw).filter(|&p| ids[p] != want_ids[p] && !ambiguous[p]).count();
    println!("random mesh: ids agree on {agree} of {hw} pixels; {unexplained} disagreements away from edges and ties");
    assert!(agree * 1000 >= hw * 999, "ids agree on {agree} of {hw} pixels");
    assert_eq!(unexplained, 0);
}

/// A near quad (the plane z = 4 + 0.5·x, two triangles) filling large views: each
/// triangle's bounding box is most of the image, far more pixels than llvmpipe lets
/// one invocation's loops run (65535 iterations in all), so the rasteriser splits it
/// into blocks. Every pixel must be written, with the closed-form inverse depth and
/// the right id; both visibility paths, and a size whose blocks do not divide it. Both
/// triangles cross the near plane, so each is clipped to a quad drawn as two pieces:
/// the pixels along their shared diagonal must not be lost either.
#[test]
fn a_near_quad_filling_a_large_view_is_rendered_in_full() {
    let ctx = common::context();
    let (positions, colors, triangles) = plane();
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    let id = |t: usize| mvrefine::render::ids::triangle_id(positions[triangles[t][0] as usize], positions[triangles[t][1] as usize], positions[triangles[t][2] as usize]);
    for (w, h, visibility) in [(2048u32, 2048u32, Visibility::best(ctx.info())), (2500, 1201, Visibility::TwoPass32)] {
        let cam = camera(w, h);
        let (features, ids) = render(&ctx, &mesh, &cam, visibility);
        let k = cam.intrinsics;
        let (w, h) = (w as usize, h as usize);
        let (mut missing, mut wrong_depth, mut wrong_id, mut first_missing) = (0usize, 0usize, 0usize, None);
        for i in 0..h {
            for j in 0..w {
                let p = i * w + j;
                if ids[p] == 0 {
                    missing += 1;
                    first_missing.get_or_insert((i, j));
                    continue;
                }
                let xr = (j as f64 - k.cx) / k.fx;
                let want = (1.0 - 0.5 * xr) / 4.0;
                wrong_depth += usize::from((f64::from(features[p]) - want).abs() > 1e-5 * want);
                let yr = (i as f64 - k.cy) / k.fy;
                let (x, y) = (xr / want, yr / want);
                if (x - y).abs() > 1e-3 {
                    wrong_id += usize::from(ids[p] != if x > y { id(0) } else { id(1) });
                }
            }
        }
        assert_eq!((missing, wrong_depth, wrong_id), (0, 0, 0), "{w}x{h} {visibility:?}: (missing, wrong depth, wrong id) of {} pixels; first missing {first_missing:?}", w * h);
    }
    common::assert_no_validation_messages(&ctx);
}

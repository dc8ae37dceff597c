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
    let mut triangles = Vec::with_capacity((2 * nx * ny) as usize);
    for i in 0..ny {
        for j in 0..nx {
            let a = i * (nx + 1) + j;
            triangles.push([a, a + 1, a + nx + 1]);
            triangles.push([a + 1, a + nx + 2, a + nx + 1]);
        }
    }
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

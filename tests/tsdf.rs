//! TSDF fusion and surface extraction (refine::tsdf) on exact inverse-depth maps, ray
//! cast on the host, of a plane and of a sphere seen from several poses.

mod common;

use mvrefine::refine::tsdf::marching_tetrahedra::{area, open_edges};
use mvrefine::refine::tsdf::{DepthView, Volume};
use mvrefine::Error;

const SIZE: usize = 128;
const F: f64 = 128.0;

/// A world_from_camera pose at `eye` looking at `target` (OpenCV axes: z forward, y
/// down, with `up` the world's up direction).
fn look_at(eye: [f64; 3], target: [f64; 3], up: [f64; 3]) -> [[f64; 4]; 4] {
    let norm = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / n)
    };
    let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let z = norm([target[0] - eye[0], target[1] - eye[1], target[2] - eye[2]]);
    let x = norm(cross(up.map(|v| -v), z));
    let y = cross(z, x);
    std::array::from_fn(|r| if r == 3 { [0.0, 0.0, 0.0, 1.0] } else { [x[r], y[r], z[r], eye[r]] })
}

/// Inverse depth of each pixel centre's ray: `hit(origin, direction)` gives the ray
/// parameter s of the first hit along origin + s·direction (direction with camera z = 1,
/// so that s is the depth z), or None.
fn cast(pose: &[[f64; 4]; 4], hit: impl Fn([f64; 3], [f64; 3]) -> Option<f64>) -> Vec<f32> {
    let c = (SIZE as f64 - 1.0) / 2.0;
    let origin = [pose[0][3], pose[1][3], pose[2][3]];
    (0..SIZE * SIZE)
        .map(|px| {
            let rc = [((px % SIZE) as f64 - c) / F, ((px / SIZE) as f64 - c) / F, 1.0];
            let dir = std::array::from_fn(|r| pose[r][0] * rc[0] + pose[r][1] * rc[1] + pose[r][2] * rc[2]);
            hit(origin, dir).map_or(0.0, |s| (1.0 / s) as f32)
        })
        .collect()
}

fn view<'a>(idepth: &'a [f32], color: Option<&'a [[f32; 3]]>, pose: [[f64; 4]; 4]) -> DepthView<'a> {
    let c = (SIZE as f64 - 1.0) / 2.0;
    DepthView { width: SIZE, height: SIZE, idepth, color, fx: F, fy: F, cx: c, cy: c, world_from_camera: pose, max_depth: None }
}

const RADIUS: f64 = 0.4;

fn sphere_hit(o: [f64; 3], d: [f64; 3]) -> Option<f64> {
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (a, b, c) = (dot(d, d), 2.0 * dot(o, d), dot(o, o) - RADIUS * RADIUS);
    let disc = b * b - 4.0 * a * c;
    (disc >= 0.0).then(|| (-b - disc.sqrt()) / (2.0 * a)).filter(|&s| s > 0.0)
}

/// 14 poses 1.5 m from the sphere's centre: the six axes and the eight diagonals.
fn sphere_poses() -> Vec<[[f64; 4]; 4]> {
    let mut eyes: Vec<[f64; 3]> = vec![[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]];
    for s in 0..8 {
        let k = 1.0 / 3f64.sqrt();
        eyes.push([if s & 1 == 0 { k } else { -k }, if s & 2 == 0 { k } else { -k }, if s & 4 == 0 { k } else { -k }]);
    }
    eyes.iter()
        .map(|e| {
            let up = if e[2].abs() > 0.9 { [0.0, 1.0, 0.0] } else { [0.0, 0.0, 1.0] };
            look_at(e.map(|v| 1.5 * v), [0.0; 3], up)
        })
        .collect()
}

fn fuse_sphere(ctx: &mvrefine::Context, volume: &mut Volume) {
    let grey = vec![[0.25f32, 0.5, 0.75]; SIZE * SIZE];
    for pose in sphere_poses() {
        let idepth = cast(&pose, sphere_hit);
        volume.integrate(ctx, &view(&idepth, Some(&grey), pose)).unwrap();
    }
}

#[test]
fn a_sphere_fused_from_fourteen_views_gives_a_closed_surface_within_half_a_voxel() {
    let ctx = common::context();
    let (voxel, tau) = (0.02f32, 0.06f32);
    let mut volume = Volume::new(&ctx, voxel, tau).unwrap();
    fuse_sphere(&ctx, &mut volume);
    let mesh = volume.extract_mesh().unwrap();
    common::assert_no_validation_messages(&ctx);

    let blocks = volume.block_count();
    assert_eq!(volume.device_bytes(), (volume.capacity() * mvrefine::refine::tsdf::BLOCK_BYTES + 16) as u64);
    let worst = mesh
        .positions
        .iter()
        .map(|p| ((p[0] as f64).powi(2) + (p[1] as f64).powi(2) + (p[2] as f64).powi(2)).sqrt() - RADIUS)
        .fold(0.0f64, |m, e| m.max(e.abs()));
    let (area, want_area) = (area(&mesh), 4.0 * std::f64::consts::PI * RADIUS * RADIUS);
    println!(
        "sphere: {blocks} blocks ({} KiB), {} vertices, {} triangles, worst |r − R| {worst:.4} m, area {area:.4} m² (4πR² = {want_area:.4})",
        volume.device_bytes() / 1024,
        mesh.positions.len(),
        mesh.triangles.len()
    );
    assert!(worst <= 0.5 * f64::from(voxel), "a vertex is {worst} m from the sphere (half a voxel is {})", 0.5 * voxel);
    let open = open_edges(&mesh);
    assert!(open.is_empty(), "{} edges not shared by exactly two triangles, e.g. {:?}", open.len(), &open[..open.len().min(5)]);
    assert!((area / want_area - 1.0).abs() < 0.05, "area {area} against {want_area}");
    // Vertices lie on the lattice edges crossing the surface: of the order of the
    // surface's area in voxel faces (×2..8 with the tetrahedra's diagonals).
    let faces = want_area / f64::from(voxel).powi(2);
    assert!((mesh.positions.len() as f64) > faces && (mesh.positions.len() as f64) < 8.0 * faces, "{} vertices", mesh.positions.len());
    // Blocks only near the surface: the shell's volume in blocks, not the bounding box's.
    let block = 8.0 * f64::from(voxel);
    let bounding_box = (2.0 * (RADIUS + f64::from(tau)) / block).ceil().powi(3);
    assert!((blocks as f64) < 0.8 * bounding_box, "{blocks} blocks (bounding box {bounding_box})");
    for c in &mesh.colors {
        assert!((c[0] - 0.25).abs() < 0.01 && (c[1] - 0.5).abs() < 0.01 && (c[2] - 0.75).abs() < 0.01, "colour {c:?}");
    }
    mesh.validate().unwrap();
}

#[test]
fn growing_from_one_block_gives_the_same_volume_and_mesh() {
    let ctx = common::context();
    let (voxel, tau) = (0.04f32, 0.1f32);
    let mut small = Volume::with_capacity(&ctx, voxel, tau, 1).unwrap();
    let mut large = Volume::with_capacity(&ctx, voxel, tau, 4096).unwrap();
    fuse_sphere(&ctx, &mut small);
    fuse_sphere(&ctx, &mut large);
    common::assert_no_validation_messages(&ctx);
    assert!(small.capacity() < large.capacity() && small.capacity() >= small.block_count());
    let (a, b) = (small.download().unwrap(), large.download().unwrap());
    assert_eq!(a.coords, b.coords);
    assert!(a.voxels == b.voxels, "the voxels differ");
    let (ma, mb) = (mvrefine::refine::tsdf::marching_tetrahedra::marching_tetrahedra(&a), large.extract_mesh().unwrap());
    assert_eq!((ma.positions, ma.triangles), (mb.positions, mb.triangles));
}

#[test]
fn a_plane_seen_from_three_poses_is_within_half_a_voxel_with_its_colour() {
    let ctx = common::context();
    let voxel = 0.03f32;
    let mut volume = Volume::new(&ctx, voxel, 3.0 * voxel).unwrap();
    // The plane z = 2 m, facing cameras near the origin; a wall at z = 5 m beyond the
    // max depth of 3 m must leave no trace.
    let poses = [look_at([0.0; 3], [0.0, 0.0, 2.0], [0.0, -1.0, 0.0]), look_at([0.3, 0.1, 0.2], [0.1, 0.2, 2.0], [0.0, -1.0, 0.0]), look_at([-0.2, -0.3, -0.1], [0.2, -0.2, 2.0], [0.1, -1.0, 0.0])];
    let colour = vec![[0.2f32, 0.6, 0.9]; SIZE * SIZE];
    for (k, pose) in poses.iter().enumerate() {
        let plane = |o: [f64; 3], d: [f64; 3]| (d[2] > 0.0).then(|| (2.0 - o[2]) / d[2]);
        let wall = |o: [f64; 3], d: [f64; 3]| (d[2] > 0.0).then(|| (5.0 - o[2]) / d[2]);
        // Half of the first view sees the far wall instead.
        let mut idepth = cast(pose, plane);
        if k == 0 {
            let far = cast(pose, wall);
            for px in 0..SIZE * SIZE {
                if px % SIZE < SIZE / 4 {
                    idepth[px] = far[px];
                }
            }
        }
        let v = DepthView { max_depth: Some(3.0), ..view(&idepth, Some(&colour), *pose) };
        volume.integrate(&ctx, &v).unwrap();
    }
    let mesh = volume.extract_mesh().unwrap();
    common::assert_no_validation_messages(&ctx);
    let worst = mesh.positions.iter().map(|p| (f64::from(p[2]) - 2.0).abs()).fold(0.0, f64::max);
    // No block near the wall: the furthest block ends within τ of the plane's 2 m (the
    // segments reach z + τ, up to a block's side further along slanted rays).
    let furthest = volume.download().unwrap().coords.iter().map(|c| c[2]).max().unwrap();
    assert!(f64::from(furthest + 1) * 8.0 * f64::from(voxel) < 2.6, "a block at z index {furthest}");
    let patch = area(&mesh);
    println!("plane: {} blocks, {} vertices, {} triangles, worst |z − 2| {worst:.4} m, area {patch:.3} m²", volume.block_count(), mesh.positions.len(), mesh.triangles.len());
    assert!(worst <= 0.5 * f64::from(voxel), "a vertex is {worst} m from the plane");
    // Each view sees about (2 m · 96 / 96)² = 4 m² of the plane; the fused patch is at
    // least most of one view's and at most their union.
    assert!(patch > 3.0 && patch < 8.0, "area {patch}");
    for c in &mesh.colors {
        assert!((c[0] - 0.2).abs() < 0.01 && (c[1] - 0.6).abs() < 0.01 && (c[2] - 0.9).abs() < 0.01, "colour {c:?}");
    }
}

#[test]
fn bad_options_and_views_are_errors_naming_the_option() {
    let ctx = common::context();
    let message = |r: mvrefine::Result<Volume>| match r {
        Err(e @ Error::Argument { .. }) => e.to_string(),
        Err(e) => panic!("expected Error::Argument, got {e}"),
        Ok(_) => panic!("expected an error"),
    };
    assert!(message(Volume::new(&ctx, 0.0, 0.1)).contains("--voxel: expected > 0"));
    assert!(message(Volume::new(&ctx, f32::NAN, 0.1)).contains("--voxel"));
    assert!(message(Volume::new(&ctx, -0.01, 0.1)).contains("--voxel"));
    assert!(message(Volume::new(&ctx, 0.02, 0.01)).contains("--truncation"));
    assert!(message(Volume::new(&ctx, 0.02, f32::INFINITY)).contains("--truncation"));
    let mut volume = Volume::new(&ctx, 0.02, 0.06).unwrap();
    assert!(matches!(volume.set_max_weight(0), Err(Error::Argument { what, .. }) if what == "--max-weight"));

    let pose = look_at([0.0; 3], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]);
    let idepth = vec![0.5f32; SIZE * SIZE];
    let short = vec![0.5f32; 10];
    let err = |v: DepthView<'_>, volume: &mut Volume| volume.integrate(&ctx, &v).unwrap_err().to_string();
    assert!(err(view(&short, None, pose), &mut volume).contains("idepth has 10 values"));
    assert!(err(view(&idepth, Some(&[[0.0; 3]; 3]), pose), &mut volume).contains("color has 3 pixels"));
    assert!(err(DepthView { fx: 0.0, ..view(&idepth, None, pose) }, &mut volume).contains("fx"));
    assert!(err(DepthView { max_depth: Some(-1.0), ..view(&idepth, None, pose) }, &mut volume).contains("max_depth"));
    let mut scaled = pose;
    scaled[0][0] = 2.0;
    assert!(err(view(&idepth, None, scaled), &mut volume).contains("world_from_camera"));
    assert_eq!(volume.block_count(), 0);
    common::assert_no_validation_messages(&ctx);
}

/// Device bytes of a volume from its capacity, table and pages (the layout of the
/// module docs).
fn expected_bytes(volume: &Volume) -> u64 {
    use mvrefine::refine::tsdf::BLOCK_VOXEL_BYTES;
    let (capacity, slots) = (volume.capacity() as u64, volume.table_slots() as u64);
    let page = volume.page_blocks().min(volume.capacity()) as u64;
    volume.page_count() as u64 * page * BLOCK_VOXEL_BYTES as u64 + capacity * (12 + 4) + slots * (8 + 4 + 4) + 16
}

#[test]
fn a_pool_of_many_pages_gives_the_same_volume_as_one_page() {
    let ctx = common::context();
    let (voxel, tau) = (0.04f32, 0.1f32);
    // Pages of 4 blocks, from one block: the one page grows by copying, then pages are added.
    let mut paged = Volume::with_page_blocks(&ctx, voxel, tau, 1, 4).unwrap();
    let mut single = Volume::with_capacity(&ctx, voxel, tau, 4096).unwrap();
    fuse_sphere(&ctx, &mut paged);
    fuse_sphere(&ctx, &mut single);
    common::assert_no_validation_messages(&ctx);
    assert_eq!(single.page_count(), 1);
    assert!(paged.page_count() > 10 && paged.capacity() == 4 * paged.page_count(), "{} pages, capacity {}", paged.page_count(), paged.capacity());
    assert!(paged.block_count() > 4 * (paged.page_count() - 1) / 2, "{} blocks in {} pages", paged.block_count(), paged.page_count());
    for v in [&paged, &single] {
        assert_eq!(v.device_bytes(), expected_bytes(v));
    }
    let (a, b) = (paged.download().unwrap(), single.download().unwrap());
    assert_eq!(a.coords, b.coords);
    assert!(a.voxels == b.voxels, "the voxels differ");
    // Starting with several pages.
    let mut wide = Volume::with_page_blocks(&ctx, voxel, tau, 100, 16).unwrap();
    assert_eq!((wide.capacity(), wide.page_count()), (112, 7));
    assert_eq!(wide.device_bytes(), expected_bytes(&wide));
    fuse_sphere(&ctx, &mut wide);
    let c = wide.download().unwrap();
    assert_eq!((&c.coords, &c.voxels), (&b.coords, &b.voxels));
    assert!(matches!(Volume::with_page_blocks(&ctx, voxel, tau, 1, 12), Err(Error::InvalidArgument(m)) if m.contains("power of two")));
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_view_integrates_only_the_blocks_its_truncation_band_reaches() {
    let ctx = common::context();
    let (voxel, tau) = (0.04f32, 0.1f32);
    let mut volume = Volume::new(&ctx, voxel, tau).unwrap();
    fuse_sphere(&ctx, &mut volume);
    let before = volume.download().unwrap();
    // A wall 3 m from a camera 1.5 m from the sphere, the sphere left out of the depth:
    // every sphere block is in the free space in front of the wall (sdf > τ), which a
    // view integrated into every allocated block would have set towards +1. Here only
    // the wall's blocks (new) are integrated.
    let pose = look_at([0.0, 0.0, -1.5], [0.0; 3], [0.0, 1.0, 0.0]);
    let wall = |o: [f64; 3], d: [f64; 3]| (d[2] > 0.0).then(|| (1.5 - o[2]) / d[2]);
    let idepth = cast(&pose, wall);
    volume.integrate(&ctx, &view(&idepth, None, pose)).unwrap();
    common::assert_no_validation_messages(&ctx);
    let after = volume.download().unwrap();
    assert!(after.coords.len() > before.coords.len() + 50, "{} blocks before, {} after", before.coords.len(), after.coords.len());
    let mut unchanged = 0;
    for (b, key) in before.coords.iter().enumerate() {
        let a = after.coords.binary_search(key).expect("blocks stay");
        assert!(after.block(a) == before.block(b), "block {key:?} changed");
        unchanged += 1;
    }
    // The wall's blocks were observed.
    let observed = after.coords.iter().enumerate().filter(|(_, k)| before.coords.binary_search(k).is_err()).filter(|(a, _)| after.block(*a).iter().any(|v| v.weight > 0)).count();
    println!("{unchanged} sphere blocks unchanged, {observed} wall blocks observed");
    assert!(observed > 50);
}

/// The street of the measurement: ground z = 0, facades y = ±6 m (12 m high), parked
/// cars (4 × 1.8 × 1.5 m boxes) every 8 m on alternating sides; x along the street.
fn street_hit(o: [f64; 3], d: [f64; 3]) -> Option<f64> {
    let mut best = f64::INFINITY;
    let mut take = |s: f64, ok: bool| {
        if ok && s > 0.0 && s < best {
            best = s;
        }
    };
    if d[2] < 0.0 {
        take(-o[2] / d[2], true);
    }
    for y in [6.0, -6.0] {
        if d[1] != 0.0 {
            let s = (y - o[1]) / d[1];
            let z = o[2] + s * d[2];
            take(s, (0.0..=12.0).contains(&z));
        }
    }
    let x0 = ((o[0] - 20.0) / 8.0).floor() as i64;
    for k in x0.max(0)..x0.max(0) + 6 {
        let side = if k % 2 == 0 { 1.0 } else { -1.0 };
        let lo = [3.0 + 8.0 * k as f64, if side > 0.0 { 3.2 } else { -5.0 }, 0.0];
        let hi = [lo[0] + 4.0, lo[1] + 1.8, 1.5];
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for a in 0..3 {
            let (n, f) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
            t0 = t0.max(n.min(f));
            t1 = t1.min(n.max(f));
        }
        take(t0, t0 <= t1);
    }
    best.is_finite().then_some(best)
}

/// The measurement of the module docs ("Scale"): 200 views of 96×288 along a 100 m
/// street (0.5 m apart, looking along it, max depth 15 m), voxel 0.02 m, τ 0.06 m.
/// `cargo test --release --test tsdf -- --ignored --nocapture street`; the validation
/// layer is off (it would dominate the times) unless `MVREFINE_VALIDATE=1`.
#[test]
#[ignore]
fn street_measurement() {
    let options = mvrefine::vk::Options { validate: std::env::var("MVREFINE_VALIDATE").is_ok_and(|v| v == "1"), ..common::options() };
    let ctx = mvrefine::Context::with_options(options).unwrap();
    let (w, h, f) = (288usize, 96usize, 144.0f64);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let mut volume = Volume::new(&ctx, 0.02, 0.06).unwrap();
    let grey = vec![[0.5f32; 3]; w * h];
    let (mut times, mut blocks, mut touched) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..200 {
        let x = 0.5 * k as f64;
        let pose = look_at([x, 0.0, 1.6], [x + 10.0, 0.0, 1.6], [0.0, 0.0, 1.0]);
        let origin = [pose[0][3], pose[1][3], pose[2][3]];
        let idepth: Vec<f32> = (0..w * h)
            .map(|px| {
                let rc = [((px % w) as f64 - cx) / f, ((px / w) as f64 - cy) / f, 1.0];
                let dir = std::array::from_fn(|r| pose[r][0] * rc[0] + pose[r][1] * rc[1] + pose[r][2] * rc[2]);
                street_hit(origin, dir).map_or(0.0, |s| (1.0 / s) as f32)
            })
            .collect();
        let v = DepthView { width: w, height: h, idepth: &idepth, color: Some(&grey), fx: f, fy: f, cx, cy, world_from_camera: pose, max_depth: Some(15.0) };
        let start = std::time::Instant::now();
        volume.integrate(&ctx, &v).unwrap();
        times.push(start.elapsed().as_secs_f64());
        blocks.push(volume.block_count());
        touched.push(volume.touched_blocks() as f64);
    }
    assert!(ctx.take_validation_messages().is_empty());
    let mean = |t: &[f64]| t.iter().sum::<f64>() / t.len() as f64 * 1e3;
    let bytes = volume.device_bytes();
    let per_metre = (blocks[199] - blocks[99]) as f64 / 50.0;
    let marginal = per_metre * mvrefine::refine::tsdf::BLOCK_BYTES as f64;
    println!("device: {}", ctx.info().name);
    println!(
        "street: {} blocks, capacity {} in {} pages, {:.1} MiB on the device ({:.2} MB per metre of path); {per_metre:.0} blocks per metre between 50 and 100 m ({:.2} MB per metre)",
        volume.block_count(),
        volume.capacity(),
        volume.page_count(),
        bytes as f64 / (1 << 20) as f64,
        bytes as f64 / 1e6 / 100.0,
        marginal / 1e6
    );
    println!(
        "integrate: {:.1} ms per view on average; views 0–49 {:.1} ms, 150–199 {:.1} ms; {:.0} blocks touched per view on average ({:.1} M voxels)",
        mean(&times),
        mean(&times[..50]),
        mean(&times[150..]),
        mean(&touched) / 1e3,
        mean(&touched) / 1e3 * 512.0 / 1e6
    );
    let at_500 = blocks[199] as f64 * mvrefine::refine::tsdf::BLOCK_BYTES as f64 + 400.0 * marginal;
    println!("500 m: about {:.2} GiB of blocks (+ up to a quarter more capacity)", at_500 / (1u64 << 30) as f64);
    assert!(volume.block_count() > 0);
}

/// 40 views walking 20 m along the street of [`street_hit`] (0.5 m apart, looking
/// along it).
fn walk_view<'a>(pose: &[[f64; 4]; 4], idepth: &'a [f32], max_depth: f64) -> DepthView<'a> {
    DepthView { max_depth: Some(max_depth), ..view(idepth, None, *pose) }
}

fn street_walk() -> Vec<([[f64; 4]; 4], Vec<f32>)> {
    (0..40)
        .map(|k| {
            let x = 0.5 * k as f64;
            let pose = look_at([x, 0.0, 1.6], [x + 10.0, 0.0, 1.6], [0.0, 0.0, 1.0]);
            let idepth = cast(&pose, street_hit);
            (pose, idepth)
        })
        .collect()
}

#[test]
fn evicting_the_blocks_no_later_view_reaches_gives_the_same_volume_in_less_memory() {
    use mvrefine::refine::tsdf::{Blocks, BLOCK_SIDE};
    let ctx = common::context();
    let (voxel, truncation, max_depth) = (0.05f32, 0.15f32, 5.0f64);
    let walk = street_walk();
    let mut whole = Volume::new(&ctx, voxel, truncation).unwrap();
    let mut streamed = Volume::new(&ctx, voxel, truncation).unwrap();
    // A view reaches points within (max depth + τ) × the corner ray's length of its
    // centre; a block's centre is within half its diagonal of its voxels.
    let corner = (1.0 + 2.0 * (63.5 / F).powi(2)).sqrt();
    let block = f64::from(voxel) * BLOCK_SIDE as f64;
    let reach = (max_depth + f64::from(truncation)) * corner + block * 3f64.sqrt() / 2.0;
    let (mut evicted, mut most_live) = (Vec::new(), 0);
    for (k, (pose, idepth)) in walk.iter().enumerate() {
        whole.integrate(&ctx, &walk_view(pose, idepth, max_depth)).unwrap();
        streamed.integrate(&ctx, &walk_view(pose, idepth, max_depth)).unwrap();
        most_live = most_live.max(streamed.block_count());
        let later: Vec<[f64; 3]> = walk[k + 1..].iter().map(|(p, _)| [p[0][3], p[1][3], p[2][3]]).collect();
        let unreachable = |c: [i32; 3]| {
            let centre = c.map(|v| (f64::from(v) + 0.5) * block);
            later.iter().all(|e| (0..3).map(|a| (centre[a] - e[a]).powi(2)).sum::<f64>().sqrt() > reach)
        };
        evicted.push(streamed.evict(&ctx, unreachable).unwrap());
    }
    let left_behind: usize = evicted.iter().map(|b| b.coords.len()).sum();
    assert!(left_behind > whole.block_count() / 4, "the walk leaves {left_behind} of {} blocks behind", whole.block_count());
    evicted.push(streamed.download().unwrap());
    let merged = Blocks::merged(evicted).unwrap();
    let all = whole.download().unwrap();
    assert_eq!(merged.coords, all.coords);
    assert!(merged.voxels == all.voxels, "the evicted and the kept voxels are the whole volume's");
    assert!(most_live < whole.block_count(), "at most {most_live} blocks live against {}", whole.block_count());
    let (a, b) = (mvrefine::refine::tsdf::marching_tetrahedra::marching_tetrahedra(&merged), whole.extract_mesh().unwrap());
    assert_eq!((a.positions, a.triangles), (b.positions, b.triangles));

    // A block evicted too early is reached again: merging says so.
    let mut early = Volume::new(&ctx, voxel, truncation).unwrap();
    early.integrate(&ctx, &walk_view(&walk[0].0, &walk[0].1, max_depth)).unwrap();
    let first = early.evict(&ctx, |_| true).unwrap();
    assert_eq!(early.block_count(), 0);
    early.integrate(&ctx, &walk_view(&walk[1].0, &walk[1].1, max_depth)).unwrap();
    let e = Blocks::merged(vec![first, early.download().unwrap()]).unwrap_err().to_string();
    assert!(e.contains("fused twice"), "{e}");
}

/// The camera of [`street_walk`]'s views and the settings the walk's fusion tests use:
/// (intrinsics, voxel, truncation, max depth, reach).
fn walk_fusion() -> (mvrefine::Intrinsics, f64, f64, f64, f64) {
    let (voxel, truncation, max_depth) = (0.05, 0.15, 5.0);
    let c = (SIZE as f64 - 1.0) / 2.0;
    let k = mvrefine::Intrinsics { fx: F, fy: F, cx: c, cy: c, width: SIZE as u32, height: SIZE as u32 };
    (k, voxel, truncation, max_depth, mvrefine::refine::fusion::reach([k], max_depth, truncation, voxel))
}

/// Fuses one view of the walk into `tsdf` as refine does (no check, no colour).
fn fuse_walk_view(ctx: &mvrefine::Context, tsdf: &mut mvrefine::refine::fusion::Tsdf, pose: &[[f64; 4]; 4], idepth: &[f32]) -> mvrefine::Result<()> {
    let (k, _, _, max_depth, reach) = walk_fusion();
    let view = mvrefine::refine::fusion::FusionView { intrinsics: k, world_from_camera: *pose, idepth: idepth.to_vec(), fallback: None, color: None };
    tsdf.fuse(ctx, std::slice::from_ref(&view), &[idepth.to_vec()], mvrefine::refine::consistency::Kept::default(), max_depth, reach)
}

#[test]
fn blocks_taken_off_the_device_come_back_before_a_view_reaches_them_again() {
    use mvrefine::refine::fusion::Tsdf;
    let ctx = common::context();
    let (_, voxel, truncation, max_depth, reach) = walk_fusion();
    let walk = street_walk();
    // Along the street and back: the way back reaches again every block the way there
    // made, which by then is on the host (everything is evicted after every view).
    let mut whole = Volume::new(&ctx, voxel as f32, truncation as f32).unwrap();
    let mut tsdf = Tsdf::new(&ctx, voxel, truncation).unwrap();
    let (mut returned, mut most_on_device) = (0, 0);
    for (pose, idepth) in walk.iter().chain(walk.iter().rev()) {
        whole.integrate(&ctx, &walk_view(pose, idepth, max_depth)).unwrap();
        let on_host = tsdf.host.len();
        fuse_walk_view(&ctx, &mut tsdf, pose, idepth).unwrap();
        returned += on_host - tsdf.host.len();
        most_on_device = most_on_device.max(tsdf.volume.block_count());
        let (x, side) = ([pose[0][3], pose[1][3], pose[2][3]], tsdf.block_side());
        // Evicted unless near this view: the next view brings back what it reaches.
        let far = |b: [i32; 3]| mvrefine::refine::fusion::distance2(mvrefine::refine::fusion::block_centre(b, side), x) > reach * reach;
        tsdf.evict(&ctx, far).unwrap();
    }
    assert!(returned > whole.block_count() / 4, "{returned} blocks came back of {}", whole.block_count());
    assert!(most_on_device < whole.block_count(), "{most_on_device} of {} blocks on the device", whole.block_count());
    let (merged, all) = (tsdf.blocks(|_| true).unwrap(), whole.download().unwrap());
    assert_eq!(merged.coords, all.coords);
    assert!(merged.voxels == all.voxels, "the blocks that went to the host and back are not the volume's that never evicted");
    common::assert_no_validation_messages(&ctx);
}

/// A mesh's vertices as sortable bits (position, colour byte) and its triangles as the
/// sorted triples of those: the same for two meshes that are the same surface, whatever
/// the order of their vertices and triangles.
fn surface_set(mesh: &mvrefine::render::Mesh) -> (Vec<([u32; 3], [u8; 3])>, Vec<[([u32; 3], [u8; 3]); 3]>) {
    let vertex = |i: u32| (mesh.positions[i as usize].map(f32::to_bits), mesh.colors[i as usize].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8));
    let mut vertices: Vec<_> = (0..mesh.positions.len() as u32).map(vertex).collect();
    let mut triangles: Vec<_> = mesh.triangles.iter().map(|t| t.map(vertex)).collect();
    vertices.sort_unstable();
    triangles.sort_unstable();
    (vertices, triangles)
}

#[test]
fn a_surface_meshed_as_its_blocks_leave_the_device_is_the_whole_volume_s() {
    use mvrefine::refine::fusion::{block_centre, distance2, Tsdf};
    let ctx = common::context();
    let (_, voxel, truncation, max_depth, reach) = walk_fusion();
    let walk = street_walk();
    let dir = mvrefine::files::ScratchDir::new("tsdf-stream").unwrap();
    let path = dir.path().join("mesh.ply");
    let mut whole = Volume::new(&ctx, voxel as f32, truncation as f32).unwrap();
    let mut tsdf = Tsdf::streaming(&ctx, voxel, truncation, &path).unwrap();
    let side = tsdf.block_side();
    for (i, (pose, idepth)) in walk.iter().enumerate() {
        whole.integrate(&ctx, &walk_view(pose, idepth, max_depth)).unwrap();
        fuse_walk_view(&ctx, &mut tsdf, pose, idepth).unwrap();
        // refine's rule, every third view: the blocks no later camera reaches are final.
        let later: Vec<[f64; 3]> = walk[i + 1..].iter().map(|(p, _)| [p[0][3], p[1][3], p[2][3]]).collect();
        if i % 3 == 2 {
            tsdf.evict(&ctx, |b| later.iter().all(|&x| distance2(block_centre(b, side), x) > reach * reach)).unwrap();
        }
    }
    let on_device = tsdf.volume.block_count();
    assert!(!path.exists(), "the file is written at the end");
    let streamed = tsdf.finish_surface().unwrap().expect("a streaming volume");
    assert_eq!(tsdf.block_count(), whole.block_count());
    let left = whole.block_count() - on_device;
    assert!(left > whole.block_count() / 4, "the walk streams {left} of {} blocks", whole.block_count());
    assert!(streamed.most_held < left / 2, "the host held {} of the {left} blocks streamed at once", streamed.most_held);
    let reference = whole.extract_mesh().unwrap();
    let mesh = mvrefine::render::Mesh::load(&path).unwrap();
    assert!(reference.triangles.len() > 10_000, "{} triangles", reference.triangles.len());
    assert_eq!((streamed.vertices, streamed.triangles), (reference.positions.len(), reference.triangles.len()));
    assert_eq!((mesh.positions.len(), mesh.triangles.len()), (reference.positions.len(), reference.triangles.len()), "welded as the whole volume's mesh is");
    assert!(surface_set(&mesh) == surface_set(&reference), "the streamed surface is not the whole volume's");
    // Only the file: the temporary vertex and face files are gone.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    // Evicting blocks a later view reaches again is an error, and writes nothing.
    let early_path = dir.path().join("early.ply");
    let mut early = Tsdf::streaming(&ctx, voxel, truncation, &early_path).unwrap();
    for (pose, idepth) in &walk[..2] {
        fuse_walk_view(&ctx, &mut early, pose, idepth).unwrap();
        let evicted = early.evict(&ctx, |_| true);
        if let Err(e) = evicted {
            assert!(e.to_string().contains("fused twice"), "{e}");
            drop(early);
            assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no file and no temporary of the failed stream");
            common::assert_no_validation_messages(&ctx);
            return;
        }
    }
    panic!("the second view's blocks, evicted again, were taken twice without an error");
}

#[test]
fn a_streamed_ply_is_the_file_write_ply_writes_and_a_dropped_one_leaves_none() {
    use mvrefine::refine::tsdf::marching_tetrahedra::MeshSink;
    use mvrefine::render::ply_write::PlyStream;
    let dir = mvrefine::files::ScratchDir::new("ply-stream").unwrap();
    let mesh = mvrefine::render::Mesh {
        positions: (0..6).map(|i| [i as f32 * 0.5, -(i as f32), 1e3 + i as f32]).collect(),
        colors: (0..6).map(|i| [i as f32 / 5.0, 0.25, 1.0 - i as f32 / 5.0]).collect(),
        triangles: vec![[0, 1, 2], [2, 3, 4], [4, 5, 0], [1, 3, 5]],
    };
    let (whole, streamed) = (dir.path().join("whole.ply"), dir.path().join("streamed.ply"));
    mesh.write_ply(&whole).unwrap();
    let mut stream = PlyStream::mesh(&streamed).unwrap();
    // Interleaved, as the mesher gives them: each triangle after its vertices.
    for (i, (p, c)) in mesh.positions.iter().zip(&mesh.colors).enumerate() {
        assert_eq!(stream.vertex(*p, *c).unwrap(), i as u32);
        if i == 2 {
            stream.triangle(mesh.triangles[0]).unwrap();
        }
    }
    let e = stream.triangle([0, 1, 6]).unwrap_err().to_string();
    assert!(e.contains("streamed.ply") && e.contains("vertex 6 of 6"), "{e}");
    let e = stream.vertex([0.0, f32::NAN, 0.0], [0.0; 3]).unwrap_err().to_string();
    assert!(e.contains("streamed.ply") && e.contains("is not finite"), "{e}");
    for t in &mesh.triangles[1..] {
        stream.triangle(*t).unwrap();
    }
    stream.finish().unwrap();
    assert_eq!(std::fs::read(&streamed).unwrap(), std::fs::read(&whole).unwrap());

    // Dropped before it finishes: the previous file stays as it was, no temporary left.
    let mut stream = PlyStream::mesh(&streamed).unwrap();
    stream.vertex([1.0; 3], [0.5; 3]).unwrap();
    drop(stream);
    assert_eq!(std::fs::read(&streamed).unwrap(), std::fs::read(&whole).unwrap());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

#[test]
fn points_taken_out_as_their_blocks_become_final_are_the_whole_cloud_s() {
    use mvrefine::refine::fusion::{block_centre, distance2};
    use mvrefine::refine::points::{PointCloud, Points};
    let (_, voxel, _, max_depth, reach) = walk_fusion();
    let side = voxel * mvrefine::refine::tsdf::BLOCK_SIDE as f64;
    let walk = street_walk();
    let (mut whole, mut streamed) = (PointCloud::new(voxel).unwrap(), PointCloud::new(voxel).unwrap());
    let mut rounds = Vec::new();
    for (i, (pose, idepth)) in walk.iter().enumerate() {
        whole.add_view(&walk_view(pose, idepth, max_depth), None).unwrap();
        streamed.add_view(&walk_view(pose, idepth, max_depth), None).unwrap();
        let later: Vec<[f64; 3]> = walk[i + 1..].iter().map(|(p, _)| [p[0][3], p[1][3], p[2][3]]).collect();
        if i % 3 == 2 {
            rounds.push(streamed.take_points(|b| later.iter().all(|&x| distance2(block_centre(b, side), x) > reach * reach)));
        }
    }
    rounds.push(streamed.take_points(|_| true));
    let sorted = |p: &[Points]| {
        let mut v: Vec<([u32; 3], [u32; 3], [u32; 3])> = p.iter().flat_map(|p| (0..p.positions.len()).map(|i| (p.positions[i].map(f32::to_bits), p.normals[i].map(f32::to_bits), p.colors[i].map(f32::to_bits)))).collect();
        v.sort_unstable();
        v
    };
    let early: usize = rounds[..rounds.len() - 1].iter().map(|p| p.positions.len()).sum();
    assert!(early > whole.len() / 4, "{early} of {} points taken out before the end", whole.len());
    assert_eq!((streamed.len(), whole.len()), (whole.len(), sorted(&rounds).len()));
    // A point taken out early and reached again would be there twice, or averaged apart.
    assert!(sorted(&rounds) == sorted(&[whole.take_points(|_| true)]), "the points taken out along the way are not the whole cloud's");
}

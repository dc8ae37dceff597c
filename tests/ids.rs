//! Triangle ids of a dense, small mesh (issue 23 §5): a 0.2 m patch of 871 200
//! triangles with 0.3 mm edges (the scan: 871 k triangles, 0.2 m), rendered through the rasteriser, against the triangle
//! partition of an f64 ray caster; the same ids after a 6-decimal OBJ round trip and
//! in small chunks. The rule and its proof: src/render/ids.rs.

mod common;

use mvrefine::geometry::Intrinsics;
use mvrefine::render::ids::{triangle_id, triangle_id_1mm};
use mvrefine::render::raster::{self, GpuMesh, RasterCamera, Visibility, FEATURES};
use mvrefine::render::Mesh;
use mvrefine::{Context, DType};
use std::collections::HashMap;
use std::fmt::Write as _;

/// Cells a side of the patch.
const CELLS: u32 = 660;

/// A wavy 0.2 m × 0.2 m patch, tilted away from a camera at the origin, 0.32 m in
/// front of it: (CELLS + 1)² vertices, 2·CELLS² triangles, the vertices jittered by up
/// to a tenth of a cell as a scan's would be.
fn patch() -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let n = CELLS;
    let mut positions = Vec::with_capacity(((n + 1) * (n + 1)) as usize);
    for i in 0..=n {
        for j in 0..=n {
            let jitter = |k: u32| ((k.wrapping_mul(0x9e37_79b9) >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 0.2 * 0.2 / n as f32;
            let (x, y) = (-0.1 + 0.2 * j as f32 / n as f32 + jitter(i * 7919 + j), -0.1 + 0.2 * i as f32 / n as f32 + jitter(j * 104_729 + i + 1));
            positions.push([x, y, 0.32 + 0.25 * y + 0.004 * (90.0 * x).sin() * (70.0 * y).cos()]);
        }
    }
    let colors = (0..positions.len()).map(|k| [0.5, (k % 7) as f32 / 7.0, (k % 11) as f32 / 11.0]).collect();
    let triangles = common::grid_triangles(n, n);
    (positions, colors, triangles)
}

/// The whole patch (about 2.5 cells a pixel), and a close-up of its centre (cells about
/// 2.5 pixels wide), both with a slightly rotated pose.
fn cameras() -> Vec<(&'static str, RasterCamera)> {
    let (c, s) = (0.05f64.cos(), 0.05f64.sin());
    let pose = [[c, 0.0, s, 0.002], [0.0, 1.0, 0.0, -0.003], [-s, 0.0, c, 0.0], [0.0, 0.0, 0.0, 1.0]];
    let wide = Intrinsics { fx: 420.0, fy: 420.0, cx: 159.5, cy: 119.5, width: 320, height: 240 };
    let close = Intrinsics { fx: 2600.0, fy: 2600.0, cx: 127.5, cy: 95.5, width: 256, height: 192 };
    vec![("wide", RasterCamera::from_pose(wide, pose, 0.05, 5.0)), ("close-up", RasterCamera::from_pose(close, pose, 0.05, 5.0))]
}

fn render(ctx: &Context, mesh: &GpuMesh, cam: &RasterCamera) -> (Vec<f32>, Vec<u32>) {
    let (h, w) = (cam.intrinsics.height as usize, cam.intrinsics.width as usize);
    let features = ctx.tensor(&[1, FEATURES, h, w], DType::F32).unwrap();
    let ids = ctx.tensor(&[1, 1, h, w], DType::U32).unwrap();
    let mut rec = ctx.recorder().unwrap();
    raster::render_with(&mut rec, mesh, cam, &features, &ids, 0, Visibility::best(ctx.info())).unwrap();
    rec.submit().unwrap();
    (features.download_f32().unwrap(), ids.download_u32().unwrap())
}

/// The reference ray caster: per pixel centre, the nearest triangle (f64) whose
/// projection contains it, found among the triangles whose projected bounding box
/// holds the pixel. A pixel is ambiguous where a candidate's edge passes within
/// `margin` pixels of its centre in front of the nearest hit, or two hits tie in
/// depth: there f32 rasterisation may decide either way.
fn ray_cast(cam: &RasterCamera, positions: &[[f32; 3]], triangles: &[[u32; 3]], margin: f64) -> (Vec<Option<usize>>, Vec<bool>) {
    let k = cam.intrinsics;
    let (h, w) = (k.height as usize, k.width as usize);
    let m = cam.camera_from_world;
    let to_cam = |p: [f32; 3]| -> [f64; 3] {
        let p = p.map(f64::from);
        std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
    };
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); h * w];
    let mut projected: Vec<([[f64; 3]; 3], [[f64; 2]; 3])> = Vec::with_capacity(triangles.len());
    for (t, tri) in triangles.iter().enumerate() {
        let c = tri.map(|i| to_cam(positions[i as usize]));
        assert!(c.iter().all(|v| v[2] > cam.near && v[2] < cam.far), "the patch lies between the near and far planes");
        let p = c.map(|v| [k.fx * v[0] / v[2] + k.cx, k.fy * v[1] / v[2] + k.cy]);
        projected.push((c, p));
        let lo = |a: usize| p.iter().map(|q| q[a]).fold(f64::INFINITY, f64::min) - margin;
        let hi = |a: usize| p.iter().map(|q| q[a]).fold(f64::NEG_INFINITY, f64::max) + margin;
        let (j0, j1) = (lo(0).ceil().max(0.0), hi(0).floor().min(w as f64 - 1.0));
        let (i0, i1) = (lo(1).ceil().max(0.0), hi(1).floor().min(h as f64 - 1.0));
        if j0 > j1 || i0 > i1 {
            continue;
        }
        for i in i0 as usize..=i1 as usize {
            for j in j0 as usize..=j1 as usize {
                bins[i * w + j].push(t as u32);
            }
        }
    }
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (mut nearest, mut ambiguous) = (vec![None; h * w], vec![false; h * w]);
    for i in 0..h {
        for j in 0..w {
            let q = [j as f64, i as f64];
            let ray = [(q[0] - k.cx) / k.fx, (q[1] - k.cy) / k.fy, 1.0];
            // (depth, signed distance in pixels to the nearest edge (> 0 inside), triangle)
            let mut hits: Vec<(f64, f64, usize)> = Vec::new();
            for &t in &bins[i * w + j] {
                let (c, p) = projected[t as usize];
                let area = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0]);
                if area == 0.0 {
                    continue;
                }
                let inside = (0..3)
                    .map(|e| {
                        let (a, b) = (p[e], p[(e + 1) % 3]);
                        let edge = (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]);
                        edge * area.signum() / (b[0] - a[0]).hypot(b[1] - a[1])
                    })
                    .fold(f64::INFINITY, f64::min);
                if inside < -margin {
                    continue;
                }
                let n = cross(sub(c[1], c[0]), sub(c[2], c[0]));
                hits.push((dot(n, c[0]) / dot(n, ray), inside, t as usize));
            }
            let best = hits.iter().filter(|h| h.1 >= 0.0).min_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)));
            if let Some(&(z, _, t)) = best {
                nearest[i * w + j] = Some(t);
                ambiguous[i * w + j] = hits.iter().any(|&(hz, d, u)| (d < margin && hz <= z * (1.0 + 1e-6)) || (u != t && (hz - z).abs() < 1e-6 * z));
            } else {
                ambiguous[i * w + j] = !hits.is_empty();
            }
        }
    }
    (nearest, ambiguous)
}

/// The share of `pixels` (triangle, id) whose triangle's pixels all carry its id and
/// whose id's pixels all belong to its triangle: where the ids give the ray caster's
/// partition of the image into triangles.
fn partition_agreement(pixels: &[(usize, u32)]) -> f64 {
    let (mut per_triangle, mut per_id, mut per_pair) = (HashMap::new(), HashMap::new(), HashMap::new());
    for &(t, id) in pixels {
        *per_triangle.entry(t).or_insert(0usize) += 1;
        *per_id.entry(id).or_insert(0usize) += 1;
        *per_pair.entry((t, id)).or_insert(0usize) += 1;
    }
    let agree = pixels.iter().filter(|&&(t, id)| per_pair[&(t, id)] == per_triangle[&t] && per_pair[&(t, id)] == per_id[&id]).count();
    agree as f64 / pixels.len() as f64
}

fn id_of(rule: fn([f32; 3], [f32; 3], [f32; 3]) -> u32, positions: &[[f32; 3]], t: [u32; 3]) -> u32 {
    rule(positions[t[0] as usize], positions[t[1] as usize], positions[t[2] as usize])
}

#[test]
fn a_dense_small_mesh_gets_the_ray_casters_triangle_partition_and_keeps_its_ids() {
    let ctx = common::context();
    let (positions, colors, triangles) = patch();
    assert!(triangles.len() >= 870_000);
    let mesh = GpuMesh::upload(&ctx, &positions, &colors, &triangles).unwrap();
    let chunked = GpuMesh::upload_in_chunks(&ctx, &positions, &colors, &triangles, 10_000).unwrap();
    assert_eq!(chunked.chunk_count(), triangles.len().div_ceil(10_000));

    // The mesh written as OBJ with 6 decimals, as MeshLab and `%.6f` write it, and
    // read back: nearly every vertex moves (the print by up to 0.5 µm, the read by up to
    // half an f32 step more), no triangle changes its id.
    let dir = std::env::temp_dir().join(format!("mvrefine-ids-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let obj = dir.join("patch.obj");
    let mut text = String::new();
    for (p, c) in positions.iter().zip(&colors) {
        writeln!(text, "v {:.6} {:.6} {:.6} {:.6} {:.6} {:.6}", p[0], p[1], p[2], c[0], c[1], c[2]).unwrap();
    }
    for t in &triangles {
        writeln!(text, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).unwrap();
    }
    std::fs::write(&obj, text).unwrap();
    let back = Mesh::load(&obj).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    // tobj numbers the vertices in the order the faces use them: compare corner by corner.
    assert_eq!(back.triangles.len(), triangles.len());
    let corners = |m: &[[f32; 3]], ts: &[[u32; 3]]| ts.iter().map(|t| t.map(|i| m[i as usize])).collect::<Vec<_>>();
    let (before, after) = (corners(&positions, &triangles), corners(&back.positions, &back.triangles));
    let pairs = || before.iter().flatten().zip(after.iter().flatten());
    let moved = pairs().filter(|(a, b)| a != b).count();
    let largest = pairs().flat_map(|(a, b)| (0..3).map(move |k| (f64::from(a[k]) - f64::from(b[k])).abs())).fold(0.0, f64::max);
    assert!(moved * 10 > before.len() * 3 * 9 && largest <= 1e-6, "{moved} of {} corners moved, at most {largest:e} m", before.len() * 3);
    let changed = |rule: fn([f32; 3], [f32; 3], [f32; 3]) -> u32| before.iter().zip(&after).filter(|(a, b)| rule(a[0], a[1], a[2]) != rule(b[0], b[1], b[2])).count();
    let (changed_new, changed_old) = (changed(triangle_id), changed(triangle_id_1mm));
    println!("6-decimal OBJ round trip: {moved} of {} corners move (at most {largest:e} m); {changed_new} of {} triangles change id (the 1 mm rule: {changed_old})", before.len() * 3, triangles.len());
    assert_eq!(changed_new, 0, "no triangle changes its id in a 6-decimal round trip");
    let back_mesh = GpuMesh::upload(&ctx, &back.positions, &back.colors, &back.triangles).unwrap();

    for (name, cam) in cameras() {
        let (features, ids) = render(&ctx, &mesh, &cam);
        let hw = ids.len();

        // Against the ray caster: where both see a surface, away from edges (1/1000
        // of a pixel) and depth ties.
        let (nearest, ambiguous) = ray_cast(&cam, &positions, &triangles, 1e-3);
        let both: Vec<usize> = (0..hw).filter(|&p| !ambiguous[p] && nearest[p].is_some() && ids[p] != 0).collect();
        let coverage_disagrees = (0..hw).filter(|&p| !ambiguous[p] && nearest[p].is_some() != (ids[p] != 0)).count();
        let other_triangle = both.iter().filter(|&&p| ids[p] != id_of(triangle_id, &positions, triangles[nearest[p].unwrap()])).count();
        let rendered: Vec<(usize, u32)> = both.iter().map(|&p| (nearest[p].unwrap(), ids[p])).collect();
        let host = |rule| both.iter().map(|&p| (nearest[p].unwrap(), id_of(rule, &positions, triangles[nearest[p].unwrap()]))).collect::<Vec<_>>();
        let (agreement, agreement_host, agreement_1mm) = (partition_agreement(&rendered), partition_agreement(&host(triangle_id)), partition_agreement(&host(triangle_id_1mm)));
        let seen = rendered.iter().map(|r| r.0).collect::<std::collections::HashSet<_>>().len();
        println!(
            "{name}: {} of {hw} pixels compared ({seen} triangles; {} ambiguous); ids give the ray caster's partition on {:.3}% (host ids of the same triangles: {:.3}%; the 1 mm rule: {:.2}%); another triangle on {other_triangle}, coverage differs on {coverage_disagrees}",
            both.len(),
            ambiguous.iter().filter(|&&a| a).count(),
            100.0 * agreement,
            100.0 * agreement_host,
            100.0 * agreement_1mm
        );
        assert!(both.len() * 2 > hw, "{name}: the patch fills the view ({} of {hw} pixels compared)", both.len());
        assert!(agreement >= 0.995, "{name}: the ids give the partition on {:.3}% of the pixels", 100.0 * agreement);
        assert!(agreement_1mm < 0.95, "{name}: the 1 mm rule merges triangles ({:.2}%), the case the test is for", 100.0 * agreement_1mm);

        // In 88 chunks of 10 000 triangles: the same views.
        assert!(render(&ctx, &chunked, &cam) == (features, ids.clone()), "{name}: chunks of 10 000 triangles render the same features and ids");

        // After the round trip: the same ids, except where the vertices' moves (each
        // under 1 µm, at most 0.01 pixels here) can move an edge across a pixel
        // centre.
        let (_, back_ids) = render(&ctx, &back_mesh, &cam);
        let (_, near_edge) = ray_cast(&cam, &positions, &triangles, 2e-2);
        let compared = (0..hw).filter(|&p| !near_edge[p]).count();
        let differ: Vec<usize> = (0..hw).filter(|&p| !near_edge[p] && back_ids[p] != ids[p]).collect();
        println!("{name}: after the round trip the ids differ on {} of the {compared} pixels away from edges (on {} of all {hw})", differ.len(), (0..hw).filter(|&p| back_ids[p] != ids[p]).count());
        assert!(compared * 2 > hw, "{name}: {compared} of {hw} pixels away from edges");
        assert!(differ.is_empty(), "{name}: the round trip changes the ids of pixels {:?}", &differ[..differ.len().min(10)]);
    }
    common::assert_no_validation_messages(&ctx);
}

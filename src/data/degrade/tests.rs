//! Each step's effect on a flat wall seen from a straight camera path, one step at a time.

use super::*;

/// Every step off: no decimation, no range limit, no bulges, noise or holes.
fn off() -> Recipe {
    Recipe { keep_fraction: 1.0, decimation_error: 0.0, max_range: 1e6, bulges: 0, noise_base: 0.0, noise_per_metre: 0.0, holes: 0, ..Recipe::default() }
}

/// A wall in the plane y = `y` over x in [x0, x1], z in [0, 8], a grid of `step` squares
/// (two triangles each), vertices shared.
fn wall(y: f32, x0: f32, x1: f32, step: f32) -> Mesh {
    let (nx, nz) = (((x1 - x0) / step).round() as u32, (8.0 / step).round() as u32);
    let mut mesh = Mesh::default();
    for i in 0..=nx {
        for k in 0..=nz {
            mesh.positions.push([x0 + i as f32 * step, y, k as f32 * step]);
            mesh.colors.push([0.5; 3]);
        }
    }
    let v = |i: u32, k: u32| i * (nz + 1) + k;
    for i in 0..nx {
        for k in 0..nz {
            mesh.triangles.push([v(i, k), v(i + 1, k), v(i + 1, k + 1)]);
            mesh.triangles.push([v(i, k), v(i + 1, k + 1), v(i, k + 1)]);
        }
    }
    mesh
}

/// Camera positions every 0.1 m along x in [0, 40] at y = 0, z = 1.7.
fn cameras() -> Vec<DVec3> {
    (0..=400).map(|i| DVec3::new(i as f64 * 0.1, 0.0, 1.7)).collect()
}

fn pos(m: &Mesh, i: usize) -> DVec3 {
    DVec3::from_array(m.positions[i].map(f64::from))
}

fn area(m: &Mesh) -> f64 {
    m.triangles.iter().map(|t| 0.5 * (pos(m, t[1] as usize) - pos(m, t[0] as usize)).cross(pos(m, t[2] as usize) - pos(m, t[0] as usize)).length()).sum()
}

fn centroids(m: &Mesh) -> Vec<DVec3> {
    m.triangles.iter().map(|t| t.iter().fold(DVec3::ZERO, |a, &i| a + pos(m, i as usize)) / 3.0).collect()
}

#[test]
fn decimation_keeps_the_fraction_and_the_surface() {
    let hq = wall(5.0, 0.0, 40.0, 0.25);
    let (lq, s) = degrade(&hq, &cameras(), &Recipe { keep_fraction: 0.2, decimation_error: 0.01, ..off() }, 0).unwrap();
    let n = hq.triangles.len();
    assert_eq!((s.input_triangles, s.output_triangles), (n, lq.triangles.len()));
    assert!(lq.triangles.len() <= n / 5 && lq.triangles.len() >= n / 10, "{} of {n} triangles kept", lq.triangles.len());
    assert!(lq.positions.iter().all(|p| (p[1] - 5.0).abs() < 1e-5), "a flat wall stays flat");
    assert!((area(&lq) - area(&hq)).abs() < 0.01 * area(&hq), "area {} against {}", area(&lq), area(&hq));

    // The same wall with every triangle's own three vertices (an unwelded file) decimates too.
    let mut loose = Mesh::default();
    for t in &hq.triangles {
        for &i in t {
            loose.positions.push(hq.positions[i as usize]);
            loose.colors.push(hq.colors[i as usize]);
        }
        let k = loose.positions.len() as u32;
        loose.triangles.push([k - 3, k - 2, k - 1]);
    }
    let (lq_loose, _) = degrade(&loose, &cameras(), &Recipe { keep_fraction: 0.2, decimation_error: 0.01, ..off() }, 0).unwrap();
    assert!(lq_loose.triangles.len() <= n / 5, "unwelded: {} of {n} triangles kept", lq_loose.triangles.len());
}

#[test]
fn range_limit_drops_exactly_the_far_triangles() {
    let hq = wall(5.0, -50.0, 90.0, 0.5);
    let recipe = Recipe { max_range: 12.0, ..off() };
    let (lq, s) = degrade(&hq, &cameras(), &recipe, 0).unwrap();
    let near = |c: &DVec3| cameras().iter().map(|e| e.distance(*c)).fold(f64::INFINITY, f64::min);
    let expected = centroids(&hq).iter().filter(|c| near(c) <= 12.0).count();
    assert!(expected < hq.triangles.len() / 2 && expected > 0);
    assert_eq!((lq.triangles.len(), s.in_range_triangles), (expected, expected));
    assert!(centroids(&lq).iter().all(|c| near(c) <= 12.0));
    let err = degrade(&hq, &[DVec3::new(0.0, -100.0, 0.0)], &recipe, 0).unwrap_err().to_string();
    assert!(err.contains("max_range") && err.contains("does not see"), "{err}");
}

#[test]
fn range_noise_is_along_the_rays_and_grows_with_distance() {
    let mut hq = wall(4.0, 0.0, 40.0, 0.25);
    hq.append(&wall(16.0, 0.0, 40.0, 0.25)).unwrap();
    let recipe = Recipe { noise_base: 0.01, noise_per_metre: 0.005, ..off() };
    // Cameras off the vertices' grid, so that no vertex has two nearest cameras.
    let cams: Vec<DVec3> = cameras().iter().map(|c| *c + DVec3::new(0.013, 0.0, 0.0)).collect();
    let (lq, _) = degrade(&hq, &cams, &recipe, 3).unwrap();
    // Welded but not decimated: the vertices in the order the noise saw them.
    let reference = hq.simplified(1.0, 0.0);
    assert_eq!(lq.positions.len(), reference.positions.len());
    let mut normalised = [Vec::new(), Vec::new()];
    let mut raw = [0.0f64, 0.0];
    for i in 0..lq.positions.len() {
        let (p, q) = (pos(&reference, i), pos(&lq, i));
        let eye = *cams.iter().min_by(|a, b| a.distance(p).total_cmp(&b.distance(p))).unwrap();
        let ray = (p - eye).normalize();
        let moved = q - p;
        assert!(moved.cross(ray).length() < 1e-5 + 1e-4 * moved.length(), "vertex {i} moved off its ray: {moved} from {p} to {q}, eye {eye}");
        let sigma = 0.01 + 0.005 * p.distance(eye);
        let far = usize::from(p.y > 10.0);
        normalised[far].push(moved.dot(ray) / sigma);
        raw[far] += moved.length_squared();
    }
    for (wall, z) in normalised.iter().enumerate() {
        let sd = (z.iter().map(|v| v * v).sum::<f64>() / z.len() as f64).sqrt();
        assert!((sd - 1.0).abs() < 0.05, "wall {wall}: displacement / σ(d) has standard deviation {sd}, expected 1");
    }
    let (near_rms, far_rms) = ((raw[0] / normalised[0].len() as f64).sqrt(), (raw[1] / normalised[1].len() as f64).sqrt());
    assert!(far_rms > 1.8 * near_rms, "noise at 16 m ({far_rms}) not well above noise at 4 m ({near_rms})");
}

#[test]
fn bulges_are_smooth_bounded_and_along_the_normal() {
    let hq = wall(5.0, 0.0, 40.0, 0.25);
    let recipe = Recipe { bulges: 4, bulge_radius: 1.0, bulge_amplitude: 0.1, ..off() };
    let (lq, _) = degrade(&hq, &cameras(), &recipe, 7).unwrap();
    let reference = hq.simplified(1.0, 0.0);
    let moved: Vec<DVec3> = (0..lq.positions.len()).map(|i| pos(&lq, i) - pos(&reference, i)).collect();
    // The wall's normal is ±y: nothing moves along x or z.
    assert!(moved.iter().all(|m| m.x.abs() < 1e-5 && m.z.abs() < 1e-5));
    let largest = moved.iter().map(|m| m.y.abs()).fold(0.0, f64::max);
    assert!(largest > 0.04 && largest <= 4.0 * 0.1 + 1e-6, "largest bulge displacement {largest}");
    // Local: most of the wall (320 m²) is out of reach of four bumps of σ = 1 m.
    let displaced = moved.iter().filter(|m| m.y.abs() > 1e-3).count();
    assert!(displaced < moved.len() / 4 && displaced > 0, "{displaced} of {} vertices displaced", moved.len());
    // Smooth: a Gaussian's slope is at most A / (σ √e) ≈ 0.061 m a metre, ×4 bulges, over 0.25 m.
    for t in &reference.triangles {
        for k in 0..3 {
            let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
            let step = pos(&reference, a).distance(pos(&reference, b));
            assert!((moved[a].y - moved[b].y).abs() <= 4.0 * 0.0607 * step + 1e-6, "bulge jumps between vertices {a} and {b}");
        }
    }
}

#[test]
fn holes_are_round_and_only_where_asked() {
    let hq = wall(5.0, 0.0, 40.0, 0.1);
    let recipe = Recipe { holes: 3, hole_radius_min: 0.5, hole_radius_max: 1.0, ..off() };
    let (lq, _) = degrade(&hq, &cameras(), &recipe, 11).unwrap();
    let kept: std::collections::HashSet<[u64; 3]> = centroids(&lq).iter().map(|c| c.to_array().map(|v| (v * 1e4).round() as u64)).collect();
    let dropped: Vec<DVec3> = centroids(&hq).into_iter().filter(|c| !kept.contains(&c.to_array().map(|v| (v * 1e4).round() as u64))).collect();
    let removed_area = area(&hq) - area(&lq);
    assert!(removed_area > 0.25 * std::f64::consts::PI * 0.25 && removed_area <= 3.0 * std::f64::consts::PI * 1.0 + 0.1, "removed {removed_area} m²");
    // The dropped triangles form at most three clusters (single linkage at 0.2 m), each
    // no wider than a hole's diameter.
    let mut cluster = vec![usize::MAX; dropped.len()];
    let mut clusters = 0;
    for seed in 0..dropped.len() {
        if cluster[seed] != usize::MAX {
            continue;
        }
        let mut stack = vec![seed];
        cluster[seed] = clusters;
        while let Some(i) = stack.pop() {
            for j in 0..dropped.len() {
                if cluster[j] == usize::MAX && dropped[i].distance(dropped[j]) < 0.2 {
                    cluster[j] = clusters;
                    stack.push(j);
                }
            }
        }
        clusters += 1;
    }
    assert!((1..=3).contains(&clusters), "{clusters} clusters of dropped triangles");
    for c in 0..clusters {
        let members: Vec<&DVec3> = dropped.iter().zip(&cluster).filter(|(_, &k)| k == c).map(|(p, _)| p).collect();
        let width = members.iter().flat_map(|a| members.iter().map(move |b| a.distance(**b))).fold(0.0, f64::max);
        // Overlapping holes merge: at most three diameters.
        assert!(width <= 6.0, "cluster {c} is {width} m wide");
    }
}

#[test]
fn deterministic_for_a_seed_and_different_for_another() {
    let hq = wall(5.0, -40.0, 80.0, 0.25);
    let recipe = Recipe::default();
    let a = degrade(&hq, &cameras(), &recipe, 5).unwrap();
    assert_eq!(a, degrade(&hq, &cameras(), &recipe, 5).unwrap());
    assert_ne!(a.0, degrade(&hq, &cameras(), &recipe, 6).unwrap().0);
    assert!(a.0.triangles.iter().all(|t| spans_area(t.map(|i| a.0.positions[i as usize]))), "no zero-area triangle is written");
    assert!(a.1.decimated_triangles < a.1.input_triangles && a.1.in_range_triangles < a.1.decimated_triangles && a.1.output_triangles < a.1.in_range_triangles, "{:?}", a.1);
}

#[test]
fn bad_recipes_and_inputs_are_refused_naming_the_field() {
    let hq = wall(5.0, 0.0, 10.0, 0.5);
    let cases: [(Recipe, &str); 5] = [
        (Recipe { keep_fraction: 0.0, ..off() }, "`keep_fraction`: expected a number in (0, 1], got 0"),
        (Recipe { noise_per_metre: f64::NAN, ..off() }, "`noise_per_metre`"),
        (Recipe { max_range: -1.0, ..off() }, "`max_range`"),
        (Recipe { hole_radius_min: 2.0, hole_radius_max: 1.0, ..off() }, "`hole_radius_min` (2) must not exceed `hole_radius_max` (1)"),
        (Recipe { holes: MAX_FEATURES + 1, ..off() }, "`holes`: expected at most"),
    ];
    for (recipe, want) in cases {
        let err = degrade(&hq, &cameras(), &recipe, 0).unwrap_err().to_string();
        assert!(err.contains(want), "{err:?} lacks {want:?}");
    }
    let err = degrade(&hq, &[], &off(), 0).unwrap_err().to_string();
    assert!(err.contains("at least one camera"), "{err}");
    let err = degrade(&hq, &[DVec3::new(f64::NAN, 0.0, 0.0)], &off(), 0).unwrap_err().to_string();
    assert!(err.contains("camera position 0 is not finite"), "{err}");
    let scratch = crate::files::ScratchDir::new("degrade-recipe").unwrap();
    let path = scratch.write("r.toml", "keep_fraction = 0.5\nnoise = 1\n").unwrap();
    let err = Recipe::load(&path).unwrap_err().to_string();
    assert!(err.contains("r.toml") && err.contains("unknown field `noise`"), "{err}");
    let path = scratch.write("ok.toml", "keep_fraction = 0.5\nholes = 3\n").unwrap();
    assert_eq!(Recipe::load(&path).unwrap(), Recipe { keep_fraction: 0.5, holes: 3, ..Recipe::default() });
}

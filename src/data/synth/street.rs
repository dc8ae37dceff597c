//! The high-quality street mesh: road, kerbs, pavements, façades, cars, trees and
//! lamps, every edge at most `max_edge` long (the module docs of [`super`]).

use super::{hash_unit, value_noise, SynthConfig};
use crate::render::mesh::Mesh;
use glam::{DMat3, DMat4, DVec2, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;

// Cross-section of the street, metres from the road centre.
pub(super) const ROAD_HALF: f64 = 5.0;
pub(super) const KERB: f64 = 0.2;
pub(super) const KERB_HEIGHT: f64 = 0.15;
pub(super) const PAVEMENT: f64 = 2.5;
pub(super) const FACADE_OFFSET: f64 = ROAD_HALF + KERB + PAVEMENT;
pub(super) const CENTRE_LINE_HALF: f64 = 0.06;
pub(super) const EDGE_LINE: (f64, f64) = (3.0, 3.12);
pub(super) const DASH: f64 = 3.0;

/// The road's centre line: straight, a left arc of at most `max_turn` radians, straight again.
pub(super) struct Road {
    pub(super) straight: f64,
    pub(super) radius: f64,
    pub(super) max_turn: f64,
}

impl Road {
    /// Centre point and unit tangent at arc length `s`.
    pub(super) fn centre(&self, s: f64) -> (DVec2, DVec2) {
        if s <= self.straight {
            return (DVec2::new(s, 0.0), DVec2::X);
        }
        let a = ((s - self.straight) / self.radius).min(self.max_turn);
        let beyond = s - self.straight - a * self.radius;
        let t = DVec2::new(a.cos(), a.sin());
        (DVec2::new(self.straight + self.radius * a.sin(), self.radius * (1.0 - a.cos())) + t * beyond, t)
    }

    /// The world point `w` metres to the left of the centre at `s`, `z` above the road.
    pub(super) fn point(&self, s: f64, w: f64, z: f64) -> DVec3 {
        let (c, t) = self.centre(s);
        let n = t.perp();
        (c + n * w).extend(z)
    }

    /// A local frame at (s, w) on the road: x along the road, y left, z up.
    pub(super) fn frame(&self, s: f64, w: f64, z: f64) -> DMat4 {
        let (_, t) = self.centre(s);
        let x = t.extend(0.0);
        let y = t.perp().extend(0.0);
        DMat4::from_mat3_translation(DMat3::from_cols(x, y, DVec3::Z), self.point(s, w, z))
    }
}

pub(super) struct Material {
    pub(super) color: [f32; 3],
    pub(super) jitter: f32,
}

/// Accumulates the high-quality mesh.
pub(super) struct Builder {
    pub(super) mesh: Mesh,
    pub(super) materials: Vec<Material>,
    pub(super) max_edge: f64,
    pub(super) seed: u64,
}

impl Builder {
    pub(super) fn material(&mut self, color: [f32; 3], jitter: f32) -> u16 {
        self.materials.push(Material { color, jitter });
        (self.materials.len() - 1) as u16
    }

    pub(super) fn vertex(&mut self, p: DVec3, material: u16) -> u32 {
        let m = &self.materials[material as usize];
        let q = (p * 1000.0).round();
        let h = hash_unit(self.seed ^ 0x7e57, q.x as i64, q.y as i64, q.z as i64) * 2.0 - 1.0;
        let c = m.color.map(|v| (v * (1.0 + m.jitter * h as f32)).clamp(0.0, 1.0));
        self.mesh.positions.push(p.as_vec3().to_array());
        self.mesh.colors.push(c);
        (self.mesh.positions.len() - 1) as u32
    }

    pub(super) fn position(&self, i: u32) -> DVec3 {
        DVec3::from_array(self.mesh.positions[i as usize].map(f64::from))
    }

    /// A triangle wound so that its normal points along `outward`; degenerate ones are dropped.
    pub(super) fn tri(&mut self, a: u32, b: u32, c: u32, outward: DVec3) {
        let (pa, pb, pc) = (self.position(a), self.position(b), self.position(c));
        let n = (pb - pa).cross(pc - pa);
        if n.length_squared() < 1e-14 {
            return;
        }
        self.mesh.triangles.push(if n.dot(outward) >= 0.0 { [a, b, c] } else { [a, c, b] });
    }

    pub(super) fn quad(&mut self, a: u32, b: u32, c: u32, d: u32, outward: DVec3) {
        self.tri(a, b, c, outward);
        self.tri(a, c, d, outward);
    }

    /// A surface over the grid `us` × `vs`: each cell flat at its own height (along the
    /// surface normal), vertical walls where neighbouring heights differ. `cell` gives a
    /// cell's height and material from its centre (None: no surface), `map` takes
    /// (u, v, height) to the world.
    pub(super) fn grid_surface(&mut self, us: &[f64], vs: &[f64], cell: impl Fn(f64, f64) -> Option<(f64, u16)>, map: impl Fn(f64, f64, f64) -> DVec3) {
        let (nu, nv) = (us.len().saturating_sub(1), vs.len().saturating_sub(1));
        let um: Vec<f64> = us.windows(2).map(|w| (w[0] + w[1]) / 2.0).collect();
        let vm: Vec<f64> = vs.windows(2).map(|w| (w[0] + w[1]) / 2.0).collect();
        let cells: Vec<Option<(f64, u16)>> = (0..nv).flat_map(|j| (0..nu).map(move |i| (i, j))).map(|(i, j)| cell(um[i], vm[j])).collect();
        let mut keys: HashMap<(usize, usize, u64, u16), u32> = HashMap::new();
        let mut vertex = |b: &mut Builder, i: usize, j: usize, h: f64, m: u16| -> u32 {
            *keys.entry((i, j, h.to_bits(), m)).or_insert_with(|| b.vertex(map(us[i], vs[j], h), m))
        };
        for j in 0..nv {
            for i in 0..nu {
                let Some((h, m)) = cells[j * nu + i] else { continue };
                let up = map(um[i], vm[j], h + 1.0) - map(um[i], vm[j], h);
                let q = [vertex(self, i, j, h, m), vertex(self, i + 1, j, h, m), vertex(self, i + 1, j + 1, h, m), vertex(self, i, j + 1, h, m)];
                self.quad(q[0], q[1], q[2], q[3], up);
                // Walls towards the next cell in u and in v, facing the lower cell.
                if let Some(Some((h2, m2))) = (i + 1 < nu).then(|| cells[j * nu + i + 1]) {
                    if h2 != h {
                        let toward_low = (map(um[i + 1], vm[j], h) - map(um[i], vm[j], h)) * if h > h2 { 1.0 } else { -1.0 };
                        let w = [vertex(self, i + 1, j, h, m), vertex(self, i + 1, j + 1, h, m), vertex(self, i + 1, j + 1, h2, m2), vertex(self, i + 1, j, h2, m2)];
                        self.quad(w[0], w[1], w[2], w[3], toward_low);
                    }
                }
                if let Some(Some((h2, m2))) = (j + 1 < nv).then(|| cells[(j + 1) * nu + i]) {
                    if h2 != h {
                        let toward_low = (map(um[i], vm[j + 1], h) - map(um[i], vm[j], h)) * if h > h2 { 1.0 } else { -1.0 };
                        let w = [vertex(self, i, j + 1, h, m), vertex(self, i + 1, j + 1, h, m), vertex(self, i + 1, j + 1, h2, m2), vertex(self, i, j + 1, h2, m2)];
                        self.quad(w[0], w[1], w[2], w[3], toward_low);
                    }
                }
            }
        }
    }

    /// A box with rounded edges (radius `r`) centred at `centre` in `frame`, half sizes `half`.
    pub(super) fn rounded_box(&mut self, frame: &DMat4, centre: DVec3, half: DVec3, r: f64, material: u16) {
        let n = (half * 2.0 / self.max_edge).ceil().max(DVec3::ONE).as_uvec3();
        let inner = (half - DVec3::splat(r)).max(DVec3::ZERO);
        let mut keys: HashMap<[u32; 3], u32> = HashMap::new();
        let world_centre = frame.transform_point3(centre);
        for axis in 0..3 {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            for side in [0, n[axis]] {
                let mut outward = DVec3::ZERO;
                outward[axis] = if side == 0 { -1.0 } else { 1.0 };
                let outward = frame.transform_vector3(outward);
                let mut vertex = |bld: &mut Builder, ia: u32, ib: u32| -> u32 {
                    let mut key = [0u32; 3];
                    key[axis] = side;
                    key[a] = ia;
                    key[b] = ib;
                    *keys.entry(key).or_insert_with(|| {
                        let p = DVec3::from_array([0, 1, 2].map(|k| -half[k] + 2.0 * half[k] * key[k] as f64 / n[k] as f64));
                        let q = p.clamp(-inner, inner);
                        let p = q + (p - q).normalize_or_zero() * r.min(half.min_element());
                        bld.vertex(frame.transform_point3(centre + p), material)
                    })
                };
                for ia in 0..n[a] {
                    for ib in 0..n[b] {
                        let q = [vertex(self, ia, ib), vertex(self, ia + 1, ib), vertex(self, ia + 1, ib + 1), vertex(self, ia, ib + 1)];
                        let mid = (self.position(q[0]) + self.position(q[2])) / 2.0;
                        let out = if (mid - world_centre).dot(outward) > 0.0 { mid - world_centre } else { outward };
                        self.quad(q[0], q[1], q[2], q[3], out);
                    }
                }
            }
        }
    }

    /// A capped cylinder from `base` along unit `axis` (in `frame`).
    pub(super) fn cylinder(&mut self, frame: &DMat4, base: DVec3, axis: DVec3, radius: f64, length: f64, material: u16) {
        let axis = frame.transform_vector3(axis).normalize();
        let base = frame.transform_point3(base);
        let (e1, e2) = axis.any_orthonormal_pair();
        let segments = ((std::f64::consts::TAU * radius / self.max_edge).ceil() as usize).max(8);
        let rings = ((length / self.max_edge).ceil() as usize).max(1);
        let caps = ((radius / self.max_edge).ceil() as usize).max(1);
        let dir = |k: usize| {
            let a = std::f64::consts::TAU * k as f64 / segments as f64;
            e1 * a.cos() + e2 * a.sin()
        };
        // Rows of vertices: the bottom cap's rings inside-out, the side, the top cap's
        // rings outside-in; fans close both caps at their centres.
        let mut rows: Vec<(f64, f64)> = (1..=caps).map(|c| (0.0, radius * c as f64 / caps as f64)).collect();
        rows.extend((1..=rings).map(|r| (length * r as f64 / rings as f64, radius)));
        rows.extend((1..caps).rev().map(|c| (length, radius * c as f64 / caps as f64)));
        let bottom = self.vertex(base, material);
        let top = self.vertex(base + axis * length, material);
        let row_vertices: Vec<Vec<u32>> = rows
            .iter()
            .map(|&(h, r)| (0..segments).map(|k| self.vertex(base + axis * h + dir(k) * r, material)).collect())
            .collect();
        let centre = base + axis * (length / 2.0);
        for k in 0..segments {
            let k1 = (k + 1) % segments;
            self.tri(bottom, row_vertices[0][k], row_vertices[0][k1], -axis);
            let last = row_vertices.len() - 1;
            self.tri(top, row_vertices[last][k], row_vertices[last][k1], axis);
            for r in 0..last {
                let (lo, hi) = (&row_vertices[r], &row_vertices[r + 1]);
                let mid = (self.position(lo[k]) + self.position(hi[k1])) / 2.0;
                let (h, rad) = (rows[r].0 + rows[r + 1].0, rows[r].1 + rows[r + 1].1);
                // Side quads face outwards; cap rings face along the axis.
                let out = if rows[r].0 == rows[r + 1].0 { axis * if h > length { 1.0 } else { -1.0 } } else if rad > 0.0 { mid - (base + axis * (h / 2.0)) } else { mid - centre };
                self.quad(lo[k], lo[k1], hi[k1], hi[k], out);
            }
        }
    }

    /// A sphere of `radius` at `centre` (world), its radius modulated by `bumps` (a
    /// fraction) of smooth noise.
    pub(super) fn blobby_sphere(&mut self, centre: DVec3, radius: f64, bumps: f64, material: u16, max_edge: f64, seed: u64) {
        let rings = ((std::f64::consts::PI * radius / max_edge).ceil() as usize).max(4);
        let segments = ((std::f64::consts::TAU * radius / max_edge).ceil() as usize).max(6);
        let at = |theta: f64, phi: f64| {
            let d = DVec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos());
            centre + d * radius * (1.0 + bumps * (2.0 * value_noise(seed, d * 1.5) - 1.0))
        };
        let north = self.vertex(at(0.0, 0.0), material);
        let south = self.vertex(at(std::f64::consts::PI, 0.0), material);
        let grid: Vec<Vec<u32>> = (1..rings)
            .map(|r| {
                let theta = std::f64::consts::PI * r as f64 / rings as f64;
                (0..segments).map(|k| self.vertex(at(theta, std::f64::consts::TAU * k as f64 / segments as f64), material)).collect()
            })
            .collect();
        for k in 0..segments {
            let k1 = (k + 1) % segments;
            let first = &grid[0];
            let out = self.position(first[k]) - centre;
            self.tri(north, first[k], first[k1], out);
            let last = &grid[grid.len() - 1];
            let out = self.position(last[k]) - centre;
            self.tri(south, last[k], last[k1], out);
            for r in 0..grid.len() - 1 {
                let (a, b) = (&grid[r], &grid[r + 1]);
                let out = self.position(a[k]) - centre;
                self.quad(a[k], a[k1], b[k1], b[k], out);
            }
        }
    }
}

/// Sorted positions from `lo` to `hi` that include every `required` value inside the
/// range, with no gap longer than `max_step`.
pub(super) fn breakpoints(lo: f64, hi: f64, required: impl IntoIterator<Item = f64>, max_step: f64) -> Vec<f64> {
    let mut fixed: Vec<f64> = std::iter::once(lo).chain(required.into_iter().filter(|&x| x > lo && x < hi)).chain(std::iter::once(hi)).collect();
    fixed.sort_by(f64::total_cmp);
    fixed.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    let mut out = vec![lo];
    for w in fixed.windows(2) {
        let n = ((w[1] - w[0]) / max_step).ceil().max(1.0) as usize;
        out.extend((1..=n).map(|k| if k == n { w[1] } else { w[0] + (w[1] - w[0]) * k as f64 / n as f64 }));
    }
    out
}

/// The high-quality street mesh.
pub(super) fn street(config: &SynthConfig, road: &Road) -> Mesh {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut b = Builder { mesh: Mesh::default(), materials: Vec::new(), max_edge: config.max_edge, seed: config.seed };
    let length = config.length;
    // Along-road steps shrink so that the outer side of the curve keeps edges ≤ max_edge.
    let along = config.max_edge / (1.0 + FACADE_OFFSET / config.curve_radius);

    let asphalt = b.material([0.28, 0.28, 0.3], 0.15);
    let marking = b.material([0.92, 0.92, 0.9], 0.03);
    let kerb = b.material([0.62, 0.62, 0.6], 0.08);
    let pavement = b.material([0.56, 0.52, 0.47], 0.12);
    let window = b.material([0.12, 0.15, 0.2], 0.0);
    let door = b.material([0.36, 0.22, 0.12], 0.05);
    let glass = b.material([0.1, 0.12, 0.15], 0.0);
    let tyre = b.material([0.07, 0.07, 0.07], 0.02);
    let bark = b.material([0.35, 0.25, 0.15], 0.12);
    let leaves = b.material([0.2, 0.42, 0.15], 0.3);
    let metal = b.material([0.42, 0.42, 0.44], 0.04);
    let facades: Vec<u16> = [[0.85, 0.78, 0.62], [0.62, 0.32, 0.24], [0.66, 0.66, 0.67], [0.8, 0.6, 0.32], [0.55, 0.62, 0.7], [0.9, 0.89, 0.86]]
        .into_iter()
        .map(|c| b.material(c, 0.1))
        .collect();
    let paints: Vec<u16> = [[0.7, 0.08, 0.08], [0.1, 0.2, 0.55], [0.85, 0.85, 0.85], [0.15, 0.15, 0.15], [0.5, 0.5, 0.52], [0.2, 0.45, 0.25]]
        .into_iter()
        .map(|c| b.material(c, 0.02))
        .collect();

    // Ground: road, markings, kerbs, pavements.
    let dashes = (0..=(length / DASH) as usize).map(|k| k as f64 * DASH);
    let us = breakpoints(0.0, length, dashes, along);
    let edges = [ROAD_HALF, ROAD_HALF + KERB, CENTRE_LINE_HALF, EDGE_LINE.0, EDGE_LINE.1];
    let vs = breakpoints(-FACADE_OFFSET, FACADE_OFFSET, edges.iter().flat_map(|&e| [e, -e]), config.max_edge);
    b.grid_surface(
        &us,
        &vs,
        |s, w| {
            let a = w.abs();
            Some(if a > ROAD_HALF + KERB {
                (KERB_HEIGHT, pavement)
            } else if a > ROAD_HALF {
                (KERB_HEIGHT, kerb)
            } else if (a < CENTRE_LINE_HALF && (s / DASH).floor() as i64 % 2 == 0) || (a > EDGE_LINE.0 && a < EDGE_LINE.1) {
                (0.0, marking)
            } else {
                (0.0, asphalt)
            })
        },
        |s, w, h| road.point(s, w, h),
    );

    // Façades: buildings of varied width, height and colour on both sides.
    for side in [1.0f64, -1.0] {
        let mut start = 0.0;
        while start < length - 1e-6 {
            let width = rng.random_range(7.0..14.0f64).min(length - start);
            let width = if length - start - width < 3.0 { length - start } else { width };
            let height = rng.random_range(7.0..13.0f64);
            let colour = facades[rng.random_range(0..facades.len())];
            building(&mut b, &mut rng, road, side, start, start + width, height, colour, window, door, along, config.max_edge);
            start += width;
        }
    }

    // Street lamps, then trees between them, on both pavements.
    for side in [1.0f64, -1.0] {
        let mut lamps = Vec::new();
        let mut s = rng.random_range(3.0..8.0);
        while s < length - 1.0 {
            let w = side * (ROAD_HALF + KERB + 0.4);
            let f = road.frame(s, w, KERB_HEIGHT);
            b.cylinder(&f, DVec3::ZERO, DVec3::Z, 0.07, 5.0, metal);
            b.cylinder(&f, DVec3::new(0.0, 0.0, 4.9), DVec3::new(0.0, -side, 0.0), 0.05, 1.2, metal);
            b.rounded_box(&f, DVec3::new(0.0, -side * 1.25, 4.85), DVec3::new(0.25, 0.15, 0.08), 0.04, metal);
            lamps.push(s);
            s += rng.random_range(15.0..20.0);
        }
        let mut s = rng.random_range(2.0..6.0);
        while s < length - 1.0 {
            if lamps.iter().all(|&l: &f64| (l - s).abs() > 2.0) {
                let w = side * (ROAD_HALF + KERB + 1.1);
                let f = road.frame(s, w, KERB_HEIGHT);
                let trunk = rng.random_range(2.2..3.0);
                b.cylinder(&f, DVec3::ZERO, DVec3::Z, 0.15, trunk + 0.5, bark);
                let crown = rng.random_range(1.1..1.4);
                let centre = f.transform_point3(DVec3::new(0.0, 0.0, trunk + crown * 0.8));
                let seed = rng.random::<u64>();
                b.blobby_sphere(centre, crown, 0.15, leaves, config.max_edge, seed);
            }
            s += rng.random_range(8.0..12.0);
        }
    }

    // Parked cars along both kerbs, with gaps.
    for side in [1.0f64, -1.0] {
        let mut s = rng.random_range(3.0..7.0);
        while s < length - 3.0 {
            if rng.random::<f64>() > 0.3 {
                let f = road.frame(s, side * (ROAD_HALF - 1.1), 0.0);
                let paint = paints[rng.random_range(0..paints.len())];
                car(&mut b, &f, paint, glass, tyre);
            }
            s += rng.random_range(5.5..8.5);
        }
    }
    b.mesh
}

#[allow(clippy::too_many_arguments)]
pub(super) fn building(b: &mut Builder, rng: &mut ChaCha8Rng, road: &Road, side: f64, s0: f64, s1: f64, height: f64, colour: u16, window: u16, door: u16, along: f64, max_edge: f64) {
    const FLOOR: f64 = 3.0;
    const PITCH: f64 = 2.6;
    let base = KERB_HEIGHT;
    let mut rects: Vec<(f64, f64, f64, f64, f64, u16)> = Vec::new(); // s0, s1, z0, z1, depth, material
    let columns = ((s1 - s0) / PITCH).floor() as usize;
    let margin = (s1 - s0 - columns as f64 * PITCH) / 2.0;
    let floors = ((height - base) / FLOOR).floor() as usize;
    let door_column = if columns > 0 { rng.random_range(0..columns) } else { 0 };
    for c in 0..columns {
        let mid = s0 + margin + (c as f64 + 0.5) * PITCH;
        for f in 0..floors {
            let z = base + f as f64 * FLOOR;
            if f == 0 && c == door_column {
                rects.push((mid - 0.55, mid + 0.55, z, z + 2.2, 0.12, door));
            } else {
                rects.push((mid - 0.6, mid + 0.6, z + 0.9, z + 2.4, 0.15, window));
            }
        }
    }
    let us = breakpoints(s0, s1, rects.iter().flat_map(|r| [r.0, r.1]), along);
    let vs = breakpoints(base, height, rects.iter().flat_map(|r| [r.2, r.3]), max_edge);
    b.grid_surface(
        &us,
        &vs,
        |s, z| {
            let hit = rects.iter().find(|r| s > r.0 && s < r.1 && z > r.2 && z < r.3);
            Some(hit.map_or((0.0, colour), |r| (-r.4, r.5)))
        },
        |s, z, h| road.point(s, side * (FACADE_OFFSET - h), z),
    );
}

pub(super) fn car(b: &mut Builder, frame: &DMat4, paint: u16, glass: u16, tyre: u16) {
    b.rounded_box(frame, DVec3::new(0.0, 0.0, 0.68), DVec3::new(2.1, 0.88, 0.36), 0.14, paint);
    b.rounded_box(frame, DVec3::new(-0.25, 0.0, 1.3), DVec3::new(1.1, 0.78, 0.28), 0.16, glass);
    for (x, y) in [(1.35, 1.0), (1.35, -1.0), (-1.35, 1.0), (-1.35, -1.0)] {
        let base = DVec3::new(x, y * 0.78, 0.33);
        b.cylinder(frame, base, DVec3::new(0.0, y, 0.0), 0.33, 0.2, tyre);
    }
}

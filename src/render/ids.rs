//! Triangle ids (DESIGN.md): a u32 hash of the triangle's three world-space vertex
//! positions, independent of their order, with positions quantised to a millimetre
//! so that the same triangle gets the same id in every render (and after a
//! round trip through a file that rounds coordinates). 0 is reserved for background.
//! Different triangles can share an id (a 32-bit hash: about one pair in 2^32), which
//! the occlusion test tolerates.

/// Quantisation step of the vertex positions, in metres.
pub const QUANTUM: f64 = 1e-3;

fn mix(mut z: u64) -> u64 {
    // splitmix64's finaliser.
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn vertex_hash(v: [f32; 3]) -> u64 {
    v.iter().fold(0x9e37_79b9_7f4a_7c15u64, |h, &c| mix(h ^ ((f64::from(c) / QUANTUM).round() as i64 as u64)))
}

pub fn triangle_id(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> u32 {
    let mut h = [vertex_hash(a), vertex_hash(b), vertex_hash(c)];
    h.sort_unstable();
    let folded = mix(h[0] ^ mix(h[1] ^ mix(h[2])));
    let id = (folded ^ (folded >> 32)) as u32;
    if id == 0 { 1 } else { id }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_ignore_vertex_order_and_sub_millimetre_noise_and_are_never_zero() {
        let (a, b, c) = ([1.0, 2.0, 3.0], [4.0, 5.0, 6.5], [-1.0, 0.25, 9.0]);
        let id = triangle_id(a, b, c);
        assert_ne!(id, 0);
        assert_eq!(id, triangle_id(c, a, b));
        assert_eq!(id, triangle_id(b, a, c));
        assert_eq!(id, triangle_id([1.0002, 2.0, 3.0], b, c), "within the quantum");
        assert_ne!(id, triangle_id([1.01, 2.0, 3.0], b, c));
    }
}

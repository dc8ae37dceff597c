//! Triangle ids (DESIGN.md): a u32 hash of the triangle's three world-space vertex
//! positions, independent of their order; 0 is reserved for background.
//!
//! # The rule ([`RULE`], "hash-6dp")
//!
//! Each coordinate x (an f32, metres) is quantised to the grid of 6 decimals, the
//! micrometre: n = round_ties_even(x · 10⁶), an integer. A vertex hashes its three n,
//! a triangle its three vertex hashes, sorted; 0 maps to 1.
//!
//! Why this grid, the two sides the ids must meet:
//!
//! * **The same triangle keeps its id**, across renders and chunkings (the ids are
//!   computed on the host from the f32 positions alone), and across a round trip
//!   through a text file written with 6 decimals (`%.6f`, Rust's `{:.6}`, MeshLab) or
//!   more. The product of an f32 (24 significant bits) and 10⁶ (14 bits after its
//!   factor 2⁶) is exact in f64, so n is exactly the integer a correctly rounding
//!   6-decimal print writes, D = n / 10⁶ (glibc printf, Rust and Python all round
//!   exact ties half to even, as round_ties_even does). Reading D back gives the f32
//!   x' nearest D, so |x' − D| ≤ |x − D| ≤ 0.5·10⁻⁶ (x itself is an f32 candidate):
//!   x'·10⁶ lies within half a unit of n and rounds to n; when the half is exact, x is
//!   a tie (an odd multiple of 1/128 m), n is even, and x' is x or the mirror tie on
//!   the other side of D, which rounds to the even n as well. This holds at every
//!   magnitude; above 16 m the print even re-reads as the very same f32. A coarser
//!   grid cannot do this: a coordinate within the print's rounding error of a cell
//!   boundary changes cell, with a probability of about 0.5·10⁻⁶ / quantum (the
//!   former 1 mm grid gave 0.44% of the triangles of tests/ids.rs's patch another id
//!   after a 6-decimal OBJ round trip; this rule none).
//! * **Distinct triangles get distinct ids**, up to the hash: coordinates more than
//!   1 µm apart always quantise apart (rounding is monotone and moves a value by at
//!   most half a unit), so vertices more than √3 µm apart have distinct quantised
//!   positions: those of an object scan with 0.1 mm edges, and from 16 m on every
//!   two different f32 (their spacing there exceeds 1 µm). Two different triangles
//!   of such a mesh share an id only through the 32-bit hash: about
//!   n² / 2³³ pairs of n triangles, a few pixels' worth in a dense mesh. The former
//!   1 mm grid gave triangles with sub-millimetre edges the ids of their neighbours:
//!   on a 0.2 m patch of 871 k triangles with 0.3 mm edges (tests/ids.rs) the ids
//!   gave a ray caster's triangle partition on 91.6% of a view of the whole patch
//!   and 18% of a close-up; now on 99.997% (two pixels of one hash collision) and
//!   100%.
//!
//! Not covered: files printed with fewer than 6 decimals (their coordinates move by
//! more than a micrometre, so render from the file itself), and writers that round
//! exact ties away from zero (the ids of triangles with a coordinate at an odd
//! multiple of 1/128 m change).
//!
//! Datasets record the rule in `index.json` (src/data/dataset.rs), so views of two
//! rules are never mixed.

/// The name of the id rule, recorded in datasets' `index.json`.
pub const RULE: &str = "hash-6dp";

/// The rule before "hash-6dp" (coordinates rounded to 1 mm, ties away from zero): the
/// rule of datasets whose `index.json` names none.
pub const RULE_1MM: &str = "hash-1mm";

/// Quantisation steps per metre: the 6-decimal grid.
pub const STEPS_PER_METRE: f64 = 1e6;

/// A coordinate on the 6-decimal grid: round_ties_even(x · 10⁶), exactly (the product
/// is exact in f64). Saturates beyond ±9.2·10¹² m.
pub fn quantise(x: f32) -> i64 {
    (f64::from(x) * STEPS_PER_METRE).round_ties_even() as i64
}

fn mix(mut z: u64) -> u64 {
    // splitmix64's finaliser.
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn vertex_hash_of(n: [i64; 3]) -> u64 {
    n.iter().fold(0x9e37_79b9_7f4a_7c15u64, |h, &c| mix(h ^ c as u64))
}

fn finish(mut h: [u64; 3]) -> u32 {
    h.sort_unstable();
    let folded = mix(h[0] ^ mix(h[1] ^ mix(h[2])));
    fold_to_id(folded)
}

fn fold_to_id(folded: u64) -> u32 {
    let id = (folded ^ (folded >> 32)) as u32;
    if id == 0 { 1 } else { id }
}

/// The id of the triangle (a, b, c) under [`RULE`].
pub fn triangle_id(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> u32 {
    finish([a, b, c].map(|v| vertex_hash_of(v.map(quantise))))
}

/// The id under the former rule, [`RULE_1MM`] (round(x / 1 mm), ties away from zero):
/// kept to measure what the change did, not used to render.
pub fn triangle_id_1mm(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> u32 {
    finish([a, b, c].map(|v| vertex_hash_of(v.map(|x| (f64::from(x) / 1e-3).round() as i64))))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64: uniform u64.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        /// Uniform in [-1, 1).
        fn unit(&mut self) -> f64 {
            (self.next() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    /// Prints `x` with 6 decimals, checks that the print is the decimal n / 10⁶ with
    /// n = quantise(x), reads it back and checks that it quantises to n again.
    fn round_trip(x: f32) {
        let printed = format!("{x:.6}");
        let digits: String = printed.chars().filter(|&c| c != '.').collect();
        let n: i64 = digits.parse().unwrap();
        assert_eq!(n, quantise(x), "{x:e} prints as {printed}: the print rounds like quantise");
        let back: f32 = printed.parse().unwrap();
        assert_eq!(quantise(back), quantise(x), "{x:e} -> {printed} -> {back:e}");
    }

    #[test]
    fn ids_ignore_vertex_order_and_are_never_zero() {
        let (a, b, c) = ([1.0, 2.0, 3.0], [4.0, 5.0, 6.5], [-1.0, 0.25, 9.0]);
        let id = triangle_id(a, b, c);
        assert_ne!(id, 0);
        for (p, q, r) in [(a, c, b), (b, a, c), (b, c, a), (c, a, b), (c, b, a)] {
            assert_eq!(id, triangle_id(p, q, r));
        }
        assert_eq!(id, triangle_id([1.000_000_2, 2.0, 3.0], b, c), "within the micrometre");
        assert_ne!(id, triangle_id([1.000_002, 2.0, 3.0], b, c), "2 µm away");
        // A hash that folds to 0 becomes 1: 0 stays the background.
        assert_eq!(fold_to_id(0), 1);
        assert_eq!(fold_to_id(0x1234_5678_1234_5678), 1);
        assert_eq!(fold_to_id(0x0000_0001_0000_0000), 1);
        assert_eq!(fold_to_id(0x0000_0000_0000_0007), 7);
    }

    #[test]
    fn quantise_is_the_exact_decimal_rounding_ties_to_even() {
        // f32 · 10⁶ is exact in f64: no rounding before round_ties_even.
        let mut rng = Rng(0x2545_f491_4f6c_dd1d);
        for _ in 0..100_000 {
            let x = (rng.unit() * 1000.0) as f32;
            let p = f64::from(x) * 1e6;
            assert_eq!(p / 1e6, f64::from(x), "{x:e}");
        }
        assert_eq!(quantise(1.0 / 128.0), 7812, "0.0078125 -> 0.007812");
        assert_eq!(quantise(3.0 / 128.0), 23438, "0.0234375 -> 0.023438");
        assert_eq!(quantise(-1.0 / 128.0), -7812);
        assert_eq!(format!("{:.6}", 1.0f32 / 128.0), "0.007812", "Rust's print rounds ties to even too");
        assert_eq!(format!("{:.6}", 3.0f32 / 128.0), "0.023438");
        assert_eq!(quantise(-0.0), 0);
        assert_eq!(quantise(1e-9), 0);
    }

    #[test]
    fn a_six_decimal_round_trip_keeps_every_quantised_coordinate() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        // Random values of several magnitudes, including the edges 8, 16 and 32 m where
        // the spacing of f32 doubles to 0.95, 1.9 and 3.8 µm.
        for scale in [1e-5, 1e-3, 0.1, 0.2, 1.0, 8.0, 16.0, 32.0, 100.0, 1e4, 1e5, 1e7] {
            for _ in 0..200_000 {
                round_trip((rng.unit() * scale) as f32);
            }
        }
        // Every f32 within 2^17 steps of 8, 16 and 32 (either sign).
        for edge in [8.0f32, 16.0, 32.0] {
            let bits = edge.to_bits();
            for k in bits - (1 << 17)..bits + (1 << 17) {
                round_trip(f32::from_bits(k));
                round_trip(-f32::from_bits(k));
            }
        }
        // Exact ties x·10⁶ = n + ½ are the odd multiples of 1/128: all of them below
        // 2048 m, and random ones up to 131072 m (where they stop being f32).
        for j in (1..1u32 << 18).step_by(2) {
            round_trip(j as f32 / 128.0);
            round_trip(-(j as f32) / 128.0);
        }
        for _ in 0..200_000 {
            let j = (rng.next() % (1 << 24)) as u32 | 1;
            round_trip(j as f32 / 128.0);
        }
        // Random bit patterns: every exponent, subnormals included.
        for _ in 0..500_000 {
            let x = f32::from_bits(rng.next() as u32);
            if x.is_finite() && x.abs() < 1e12 {
                round_trip(x);
            }
        }
    }

    #[test]
    fn coordinates_more_than_a_micrometre_apart_quantise_apart() {
        let mut rng = Rng(0x1234_5678_9abc_def1);
        for scale in [1e-3, 0.1, 1.0, 10.0, 100.0, 1e4] {
            for _ in 0..200_000 {
                let x = (rng.unit() * scale) as f32;
                // The nearest f32 more than 1 µm above x.
                let mut y = (f64::from(x) + 1e-6) as f32;
                while f64::from(y) - f64::from(x) <= 1e-6 {
                    y = y.next_up();
                }
                while f64::from(y.next_down()) - f64::from(x) > 1e-6 {
                    y = y.next_down();
                }
                assert!(quantise(y) > quantise(x), "{x:e} and {y:e} are {} µm apart", (f64::from(y) - f64::from(x)) * 1e6);
            }
        }
        // From 16 m on, consecutive f32 are more than 1 µm apart: all distinct.
        for k in 0..100_000u32 {
            let x = f32::from_bits(16.0f32.to_bits() + k);
            assert!(quantise(x.next_up()) > quantise(x));
        }
    }

    /// A 5 cm patch of a scan with 0.25 mm edges (200 × 200 cells, 80 000 triangles):
    /// distinct ids up to the hash's birthday collisions, where the former 1 mm rule
    /// merges them by the thousand.
    #[test]
    fn the_triangles_of_a_sub_millimetre_grid_get_distinct_ids() {
        let vertex = |i: u32, j: u32| {
            let (x, y) = (0.07 + 2.5e-4 * j as f32, -0.03 + 2.5e-4 * i as f32);
            [x, y, 0.4 + 0.003 * (60.0 * x).sin() * (45.0 * y).cos()]
        };
        let (mut new, mut old) = (Vec::new(), Vec::new());
        for i in 0..200 {
            for j in 0..200 {
                for (a, b, c) in [(vertex(i, j), vertex(i, j + 1), vertex(i + 1, j)), (vertex(i, j + 1), vertex(i + 1, j + 1), vertex(i + 1, j))] {
                    new.push(triangle_id(a, b, c));
                    old.push(triangle_id_1mm(a, b, c));
                }
            }
        }
        let pairs = |ids: &mut Vec<u32>| {
            ids.sort_unstable();
            let mut pairs = 0usize;
            let mut k = 0;
            while k < ids.len() {
                let run = ids[k..].iter().take_while(|&&id| id == ids[k]).count();
                pairs += run * (run - 1) / 2;
                k += run;
            }
            pairs
        };
        let n = new.len() as f64;
        let expected = n * (n - 1.0) / 2.0 / 2f64.powi(32);
        let (new_pairs, old_pairs) = (pairs(&mut new), pairs(&mut old));
        println!("{} triangles: {new_pairs} pairs share an id (birthday bound {expected:.2}); 1 mm rule: {old_pairs}", new.len());
        // Poisson(0.75): P(more than 6) < 1e-4.
        assert!(new_pairs <= 6, "{new_pairs} pairs share an id, {expected:.2} expected of a 32-bit hash");
        assert!(old_pairs > 10_000, "the 1 mm rule merges sub-millimetre triangles: {old_pairs} pairs");
    }
}

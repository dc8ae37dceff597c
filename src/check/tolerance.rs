//! Every tolerance kernel-test uses, in one place. An element passes when
//! `|got − want| ≤ abs + rel · scale`, where `scale` is `|want|` unless the check says
//! otherwise (sums use the sum of the magnitudes of their terms). Each bound follows
//! from the precision Vulkan guarantees for the operations the kernel performs.

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    pub name: &'static str,
    pub abs: f64,
    pub rel: f64,
    /// Where the bound comes from, printed by kernel-test.
    pub why: &'static str,
}

/// 2^-24: the relative error of one f32 rounding.
const U: f64 = 1.0 / 16_777_216.0;

impl Tolerance {
    pub const EXACT: Tolerance = Tolerance { name: "exact", abs: 0.0, rel: 0.0, why: "data movement: bit-exact" };
    pub const ONE_ROUNDING: Tolerance =
        Tolerance { name: "1 rounding", abs: 0.0, rel: U, why: "add, mul: correctly rounded in Vulkan" };
    pub const TWO_ROUNDINGS: Tolerance = Tolerance {
        name: "2 roundings",
        abs: 0.0,
        rel: 2.0 * U,
        why: "fma may round after the multiply and the add; scale = sum of |terms|",
    };
    pub const EXP: Tolerance = Tolerance {
        name: "exp",
        abs: 12.0 * U,
        rel: 12.0 * U,
        why: "exp within 3+2|x| ulp for |x| ≤ 1 (≤ 10·2^-24 relative), then two roundings",
    };
    pub const SUM: Tolerance = Tolerance {
        name: "sum",
        abs: 0.0,
        rel: 48.0 * U,
        why: "at most 48 levels of f32 additions for n < 2^32; scale = sum of |x|",
    };
    pub const CONV: Tolerance = Tolerance {
        name: "conv",
        abs: 0.0,
        rel: 1e-4,
        why: "f32 sums of products (conv2d): scale = sum of |terms|; error ~ sqrt(L)·2^-24 for L terms, at most L·2^-24",
    };

    pub const ALL: &'static [Tolerance] =
        &[Tolerance::EXACT, Tolerance::ONE_ROUNDING, Tolerance::TWO_ROUNDINGS, Tolerance::EXP, Tolerance::SUM, Tolerance::CONV];

    /// Relative step and agreement of the central finite-difference checks of the
    /// analytic f64 backward (truncation error is O(h²)).
    pub const FINITE_DIFFERENCE_STEP: f64 = 1e-5;
    pub const FINITE_DIFFERENCE_AGREEMENT: f64 = 1e-6;

    pub fn allows(&self, error: f64, scale: f64) -> bool {
        error <= self.abs + self.rel * scale
    }
}

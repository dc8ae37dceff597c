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
    pub const ADAM: Tolerance = Tolerance {
        name: "adam",
        abs: 0.0,
        rel: 32.0 * U,
        why: "≈16 ulp: 2 divisions (2.5 ulp), sqrt (inverse sqrt, 2 ulp), 6 roundings; scale = sum of |terms|",
    };
    pub const GRAD_NORM: Tolerance = Tolerance {
        name: "grad norm",
        abs: 0.0,
        rel: 56.0 * U,
        why: "the sum's 48 levels, then sqrt and a division",
    };
    pub const RASTER: Tolerance = Tolerance {
        name: "raster",
        abs: 1e-5,
        rel: 1e-4,
        why: "f32 plane intersection and barycentrics in the camera frame (coordinates ≤ 10 m)",
    };
    pub const WARP: Tolerance = Tolerance {
        name: "warp",
        abs: 1e-6,
        rel: 32.0 * U,
        why: "≈16 ulp on each term of p_n; scale = |value| + its slope × the terms of p_n (PairGeometry::position_reach)",
    };
    pub const WARP_GRADIENT: Tolerance = Tolerance {
        name: "warp grad",
        abs: 1e-6,
        rel: 1e-4,
        why: "sums over pairs, taps and channels of products through dp/dd; scale = sum of |terms|",
    };
    pub const NORM: Tolerance = Tolerance {
        name: "norm",
        abs: 0.0,
        rel: 128.0 * U,
        why: "normalisation statistics from blocked f32 sums (≤ 72 roundings for M ≤ 2^18 values: 32 + M/8192 + 8 \
              per workgroup, 32 + M/32 per invocation for M ≤ 1024; + ≤ 32 terms across channels or views), \
              then rsqrt (2 ulp) and 4 roundings; \
              scale = the magnitudes the errors of mean and 1/std are relative to (see ops::group_norm)",
    };
    /// Long sums of products (convolutions, matmuls, the dynamic filter, weighted sums
    /// of views), measured against Σ|terms| of each output element: the issue's
    /// "normalised measure".
    pub const DOT: Tolerance = Tolerance {
        name: "normalised",
        abs: 0.0,
        rel: 1e-4,
        why: "sums of k products in f32 err ≤ k·2^-24·Σ|terms| at worst (~sqrt(k)·2^-24 typically); the kernels \
              sum in blocks (K-tiles of 16, chunks of 1024, split reductions), ≤ 1e-4 for every shape checked; \
              scale = Σ|terms|",
    };
    pub const SOFTMAX: Tolerance = Tolerance {
        name: "softmax",
        abs: 0.0,
        rel: 32.0 * U,
        why: "exp(x−max) for |x| ≤ 1 within 7 ulp, the subtraction 2, a sum of V ≤ 8 positive terms 7, the division 2.5: < 32·2^-24; backward scale = y·(|dy| + Σ|y·dy|)",
    };
    pub const LOSS: Tolerance = Tolerance {
        name: "loss",
        abs: 0.0,
        rel: 64.0 * U,
        why: "each term ≤ 10 roundings (a division is 2.5 ulp), the tree sum ≤ 24 levels, the mean one division: < 64·2^-24; forward scale = Σ|terms| / count",
    };
    /// Softmax over 70 000 views (tests/loop_limits.rs): its sequential sums of equal
    /// terms, not the 8 views of the network.
    pub const LONG_SOFTMAX: Tolerance = Tolerance {
        name: "long softmax",
        abs: 0.0,
        rel: 5e-3,
        why: "a sequential f32 sum of k ≤ 70 000 equal-size terms errs by ≤ k·2^-24 ≈ 4.2e-3 (a truncated loop is off by far more); scale as softmax",
    };
    /// The whole network on the device against its f64 reference (tests/model.rs).
    pub const NETWORK: Tolerance = Tolerance {
        name: "network",
        abs: 0.0,
        rel: 2e-5,
        why: "~40 layers of f32 sums (≈ sqrt(k)·2^-24 of Σ|terms| each, DOT's typical case) and group norms that \
              rescale the error with the signal, adding up layer after layer: ≈ 340 ulp of scale = the largest \
              |value| of the output (the tiny network measures ≤ 2.3e-6 in every mode)",
    };
    /// The device's backward through the whole network against central differences of
    /// the f64 reference (tests/model.rs).
    pub const NETWORK_GRADIENT: Tolerance = Tolerance {
        name: "network grad",
        abs: 0.0,
        rel: 5e-3,
        why: "the backward's f32 sums compound over the forward's and the backward's ~80 layers (NETWORK each way), \
              and central differences with a step of 1e-4 err by O(1e-8)·f'''; scale = |finite difference| + 1% of the \
              largest |finite difference| of the sample (gradients near zero are measured against the sample's size)",
    };
    /// The geometric-consistency loss on the device against its f64 reference
    /// (tests/loss.rs): a warp, a difference and a masked mean.
    pub const CONSISTENCY: Tolerance = Tolerance {
        name: "consistency",
        abs: 0.0,
        rel: 128.0 * U,
        why: "each term |warped − d̃|: the warp's 32 ulp of |warped| + its slope × the reach of p_n (WARP) and of |d̃|, \
              the difference and |·| one rounding each; then the masked mean (LOSS, 64 ulp): < 128·2^-24 of \
              scale = the mean over the pixel set of |warped| + |d̃| + the sample's sensitivity to p_n",
    };
    /// The training loss's gradient on the tape against finite differences of its f64
    /// reference (tests/loss.rs).
    pub const LOSS_GRADIENT: Tolerance = Tolerance {
        name: "loss grad",
        abs: 0.0,
        rel: 1e-3,
        why: "the tape's f32 backward (berHu and Sobel slopes within a few ulp; the warp's depth backward within \
              WARP_GRADIENT, 1e-4 of Σ|terms|, which exceeds the gradient where the sampled slope and the \
              reprojection cancel), the f32 forward moving the bilinear slopes (d* rounded, p_n within WARP), and \
              extrapolated one-sided differences with a step of 1e-6 (O(h²), f64 rounding 1e-16·L/h); scale = |finite \
              difference| + 1% of the sample's largest (tests/loss.rs measures ≤ 5e-5)",
    };
    /// The TSDF volume on the device against its f64 reference (refine::tsdf), each
    /// stored field in quanta of its storage.
    pub const TSDF: Tolerance = Tolerance {
        name: "tsdf",
        abs: 1.0,
        rel: 0.0,
        why: "tsdf in quanta of 1/32767, colour of 1/255 (weights compared exactly): both round the running average \
              to the stored grid after every view, so they differ by one quantum where the f32 value lies within its \
              few ulp of a rounding midpoint, and never more (an update scales an earlier difference by w/(w+1) < 1); \
              voxels with a decision within 2e-3 px or 1e-4 m of its threshold, and blocks within 1e-4 m of a segment, \
              are left out",
    };

    pub const ALL: &'static [Tolerance] = &[
        Tolerance::EXACT,
        Tolerance::ONE_ROUNDING,
        Tolerance::TWO_ROUNDINGS,
        Tolerance::EXP,
        Tolerance::SUM,
        Tolerance::ADAM,
        Tolerance::GRAD_NORM,
        Tolerance::RASTER,
        Tolerance::WARP,
        Tolerance::WARP_GRADIENT,
        Tolerance::NORM,
        Tolerance::DOT,
        Tolerance::SOFTMAX,
        Tolerance::LOSS,
        Tolerance::LONG_SOFTMAX,
        Tolerance::NETWORK,
        Tolerance::NETWORK_GRADIENT,
        Tolerance::CONSISTENCY,
        Tolerance::LOSS_GRADIENT,
        Tolerance::TSDF,
    ];

    /// Relative step and agreement of the central finite-difference checks of the
    /// analytic f64 backward (truncation error is O(h²)).
    pub const FINITE_DIFFERENCE_STEP: f64 = 1e-5;
    pub const FINITE_DIFFERENCE_AGREEMENT: f64 = 1e-6;

    pub fn allows(&self, error: f64, scale: f64) -> bool {
        error <= self.abs + self.rel * scale
    }
}

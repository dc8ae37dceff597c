//! What the op modules' checks, benches and golden runners are written against: random
//! inputs in [-1, 1] from a fixed seed, at several shapes (odd ones included), the
//! device result against the f64 CPU reference. Imports no op module (the ops import
//! it); the list of every op's [`OpDev`] is in `dev::registry`.

pub mod bench;
pub mod golden;
mod tolerance;

pub use tolerance::Tolerance;

use crate::error::{Error, Result};
use crate::vk::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;
use std::time::Instant;

/// Seed of every check's inputs (mixed with the check's name and shape, so that each
/// row gets the same inputs whatever `--filter` selects).
pub const SEED: u64 = 0x6d76_7265_6669_6e65;

/// Shapes shared by several checks.
pub mod shapes {
    /// Element-wise: one element, 7×13, a workgroup multiple and one past it, an NCHW
    /// image of odd sides, and a network-sized feature map.
    pub const ELEMENTWISE: &[&[usize]] = &[&[1], &[7, 13], &[256], &[257], &[1, 3, 7, 13], &[2, 16, 48, 144]];
    /// Adds a tensor needing more than 65535 workgroups, i.e. a 2-D grid.
    pub const ELEMENTWISE_LARGE: &[&[usize]] = &[&[1], &[7, 13], &[256], &[257], &[1, 3, 7, 13], &[65535 * 256 + 1]];
    /// Sums: lengths around a workgroup's 1024 elements and ones that need several passes.
    pub const REDUCTION: &[&[usize]] = &[&[1], &[7, 13], &[1024], &[1025], &[300_001], &[4, 8, 48, 144]];
}

pub struct Check {
    /// The kernel this check is about, with its variant in brackets where it has
    /// several (`--filter` matches a substring of it).
    pub name: &'static str,
    pub shapes: &'static [&'static [usize]],
    pub run: fn(&mut CheckCx<'_>, &[usize]) -> Result<Comparison>,
}

/// One op module's part of kernel-test, the benches and the golden runner: each op
/// module with any has one, `checks::DEV`, listed once in `dev::registry`.
pub struct OpDev {
    pub checks: &'static [Check],
    pub benches: &'static [bench::OpBench],
    /// (the op name golden cases give, its runner)
    pub goldens: &'static [(&'static str, golden::GoldenRunner)],
}

/// What a check's body gets: the context, its random inputs, and the comparison.
pub struct CheckCx<'a> {
    pub ctx: &'a Context,
    rng: ChaCha8Rng,
    perturb: bool,
}

/// Device result against the reference.
#[derive(Clone, Debug)]
pub struct Comparison {
    pub max_abs: f64,
    /// Largest |got − want| / |want| over elements with want ≠ 0.
    pub max_rel: f64,
    /// The element nearest to (or furthest past) its bound, with its values.
    pub worst_index: usize,
    pub worst: (f64, f64),
    pub tolerance: Tolerance,
    pub passed: bool,
}

impl CheckCx<'_> {
    /// `n` values uniform in [-1, 1].
    pub fn uniform(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.rng.random_range(-1.0f32..=1.0)).collect()
    }

    /// Compares element-wise; `scale[i]` replaces `|want[i]|` in the tolerance.
    pub fn compare(&self, got: &[f32], want: &[f64], scale: Option<&[f64]>, tolerance: Tolerance) -> Comparison {
        let mut got = got.to_vec();
        if self.perturb {
            // Test-only: a deliberately wrong device result, to show checks can fail.
            if let Some(first) = got.first_mut() {
                *first += 1e-3 * (1.0 + first.abs());
            }
        }
        let mut c = Comparison { max_abs: 0.0, max_rel: 0.0, worst_index: 0, worst: (0.0, 0.0), tolerance, passed: got.len() == want.len() };
        let mut worst = -1.0;
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            let err = (f64::from(g) - w).abs();
            let s = scale.map_or(w.abs(), |s| s[i]);
            let err = if err.is_nan() { f64::INFINITY } else { err };
            c.max_abs = c.max_abs.max(err);
            if w != 0.0 {
                c.max_rel = c.max_rel.max(err / w.abs());
            }
            if !tolerance.allows(err, s) {
                c.passed = false;
            }
            let normalised = err / (tolerance.abs + tolerance.rel * s).max(f64::MIN_POSITIVE);
            if normalised > worst {
                worst = normalised;
                c.worst_index = i;
                c.worst = (f64::from(g), w);
            }
        }
        c
    }
}

/// Checks an analytic f64 element-wise backward, `want[i] = dy[i]·f'(x[i])`, against
/// central differences of the f64 forward `f`. Points within a step of a kink (where
/// `f` is not differentiable) are skipped.
pub fn finite_difference_elementwise(op: &str, x: &[f64], dy: &[f64], want: &[f64], f: impl Fn(f64) -> f64) -> Result<()> {
    let h = Tolerance::FINITE_DIFFERENCE_STEP;
    for i in 0..x.len() {
        if x[i].abs() < 2.0 * h {
            continue;
        }
        let numeric = dy[i] * (f(x[i] + h) - f(x[i] - h)) / (2.0 * h);
        if (numeric - want[i]).abs() > Tolerance::FINITE_DIFFERENCE_AGREEMENT * (1.0 + want[i].abs()) {
            return Err(Error::Internal(format!(
                "{op}: the f64 reference backward disagrees with central differences at element {i} (x = {}): {} vs {numeric}",
                x[i], want[i]
            )));
        }
    }
    Ok(())
}

/// Checks an analytic gradient `want = ∂loss/∂x` against central differences of the
/// f64 `loss` at every element of `x` (use small shapes). The step is relative to
/// |x_i| (at least the absolute step), and the agreement is relative to the gradient's
/// largest magnitude, so that it works for any scale of input.
pub fn finite_difference(op: &str, x: &[f64], want: &[f64], loss: impl Fn(&[f64]) -> f64) -> Result<()> {
    let h0 = Tolerance::FINITE_DIFFERENCE_STEP;
    let largest = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut probe = x.to_vec();
    for i in 0..x.len() {
        let h = h0 * x[i].abs().max(1.0);
        probe[i] = x[i] + h;
        let up = loss(&probe);
        probe[i] = x[i] - h;
        let down = loss(&probe);
        probe[i] = x[i];
        let numeric = (up - down) / (2.0 * h);
        if (numeric - want[i]).abs() > Tolerance::FINITE_DIFFERENCE_AGREEMENT * (1.0 + largest) {
            return Err(Error::Internal(format!(
                "{op}: the f64 reference gradient disagrees with central differences at element {i}: {} vs {numeric}",
                want[i]
            )));
        }
    }
    Ok(())
}

/// Reproducible values in [-1, 1] from a small LCG: the tests' inputs and the fixed
/// weights of `mvrefine check-gradients` (the same on every machine and run).
pub fn lcg_uniform(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Indices of the elements a check compares: all `total` of them if at most `count`,
/// else `count` fixed, spread-out indices (for outputs too big for the f64 reference).
pub fn sample(total: usize, count: usize) -> Vec<usize> {
    if total <= count {
        return (0..total).collect();
    }
    (0..count as u64).map(|k| ((k.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 11) % total as u64) as usize).collect()
}

/// Upcasts device-precision data for the f64 references.
pub fn to_f64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

/// One row of kernel-test's table.
#[derive(Clone, Debug)]
pub struct Row {
    pub check: &'static str,
    pub shape: Vec<usize>,
    pub outcome: std::result::Result<Comparison, String>,
    pub seconds: f64,
}

impl Row {
    pub fn passed(&self) -> bool {
        matches!(&self.outcome, Ok(c) if c.passed)
    }
}

/// Runs `checks`, each at each of its shapes. `perturb` names a check whose device
/// result is deliberately made wrong (for the test that shows kernel-test fails).
/// A validation message during a check fails that row.
pub fn run_checks<'c>(ctx: &Context, checks: impl Iterator<Item = &'c Check>, perturb: Option<&str>, mut on_row: impl FnMut(&Row)) -> Vec<Row> {
    let mut rows = Vec::new();
    for check in checks {
        for &shape in check.shapes {
            let seed = SEED ^ fnv1a(check.name.as_bytes()) ^ fnv1a(format!("{shape:?}").as_bytes());
            let mut cx = CheckCx { ctx, rng: ChaCha8Rng::seed_from_u64(seed), perturb: perturb == Some(check.name) };
            let started = Instant::now();
            let mut outcome = (check.run)(&mut cx, shape).map_err(|e| e.to_string());
            let messages = ctx.take_validation_messages();
            if !messages.is_empty() {
                outcome = Err(format!("validation: {}", messages.join(" | ")));
            }
            let row = Row { check: check.name, shape: shape.to_vec(), outcome, seconds: started.elapsed().as_secs_f64() };
            on_row(&row);
            rows.push(row);
        }
    }
    rows
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

pub fn header() -> String {
    let mut s = String::from("tolerances: an element passes when |got - want| <= abs + rel * scale (scale = |want| unless noted)\n");
    for t in Tolerance::ALL {
        let _ = writeln!(s, "  {:<12} abs {:<9.2e} rel {:<9.2e} {}", t.name, t.abs, t.rel, t.why);
    }
    let _ = writeln!(
        s,
        "  backward references are also checked against central differences (step {:.0e}, agreement {:.0e})",
        Tolerance::FINITE_DIFFERENCE_STEP,
        Tolerance::FINITE_DIFFERENCE_AGREEMENT
    );
    let _ = write!(s, "{:<32} {:<18} {:>10} {:>10} {:>12} {:>6} {:>8}", "kernel", "shape", "max abs", "max rel", "tolerance", "result", "time");
    s
}

pub fn format_row(row: &Row) -> String {
    let shape = format!("{:?}", row.shape);
    match &row.outcome {
        Ok(c) => {
            let mut line = format!(
                "{:<32} {:<18} {:>10.2e} {:>10.2e} {:>12} {:>6} {:>7.2}s",
                row.check,
                shape,
                c.max_abs,
                c.max_rel,
                c.tolerance.name,
                if c.passed { "pass" } else { "FAIL" },
                row.seconds
            );
            if !c.passed {
                line += &format!("  worst: element {} got {:.9e} want {:.9e}", c.worst_index, c.worst.0, c.worst.1);
            }
            line
        }
        Err(e) => format!("{:<32} {:<18} {:>10} {:>10} {:>12} {:>6} {:>7.2}s  {e}", row.check, shape, "-", "-", "-", "FAIL", row.seconds),
    }
}

//! Benchmarks of the ops at the network's shapes, as one registry that the criterion
//! bench (`cargo bench --bench ops`) runs. Each op module lists its cases in a
//! `BENCHES` slice; a case prepares its tensors once and returns a closure that
//! records one run of the op.

use crate::error::Result;
use crate::ops;
use crate::vk::{Context, Recorder};

/// How much work one run does, for GFLOP/s or GB/s.
#[derive(Clone, Copy, Debug)]
pub enum Work {
    Flops(f64),
    Bytes(f64),
}

/// Records one run of the op on tensors prepared in advance.
pub type RecordRun = Box<dyn FnMut(&mut Recorder<'_>) -> Result<()>>;

pub struct OpBench {
    /// `op/shape`, e.g. `elu/2x16x96x288`.
    pub name: &'static str,
    pub prepare: fn(&Context) -> Result<(Work, RecordRun)>,
}

static REGISTRY: &[&[OpBench]] = &[ops::elu::BENCHES, ops::reduce::BENCHES, ops::conv2d::BENCHES];

pub fn benches() -> impl Iterator<Item = &'static OpBench> {
    REGISTRY.iter().flat_map(|module| module.iter())
}

/// Uniform values in [-1, 1] from a fixed seed, for benchmark inputs.
pub fn inputs(n: usize) -> Vec<f32> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(super::SEED);
    (0..n).map(|_| rng.random_range(-1.0f32..=1.0)).collect()
}

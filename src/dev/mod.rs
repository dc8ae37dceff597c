//! Kernel-test's checks, the benchmarks and the golden runner: compiled only with the
//! `dev` cargo feature (kernel-test, `mvrefine bench`, the tests and benches turn it
//! on), so that the shipped library (`libmvrefine.so`/`.a`) carries none of it.
//!
//! [`harness`] is what the op modules write their checks, benches and golden runners
//! against (each in a `checks` module beside the op, with one `checks::DEV`); it imports
//! no op module. [`registry`] lists every op's `DEV` once, above the ops. The benches of
//! whole passes (convs of a preset, the forward, the training step) are beside them.

pub mod conv_bench;
pub mod forward_bench;
pub mod gradient_check;
pub mod harness;
pub mod registry;
pub mod train_bench;

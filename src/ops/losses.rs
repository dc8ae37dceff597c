use crate::check::{bench, golden, Check};
pub(crate) static CHECKS: &[Check] = &[];
pub(crate) static BENCHES: &[bench::OpBench] = &[];
#[allow(dead_code)]
pub(crate) fn golden(_ctx: &crate::vk::Context, _case: &golden::GoldenCase) -> crate::error::Result<golden::GoldenResult> { todo!() }

//! The one list of every op module's checks, benches and golden runners ([`OPS`]):
//! kernel-test, `mvrefine bench ops`, the criterion benches, the golden runner and the
//! tests all find them here. It sits above `ops`, `geometry`, `render` and `refine`,
//! which know only `dev::harness`.

use super::harness::bench::OpBench;
use super::harness::golden::{self, CaseReport, GoldenRunner, LoadedCase};
use super::harness::{run_checks, Check, OpDev, Row};
use crate::error::Result;
use crate::vk::Context;
use crate::{geometry, ops, refine, render};
use std::path::Path;

/// In kernel-test's order of rows (the benches and golden ops follow the same order).
static OPS: &[&OpDev] = &[
    &ops::fill::checks::DEV,
    &ops::copy::checks::DEV,
    &ops::binary::checks::DEV,
    &ops::scale::checks::DEV,
    &ops::elu::checks::DEV,
    &ops::relu::checks::DEV,
    &ops::reduce::checks::DEV,
    &ops::optim::checks::DEV,
    &render::raster::checks::DEV,
    &geometry::warp::checks::DEV,
    &geometry::occlusion::checks::DEV,
    &geometry::pyramid::checks::DEV,
    &ops::group_norm::checks::DEV,
    &ops::norm_elu::checks::DEV,
    &ops::pixel_shuffle::checks::DEV,
    &ops::subsample::checks::DEV,
    &ops::concat::checks::DEV,
    &ops::linear::checks::DEV,
    &ops::normalize::checks::DEV,
    &ops::dynamic_filter::checks::DEV,
    &ops::softmax_views::checks::DEV,
    &ops::losses::checks::DEV,
    &ops::conv2d::checks::DEV,
    &refine::tsdf::checks::DEV,
];

/// Every check, in kernel-test's order.
pub fn checks() -> impl Iterator<Item = &'static Check> {
    OPS.iter().flat_map(|op| op.checks)
}

/// Every op bench case.
pub fn benches() -> impl Iterator<Item = &'static OpBench> {
    OPS.iter().flat_map(|op| op.benches)
}

/// Every op that golden cases can name, with its runner.
pub fn golden_ops() -> Vec<(&'static str, GoldenRunner)> {
    OPS.iter().flat_map(|op| op.goldens.iter().copied()).collect()
}

/// Runs every check whose name contains `filter` (see [`run_checks`]).
pub fn run(ctx: &Context, filter: Option<&str>, perturb: Option<&str>, on_row: impl FnMut(&Row)) -> Vec<Row> {
    run_where(ctx, |name| filter.is_none_or(|f| name.contains(f)), perturb, on_row)
}

/// [`run`] for the checks whose name satisfies `keep`.
pub fn run_where(ctx: &Context, keep: impl Fn(&str) -> bool, perturb: Option<&str>, on_row: impl FnMut(&Row)) -> Vec<Row> {
    run_checks(ctx, checks().filter(|c| keep(c.name)), perturb, on_row)
}

/// Runs the golden cases under `dir` ([`golden::run_dir`]) with every op's runner.
pub fn run_golden_dir(ctx: &Context, dir: &Path) -> Result<Vec<std::result::Result<CaseReport, String>>> {
    golden::run_dir(ctx, dir, &golden_ops())
}

/// Reads and checks the golden case in `folder` ([`golden::load_case`]).
pub fn load_golden_case(folder: &Path) -> Result<LoadedCase> {
    golden::load_case(folder, &golden_ops())
}

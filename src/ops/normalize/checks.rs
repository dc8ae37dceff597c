//! kernel-test's checks and benches of `ops::normalize` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, Check, CheckCx, Comparison, OpDev, Tolerance};

// ---------------------------------------------------------------- checks

/// Input shapes: one channel, odd sides, one pixel per view (std clamped), and the
/// presets' inputs (8 channels) for 4 views at 96×288 (paper) and 48×144 (small, tiny).
const SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[2, 8, 7, 13], &[3, 8, 1, 1], &[4, 8, 48, 144], &[4, 8, 96, 288]];
/// Scale-back shapes: the network output Δ̂ is one channel; also several channels.
const SCALE_SHAPES: &[&[usize]] = &[&[1, 1, 7, 13], &[3, 1, 5, 3], &[2, 3, 7, 13], &[4, 1, 96, 288]];

/// Largest tensor whose reference backward is also checked by finite differences.
const FINITE_DIFFERENCE_MAX: usize = 1024;

fn check_normalize(cx: &mut CheckCx<'_>, dims: &[usize], constant_first_view: bool) -> Result<Comparison> {
    let mut data = cx.uniform(dims.iter().product());
    if constant_first_view {
        // A view whose d_lq is constant (all background): std is clamped, output 0.
        data[..dims[2] * dims[3]].fill(0.5);
    }
    let x = cx.ctx.tensor_from_f32(dims, &data)?;
    let mut rec = cx.ctx.recorder()?;
    let (out, stats) = normalize_input(&mut rec, &x)?;
    rec.submit()?;
    let x64 = harness::to_f64(&data);
    let (c, hw) = (dims[1], dims[2] * dims[3]);
    let ref_stats = reference_stats(&x64, dims);
    let mut want = reference(&x64, dims);
    // Channel 0: the error of (d − mean)/std is relative to |out| (std's error) and to
    // (|d| + |mean| + mean|d|)/std (rounding of d − mean, the mean's error).
    let mut scale: Vec<f64> = (0..x64.len())
        .map(|i| {
            let (mean, std, mean_abs) = ref_stats[i / (c * hw)];
            if (i / hw) % c == 0 { want[i].abs() + (x64[i].abs() + mean.abs() + mean_abs) / std } else { x64[i].abs() }
        })
        .collect();
    for &(mean, std, mean_abs) in &ref_stats {
        want.extend([mean, std]);
        scale.extend([mean_abs, std + mean_abs + mean.abs()]);
    }
    let mut got = out.download_f32()?;
    got.extend(stats.download_f32()?);
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::NORM))
}

fn check_scale_back(cx: &mut CheckCx<'_>, dims: &[usize], backward_pass: bool) -> Result<Comparison> {
    let n = dims.iter().product::<usize>();
    let data = cx.uniform(n);
    // Stats as normalize_input leaves them: any mean, a positive std.
    let stats_data: Vec<f32> = cx.uniform(2 * dims[0]).chunks(2).flat_map(|p| [p[0], 0.1 + p[1].abs()]).collect();
    let std: Vec<f64> = stats_data.chunks(2).map(|p| f64::from(p[1])).collect();
    let x64 = harness::to_f64(&data);
    let want = reference_scale_back(&x64, &std);
    if backward_pass && n <= FINITE_DIFFERENCE_MAX {
        // `data` is dΔ* here; the loss Σ dΔ*·(std·Δ̂) as a function of Δ̂.
        let point = harness::to_f64(&cx.uniform(n));
        harness::finite_difference("scale_back_backward", &point, &want, |p| {
            reference_scale_back(p, &std).iter().zip(&x64).map(|(y, d)| y * d).sum()
        })?;
    }
    let x = cx.ctx.tensor_from_f32(dims, &data)?;
    let stats = cx.ctx.tensor_from_f32(&[dims[0], 2], &stats_data)?;
    let mut rec = cx.ctx.recorder()?;
    let out = if backward_pass { scale_back_backward(&mut rec, &x, &stats)? } else { scale_back(&mut rec, &x, &stats)? };
    rec.submit()?;
    Ok(cx.compare(&out.download_f32()?, &want, None, Tolerance::ONE_ROUNDING))
}

static CHECKS: &[Check] = &[
    Check { name: "normalize_input", shapes: SHAPES, run: |cx, d| check_normalize(cx, d, false) },
    Check { name: "normalize_input[flat view]", shapes: &[&[2, 8, 7, 13], &[1, 1, 96, 288]], run: |cx, d| check_normalize(cx, d, true) },
    Check { name: "scale_back", shapes: SCALE_SHAPES, run: |cx, d| check_scale_back(cx, d, false) },
    Check { name: "scale_back_backward", shapes: SCALE_SHAPES, run: |cx, d| check_scale_back(cx, d, true) },
];

// ---------------------------------------------------------------- benches

/// The paper preset's input (4 views × 8 channels at 96×288) and output (1 channel);
/// GB/s counts input and output.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "normalize_input/4x8x96x288", prepare: bench_normalize },
    bench::OpBench { name: "scale_back/4x1x96x288", prepare: bench_scale_back },
];

fn bench_normalize(ctx: &crate::vk::Context) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [4, 8, 96, 288];
    let n: usize = dims.iter().product();
    let x = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let out = ctx.tensor(&dims, DType::F32)?;
    let stats = ctx.tensor(&[4, 2], DType::F32)?;
    let run: bench::RecordRun = Box::new(move |rec| normalize_input_into(rec, &x, &out, &stats));
    Ok((bench::Work::Bytes(2.0 * 4.0 * n as f64), run))
}

fn bench_scale_back(ctx: &crate::vk::Context) -> Result<(bench::Work, bench::RecordRun)> {
    let dims = [4, 1, 96, 288];
    let n: usize = dims.iter().product();
    let x = ctx.tensor_from_f32(&dims, &bench::inputs(n))?;
    let stats = ctx.tensor_from_f32(&[4, 2], &[0.0, 1.5, 0.1, 0.5, -0.2, 2.0, 0.3, 0.7])?;
    let out = ctx.tensor(&dims, DType::F32)?;
    let run: bench::RecordRun = Box::new(move |rec| scale_back_into(rec, &x, &stats, &out));
    Ok((bench::Work::Bytes(2.0 * 4.0 * n as f64), run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[] };

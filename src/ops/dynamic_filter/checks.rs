//! kernel-test's checks, golden runner and benches of `ops::dynamic_filter` (the `dev` feature only).

use super::*;
use crate::dev::harness::{self, bench, golden, Check, CheckCx, Comparison, OpDev, Tolerance};

/// Outputs compared element by element below this many; beyond, a fixed sample.
const CHECKED_OUTPUTS: usize = 20_000;
/// Filter-gradient elements compared (each one is a sum over all pixels).
const CHECKED_FILTER_GRADS: usize = 2_000;
/// Central differences only where (cost of a loss) × (number of inputs) stays below this.
const FINITE_DIFFERENCE_WORK: usize = 50_000_000;

struct CheckData {
    dims: FilterDims,
    f: Vec<f32>,
    x: Vec<f32>,
    w: Vec<f32>,
    b: Option<Vec<f32>>,
}

impl CheckData {
    fn new(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<CheckData> {
        let &[n, d, h, w] = shape else { return Err(mismatch("dynamic_filter check", "shape", "[N, D, H, W]", format!("{shape:?}"))) };
        let dims = FilterDims { n, d, h, w };
        let (f, x, w) = (cx.uniform(n * d * dims.hw()), cx.uniform(n * POINT_CHANNELS * dims.hw()), cx.uniform(n * d * dims.k()));
        Ok(CheckData { dims, f, x, w, b: with_bias.then(|| cx.uniform(n * d)) })
    }

    fn tensors(&self, ctx: &crate::vk::Context) -> Result<([Tensor; 3], Option<Tensor>)> {
        let FilterDims { n, d, h, w } = self.dims;
        let tensors = [
            ctx.tensor_from_f32(&[n, d, h, w], &self.f)?,
            ctx.tensor_from_f32(&[n, POINT_CHANNELS, h, w], &self.x)?,
            ctx.tensor_from_f32(&[n, d, self.dims.k()], &self.w)?,
        ];
        Ok((tensors, self.b.as_ref().map(|b| ctx.tensor_from_f32(&[n, d], b)).transpose()?))
    }

    /// The inputs in f64: f, x, w, b (empty without a bias).
    fn f64s(&self) -> [Vec<f64>; 4] {
        [harness::to_f64(&self.f), harness::to_f64(&self.x), harness::to_f64(&self.w), self.b.as_deref().map_or_else(Vec::new, harness::to_f64)]
    }
}

fn pick(values: &[f32], indices: &[usize]) -> Vec<f32> {
    indices.iter().map(|&i| values[i]).collect()
}

pub(crate) fn check_forward(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<Comparison> {
    let data = CheckData::new(cx, shape, with_bias)?;
    let ([f, x, w], bias) = data.tensors(cx.ctx)?;
    let mut rec = cx.ctx.recorder()?;
    let y = forward(&mut rec, &f, &x, &w, bias.as_ref())?;
    rec.submit()?;
    let got = y.download_f32()?;
    let [f64s, x64, w64, b64] = data.f64s();
    let reference = Reference { dims: data.dims, f: &f64s, x: &x64, w: &w64, b: with_bias.then_some(&b64[..]) };
    let (d, hw) = (data.dims.d, data.dims.hw());
    let indices = harness::sample(got.len(), CHECKED_OUTPUTS);
    let (want, scale): (Vec<f64>, Vec<f64>) = indices.iter().map(|&e| reference.output(e / (d * hw), e / hw % d, e % hw)).unzip();
    Ok(cx.compare(&pick(&got, &indices), &want, Some(&scale), Tolerance::DOT))
}

pub(crate) fn check_backward(cx: &mut CheckCx<'_>, shape: &[usize], with_bias: bool) -> Result<Comparison> {
    let data = CheckData::new(cx, shape, with_bias)?;
    let dy_data = cx.uniform(data.f.len());
    let [f64s, x64, w64, b64] = data.f64s();
    let dy64 = harness::to_f64(&dy_data);
    let dims = data.dims;
    let reference = Reference { dims, f: &f64s, x: &x64, w: &w64, b: with_bias.then_some(&b64[..]) };

    // (a) The analytic reference against central differences of loss = Σ dy·y.
    let loss_cost = dims.n * dims.d * dims.k() * dims.hw();
    if loss_cost * (f64s.len() + x64.len() + w64.len() + b64.len()) <= FINITE_DIFFERENCE_WORK {
        let loss = |r: Reference<'_>| r.forward().iter().zip(&dy64).map(|(y, dy)| y * dy).sum::<f64>();
        let [df, dx, dw, db] = reference.backward(&dy64);
        harness::finite_difference("dynamic_filter_backward (df)", &f64s, &df, |p| loss(Reference { f: p, ..reference }))?;
        harness::finite_difference("dynamic_filter_backward (dx)", &x64, &dx, |p| loss(Reference { x: p, ..reference }))?;
        harness::finite_difference("dynamic_filter_backward (dw)", &w64, &dw, |p| loss(Reference { w: p, ..reference }))?;
        if with_bias {
            harness::finite_difference("dynamic_filter_backward (db)", &b64, &db, |p| loss(Reference { b: Some(p), ..reference }))?;
        }
    }

    // (b) The device against the analytic reference: df and dx, then dw and db, concatenated.
    let ([f, x, w], _) = data.tensors(cx.ctx)?;
    let dy = cx.ctx.tensor_from_f32(f.dims(), &dy_data)?;
    let mut rec = cx.ctx.recorder()?;
    let grads = backward(&mut rec, &f, &x, &w, &dy, with_bias)?;
    rec.submit()?;
    let mut din = grads.df.download_f32()?;
    din.extend(grads.dx.download_f32()?);
    let dw = grads.dw.download_f32()?;
    let din_indices = harness::sample(din.len(), CHECKED_OUTPUTS);
    let dw_indices = harness::sample(dw.len(), CHECKED_FILTER_GRADS);
    let mut got = pick(&din, &din_indices);
    got.extend(pick(&dw, &dw_indices));
    let (mut want, mut scale): (Vec<f64>, Vec<f64>) = din_indices.iter().map(|&e| reference.grad_input_at(&dy64, e)).unzip();
    for &e in &dw_indices {
        let (v, s) = reference.grad_weight_at(&dy64, e);
        want.push(v);
        scale.push(s);
    }
    if let Some(db) = &grads.db {
        got.extend(db.download_f32()?);
        for e in 0..dims.n * dims.d {
            let (v, s) = reference.grad_bias(&dy64, e / dims.d, e % dims.d);
            want.push(v);
            scale.push(s);
        }
    }
    Ok(cx.compare(&got, &want, Some(&scale), Tolerance::DOT))
}

/// The filter gradient is a reduction over pixels: two runs must agree bit for bit.
pub(crate) fn check_backward_repeatable(cx: &mut CheckCx<'_>, shape: &[usize]) -> Result<Comparison> {
    let data = CheckData::new(cx, shape, true)?;
    let dy_data = cx.uniform(data.f.len());
    let ([f, x, w], _) = data.tensors(cx.ctx)?;
    let dy = cx.ctx.tensor_from_f32(f.dims(), &dy_data)?;
    let mut runs = Vec::new();
    for _ in 0..2 {
        let mut rec = cx.ctx.recorder()?;
        let grads = backward(&mut rec, &f, &x, &w, &dy, true)?;
        rec.submit()?;
        let mut both = grads.dw.download_f32()?;
        both.extend(grads.db.as_ref().map(Tensor::download_f32).transpose()?.unwrap_or_default());
        runs.push(both);
    }
    Ok(cx.compare(&runs[1], &harness::to_f64(&runs[0]), None, Tolerance::EXACT))
}

/// Golden op `dynamic_filter` (f [N,D,H,W], x [N,4,H,W], w [N,D,D+4], optionally
/// b [N,D] → y; dy → df, dx, dw, and db with a bias).
fn golden(ctx: &crate::vk::Context, case: &golden::GoldenCase) -> Result<golden::GoldenResult> {
    let upload = |name: &str| -> Result<Tensor> {
        let (dims, data) = case.input_f32(name)?;
        ctx.tensor_from_f32(dims, data)
    };
    let (f, x, w) = (upload("f")?, upload("x")?, upload("w")?);
    let bias = if case.inputs.contains_key("b") { Some(upload("b")?) } else { None };
    let dy = match case.upstream_f32("dy")? {
        Some((dims, data)) => {
            case.expect_dims("dy", dims, f.dims())?;
            Some(ctx.tensor_from_f32(dims, data)?)
        }
        None => None,
    };
    let mut rec = ctx.recorder()?;
    let y = forward(&mut rec, &f, &x, &w, bias.as_ref())?;
    let grads = dy.map(|dy| backward(&mut rec, &f, &x, &w, &dy, bias.is_some())).transpose()?;
    rec.submit()?;
    let mut result = golden::GoldenResult::default();
    result.outputs.insert("y".into(), golden::Array::f32(y.dims(), y.download_f32()?));
    if let Some(g) = grads {
        for (name, t) in [("df", Some(&g.df)), ("dx", Some(&g.dx)), ("dw", Some(&g.dw)), ("db", g.db.as_ref())] {
            if let Some(t) = t {
                result.grads.insert(name.into(), golden::Array::f32(t.dims(), t.download_f32()?));
            }
        }
    }
    Ok(result)
}

/// [N, D, H, W]: one channel, D = 3, one pixel, D = 32 on 2×3 (small enough for
/// central differences), D = 5 on 37×41 (no multiple of 4: the conv's general kernels),
/// D = 32 at 7×13, and the network's: 4 locations × 12 ordered pairs = 48 pairs of
/// D = 32 at the scales S1..E. At S0 (96×288) 48 pairs are 170 MB per tensor, over
/// lavapipe's 128 MiB storage-buffer range (the op returns `TooLargeForBinding`), so
/// the network filters S0 one location (12 pairs) at a time, and so does this check.
const SHAPES: &[&[usize]] = &[
    &[1, 1, 7, 13],
    &[2, 3, 5, 9],
    &[1, 3, 1, 1],
    &[1, 32, 2, 3],
    &[2, 5, 37, 41],
    &[3, 32, 7, 13],
    &[12, 32, 96, 288],
    &[48, 32, 48, 144],
    &[48, 32, 24, 72],
    &[48, 32, 12, 36],
    &[48, 32, 6, 18],
];

static CHECKS: &[Check] = &[
    Check { name: "dynamic_filter", shapes: SHAPES, run: |cx, shape| check_forward(cx, shape, false) },
    Check { name: "dynamic_filter[bias]", shapes: SHAPES, run: |cx, shape| check_forward(cx, shape, true) },
    Check { name: "dynamic_filter_backward", shapes: SHAPES, run: |cx, shape| check_backward(cx, shape, false) },
    Check { name: "dynamic_filter_backward[bias]", shapes: SHAPES, run: |cx, shape| check_backward(cx, shape, true) },
    Check { name: "dynamic_filter_backward[repeat]", shapes: &[&[2, 5, 37, 41], &[48, 32, 24, 72]], run: check_backward_repeatable },
];

/// S0 of the paper preset for one location (12 ordered pairs, D = 32, 96×288: the
/// 48 pairs of a batch do not fit one binding there) and S1 for the batch's 48 pairs,
/// with the fused transform's bias.
static BENCHES: &[bench::OpBench] = &[
    bench::OpBench { name: "dynamic_filter/12x32x96x288", prepare: |ctx| bench_case(ctx, FilterDims { n: 12, d: 32, h: 96, w: 288 }, false) },
    bench::OpBench {
        name: "dynamic_filter_backward/12x32x96x288",
        prepare: |ctx| bench_case(ctx, FilterDims { n: 12, d: 32, h: 96, w: 288 }, true),
    },
    bench::OpBench { name: "dynamic_filter/48x32x48x144", prepare: |ctx| bench_case(ctx, FilterDims { n: 48, d: 32, h: 48, w: 144 }, false) },
    bench::OpBench {
        name: "dynamic_filter_backward/48x32x48x144",
        prepare: |ctx| bench_case(ctx, FilterDims { n: 48, d: 32, h: 48, w: 144 }, true),
    },
];

fn bench_case(ctx: &crate::vk::Context, dims: FilterDims, backward_pass: bool) -> Result<(bench::Work, bench::RecordRun)> {
    let f = ctx.tensor_from_f32(&[dims.n, dims.d, dims.h, dims.w], &bench::inputs(dims.n * dims.d * dims.hw()))?;
    let x = ctx.tensor_from_f32(&[dims.n, POINT_CHANNELS, dims.h, dims.w], &bench::inputs(dims.n * POINT_CHANNELS * dims.hw()))?;
    let w = ctx.tensor_from_f32(&[dims.n, dims.d, dims.k()], &bench::inputs(dims.n * dims.d * dims.k()))?;
    let b = ctx.tensor_from_f32(&[dims.n, dims.d], &bench::inputs(dims.n * dims.d))?;
    let dy = ctx.tensor_from_f32(f.dims(), &bench::inputs(f.numel()))?;
    let y = ctx.tensor(f.dims(), DType::F32)?;
    let grads = FilterGrads {
        df: ctx.tensor(f.dims(), DType::F32)?,
        dx: ctx.tensor(x.dims(), DType::F32)?,
        dw: ctx.tensor(w.dims(), DType::F32)?,
        db: Some(ctx.tensor(b.dims(), DType::F32)?),
    };
    let flops = 2.0 * (dims.n * dims.d * dims.k() * dims.hw()) as f64;
    let work = bench::Work::Flops(if backward_pass { 2.0 * flops } else { flops });
    let run: bench::RecordRun = Box::new(move |rec| {
        if backward_pass { backward_into(rec, &f, &x, &w, &dy, &grads) } else { forward_into(rec, &f, &x, &w, Some(&b), &y) }
    });
    Ok((work, run))
}

pub(crate) static DEV: OpDev = OpDev { checks: CHECKS, benches: BENCHES, goldens: &[("dynamic_filter", golden)] };

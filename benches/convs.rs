//! Every distinct conv of one 4-view forward of the paper preset (the list of
//! `mvrefine::model::preset_convs`, as `mvrefine bench convs` runs it): forward, grad
//! input and grad weight, then the whole forward set and the whole backward set, each
//! recorded into one submission. Throughput in elements/s is flop/s (2 per multiply-add).
//!
//! Run: `cargo bench --bench convs [-- FILTER]`, e.g. `-- forward/4x16x96x288` or
//! `-- forward-set`; `--quick` for a short run.

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode, Throughput};
use mvrefine::dev::harness::bench::{run_once, RecordRun, Work};
use mvrefine::dev::conv_bench::{prepare, prepare_backward_set, prepare_forward_set, Pass};
use mvrefine::ops::conv2d::Conv2dShape;
use mvrefine::model::preset_convs::{distinct, forward_convs, VIEWS};
use mvrefine::model::Preset;
use mvrefine::Context;
use std::time::Duration;

/// `4x16x96x288_to32_k3s2`, `+bias` where the forward adds one.
fn case_name(s: &Conv2dShape, bias: bool) -> String {
    let bias = if bias { "+bias" } else { "" };
    format!("{}x{}x{}x{}_to{}_k{}s{}{bias}", s.n, s.c_in, s.h, s.w, s.c_out, s.kh, s.params.stride)
}

fn bench_convs(c: &mut Criterion) {
    let ctx = Context::new().expect("create a Vulkan context (see `mvrefine info`)");
    eprintln!("device: {} ({})", ctx.info().name, ctx.info().driver_info);
    let convs = forward_convs(Preset::Paper, VIEWS).expect("the paper preset's convs");
    let mut group = c.benchmark_group("convs");
    // Some cases take seconds a run: the same number of runs in every sample.
    group.sample_size(10).sampling_mode(SamplingMode::Flat).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2));
    // Each case's tensors are made when criterion first runs it (not for filtered-out cases).
    let mut add = |name: String, flops: f64, prepare: &dyn Fn() -> mvrefine::Result<(Work, RecordRun)>| {
        group.throughput(Throughput::Elements(flops as u64));
        let mut prepared: Option<RecordRun> = None;
        group.bench_function(&name, |b| {
            let run = prepared.get_or_insert_with(|| prepare().unwrap_or_else(|e| panic!("{name}: {e}")).1);
            b.iter(|| run_once(&ctx, run).expect("record, submit and wait"))
        });
    };
    for pass in Pass::ALL {
        for (conv, _) in distinct(&convs, pass == Pass::Forward) {
            let bias = pass == Pass::Forward && conv.bias;
            add(format!("{}/{}", pass.name(), case_name(&conv.shape, bias)), 2.0 * conv.shape.macs(), &|| prepare(&ctx, conv.shape, conv.bias, pass));
        }
    }
    let forward: f64 = convs.iter().map(|c| 2.0 * c.shape.macs()).sum();
    add("forward-set/paper".into(), forward, &|| prepare_forward_set(&ctx, &convs));
    add("backward-set/paper".into(), 2.0 * forward, &|| prepare_backward_set(&ctx, &convs));
    group.finish();
}

criterion_group!(benches_convs, bench_convs);
criterion_main!(benches_convs);

//! Cost of the dispatch path: N small dispatches recorded into one submission versus
//! N submissions of one dispatch each.
//!
//! Each dispatch is `y += 0.5·x` over 256 f32 elements (one workgroup), so the work
//! per dispatch is negligible and the timings measure recording, submission and
//! synchronisation overhead. All dispatches accumulate into the same `y`, so
//! consecutive dispatches are dependent and the recorder puts a barrier between them
//! (in both variants). Every iteration ends with `Context::wait_idle`, so both
//! variants measure completed work.
//!
//! Run: `cargo bench --bench dispatch`. The device is chosen as usual through the
//! `MVREFINE_*` environment variables.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use mvrefine::ops::scale::axpy;
use mvrefine::{Context, Tensor};
use std::hint::black_box;
use std::time::Duration;

const ELEMENTS: usize = 256;
const COUNTS: [usize; 3] = [1, 16, 256];
const ALPHA: f32 = 0.5;

/// Records `n` axpy dispatches into one recorder and submits it once.
fn one_submission(ctx: &Context, x: &Tensor, y: &Tensor, n: usize) {
    let mut rec = ctx.recorder().expect("open recorder");
    for _ in 0..n {
        axpy(&mut rec, black_box(ALPHA), x, y).expect("record axpy");
    }
    rec.submit().expect("submit");
    ctx.wait_idle().expect("wait for the device");
}

/// Records and submits `n` recorders of one axpy dispatch each, then waits once.
fn submission_each(ctx: &Context, x: &Tensor, y: &Tensor, n: usize) {
    for _ in 0..n {
        let mut rec = ctx.recorder().expect("open recorder");
        axpy(&mut rec, black_box(ALPHA), x, y).expect("record axpy");
        rec.submit().expect("submit");
    }
    ctx.wait_idle().expect("wait for the device");
}

fn bench_dispatch(c: &mut Criterion) {
    let ctx = Context::new().expect("create a Vulkan context (see the MVREFINE_* variables)");
    let info = ctx.info();
    eprintln!("dispatch bench on {} ({}; {})", info.name, info.driver_name, info.driver_info);

    let x = ctx.tensor_from_f32(&[ELEMENTS], &vec![1.0f32; ELEMENTS]).expect("upload x");
    let y = ctx.tensor_from_f32(&[ELEMENTS], &vec![0.0f32; ELEMENTS]).expect("upload y");

    // Warm up: the first dispatch compiles (or loads) the pipeline. Check the result
    // once so the benchmark is known to time real work.
    one_submission(&ctx, &x, &y, 1);
    let got = y.download_f32().expect("download y");
    assert!(got.iter().all(|&v| v == ALPHA), "axpy warm-up gave {:?}, want all {ALPHA}", &got[..4]);
    // From here on accumulate zeros so y stays bounded however many iterations run.
    x.upload_f32(&vec![0.0f32; ELEMENTS]).expect("upload zeros to x");
    submission_each(&ctx, &x, &y, 4);

    let mut group = c.benchmark_group("dispatch");
    group.sample_size(20).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
    for &n in &COUNTS {
        group.throughput(Throughput::Elements(n as u64));
        group.bench_with_input(BenchmarkId::new("one_submission", n), &n, |b, &n| {
            b.iter(|| one_submission(&ctx, &x, &y, black_box(n)))
        });
        group.bench_with_input(BenchmarkId::new("submission_each", n), &n, |b, &n| {
            b.iter(|| submission_each(&ctx, &x, &y, black_box(n)))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_dispatch);
criterion_main!(benches);

//! Every op at the network's shapes, from `mvrefine::dev::registry::benches`:
//! median time per run, as GFLOP/s (reported by criterion as elements/s, one element
//! per flop) or GB/s. Each iteration records one run, submits it and waits.
//!
//! Run: `cargo bench --bench ops [-- FILTER]`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mvrefine::dev::harness::bench::Work;
use mvrefine::dev::registry::benches;
use mvrefine::Context;
use std::time::Duration;

fn bench_ops(c: &mut Criterion) {
    let ctx = Context::new().expect("create a Vulkan context (see `mvrefine info`)");
    eprintln!("device: {} ({})", ctx.info().name, ctx.info().driver_info);
    let mut group = c.benchmark_group("ops");
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2));
    for case in benches() {
        let (work, mut run) = (case.prepare)(&ctx).unwrap_or_else(|e| panic!("{}: {e}", case.name));
        group.throughput(match work {
            Work::Flops(f) => Throughput::Elements(f as u64),
            Work::Bytes(b) => Throughput::Bytes(b as u64),
        });
        group.bench_function(case.name, |b| {
            b.iter(|| {
                let mut rec = ctx.recorder().expect("open recorder");
                run(&mut rec).expect("record the op");
                rec.submit().expect("submit");
                ctx.wait_idle().expect("wait");
            })
        });
    }
    group.finish();
}

criterion_group!(benches_ops, bench_ops);
criterion_main!(benches_ops);

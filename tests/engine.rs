//! The engine's behaviour around the kernels: errors instead of panics, barriers,
//! staging, descriptor fallbacks, profiling and the pipeline cache.

mod common;

use mvrefine::ops::{binary, conv2d, elu, fill, reduce, scale};
use mvrefine::vk::{CacheDir, Context, Options, PipelineStats, Specialize};
use mvrefine::error::{ErrorKind, Value};
use mvrefine::{DType, Error};

#[test]
fn shape_and_dtype_mismatches_are_errors() {
    let ctx = common::context();
    let a = ctx.tensor_from_f32(&[2, 3], &[1.0; 6]).unwrap();
    let b = ctx.tensor_from_f32(&[3, 2], &[1.0; 6]).unwrap();
    let ids = ctx.tensor_from_u32(&[2, 3], &[1; 6]).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let err = binary::add(&mut rec, &a, &b).unwrap_err();
    assert!(matches!(err, Error::Mismatch { .. }), "{err}");
    assert!(err.to_string().contains("shape"), "{err}");
    let err = elu::forward(&mut rec, &ids, 1.0).unwrap_err();
    assert!(err.to_string().contains("dtype"), "{err}");
    drop(rec);

    assert!(a.upload_f32(&[1.0; 5]).unwrap_err().to_string().contains("number of elements"));
    assert!(a.upload_u32(&[1; 6]).unwrap_err().to_string().contains("dtype"));
    assert!(ids.download_f32().is_err());
    assert!(ctx.tensor(&[0, 3], DType::F32).is_err());
    assert!(ctx.tensor(&[1, 2, 3, 4, 5], DType::F32).is_err());
    assert!(a.reshape(&[7]).is_err());
    assert_eq!(a.reshape(&[6]).unwrap().dims(), &[6]);
    common::assert_no_validation_messages(&ctx);
}

/// Misusing the engine's internals (what a bug in mvrefine would do) is an internal
/// error, told apart from bad input by its kind.
#[test]
fn internal_faults_are_internal_errors() {
    let ctx = common::context();
    let a = ctx.tensor_from_f32(&[2, 3], &[1.0; 6]).unwrap();
    let rec = ctx.recorder().unwrap();
    for err in [a.upload_f32(&[2.0; 6]).unwrap_err(), a.download_f32().unwrap_err(), ctx.recorder().err().unwrap()] {
        assert!(matches!(err, Error::Internal(_)), "{err}");
        assert_eq!(err.kind(), ErrorKind::Internal);
        assert!(err.to_string().starts_with("internal error (a bug in mvrefine): "), "{err}");
    }
    drop(rec);
    assert_eq!(a.download_f32().unwrap(), vec![1.0; 6]);
    common::assert_no_validation_messages(&ctx);
}

/// A shape mismatch carries the shapes as values, not only as words.
#[test]
fn a_mismatch_carries_its_shapes() {
    let ctx = common::context();
    let a = ctx.tensor_from_f32(&[2, 3], &[1.0; 6]).unwrap();
    let b = ctx.tensor_from_f32(&[3, 2], &[1.0; 6]).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let err = binary::add(&mut rec, &a, &b).unwrap_err();
    let Error::Mismatch { expected, got, .. } = &err else { panic!("expected a mismatch, got {err}") };
    assert_eq!((expected, got), (&Value::Shape(vec![2, 3]), &Value::Shape(vec![3, 2])), "{err}");
    assert_eq!(err.kind(), ErrorKind::Mismatch);
    drop(rec);
    let err = ctx.tensor(&[0, 3], DType::F32).unwrap_err();
    assert!(matches!(&err, Error::Argument { got: Value::Shape(dims), .. } if dims == &[0, 3]), "{err}");
    assert_eq!(err.to_string(), "shape: expected 1 to 4 dimensions, none of them 0, got [0, 3]");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_tensor_past_the_storage_buffer_range_is_rejected_not_truncated() {
    let ctx = common::context();
    let limit = ctx.info().max_storage_buffer_range;
    let elements = (limit / 4 + 1) as usize;
    let big = ctx.tensor(&[elements], DType::F32).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let err = fill::fill(&mut rec, &big, 1.0).unwrap_err();
    assert!(matches!(err, Error::TooLargeForBinding { .. }), "{err}");
    assert!(err.to_string().contains("maximum storage-buffer range"), "{err}");
    drop(rec);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_tensor_past_the_uniform_buffer_range_is_rejected_naming_that_range() {
    let ctx = common::context();
    let limit = ctx.info().max_uniform_buffer_range;
    let weights = ctx.tensor(&[(limit / 4 + 1) as usize], DType::F32).unwrap();
    let (x, y) = (ctx.tensor(&[1, 1, 4, 4], DType::F32).unwrap(), ctx.tensor(&[1, 1, 4, 4], DType::F32).unwrap());
    let mut rec = ctx.recorder().unwrap();
    // conv2d_to_one.comp reads its weights (binding 1) from a uniform buffer.
    let kernel = mvrefine::kernels::ids::CONV2D_TO_ONE_NOBIAS;
    let push = vec![0u8; kernel.info().push_constant_size as usize];
    let spec = kernel.specialize(&[("K", 1), ("ROWS", 1)]).unwrap();
    let err = rec.dispatch_specialized(kernel, &spec, &[&x, &weights, &y], &push, [1, 1, 1]).unwrap_err();
    assert!(matches!(err, Error::TooLargeForBinding { .. }), "{err}");
    assert!(err.to_string().contains(&format!("maximum uniform-buffer range of {limit} bytes")), "{err}");
    drop(rec);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn only_one_recorder_is_open_at_a_time_and_uploads_wait_for_it() {
    let ctx = common::context();
    let t = ctx.tensor(&[4], DType::F32).unwrap();
    let rec = ctx.recorder().unwrap();
    assert!(ctx.recorder().is_err());
    assert!(t.upload_f32(&[0.0; 4]).is_err(), "an upload while recording would reorder data and commands");
    rec.submit().unwrap();
    assert!(ctx.recorder().is_ok());
}

#[test]
fn a_chain_of_dependent_dispatches_in_one_submission_is_correct() {
    // Each op reads what the one before wrote: the tracked barriers must order them
    // (synchronization validation reports any hazard as a validation message).
    let ctx = common::context();
    let n = 3000;
    let x_data: Vec<f32> = (0..n).map(|i| ((i as f32) * 0.37).sin()).collect();
    let x = ctx.tensor_from_f32(&[n], &x_data).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let doubled = binary::add(&mut rec, &x, &x).unwrap();
    let y = elu::forward(&mut rec, &doubled, 1.0).unwrap();
    scale::axpy(&mut rec, -1.0, &x, &y).unwrap();
    scale::scale_into(&mut rec, &y.clone(), 0.5, &x).unwrap(); // write-after-read of x
    let total = reduce::sum(&mut rec, &x).unwrap();
    assert!(rec.dispatch_count() >= 6);
    rec.submit().unwrap();
    let want: f64 = x_data
        .iter()
        .map(|&v| {
            let v = f64::from(v);
            0.5 * (elu::reference(2.0 * v, 1.0) - v)
        })
        .sum();
    let got = f64::from(total.download_f32().unwrap()[0]);
    assert!((got - want).abs() < 1e-3, "{got} vs {want}");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn an_abandoned_recorder_leaves_later_work_correct() {
    let ctx = common::context();
    let x = ctx.tensor_from_f32(&[300], &[2.0; 300]).unwrap();
    let mut rec = ctx.recorder().unwrap();
    fill::fill(&mut rec, &x, 5.0).unwrap();
    drop(rec); // never submitted
    let mut rec = ctx.recorder().unwrap();
    let y = elu::forward(&mut rec, &x, 1.0).unwrap();
    rec.submit().unwrap();
    assert_eq!(y.download_f32().unwrap(), vec![2.0; 300]);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn staging_buffers_and_descriptor_pools_give_the_same_results() {
    // The paths discrete GPUs take (device memory not host-visible, no push descriptors).
    let mut options = common::options();
    options.force_staging = true;
    options.no_push_descriptors = true;
    let ctx = Context::with_options(options).unwrap();
    // Every kernel, without the long tail of network-sized conv shapes (the staging and
    // descriptor paths do not depend on the shape).
    let rows = mvrefine::dev::registry::run_where(&ctx, |name| !name.contains("[presets]"), None, |_| {});
    assert!(rows.len() > 300);
    let failed: Vec<String> = rows.iter().filter(|r| !r.passed()).map(mvrefine::dev::harness::format_row).collect();
    assert!(failed.is_empty(), "{}", failed.join("\n"));
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn profiling_reports_every_kernel_that_ran() {
    let mut options = common::options();
    options.profile = true;
    let ctx = Context::with_options(options).unwrap();
    let x = ctx.tensor_from_f32(&[5000], &[0.5; 5000]).unwrap();
    let mut rec = ctx.recorder().unwrap();
    for _ in 0..3 {
        elu::forward(&mut rec, &x, 1.0).unwrap();
    }
    reduce::sum(&mut rec, &x).unwrap();
    rec.submit().unwrap();
    ctx.wait_idle().unwrap();
    let report = ctx.profile_report().expect("lavapipe has timestamps");
    let elu_row = report.lines().find(|l| l.starts_with("elu_plain ")).unwrap_or_else(|| panic!("{report}"));
    assert!(elu_row.split_whitespace().nth(1) == Some("3"), "three elu calls: {report}");
    assert!(report.contains("reduce_sum") && report.contains("share"), "{report}");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn the_pipeline_cache_is_written_and_read_back() {
    let dir = std::env::temp_dir().join(format!("mvrefine-cache-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let options = || {
        let mut o = common::options();
        o.cache_dir = CacheDir::At(dir.clone());
        o
    };
    let run_once = |options: Options| {
        let ctx = Context::with_options(options).unwrap();
        let loaded = ctx.pipeline_stats().loaded_bytes;
        let x = ctx.tensor_from_f32(&[10], &[1.0; 10]).unwrap();
        let mut rec = ctx.recorder().unwrap();
        elu::forward(&mut rec, &x, 1.0).unwrap();
        rec.submit().unwrap();
        ctx.wait_idle().unwrap();
        loaded
    };
    assert_eq!(run_once(options()), 0, "a cold start loads nothing");
    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
    assert_eq!(files.len(), 1, "one cache file, keyed by device and driver UUID");
    let name = files[0].file_name().to_string_lossy().into_owned();
    assert!(name.starts_with("pipelines-") && name.ends_with(".bin"), "{name}");
    assert!(run_once(options()) > 0, "the second start loads the saved cache");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A strided 3×3 conv: forward (two-row kernel, bias), grad input (the input read as
/// upsampled by 2, zero rows left out by parity) and grad weight: every specialization
/// constant of the subgroup kernels decides code here. The three results and the
/// context's pipeline figures.
fn strided_conv_and_grads(options: Options) -> (Vec<Vec<f32>>, PipelineStats) {
    let params = conv2d::Conv2dParams::same(3, 2);
    let ctx = Context::with_options(options).unwrap();
    let x = ctx.tensor_from_f32(&[2, 16, 13, 21], &common::uniform(2 * 16 * 13 * 21, 1)).unwrap();
    let w = ctx.tensor_from_f32(&[32, 16, 3, 3], &common::uniform(32 * 16 * 9, 2)).unwrap();
    let b = ctx.tensor_from_f32(&[32], &common::uniform(32, 3)).unwrap();
    let dy = ctx.tensor_from_f32(&[2, 32, 7, 11], &common::uniform(2 * 32 * 7 * 11, 4)).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let y = conv2d::forward(&mut rec, &x, &w, Some(&b), params).unwrap();
    let dx = conv2d::grad_input(&mut rec, &dy, &w, params, &[2, 16, 13, 21]).unwrap();
    let dw = conv2d::grad_weight(&mut rec, &x, &dy, params, &[32, 16, 3, 3]).unwrap();
    rec.submit().unwrap();
    let out = [y, dx, dw].iter().map(|t| t.download_f32().unwrap()).collect();
    common::assert_no_validation_messages(&ctx);
    (out, ctx.pipeline_stats())
}

#[test]
fn kernels_specialized_ahead_give_the_drivers_results_and_are_cached() {
    let dir = std::env::temp_dir().join(format!("mvrefine-specialize-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = |specialize: Specialize| -> (Vec<Vec<f32>>, PipelineStats) {
        let mut options = common::options();
        options.cache_dir = CacheDir::At(dir.clone());
        options.specialize = specialize;
        strided_conv_and_grads(options)
    };
    let (by_driver, stats) = run(Specialize::Never);
    assert_eq!(stats.specialized, 0);
    let (ahead, stats) = run(Specialize::Always);
    assert!(stats.specialized >= 3 && stats.specialized_from_cache == 0, "{stats:?}");
    // Same operations in the same order, whoever folds the constants: the same bits.
    assert!(ahead == by_driver, "specializing ahead changed the results");
    let (warm, stats) = run(Specialize::Always);
    assert!(stats.specialized >= 3 && stats.specialized_from_cache == stats.specialized, "a warm start reads every module: {stats:?}");
    assert!(warm == ahead);

    // Damaged files (a torn write, a flipped word) are specialized again and rewritten.
    let files: Vec<_> = std::fs::read_dir(dir.join("spirv")).unwrap().flatten().map(|e| e.path()).collect();
    assert_eq!(files.len(), stats.specialized, "one file per specialized module: {files:?}");
    for (i, f) in files.iter().enumerate() {
        let mut bytes = std::fs::read(f).unwrap();
        if i % 2 == 0 {
            bytes.truncate(bytes.len() / 2);
        } else {
            let k = bytes.len() - 8;
            bytes[k] ^= 1;
        }
        std::fs::write(f, bytes).unwrap();
    }
    let (repaired, stats) = run(Specialize::Always);
    assert_eq!(stats.specialized_from_cache, 0, "{stats:?}");
    assert!(repaired == ahead);
    let (_, stats) = run(Specialize::Always);
    assert_eq!(stats.specialized_from_cache, stats.specialized, "the damaged files were rewritten: {stats:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn warmed_up_pipelines_give_the_same_results() {
    // Each new pipeline's zero-workgroup dispatch, submitted on its own, is valid (the
    // validation layer is on), retires with the rest, and changes nothing.
    let run = |warm_up: bool| {
        let mut options = common::options();
        options.warm_up = Some(warm_up);
        strided_conv_and_grads(options)
    };
    let (cold, stats) = run(false);
    assert_eq!(stats.warm_ups, 0, "{stats:?}");
    let (warmed, stats) = run(true);
    assert!(stats.warm_ups >= 3 && stats.warm_ups == stats.created, "one warm-up a new pipeline: {stats:?}");
    assert!(warmed == cold, "warm-ups changed the results");
}

#[test]
fn pipelines_created_on_worker_threads_give_the_same_results() {
    // Created on four workers while the host records, or on the recording thread: the
    // same pipelines (validation on, the cache shared by the workers), the same bits.
    let run = |threads: usize| {
        let mut options = common::options();
        options.pipeline_threads = Some(threads);
        strided_conv_and_grads(options)
    };
    let (inline, inline_stats) = run(0);
    let (workers, worker_stats) = run(4);
    assert!(worker_stats.created >= 3 && worker_stats.created == inline_stats.created, "{inline_stats:?} {worker_stats:?}");
    assert!(workers == inline, "pipelines from worker threads changed the results");
}

#[test]
fn an_unknown_device_is_a_clear_error_listing_the_devices() {
    let mut options = common::options();
    options.device = Some("no-such-gpu".into());
    let err = Context::with_options(options).err().expect("no device is called no-such-gpu");
    let text = err.to_string();
    assert!(text.contains("no-such-gpu") && text.contains("devices seen"), "{text}");
}

#[test]
fn the_kernel_table_comes_from_reflection() {
    use mvrefine::kernels::{ids, PushMember, KERNELS};
    let add = ids::BINARY_ADD.info();
    assert_eq!(add.bindings.len(), 3);
    assert!(add.bindings[0].reads && !add.bindings[0].writes);
    assert!(!add.bindings[2].reads && add.bindings[2].writes, "writeonly output");
    assert_eq!(add.push_constant_size, 4);
    assert_eq!(add.workgroup_size, [256, 1, 1]);
    let acc = ids::AXPY_ACCUMULATE.info();
    assert!(acc.bindings[1].reads && acc.bindings[1].writes, "y += a*x reads and writes y");
    let reduce = ids::REDUCE_SUM_PLAIN.info();
    assert_eq!(reduce.spec_constants, &[(0, "ITEMS")], "specialization constants are reflected");
    assert!(KERNELS.iter().all(|k| k.spirv.len() > 20 && k.spirv[..4] == [0x03, 0x02, 0x23, 0x07]), "embedded SPIR-V");
    // Push blocks member by member, from naga (binary) and from spirq (sum_chunks reads a texel buffer).
    let member = |name, offset, ty| PushMember { name, offset, size: 4, ty };
    assert_eq!(add.push_members, &[member("n", 0, "u32")]);
    assert_eq!(ids::SUM_CHUNKS.info().reflector, "spirq");
    assert_eq!(ids::SUM_CHUNKS.info().push_members, &[member("total", 0, "u32"), member("per_item", 4, "u32"), member("chunks", 8, "u32")]);
    let raster = ids::RASTER_DEPTH32.info();
    assert_eq!(raster.push_members[0], PushMember { name: "camera_from_world_row0", offset: 0, size: 16, ty: "[f32; 4]" });
    assert_eq!(raster.push_constant_size, 112, "a block of vec4s is a whole number of them");
}

#[test]
fn specialization_constants_are_given_by_name_and_checked() {
    use mvrefine::kernels::ids;
    let spec = ids::REDUCE_SUM_PLAIN.specialize(&[("ITEMS", 8)]).unwrap();
    assert_eq!((spec.values(), spec.kernel()), (&[8][..], Some(ids::REDUCE_SUM_PLAIN)));
    // In the reflected order, whatever order they are given in.
    let rows = ids::CONV2D_TO_ONE_NOBIAS.specialize(&[("ROWS", 2), ("K", 3)]).unwrap();
    assert_eq!(rows.values(), &[3, 2]);
    let unknown = ids::REDUCE_SUM_PLAIN.specialize(&[("ITEMZ", 8)]).unwrap_err().to_string();
    assert_eq!(unknown, "reduce_sum_plain: specialization constant: expected one of [ITEMS], got ITEMZ");
    let missing = ids::CONV2D_TO_ONE_NOBIAS.specialize(&[("K", 3)]).unwrap_err().to_string();
    assert_eq!(missing, "conv2d_to_one_nobias: specialization constants: expected a value for each of [K, ROWS], got none for ROWS");
    let twice = ids::REDUCE_SUM_PLAIN.specialize(&[("ITEMS", 8), ("ITEMS", 4)]).unwrap_err().to_string();
    assert_eq!(twice, "reduce_sum_plain: specialization constant ITEMS: expected one value, got several");
    // Values made for one kernel are refused by another.
    let ctx = common::context();
    let (x, y) = (ctx.tensor(&[1024], DType::F32).unwrap(), ctx.tensor(&[1], DType::F32).unwrap());
    let mut rec = ctx.recorder().unwrap();
    let push = [0u8; 8];
    let err = rec.dispatch_specialized(ids::REDUCE_SUM_SQUARES, &spec, &[&x, &y], &push, [1, 1, 1]).unwrap_err().to_string();
    assert_eq!(err, "reduce_sum_squares: specialization constants: expected 1 made for it, got 1 made for reduce_sum_plain");
    drop(rec);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn released_tensors_are_reused_and_memory_stays_flat_over_steps() {
    let ctx = common::context();
    let n = 10_000;
    let x = ctx.tensor_from_f32(&[n], &vec![0.25; n]).unwrap();
    let mut after_first = None;
    for step in 0..30 {
        let mut rec = ctx.recorder().unwrap();
        // Intermediates dropped mid-recording are reused by later ones in the same
        // submission; the tracked state orders the reuse.
        let mut y = elu::forward(&mut rec, &x, 1.0).unwrap();
        for _ in 0..4 {
            let z = binary::add(&mut rec, &y, &x).unwrap();
            y = elu::forward(&mut rec, &z, 1.0).unwrap();
        }
        let total = reduce::sum(&mut rec, &y).unwrap();
        rec.submit().unwrap();
        let got = total.download_f32().unwrap()[0];
        assert!((got - 1.25 * n as f32).abs() < 1e-2, "step {step}: {got}");
        let used = ctx.memory().allocated_bytes;
        match after_first {
            None => after_first = Some(used),
            Some(first) => assert_eq!(used, first, "device memory grew at step {step}"),
        }
    }
    assert!(ctx.memory().pooled_bytes > 0);
    ctx.trim_pool().unwrap();
    assert_eq!(ctx.memory().pooled_bytes, 0);
    common::assert_no_validation_messages(&ctx);
}

//! The tape, the optimiser and checkpoints: gradients through composite nets against
//! f64 finite differences, accumulation, training, resuming, memory.

mod common;

use mvrefine::autograd::{Tape, Var};
use mvrefine::ops::{binary, elu, reduce, scale};
use mvrefine::train::{checkpoint, Optimizer, Parameters, Schedule};
use mvrefine::{Context, Recorder, Result};

use common::uniform;

/// loss = Σ elu(0.5·(elu(x)·w + x))  — x is used twice (a residual connection).
fn composite(tape: &mut Tape, rec: &mut Recorder<'_>, x: &Var, w: &Var) -> Result<Var> {
    let a = elu::elu_var(tape, rec, x, 1.0)?;
    let b = binary::mul_var(tape, rec, &a, w)?;
    let c = binary::add_var(tape, rec, &b, x)?;
    let d = scale::scale_var(tape, rec, &c, 0.5)?;
    let e = elu::elu_var(tape, rec, &d, 1.0)?;
    reduce::sum_var(tape, rec, &e)
}

fn composite_reference(x: &[f64], w: &[f64]) -> f64 {
    x.iter().zip(w).map(|(&x, &w)| elu::reference(0.5 * (elu::reference(x, 1.0) * w + x), 1.0)).sum()
}

fn central_difference(f: impl Fn(&[f64]) -> f64, x: &[f64]) -> Vec<f64> {
    let h = 1e-6;
    let mut probe = x.to_vec();
    (0..x.len())
        .map(|i| {
            probe[i] = x[i] + h;
            let up = f(&probe);
            probe[i] = x[i] - h;
            let down = f(&probe);
            probe[i] = x[i];
            (up - down) / (2.0 * h)
        })
        .collect()
}

fn assert_close(what: &str, got: &[f32], want: &[f64]) {
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        // Device f32 against f64 finite differences (truncation error ~1e-12).
        assert!((f64::from(g) - w).abs() <= 1e-5 * (1.0 + w.abs()), "{what}[{i}]: tape {g} vs finite differences {w}");
    }
}

#[test]
fn gradients_through_the_tape_match_finite_differences_and_accumulate() {
    let ctx = common::context();
    let n = 37;
    let (x0, w0) = (uniform(n, 1), uniform(n, 2));
    let mut tape = Tape::new();
    let x = tape.leaf(ctx.tensor_from_f32(&[n], &x0).unwrap(), true);
    let w = tape.leaf(ctx.tensor_from_f32(&[n], &w0).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    let loss = composite(&mut tape, &mut rec, &x, &w).unwrap();
    let grads = tape.backward(&mut rec, &loss).unwrap();
    rec.submit().unwrap();

    let (x64, w64): (Vec<f64>, Vec<f64>) = (x0.iter().map(|&v| v.into()).collect(), w0.iter().map(|&v| v.into()).collect());
    let want_loss = composite_reference(&x64, &w64);
    let got_loss = loss.value().download_f32().unwrap()[0];
    assert!((f64::from(got_loss) - want_loss).abs() < 1e-5 * (1.0 + want_loss.abs()));
    let dx = central_difference(|x| composite_reference(x, &w64), &x64);
    let dw = central_difference(|w| composite_reference(&x64, w), &w64);
    assert_close("dx", &grads.get(&x).unwrap().download_f32().unwrap(), &dx);
    assert_close("dw", &grads.get(&w).unwrap().download_f32().unwrap(), &dw);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_variable_used_twice_gets_the_sum_of_both_gradients() {
    let ctx = common::context();
    let mut tape = Tape::new();
    let x = tape.leaf(ctx.tensor_from_f32(&[5], &[1.0, -2.0, 3.0, 0.5, 0.0]).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    // loss = Σ (x + x·x): d/dx = 1 + 2x, reached through three uses of x.
    let sq = binary::mul_var(&mut tape, &mut rec, &x, &x).unwrap();
    let s = binary::add_var(&mut tape, &mut rec, &x, &sq).unwrap();
    let loss = reduce::sum_var(&mut tape, &mut rec, &s).unwrap();
    let grads = tape.backward(&mut rec, &loss).unwrap();
    rec.submit().unwrap();
    assert_eq!(grads.get(&x).unwrap().download_f32().unwrap(), vec![3.0, -3.0, 7.0, 2.0, 1.0]);
}

#[test]
fn an_inference_tape_records_nothing_and_backward_needs_a_gradient_path() {
    let ctx = common::context();
    let mut tape = Tape::inference();
    let x = tape.leaf(ctx.tensor_from_f32(&[3], &[1.0, 2.0, 3.0]).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    let y = elu::elu_var(&mut tape, &mut rec, &x, 1.0).unwrap();
    let loss = reduce::sum_var(&mut tape, &mut rec, &y).unwrap();
    assert!(tape.is_empty() && !loss.requires_grad());
    assert!(tape.backward(&mut rec, &loss).is_err(), "nothing to differentiate is an error, not a silent zero");
    drop(rec);
    let mut tape = Tape::new();
    let not_a_scalar = tape.leaf(ctx.tensor_from_f32(&[3], &[1.0; 3]).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    assert!(tape.backward(&mut rec, &not_a_scalar).is_err());
}

/// A tiny regression: y = elu(x·w + b) fitted to targets from other weights, with
/// MSE plus the L2 regulariser.
struct Regression {
    params: Parameters,
    x: mvrefine::Tensor,
    target: mvrefine::Tensor,
    n: usize,
}

impl Regression {
    fn new(ctx: &Context) -> Regression {
        let n = 64;
        let x0 = uniform(n, 3);
        let (w_true, b_true) = (uniform(n, 4), uniform(n, 5));
        let t0: Vec<f32> = (0..n).map(|i| elu::reference(f64::from(x0[i] * w_true[i] + b_true[i]), 1.0) as f32).collect();
        let mut params = Parameters::new();
        params.add(ctx, "layer.weight", &[n], &uniform(n, 6), true).unwrap();
        params.add(ctx, "layer.bias", &[n], &vec![0.0; n], false).unwrap();
        Regression { params, x: ctx.tensor_from_f32(&[n], &x0).unwrap(), target: ctx.tensor_from_f32(&[n], &t0).unwrap(), n }
    }

    /// One training step in one submission; returns (loss, gradient norm).
    fn step(&self, ctx: &Context, opt: &mut Optimizer) -> (f32, f32) {
        let mut tape = Tape::new();
        let vars = self.params.vars(&mut tape);
        let (w, b) = (&vars[0], &vars[1]);
        let x = tape.leaf(self.x.clone(), false);
        let t = tape.leaf(self.target.clone(), false);
        let mut rec = ctx.recorder().unwrap();
        let r = &mut rec;
        let xw = binary::mul_var(&mut tape, r, &x, w).unwrap();
        let pre = binary::add_var(&mut tape, r, &xw, b).unwrap();
        let y = elu::elu_var(&mut tape, r, &pre, 1.0).unwrap();
        let neg_t = scale::scale_var(&mut tape, r, &t, -1.0).unwrap();
        let e = binary::add_var(&mut tape, r, &y, &neg_t).unwrap();
        let sq = binary::mul_var(&mut tape, r, &e, &e).unwrap();
        let sse = reduce::sum_var(&mut tape, r, &sq).unwrap();
        let mse = scale::scale_var(&mut tape, r, &sse, 1.0 / self.n as f32).unwrap();
        let l2 = reduce::sum_of_squares_var(&mut tape, r, &[w]).unwrap();
        let l2 = scale::scale_var(&mut tape, r, &l2, 1e-6).unwrap();
        let loss = binary::add_var(&mut tape, r, &mse, &l2).unwrap();
        let grads = tape.backward(r, &loss).unwrap();
        let clip = opt.record_step(r, &self.params, &vars, &grads).unwrap();
        rec.submit().unwrap();
        (loss.value().download_f32().unwrap()[0], clip.download_f32().unwrap()[0])
    }
}

fn optimizer() -> Optimizer {
    Optimizer { schedule: Schedule { start: 3e-2, end: 1e-3, steps: 300 }, ..Optimizer::default() }
}

#[test]
fn two_hundred_adam_steps_reduce_the_loss_tenfold_with_flat_memory() {
    let ctx = common::context();
    let model = Regression::new(&ctx);
    let mut opt = optimizer();
    let (first, norm) = model.step(&ctx, &mut opt);
    assert!(norm > 0.0);
    let mut memory_after_warm_up = 0;
    let started = std::time::Instant::now();
    let mut last = first;
    for step in 2..=200 {
        last = model.step(&ctx, &mut opt).0;
        if step == 3 {
            memory_after_warm_up = ctx.memory().allocated_bytes;
        } else if step > 3 {
            assert_eq!(ctx.memory().allocated_bytes, memory_after_warm_up, "device memory grew at step {step}");
        }
    }
    println!(
        "tiny regression: loss {first:.4} -> {last:.6} in 200 steps, {:.2} ms per step, {} KiB of device memory",
        started.elapsed().as_secs_f64() * 1e3 / 199.0,
        memory_after_warm_up / 1024
    );
    assert!(last * 10.0 < first, "loss {first} -> {last}");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn resuming_from_a_checkpoint_gives_bitwise_the_same_losses() {
    let ctx = common::context();
    let dir = std::env::temp_dir().join(format!("mvrefine-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("step5.safetensors");
    let config = serde_json::json!({"model": "regression", "n": 64});

    let straight = Regression::new(&ctx);
    let mut opt = optimizer();
    let mut losses = Vec::new();
    for step in 1..=10 {
        losses.push(straight.step(&ctx, &mut opt).0.to_bits());
        if step == 5 {
            checkpoint::save(&path, &straight.params, opt.step, &config).unwrap();
        }
    }

    let resumed = Regression::new(&ctx);
    let info = checkpoint::load(&path, &resumed.params).unwrap();
    assert_eq!(info.step, 5);
    assert_eq!(info.config, config);
    let mut opt = Optimizer { step: info.step, ..optimizer() };
    let again: Vec<u32> = (6..=10).map(|_| resumed.step(&ctx, &mut opt).0.to_bits()).collect();
    assert_eq!(again, losses[5..], "losses after resuming differ from the uninterrupted run");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn truncated_or_mismatched_checkpoints_are_rejected_clearly() {
    let ctx = common::context();
    let dir = std::env::temp_dir().join(format!("mvrefine-badckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = Regression::new(&ctx);
    let good = dir.join("good.safetensors");
    checkpoint::save(&good, &model.params, 1, &serde_json::Value::Null).unwrap();
    let bytes = std::fs::read(&good).unwrap();

    let truncated = dir.join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    let err = checkpoint::load(&truncated, &model.params).unwrap_err().to_string();
    assert!(err.contains("truncated.safetensors") && err.contains("truncated"), "{err}");

    let mut other = Parameters::new();
    other.add(&ctx, "layer.weight", &[32], &[0.0; 32], true).unwrap();
    other.add(&ctx, "layer.bias", &[64], &[0.0; 64], false).unwrap();
    let err = checkpoint::load(&good, &other).unwrap_err().to_string();
    assert!(err.contains("layer.weight") && err.contains("[64]") && err.contains("[32]"), "{err}");
    let before = other.get("layer.bias").unwrap().value.download_f32().unwrap();
    assert_eq!(before, vec![0.0; 64], "a rejected checkpoint changes nothing");

    let mut missing = Parameters::new();
    missing.add(&ctx, "layer.weight", &[64], &[0.0; 64], true).unwrap();
    let err = checkpoint::load(&good, &missing).unwrap_err().to_string();
    assert!(err.contains("does not have") && err.contains("layer.bias"), "{err}");

    let mut extra = Parameters::new();
    extra.add(&ctx, "layer.weight", &[64], &[0.0; 64], true).unwrap();
    extra.add(&ctx, "layer.bias", &[64], &[0.0; 64], false).unwrap();
    extra.add(&ctx, "head.weight", &[2], &[0.0; 2], true).unwrap();
    let err = checkpoint::load(&good, &extra).unwrap_err().to_string();
    assert!(err.contains("`head.weight` is missing"), "{err}");

    let not_safetensors = dir.join("garbage.safetensors");
    std::fs::write(&not_safetensors, b"hello").unwrap();
    assert!(checkpoint::load(&not_safetensors, &model.params).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn checkpoints_load_in_python_safetensors_under_the_same_names() {
    let ctx = common::context();
    let dir = std::env::temp_dir().join(format!("mvrefine-pyckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let model = Regression::new(&ctx);
    checkpoint::save(&path, &model.params, 7, &serde_json::json!({"preset": "test"})).unwrap();
    let tool = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/check_checkpoint.py");
    let run = std::process::Command::new("python3")
        .arg(&tool)
        .arg(&path)
        .args(["layer.weight:64", "layer.bias:64", "optimizer.m.layer.weight:64", "optimizer.v.layer.bias:64"])
        .output();
    let _ = std::fs::remove_dir_all(&dir);
    match run {
        Ok(out) if out.status.code() == Some(2) => {
            eprintln!("python3 has no safetensors package here: the Python check did not run ({})", String::from_utf8_lossy(&out.stderr));
        }
        Ok(out) => {
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
            assert!(stdout.contains("step 7") && stdout.contains("layer.weight"), "{stdout}");
        }
        Err(e) => eprintln!("no python3 here ({e}): the Python check did not run"),
    }
}

/// The parameters and input of the composite net, as host data.
struct NetData {
    x: Vec<f32>,
    w1: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    w2: Vec<f32>,
    b2: Vec<f32>,
}

const X_DIMS: [usize; 4] = [1, 2, 6, 8];
const W1_DIMS: [usize; 4] = [8, 2, 3, 3];
const W2_DIMS: [usize; 4] = [1, 2, 3, 3];

/// conv3x3 (2→8) → group norm (2 groups) → ELU → pixel shuffle ×2 → conv3x3 (2→1, bias),
/// as the f64 references compose it; returns the prediction [1, 1, 12, 16].
fn net_reference(d: &[Vec<f64>; 6]) -> Vec<f64> {
    use mvrefine::ops::{conv2d, group_norm, pixel_shuffle};
    let [x, w1, gamma, beta, w2, b2] = d;
    let p = conv2d::Conv2dParams::same(3, 1);
    let s1 = conv2d::Conv2dShape::new("net", &X_DIMS, &W1_DIMS, p).unwrap();
    let h1 = conv2d::reference_forward(&s1, x, w1, None);
    let h2 = group_norm::reference(&h1, group_norm::Layout::new(&[1, 8, 6, 8], 2), gamma, beta, 1e-5);
    let h3: Vec<f64> = h2.iter().map(|&v| elu::reference(v, 1.0)).collect();
    let h4 = pixel_shuffle::reference(&h3, &[1, 8, 6, 8], 2);
    let s2 = conv2d::Conv2dShape::new("net", &[1, 2, 12, 16], &W2_DIMS, p).unwrap();
    conv2d::reference_forward(&s2, &h4, w2, Some(b2))
}

#[test]
fn gradients_of_a_conv_norm_shuffle_net_with_berhu_match_finite_differences() {
    use mvrefine::ops::{conv2d, group_norm, losses, pixel_shuffle};
    let ctx = common::context();
    let data = NetData {
        x: uniform(96, 11),
        w1: uniform(144, 12).iter().map(|v| 0.4 * v).collect(),
        gamma: uniform(8, 13).iter().map(|v| 1.0 + 0.3 * v).collect(),
        beta: uniform(8, 14),
        w2: uniform(18, 15).iter().map(|v| 0.5 * v).collect(),
        b2: vec![0.1],
    };
    let target = uniform(192, 16);
    let mask: Vec<u32> = uniform(192, 17).iter().map(|&v| u32::from(v > -0.6)).collect();

    let mut tape = Tape::new();
    let leaf = |tape: &mut Tape, dims: &[usize], v: &[f32]| tape.leaf(ctx.tensor_from_f32(dims, v).unwrap(), true);
    let vars = [
        leaf(&mut tape, &X_DIMS, &data.x),
        leaf(&mut tape, &W1_DIMS, &data.w1),
        leaf(&mut tape, &[8], &data.gamma),
        leaf(&mut tape, &[8], &data.beta),
        leaf(&mut tape, &W2_DIMS, &data.w2),
        leaf(&mut tape, &[1], &data.b2),
    ];
    let target_t = ctx.tensor_from_f32(&[1, 1, 12, 16], &target).unwrap();
    let mask_t = ctx.tensor_from_u32(&[1, 1, 12, 16], &mask).unwrap();
    let mut rec = ctx.recorder().unwrap();
    let r = &mut rec;
    let p = conv2d::Conv2dParams::same(3, 1);
    let h1 = conv2d::conv2d_var(&mut tape, r, &vars[0], &vars[1], None, p).unwrap();
    let h2 = group_norm::group_norm_var(&mut tape, r, &h1, &vars[2], &vars[3], group_norm::GroupNormParams::new(2)).unwrap();
    let h3 = elu::elu_var(&mut tape, r, &h2, 1.0).unwrap();
    let h4 = pixel_shuffle::pixel_shuffle_var(&mut tape, r, &h3, 2).unwrap();
    let pred = conv2d::conv2d_var(&mut tape, r, &h4, &vars[4], Some(&vars[5]), p).unwrap();
    let loss = losses::berhu_var(&mut tape, r, &pred, &target_t, &mask_t).unwrap();
    let grads = tape.backward(r, &loss).unwrap();
    rec.submit().unwrap();

    let host: [Vec<f64>; 6] = [&data.x, &data.w1, &data.gamma, &data.beta, &data.w2, &data.b2].map(|v| v.iter().map(|&x| f64::from(x)).collect());
    let target64: Vec<f64> = target.iter().map(|&v| v.into()).collect();
    // berHu's threshold is a constant for the gradient: fixed at the unperturbed point.
    let c = losses::berhu_threshold_reference(&net_reference(&host), &target64, &mask);
    let loss_of = |d: &[Vec<f64>; 6]| losses::berhu_reference(&net_reference(d), &target64, &mask, c).0;
    let want_loss = loss_of(&host);
    let got_loss = f64::from(loss.value().download_f32().unwrap()[0]);
    assert!((got_loss - want_loss).abs() < 1e-5 * (1.0 + want_loss), "loss {got_loss} vs {want_loss}");
    let names = ["x", "conv1.weight", "norm.weight", "norm.bias", "conv2.weight", "conv2.bias"];
    for (k, name) in names.iter().enumerate() {
        let numeric = central_difference(
            |v| {
                let mut d = host.clone();
                d[k] = v.to_vec();
                loss_of(&d)
            },
            &host[k],
        );
        let got = grads.get(&vars[k]).unwrap().download_f32().unwrap();
        let largest = numeric.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(largest > 1e-3, "{name}: the loss must depend on it (largest gradient {largest})");
        for (i, (&g, &n)) in got.iter().zip(&numeric).enumerate() {
            // Device f32 through the whole net against f64 finite differences.
            assert!((f64::from(g) - n).abs() <= 1e-4 * (largest + 1e-3), "{name}[{i}]: tape {g} vs finite differences {n} (largest {largest})");
        }
    }
    common::assert_no_validation_messages(&ctx);
}

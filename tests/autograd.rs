//! The tape, the optimiser and checkpoints: gradients through composite nets against
//! f64 finite differences, accumulation, training, resuming, memory.

mod common;

use mvrefine::autograd::{Tape, Var};
use mvrefine::ops::{binary, elu, reduce, scale};
use mvrefine::nn::checkpoint::{self, SavedMoments};
use mvrefine::nn::{Optimizer, Parameters, Schedule};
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

/// Central differences of `loss_of` with respect to input `k` of `inputs`.
fn central_difference_of_input(inputs: &[Vec<f64>], k: usize, loss_of: &dyn Fn(&[Vec<f64>]) -> f64) -> Vec<f64> {
    central_difference(
        |v| {
            let mut d = inputs.to_vec();
            d[k] = v.to_vec();
            loss_of(&d)
        },
        &inputs[k],
    )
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
        let (w, b) = (&vars["layer.weight"], &vars["layer.bias"]);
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

/// A fresh optimiser of `params` with a schedule fast enough for the regression.
fn optimizer(ctx: &Context, params: &Parameters) -> Optimizer {
    let mut opt = Optimizer::new(ctx, params).unwrap();
    opt.schedule = Schedule { start: 3e-2, end: 1e-3, steps: 300 };
    opt
}

#[test]
fn two_hundred_adam_steps_reduce_the_loss_tenfold_with_flat_memory() {
    let ctx = common::context();
    let model = Regression::new(&ctx);
    let mut opt = optimizer(&ctx, &model.params);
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
    let mut opt = optimizer(&ctx, &straight.params);
    let mut losses = Vec::new();
    for step in 1..=10 {
        losses.push(straight.step(&ctx, &mut opt).0.to_bits());
        if step == 5 {
            checkpoint::save(&path, &straight.params, SavedMoments::Of(opt.moments()), opt.step, &config).unwrap();
        }
    }

    let resumed = Regression::new(&ctx);
    let mut opt = optimizer(&ctx, &resumed.params);
    let info = checkpoint::load(&path, &resumed.params, Some(opt.moments())).unwrap();
    assert_eq!(info.step, 5);
    assert_eq!(info.config, config);
    opt.step = info.step;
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
    checkpoint::save(&good, &model.params, SavedMoments::Zero, 1, &serde_json::Value::Null).unwrap();
    let bytes = std::fs::read(&good).unwrap();

    let truncated = dir.join("truncated.safetensors");
    std::fs::write(&truncated, &bytes[..bytes.len() - 100]).unwrap();
    let err = checkpoint::load(&truncated, &model.params, None).unwrap_err().to_string();
    assert!(err.contains("truncated.safetensors") && err.contains("truncated"), "{err}");

    let mut other = Parameters::new();
    other.add(&ctx, "layer.weight", &[32], &[0.0; 32], true).unwrap();
    other.add(&ctx, "layer.bias", &[64], &[0.0; 64], false).unwrap();
    let err = checkpoint::load(&good, &other, None).unwrap_err().to_string();
    assert!(err.contains("layer.weight") && err.contains("[64]") && err.contains("[32]"), "{err}");
    let before = other.get("layer.bias").unwrap().value.download_f32().unwrap();
    assert_eq!(before, vec![0.0; 64], "a rejected checkpoint changes nothing");

    let mut missing = Parameters::new();
    missing.add(&ctx, "layer.weight", &[64], &[0.0; 64], true).unwrap();
    let err = checkpoint::load(&good, &missing, None).unwrap_err().to_string();
    assert!(err.contains("does not have") && err.contains("layer.bias"), "{err}");

    let mut extra = Parameters::new();
    extra.add(&ctx, "layer.weight", &[64], &[0.0; 64], true).unwrap();
    extra.add(&ctx, "layer.bias", &[64], &[0.0; 64], false).unwrap();
    extra.add(&ctx, "head.weight", &[2], &[0.0; 2], true).unwrap();
    let err = checkpoint::load(&good, &extra, None).unwrap_err().to_string();
    assert!(err.contains("`head.weight` is missing"), "{err}");

    let not_safetensors = dir.join("garbage.safetensors");
    std::fs::write(&not_safetensors, b"hello").unwrap();
    assert!(checkpoint::load(&not_safetensors, &model.params, None).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn checkpoints_load_in_python_safetensors_under_the_same_names() {
    let ctx = common::context();
    let dir = std::env::temp_dir().join(format!("mvrefine-pyckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let model = Regression::new(&ctx);
    checkpoint::save(&path, &model.params, SavedMoments::Zero, 7, &serde_json::json!({"preset": "test"})).unwrap();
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
    let loss_of = |d: &[Vec<f64>]| losses::berhu_reference(&net_reference(d.try_into().expect("six inputs")), &target64, &mask, c).0;
    let want_loss = loss_of(&host);
    let got_loss = f64::from(loss.value().download_f32().unwrap()[0]);
    assert!((got_loss - want_loss).abs() < 1e-5 * (1.0 + want_loss), "loss {got_loss} vs {want_loss}");
    let names = ["x", "conv1.weight", "norm.weight", "norm.bias", "conv2.weight", "conv2.bias"];
    for (k, name) in names.iter().enumerate() {
        let numeric = central_difference_of_input(&host, k, &loss_of);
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

#[test]
fn a_variable_of_another_tape_has_no_gradient_in_this_one() {
    let ctx = common::context();
    let mut tape_a = Tape::new();
    let mut tape_b = Tape::new();
    // The first leaf of each tape: with ids counted per tape they would collide.
    let xa = tape_a.leaf(ctx.tensor_from_f32(&[3], &[1.0, 2.0, 3.0]).unwrap(), true);
    let xb = tape_b.leaf(ctx.tensor_from_f32(&[3], &[4.0, 5.0, 6.0]).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    let loss_a = reduce::sum_var(&mut tape_a, &mut rec, &xa).unwrap();
    let loss_b = reduce::sum_var(&mut tape_b, &mut rec, &xb).unwrap();
    let grads_b = tape_b.backward(&mut rec, &loss_b).unwrap();
    assert!(tape_a.backward(&mut rec, &loss_b).is_err(), "a loss of another tape is refused");
    rec.submit().unwrap();
    assert_eq!(grads_b.get(&xb).unwrap().download_f32().unwrap(), vec![1.0; 3]);
    assert!(grads_b.get(&xa).is_none(), "a variable of tape A found a gradient of tape B");
    assert!(grads_b.get(&loss_a).is_none());
    common::assert_no_validation_messages(&ctx);
}

/// Records `build` on a tape over leaves holding `inputs` (all requiring gradients),
/// takes loss = Σ_k Σ r_k·out_k (r_k fixed random weights, one per output) and checks
/// the loss against the f64 `reference` of the outputs, and every input's gradient
/// (shaped like the input) against central differences of it.
fn check_gradients(
    ctx: &Context,
    name: &str,
    inputs: &[(Vec<usize>, Vec<f32>)],
    build: impl FnOnce(&mut Tape, &mut Recorder<'_>, &[Var]) -> Result<Vec<Var>>,
    reference: impl Fn(&[Vec<f64>]) -> Vec<Vec<f64>>,
) {
    let mut tape = Tape::new();
    let vars: Vec<Var> = inputs.iter().map(|(dims, data)| tape.leaf(ctx.tensor_from_f32(dims, data).unwrap(), true)).collect();
    let mut rec = ctx.recorder().unwrap();
    let outs = build(&mut tape, &mut rec, &vars).unwrap_or_else(|e| panic!("{name}: {e}"));
    // The forward in one submission, the loss and backward in another (the weights are
    // uploaded between them).
    rec.submit().unwrap();
    let weights: Vec<Vec<f32>> = outs.iter().enumerate().map(|(k, o)| uniform(o.value().numel(), 900 + k as u64)).collect();
    let weight_vars: Vec<Var> = outs.iter().zip(&weights).map(|(o, r)| tape.leaf(ctx.tensor_from_f32(o.value().dims(), r).unwrap(), false)).collect();
    let mut rec = ctx.recorder().unwrap();
    let mut loss: Option<Var> = None;
    for (out, r) in outs.iter().zip(&weight_vars) {
        let product = binary::mul_var(&mut tape, &mut rec, out, r).unwrap();
        let term = reduce::sum_var(&mut tape, &mut rec, &product).unwrap();
        loss = Some(match loss {
            Some(l) => binary::add_var(&mut tape, &mut rec, &l, &term).unwrap(),
            None => term,
        });
    }
    let loss = loss.expect("at least one output");
    let grads = tape.backward(&mut rec, &loss).unwrap();
    rec.submit().unwrap();

    let host: Vec<Vec<f64>> = inputs.iter().map(|(_, d)| d.iter().map(|&v| f64::from(v)).collect()).collect();
    let r64: Vec<Vec<f64>> = weights.iter().map(|r| r.iter().map(|&v| f64::from(v)).collect()).collect();
    let loss_of = |d: &[Vec<f64>]| -> f64 {
        let outs = reference(d);
        assert_eq!(outs.len(), r64.len(), "{name}: number of outputs of the reference");
        outs.iter().zip(&r64).map(|(o, r)| o.iter().zip(r).map(|(a, b)| a * b).sum::<f64>()).sum()
    };
    for (k, (out, r)) in reference(&host).iter().zip(&r64).enumerate() {
        assert_eq!(out.len(), r.len(), "{name}: elements of output {k} (reference against tape)");
    }
    let want_loss = loss_of(&host);
    let got_loss = f64::from(loss.value().download_f32().unwrap()[0]);
    assert!((got_loss - want_loss).abs() <= 1e-5 * (1.0 + want_loss.abs()), "{name}: loss {got_loss} vs {want_loss}");
    for (k, (dims, _)) in inputs.iter().enumerate() {
        let numeric = central_difference_of_input(&host, k, &loss_of);
        let grad = grads.get(&vars[k]).unwrap_or_else(|| panic!("{name}: input {k} has no gradient"));
        assert_eq!(grad.dims(), &dims[..], "{name}: the gradient of input {k} is shaped like it");
        let got = grad.download_f32().unwrap();
        let largest = numeric.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(largest > 1e-3, "{name}: the loss must depend on input {k} (largest gradient {largest})");
        for (i, (&g, &n)) in got.iter().zip(&numeric).enumerate() {
            // Device f32 against f64 finite differences (truncation error ~1e-12).
            assert!((f64::from(g) - n).abs() <= 2e-5 * (1.0 + largest), "{name}: input {k}[{i}]: tape {g} vs finite differences {n}");
        }
    }
    common::assert_no_validation_messages(ctx);
}

fn input(dims: &[usize], seed: u64) -> (Vec<usize>, Vec<f32>) {
    (dims.to_vec(), uniform(dims.iter().product(), seed))
}

/// Channel split of the f64 reference: `x` `[n, ΣC, hw]` into parts of `channels`.
fn split_reference(x: &[f64], n: usize, channels: &[usize], hw: usize) -> Vec<Vec<f64>> {
    let total: usize = channels.iter().sum();
    let mut start = 0;
    channels
        .iter()
        .map(|&c| {
            let part = (0..n).flat_map(|v| x[(v * total + start) * hw..(v * total + start + c) * hw].iter().copied()).collect();
            start += c;
            part
        })
        .collect()
}

#[test]
fn split_and_concat_on_the_tape_match_finite_differences() {
    use mvrefine::ops::concat;
    let ctx = common::context();
    let (n, hw) = (2, 3 * 4);
    let inputs = [input(&[n, 5, 3, 4], 21), input(&[n, 3, 3, 4], 22)];
    // y = [p2; x2; p0] for (p0, p1, p2) = split(x, [2, 1, 2]); p0 is also an output
    // itself (two uses), p1 leads nowhere (its part of dx is zero).
    check_gradients(
        &ctx,
        "split/concat",
        &inputs,
        |tape, rec, v| {
            let parts = concat::split_var(tape, rec, &v[0], &[2, 1, 2])?;
            let y = concat::concat_var(tape, rec, &[&parts[2], &v[1], &parts[0]])?;
            Ok(vec![y, parts[0].clone()])
        },
        |d| {
            let parts = split_reference(&d[0], n, &[2, 1, 2], hw);
            let y = concat::reference(&[(2, &parts[2]), (3, &d[1]), (2, &parts[0])], n, hw);
            vec![y, parts[0].clone()]
        },
    );
    // Bad splits are errors, not panics.
    let mut tape = Tape::new();
    let x = tape.leaf(ctx.tensor_from_f32(&[1, 3, 1, 1], &[0.0; 3]).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    assert!(concat::split_var(&mut tape, &mut rec, &x, &[1, 1]).is_err());
    assert!(concat::split_var(&mut tape, &mut rec, &x, &[3, 0]).is_err());
    assert!(concat::concat_var(&mut tape, &mut rec, &[]).is_err());
}

#[test]
fn batch_split_concat_and_reshape_on_the_tape_match_finite_differences() {
    use mvrefine::autograd::reshape_var;
    use mvrefine::ops::concat;
    let ctx = common::context();
    let chw = 2 * 3 * 3;
    let inputs = [input(&[5, 2, 3, 3], 31), input(&[1, 2, 3, 3], 32)];
    // (q0, q1) = split_batch(x, [2, 3]); y = [q1; x2; q0] along N, then reshaped flat.
    check_gradients(
        &ctx,
        "split_batch/concat_batch",
        &inputs,
        |tape, rec, v| {
            let q = concat::split_batch_var(tape, rec, &v[0], &[2, 3])?;
            assert_eq!(q[1].value().dims(), &[3, 2, 3, 3]);
            let y = concat::concat_batch_var(tape, rec, &[&q[1], &v[1], &q[0]])?;
            assert_eq!(y.value().dims(), &[6, 2, 3, 3]);
            Ok(vec![reshape_var(tape, &y, &[6 * chw])?])
        },
        |d| vec![[&d[0][2 * chw..], &d[1][..], &d[0][..2 * chw]].concat()],
    );
    let mut tape = Tape::new();
    let a = tape.leaf(ctx.tensor_from_f32(&[1, 2, 3, 3], &[0.0; 18]).unwrap(), true);
    let b = tape.leaf(ctx.tensor_from_f32(&[1, 3, 3, 2], &[0.0; 18]).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    let err = concat::concat_batch_var(&mut tape, &mut rec, &[&a, &b]).unwrap_err().to_string();
    assert!(err.contains("concat_batch") && err.contains("part 1"), "{err}");
    assert!(concat::split_batch_var(&mut tape, &mut rec, &a, &[2]).is_err());
    assert!(reshape_var(&mut tape, &a, &[17]).is_err());
}

#[test]
fn masked_softmax_and_weighted_sum_of_views_on_the_tape_match_finite_differences() {
    use mvrefine::ops::softmax_views;
    use mvrefine::DType;
    let ctx = common::context();
    let (views, n, c, h, w) = (3, 2, 2, 3, 5);
    let m = n * h * w;
    // The occlusion mask as floats 1.0 / 0.0, read as the softmax's u32 mask; one
    // pixel has every view masked.
    let keep: Vec<f32> = (0..views * m).map(|e| if e % m == 4 || e % 5 == 1 { 0.0 } else { 1.0 }).collect();
    let keep_u32: Vec<u32> = keep.iter().map(|&v| u32::from(v != 0.0)).collect();
    let keep_t = ctx.tensor_from_f32(&[views * n, 1, h, w], &keep).unwrap().bitcast(DType::U32);
    assert_eq!(keep_t.download_u32().unwrap(), keep.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
    let inputs = [input(&[views * n, 1, h, w], 41), input(&[views * n, c, h, w], 42)];
    let dims = softmax_views::WeightedSumDims { views, n, c, hw: h * w };
    check_gradients(
        &ctx,
        "softmax_views/weighted_sum",
        &inputs,
        |tape, rec, v| {
            let a = softmax_views::softmax_views_var(tape, rec, &v[0], &keep_t, views)?;
            let out = softmax_views::weighted_sum_var(tape, rec, &a, &v[1], views)?;
            Ok(vec![out, a])
        },
        |d| {
            let a = softmax_views::reference(&d[0], &keep_u32, views);
            vec![softmax_views::weighted_sum_reference(&a, &d[1], dims).0, a]
        },
    );
}

#[test]
fn dynamic_filter_on_the_tape_matches_finite_differences() {
    use mvrefine::ops::dynamic_filter::{self, FilterDims};
    let ctx = common::context();
    let dims = FilterDims { n: 2, d: 3, h: 2, w: 5 };
    let inputs = [input(&[2, 3, 2, 5], 51), input(&[2, 4, 2, 5], 52), input(&[2, 3, 7], 53), input(&[2, 3], 54)];
    // Without a bias and with one (the fused transform's β).
    check_gradients(
        &ctx,
        "dynamic_filter",
        &inputs,
        |tape, rec, v| Ok(vec![dynamic_filter::dynamic_filter_var(tape, rec, &v[0], &v[1], &v[2], None)?, dynamic_filter::dynamic_filter_var(tape, rec, &v[0], &v[1], &v[2], Some(&v[3]))?]),
        |d| {
            let plain = dynamic_filter::Reference { dims, f: &d[0], x: &d[1], w: &d[2], b: None };
            vec![plain.forward(), dynamic_filter::Reference { b: Some(&d[3]), ..plain }.forward()]
        },
    );
}

#[test]
fn linear_on_the_tape_matches_finite_differences_with_and_without_bias() {
    use mvrefine::ops::linear;
    let ctx = common::context();
    let (batch, inputs_n, outputs) = (3, 4, 5);
    let all: Vec<usize> = (0..batch * outputs).collect();
    let inputs = [input(&[batch, inputs_n], 61), input(&[outputs, inputs_n], 62), input(&[outputs], 63)];
    check_gradients(
        &ctx,
        "linear",
        &inputs,
        |tape, rec, v| Ok(vec![linear::linear_var(tape, rec, &v[0], &v[1], Some(&v[2]))?]),
        |d| vec![linear::reference(&d[0], &d[1], Some(&d[2]), batch, inputs_n, &all).0],
    );
    check_gradients(
        &ctx,
        "linear[no bias]",
        &inputs[..2],
        |tape, rec, v| Ok(vec![linear::linear_var(tape, rec, &v[0], &v[1], None)?]),
        |d| vec![linear::reference(&d[0], &d[1], None, batch, inputs_n, &all).0],
    );
}

/// An operand layout of the matmul tests.
#[derive(Clone, Copy, Debug)]
struct Layout {
    transposed: bool,
    broadcast: bool,
    /// Read inside rows 2 wider than the matrix, matrices 3 elements apart.
    padded: bool,
}

/// The tensor dims and strides of a `rows × cols` operand over `z` batches in `l`.
fn operand(rows: usize, cols: usize, z: usize, l: Layout) -> (Vec<usize>, mvrefine::ops::linear::Strides) {
    let (mem_rows, mem_cols) = if l.transposed { (cols, rows) } else { (rows, cols) };
    let row = mem_cols + if l.padded { 2 } else { 0 };
    let per = mem_rows * row;
    let (batch, dims) = match (l.broadcast, l.padded) {
        (true, _) => (0, vec![mem_rows, row]),
        (false, false) => (per, vec![z, mem_rows, row]),
        (false, true) => (per + 3, vec![(z - 1) * (per + 3) + per]),
    };
    let s = if l.transposed {
        mvrefine::ops::linear::Strides { batch, row: 1, col: row }
    } else {
        mvrefine::ops::linear::Strides { batch, row, col: 1 }
    };
    (dims, s)
}

#[test]
fn strided_matmul_on_the_tape_matches_finite_differences_in_every_operand_layout() {
    use mvrefine::ops::linear::{self, Dims};
    let ctx = common::context();
    let d = Dims { batches: 3, m: 4, k: 5, n: 3 };
    let all: Vec<usize> = (0..d.batches * d.m * d.n).collect();
    let layouts: Vec<Layout> = (0..8).map(|i| Layout { transposed: i & 1 != 0, broadcast: i & 2 != 0, padded: i & 4 != 0 }).collect();
    let mut case = 0;
    for &la in &layouts {
        for &lb in &layouts {
            // Padding on both operands or neither: 2 × 16 combinations; bias on every other.
            if la.padded != lb.padded {
                continue;
            }
            case += 1;
            let with_bias = case % 2 == 0;
            let ((a_dims, sa), (b_dims, sb)) = (operand(d.m, d.k, d.batches, la), operand(d.k, d.n, d.batches, lb));
            let mut inputs = vec![input(&a_dims, 70 + case), input(&b_dims, 170 + case)];
            if with_bias {
                inputs.push(input(&[d.n], 270 + case));
            }
            check_gradients(
                &ctx,
                &format!("matmul A {la:?} B {lb:?} bias {with_bias}"),
                &inputs,
                |tape, rec, v| Ok(vec![linear::matmul_var(tape, rec, d, &v[0], sa, &v[1], sb, v.get(2))?]),
                |h| vec![linear::reference_matmul(d, &h[0], sa, &h[1], sb, h.get(2).map(|b| &b[..]), &all).0],
            );
        }
    }
    assert_eq!(case, 32);

    // Other layouts are refused with an error naming the operand.
    let mut tape = Tape::new();
    let a = tape.leaf(ctx.tensor_from_f32(&[60], &[0.0; 60]).unwrap(), true);
    let mut rec = ctx.recorder().unwrap();
    let s = linear::Strides::row_major(d.m, d.k);
    let strided = linear::Strides { batch: 20, row: 10, col: 2 };
    let err = linear::matmul_var(&mut tape, &mut rec, d, &a, strided, &a, s, None).unwrap_err().to_string();
    assert!(err.contains("strides of A"), "{err}");
    let overlapping = linear::Strides { batch: 4, row: 5, col: 1 };
    let err = linear::matmul_var(&mut tape, &mut rec, d, &a, s, &a, overlapping, None).unwrap_err().to_string();
    assert!(err.contains("batch stride of B"), "{err}");
}

#[test]
fn the_networks_products_share_an_operand_and_match_finite_differences() {
    use mvrefine::ops::linear::{self, Dims, Strides};
    let ctx = common::context();
    // P pairs, C channels, inner size 4 (32 in the network): W [P, 4, 5] holds W_f in
    // its first 4 columns; A1 = W_f·Pin, M = Pout·A1, y = uᵀ·Poutᵀ + b. Pout is used
    // twice, broadcast, once transposed; W's last column gets no gradient.
    let (p, c, k) = (2, 3, 4);
    let inputs = [input(&[p, k, k + 1], 81), input(&[k, c], 82), input(&[c, k], 83), input(&[p, 1, k], 84), input(&[c], 85)];
    let d1 = Dims { batches: p, m: k, k, n: c };
    let s_wf = Strides { batch: k * (k + 1), row: k + 1, col: 1 };
    let s_pin = Strides { batch: 0, row: c, col: 1 };
    let d2 = Dims { batches: p, m: c, k, n: c };
    let s_pout = Strides { batch: 0, row: k, col: 1 };
    let d3 = Dims { batches: p, m: 1, k, n: c };
    let s_pout_t = Strides { batch: 0, row: 1, col: k };
    let all = |d: Dims| (0..d.batches * d.m * d.n).collect::<Vec<_>>();
    check_gradients(
        &ctx,
        "network products",
        &inputs,
        |tape, rec, v| {
            let a1 = linear::matmul_var(tape, rec, d1, &v[0], s_wf, &v[1], s_pin, None)?;
            let m = linear::matmul_var(tape, rec, d2, &v[2], s_pout, &a1, Strides::row_major(k, c), None)?;
            let y = linear::matmul_var(tape, rec, d3, &v[3], Strides::row_major(1, k), &v[2], s_pout_t, Some(&v[4]))?;
            Ok(vec![m, y])
        },
        |h| {
            let a1 = linear::reference_matmul(d1, &h[0], s_wf, &h[1], s_pin, None, &all(d1)).0;
            let m = linear::reference_matmul(d2, &h[2], s_pout, &a1, Strides::row_major(k, c), None, &all(d2)).0;
            let y = linear::reference_matmul(d3, &h[3], Strides::row_major(1, k), &h[2], s_pout_t, Some(&h[4]), &all(d3)).0;
            vec![m, y]
        },
    );
}

#[test]
fn scale_back_and_relu_on_the_tape_match_finite_differences() {
    use mvrefine::ops::{normalize, relu};
    let ctx = common::context();
    let (n, h, w) = (2, 2, 5);
    let inputs = [input(&[n, 1, h, w], 93), input(&[n, 1, h, w], 94)];
    let std = [0.7, 1.3];
    let stats = ctx.tensor_from_f32(&[n, 2], &[0.1, std[0] as f32, -0.2, std[1] as f32]).unwrap();
    // d* = relu(d_lq + std·Δ̂).
    check_gradients(
        &ctx,
        "scale_back/relu",
        &inputs,
        |tape, rec, v| {
            let delta = normalize::scale_back_var(tape, rec, &v[1], &stats)?;
            let sum = binary::add_var(tape, rec, &v[0], &delta)?;
            Ok(vec![relu::relu_var(tape, rec, &sum)?])
        },
        |d| {
            let delta = normalize::reference_scale_back(&d[1], &[f64::from(std[0] as f32), f64::from(std[1] as f32)]);
            let pre: Vec<f64> = d[0].iter().zip(&delta).map(|(a, b)| a + b).collect();
            vec![pre.iter().map(|&v| relu::reference(v)).collect()]
        },
    );
}

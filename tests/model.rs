//! The network (src/model/) on the device against its f64 reference in every
//! aggregation × transform mode, its gradients against finite differences of the
//! reference, and the properties the modes must have: fused = literal, one view = the
//! baseline, permuted views give permuted outputs, an unseen neighbour changes nothing,
//! a checkpoint round trip changes no bit.

mod common;

use mvrefine::autograd::Var;
use mvrefine::dev::harness::Tolerance;
use mvrefine::model::io::ForwardInput;
use mvrefine::model::reference::{self, RefInputs, RefParams, RefTensor};
use mvrefine::model::{sample, Aggregation, Model, ModelConfig, OutputInit, Preset, Step, Transform};
use mvrefine::ops::{binary, reduce};
use mvrefine::Context;

/// Every mode: the baseline, then each aggregation with each transform.
fn modes() -> Vec<ModelConfig> {
    let mut out = vec![ModelConfig::new(Preset::Tiny, Aggregation::None, Transform::Off)];
    for a in [Aggregation::Average, Aggregation::Attention] {
        for t in [Transform::Off, Transform::Literal, Transform::Fused] {
            out.push(ModelConfig::new(Preset::Tiny, a, t));
        }
    }
    out
}

/// What a device forward gives: Δ*, d* and the occlusion masks `[b][s][k − 1]` (each
/// `[V, 1, H_s, W_s]`, candidate k of target t is view (t + k) mod V).
struct DeviceRun {
    delta: Vec<f32>,
    idepth: Vec<f32>,
    masks: Vec<Vec<Vec<Vec<f32>>>>,
}

fn run_device(ctx: &Context, model: &Model, input: &ForwardInput) -> DeviceRun {
    let batch = input.upload(ctx).unwrap();
    let mut step = Step::inference(ctx, &model.params).unwrap();
    let out = model.forward(&mut step, &batch).unwrap();
    step.submit().unwrap();
    let masks = out.geometry.iter().map(|g| g.scales.iter().map(|s| s.masks.iter().map(|m| m.download_f32().unwrap()).collect()).collect()).collect();
    DeviceRun { delta: out.delta.value().download_f32().unwrap(), idepth: out.idepth.value().download_f32().unwrap(), masks }
}

fn ref_params(model: &Model) -> RefParams {
    model.params.iter().map(|p| (p.name.clone(), RefTensor::new(p.value.dims().to_vec(), p.value.download_f32().unwrap().into_iter().map(f64::from).collect()))).collect()
}

/// The f64 reference of `config` on `input`, with the device's occlusion masks.
fn run_reference(config: &ModelConfig, params: &RefParams, input: &ForwardInput, masks: &[Vec<Vec<Vec<f32>>>]) -> reference::RefOutputs {
    let features: Vec<f64> = input.features.iter().map(|&x| f64::from(x)).collect();
    let v = input.views;
    let mask = |b: usize, s: u32, t: usize, n: usize| -> Vec<f64> {
        let k = (n + v - t) % v;
        let m = &masks[b][s as usize][k - 1];
        let hw = m.len() / v;
        m[t * hw..(t + 1) * hw].iter().map(|&x| f64::from(x)).collect()
    };
    let inputs = RefInputs { locations: input.locations, views: v, height: input.height, width: input.width, features: &features, intrinsics: &input.intrinsics, poses: &input.poses, mask: &mask };
    reference::forward(config, params, &inputs)
}

/// Fails unless `got` is within `tol` of `want`, on the scale of `want`'s largest |value|.
fn assert_close(what: &str, got: &[f32], want: &[f64], tol: Tolerance) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(0.0f64, |m, w| m.max(w.abs()));
    let (worst, at) = got.iter().zip(want).enumerate().map(|(i, (&g, &w))| ((f64::from(g) - w).abs(), i)).fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a });
    println!("{what}: max |error| {worst:.3e} at {at} (scale {scale:.3e}; {} allows {:.3e})", tol.name, tol.abs + tol.rel * scale);
    assert!(tol.allows(worst, scale), "{what}: element {at} is {} against {} ({} tolerance: {:.1e} + {:.1e}·{scale:.3e})", got[at], want[at], tol.name, tol.abs, tol.rel);
}

fn some_seen(run: &DeviceRun) -> bool {
    run.masks.iter().flatten().flatten().flatten().any(|&m| m > 0.5)
}

#[test]
fn the_tiny_network_matches_its_f64_reference_in_every_mode() {
    let ctx = common::context();
    // Image sides that are not powers of two; three views, then two locations of two.
    for (locations, views) in [(1, 3), (2, 2)] {
        let input = sample::wall(locations, views, 48, 80);
        for config in modes() {
            if locations == 2 && config.aggregation == Aggregation::Attention && config.transform == Transform::Off {
                continue; // covered at one location; the two-location case checks the split per location
            }
            let model = Model::init(&ctx, config, 7).unwrap();
            let run = run_device(&ctx, &model, &input);
            assert!(config.aggregation == Aggregation::None || some_seen(&run), "the views must overlap for the test to mean anything");
            let want = run_reference(&config, &ref_params(&model), &input, &run.masks);
            let what = format!("{locations}×{views} views, {config}");
            assert_close(&format!("{what}: delta"), &run.delta, &want.delta, Tolerance::NETWORK);
            assert_close(&format!("{what}: idepth"), &run.idepth, &want.idepth, Tolerance::NETWORK);
        }
    }
    common::assert_no_validation_messages(&ctx);
}

/// Names of a sample of parameters from every kind of block, with an element each.
fn gradient_sample(config: &ModelConfig) -> Vec<&'static str> {
    let mut names = vec![
        "encoder.s0.proj.conv1.weight",
        "encoder.s0.proj.gn1.weight",
        "encoder.s1.proj.shortcut.conv.weight",
        "encoder.s2.res1.gn2.bias",
        "encoder.e.res5.conv2.weight",
        "decoder.u3.up.conv1.weight",
        "decoder.u1.up.shortcut.gn.weight",
        "decoder.u0.up.conv2.weight",
        "decoder.out.res2.conv1.weight",
        "decoder.out.conv.weight",
        "decoder.out.conv.bias",
    ];
    if config.aggregation == Aggregation::Attention {
        names.extend(["aggregation.s0.scorer.conv1.weight", "aggregation.s2.scorer.conv2.bias", "aggregation.e.scorer.conv3.weight"]);
    }
    if config.has_transform() {
        names.extend(["transform.mlp.0.weight", "transform.mlp.2.bias", "transform.mlp.3.weight", "transform.mlp.3.bias", "transform.s0.p_in.weight", "transform.s1.p_out.bias", "transform.e.p_in.bias"]);
    }
    names
}

#[test]
fn gradients_through_the_whole_network_match_finite_differences() {
    let ctx = common::context();
    let input = sample::wall(1, 2, 32, 48);
    for config in [ModelConfig::new(Preset::Tiny, Aggregation::Average, Transform::Literal), ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused)] {
        let model = Model::init(&ctx, config, 11).unwrap();
        let n = input.locations * input.views * input.height * input.width;
        let weights = common::uniform(n, 5);
        // Device: loss = Σ c·Δ*, its gradient by the tape.
        let batch = input.upload(&ctx).unwrap();
        let c = ctx.tensor_from_f32(&[input.views, 1, input.height, input.width], &weights).unwrap();
        let mut step = Step::training(&ctx, &model.params).unwrap();
        let out = model.forward(&mut step, &batch).unwrap();
        let c = step.data(c);
        let product = binary::mul_var(&mut step.tape, &mut step.rec, &out.delta, &c).unwrap();
        let loss = reduce::sum_var(&mut step.tape, &mut step.rec, &product).unwrap();
        let grads = step.backward(&loss).unwrap();
        let names = gradient_sample(&config);
        let vars: Vec<Var> = names.iter().map(|name| step.param(name).unwrap()).collect();
        step.submit().unwrap();
        let masks: Vec<Vec<Vec<Vec<f32>>>> = out.geometry.iter().map(|g| g.scales.iter().map(|s| s.masks.iter().map(|m| m.download_f32().unwrap()).collect()).collect()).collect();

        // Reference: central differences of the same loss in f64.
        let base = ref_params(&model);
        let loss_of = |params: &RefParams| -> f64 { run_reference(&config, params, &input, &masks).delta.iter().zip(&weights).map(|(d, &c)| d * f64::from(c)).sum() };
        let h = 1e-4;
        let mut rows = Vec::new();
        for (name, var) in names.iter().zip(&vars) {
            let got = grads.get(var).unwrap_or_else(|| panic!("{name} got no gradient")).download_f32().unwrap();
            let index = (got.len() * 2) / 5;
            let mut probe = base.clone();
            let at = |p: &mut RefParams, delta: f64| p.get_mut(*name).unwrap().data[index] = base[*name].data[index] + delta;
            at(&mut probe, h);
            let up = loss_of(&probe);
            at(&mut probe, -h);
            let down = loss_of(&probe);
            rows.push((name, index, f64::from(got[index]), (up - down) / (2.0 * h)));
        }
        let largest = rows.iter().fold(0.0f64, |m, r| m.max(r.3.abs()));
        let tol = Tolerance::NETWORK_GRADIENT;
        for (name, index, got, fd) in &rows {
            let scale = fd.abs() + 0.01 * largest;
            println!("{config}: d loss / d {name}[{index}]: tape {got:.6e}, finite differences {fd:.6e}");
            assert!(tol.allows((got - fd).abs(), scale), "{config}: {name}[{index}]: tape {got:e} against finite differences {fd:e} ({} tolerance, scale {scale:e})", tol.name);
        }
    }
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn fused_equals_literal_and_one_view_is_the_baseline() {
    let ctx = common::context();
    let input = sample::wall(1, 3, 48, 80);
    for aggregation in [Aggregation::Average, Aggregation::Attention] {
        let literal = Model::init(&ctx, ModelConfig::new(Preset::Tiny, aggregation, Transform::Literal), 3).unwrap();
        let mut fused = Model::init(&ctx, ModelConfig::new(Preset::Tiny, aggregation, Transform::Literal), 3).unwrap();
        fused.config = fused.config.with_transform(Transform::Fused).unwrap();
        let (a, b) = (run_device(&ctx, &literal, &input), run_device(&ctx, &fused, &input));
        let want: Vec<f64> = a.delta.iter().map(|&x| f64::from(x)).collect();
        assert_close(&format!("{aggregation}: fused against literal"), &b.delta, &want, Tolerance::NETWORK);
    }
    // One view: every mode gives the baseline's output, bit for bit (the encoder and
    // decoder weights are drawn first, so the same seed gives the same ones).
    let single = sample::wall(1, 1, 48, 80);
    let baseline = run_device(&ctx, &Model::init(&ctx, modes()[0], 5).unwrap(), &single);
    for config in &modes()[1..] {
        let run = run_device(&ctx, &Model::init(&ctx, *config, 5).unwrap(), &single);
        assert_eq!(run.delta, baseline.delta, "{config} with one view");
    }
    common::assert_no_validation_messages(&ctx);
}

/// `input` with its views in the order `order` (one location).
fn permuted(input: &ForwardInput, order: &[usize]) -> ForwardInput {
    let (hw, c) = (input.height * input.width, 8);
    let mut out = ForwardInput { locations: 1, views: order.len(), height: input.height, width: input.width, features: Vec::new(), ids: Vec::new(), intrinsics: Vec::new(), poses: Vec::new() };
    for &v in order {
        out.features.extend_from_slice(&input.features[v * c * hw..(v + 1) * c * hw]);
        out.ids.extend_from_slice(&input.ids[v * hw..(v + 1) * hw]);
        out.intrinsics.push(input.intrinsics[v]);
        out.poses.push(input.poses[v]);
    }
    out
}

#[test]
fn permuted_views_permute_the_outputs_and_an_unseen_neighbour_changes_nothing() {
    let ctx = common::context();
    let input = sample::wall(1, 3, 48, 80);
    let hw = input.height * input.width;
    for config in &modes()[1..] {
        let model = Model::init(&ctx, *config, 9).unwrap();
        let run = run_device(&ctx, &model, &input);
        let order = [1, 0, 2]; // not a rotation: each target's candidates come in another order
        let turned = run_device(&ctx, &model, &permuted(&input, &order));
        for (slot, &v) in order.iter().enumerate() {
            let want: Vec<f64> = run.delta[v * hw..(v + 1) * hw].iter().map(|&x| f64::from(x)).collect();
            assert_close(&format!("{config}: view {v} in slot {slot}"), &turned.delta[slot * hw..(slot + 1) * hw], &want, Tolerance::NETWORK);
        }
        // A third view whose triangle ids never match: views 0 and 1 as with two views.
        let two = run_device(&ctx, &model, &permuted(&input, &[0, 1]));
        let mut stranger = input.clone();
        for id in &mut stranger.ids[2 * hw..] {
            if *id != 0 {
                *id = id.wrapping_add(0x4000_0000) | 1;
            }
        }
        let three = run_device(&ctx, &model, &stranger);
        let want: Vec<f64> = two.delta.iter().map(|&x| f64::from(x)).collect();
        assert_close(&format!("{config}: views 0, 1 beside a neighbour they never see"), &three.delta[..2 * hw], &want, Tolerance::NETWORK);
    }
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_checkpoint_round_trip_gives_the_same_bits() {
    let ctx = common::context();
    let dir = std::env::temp_dir().join(format!("mvrefine-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = sample::wall(1, 2, 48, 80);
    let config = ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused);
    let model = Model::init(&ctx, config, 21).unwrap();
    let path = dir.join("w.safetensors");
    model.save(&path, 0).unwrap();
    let loaded = Model::load(&ctx, &path).unwrap();
    assert_eq!(loaded.config, config, "the checkpoint alone rebuilds its model");
    let (a, b) = (run_device(&ctx, &model, &input), run_device(&ctx, &loaded, &input));
    assert_eq!(a.delta, b.delta);
    assert_eq!(a.idepth, b.idepth);
    // Initialisation is seeded and deterministic.
    let again = Model::init(&ctx, config, 21).unwrap();
    for (p, q) in model.params.iter().zip(again.params.iter()) {
        assert_eq!(p.value.download_f32().unwrap(), q.value.download_f32().unwrap(), "{}", p.name);
    }
    std::fs::remove_dir_all(&dir).ok();
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn a_zero_output_conv_makes_the_untrained_model_return_d_lq() {
    let ctx = common::context();
    let input = sample::wall(1, 3, 48, 80);
    let config = ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused);
    let zero = Model::init_with(&ctx, config, 4, OutputInit::Zero).unwrap();
    let run = run_device(&ctx, &zero, &input);
    assert!(run.delta.iter().all(|&d| d == 0.0), "Δ* = 0 everywhere");
    let hw = input.height * input.width;
    let features = mvrefine::model::arch::INPUT_CHANNELS;
    for v in 0..input.views {
        let d_lq = &input.features[v * features * hw..(v * features + 1) * hw];
        assert_eq!(&run.idepth[v * hw..(v + 1) * hw], d_lq, "view {v}: d* = d_lq");
    }
    // Only the final conv differs from the default initialisation of the same seed.
    let default = Model::init(&ctx, config, 4).unwrap();
    for (p, q) in zero.params.iter().zip(default.params.iter()) {
        let (a, b) = (p.value.download_f32().unwrap(), q.value.download_f32().unwrap());
        if p.name.starts_with("decoder.out.conv") {
            assert!(a.iter().all(|&x| x == 0.0) && b.iter().any(|&x| x != 0.0), "{}", p.name);
        } else {
            assert_eq!(a, b, "{}", p.name);
        }
    }
    common::assert_no_validation_messages(&ctx);
}

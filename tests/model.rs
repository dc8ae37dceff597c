//! The network (src/model/) on the device against its f64 reference in every
//! aggregation × transform mode, its gradients against finite differences of the
//! reference, and the properties the modes must have: fused = literal, one view = the
//! baseline, permuted views give permuted outputs, an unseen neighbour changes nothing,
//! a checkpoint round trip changes no bit.

mod common;

use mvrefine::dev::gradient_check::{self, ref_params, reference_forward as run_reference};
use mvrefine::dev::harness::Tolerance;
use mvrefine::model::io::ForwardInput;
use mvrefine::model::{sample, Aggregation, Model, ModelConfig, OutputInit, Preset, Step, Transform};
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
            let want = run_reference(&config, &ref_params(&model).unwrap(), &input, &run.masks);
            let what = format!("{locations}×{views} views, {config}");
            assert_close(&format!("{what}: delta"), &run.delta, &want.delta, Tolerance::NETWORK);
            assert_close(&format!("{what}: idepth"), &run.idepth, &want.idepth, Tolerance::NETWORK);
        }
    }
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn gradients_through_the_whole_network_match_finite_differences() {
    let ctx = common::context();
    let input = sample::wall(1, 2, 32, 48);
    for config in [ModelConfig::new(Preset::Tiny, Aggregation::Average, Transform::Literal), ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused)] {
        let model = Model::init(&ctx, config, 11).unwrap();
        let c = common::uniform(input.locations * input.views * input.height * input.width, 5);
        let check = gradient_check::check(&ctx, &model, &input, &c, &gradient_check::sampled_parameters(&config), 1e-4).unwrap();
        let tol = Tolerance::NETWORK_GRADIENT;
        print!("{}", check.markdown(tol));
        assert!(check.rows.iter().any(|r| r.finite_difference != 0.0), "{config}: every sampled gradient is zero: the check would mean nothing");
        let failures = check.failures(tol);
        assert!(failures.is_empty(), "{config}: outside the {} tolerance: {failures:?}", tol.name);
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

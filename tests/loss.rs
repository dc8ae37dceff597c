//! The training loss (src/train/loss.rs) on the device against an f64 recomputation on
//! the host: every part's value (berHu, Sobel, geometric consistency from an f64
//! bilinear warp of d*, L2) from the downloaded Δ*, d* and masks, the total's formula
//! bit for bit, and the gradient with respect to Δ* (through d* for the consistency
//! term) against central differences of the reference; with one location of three
//! views, two locations of two, the baseline (the loss builds the geometry itself) and
//! one view (consistency 0).

mod common;

use mvrefine::dev::harness::Tolerance;
use mvrefine::geometry::warp::{self, PairGeometry};
use mvrefine::model::geometry::{LocationGeometry, LocationViews};
use mvrefine::model::io::ForwardInput;
use mvrefine::model::{sample, Aggregation, Batch, Model, ModelConfig, Output, Preset, Step, Transform};
use mvrefine::ops::losses::{self, Planes};
use mvrefine::train::loss::{self, Targets, CONSISTENCY_WEIGHT, GRADIENT_WEIGHT, REGULARISER_WEIGHT};
use mvrefine::{Context, Tensor};

const HEIGHT: usize = 32;
const WIDTH: usize = 48;

/// Channel 0 of every view's features: the raw low-quality inverse depth.
fn low_quality(input: &ForwardInput) -> Vec<f32> {
    let hw = input.height * input.width;
    (0..input.locations * input.views).flat_map(|v| input.features[v * 8 * hw..v * 8 * hw + hw].iter().copied()).collect()
}

/// d_hq = d_lq·(1 + a smooth ripple of ±5%), with holes (scattered pixels and a block)
/// where it is 0, so that V is not just the wall.
fn high_quality(input: &ForwardInput, d_lq: &[f32]) -> Vec<f32> {
    let (h, w) = (input.height, input.width);
    (0..d_lq.len())
        .map(|k| {
            let (v, i, j) = (k / (h * w), k / w % h, k % w);
            let hole = (i * 31 + j * 17 + v * 7) % 19 == 0 || ((12..16).contains(&i) && (20..26).contains(&j));
            if d_lq[k] == 0.0 || hole {
                return 0.0;
            }
            let (x, y) = (j as f64, i as f64);
            (f64::from(d_lq[k]) * (1.0 + 0.05 * (0.4 * x + 0.3 * y + v as f64).sin() * (0.23 * y - 0.1 * x).cos())) as f32
        })
        .collect()
}

fn to_f64(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| f64::from(v)).collect()
}

/// Views `loc·V .. (loc+1)·V` of a host array of `[B·V, ...]` planes of `per` elements.
fn views_of<T: Copy>(x: &[T], loc: usize, v: usize, per: usize) -> Vec<T> {
    x[loc * v * per..(loc + 1) * v * per].to_vec()
}

/// One candidate group of a location: its pairs and the consistency term's pixel set.
struct PairSet {
    table: Vec<(usize, usize)>,
    geometry: Vec<PairGeometry>,
    /// `[V·H·W]`: co-visible by the low-quality ids and valid with the predicted depth.
    set: Vec<bool>,
}

/// What the f64 reference needs of a batch, on the host.
struct Host {
    views: usize,
    d_lq: Vec<f64>,
    target: Vec<f64>,
    valid: Vec<u32>,
    /// Per location, per candidate k = 1..V−1.
    pairs: Vec<Vec<PairSet>>,
}

/// The reference's parts: (value, scale of its tolerance).
struct RefParts {
    data: (f64, f64),
    gradient: (f64, f64),
    consistency: (f64, f64),
}

impl Host {
    fn hw(&self) -> usize {
        HEIGHT * WIDTH
    }

    /// The consistency term from d* (all views of the batch): the mean over the union of
    /// the pairs' sets of |warp(d*_n) − d̃*|, and the tolerance's scale (the mean of
    /// |warped| + |d̃| + the sample's sensitivity to its position).
    fn consistency(&self, dstar: &[f64], with_scale: bool) -> (f64, f64) {
        let (v, hw) = (self.views, self.hw());
        let (mut sum, mut magnitude, mut count) = (0.0, 0.0, 0usize);
        for (loc, groups) in self.pairs.iter().enumerate() {
            let d = &dstar[loc * v * hw..(loc + 1) * v * hw];
            let batch = warp::Batch { src: d, idepth: d, c: 1, h: HEIGHT, w: WIDTH };
            for g in groups {
                let [warped, reproj, _, _] = warp::reference(&batch, &g.table, &g.geometry, 1.0);
                let sensitivity = if with_scale { warp::sampling_sensitivity(&batch, &g.table, &g.geometry, 1.0) } else { Vec::new() };
                for q in (0..v * hw).filter(|&q| g.set[q]) {
                    sum += (warped[q] - reproj[q]).abs();
                    if with_scale {
                        magnitude += warped[q].abs() + reproj[q].abs() + sensitivity[q];
                    }
                    count += 1;
                }
            }
        }
        if count == 0 { (0.0, 0.0) } else { (sum / count as f64, magnitude / count as f64) }
    }

    /// Every part from Δ* and d* (berHu's threshold `c` given).
    fn parts(&self, pred: &[f64], dstar: &[f64], c: f64) -> RefParts {
        RefParts {
            data: losses::berhu_reference(pred, &self.target, &self.valid, c),
            gradient: losses::gradient_loss_reference(pred, &self.target, &self.valid, Planes { h: HEIGHT, w: WIDTH }),
            consistency: if self.views > 1 { self.consistency(dstar, true) } else { (0.0, 0.0) },
        }
    }

    /// (data + 0.1·gradient, consistency) as functions of Δ* alone (d* = max(d_lq + Δ*, 0),
    /// c and every mask fixed): what the finite differences differentiate. The
    /// regulariser does not depend on Δ*.
    fn of_delta(&self, pred: &[f64], c: f64) -> (f64, f64) {
        let dstar: Vec<f64> = self.d_lq.iter().zip(pred).map(|(l, p)| (l + p).max(0.0)).collect();
        let data = losses::berhu_reference(pred, &self.target, &self.valid, c).0;
        let gradient = losses::gradient_loss_reference(pred, &self.target, &self.valid, Planes { h: HEIGHT, w: WIDTH }).0;
        let gc = if self.views > 1 { self.consistency(&dstar, false).0 } else { 0.0 };
        (data + f64::from(GRADIENT_WEIGHT) * gradient, gc)
    }
}

/// The occlusion masks at scale 0 of a location, `[k − 1]` each `[V·H·W]` 1.0/0.0, as
/// [`LocationGeometry::new`] makes them from d_lq and the ids (tensors uploaded before).
fn occlusion_masks(ctx: &Context, batch: &Batch, loc: usize, d_lq: &Tensor, ids: &Tensor) -> Vec<Vec<f32>> {
    let mut rec = ctx.recorder().unwrap();
    let g = LocationGeometry::new(&mut rec, &batch.pairs[loc], &LocationViews { idepth: d_lq, ids }, 1).unwrap();
    rec.submit().unwrap();
    g.scales[0].masks.iter().map(|m| m.download_f32().unwrap()).collect()
}

/// Per location and candidate: the pairs and the pixel set = occlusion mask ∧ the
/// device warp's `valid` with d* as the depth (d* uploaded as the loss saw it).
fn pair_sets(ctx: &Context, batch: &Batch, masks: &[Vec<Vec<f32>>], dstar: &[f32]) -> Vec<Vec<PairSet>> {
    let (v, hw) = (batch.views, HEIGHT * WIDTH);
    (0..batch.locations)
        .map(|loc| {
            if v == 1 {
                return Vec::new();
            }
            let d = ctx.tensor_from_f32(&[v, 1, HEIGHT, WIDTH], &views_of(dstar, loc, v, hw)).unwrap();
            let mut rec = ctx.recorder().unwrap();
            let valid: Vec<Tensor> = batch.pairs[loc].candidates.iter().map(|pairs| warp::warp(&mut rec, pairs, &d, &d, 0).unwrap().valid).collect();
            rec.submit().unwrap();
            batch.pairs[loc]
                .candidates
                .iter()
                .zip(valid)
                .zip(&masks[loc])
                .map(|((pairs, valid), mask)| {
                    let valid = valid.download_f32().unwrap();
                    PairSet { table: pairs.table.clone(), geometry: pairs.geometry.clone(), set: mask.iter().zip(&valid).map(|(&m, &ok)| m > 0.5 && ok > 0.5).collect() }
                })
                .collect()
        })
        .collect()
}

/// The tensors of each location's d_lq and ids, `[V, 1, H, W]` (uploaded before a recording).
fn location_tensors(ctx: &Context, input: &ForwardInput, d_lq: &[f32]) -> Vec<(Tensor, Tensor)> {
    let (v, hw) = (input.views, HEIGHT * WIDTH);
    (0..input.locations)
        .map(|loc| (ctx.tensor_from_f32(&[v, 1, HEIGHT, WIDTH], &views_of(d_lq, loc, v, hw)).unwrap(), ctx.tensor_from_u32(&[v, 1, HEIGHT, WIDTH], &views_of(&input.ids, loc, v, hw)).unwrap()))
        .collect()
}

fn check_part(what: &str, got: f32, (want, scale): (f64, f64), tol: Tolerance) {
    let error = (f64::from(got) - want).abs();
    println!("{what}: device {got:.9e}, reference {want:.9e}, |error| {error:.2e} ({} allows {:.2e})", tol.name, tol.abs + tol.rel * scale);
    assert!(tol.allows(error, scale), "{what}: device {got:e} against reference {want:e} ({} tolerance, scale {scale:e})", tol.name);
}

/// The four parts and the total as the device computed them.
struct Values {
    total: f32,
    data: f32,
    gradient: f32,
    consistency: f32,
    regulariser: f32,
}

fn download(parts: &loss::LossParts) -> Values {
    let one = |v: &mvrefine::autograd::Var| v.value().download_f32().unwrap()[0];
    Values { total: one(&parts.total), data: one(&parts.data), gradient: one(&parts.gradient), consistency: one(&parts.consistency), regulariser: one(&parts.regulariser) }
}

/// `total = ((data + 0.1·gradient) + 0.1·consistency) + 1e-6·regulariser` in f32, as documented.
fn assert_total_is_the_documented_sum(what: &str, v: &Values) {
    let want = ((v.data + GRADIENT_WEIGHT * v.gradient) + CONSISTENCY_WEIGHT * v.consistency) + REGULARISER_WEIGHT * v.regulariser;
    assert_eq!(v.total.to_bits(), want.to_bits(), "{what}: total {} is not data + 0.1·gradient + 0.1·consistency + 1e-6·regulariser = {want}", v.total);
}

/// Forward of a tiny model on the wall, the loss of its output, backward; every part
/// against the f64 reference.
fn check_forward_and_loss(ctx: &Context, config: ModelConfig, locations: usize, views: usize) {
    let what = format!("{locations}×{views} views, {config}");
    let input = sample::wall(locations, views, HEIGHT, WIDTH);
    let model = Model::init(ctx, config, 17).unwrap();
    let batch = input.upload(ctx).unwrap();
    let d_lq = low_quality(&input);
    let d_hq = high_quality(&input, &d_lq);
    let dims = [locations * views, 1, HEIGHT, WIDTH];
    let targets = Targets::new(ctx, &d_lq, &d_hq, dims).unwrap();
    let per_location = location_tensors(ctx, &input, &d_lq);

    let mut step = Step::training(ctx, &model.params).unwrap();
    let out = model.forward(&mut step, &batch).unwrap();
    let parts = loss::record(&mut step, &model.params, &batch, &out, &targets).unwrap();
    let grads = step.backward(&parts.total).unwrap();
    let probes = ["encoder.s0.proj.conv1.weight", "decoder.out.conv.bias"].map(|name| step.param(name).unwrap());
    step.submit().unwrap();
    for (name, var) in ["encoder.s0.proj.conv1.weight", "decoder.out.conv.bias"].iter().zip(&probes) {
        assert!(grads.get(var).is_some(), "{what}: {name} got no gradient from the loss");
    }
    let got = download(&parts);
    assert_total_is_the_documented_sum(&what, &got);

    // The reference, from what the device computed and the masks it used.
    let masks: Vec<Vec<Vec<f32>>> = if views == 1 {
        Vec::new()
    } else if out.geometry.is_empty() {
        (0..locations).map(|loc| occlusion_masks(ctx, &batch, loc, &per_location[loc].0, &per_location[loc].1)).collect()
    } else {
        out.geometry.iter().map(|g| g.scales[0].masks.iter().map(|m| m.download_f32().unwrap()).collect()).collect()
    };
    let (pred, dstar) = (out.delta.value().download_f32().unwrap(), out.idepth.value().download_f32().unwrap());
    let host = Host {
        views,
        d_lq: to_f64(&d_lq),
        target: to_f64(&targets.delta.download_f32().unwrap()),
        valid: targets.valid.download_u32().unwrap(),
        pairs: pair_sets(ctx, &batch, &masks, &dstar),
    };
    let pred = to_f64(&pred);
    let c = losses::berhu_threshold_reference(&pred, &host.target, &host.valid);
    let want = host.parts(&pred, &to_f64(&dstar), c);
    check_part(&format!("{what}: data (berHu)"), got.data, want.data, Tolerance::LOSS);
    check_part(&format!("{what}: gradient (Sobel)"), got.gradient, want.gradient, Tolerance::LOSS);
    if views == 1 {
        assert_eq!(got.consistency, 0.0, "{what}: one view has no pair, so no consistency term");
    } else {
        let covisible: usize = masks.iter().flatten().map(|m| m.iter().filter(|&&x| x > 0.5).count()).sum();
        let kept: usize = host.pairs.iter().flatten().map(|g| g.set.iter().filter(|&&s| s).count()).sum();
        println!("{what}: consistency over {kept} pixels ({covisible} co-visible by the low-quality ids)");
        assert!(kept > 0, "{what}: the consistency term's pixel set is empty");
        check_part(&format!("{what}: consistency"), got.consistency, want.consistency, Tolerance::CONSISTENCY);
    }
    let squares: f64 = model.params.iter().filter(|p| p.regularised).flat_map(|p| p.value.download_f32().unwrap()).map(|w| f64::from(w) * f64::from(w)).sum();
    check_part(&format!("{what}: regulariser (L2)"), got.regulariser, (squares, squares), Tolerance::SUM);
    common::assert_no_validation_messages(ctx);
}

#[test]
fn every_part_matches_its_f64_reference() {
    let ctx = common::context();
    let average = ModelConfig::new(Preset::Tiny, Aggregation::Average, Transform::Fused);
    check_forward_and_loss(&ctx, average, 1, 3);
    check_forward_and_loss(&ctx, average, 2, 2);
    // The baseline builds no geometry: the loss makes the masks itself.
    check_forward_and_loss(&ctx, ModelConfig::new(Preset::Tiny, Aggregation::None, Transform::Off), 1, 2);
    // One view: no pair, consistency 0.
    check_forward_and_loss(&ctx, average, 2, 1);
}

/// The device's gradient with respect to a leaf Δ* of the total (or of the consistency
/// term alone), for an output built by hand: d* = relu(d_lq + Δ*), the geometry from d_lq
/// and the ids, so that the loss alone is differentiated. Also returns the masks and d*.
struct LeafRun {
    grad: Vec<f32>,
    masks: Vec<Vec<Vec<f32>>>,
    dstar: Vec<f32>,
    values: Values,
}

/// What the hand-built output is made of (all on the device before the step).
struct LeafCase<'a> {
    model: &'a Model,
    batch: &'a Batch,
    targets: &'a Targets,
    /// Each location's d_lq and ids.
    per_location: &'a [(Tensor, Tensor)],
    d_lq: &'a Tensor,
    delta: &'a Tensor,
}

fn leaf_run(ctx: &Context, case: &LeafCase<'_>, consistency_only: bool) -> LeafRun {
    let LeafCase { model, batch, targets, per_location, d_lq, delta } = *case;
    let mut step = Step::training(ctx, &model.params).unwrap();
    let leaf = step.tape.leaf(delta.clone(), true);
    let d_lq = step.data(d_lq.clone());
    let sum = step.add(&d_lq, &leaf).unwrap();
    let idepth = step.relu(&sum).unwrap();
    let geometry = per_location.iter().enumerate().map(|(loc, (lq, ids))| LocationGeometry::new(&mut step.rec, &batch.pairs[loc], &LocationViews { idepth: lq, ids }, 1).unwrap()).collect();
    let output = Output { delta: leaf.clone(), idepth, geometry };
    let parts = loss::record(&mut step, &model.params, batch, &output, targets).unwrap();
    let grads = step.backward(if consistency_only { &parts.consistency } else { &parts.total }).unwrap();
    step.submit().unwrap();
    LeafRun {
        grad: grads.get(&leaf).expect("the loss depends on Δ*").download_f32().unwrap(),
        masks: output.geometry.iter().map(|g| g.scales[0].masks.iter().map(|m| m.download_f32().unwrap()).collect()).collect(),
        dstar: output.idepth.value().download_f32().unwrap(),
        values: download(&parts),
    }
}

/// Pixels to differentiate at: targets of the consistency term (d*_t: reprojection and
/// sampling position), the top-left taps they sample (d*_n: sampled values), and an even
/// spread over the batch; about `each` of every kind.
fn sample_pixels(host: &Host, dstar: &[f64], each: usize) -> Vec<usize> {
    let (v, hw) = (host.views, host.hw());
    let (mut targets, mut sources) = (Vec::new(), Vec::new());
    for (loc, groups) in host.pairs.iter().enumerate() {
        let base = loc * v * hw;
        for g in groups {
            for q in (0..v * hw).filter(|&q| g.set[q]) {
                let (t, px) = (q / hw, q % hw);
                let (target, source) = g.table[t];
                assert_eq!(target, t, "one pair per target in a candidate group");
                let (_, p, _) = g.geometry[t].project(px / WIDTH, px % WIDTH, dstar[base + q], 1.0);
                targets.push(base + q);
                sources.push(base + source * hw + p[1].floor() as usize * WIDTH + p[0].floor() as usize);
            }
        }
    }
    let spread = |list: &[usize]| -> Vec<usize> { list.iter().step_by((list.len() / each).max(1)).copied().collect() };
    let all: Vec<usize> = (0..dstar.len()).collect();
    let mut out: Vec<usize> = [spread(&targets), spread(&sources), spread(&all[7..])].concat();
    out.sort_unstable();
    out.dedup();
    out
}

/// One-sided differences at steps h and h/2, extrapolated (2·D(h/2) − D(h): O(h²)),
/// for each side: (forward, backward) per component of `f`.
fn one_sided(f: &dyn Fn(&[f64]) -> (f64, f64), x: &mut [f64], i: usize, base: (f64, f64), h: f64) -> [(f64, f64); 2] {
    let x0 = x[i];
    let mut at = |dx: f64| {
        x[i] = x0 + dx;
        let r = f(x);
        x[i] = x0;
        r
    };
    let (up, half_up, down, half_down) = (at(h), at(h / 2.0), at(-h), at(-h / 2.0));
    let side = |far: f64, near: f64, b: f64, sign: f64| sign * (2.0 * (near - b) / (h / 2.0) - (far - b) / h);
    [
        (side(up.0, half_up.0, base.0, 1.0), side(down.0, half_down.0, base.0, -1.0)),
        (side(up.1, half_up.1, base.1, 1.0), side(down.1, half_down.1, base.1, -1.0)),
    ]
}

/// The gradient of the total and of the consistency term against finite differences.
fn check_gradient(ctx: &Context, locations: usize, views: usize) {
    let what = format!("{locations}×{views} views");
    let input = sample::wall(locations, views, HEIGHT, WIDTH);
    let model = Model::init(ctx, ModelConfig::new(Preset::Tiny, Aggregation::Average, Transform::Fused), 23).unwrap();
    let batch = input.upload(ctx).unwrap();
    let d_lq = low_quality(&input);
    let d_hq = high_quality(&input, &d_lq);
    let n = locations * views * HEIGHT * WIDTH;
    let dims = [locations * views, 1, HEIGHT, WIDTH];
    let targets = Targets::new(ctx, &d_lq, &d_hq, dims).unwrap();
    let per_location = location_tensors(ctx, &input, &d_lq);
    // Δ* part way to Δ, with a little noise (away from 0, where |·| and relu have kinks).
    let noise = common::uniform(n, 3);
    let delta_star: Vec<f32> = (0..n).map(|i| 0.6 * (d_hq[i] - d_lq[i]) + 0.004 * noise[i].signum() * (0.2 + noise[i].abs())).collect();
    let (d_lq_t, delta_t) = (ctx.tensor_from_f32(&dims, &d_lq).unwrap(), ctx.tensor_from_f32(&dims, &delta_star).unwrap());
    let case = LeafCase { model: &model, batch: &batch, targets: &targets, per_location: &per_location, d_lq: &d_lq_t, delta: &delta_t };
    let (total, gc) = (leaf_run(ctx, &case, false), leaf_run(ctx, &case, true));
    assert_total_is_the_documented_sum(&what, &total.values);
    assert_eq!(total.dstar, gc.dstar);

    let host = Host {
        views,
        d_lq: to_f64(&d_lq),
        target: to_f64(&targets.delta.download_f32().unwrap()),
        valid: targets.valid.download_u32().unwrap(),
        pairs: pair_sets(ctx, &batch, &total.masks, &total.dstar),
    };
    let mut x = to_f64(&delta_star);
    let c = losses::berhu_threshold_reference(&x, &host.target, &host.valid);
    // The values first: the hand-built output's parts against the reference, too.
    let want = host.parts(&x, &to_f64(&total.dstar), c);
    check_part(&format!("{what}, leaf Δ*: data"), total.values.data, want.data, Tolerance::LOSS);
    check_part(&format!("{what}, leaf Δ*: consistency"), total.values.consistency, want.consistency, Tolerance::CONSISTENCY);

    let f = |p: &[f64]| host.of_delta(p, c);
    let base = f(&x);
    let pixels = sample_pixels(&host, &to_f64(&total.dstar), 60);
    let h = 1e-6;
    let w = f64::from(CONSISTENCY_WEIGHT);
    // (pixel, [(forward, backward) of the total, of the consistency term]).
    let rows: Vec<(usize, [(f64, f64); 2])> = pixels
        .iter()
        .map(|&i| {
            let [a, g] = one_sided(&f, &mut x, i, base, h);
            (i, [(a.0 + w * g.0, a.1 + w * g.1), g])
        })
        .collect();
    let tol = Tolerance::LOSS_GRADIENT;
    for (k, (name, device)) in [("total", &total.grad), ("consistency", &gc.grad)].into_iter().enumerate() {
        let largest = rows.iter().fold(0.0f64, |m, r| m.max(((r.1[k].0 + r.1[k].1) / 2.0).abs()));
        assert!(largest > 0.0, "{what}: the sample has no gradient of the {name} loss");
        let (mut checked, mut kinks, mut nonzero, mut worst) = (0, 0, 0, 0.0f64);
        for (i, sides) in &rows {
            let (forward, backward) = sides[k];
            let fd = (forward + backward) / 2.0;
            let scale = fd.abs() + 0.01 * largest;
            // A kink of |·|, relu or the bilinear sample within the step: the sides differ.
            if !tol.allows((forward - backward).abs(), scale) {
                kinks += 1;
                continue;
            }
            let got = f64::from(device[*i]);
            worst = worst.max((got - fd).abs() / scale);
            assert!(tol.allows((got - fd).abs(), scale), "{what}: d {name} / dΔ*[{i}]: tape {got:e}, finite differences {fd:e} ({} tolerance, scale {scale:e})", tol.name);
            checked += 1;
            nonzero += usize::from(fd != 0.0);
        }
        println!("{what}: d {name} / dΔ* at {checked} pixels ({nonzero} non-zero, {kinks} skipped at kinks): worst |error| / scale {worst:.2e} ({} allows {:.1e})", tol.name, tol.rel);
        assert!(kinks * 10 <= rows.len(), "{what}: too many kinks in the sample ({kinks} of {})", rows.len());
        assert!(nonzero * 2 >= checked, "{what}: most sampled pixels should have a gradient of the {name} loss");
    }
    common::assert_no_validation_messages(ctx);
}

#[test]
fn the_gradient_with_respect_to_delta_matches_finite_differences() {
    let ctx = common::context();
    check_gradient(&ctx, 1, 3);
    check_gradient(&ctx, 2, 2);
}

#[test]
fn targets_from_a_dataset_batch_are_the_host_ones() {
    let ctx = common::context();
    let input = sample::wall(1, 2, HEIGHT, WIDTH);
    let d_lq = low_quality(&input);
    let d_hq = high_quality(&input, &d_lq);
    let dims = [2, 1, HEIGHT, WIDTH];
    let data = mvrefine::data::dataset::Batch {
        lq: ctx.tensor_from_f32(&[2, 8, HEIGHT, WIDTH], &input.features).unwrap(),
        lq_ids: ctx.tensor_from_u32(&dims, &input.ids).unwrap(),
        hq_idepth: ctx.tensor_from_f32(&dims, &d_hq).unwrap(),
        hq_ids: ctx.tensor_from_u32(&dims, &input.ids).unwrap(),
        views: Vec::new(),
    };
    let (a, b) = (Targets::from_dataset(&ctx, &data).unwrap(), Targets::new(&ctx, &d_lq, &d_hq, dims).unwrap());
    assert_eq!(a.delta.download_f32().unwrap(), b.delta.download_f32().unwrap());
    let valid = a.valid.download_u32().unwrap();
    assert_eq!(valid, b.valid.download_u32().unwrap());
    assert_eq!(valid, d_hq.iter().map(|&d| u32::from(d > 0.0)).collect::<Vec<_>>());
    assert!(valid.contains(&0) && valid.contains(&1));
    common::assert_no_validation_messages(&ctx);
}

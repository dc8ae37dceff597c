//! The whole network in f64 on the CPU (MODEL.md), for the tests to compare the device
//! network against: the per-view encoder–decoder, the aggregation of a location's views
//! at every scale, and the feature transform in its literal form (fused is the same
//! function). Composed from the ops' own f64 references (group norm, ELU, pixel
//! shuffle, input normalisation, warp sampling, dynamic filter, linear, masked softmax),
//! so that a network test checks the composition rather than the ops again. Only the
//! convolution is a loop of its own: the op's per-element reference is too slow for a
//! whole network; it sums the same terms in the same order, checked below.
//!
//! The occlusion masks come from the caller ([`RefInputs::mask`]): they are discrete
//! decisions that f32 and f64 can take differently, and the occlusion test checks them.

use std::collections::HashMap;

use super::arch::{self, Architecture, Block, BlockKind, Stage, AGGREGATION_WIDTH, INPUT_CHANNELS, MLP_LAYERS, POINT_CHANNELS, SIZE_MULTIPLE};
use super::config::{Aggregation, ModelConfig};
use crate::geometry::warp::{self, PairGeometry};
use crate::nn::ParamPath;
use crate::ops::{dynamic_filter, elu, group_norm, linear, normalize, pixel_shuffle, softmax_views};

/// A dense f64 tensor, row-major (NCHW for feature maps).
#[derive(Clone, Debug, PartialEq)]
pub struct RefTensor {
    pub dims: Vec<usize>,
    pub data: Vec<f64>,
}

impl RefTensor {
    pub fn new(dims: Vec<usize>, data: Vec<f64>) -> RefTensor {
        assert_eq!(dims.iter().product::<usize>(), data.len(), "RefTensor: {} values for dims {dims:?}", data.len());
        RefTensor { dims, data }
    }

    /// The values of image `n` of an NCHW tensor.
    fn image(&self, n: usize) -> &[f64] {
        let len = self.data.len() / self.dims[0];
        &self.data[n * len..][..len]
    }

    fn map(&self, f: impl Fn(f64) -> f64) -> RefTensor {
        RefTensor { dims: self.dims.clone(), data: self.data.iter().map(|&v| f(v)).collect() }
    }
}

/// Parameters by the names of [`arch::parameters`]; extra entries are ignored, so the
/// parameters of a bigger model (attention + transform) serve every smaller one.
pub type RefParams = HashMap<String, RefTensor>;

/// A batch of B locations × V views.
pub struct RefInputs<'a> {
    pub locations: usize,
    pub views: usize,
    pub height: usize,
    pub width: usize,
    /// `[B·V, 8, H, W]`, location-major; raw channels (the network normalises channel 0).
    pub features: &'a [f64],
    /// Per view: fx, fy, cx, cy (full resolution).
    pub intrinsics: &'a [[f64; 4]],
    /// Per view: world_from_camera.
    pub poses: &'a [[[f64; 4]; 4]],
    /// The occlusion masks m_{t,n} at scale s of location b, from the device: (b, s, t, n)
    /// with t ≠ n view indices within the location → H_s·W_s values 1.0/0.0.
    pub mask: &'a dyn Fn(usize, u32, usize, usize) -> Vec<f64>,
}

/// Both `[B·V, 1, H, W]`: Δ* = std·Δ̂ and d* = max(d_lq + Δ*, 0).
#[derive(Clone, Debug, PartialEq)]
pub struct RefOutputs {
    pub delta: Vec<f64>,
    pub idepth: Vec<f64>,
}

/// The network's output for `inputs` (MODEL.md; the device implementation's choices
/// where MODEL.md leaves one open: see the module's tests and the lead's notes).
pub fn forward(config: &ModelConfig, params: &RefParams, inputs: &RefInputs) -> RefOutputs {
    let arch = Architecture::new(config.preset);
    let p = Params(params);
    p.check(config);
    let (n, h, w) = (inputs.locations * inputs.views, inputs.height, inputs.width);
    assert!(n > 0 && h % SIZE_MULTIPLE == 0 && w % SIZE_MULTIPLE == 0, "reference: {n} views of {h}×{w} (sides must be multiples of {SIZE_MULTIPLE})");
    let dims = [n, INPUT_CHANNELS, h, w];
    assert_eq!(inputs.features.len(), dims.iter().product::<usize>(), "reference: features for {dims:?}");
    assert!(inputs.intrinsics.len() == n && inputs.poses.len() == n, "reference: intrinsics and poses need one entry per view ({n})");

    let stds: Vec<f64> = normalize::reference_stats(inputs.features, &dims).iter().map(|s| s.1).collect();
    let mut x = RefTensor::new(dims.to_vec(), normalize::reference(inputs.features, &dims));
    let views = Views::new(config, &p, inputs);
    // The next stage takes the stage's own output; the skips and E are aggregated copies.
    let mut aggregated = Vec::new();
    for stage in &arch.stages {
        for block in &stage.blocks {
            x = p.block(block, &x);
        }
        aggregated.push(views.aggregate(stage, &x));
    }
    let mut x = aggregated.last().expect("stages").clone();
    for up in &arch.ups {
        x = concat(&p.block(&up.block, &x), &aggregated[up.skip]);
    }
    for block in &arch.out_blocks {
        x = p.block(block, &x);
    }
    let delta_hat = p.conv(&arch::output_conv(), &x, 1, true);

    let hw = h * w;
    let delta: Vec<f64> = delta_hat.data.iter().enumerate().map(|(i, v)| stds[i / hw] * v).collect();
    let idepth = delta.iter().enumerate().map(|(i, d)| (inputs.features[(i / hw * INPUT_CHANNELS) * hw + i % hw] + d).max(0.0)).collect();
    RefOutputs { delta, idepth }
}

/// `conv(x, weight) (+ bias)` with a square kernel, padding k/2: for every output the
/// same terms in the same order as `conv2d::reference_forward_at` (bias, then input
/// channel, ky, kx), as loops over rows.
fn conv2d(x: &RefTensor, weight: &RefTensor, bias: Option<&[f64]>, stride: usize) -> RefTensor {
    let &[n, ci, h, w] = &x.dims[..] else { panic!("conv2d: x dims {:?}", x.dims) };
    let &[co, wci, k, kw] = &weight.dims[..] else { panic!("conv2d: weight dims {:?}", weight.dims) };
    assert!(wci == ci && kw == k, "conv2d: weight {:?} for x {:?}", weight.dims, x.dims);
    let pad = k / 2;
    let (ho, wo) = ((h + 2 * pad - k) / stride + 1, (w + 2 * pad - k) / stride + 1);
    let mut y = vec![0.0; n * co * ho * wo];
    for (b, image) in y.chunks_mut(co * ho * wo).enumerate() {
        for (o, out) in image.chunks_mut(ho * wo).enumerate() {
            out.fill(bias.map_or(0.0, |bias| bias[o]));
            for c in 0..ci {
                let plane = &x.data[(b * ci + c) * h * w..][..h * w];
                for ky in 0..k {
                    for kx in 0..k {
                        let wt = weight.data[((o * ci + c) * k + ky) * k + kx];
                        // The output columns whose input column ox·stride + kx − pad is in 0..w.
                        let lo = pad.saturating_sub(kx).div_ceil(stride);
                        let hi = (w + pad).saturating_sub(kx).div_ceil(stride).min(wo);
                        for oy in 0..ho {
                            let Some(iy) = (oy * stride + ky).checked_sub(pad).filter(|&iy| iy < h) else { continue };
                            let (row, out_row) = (&plane[iy * w..][..w], &mut out[oy * wo..][..wo]);
                            for ox in lo..hi {
                                out_row[ox] += wt * row[ox * stride + kx - pad];
                            }
                        }
                    }
                }
            }
        }
    }
    RefTensor::new(vec![n, co, ho, wo], y)
}

fn elu(x: &RefTensor) -> RefTensor {
    x.map(|v| elu::reference(v, 1.0))
}

fn add(a: &RefTensor, b: &RefTensor) -> RefTensor {
    assert_eq!(a.dims, b.dims, "add");
    RefTensor::new(a.dims.clone(), a.data.iter().zip(&b.data).map(|(x, y)| x + y).collect())
}

/// `[a; b]` along channels, image by image.
fn concat(a: &RefTensor, b: &RefTensor) -> RefTensor {
    assert!(a.dims[0] == b.dims[0] && a.dims[2..] == b.dims[2..], "concat: {:?} and {:?}", a.dims, b.dims);
    let data = (0..a.dims[0]).flat_map(|n| a.image(n).iter().chain(b.image(n)).copied()).collect();
    RefTensor::new(vec![a.dims[0], a.dims[1] + b.dims[1], a.dims[2], a.dims[3]], data)
}

fn pixel_shuffle2(x: &RefTensor) -> RefTensor {
    let d = &x.dims;
    RefTensor::new(vec![d[0], d[1] / 4, 2 * d[2], 2 * d[3]], pixel_shuffle::reference(&x.data, d, 2))
}

/// The parameters, looked up by dotted name.
struct Params<'a>(&'a RefParams);

impl Params<'_> {
    /// Every parameter of `config`'s model is there with its shape.
    fn check(&self, config: &ModelConfig) {
        for spec in arch::parameters(config) {
            let t = self.get(&spec.name);
            assert_eq!(t.dims, spec.dims, "reference: parameter {} has dims {:?}, the model wants {:?}", spec.name, t.dims, spec.dims);
            assert_eq!(t.data.len(), spec.dims.iter().product::<usize>(), "reference: parameter {} length", spec.name);
        }
    }

    fn get(&self, name: &str) -> &RefTensor {
        self.0.get(name).unwrap_or_else(|| panic!("reference: parameter {name} is missing"))
    }

    /// `{path}.weight` and `{path}.bias`.
    fn weight_and_bias(&self, path: &ParamPath) -> (&RefTensor, &RefTensor) {
        (self.get(&path.weight()), self.get(&path.bias()))
    }

    /// The conv `{path}.weight` (and `{path}.bias` where `bias`) on x, padding k/2.
    fn conv(&self, path: &ParamPath, x: &RefTensor, stride: usize, bias: bool) -> RefTensor {
        let b = bias.then(|| self.get(&path.bias()).data.as_slice());
        conv2d(x, self.get(&path.weight()), b, stride)
    }

    /// The group norm `{path}.{weight,bias}` with the default eps (the device's f32 eps).
    fn norm(&self, path: &ParamPath, x: &RefTensor, groups: usize) -> RefTensor {
        let (gamma, beta) = self.weight_and_bias(path);
        let layout = group_norm::Layout::new(&x.dims, groups);
        RefTensor::new(x.dims.clone(), group_norm::reference(&x.data, layout, &gamma.data, &beta.data, f64::from(group_norm::DEFAULT_EPS)))
    }

    /// One block of MODEL.md's "Blocks"; convs without bias.
    fn block(&self, b: &Block, x: &RefTensor) -> RefTensor {
        let (p, g) = (b.params(), b.groups);
        let second = |y: &RefTensor| self.norm(&p.gn2, &self.conv(&p.conv2, &elu(y), 1, false), g);
        let (main, shortcut) = match b.kind {
            BlockKind::Residual => {
                let y = self.norm(&p.gn1, &self.conv(&p.conv1, x, 1, false), g);
                (second(&y), x.clone())
            }
            BlockKind::Projection { stride, .. } => {
                let y = self.norm(&p.gn1, &self.conv(&p.conv1, x, stride, false), g);
                (second(&y), self.norm(&p.shortcut_gn, &self.conv(&p.shortcut_conv, x, stride, false), g))
            }
            BlockKind::UpProjection => {
                let y = self.norm(&p.gn1, &pixel_shuffle2(&self.conv(&p.conv1, x, 1, false)), g);
                let shortcut = pixel_shuffle2(&self.conv(&p.shortcut_conv, x, 1, false));
                (second(&y), self.norm(&p.shortcut_gn, &shortcut, g))
            }
        };
        elu(&add(&main, &shortcut))
    }

    /// W_{t,n} (32×36 row-major) of the MLP on the 12 entries of T_{t,n} = P_t⁻¹·P_n.
    fn filter(&self, pt: &[[f64; 4]; 4], pn: &[[f64; 4]; 4]) -> Vec<f64> {
        let r = warp::relative(pt, pn);
        let mut v: Vec<f64> = (0..3).flat_map(|i| r[i][..3].to_vec()).chain((0..3).map(|i| r[i][3])).collect();
        for layer in 0..MLP_LAYERS {
            let (weight, bias) = self.weight_and_bias(&arch::mlp_layer(layer));
            let outputs: Vec<usize> = (0..weight.dims[0]).collect();
            v = linear::reference(&v, &weight.data, Some(&bias.data), 1, v.len(), &outputs).0;
            if layer + 1 < MLP_LAYERS {
                v.iter_mut().for_each(|y| *y = elu::reference(*y, 1.0));
            }
        }
        v
    }

    /// The attention scorer a([F_t; G]) at a stage: one score per pixel.
    fn score(&self, stage: &str, ft: &RefTensor, g: &RefTensor) -> Vec<f64> {
        let p = arch::scorer(stage);
        let y = elu(&self.conv(&p.conv1, &concat(ft, g), 1, true));
        let y = elu(&self.conv(&p.conv2, &y, 1, true));
        self.conv(&p.conv3, &y, 1, true).data
    }
}

/// What the aggregation needs beyond one stage's maps: the inputs (raw d_lq, cameras,
/// masks) and, with the transform, W_{t,n} of every ordered pair (shared by all scales).
struct Views<'a> {
    config: ModelConfig,
    p: &'a Params<'a>,
    inputs: &'a RefInputs<'a>,
    /// By global (target, source) view indices.
    filters: HashMap<(usize, usize), Vec<f64>>,
}

impl<'a> Views<'a> {
    fn new(config: &ModelConfig, p: &'a Params<'a>, inputs: &'a RefInputs<'a>) -> Views<'a> {
        let mut filters = HashMap::new();
        if config.has_transform() {
            for (t, n) in Self::pairs(inputs) {
                filters.insert((t, n), p.filter(&inputs.poses[t], &inputs.poses[n]));
            }
        }
        Views { config: *config, p, inputs, filters }
    }

    /// Every ordered pair (t, n), t ≠ n, of the same location, as global view indices.
    fn pairs(inputs: &RefInputs) -> Vec<(usize, usize)> {
        let v = inputs.views;
        (0..inputs.locations * v).flat_map(|t| (0..v).map(move |n| (t, t / v * v + n))).filter(|(t, n)| t != n).collect()
    }

    /// The stage's output x `[B·V, C, H_s, W_s]` aggregated across each location's views.
    fn aggregate(&self, stage: &Stage, x: &RefTensor) -> RefTensor {
        if self.config.aggregation == Aggregation::None {
            return x.clone();
        }
        let (c, hw) = (x.dims[1], x.dims[2] * x.dims[3]);
        let v = self.inputs.views;
        let mut out = Vec::with_capacity(x.data.len());
        for t in 0..x.dims[0] {
            let (loc, base) = (t / v, t / v * v);
            let ft = RefTensor::new(vec![1, c, x.dims[2], x.dims[3]], x.image(t).to_vec());
            // G_{t,n} and m_{t,n} of every other view n of the location.
            let others: Vec<(RefTensor, Vec<f64>)> = (base..base + v)
                .filter(|&n| n != t)
                .map(|n| {
                    let mask = (self.inputs.mask)(loc, stage.scale, t - base, n - base);
                    assert_eq!(mask.len(), hw, "reference: mask ({loc}, {}, {}, {}) length", stage.scale, t - base, n - base);
                    (self.neighbour(stage, x, t, n), mask)
                })
                .collect();
            let mut agg = vec![0.0; c * hw];
            match self.config.aggregation {
                Aggregation::Average => {
                    for (i, a) in agg.iter_mut().enumerate() {
                        let (sum, count) = others.iter().fold((ft.data[i], 1.0), |(s, k), (g, m)| (s + m[i % hw] * g.data[i], k + m[i % hw]));
                        *a = sum / count;
                    }
                }
                Aggregation::Attention => {
                    // Candidates {t} ∪ others, t first: scores and keep-masks as V blocks of H_s·W_s.
                    let mut scores = self.p.score(stage.name, &ft, &ft);
                    let mut keep = vec![1u32; hw];
                    for (g, m) in &others {
                        scores.extend(self.p.score(stage.name, &ft, g));
                        keep.extend(m.iter().map(|&m| u32::from(m != 0.0)));
                    }
                    let a = softmax_views::reference(&scores, &keep, v);
                    let maps = std::iter::once(&ft).chain(others.iter().map(|(g, _)| g));
                    for (k, g) in maps.enumerate() {
                        for (i, out) in agg.iter_mut().enumerate() {
                            *out += a[k * hw + i % hw] * g.data[i];
                        }
                    }
                }
                Aggregation::None => unreachable!(),
            }
            out.extend(agg);
        }
        RefTensor::new(x.dims.clone(), out)
    }

    /// G_{t,n} `[1, C, H_s, W_s]`: F_n warped into t, through the transform if enabled.
    fn neighbour(&self, stage: &Stage, x: &RefTensor, t: usize, n: usize) -> RefTensor {
        let (c, hs, ws) = (x.dims[1], x.dims[2], x.dims[3]);
        let (s, hw) = (stage.scale, hs * ws);
        let (full_hw, full_w) = (self.inputs.height * self.inputs.width, self.inputs.width);
        let geometry = PairGeometry { target: self.inputs.intrinsics[t], source: self.inputs.intrinsics[n], t_nt: warp::relative(&self.inputs.poses[n], &self.inputs.poses[t]) };
        let batch = warp::Batch { src: &x.data, idepth: &[], c, h: hs, w: ws };
        let (mut warped, mut point) = (vec![0.0; c * hw], vec![0.0; POINT_CHANNELS * hw]);
        for px in 0..hw {
            let (i, j) = (px / ws, px % ws);
            // The target's raw d_lq sub-sampled with stride 2^s.
            let d = self.inputs.features[t * INPUT_CHANNELS * full_hw + (i << s) * full_w + (j << s)];
            let (values, _, xn, _) = batch.pixel(&geometry, n, i, j, d, 0.5f64.powi(s as i32));
            for (ch, value) in values.into_iter().enumerate() {
                warped[ch * hw + px] = value;
            }
            for (k, value) in xn.into_iter().enumerate() {
                point[k * hw + px] = value;
            }
        }
        let warped = RefTensor::new(vec![1, c, hs, ws], warped);
        if !self.config.has_transform() {
            return warped;
        }
        let arch::ProjectionParams { p_in, p_out } = arch::projection(stage.name);
        let f = self.p.conv(&p_in, &warped, 1, true);
        let dims = dynamic_filter::FilterDims { n: 1, d: AGGREGATION_WIDTH, h: hs, w: ws };
        let y = dynamic_filter::Reference { dims, f: &f.data, x: &point, w: &self.filters[&(t, n)], b: None }.forward();
        self.p.conv(&p_out, &RefTensor::new(f.dims.clone(), y), 1, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::arch::Init;
    use crate::model::config::{Preset, Transform};
    use crate::ops::conv2d::{self, Conv2dParams, Conv2dShape};

    struct Lcg(u64);

    impl Lcg {
        /// Uniform in [-0.5, 0.5).
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        }
    }

    /// Seeded parameters of `config` at Kaiming-like scales; GN γ = 1 and β small, and the
    /// filter near the identity with a larger pose part than the real init, so that the
    /// transform visibly matters.
    fn test_params(config: &ModelConfig, seed: u64) -> RefParams {
        let mut rng = Lcg(seed);
        let mut params = RefParams::new();
        for spec in arch::parameters(config) {
            let len: usize = spec.dims.iter().product();
            let mut uniform = |scale: f64| (0..len).map(|_| 2.0 * scale * rng.next()).collect::<Vec<f64>>();
            let data = match spec.init {
                Init::Ones => vec![1.0; len],
                Init::Zeros => uniform(0.1),
                Init::KaimingUniform { fan_in } | Init::Bias { fan_in } => uniform(1.0 / (fan_in as f64).sqrt()),
                Init::ScaledKaimingUniform { fan_in, .. } => uniform(0.1 / (fan_in as f64).sqrt()),
                Init::IdentityFilter => {
                    let k = AGGREGATION_WIDTH + POINT_CHANNELS;
                    uniform(0.05).into_iter().enumerate().map(|(e, v)| v + f64::from(u8::from(e / k == e % k))).collect()
                }
            };
            params.insert(spec.name, RefTensor::new(spec.dims, data));
        }
        params
    }

    /// B locations × V views looking at a smooth surface 2.5–5 m away, from poses a few
    /// cm to dm apart with small yaws; a background patch (d = 0) in every view.
    struct Scene {
        locations: usize,
        views: usize,
        h: usize,
        w: usize,
        features: Vec<f64>,
        intrinsics: Vec<[f64; 4]>,
        poses: Vec<[[f64; 4]; 4]>,
    }

    fn scene(locations: usize, views: usize, h: usize, w: usize, seed: u64) -> Scene {
        let mut rng = Lcg(seed);
        let (mut features, mut intrinsics, mut poses) = (Vec::new(), Vec::new(), Vec::new());
        for b in 0..locations {
            for v in 0..views {
                let (yaw, k) = (0.04 * v as f64 - 0.03 * b as f64, v as f64);
                let (c, s) = (yaw.cos(), yaw.sin());
                poses.push([[c, 0.0, s, 0.12 * k + b as f64], [0.0, 1.0, 0.0, -0.03 * k], [-s, 0.0, c, 0.05 * k], [0.0, 0.0, 0.0, 1.0]]);
                intrinsics.push([0.8 * w as f64, 0.8 * w as f64 + k, (w as f64 - 1.0) / 2.0 + k, (h as f64 - 1.0) / 2.0]);
                for i in 0..h {
                    for j in 0..w {
                        let background = i < h / 6 && j < w / 5;
                        features.push(if background { 0.0 } else { 0.3 + 0.1 * (0.37 * j as f64 + 0.5 * k).sin() * (0.23 * i as f64).cos() });
                    }
                }
                features.extend((0..(INPUT_CHANNELS - 1) * h * w).map(|_| rng.next() + 0.5));
            }
        }
        Scene { locations, views, h, w, features, intrinsics, poses }
    }

    /// About 70% of the pixels visible, varying with (s, t, n).
    fn base_mask(s: u32, t: usize, n: usize, hw: usize) -> Vec<f64> {
        let key = (s as u64 * 16 + t as u64 * 4 + n as u64 + 1).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        let visible = |p: u64| (((p + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ key) >> 32) % 10 < 7;
        (0..hw as u64).map(|p| f64::from(u8::from(visible(p)))).collect()
    }

    fn run(config: ModelConfig, params: &RefParams, sc: &Scene, mask: &dyn Fn(usize, u32, usize, usize) -> Vec<f64>) -> RefOutputs {
        let inputs = RefInputs { locations: sc.locations, views: sc.views, height: sc.h, width: sc.w, features: &sc.features, intrinsics: &sc.intrinsics, poses: &sc.poses, mask };
        let start = std::time::Instant::now();
        let out = forward(&config, params, &inputs);
        eprintln!("{config}: {}×{} views of {}×{} in {:.2} s", sc.locations, sc.views, sc.h, sc.w, start.elapsed().as_secs_f64());
        assert!(out.delta.iter().chain(&out.idepth).all(|v| v.is_finite()), "{config}: non-finite output");
        out
    }

    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
    }

    fn config(aggregation: Aggregation, transform: Transform) -> ModelConfig {
        ModelConfig::new(Preset::Tiny, aggregation, transform)
    }

    const AGGREGATED: [(Aggregation, Transform); 4] =
        [(Aggregation::Average, Transform::Off), (Aggregation::Average, Transform::Literal), (Aggregation::Attention, Transform::Off), (Aggregation::Attention, Transform::Literal)];

    #[test]
    fn the_conv_loop_matches_the_ops_reference() {
        let mut rng = Lcg(7);
        for (x_dims, co, k, stride, bias) in [([2, 3, 7, 5], 4, 3, 2, true), ([1, 8, 6, 10], 3, 7, 1, false), ([1, 4, 6, 6], 5, 1, 2, true), ([1, 2, 2, 3], 2, 3, 2, false)] {
            let w_dims = [co, x_dims[1], k, k];
            let x = RefTensor::new(x_dims.to_vec(), (0..x_dims.iter().product()).map(|_| rng.next()).collect());
            let w = RefTensor::new(w_dims.to_vec(), (0..w_dims.iter().product()).map(|_| rng.next()).collect());
            let b: Vec<f64> = (0..co).map(|_| rng.next()).collect();
            let bias = bias.then_some(b.as_slice());
            let shape = Conv2dShape::new("test", &x_dims, &w_dims, Conv2dParams::same(k, stride)).unwrap();
            let got = conv2d(&x, &w, bias, stride);
            assert_eq!(got.dims, shape.y_dims());
            assert!(max_diff(&got.data, &conv2d::reference_forward(&shape, &x.data, &w.data, bias)) <= 1e-12, "{x_dims:?} k {k} stride {stride}");
        }
    }

    #[test]
    fn a_residual_block_matches_a_hand_computation() {
        // conv1 swaps the two channels, conv2 doubles them (centre taps only); one group
        // per channel, γ = 1, β = 0 except gn2's β = (0.5, −0.25).
        let x = [0.5, -1.0, 2.0, 0.0, 1.0, 3.0, -2.0, 0.25];
        let mut w1 = vec![0.0; 2 * 2 * 9];
        let mut w2 = w1.clone();
        (w1[9 + 4], w1[2 * 9 + 4]) = (1.0, 1.0);
        (w2[4], w2[3 * 9 + 4]) = (2.0, 2.0);
        let params: RefParams = [
            ("r.conv1.weight", vec![2, 2, 3, 3], w1),
            ("r.conv2.weight", vec![2, 2, 3, 3], w2),
            ("r.gn1.weight", vec![2], vec![1.0; 2]),
            ("r.gn1.bias", vec![2], vec![0.0; 2]),
            ("r.gn2.weight", vec![2], vec![1.0; 2]),
            ("r.gn2.bias", vec![2], vec![0.5, -0.25]),
        ]
        .into_iter()
        .map(|(name, dims, data)| (name.to_string(), RefTensor::new(dims, data)))
        .collect();
        let block = Block { path: ParamPath::root().pp("r"), kind: BlockKind::Residual, cin: 2, cout: 2, groups: 2 };
        let got = Params(&params).block(&block, &RefTensor::new(vec![1, 2, 2, 2], x.to_vec()));

        let eps = f64::from(group_norm::DEFAULT_EPS);
        let normalise = |v: &[f64]| -> Vec<f64> {
            let mean = v.iter().sum::<f64>() / 4.0;
            let var = v.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / 4.0;
            v.iter().map(|a| (a - mean) / (var + eps).sqrt()).collect()
        };
        let elu1 = |a: f64| if a > 0.0 { a } else { a.exp() - 1.0 };
        let mut want = Vec::new();
        for (c, beta) in [(0, 0.5), (1, -0.25)] {
            let hidden: Vec<f64> = normalise(&x[(1 - c) * 4..][..4]).into_iter().map(|a| 2.0 * elu1(a)).collect();
            want.extend(normalise(&hidden).iter().zip(&x[c * 4..][..4]).map(|(m, xi)| elu1(xi + m + beta)));
        }
        assert!(max_diff(&got.data, &want) < 1e-12, "{:?} != {want:?}", got.data);
    }

    #[test]
    fn the_test_scenes_views_overlap() {
        // Otherwise the aggregation tests below would compare mostly zero warps.
        let sc = scene(1, 3, 32, 48, 3);
        for (t, n) in [(0, 1), (1, 0), (0, 2), (2, 1)] {
            let g = PairGeometry { target: sc.intrinsics[t], source: sc.intrinsics[n], t_nt: warp::relative(&sc.poses[n], &sc.poses[t]) };
            let inside = (0..32 * 48)
                .filter(|&px| {
                    let (_, p, front) = g.project(px / 48, px % 48, sc.features[t * INPUT_CHANNELS * 32 * 48 + px], 1.0);
                    front && (0.0..=47.0).contains(&p[0]) && (0.0..=31.0).contains(&p[1])
                })
                .count();
            assert!(inside > 32 * 48 / 2, "pair ({t}, {n}): {inside} pixels land inside");
        }
    }

    #[test]
    fn one_view_aggregates_to_itself() {
        let params = test_params(&config(Aggregation::Attention, Transform::Literal), 1);
        let sc = scene(1, 1, 32, 48, 2);
        let mask = |_: usize, _: u32, _: usize, _: usize| -> Vec<f64> { panic!("no pairs with one view") };
        let base = run(config(Aggregation::None, Transform::Off), &params, &sc, &mask);
        assert!(base.idepth.iter().any(|&d| d > 0.0) && base.delta.iter().any(|&d| d != 0.0));
        for (aggregation, transform) in AGGREGATED {
            let out = run(config(aggregation, transform), &params, &sc, &mask);
            assert!(max_diff(&out.delta, &base.delta) <= 1e-12 && max_diff(&out.idepth, &base.idepth) <= 1e-12, "{aggregation} {transform}");
        }
    }

    #[test]
    fn permuting_the_views_of_a_location_permutes_the_outputs() {
        // Location 1 holds location 0's views in the order `perm` (view k = view perm[k]).
        let perm = [2, 0, 1];
        let one = scene(1, 3, 32, 48, 3);
        let (hw, per_view) = (32 * 48, INPUT_CHANNELS * 32 * 48);
        let mut sc = scene(1, 3, 32, 48, 3);
        sc.locations = 2;
        for &k in &perm {
            sc.features.extend_from_slice(&one.features[k * per_view..][..per_view]);
            sc.intrinsics.push(one.intrinsics[k]);
            sc.poses.push(one.poses[k]);
        }
        let mask = |b: usize, s: u32, t: usize, n: usize| {
            let hw = (32 >> s) * (48 >> s);
            if b == 0 { base_mask(s, t, n, hw) } else { base_mask(s, perm[t], perm[n], hw) }
        };
        let params = test_params(&config(Aggregation::Attention, Transform::Literal), 4);
        let none = run(config(Aggregation::None, Transform::Off), &params, &sc, &mask);
        let mut outputs = Vec::new();
        for (aggregation, transform) in [(Aggregation::Average, Transform::Literal), (Aggregation::Attention, Transform::Off), (Aggregation::Attention, Transform::Literal)] {
            let out = run(config(aggregation, transform), &params, &sc, &mask);
            assert!(max_diff(&out.delta, &none.delta) > 1e-2, "{aggregation} {transform}: the aggregation changes nothing");
            for (k, &from) in perm.iter().enumerate() {
                let (a, b) = (&out.delta[(3 + k) * hw..][..hw], &out.delta[from * hw..][..hw]);
                let scale = b.iter().fold(1e-3, |m: f64, v| m.max(v.abs()));
                assert!(max_diff(a, b) <= 1e-9 * scale, "{aggregation} {transform}: view {k} of location 1 is not view {from} of location 0");
            }
            outputs.push(out);
        }
        assert!(max_diff(&outputs[1].delta, &outputs[2].delta) > 1e-2, "the transform changes nothing");
    }

    #[test]
    fn a_neighbour_that_is_never_visible_changes_nothing() {
        // The third view is masked out of every pair it is the source of.
        let (h, w) = (48, 80);
        let three = scene(1, 3, h, w, 5);
        let hw = h * w;
        let mut two = scene(1, 3, h, w, 5);
        two.views = 2;
        two.features.truncate(2 * INPUT_CHANNELS * hw);
        two.intrinsics.truncate(2);
        two.poses.truncate(2);
        let mask = |_: usize, s: u32, t: usize, n: usize| {
            let hw = (h >> s) * (w >> s);
            if n == 2 { vec![0.0; hw] } else { base_mask(s, t, n, hw) }
        };
        let params = test_params(&config(Aggregation::Attention, Transform::Literal), 6);
        for (aggregation, transform) in [(Aggregation::Average, Transform::Literal), (Aggregation::Attention, Transform::Literal)] {
            let with = run(config(aggregation, transform), &params, &three, &mask);
            let without = run(config(aggregation, transform), &params, &two, &mask);
            assert!(max_diff(&with.delta[..2 * hw], &without.delta) <= 1e-12, "{aggregation} {transform}: delta");
            assert!(max_diff(&with.idepth[..2 * hw], &without.idepth) <= 1e-12, "{aggregation} {transform}: idepth");
        }
    }
}

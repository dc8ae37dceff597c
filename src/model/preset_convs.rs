//! Every convolution of one forward pass of the network at a preset's sizes, derived from
//! MODEL.md's tables: the single list that the preset checks
//! (`conv2d::PRESET_SHAPES` is tested against it), `mvrefine bench convs` and
//! `cargo bench --bench convs` use.
//!
//! Batch of each conv, for one location of `views` views (4 in the paper) forwarded
//! together:
//! - encoder, decoder and output convs run per view: N = views;
//! - the attention scorer `a` runs once per target t and source n ∈ {t} ∪ others
//!   (`E_{t,n} = a([F_t; G_{t,n}])` for the views·(views − 1) ordered pairs t ≠ n, and
//!   `E_{t,t} = a([F_t; F_t])` for each view), its first conv split by input channels:
//!   the target's half once per view (N = views), the candidate's half and the later
//!   layers over all candidates (N = views², 16; model::aggregation);
//! - the feature transform runs on the warped maps `F_{t←n}` of the ordered pairs t ≠ n
//!   only (`G_{t,t} = F_t`), as the fused mode evaluates it (model::transform): up to 64
//!   channels one dynamic filter per candidate group, a 1×1 conv of `views` groups
//!   (N = views − 1); wider, P_in and P_out (N = views·(views − 1), 12) around the
//!   dynamic filter of the 32-channel maps.
//!
//! The full model is counted: attention aggregation with the fused feature transform, at
//! the five aggregated scales S0..S3 and E, each conv as the network runs it. Order: the
//! encoder (S0, S1, S2, S3, E), the aggregation of each scale (S0..S3, E), the decoder
//! (U3..U0) and the output layers.

use super::arch::{AGGREGATION_WIDTH, POINT_CHANNELS};
use super::config::Preset;
use super::transform::FUSED_MAX_CHANNELS;
use crate::error::Result;
use crate::ops::conv2d::{Conv2dParams, Conv2dShape};

/// Views of one location in the paper's batches.
pub const VIEWS: usize = 4;

/// One conv layer of the forward pass, at its batch.
#[derive(Clone, Debug, PartialEq)]
pub struct PresetConv {
    /// Where it sits, e.g. `S1.res2.conv1`, `agg.S0.scorer.conv3x3`, `U3.up.shortcut1x1`.
    pub layer: String,
    pub shape: Conv2dShape,
    pub bias: bool,
}

/// Input channels of the network (MODEL.md: d_lq, r, g, b, nx, ny, nz, area).
const INPUT_CHANNELS: usize = 8;

/// Every conv of one forward of `views` views at `preset`'s sizes, in network order,
/// each layer once (see the module's doc for the batches).
pub fn forward_convs(preset: Preset, views: usize) -> Result<Vec<PresetConv>> {
    let mut out = Vec::new();
    let mut add = |layer: String, n: usize, groups: usize, ci: usize, co: usize, k: usize, stride: usize, hw: (usize, usize), bias: bool| push(&mut out, layer, n, groups, ci, co, k, stride, hw, bias);
    let c = |width: usize| width / preset.width_divisor();
    let mut hw = preset.image_size();
    let residual = |add: &mut dyn FnMut(String, usize, usize, usize, usize, usize, usize, (usize, usize), bool) -> Result<()>, name: String, ch: usize, hw| {
        add(format!("{name}.conv1"), views, 1, ch, ch, 3, 1, hw, false)?;
        add(format!("{name}.conv2"), views, 1, ch, ch, 3, 1, hw, false)
    };

    // Encoder: Projection(k, s, ci→co), then its Residuals; (name, channels, size) per scale.
    let mut scales = Vec::new();
    let mut ci = INPUT_CHANNELS;
    for (name, k, s, co, residuals) in [("S0", 7, 1, c(16), 1), ("S1", 3, 2, c(32), 2), ("S2", 3, 2, c(64), 2), ("S3", 3, 2, c(128), 2), ("E", 3, 2, c(256), 5)] {
        add(format!("{name}.proj.conv{k}x{k}/s{s}"), views, 1, ci, co, k, s, hw, false)?;
        let out_hw = (hw.0 / s, hw.1 / s);
        add(format!("{name}.proj.conv3x3"), views, 1, co, co, 3, 1, out_hw, false)?;
        add(format!("{name}.proj.shortcut1x1/s{s}"), views, 1, ci, co, 1, s, hw, false)?;
        hw = out_hw;
        for r in 1..=residuals {
            residual(&mut add, format!("{name}.res{r}"), co, hw)?;
        }
        scales.push((name, co, hw));
        ci = co;
    }

    // Aggregation at every scale (none of one view): the scorer of [F_t; G_{t,n}] (its
    // first conv in halves), the feature transform of the ordered pairs' warped maps.
    if views > 1 {
        let (scored, pairs, groups) = (views * views, views * (views - 1), views - 1);
        let (a, x) = (AGGREGATION_WIDTH, POINT_CHANNELS);
        for &(name, ch, hw) in &scales {
            let layer = |l: &str| format!("agg.{name}.{l}");
            add(layer("scorer.conv3x3_target"), views, 1, ch, a, 3, 1, hw, true)?;
            add(layer("scorer.conv3x3_candidates"), scored, 1, ch, a, 3, 1, hw, false)?;
            add(layer("scorer.conv1x1a"), scored, 1, a, a, 1, 1, hw, true)?;
            add(layer("scorer.conv1x1b"), scored, 1, a, 1, 1, 1, hw, true)?;
            if ch <= FUSED_MAX_CHANNELS {
                add(layer("ft.filter"), groups, views, views * (ch + x), views * ch, 1, 1, hw, true)?;
            } else {
                add(layer("ft.P_in"), pairs, 1, ch, a, 1, 1, hw, true)?;
                add(layer("ft.filter"), groups, views, views * (a + x), views * a, 1, 1, hw, false)?;
                add(layer("ft.P_out"), pairs, 1, a, ch, 1, 1, hw, true)?;
            }
        }
    }

    // Decoder: UpProjection(ci→co) (3x3 to 4·co, pixel shuffle, 3x3; shortcut 1x1 to
    // 4·co), then the concatenation with the aggregated skip.
    for (name, co, skip) in [("U3", c(256), 3), ("U2", c(128), 2), ("U1", c(64), 1), ("U0", c(32), 0)] {
        add(format!("{name}.up.conv3x3"), views, 1, ci, 4 * co, 3, 1, hw, false)?;
        let up = (2 * hw.0, 2 * hw.1);
        add(format!("{name}.up.conv3x3_post"), views, 1, co, co, 3, 1, up, false)?;
        add(format!("{name}.up.shortcut1x1"), views, 1, ci, 4 * co, 1, 1, hw, false)?;
        hw = up;
        ci = co + scales[skip].1;
    }
    for r in 1..=2 {
        residual(&mut add, format!("out.res{r}"), ci, hw)?;
    }
    add("out.conv3x3".into(), views, 1, ci, 1, 3, 1, hw, true)?;
    Ok(out)
}

/// Adds a conv of `groups` groups to `out` (`same` padding for its k and stride), unless
/// its batch `n` is 0.
#[allow(clippy::too_many_arguments)]
fn push(out: &mut Vec<PresetConv>, layer: String, n: usize, groups: usize, ci: usize, co: usize, k: usize, stride: usize, (h, w): (usize, usize), bias: bool) -> Result<()> {
    if n > 0 {
        let params = Conv2dParams { groups, ..Conv2dParams::same(k, stride) };
        let shape = Conv2dShape::new("preset conv", &[n, ci, h, w], &[co, ci / groups, k, k], params)?;
        out.push(PresetConv { layer, shape, bias });
    }
    Ok(())
}

/// The distinct convs of a list: (shape, bias where `by_bias`, else whether any has
/// one), the layers of each in order, and how many there are.
pub fn distinct(convs: &[PresetConv], by_bias: bool) -> Vec<(PresetConv, Vec<String>)> {
    let mut out: Vec<(PresetConv, Vec<String>)> = Vec::new();
    for conv in convs {
        match out.iter_mut().find(|(d, _)| d.shape == conv.shape && (!by_bias || d.bias == conv.bias)) {
            Some((d, layers)) => {
                d.bias |= conv.bias;
                layers.push(conv.layer.clone());
            }
            None => out.push((conv.clone(), vec![conv.layer.clone()])),
        }
    }
    out
}

/// Layer names shortened for a table: those that differ only in the number after
/// `res` become one, e.g. `E.res1-5.conv1`.
pub fn layer_summary(layers: &[String]) -> String {
    let mut groups: Vec<(String, String, Vec<usize>)> = Vec::new();
    for layer in layers {
        let split = layer.find(".res").map(|i| i + 4).and_then(|start| {
            let digits = layer[start..].chars().take_while(char::is_ascii_digit).count();
            let index = layer[start..start + digits].parse().ok()?;
            Some((layer[..start].to_string(), layer[start + digits..].to_string(), index))
        });
        match split {
            Some((head, tail, index)) => match groups.iter_mut().find(|(h, t, _)| *h == head && *t == tail) {
                Some(g) => g.2.push(index),
                None => groups.push((head, tail, vec![index])),
            },
            None => groups.push((layer.clone(), String::new(), Vec::new())),
        }
    }
    let names: Vec<String> = groups
        .into_iter()
        .map(|(head, tail, indices)| match indices.as_slice() {
            [] => head,
            [one] => format!("{head}{one}{tail}"),
            [first, .., last] if indices.windows(2).all(|w| w[1] == w[0] + 1) => format!("{head}{first}-{last}{tail}"),
            _ => format!("{head}{}{tail}", indices.iter().map(usize::to_string).collect::<Vec<_>>().join(",")),
        })
        .collect();
    names.join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::conv2d;

    fn gflop(convs: &[PresetConv]) -> f64 {
        convs.iter().map(|c| 2.0 * c.shape.macs()).sum::<f64>() * 1e-9
    }

    #[test]
    fn the_paper_preset_costs_what_model_md_says() {
        let convs = forward_convs(Preset::Paper, VIEWS).unwrap();
        // Encoder 3 + 2 (S0) + 3 + 4 ×3 (S1..S3) + 3 + 10 (E), aggregation 5 × 4 (the
        // scorer) + 3 × 1 + 2 × 3 (the transform: fused up to 64 channels, literal at S3
        // and E), decoder 4 × 3, output 4 + 1.
        assert_eq!(convs.len(), 5 + 3 * 7 + 13 + 29 + 12 + 5);
        let per_view: Vec<PresetConv> = convs.iter().filter(|c| !c.layer.starts_with("agg.")).cloned().collect();
        assert!(per_view.iter().all(|c| c.shape.n == VIEWS));
        // MODEL.md: about 16.6 GFLOP per view, convolutions only (the per-view network).
        let g = gflop(&per_view) / VIEWS as f64;
        assert!((g - 16.6).abs() < 0.1, "{g} GFLOP per view");
        let batch = |layer: &str| convs.iter().find(|c| c.layer == layer).map(|c| c.shape.n);
        assert_eq!((batch("agg.S0.scorer.conv3x3_target"), batch("agg.S0.scorer.conv3x3_candidates")), (Some(4), Some(16)));
        assert_eq!((batch("agg.S2.ft.filter"), batch("agg.E.ft.P_out")), (Some(3), Some(12)));
        let filter = convs.iter().find(|c| c.layer == "agg.S0.ft.filter").unwrap().shape;
        assert_eq!((filter.c_in, filter.c_out, filter.params.groups), (4 * 20, 4 * 16, 4), "[F_t←n; x_n] of 4 targets, one group each");
        assert_eq!(forward_convs(Preset::Tiny, 1).unwrap().iter().filter(|c| c.layer.starts_with("agg.")).count(), 0);
    }

    #[test]
    fn layer_names_are_summarised() {
        let names: Vec<String> = ["E.proj.conv3x3", "E.res1.conv1", "E.res2.conv1", "E.res3.conv1", "E.res1.conv2", "S1.res2.conv2"].map(String::from).into();
        assert_eq!(layer_summary(&names), "E.proj.conv3x3 E.res1-3.conv1 E.res1.conv2 S1.res2.conv2");
        assert_eq!("small".parse::<Preset>().ok(), Some(Preset::Small));
        assert!("huge".parse::<Preset>().is_err());
    }

    /// Re-derives `ops::conv2d::checks::PRESET_SHAPES` (kernel-test's conv rows at the
    /// presets' shapes); `MVREFINE_PRINT_SHAPES=1` prints it as the table's source.
    #[cfg(feature = "dev")]
    #[test]
    fn shapes_cover_the_presets() {
        let mut derived: Vec<([usize; 11], Vec<(String, Vec<String>)>)> = Vec::new();
        for preset in Preset::ALL {
            for c in forward_convs(preset, 4).unwrap() {
                let (s, p) = (c.shape, c.shape.params);
                let conv = [1, s.c_in, s.h, s.w, s.c_out, s.kh, p.stride, p.padding, p.dilation, p.groups, c.bias as usize];
                // Shapes equal but for the bias are one entry, with a bias if any has one.
                let at = match derived.iter().position(|(d, _)| d[..10] == conv[..10]) {
                    Some(i) => {
                        derived[i].0[10] |= conv[10];
                        i
                    }
                    None => {
                        derived.push((conv, Vec::new()));
                        derived.len() - 1
                    }
                };
                let names = &mut derived[at].1;
                match names.iter_mut().find(|(p, _)| *p == preset.name()) {
                    Some((_, layers)) => layers.push(c.layer),
                    None => names.push((preset.name().to_string(), vec![c.layer])),
                }
            }
        }
        if std::env::var_os("MVREFINE_PRINT_SHAPES").is_some() {
            for (d, names) in &derived {
                let who: Vec<String> = names.iter().map(|(p, layers)| format!("{p}: {}", layer_summary(layers))).collect();
                println!("SHAPE     &{d:?}, // {}", who.join("; "));
            }
        }
        let derived: Vec<[usize; 11]> = derived.into_iter().map(|(d, _)| d).collect();
        let mut table: Vec<Vec<usize>> = crate::ops::conv2d::checks::PRESET_SHAPES.iter().map(|s| s.to_vec()).collect();
        let mut derived: Vec<Vec<usize>> = derived.iter().map(|d| d.to_vec()).collect();
        table.sort();
        derived.sort();
        assert_eq!(table, derived, "PRESET_SHAPES differs from the convs of MODEL.md's presets");
    }

    /// The paper preset's convs of one forward, whose plans ops::conv2d's tests check.
    fn paper() -> Vec<Conv2dShape> {
        forward_convs(Preset::Paper, VIEWS).unwrap().iter().map(|c| c.shape).collect()
    }

    #[test]
    fn forward_variants_are_usable_at_every_subgroup_size() {
        let presets: Vec<Conv2dShape> = Preset::ALL.iter().flat_map(|&p| forward_convs(p, VIEWS).unwrap()).map(|c| c.shape).collect();
        conv2d::tests::forward_variants_are_usable_at_every_subgroup_size(&presets);
    }

    #[test]
    fn paper_convs_to_one_channel_take_the_to_one_kernel_forward() {
        conv2d::tests::paper_convs_to_one_channel_take_the_to_one_kernel_forward(&paper());
    }

    #[test]
    fn stride_1_pointwise_grad_weights_run_over_flattened_images() {
        conv2d::tests::stride_1_pointwise_grad_weights_run_over_flattened_images(&paper());
    }

    #[test]
    fn paper_pointwise_convs_take_the_1x1_kernel_where_it_reads_them() {
        conv2d::tests::paper_pointwise_convs_take_the_1x1_kernel_where_it_reads_them(&paper());
    }

    #[test]
    fn paper_3x3_convs_take_winograd_where_it_pays_and_fits() {
        conv2d::tests::paper_3x3_convs_take_winograd_where_it_pays_and_fits(&paper());
    }

    #[test]
    fn paper_grad_weights_take_winograd_where_it_pays() {
        conv2d::tests::paper_grad_weights_take_winograd_where_it_pays(&paper());
    }

    #[test]
    fn preset_plans_record_the_kernels_recorded_before_the_split() {
        let mut convs = Vec::new();
        for preset in Preset::ALL {
            for (conv, _) in distinct(&forward_convs(preset, VIEWS).unwrap(), true) {
                convs.push((preset.to_string(), conv.shape, conv.bias));
            }
        }
        conv2d::tests::preset_plans_record_the_kernels_recorded_before_the_split(&convs);
    }
}

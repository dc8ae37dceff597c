//! `mvrefine bench convs`: every conv of one 4-view forward of a preset
//! ([`crate::model::preset_convs::forward_convs`]) timed per distinct shape and pass (forward, grad
//! input, grad weight), the medians of the categories the speed targets name (met or
//! not), then the whole set back to back in one submission, and what creating the
//! pipelines cost. `cargo bench --bench convs` runs the same cases.
//!
//! GFLOP counts 2 flops per multiply-add ([`Conv2dShape::macs`], the same for each of
//! the three passes). Bias adds are not counted: the forward adds its bias in the same
//! kernel; the bias gradient (a separate kernel, `N·C_out·ho·wo` adds) is not a row of
//! its own and is not folded into grad weight, but runs inside the whole backward set
//! (its time counted, its adds not). Convs that run as Winograd (`conv2d_winograd_*`
//! kernels) do fewer multiply-adds than they are counted for: their rates are effective
//! (the direct conv's flops over the time), as the header line says.

use super::harness::bench::{input_tensor, time_runs, RecordRun, Timing, Work};
use crate::error::{Error, Result};
use crate::ops::conv2d::{self, Conv2dParams, Conv2dShape, DeviceClass};
use crate::model::preset_convs::{distinct, forward_convs, layer_summary, PresetConv, VIEWS};
use crate::model::Preset;
use crate::tensor::{DType, Tensor};
use crate::vk::{Context, DeviceInfo};
use std::collections::HashMap;

pub use crate::ops::conv2d::checks::prepare;
pub use crate::ops::conv2d::Pass;

impl Pass {
    /// `all`, or a comma-separated list of `forward`, `grad-input`, `grad-weight`.
    pub fn parse_list(s: &str) -> Result<Vec<Pass>> {
        if s.trim() == "all" {
            return Ok(Pass::ALL.to_vec());
        }
        let mut passes = Vec::new();
        for name in s.split(',').map(str::trim) {
            let pass = Pass::ALL.into_iter().find(|p| p.name() == name).ok_or_else(|| {
                Error::InvalidArgument(format!("--pass {s:?}: `{name}` is not one of forward, grad-input, grad-weight (or all)"))
            })?;
            if !passes.contains(&pass) {
                passes.push(pass);
            }
        }
        Ok(passes)
    }
}

/// Tensors shared by every conv that needs the same dims: inputs (filled once) or
/// outputs (consecutive convs writing one output are ordered by its barriers, as the
/// layers of a real forward are by their data).
struct Pool<'c> {
    ctx: &'c Context,
    filled: bool,
    tensors: HashMap<Vec<usize>, Tensor>,
}

impl<'c> Pool<'c> {
    fn new(ctx: &'c Context, filled: bool) -> Self {
        Pool { ctx, filled, tensors: HashMap::new() }
    }

    fn get(&mut self, dims: &[usize]) -> Result<Tensor> {
        if let Some(t) = self.tensors.get(dims) {
            return Ok(t.clone());
        }
        let t = if self.filled { input_tensor(self.ctx, dims)? } else { self.ctx.tensor(dims, DType::F32)? };
        self.tensors.insert(dims.to_vec(), t.clone());
        Ok(t)
    }
}

/// Every conv of `convs`, forward, back to back in one recorder: inputs shared by dims,
/// a weight (and bias) per conv, outputs shared by dims.
pub fn prepare_forward_set(ctx: &Context, convs: &[PresetConv]) -> Result<(Work, RecordRun)> {
    let (mut inputs, mut outputs) = (Pool::new(ctx, true), Pool::new(ctx, false));
    let mut ops: Vec<(Tensor, Tensor, Option<Tensor>, Tensor, Conv2dParams)> = Vec::new();
    for conv in convs {
        let s = conv.shape;
        let bias = if conv.bias { Some(input_tensor(ctx, &[s.c_out])?) } else { None };
        ops.push((inputs.get(&s.x_dims())?, input_tensor(ctx, &s.weight_dims())?, bias, outputs.get(&s.y_dims())?, s.params));
    }
    let flops = convs.iter().map(|c| 2.0 * c.shape.macs()).sum();
    let run: RecordRun = Box::new(move |rec| ops.iter().try_for_each(|(x, w, b, y, p)| conv2d::forward_into(rec, x, w, b.as_ref(), *p, y)));
    Ok((Work::Flops(flops), run))
}

/// The backward of every conv of `convs` (grad input, grad weight and, where the conv
/// has a bias, grad bias) back to back in one recorder; flops of grad input and grad
/// weight only.
pub fn prepare_backward_set(ctx: &Context, convs: &[PresetConv]) -> Result<(Work, RecordRun)> {
    let (mut inputs, mut outputs) = (Pool::new(ctx, true), Pool::new(ctx, false));
    struct Grads {
        x: Tensor,
        dy: Tensor,
        weight: Tensor,
        dx: Tensor,
        dweight: Tensor,
        dbias: Option<Tensor>,
        params: Conv2dParams,
    }
    let mut ops = Vec::new();
    for conv in convs {
        let s = conv.shape;
        let dbias = if conv.bias { Some(ctx.tensor(&[s.c_out], DType::F32)?) } else { None };
        let (x, dy, weight) = (inputs.get(&s.x_dims())?, inputs.get(&s.y_dims())?, input_tensor(ctx, &s.weight_dims())?);
        let (dx, dweight) = (outputs.get(&s.x_dims())?, ctx.tensor(&s.weight_dims(), DType::F32)?);
        ops.push(Grads { x, dy, weight, dx, dweight, dbias, params: s.params });
    }
    let flops = convs.iter().map(|c| 4.0 * c.shape.macs()).sum();
    let run: RecordRun = Box::new(move |rec| {
        for g in &ops {
            conv2d::grad_input_into(rec, &g.dy, &g.weight, g.params, &g.dx)?;
            conv2d::grad_weight_into(rec, &g.x, &g.dy, g.params, &g.dweight)?;
            if let Some(dbias) = &g.dbias {
                conv2d::grad_bias_into(rec, &g.dy, dbias)?;
            }
        }
        Ok(())
    });
    Ok((Work::Flops(flops), run))
}

/// The groups of convs the speed targets of issue 3 name, in the order `mvrefine bench
/// convs` prints them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Category {
    ThreeByThree,
    Pointwise,
    SevenBySeven,
    Strided,
    ToOne,
    Other,
}

impl Category {
    const ALL: [Category; 6] =
        [Category::ThreeByThree, Category::Pointwise, Category::SevenBySeven, Category::Strided, Category::ToOne, Category::Other];

    fn of(s: &Conv2dShape) -> Category {
        let stride = s.params.stride;
        if s.c_out == 1 {
            Category::ToOne
        } else if stride == 2 {
            Category::Strided
        } else if stride == 1 && s.kh == 3 && s.c_in >= 16 && s.c_out >= 16 {
            Category::ThreeByThree
        } else if stride == 1 && s.kh == 1 {
            Category::Pointwise
        } else if s.kh == 7 {
            Category::SevenBySeven
        } else {
            Category::Other
        }
    }

    fn name(self) -> &'static str {
        match self {
            Category::ThreeByThree => "3×3 stride 1, C ≥ 16",
            Category::Pointwise => "1×1 stride 1",
            Category::SevenBySeven => "7×7",
            Category::Strided => "stride 2",
            Category::ToOne => "to one channel",
            Category::Other => "other",
        }
    }

    /// GFLOP/s the targets ask for, in `Pass` order (forward, grad input, grad weight; lavapipe, 2
    /// threads), if any.
    fn targets(self) -> Option<[f64; 3]> {
        match self {
            Category::ThreeByThree => Some([40.0, 30.0, 25.0]),
            Category::Pointwise | Category::SevenBySeven | Category::Strided => Some([20.0; 3]),
            Category::ToOne | Category::Other => None,
        }
    }
}

fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    if v.len() % 2 == 1 { v[v.len() / 2] } else { 0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2]) }
}

/// Lines of the category table: per category the distinct convs, each pass's median
/// GFLOP/s over them, and the targets with whether each is met. `rates[pass][category]`:
/// the distinct convs' GFLOP/s.
fn category_lines(passes: &[Pass], rates: &[Vec<Vec<f64>>]) -> Vec<String> {
    let mut lines = vec![format!(
        "{:<22} {:>5} {}  targets",
        "category",
        "convs",
        passes.iter().map(|p| format!("{:>11}", p.name())).collect::<Vec<_>>().join(" ")
    )];
    for category in Category::ALL {
        let c = category as usize;
        let Some(count) = rates.first().map(|r| r[c].len()).filter(|&n| n > 0) else { continue };
        let medians: Vec<f64> = rates.iter().map(|r| median(&r[c])).collect();
        let cells: Vec<String> = medians.iter().map(|m| format!("{m:>11.2}")).collect();
        let verdict = match category.targets() {
            None => "none".to_string(),
            Some(t) => passes
                .iter()
                .zip(&medians)
                .map(|(&p, m)| {
                    let target = t[p as usize];
                    format!("{} ≥ {target}: {}", p.name(), if *m >= target { "met" } else { "not met" })
                })
                .collect::<Vec<_>>()
                .join(", "),
        };
        lines.push(format!("{:<22} {count:>5} {}  {verdict}", category.name(), cells.join(" ")));
    }
    lines
}

/// `N×C_in×H×W → C_out, k, stride`.
pub fn shape_label(s: &Conv2dShape) -> String {
    format!("{}×{}×{}×{} → {}, k{}, s{}", s.n, s.c_in, s.h, s.w, s.c_out, s.kh, s.params.stride)
}

/// The plan of each distinct conv of `preset`'s forward, per pass, on the device of
/// `info`: which kernels each layer runs (`mvrefine bench convs --plans`).
pub fn plan_lines(info: &DeviceInfo, preset: Preset, passes: &[Pass]) -> Result<Vec<String>> {
    let convs = forward_convs(preset, VIEWS)?;
    let mut lines = vec![format!("plans of preset {preset}, {VIEWS} views, on {}: {}", info.name, DeviceClass::of(info))];
    for &pass in passes {
        let cases = distinct(&convs, pass == Pass::Forward);
        lines.push(format!("\n{} ({} distinct convs)", pass.name(), cases.len()));
        for (conv, layers) in &cases {
            let plan = conv2d::plan_for(info, &conv.shape, pass, conv.bias)?;
            lines.push(format!("{:>5} {:<28} {}", layers.len(), shape_label(&conv.shape), layer_summary(layers)));
            lines.push(format!("      {plan}"));
        }
    }
    Ok(lines)
}

/// What `mvrefine bench convs` runs.
#[derive(Clone, Debug)]
pub struct Options {
    pub preset: Preset,
    /// Timed runs per case (after the first run).
    pub runs: usize,
    pub passes: Vec<Pass>,
    /// Only the startup figure: the whole sets' first runs and one timed run each, no
    /// per-case table.
    pub startup_only: bool,
    /// Seconds that creating the context took, for the startup figure.
    pub context_seconds: f64,
}

/// The per-pass tables, the totals, the startup figure and the whole sets, each line
/// through `print`; `progress(done, total, case)` before each case.
pub fn report(ctx: &Context, opts: &Options, progress: &mut dyn FnMut(usize, usize, &str), print: &mut dyn FnMut(&str)) -> Result<()> {
    let convs = forward_convs(opts.preset, VIEWS)?;
    let runs = if opts.startup_only { 1 } else { opts.runs.max(1) };
    let forward_gflop: f64 = convs.iter().map(|c| 2e-9 * c.shape.macs()).sum();
    let with_bias = convs.iter().filter(|c| c.bias).count();
    let groups: Vec<(Pass, Vec<(PresetConv, Vec<String>)>)> = opts.passes.iter().map(|&p| (p, distinct(&convs, p == Pass::Forward))).collect();
    let backward = opts.passes.iter().any(|&p| p != Pass::Forward);
    let set_count = usize::from(opts.passes.contains(&Pass::Forward)) + usize::from(backward);
    let total = if opts.startup_only { 0 } else { groups.iter().map(|(_, cases)| cases.len()).sum::<usize>() } + set_count;
    print(&format!(
        "{}; preset {}, {VIEWS} views: {} convs ({with_bias} with bias), {forward_gflop:.2} GFLOP per forward \
         (a direct conv's; Winograd rows' rates are effective); median of {runs} runs (record, submit, wait)",
        crate::dev::harness::bench::BenchDevice::of(ctx.info()).header(),
        opts.preset,
        convs.len()
    ));
    let before = ctx.pipeline_stats();
    // First and median runs summed over what was timed: (whole, host's part).
    let (mut first, mut median, mut done) = ((0.0, 0.0), (0.0, 0.0), 0);
    let add = |sum: &mut (f64, f64), whole: f64, host: f64| *sum = (sum.0 + whole, sum.1 + host);
    // Per pass, per category, the distinct convs' GFLOP/s.
    let mut rates: Vec<Vec<Vec<f64>>> = Vec::new();
    if !opts.startup_only {
        for (pass, cases) in &groups {
            let mut pass_rates = vec![Vec::new(); Category::ALL.len()];
            print(&format!("\n{} ({} distinct convs)", pass.name(), cases.len()));
            print(&format!("{:>5} {:<28} {:>8} {:>10} {:>9}  {:<26} layers", "count", "shape", "GFLOP", "median ms", "GFLOP/s", "kernel"));
            let (mut pass_gflop, mut pass_seconds) = (0.0, 0.0);
            for (conv, layers) in cases {
                progress(done, total, &format!("{} {}", pass.name(), shape_label(&conv.shape)));
                done += 1;
                let (_, mut run) = prepare(ctx, conv.shape, conv.bias, *pass)?;
                let t = time_runs(ctx, runs, &mut run)?;
                let (gflop, count) = (2e-9 * conv.shape.macs(), layers.len() as f64);
                add(&mut first, t.first_seconds, t.first_host_seconds);
                add(&mut median, t.median_seconds, t.median_host_seconds);
                (pass_gflop, pass_seconds) = (pass_gflop + count * gflop, pass_seconds + count * t.median_seconds);
                pass_rates[Category::of(&conv.shape) as usize].push(gflop / t.median_seconds);
                print(&format!(
                    "{:>5} {:<28} {gflop:>8.3} {:>10.3} {:>9.2}  {:<26} {}",
                    layers.len(),
                    shape_label(&conv.shape),
                    t.median_seconds * 1e3,
                    gflop / t.median_seconds,
                    t.kernels.join(" "),
                    layer_summary(layers)
                ));
            }
            print(&format!(
                "total {}: {pass_gflop:.2} GFLOP in {} convs, Σ count × median = {:.1} ms: {:.2} GFLOP/s",
                pass.name(),
                convs.len(),
                pass_seconds * 1e3,
                pass_gflop / pass_seconds
            ));
            rates.push(pass_rates);
        }
        print("\nby category (medians of the distinct convs' GFLOP/s; targets: issue 3's, set for the paper preset on lavapipe):");
        for line in category_lines(&opts.passes, &rates) {
            print(&line);
        }
    }
    let mut whole = |name: &str, prepared: (Work, RecordRun), what: String, print: &mut dyn FnMut(&str)| -> Result<Timing> {
        progress(done, total, name);
        done += 1;
        let (Work::Flops(flops) | Work::Bytes(flops), mut run) = prepared;
        let t = time_runs(ctx, runs, &mut run)?;
        print(&format!(
            "whole {name} set: {what}, {} dispatches in one submission, {:.2} GFLOP, median {:.1} ms (first run {:.1} ms): {:.2} GFLOP/s effective",
            t.dispatches,
            flops * 1e-9,
            t.median_seconds * 1e3,
            t.first_seconds * 1e3,
            flops * 1e-9 / t.median_seconds
        ));
        Ok(t)
    };
    let mut sets = |print: &mut dyn FnMut(&str)| -> Result<Vec<Timing>> {
        let mut timings = Vec::new();
        if opts.passes.contains(&Pass::Forward) {
            timings.push(whole("forward", prepare_forward_set(ctx, &convs)?, format!("{} convs", convs.len()), print)?);
        }
        if backward {
            let what = format!("{} × (grad input + grad weight) + {with_bias} grad bias (its adds not counted)", convs.len());
            timings.push(whole("backward", prepare_backward_set(ctx, &convs)?, what, print)?);
        }
        Ok(timings)
    };
    // Startup alone times the whole sets, each recorded into one submission as the
    // network records its convs: lavapipe compiles on its queue's thread while the host
    // goes on specializing and recording (warm_up.rs).
    let startup_sets = if opts.startup_only { sets(print)? } else { Vec::new() };
    for t in &startup_sets {
        add(&mut first, t.first_seconds, t.first_host_seconds);
        add(&mut median, t.median_seconds, t.median_host_seconds);
    }
    let after = ctx.pipeline_stats();
    print(&format!(
        "\nstartup ({}): context {:.2} s; {}pipelines: {} created in {:.2} s (vkCreateComputePipelines{}; cache {}); first runs {:.2} s (including the compiles), median runs {:.2} s, startup overhead {:.2} s; \
         of the runs the host's part (recording, waiting for pipelines, submitting): first {:.2} s, median {:.2} s",
        if opts.startup_only { "the whole sets, each in one submission" } else { "case by case" },
        opts.context_seconds,
        match after.specialized - before.specialized {
            _ if !after.specializing => "kernels specialized by the driver (MVREFINE_SPECIALIZE=1: ahead); ".to_string(),
            n => format!(
                "{n} kernels specialized in {:.2} s ({} from the cache); ",
                after.specialization_seconds - before.specialization_seconds,
                after.specialized_from_cache - before.specialized_from_cache
            ),
        },
        after.created - before.created,
        after.creation_seconds - before.creation_seconds,
        match after.worker_threads {
            0 => String::new(),
            n => format!(", summed over {n} worker threads"),
        },
        match (&after.cache_file, after.loaded_bytes) {
            (None, _) => "off".to_string(),
            (Some(_), 0) => "empty at start".to_string(),
            (Some(_), bytes) => format!("{bytes} bytes loaded"),
        },
        first.0,
        median.0,
        first.0 - median.0,
        first.1,
        median.1
    ));
    if !opts.startup_only {
        sets(print)?;
    }
    progress(total, total, "done");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{category_lines, median, Category, Pass};
    use crate::model::preset_convs::{forward_convs, VIEWS};
    use crate::model::Preset;

    #[test]
    fn the_paper_convs_fall_into_the_target_categories() {
        let convs = forward_convs(Preset::Paper, VIEWS).unwrap();
        let count = |category| convs.iter().filter(|c| Category::of(&c.shape) == category).count();
        assert_eq!(count(Category::Other), 0, "every paper conv has a target category");
        assert!(count(Category::ThreeByThree) > 0 && count(Category::Pointwise) > 0);
        assert_eq!((count(Category::SevenBySeven), count(Category::Strided), count(Category::ToOne)), (1, 8, 6));
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    #[test]
    fn category_lines_say_which_targets_are_met() {
        let (three, to_one) = (Category::ThreeByThree as usize, Category::ToOne as usize);
        let mut rates = vec![vec![Vec::new(); Category::ALL.len()]; 2];
        rates[0][three] = vec![39.0, 41.0, 45.0];
        rates[1][three] = vec![31.0, 29.0, 35.0];
        rates[0][to_one] = vec![1.0];
        rates[1][to_one] = vec![2.0];
        let lines = category_lines(&[Pass::Forward, Pass::GradInput], &rates);
        assert_eq!(lines.len(), 3, "{lines:?}");
        assert!(lines[1].contains("41.00") && lines[1].contains("forward ≥ 40: met") && lines[1].contains("grad-input ≥ 30: met"), "{}", lines[1]);
        assert!(lines[2].starts_with("to one channel") && lines[2].ends_with("none"), "{}", lines[2]);
        rates[1][three] = vec![29.0];
        assert!(category_lines(&[Pass::Forward, Pass::GradInput], &rates)[1].contains("grad-input ≥ 30: not met"));
    }

    #[test]
    fn passes_parse_as_all_or_a_list() {
        assert_eq!(Pass::parse_list("all").unwrap(), Pass::ALL.to_vec());
        assert_eq!(Pass::parse_list("grad-weight, forward,forward").unwrap(), vec![Pass::GradWeight, Pass::Forward]);
        let e = Pass::parse_list("forward,backward").unwrap_err().to_string();
        assert!(e.contains("`backward`"), "{e}");
    }
}

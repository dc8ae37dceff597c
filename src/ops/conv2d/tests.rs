//! The choice and the plans, tested without a device: the variants each kind of shape
//! gets on a lavapipe-like class, and the plans of every preset conv against the kernels
//! they recorded before the plans existed (lavapipe_plans.txt).
//!
//! The tests over the presets' convs are the `pub(crate)` functions that take the
//! shapes: model::preset_convs's tests run them with its convs (ops knows no model).

use super::choose::*;
use super::plan::{self, Pass, PlanKey};
use super::policy::{DeviceClass, Policy};
use super::*;

/// Over `presets` (every preset's convs) and, with the `dev` feature, kernel-test's conv shapes.
pub(crate) fn forward_variants_are_usable_at_every_subgroup_size(presets: &[Conv2dShape]) {
    use ash::vk::SubgroupFeatureFlags as F;
    #[cfg_attr(not(feature = "dev"), allow(unused_mut))]
    let mut shapes = presets.to_vec();
    #[cfg(feature = "dev")]
    shapes.extend(checks::SHAPES.iter().map(|s| checks::decode(s).unwrap().0));
    for (size, ops) in [(8, F::BASIC | F::SHUFFLE), (32, F::BASIC | F::SHUFFLE), (64, F::BASIC | F::SHUFFLE), (8, F::BASIC), (32, F::BASIC)] {
        let mut info = crate::vk::device_info::tests::device(0, "test", ash::vk::PhysicalDeviceType::CPU);
        (info.subgroup_size, info.subgroup_operations) = (size, ops);
        let class = DeviceClass::of(&info);
        for s in &shapes {
            let v = forward_variant(&class, s);
            assert_eq!(usable_variant(&class, s, v, false), v, "subgroup size {size}, {ops:?}: {s:?}");
            // (The to-one kernel uses no subgroup operations.)
            let needs_shuffle = !matches!(v, ForwardVariant::Plain | ForwardVariant::ToOne);
            assert!(ops.contains(F::SHUFFLE) || !needs_shuffle, "no shuffle, yet {v} for {s:?}");
        }
        let subgroup = shapes.iter().filter(|s| forward_variant(&class, s) != ForwardVariant::Plain).count();
        assert!(size != 8 || !ops.contains(F::SHUFFLE) || subgroup > 0, "lavapipe-like devices get the subgroup kernel");
    }
}

/// `paper`: the paper preset's convs of one 4-view forward (as are the other
/// `paper_*` functions'), on a device like lavapipe (subgroups of 8 with shuffles).
pub(crate) fn paper_convs_to_one_channel_take_the_to_one_kernel_forward(paper: &[Conv2dShape]) {
    let class = lavapipe();
    let mut to_one = 0;
    for s in paper.iter().copied().filter(|s| s.c_out == 1) {
        assert_eq!(forward_variant(&class, &s), ForwardVariant::ToOne, "{s:?}");
        let t = transposed(&s).unwrap();
        assert_ne!(grad_input_variant(&class, &s, &t, None), ForwardVariant::ToOne, "{s:?}");
        assert_eq!(grad_weight_variant(&class, &s) == GradWeightVariant::ToOne, s.kh == 1, "the 1x1s' grad weights: {s:?}");
        to_one += 1;
    }
    assert!(to_one >= 6, "the scorers' 32 -> 1 and the output's 48 -> 1 ({to_one})");
    // A conv from one channel, transposed, is one to one channel: never this kernel.
    let from_one = Conv2dShape::new("test", &[2, 1, 8, 16], &[8, 1, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    let t = transposed(&from_one).unwrap();
    assert!(to_one_fits(&t));
    assert_ne!(grad_input_variant(&class, &from_one, &t, None), ForwardVariant::ToOne);
    // Weights past its uniform buffer's 16 KiB take another kernel.
    let x = |c: usize| [1, c, 8, 16];
    let fits = Conv2dShape::new("test", &x(455), &[1, 455, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    let too_many = Conv2dShape::new("test", &x(456), &[1, 456, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    assert_eq!(forward_variant(&class, &fits), ForwardVariant::ToOne);
    assert!(!to_one_fits(&too_many) && forward_variant(&class, &too_many) != ForwardVariant::ToOne);
}

#[test]
fn chunk_bounds_that_overflow_32_bits_are_refused() {
    assert!(chunk_bounds_fit("test", 55_296, 128).is_ok(), "the paper's largest");
    let err = chunk_bounds_fit("test", 1 << 26, 128).unwrap_err().to_string();
    assert!(err.contains("32-bit") && err.contains("split the batch"), "{err}");
}

pub(crate) fn stride_1_pointwise_grad_weights_run_over_flattened_images(paper: &[Conv2dShape]) {
    let class = lavapipe();
    let mut flattened = 0;
    for s in paper.iter().copied() {
        let p = s.params;
        let expected = s.kh == 1 && s.kw == 1 && p.stride == 1 && p.padding == 0;
        let flat = flattened_pointwise(&s);
        assert_eq!(flat.is_some(), expected, "{s:?}");
        if let Some(f) = flat {
            // The same memory: one row of the image's pixels, the same output.
            assert_eq!((f.h, f.w, f.ho, f.wo), (1, s.h * s.w, 1, s.h * s.w), "{s:?}");
            assert_eq!(f.x_dims().iter().product::<usize>(), s.x_dims().iter().product::<usize>());
            assert_eq!(flattened_pointwise(&f), None, "flattened once");
            // The variant is chosen for what runs: the flattened shape.
            assert_eq!(grad_weight_variant(&class, &s), grad_weight_variant(&class, &f), "{s:?}");
            flattened += 1;
        }
    }
    assert!(flattened >= 19, "the paper's stride-1 1x1 convs ({flattened})");
    // A chunk may end inside a row: one row of a whole image keeps its chunks.
    let shortcut = Conv2dShape::new("test", &[4, 8, 96, 288], &[16, 8, 1, 1], Conv2dParams::default()).unwrap();
    let f = flattened_pointwise(&shortcut).unwrap();
    assert!(GradWeightTiling::new(&class.policy, &f, 8, 2).chunks > f.n, "{:?}", GradWeightTiling::new(&class.policy, &f, 8, 2));
}

pub(crate) fn paper_pointwise_convs_take_the_1x1_kernel_where_it_reads_them(paper: &[Conv2dShape]) {
    let class = lavapipe();
    let mut pointwise = 0;
    for s in paper.iter().copied().filter(|s| s.kh == 1) {
        let pixels = if s.params.stride == 1 { s.h * s.w } else { s.ho * s.wo };
        let direct = s.params.stride == 2 && s.wo.is_multiple_of(4) && s.w.is_multiple_of(2);
        let strided_pays = s.params.stride == 1 || direct || s.cout_g() >= 128;
        let fits = s.params.padding == 0 && s.cout_g() >= 16 && strided_pays && s.cout_g().is_multiple_of(4) && s.cin_g().is_multiple_of(4) && pixels.is_multiple_of(4);
        assert_eq!(forward_variant(&class, &s) == ForwardVariant::Pointwise, fits, "{s:?}");
        pointwise += usize::from(fits);
    }
    assert!(pointwise >= 10, "most of the paper's 1x1 convs take the 1x1 kernel ({pointwise})");
    // The grad input of a stride-1 1x1 takes it; a strided one's transposed conv
    // reads dy upsampled, so never as the transposed conv, chosen or forced, though
    // its transposed shape alone would fit (a stride-2 1x1 runs as the 1x1 kernel
    // writing dx strided, or as a subsample and a 1x1 conv: below).
    let shape = |stride| Conv2dShape::new("test", &[4, 16, 96, 288], &[32, 16, 1, 1], Conv2dParams { stride, ..Conv2dParams::default() }).unwrap();
    let (plain, strided) = (shape(1), shape(2));
    assert_eq!(grad_input_variant(&class, &plain, &transposed(&plain).unwrap(), None), ForwardVariant::Pointwise);
    let t = transposed(&strided).unwrap();
    assert_eq!(forward_variant(&class, &t), ForwardVariant::Pointwise);
    for forced in [None, Some(ForwardVariant::Pointwise)] {
        assert_ne!(grad_input_variant(&class, &strided, &t, forced), ForwardVariant::Pointwise, "{forced:?}");
    }
    // The paper's stride-2 shortcuts (16 → 32 @96×288 … 128 → 256 @12×36) run as the
    // 1x1 kernel reading (forward) or writing (grad input) every other pixel where
    // the output's rows are whole quads (all but 128 → 256, into rows of 18); they
    // could all run as a subsample of x and a stride-1 1x1 conv, which that last one's
    // forward does (128 outputs a group or more) and its grad input (256 or more).
    let sub = subsampled_pointwise(&class, &strided).expect("the S1 shortcut subsamples");
    assert_eq!((sub.h, sub.w, sub.params.stride), (48, 144, 1));
    let mut direct = 0;
    for s in paper.iter().copied().filter(|s| s.kh == 1 && s.params.stride == 2) {
        let rows_of_quads = s.wo.is_multiple_of(4);
        assert_eq!(strided_pointwise_fits(&class, &s), rows_of_quads, "{s:?}");
        assert_eq!(strided_pointwise_grad_input_fits(&class, &s), rows_of_quads, "{s:?}");
        direct += usize::from(rows_of_quads);
        assert!(subsampled_pointwise(&class, &s).is_some(), "{s:?}");
        assert_eq!(forward_variant(&class, &s) == ForwardVariant::Pointwise, rows_of_quads || s.c_out >= 128, "{s:?}");
        assert_eq!(grad_input_subsampled(&class, &s, None).is_some(), s.c_out >= 256, "{s:?}");
        assert_eq!(grad_weight_subsampled(&class, &s).is_some(), s.c_out >= 256, "{s:?}");
        assert!(grad_input_subsampled(&class, &s, Some(ForwardVariant::Pointwise)).is_some(), "{s:?}");
    }
    assert_eq!(direct, 3, "the shortcuts of S1, S2 and S3");
    // Odd input rows: every other pixel is no whole quad of them.
    let odd = Conv2dShape::new("test", &[4, 16, 96, 287], &[32, 16, 1, 1], Conv2dParams { stride: 2, ..Conv2dParams::default() }).unwrap();
    assert_eq!(odd.wo, 144);
    assert!(!strided_pointwise_fits(&class, &odd) && !strided_pointwise_grad_input_fits(&class, &odd));
    // At stride 3 neither the 1x1 kernel nor the two-row one (which skips the
    // zeros of an upsampling by 2 only) may run it, even forced to the 1x1 kernel.
    let s3 = shape(3);
    let t3 = transposed(&s3).unwrap();
    for forced in [None, Some(ForwardVariant::Pointwise)] {
        let v = grad_input_variant(&class, &s3, &t3, forced);
        assert!(!matches!(v, ForwardVariant::Pointwise | ForwardVariant::Rows { .. }), "{forced:?}: {v}");
    }
}

/// The paper's stride-1 3×3 convs with many channel pairs per channel run as
/// Winograd, forward and grad input; strided ones never (their grad input reads dy
/// upsampled); the tile is F(4×4) but on small images, and a conv whose image's
/// transformed tiles overflow one binding runs the two-row kernel.
pub(crate) fn paper_3x3_convs_take_winograd_where_it_pays_and_fits(paper: &[Conv2dShape]) {
    let mut class = lavapipe();
    let mut winograd = 0;
    for s in paper.iter().copied().filter(|s| s.kh == 3) {
        let t = transposed(&s).unwrap();
        let stride1 = s.params.stride == 1;
        let fours = |s: &Conv2dShape| s.cout_g().is_multiple_of(4) && s.cin_g().is_multiple_of(4);
        let pays = |s: &Conv2dShape| s.cin_g() * s.cout_g() >= 20 * (s.cin_g() + s.cout_g()) && fours(s);
        let is_winograd = |v: ForwardVariant| matches!(v, ForwardVariant::Winograd { .. });
        assert_eq!(is_winograd(forward_variant(&class, &s)), stride1 && pays(&s), "{s:?}");
        assert_eq!(is_winograd(grad_input_variant(&class, &s, &t, None)), stride1 && pays(&t), "{s:?}");
        for tile in [2, 4] {
            let forced = grad_input_variant(&class, &s, &t, Some(ForwardVariant::Winograd { tile }));
            assert_eq!(is_winograd(forced), stride1 && fours(&t), "{s:?}");
        }
        winograd += usize::from(stride1 && pays(&s));
    }
    assert!(winograd >= 30, "most of the paper's 3x3 convs run as Winograd ({winograd})");
    // The stride-2 16→32 grad input still gets the 32-pixel two-row tiles.
    let s = Conv2dShape::new("test", &[4, 16, 96, 288], &[32, 16, 3, 3], Conv2dParams::same(3, 2)).unwrap();
    assert_eq!(grad_input_variant(&class, &s, &transposed(&s).unwrap(), None), ForwardVariant::Rows { px: 32, cpl: 2 });
    // An image's tiles: F(4×4) 36 positions × 256 channels × 12·36 tiles × 4 bytes
    // = 15.9 MB (F(2×2): 16 × 256 × 24·72 × 4 = 28 MB).
    let big = Conv2dShape::new("test", &[4, 256, 48, 144], &[256, 256, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    assert_eq!(forward_variant(&class, &big), ForwardVariant::Winograd { tile: 4 });
    // Small images take F(2×2): 6×18 is 27 tiles of 2×2 (one block of the 1×1
    // kernel), 10 of 4×4 (a block too, of 36 positions instead of 16).
    let e = Conv2dShape::new("test", &[4, 256, 6, 18], &[256, 256, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    assert_eq!(forward_variant(&class, &e), ForwardVariant::Winograd { tile: 2 });
    class.max_storage_buffer_range = 15 << 20;
    assert!(matches!(forward_variant(&class, &big), ForwardVariant::Rows { .. }));
}

/// The grad weight runs as Winograd where the forward's bound holds and a group has
/// 48 or more output channels: the attention scorer's → 32 convs, the strided convs
/// and the few-channel ones keep the subgroup kernel; the tile is the forward's.
pub(crate) fn paper_grad_weights_take_winograd_where_it_pays(paper: &[Conv2dShape]) {
    let class = lavapipe();
    let mut winograd = 0;
    for s in paper.iter().copied() {
        let pays = s.kh == 3 && s.params.stride == 1 && s.cin_g() * s.cout_g() >= 20 * (s.cin_g() + s.cout_g()) && s.cout_g() >= 48;
        let got = grad_weight_variant(&class, &s);
        if pays {
            assert_eq!(got, GradWeightVariant::Winograd { tile: winograd::best_tile(&s) }, "{s:?}");
        } else {
            assert!(!matches!(got, GradWeightVariant::Winograd { .. }), "{s:?}: {got}");
        }
        winograd += usize::from(pays);
    }
    assert!(winograd >= 20, "most of the paper's 3x3 grad weights run as Winograd ({winograd})");
    let scorer = Conv2dShape::new("test", &[16, 64, 48, 144], &[32, 64, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    assert!(matches!(grad_weight_variant(&class, &scorer), GradWeightVariant::Subgroup { .. }));
    let e = Conv2dShape::new("test", &[4, 256, 6, 18], &[256, 256, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    assert_eq!(grad_weight_variant(&class, &e), GradWeightVariant::Winograd { tile: 2 });
}

/// Lavapipe's class (Mesa 22.3, as `mvrefine bench convs --plans` prints it): subgroups
/// of 8 with shuffles, 32 KiB of shared memory, storage bindings of 128 MiB.
fn lavapipe() -> DeviceClass {
    use ash::vk::SubgroupFeatureFlags as F;
    let mut info = crate::vk::device_info::tests::device(0, "llvmpipe", ash::vk::PhysicalDeviceType::CPU);
    (info.subgroup_size, info.subgroup_operations) = (8, F::BASIC | F::SHUFFLE);
    DeviceClass::of(&info)
}

fn plan_of(class: DeviceClass, shape: Conv2dShape, pass: Pass, bias: bool) -> plan::ConvPlan {
    plan::plan(&PlanKey { class, shape, pass, bias, forced: None }).unwrap()
}

/// The key regression test of the split: every distinct conv of every preset
/// (`(preset, shape, bias)`, in the presets' order), each pass, plans the kernels (and
/// specialization constants) that the launchers recorded before the choice was split
/// from them (lavapipe_plans.txt, from their dispatch stream).
pub(crate) fn preset_plans_record_the_kernels_recorded_before_the_split(convs: &[(String, Conv2dShape, bool)]) {
    let want: Vec<&str> = include_str!("lavapipe_plans.txt").lines().filter(|l| !l.starts_with('#')).collect();
    let mut got = Vec::new();
    for (preset, s, with_bias) in convs {
        for pass in Pass::ALL {
            let bias = *with_bias && pass == Pass::Forward;
            let mut kernels: Vec<String> = Vec::new();
            for (kernel, spec) in plan_of(lavapipe(), *s, pass, bias).kernels() {
                let named = format!("{}{spec:?}", kernel.info().name);
                if !kernels.contains(&named) {
                    kernels.push(named);
                }
            }
            let groups = if s.params.groups > 1 { format!(" g{}", s.params.groups) } else { String::new() };
            let shape = format!("{}x{}x{}x{}->{} k{} s{}{groups}", s.n, s.c_in, s.h, s.w, s.c_out, s.kh, s.params.stride);
            got.push(format!("{preset} {} {shape} bias={bias}: {}", pass.name(), kernels.join(" ")));
        }
    }
    if std::env::var_os("MVREFINE_PRINT_PLANS").is_some() {
        got.iter().for_each(|line| println!("PLAN {line}"));
    }
    for (got, want) in got.iter().zip(&want) {
        assert_eq!(got, want);
    }
    assert_eq!(got.len(), want.len());
}

#[test]
fn gpu_classes_get_a_policy_of_their_own_that_the_choice_reads() {
    use ash::vk::SubgroupFeatureFlags as F;
    let mut info = crate::vk::device_info::tests::device(0, "gpu", ash::vk::PhysicalDeviceType::DISCRETE_GPU);
    (info.subgroup_size, info.subgroup_operations) = (32, F::BASIC | F::SHUFFLE);
    let gpu = DeviceClass::of(&info);
    assert!(!gpu.cpu && lavapipe().cpu);
    assert_eq!((gpu.policy, lavapipe().policy), (Policy::GPU, Policy::LAVAPIPE));
    assert_ne!(Policy::GPU.name, Policy::LAVAPIPE.name, "a policy names what it was measured on");
    // The thresholds are data: out of reach, the S2 residual leaves Winograd for the two-row kernel.
    let s = Conv2dShape::new("test", &[4, 64, 24, 72], &[64, 64, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    assert!(matches!(forward_variant(&lavapipe(), &s), ForwardVariant::Winograd { .. }));
    let no_winograd = DeviceClass { policy: Policy { winograd_pairs_per_channel: 1000, ..Policy::LAVAPIPE }, ..lavapipe() };
    assert!(matches!(forward_variant(&no_winograd, &s), ForwardVariant::Rows { .. }));
}

#[test]
fn plans_are_made_once_per_key_and_print_their_kernels() {
    let s = Conv2dShape::new("test", &[4, 16, 96, 288], &[32, 16, 1, 1], Conv2dParams { stride: 2, ..Conv2dParams::default() }).unwrap();
    let key = PlanKey { class: lavapipe(), shape: s, pass: Pass::Forward, bias: false, forced: None };
    let (first, again) = (plan::cached(&key).unwrap(), plan::cached(&key).unwrap());
    assert!(std::sync::Arc::ptr_eq(&first, &again), "the cache keeps the plan");
    assert_eq!(first.to_string(), "pointwise: conv2d_1x1_nobias [8, 2] × 108 workgroups");
    // A grad weight in chunks, a subsampled one and Winograd say so.
    let gw = plan_of(lavapipe(), Conv2dShape { n: 4, ..s }, Pass::GradWeight, false).to_string();
    assert!(gw.starts_with("subgroup") && gw.contains("partial sums"), "{gw}");
    let wide = Conv2dShape::new("test", &[4, 128, 12, 36], &[256, 128, 1, 1], Conv2dParams { stride: 2, ..Conv2dParams::default() }).unwrap();
    let sub = plan_of(lavapipe(), wide, Pass::Forward, false).to_string();
    assert!(sub.contains("subsampled (pointwise: conv2d_1x1_nobias"), "{sub}");
    let e = Conv2dShape::new("test", &[4, 256, 6, 18], &[256, 256, 3, 3], Conv2dParams::same(3, 1)).unwrap();
    let winograd = plan_of(lavapipe(), e, Pass::Forward, false).to_string();
    assert!(winograd.starts_with("winograd f2: conv2d_winograd_weight_forward_f2, 1 × (conv2d_winograd_input_f2, products (pointwise"), "{winograd}");
}

//! `mvrefine init` and `mvrefine forward`: a tiny batch end to end (the command's output
//! equals the library's, bit for bit), and every kind of bad input an error naming the
//! tensor and what was expected, exit code 1, no panic, nothing written.

use mvrefine::model::io::ForwardInput;
use mvrefine::model::{sample, Model, Step};
use safetensors::tensor::{Dtype, TensorView};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-model-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mvrefine(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).output().expect("run mvrefine")
}

fn init(out: &Path, preset: &str) {
    let o = mvrefine(&["init", "--preset", preset, "--aggregation", "attention", "--transform", "fused", "--seed", "3", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn forward(weights: &Path, input: &Path, out: &Path) -> Output {
    mvrefine(&["forward", "--weights", weights.to_str().unwrap(), "--input", input.to_str().unwrap(), "--out", out.to_str().unwrap()])
}

fn read_f32(path: &Path, name: &str) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = file.tensor(name).unwrap();
    assert_eq!(t.dtype(), Dtype::F32);
    (t.shape().to_vec(), bytemuck::pod_collect_to_vec(t.data()))
}

#[test]
fn init_then_forward_writes_what_the_library_computes() {
    let d = dir("ok");
    let (weights, input, out) = (d.join("w.safetensors"), d.join("in.safetensors"), d.join("out.safetensors"));
    init(&weights, "tiny");
    let batch = sample::wall(1, 2, 48, 144);
    batch.write(&input).unwrap();
    let o = forward(&weights, &input, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (dims, delta) = read_f32(&out, "delta");
    let (idims, idepth) = (read_f32(&out, "idepth").0, read_f32(&out, "idepth").1);
    assert_eq!(dims, [1, 2, 1, 48, 144]);
    assert_eq!(idims, dims);

    let ctx = mvrefine::Context::new().unwrap();
    let model = Model::load(&ctx, &weights).unwrap();
    // As the command reads it (K and poses as f32).
    let on_device = ForwardInput::read(&input).unwrap().upload(&ctx).unwrap();
    let mut step = Step::inference(&ctx, &model.params).unwrap();
    let want = model.forward(&mut step, &on_device).unwrap();
    step.submit().unwrap();
    assert_eq!(delta, want.delta.value().download_f32().unwrap());
    assert_eq!(idepth, want.idepth.value().download_f32().unwrap());
    assert!(idepth.iter().all(|&d| d >= 0.0), "d* = max(d_lq + Δ*, 0)");

    // --dead-zone: d_lq (feature 0 of each view) and Δ* = 0 where d* moves it by less than 5%.
    let zoned = d.join("zoned.safetensors");
    let o = mvrefine(&["forward", "--weights", weights.to_str().unwrap(), "--input", input.to_str().unwrap(), "--out", zoned.to_str().unwrap(), "--dead-zone", "0.05"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (zdelta, zidepth) = (read_f32(&zoned, "delta").1, read_f32(&zoned, "idepth").1);
    let features = ForwardInput::read(&input).unwrap().features;
    let hw = 48 * 144;
    let mut kept = 0;
    for i in 0..idepth.len() {
        let lq = features[(i / hw) * 8 * hw + i % hw];
        let small = lq > 0.0 && f64::from((idepth[i] - lq).abs()) < 0.05 * f64::from(lq);
        kept += usize::from(small && idepth[i] != lq);
        assert_eq!((zidepth[i], zdelta[i]), if small && idepth[i] != lq { (lq, 0.0) } else { (idepth[i], delta[i]) }, "pixel {i}");
    }
    assert!(kept > 0, "some corrections fall in the dead zone");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn export_writes_the_weights_alone_and_they_forward_the_same_bits() {
    let d = dir("export");
    let (weights, exported, input) = (d.join("w.safetensors"), d.join("shipped.safetensors"), d.join("in.safetensors"));
    init(&weights, "tiny");
    let o = mvrefine(&["export", "--weights", weights.to_str().unwrap(), "--out", exported.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&exported).unwrap();
    let names = safetensors::SafeTensors::deserialize(&bytes).unwrap().names().into_iter().map(String::from).collect::<Vec<_>>();
    assert!(!names.is_empty() && names.iter().all(|n| !n.starts_with("optimizer.")), "{names:?}");
    assert!(bytes.len() * 5 / 2 < std::fs::metadata(&weights).unwrap().len() as usize, "about a third of the checkpoint");
    sample::wall(1, 3, 48, 144).write(&input).unwrap();
    let (a, b) = (d.join("a.safetensors"), d.join("b.safetensors"));
    for (w, out) in [(&weights, &a), (&exported, &b)] {
        let o = forward(w, &input, out);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    assert_eq!(read_f32(&a, "idepth"), read_f32(&b, "idepth"));
    // A checkpoint whose data is an absolute path (the shipped weights of 2026-12-20):
    // the export names the dataset by its folder's name alone.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/tiny-street.safetensors");
    let renamed = d.join("renamed.safetensors");
    let o = mvrefine(&["export", "--weights", shipped.to_str().unwrap(), "--out", renamed.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&renamed).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let config: serde_json::Value = serde_json::from_str(&header.metadata().as_ref().unwrap()["config"]).unwrap();
    let data = config["train"]["data"].as_str().unwrap();
    assert!(!data.is_empty() && !Path::new(data).is_absolute() && !data.contains('/'), "train.data {data:?}");
    // Not a checkpoint: an error naming the file, nothing written.
    let bad = d.join("bad.safetensors");
    let o = mvrefine(&["export", "--weights", input.to_str().unwrap(), "--out", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("in.safetensors"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!bad.exists());
    std::fs::remove_dir_all(&d).ok();
}

/// Writes the tensors of `input` as they are, with `edit` applied to the list first.
fn write_edited(path: &Path, input: &ForwardInput, edit: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>)) {
    let tmp = path.with_extension("tmp.safetensors");
    input.write(&tmp).unwrap();
    let bytes = std::fs::read(&tmp).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> =
        ["features", "ids", "K", "poses"].iter().map(|&n| file.tensor(n).unwrap()).zip(["features", "ids", "K", "poses"]).map(|(t, n)| (n.to_string(), t.dtype(), t.shape().to_vec(), t.data().to_vec())).collect();
    edit(&mut tensors);
    let views: Vec<(String, TensorView<'_>)> = tensors.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    std::fs::write(path, safetensors::serialize(views, None).unwrap()).unwrap();
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    bytemuck::cast_slice(v).to_vec()
}

#[test]
fn bad_inputs_are_errors_naming_the_tensor_and_nothing_is_written() {
    let d = dir("bad");
    let (weights, input, out) = (d.join("w.safetensors"), d.join("in.safetensors"), d.join("out.safetensors"));
    init(&weights, "tiny");
    let batch = sample::wall(1, 2, 48, 144);
    type Edit = Box<dyn FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>)>;
    let cases: Vec<(&str, Edit, &[&str])> = vec![
        ("a wrong tensor name", Box::new(|t| t[3].0 = "pose".into()), &["unknown tensors pose"]),
        ("ids as floats", Box::new(|t| t[1].1 = Dtype::F32), &["`ids`", "dtype F32, expected U32"]),
        ("K of the wrong shape", Box::new(|t| t[2].2 = vec![1, 2, 9]), &["`K`", "expected [B, V, 3, 3]"]),
        (
            "poses for another V",
            Box::new(|t| {
                t[3].2 = vec![1, 1, 4, 4];
                t[3].3.truncate(64);
            }),
            &["`poses`", "expected [1, 2, 4, 4]"],
        ),
        (
            "ids of another H",
            Box::new(|t| {
                t[1].2 = vec![1, 2, 1, 24, 144];
                t[1].3.truncate(2 * 24 * 144 * 4);
            }),
            &["`ids`", "expected [1, 2, 1, 48, 144]"],
        ),
        (
            "a pose that is not rigid",
            Box::new(|t| {
                let mut p: Vec<f32> = bytemuck::pod_collect_to_vec(&t[3].3);
                p[0] *= 2.0;
                t[3].3 = f32_bytes(&p);
            }),
            &["`poses`, view 0", "not a rigid"],
        ),
        (
            "NaN in the features",
            Box::new(|t| {
                let mut f: Vec<f32> = bytemuck::pod_collect_to_vec(&t[0].3);
                f[100] = f32::NAN;
                t[0].3 = f32_bytes(&f);
            }),
            &["`features`", "element 100 is NaN"],
        ),
        (
            "a side that is no multiple of 16",
            Box::new(|t| {
                t[0].2 = vec![1, 2, 8, 40, 144];
                t[0].3.truncate(2 * 8 * 40 * 144 * 4);
            }),
            &["`features`", "multiples of 16"],
        ),
    ];
    for (what, edit, needles) in cases {
        write_edited(&input, &batch, edit);
        let o = forward(&weights, &input, &out);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{what}: {stderr}");
        assert!(!stderr.contains("panicked"), "{what}: {stderr}");
        assert!(stderr.contains(input.to_str().unwrap()), "{what}: the file is named: {stderr}");
        for needle in needles {
            assert!(stderr.contains(needle), "{what}: `{needle}` missing from: {stderr}");
        }
        assert!(!out.exists(), "{what}: nothing is written");
    }
    // Weights of another preset than the views' size.
    let paper = d.join("paper.safetensors");
    init(&paper, "paper");
    batch.write(&input).unwrap();
    let o = forward(&paper, &input, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("paper preset, which runs at 96×288"), "{stderr}");
    assert!(!out.exists());
    // A weights file that is not a model checkpoint.
    let o = forward(&input, &input, &out);
    assert_eq!(o.status.code(), Some(1));
    assert!(!String::from_utf8_lossy(&o.stderr).contains("panicked"));
    std::fs::remove_dir_all(&d).ok();
}

/// Whether python3 can run tools/forward-input.py (numpy, safetensors, OpenEXR).
fn python_with_openexr() -> bool {
    Command::new("python3").args(["-c", "import numpy, safetensors, OpenEXR"]).output().is_ok_and(|o| o.status.success())
}

#[test]
fn the_python_script_writes_a_forward_input_from_a_rendered_dataset() {
    if !python_with_openexr() {
        eprintln!("skipped: python3 with numpy, safetensors and OpenEXR is not installed (tools/setup installs them)");
        return;
    }
    let d = dir("python");
    let (scene, views) = (d.join("scene"), d.join("views"));
    let o = mvrefine(&["synth", "--out", scene.to_str().unwrap(), "--length", "12"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    let (lq, hq, trajectory) = (scene.join("lq.obj"), scene.join("hq.obj"), scene.join("trajectory.kitti.txt"));
    let o = mvrefine(&[
        "render", "--lq", lq.to_str().unwrap(), "--hq", hq.to_str().unwrap(), "--trajectory", trajectory.to_str().unwrap(), "--rig", rig, "--perturbations", "0", "--locations", "1", "--out",
        views.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let input = d.join("in.safetensors");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/forward-input.py");
    let o = Command::new("python3").args([script, views.to_str().unwrap(), "0", input.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let weights = d.join("w.safetensors");
    init(&weights, "tiny");
    let out = d.join("out.safetensors");
    let o = forward(&weights, &input, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (dims, idepth) = read_f32(&out, "idepth");
    assert_eq!(dims, [1, 4, 1, 48, 144]);
    assert!(idepth.iter().any(|&d| d > 0.0), "the street is seen");
    std::fs::remove_dir_all(&d).ok();
}

/// The rows of a benchmark's `--json` file, after checking that it names the device
/// and its driver with the version (lavapipe's speed differs by Mesa release).
fn bench_rows(json: &Path) -> Vec<serde_json::Value> {
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    let device = &report["device"];
    assert!(!device["name"].as_str().unwrap().is_empty(), "{report}");
    let driver = device["driver"].as_str().unwrap();
    assert!(driver.chars().any(|c| c.is_ascii_digit()), "the driver's version: {driver}");
    report["rows"].as_array().unwrap().clone()
}

#[test]
fn bench_train_step_times_every_configuration_from_the_same_weights() {
    let d = dir("bench-train");
    let json = d.join("rows.json");
    let o = mvrefine(&["bench", "train-step", "--preset", "tiny", "--locations", "1", "--views", "2", "--aggregation", "none,attention", "--transform", "fused", "--runs", "1", "--json", json.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let rows = bench_rows(&json);
    assert_eq!(rows.len(), 2, "{stdout}");
    for (row, aggregation) in rows.iter().zip(["none", "attention"]) {
        assert_eq!(row["aggregation"].as_str(), Some(aggregation));
        assert!(row["median_ms"].as_f64().unwrap() > 0.0 && row["dispatches"].as_u64().unwrap() > 0, "{row}");
        let loss = row["first_loss"].as_f64().unwrap();
        assert!(loss.is_finite() && loss > 0.0, "{row}");
    }
    assert_eq!(rows[0]["ratio_to_baseline"].as_f64(), Some(1.0));
    let o = mvrefine(&["bench", "train-step", "--preset", "tiny", "--locations", "0"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--locations"));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn bench_forward_prints_every_configuration_with_its_ratio_and_split() {
    let d = dir("bench");
    let json = d.join("rows.json");
    let o = mvrefine(&["bench", "forward", "--preset", "tiny", "--views", "1,2", "--aggregation", "none,average", "--transform", "fused", "--runs", "1", "--json", json.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let rows = bench_rows(&json);
    // Per V: the baseline, then average + fused.
    assert_eq!(rows.len(), 4, "{stdout}");
    for (row, (v, aggregation)) in rows.iter().zip([(1, "none"), (1, "average"), (2, "none"), (2, "average")]) {
        assert_eq!((row["views"].as_u64(), row["aggregation"].as_str()), (Some(v), Some(aggregation)));
        assert!(row["median_ms"].as_f64().unwrap() > 0.0 && row["peak_activation_bytes"].as_u64().unwrap() > 0);
        let split: f64 = row["split_ms"].as_array().unwrap().iter().map(|p| p[1].as_f64().unwrap()).sum();
        assert!(split > 0.0, "the device time is split into phases: {row}");
        // The same timestamps split into the convolutions and the rest.
        let (conv, rest, share) = (row["conv_ms"].as_f64().unwrap(), row["non_conv_ms"].as_f64().unwrap(), row["non_conv_share"].as_f64().unwrap());
        assert!(conv > 0.0 && rest > 0.0 && (share - rest / (conv + rest)).abs() < 1e-12, "{row}");
    }
    assert_eq!(rows[0]["ratio_to_baseline"].as_f64(), Some(1.0));
    // Only an aggregated forward has geometry and aggregation time.
    let phase = |row: &serde_json::Value, name: &str| row["split_ms"].as_array().unwrap().iter().find(|p| p[0] == name).unwrap()[1].as_f64().unwrap();
    assert_eq!(phase(&rows[2], "aggregation"), 0.0);
    assert!(phase(&rows[3], "aggregation") > 0.0 && phase(&rows[3], "geometry") > 0.0);
    std::fs::remove_dir_all(&d).ok();
}

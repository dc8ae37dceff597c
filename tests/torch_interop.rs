//! Side by side with PyTorch: `mvrefine forward` against the PyTorch network of
//! tools/torch-bench/mvnet.py on the same weights and input, through
//! tools/torch-bench/check.py, for several aggregations and transforms (tiny preset,
//! the synthetic wall of `sample::wall`, whose views see the same triangles). The
//! outputs must agree within 1e-4 (normalised: max|a − b| / max|b|), PyTorch in f64 and
//! in f32. Skipped, with a message, where the Python (`MVREFINE_TORCH_PYTHON`, else
//! `python3`) lacks torch, safetensors or numpy (`tools/setup --torch` installs them).

use mvrefine::model::sample;
use safetensors::tensor::{Dtype, TensorView};
use std::path::{Path, PathBuf};
use std::process::Command;

const TOLERANCE: f64 = 1e-4;

fn python() -> String {
    std::env::var("MVREFINE_TORCH_PYTHON").ok().filter(|p| !p.is_empty()).unwrap_or_else(|| "python3".into())
}

fn python_with_torch(python: &str) -> bool {
    Command::new(python).args(["-c", "import torch, safetensors, numpy"]).output().is_ok_and(|o| o.status.success())
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-torch-interop-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mvrefine(args: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).output().expect("run mvrefine");
    assert!(o.status.success(), "mvrefine {}: {}", args.join(" "), String::from_utf8_lossy(&o.stderr));
}

/// Multiplies the transform MLP's last weight by `factor` in the checkpoint at `path`
/// (metadata and every other tensor kept): mvrefine initialises it × 0.01, which leaves
/// W_{t,n} almost independent of the pose; × 100 gives it PyTorch's default scale, so
/// that the pose input to the MLP matters.
fn scale_mlp_output(path: &Path, factor: f32) {
    let bytes = std::fs::read(path).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let metadata = header.metadata().clone();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = file.tensors().into_iter().map(|(n, t)| (n, t.dtype(), t.shape().to_vec(), t.data().to_vec())).collect();
    let name = "transform.mlp.3.weight";
    let t = tensors.iter_mut().find(|t| t.0 == name).unwrap_or_else(|| panic!("{name} not in {}", path.display()));
    let values: Vec<f32> = bytemuck::pod_collect_to_vec::<u8, f32>(&t.3).into_iter().map(|v| v * factor).collect();
    t.3 = bytemuck::cast_slice(&values).to_vec();
    let views: Vec<(String, TensorView<'_>)> = tensors.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    std::fs::write(path, safetensors::serialize(views, metadata).unwrap()).unwrap();
}

struct Case {
    aggregation: &'static str,
    transform: &'static str,
    locations: usize,
    views: usize,
    seed: u64,
    /// `mvrefine forward --transform` (the same weights through the other form).
    forward_transform: Option<&'static str>,
    /// Scale of the MLP's last weight (1 = mvrefine's initialisation).
    mlp_scale: f32,
}

const CASES: &[Case] = &[
    Case { aggregation: "none", transform: "off", locations: 1, views: 3, seed: 0, forward_transform: None, mlp_scale: 1.0 },
    Case { aggregation: "average", transform: "off", locations: 2, views: 3, seed: 1, forward_transform: None, mlp_scale: 1.0 },
    Case { aggregation: "average", transform: "fused", locations: 2, views: 3, seed: 2, forward_transform: None, mlp_scale: 1.0 },
    Case { aggregation: "attention", transform: "literal", locations: 1, views: 4, seed: 3, forward_transform: None, mlp_scale: 1.0 },
    Case { aggregation: "attention", transform: "fused", locations: 2, views: 4, seed: 4, forward_transform: None, mlp_scale: 1.0 },
    Case { aggregation: "attention", transform: "fused", locations: 1, views: 3, seed: 5, forward_transform: Some("literal"), mlp_scale: 100.0 },
    Case { aggregation: "average", transform: "literal", locations: 1, views: 3, seed: 6, forward_transform: None, mlp_scale: 100.0 },
];

#[test]
fn mvrefine_forward_agrees_with_the_pytorch_network() {
    let python = python();
    if !python_with_torch(&python) {
        eprintln!("skipped: {python} cannot import torch, safetensors and numpy (tools/setup --torch installs them; MVREFINE_TORCH_PYTHON names another Python)");
        return;
    }
    let d = dir("cases");
    let check = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/torch-bench/check.py");
    let mut failures = Vec::new();
    for (i, c) in CASES.iter().enumerate() {
        let name = format!("{}-{}-{}x{}{}", c.aggregation, c.transform, c.locations, c.views, c.forward_transform.map_or(String::new(), |t| format!("-as-{t}")));
        let (weights, input, out, summary) = (d.join(format!("{i}-w.safetensors")), d.join(format!("{i}-in.safetensors")), d.join(format!("{i}-out.safetensors")), d.join(format!("{i}.json")));
        let s = |p: &Path| p.to_str().unwrap().to_string();
        let seed = c.seed.to_string();
        mvrefine(&["init", "--preset", "tiny", "--aggregation", c.aggregation, "--transform", c.transform, "--seed", &seed, "--out", &s(&weights)]);
        if c.mlp_scale != 1.0 {
            scale_mlp_output(&weights, c.mlp_scale);
        }
        sample::wall(c.locations, c.views, 48, 144).write(&input).unwrap();
        let mut args = vec!["forward".to_string(), "--weights".into(), s(&weights), "--input".into(), s(&input), "--out".into(), s(&out)];
        let mut check_args = vec![check.to_string(), s(&weights), s(&input), s(&out), "--json".into(), s(&summary), "--tolerance".into(), TOLERANCE.to_string()];
        if let Some(t) = c.forward_transform {
            args.extend(["--transform".into(), t.into()]);
            check_args.extend(["--transform".into(), t.into()]);
        }
        mvrefine(&args.iter().map(String::as_str).collect::<Vec<_>>());
        let o = Command::new(&python).args(&check_args).output().expect("run check.py");
        let stdout = String::from_utf8_lossy(&o.stdout);
        eprintln!("{name} (mlp × {}):\n{stdout}{}", c.mlp_scale, String::from_utf8_lossy(&o.stderr));
        let json: serde_json::Value = match std::fs::read_to_string(&summary).ok().and_then(|t| serde_json::from_str(&t).ok()) {
            Some(v) => v,
            None => panic!("{name}: check.py wrote no summary (exit {:?}): {}", o.status.code(), String::from_utf8_lossy(&o.stderr)),
        };
        let runs = json["runs"].as_array().expect("runs");
        assert_eq!(runs.len(), 2, "{name}: an f64 and an f32 run");
        for run in runs {
            let dtype = run["dtype"].as_str().unwrap_or("?");
            for t in ["delta", "idepth"] {
                let norm = run[t]["norm"].as_f64().expect("norm");
                if norm.is_nan() || norm > TOLERANCE {
                    failures.push(format!("{name}, torch {dtype}: {t} differs by {norm:.2e} (normalised), above {TOLERANCE:e}"));
                }
            }
            // The masks must not be trivial, or the aggregation would be checked on nothing.
            if c.aggregation != "none" {
                let seen: Vec<u64> = run["covisible"].as_array().expect("covisible").iter().map(|s| s["seen"].as_u64().unwrap()).collect();
                let total = run["covisible"][0]["pairs_pixels"].as_u64().unwrap();
                assert!(seen.len() == 5 && seen.iter().all(|&s| s > 0), "{name}: co-visible pixels per scale {seen:?}");
                assert!(seen[0] < total, "{name}: every pixel co-visible at scale 0 ({total}): the occlusion test would be checked on nothing");
            }
        }
        if o.status.success() != json["passed"].as_bool().unwrap_or(false) {
            failures.push(format!("{name}: check.py's exit status {:?} and its summary disagree", o.status.code()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    std::fs::remove_dir_all(&d).ok();
}

/// bench.py times mvnet on `mvnet.wall`, the numpy port of `sample::wall` that
/// `mvrefine bench forward` runs on: the same views (ids exactly, values to rounding).
#[test]
fn the_numpy_wall_is_sample_wall() {
    let python = python();
    if !python_with_torch(&python) {
        eprintln!("skipped: {python} cannot import torch, safetensors and numpy (tools/setup --torch installs them)");
        return;
    }
    let d = dir("wall");
    let input = d.join("wall.safetensors");
    sample::wall(2, 3, 48, 144).write(&input).unwrap();
    let script = r#"
import sys
sys.path.insert(0, sys.argv[1])
import mvnet, numpy as np
got = [t.numpy() for t in mvnet.wall(2, 3, 48, 144)]
want = [t.numpy() for t in mvnet.read_input(sys.argv[2])]
for name, g, w in zip(["features", "ids", "K", "poses"], got, want):
    assert g.shape == w.shape, (name, g.shape, w.shape)
    err = float(np.max(np.abs(g.astype(np.float64) - w.astype(np.float64))))
    assert err <= (0 if name == "ids" else 1e-6), (name, err)
print("same")
"#;
    let o = Command::new(&python).args(["-c", script, concat!(env!("CARGO_MANIFEST_DIR"), "/tools/torch-bench"), input.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&d).ok();
}

/// The training loss of tools/torch-bench/mvloss.py against mvrefine's: train_bench.py
/// runs one step of each configuration on the same weights (`mvrefine init --seed 0`)
/// and batch as `mvrefine bench train-step`, and both report the first step's total loss.
#[test]
fn the_pytorch_training_loss_agrees_with_mvrefines() {
    let python = python();
    if !python_with_torch(&python) {
        eprintln!("skipped: {python} cannot import torch, safetensors and numpy (tools/setup --torch installs them)");
        return;
    }
    let d = dir("train-loss");
    let json = d.join("rows.json");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/torch-bench/train_bench.py");
    let args = ["--preset", "tiny", "--locations", "2", "--views", "3", "--aggregation", "none,average,attention", "--transform", "fused", "--runs", "1", "--rounds", "1"];
    let o = Command::new(&python).arg(script).args(args).args(["--mvrefine", env!("CARGO_BIN_EXE_mvrefine"), "--json", json.to_str().unwrap()]).output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let rows: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(rows.as_array().unwrap().len(), 3, "{stdout}");
    for row in rows.as_array().unwrap() {
        let (torch, ours) = (row["torch_first_loss"].as_f64().unwrap(), row["mvrefine_first_loss"].as_f64().unwrap());
        assert!(torch > 0.0 && ((torch - ours) / torch).abs() <= TOLERANCE, "{}: torch {torch}, mvrefine {ours}\n{stdout}", row["aggregation"]);
    }
    std::fs::remove_dir_all(&d).ok();
}

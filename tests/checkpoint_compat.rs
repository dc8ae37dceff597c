//! Checkpoints stay byte-compatible across src/nn/: files written by the code before it
//! (tests/data/checkpoint-1*.safetensors, by `examples/write_nn_fixture.rs` of commit
//! dc5f1c4, the values and moments recorded bit for bit in checkpoint-1.json) load with
//! today's code, and saving what was loaded gives the same bytes again; so do the
//! shipped weights.
//!
//! "The same bytes" up to the order of the three metadata entries in the header: the
//! safetensors crate writes them in a `HashMap`'s order, which varies from process to
//! process (old and new code alike). The header is compared as JSON, its length and the
//! data section byte for byte.

mod common;

use mvrefine::model::{Aggregation, Model, ModelConfig, Preset, Transform};
use mvrefine::nn::checkpoint::{self, SavedMoments};
use mvrefine::nn::{Optimizer, Parameters};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-compat-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One parameter as the old code wrote it: its shape and its value, m and v as f32 bits.
struct Recorded {
    name: String,
    dims: Vec<usize>,
    value: Vec<u32>,
    m: Vec<u32>,
    v: Vec<u32>,
}

/// The sidecar: the step, the config and every parameter of the fixture.
fn recorded() -> (u64, serde_json::Value, Vec<Recorded>) {
    let text = std::fs::read_to_string(data("checkpoint-1.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let list = |v: &serde_json::Value| v.as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect::<Vec<u64>>();
    let params = json["parameters"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(name, p)| {
            let bits = |key: &str| list(&p[key]).into_iter().map(|b| b as u32).collect();
            Recorded { name: name.clone(), dims: list(&p["dims"]).into_iter().map(|d| d as usize).collect(), value: bits("value"), m: bits("m"), v: bits("v") }
        })
        .collect();
    (json["step"].as_u64().unwrap(), json["config"].clone(), params)
}

fn bits(t: &mvrefine::Tensor) -> Vec<u32> {
    t.download_f32().unwrap().iter().map(|f| f.to_bits()).collect()
}

/// Fails unless `got` is the safetensors file `expected` up to its metadata's order:
/// the same header length, the same header as JSON, the same data bytes.
fn assert_same_checkpoint_bytes(got: &Path, expected: &Path) {
    let split = |path: &Path| {
        let bytes = std::fs::read(path).unwrap();
        let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
        (len, header, bytes[8 + len..].to_vec())
    };
    let (got, expected_parts) = (split(got), split(expected));
    assert_eq!(got.0, expected_parts.0, "{}: header length", expected.display());
    assert_eq!(got.1, expected_parts.1, "{}: header", expected.display());
    assert!(got.2 == expected_parts.2, "{}: the tensors' bytes differ", expected.display());
}

#[test]
fn the_fixtures_are_the_files_written_before_nn() {
    let sums = std::fs::read_to_string(data("checkpoint-1.sha256")).unwrap();
    let mut checked = 0;
    for line in sums.lines() {
        let (sum, name) = line.split_once("  ").unwrap();
        let got = format!("{:x}", Sha256::digest(std::fs::read(data(name)).unwrap()));
        assert_eq!(got, sum, "tests/data/{name} is not the file the old code wrote");
        checked += 1;
    }
    assert_eq!(checked, 3, "checkpoint-1.sha256 lists the two checkpoints and the sidecar");
}

#[test]
fn a_checkpoint_written_before_nn_loads_its_values_and_moments_and_saves_the_same_bytes() {
    let ctx = common::context();
    let (step, config, recorded) = recorded();
    let dir = scratch("full");
    let mut params = Parameters::new();
    for p in &recorded {
        // Zero until loaded; `regularised` is not in the file.
        params.add(&ctx, &p.name, &p.dims, &vec![0.0; p.value.len()], false).unwrap();
    }
    let optimizer = Optimizer::new(&ctx, &params).unwrap();
    let info = checkpoint::load(&data("checkpoint-1.safetensors"), &params, Some(optimizer.moments())).unwrap();
    assert_eq!((info.step, &info.config), (step, &config));
    for p in &recorded {
        let moment = optimizer.moments().get(&p.name).unwrap();
        assert_eq!(bits(&params.get(&p.name).unwrap().value), p.value, "{}: value", p.name);
        assert_eq!(bits(&moment.m), p.m, "{}: m", p.name);
        assert_eq!(bits(&moment.v), p.v, "{}: v", p.name);
    }
    let again = dir.join("again.safetensors");
    checkpoint::save(&again, &params, SavedMoments::Of(optimizer.moments()), info.step, &info.config).unwrap();
    assert_same_checkpoint_bytes(&again, &data("checkpoint-1.safetensors"));

    // The weights-only file: the same values; the optimiser's moments stay as they were.
    let fresh = Optimizer::new(&ctx, &params).unwrap();
    let info = checkpoint::load(&data("checkpoint-1-weights.safetensors"), &params, Some(fresh.moments())).unwrap();
    assert_eq!(info.step, step);
    for p in &recorded {
        assert_eq!(bits(&params.get(&p.name).unwrap().value), p.value, "{}: value", p.name);
        assert!(bits(&fresh.moments().get(&p.name).unwrap().m).iter().all(|&b| b == 0), "{}: m of a weights-only file", p.name);
    }
    let weights = dir.join("weights.safetensors");
    checkpoint::save(&weights, &params, SavedMoments::None, info.step, &info.config).unwrap();
    assert_same_checkpoint_bytes(&weights, &data("checkpoint-1-weights.safetensors"));
    let _ = std::fs::remove_dir_all(&dir);
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn the_shipped_weights_load_and_export_to_the_same_bytes() {
    let ctx = common::context();
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/tiny-street.safetensors");
    let (model, optimizer, info) = Model::load_for_training(&ctx, &shipped).unwrap();
    assert_eq!(model.config, ModelConfig::new(Preset::Tiny, Aggregation::None, Transform::Off));
    assert_eq!(optimizer.step, info.step);
    // A weights-only file: training from it starts Adam's estimates afresh.
    assert!(optimizer.moments().iter().all(|m| bits(&m.m).iter().chain(&bits(&m.v)).all(|&b| b == 0)));
    let dir = scratch("shipped");
    let again = dir.join("tiny-street.safetensors");
    let train = info.config.get("train").cloned().unwrap_or_default();
    model.save_with(&again, info.step, train, SavedMoments::None).unwrap();
    assert_same_checkpoint_bytes(&again, &shipped);
    let _ = std::fs::remove_dir_all(&dir);
    common::assert_no_validation_messages(&ctx);
}

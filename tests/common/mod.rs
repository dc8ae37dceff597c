//! Shared by the integration tests: a context with the validation layer on, and a
//! check that the work a test did caused no validation message.

#![allow(dead_code)]

use mvrefine::vk::{CacheDir, Context, Options};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Options from the environment, with validation forced on: a validation message
/// fails the test that caused it. The caches (pipelines, specialized kernels) go to a
/// folder under the build's target directory, shared by the test binaries, so tests
/// never touch the user's cache and each kernel is specialized once per build folder.
pub fn options() -> Options {
    let mut options = Options::from_env();
    options.validate = true;
    options.cache_dir = CacheDir::At(std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("test-cache"));
    options
}

pub fn context() -> Context {
    Context::with_options(options()).unwrap_or_else(|e| panic!("cannot create a Vulkan context for the tests: {e}"))
}

/// Fails the test if the validation layer reported anything since the last call.
pub fn assert_no_validation_messages(ctx: &Context) {
    assert!(ctx.validation_enabled(), "the tests need the Khronos validation layer (tools/setup installs it)");
    let messages = ctx.take_validation_messages();
    assert!(messages.is_empty(), "validation messages:\n{}", messages.join("\n"));
}

/// Reproducible test inputs in [-1, 1] (a small LCG is enough).
pub fn uniform(n: usize, seed: u64) -> Vec<f32> {
    mvrefine::dev::harness::lcg_uniform(n, seed)
}

/// The two triangles of every cell of an `nx` × `ny` grid whose (nx + 1)·(ny + 1)
/// vertices are numbered row by row.
pub fn grid_triangles(nx: u32, ny: u32) -> Vec<[u32; 3]> {
    let mut triangles = Vec::with_capacity((2 * nx * ny) as usize);
    for i in 0..ny {
        for j in 0..nx {
            let a = i * (nx + 1) + j;
            triangles.push([a, a + 1, a + nx + 1]);
            triangles.push([a + 1, a + nx + 2, a + nx + 1]);
        }
    }
    triangles
}

/// Every file under `dir` but the hidden ones (the lock, temporaries), with its bytes.
pub fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let (path, name) = (e.path(), e.file_name().to_string_lossy().into_owned());
            if name.starts_with('.') {
                continue;
            }
            if path.is_dir() {
                stack.push(path);
            } else {
                out.insert(path.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&path).unwrap());
            }
        }
    }
    out
}

/// Fails naming the files that differ between two [`files`] snapshots.
pub fn assert_same_files(got: &BTreeMap<PathBuf, Vec<u8>>, expected: &BTreeMap<PathBuf, Vec<u8>>, context: &str) {
    let differ: Vec<String> = got.keys().chain(expected.keys()).filter(|k| got.get(*k) != expected.get(*k)).map(|k| k.display().to_string()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    assert!(differ.is_empty(), "{context}: these files differ from the uninterrupted run's (or exist in one only): {differ:?}");
}

/// A checkpoint's metadata and its tensors' bytes, by name (the metadata's order in the
/// file varies from process to process).
pub fn checkpoint(path: &Path) -> (BTreeMap<String, String>, BTreeMap<String, Vec<u8>>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let metadata = header.metadata().clone().unwrap_or_default().into_iter().collect();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    (metadata, file.tensors().into_iter().map(|(n, t)| (n, t.data().to_vec())).collect())
}

/// A run's metrics.csv without the time column, the only one that differs between runs.
pub fn metrics_rows(run: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
    text.lines().map(|l| l.split(',').enumerate().filter(|(i, _)| *i != 8).map(|(_, f)| f).collect::<Vec<_>>().join(",")).collect()
}

/// A one-run experiment (the baseline, tiny preset, 4 steps on a 5 m street rendered
/// through `rig`): what the kill and full-disk tests interrupt and resume.
pub fn tiny_experiment_config(rig: &str) -> String {
    format!(
        "[data]\nlength = 5.0\nseed = 2\nrig = {rig:?}\nperturbations = 0\n\n[train]\npreset = \"tiny\"\nsteps = 4\nlocations = 1\nviews = 2\nval_every = 2\ncheckpoint_every = 2\nseed = 0\n\n\
         [[run]]\nname = \"baseline\"\naggregation = \"none\"\ntransform = \"off\"\n"
    )
}

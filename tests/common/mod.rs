//! Shared by the integration tests: a context with the validation layer on, and a
//! check that the work a test did caused no validation message.

#![allow(dead_code)]

use mvrefine::vk::{CacheDir, Context, Options};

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
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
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

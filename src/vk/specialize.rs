//! Specializing a kernel's SPIR-V before the driver sees it: the specialization
//! constants become constants, and the branches they decide, with the code only those
//! branches used, are removed (SPIRV-Tools, through `spirv-tools-static`).
//!
//! Why: the conv kernels are unrolled by macros for their largest tile and kernel, and
//! guarded by specialization constants. lavapipe (Mesa 22.3) has no pipeline cache; its
//! `vkCreateComputePipelines` runs NIR over the whole module on every start, and a
//! 1×1 conv's pipeline cost as much as a 3×3 one's. Specialized first, the module the
//! driver gets is a fraction of the size (`mvrefine bench convs --startup`, README).
//!
//! Specialized modules are cached under `<cache dir>/spirv/`, named by kernel,
//! specialization values and a hash of the source module and of the passes (checked
//! again against the file's header), so a warm start skips SPIRV-Tools too. A file
//! that fails any check (torn write, other version, hand edit) is specialized again
//! and rewritten.

use crate::kernels::KernelInfo;
use std::hash::Hasher;
use std::path::{Path, PathBuf};

/// Run after build.rs's `to_ssa`: values are SSA already, so folding the frozen
/// constants (ccp) decides the branches.
const PASSES: &[&str] = &["--freeze-spec-const", "--fold-spec-const-op-composite", "--ccp", "--eliminate-dead-branches", "--eliminate-dead-code-aggressive"];

/// "MVRS" and the layout version of a cached module's file.
const MAGIC: u32 = u32::from_le_bytes(*b"MVRS");
const FORMAT: u32 = 1;
/// Header words: magic, format, source hash (2), payload hash (2), payload words.
const HEADER_WORDS: usize = 7;

/// Whether kernels are specialized before pipeline creation (`MVREFINE_SPECIALIZE`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Specialize {
    /// On CPU devices (lavapipe), where it pays; GPU drivers cache their pipelines.
    #[default]
    Auto,
    Always,
    Never,
}

impl Specialize {
    pub fn from_env_value(value: Option<&str>) -> Specialize {
        match value.map(str::trim) {
            Some("1" | "true" | "yes" | "on") => Specialize::Always,
            Some("0" | "false" | "no" | "off") => Specialize::Never,
            _ => Specialize::Auto,
        }
    }

    pub fn applies_to(self, device_type: ash::vk::PhysicalDeviceType) -> bool {
        match self {
            Specialize::Auto => device_type == ash::vk::PhysicalDeviceType::CPU,
            Specialize::Always => true,
            Specialize::Never => false,
        }
    }
}

/// A specialized module and whether it came from the cache.
pub(crate) struct Specialized {
    pub words: Vec<u32>,
    pub from_cache: bool,
}

/// `kernel`'s module with `spec` (values in the order of `kernel.spec_constants`)
/// frozen in; read from `dir` where cached there, else made and stored there.
pub(crate) fn specialize(kernel: &KernelInfo, source: &[u32], spec: &[u32], dir: Option<&Path>) -> Result<Specialized, String> {
    let source_hash = source_hash(source, spec);
    let file = dir.map(|d| cache_file(d, kernel, spec, source_hash));
    if let Some(words) = file.as_deref().and_then(|f| read_cached(f, source_hash)) {
        return Ok(Specialized { words, from_cache: true });
    }
    let values: Vec<String> = kernel.spec_constants.iter().zip(spec).map(|((id, _), v)| format!("{id}:{v}")).collect();
    let set = format!("--set-spec-const-default-value={}", values.join(" "));
    let flags: Vec<&str> = std::iter::once(set.as_str()).chain(PASSES.iter().copied()).collect();
    let words = spirv_tools_static::optimize(source, &flags)?;
    if let Some(f) = &file {
        if let Err(e) = write_cached(f, source_hash, &words) {
            log::warn!("cannot cache the specialized kernel {} at {}: {e}", kernel.name, f.display());
        }
    }
    Ok(Specialized { words, from_cache: false })
}

/// Named by kernel, values and source hash, so that builds with different kernel
/// sources sharing a cache folder keep their own files instead of overwriting each
/// other's (files of old builds stay; they are small).
fn cache_file(dir: &Path, kernel: &KernelInfo, spec: &[u32], source_hash: u64) -> PathBuf {
    let values: Vec<String> = spec.iter().map(u32::to_string).collect();
    dir.join("spirv").join(format!("{}-{}-{source_hash:016x}.spv", kernel.name, values.join("_")))
}

fn fnv(words: impl IntoIterator<Item = u32>) -> u64 {
    let mut h = fnv::FnvHasher::default();
    for w in words {
        h.write_u32(w);
    }
    h.finish()
}

/// What a cached module was made from: the source, the values and the passes.
fn source_hash(source: &[u32], spec: &[u32]) -> u64 {
    let passes = PASSES.iter().flat_map(|p| p.bytes().map(u32::from));
    fnv(source.iter().copied().chain(spec.iter().copied()).chain(passes).chain([FORMAT]))
}

fn split(h: u64) -> [u32; 2] {
    [h as u32, (h >> 32) as u32]
}

fn read_cached(file: &Path, source_hash: u64) -> Option<Vec<u32>> {
    let bytes = std::fs::read(file).ok()?;
    if bytes.len() % 4 != 0 || bytes.len() < HEADER_WORDS * 4 {
        return None;
    }
    let words: Vec<u32> = bytes.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let (header, payload) = words.split_at(HEADER_WORDS);
    let stale = header[..2] != [MAGIC, FORMAT] || header[2..4] != split(source_hash);
    if stale || header[6] as usize != payload.len() || header[4..6] != split(fnv(payload.iter().copied())) {
        log::info!("ignoring the cached kernel {} (stale or damaged)", file.display());
        return None;
    }
    Some(payload.to_vec())
}

fn write_cached(file: &Path, source_hash: u64, words: &[u32]) -> Result<(), String> {
    if let Some(d) = file.parent() {
        std::fs::create_dir_all(d).map_err(|e| e.to_string())?;
    }
    let [s0, s1] = split(source_hash);
    let [p0, p1] = split(fnv(words.iter().copied()));
    let header = [MAGIC, FORMAT, s0, s1, p0, p1, words.len() as u32];
    let bytes: Vec<u8> = header.iter().chain(words).flat_map(|w| w.to_le_bytes()).collect();
    crate::files::write_atomically(file, &bytes).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_setting_reads_on_off_and_auto() {
        assert_eq!(Specialize::from_env_value(Some("1")), Specialize::Always);
        assert_eq!(Specialize::from_env_value(Some(" off ")), Specialize::Never);
        assert_eq!(Specialize::from_env_value(None), Specialize::Auto);
        assert_eq!(Specialize::from_env_value(Some("maybe")), Specialize::Auto);
        assert!(Specialize::Auto.applies_to(ash::vk::PhysicalDeviceType::CPU));
        assert!(!Specialize::Auto.applies_to(ash::vk::PhysicalDeviceType::DISCRETE_GPU));
    }

    #[test]
    fn spirv_tools_failures_are_errors_not_crashes() {
        let e = spirv_tools_static::optimize(&[0x0723_0203, 1, 2], &["--ccp"]).unwrap_err();
        assert!(!e.is_empty());
        let e = spirv_tools_static::optimize(&[0x0723_0203], &["--no-such-pass"]).unwrap_err();
        assert!(e.contains("pass flag"), "{e}");
    }

    #[test]
    fn a_specialized_kernel_has_no_specialization_constants_left_and_is_smaller() {
        use crate::kernels::{ids, KernelId};
        let kernel: KernelId = ids::CONV2D_SG_ROWS_P16C2_NOBIAS;
        let info = kernel.info();
        let source: Vec<u32> = ash::util::read_spv(&mut std::io::Cursor::new(info.spirv)).unwrap();
        // A 1×1 stride-1 conv: the 3×3 taps, the third input row and most window
        // slices are decided away.
        let spec = [1, 1, 1, 8, 1, 0];
        assert_eq!(spec.len(), info.spec_constants.len());
        let s = specialize(info, &source, &spec, None).unwrap();
        assert!(!s.from_cache);
        const OP_SPEC_CONSTANT: u32 = 50;
        let mut i = 5;
        while i < s.words.len() {
            assert_ne!(s.words[i] & 0xffff, OP_SPEC_CONSTANT, "a specialization constant is left");
            i += (s.words[i] >> 16).max(1) as usize;
        }
        assert!(s.words.len() * 3 < source.len(), "{} words from {}", s.words.len(), source.len());
    }
}

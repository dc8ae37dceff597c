//! SPIRV-Tools' optimizer passes on a SPIR-V module, through Debian's static
//! archives (the same ones the kernels' compiler links) and a small C++ shim.
//! Used at build time (passes that hold for every specialization) and at run time
//! (specializing a kernel before the driver sees it: src/vk/specialize.rs).

use std::ffi::{c_char, c_int, CStr, CString};

extern "C" {
    fn mvr_spirv_optimize(
        words: *const u32,
        word_count: usize,
        flags: *const *const c_char,
        flag_count: usize,
        out: *mut *mut u32,
        out_words: *mut usize,
        message: *mut *mut c_char,
    ) -> c_int;
    fn mvr_spirv_free(p: *mut std::ffi::c_void);
}

/// Runs the passes that `flags` name, spelled as spirv-opt's command-line flags
/// (`--ccp`, `--set-spec-const-default-value=0:3 1:1`), in order. Errors carry
/// SPIRV-Tools' own messages.
pub fn optimize(words: &[u32], flags: &[&str]) -> Result<Vec<u32>, String> {
    let owned: Vec<CString> = flags.iter().map(|f| CString::new(*f).map_err(|_| format!("pass flag {f:?} holds a NUL byte"))).collect::<Result<_, _>>()?;
    let pointers: Vec<*const c_char> = owned.iter().map(|f| f.as_ptr()).collect();
    let mut out: *mut u32 = std::ptr::null_mut();
    let mut out_words = 0usize;
    let mut message: *mut c_char = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the lengths given; the shim writes only the
    // three out-parameters and allocates what it returns with malloc.
    let code = unsafe { mvr_spirv_optimize(words.as_ptr(), words.len(), pointers.as_ptr(), pointers.len(), &mut out, &mut out_words, &mut message) };
    let text = if message.is_null() {
        String::new()
    } else {
        // SAFETY: the shim wrote a NUL-terminated string; freed right after copying.
        let s = unsafe { CStr::from_ptr(message) }.to_string_lossy().into_owned();
        unsafe { mvr_spirv_free(message.cast()) };
        s
    };
    if code != 0 || out.is_null() {
        return Err(if text.is_empty() { format!("SPIRV-Tools failed (code {code})") } else { text.trim_end().to_string() });
    }
    // SAFETY: on success `out` holds `out_words` words allocated by the shim.
    let result = unsafe { std::slice::from_raw_parts(out, out_words) }.to_vec();
    unsafe { mvr_spirv_free(out.cast()) };
    Ok(result)
}

// Tested from the mvrefine crate (src/vk/specialize.rs), whose tests CI runs.

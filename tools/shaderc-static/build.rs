//! Links the static archives that Debian's `libshaderc_combined.a` leaves undefined.
//! The libraries are linked whole so that their position on the linker's command line
//! (which Cargo chooses) does not matter. SPIRV-Tools, which glslang also needs, comes
//! from `spirv-tools-static` (this crate depends on it), so that a binary holds one copy.

const ARCHIVES: &[&str] = &[
    "glslang",
    "MachineIndependent",
    "GenericCodeGen",
    "OSDependent",
    "OGLCompiler",
    "HLSL",
    "SPIRV",
    "glslang-default-resource-limits",
];

fn main() {
    let dir = std::env::var("SHADERC_LIB_DIR").unwrap_or_else(|_| "/usr/lib/x86_64-linux-gnu".into());
    println!("cargo:rerun-if-env-changed=SHADERC_LIB_DIR");
    println!("cargo:rustc-link-search=native={dir}");
    for name in ARCHIVES {
        println!("cargo:rustc-link-lib=static:+whole-archive={name}");
    }
    println!("cargo:rustc-link-lib=dylib=stdc++");
}

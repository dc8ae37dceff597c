//! Compiles the C++ shim over `spvtools::Optimizer` and links Debian's static
//! SPIRV-Tools archives after it (only the objects a binary needs are pulled in). Not
//! bundled into the rlib: the final link takes them from the system folder once, for
//! the shim and for glslang (shaderc-static depends on this crate for them).
//! Debian's SPIRV-Tools 2023.1 has no C API for the optimizer, hence the shim.

fn main() {
    let dir = std::env::var("SHADERC_LIB_DIR").unwrap_or_else(|_| "/usr/lib/x86_64-linux-gnu".into());
    println!("cargo:rerun-if-env-changed=SHADERC_LIB_DIR");
    println!("cargo:rerun-if-changed=src/shim.cpp");
    cc::Build::new().cpp(true).std("c++17").file("src/shim.cpp").warnings(true).compile("spirv_tools_shim");
    println!("cargo:rustc-link-search=native={dir}");
    println!("cargo:rustc-link-lib=static:-bundle=SPIRV-Tools-opt");
    println!("cargo:rustc-link-lib=static:-bundle=SPIRV-Tools");
    println!("cargo:rustc-link-lib=dylib=stdc++");
}

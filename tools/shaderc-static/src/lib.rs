//! Empty on purpose: this crate exists for its build script, which tells the linker
//! where Debian's static glslang archives are (SPIRV-Tools comes through
//! `spirv-tools-static`, below). Debian's
//! `libshaderc_combined.a` holds only shaderc's own objects, so without these the
//! build script of `mvrefine` (which compiles the kernels) fails to link.

extern crate spirv_tools_static;

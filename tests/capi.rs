//! The C ABI: include/mvrefine.h against src/api/ffi.rs (every prototype, the status
//! codes, mvr_camera's fields, the exported symbols), bad calls (null handles and
//! pointers, wrong buffer sizes, a checkpoint of another preset, a device that cannot
//! be created, calls after destroy, the bad-input corpus's meshes, rigs and
//! checkpoints: a status and a message each, never a crash), and
//! the examples built and run: examples/c (its corrected depth the Rust API's bit for
//! bit), examples/cmake against `tools/install`'s package (where cmake is installed),
//! examples/python through ctypes (where python3 is).

use mvrefine::api::ffi::*;
use mvrefine::data::synth::{self, SynthConfig};
use mvrefine::{Engine, Mesh, Refiner, Renderer, Rig};
use std::ffi::{c_char, CStr, CString};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::ptr::{null, null_mut};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/tiny-street.safetensors");
const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-capi-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Where cargo put the libraries (libmvrefine.so, libmvrefine.a) it built for the tests
/// (deps/: only a `cargo build --lib` copies them beside the binaries).
fn lib_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_mvrefine")).parent().unwrap().join("deps")
}

fn text(o: &Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn run_ok(cmd: &mut Command) -> Output {
    let o = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(o.status.success(), "{cmd:?}:\n{}", text(&o));
    assert!(!String::from_utf8_lossy(&o.stderr).contains("vulkan:"), "validation messages:\n{}", text(&o));
    o
}

fn has(tool: &str) -> bool {
    Command::new(tool).arg("--version").output().is_ok_and(|o| o.status.success())
}

// ------------------------------------------------------------ the header against the Rust side

/// C type of a Rust FFI type, spaces around `*` removed (`*mut *mut MvrEngine` → `mvr_engine**`).
fn c_type(rust: &str) -> String {
    let t = rust.trim();
    if let Some(rest) = t.strip_prefix("*const ") {
        return format!("const {}*", c_type(rest));
    }
    if let Some(rest) = t.strip_prefix("*mut ") {
        return format!("{}*", c_type(rest));
    }
    if let Some(inner) = t.strip_prefix('[').and_then(|a| a.strip_suffix(']')) {
        let (element, n) = inner.split_once(';').unwrap();
        return format!("{}[{}]", c_type(element), n.trim());
    }
    match t {
        "c_char" => "char".into(),
        "f32" => "float".into(),
        "f64" => "double".into(),
        "u32" => "uint32_t".into(),
        "u64" => "uint64_t".into(),
        "i32" => "int".into(),
        "usize" => "size_t".into(),
        "bool" => "bool".into(),
        _ => {
            let name = t.strip_prefix("Mvr").unwrap_or_else(|| panic!("no C name for the Rust type {t}"));
            format!("mvr{}", snake(name, '_'))
        }
    }
}

/// `NullPointer` → `_null_pointer` (with `sep` before each capital).
fn snake(camel: &str, sep: char) -> String {
    camel.chars().flat_map(|c| if c.is_ascii_uppercase() { vec![sep, c.to_ascii_lowercase()] } else { vec![c] }).collect()
}

/// A C declaration `type name` as (canonical type, name).
fn c_decl(decl: &str) -> (String, String) {
    let decl = decl.split_whitespace().collect::<Vec<_>>().join(" ").replace(" *", "*").replace("* ", "*");
    let (ty, name) = decl.rsplit_once(['*', ' ']).map(|(t, n)| (decl[..t.len() + 1].trim().to_string(), n.to_string())).unwrap();
    match name.split_once('[') {
        Some((n, dims)) => (format!("{ty}[{dims}"), n.to_string()),
        None => (ty, name),
    }
}

/// C source without its `/* … */` comments.
fn without_comments(source: &str) -> String {
    let mut out = String::new();
    let mut rest = source;
    while let Some(start) = rest.find("/*") {
        out.push_str(&rest[..start]);
        rest = rest[start..].split_once("*/").map_or("", |(_, after)| after);
        out.push(' ');
    }
    out + rest
}

#[test]
fn the_header_declares_what_the_library_exports() {
    let header = std::fs::read_to_string(format!("{ROOT}/include/mvrefine.h")).unwrap();
    let rust = std::fs::read_to_string(format!("{ROOT}/src/api/ffi.rs")).unwrap();
    let flat = |s: &str| s.split_whitespace().collect::<Vec<_>>().join(" ");
    let header_flat = flat(&without_comments(&header));

    // Prototypes: return type, name, parameter types in order.
    let mut c_functions = Vec::new();
    for part in header_flat.split(';') {
        let Some((head, params)) = part.trim().split_once('(') else { continue };
        if !head.contains("mvr_") || head.contains("typedef") || !params.ends_with(')') {
            continue;
        }
        let (ret, name) = c_decl(head);
        let params = params.trim_end_matches(')');
        let types: Vec<String> = if params.trim() == "void" { vec![] } else { params.split(',').map(|p| c_decl(p).0).collect() };
        c_functions.push((name, ret, types));
    }
    let mut rust_functions = Vec::new();
    for part in flat(&rust).split("extern \"C\" fn ").skip(1) {
        let (name, rest) = part.split_once('(').unwrap();
        let (params, rest) = rest.split_once(')').unwrap();
        let ret = rest.trim_start().strip_prefix("->").unwrap().split('{').next().unwrap();
        let types: Vec<String> = params.split(',').filter(|p| !p.trim().is_empty()).map(|p| c_type(p.split_once(':').unwrap().1)).collect();
        rust_functions.push((name.to_string(), c_type(ret), types));
    }
    c_functions.sort();
    rust_functions.sort();
    assert!(rust_functions.len() >= 20, "{rust_functions:?}");
    assert_eq!(c_functions, rust_functions, "include/mvrefine.h and src/api/ffi.rs disagree");

    // The status codes: names and values.
    let c_status: Vec<(String, u32)> = header_flat.split("typedef enum mvr_status {").nth(1).unwrap().split('}').next().unwrap().split(',').map(|e| {
        let (n, v) = e.split_once('=').unwrap();
        (n.trim().trim_start_matches("MVR_").trim_start_matches("ERROR_").to_string(), v.trim().parse().unwrap())
    }).collect();
    let enum_body = rust.split("pub enum MvrStatus {").nth(1).unwrap().split('}').next().unwrap();
    let rust_status: Vec<(String, u32)> = enum_body.lines().map(str::trim).filter(|l| !l.starts_with("///") && l.contains('=')).map(|l| {
        let (n, v) = l.trim_end_matches(',').split_once('=').unwrap();
        (snake(n.trim(), '_').trim_start_matches('_').to_uppercase(), v.trim().parse().unwrap())
    }).collect();
    assert_eq!(c_status, rust_status);

    // The structs' fields.
    // The map's structs are the Rust API's (src/api/map.rs), aliased in ffi.rs.
    let map_rust = std::fs::read_to_string(format!("{ROOT}/src/api/map.rs")).unwrap();
    assert!(rust.contains("pub type MvrMapOptions = MapOptions;") && rust.contains("pub type MvrMapStats = MapStats;"));
    for (c_name, source, rust_name) in [("mvr_camera", &rust, "MvrCamera"), ("mvr_map_options", &map_rust, "MapOptions"), ("mvr_map_stats", &map_rust, "MapStats")] {
        let c_fields: Vec<(String, String)> = header_flat.split(&format!("typedef struct {c_name} {{")).nth(1).unwrap().split('}').next().unwrap().split(';').filter(|f| !f.trim().is_empty()).map(c_decl).map(|(t, n)| (n, t)).collect();
        let struct_body = source.split(&format!("pub struct {rust_name} {{")).nth(1).unwrap().split('}').next().unwrap();
        let rust_fields: Vec<(String, String)> = struct_body.lines().filter_map(|l| l.trim().strip_prefix("pub ")).map(|f| {
            let (n, t) = f.trim_end_matches(',').split_once(':').unwrap();
            (n.trim().to_string(), c_type(t))
        }).collect();
        assert_eq!(c_fields, rust_fields, "{c_name}");
    }

    // The shared library exports every function the header declares.
    if has("nm") {
        let o = run_ok(Command::new("nm").args(["-D", "--defined-only"]).arg(lib_dir().join("libmvrefine.so")));
        let symbols = String::from_utf8_lossy(&o.stdout);
        for (name, _, _) in &c_functions {
            assert!(symbols.lines().any(|l| l.ends_with(&format!(" {name}"))), "libmvrefine.so does not export {name}");
        }
    } else {
        println!("nm not found: the exported symbols are not checked");
    }
}

// ------------------------------------------------------------------------------- bad calls

fn last_error() -> String {
    // SAFETY: mvr_last_error returns a valid NUL-terminated string.
    unsafe { CStr::from_ptr(mvr_last_error()) }.to_string_lossy().into_owned()
}

/// Asserts `status` and that the message contains `needle`.
fn expect(status: MvrStatus, want: MvrStatus, needle: &str) {
    let message = last_error();
    assert_eq!(status, want, "message: {message}");
    assert!(message.contains(needle), "expected {needle:?} in {message:?}");
}

fn c(s: &str) -> CString {
    CString::new(s).unwrap()
}

fn engine() -> *mut MvrEngine {
    let mut e = null_mut();
    // SAFETY: a valid out pointer.
    assert_eq!(unsafe { mvr_engine_create(null(), &mut e) }, MvrStatus::Ok, "{}", last_error());
    e
}

/// A triangle 5 m in front of the origin, as a mesh handle.
fn triangle() -> *mut MvrMesh {
    let positions = [-9.0f32, -9.0, 5.0, 9.0, -9.0, 5.0, 0.0, 9.0, 5.0];
    let mut m = null_mut();
    // SAFETY: the arrays hold what the counts say.
    assert_eq!(unsafe { mvr_mesh_create(positions.as_ptr(), 3, null(), [0u32, 1, 2].as_ptr(), 1, &mut m) }, MvrStatus::Ok, "{}", last_error());
    m
}

fn camera(width: u32, height: u32) -> MvrCamera {
    let mut world_from_camera = [0.0; 16];
    (0..4).for_each(|i| world_from_camera[5 * i] = 1.0);
    MvrCamera { width, height, fx: 72.0, fy: 72.0, cx: (width as f64 - 1.0) / 2.0, cy: (height as f64 - 1.0) / 2.0, world_from_camera }
}

/// The corpus files of `folder` (tests/bad_inputs/) whose name ends with `suffix`.
fn corpus(folder: &str, suffix: &str) -> Vec<PathBuf> {
    let dir = Path::new(ROOT).join("tests/bad_inputs").join(folder);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.path()).filter(|p| p.to_string_lossy().ends_with(suffix)).collect();
    files.sort();
    files
}

/// The names of the corpus files that must load (their case's error is "OK": valid
/// oddities and untidy real-world meshes).
fn corpus_files_that_load() -> std::collections::HashSet<String> {
    let text = std::fs::read_to_string(Path::new(ROOT).join("tests/bad_inputs/cases.toml")).unwrap();
    let manifest: toml::Table = toml::from_str(&text).unwrap();
    let cases = manifest["case"].as_array().unwrap();
    let ok = cases.iter().filter(|c| c.get("error").and_then(|e| e.as_str()) == Some("OK"));
    ok.filter_map(|c| Some(Path::new(c.get("file")?.as_str()?).file_name()?.to_string_lossy().into_owned())).collect()
}

#[test]
fn the_bad_input_corpus_through_the_c_abi_gives_statuses_and_messages_never_a_crash() {
    let e = engine();
    let mut refused = 0;
    let loads = corpus_files_that_load();
    assert!(loads.contains("face_of_200_vertices.obj"), "{loads:?}");
    // SAFETY (this whole test): valid strings and out pointers.
    unsafe {
        for path in corpus("obj", ".obj").into_iter().chain(corpus("ply", ".ply")) {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            let mut mesh = null_mut();
            let status = mvr_mesh_load(c(path.to_str().unwrap()).as_ptr(), &mut mesh);
            if loads.contains(&name) {
                assert_eq!(status, MvrStatus::Ok, "{name}: {}", last_error());
                assert_eq!(mvr_mesh_destroy(mesh), MvrStatus::Ok);
                continue;
            }
            let message = last_error();
            assert!(matches!(status, MvrStatus::File | MvrStatus::InvalidArgument), "{name}: {status:?} {message}");
            assert!(mesh.is_null(), "{name}: a handle for a refused mesh");
            assert!(message.contains(&name) || message.contains("bad_material.mtl"), "{name}: {message}");
            refused += 1;
        }
        for path in corpus("rig", ".toml") {
            let mut rig = null_mut();
            expect(mvr_rig_load(c(path.to_str().unwrap()).as_ptr(), &mut rig), MvrStatus::File, &path.file_name().unwrap().to_string_lossy());
            refused += 1;
        }
        for path in corpus("safetensors", ".safetensors") {
            let mut refiner = null_mut();
            let status = mvr_refiner_load(e, c(path.to_str().unwrap()).as_ptr(), &mut refiner);
            let message = last_error();
            assert!(matches!(status, MvrStatus::File | MvrStatus::InvalidArgument | MvrStatus::Mismatch), "{}: {status:?} {message}", path.display());
            assert!(refiner.is_null());
            refused += 1;
        }
        assert_eq!(mvr_engine_destroy(e), MvrStatus::Ok);
    }
    println!("{refused} corpus files refused through the C ABI");
}

#[test]
fn null_handles_and_pointers_are_refused() {
    // SAFETY (this whole test): the calls get null where the header allows a pointer.
    unsafe {
        expect(mvr_engine_create(null(), null_mut()), MvrStatus::NullPointer, "`out` is null");
        let mut m = null_mut();
        expect(mvr_mesh_load(null(), &mut m), MvrStatus::NullPointer, "`path` is null");
        assert!(m.is_null(), "nothing is written on failure");
        expect(mvr_mesh_create(null(), 3, null(), [0u32, 1, 2].as_ptr(), 1, &mut m), MvrStatus::NullPointer, "`positions` is null");
        expect(mvr_renderer_render(null_mut(), &camera(144, 48), 1, null_mut(), 0, null_mut(), 0), MvrStatus::NullPointer, "mvr_renderer handle is null");
        expect(mvr_refiner_correct(null_mut(), null(), 0, null(), 0, null(), 0, null_mut(), 0), MvrStatus::NullPointer, "mvr_refiner handle is null");
        expect(mvr_engine_destroy(null_mut()), MvrStatus::NullPointer, "null");
        expect(mvr_rig_view_count(null(), null_mut()), MvrStatus::NullPointer, "mvr_rig handle is null");
        let mut rig = null_mut();
        assert_eq!(mvr_rig_load(c(RIG).as_ptr(), &mut rig), MvrStatus::Ok);
        expect(mvr_rig_view_count(rig, null_mut()), MvrStatus::NullPointer, "`count` is null");
        expect(mvr_rig_cameras(rig, null(), null_mut(), 4), MvrStatus::NullPointer, "`world_from_pose` is null");
        let e = engine();
        let mesh = triangle();
        expect(mvr_renderer_create(e, mesh, null_mut()), MvrStatus::NullPointer, "`out` is null");
        let mut r = null_mut();
        assert_eq!(mvr_renderer_create(e, mesh, &mut r), MvrStatus::Ok, "{}", last_error());
        let mut ids = vec![0u32; 48 * 144];
        expect(mvr_renderer_render(r, &camera(144, 48), 1, null_mut(), 8 * 48 * 144, ids.as_mut_ptr(), ids.len()), MvrStatus::NullPointer, "`features` is null");
        expect(mvr_refiner_load(e, null(), &mut null_mut()), MvrStatus::NullPointer, "`checkpoint` is null");
        for status in [mvr_renderer_destroy(r), mvr_mesh_destroy(mesh), mvr_rig_destroy(rig), mvr_engine_destroy(e)] {
            assert_eq!(status, MvrStatus::Ok);
        }
        // A success clears the message.
        assert_eq!(mvr_rig_load(c(RIG).as_ptr(), &mut rig), MvrStatus::Ok);
        assert_eq!(last_error(), "");
        assert_eq!(mvr_rig_destroy(rig), MvrStatus::Ok);
        assert_eq!(CStr::from_ptr(mvr_version()).to_str().unwrap(), env!("CARGO_PKG_VERSION"));
    }
}

#[test]
fn wrong_buffer_sizes_and_bad_arguments_are_refused() {
    // SAFETY (this whole test): every buffer holds at least the length passed with it.
    unsafe {
        let e = engine();
        let mesh = triangle();
        let mut r = null_mut();
        assert_eq!(mvr_renderer_create(e, mesh, &mut r), MvrStatus::Ok, "{}", last_error());
        let cams = [camera(144, 48), camera(144, 48)];
        let n = 2 * 48 * 144;
        let (mut features, mut ids) = (vec![0f32; 8 * n], vec![0u32; n]);
        expect(mvr_renderer_render(r, cams.as_ptr(), 2, features.as_mut_ptr(), 8 * n - 1, ids.as_mut_ptr(), n), MvrStatus::BufferSize, &format!("expected {}", 8 * n));
        expect(mvr_renderer_render(r, cams.as_ptr(), 2, features.as_mut_ptr(), 8 * n, ids.as_mut_ptr(), n / 2), MvrStatus::BufferSize, &format!("expected {n}"));
        expect(mvr_renderer_render(r, cams.as_ptr(), 0, features.as_mut_ptr(), 8 * n, ids.as_mut_ptr(), n), MvrStatus::InvalidArgument, "at least one camera");
        let mixed = [camera(144, 48), camera(72, 24)];
        expect(mvr_renderer_render(r, mixed.as_ptr(), 2, features.as_mut_ptr(), 8 * n, ids.as_mut_ptr(), n), MvrStatus::Mismatch, "one size a call");
        let mut skewed = camera(144, 48);
        skewed.world_from_camera[1] = 0.5;
        expect(mvr_renderer_render(r, &skewed, 1, features.as_mut_ptr(), 8 * n / 2, ids.as_mut_ptr(), n / 2), MvrStatus::InvalidArgument, "world_from_camera");
        assert_eq!(mvr_renderer_render(r, cams.as_ptr(), 2, features.as_mut_ptr(), 8 * n, ids.as_mut_ptr(), n), MvrStatus::Ok, "{}", last_error());
        assert!(features[..n / 2].iter().any(|&d| (d - 0.2).abs() < 1e-4), "the triangle at 5 m is seen");

        let mut refiner = null_mut();
        assert_eq!(mvr_refiner_load(e, c(WEIGHTS).as_ptr(), &mut refiner), MvrStatus::Ok, "{}", last_error());
        let (mut w, mut h) = (0, 0);
        assert_eq!(mvr_refiner_image_size(refiner, &mut w, &mut h), MvrStatus::Ok);
        assert_eq!((w, h), (144, 48));
        let mut out = vec![0f32; n];
        expect(mvr_refiner_correct(refiner, cams.as_ptr(), 2, features.as_ptr(), 8 * n, ids.as_ptr(), n, out.as_mut_ptr(), n - 1), MvrStatus::BufferSize, "`idepth` has");
        expect(mvr_refiner_correct(refiner, cams.as_ptr(), 2, features.as_ptr(), 8 * n + 1, ids.as_ptr(), n, out.as_mut_ptr(), n), MvrStatus::BufferSize, "`features` has");
        expect(mvr_refiner_correct(refiner, cams.as_ptr(), 2, features.as_ptr(), 8 * n, ids.as_ptr(), 1, out.as_mut_ptr(), n), MvrStatus::BufferSize, "`ids` has");
        assert_eq!(mvr_refiner_correct(refiner, cams.as_ptr(), 2, features.as_ptr(), 8 * n, ids.as_ptr(), n, out.as_mut_ptr(), n), MvrStatus::Ok, "{}", last_error());

        let mut rig = null_mut();
        assert_eq!(mvr_rig_load(c(RIG).as_ptr(), &mut rig), MvrStatus::Ok);
        let mut rig_cams = [MvrCamera::default(); 4];
        let pose = camera(1, 1).world_from_camera;
        expect(mvr_rig_cameras(rig, pose.as_ptr(), rig_cams.as_mut_ptr(), 3), MvrStatus::BufferSize, "expected 4");
        // Files that are not what they should be, and a preset that does not exist.
        let mut m = null_mut();
        expect(mvr_mesh_load(c("/nonexistent/mesh.obj").as_ptr(), &mut m), MvrStatus::File, "/nonexistent/mesh.obj");
        expect(mvr_rig_load(c(WEIGHTS).as_ptr(), &mut null_mut()), MvrStatus::File, "rig");
        expect(mvr_refiner_load(e, c(RIG).as_ptr(), &mut null_mut()), MvrStatus::File, "default-48x144.toml");
        expect(mvr_refiner_init(e, c("huge").as_ptr(), 0, &mut null_mut()), MvrStatus::InvalidArgument, "unknown preset");
        expect(mvr_mesh_create([0f32; 9].as_ptr(), 3, null(), [0u32, 1, 7].as_ptr(), 1, &mut m), MvrStatus::InvalidArgument, "out of range");
        expect(mvr_mesh_create([0f32, 0.0, f32::NAN].as_ptr(), 1, null(), [0u32, 0, 0].as_ptr(), 1, &mut m), MvrStatus::InvalidArgument, "not finite");
        let bad_utf8 = [0xffu8 as c_char, 0];
        expect(mvr_mesh_load(bad_utf8.as_ptr(), &mut m), MvrStatus::InvalidArgument, "not UTF-8");
        for status in [mvr_rig_destroy(rig), mvr_refiner_destroy(refiner), mvr_renderer_destroy(r), mvr_mesh_destroy(mesh), mvr_engine_destroy(e)] {
            assert_eq!(status, MvrStatus::Ok);
        }
    }
}

#[test]
fn a_checkpoint_of_another_preset_is_a_mismatch() {
    // SAFETY: every buffer holds the length passed with it.
    unsafe {
        let e = engine();
        let mut paper = null_mut();
        assert_eq!(mvr_refiner_init(e, c("paper").as_ptr(), 0, &mut paper), MvrStatus::Ok, "{}", last_error());
        let (mut w, mut h) = (0, 0);
        assert_eq!(mvr_refiner_image_size(paper, &mut w, &mut h), MvrStatus::Ok);
        assert_eq!((w, h), (288, 96));
        // Views of the tiny preset's 48×144 given to the paper preset's network.
        let n = 48 * 144;
        let (features, ids, mut out) = (vec![0f32; 8 * n], vec![0u32; n], vec![0f32; n]);
        expect(mvr_refiner_correct(paper, &camera(144, 48), 1, features.as_ptr(), 8 * n, ids.as_ptr(), n, out.as_mut_ptr(), n), MvrStatus::Mismatch, "the checkpoint is of the paper preset");
        assert_eq!(mvr_refiner_destroy(paper), MvrStatus::Ok);
        assert_eq!(mvr_engine_destroy(e), MvrStatus::Ok);
    }
}

#[test]
fn a_device_that_cannot_be_created_is_a_device_error() {
    let mut e = null_mut();
    // SAFETY: valid strings and out pointer.
    unsafe {
        expect(mvr_engine_create(c("no-such-gpu").as_ptr(), &mut e), MvrStatus::Device, "\"no-such-gpu\" (MVREFINE_DEVICE, or the embedding's choice) matches no device");
        expect(mvr_engine_create(c("99").as_ptr(), &mut e), MvrStatus::Device, "\"99\"");
    }
    assert!(e.is_null());
    // No Vulkan driver at all: a process of its own, since the loader reads the variable once.
    let o = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "no_driver_child", "--nocapture", "--include-ignored"])
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .env("MVREFINE_CAPI_CHILD", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("no driver: status Device"), "{}", text(&o));
}

/// Run by the test above in a process without a Vulkan driver.
#[test]
#[ignore = "run by a_device_that_cannot_be_created_is_a_device_error in a process of its own"]
fn no_driver_child() {
    if std::env::var_os("MVREFINE_CAPI_CHILD").is_none() {
        return;
    }
    let mut e = null_mut();
    // SAFETY: a valid out pointer.
    let status = unsafe { mvr_engine_create(null(), &mut e) };
    let message = last_error();
    assert!(message.contains("mesa-vulkan-drivers"), "{message}");
    println!("no driver: status {status:?}: {message}");
    assert_eq!(status, MvrStatus::Device);
}

#[test]
fn calls_after_destroy_and_foreign_handles_are_refused() {
    // SAFETY (this whole test): the handles passed are stale, foreign or garbage on
    // purpose; the library must not dereference them.
    unsafe {
        let mesh = triangle();
        assert_eq!(mvr_mesh_destroy(mesh), MvrStatus::Ok);
        expect(mvr_mesh_destroy(mesh), MvrStatus::InvalidHandle, "not a live mvr_mesh");
        let e = engine();
        expect(mvr_renderer_create(e, mesh, &mut null_mut()), MvrStatus::InvalidHandle, "not a live mvr_mesh");
        // A handle of another kind, and numbers that were never handles.
        let live = triangle();
        expect(mvr_renderer_create(live as *mut MvrEngine, live, &mut null_mut()), MvrStatus::InvalidHandle, "is an mvr_mesh, not an mvr_engine");
        expect(mvr_engine_destroy(0x1234 as *mut MvrEngine), MvrStatus::InvalidHandle, "not a live mvr_engine");
        let mut on_stack = 0u64;
        expect(mvr_refiner_destroy(&mut on_stack as *mut u64 as *mut MvrRefiner), MvrStatus::InvalidHandle, "not a live mvr_refiner");
        // A renderer and a refiner used after their engine is destroyed still work (they
        // hold it); after their own destroy they are refused.
        let (mut r, mut refiner) = (null_mut(), null_mut());
        assert_eq!(mvr_renderer_create(e, live, &mut r), MvrStatus::Ok, "{}", last_error());
        assert_eq!(mvr_refiner_load(e, c(WEIGHTS).as_ptr(), &mut refiner), MvrStatus::Ok, "{}", last_error());
        assert_eq!(mvr_engine_destroy(e), MvrStatus::Ok);
        expect(mvr_refiner_load(e, c(WEIGHTS).as_ptr(), &mut null_mut()), MvrStatus::InvalidHandle, "not a live mvr_engine");
        let n = 48 * 144;
        let (mut features, mut ids) = (vec![0f32; 8 * n], vec![0u32; n]);
        assert_eq!(mvr_renderer_render(r, &camera(144, 48), 1, features.as_mut_ptr(), 8 * n, ids.as_mut_ptr(), n), MvrStatus::Ok, "{}", last_error());
        assert_eq!(mvr_renderer_destroy(r), MvrStatus::Ok);
        expect(mvr_renderer_render(r, &camera(144, 48), 1, features.as_mut_ptr(), 8 * n, ids.as_mut_ptr(), n), MvrStatus::InvalidHandle, "not a live mvr_renderer");
        assert_eq!(mvr_refiner_destroy(refiner), MvrStatus::Ok);
        let mut out = vec![0f32; n];
        expect(mvr_refiner_correct(refiner, &camera(144, 48), 1, features.as_ptr(), 8 * n, ids.as_ptr(), n, out.as_mut_ptr(), n), MvrStatus::InvalidHandle, "not a live mvr_refiner");
        assert_eq!(mvr_mesh_destroy(live), MvrStatus::Ok);
    }
}

// -------------------------------------------------------------------------------- examples

/// A 10 m street (seed 1) and the Rust API's corrected depth at its first location.
fn street_and_rust_result(dir: &Path) -> (synth::Written, Vec<u8>) {
    let scene = synth::write(&SynthConfig { length: 10.0, seed: 1, ..SynthConfig::default() }, &dir.join("scene")).unwrap();
    let text = std::fs::read_to_string(&scene.trajectory).unwrap();
    let first: Vec<f64> = text.lines().next().unwrap().split_whitespace().map(|v| v.parse().unwrap()).collect();
    let pose: [f64; 16] = std::array::from_fn(|i| if i < 12 { first[i] } else if i == 15 { 1.0 } else { 0.0 });
    let cameras = Rig::load(Path::new(RIG)).unwrap().cameras(&pose);
    let engine = Engine::new().unwrap();
    let views = Renderer::new(&engine, &Mesh::load(&scene.lq).unwrap()).unwrap().render(&cameras).unwrap();
    let corrected = Refiner::load(&engine, WEIGHTS).unwrap().correct(&views).unwrap();
    assert!(engine.take_validation_messages().is_empty());
    (scene, corrected.iter().flat_map(|i| i.data.iter().flat_map(|v| v.to_ne_bytes())).collect())
}

/// The example's arguments after the program: the scene, the rig, the weights, `out`.
fn example_args(scene: &synth::Written, out: &Path) -> Vec<String> {
    [scene.lq.as_path(), &scene.hq, &scene.trajectory, Path::new(RIG), Path::new(WEIGHTS), out].iter().map(|p| p.display().to_string()).collect()
}

/// The two iMAE figures an example printed: before, after.
fn printed_imae(stdout: &str) -> (f64, f64) {
    let value = |label: &str| stdout.lines().find_map(|l| l.strip_prefix(label)).unwrap_or_else(|| panic!("no {label:?} in {stdout}")).trim().parse::<f64>().unwrap();
    (value("iMAE before:"), value("iMAE after:"))
}

#[test]
fn the_examples_give_the_rust_apis_bits() {
    let d = scratch("examples");
    let (scene, rust) = street_and_rust_result(&d);
    assert_eq!(rust.len(), 4 * 48 * 144 * 4);

    // examples/c: compiled as C99 with every warning an error, linked to the cdylib.
    let exe = d.join("correct_views");
    run_ok(Command::new("cc").args(["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O1"]).arg(format!("-I{ROOT}/include")).arg(format!("{ROOT}/examples/c/correct_views.c")).arg("-o").arg(&exe).arg(format!("-L{}", lib_dir().display())).arg("-lmvrefine").arg(format!("-Wl,-rpath,{}", lib_dir().display())).arg("-lm"));
    let out = d.join("c.f32");
    let o = run_ok(Command::new(&exe).args(example_args(&scene, &out)));
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let (before, after) = printed_imae(&stdout);
    assert!(stdout.contains("4 views of 144x48") && after < 0.85 * before, "{stdout}");
    assert!(std::fs::read(&out).unwrap() == rust, "the C example's depth differs from the Rust API's");

    // examples/cmake, against the package tools/install writes (from this build's libraries).
    if has("cmake") {
        let prefix = d.join("prefix");
        run_ok(Command::new(format!("{ROOT}/tools/install")).arg("--prefix").arg(&prefix).arg("--from").arg(lib_dir()));
        for f in ["lib/libmvrefine.so", "lib/libmvrefine.a", "include/mvrefine.h", "lib/pkgconfig/mvrefine.pc", "lib/cmake/mvrefine/mvrefineConfig.cmake"] {
            assert!(prefix.join(f).is_file(), "{f} not installed");
        }
        let build = d.join("cmake-build");
        run_ok(Command::new("cmake").arg("-S").arg(format!("{ROOT}/examples/cmake")).arg("-B").arg(&build).arg(format!("-DCMAKE_PREFIX_PATH={}", prefix.display())));
        run_ok(Command::new("cmake").arg("--build").arg(&build));
        for variant in ["shared", "static"] {
            let out = d.join(format!("cmake-{variant}.f32"));
            run_ok(Command::new(build.join(format!("correct_views_{variant}"))).args(example_args(&scene, &out)));
            assert!(std::fs::read(&out).unwrap() == rust, "the CMake build's depth ({variant} library) differs from the Rust API's");
        }
        let online = [scene.lq.as_path(), &scene.trajectory, Path::new(RIG), Path::new(WEIGHTS), &d.join("cmake-online.ply")];
        let o = run_ok(Command::new(build.join("online_map")).env("LD_LIBRARY_PATH", prefix.join("lib")).args(online).args(["--locations", "3"]));
        assert!(String::from_utf8_lossy(&o.stdout).contains("map after 3 locations: 3 fused") && d.join("cmake-online.ply").is_file(), "{}", text(&o));
        if has("pkg-config") {
            let o = run_ok(Command::new("pkg-config").args(["--cflags", "--libs", "mvrefine"]).env("PKG_CONFIG_PATH", prefix.join("lib/pkgconfig")));
            let flags = String::from_utf8_lossy(&o.stdout).to_string();
            assert!(flags.contains(&format!("-I{}/include", prefix.display())) && flags.contains("-lmvrefine"), "{flags}");
        }
    } else {
        println!("cmake not found (tools/setup installs it): examples/cmake and tools/install are not checked");
    }

    // examples/python through ctypes.
    if has("python3") {
        let out = d.join("python.f32");
        let o = run_ok(Command::new("python3").arg(format!("{ROOT}/examples/python/correct_views.py")).arg("--lib").arg(lib_dir().join("libmvrefine.so")).args(&example_args(&scene, &out)[..5]).arg("--out").arg(&out));
        assert_eq!(printed_imae(&String::from_utf8_lossy(&o.stdout)), (before, after));
        assert!(std::fs::read(&out).unwrap() == rust, "the Python example's depth differs from the Rust API's");
    } else {
        println!("python3 not found: examples/python is not checked");
    }
    std::fs::remove_dir_all(&d).ok();
}

// ---------------------------------------------------------------------------------- the map

/// A camera `x` metres along the world's x looking at the wall z = 5, and that wall's
/// inverse depth (0.2) on `rows` × `columns` pixels of its 48×144 view (0 elsewhere).
fn wall(x: f64, rows: usize, columns: usize) -> (MvrCamera, Vec<f32>) {
    let mut c = camera(144, 48);
    c.world_from_camera[3] = x;
    (c, (0..48 * 144).map(|p| if p / 144 < rows && p % 144 < columns { 0.2 } else { 0.0 }).collect())
}

/// A map without the consistency check (each location fused as it comes).
fn unchecked_map(e: *mut MvrEngine) -> *mut MvrMap {
    let mut options = MvrMapOptions::default();
    let mut map = null_mut();
    // SAFETY: valid out pointers and options.
    unsafe {
        assert_eq!(mvr_map_options_default(&mut options), MvrStatus::Ok);
        (options.consistent_views, options.consistency_window) = (0, 0);
        assert_eq!(mvr_map_create(e, &options, &mut map), MvrStatus::Ok, "{}", last_error());
    }
    map
}

/// The map's file, saved.
fn map_bytes(map: *const MvrMap, path: &Path) -> Vec<u8> {
    // SAFETY: a live map and a valid string.
    assert_eq!(unsafe { mvr_map_save(map, c(path.to_str().unwrap()).as_ptr()) }, MvrStatus::Ok, "{}", last_error());
    std::fs::read(path).unwrap()
}

#[test]
fn the_map_through_the_c_abi_fuses_meshes_saves_and_refuses_bad_calls() {
    let d = scratch("map");
    let e = engine();
    let n = 48 * 144;
    // SAFETY (this whole test): buffers of the lengths passed (or wrong lengths on
    // purpose, which must be refused before anything is read), valid strings.
    unsafe {
        let mut options = MvrMapOptions::default();
        assert_eq!(mvr_map_options_default(&mut options), MvrStatus::Ok);
        assert_eq!((options.voxel, options.max_depth, options.consistent_views, options.consistency_window, options.fallback), (0.02, 6.0, 2, 4, true));
        let map = unchecked_map(e);
        for x in [0.0, 0.1, 0.2] {
            let (cam, idepth) = wall(x, 48, 144);
            assert_eq!(mvr_map_add(map, &cam, 1, idepth.as_ptr(), n, null(), 0), MvrStatus::Ok, "{}", last_error());
        }
        let mut stats = MvrMapStats::default();
        assert_eq!(mvr_map_get_stats(map, &mut stats), MvrStatus::Ok);
        assert_eq!((stats.locations, stats.fused), (3, 3));
        assert!(stats.device_blocks > 0 && stats.device_bytes > 0);

        // Bad calls: each refused, the map's file as it was.
        let file = d.join("map.safetensors");
        let before = map_bytes(map, &file);
        let (cam, idepth) = wall(0.3, 48, 144);
        let mut nan = idepth.clone();
        nan[144 + 2] = f32::NAN;
        let mut scaled = cam;
        scaled.world_from_camera[0] = 2.0;
        let features = vec![0f32; 8 * n];
        let mut mesh = null_mut();
        expect(mvr_map_add(map, &cam, 1, idepth.as_ptr(), n - 1, null(), 0), MvrStatus::BufferSize, "`idepth` has 6911 elements; expected 6912");
        expect(mvr_map_add(map, &cam, 1, idepth.as_ptr(), n, features.as_ptr(), n), MvrStatus::BufferSize, "`features` has 6912 elements; expected 55296");
        expect(mvr_map_add(map, &scaled, 1, idepth.as_ptr(), n, null(), 0), MvrStatus::InvalidArgument, "world_from_camera");
        expect(mvr_map_add(map, &cam, 1, nan.as_ptr(), n, null(), 0), MvrStatus::InvalidArgument, "idepth of view 0 at pixel (row 1, column 2) is NaN");
        expect(mvr_map_add(map, &cam, 0, idepth.as_ptr(), n, null(), 0), MvrStatus::InvalidArgument, "at least one camera");
        expect(mvr_map_add(null_mut(), &cam, 1, idepth.as_ptr(), n, null(), 0), MvrStatus::NullPointer, "mvr_map handle is null");
        expect(mvr_map_add(e as *mut MvrMap, &cam, 1, idepth.as_ptr(), n, null(), 0), MvrStatus::InvalidHandle, "not an mvr_map");
        expect(mvr_map_mesh(map, scaled.world_from_camera.as_ptr(), 1.0, &mut mesh), MvrStatus::InvalidArgument, "world_from_camera");
        expect(mvr_map_mesh(map, cam.world_from_camera.as_ptr(), f64::NAN, &mut mesh), MvrStatus::InvalidArgument, "radius");
        assert!(mesh.is_null());
        assert!(map_bytes(map, &file) == before, "a refused call changed the map");

        // The mesh: its size, then its arrays; the wall at z = 5 within half a voxel.
        assert_eq!(mvr_map_mesh(map, null(), 0.0, &mut mesh), MvrStatus::Ok, "{}", last_error());
        let (mut vertices, mut triangles) = (0, 0);
        assert_eq!(mvr_mesh_size(mesh, &mut vertices, &mut triangles), MvrStatus::Ok);
        assert!(vertices > 100 && triangles > 100, "{vertices} {triangles}");
        let (mut positions, mut indices) = (vec![0f32; 3 * vertices], vec![0u32; 3 * triangles]);
        expect(mvr_mesh_copy(mesh, positions.as_mut_ptr(), 3 * vertices - 3, null_mut(), 0, indices.as_mut_ptr(), 3 * triangles), MvrStatus::BufferSize, &format!("expected {}", 3 * vertices));
        assert_eq!(mvr_mesh_copy(mesh, positions.as_mut_ptr(), 3 * vertices, null_mut(), 0, indices.as_mut_ptr(), 3 * triangles), MvrStatus::Ok);
        assert!(positions.chunks(3).all(|p| (p[2] - 5.0).abs() <= 0.01), "a vertex off the wall");
        assert!(indices.iter().all(|&i| (i as usize) < vertices));
        let ply = d.join("wall.ply");
        assert_eq!(mvr_mesh_write_ply(mesh, c(ply.to_str().unwrap()).as_ptr()), MvrStatus::Ok, "{}", last_error());
        let written = std::fs::read(&ply).unwrap();
        assert!(String::from_utf8_lossy(&written[..written.len().min(500)]).contains(&format!("element face {triangles}\n")), "wall.ply does not hold the mesh");
        let mut near = null_mut();
        assert_eq!(mvr_map_mesh(map, cam.world_from_camera.as_ptr(), 5.5, &mut near), MvrStatus::Ok, "{}", last_error());
        let (mut near_vertices, mut near_triangles) = (0, 0);
        assert_eq!(mvr_mesh_size(near, &mut near_vertices, &mut near_triangles), MvrStatus::Ok);
        assert!(near_triangles > 0 && near_triangles < triangles, "{near_triangles} of {triangles}");
        assert_eq!(mvr_mesh_destroy(near), MvrStatus::Ok);
        assert_eq!(mvr_mesh_destroy(mesh), MvrStatus::Ok);

        // Saved and loaded; bad files refused with the file's name.
        let mut loaded = null_mut();
        assert_eq!(mvr_map_load(e, c(file.to_str().unwrap()).as_ptr(), &mut loaded), MvrStatus::Ok, "{}", last_error());
        assert_eq!(mvr_map_get_stats(loaded, &mut stats), MvrStatus::Ok);
        assert_eq!((stats.locations, stats.device_blocks), (3, 0));
        let truncated = d.join("truncated.safetensors");
        std::fs::write(&truncated, &before[..before.len() / 3]).unwrap();
        let mut refused = null_mut();
        expect(mvr_map_load(e, c(truncated.to_str().unwrap()).as_ptr(), &mut refused), MvrStatus::File, truncated.to_str().unwrap());
        expect(mvr_map_load(e, c(d.join("none").to_str().unwrap()).as_ptr(), &mut refused), MvrStatus::File, "none");
        assert!(refused.is_null());
        assert_eq!(mvr_map_destroy(loaded), MvrStatus::Ok);
        assert_eq!(mvr_map_destroy(map), MvrStatus::Ok);
        expect(mvr_map_finish(map), MvrStatus::InvalidHandle, "not a live mvr_map");
        assert_eq!(mvr_engine_destroy(e), MvrStatus::Ok);
    }

    // A full device: a process of its own, since the engine reads MVREFINE_DEVICE_MEMORY.
    let o = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "full_device_map_child", "--nocapture", "--include-ignored"])
        .env("MVREFINE_DEVICE_MEMORY", "8M")
        .env("MVREFINE_CAPI_CHILD", d.as_os_str())
        .output()
        .unwrap();
    assert!(o.status.success() && text(&o).contains("full device: status OutOfMemory"), "{}", text(&o));
}

/// Run by the test above with the device memory capped at 8 MiB.
#[test]
#[ignore = "run by the_map_through_the_c_abi_fuses_meshes_saves_and_refuses_bad_calls in a process of its own"]
fn full_device_map_child() {
    let Some(d) = std::env::var_os("MVREFINE_CAPI_CHILD").map(PathBuf::from) else { return };
    let e = engine();
    let map = unchecked_map(e);
    let n = 48 * 144;
    let (cam, patch) = wall(0.0, 12, 12);
    let (_, whole) = wall(0.0, 48, 144);
    // SAFETY: buffers of the lengths passed.
    unsafe {
        assert_eq!(mvr_map_add(map, &cam, 1, patch.as_ptr(), n, null(), 0), MvrStatus::Ok, "{}", last_error());
        let before = map_bytes(map, &d.join("capped.safetensors"));
        let status = mvr_map_add(map, &cam, 1, whole.as_ptr(), n, null(), 0);
        let message = last_error();
        println!("full device: status {status:?}: {message}");
        assert_eq!(status, MvrStatus::OutOfMemory);
        assert!(message.contains("MVREFINE_DEVICE_MEMORY"), "{message}");
        assert!(map_bytes(map, &d.join("capped.safetensors")) == before, "the failed call changed the map");
        assert_eq!(mvr_map_add(map, &cam, 1, patch.as_ptr(), n, null(), 0), MvrStatus::Ok, "{}", last_error());
        assert_eq!(mvr_map_destroy(map), MvrStatus::Ok);
        assert_eq!(mvr_engine_destroy(e), MvrStatus::Ok);
    }
}

/// The locations `online_map.c` takes from a KITTI file: the first pose, then each pose
/// at least `spacing` metres from the last one taken.
fn keyframes(trajectory: &Path, spacing: f64) -> Vec<[f64; 16]> {
    let mut taken: Vec<[f64; 16]> = Vec::new();
    for line in std::fs::read_to_string(trajectory).unwrap().lines().filter(|l| !l.trim().is_empty()) {
        let v: Vec<f64> = line.split_whitespace().map(|x| x.parse().unwrap()).collect();
        let pose: [f64; 16] = std::array::from_fn(|i| if i < 12 { v[i] } else if i == 15 { 1.0 } else { 0.0 });
        let far = taken.last().is_none_or(|l| (0..3).map(|a| (pose[4 * a + 3] - l[4 * a + 3]).powi(2)).sum::<f64>() >= spacing * spacing);
        if far {
            taken.push(pose);
        }
    }
    taken
}

#[test]
fn the_online_map_example_streams_a_street_and_resumes_where_it_stopped() {
    let d = scratch("online");
    let scene = synth::write(&SynthConfig { length: 6.0, seed: 1, ..SynthConfig::default() }, &d.join("scene")).unwrap();
    let exe = d.join("online_map");
    run_ok(Command::new("cc").args(["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O1"]).arg(format!("-I{ROOT}/include")).arg(format!("{ROOT}/examples/c/online_map.c")).arg("-o").arg(&exe).arg(format!("-L{}", lib_dir().display())).arg("-lmvrefine").arg(format!("-Wl,-rpath,{}", lib_dir().display())));
    let args = |out: &str| -> Vec<String> { [scene.lq.as_path(), &scene.trajectory, Path::new(RIG), Path::new(WEIGHTS), &d.join(out)].iter().map(|p| p.display().to_string()).collect() };
    // This build's library, not a `cargo build --lib` copy that cargo's LD_LIBRARY_PATH
    // (target/debug) would put before the rpath.
    let example = || {
        let mut c = Command::new(&exe);
        c.env("LD_LIBRARY_PATH", lib_dir());
        c
    };
    let o = run_ok(example().args(args("whole.ply")).args(["--timings", "--stats-at", "2,4"]));
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let poses = keyframes(&scene.trajectory, 0.65);
    assert!(stdout.contains(&format!("map after {} locations: {} fused", poses.len(), poses.len())) && stdout.contains("map after 4 locations: 0 fused"), "{stdout}");
    assert!(stdout.contains("location 0: render") && stdout.contains("median of"), "{stdout}");
    let whole = std::fs::read(d.join("whole.ply")).unwrap();

    // Stopped after 5 locations, then resumed from the saved map: the same mesh.
    let map = d.join("map.safetensors");
    run_ok(example().args(args("first.ply")).args(["--locations", "5", "--map", map.to_str().unwrap()]));
    let o = run_ok(example().args(args("resumed.ply")).args(["--map", map.to_str().unwrap()]));
    assert!(std::fs::read(d.join("resumed.ply")).unwrap() == whole, "the resumed run's mesh differs:\n{}", String::from_utf8_lossy(&o.stdout));

    // The Rust API over the same poses: the same file.
    let engine = Engine::new().unwrap();
    let rig = Rig::load(Path::new(RIG)).unwrap();
    let renderer = Renderer::new(&engine, &Mesh::load(&scene.lq).unwrap()).unwrap();
    let refiner = Refiner::load(&engine, WEIGHTS).unwrap();
    refiner.set_fill_holes(false);
    let fused = mvrefine::Map::new(&engine, mvrefine::MapOptions::default()).unwrap();
    for pose in &poses {
        let views = renderer.render(&rig.cameras(pose)).unwrap();
        fused.add_corrected(&views, &refiner.correct(&views).unwrap()).unwrap();
    }
    fused.finish().unwrap();
    fused.mesh().unwrap().write_ply(&d.join("rust.ply")).unwrap();
    assert!(std::fs::read(d.join("rust.ply")).unwrap() == whole, "the C example's mesh is not the Rust API's");
    assert!(engine.take_validation_messages().is_empty());
    std::fs::remove_dir_all(&d).ok();
}

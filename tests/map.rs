//! The embedding API's map (`mvrefine::Map`): a short synthetic street rendered and
//! corrected through the API and streamed in location by location gives `mvrefine
//! refine`'s mesh of the same street, byte for byte; a map saved mid-street, loaded
//! and continued gives the mesh of one that never stopped; the mesh near a pose is the
//! surface around it; bad calls (wrong lengths, poses that are not rigid, NaN depth,
//! colours out of range, a full device) are errors that leave the map as it was (its
//! saved file byte for byte); bad map files are errors naming the file; a process
//! killed while saving a map or writing its mesh leaves the previous files intact.

mod common;

use mvrefine::data::synth::{self, SynthConfig};
use mvrefine::geometry::{sample_views, Sampling, Trajectory};
use mvrefine::{Camera, Engine, Error, Image, Map, MapOptions, Mesh, Refiner, Renderer, Rig, Views};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

const WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/tiny-street.safetensors");
const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");

/// A scratch folder of this process under the build's tmp folder. The street lives in
/// a static that is never dropped, so the folders stay behind: those of processes that
/// have ended are removed first.
fn scratch(name: &str) -> PathBuf {
    static SWEPT: std::sync::Once = std::sync::Once::new();
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    SWEPT.call_once(|| remove_folders_of_ended_runs(tmp));
    let d = tmp.join(format!("map-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn remove_folders_of_ended_runs(tmp: &Path) {
    for entry in std::fs::read_dir(tmp).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let pid = name.strip_prefix("map-").and_then(|rest| rest.split('-').next()).and_then(|p| p.parse::<u32>().ok());
        if pid.is_some_and(|pid| pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists()) {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

fn engine() -> Engine {
    Engine::with_options(common::options()).unwrap()
}

fn assert_clean(engine: &Engine) {
    let messages = engine.take_validation_messages();
    assert!(messages.is_empty(), "validation messages:\n{}", messages.join("\n"));
}

/// A 7 m street (seed 1): 11 locations.
fn street() -> &'static synth::Written {
    static STREET: OnceLock<synth::Written> = OnceLock::new();
    STREET.get_or_init(|| synth::write(&SynthConfig { length: 7.0, seed: 1, ..SynthConfig::default() }, &scratch("street")).unwrap())
}

/// The street's locations as `refine` samples them (the rig every 0.65 m), rendered
/// (clip 0.1–200 m, refine's) and corrected with refine's rule (no depth in holes).
fn locations() -> &'static [(Views, Vec<Image>)] {
    static LOCATIONS: OnceLock<Vec<(Views, Vec<Image>)>> = OnceLock::new();
    LOCATIONS.get_or_init(|| {
        let rig = Rig::load(Path::new(RIG)).unwrap();
        let samples = sample_views(&Trajectory::load(&street().trajectory, None).unwrap(), &rig, &Sampling { spacing: 0.65, perturbations: 0, ..Sampling::default() }).unwrap();
        let engine = engine();
        let mut renderer = Renderer::new(&engine, &Mesh::load(&street().lq).unwrap()).unwrap();
        renderer.set_clip(0.1, 200.0).unwrap();
        let refiner = Refiner::load(&engine, WEIGHTS).unwrap();
        refiner.set_fill_holes(false);
        let count = samples.iter().map(|s| s.location + 1).max().unwrap();
        let located = (0..count).map(|l| {
            let cameras: Vec<Camera> = samples.iter().filter(|s| s.location == l).map(|s| Camera::new(rig.views[s.view].intrinsics, mvrefine::geometry::camera::mat4_to_rows(&s.world_from_camera))).collect();
            let views = renderer.render(&cameras).unwrap();
            let corrected = refiner.correct(&views).unwrap();
            (views, corrected)
        });
        let located = located.collect();
        assert_clean(&engine);
        located
    })
}

fn map_of(engine: &Engine, options: MapOptions, range: std::ops::Range<usize>) -> Map {
    let map = Map::new(engine, options).unwrap();
    for (views, corrected) in &locations()[range] {
        map.add_corrected(views, corrected).unwrap();
    }
    map
}

fn saved(map: &Map, path: &Path) -> Vec<u8> {
    map.save(path).unwrap();
    std::fs::read(path).unwrap()
}

#[test]
fn streaming_a_street_gives_refine_s_mesh() {
    let d = scratch("refine");
    let o = Command::new(env!("CARGO_BIN_EXE_mvrefine"))
        .args(["refine", "--mesh"]).arg(&street().lq).arg("--trajectory").arg(&street().trajectory)
        // The map's options (MapOptions::default()): refine's own defaults match the
        // voxel to the views and simplify the mesh.
        .args(["--rig", RIG, "--weights", WEIGHTS, "--voxel", "0.02", "--simplify", "0", "--out"]).arg(d.join("run"))
        .env("MVREFINE_CACHE_DIR", Path::new(env!("CARGO_TARGET_TMPDIR")).join("test-cache"))
        .output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let engine = engine();
    let n = locations().len();
    let map = map_of(&engine, MapOptions::default(), 0..n);
    let waiting = map.stats();
    assert_eq!((waiting.locations, waiting.fused), (n, n - 4), "the last 4 wait for their later neighbours");
    map.finish().unwrap();
    let mesh = map.mesh().unwrap();
    assert_clean(&engine);
    assert!(mesh.triangles.len() > 10_000, "{} triangles", mesh.triangles.len());
    mesh.write_ply(&d.join("map.ply")).unwrap();
    assert!(std::fs::read(d.join("map.ply")).unwrap() == std::fs::read(d.join("run/mesh.ply")).unwrap(), "the map's mesh is not refine's");
    let stats = map.stats();
    assert_eq!((stats.locations, stats.fused), (n, n));
    assert!(stats.kept_pixels > stats.surface_pixels / 2 && stats.kept_pixels < stats.surface_pixels, "{stats:?}");
    println!("{n} locations: {} triangles, as refine's; {stats:?}", mesh.triangles.len());
}

#[test]
fn a_map_saved_and_loaded_mid_street_fuses_what_it_would_have_without_stopping() {
    let d = scratch("resume");
    let engine = engine();
    let n = locations().len();
    let whole = map_of(&engine, MapOptions::default(), 0..n);
    whole.finish().unwrap();
    let want = whole.mesh().unwrap();

    let first = map_of(&engine, MapOptions::default(), 0..6);
    first.save(&d.join("map.safetensors")).unwrap();
    drop(first);
    let resumed = Map::load(&engine, &d.join("map.safetensors")).unwrap();
    assert_eq!((resumed.stats().locations, resumed.stats().fused, resumed.stats().device_blocks), (6, 2, 0), "a loaded map holds its blocks on the host");
    for (views, corrected) in &locations()[6..] {
        resumed.add_corrected(views, corrected).unwrap();
    }
    resumed.finish().unwrap();
    let got = resumed.mesh().unwrap();
    assert_clean(&engine);
    assert!(got.positions == want.positions && got.colors == want.colors && got.triangles == want.triangles, "the resumed map's mesh differs");
    assert_eq!(resumed.stats().surface_pixels, whole.stats().surface_pixels);

    // The mesh near a location: the surface within the radius (block centres within
    // it: vertices within half a block's diagonal more).
    let pose = locations()[n / 2].0.cameras[0].world_from_camera;
    let near = resumed.mesh_near(&pose, 3.0).unwrap();
    let centre = [pose[3] as f32, pose[7] as f32, pose[11] as f32];
    let slack = 0.5 * 3f32.sqrt() * 8.0 * 0.02;
    assert!(!near.triangles.is_empty() && near.triangles.len() < got.triangles.len() / 2, "{} of {}", near.triangles.len(), got.triangles.len());
    for p in &near.positions {
        let r = (0..3).map(|a| (p[a] - centre[a]).powi(2)).sum::<f32>().sqrt();
        assert!(r <= 3.0 + slack + 1e-4, "a vertex {r} m from the pose");
    }
}

#[test]
fn bad_calls_are_errors_that_leave_the_map_as_it_was() {
    let d = scratch("bad-calls");
    let engine = engine();
    let map = map_of(&engine, MapOptions::default(), 0..6);
    let file = d.join("map.safetensors");
    let before = saved(&map, &file);
    let (views, corrected) = &locations()[6];
    let idepth: Vec<f32> = corrected.iter().flat_map(|i| i.data.clone()).collect();
    let hw = 48 * 144;
    let mut scaled = views.cameras.clone();
    scaled[1].world_from_camera[0] *= 2.0;
    let mut nan = idepth.clone();
    nan[2 * hw + 3 * 144 + 5] = f32::NAN;
    let mut negative = idepth.clone();
    negative[7] = -0.5;
    let mut bright = views.features.clone();
    bright[(8 + 2) * hw + 11] = 2.0;
    let cases: Vec<(&str, mvrefine::Result<()>, &str)> = vec![
        ("short idepth", map.add(&views.cameras, &idepth[1..], Some(&views.features)), "length of idepth"),
        ("short features", map.add(&views.cameras, &idepth, Some(&views.features[..100])), "length of features"),
        ("no camera", map.add(&[], &[], None), "expected at least one"),
        ("scaled pose", map.add(&scaled, &idepth, Some(&views.features)), "camera 1: world_from_camera"),
        ("NaN depth", map.add(&views.cameras, &nan, None), "idepth of view 2 at pixel (row 3, column 5) is NaN"),
        ("negative depth", map.add(&views.cameras, &negative, None), "idepth of view 0 at pixel (row 0, column 7) is -0.5"),
        ("colour", map.add(&views.cameras, &idepth, Some(&bright)), "channel 2 (colour) of view 1 at pixel (row 0, column 11) is 2"),
        ("radius", map.mesh_near(&views.cameras[0].world_from_camera, -1.0).map(|_| ()), "radius must be > 0"),
        ("mesh pose", map.mesh_near(&scaled[1].world_from_camera, 2.0).map(|_| ()), "world_from_camera"),
    ];
    for (name, result, needle) in cases {
        let e = result.expect_err(name).to_string();
        assert!(e.contains(needle), "{name}: {e}");
        assert!(saved(&map, &file) == before, "{name} changed the map");
    }
    for (options, needle) in [
        (MapOptions { voxel: 0.0, ..MapOptions::default() }, "`voxel`"),
        (MapOptions { truncation: 0.01, ..MapOptions::default() }, "`truncation`"),
        (MapOptions { consistency_tolerance: 1.5, ..MapOptions::default() }, "--consistency-tolerance"),
        (MapOptions { consistency_window: 0, ..MapOptions::default() }, "--consistency-window"),
    ] {
        let e = Map::new(&engine, options).err().expect(needle).to_string();
        assert!(e.contains(needle), "{e}");
    }
    map.add_corrected(views, corrected).unwrap();
    assert_eq!(map.stats().locations, 7);
    assert_clean(&engine);
}

#[test]
fn a_full_device_is_an_error_that_leaves_the_map_as_it_was() {
    let d = scratch("full");
    let capped = Engine::with_options(mvrefine::Options { device_memory: Some("8M".into()), ..common::options() }).unwrap();
    let options = MapOptions { consistent_views: 0, consistency_window: 0, ..MapOptions::default() };
    let map = Map::new(&capped, options).unwrap();
    let (views, corrected) = &locations()[3];
    // A 12×12-pixel patch of each view: a few blocks, which fit.
    let patch: Vec<f32> = corrected.iter().flat_map(|i| i.data.iter().enumerate().map(|(p, &v)| if p / 144 < 12 && p % 144 < 12 { v } else { 0.0 })).collect();
    let whole: Vec<f32> = corrected.iter().flat_map(|i| i.data.clone()).collect();
    map.add(&views.cameras, &patch, None).unwrap();
    let file = d.join("map.safetensors");
    let before = saved(&map, &file);
    let stats = map.stats();
    let e = map.add(&views.cameras, &whole, None).unwrap_err();
    assert!(matches!(e, Error::OutOfDeviceMemory { .. }), "{e}");
    assert!(e.to_string().contains("MVREFINE_DEVICE_MEMORY"), "{e}");
    assert_eq!(map.stats(), stats);
    assert!(saved(&map, &file) == before, "the failed call changed the map");
    map.add(&views.cameras, &patch, None).unwrap();
    assert_eq!(map.stats().locations, 2);
    assert_clean(&capped);
}

#[test]
fn bad_map_files_are_errors_naming_the_file() {
    let d = scratch("files");
    let engine = engine();
    let good = saved(&map_of(&engine, MapOptions::default(), 0..2), &d.join("good.safetensors"));
    let header_end = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let mut flipped = good.clone();
    *flipped.last_mut().unwrap() ^= 1;
    let foreign = String::from_utf8_lossy(&good[..header_end]).replace("mvrefine-map-1", "mvrefine-map-9");
    let foreign = [foreign.as_bytes(), &good[header_end..]].concat();
    let mut weights = std::fs::read(WEIGHTS).unwrap();
    weights.truncate(weights.len().min(1 << 16));
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated", good[..good.len() / 2].to_vec(), "not a complete map file"),
        ("flipped", flipped, "checksum"),
        ("foreign", foreign, "`format`: expected \"mvrefine-map-1\""),
        ("text", b"hello".to_vec(), "not a complete map file"),
    ];
    for (name, bytes, needle) in cases {
        let path = d.join(format!("{name}.safetensors"));
        std::fs::write(&path, bytes).unwrap();
        let e = Map::load(&engine, &path).err().expect(name).to_string();
        assert!(e.contains(&path.display().to_string()) && e.contains(needle), "{name}: {e}");
    }
    for (path, needle) in [(d.join("missing"), "no such file"), (d.clone(), "is a folder"), (PathBuf::from(WEIGHTS), "not a map file")] {
        let e = Map::load(&engine, &path).err().expect("an error").to_string();
        assert!(e.contains(&path.display().to_string()) && e.to_lowercase().contains(needle), "{needle}: {e}");
    }
    assert!(Map::load(&engine, &d.join("good.safetensors")).is_ok());
    assert_clean(&engine);
}

#[test]
fn a_process_killed_while_saving_leaves_the_previous_files_intact() {
    let d = scratch("kill");
    let engine = engine();
    let map = map_of(&engine, MapOptions::default(), 0..5);
    let (reference, mesh) = (d.join("reference.safetensors"), d.join("reference.ply"));
    map.save(&reference).unwrap();
    map.mesh().unwrap().write_ply(&mesh).unwrap();
    let (want_map, want_mesh) = (std::fs::read(&reference).unwrap(), std::fs::read(&mesh).unwrap());
    let (target_map, target_mesh) = (d.join("map.safetensors"), d.join("mesh.ply"));
    std::fs::copy(&reference, &target_map).unwrap();
    std::fs::copy(&mesh, &target_mesh).unwrap();
    let mut mid_write = 0;
    for kill in 0..12 {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "saving_child", "--nocapture", "--include-ignored"])
            .env("MVREFINE_MAP_CHILD", &d)
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        // The child saves over and over; a kill at a varying moment of its loop.
        while !d.join("child-ready").exists() {
            assert!(child.try_wait().unwrap().is_none(), "the child ended");
            std::thread::sleep(Duration::from_millis(5));
        }
        std::thread::sleep(Duration::from_millis(40 + 37 * kill));
        child.kill().unwrap();
        child.wait().unwrap();
        std::fs::remove_file(d.join("child-ready")).unwrap();
        assert!(std::fs::read(&target_map).unwrap() == want_map, "kill {kill}: the map file is not the previous one");
        assert!(std::fs::read(&target_mesh).unwrap() == want_mesh, "kill {kill}: the mesh file is not the previous one");
        let known = ["reference.safetensors", "reference.ply", "map.safetensors", "mesh.ply"];
        for f in std::fs::read_dir(&d).unwrap().flatten() {
            if !known.contains(&f.file_name().to_str().unwrap()) {
                mid_write += 1;
                std::fs::remove_file(f.path()).unwrap();
            }
        }
    }
    assert!(mid_write > 0, "no kill landed while a file was being written");
    assert!(Map::load(&engine, &target_map).is_ok());
    println!("{mid_write} temporaries left by kills mid-write; the files were the previous ones every time");
}

/// Run by the test above: saves the map and writes its mesh over and over, until killed.
#[test]
#[ignore = "run by a_process_killed_while_saving_leaves_the_previous_files_intact in a process of its own"]
fn saving_child() {
    let Some(d) = std::env::var_os("MVREFINE_MAP_CHILD").map(PathBuf::from) else { return };
    let engine = engine();
    let map = Map::load(&engine, &d.join("reference.safetensors")).unwrap();
    let mesh = map.mesh().unwrap();
    std::fs::write(d.join("child-ready"), b"").unwrap();
    loop {
        map.save(&d.join("map.safetensors")).unwrap();
        mesh.write_ply(&d.join("mesh.ply")).unwrap();
    }
}

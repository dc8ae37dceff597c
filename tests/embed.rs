//! The embedding API (src/api/): one location of a synthetic street rendered and
//! corrected with the shipped weights, and its thread safety: every type Send and Sync,
//! two refiners on two engines used from two threads at once, one refiner shared by
//! several threads, each giving the bits of a lone call. Validation layer on (tools/test).

use mvrefine::data::synth::{self, SynthConfig};
use mvrefine::metrics::Metrics;
use mvrefine::{Camera, Engine, Image, Mesh, Refiner, Renderer, Rig, Views};
use std::path::{Path, PathBuf};

const WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/tiny-street.safetensors");
const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");

/// A 10 m street (seed 1, as `mvrefine synth --seed 1 --length 10`) written under a
/// scratch folder.
fn street(name: &str) -> (PathBuf, synth::Written) {
    let d = std::env::temp_dir().join(format!("mvrefine-embed-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let written = synth::write(&SynthConfig { length: 10.0, seed: 1, ..SynthConfig::default() }, &d).unwrap();
    (d, written)
}

/// Line `line` of a KITTI pose file as a row-major 4×4.
fn kitti_pose(path: &Path, line: usize) -> [f64; 16] {
    let text = std::fs::read_to_string(path).unwrap();
    let numbers: Vec<f64> = text.lines().filter(|l| !l.trim().is_empty()).nth(line).unwrap().split_whitespace().map(|v| v.parse().unwrap()).collect();
    std::array::from_fn(|i| if i < 12 { numbers[i] } else if i == 15 { 1.0 } else { 0.0 })
}

fn cameras(trajectory: &Path) -> Vec<Camera> {
    Rig::load(Path::new(RIG)).unwrap().cameras(&kitti_pose(trajectory, 0))
}

fn assert_clean(engine: &Engine) {
    let messages = engine.take_validation_messages();
    assert!(messages.is_empty(), "validation messages: {messages:?}");
}

#[test]
fn a_location_of_the_street_is_rendered_and_corrected() {
    let (dir, scene) = street("location");
    let engine = Engine::new().unwrap();
    assert!(!engine.device_name().is_empty());
    let cams = cameras(&scene.trajectory);
    assert_eq!(cams.len(), 4);
    let lq = Renderer::new(&engine, &Mesh::load(&scene.lq).unwrap()).unwrap();
    let hq = Renderer::new(&engine, &Mesh::load(&scene.hq).unwrap()).unwrap();
    let (views, truth) = (lq.render(&cams).unwrap(), hq.render(&cams).unwrap());
    assert_eq!((views.len(), views.size()), (4, (48, 144)));
    let refiner = Refiner::load(&engine, WEIGHTS).unwrap();
    assert_eq!(refiner.image_size(), (48, 144));
    let corrected = refiner.correct(&views).unwrap();
    let (mut before, mut after) = (Metrics::default(), Metrics::default());
    for (v, image) in corrected.iter().enumerate() {
        assert_eq!((image.width, image.height, image.data.len()), (144, 48, 48 * 144));
        before.add(views.idepth(v), truth.idepth(v));
        after.add(&image.data, truth.idepth(v));
    }
    assert!(before.count() > 1000, "the street is in view: {} valid pixels", before.count());
    // Measured: 0.0289 → 0.0121 at this location, as `mvrefine eval` gives on the same
    // views (the shipped weights on a street they were not trained on).
    assert!(after.imae() < 0.85 * before.imae(), "iMAE {} → {}", before.imae(), after.imae());
    // As `refine` fuses: no depth where the low-quality mesh has none, the rest the same.
    refiner.set_fill_holes(false);
    for (v, (surface_only, filled)) in refiner.correct(&views).unwrap().iter().zip(&corrected).enumerate() {
        for ((s, f), lq) in surface_only.data.iter().zip(&filled.data).zip(views.idepth(v)) {
            assert_eq!(*s, if *lq > 0.0 { *f } else { 0.0 });
        }
    }
    // The relative dead zone: d_lq wherever the correction is under 5% of it.
    refiner.set_fill_holes(true);
    refiner.set_dead_zone(0.05).unwrap();
    let mut kept = 0;
    for (v, (zoned, plain)) in refiner.correct(&views).unwrap().iter().zip(&corrected).enumerate() {
        for ((z, p), lq) in zoned.data.iter().zip(&plain.data).zip(views.idepth(v)) {
            let small = *lq > 0.0 && f64::from((p - lq).abs()) < 0.05 * f64::from(*lq);
            kept += usize::from(small && p != lq);
            assert_eq!(*z, if small { *lq } else { *p });
        }
    }
    assert!(kept > 0, "some corrections are small");
    let err = refiner.set_dead_zone(-0.1).unwrap_err().to_string();
    assert!(err.contains("refiner: dead zone: expected a fraction of the inverse depth in [0, 1)"), "{err}");
    refiner.set_dead_zone(0.0).unwrap();
    assert_eq!(refiner.correct(&views).unwrap(), corrected, "0: off");

    // The same mesh from slices renders the same views.
    let mesh = Mesh::load(&scene.lq).unwrap();
    let flat = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    let triangles: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
    let from_slices = Mesh::from_slices(&flat(&mesh.positions), Some(&flat(&mesh.colors)), &triangles).unwrap();
    assert_eq!(Renderer::new(&engine, &from_slices).unwrap().render(&cams).unwrap(), views);
    assert_clean(&engine);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_inputs_are_errors() {
    assert!(Mesh::from_slices(&[0.0; 8], None, &[0, 1, 2]).unwrap_err().to_string().contains("three a vertex"));
    assert!(Mesh::from_slices(&[0.0; 9], None, &[0, 1, 3]).unwrap_err().to_string().contains("out of range"));
    let engine = Engine::new().unwrap();
    let wall = Mesh::from_slices(&[-9.0, -9.0, 5.0, 9.0, -9.0, 5.0, 0.0, 9.0, 5.0], None, &[0, 1, 2]).unwrap();
    let renderer = Renderer::new(&engine, &wall).unwrap();
    assert!(renderer.render(&[]).unwrap_err().to_string().contains("at least one"));
    let k = mvrefine::Intrinsics { fx: 72.0, fy: 72.0, cx: 71.5, cy: 23.5, width: 144, height: 48 };
    let small = mvrefine::Intrinsics { width: 72, height: 24, ..k };
    let err = renderer.render(&[Camera::new(k, Camera::translation(0.0, 0.0, 0.0)), Camera::new(small, Camera::translation(0.0, 0.0, 0.0))]).unwrap_err();
    assert!(err.to_string().contains("one size a call"), "{err}");
    let mut skewed = Camera::translation(0.0, 0.0, 0.0);
    skewed[1] = 0.5;
    assert!(renderer.render(&[Camera::new(k, skewed)]).unwrap_err().to_string().contains("world_from_camera"));
    // Views the checkpoint's size does not fit, and views whose buffers are short.
    let refiner = Refiner::load(&engine, WEIGHTS).unwrap();
    let views = renderer.render(&[Camera::new(small, Camera::translation(0.0, 0.0, 0.0))]).unwrap();
    let err = refiner.correct(&views).unwrap_err();
    assert!(err.to_string().contains("48×144") && err.to_string().contains("tiny"), "{err}");
    let short = Views { features: vec![0.0; 10], ..renderer.render(&[Camera::new(k, Camera::translation(0.0, 0.0, 0.0))]).unwrap() };
    assert!(refiner.correct(&short).unwrap_err().to_string().contains("length of features"));
    assert!(Refiner::load(&engine, "/nonexistent.safetensors").err().unwrap().to_string().contains("no such checkpoint"));
    assert!(Engine::with_device("no-such-gpu").err().unwrap().to_string().contains("no-such-gpu"));
    assert_clean(&engine);
}

fn assert_send_sync<T: Send + Sync>() {}

#[test]
fn the_types_are_send_and_sync_and_threads_get_the_bits_of_a_lone_call() {
    assert_send_sync::<Engine>();
    assert_send_sync::<Mesh>();
    assert_send_sync::<Rig>();
    assert_send_sync::<Renderer>();
    assert_send_sync::<Refiner>();
    assert_send_sync::<Views>();
    assert_send_sync::<Image>();
    assert_send_sync::<mvrefine::Map>();

    let (dir, scene) = street("threads");
    let cams = cameras(&scene.trajectory);
    let mesh = Mesh::load(&scene.lq).unwrap();
    // Two engines, each with its renderer and refiner, driven from two threads at once.
    let setup = || {
        let engine = Engine::new().unwrap();
        let renderer = Renderer::new(&engine, &mesh).unwrap();
        (engine.clone(), renderer, Refiner::load(&engine, WEIGHTS).unwrap())
    };
    let (a, b) = (setup(), setup());
    let location = |(_, renderer, refiner): &(Engine, Renderer, Refiner)| {
        let views = renderer.render(&cams).unwrap();
        (0..2).map(|_| refiner.correct(&views).unwrap()).collect::<Vec<_>>()
    };
    let (from_a, from_b) = std::thread::scope(|s| {
        let (ta, tb) = (s.spawn(|| location(&a)), s.spawn(|| location(&b)));
        (ta.join().unwrap(), tb.join().unwrap())
    });
    let lone = a.2.correct(&a.1.render(&cams).unwrap()).unwrap();
    for run in from_a.iter().chain(&from_b) {
        assert_eq!(run, &lone, "a refiner on its own thread gives the bits of a lone call");
    }

    // One refiner shared by three threads (their calls take turns on its engine).
    let views = a.1.render(&cams).unwrap();
    let shared = &a.2;
    let results: Vec<Vec<Image>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..3).map(|_| s.spawn(|| shared.correct(&views).unwrap())).collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(results.iter().all(|r| r == &lone), "every thread gets the lone call's bits");
    assert_clean(&a.0);
    assert_clean(&b.0);
    std::fs::remove_dir_all(&dir).ok();
}

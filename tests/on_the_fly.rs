//! Training views rendered on the fly (`mvrefine train --scene`): batches a pure function
//! of the seed and the step, views equal to `render`'s at the same pose, training that
//! resumes bit for bit, validation on fixed views, and bad scene folders refused with a
//! clear error before anything is written.

mod common;

use mvrefine::data::dataset::{Dataset, Split};
use mvrefine::data::scene::{Item, Scenes};
use mvrefine::geometry::{Rig, Sampling};
use mvrefine::model::{Aggregation, ModelConfig, Preset, Transform};
use mvrefine::train::config::TrainConfig;
use mvrefine::train::trainer::Trainer;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn mvrefine(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mvrefine")).args(args).output().expect("run mvrefine")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mvrefine-fly-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn rig() -> Rig {
    Rig::built_in(48, 144).unwrap()
}

/// A 15 m street (24 locations: 19 train, 3 validation, 2 test) and its first three
/// locations rendered by `mvrefine render` with one perturbed copy of each view.
fn street() -> &'static (PathBuf, PathBuf) {
    static DIRS: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    DIRS.get_or_init(|| {
        let d = scratch("street");
        let scene = d.join("scene");
        let o = mvrefine(&["synth", "--out", scene.to_str().unwrap(), "--length", "15", "--seed", "4"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let views = d.join("views");
        let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
        let (lq, hq, t) = (scene.join("lq.obj"), scene.join("hq.obj"), scene.join("trajectory.kitti.txt"));
        let o = mvrefine(&[
            "render", "--lq", lq.to_str().unwrap(), "--hq", hq.to_str().unwrap(), "--trajectory", t.to_str().unwrap(), "--rig", rig, "--perturbations", "1", "--locations", "3", "--out",
            views.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (scene, views)
    })
}

fn bits(t: &mvrefine::Tensor) -> Vec<u32> {
    match t.dtype() {
        mvrefine::DType::F32 => t.download_f32().unwrap().iter().map(|v| v.to_bits()).collect(),
        mvrefine::DType::U32 => t.download_u32().unwrap(),
    }
}

#[test]
fn batches_are_a_pure_function_of_the_seed_and_the_step() {
    let ctx = common::context();
    let scene = street().0.clone();
    let a = Scenes::open(&ctx, std::slice::from_ref(&scene), rig(), Sampling::default()).unwrap();
    let b = Scenes::open(&ctx, &[scene], rig(), Sampling::default()).unwrap();
    let (first, again, next, other_seed) = (a.draw(7, 3, 4, 4), b.draw(7, 3, 4, 4), a.draw(7, 4, 4, 4), a.draw(8, 3, 4, 4));
    assert_eq!(first, again, "the same seed and step give the same batch");
    assert_ne!(first, next, "another step draws other poses");
    assert_ne!(first, other_seed, "another seed draws other poses");
    assert_eq!(first.len(), 4);
    assert!(first.iter().all(|item| item.views.len() == 4 && item.views.iter().all(|v| v.split == Split::Train)));
    // Over many steps about 1/(1 + perturbations) of the views are unperturbed.
    let views: Vec<_> = (1..=50).flat_map(|s| a.draw(7, s, 4, 4)).flat_map(|i| i.views).collect();
    let unperturbed = views.iter().filter(|v| v.perturbation == 0).count() as f64 / views.len() as f64;
    assert!((0.17..0.33).contains(&unperturbed), "unperturbed share {unperturbed}");
    // Rendering is deterministic: the same items give the same bits.
    let (x, y) = (a.render(&ctx, &first).unwrap(), b.render(&ctx, &again).unwrap());
    for (p, q) in [(&x.lq, &y.lq), (&x.lq_ids, &y.lq_ids), (&x.hq_idepth, &y.hq_idepth), (&x.hq_ids, &y.hq_ids)] {
        assert_eq!(bits(p), bits(q));
    }
    let seen = x.lq_ids.download_u32().unwrap().iter().filter(|&&id| id != 0).count();
    assert!(seen > 4 * 4 * 48 * 144 / 4, "the views see the street: {seen} pixels");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn rendered_views_equal_render_s_files_at_the_same_pose() {
    let ctx = common::context();
    let (scene, views) = street();
    let scenes = Scenes::open(&ctx, std::slice::from_ref(scene), rig(), Sampling::default()).unwrap();
    let data = Dataset::open(views).unwrap();
    // Every view of the dataset (perturbed copies too), in two batches of items.
    let items: Vec<Item> = [Split::Train, Split::Validation, Split::Test].into_iter().flat_map(|s| data.items(s)).map(|g| Item { scene: 0, views: g.into_iter().cloned().collect() }).collect();
    assert_eq!(items.len(), 6, "3 locations × 2 copies");
    for chunk in items.chunks(3) {
        let rendered = scenes.render(&ctx, chunk).unwrap();
        let read = data.load_batch(&ctx, &chunk.iter().map(|i| i.views.iter().collect()).collect::<Vec<_>>()).unwrap();
        for (what, p, q) in [("features", &rendered.lq, &read.lq), ("lq ids", &rendered.lq_ids, &read.lq_ids), ("hq inverse depth", &rendered.hq_idepth, &read.hq_idepth), ("hq ids", &rendered.hq_ids, &read.hq_ids)] {
            assert_eq!(p.dims(), q.dims(), "{what}");
            assert!(bits(p) == bits(q), "{what}: the on-the-fly views differ from render's files");
        }
    }
    // Validation: render's unperturbed views of the validation locations.
    let val = scenes.validation_items(4).unwrap();
    assert_eq!(val.len(), 3, "locations 19, 20 and 21 of 24");
    assert!(val.iter().all(|i| i.views.iter().all(|v| v.split == Split::Validation && v.perturbation == 0)));
    assert_eq!(val, scenes.validation_items(4).unwrap(), "fixed");
    common::assert_no_validation_messages(&ctx);
}

fn config(steps: u64) -> TrainConfig {
    let mut c = TrainConfig::on_the_fly(vec![street().0.clone()], ModelConfig::new(Preset::Tiny, Aggregation::Average, Transform::Fused), steps);
    (c.locations, c.views, c.val_every, c.checkpoint_every, c.seed) = (2, 2, 3, 2, 5);
    c
}

fn tensors(path: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<u8>)> = file.tensors().into_iter().map(|(n, t)| (n, t.data().to_vec())).collect();
    out.sort();
    out
}

/// metrics.csv without the time column.
fn metrics_rows(run: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap_or_default();
    text.lines().map(|l| l.split(',').enumerate().filter(|(i, _)| *i != 8).map(|(_, f)| f).collect::<Vec<_>>().join(",")).collect()
}

#[test]
fn training_on_the_fly_resumes_bit_for_bit() {
    let ctx = common::context();
    let (whole, parts) = (scratch("whole"), scratch("parts"));
    Trainer::start(&ctx, &whole, config(5)).unwrap().run(&mut |_, _| {}).unwrap();
    {
        let mut first = Trainer::start(&ctx, &parts, config(5)).unwrap();
        first.run_until(3, &mut |_, _| {}).unwrap(); // the last checkpoint is step 2
    }
    let mut resumed = Trainer::resume(&ctx, &parts).unwrap();
    assert_eq!(resumed.optimizer.step, 2);
    resumed.run(&mut |_, _| {}).unwrap();
    assert_eq!(tensors(&whole.join("last.safetensors")), tensors(&parts.join("last.safetensors")));
    assert_eq!(metrics_rows(&whole), metrics_rows(&parts));
    let rows = metrics_rows(&whole);
    assert_eq!(rows.len(), 6, "a header and 5 steps");
    assert!(rows[3].split(',').nth(8).is_some_and(|v| v.parse::<f64>().is_ok()), "step 3 validates: {}", rows[3]);
    // The checkpoint names the scene by its folder name, not by a path of this machine.
    let bytes = std::fs::read(whole.join("last.safetensors")).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let config = meta.metadata().as_ref().unwrap().get("config").unwrap().clone();
    assert!(config.contains("\"data\":\"scene\""), "{config}");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn bad_scene_folders_are_refused_before_anything_is_written() {
    let scene = &street().0;
    let run = scratch("bad").join("run");
    let train = |dir: &Path| mvrefine(&["train", "--scene", dir.to_str().unwrap(), "--steps", "1", "--batch", "1x2", "--out", run.to_str().unwrap()]);
    let refused = |what: &str, dir: &Path, needle: &str| {
        let o = train(dir);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{what}: {stderr}");
        assert!(stderr.contains(needle) && !stderr.contains("panicked"), "{what}: `{needle}` missing from {stderr}");
        assert!(!run.exists(), "{what}: the run folder was written");
    };
    let copy = |name: &str, skip: &str| {
        let d = scratch(name);
        for f in ["lq.obj", "hq.obj", "trajectory.kitti.txt"].into_iter().filter(|f| *f != skip) {
            std::fs::copy(scene.join(f), d.join(f)).unwrap();
        }
        d
    };
    refused("no folder", &scratch("bad").join("nothing"), "cannot open the scene folder");
    refused("no low-quality mesh", &copy("no-lq", "lq.obj"), "no low-quality mesh");
    refused("no trajectory", &copy("no-trajectory", "trajectory.kitti.txt"), "no trajectory");
    let empty = copy("empty-trajectory", "");
    std::fs::write(empty.join("trajectory.kitti.txt"), "").unwrap();
    refused("an empty trajectory", &empty, "trajectory.kitti.txt");
    let short = copy("short-trajectory", "");
    let first: String = std::fs::read_to_string(scene.join("trajectory.kitti.txt")).unwrap().lines().take(3).map(|l| format!("{l}\n")).collect();
    std::fs::write(short.join("trajectory.kitti.txt"), first).unwrap();
    refused("a trajectory too short to split", &short, "too few for a train and a validation split");
    // The high-quality mesh a kilometre away: the trajectory never sees it.
    let away = copy("away", "hq.obj");
    let moved: String = std::fs::read_to_string(scene.join("hq.obj"))
        .unwrap()
        .lines()
        .map(|l| match l.strip_prefix("v ") {
            Some(rest) => {
                let mut v: Vec<f64> = rest.split_whitespace().map(|x| x.parse().unwrap()).collect();
                v[0] += 1000.0;
                format!("v {}\n", v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(" "))
            }
            None => format!("{l}\n"),
        })
        .collect();
    std::fs::write(away.join("hq.obj"), moved).unwrap();
    refused("a mesh the trajectory never sees", &away, "sees this mesh");
    // --scene and --data together.
    let o = mvrefine(&["train", "--scene", scene.to_str().unwrap(), "--data", scene.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "clap refuses the pair: {}", String::from_utf8_lossy(&o.stderr));
    assert!(!run.exists());
}

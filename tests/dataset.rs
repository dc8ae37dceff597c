//! Datasets end to end: a synthetic street rendered along its trajectory, resumed,
//! repaired, read back as batches; `render-view` from the command line.

mod common;

use mvrefine::data::dataset::{self, Dataset, RenderJob, Split};
use mvrefine::data::{exr_io, synth};
use mvrefine::geometry::{Rig, Sampling};
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mvrefine-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn street(dir: &Path) -> synth::Written {
    let config = synth::SynthConfig { length: 12.0, ..synth::SynthConfig::default() };
    synth::write(&config, &dir.join("scene")).unwrap()
}

#[test]
fn a_dataset_renders_resumes_repairs_and_reads_back() {
    let ctx = common::context();
    let dir = scratch("dataset");
    let scene = street(&dir);
    let out = dir.join("views");
    let job = RenderJob {
        lq_mesh: &scene.lq,
        hq_mesh: &scene.hq,
        trajectory: &scene.trajectory,
        rig: Rig::default(),
        sampling: Sampling { perturbations: 1, ..Sampling::default() },
        near: 0.1,
        far: 200.0,
        max_locations: Some(10),
        out: &out,
    };
    let mut calls = 0;
    let report = dataset::render(&ctx, &job, |done, total| {
        calls += 1;
        assert!(done <= total);
    })
    .unwrap();
    assert!(calls >= 2, "progress is reported");
    assert_eq!((report.rendered, report.skipped), (80, 0), "10 locations × 4 views × 2 (one perturbation)");

    let data = Dataset::open(&out).unwrap();
    assert_eq!(data.index.locations, 10);
    let splits: Vec<Split> = (0..10).map(|l| data.index.views.iter().find(|v| v.location == l).unwrap().split).collect();
    assert_eq!(splits.iter().filter(|&&s| s == Split::Train).count(), 8);
    assert_eq!(splits[8], Split::Validation);
    assert_eq!(splits[9], Split::Test);
    let first = &data.index.views[0];
    let lq = exr_io::read(&out.join(&first.lq_file), &dataset::lq_channels()).unwrap();
    assert_eq!((lq.width, lq.height), (288, 96));
    let exr_io::Samples::U32(ids) = &lq.channels[8] else { panic!("id is u32") };
    assert!(ids.iter().filter(|&&i| i != 0).count() > 288 * 96 / 4, "the view sees the street");

    // Resuming skips everything; a damaged file is detected and rendered again.
    assert_eq!(dataset::render(&ctx, &job, |_, _| {}).unwrap().skipped, 80);
    let damaged = out.join(&data.index.views[5].hq_file);
    let before = exr_io::read(&damaged, &dataset::HQ_CHANNELS).unwrap().channels;
    let bytes = std::fs::read(&damaged).unwrap();
    std::fs::write(&damaged, &bytes[..bytes.len() / 3]).unwrap();
    let again = dataset::render(&ctx, &job, |_, _| {}).unwrap();
    assert_eq!((again.rendered, again.skipped), (1, 79));
    let after = exr_io::read(&damaged, &dataset::HQ_CHANNELS).unwrap().channels;
    assert!(after == before, "rendering is deterministic: the repaired view has the same values");

    // Batches of B locations × V views, location-major.
    let items = data.items(Split::Train);
    assert_eq!(items.len(), 16, "8 train locations × 2 perturbations");
    assert!(items.iter().all(|g| g.len() == 4 && g.iter().enumerate().all(|(k, v)| v.view == k)));
    let batch = data.load_batch(&ctx, &items[..2]).unwrap();
    assert_eq!(batch.lq.dims(), &[8, 8, 96, 288]);
    assert_eq!(batch.hq_idepth.dims(), &[8, 1, 96, 288]);
    assert_eq!(batch.lq_ids.dims(), &[8, 1, 96, 288]);
    assert_eq!(batch.views[4].location, items[1][0].location);
    let hq = batch.hq_idepth.download_f32().unwrap();
    assert!(hq.iter().all(|d| d.is_finite() && *d >= 0.0) && hq.iter().any(|&d| d > 0.0));
    common::assert_no_validation_messages(&ctx);

    // The index names the id rule. A folder of the former rule (an index without the
    // field) still reads, but rendering into it is refused before anything is
    // written; an unknown rule does not read.
    let index_path = out.join("index.json");
    let text = std::fs::read_to_string(&index_path).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(json["ids"], mvrefine::render::ids::RULE);
    json.as_object_mut().unwrap().remove("ids");
    let former = serde_json::to_string_pretty(&json).unwrap();
    std::fs::write(&index_path, &former).unwrap();
    assert_eq!(Dataset::open(&out).unwrap().index.ids, "hash-1mm");
    std::fs::remove_file(&damaged).unwrap();
    let err = dataset::render(&ctx, &job, |_, _| {}).err().expect("no resume into views of the 1 mm rule").to_string();
    assert!(err.contains("index.json") && err.contains("\"hash-1mm\"") && err.contains("render into a new folder"), "{err}");
    assert!(!damaged.exists() && std::fs::read_to_string(&index_path).unwrap() == former, "nothing was written");
    json["ids"] = "hash-9dp".into();
    std::fs::write(&index_path, serde_json::to_string(&json).unwrap()).unwrap();
    let err = Dataset::open(&out).err().expect("an unknown rule").to_string();
    assert!(err.contains("index.json") && err.contains("hash-9dp") && err.contains("render the dataset again"), "{err}");
    assert!(dataset::render(&ctx, &job, |_, _| {}).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn render_view_writes_the_exr_channels_and_rejects_bad_input_clearly() {
    let dir = scratch("render-view");
    let scene = street(&dir);
    let pose = dir.join("pose.txt");
    // Camera 1.7 m above the road, looking along +x (the road), OpenCV axes.
    std::fs::write(&pose, "0 0 1 2\n-1 0 0 0\n0 -1 0 1.7\n0 0 0 1\n").unwrap();
    let bin = env!("CARGO_BIN_EXE_mvrefine");
    let out = dir.join("view.exr");
    let png = dir.join("view.png");
    let run = |args: &[&str]| Command::new(bin).args(args).env("XDG_RUNTIME_DIR", "/tmp").output().unwrap();
    let mesh = scene.hq.to_str().unwrap();
    let ok = run(&["render-view", "--mesh", mesh, "--intrinsics", "144,144,143.5,47.5", "--size", "288x96", "--pose", pose.to_str().unwrap(), "--out", out.to_str().unwrap(), "--png", png.to_str().unwrap()]);
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let names = ["idepth", "R", "G", "B", "normal.X", "normal.Y", "normal.Z", "area"];
    let mut wanted: Vec<(&str, bool)> = names.iter().map(|&n| (n, false)).collect();
    wanted.push(("id", true));
    let image = exr_io::read(&out, &wanted).unwrap();
    assert_eq!((image.width, image.height), (288, 96));
    assert!(std::fs::metadata(&png).unwrap().len() > 100);

    let bad_pose = dir.join("bad_pose.txt");
    std::fs::write(&bad_pose, "1 0 0 0\n0 1 0 0\n0 0 1").unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--pose".into(), bad_pose.display().to_string()], "bad_pose.txt"),
        (vec!["--mesh".into(), dir.join("missing.obj").display().to_string()], "missing.obj"),
        (vec!["--size".into(), "288x".into()], "--size"),
        (vec!["--intrinsics".into(), "144,144,nan,47".into()], "--intrinsics"),
    ];
    for (change, expect) in cases {
        let mut args: Vec<String> = ["render-view", "--mesh", mesh, "--intrinsics", "144,144,143.5,47.5", "--size", "288x96", "--pose"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        args.push(pose.display().to_string());
        args.extend(["--out".to_string(), dir.join("other.exr").display().to_string()]);
        for pair in change.chunks(2) {
            let at = args.iter().position(|a| *a == pair[0]).unwrap();
            args[at + 1] = pair[1].clone();
        }
        let out = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(expect) && !stderr.contains("panicked"), "{expect}: {stderr}");
    }
    assert!(!dir.join("other.exr").exists(), "nothing is written on error");
    let _ = std::fs::remove_dir_all(&dir);
}

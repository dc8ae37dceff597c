//! A full disk loses nothing. `render`, `train` (checkpoints, metrics), `experiment`,
//! `refine` (its views and the fusion's point clouds and meshes) and `export` run into
//! a tmpfs too small for what they write. Each must stop with exit code 1 and an error
//! that names the file it could not write, inside the output folder, and says "no space
//! left on device"; leave no temporary file; leave every file under a final name
//! complete (it reads back whole, and is byte-identical to an uninterrupted run's where
//! those are deterministic); and, once the tmpfs is enlarged, run again (`train
//! --resume`) to the uninterrupted run's result. An append to metrics.csv that fills the
//! disk leaves no torn line.
//!
//! Mounting a tmpfs needs root: where `mount -t tmpfs` fails, a case prints
//! `full disk: CASE: SKIPPED (why)` and passes. Every case prints whether it ran (see it
//! with `cargo test --test full_disk -- --nocapture`). What a case mounts is unmounted
//! when it ends, also when it fails.

mod common;

use common::{assert_same_files, checkpoint, files, metrics_rows};
use mvrefine::files::ScratchDir;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const MIB: u64 = 1 << 20;
/// tmpfs gives files whole pages.
const PAGE: u64 = 4096;

/// A tmpfs mounted at `dir`, unmounted when dropped (a failing assertion included).
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    /// Mounts a tmpfs of `bytes` (rounded up to whole pages) at `dir`, or says why not.
    fn mount(dir: &Path, bytes: u64) -> Result<Tmpfs, String> {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        mount(&["-t", "tmpfs", "-o", &size_option(bytes), "tmpfs", s(dir)])?;
        Ok(Tmpfs { dir: dir.to_path_buf() })
    }

    /// Gives the tmpfs `bytes` (more than it holds).
    fn resize(&self, bytes: u64) {
        mount(&["-o", &format!("remount,{}", size_option(bytes)), s(&self.dir)]).unwrap_or_else(|e| panic!("{e}"));
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let unmounted = Command::new("umount").arg(&self.dir).status().is_ok_and(|s| s.success());
        if !unmounted {
            // Busy (a process that has not gone yet): detach it now, freed once unused.
            let _ = Command::new("umount").arg("-l").arg(&self.dir).status();
        }
    }
}

fn size_option(bytes: u64) -> String {
    format!("size={}k", bytes.div_ceil(PAGE) * PAGE / 1024)
}

fn mount(args: &[&str]) -> Result<(), String> {
    let o = Command::new("mount").args(args).output().map_err(|e| format!("cannot run mount: {e}"))?;
    if !o.status.success() {
        let said = String::from_utf8_lossy(&o.stderr).lines().next().unwrap_or_default().trim().to_string();
        return Err(format!("`mount {}`: {said}", args.join(" ")));
    }
    Ok(())
}

/// A scratch folder for `case` if a tmpfs can be mounted here; otherwise prints that the
/// case is skipped, and why.
fn scratch_or_skip(case: &str) -> Option<ScratchDir> {
    let scratch = ScratchDir::new(&format!("full-disk-{case}")).unwrap();
    match Tmpfs::mount(&scratch.path().join("probe"), 64 * 1024) {
        Ok(_) => Some(scratch),
        Err(why) => {
            println!("full disk: {case}: SKIPPED (it needs a tmpfs, and cannot mount one here: {why})");
            None
        }
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn mvrefine<A: AsRef<str>>(args: &[A]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mvrefine"))
        .args(args.iter().map(AsRef::as_ref))
        .env("MVREFINE_CACHE_DIR", Path::new(env!("CARGO_TARGET_TMPDIR")).join("test-cache"))
        .output()
        .expect("run mvrefine")
}

fn run<A: AsRef<str>>(args: &[A]) -> Output {
    let o = mvrefine(args);
    let shown: Vec<&str> = args.iter().map(AsRef::as_ref).collect();
    assert!(o.status.success(), "mvrefine {}: {}", shown.join(" "), String::from_utf8_lossy(&o.stderr));
    o
}

/// The bytes `dir`'s files take on a tmpfs (whole pages).
fn disk_bytes(dir: &Path) -> u64 {
    files(dir).values().map(|b| (b.len() as u64).div_ceil(PAGE) * PAGE).sum()
}

/// Room for an uninterrupted run into a tmpfs that holds `used` bytes already.
fn room(used: u64) -> u64 {
    (2 * used).max(64 * MIB)
}

/// A 5 m synthetic street in `dir`: lq.obj, hq.obj, trajectory.kitti.txt.
fn street(dir: &Path) -> PathBuf {
    let street = dir.join("street");
    run(&["synth", "--length", "5", "--seed", "2", "--out", s(&street)]);
    street
}

fn rig() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("rigs/default-48x144.toml").to_string_lossy().into_owned()
}

fn weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/tiny-street.safetensors")
}

/// What a command that ran out of space must do: exit with code 1, without a panic, on
/// an error that names a file inside `out` and says "no space left on device", and leave
/// no temporary file. Returns the file named.
fn assert_stopped_for_space(o: &Output, out: &Path, case: &str) -> PathBuf {
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{case}: expected exit code 1 on a full disk:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{case}: {stderr}");
    let line = stderr.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| panic!("{case}: no error line:\n{stderr}"));
    assert!(line.contains("no space left on device"), "{case}: the error does not say the disk is full: {line}");
    let named = PathBuf::from(line["error: ".len()..].split(": ").next().unwrap());
    assert!(named.starts_with(out) && named != out, "{case}: the error names {}, not a file inside {}: {line}", named.display(), out.display());
    assert_no_temporaries(out, case);
    named
}

/// No temporary file (`.NAME.tmpPID`) anywhere under `dir`.
fn assert_no_temporaries(dir: &Path, case: &str) {
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            assert!(!(name.starts_with('.') && name.contains(".tmp")), "{case}: a temporary file was left: {}", e.path().display());
            if e.path().is_dir() {
                stack.push(e.path());
            }
        }
    }
}

/// Whether `bytes`, the file `path`, reads back whole as its kind of file.
fn complete(path: &Path, bytes: &[u8]) -> Result<(), String> {
    let text = || std::str::from_utf8(bytes).map_err(|e| e.to_string());
    let ended = |t: &str| if t.ends_with('\n') { Ok(()) } else { Err("does not end with a newline".to_string()) };
    match path.extension().and_then(|e| e.to_str()).unwrap_or_default() {
        "exr" => mvrefine::data::exr_io::read(path, &[]).map(|_| ()).map_err(|e| e.to_string()),
        "safetensors" => safetensors::SafeTensors::deserialize(bytes).map(|_| ()).map_err(|e| e.to_string()),
        "ply" => ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new().read_ply(&mut &bytes[..]).map(|_| ()).map_err(|e| e.to_string()),
        "obj" => mvrefine::render::Mesh::load(path).map(|_| ()).map_err(|e| e.to_string()),
        "txt" => mvrefine::geometry::Trajectory::load(path, None).map(|_| ()).map_err(|e| e.to_string()),
        "png" => {
            let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().map_err(|e| e.to_string())?;
            let mut pixels = vec![0; reader.output_buffer_size().ok_or("no buffer size")?];
            reader.next_frame(&mut pixels).map(|_| ()).map_err(|e| e.to_string())
        }
        "csv" => {
            let t = text()?;
            ended(t)?;
            let fields = t.lines().next().unwrap_or_default().split(',').count();
            match t.lines().position(|l| l.split(',').count() != fields) {
                Some(i) => Err(format!("line {} has not the header's {fields} fields", i + 1)),
                None => Ok(()),
            }
        }
        "json" => serde_json::from_slice::<serde_json::Value>(bytes).map(|_| ()).map_err(|e| e.to_string()),
        "toml" => toml::from_str::<toml::Value>(text()?).map(|_| ()).map_err(|e| e.to_string()),
        "md" => text().and_then(ended),
        other => Err(format!("the test has no check for a .{other} file")),
    }
}

/// Every file under `out` (but the lock) is complete, and those the uninterrupted run
/// `expected` has (the deterministic ones) are byte-identical to its.
fn assert_files_complete(out: &Path, expected: Option<&BTreeMap<PathBuf, Vec<u8>>>, case: &str) -> BTreeMap<PathBuf, Vec<u8>> {
    let got = files(out);
    for (file, bytes) in &got {
        if let Err(why) = complete(&out.join(file), bytes) {
            panic!("{case}: {} is not complete after the disk filled: {why}", file.display());
        }
        if let Some(expected) = expected {
            assert!(expected.get(file) == Some(bytes), "{case}: {} differs from the uninterrupted run's", file.display());
        }
    }
    got
}

fn count(files: &BTreeMap<PathBuf, Vec<u8>>, suffix: &str) -> usize {
    files.keys().filter(|f| f.to_string_lossy().ends_with(suffix)).count()
}

#[test]
fn render_into_a_full_disk_keeps_its_views_and_resumes() {
    let Some(scratch) = scratch_or_skip("render") else { return };
    let street = street(scratch.path());
    let (lq, hq, trajectory, rig) = (street.join("lq.obj"), street.join("hq.obj"), street.join("trajectory.kitti.txt"), rig());
    let args = |out: &Path| {
        ["render", "--perturbations", "0", "--locations", "4", "--rig", &rig, "--lq", s(&lq), "--hq", s(&hq), "--trajectory", s(&trajectory), "--out", s(out)].map(String::from).to_vec()
    };
    // At the depth of the disk's `out`: the index names the meshes relative to itself.
    let whole = scratch.path().join("whole/out");
    std::fs::create_dir_all(whole.parent().unwrap()).unwrap();
    run(&args(&whole));
    let expected = files(&whole);
    let need = disk_bytes(&whole);

    let disk = Tmpfs::mount(&scratch.path().join("disk"), need / 2).unwrap();
    let out = disk.dir.join("out");
    let named = assert_stopped_for_space(&mvrefine(&args(&out)), &out, "render");
    let first = assert_files_complete(&out, Some(&expected), "render");
    let views = count(&first, ".exr");
    assert!(views > 0 && views < count(&expected, ".exr"), "render: the disk filled mid-run, after {views} of {} view files", count(&expected, ".exr"));

    // More space, still not enough: what was complete stays as it was, and more is done.
    disk.resize(need * 3 / 4);
    assert_stopped_for_space(&mvrefine(&args(&out)), &out, "render, again");
    let second = assert_files_complete(&out, Some(&expected), "render, again");
    assert!(first.iter().all(|(f, b)| second.get(f) == Some(b)), "render: a file complete before the second run changed");
    assert!(count(&second, ".exr") > views, "render: the second run wrote no view");

    disk.resize(room(need));
    run(&args(&out));
    assert_same_files(&files(&out), &expected, "render resumed once space was back");
    println!(
        "full disk: render: ran: {} bytes of {need} filled the disk at {} ({views} of {} view files), then {} more, then resumed to the uninterrupted dataset",
        need / 2,
        named.strip_prefix(&out).unwrap().display(),
        count(&expected, ".exr"),
        count(&second, ".exr") - views
    );
}

#[test]
fn train_into_a_full_disk_keeps_its_checkpoints_and_resumes_bit_for_bit() {
    let Some(scratch) = scratch_or_skip("train") else { return };
    let street = street(scratch.path());
    let data = scratch.path().join("data");
    run(&["render", "--perturbations", "0", "--rig", &rig(), "--lq", s(&street.join("lq.obj")), "--hq", s(&street.join("hq.obj")), "--trajectory", s(&street.join("trajectory.kitti.txt")), "--out", s(&data)]);
    let args = |out: &Path| {
        ["train", "--data", s(&data), "--preset", "tiny", "--aggregation", "none", "--transform", "off", "--steps", "4", "--batch", "1x2", "--val-every", "2", "--checkpoint-every", "2", "--seed", "3", "--out", s(out)]
            .map(String::from)
            .to_vec()
    };
    let whole = scratch.path().join("whole");
    run(&args(&whole));
    let need = disk_bytes(&whole);
    let checkpoint_bytes = std::fs::metadata(whole.join("last.safetensors")).unwrap().len();

    // Room for every file once, not for replacing a checkpoint at step 4 (its
    // temporary sits beside the old one until the rename).
    let disk = Tmpfs::mount(&scratch.path().join("disk"), need + checkpoint_bytes / 2).unwrap();
    let out = disk.dir.join("run");
    let named = assert_stopped_for_space(&mvrefine(&args(&out)), &out, "train");
    let name = named.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name == "last.safetensors" || name == "best.safetensors", "train: expected a checkpoint to fill the disk, got {name}");
    assert_files_complete(&out, None, "train");
    assert_eq!(checkpoint(&out.join("last.safetensors")).0.get("step").map(String::as_str), Some("2"), "train: the checkpoint of step 2 stays");
    assert!(metrics_rows(&out).len() > 3, "train: stopped before step 3, not mid-run");

    // Space back. A half-written last line, as a kill mid-append would leave, is dropped.
    disk.resize(room(need));
    let mut metrics = std::fs::OpenOptions::new().append(true).open(out.join("metrics.csv")).unwrap();
    std::io::Write::write_all(&mut metrics, b"5,0.04").unwrap();
    run(&["train", "--resume", s(&out)]);
    for file in ["last.safetensors", "best.safetensors"] {
        let (got, want) = (checkpoint(&out.join(file)), checkpoint(&whole.join(file)));
        assert_eq!(got.0, want.0, "train: {file}: metadata after the resume");
        assert!(got.1 == want.1, "train: {file}: tensors differ from the uninterrupted run's after the resume");
    }
    assert_eq!(metrics_rows(&out), metrics_rows(&whole), "train: metrics.csv after the resume");
    println!("full disk: train: ran: {name} filled the disk at step 4 (room for the run's {need} bytes and half a checkpoint); the resume matched the uninterrupted run bit for bit");
}

#[test]
fn experiment_into_a_full_disk_resumes_to_the_same_table() {
    let Some(scratch) = scratch_or_skip("experiment") else { return };
    let config = scratch.path().join("tiny.toml");
    std::fs::write(&config, common::tiny_experiment_config(&rig())).unwrap();
    let whole = scratch.path().join("whole");
    run(&["experiment", "--config", s(&config), "--out", s(&whole)]);
    // The table names the run's dataset folder, the one thing that differs.
    let table = |out: &Path| std::fs::read_to_string(out.join("table.csv")).unwrap().replace(s(out), "OUT");
    let need = disk_bytes(&whole);

    let disk = Tmpfs::mount(&scratch.path().join("disk"), need / 2).unwrap();
    let out = disk.dir.join("out");
    let named = assert_stopped_for_space(&mvrefine(&["experiment", "--config", s(&config), "--out", s(&out)]), &out, "experiment");
    let left = assert_files_complete(&out, None, "experiment");
    // The street's meshes and trajectory and its views do not depend on the folder (its
    // JSON and TOML files name it): as the uninterrupted run's.
    let expected = files(&whole);
    for (file, bytes) in left.iter().filter(|(f, _)| f.extension().is_some_and(|e| ["obj", "txt", "exr"].contains(&e.to_str().unwrap()))) {
        assert!(expected.get(file) == Some(bytes), "experiment: {} differs from the uninterrupted run's", file.display());
    }
    assert!(!out.join("table.csv").exists(), "experiment: a table from a run that stopped");

    disk.resize(room(need));
    run(&["experiment", "--config", s(&config), "--out", s(&out)]);
    assert_eq!(table(&out), table(&whole), "experiment: the table after the disk had room again");
    println!("full disk: experiment: ran: {} bytes of {need} filled the disk at {} ({} files complete); resumed to the same table", need / 2, named.strip_prefix(&out).unwrap().display(), left.len());
}

#[test]
fn refine_into_a_full_disk_keeps_its_views_and_resumes_to_the_same_meshes() {
    let Some(scratch) = scratch_or_skip("refine") else { return };
    let street = street(scratch.path());
    let (lq, trajectory, weights) = (street.join("lq.obj"), street.join("trajectory.kitti.txt"), weights());
    let args = |out: &Path| {
        ["refine", "--mesh", s(&lq), "--trajectory", s(&trajectory), "--weights", s(&weights), "--locations", "3", "--voxel", "0.1", "--also-uncorrected", "--out", s(out)].map(String::from).to_vec()
    };
    // At the depth of the disk's `out`: refine.json names the inputs relative to the run.
    let whole = scratch.path().join("whole/out");
    std::fs::create_dir_all(whole.parent().unwrap()).unwrap();
    run(&args(&whole));
    let expected = files(&whole);
    let plys: u64 = expected.iter().filter(|(f, _)| f.extension().is_some_and(|e| e == "ply")).map(|(_, b)| (b.len() as u64).div_ceil(PAGE) * PAGE).sum();
    let need = disk_bytes(&whole);

    // Room for the views and half the point clouds and meshes: the fusion's save fills it.
    let disk = Tmpfs::mount(&scratch.path().join("disk"), need - plys / 2).unwrap();
    let out = disk.dir.join("out");
    let named = assert_stopped_for_space(&mvrefine(&args(&out)), &out, "refine");
    assert!(named.extension().is_some_and(|e| e == "ply"), "refine: expected a point cloud or mesh to fill the disk, got {}", named.display());
    let left = assert_files_complete(&out, Some(&expected), "refine");
    assert_eq!(count(&left, ".exr"), count(&expected, ".exr"), "refine: every view file was written before the meshes");

    disk.resize(room(need));
    let o = run(&args(&out));
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 corrected now, 3 resumed"), "refine: {}", String::from_utf8_lossy(&o.stdout));
    assert_same_files(&files(&out), &expected, "refine resumed once space was back");
    let plys: Vec<String> = left.keys().filter(|f| f.extension().is_some_and(|e| e == "ply")).map(|f| f.display().to_string()).collect();
    println!("full disk: refine: ran: the fusion's save filled the disk at {} (complete before it: {plys:?}); resumed to the same files", named.strip_prefix(&out).unwrap().display());
}

#[test]
fn export_into_a_full_disk_keeps_the_file_it_would_replace() {
    let Some(scratch) = scratch_or_skip("export") else { return };
    let (whole, earlier) = (scratch.path().join("whole.safetensors"), scratch.path().join("earlier.safetensors"));
    run(&["export", "--weights", s(&weights()), "--out", s(&whole)]);
    run(&["init", "--preset", "tiny", "--seed", "1", "--out", s(&earlier)]);
    let (new, old) = (std::fs::read(&whole).unwrap(), std::fs::read(&earlier).unwrap());
    let pages = |n: usize| (n as u64).div_ceil(PAGE) * PAGE;

    // An earlier export is there; the room left is half the new one.
    let disk = Tmpfs::mount(&scratch.path().join("disk"), pages(old.len()) + pages(new.len()) / 2).unwrap();
    let target = disk.dir.join("w.safetensors");
    std::fs::write(&target, &old).unwrap();
    let named = assert_stopped_for_space(&mvrefine(&["export", "--weights", s(&weights()), "--out", s(&target)]), &disk.dir, "export");
    assert_eq!(named, target, "export: the error names the file being written");
    assert!(std::fs::read(&target).unwrap() == old, "export: the earlier file was damaged");

    disk.resize(room(pages(old.len())));
    run(&["export", "--weights", s(&weights()), "--out", s(&target)]);
    assert_eq!(checkpoint(&target), checkpoint(&whole), "export: once space was back");
    println!("full disk: export: ran: a {}-byte export into {} bytes left the earlier file whole; done once space was back", new.len(), pages(new.len()) / 2);
}

#[test]
fn an_append_to_metrics_that_fills_the_disk_leaves_no_torn_line() {
    let Some(scratch) = scratch_or_skip("metrics-append") else { return };
    let disk = Tmpfs::mount(&scratch.path().join("disk"), 16 * 1024).unwrap();
    // A file of 4000 bytes (its page has 96 free), the rest of the disk filled.
    let metrics = disk.dir.join("metrics.csv");
    let before = format!("step,loss\n{}", "1,0.5\n".repeat(665));
    assert_eq!(before.len(), 4000);
    std::fs::write(&metrics, &before).unwrap();
    let mut filler = std::fs::File::create(disk.dir.join("filler")).unwrap();
    while std::io::Write::write_all(&mut filler, &[0; 4096]).is_ok() {}
    let line = format!("100,{}", "1".repeat(300));

    let e = mvrefine::files::append_line(&metrics, &line).unwrap_err().to_string();
    assert!(e.starts_with(&format!("{}: cannot append to: no space left on device", metrics.display())), "{e}");
    assert!(std::fs::read_to_string(&metrics).unwrap() == before, "the failed append left part of its line");
    // What the append guards against: a plain write puts the part that fits.
    let mut plain = std::fs::OpenOptions::new().append(true).open(&metrics).unwrap();
    assert!(std::io::Write::write_all(&mut plain, format!("{line}\n").as_bytes()).is_err());
    let torn = std::fs::metadata(&metrics).unwrap().len() - before.len() as u64;
    assert!(torn > 0, "the disk took no part of the line: the case tests nothing");
    println!("full disk: metrics-append: ran: a {}-byte line that fit {torn} bytes was rolled back", line.len() + 1);
}

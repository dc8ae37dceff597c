//! MPI jobs (`mpirun -np 2`, docs/cluster.md): sharded render and refine give the files
//! of one process, data-parallel training gives the losses of one process (within
//! 1e-5 relative: the sums run in another order) and resumes, a failure on one rank
//! ends the job with a message naming it. Skipped, with a message, where `mpirun` is
//! not installed (`tools/setup --mpi`); `tools/test` runs this file again with
//! `--features mpi` where it is. Without the feature, a launch of two ranks must be
//! refused. `MVREFINE_MPI_STEPS` sets the training steps (default 12; the 50).

use mvrefine::files::ScratchDir;
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_mvrefine");

fn mpirun() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).map(|d| d.join("mpirun")).find(|p| p.is_file())
}

/// `mpirun -np 2 mvrefine ARGS` (as root too: CI runs as root).
fn mpi(args: &[&str]) -> Command {
    let mut c = Command::new(mpirun().expect("mpirun"));
    c.args(["-np", "2", "--oversubscribe", EXE]).args(args);
    // Ranks waiting in a collective yield the core (two ranks share two cores here).
    c.env("OMPI_MCA_mpi_yield_when_idle", "1");
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1").env("XDG_RUNTIME_DIR", std::env::var("XDG_RUNTIME_DIR").unwrap_or("/tmp".into()));
    c
}

fn one(args: &[&str]) -> Output {
    Command::new(EXE).args(args).output().expect("run mvrefine")
}

fn ok(o: Output, what: &str) -> Output {
    assert!(o.status.success(), "{what}: {}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    o
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Skips (true) with a message where this test cannot run here.
fn skip() -> bool {
    if mpirun().is_none() {
        println!("skipped: no mpirun (tools/setup --mpi installs Open MPI)");
        return true;
    }
    if !cfg!(feature = "mpi") {
        println!("skipped: built without the `mpi` feature (tools/test runs `cargo test --features mpi --test cluster` where mpirun is installed)");
        return true;
    }
    false
}

/// Every file under `dir` by relative path.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn assert_same_files(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>(), "{} and {} hold other files", a.display(), b.display());
    for (name, bytes) in &fa {
        assert!(bytes == &fb[name], "{} differs between one process and two ranks", name.display());
    }
}

/// A 10 m street and its dataset at the tiny preset's size.
fn street(dir: &Path) -> (PathBuf, PathBuf) {
    let scene = dir.join("scene");
    ok(one(&["synth", "--length", "10", "--seed", "4", "--out", s(&scene)]), "synth");
    (scene.clone(), dir.join("data"))
}

fn render_args(scene: &Path, out: &Path) -> Vec<String> {
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml");
    let p = |name: &str| s(&scene.join(name)).to_string();
    ["render", "--rig", rig, "--perturbations", "1", "--lq", &p("lq.obj"), "--hq", &p("hq.obj"), "--trajectory", &p("trajectory.kitti.txt"), "--out", s(out)].map(String::from).to_vec()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn render_and_refine_over_two_ranks_write_the_files_of_one_process() {
    if skip() {
        return;
    }
    let scratch = ScratchDir::new("cluster-shard").unwrap();
    let (scene, _) = street(scratch.path());
    let (single, sharded) = (scratch.path().join("one"), scratch.path().join("two"));
    ok(one(&strs(&render_args(&scene, &single))), "render");
    ok(mpi(&strs(&render_args(&scene, &sharded))).output().unwrap(), "mpirun render");
    assert_same_files(&single, &sharded);

    let refine = |out: &Path| ["refine", "--mesh", s(&scene.join("lq.obj")), "--trajectory", s(&scene.join("trajectory.kitti.txt")), "--locations", "6", "--out", s(out)].map(String::from).to_vec();
    let (single, sharded) = (scratch.path().join("refine-one"), scratch.path().join("refine-two"));
    ok(one(&strs(&refine(&single))), "refine");
    ok(mpi(&strs(&refine(&sharded))).output().unwrap(), "mpirun refine");
    assert_same_files(&single, &sharded);
}

/// (step, total, data, gradient, consistency, regulariser) of every row of metrics.csv.
fn losses(run: &Path) -> Vec<[f64; 6]> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    text.lines().skip(1).map(|l| std::array::from_fn(|i| l.split(',').nth(i).unwrap().parse().unwrap())).collect()
}

fn assert_same_losses(single: &[[f64; 6]], sharded: &[[f64; 6]]) {
    assert_eq!(single.len(), sharded.len(), "rows of metrics.csv");
    for (a, b) in single.iter().zip(sharded) {
        assert_eq!(a[0], b[0], "step");
        for k in 1..6 {
            let scale = a[k].abs().max(1e-12);
            assert!((a[k] - b[k]).abs() <= 1e-5 * scale, "step {}: column {k}: one process {}, two ranks {} (relative difference {:.2e})", a[0], a[k], b[k], (a[k] - b[k]).abs() / scale);
        }
    }
}

#[test]
fn training_over_two_ranks_gives_the_losses_of_one_process_and_resumes() {
    if skip() {
        return;
    }
    let steps: usize = std::env::var("MVREFINE_MPI_STEPS").ok().and_then(|v| v.parse().ok()).unwrap_or(12);
    let scratch = ScratchDir::new("cluster-train").unwrap();
    let (scene, data) = street(scratch.path());
    ok(one(&strs(&render_args(&scene, &data))), "render");
    let every = (steps / 3).max(1).to_string();
    let steps_text = steps.to_string();
    let train = |out: &Path| ["train", "--data", s(&data), "--preset", "tiny", "--batch", "4x4", "--steps", &steps_text, "--val-every", &every, "--checkpoint-every", &every, "--out", s(out)].map(String::from).to_vec();
    let (single, sharded) = (scratch.path().join("run-one"), scratch.path().join("run-two"));
    ok(one(&strs(&train(&single))), "train");
    let t = Instant::now();
    ok(mpi(&strs(&train(&sharded))).output().unwrap(), "mpirun train");
    println!("{steps} steps over two ranks in {:.1} s", t.elapsed().as_secs_f64());
    assert_same_losses(&losses(&single), &losses(&sharded));
    // Rank 0 wrote the run; the checkpoint loads in one process.
    let ctx = mvrefine::vk::Context::new().unwrap();
    mvrefine::model::Model::load(&ctx, &sharded.join("last.safetensors")).expect("the checkpoint of two ranks loads in one process");
    ok(one(&["eval", "--data", s(&data), "--weights", s(&sharded.join("last.safetensors"))]), "eval of the two ranks' checkpoint");

    // Killed (the whole job) after its first checkpoint, then resumed over two ranks.
    let killed = scratch.path().join("run-killed");
    let mut child = mpi(&strs(&train(&killed))).process_group(0).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let started = Instant::now();
    while losses_if_any(&killed) <= every.parse::<usize>().unwrap() && child.try_wait().unwrap().is_none() {
        assert!(started.elapsed() < Duration::from_secs(600), "never reached the first checkpoint");
        std::thread::sleep(Duration::from_millis(20));
    }
    // The ranks first (mpirun's children hold the run's lock), then the job's group;
    // the resume starts once they are gone.
    let ranks = ranks_of(&child);
    ranks.iter().for_each(|p| kill_process(p));
    kill_group(&child);
    let _ = child.wait();
    wait_until_gone(&ranks);
    wait_for_the_lock(&killed, &ranks);
    ok(mpi(&["train", "--resume", s(&killed)]).output().unwrap(), "mpirun train --resume");
    assert_same_losses(&losses(&single), &losses(&killed));
}

fn losses_if_any(run: &Path) -> usize {
    std::fs::read_to_string(run.join("metrics.csv")).map(|t| t.lines().count().saturating_sub(1)).unwrap_or(0)
}

/// The pids of the ranks mpirun `child` started.
fn ranks_of(child: &std::process::Child) -> Vec<String> {
    let out = Command::new("pgrep").args(["-P", &child.id().to_string(), "mvrefine"]).output().unwrap().stdout;
    String::from_utf8(out).unwrap().split_whitespace().map(String::from).collect()
}

/// Waits (at most a minute) until each of `pids` has exited (gone, or a zombie).
fn wait_until_gone(pids: &[String]) {
    let alive = |p: &String| std::fs::read_to_string(format!("/proc/{p}/stat")).is_ok_and(|s| !s.rsplit(')').next().unwrap_or("").trim_start().starts_with('Z'));
    let started = Instant::now();
    while pids.iter().any(alive) {
        assert!(started.elapsed() < Duration::from_secs(60), "ranks {pids:?} still running a minute after SIGKILL");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits (at most a minute) until `run`'s folder lock is free: the killed job let go.
fn wait_for_the_lock(run: &Path, ranks: &[String]) {
    let started = Instant::now();
    while let Err(e) = mvrefine::files::FolderLock::acquire(run) {
        let locks = std::fs::read_to_string("/proc/locks").unwrap_or_default();
        assert!(started.elapsed() < Duration::from_secs(60), "{e} a minute after the job (ranks {ranks:?}) was killed; /proc/locks:\n{locks}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// SIGKILL to the child's process group, by the system call: Debian 12's procps `kill`
/// reads `kill -KILL -12345` as `kill(-1, SIGKILL)`, which ends every process (CI's
/// run, the tester's shell).
fn kill_group(child: &std::process::Child) {
    let pgid = libc::pid_t::try_from(child.id()).expect("a pid");
    assert!(pgid > 1);
    // SAFETY: kill(2) with a negative pid signals that process group only.
    unsafe { libc::kill(-pgid, libc::SIGKILL) };
}

/// SIGKILL to one process, by the system call (see kill_group).
fn kill_process(pid: &str) {
    let pid: libc::pid_t = pid.parse().expect("a pid");
    assert!(pid > 1);
    // SAFETY: kill(2) with a positive pid signals that process only.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0, "kill {pid}");
}


#[test]
fn a_failing_or_killed_rank_ends_the_job_with_a_message() {
    if skip() {
        return;
    }
    let scratch = ScratchDir::new("cluster-fail").unwrap();
    let (scene, data) = street(scratch.path());
    ok(one(&strs(&render_args(&scene, &data))), "render");
    let run = scratch.path().join("run");
    let train = ["train", "--data", s(&data), "--preset", "tiny", "--batch", "4x4", "--steps", "100000", "--out", s(&run)];

    // An error on rank 0 alone (a run is already there) while rank 1 waits in a collective.
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("config.toml"), "not a run").unwrap();
    let t = Instant::now();
    let o = mpi(&train).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the job succeeded");
    assert!(stderr.contains("rank 0 of 2") && stderr.contains("a run is already here"), "{stderr}");
    assert!(t.elapsed() < Duration::from_secs(120), "the job took {:?} to end", t.elapsed());
    std::fs::remove_dir_all(&run).unwrap();

    // Rank 1 killed mid-training: mpirun ends the job and names the rank.
    let mut child = mpi(&train).stdout(Stdio::null()).stderr(Stdio::piped()).process_group(0).spawn().unwrap();
    let started = Instant::now();
    while losses_if_any(&run) < 2 {
        assert!(started.elapsed() < Duration::from_secs(600) && child.try_wait().unwrap().is_none(), "training never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    let pids = ranks_of(&child);
    assert_eq!(pids.len(), 2, "the ranks of the job: {pids:?}");
    let killed_at = Instant::now();
    // The higher pid was started second: rank 1 (either way, one rank dies).
    let victim = pids.iter().max_by_key(|p| p.parse::<u32>().unwrap()).unwrap();
    kill_process(victim);
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if killed_at.elapsed() > Duration::from_secs(60) {
            kill_group(&child);
            panic!("the job did not end within 60 s of a rank's death");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the job succeeded after a rank died");
    assert!(stderr.contains("rank") && stderr.contains("signal 9"), "mpirun's message: {stderr}");
    println!("the job ended {:.1} s after a rank was killed; mpirun said:\n{stderr}", killed_at.elapsed().as_secs_f64());
}

#[test]
fn without_the_feature_two_ranks_are_refused() {
    if mpirun().is_none() {
        println!("skipped: no mpirun (tools/setup --mpi installs Open MPI)");
        return;
    }
    if cfg!(feature = "mpi") {
        println!("skipped: built with the `mpi` feature");
        return;
    }
    let scratch = ScratchDir::new("cluster-none").unwrap();
    let o = mpi(&["render", "--lq", "x.obj", "--hq", "x.obj", "--trajectory", "t.txt", "--out", s(&scratch.path().join("out"))]).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("built without MPI"), "{stderr}");
    assert!(!scratch.path().join("out").exists(), "a rank wrote output");
}

//! The mvrefine command line.

use clap::{Parser, Subcommand};
#[cfg(feature = "dev")]
use bench::BenchMode;
use mvrefine::cluster::Cluster;
use mvrefine::data::{dataset, exr_io, preview};
use mvrefine::geometry::{Rig, Sampling};
use mvrefine::render::raster::{self, GpuMesh, RasterCamera, CHANNEL_NAMES, FEATURES};
use mvrefine::render::Mesh;
use mvrefine::vk::{self, Context};
use mvrefine::{DType, Error};
use std::path::Path;
use std::path::PathBuf;
use std::process::ExitCode;

#[cfg(feature = "dev")]
mod bench;
#[cfg(feature = "dev")]
mod check_gradients;
mod compare;
mod degrade;
mod demo;
mod refine;

#[derive(Parser)]
#[command(name = "mvrefine", version, about = "Corrects 3-D reconstructions from multiple rendered views (Vulkan compute engine)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Lists every Vulkan device, the one chosen, and the limits and features the engine uses.
    Info,
    /// Times the ops at the network's shapes: median of several runs, GFLOP/s or GB/s.
    #[cfg(feature = "dev")]
    Bench {
        #[command(subcommand)]
        mode: Option<BenchMode>,
        /// Only the cases whose name contains this (e.g. `conv2d`, `elu`).
        filter: Option<String>,
        /// Timed runs per case.
        #[arg(long, default_value_t = 5)]
        runs: usize,
    },
    /// Times the ops at the network's shapes (in builds with `--features dev` only).
    #[cfg(not(feature = "dev"))]
    Bench {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
        args: Vec<String>,
    },
    /// The tape's gradient of a checkpoint's network on one rendered location against
    /// central differences of the f64 reference, for a sample of parameters of every kind
    /// of block (L = Σ c·Δ*, fixed c; dev builds only).
    #[cfg(feature = "dev")]
    CheckGradients {
        #[arg(long, value_name = "W")]
        weights: PathBuf,
        /// A rendered dataset at the weights' resolution.
        #[arg(long, value_name = "DIR")]
        data: PathBuf,
        /// train, validation or test.
        #[arg(long, default_value = "validation")]
        split: String,
        /// Which location of the split (0 = its first).
        #[arg(long, default_value_t = 0)]
        location: usize,
        /// The central differences' step.
        #[arg(long, default_value_t = 1e-4)]
        step: f64,
    },
    /// Renders one view of a mesh into an EXR file (channels idepth, R, G, B, normal.X,
    /// normal.Y, normal.Z, area as f32 and id as u32), with an optional PNG preview.
    RenderView {
        #[arg(long, value_name = "FILE")]
        mesh: PathBuf,
        /// fx,fy,cx,cy in pixels (OpenCV convention: pixel (i, j) is centred at (j, i)).
        #[arg(long, value_name = "FX,FY,CX,CY")]
        intrinsics: String,
        /// Image size, width x height.
        #[arg(long, value_name = "WxH")]
        size: String,
        /// 4×4 world_from_camera matrix: 16 whitespace-separated numbers, row-major.
        #[arg(long, value_name = "FILE")]
        pose: PathBuf,
        #[arg(long, default_value_t = 0.1)]
        near: f64,
        #[arg(long, default_value_t = 1000.0)]
        far: f64,
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
        /// Also write a PNG preview of the inverse depth.
        #[arg(long, value_name = "FILE")]
        png: Option<PathBuf>,
    },
    /// Renders a dataset: for every view along a trajectory, the low-quality mesh's
    /// features and the high-quality mesh's inverse depth and ids (EXR), plus
    /// DIR/index.json. Resumable: finished views are skipped.
    Render {
        #[arg(long, value_name = "FILE")]
        lq: PathBuf,
        #[arg(long, value_name = "FILE")]
        hq: PathBuf,
        /// KITTI or TUM pose file.
        #[arg(long, value_name = "FILE")]
        trajectory: PathBuf,
        /// Rig file (TOML, docs/rig.md) [default: the four default views].
        #[arg(long, value_name = "FILE")]
        rig: Option<PathBuf>,
        /// Metres of path between samples.
        #[arg(long, default_value_t = 0.65)]
        spacing: f64,
        /// Perturbed copies of each view.
        #[arg(long, default_value_t = 3)]
        perturbations: usize,
        #[arg(long, default_value_t = dataset::DEFAULT_NEAR)]
        near: f64,
        #[arg(long, default_value_t = dataset::DEFAULT_FAR)]
        far: f64,
        /// Only the first N locations.
        #[arg(long)]
        locations: Option<usize>,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// The main job, end to end on a built-in synthetic street: writes the scene,
    /// renders a stretch at 48×144, corrects it with the shipped weights, prints the
    /// table (uncorrected against corrected) and writes PNG previews (low- and
    /// high-quality inverse depth, the uncorrected and the corrected error).
    Demo {
        #[arg(long, value_name = "DIR", default_value = "mvrefine-demo")]
        out: PathBuf,
        /// Locations (trajectory samples 0.65 m apart) to render [default: 8; with
        /// --train every location of the street].
        #[arg(long)]
        locations: Option<usize>,
        /// Correct with these weights instead of the shipped weights/tiny-street.safetensors.
        #[arg(long, value_name = "W")]
        weights: Option<PathBuf>,
        /// Train a tiny model from scratch here instead (a few minutes), then correct
        /// the street's test split with it and show its curves.
        #[arg(long)]
        train: bool,
        /// Training steps with --train.
        #[arg(long, default_value_t = 60)]
        steps: u64,
    },
    /// Writes freshly initialised weights of a model (PyTorch's default initialisation,
    /// seeded and deterministic).
    Init {
        /// paper, small or tiny (MODEL.md).
        #[arg(long, default_value = "tiny")]
        preset: String,
        /// none (the single-view baseline), average or attention.
        #[arg(long, default_value = "attention")]
        aggregation: String,
        /// off, literal or fused.
        #[arg(long, default_value = "fused")]
        transform: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_name = "W.safetensors")]
        out: PathBuf,
    },
    /// Writes a checkpoint's weights alone (no Adam moments: a third of the size), with
    /// its model and training metadata: the form weights are shipped in.
    Export {
        #[arg(long, value_name = "W")]
        weights: PathBuf,
        #[arg(long, value_name = "OUT.safetensors")]
        out: PathBuf,
    },
    /// Runs the network on one batch: IN holds `features` f32 [B,V,8,H,W], `ids` u32
    /// [B,V,1,H,W], `K` f32 [B,V,3,3] and `poses` f32 [B,V,4,4] (world_from_camera);
    /// OUT gets `delta` (Δ*) and `idepth` (d*), f32 [B,V,1,H,W] (docs/model.md).
    Forward {
        #[arg(long, value_name = "W.safetensors")]
        weights: PathBuf,
        #[arg(long, value_name = "IN.safetensors")]
        input: PathBuf,
        #[arg(long, value_name = "OUT.safetensors")]
        out: PathBuf,
        /// Evaluate the feature transform another way (literal or fused: same weights).
        #[arg(long)]
        transform: Option<String>,
        /// Keep d_lq (and Δ* = 0) where d* differs from it by less than this fraction
        /// of it: the relative dead zone (0: off; docs/weights.md).
        #[arg(long, default_value_t = 0.0)]
        dead_zone: f64,
    },
    /// Trains a model on a rendered dataset (MODEL.md's loss, Adam, schedule, clipping):
    /// RUN/config.toml, metrics.csv, curves.png, last.safetensors, best.safetensors.
    /// `--resume RUN` continues a run from its last checkpoint, bit for bit.
    Train {
        /// A `mvrefine render` dataset (its train split; validation from its validation split).
        #[arg(long, value_name = "DIR", required_unless_present_any = ["resume", "scene"], conflicts_with = "scene")]
        data: Option<PathBuf>,
        /// Render every batch's views on the fly from this scene folder (`lq.obj`/`.ply`,
        /// `hq.*`, a trajectory: as `mvrefine synth` writes it) at poses drawn along the
        /// train split of its trajectory, freshly perturbed every step; repeat for several
        /// scenes. Validation: the unperturbed views of the validation split (or --val-data).
        #[arg(long, value_name = "DIR", conflicts_with = "resume")]
        scene: Vec<PathBuf>,
        /// The rig of the --scene views [default: the preset's built-in rig].
        #[arg(long, value_name = "R.toml", requires = "scene")]
        rig: Option<PathBuf>,
        /// Validation views from this dataset's validation split instead.
        #[arg(long, value_name = "DIR", conflicts_with = "resume")]
        val_data: Option<PathBuf>,
        #[arg(long, default_value = "tiny", conflicts_with = "resume")]
        preset: String,
        #[arg(long, default_value = "attention", conflicts_with = "resume")]
        aggregation: String,
        #[arg(long, default_value = "fused", conflicts_with = "resume")]
        transform: String,
        #[arg(long, default_value_t = 1000, conflicts_with = "resume")]
        steps: u64,
        /// Locations × views per batch.
        #[arg(long, default_value = "4x4", conflicts_with = "resume")]
        batch: String,
        #[arg(long, default_value_t = 100, conflicts_with = "resume")]
        val_every: u64,
        #[arg(long, default_value_t = 100, conflicts_with = "resume")]
        checkpoint_every: u64,
        #[arg(long, default_value_t = 0, conflicts_with = "resume")]
        seed: u64,
        /// The run folder.
        #[arg(long, value_name = "RUN", required_unless_present = "resume")]
        out: Option<PathBuf>,
        /// Continue the run in this folder.
        #[arg(long, value_name = "RUN")]
        resume: Option<PathBuf>,
    },
    /// Measures models on a rendered dataset with the paper's metrics: the table
    /// (uncorrected first, then one row per weights file) as markdown and CSV, the error
    /// against distance (CSV, PNG), and per-view error previews.
    Eval {
        #[arg(long, value_name = "DIR")]
        data: PathBuf,
        /// train, validation, test, or all (every location).
        #[arg(long, default_value = "test")]
        split: String,
        /// One or more checkpoints.
        #[arg(long, value_name = "W", num_args = 1.., required = true)]
        weights: Vec<PathBuf>,
        /// Folder for table.md, table.csv, distance.csv, distance.png and previews.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Views with an error preview (for the first weights file).
        #[arg(long, default_value_t = 8)]
        previews: usize,
        /// Relative dead zones τ on d*, comma-separated: one row per weights file and τ
        /// (0: the plain row; docs/weights.md).
        #[arg(long, default_value = "0")]
        dead_zone: String,
    },
    /// Meshes against a reference mesh in 3-D, on points sampled on both surfaces:
    /// accuracy, completeness, chamfer, precision, recall and F-score at --tau (docs/refine.md);
    /// with --out also compare.md, compare.csv and each mesh coloured by its distance.
    CompareMeshes(compare::CompareArgs),
    /// Training runs side by side: validation iMAE and δ < 1.05 at every validation step
    /// from each RUN/metrics.csv, with steps and median time a step (also of runs still
    /// going); with --out also runs.md and validation.png.
    CompareRuns {
        #[arg(required = true, value_name = "RUN")]
        runs: Vec<PathBuf>,
        /// Comma-separated names for the runs (default: their folders' names).
        #[arg(long)]
        names: Option<String>,
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// How much the views of a location share: for every target and source view, the
    /// share of the target's surface the source sees unoccluded (the masks multi-view
    /// aggregation uses), with --weights each model's errors on those pixels and on the
    /// others; with --out also overlap.md and overlap.png (one location).
    Overlap {
        #[arg(long, value_name = "DIR")]
        data: PathBuf,
        /// train, validation, test, or all (every location).
        #[arg(long, default_value = "all")]
        split: String,
        /// Also each checkpoint's errors on the pixels another view sees and on the others.
        #[arg(long, value_name = "W", num_args = 1..)]
        weights: Vec<PathBuf>,
        /// Folder for overlap.md and overlap.png.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
    /// Degrades any mesh by a recipe independent of synth's (decimation, range noise
    /// along the trajectory's viewing rays, bulges, holes, a range limit; docs/degrade.md).
    Degrade(degrade::DegradeArgs),
    /// Corrects a low-quality mesh's views along a trajectory and fuses them back:
    /// views/ (corrected inverse depth), points.ply and mesh.ply (TSDF fusion on the
    /// device); with --also-uncorrected the same from the uncorrected depths.
    Refine(refine::RefineArgs),
    /// The paper's Table II here: renders the dataset (or reuses it), trains every
    /// configuration of the config with the same seed, data and steps, evaluates each on
    /// the test split: OUT/table.md, table.csv, curves-RUN.png, runs/, eval/. Resumable.
    Experiment {
        #[arg(long, value_name = "FILE", default_value = "experiments/table2.toml")]
        config: PathBuf,
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Writes a synthetic street: DIR/hq.obj (high quality), DIR/lq.obj (degraded like a
    /// stereo reconstruction), DIR/trajectory.kitti.txt and DIR/synth.json (docs/synth.md).
    Synth {
        /// Output folder (created if missing).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Seed of the layout and the degradation [default: 0, or the config's].
        #[arg(long)]
        seed: Option<u64>,
        /// Road length in metres [default: 60, or the config's].
        #[arg(long, value_name = "METRES")]
        length: Option<f64>,
        /// TOML file overriding any scene or degradation parameter (docs/synth.md).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
}

/// Loads a mesh and prints what loading it skipped, `warning: FILE: MESSAGE` a line.
fn load_mesh(path: &Path) -> mvrefine::Result<Mesh> {
    let (mesh, warnings) = Mesh::load_with_warnings(path)?;
    for w in warnings {
        eprintln!("warning: {}: {w}", path.display());
    }
    Ok(mesh)
}

/// env_logger, with warnings printed as `warning: MESSAGE`, like the errors: those of
/// the library (a mesh `render` or `refine` loads, the pipeline cache) read as the
/// command's own.
struct CliLogger(env_logger::Logger);

impl log::Log for CliLogger {
    fn enabled(&self, metadata: &log::Metadata) -> bool {
        self.0.enabled(metadata)
    }

    fn log(&self, record: &log::Record) {
        if record.level() == log::Level::Warn && self.0.matches(record) {
            eprintln!("warning: {}", record.args());
        } else {
            self.0.log(record);
        }
    }

    fn flush(&self) {
        self.0.flush();
    }
}

/// The device context of every command: the environment's options, and under an MPI
/// launcher the rank's device.
fn device_context() -> mvrefine::Result<Context> {
    Context::with_options(mvrefine::cluster::device_options())
}

fn main() -> ExitCode {
    let logger = env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).build();
    log::set_max_level(logger.filter());
    // Fails only if a logger is set already, and then that one logs.
    let _ = log::set_boxed_logger(Box::new(CliLogger(logger)));
    let cli = Cli::parse();
    let cluster = match Cluster::from_env() {
        Ok(cluster) => cluster,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = run(cli.command, &cluster);
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if cluster.size() > 1 => {
            // Ends every rank: the others would wait for this one's part of a collective.
            eprintln!("error: {}: {e}", cluster.describe());
            cluster.abort(1)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The commands that run as several ranks of an MPI job (docs/cluster.md).
const SHARDED: &str = "train, render and refine";

fn run(command: Command, cluster: &Cluster) -> mvrefine::Result<()> {
    let sharded = matches!(command, Command::Train { .. } | Command::Render { .. } | Command::Refine(_));
    if cluster.size() > 1 && !sharded {
        return Err(Error::InvalidArgument(format!("only {SHARDED} run over several MPI ranks; run this command as one process (without mpirun)")));
    }
    match command {
        Command::Info => info(),
        #[cfg(feature = "dev")]
        Command::Bench { mode, filter, runs } => bench::bench(mode, filter.as_deref(), runs),
        // The benchmarks live in the `dev` feature, out of the shipped library.
        #[cfg(not(feature = "dev"))]
        Command::Bench { .. } => Err(Error::InvalidArgument(
            "`mvrefine bench` is not in this build: the benchmarks need the `dev` feature (cargo build --release --features dev)".into(),
        )),
        Command::Synth { out, seed, length, config } => synth(&out, seed, length, config.as_deref()),
        Command::RenderView { mesh, intrinsics, size, pose, near, far, out, png } => {
            render_view(&mesh, &intrinsics, &size, &pose, near, far, &out, png.as_deref())
        }
        Command::Render { lq, hq, trajectory, rig, spacing, perturbations, near, far, locations, out } => {
            let sampling = Sampling { spacing, perturbations, ..Sampling::default() };
            let rig = rig.as_deref().map(Rig::load).transpose().map(Option::unwrap_or_default);
            rig.and_then(|rig| render(cluster, &lq, &hq, &trajectory, rig, sampling, near, far, locations, &out)).map(|_| ())
        }
        Command::Demo { out, locations, weights, train, steps } => demo::demo(&demo::DemoOptions { out, locations, weights, train: train.then_some(steps) }),
        Command::Train { data, scene, rig, val_data, preset, aggregation, transform, steps, batch, val_every, checkpoint_every, seed, out, resume } => match resume {
            Some(run) => train(cluster, None, &run),
            None => (|| {
                use mvrefine::train::config::TrainConfig;
                let model = mvrefine::model::ModelConfig::new(preset.parse()?, aggregation.parse()?, transform.parse()?);
                // Absolute, so that `--resume` works from any folder.
                let absolute = |d: &PathBuf, what: &str| std::fs::canonicalize(d).map_err(|e| Error::file(d, format!("cannot open the {what}: {e}")));
                let mut config = match data {
                    Some(data) => TrainConfig::new(absolute(&data, "dataset")?, model, steps),
                    None => TrainConfig::on_the_fly(scene.iter().map(|d| absolute(d, "scene folder")).collect::<mvrefine::Result<_>>()?, model, steps),
                };
                config.rig = rig.as_deref().map(Rig::load).transpose()?;
                let val_data = val_data.map(|d| absolute(&d, "dataset")).transpose()?;
                let lv = numbers("batch", &batch, 'x', 2)?;
                if lv.iter().any(|&v| v < 1.0 || v.fract() != 0.0) {
                    return Err(Error::InvalidArgument(format!("--batch {batch:?}: expected LOCATIONSxVIEWS, e.g. 4x4")));
                }
                (config.locations, config.views) = (lv[0] as usize, lv[1] as usize);
                (config.val_data, config.val_every, config.checkpoint_every, config.seed) = (val_data, val_every, checkpoint_every, seed);
                train(cluster, Some(config), &out.unwrap_or_default())
            })(),
        },
        #[cfg(feature = "dev")]
        Command::CheckGradients { weights, data, split, location, step } => check_gradients::check_gradients(&weights, &data, &split, location, step),
        Command::Experiment { config, out } => experiment(&config, &out),
        Command::Eval { data, split, weights, out, previews, dead_zone } => eval(data, &split, weights, out, previews, &dead_zone),
        Command::CompareRuns { runs, names, out } => compare_runs(&runs, names.as_deref(), out.as_deref()),
        Command::Overlap { data, split, weights, out } => overlap(&data, &split, &weights, out.as_deref()),
        Command::CompareMeshes(args) => compare::compare_meshes(&args),
        Command::Degrade(args) => degrade::degrade(&args),
        Command::Refine(args) => refine::refine(cluster, &args),
        Command::Init { preset, aggregation, transform, seed, out } => init(&preset, &aggregation, &transform, seed, &out),
        Command::Export { weights, out } => export(&weights, &out),
        Command::Forward { weights, input, out, transform, dead_zone } => forward(&weights, &input, &out, transform.as_deref(), dead_zone),
    }
}

fn info() -> mvrefine::Result<()> {
    let devices = vk::list_devices()?;
    println!("Vulkan devices seen:");
    for d in &devices {
        println!("  {}", d.summary());
    }
    let ctx = device_context()?;
    let chosen = ctx.info();
    println!("\nchosen: [{}] {} (set MVREFINE_DEVICE=<index or name> to choose another)", chosen.index, chosen.name);
    println!("{}", chosen.limits_report());
    let stats = ctx.pipeline_stats();
    match &stats.cache_file {
        Some(f) => println!("  pipeline cache             {} ({} bytes loaded)", f.display(), stats.loaded_bytes),
        None => println!("  pipeline cache             off"),
    }
    println!(
        "  kernels specialized        {}",
        if stats.specializing { "ahead, by SPIRV-Tools (MVREFINE_SPECIALIZE=0 leaves it to the driver)" } else { "by the driver (MVREFINE_SPECIALIZE=1: ahead)" }
    );
    println!("  validation layer           {}", if ctx.validation_enabled() { "on" } else { "off (MVREFINE_VALIDATE=1 turns it on)" });
    println!("  kernels built in           {}", mvrefine::kernels::KERNELS.len());
    Ok(())
}

/// A progress bar drawn with `template` (indicatif's template syntax).
pub(crate) fn progress_bar(template: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(0);
    if let Ok(style) = indicatif::ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}

pub(crate) fn show_progress(bar: &indicatif::ProgressBar, done: usize, total: usize, what: &str) {
    bar.set_length(total as u64);
    bar.set_position(done as u64);
    bar.set_message(what.to_string());
}

fn train(cluster: &Cluster, config: Option<mvrefine::train::config::TrainConfig>, run: &Path) -> mvrefine::Result<()> {
    use mvrefine::train::trainer::Trainer;
    let ctx = device_context()?;
    let mut trainer = match config {
        Some(config) => Trainer::start_on(&ctx, Some(cluster), run, config)?,
        None => Trainer::resume_on(&ctx, Some(cluster), run)?,
    };
    if !cluster.is_root() {
        // Rank 0 speaks for the job.
        return trainer.run(&mut |_, _| {});
    }
    let (first, total) = (trainer.optimizer.step, trainer.config.steps);
    let ranks = if cluster.size() > 1 { format!(", over {} ranks", cluster.size()) } else { String::new() };
    let data = match &trainer.config.data {
        Some(dir) => dir.display().to_string(),
        None => format!("views rendered on the fly from {}", trainer.config.scenes.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")),
    };
    println!("training {} on {data} ({} × {} views a batch{ranks}), steps {}..{total}, run {}", trainer.model.config, trainer.config.locations, trainer.config.views, first + 1, run.display());
    let bar = progress_bar("{bar:30} step {pos}/{len} {msg} ({per_sec}, {eta} left)");
    bar.set_length(total);
    bar.set_position(first);
    trainer.run(&mut |r, val| {
        bar.set_position(r.step);
        bar.set_message(format!(
            "loss {:.4} (data {:.4}, grad {:.4}, gc {:.4}, L2 {:.1}) lr {:.2e} |g| {:.3}, views {:.0} ms of {:.2} s",
            r.total, r.data, r.gradient, r.consistency, r.regulariser, r.lr, r.grad_norm, 1e3 * r.data_seconds, r.seconds
        ));
        if let Some(m) = val {
            bar.suspend(|| println!("step {}: validation iMAE {:.5} iRMSE {:.5} δ<1.05 {:.4}", r.step, m.imae(), m.irmse(), m.thacc(0)));
        }
    })?;
    bar.finish();
    let files = &trainer.files;
    println!("done: {}, {}, {}, {}", files.metrics().display(), files.curves().display(), files.last().display(), files.best().display());
    Ok(())
}

fn experiment(config: &Path, out: &Path) -> mvrefine::Result<()> {
    use mvrefine::eval::experiment::{self, Progress};
    let ctx = device_context()?;
    let bar = progress_bar("{bar:30} {pos}/{len} ({elapsed}, {eta} left) {msg}");
    let rows = experiment::run(&ctx, config, out, &mut |p| match p {
        Progress::Rendering(done, total) => show_progress(&bar, done, total, "rendering"),
        Progress::Training { run, step, steps, loss } => show_progress(&bar, step as usize, steps as usize, &format!("training {run}: loss {loss:.4}")),
        Progress::Skipped(run) => bar.suspend(|| println!("{run}: trained already")),
        Progress::Evaluating(done, total) => show_progress(&bar, done, total, "evaluating"),
    })?;
    bar.finish_and_clear();
    print!("{}", mvrefine::eval::markdown(&rows));
    println!("wrote {}: table.md, table.csv, curves-*.png, runs/, eval/", out.display());
    Ok(())
}

fn eval(data: PathBuf, split: &str, weights: Vec<PathBuf>, out: Option<PathBuf>, previews: usize, dead_zone: &str) -> mvrefine::Result<()> {
    use mvrefine::eval::{self, EvalOptions};
    let dead_zones = numbers("dead-zone", dead_zone, ',', dead_zone.split(',').count())?;
    let opts = EvalOptions { data, split: eval::parse_split(split)?, weights, out, previews, dead_zones };
    let ctx = device_context()?;
    let bar = progress_bar("{bar:30} {pos}/{len} ({elapsed}, {eta} left) {msg}");
    let rows = eval::run(&ctx, &opts, &mut |done, total, what| show_progress(&bar, done, total, what))?;
    bar.finish_and_clear();
    print!("{}", eval::markdown(&rows));
    if let Some(out) = &opts.out {
        println!("wrote {}: table.md, table.csv, distance.csv, distance.png, previews/", out.display());
    }
    Ok(())
}

fn compare_runs(runs: &[PathBuf], names: Option<&str>, out: Option<&Path>) -> mvrefine::Result<()> {
    use mvrefine::eval::compare_runs;
    let names: Vec<&str> = names.map(|n| n.split(',').collect()).unwrap_or_default();
    if !names.is_empty() && names.len() != runs.len() {
        return Err(Error::InvalidArgument(format!("--names: {} names for {} runs", names.len(), runs.len())));
    }
    let curves = runs.iter().enumerate().map(|(k, r)| compare_runs::read(r, names.get(k).copied())).collect::<mvrefine::Result<Vec<_>>>()?;
    print!("{}", compare_runs::markdown(&curves));
    if let Some(out) = out {
        println!("wrote {}: runs.md, validation.png", compare_runs::write(out, &curves)?.display());
    }
    Ok(())
}

fn overlap(data: &Path, split: &str, weights: &[PathBuf], out: Option<&Path>) -> mvrefine::Result<()> {
    use mvrefine::eval::{self, overlap};
    let split = eval::parse_split(split)?;
    let ctx = device_context()?;
    let bar = progress_bar("{bar:30} {pos}/{len} locations ({elapsed}, {eta} left)");
    let measured = overlap::run(&ctx, data, split, weights, &mut |done, total| show_progress(&bar, done, total, ""))?;
    bar.finish_and_clear();
    print!("{}", overlap::markdown(&measured));
    if let Some(out) = out {
        overlap::write(out, &measured)?;
        println!("wrote {}: overlap.md, overlap.png (location {})", out.display(), measured.picture.location);
    }
    Ok(())
}

fn init(preset: &str, aggregation: &str, transform: &str, seed: u64, out: &Path) -> mvrefine::Result<()> {
    use mvrefine::model::{Model, ModelConfig};
    let config = ModelConfig::new(preset.parse()?, aggregation.parse()?, transform.parse()?);
    let ctx = device_context()?;
    let model = Model::init(&ctx, config, seed)?;
    model.save(out, 0)?;
    println!("wrote {} ({config}; {} tensors, {} parameters, seed {seed})", out.display(), model.params.len(), model.params.count());
    Ok(())
}

fn export(weights: &Path, out: &Path) -> mvrefine::Result<()> {
    use mvrefine::model::Model;
    let ctx = device_context()?;
    let (model, info) = Model::load_with_info(&ctx, weights)?;
    let mut train = info.config.get("train").cloned().unwrap_or_default();
    // Shipped weights name their data by its folder's name, not a path of this machine.
    if let Some(data) = train.get_mut("data") {
        if let Some(name) = data.as_str().map(mvrefine::files::shipped_name) {
            *data = name.into();
        }
    }
    model.save_with(out, info.step, train, mvrefine::nn::checkpoint::SavedMoments::None)?;
    println!("wrote {} ({}, step {}; {} parameters, no optimiser moments)", out.display(), model.config, info.step, model.params.count());
    Ok(())
}

fn forward(weights: &Path, input: &Path, out: &Path, transform: Option<&str>, dead_zone: f64) -> mvrefine::Result<()> {
    use mvrefine::model::{dead_zone as zone, io::ForwardInput, Model, Step};
    zone::validate(dead_zone).map_err(|m| Error::InvalidArgument(format!("--dead-zone {dead_zone}: {m}")))?;
    let started = std::time::Instant::now();
    let data = ForwardInput::read(input)?;
    let ctx = device_context()?;
    let mut model = Model::load(&ctx, weights)?;
    if let Some(t) = transform {
        model.config = model.config.with_transform(t.parse()?)?;
    }
    let (ph, pw) = model.config.preset.image_size();
    if (data.height, data.width) != (ph, pw) {
        return Err(Error::file(input, format!("tensor `features`: views of {}×{}, but the weights are of the {} preset, which runs at {ph}×{pw}", data.height, data.width, model.config.preset)));
    }
    let batch = data.upload(&ctx)?;
    let mut step = Step::inference(&ctx, &model.params)?;
    let output = model.forward(&mut step, &batch)?;
    step.submit()?;
    let (mut delta, mut idepth) = (output.delta.value().download_f32()?, output.idepth.value().download_f32()?);
    // Per view: d_lq is feature channel 0; where the dead zone keeps it, Δ* is 0.
    let hw = data.height * data.width;
    for (v, (d, dl)) in idepth.chunks_mut(hw).zip(delta.chunks_mut(hw)).enumerate() {
        let d_lq = &data.features[v * FEATURES * hw..(v * FEATURES + 1) * hw];
        let before = d.to_vec();
        zone::apply(d, d_lq, dead_zone);
        for ((after, was), delta) in d.iter().zip(&before).zip(dl.iter_mut()) {
            if after != was {
                *delta = 0.0;
            }
        }
    }
    mvrefine::model::io::write_output(out, [data.locations, data.views, 1, data.height, data.width], &delta, &idepth)?;
    println!(
        "wrote {} ({} locations × {} views of {}×{}, {}; {:.2} s)",
        out.display(),
        data.locations,
        data.views,
        data.height,
        data.width,
        model.config,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn synth(out: &std::path::Path, seed: Option<u64>, length: Option<f64>, config: Option<&std::path::Path>) -> mvrefine::Result<()> {
    use mvrefine::data::synth::{self, SynthConfig};
    let mut cfg = match config {
        Some(path) => SynthConfig::load(path)?,
        None => SynthConfig::default(),
    };
    if let Some(seed) = seed {
        cfg.seed = seed;
    }
    if let Some(length) = length {
        cfg.length = length;
    }
    cfg.validate().map_err(mvrefine::Error::InvalidArgument)?;
    let started = std::time::Instant::now();
    let w = synth::write(&cfg, out)?;
    println!("synthetic street, {} m, seed {} ({:.1} s):", cfg.length, cfg.seed, started.elapsed().as_secs_f64());
    println!("  high-quality mesh   {} ({} triangles)", w.hq.display(), w.hq_triangles);
    println!("  low-quality mesh    {} ({} triangles)", w.lq.display(), w.lq_triangles);
    println!("  trajectory (KITTI)  {} ({} poses, OpenCV camera frame)", w.trajectory.display(), w.poses);
    println!("  parameters          {}", w.parameters.display());
    Ok(())
}

/// Parses `a,b,c,d` (or `WxH` with `x`) into numbers, naming the option on error.
fn numbers(option: &str, text: &str, separator: char, count: usize) -> mvrefine::Result<Vec<f64>> {
    let parts: Vec<&str> = text.split(separator).map(str::trim).collect();
    let values: Option<Vec<f64>> = parts.iter().map(|p| p.parse::<f64>().ok().filter(|v| v.is_finite())).collect();
    match values {
        Some(v) if v.len() == count => Ok(v),
        _ => Err(Error::InvalidArgument(format!("--{option} {text:?}: expected {count} numbers separated by '{separator}'"))),
    }
}

#[allow(clippy::too_many_arguments)]
fn render_view(mesh: &Path, intrinsics: &str, size: &str, pose: &Path, near: f64, far: f64, out: &Path, png: Option<&Path>) -> mvrefine::Result<()> {
    let k = numbers("intrinsics", intrinsics, ',', 4)?;
    let wh = numbers("size", size, 'x', 2)?;
    let side = f64::from(mvrefine::geometry::camera::MAX_IMAGE_SIDE);
    if wh.iter().any(|&v| v < 1.0 || v.fract() != 0.0 || v > side) {
        return Err(Error::InvalidArgument(format!("--size {size:?}: expected whole numbers of pixels from 1 to {side}, e.g. 288x96")));
    }
    // Everything is checked before anything is written.
    raster::check_clip(near, far)?;
    mvrefine::files::check_output_file(out)?;
    if let Some(png) = png {
        mvrefine::files::check_output_file(png)?;
    }
    let (w, h) = (wh[0] as u32, wh[1] as u32);
    let world_from_camera = mvrefine::geometry::read_pose(pose)?;
    let rows = mvrefine::geometry::camera::mat4_to_rows(&world_from_camera);
    let intrinsics = mvrefine::geometry::Intrinsics { fx: k[0], fy: k[1], cx: k[2], cy: k[3], width: w, height: h };
    let cam = RasterCamera::from_pose(intrinsics, std::array::from_fn(|r| std::array::from_fn(|c| rows[4 * r + c])), near, far);
    let mesh = load_mesh(mesh)?;
    let ctx = device_context()?;
    let gpu = GpuMesh::upload(&ctx, &mesh.positions, &mesh.colors, &mesh.triangles)?;
    let (hu, wu) = (h as usize, w as usize);
    let features = ctx.tensor(&[1, FEATURES, hu, wu], DType::F32)?;
    let ids = ctx.tensor(&[1, 1, hu, wu], DType::U32)?;
    let mut rec = ctx.recorder()?;
    raster::render(&mut rec, &gpu, &cam, &features, &ids, 0)?;
    rec.submit()?;
    let (f, id) = (features.download_f32()?, ids.download_u32()?);
    let hw = hu * wu;
    let mut channels: Vec<(&str, exr_io::Samples)> =
        CHANNEL_NAMES.iter().enumerate().map(|(c, &name)| (name, exr_io::Samples::F32(f[c * hw..(c + 1) * hw].to_vec()))).collect();
    channels.push(("id", exr_io::Samples::U32(id.clone())));
    exr_io::write(out, wu, hu, channels)?;
    let covered = id.iter().filter(|&&i| i != 0).count();
    println!("wrote {} ({wu}x{hu}, {:.1}% of the pixels see the mesh)", out.display(), 100.0 * covered as f64 / hw as f64);
    if let Some(png) = png {
        preview::write_png(png, wu, hu, &preview::idepth_rgb(&f[..hw], None))?;
        println!("wrote {}", png.display());
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn render(cluster: &Cluster, lq: &Path, hq: &Path, trajectory: &Path, rig: Rig, sampling: Sampling, near: f64, far: f64, locations: Option<usize>, out: &Path) -> mvrefine::Result<dataset::RenderReport> {
    let ctx = device_context()?;
    let job = dataset::RenderJob { lq_mesh: lq, hq_mesh: hq, trajectory, rig, sampling, near, far, max_locations: locations, out };
    // Rank 0 shows its own share's progress and speaks for the job.
    let bar = if cluster.is_root() { indicatif::ProgressBar::new(0) } else { indicatif::ProgressBar::hidden() };
    let what = if cluster.size() > 1 { format!("rendering (rank 0's share of {} ranks)", cluster.size()) } else { "rendering".into() };
    if let Ok(style) = indicatif::ProgressStyle::with_template(&format!("{what} {{bar:40}} {{pos}}/{{len}} views ({{elapsed}}, {{eta}} left)")) {
        bar.set_style(style);
    }
    let report = dataset::render_sharded(&ctx, &job, cluster, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish();
    if cluster.is_root() {
        println!("{} views rendered, {} already there; index: {}", report.rendered, report.skipped, report.index.display());
    }
    Ok(report)
}


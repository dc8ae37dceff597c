//! The mvrefine command line.

use clap::{Parser, Subcommand};
use mvrefine::vk::{self, Context};
use std::path::PathBuf;
use std::process::ExitCode;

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
    Bench {
        /// Only the cases whose name contains this (e.g. `conv2d`, `elu`).
        filter: Option<String>,
        /// Timed runs per case.
        #[arg(long, default_value_t = 5)]
        runs: usize,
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

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info => info(),
        Command::Bench { filter, runs } => bench(filter.as_deref(), runs),
        Command::Synth { out, seed, length, config } => synth(&out, seed, length, config.as_deref()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn info() -> mvrefine::Result<()> {
    let devices = vk::list_devices()?;
    println!("Vulkan devices seen:");
    for d in &devices {
        println!("  {}", d.summary());
    }
    let ctx = Context::new()?;
    let chosen = ctx.info();
    println!("\nchosen: [{}] {} (set MVREFINE_DEVICE=<index or name> to choose another)", chosen.index, chosen.name);
    println!("{}", chosen.limits_report());
    let stats = ctx.pipeline_stats();
    match &stats.cache_file {
        Some(f) => println!("  pipeline cache             {} ({} bytes loaded)", f.display(), stats.loaded_bytes),
        None => println!("  pipeline cache             off"),
    }
    println!("  validation layer           {}", if ctx.validation_enabled() { "on" } else { "off (MVREFINE_VALIDATE=1 turns it on)" });
    println!("  kernels built in           {}", mvrefine::kernels::KERNELS.len());
    Ok(())
}

fn bench(filter: Option<&str>, runs: usize) -> mvrefine::Result<()> {
    let ctx = Context::new()?;
    println!("device: {} ({}); median of {runs} runs each (record, submit, wait)", ctx.info().name, ctx.info().driver_info);
    println!("{:<40} {:>12} {:>16}  kernels", "case", "median ms", "rate");
    let measured = mvrefine::check::bench::measure(&ctx, filter, runs, |m| {
        let (rate, unit) = m.rate();
        println!("{:<40} {:>12.3} {:>8.2} {unit:<7}  {}", m.name, m.median_seconds * 1e3, rate, m.kernels.join(" "));
    })?;
    if measured.is_empty() {
        return Err(mvrefine::Error::Invalid(format!("no bench case matches {:?}", filter.unwrap_or_default())));
    }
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
    cfg.validate().map_err(mvrefine::Error::Invalid)?;
    let started = std::time::Instant::now();
    let w = synth::write(&cfg, out)?;
    println!("synthetic street, {} m, seed {} ({:.1} s):", cfg.length, cfg.seed, started.elapsed().as_secs_f64());
    println!("  high-quality mesh   {} ({} triangles)", w.hq.display(), w.hq_triangles);
    println!("  low-quality mesh    {} ({} triangles)", w.lq.display(), w.lq_triangles);
    println!("  trajectory (KITTI)  {} ({} poses, OpenCV camera frame)", w.trajectory.display(), w.poses);
    println!("  parameters          {}", w.parameters.display());
    Ok(())
}

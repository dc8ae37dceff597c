//! `mvrefine refine`: a low-quality mesh's views along a trajectory corrected by the
//! network and fused back into a point cloud and a mesh (`mvrefine::refine::job`).

use super::demo::SHIPPED_WEIGHTS;
use super::{progress_bar, show_progress};
use mvrefine::refine::consistency::Consistency;
use mvrefine::refine::job::{self, RefineOptions};
use mvrefine::{Error, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct RefineArgs {
    /// The low-quality mesh (OBJ or PLY).
    #[arg(long, value_name = "LQ")]
    mesh: PathBuf,
    /// Poses along which to view it (KITTI or TUM).
    #[arg(long, value_name = "FILE")]
    trajectory: PathBuf,
    /// Rig TOML (docs/rig.md); default: the built-in rig of the weights' resolution.
    #[arg(long, value_name = "FILE")]
    rig: Option<PathBuf>,
    /// Checkpoint to correct with; default: the shipped weights (docs/weights.md).
    #[arg(long, value_name = "FILE")]
    weights: Option<PathBuf>,
    /// Travelled metres between locations.
    #[arg(long, default_value_t = 0.65)]
    spacing: f64,
    /// Voxel of the TSDF and of the point cloud's downsampling, metres (default: the
    /// median pixel footprint of the views within --max-depth; docs/refine.md).
    #[arg(long)]
    voxel: Option<f64>,
    /// TSDF truncation distance, metres (default: 4 voxels).
    #[arg(long)]
    truncation: Option<f64>,
    /// Depths further than this are not fused, metres (the network's error is one of
    /// inverse depth, so its depth error grows with the square of the depth:
    /// docs/refine.md measures where it pays).
    #[arg(long, default_value_t = 6.0)]
    max_depth: f64,
    #[arg(long, default_value_t = 0.1)]
    near: f64,
    #[arg(long, default_value_t = 200.0)]
    far: f64,
    /// Also fuse the uncorrected (low-quality) depths: points_uncorrected.ply and
    /// mesh_uncorrected.ply, the control.
    #[arg(long)]
    also_uncorrected: bool,
    /// Keep a pixel's correction only where it moves the inverse depth by more than
    /// this, m⁻¹ (0: every correction; docs/refine.md measures 0.01).
    #[arg(long, default_value_t = 0.0)]
    min_correction: f64,
    /// Keep the low-quality depth where the network would change the inverse depth by
    /// less than this fraction of it (the relative dead zone; 0: off; docs/weights.md).
    #[arg(long, default_value_t = 0.0)]
    dead_zone: f64,
    /// Only the first this many locations (of the split's, with --split).
    #[arg(long)]
    locations: Option<usize>,
    /// Only this split's locations: train (the first 80% of the trajectory),
    /// validation (the next 10%), test (the last 10%) or all.
    #[arg(long, default_value = "all")]
    split: String,
    /// Fuse a pixel only where at least this many views of the neighbouring locations
    /// see its point on their own surface (0: fuse every pixel; docs/refine.md).
    #[arg(long, default_value_t = 2)]
    consistent_views: usize,
    /// Agreement tolerance of that check, a fraction of the depth.
    #[arg(long, default_value_t = 0.02)]
    consistency_tolerance: f64,
    /// Neighbouring locations on each side whose views the check asks.
    #[arg(long, default_value_t = 4)]
    consistency_window: usize,
    /// Views that may see through a pixel's point (it lies in their free space) for it
    /// to be fused.
    #[arg(long, default_value_t = 1)]
    free_space_views: usize,
    /// Where the check drops a corrected pixel: fuse its low-quality depth (lq), or
    /// nothing (none).
    #[arg(long, default_value = "lq", value_parser = ["lq", "none"])]
    fallback: String,
    /// Simplify the meshes where the surface moves by at most this, metres
    /// (meshoptimizer's edge collapse; 0: off).
    #[arg(long, default_value_t = 0.01)]
    simplify: f64,
    /// Folder of the run (created; a run already there with the same options resumes).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// An input path made absolute, so that the run's manifest names the same file
/// wherever it is resumed from.
fn absolute(path: &Path) -> Result<PathBuf> {
    std::fs::canonicalize(path).map_err(|e| Error::file(path, format!("cannot open: {e}")))
}

pub fn refine(cluster: &mvrefine::cluster::Cluster, args: &RefineArgs) -> Result<()> {
    let opts = RefineOptions {
        mesh: absolute(&args.mesh)?,
        trajectory: absolute(&args.trajectory)?,
        rig: args.rig.as_deref().map(absolute).transpose()?,
        weights: absolute(args.weights.as_deref().unwrap_or(Path::new(SHIPPED_WEIGHTS)))?,
        spacing: args.spacing,
        voxel: args.voxel,
        truncation: args.truncation,
        max_depth: args.max_depth,
        near: args.near,
        far: args.far,
        also_uncorrected: args.also_uncorrected,
        min_correction: args.min_correction,
        dead_zone: args.dead_zone,
        locations: args.locations,
        split: mvrefine::eval::parse_split(&args.split)?,
        consistency: Consistency {
            min_agreeing: args.consistent_views,
            tolerance: args.consistency_tolerance,
            max_free_space: args.free_space_views,
            window: args.consistency_window,
        },
        fallback: args.fallback == "lq",
        simplify: args.simplify,
    };
    let ctx = super::device_context()?;
    let bar = if cluster.is_root() { progress_bar("refining {bar:30} {pos}/{len} locations ({elapsed}, {eta} left) {msg}") } else { indicatif::ProgressBar::hidden() };
    let report = job::run_on(&ctx, cluster, &opts, &args.out, &mut |done, total, what| show_progress(&bar, done, total, what))?;
    bar.finish_and_clear();
    // Rank 0 speaks for the job.
    let Some(report) = report else { return Ok(()) };
    let fresh = report.locations - report.resumed;
    println!(
        "refined {} locations ({} views) of {} with {}: {} corrected now{}, {} resumed from {}",
        report.locations,
        report.views,
        opts.mesh.display(),
        opts.weights.display(),
        fresh,
        if fresh > 0 { format!(" ({:.2} s a location)", report.location_seconds / fresh as f64) } else { String::new() },
        report.resumed,
        args.out.join("views").display()
    );
    let share = |k: &mvrefine::refine::consistency::Kept| 100.0 * k.kept as f64 / k.surface.max(1) as f64;
    if opts.consistency.min_agreeing > 0 {
        let rest = if opts.fallback { "their low-quality depth fused elsewhere" } else { "nothing fused elsewhere" };
        println!("consistency: {:.1}% of the corrected pixels confirmed by the neighbouring views ({rest})", share(&report.kept));
    }
    println!("{}", report.voxel_reason);
    let simplified = if opts.simplify > 0.0 && report.unsimplified_triangles != report.mesh_triangles { format!(" (simplified within {} m from {})", opts.simplify, report.unsimplified_triangles) } else { String::new() };
    println!(
        "fused: {} points, a mesh of {} vertices and {} triangles{simplified}; TSDF {} blocks, {:.1} MiB on the device (the engine's peak {:.1} MiB); {:.1} s in all",
        report.points,
        report.mesh_vertices,
        report.mesh_triangles,
        report.tsdf_blocks,
        report.tsdf_bytes as f64 / (1 << 20) as f64,
        report.device_peak_bytes as f64 / (1 << 20) as f64,
        report.seconds
    );
    for path in &report.written {
        println!("wrote {}", path.display());
    }
    Ok(())
}

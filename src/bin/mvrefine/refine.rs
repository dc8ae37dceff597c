//! `mvrefine refine`: a low-quality mesh's views along a trajectory corrected by the
//! network and fused back into a point cloud and a mesh (`mvrefine::refine::job`).

use super::demo::SHIPPED_WEIGHTS;
use super::{progress_bar, show_progress};
use mvrefine::refine::job::{self, RefineOptions};
use mvrefine::vk::Context;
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
    /// Voxel of the TSDF and of the point cloud's downsampling, metres.
    #[arg(long, default_value_t = 0.02)]
    voxel: f64,
    /// TSDF truncation distance, metres (default: 3 voxels).
    #[arg(long)]
    truncation: Option<f64>,
    /// Depths further than this are not fused, metres.
    #[arg(long, default_value_t = 20.0)]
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
    /// Only the first this many locations.
    #[arg(long)]
    locations: Option<usize>,
    /// Folder of the run (created; a run already there with the same options resumes).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// An input path made absolute, so that the run's manifest names the same file
/// wherever it is resumed from.
fn absolute(path: &Path) -> Result<PathBuf> {
    std::fs::canonicalize(path).map_err(|e| Error::file(path, format!("cannot open: {e}")))
}

pub fn refine(args: &RefineArgs) -> Result<()> {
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
        locations: args.locations,
    };
    let ctx = Context::new()?;
    let bar = progress_bar("refining {bar:30} {pos}/{len} locations ({elapsed}, {eta} left) {msg}");
    let report = job::run(&ctx, &opts, &args.out, &mut |done, total, what| show_progress(&bar, done, total, what))?;
    bar.finish_and_clear();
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
    println!(
        "fused: {} points, a mesh of {} vertices and {} triangles; TSDF {} blocks, {:.1} MiB on the device; {:.1} s in all",
        report.points,
        report.mesh_vertices,
        report.mesh_triangles,
        report.tsdf_blocks,
        report.tsdf_bytes as f64 / (1 << 20) as f64,
        report.seconds
    );
    for path in &report.written {
        println!("wrote {}", path.display());
    }
    Ok(())
}

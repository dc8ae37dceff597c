//! `mvrefine degrade`: any mesh degraded by a recipe independent of `synth`'s
//! (`mvrefine::data::degrade`, docs/degrade.md), seen from a trajectory's camera positions.

use mvrefine::data::degrade::{self, Recipe};
use mvrefine::geometry::Trajectory;
use mvrefine::{Error, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DegradeArgs {
    /// The mesh to degrade (OBJ or PLY), e.g. a high-quality reconstruction.
    #[arg(long, value_name = "HQ")]
    mesh: PathBuf,
    /// The cameras' poses (KITTI or TUM): noise is along their viewing rays, range from them.
    #[arg(long, value_name = "FILE")]
    trajectory: PathBuf,
    /// The degraded mesh to write (.ply or .obj).
    #[arg(long, value_name = "LQ.ply")]
    out: PathBuf,
    /// Seed of the bulges, noise and holes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TOML recipe (any subset of the fields of docs/degrade.md); the options below override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Fraction of the triangles decimation keeps, (0, 1].
    #[arg(long)]
    keep_fraction: Option<f64>,
    /// Largest error decimation may introduce, metres.
    #[arg(long)]
    decimation_error: Option<f64>,
    /// Surface farther than this from every camera is removed, metres.
    #[arg(long)]
    max_range: Option<f64>,
    /// Number of Gaussian bulges.
    #[arg(long)]
    bulges: Option<usize>,
    /// Largest bulge displacement along the normal, metres.
    #[arg(long)]
    bulge_amplitude: Option<f64>,
    /// Range noise σ at range 0, metres.
    #[arg(long)]
    noise_base: Option<f64>,
    /// Range noise σ growth per metre of range.
    #[arg(long)]
    noise_per_metre: Option<f64>,
    /// Number of spherical holes.
    #[arg(long)]
    holes: Option<usize>,
}

pub fn degrade(args: &DegradeArgs) -> Result<()> {
    let mut recipe = match &args.config {
        Some(path) => Recipe::load(path)?,
        None => Recipe::default(),
    };
    let overrides = [
        (&mut recipe.keep_fraction, args.keep_fraction),
        (&mut recipe.decimation_error, args.decimation_error),
        (&mut recipe.max_range, args.max_range),
        (&mut recipe.bulge_amplitude, args.bulge_amplitude),
        (&mut recipe.noise_base, args.noise_base),
        (&mut recipe.noise_per_metre, args.noise_per_metre),
    ];
    for (field, value) in overrides {
        if let Some(v) = value {
            *field = v;
        }
    }
    recipe.bulges = args.bulges.unwrap_or(recipe.bulges);
    recipe.holes = args.holes.unwrap_or(recipe.holes);
    recipe.validate().map_err(|m| Error::InvalidArgument(format!("{m} (the field of --config or its option, --keep-fraction for keep_fraction)")))?;
    let format = args.out.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    if !matches!(format.as_deref(), Some("ply" | "obj")) {
        return Err(Error::file(&args.out, "--out: expected a file name ending in .ply or .obj"));
    }
    mvrefine::files::check_output_file(&args.out)?;
    let trajectory = Trajectory::load(&args.trajectory, None)?;
    let cameras: Vec<_> = trajectory.poses.iter().map(|p| p.w_axis.truncate()).collect();
    let hq = super::load_mesh(&args.mesh)?;
    let started = std::time::Instant::now();
    let (lq, s) = degrade::degrade(&hq, &cameras, &recipe, args.seed).map_err(|e| match e {
        Error::InvalidArgument(m) => Error::file(&args.mesh, m),
        other => other,
    })?;
    if format.as_deref() == Some("ply") {
        lq.write_ply(&args.out)?;
    } else {
        lq.write_obj(&args.out)?;
    }
    println!(
        "degraded {} seen from {} poses, seed {} ({:.1} s): {} triangles, {} after decimation, {} within {} m, {} after holes: {}",
        args.mesh.display(),
        cameras.len(),
        args.seed,
        started.elapsed().as_secs_f64(),
        s.input_triangles,
        s.decimated_triangles,
        s.in_range_triangles,
        recipe.max_range,
        s.output_triangles,
        args.out.display()
    );
    Ok(())
}

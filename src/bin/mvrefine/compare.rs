//! `mvrefine compare-meshes`: meshes against a reference mesh in 3-D (accuracy,
//! completeness, chamfer, precision, recall, F-score; `mvrefine::eval::compare_meshes`),
//! the table on stdout and, with `--out`, the table as markdown and CSV and each mesh
//! coloured by its distance to the reference, as PLY and, with a trajectory
//! (`--seen-from` or `--pictures-from`), as PNG pictures from a few of its locations
//! (`mvrefine::eval::mesh_pictures`). No Vulkan device is needed, except to render the
//! observed region and the pictures.

use mvrefine::vk::Context;
use mvrefine::eval::compare_meshes::{self, CompareOptions, Comparison, SampledSurface, Scope};
use mvrefine::data::dataset::Split;
use mvrefine::eval::observed::ObservedRegion;
use mvrefine::eval::mesh_pictures::{pictures_along, render_if_it_fits, write_rendered, Colouring, Picture, Rendered};
use mvrefine::geometry::{sample_views, Rig, Sampling, Trajectory, ViewSample};
use mvrefine::render::Mesh;
use mvrefine::{Error, Result};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct CompareArgs {
    /// The reference mesh (OBJ or PLY), e.g. the high-quality reconstruction.
    #[arg(long, value_name = "HQ")]
    reference: PathBuf,
    /// A mesh to measure (OBJ or PLY); repeat for several, one row each.
    #[arg(long, value_name = "A", required = true)]
    mesh: Vec<PathBuf>,
    /// Distance threshold of precision, recall and F-score, metres; also the top of the
    /// distance colours.
    #[arg(long, default_value_t = 0.05)]
    tau: f64,
    /// Points sampled on each surface (at most 10 000 000); distances are to the other
    /// surface, so N sets only the Monte-Carlo noise, not a bias.
    #[arg(long, default_value_t = 200_000)]
    samples: usize,
    /// Seed of the surface sampler (the same for every surface).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Compare only on what this trajectory's views see (KITTI or TUM poses, sampled as
    /// `render` and `refine` sample them): the reference's samples a view sees, each
    /// mesh's samples inside a view's frustum (docs/refine.md). Needs a Vulkan device.
    #[arg(long, value_name = "TRAJECTORY")]
    seen_from: Option<PathBuf>,
    /// With --out: pictures of each mesh coloured by its distance from a few locations
    /// of this trajectory (default: --seen-from's), `<stem>_distance-view-K.png`.
    #[arg(long, value_name = "TRAJECTORY")]
    pictures_from: Option<PathBuf>,
    /// The rig of --seen-from and --pictures-from (default: the built-in 96×288 rig,
    /// Rig::default).
    #[arg(long, value_name = "FILE")]
    rig: Option<PathBuf>,
    /// Travelled metres between the locations of --seen-from.
    #[arg(long, default_value_t = 0.65)]
    spacing: f64,
    /// Only the locations of this split of --seen-from (train, validation, test, all).
    #[arg(long, default_value = "all")]
    split: String,
    /// How far the views of --seen-from see, metres (refine's --max-depth, whose
    /// default this is).
    #[arg(long, default_value_t = 6.0)]
    max_depth: f64,
    /// Folder for compare.md, compare.csv and <stem>_distance.ply per mesh (created).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// File stems, made distinct by `-2`, `-3`, … where two meshes share one.
fn distinct_stems(paths: &[PathBuf]) -> Vec<String> {
    let mut taken: HashSet<String> = HashSet::new();
    paths
        .iter()
        .map(|p| {
            let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "mesh".into());
            let name = (1..).map(|k| if k == 1 { stem.clone() } else { format!("{stem}-{k}") }).find(|n| !taken.contains(n)).unwrap();
            taken.insert(name.clone());
            name
        })
        .collect()
}

/// Everything is checked and computed before the first file is written; the files are
/// written atomically.
pub fn compare_meshes(args: &CompareArgs) -> Result<()> {
    let opts = CompareOptions { tau: args.tau, samples: args.samples, seed: args.seed };
    opts.validate()?;
    if let Some(out) = args.out.as_deref().filter(|o| o.exists() && !o.is_dir()) {
        return Err(Error::file(out, "--out: exists and is not a folder; expected a folder (created if missing)"));
    }
    if args.rig.is_some() && args.seen_from.is_none() && args.pictures_from.is_none() {
        return Err(Error::InvalidArgument("--rig: is the rig of --seen-from or --pictures-from; pass one of them".into()));
    }
    if args.pictures_from.is_some() && args.out.is_none() {
        return Err(Error::InvalidArgument("--pictures-from: the pictures are written into --out; pass --out DIR".into()));
    }
    let reference = crate::load_mesh(&args.reference)?;
    let meshes = args.mesh.iter().map(|p| crate::load_mesh(p)).collect::<Result<Vec<_>>>()?;
    let ctx = if args.seen_from.is_some() || args.pictures_from.is_some() { Some(super::device_context()?) } else { None };
    let region = args.seen_from.as_deref().zip(ctx.as_ref()).map(|(t, ctx)| observed_region(ctx, args, t, &reference)).transpose()?;
    let pictures_from = args.pictures_from.as_deref().or(args.seen_from.as_deref());
    let pictures = match (pictures_from, &args.out) {
        (Some(t), Some(_)) => pictures_along(&trajectory_samples(args, t, "--pictures-from")?, &rig_of(args)?),
        _ => Vec::new(),
    };
    let surface = SampledSurface::new(&reference, &opts).map_err(|e| Error::file(&args.reference, e))?;
    let scope = region.as_ref().map(|r| Scope::new(r, &surface));
    let mut rows: Vec<Comparison> = Vec::with_capacity(meshes.len());
    for (path, mesh) in args.mesh.iter().zip(&meshes) {
        rows.push(compare_meshes::compare(&surface, &path.display().to_string(), mesh, &opts, scope.as_ref()).map_err(|e| Error::file(path, e))?);
    }
    let reference_name = args.reference.display().to_string();
    let mut table = compare_meshes::markdown(&reference_name, &surface, &rows, &opts);
    if let (Some(t), Some(r)) = (&args.seen_from, &region) {
        table = format!(
            "Only what the {} views of `{}` (split {}) see within {} m: the reference's samples they see, each mesh's samples inside their frustums (`samples_counted`).\n\n{table}",
            r.views.len(),
            t.display(),
            args.split,
            args.max_depth
        );
    }
    print!("{table}");
    if let Some(out) = &args.out {
        let csv = compare_meshes::csv(&reference_name, &surface, &rows, &opts);
        let rendered = match &ctx {
            Some(ctx) if !pictures.is_empty() => Some(rows.iter().zip(&meshes).zip(distinct_stems(&args.mesh)).map(|((row, mesh), stem)| {
                let colouring = Colouring::Distance { vertex_distances: &row.vertex_distances, tau: opts.tau };
                render_if_it_fits(ctx, mesh, &pictures, &colouring, &format!("{stem}, coloured by the distance to the reference"), PICTURE_CLIP)
            }).collect::<Result<Vec<_>>>()?),
            _ => None,
        };
        write_outputs(out, &table, &csv, &rows, &meshes, &args.mesh, opts.tau, rendered.as_deref().map(|r| (r, pictures.as_slice())))?;
    }
    Ok(())
}

fn rig_of(args: &CompareArgs) -> Result<Rig> {
    match &args.rig {
        Some(path) => Rig::load(path),
        None => Ok(Rig::default()),
    }
}

/// The views along `trajectory` (of the option `what`), sampled as `refine` samples
/// them, of the split asked for.
fn trajectory_samples(args: &CompareArgs, trajectory: &Path, what: &str) -> Result<Vec<ViewSample>> {
    let poses = Trajectory::load(trajectory, None)?;
    let mut samples = sample_views(&poses, &rig_of(args)?, &Sampling { spacing: args.spacing, perturbations: 0, ..Sampling::default() })?;
    let locations = samples.iter().map(|s| s.location + 1).max().unwrap_or(0);
    if let Some(split) = mvrefine::eval::parse_split(&args.split)? {
        samples.retain(|s| Split::of(s.location, locations) == split);
    }
    if samples.is_empty() {
        return Err(Error::file(trajectory, format!("{what}: no location (split {}, spacing {} m)", args.split, args.spacing)));
    }
    Ok(samples)
}

/// The region the views of `trajectory` see of `reference`.
fn observed_region(ctx: &Context, args: &CompareArgs, trajectory: &Path, reference: &Mesh) -> Result<ObservedRegion> {
    let samples = trajectory_samples(args, trajectory, "--seen-from")?;
    ObservedRegion::render(ctx, reference, &rig_of(args)?, &samples, 0.1, args.max_depth)
}

/// Near and far clip of the pictures, metres.
const PICTURE_CLIP: (f64, f64) = (0.1, 200.0);

/// The tables, each mesh coloured by its distance and its pictures (rendered before
/// anything is written, one list a mesh), if any.
#[allow(clippy::too_many_arguments)]
fn write_outputs(out: &Path, table: &str, csv: &str, rows: &[Comparison], meshes: &[Mesh], paths: &[PathBuf], tau: f64, pictured: Option<(&[Vec<Rendered>], &[Picture])>) -> Result<()> {
    let stems = distinct_stems(paths);
    // The legend names the pictures where some were drawn (not where none fitted).
    let pictured = pictured.filter(|(rendered, _)| rendered.iter().any(|r| !r.is_empty()));
    let legend = format!(
        "\n`<stem>_distance.ply`: each mesh with its vertices coloured by their distance to the reference surface, \
         Turbo colour map from 0 m (near black) through blue, green and yellow to τ = {} m (dark red), clamped above.\n\n{}\n",
        tau,
        stems.iter().zip(paths).map(|(s, p)| format!("- `{s}_distance.ply`: {}", p.display())).collect::<Vec<_>>().join("\n")
    );
    let legend = match pictured {
        Some((_, pictures)) => format!(
            "{legend}\n`<stem>_distance-view-K.png`: each mesh in the same colours, rendered from {} locations of the trajectory ({}), the colour bar in metres.\n",
            pictures.len(),
            pictures.iter().map(|p| p.location.to_string()).collect::<Vec<_>>().join(", ")
        ),
        None => legend,
    };
    mvrefine::files::create_dir_all(out)?;
    mvrefine::files::write_atomically(&out.join("compare.md"), format!("{table}{legend}").as_bytes())?;
    mvrefine::files::write_atomically(&out.join("compare.csv"), csv.as_bytes())?;
    let mut pngs = Vec::new();
    for (k, ((row, mesh), stem)) in rows.iter().zip(meshes).zip(&stems).enumerate() {
        compare_meshes::distance_mesh(mesh, row, tau).write_ply(&out.join(format!("{stem}_distance.ply")))?;
        if let Some((rendered, _)) = pictured {
            pngs.extend(write_rendered(&rendered[k], out, &format!("{stem}_distance"))?);
        }
    }
    println!("wrote {}: compare.md, compare.csv, {}", out.display(), stems.iter().map(|s| format!("{s}_distance.ply")).collect::<Vec<_>>().join(", "));
    if !pngs.is_empty() {
        let names: Vec<String> = pngs.iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()).collect();
        println!("pictures (coloured by the distance to the reference, 0 to τ = {tau} m): {}", names.join(", "));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stems_are_distinct() {
        let p = |s: &str| PathBuf::from(s);
        assert_eq!(distinct_stems(&[p("a/m.ply"), p("b/m.obj"), p("m-2.ply"), p("c/m.ply")]), ["m", "m-2", "m-2-2", "m-3"]);
    }
}

//! Evaluation as in the paper's Section IV: the uncorrected low-quality inverse depth
//! and each model's d* against the high-quality inverse depth, over the same views of
//! one split, in the columns of its Table II; also the errors by distance, training
//! curves and per-view error previews.
//!
//! - [`compare_meshes`]: a mesh against a reference mesh in 3-D (accuracy, completeness,
//!   chamfer, precision, recall and F-score over surface samples);
//! - [`compare_runs`]: training runs' validation curves side by side (table and plot);
//! - [`observed`]: the region a trajectory sees, to compare meshes on it;
//! - [`overlap`]: how much of each view the other views of its location see (what
//!   multi-view aggregation has to work with);
//! - [`crate::metrics`] (iMAE, iRMSE, δ thresholds) and [`crate::plot`] (line plots as
//!   PNG) sit below both this module and `train`, which shares them;
//! - [`run`]: evaluates a dataset split and writes `table.md`, `table.csv`,
//!   `distance.csv`, `distance.png` and `previews/*.png`.

pub mod compare_meshes;
pub mod compare_runs;
pub mod experiment;
pub mod mesh_pictures;
pub mod observed;
pub mod overlap;
mod previews;
mod report;

pub use crate::metrics::{DistanceMetrics, Metrics, THRESHOLDS};
pub use report::{csv, distance_csv, markdown, COLUMNS};

use crate::data::dataset::{Dataset, Split, ViewEntry};
use crate::error::{Error, Result};
use crate::model::{Batch, Model, ModelConfig, Preset};
use crate::plot;
use crate::nn::checkpoint;
use crate::vk::Context;
use previews::PreviewView;
use std::path::{Path, PathBuf};

/// The width of the distance bins of `distance.csv`, metres of depth 1/d_hq.
pub const DISTANCE_BIN_METRES: f64 = 2.0;

/// What [`run`] evaluates and where it writes.
pub struct EvalOptions {
    /// A dataset folder of `mvrefine render` (with `index.json`).
    pub data: PathBuf,
    /// The split to evaluate; None: every location of the dataset.
    pub split: Option<Split>,
    /// Checkpoints, one row each, in this order after `uncorrected`.
    pub weights: Vec<PathBuf>,
    /// Folder for the tables, plots and previews (created); None: write nothing.
    pub out: Option<PathBuf>,
    /// How many views (the first ones evaluated) get an error preview, for the first
    /// weights file (none without weights: there is no d* to show).
    pub previews: usize,
    /// Relative dead zones τ on d* ([`crate::model::dead_zone`]): one row per weights
    /// file and τ, from the same forward; 0 is the plain row; empty: `[0]`.
    pub dead_zones: Vec<f64>,
}

/// One line of the table: who was evaluated on what, and its metrics.
#[derive(Clone, Debug)]
pub struct Row {
    /// `uncorrected`, or the file stem and config, e.g. `tiny-street (tiny, attention, fused)`.
    pub model: String,
    /// `config.train.data` of the checkpoint's metadata, or `-`.
    pub train: String,
    /// The dataset folder's name and the split, e.g. `views (test)`.
    pub test: String,
    pub metrics: Metrics,
    /// The same pixels by distance ([`DISTANCE_BIN_METRES`] bins).
    pub distance: DistanceMetrics,
}

/// The lowercase name of a split, as in `index.json` and on the command line.
pub fn split_name(split: Split) -> &'static str {
    match split {
        Split::Train => "train",
        Split::Validation => "validation",
        Split::Test => "test",
    }
}

/// What an evaluation covers: a split's name, or `all`.
fn selection_name(split: Option<Split>) -> &'static str {
    split.map(split_name).unwrap_or("all")
}

/// A split from its name (`train`, `validation` or `test`; `all`: None, every
/// location), for the command line.
pub fn parse_split(text: &str) -> Result<Option<Split>> {
    if text.trim() == "all" {
        return Ok(None);
    }
    [Split::Train, Split::Validation, Split::Test]
        .into_iter()
        .find(|&s| split_name(s) == text.trim())
        .map(Some)
        .ok_or_else(|| Error::InvalidArgument(format!("unknown split {text:?} (known: train, validation, test, all)")))
}

/// A checkpoint to evaluate: its config read from the header alone (so a wrong size
/// is reported before any weights are loaded), and its row's names.
struct Candidate {
    path: PathBuf,
    config: ModelConfig,
    model: String,
    train: String,
}

fn candidate(path: &Path, size: (usize, usize), data: &Path) -> Result<Candidate> {
    let meta = checkpoint::read_config(path)?;
    let model_json = meta.get("model").ok_or_else(|| Error::file(path, "metadata field `config.model` is missing: not a model checkpoint"))?;
    let config = ModelConfig::from_json(model_json, path)?;
    let wanted = config.preset.image_size();
    if wanted != size {
        let rig = match config.preset {
            Preset::Paper => "the default rig (no --rig)".to_string(),
            Preset::Small | Preset::Tiny => "rigs/default-48x144.toml".to_string(),
        };
        return Err(Error::file(
            path,
            format!(
                "the weights are of the {} preset, which runs at {}×{}, but the views of {} are {}×{}: render the dataset with a rig of {}×{} ({rig})",
                config.preset,
                wanted.0,
                wanted.1,
                data.display(),
                size.0,
                size.1,
                wanted.0,
                wanted.1
            ),
        ));
    }
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| path.display().to_string());
    let model = format!("{stem} ({}, {}, {})", config.preset, config.aggregation, config.transform);
    let train = match meta.get("train").and_then(|t| t.get("data")) {
        Some(serde_json::Value::String(s)) if !s.is_empty() => crate::files::shipped_name(s),
        Some(v) if !v.is_null() => v.to_string(),
        _ => "-".to_string(),
    };
    Ok(Candidate { path: path.to_path_buf(), config, model, train })
}

/// Each location's views, in rig order.
type Locations<'d> = Vec<Vec<&'d ViewEntry>>;

/// The locations of `split` (perturbation 0: the views as rendered, not the
/// augmented copies), each its views in rig order; checked to exist and to share one
/// size before anything is computed.
fn views_of(data: &Dataset, split: Option<Split>) -> Result<(Locations<'_>, (usize, usize))> {
    let index = data.dir.join("index.json");
    let splits = split.map(|s| vec![s]).unwrap_or_else(|| vec![Split::Train, Split::Validation, Split::Test]);
    let mut items: Vec<Vec<&ViewEntry>> = splits.into_iter().flat_map(|s| data.items(s)).filter(|g| g[0].perturbation == 0).collect();
    items.sort_by_key(|g| g[0].location);
    let first = items.first().and_then(|g| g.first()).ok_or_else(|| {
        Error::file(&index, format!("no views of split `{}` (of {} locations, the last 10% are test, the 10% before validation)", selection_name(split), data.index.locations))
    })?;
    let size = (first.intrinsics.height as usize, first.intrinsics.width as usize);
    for v in items.iter().flatten() {
        if (v.intrinsics.height as usize, v.intrinsics.width as usize) != size {
            return Err(Error::file(&index, format!("view {} is {}×{}, the split's first view {}×{}: one size is needed", v.lq_file, v.intrinsics.height, v.intrinsics.width, size.0, size.1)));
        }
        for file in [&v.lq_file, &v.hq_file] {
            let path = data.dir.join(file);
            if !path.is_file() {
                return Err(Error::file(&path, "view file missing (listed in index.json): render the dataset again with the same arguments, which renders only the missing views"));
            }
        }
    }
    Ok((items, size))
}

/// Evaluates `opts.split` of `opts.data`: the uncorrected d_lq first, then each
/// weights file, all on the same views (every location of the split, perturbation 0),
/// one location a forward. `progress(done, total, what)` is called per location.
/// With `opts.out`, writes the tables, `distance.csv`, `distance.png` and the first
/// `opts.previews` views' error previews; everything is computed before the first
/// file is written, so a failure leaves existing outputs as they were.
pub fn run(ctx: &Context, opts: &EvalOptions, progress: &mut dyn FnMut(usize, usize, &str)) -> Result<Vec<Row>> {
    let data = Dataset::open(&opts.data)?;
    let (items, size) = views_of(&data, opts.split)?;
    let candidates = opts.weights.iter().map(|p| candidate(p, size, &opts.data)).collect::<Result<Vec<_>>>()?;
    let models = candidates.iter().map(|c| Model::load(ctx, &c.path)).collect::<Result<Vec<_>>>()?;
    for (c, m) in candidates.iter().zip(&models) {
        debug_assert_eq!(c.config, m.config);
    }
    let folder = std::fs::canonicalize(&opts.data).ok().and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
    let test = format!("{} ({})", folder.unwrap_or_else(|| opts.data.display().to_string()), selection_name(opts.split));
    let row = |model: &str, train: &str| Row { model: model.into(), train: train.into(), test: test.clone(), metrics: Metrics::default(), distance: DistanceMetrics::new(DISTANCE_BIN_METRES) };
    let zones = if opts.dead_zones.is_empty() { vec![0.0] } else { opts.dead_zones.clone() };
    for &tau in &zones {
        crate::model::dead_zone::validate(tau).map_err(|m| Error::InvalidArgument(format!("--dead-zone {tau}: {m}")))?;
    }
    let mut rows = vec![row("uncorrected", "-")];
    for c in &candidates {
        rows.extend(zones.iter().map(|&tau| row(&if tau == 0.0 { c.model.clone() } else { format!("{}, dead zone {tau}", c.model) }, &c.train)));
    }

    let (h, w) = size;
    let hw = h * w;
    let mut previews: Vec<PreviewView> = Vec::new();
    for (k, item) in items.iter().enumerate() {
        progress(k, items.len(), &format!("location {} ({} views)", item[0].location, item.len()));
        let loaded = data.load_batch(ctx, std::slice::from_ref(item))?;
        let (lq, hq) = (loaded.lq.download_f32()?, loaded.hq_idepth.download_f32()?);
        let features = lq.len() / (item.len() * hw);
        let d_lq = |v: usize| &lq[v * features * hw..(v * features + 1) * hw];
        let d_hq = |v: usize| &hq[v * hw..(v + 1) * hw];
        for v in 0..item.len() {
            rows[0].metrics.add(d_lq(v), d_hq(v));
            rows[0].distance.add(d_lq(v), d_hq(v));
        }
        let batch = Batch::from_dataset(ctx, &loaded, 1)?;
        for (m, model) in models.iter().enumerate() {
            let pred = model.predict(ctx, &batch)?;
            for (z, &tau) in zones.iter().enumerate() {
                let row = &mut rows[1 + m * zones.len() + z];
                for v in 0..item.len() {
                    let mut p = pred[v * hw..(v + 1) * hw].to_vec();
                    crate::model::dead_zone::apply(&mut p, d_lq(v), tau);
                    row.metrics.add(&p, d_hq(v));
                    row.distance.add(&p, d_hq(v));
                }
            }
            for v in 0..item.len() {
                let p = &pred[v * hw..(v + 1) * hw];
                if m == 0 && previews.len() < opts.previews {
                    let e = &loaded.views[v];
                    previews.push(PreviewView { name: format!("{:06}_{}", e.location, e.view_name), width: w, height: h, pred: p.to_vec(), lq: d_lq(v).to_vec(), hq: d_hq(v).to_vec() });
                }
            }
        }
    }
    progress(items.len(), items.len(), "done");
    if let Some(out) = &opts.out {
        write_outputs(out, &rows, &previews, candidates.first().map(|c| c.model.as_str()).unwrap_or_default())?;
    }
    Ok(rows)
}

/// Renders every output in memory, then creates the folders and writes each file
/// atomically.
fn write_outputs(out: &Path, rows: &[Row], previews: &[PreviewView], model: &str) -> Result<()> {
    let mut files: Vec<(PathBuf, Vec<u8>)> = vec![
        (out.join("table.md"), markdown(rows).into_bytes()),
        (out.join("table.csv"), csv(rows).into_bytes()),
        (out.join("distance.csv"), distance_csv(rows).into_bytes()),
    ];
    let series = report::distance_series(rows);
    files.push((out.join("distance.png"), plot::line_plot_png("iMAE by distance", "depth 1/d_hq (m)", "iMAE (1/m)", &series, true)?));
    for p in previews {
        files.push((out.join("previews").join(format!("{}.png", p.name)), previews::error_preview_png(p, model)?));
    }
    let dirs = if previews.is_empty() { vec![out.to_path_buf()] } else { vec![out.to_path_buf(), out.join("previews")] };
    for dir in dirs {
        crate::files::create_dir_all(&dir)?;
    }
    for (path, bytes) in files {
        crate::files::write_atomically(&path, &bytes)?;
    }
    Ok(())
}

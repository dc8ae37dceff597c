//! `eval::run` on a small rendered street: the uncorrected row and each model's row
//! against the paper's formulas recomputed here in f64 from the EXR files and from a
//! forward run by the test itself; the tables, distance bins and previews it writes;
//! and bad inputs (a missing dataset or view file, weights of another size, an
//! unknown split) as errors naming the file, with existing outputs left unchanged.

mod common;

use mvrefine::data::dataset::{self, Dataset, RenderJob, Split, ViewEntry};
use mvrefine::data::{exr_io, synth};
use mvrefine::eval::{self, EvalOptions, Row, THRESHOLDS};
use mvrefine::geometry::{Rig, Sampling};
use mvrefine::model::{Aggregation, Batch, Model, ModelConfig, Preset, Step, Transform};
use mvrefine::nn::checkpoint::{self, SavedMoments};
use mvrefine::nn::Parameters;
use mvrefine::Context;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const COLUMNS: &str = "Model,Train,Test,imae,irmse,thacc1.05,thacc1.15,thacc1.25,thacc1.56,thacc1.95";

/// A 15 m street rendered at 48×144 over 20 locations (test split: 18 and 19), an
/// attention model with `config.train.data` and a baseline without; built once.
struct Fixture {
    dir: PathBuf,
    views: PathBuf,
    attention: PathBuf,
    baseline: PathBuf,
}

fn render(ctx: &Context, scene: &synth::Written, rig: Rig, locations: usize, out: &Path) {
    let job = RenderJob { lq_mesh: &scene.lq, hq_mesh: &scene.hq, trajectory: &scene.trajectory, rig, sampling: Sampling { perturbations: 0, ..Sampling::default() }, near: 0.1, far: 200.0, max_locations: Some(locations), out };
    dataset::render(ctx, &job, |_, _| {}).unwrap();
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        // Under the build's scratch folder, kept after the run for a look at the files;
        // earlier runs' folders are removed.
        let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
        for e in std::fs::read_dir(tmp).into_iter().flatten().flatten() {
            if e.file_name().to_string_lossy().starts_with("eval-") {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
        let dir = tmp.join(format!("eval-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ctx = common::context();
        let scene = synth::write(&synth::SynthConfig { length: 15.0, ..synth::SynthConfig::default() }, &dir.join("scene")).unwrap();
        let rig = Rig::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/rigs/default-48x144.toml"))).unwrap();
        let views = dir.join("views");
        render(&ctx, &scene, rig, 20, &views);
        render(&ctx, &scene, Rig::default(), 1, &dir.join("views-96x288"));
        let attention = dir.join("attn.safetensors");
        let model = Model::init(&ctx, ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused), 1).unwrap();
        let config = serde_json::json!({ "model": model.config.to_json(), "train": { "data": "street (train)" } });
        checkpoint::save(&attention, &model.params, SavedMoments::Zero, 7, &config).unwrap();
        let baseline = dir.join("base.safetensors");
        Model::init(&ctx, ModelConfig::new(Preset::Tiny, Aggregation::None, Transform::Off), 2).unwrap().save(&baseline, 0).unwrap();
        common::assert_no_validation_messages(&ctx);
        Fixture { dir, views, attention, baseline }
    })
}

/// The test split's views (perturbation 0) by location, in rig order, from the index.
fn test_locations(views: &Path) -> Vec<Vec<ViewEntry>> {
    let data = Dataset::open(views).unwrap();
    let mut locations: Vec<usize> = data.index.views.iter().filter(|v| v.split == Split::Test).map(|v| v.location).collect();
    locations.dedup();
    locations
        .iter()
        .map(|&l| {
            let mut g: Vec<ViewEntry> = data.index.views.iter().filter(|v| v.location == l && v.perturbation == 0).cloned().collect();
            g.sort_by_key(|v| v.view);
            g
        })
        .collect()
}

fn idepth(path: &Path) -> Vec<f32> {
    match exr_io::read(path, &[("idepth", false)]).unwrap().channels.remove(0) {
        exr_io::Samples::F32(v) => v,
        _ => unreachable!(),
    }
}

/// MODEL.md's metrics in f64 over V = {d_hq > 0}: count, then imae, irmse, δ × 5.
fn expected(pairs: &[(Vec<f32>, Vec<f32>)]) -> (u64, [f64; 7]) {
    let (mut n, mut abs, mut sq, mut hits) = (0u64, 0.0f64, 0.0f64, [0u64; 5]);
    for (pred, hq) in pairs {
        for (&p, &h) in pred.iter().zip(hq) {
            if h <= 0.0 {
                continue;
            }
            let (p, h) = (p as f64, h as f64);
            n += 1;
            abs += (p - h).abs();
            sq += (p - h).powi(2);
            for (k, thr) in THRESHOLDS.iter().enumerate() {
                if p > 0.0 && f64::max(h / p, p / h) < *thr {
                    hits[k] += 1;
                }
            }
        }
    }
    let nf = n as f64;
    (n, [abs / nf, (sq / nf).sqrt(), hits[0] as f64 / nf, hits[1] as f64 / nf, hits[2] as f64 / nf, hits[3] as f64 / nf, hits[4] as f64 / nf])
}

fn assert_row(row: &Row, want: (u64, [f64; 7])) {
    assert_eq!(row.metrics.count(), want.0, "{}: |V|", row.model);
    for (k, (got, want)) in row.metrics.columns().iter().zip(want.1).enumerate() {
        assert!((got - want).abs() <= 1e-12 * want.abs().max(1e-3), "{}: column {k}: {got} against {want}", row.model);
    }
}

/// Splits a CSV line (RFC 4180 quotes).
fn csv_fields(line: &str) -> Vec<String> {
    let (mut fields, mut field, mut quoted, mut chars) = (Vec::new(), String::new(), false, line.chars().peekable());
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => fields.push(std::mem::take(&mut field)),
            _ => field.push(c),
        }
    }
    fields.push(field);
    fields
}

fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let reader = decoder.read_info().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (reader.info().width, reader.info().height)
}

/// d* of each view of `locations` from the test's own forward of `weights`.
fn own_forward(ctx: &Context, data: &Dataset, locations: &[Vec<ViewEntry>], weights: &Path) -> Vec<Vec<f32>> {
    let model = Model::load(ctx, weights).unwrap();
    let mut pred = Vec::new();
    for g in locations {
        let loaded = data.load_batch(ctx, &[g.iter().collect()]).unwrap();
        let batch = Batch::from_dataset(ctx, &loaded, 1).unwrap();
        let mut step = Step::inference(ctx, &model.params).unwrap();
        let output = model.forward(&mut step, &batch).unwrap();
        step.submit().unwrap();
        let d = output.idepth.value().download_f32().unwrap();
        pred.extend(d.chunks(48 * 144).map(<[f32]>::to_vec));
    }
    pred
}

#[test]
fn dead_zone_rows_keep_d_lq_where_the_correction_is_small() {
    let f = fixture();
    let ctx = common::context();
    let opts = |dead_zones: Vec<f64>| EvalOptions { data: f.views.clone(), split: Some(Split::Test), weights: vec![f.baseline.clone()], out: None, previews: 0, dead_zones };
    let rows = eval::run(&ctx, &opts(vec![0.0, 0.05]), &mut |_, _, _| {}).unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r.model.as_str()).collect();
    assert_eq!(names, ["uncorrected", "base (tiny, none, off)", "base (tiny, none, off), dead zone 0.05"]);
    let locations = test_locations(&f.views);
    let hq: Vec<Vec<f32>> = locations.iter().flatten().map(|v| idepth(&f.views.join(&v.hq_file))).collect();
    let lq: Vec<Vec<f32>> = locations.iter().flatten().map(|v| idepth(&f.views.join(&v.lq_file))).collect();
    let pred = own_forward(&ctx, &Dataset::open(&f.views).unwrap(), &locations, &f.baseline);
    assert_row(&rows[1], expected(&pred.iter().cloned().zip(hq.iter().cloned()).collect::<Vec<_>>()));
    // The rule written out here: d_lq where |d* − d_lq| < 0.05 · d_lq and d_lq > 0.
    let (mut kept, mut changed) = (0, 0);
    let zoned: Vec<Vec<f32>> = pred
        .iter()
        .zip(&lq)
        .map(|(p, l)| {
            p.iter()
                .zip(l)
                .map(|(&d, &l)| {
                    let small = l > 0.0 && f64::from((d - l).abs()) < 0.05 * f64::from(l);
                    (kept, changed) = (kept + usize::from(small), changed + usize::from(!small && d != l));
                    if small { l } else { d }
                })
                .collect()
        })
        .collect();
    assert!(kept > 0 && changed > 0, "both kinds of pixel occur: {kept} kept, {changed} corrected");
    assert_row(&rows[2], expected(&zoned.into_iter().zip(hq).collect::<Vec<_>>()));
    let err = eval::run(&ctx, &opts(vec![0.0, 1.5]), &mut |_, _, _| {}).unwrap_err().to_string();
    assert!(err.contains("--dead-zone 1.5: dead zone: expected a fraction of the inverse depth in [0, 1)"), "{err}");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn rows_match_the_formulas_on_the_same_views_and_the_files_parse() {
    let f = fixture();
    let ctx = common::context();
    let out = f.dir.join("out");
    let opts = EvalOptions { data: f.views.clone(), split: Some(Split::Test), weights: vec![f.attention.clone(), f.baseline.clone()], out: Some(out.clone()), previews: 3, dead_zones: Vec::new() };
    let mut calls = Vec::new();
    let rows = eval::run(&ctx, &opts, &mut |done, total, what| calls.push((done, total, what.to_string()))).unwrap();
    assert_eq!(calls.first().map(|c| (c.0, c.1)), Some((0, 2)), "{calls:?}");
    assert_eq!(calls.last().map(|c| (c.0, c.1)), Some((2, 2)));

    let names: Vec<[&str; 3]> = rows.iter().map(|r| [r.model.as_str(), r.train.as_str(), r.test.as_str()]).collect();
    assert_eq!(names, [["uncorrected", "-", "views (test)"], ["attn (tiny, attention, fused)", "street (train)", "views (test)"], ["base (tiny, none, off)", "-", "views (test)"]]);

    // The same views recomputed here: d_lq and d_hq from the EXR files, d* from our own forward.
    let locations = test_locations(&f.views);
    assert_eq!(locations.iter().map(|g| (g[0].location, g.len())).collect::<Vec<_>>(), [(18, 4), (19, 4)]);
    let hq: Vec<Vec<f32>> = locations.iter().flatten().map(|v| idepth(&f.views.join(&v.hq_file))).collect();
    let lq: Vec<Vec<f32>> = locations.iter().flatten().map(|v| idepth(&f.views.join(&v.lq_file))).collect();
    assert_row(&rows[0], expected(&lq.iter().cloned().zip(hq.iter().cloned()).collect::<Vec<_>>()));
    let data = Dataset::open(&f.views).unwrap();
    for (row, weights) in rows[1..].iter().zip([&f.attention, &f.baseline]) {
        let pred = own_forward(&ctx, &data, &locations, weights);
        assert_ne!(pred, lq, "{}: the network changes d_lq", row.model);
        assert_row(row, expected(&pred.into_iter().zip(hq.iter().cloned()).collect::<Vec<_>>()));
    }
    assert!(rows[0].metrics.count() > 4 * 48 * 144 / 2, "most pixels see the street");
    // `all` (split None): every location of the dataset, perturbation 0.
    let all = eval::run(&ctx, &EvalOptions { data: f.views.clone(), split: None, weights: vec![], out: None, previews: 0, dead_zones: Vec::new() }, &mut |_, _, _| {}).unwrap();
    assert_eq!(all[0].test, "views (all)");
    let every: Vec<(Vec<f32>, Vec<f32>)> = data.index.views.iter().filter(|v| v.perturbation == 0).map(|v| (idepth(&f.views.join(&v.lq_file)), idepth(&f.views.join(&v.hq_file)))).collect();
    assert!(every.len() > lq.len());
    assert_row(&all[0], expected(&every));
    common::assert_no_validation_messages(&ctx);

    // table.md: the paper's columns, 5 decimals; table.csv: the same at full precision.
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert_eq!(md, eval::markdown(&rows));
    let lines: Vec<&str> = md.lines().collect();
    assert_eq!(lines[0], format!("| {} |", COLUMNS.replace(',', " | ")));
    assert_eq!(lines.len(), 2 + rows.len());
    for (line, row) in lines[2..].iter().zip(&rows) {
        let cells: Vec<&str> = line.trim_matches('|').split(" | ").map(str::trim).collect();
        assert_eq!(cells[..3], [row.model.as_str(), row.train.as_str(), row.test.as_str()]);
        for (cell, value) in cells[3..].iter().zip(row.metrics.columns()) {
            assert!((cell.parse::<f64>().unwrap() - value).abs() <= 5e-6, "{line}");
        }
    }
    let csv = std::fs::read_to_string(out.join("table.csv")).unwrap();
    assert_eq!(csv, eval::csv(&rows));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], COLUMNS);
    for (line, row) in lines[1..].iter().zip(&rows) {
        let fields = csv_fields(line);
        assert_eq!(fields.len(), 10, "{line}");
        assert_eq!(fields[..3], [row.model.clone(), row.train.clone(), row.test.clone()]);
        let values: Vec<f64> = fields[3..].iter().map(|v| v.parse().unwrap()).collect();
        assert_eq!(values, row.metrics.columns(), "full precision");
    }

    // distance.csv: bins of 2 m per model, which add up to the model's pixels; the
    // uncorrected bins recomputed from the EXR files.
    let dist = std::fs::read_to_string(out.join("distance.csv")).unwrap();
    let mut lines = dist.lines();
    assert_eq!(lines.next(), Some("Model,from_m,to_m,count,imae,irmse"));
    let parsed: Vec<Vec<String>> = lines.map(csv_fields).collect();
    for row in &rows {
        let bins: Vec<&Vec<String>> = parsed.iter().filter(|p| p[0] == row.model).collect();
        assert!(bins.len() >= 2, "{}: several distance bins", row.model);
        assert_eq!(bins.iter().map(|b| b[3].parse::<u64>().unwrap()).sum::<u64>(), row.metrics.count());
        assert!(bins.iter().all(|b| b[2].parse::<f64>().unwrap() - b[1].parse::<f64>().unwrap() == 2.0));
    }
    for bin in parsed.iter().filter(|p| p[0] == "uncorrected") {
        let (from, to) = (bin[1].parse::<f64>().unwrap(), bin[2].parse::<f64>().unwrap());
        let inside = |h: f32| h > 0.0 && (from..to).contains(&(1.0 / h as f64));
        let mask = |d: &[f32], h: &[f32]| -> Vec<f32> { d.iter().zip(h).map(|(&d, &h)| if inside(h) { d } else { 0.0 }).collect() };
        let pairs: Vec<(Vec<f32>, Vec<f32>)> = lq.iter().zip(&hq).map(|(l, h)| (mask(l, h), h.iter().map(|&x| if inside(x) { x } else { 0.0 }).collect())).collect();
        let (n, cols) = expected(&pairs);
        assert_eq!(bin[3].parse::<u64>().unwrap(), n, "{bin:?}");
        assert!((bin[4].parse::<f64>().unwrap() - cols[0]).abs() <= 1e-12 * cols[0].max(1e-3), "{bin:?} against {}", cols[0]);
        assert!((bin[5].parse::<f64>().unwrap() - cols[1]).abs() <= 1e-12 * cols[1].max(1e-3), "{bin:?} against {}", cols[1]);
    }
    assert_eq!(png_size(&out.join("distance.png")), (900, 560));

    // Previews of the first three views, |d* − d_hq| beside |d_lq − d_hq|, 2× zoom.
    let mut previews: Vec<String> = std::fs::read_dir(out.join("previews")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    previews.sort();
    assert_eq!(previews, ["000018_back.png", "000018_left.png", "000018_right.png"]);
    let (w, h) = png_size(&out.join("previews/000018_left.png"));
    assert_eq!(w, 2 * 10 + 2 * 288 + 12);
    assert!(h > 96 && h < 96 + 120, "{h}");
    let leftovers: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).filter(|n| n.to_string_lossy().contains(".tmp")).collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn curves_and_line_plots_are_png_files() {
    let dir = mvrefine::files::ScratchDir::new("eval-plots").unwrap();
    let curves = dir.path().join("curves.png");
    let loss: Vec<(f64, f64)> = (0..50).map(|s| (s as f64 * 10.0, 2.0 / (1.0 + s as f64))).collect();
    mvrefine::plot::curves_plot(&curves, &loss, &[(100.0, 0.03), (200.0, 0.025), (300.0, 0.024)]).unwrap();
    assert_eq!(png_size(&curves), (900, 1060));
    let line = dir.path().join("line.png");
    mvrefine::plot::line_plot(&line, "t", "x", "y", &[("a", vec![(0.0, 1.0), (1.0, 3.0)]), ("b", vec![])], false).unwrap();
    assert_eq!(png_size(&line), (900, 560));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2, "no temporary files left");
    let err = mvrefine::plot::line_plot(&dir.path().join("no/such/dir.png"), "t", "x", "y", &[], false).unwrap_err().to_string();
    assert!(err.contains("no/such/dir.png"), "{err}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn bad_inputs_are_errors_naming_the_file_and_outputs_stay_as_they_were() {
    let f = fixture();
    let ctx = common::context();
    let out = f.dir.join("kept");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("table.md"), "old table").unwrap();
    std::fs::write(out.join("table.csv"), "old csv").unwrap();
    let run = |data: &Path, split: Split, weights: Vec<PathBuf>| -> String {
        let opts = EvalOptions { data: data.to_path_buf(), split: Some(split), weights, out: Some(out.clone()), previews: 2, dead_zones: Vec::new() };
        let err = eval::run(&ctx, &opts, &mut |_, _, _| {}).expect_err("an error").to_string();
        assert_eq!(std::fs::read_to_string(out.join("table.md")).unwrap(), "old table", "{err}");
        assert_eq!(std::fs::read_to_string(out.join("table.csv")).unwrap(), "old csv", "{err}");
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 2, "nothing else written: {err}");
        err
    };
    let has = |err: &str, needles: &[&str]| {
        for n in needles {
            assert!(err.contains(n), "`{n}` missing from: {err}");
        }
    };

    let missing = f.dir.join("no-dataset");
    has(&run(&missing, Split::Test, vec![]), &["no-dataset/index.json", "cannot read"]);

    // A view file of the split deleted from a copy of the dataset.
    let holed = f.dir.join("holed");
    copy_dir(&f.views, &holed);
    let gone = &test_locations(&holed)[1][2].hq_file;
    std::fs::remove_file(holed.join(gone)).unwrap();
    has(&run(&holed, Split::Test, vec![f.baseline.clone()]), &[gone.as_str(), "view file missing", "render the dataset again"]);

    // Weights of the paper preset on 48×144 views: refused from the header, before
    // the tensors (this checkpoint has none) are read.
    let paper = f.dir.join("paper.safetensors");
    checkpoint::save(&paper, &Parameters::new(), SavedMoments::Zero, 0, &serde_json::json!({ "model": ModelConfig::new(Preset::Paper, Aggregation::Average, Transform::Off).to_json() })).unwrap();
    has(&run(&f.views, Split::Test, vec![f.baseline.clone(), paper.clone()]), &["paper.safetensors", "paper preset", "96×288", "48×144", "render the dataset with a rig of 96×288"]);
    // Tiny weights on views of the default rig (96×288): the rig file to use is named.
    has(&run(&f.dir.join("views-96x288"), Split::Train, vec![f.attention.clone()]), &["attn.safetensors", "tiny preset", "48×144", "96×288", "rigs/default-48x144.toml"]);
    // One location only: no test split.
    has(&run(&f.dir.join("views-96x288"), Split::Test, vec![]), &["views-96x288/index.json", "no views of split `test`"]);
    // Weights that are missing, or not a checkpoint.
    has(&run(&f.views, Split::Test, vec![f.dir.join("nope.safetensors")]), &["nope.safetensors", "cannot read"]);
    has(&run(&f.views, Split::Test, vec![f.views.join("index.json")]), &["views/index.json", "not a safetensors file"]);

    // An unknown split name, as the command line gives it.
    has(&eval::parse_split("tset").unwrap_err().to_string(), &["\"tset\"", "train, validation, test"]);
    assert_eq!(eval::parse_split("validation").unwrap(), Some(Split::Validation));
    assert_eq!(eval::parse_split("all").unwrap(), None, "all: every location");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn overlap_counts_agree_with_the_f64_occlusion_reference_and_the_files_are_written() {
    use mvrefine::geometry::occlusion;
    let f = fixture();
    let ctx = common::context();
    let measured = eval::overlap::run(&ctx, &f.views, Some(Split::Test), std::slice::from_ref(&f.attention), &mut |_, _| {}).unwrap();
    let (overlap, picture) = (&measured.overlap, &measured.picture);
    let locations = test_locations(&f.views);
    assert_eq!((overlap.locations, overlap.views.len(), picture.location), (locations.len(), 4, locations[locations.len() / 2][0].location));
    // The reference: per (target, source) the pixels certainly seen, and those whose
    // landing point lies within 1e-4 px of a rounding boundary (either answer is right).
    let data = Dataset::open(&f.views).unwrap();
    let (v, mut certain, mut either, mut surface) = (4, vec![vec![0u64; 4]; 4], vec![vec![0u64; 4]; 4], vec![0u64; 4]);
    for item in &locations {
        let item: Vec<&ViewEntry> = item.iter().collect();
        let batch = Batch::from_dataset(&ctx, &data.load_batch(&ctx, &[item]).unwrap(), 1).unwrap();
        let (dims, features) = (batch.features.dims().to_vec(), batch.features.download_f32().unwrap());
        let (h, w) = (dims[2], dims[3]);
        let idepth: Vec<f64> = (0..v).flat_map(|t| features[t * dims[1] * h * w..][..h * w].iter().map(|&d| f64::from(d))).collect();
        let ids = batch.ids.download_u32().unwrap();
        for t in 0..v {
            surface[t] += idepth[t * h * w..][..h * w].iter().filter(|&&d| d > 0.0).count() as u64;
        }
        for pairs in &batch.pairs[0].candidates {
            let (mask, ambiguous) = occlusion::reference(&pairs.table, &pairs.geometry, &idepth, &ids, &ids, h, w, (h, w), 0, 1e-4);
            for (q, &(t, n)) in pairs.table.iter().enumerate() {
                for px in (0..h * w).filter(|&px| idepth[t * h * w + px] > 0.0) {
                    let i = q * h * w + px;
                    certain[t][n] += u64::from(mask[i] > 0.5 && !ambiguous[i]);
                    either[t][n] += u64::from(mask[i] > 0.5 || ambiguous[i]);
                }
            }
        }
    }
    assert_eq!(overlap.surface, surface);
    for t in 0..v {
        for n in (0..v).filter(|&n| n != t) {
            let got = overlap.seen[t][n];
            assert!((certain[t][n]..=either[t][n]).contains(&got), "target {t}, source {n}: {got} seen, the reference {}..={}", certain[t][n], either[t][n]);
        }
        let most = overlap.seen[t].iter().max().copied().unwrap();
        assert!((most..=overlap.surface[t]).contains(&overlap.seen_by_any[t]), "view {t}: seen by any {} outside {most}..={}", overlap.seen_by_any[t], overlap.surface[t]);
    }
    assert!(overlap.seen_by_any.iter().any(|&s| s > 0), "a rig of overlapping views shares some pixels: {overlap:?}");
    let out = f.dir.join("overlap");
    // The errors split by overlap: the two sets together are the eval table's pixels.
    let errors = measured.errors.as_ref().unwrap();
    let rows = eval::run(&ctx, &EvalOptions { data: f.views.clone(), split: Some(Split::Test), weights: vec![f.attention.clone()], out: None, previews: 0, dead_zones: Vec::new() }, &mut |_, _, _| {}).unwrap();
    assert_eq!((errors.models.len(), rows.len()), (2, 2));
    for (m, row) in rows.iter().enumerate() {
        let mut both = errors.shared[m].clone();
        both.merge(&errors.alone[m]);
        assert_eq!(both.count(), row.metrics.count(), "{}", errors.models[m]);
        for (got, want) in both.columns().iter().zip(row.metrics.columns()) {
            assert!((got - want).abs() <= 1e-12 * want.abs(), "{}: {got} against the eval table's {want} (sums in another order)", errors.models[m]);
        }
    }
    assert!(errors.shared[0].count() > 0 && errors.alone[0].count() > 0);
    eval::overlap::write(&out, &measured).unwrap();
    let md = std::fs::read_to_string(out.join("overlap.md")).unwrap();
    assert!(md.contains("| target \\ source |") && md.contains("any other view") && md.contains("| uncorrected |") && md.contains("| attn (tiny, attention, fused) |"), "{md}");
    assert_eq!(png_size(&out.join("overlap.png")).1 as usize, 10 + 4 * (24 + 2 * 48 + 10) + 24 + 10, "4 views of 48 rows at zoom 2");
    common::assert_no_validation_messages(&ctx);
}

#[test]
fn gradient_check_on_a_rendered_location_reads_the_views_as_rendered_and_passes() {
    use mvrefine::dev::{gradient_check, harness::Tolerance};
    let f = fixture();
    let ctx = common::context();
    let input = gradient_check::dataset_location(&ctx, &f.views, Split::Test, 1).unwrap();
    let want = &test_locations(&f.views)[1];
    assert_eq!((input.locations, input.views, input.height, input.width), (1, 4, 48, 144));
    for (v, entry) in want.iter().enumerate() {
        let d_lq = &input.features[v * 8 * 48 * 144..][..48 * 144];
        assert_eq!(d_lq, idepth(&f.views.join(&entry.lq_file)).as_slice(), "view {v}: channel 0 is the rendered d_lq");
    }
    let err = gradient_check::dataset_location(&ctx, &f.views, Split::Test, 9).unwrap_err().to_string();
    assert!(err.contains("index.json") && err.contains("location index 9") && err.contains("2 locations"), "{err}");
    let model = Model::load(&ctx, &f.baseline).unwrap();
    let c = common::uniform(4 * 48 * 144, 3);
    let check = gradient_check::check(&ctx, &model, &input, &c, &gradient_check::sampled_parameters(&model.config), 1e-4).unwrap();
    print!("{}", check.markdown(Tolerance::NETWORK_GRADIENT));
    assert!(check.failures(Tolerance::NETWORK_GRADIENT).is_empty());
    common::assert_no_validation_messages(&ctx);
}

//! How much the views of a location share, as the aggregation sees it: for every
//! ordered pair (target t, source n), the fraction of t's pixels with a surface that n
//! sees unoccluded — the occlusion masks of the aggregation and of the consistency loss
//! (MODEL.md), at full resolution. Aggregating features can only help a pixel some other
//! view sees: a rig whose views share little gives multi-view little to work with.

use super::{candidate, selection_name, views_of};
use crate::data::dataset::{Dataset, Split};
use crate::data::preview::idepth_rgb;
use crate::error::{Error, Result};
use crate::model::geometry::{LocationGeometry, LocationViews};
use crate::metrics::Metrics;
use crate::model::{Batch, Model};
use crate::ops::concat;
use crate::plot::canvas::Canvas;
use crate::plot::encode_png;
use crate::vk::Context;
use std::path::{Path, PathBuf};

/// The counts behind the table, summed over the locations.
#[derive(Clone, Debug, PartialEq)]
pub struct Overlap {
    /// The views' names, in rig order.
    pub views: Vec<String>,
    pub locations: usize,
    /// What was measured, e.g. `views (validation)`.
    pub selection: String,
    /// Per target view: its pixels with a surface (d_lq > 0).
    pub surface: Vec<u64>,
    /// `[target][source]`: of those, the pixels the source sees (0 on the diagonal).
    pub seen: Vec<Vec<u64>>,
    /// Per target view: the pixels at least one other view sees.
    pub seen_by_any: Vec<u64>,
}

/// Each model's errors on the valid pixels (d_hq > 0) another view sees and on the
/// others (a hole in d_lq is seen by no other view): where aggregation can act and
/// where it cannot.
#[derive(Clone, Debug)]
pub struct ErrorsByOverlap {
    /// `uncorrected` first, then each weights file by its stem and mode.
    pub models: Vec<String>,
    pub shared: Vec<Metrics>,
    pub alone: Vec<Metrics>,
}

impl ErrorsByOverlap {
    /// The table as markdown: iMAE, iRMSE and δ < 1.05 of each model on either set.
    pub fn markdown(&self) -> String {
        let (shared, alone) = (self.shared[0].count(), self.alone[0].count());
        let share = shared as f64 / (shared + alone).max(1) as f64;
        let mut out = format!(
            "Errors on the valid pixels (d_hq > 0) that another view sees ({} of {} valid pixels) and on the others:\n\n",
            percent(share),
            shared + alone
        );
        out += "| model | iMAE, seen by another view | iMAE, by no other | iRMSE, seen | iRMSE, by no other | δ < 1.05, seen | δ < 1.05, by no other |\n|---|---|---|---|---|---|---|\n";
        for (m, name) in self.models.iter().enumerate() {
            let (s, a) = (&self.shared[m], &self.alone[m]);
            out += &format!("| {name} | {:.5} | {:.5} | {:.5} | {:.5} | {:.4} | {:.4} |\n", s.imae(), a.imae(), s.irmse(), a.irmse(), s.thacc(0), a.thacc(0));
        }
        out
    }

    fn add(&mut self, model: usize, pred: &[f32], hq: &[f32], seen_by: &[u8]) {
        for ((&p, &h), &n) in pred.iter().zip(hq).zip(seen_by) {
            if n > 0 { &mut self.shared[model] } else { &mut self.alone[model] }.add_pixel(p, h);
        }
    }
}

/// One location's views for the picture: d_lq and how many other views see each pixel.
pub struct LocationPicture {
    pub location: usize,
    pub width: usize,
    pub height: usize,
    /// Per view (rig order): d_lq, row-major.
    pub idepth: Vec<Vec<f32>>,
    /// Per view: how many other views see the pixel.
    pub seen_by: Vec<Vec<u8>>,
}

impl Overlap {
    fn new(views: Vec<String>, selection: String) -> Overlap {
        let v = views.len();
        Overlap { views, locations: 0, selection, surface: vec![0; v], seen: vec![vec![0; v]; v], seen_by_any: vec![0; v] }
    }

    /// Adds one location: per target view its d_lq and, per source view, its mask
    /// (`masks[t][n]`, 1.0 = seen; `masks[t][t]` is ignored).
    pub fn add(&mut self, idepth: &[Vec<f32>], masks: &[Vec<Vec<f32>>]) -> Vec<Vec<u8>> {
        self.locations += 1;
        let v = self.views.len();
        let mut seen_by = Vec::with_capacity(v);
        for t in 0..v {
            let mut counts = vec![0u8; idepth[t].len()];
            for (px, &d) in idepth[t].iter().enumerate() {
                if d <= 0.0 {
                    continue;
                }
                self.surface[t] += 1;
                for n in (0..v).filter(|&n| n != t && masks[t][n][px] > 0.5) {
                    self.seen[t][n] += 1;
                    counts[px] += 1;
                }
                self.seen_by_any[t] += u64::from(counts[px] > 0);
            }
            seen_by.push(counts);
        }
        seen_by
    }

    /// `seen / surface` of target `t` (0 without any surface).
    pub fn fraction(&self, t: usize, count: u64) -> f64 {
        if self.surface[t] == 0 { 0.0 } else { count as f64 / self.surface[t] as f64 }
    }

    /// The table as markdown: a row per target view, a column per source view.
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "Of each target view's pixels with a surface, the share that each other view sees unoccluded \
             (the aggregation's occlusion masks at full resolution), over {} locations of {}:\n\n",
            self.locations, self.selection
        );
        out += &format!("| target \\ source | {} | any other view |\n", self.views.join(" | "));
        out += &format!("|---|{}---|\n", "---|".repeat(self.views.len()));
        for (t, name) in self.views.iter().enumerate() {
            let cells: Vec<String> = (0..self.views.len()).map(|n| if n == t { "—".into() } else { percent(self.fraction(t, self.seen[t][n])) }).collect();
            out += &format!("| {name} | {} | {} |\n", cells.join(" | "), percent(self.fraction(t, self.seen_by_any[t])));
        }
        out
    }
}

fn percent(f: f64) -> String {
    format!("{:.1}%", 100.0 * f)
}

/// What [`run`] measures.
pub struct Measured {
    pub overlap: Overlap,
    /// The split's middle location (a street's first looks at where the street begins).
    pub picture: LocationPicture,
    /// With weights: the errors on shared and unshared pixels.
    pub errors: Option<ErrorsByOverlap>,
}

/// Measures the overlap of every location of `split` of the dataset at `data` (the
/// views as rendered, perturbation 0) and, for each of `weights`, the errors on the
/// pixels another view sees and on the others. `progress(done, total)` is called per
/// location.
pub fn run(ctx: &Context, data: &Path, split: Option<Split>, weights: &[PathBuf], progress: &mut dyn FnMut(usize, usize)) -> Result<Measured> {
    let dataset = Dataset::open(data)?;
    let (items, (h, w)) = views_of(&dataset, split)?;
    let candidates = weights.iter().map(|p| candidate(p, (h, w), data)).collect::<Result<Vec<_>>>()?;
    let models = candidates.iter().map(|c| Model::load(ctx, &c.path)).collect::<Result<Vec<_>>>()?;
    let mut errors = (!models.is_empty()).then(|| {
        let names: Vec<String> = std::iter::once("uncorrected".to_string()).chain(candidates.iter().map(|c| c.model.clone())).collect();
        ErrorsByOverlap { shared: vec![Metrics::default(); names.len()], alone: vec![Metrics::default(); names.len()], models: names }
    });
    let names: Vec<String> = items[0].iter().map(|e| e.view_name.clone()).collect();
    let v = names.len();
    if v < 2 {
        return Err(Error::file(data.join("index.json"), format!("{v} view per location: overlap needs a rig of at least two views")));
    }
    let folder = std::fs::canonicalize(data).ok().and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
    let mut overlap = Overlap::new(names.clone(), format!("{} ({})", folder.unwrap_or_else(|| data.display().to_string()), selection_name(split)));
    let mut picture = None;
    for (k, item) in items.iter().enumerate() {
        progress(k, items.len());
        let got: Vec<String> = item.iter().map(|e| e.view_name.clone()).collect();
        if got != names {
            return Err(Error::file(data.join("index.json"), format!("location {} has the views {got:?}, the first location {names:?}: one rig is needed", item[0].location)));
        }
        let loaded = dataset.load_batch(ctx, std::slice::from_ref(item))?;
        let batch = Batch::from_dataset(ctx, &loaded, 1)?;
        let mut rec = ctx.recorder()?;
        let d_lq = concat::channel(&mut rec, &batch.features, 0)?;
        let geometry = LocationGeometry::new(&mut rec, &batch.pairs[0], &LocationViews { idepth: &d_lq, ids: &batch.ids }, 1)?;
        rec.submit()?;
        let all = d_lq.download_f32()?;
        let idepth: Vec<Vec<f32>> = all.chunks(h * w).map(<[f32]>::to_vec).collect();
        // masks[k − 1] holds, for every target t, what source (t + k) mod V sees.
        let by_candidate = geometry.scales[0].masks.iter().map(|m| m.download_f32()).collect::<Result<Vec<_>>>()?;
        let masks: Vec<Vec<Vec<f32>>> = (0..v)
            .map(|t| (0..v).map(|n| if n == t { Vec::new() } else { by_candidate[(n + v - t) % v - 1][t * h * w..(t + 1) * h * w].to_vec() }).collect())
            .collect();
        let seen_by = overlap.add(&idepth, &masks);
        if let Some(errors) = &mut errors {
            let hq = loaded.hq_idepth.download_f32()?;
            let d_hq = |v: usize| &hq[v * h * w..(v + 1) * h * w];
            for v in 0..items[k].len() {
                errors.add(0, &idepth[v], d_hq(v), &seen_by[v]);
            }
            for (m, model) in models.iter().enumerate() {
                let pred = model.predict(ctx, &batch)?;
                for v in 0..items[k].len() {
                    errors.add(1 + m, &pred[v * h * w..(v + 1) * h * w], d_hq(v), &seen_by[v]);
                }
            }
        }
        if k == items.len() / 2 {
            picture = Some(LocationPicture { location: item[0].location, width: w, height: h, idepth, seen_by });
        }
    }
    progress(items.len(), items.len());
    Ok(Measured { overlap, picture: picture.expect("views_of returns at least one location"), errors })
}

/// The colours of "seen by 1, 2, 3 or more other views" (a colour-blind-safe ramp).
const SEEN_COLOURS: [[u8; 3]; 3] = [[230, 159, 0], [213, 94, 0], [204, 121, 167]];
const MARGIN: usize = 10;
const CAPTION: usize = 24;

/// The picture of one location as PNG bytes: every view (rig order, one under the
/// other), its pixels that no other view sees in grey levels of d_lq, those another
/// view sees in the colour of how many do, no surface black.
pub fn picture_png(overlap: &Overlap, picture: &LocationPicture) -> Result<Vec<u8>> {
    let (w, h) = (picture.width, picture.height);
    let zoom = (288 / w).max(1);
    let (pw, ph) = (w * zoom, h * zoom);
    let width = 2 * MARGIN + pw.max(560);
    let height = MARGIN + overlap.views.len() * (CAPTION + ph + MARGIN) + CAPTION + MARGIN;
    let mut rgb = vec![255u8; width * height * 3];
    for (v, (idepth, seen_by)) in picture.idepth.iter().zip(&picture.seen_by).enumerate() {
        let grey = idepth_grey(idepth);
        let top = MARGIN + v * (CAPTION + ph + MARGIN) + CAPTION;
        for y in 0..ph {
            for x in 0..pw {
                let i = (y / zoom) * w + x / zoom;
                let colour = match seen_by[i] {
                    0 => [grey[i]; 3],
                    n => SEEN_COLOURS[usize::from(n).min(3) - 1],
                };
                let at = 3 * ((top + y) * width + MARGIN + x);
                rgb[at..at + 3].copy_from_slice(&colour);
            }
        }
    }
    let mut canvas = Canvas::new(&mut rgb, (width as u32, height as u32));
    for (v, name) in overlap.views.iter().enumerate() {
        let seen = picture.seen_by[v].iter().zip(&picture.idepth[v]).filter(|(&s, &d)| s > 0 && d > 0.0).count();
        let surface = picture.idepth[v].iter().filter(|&&d| d > 0.0).count().max(1);
        let y = (MARGIN + v * (CAPTION + ph + MARGIN) + 2) as i32;
        canvas.text(&format!("{name}: {} of its surface seen by another view (location {})", percent(seen as f64 / surface as f64), picture.location), 16.0, (MARGIN as i32, y), (0, 0, 0));
    }
    let legend_y = (height - MARGIN - CAPTION + 4) as i32;
    canvas.text("orange: 1 other view sees the pixel; red: 2; pink: 3 or more; grey: none (d_lq); black: no surface", 14.0, (MARGIN as i32, legend_y), (0, 0, 0));
    encode_png(width as u32, height as u32, &rgb).map_err(|e| Error::Internal(format!("overlap picture: cannot encode PNG: {e}")))
}

/// d_lq as grey levels (near bright), 0 where there is no surface.
fn idepth_grey(idepth: &[f32]) -> Vec<u8> {
    idepth_rgb(idepth, None).chunks(3).map(|c| ((u32::from(c[0]) + u32::from(c[1]) + u32::from(c[2])) / 3) as u8).collect()
}

/// The whole report as markdown: the overlap table, then the errors (with weights).
pub fn markdown(measured: &Measured) -> String {
    let mut out = measured.overlap.markdown();
    if let Some(errors) = &measured.errors {
        out += "\n";
        out += &errors.markdown();
    }
    out
}

/// Writes `overlap.md` and `overlap.png` into `out` (each atomically).
pub fn write(out: &Path, measured: &Measured) -> Result<()> {
    let png = picture_png(&measured.overlap, &measured.picture)?;
    crate::files::create_dir_all(out)?;
    crate::files::write_atomically(&out.join("overlap.md"), markdown(measured).as_bytes())?;
    crate::files::write_atomically(&out.join("overlap.png"), &png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_each_source_and_any_other_view_over_surface_pixels_only() {
        let mut o = Overlap::new(vec!["a".into(), "b".into(), "c".into()], "test".into());
        // Target a: 4 pixels, the last without a surface; b sees pixels 0 and 1, c pixel 1 and 3.
        let idepth = vec![vec![0.5, 0.5, 0.5, 0.0], vec![0.5; 4], vec![0.0; 4]];
        let none = vec![0.0; 4];
        let masks = vec![
            vec![Vec::new(), vec![1.0, 1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0, 1.0]],
            vec![vec![1.0; 4], Vec::new(), none.clone()],
            vec![vec![1.0; 4], vec![1.0; 4], Vec::new()],
        ];
        let seen_by = o.add(&idepth, &masks);
        assert_eq!(seen_by[0], vec![1, 2, 0, 0], "pixel 3 has no surface: not counted");
        assert_eq!((o.surface.clone(), o.seen[0].clone(), o.seen_by_any.clone()), (vec![3, 4, 0], vec![0, 2, 1], vec![2, 4, 0]));
        let md = o.markdown();
        assert!(md.contains("| a | — | 66.7% | 33.3% | 66.7% |"), "{md}");
        assert!(md.contains("| c | 0.0% | 0.0% | — | 0.0% |"), "no surface: 0, not NaN\n{md}");
        let png = picture_png(&o, &LocationPicture { location: 0, width: 4, height: 1, idepth, seen_by }).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}

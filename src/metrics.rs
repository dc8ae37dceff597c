//! The paper's metrics (Section IV, MODEL.md "Metrics") over the valid pixels
//! V = {p : d_hq(p) > 0}: iMAE, iRMSE and the thresholded accuracies, accumulated as
//! f64 sums so that any number of views (a whole split) gives the exact means; and the
//! same metrics binned by the high-quality depth 1/d_hq, to see where the errors lie.

use std::collections::BTreeMap;

/// The thresholds of δ: 1.05, 1.15, 1.25, 1.25², 1.25³ (the paper's `thacc1.05` …
/// `thacc1.95` columns).
pub const THRESHOLDS: [f64; 5] = [1.05, 1.15, 1.25, 1.5625, 1.953125];

/// Running sums of one model's errors over any number of views.
#[derive(Clone, Debug, Default)]
pub struct Metrics {
    count: u64,
    abs_sum: f64,
    sq_sum: f64,
    hits: [u64; 5],
}

impl Metrics {
    /// Adds a view (or any set of pixels): `pred` is d*, `hq` is d_hq, pixel for pixel.
    /// Pixels where `hq` is not > 0 (no high-quality surface) are not in V and skipped.
    ///
    /// Panics if the slices differ in length (a caller's bug, not a user's input).
    pub fn add(&mut self, pred: &[f32], hq: &[f32]) {
        assert_eq!(pred.len(), hq.len(), "Metrics::add: prediction and reference differ in length");
        for (&p, &h) in pred.iter().zip(hq) {
            self.add_pixel(p, h);
        }
    }

    /// Adds one pixel (skipped unless `hq` > 0).
    pub fn add_pixel(&mut self, pred: f32, hq: f32) {
        if hq.is_nan() || hq <= 0.0 {
            return;
        }
        let (p, h) = (f64::from(pred), f64::from(hq));
        let e = p - h;
        self.count += 1;
        self.abs_sum += e.abs();
        self.sq_sum += e * e;
        // d* ≤ 0 has no ratio: it is a miss at every threshold (MODEL.md).
        if p > 0.0 {
            let ratio = (h / p).max(p / h);
            for (hit, &thr) in self.hits.iter_mut().zip(&THRESHOLDS) {
                if ratio < thr {
                    *hit += 1;
                }
            }
        }
    }

    /// Adds another accumulator's pixels (e.g. per-bin sums into a total).
    pub fn merge(&mut self, other: &Metrics) {
        self.count += other.count;
        self.abs_sum += other.abs_sum;
        self.sq_sum += other.sq_sum;
        for (a, b) in self.hits.iter_mut().zip(&other.hits) {
            *a += b;
        }
    }

    /// |V|: the valid pixels seen so far.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// mean |d* − d_hq| over V, m⁻¹ (NaN while V is empty).
    pub fn imae(&self) -> f64 {
        self.abs_sum / self.count as f64
    }

    /// sqrt(mean (d* − d_hq)²) over V, m⁻¹ (NaN while V is empty).
    pub fn irmse(&self) -> f64 {
        (self.sq_sum / self.count as f64).sqrt()
    }

    /// δ at `THRESHOLDS[i]`: the fraction of V where max(d_hq/d*, d*/d_hq) < thr.
    ///
    /// Panics if `i` ≥ 5.
    pub fn thacc(&self, i: usize) -> f64 {
        self.hits[i] as f64 / self.count as f64
    }

    /// The paper's numeric columns in order: imae, irmse, thacc1.05 … thacc1.95.
    pub fn columns(&self) -> [f64; 7] {
        [self.imae(), self.irmse(), self.thacc(0), self.thacc(1), self.thacc(2), self.thacc(3), self.thacc(4)]
    }
}

/// [`Metrics`] per bin of high-quality depth 1/d_hq: bin k holds the pixels with depth
/// in [k·width, (k+1)·width). Bins are kept sparse, so a far outlier costs one bin and
/// the bins run up to the farthest pixel seen.
#[derive(Clone, Debug)]
pub struct DistanceMetrics {
    width: f64,
    bins: BTreeMap<u64, Metrics>,
}

/// One non-empty bin of [`DistanceMetrics`]: depths in [from, to) metres.
#[derive(Clone, Debug)]
pub struct DistanceBin<'a> {
    pub from: f64,
    pub to: f64,
    pub metrics: &'a Metrics,
}

impl DistanceMetrics {
    /// Bins of `width` metres (the evaluation uses [`crate::eval::DISTANCE_BIN_METRES`]).
    ///
    /// Panics unless `width` is finite and positive.
    pub fn new(width: f64) -> DistanceMetrics {
        assert!(width.is_finite() && width > 0.0, "DistanceMetrics: bin width {width} is not a positive number of metres");
        DistanceMetrics { width, bins: BTreeMap::new() }
    }

    pub fn width(&self) -> f64 {
        self.width
    }

    /// Adds a view, as [`Metrics::add`] does, each valid pixel into its depth's bin.
    pub fn add(&mut self, pred: &[f32], hq: &[f32]) {
        assert_eq!(pred.len(), hq.len(), "DistanceMetrics::add: prediction and reference differ in length");
        for (&p, &h) in pred.iter().zip(hq) {
            if h > 0.0 {
                let depth = 1.0 / f64::from(h);
                // `as` saturates: an infinite depth (a denormal d_hq) lands in the last bin.
                let bin = (depth / self.width).floor() as u64;
                self.bins.entry(bin).or_default().add_pixel(p, h);
            }
        }
    }

    /// The non-empty bins, nearest first.
    pub fn bins(&self) -> Vec<DistanceBin<'_>> {
        self.bins.iter().map(|(&k, m)| DistanceBin { from: k as f64 * self.width, to: (k + 1) as f64 * self.width, metrics: m }).collect()
    }

    /// All bins together (equal to a [`Metrics`] of the same views, up to rounding).
    pub fn total(&self) -> Metrics {
        let mut all = Metrics::default();
        for m in self.bins.values() {
            all.merge(m);
        }
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_follow_the_definitions() {
        let mut m = Metrics::default();
        // Valid pixels: hq = 0.5, 0.2, 0.1, 0.4; the last two pixels are not in V.
        m.add(&[0.52, 0.3, 0.0, 0.4, 7.0, 1.0], &[0.5, 0.2, 0.1, 0.4, 0.0, -1.0]);
        assert_eq!(m.count(), 4);
        let e = [0.52f32 as f64 - 0.5f32 as f64, 0.3f32 as f64 - 0.2f32 as f64, -(0.1f32 as f64), 0.0];
        assert!((m.imae() - e.iter().map(|x| x.abs()).sum::<f64>() / 4.0).abs() < 1e-15);
        assert!((m.irmse() - (e.iter().map(|x| x * x).sum::<f64>() / 4.0).sqrt()).abs() < 1e-15);
        // Ratios 1.04, 1.5, miss (d* = 0), 1.0.
        assert_eq!(m.columns()[2..], [0.5, 0.5, 0.5, 0.75, 0.75]);
        assert!(Metrics::default().imae().is_nan(), "no valid pixel: no mean");
    }

    #[test]
    fn distance_bins_split_the_same_pixels() {
        let (pred, hq) = ([0.5f32, 0.11, 0.3, 0.02], [0.5f32, 0.125, 0.25, 0.03125]);
        let mut d = DistanceMetrics::new(2.0);
        d.add(&pred, &hq);
        let bins = d.bins();
        // Depths 2, 8, 4, 32 m: bins [2,4), [4,6), [8,10), [32,34).
        assert_eq!(bins.iter().map(|b| (b.from, b.to, b.metrics.count())).collect::<Vec<_>>(), [(2.0, 4.0, 1), (4.0, 6.0, 1), (8.0, 10.0, 1), (32.0, 34.0, 1)]);
        let mut all = Metrics::default();
        all.add(&pred, &hq);
        assert_eq!(d.total().columns(), all.columns());
    }
}

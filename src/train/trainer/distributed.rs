//! Data-parallel training steps over the ranks of an MPI job.
//!
//! The global batch of a step is the one-process run's (same seed, same order); each
//! rank takes its contiguous share ([`Cluster::share`]). The loss is MODEL.md's loss
//! of the *whole* batch, not a mean of per-rank losses: its terms are means over
//! pixel sets of the whole batch and the berHu threshold is a maximum over it. So a
//! step runs in three parts:
//!
//! 1. each rank records its forward and the loss terms, submits, and downloads its
//!    berHu threshold and the size of each term's pixel set;
//! 2. one maximum (the threshold) and one sum (the three counts) over the ranks; each
//!    rank then records berHu with the batch's threshold and a total whose weights are
//!    its share of each pixel set (`n_rank / n_batch`; the regulariser, the same on every
//!    rank, divided among the ranks that have items), and its backward; so the sum of
//!    the ranks' gradients is the gradient of the whole batch's loss;
//! 3. the gradients (and the weighted loss terms) go into one flat buffer, summed over
//!    the ranks by **one** allreduce; every rank uploads the sum and records the same
//!    clipping and Adam step, so the weights stay identical on every rank.
//!
//! The result equals a one-process step but for the order of f32 sums.

use super::{StepReport, Trainer};
use crate::cluster::Cluster;
use crate::data::scene::Item;
use crate::error::Result;
use crate::model::{Batch, Output};
use crate::nn::{Parameter, PausedStep, Step};
use crate::ops::losses;
use crate::tensor::Tensor;
use crate::train::loss::{self, LossTerms, Targets, CONSISTENCY_WEIGHT, GRADIENT_WEIGHT, REGULARISER_WEIGHT};

/// This rank's step after part 1.
struct FirstPart<'c> {
    step: PausedStep<'c>,
    output: Output,
    targets: Targets,
    terms: LossTerms,
    /// berHu's c of this rank's share.
    threshold: f32,
    /// Pixels of the data, gradient and consistency terms in this rank's share.
    counts: [f64; 3],
    /// Seconds spent reading or rendering this rank's views.
    data_seconds: f64,
}

impl<'c> Trainer<'c> {
    pub(super) fn step_distributed(&mut self, cluster: &Cluster, items: &[Item]) -> Result<StepReport> {
        let started = std::time::Instant::now();
        let step = self.optimizer.step + 1;
        let mine = &items[cluster.share(items.len())];
        let ranks_with_items = cluster.size().min(items.len());

        let first = if mine.is_empty() { None } else { Some(self.first_part(mine)?) };
        let data_seconds = first.as_ref().map_or(0.0, |f| f.data_seconds);
        let mut threshold = [first.as_ref().map_or(0.0, |f| f.threshold)];
        cluster.max_f32(&mut threshold);
        let mut counts = first.as_ref().map_or([0.0; 3], |f| f.counts);
        cluster.sum_f64(&mut counts);

        let sizes: Vec<usize> = self.model.params.iter().map(|p| p.value.numel()).collect();
        let gradients: usize = sizes.iter().sum();
        // Gradients | one has-a-gradient flag per parameter | data, gradient, consistency
        // (each weighted by this rank's share of its pixel set) | the regulariser (rank 0).
        let mut flat = vec![0f32; gradients + sizes.len() + 4];
        if let Some(first) = first {
            self.second_part(first, threshold[0], counts, ranks_with_items, &sizes, &mut flat)?;
        }
        if !cluster.is_root() {
            // The regulariser is the same on every rank: rank 0's alone goes into the sum.
            flat[gradients + sizes.len() + 3] = 0.0;
        }
        let reduce_started = std::time::Instant::now();
        cluster.sum_f32(&mut flat);
        // `RUST_LOG=mvrefine=info`: the allreduce's share of the step (docs/cluster.md).
        log::info!("step {step}: allreduce of {} f32 in {:.2} ms, {:.2} ms into the step", flat.len(), reduce_started.elapsed().as_secs_f64() * 1e3, (reduce_started - started).as_secs_f64() * 1e3);

        // The summed gradients, uploaded; then the same clipping and Adam on every rank.
        let mut uploaded: Vec<(&Parameter, Tensor)> = Vec::new();
        let mut offset = 0;
        for (i, p) in self.model.params.iter().enumerate() {
            if flat[gradients + i] > 0.0 {
                uploaded.push((p, self.ctx.tensor_from_f32(p.value.dims(), &flat[offset..offset + sizes[i]])?));
            }
            offset += sizes[i];
        }
        let pairs: Vec<(&Parameter, &Tensor)> = uploaded.iter().map(|(p, t)| (*p, t)).collect();
        let mut rec = self.ctx.recorder()?;
        let clip = self.optimizer.record_step_on(&mut rec, &pairs)?;
        rec.submit()?;

        let tail = &flat[gradients + sizes.len()..];
        let (data, gradient, consistency, regulariser) = (tail[0], tail[1], tail[2], tail[3]);
        // The device's order of operations in the total (loss::weighted_total).
        let total = ((data + GRADIENT_WEIGHT * gradient) + CONSISTENCY_WEIGHT * consistency) + REGULARISER_WEIGHT * regulariser;
        self.report(step, total, [data, gradient, consistency, regulariser], clip.download_f32()?[0], started, data_seconds)
    }

    /// Part 1: this rank's forward and loss terms, submitted; its threshold and counts.
    fn first_part(&self, mine: &[Item]) -> Result<FirstPart<'c>> {
        let started = std::time::Instant::now();
        let data = self.train.load(self.ctx, mine)?;
        let data_seconds = started.elapsed().as_secs_f64();
        let batch = Batch::from_dataset(self.ctx, &data, mine.len())?;
        let targets = Targets::from_dataset(self.ctx, &data)?;
        let mut step = Step::training(self.ctx, &self.model.params)?;
        let output = self.model.forward(&mut step, &batch)?;
        let terms = loss::record_terms(&mut step, &self.model.params, &batch, &output, &targets, None)?;
        let step = step.pause()?;
        let (d, g, c) = (terms.data.stats.download_f32()?, terms.gradient.stats.download_f32()?, terms.consistency.stats.download_f32()?);
        Ok(FirstPart { step, output, targets, terms, threshold: d[0], counts: [f64::from(d[1]), f64::from(g[1]), f64::from(c[1])], data_seconds })
    }

    /// Part 2: berHu with the batch's threshold, the weighted total and its backward;
    /// the gradients and weighted terms into `flat`.
    fn second_part(&self, first: FirstPart<'c>, threshold: f32, batch_counts: [f64; 3], ranks_with_items: usize, sizes: &[usize], flat: &mut [f32]) -> Result<()> {
        let FirstPart { step, output, targets, terms, counts, .. } = first;
        let mut step = step.resume()?;
        let share = |i: usize| if batch_counts[i] > 0.0 { (counts[i] / batch_counts[i]) as f32 } else { 0.0 };
        let (data_share, gradient_share, consistency_share) = (share(0), share(1), share(2));
        let data = losses::berhu_var_with(&mut step.tape, &mut step.rec, &output.delta, &targets.delta, &targets.valid, Some(threshold))?;
        let weights = [data_share, GRADIENT_WEIGHT * gradient_share, CONSISTENCY_WEIGHT * consistency_share, REGULARISER_WEIGHT / ranks_with_items as f32];
        let parts = [data.loss.clone(), terms.gradient.loss.clone(), terms.consistency.loss.clone(), terms.regulariser.clone()];
        let parts = loss::weighted_total(&mut step, parts, weights)?;
        let grads = step.backward(&parts.total)?;
        let vars = self.model.params.iter().map(|p| step.param(&p.name)).collect::<Result<Vec<_>>>()?;
        step.submit()?;

        let gradients: usize = sizes.iter().sum();
        let mut offset = 0;
        for (i, var) in vars.iter().enumerate() {
            if let Some(g) = grads.get(var) {
                flat[offset..offset + sizes[i]].copy_from_slice(&g.download_f32()?);
                flat[gradients + i] = 1.0;
            }
            offset += sizes[i];
        }
        let scalar = |v: &crate::autograd::Var| -> Result<f32> { Ok(v.value().download_f32()?[0]) };
        let tail = &mut flat[gradients + sizes.len()..];
        tail[0] = data_share * scalar(&parts.data)?;
        tail[1] = gradient_share * scalar(&parts.gradient)?;
        tail[2] = consistency_share * scalar(&parts.consistency)?;
        tail[3] = scalar(&parts.regulariser)?;
        Ok(())
    }
}

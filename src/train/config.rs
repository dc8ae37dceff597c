//! A training run's configuration, `RUN/config.toml`: everything needed to repeat the
//! run (data, model, batch, steps, schedule, seed). Unknown keys are errors.

use super::optimizer::Schedule;
use crate::error::{shorten, Error, Result};
use crate::model::{Aggregation, ModelConfig, OutputInit, Preset, Transform};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// A `mvrefine render` dataset; batches come from its train split.
    pub data: PathBuf,
    /// Validation views: this dataset's validation split [default: `data`'s].
    pub val_data: Option<PathBuf>,
    pub preset: String,
    pub aggregation: String,
    pub transform: String,
    pub steps: u64,
    /// Locations per batch.
    pub locations: usize,
    /// Views per location.
    pub views: usize,
    /// Validate (and keep `best.safetensors`) every this many steps.
    pub val_every: u64,
    /// Write `last.safetensors` every this many steps.
    pub checkpoint_every: u64,
    /// Seed of the initialisation and of the data order.
    pub seed: u64,
    /// The final conv's initialisation: `zero` (the untrained model returns d_lq) or
    /// `default` (PyTorch's, like every other conv).
    #[serde(default = "zero_output")]
    pub output_init: String,
    /// Learning rate from `lr_start` to `lr_end` over `lr_steps`, then constant (MODEL.md).
    pub lr_start: f32,
    pub lr_end: f32,
    pub lr_steps: u64,
    /// Global gradient-norm clipping threshold.
    pub clip_norm: f32,
}

fn zero_output() -> String {
    "zero".into()
}

/// The most views one device trains on in a step (one rank's share of a batch).
pub const MAX_VIEWS_PER_RANK: usize = 64;

impl TrainConfig {
    /// MODEL.md's training for `data`: batches of 4 × 4, the schedule, clipping at 80.
    pub fn new(data: PathBuf, model: ModelConfig, steps: u64) -> TrainConfig {
        let schedule = Schedule::default();
        TrainConfig {
            data,
            val_data: None,
            preset: model.preset.name().into(),
            aggregation: model.aggregation.name().into(),
            transform: model.transform.name().into(),
            steps,
            locations: 4,
            views: 4,
            val_every: 100,
            checkpoint_every: 100,
            seed: 0,
            output_init: zero_output(),
            lr_start: schedule.start,
            lr_end: schedule.end,
            lr_steps: schedule.steps,
            clip_norm: 80.0,
        }
    }

    pub fn model(&self) -> Result<ModelConfig> {
        Ok(ModelConfig::new(self.preset.parse::<Preset>()?, self.aggregation.parse::<Aggregation>()?, self.transform.parse::<Transform>()?))
    }

    pub fn output_init(&self) -> Result<OutputInit> {
        self.output_init.parse()
    }

    pub fn schedule(&self) -> Schedule {
        Schedule { start: self.lr_start, end: self.lr_end, steps: self.lr_steps }
    }

    /// Checks every field; `what` names the source in messages.
    pub fn validate(&self, what: &str) -> Result<()> {
        self.validate_for(what, 1)
    }

    /// [`validate`](Self::validate) for a job of `ranks` data-parallel ranks: the cap of
    /// [`MAX_VIEWS_PER_RANK`] (one device's batch) applies to the largest rank's share.
    pub fn validate_for(&self, what: &str, ranks: usize) -> Result<()> {
        let bad = |field: &str, expected: &str, got: String| Err(Error::Invalid(format!("{what}: field `{field}`: expected {expected}, got {got}")));
        self.model().map_err(|e| Error::Invalid(format!("{what}: {e}")))?;
        self.output_init().map_err(|e| Error::Invalid(format!("{what}: field {e}")))?;
        if self.steps == 0 {
            return bad("steps", "at least 1", self.steps.to_string());
        }
        let largest_share = self.locations.div_ceil(ranks.max(1));
        if self.locations == 0 || self.views == 0 || largest_share.saturating_mul(self.views) > MAX_VIEWS_PER_RANK {
            let expected = if ranks > 1 { format!("1 to {MAX_VIEWS_PER_RANK} views a rank ({ranks} ranks share the locations)") } else { format!("1 to {MAX_VIEWS_PER_RANK} views in all") };
            return bad("locations × views", &expected, format!("{} × {}", self.locations, self.views));
        }
        if self.val_every == 0 || self.checkpoint_every == 0 {
            return bad("val_every / checkpoint_every", "at least 1", format!("{} / {}", self.val_every, self.checkpoint_every));
        }
        let finite = [self.lr_start, self.lr_end, self.clip_norm].iter().all(|v| v.is_finite() && *v >= 0.0);
        if !finite || self.clip_norm == 0.0 {
            return bad("lr_start, lr_end, clip_norm", "finite non-negative numbers (clip_norm > 0)", format!("{}, {}, {}", self.lr_start, self.lr_end, self.clip_norm));
        }
        Ok(())
    }

    pub fn load(path: &Path) -> Result<TrainConfig> {
        TrainConfig::load_for(path, 1)
    }

    /// [`load`](Self::load) for a job of `ranks` data-parallel ranks ([`validate_for`](Self::validate_for)).
    pub fn load_for(path: &Path, ranks: usize) -> Result<TrainConfig> {
        let text = crate::files::read_text(path, "training config")?;
        let config: TrainConfig = toml::from_str(&text).map_err(|e| Error::file(path, format!("not a training config: {}", shorten(e))))?;
        config.validate_for(&path.display().to_string(), ranks)?;
        Ok(config)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string(self).map_err(|e| Error::file(path, format!("cannot serialise: {e}")))?;
        crate::files::write_atomically(path, format!("# mvrefine training run: `mvrefine train --resume {}` continues it\n{text}", path.parent().unwrap_or(Path::new(".")).display()).as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_views_cap_applies_to_a_ranks_share() {
        let mut config = TrainConfig::new(PathBuf::from("views"), ModelConfig::new(Preset::Tiny, Aggregation::Attention, Transform::Fused), 10);
        (config.locations, config.views) = (64, 4);
        let err = config.validate("train").unwrap_err().to_string();
        assert!(err.contains("1 to 64 views in all"), "{err}");
        assert!(config.validate_for("train", 4).is_ok(), "16 locations of 4 views a rank");
        let err = config.validate_for("train", 3).unwrap_err().to_string();
        assert!(err.contains("views a rank (3 ranks"), "22 locations of 4 views on the largest rank: {err}");
    }
}

//! A training run's configuration, `RUN/config.toml`: everything needed to repeat the
//! run (data, model, batch, steps, schedule, seed). Unknown keys are errors.

use crate::nn::Schedule;
use crate::error::{bad_argument, shorten, Error, Result};
use crate::geometry::{Rig, Sampling};
use crate::model::{Aggregation, ModelConfig, OutputInit, Preset, Transform};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// A `mvrefine render` dataset; batches come from its train split (`None`: `scenes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<PathBuf>,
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
    /// Scene folders (as `mvrefine synth` writes them) whose views every batch renders
    /// on the fly, instead of `data` (crate::data::scene).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scenes: Vec<PathBuf>,
    /// The rig of the on-the-fly views [default: the preset's built-in rig].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rig: Option<Rig>,
    /// Spacing of the locations (the splits) and magnitudes of the perturbations of the
    /// on-the-fly views [default: `render`'s].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampling: Option<Sampling>,
}

fn zero_output() -> String {
    "zero".into()
}

/// The most views one device trains on in a step (one rank's share of a batch).
pub const MAX_VIEWS_PER_RANK: usize = 64;

impl TrainConfig {
    /// MODEL.md's training for `data`: batches of 4 × 4, the schedule, clipping at 80.
    pub fn new(data: PathBuf, model: ModelConfig, steps: u64) -> TrainConfig {
        TrainConfig { data: Some(data), ..TrainConfig::on_the_fly(Vec::new(), model, steps) }
    }

    /// [`new`](Self::new) with views rendered on the fly from `scenes` (the preset's
    /// built-in rig, `render`'s sampling).
    pub fn on_the_fly(scenes: Vec<PathBuf>, model: ModelConfig, steps: u64) -> TrainConfig {
        let schedule = Schedule::default();
        TrainConfig {
            data: None,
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
            scenes,
            rig: None,
            sampling: None,
        }
    }

    /// What the run trains on, as checkpoints name it: the dataset's or the scenes'
    /// folder names (never a path of the machine that made it).
    pub fn data_name(&self) -> String {
        let name = |p: &Path| p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned());
        match &self.data {
            Some(dir) => name(dir),
            None => self.scenes.iter().map(|d| name(d)).collect::<Vec<_>>().join(","),
        }
    }

    /// The rig of the on-the-fly views: the configured one, else the built-in rig of
    /// the preset's `height`×`width`.
    pub fn scene_rig(&self, height: usize, width: usize) -> Result<Rig> {
        match &self.rig {
            Some(rig) => Ok(rig.clone()),
            None => Rig::built_in(height, width).ok_or_else(|| Error::InvalidArgument(format!("train: no built-in rig of {height}×{width} views: pass --rig"))),
        }
    }

    /// The sampling of the on-the-fly views (`render`'s by default).
    pub fn scene_sampling(&self) -> Sampling {
        self.sampling.clone().unwrap_or_default()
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
        let bad = |field: &str, expected: &str, got: String| Err(bad_argument(format!("{what}: field `{field}`"), expected, got));
        self.model().map_err(|e| Error::InvalidArgument(format!("{what}: {e}")))?;
        if self.data.is_some() == !self.scenes.is_empty() {
            return bad("data / scenes", "a rendered dataset (`data`) or scene folders (`scenes`), one of the two", format!("{} and {} scenes", self.data.as_ref().map_or("no dataset".into(), |d| d.display().to_string()), self.scenes.len()));
        }
        if let Some(rig) = &self.rig {
            rig.validate().map_err(|m| Error::InvalidArgument(format!("{what}: field `rig`: {m}")))?;
        }
        if let Some(sampling) = &self.sampling {
            sampling.validate().map_err(|m| Error::InvalidArgument(format!("{what}: field `sampling`: {m}")))?;
        }
        self.output_init().map_err(|e| Error::InvalidArgument(format!("{what}: field {e}")))?;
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

    /// The config with `map` applied to its dataset and scene folders.
    fn with_folders(&self, map: impl Fn(&Path) -> PathBuf) -> TrainConfig {
        TrainConfig {
            data: self.data.as_deref().map(&map),
            val_data: self.val_data.as_deref().map(&map),
            scenes: self.scenes.iter().map(|p| map(p)).collect(),
            ..self.clone()
        }
    }

    pub fn load(path: &Path) -> Result<TrainConfig> {
        TrainConfig::load_for(path, 1)
    }

    /// [`load`](Self::load) for a job of `ranks` data-parallel ranks ([`validate_for`](Self::validate_for)).
    pub fn load_for(path: &Path, ranks: usize) -> Result<TrainConfig> {
        let text = crate::files::read_text(path, "training config")?;
        let config: TrainConfig = toml::from_str(&text).map_err(|e| Error::file(path, format!("not a training config: {}", shorten(e))))?;
        let run = path.parent().unwrap_or(Path::new("."));
        let resolve = |p: &Path| match p.is_relative() {
            true => std::fs::canonicalize(run.join(p)).unwrap_or_else(|_| run.join(p)),
            false => p.to_path_buf(),
        };
        let config = config.with_folders(resolve);
        config.validate_for(&path.display().to_string(), ranks)?;
        Ok(config)
    }

    /// Writes the config with its folders relative to the config's own folder (the
    /// run's), so that the file names no path of the machine that made it and the run
    /// folder moves with its data; [`load`](Self::load) resolves them against it.
    pub fn save(&self, path: &Path) -> Result<()> {
        let run = path.parent().unwrap_or(Path::new("."));
        let text = toml::to_string(&self.with_folders(|p| crate::files::relative_to(run, p))).map_err(|e| Error::file(path, format!("cannot serialise: {e}")))?;
        crate::files::write_atomically(path, format!("# mvrefine training run: `mvrefine train --resume DIR`, DIR this file's folder, continues it\n{text}").as_bytes())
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

    #[test]
    fn folders_are_saved_relative_to_the_run_and_loaded_against_it() {
        let root = std::env::temp_dir().join(format!("mvrefine-config-{}", std::process::id()));
        let (run, views) = (root.join("runs/a"), root.join("views"));
        std::fs::create_dir_all(&run).unwrap();
        let mut config = TrainConfig::new(views.clone(), ModelConfig::new(Preset::Tiny, Aggregation::None, Transform::Off), 10);
        config.val_data = Some(root.join("runs/a/val"));
        config.save(&run.join("config.toml")).unwrap();
        let text = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(text.contains("data = \"../../views\"") && text.contains("val_data = \"val\""), "{text}");
        assert!(!text.contains(&*root.to_string_lossy()), "no machine path: {text}");
        let loaded = TrainConfig::load(&run.join("config.toml")).unwrap();
        assert_eq!(loaded.data.as_deref(), Some(run.join("../../views").as_path()));
        assert_eq!(loaded.val_data, Some(run.join("val")));
        std::fs::create_dir(&views).unwrap();
        let loaded = TrainConfig::load(&run.join("config.toml")).unwrap();
        assert_eq!(loaded.data, Some(views.canonicalize().unwrap()), "an existing folder comes back canonical");
        // Configs written before name absolute folders: those load as they are.
        std::fs::write(run.join("config.toml"), text.replace("\"../../views\"", &format!("{:?}", views.display().to_string()))).unwrap();
        assert_eq!(TrainConfig::load(&run.join("config.toml")).unwrap().data, Some(views));
        std::fs::remove_dir_all(&root).unwrap();
    }
}

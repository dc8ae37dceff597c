//! Where a run's batches come from: a rendered dataset (`--data`: a fixed set of EXR
//! views, each epoch a seeded shuffle of its train items) or scenes rendered on the fly
//! (`--scene`: fresh poses and perturbations every step, [`crate::data::scene`]). Either
//! way the batch of a step is a pure function of the seed and the step.

use crate::data::dataset::{Batch, Dataset, Split, ViewEntry};
use crate::data::scene::{Item, Scenes};
use crate::error::{Error, Result};
use crate::vk::Context;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use std::path::Path;

pub enum TrainData {
    Rendered {
        set: Dataset,
        /// Items of the split (a location's first V views, every perturbation), in index order.
        items: Vec<Item>,
    },
    OnTheFly(Scenes),
}

fn index_error(set: &Dataset, message: String) -> Error {
    Error::file(&set.dir.join("index.json"), message)
}

/// The first `views` views of every item of `split` (perturbation 0 only if `first_only`).
fn items_of(set: &Dataset, split: Split, views: usize, first_only: bool) -> Result<Vec<Item>> {
    let mut out = Vec::new();
    for item in set.items(split).into_iter().filter(|g| !first_only || g[0].perturbation == 0) {
        if item.len() < views {
            return Err(index_error(set, format!("location {} has {} views, the run asks for {views} (field `views`)", item[0].location, item.len())));
        }
        out.push(Item { scene: 0, views: item[..views].iter().map(|v| (*v).clone()).collect() });
    }
    Ok(out)
}

impl TrainData {
    /// The train split of the dataset in `dir`, its items of `views` views; at least
    /// `locations` of them.
    pub fn rendered(dir: &Path, views: usize, locations: usize) -> Result<TrainData> {
        let set = Dataset::open(dir)?;
        let items = items_of(&set, Split::Train, views, false)?;
        if items.len() < locations {
            return Err(index_error(&set, format!("{} train items, fewer than a batch of {locations} locations", items.len())));
        }
        Ok(TrainData::Rendered { set, items })
    }

    /// The validation items: the unperturbed views of the validation split.
    pub fn validation_items(&self, views: usize) -> Result<Vec<Item>> {
        match self {
            TrainData::Rendered { set, .. } => items_of(set, Split::Validation, views, true),
            TrainData::OnTheFly(scenes) => scenes.validation_items(views),
        }
    }

    /// The views' height and width (`None`: a dataset without items of the split).
    pub fn image_size(&self, items: &[Item]) -> Option<(usize, usize)> {
        match self {
            TrainData::OnTheFly(scenes) => Some(scenes.image_size()),
            TrainData::Rendered { .. } => items.first().map(|item| (item.views[0].intrinsics.height as usize, item.views[0].intrinsics.width as usize)),
        }
    }

    /// Where `index.json` or the scenes are, for messages.
    pub fn source(&self) -> &Path {
        match self {
            TrainData::Rendered { set, .. } => &set.dir,
            TrainData::OnTheFly(scenes) => &scenes.scenes[0].dir,
        }
    }

    /// The `locations` items of the batch of step `step` (counting from 1) for `seed`.
    /// A rendered dataset's: positions (step−1)·B .. step·B of the endless sequence of
    /// seeded per-epoch shuffles of its train items.
    pub fn batch_items(&self, seed: u64, step: u64, locations: usize, views: usize) -> Vec<Item> {
        match self {
            TrainData::OnTheFly(scenes) => scenes.draw(seed, step, locations, views),
            TrainData::Rendered { items, .. } => {
                let len = items.len() as u64;
                let b = locations as u64;
                (0..b)
                    .map(|i| {
                        let position = (step - 1) * b + i;
                        let epoch = position / len;
                        let mut order: Vec<usize> = (0..items.len()).collect();
                        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15));
                        order.shuffle(&mut rng);
                        items[order[(position % len) as usize]].clone()
                    })
                    .collect()
            }
        }
    }

    /// The views of `items` as device tensors: read from the dataset's files, or rendered.
    pub fn load(&self, ctx: &Context, items: &[Item]) -> Result<Batch> {
        match self {
            TrainData::Rendered { set, .. } => set.load_batch(ctx, &items.iter().map(|item| item.views.iter().collect()).collect::<Vec<Vec<&ViewEntry>>>()),
            TrainData::OnTheFly(scenes) => scenes.render(ctx, items),
        }
    }
}

//! `mvrefine check-gradients`: the tape's gradient of a checkpoint's network on one
//! rendered location against central differences of the f64 reference
//! (mvrefine::dev::gradient_check; dev builds only).

use mvrefine::data::dataset::Split;
use mvrefine::dev::gradient_check;
use mvrefine::dev::harness::{lcg_uniform, Tolerance};
use mvrefine::model::Model;
use mvrefine::Error;
use std::path::Path;

pub fn check_gradients(weights: &Path, data: &Path, split: &str, location: usize, step: f64) -> mvrefine::Result<()> {
    let split: Split = match mvrefine::eval::parse_split(split)? {
        Some(s) => s,
        None => return Err(Error::InvalidArgument("--split: one of train, validation, test (one location of it is checked)".into())),
    };
    let ctx = super::device_context()?;
    let model = Model::load(&ctx, weights)?;
    let input = gradient_check::dataset_location(&ctx, data, split, location)?;
    let (ph, pw) = model.config.preset.image_size();
    if (input.height, input.width) != (ph, pw) {
        return Err(Error::file(data, format!("views of {}×{}, but the weights are of the {} preset, which runs at {ph}×{pw}", input.height, input.width, model.config.preset)));
    }
    // Fixed weights c in [−1, 1] per pixel: the same check on every run.
    let c = lcg_uniform(input.locations * input.views * input.height * input.width, 5);
    let check = gradient_check::check(&ctx, &model, &input, &c, &gradient_check::sampled_parameters(&model.config), step)?;
    let tol = Tolerance::NETWORK_GRADIENT;
    print!("{}", check.markdown(tol));
    let failures = check.failures(tol);
    if failures.is_empty() {
        println!("\nall {} within the {} tolerance ({} views of {}×{}, location {location} of the {split:?} split)", check.rows.len(), tol.name, input.views, input.height, input.width);
        Ok(())
    } else {
        Err(Error::Internal(format!("{} of {} gradients outside the {} tolerance: {}", failures.len(), check.rows.len(), tol.name, failures.iter().map(|r| r.name.as_str()).collect::<Vec<_>>().join(", "))))
    }
}

//! MOPO's dynamics ensemble trained on a dataset, into a folder every MOPO policy seed on that
//! dataset shares.

use std::path::Path;

use anyhow::Result;

use crate::algos::dynamics::{ActionInput, DynamicsConfig, Ensemble, Fit};
use crate::data::Dataset;
use crate::data::batch::TensorDataset;
use crate::envs::{ActionType, Registry};
use crate::printer::Printer;

/// Train the ensemble on `dataset` and publish it in `out` (whole or not at all).
pub fn train(dataset: &Path, config: &DynamicsConfig, seed: u64, out: &Path, printer: &Printer) -> Result<Fit> {
    if config.members < 1 || config.elites < 1 || config.elites > config.members || config.batch < 1 || !(config.lr > 0.0) {
        return Err(crate::input_error!("dynamics settings: members ≥ elites ≥ 1, batch ≥ 1 and lr > 0 are needed"));
    }
    crate::fsio::ensure_distinct(out, &[dataset])?;
    crate::fsio::ensure_replaceable(out, crate::fsio::DYNAMICS)?;
    let registry = Registry::load_default()?;
    let data = Dataset::load(dataset)?;
    let spec = registry.get(&data.manifest.env.id)?;
    let tensors = TensorDataset::new(&data.transitions);
    // Actions as the learners store them for the model: one-hot indices, or the continuous
    // learners' unit box (the same box `exid train` derives from this dataset).
    let (action, actions) = match spec.action_type {
        ActionType::Discrete => (ActionInput::Discrete(spec.actions.len() as i64), tensors.actions.shallow_clone()),
        ActionType::Continuous => {
            let env = crate::envs::Env::make(spec)?;
            let space = crate::jobs::train::continuous_space(&data.transitions, spec, env.action_space())?;
            let space = crate::algos::sac::Space::of(&space, spec.actions.len() as i64)?;
            (ActionInput::Continuous(spec.actions.len() as i64), space.to_unit(&tensors.actions))
        }
    };
    let mut model = Ensemble::new(spec.features.len() as i64, action, config, seed);
    printer.note(format!("training {} dynamics members on {} transitions of {}…", config.members, tensors.len, dataset.display()));
    let fit = model.fit(&tensors, &actions, seed)?;
    let record = super::records::DynamicsRecord {
        env: spec.id.clone(),
        dataset: dataset.to_path_buf(),
        dataset_key: data.manifest.key.clone(),
        config: config.clone(),
        action,
        seed,
        fit: fit.clone(),
        provenance: super::records::provenance(),
    };
    crate::fsio::publish_dir(out, crate::fsio::DYNAMICS, |staging| {
        model.save(&staging.join("dynamics.safetensors"))?;
        std::fs::write(staging.join("dynamics.json"), serde_json::to_string_pretty(&record)?)?;
        Ok(())
    })?;
    Ok(fit)
}

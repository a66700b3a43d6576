//! `exid dynamics`: MOPO's dynamics ensemble trained on a dataset, into a folder every MOPO
//! policy seed on that dataset shares.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;

use crate::algos::dynamics::{ActionInput, DynamicsConfig, Ensemble, Fit};
use crate::data::Dataset;
use crate::data::batch::TensorDataset;
use crate::envs::{ActionType, Registry};
use crate::printer::Printer;

#[derive(Debug, Args)]
pub struct DynamicsArgs {
    /// The dataset to model (the one MOPO will train on).
    #[arg(long)]
    pub dataset: PathBuf,
    /// The model folder to write (dynamics.json, dynamics.safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// A TOML file of model settings (members, elites, hidden, lr, batch, max_epochs, patience).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of initialisation, the holdout split and the minibatches.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: DynamicsArgs, printer: &Printer) -> Result<()> {
    let config: DynamicsConfig = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| crate::input_error!("{}: {e}", path.display()))?;
            toml::from_str(&text).map_err(|e| crate::input_error!("{}: {}", path.display(), e.to_string().trim_end()))?
        }
        None => DynamicsConfig::default(),
    };
    let fit = train(&args.dataset, &config, args.seed, &args.out, printer)?;
    printer.result(format!(
        "dynamics of {}: {} members trained {} epochs on {} transitions (holdout {}), elites {:?}, holdout error {}; saved in {}",
        crate::paths::shown(&args.dataset),
        config.members,
        fit.epochs,
        fit.train_rows,
        fit.holdout_rows,
        fit.elites,
        fit.holdout_mse.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(", "),
        args.out.display()
    ));
    Ok(())
}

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
            let space = crate::cli::train::continuous_space(&data.transitions, spec, env.action_space())?;
            let space = crate::algos::sac::Space::of(&space, spec.actions.len() as i64)?;
            (ActionInput::Continuous(spec.actions.len() as i64), space.to_unit(&tensors.actions))
        }
    };
    let mut model = Ensemble::new(spec.features.len() as i64, action, config, seed);
    printer.note(format!("training {} dynamics members on {} transitions of {}…", config.members, tensors.len, dataset.display()));
    let fit = model.fit(&tensors, &actions, seed)?;
    let record = serde_json::json!({
        "env": spec.id,
        "dataset": dataset,
        "dataset_key": data.manifest.key,
        "config": config,
        "action": action,
        "seed": seed,
        "fit": fit,
        "provenance": crate::provenance::Provenance::collect(),
    });
    crate::fsio::publish_dir(out, crate::fsio::DYNAMICS, |staging| {
        model.save(&staging.join("dynamics.safetensors"))?;
        std::fs::write(staging.join("dynamics.json"), serde_json::to_string_pretty(&record)?)?;
        Ok(())
    })?;
    Ok(fit)
}

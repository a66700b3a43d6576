//! `exid dynamics`: MOPO's dynamics ensemble trained on a dataset, into a folder every MOPO
//! policy seed on that dataset shares.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::algos::dynamics::DynamicsConfig;
use crate::jobs::dynamics::train;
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


//! `exid train`: one learner on one dataset, in a run folder (resumed if it exists).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::algos::Algo;
use crate::jobs::train::{TrainJob, execute_pack};
use crate::printer::Printer;
use crate::run::settings::{Protocol, SettingsFile};

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The algorithm.
    #[arg(long, value_enum)]
    pub algo: Algo,
    /// The (reduced) dataset to learn from.
    #[arg(long)]
    pub dataset: PathBuf,
    /// ExID: the teacher folder made by `exid teacher` (its rules give the coverage).
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// ExID: the rule file for coverage (default: the teacher's own).
    #[arg(long)]
    pub rules: Option<PathBuf>,
    /// MOPO: the dynamics model made by `exid dynamics` from this dataset.
    #[arg(long)]
    pub dynamics: Option<PathBuf>,
    /// A settings file: `[train]` and `[algo.NAME]` tables (see envs/*/settings/).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run seed: network initialisation, minibatches and the learner's own streams.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Several seeds at once (`--seeds 1,42,76`), one run folder each, OUT/seed-S, each what
    /// `--seed S --out OUT/seed-S` writes: the learners that stack (every discrete one, SAC,
    /// CQL-SAC, TD3+BC, A2PR, SCQ, CPED, ExID-SAC and MOPO) train them as one stacked learner (fair protocol), the others one after
    /// another.
    #[arg(long, value_delimiter = ',', conflicts_with = "seed")]
    pub seeds: Vec<u64>,
    /// Override [train] steps (fair protocol).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Override [train] episodes (interleaved protocol).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Override [train] protocol.
    #[arg(long, value_enum)]
    pub protocol: Option<ProtocolArg>,
    /// Also evaluate the "+DK" ensemble (these rules where they fire, the agent elsewhere) at
    /// every evaluation (fair protocol).
    #[arg(long)]
    pub with_rules: Option<PathBuf>,
    /// The run folder (resumed when it holds a checkpoint of the same run); with --seeds, the
    /// folder of the seeds' run folders.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ProtocolArg {
    Fair,
    Interleaved,
}

pub fn run(args: TrainArgs, printer: &Printer) -> Result<()> {
    crate::interrupt::install();
    let file = match &args.config {
        Some(path) => SettingsFile::load(path)?,
        None => SettingsFile::default(),
    };
    let path = args.config.clone().unwrap_or_default();
    let mut settings = file.train(&path)?;
    if let Some(steps) = args.steps {
        settings.steps = steps;
    }
    if let Some(episodes) = args.episodes {
        settings.episodes = episodes;
    }
    match args.protocol {
        Some(ProtocolArg::Fair) => settings.protocol = Protocol::Fair,
        Some(ProtocolArg::Interleaved) => settings.protocol = Protocol::Interleaved,
        None => {}
    }
    let seeds = match args.seeds.as_slice() {
        [] => vec![args.seed],
        seeds => {
            if let Some(seed) = seeds.iter().enumerate().find_map(|(i, seed)| seeds[..i].contains(seed).then_some(seed)) {
                return Err(crate::input_error!("--seeds names seed {seed} twice"));
            }
            seeds.to_vec()
        }
    };
    let algo_table = file.algo(args.algo.name(), &path)?;
    let config_source = args.config.as_ref().map_or("the algorithm's defaults".to_string(), |f| f.display().to_string());
    let jobs: Vec<TrainJob> = seeds
        .iter()
        .map(|&seed| TrainJob {
            algo: args.algo,
            dataset: args.dataset.clone(),
            teacher: args.teacher.clone(),
            dynamics: args.dynamics.clone(),
            rules: args.rules.clone(),
            with_rules: args.with_rules.clone(),
            settings: settings.clone(),
            algo_table: algo_table.clone(),
            config_source: config_source.clone(),
            seed,
            out: if args.seeds.is_empty() { args.out.clone() } else { args.out.join(format!("seed-{seed}")) },
        })
        .collect();
    let summaries = execute_pack(&jobs, printer)?;
    for (job, summary) in jobs.iter().zip(&summaries) {
        printer.result(format!(
            "{} on {} ({:?} protocol, seed {}): {}{}{}{} after {} gradient steps ({:.0} s); run in {}",
            job.algo.name(),
            crate::paths::shown(&job.dataset),
            summary.protocol,
            job.seed,
            summary.outcome(),
            summary.best.map(|(at, best)| format!(", best {best:.2} at {at}")).unwrap_or_default(),
            summary.with_rules.as_ref().map(|r| format!(", with rules {:.2} ± {:.2}", r.final_return, r.final_std)).unwrap_or_default(),
            if job.algo == Algo::Exid { format!(", {} teacher updates", summary.teacher_updates) } else { String::new() },
            summary.steps,
            summary.seconds,
            job.out.display()
        ));
    }
    Ok(())
}


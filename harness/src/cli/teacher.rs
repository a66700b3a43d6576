//! `exid teacher`: distil a rule file into a teacher network on a dataset's states.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::algos::teacher::{Labels, TeacherConfig};
use crate::jobs::teacher::train;
use crate::printer::Printer;

/// Train the ExID teacher: behaviour cloning of a rule file on the states of a dataset.
#[derive(Debug, Args)]
pub struct TeacherArgs {
    /// The rule file (the knowledge to distil).
    #[arg(long)]
    pub rules: PathBuf,
    /// The dataset whose states are the training inputs (the authors use a random-policy dataset).
    #[arg(long)]
    pub dataset: PathBuf,
    /// The teacher's folder (teacher.safetensors and teacher.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Which states are labelled: covered only (default) or, as the authors did, all states with
    /// random actions where no rule fires.
    #[arg(long, value_enum, default_value = "covered")]
    pub labels: Labels,
    /// Passes over the training states (the default is the authors').
    #[arg(long, default_value_t = TeacherConfig::default().epochs)]
    pub epochs: usize,
    /// Adam learning rate (the default is the authors').
    #[arg(long, default_value_t = TeacherConfig::default().lr)]
    pub lr: f64,
    /// Minibatch size (the default is the authors').
    #[arg(long, default_value_t = TeacherConfig::default().batch)]
    pub batch: i64,
    /// Seed of the weights, the epoch orders and the random labels.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Episodes to evaluate the teacher's own return on (0: skip).
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
}

pub fn run(args: TeacherArgs, printer: &Printer) -> Result<()> {
    let config = TeacherConfig { epochs: args.epochs, lr: args.lr, batch: args.batch, labels: args.labels, ..TeacherConfig::default() };
    let made = train(&args.rules, &args.dataset, &config, args.seed, args.episodes, &args.out, printer)?;
    printer.result(format!(
        "teacher for {} from {}: agrees with the rules on {:.1}% of {} covered states{}{}; saved in {}",
        made.env,
        args.rules.display(),
        100.0 * made.agreement.on_covered,
        made.agreement.covered_states,
        match (made.agreement.shown_tolerance(), made.agreement.mean_abs_error) {
            (Some(tolerance), Some(error)) => format!(" (tolerance {tolerance}; mean absolute error {error:.4})"),
            _ => String::new(),
        },
        made.evaluation.map(|e| format!("; return {:.2} ± {:.2} over {} episodes", e.mean_return, e.std_return, e.episodes.len())).unwrap_or_default(),
        args.out.display()
    ));
    Ok(())
}

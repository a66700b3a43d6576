//! `exid envs list` and `exid envs check`.

use anyhow::Result;
use clap::Subcommand;

use crate::envs::check::check;
use crate::envs::{Env, EnvError, Registry};
use crate::printer::Printer;

#[derive(Debug, Subcommand)]
pub enum EnvsCommand {
    /// List every registered environment: its id, spaces and feature names.
    List {
        /// Print JSON (one object per environment) instead of a table.
        #[arg(long)]
        json: bool,
        /// Build each environment to show its observation and action spaces (slower).
        #[arg(long)]
        spaces: bool,
    },
    /// Reset with a seed, step a seeded random policy, repeat on a fresh instance, and report
    /// whether the two runs are identical, with steps per second. Exits 1 if any differs.
    Check {
        /// Environment ids (all registered ones when none is given).
        ids: Vec<String>,
        /// Seed of the resets and of the random policy.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Steps per run (default: the family's `check_steps`).
        #[arg(long)]
        steps: Option<usize>,
    },
}

pub fn run(command: EnvsCommand, printer: &Printer) -> Result<()> {
    let registry = Registry::load_default()?;
    match command {
        EnvsCommand::List { json, spaces } => list(&registry, json, spaces, printer),
        EnvsCommand::Check { ids, seed, steps } => check_all(&registry, &ids, seed, steps, printer),
    }
}

fn list(registry: &Registry, json: bool, spaces: bool, printer: &Printer) -> Result<()> {
    for spec in registry.specs() {
        let (observation, action) = if spaces {
            let env = Env::make(spec).map_err(|e| report_env_error(e, printer))?;
            (format!("Box({})", env.observation_dim()), env.action_space().describe())
        } else {
            (format!("{} values", spec.features.len()), match spec.actions.len() {
                1 => "1 action".to_string(),
                n => format!("{n} actions"),
            })
        };
        if json {
            let record = serde_json::json!({
                "id": spec.id, "family": spec.family, "features": spec.features,
                "actions": spec.actions, "config": spec.config,
                "observation": observation, "action": action,
            });
            printer.result(record);
        } else {
            printer.result(format!("{:<44} {:<11} obs {:<10} act {}", spec.id, spec.family, observation, action));
            printer.result(format!("    features: {}", abbreviate(&spec.features)));
            printer.result(format!("    actions:  {}", spec.actions.join(", ")));
        }
    }
    Ok(())
}

fn check_all(registry: &Registry, ids: &[String], seed: u64, steps: Option<usize>, printer: &Printer) -> Result<()> {
    let specs = match ids {
        [] => registry.specs().collect::<Vec<_>>(),
        ids => ids.iter().map(|id| registry.get(id)).collect::<Result<Vec<_>, _>>()?,
    };
    let mut differing = Vec::new();
    printer.result(format!("{:<44} {:>7} {:>8} {:>12}  {}", "environment", "steps", "episodes", "steps/s", "deterministic"));
    for spec in specs {
        let steps = steps.unwrap_or(spec.check_steps);
        let report = check(spec, seed, steps).map_err(|e| report_env_error(e, printer))?;
        let verdict = if report.deterministic() { "yes" } else { "NO" };
        printer.result(format!(
            "{:<44} {:>7} {:>8} {:>12.0}  {verdict}",
            spec.id, steps, report.second.episodes, report.second.steps_per_second()
        ));
        printer.detail(format!("    digests {} / {}", &report.first.digest[..16], &report.second.digest[..16]));
        if !report.deterministic() {
            differing.push(spec.id.clone());
        }
    }
    if differing.is_empty() {
        Ok(())
    } else {
        anyhow::bail!("not deterministic under seed {seed}: {}", differing.join(", "))
    }
}

/// The traceback goes to the verbose log; the error itself carries the exception and message.
fn report_env_error(error: EnvError, printer: &Printer) -> anyhow::Error {
    if let crate::envs::Cause::Python(failure) = &error.cause
        && !failure.traceback.is_empty()
    {
        printer.detail(format!("Python traceback ({} {}):\n{}", error.env, error.call, failure.traceback.trim_end()));
    }
    error.into()
}

fn abbreviate(names: &[String]) -> String {
    const SHOWN: usize = 8;
    match names.len() {
        n if n <= SHOWN => names.join(", "),
        n => format!("{}, … {} (+{} more)", names[..SHOWN - 1].join(", "), names[n - 1], n - SHOWN),
    }
}

//! `exid rules check`: parse and resolve rule files against an environment.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use crate::envs::{EnvSpec, Registry};
use crate::knowledge::RuleSet;
use crate::printer::Printer;

#[derive(Debug, Subcommand)]
pub enum RulesCommand {
    /// Check a rule file against an environment's features and actions; with no file, check
    /// every shipped rule file (of --env, or of all environments).
    Check {
        /// The rule file.
        file: Option<PathBuf>,
        /// The environment the rules are written for.
        #[arg(long)]
        env: Option<String>,
    },
}

pub fn run(command: RulesCommand, printer: &Printer) -> Result<()> {
    let registry = Registry::load_default()?;
    match command {
        RulesCommand::Check { file: Some(file), env } => {
            let Some(env) = env else {
                return Err(crate::input_error!("--env is required with a rule file (which environment are the rules for?)"));
            };
            show(&RuleSet::load(&file, registry.get(&env)?)?, registry.get(&env)?, printer);
            Ok(())
        }
        RulesCommand::Check { file: None, env } => {
            let specs: Vec<&EnvSpec> = match &env {
                Some(id) => vec![registry.get(id)?],
                None => registry.specs().collect(),
            };
            // A file shared by many environments (30 simglucose patients) is checked against each
            // and shown once.
            let mut checked: Vec<(PathBuf, Vec<&str>)> = Vec::new();
            for spec in specs {
                for file in &spec.rules {
                    let rules = RuleSet::load(file, spec)?;
                    match checked.iter_mut().find(|(path, _)| path == file) {
                        Some((_, envs)) => envs.push(&spec.id),
                        None => {
                            show(&rules, spec, printer);
                            checked.push((file.clone(), vec![&spec.id]));
                        }
                    }
                }
            }
            for (file, envs) in checked.iter().filter(|(_, envs)| envs.len() > 1) {
                printer.result(format!("    {} also passes for {} more environments ({} … {})", file.display(), envs.len() - 1, envs[1], envs[envs.len() - 1]));
            }
            Ok(())
        }
    }
}

fn show(rules: &RuleSet, spec: &EnvSpec, printer: &Printer) {
    let program = &rules.program;
    let features: Vec<&str> = program.features_used.iter().map(|&i| spec.features[i].as_str()).collect();
    printer.result(format!(
        "ok  {} ({}): {} leaves, {} abstaining; reads {}",
        rules.path.display(),
        spec.id,
        program.leaves,
        program.abstaining_leaves,
        if features.is_empty() { "no features".to_string() } else { features.join(", ") }
    ));
    printer.detail(format!("    {}", rules.summary));
}

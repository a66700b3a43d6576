//! `exid rules check`: parse and resolve rule files against an environment.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use crate::envs::{EnvSpec, Registry};
use crate::knowledge::RuleSet;
use crate::printer::Printer;

#[derive(Debug, Subcommand)]
pub enum RulesCommand {
    /// Coverage of a rule file on a dataset: the share of states where a rule fires, and how often
    /// the rule agrees with the dataset's actions there.
    Coverage {
        file: PathBuf,
        /// The dataset folder.
        #[arg(long)]
        dataset: PathBuf,
    },
    /// Evaluate every shipped rule file alone in its environment (random actions where it
    /// abstains; for continuous actions also the patient's basal rate) and write a Markdown table.
    Report {
        /// Episodes per rule file.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        /// Evaluation seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The Markdown file to write.
        #[arg(long, default_value = "results/rules.md")]
        out: PathBuf,
    },
    /// A coverage map over two features (PNG): the dataset's states coloured by the action the
    /// rules prescribe, grey where they abstain.
    Plot {
        file: PathBuf,
        /// The dataset folder whose states are drawn.
        #[arg(long)]
        dataset: PathBuf,
        #[command(flatten)]
        axes: super::Axes,
    },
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
        RulesCommand::Coverage { file, dataset } => {
            let data = crate::data::Dataset::load(&dataset)?;
            let spec = registry.get(&data.manifest.env.id)?;
            let rules = RuleSet::load(&file, spec)?;
            let bounds = match spec.action_type {
                crate::envs::ActionType::Continuous => crate::envs::Env::make(spec)?.action_box(),
                crate::envs::ActionType::Discrete => None,
            };
            let coverage = crate::jobs::plots::coverage(&rules, &data.transitions, bounds.as_ref().map(|(low, high)| (low.as_slice(), high.as_slice())))?;
            let within = coverage.tolerance.as_deref().map_or(String::new(), |t| format!(" (within {} per action dimension)", crate::algos::teacher::shown_tolerance(t)));
            printer.result(format!(
                "{} on {}: covers {:.1}% of {} states; agrees with the dataset's actions on {} of the covered states{within}",
                file.display(),
                dataset.display(),
                100.0 * coverage.covered as f64 / coverage.states.max(1) as f64,
                coverage.states,
                coverage.agreement.map_or("-".to_string(), |a| format!("{:.1}%", 100.0 * a))
            ));
            Ok(())
        }
        RulesCommand::Report { episodes, seed, out } => report(&registry, episodes, seed, &out, printer),
        RulesCommand::Plot { file, dataset, axes } => {
            let data = crate::data::Dataset::load(&dataset)?;
            let spec = registry.get(&data.manifest.env.id)?;
            let rules = RuleSet::load(&file, spec)?;
            crate::jobs::plots::rules_map(&rules, spec, &data.transitions, &axes.x, &axes.y, &axes.out)?;
            printer.result(format!("wrote {}", axes.out.display()));
            Ok(())
        }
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
                printer.result(format!("    {} also passes for {} more environments ({} … {})", crate::paths::shown(file), envs.len() - 1, envs[1], envs[envs.len() - 1]));
            }
            Ok(())
        }
    }
}

/// One row per shipped rule file: its return alone, with its fallbacks. For a family that shares
/// one file across many environments (simglucose's 30 patients), its first environment.
fn report(registry: &Registry, episodes: usize, seed: u64, out: &std::path::Path, printer: &Printer) -> Result<()> {
    use crate::envs::{Action, Env, Space};
    use crate::eval::{EvalSettings, evaluate};
    use crate::knowledge::{Fallback, RulePolicy};
    if episodes == 0 {
        return Err(crate::input_error!("--episodes must be at least 1"));
    }
    let settings = EvalSettings { episodes, seed };
    let mut rows = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for spec in registry.specs() {
        for file in spec.rules.iter().filter(|f| seen.insert((*f).clone())) {
            let rules = RuleSet::load(file, spec)?;
            let mut env = Env::make(spec)?;
            let mut fallbacks = vec![("random".to_string(), Fallback::Random(env.action_space().clone(), crate::seed::rng(seed, "rules-report-fallback")))];
            if let (Space::Box { .. }, Ok(basal)) = (env.action_space(), env.attribute("basal_rate")) {
                fallbacks.push((format!("basal rate {basal:.4}"), Fallback::Fixed(Action::Continuous(vec![basal as f32]))));
            }
            for (name, fallback) in fallbacks {
                let mut policy = RulePolicy::new(rules.program.clone(), fallback);
                let result = evaluate(&mut env, &mut policy, &settings)?;
                printer.note(format!("{} {}: {:.2}", spec.id, crate::paths::shown(file), result.mean_return));
                rows.push(format!(
                    "| {} | `{}` | {name} | {:.2} ± {:.2} | {:.1}% |",
                    spec.id,
                    crate::paths::shown(file),
                    result.mean_return,
                    result.std_return,
                    100.0 * policy.coverage()
                ));
            }
        }
    }
    let provenance = crate::provenance::Provenance::collect();
    let text = [
        "# Rule-only returns\n\n".to_string(),
        "Each shipped rule file acting alone in its environment: the rule's action where it fires, the fallback elsewhere. ".to_string(),
        format!("{episodes} episodes per row with fixed reset seeds (evaluation seed {seed}); mean ± standard deviation over episodes; "),
        "the last column is the share of visited states where a rule fired. For comparison, the ExID authors report about −158 ".to_string(),
        "for MountainCar's rules with random fallback, and teacher-network returns of 40.9 (CartPole), 52.5 (LunarLander) and 0.38 (LavaGap).\n\n".to_string(),
        "| env | rules | where no rule fires | return | rules fired |\n|---|---|---|---|---|\n".to_string(),
        rows.join("\n"),
        "\n\n## Made by\n\n".to_string(),
        provenance.markdown(),
    ]
    .concat();
    crate::fsio::write_atomic(out, text.as_bytes())?;
    printer.result(text.trim_end());
    Ok(())
}

fn show(rules: &RuleSet, spec: &EnvSpec, printer: &Printer) {
    let program = &rules.program;
    let features: Vec<&str> = program.features_used.iter().map(|&i| spec.features[i].as_str()).collect();
    printer.result(format!(
        "ok  {} ({}): {} leaves, {} abstaining; reads {}",
        crate::paths::shown(&rules.path),
        spec.id,
        program.leaves,
        program.abstaining_leaves,
        if features.is_empty() { "no features".to_string() } else { features.join(", ") }
    ));
    printer.detail(format!("    {}", rules.summary));
}

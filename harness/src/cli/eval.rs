//! `exid eval`: a policy acting alone in an environment, on episodes with fixed seeds.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::envs::{Action, Env, EnvSpec, Policy, RandomPolicy, Registry, Space};
use crate::eval::{EvalSettings, evaluate};
use crate::fsio::write_atomic;
use crate::knowledge::{Fallback, RulePolicy, RuleSet};
use crate::printer::Printer;
use crate::provenance::Provenance;
use crate::{input_error, seed};

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The policy: `rules:FILE` (a rule file acting alone) or `random`.
    #[arg(long)]
    pub policy: String,
    /// The environment.
    #[arg(long)]
    pub env: String,
    /// Evaluation episodes (each with its own fixed reset seed).
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// Evaluation seed: fixes the episodes' reset seeds and any random action.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the rules abstain: `random`, an action name or index, or (continuous) comma-separated values.
    #[arg(long, default_value = "random")]
    pub fallback: String,
    /// Also write the report (with every episode) as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: EvalArgs, printer: &Printer) -> Result<()> {
    let registry = Registry::load_default()?;
    let spec = registry.get(&args.env)?;
    let mut env = Env::make(spec)?;
    let settings = EvalSettings { episodes: args.episodes, seed: args.seed };
    if args.episodes == 0 {
        return Err(input_error!("--episodes must be at least 1"));
    }
    let random = |purpose| RandomPolicy { space: env.action_space().clone(), rng: seed::rng(args.seed, purpose) };
    let (report, coverage) = if let Some(file) = args.policy.strip_prefix("rules:") {
        let rules = RuleSet::load(file.as_ref(), spec)?;
        let fallback = parse_fallback(&args.fallback, spec, env.action_space(), args.seed)?;
        let mut policy = RulePolicy::new(rules.program, fallback);
        let report = evaluate(&mut env, &mut policy, &settings)?;
        (report, Some(policy.coverage()))
    } else if args.policy == "random" {
        let mut policy = random("eval-random-policy");
        (evaluate(&mut env, &mut policy as &mut dyn Policy, &settings)?, None)
    } else {
        return Err(input_error!("unknown policy '{}' (expected rules:FILE or random)", args.policy));
    };
    printer.result(format!(
        "{} on {}: return {:.2} ± {:.2} over {} episodes (seed {}){}",
        args.policy,
        spec.id,
        report.mean_return,
        report.std_return,
        report.episodes.len(),
        args.seed,
        coverage.map(|c| format!("; rules fired on {:.1}% of visited states", 100.0 * c)).unwrap_or_default()
    ));
    if let Some(out) = &args.out {
        let record = serde_json::json!({
            "policy": args.policy, "env": spec.id, "fallback": args.fallback, "seed": args.seed,
            "report": report, "rule_coverage_of_visited_states": coverage, "provenance": Provenance::collect(),
        });
        write_atomic(out, serde_json::to_string_pretty(&record)?.as_bytes())?;
        printer.note(format!("wrote {}", out.display()));
    }
    Ok(())
}

fn parse_fallback(text: &str, spec: &EnvSpec, space: &Space, seed_value: u64) -> Result<Fallback> {
    if text == "random" {
        return Ok(Fallback::Random(space.clone(), seed::rng(seed_value, "eval-rule-fallback")));
    }
    match space {
        Space::Discrete { n } => {
            let index = spec.actions.iter().position(|a| a == text).or_else(|| text.parse::<usize>().ok().filter(|i| i < n));
            match index {
                Some(index) => Ok(Fallback::Fixed(Action::Discrete(index as i64))),
                None => Err(input_error!(
                    "--fallback '{text}' is not 'random' or an action of {} ({})",
                    spec.id,
                    spec.actions.iter().enumerate().map(|(i, a)| format!("{i} {a}")).collect::<Vec<_>>().join(", ")
                )),
            }
        }
        Space::Box { low, high } => {
            let values: Result<Vec<f32>, _> = text.split(',').map(|v| v.trim().parse::<f32>()).collect();
            match values {
                Ok(values) if values.len() == low.len() && values.iter().zip(low.iter().zip(high)).all(|(v, (l, h))| v >= l && v <= h) => {
                    Ok(Fallback::Fixed(Action::Continuous(values)))
                }
                _ => Err(input_error!(
                    "--fallback '{text}' is not 'random' or {} comma-separated values within the action bounds of {}",
                    low.len(),
                    spec.id
                )),
            }
        }
    }
}

//! `exid eval`: a policy acting alone in an environment, on episodes with fixed seeds.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::envs::{Action, Env, EnvSpec, Policy, RandomPolicy, Registry, Space};
use crate::eval::{EvalReport, EvalSettings, evaluate};
use crate::fsio::write_atomic;
use crate::knowledge::{Fallback, RulePolicy, RuleSet};
use crate::printer::Printer;
use crate::provenance::Provenance;
use crate::{input_error, seed};

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The policy: `rules:FILE` (a rule file acting alone), `random`, or `controller:KIND` (the
    /// environment's behaviour controller that made its `expert`, `noisy` or `random` data; simglucose).
    #[arg(long, required_unless_present = "run", conflicts_with = "run")]
    pub policy: Option<String>,
    /// A trained run folder: evaluate its agent (greedy, frozen).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// With --run: act by these rules wherever they fire, by the agent elsewhere ("+DK").
    #[arg(long, requires = "run")]
    pub with_rules: Option<PathBuf>,
    /// The environment (with --policy).
    #[arg(long, required_unless_present = "run")]
    pub env: Option<String>,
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
    if let Some(run) = &args.run {
        return run_agent(run, &args, printer);
    }
    let registry = Registry::load_default()?;
    let spec = registry.get(args.env.as_deref().expect("clap requires --env without --run"))?;
    let policy_name = args.policy.clone().expect("clap requires --policy without --run");
    let mut env = Env::make(spec)?;
    let settings = EvalSettings { episodes: args.episodes, seed: args.seed };
    if args.episodes == 0 {
        return Err(input_error!("--episodes must be at least 1"));
    }
    let random = |purpose| RandomPolicy { space: env.action_space().clone(), rng: seed::rng(args.seed, purpose) };
    let (report, coverage) = if let Some(file) = policy_name.strip_prefix("rules:") {
        let rules = RuleSet::load(file.as_ref(), spec)?;
        let fallback = parse_fallback(&args.fallback, spec, env.action_space(), args.seed)?;
        let mut policy = RulePolicy::new(rules.program, fallback);
        let report = evaluate(&mut env, &mut policy, &settings)?;
        (report, Some(policy.coverage()))
    } else if policy_name == "random" {
        let mut policy = random("eval-random-policy");
        (evaluate(&mut env, &mut policy as &mut dyn Policy, &settings)?, None)
    } else if let Some(kind) = policy_name.strip_prefix("controller:") {
        let mut policy = crate::collect::behaviour_controller(spec, &mut env, kind, seed::rng(args.seed, "eval-controller"))?;
        (evaluate(&mut env, &mut policy, &settings)?, None)
    } else {
        return Err(input_error!("unknown policy '{policy_name}' (expected rules:FILE, random or controller:KIND)"));
    };
    printer.result(format!(
        "{} on {}: return {:.2} ± {:.2} over {} episodes (seed {}){}{}",
        policy_name,
        spec.id,
        report.mean_return,
        report.std_return,
        report.episodes.len(),
        args.seed,
        in_range_text(spec, &report),
        coverage.map(|c| format!("; rules fired on {:.1}% of visited states", 100.0 * c)).unwrap_or_default()
    ));
    if let Some(out) = &args.out {
        let record = serde_json::json!({
            "policy": policy_name, "env": spec.id, "fallback": args.fallback, "seed": args.seed,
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

/// A trained agent, greedy and frozen, alone or with rules where they fire ("+DK").
fn run_agent(run: &std::path::Path, args: &EvalArgs, printer: &Printer) -> Result<()> {
    use crate::run::policy::{Greedy, WithKnowledge};
    let (learner, spec) = crate::jobs::train::restore(run)?;
    let mut env = Env::make(&spec)?;
    let settings = EvalSettings { episodes: args.episodes, seed: args.seed };
    if args.episodes == 0 {
        return Err(input_error!("--episodes must be at least 1"));
    }
    let (label, report, ruled) = match &args.with_rules {
        Some(file) => {
            let rules = RuleSet::load(file, &spec)?;
            let mut policy = WithKnowledge { rules: &rules.program, agent: Greedy { learner: learner.as_ref() }, seen: 0, ruled: 0 };
            let report = evaluate(&mut env, &mut policy, &settings)?;
            (format!("{} + rules {}", run.display(), crate::paths::shown(file)), report, Some(policy.ruled as f64 / policy.seen.max(1) as f64))
        }
        None => {
            let report = evaluate(&mut env, &mut Greedy { learner: learner.as_ref() }, &settings)?;
            (run.display().to_string(), report, None)
        }
    };
    printer.result(format!(
        "{label} on {}: return {:.2} ± {:.2} over {} episodes (seed {}){}{}",
        spec.id,
        report.mean_return,
        report.std_return,
        report.episodes.len(),
        args.seed,
        in_range_text(&spec, &report),
        ruled.map(|r| format!("; rules acted on {:.1}% of visited states", 100.0 * r)).unwrap_or_default()
    ));
    if let Some(out) = &args.out {
        let record = serde_json::json!({ "run": run, "with_rules": args.with_rules, "env": spec.id, "seed": args.seed, "report": report, "rules_share": ruled, "provenance": Provenance::collect() });
        write_atomic(out, serde_json::to_string_pretty(&record)?.as_bytes())?;
    }
    Ok(())
}

/// "; time in range 71.2%" where the environment defines an in-range measure.
fn in_range_text(spec: &EnvSpec, report: &EvalReport) -> String {
    match (&spec.in_range, report.mean_in_range) {
        (Some(measure), Some(share)) => format!("; {} {:.1}%", measure.name, 100.0 * share),
        _ => String::new(),
    }
}

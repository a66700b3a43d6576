//! `exid collect`: behaviour policies make the five dataset kinds of one run, written as dataset
//! folders with manifests, metrics and checksums. The same recipe and seed reuse what is on disk.
//!
//! Kinds (Schweighofer et al. 2022, in their meaning; ExID's code swaps the names of `replay` and
//! `expert`, which omission specs note where it matters):
//! - `replay`: every transition the online DQN saw while training (discrete envs only);
//! - `expert`: the final greedy policy; `noisy`: the final policy with ε = 0.2;
//! - `random`: a uniform random policy; `mixed`: 80% of `random` followed by 20% of `expert`.
//!
//! For simglucose and Sales Promotion the behaviour is a fixed controller family (see `controller`):
//! no learning agent, so no `replay` kind.

pub mod controller;
pub mod online_dqn;

use std::path::PathBuf;

use anyhow::Result;
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::data::metrics::{self, Grid};
use crate::data::reduce::describe;
use crate::data::{self, EnvRecord, FORMAT, Manifest, Transitions};
use crate::envs::{Env, EnvSpec, Policy, RandomPolicy};
use crate::printer::Printer;
use crate::{input_error, seed};

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Replay,
    Expert,
    Noisy,
    Random,
    Mixed,
}

impl Kind {
    pub const ALL: [Kind; 5] = [Kind::Replay, Kind::Expert, Kind::Noisy, Kind::Random, Kind::Mixed];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Replay => "replay",
            Kind::Expert => "expert",
            Kind::Noisy => "noisy",
            Kind::Random => "random",
            Kind::Mixed => "mixed",
        }
    }
}

/// ε of the `noisy` kind and the random share of `mixed` (Schweighofer et al.).
pub const NOISY_EPSILON: f64 = 0.2;
pub const MIXED_RANDOM_SHARE: f64 = 0.8;

#[derive(Debug, Clone)]
pub struct Settings {
    pub env: String,
    pub out: PathBuf,
    /// Transitions per kind (and DQN training steps); default from the registry.
    pub steps: Option<usize>,
    pub seed: u64,
    /// Kinds to write; empty: every kind the behaviour provides.
    pub kinds: Vec<Kind>,
}

#[derive(Debug)]
pub struct Collected {
    pub kind: Kind,
    pub dir: PathBuf,
    pub cached: bool,
    pub manifest: Manifest,
}

#[derive(Debug, Clone, Serialize)]
#[serde(tag = "policy", rename_all = "kebab-case")]
enum Recipe {
    OnlineDqn { config: online_dqn::Config, noisy_epsilon: f64, mixed_random_share: f64 },
    BasalController { basal_rate: f32, noise_sigma: f64, mixed_random_share: f64 },
    ReactivationHeuristic { noisy_share: f64, mixed_random_share: f64 },
}

/// The registry's behaviour of `spec`: its name, and the fixed controller it is (None: the online DQN).
fn behaviour_of(spec: &EnvSpec) -> Result<(&str, Option<controller::Behaviour>)> {
    let behaviour = spec.collect.behaviour.as_deref().unwrap_or("online-dqn");
    let fixed = controller::Behaviour::named(behaviour);
    if behaviour != "online-dqn" && fixed.is_none() {
        return Err(input_error!("{}: unknown behaviour '{behaviour}' in the registry (expected online-dqn, basal-controller or reactivation-heuristic)", spec.id));
    }
    Ok((behaviour, fixed))
}

/// The kinds one behaviour run of `spec` makes: all five for the online DQN, all but `replay`
/// for a fixed controller (it learns nothing, so it has no replay buffer).
pub fn kinds_made(spec: &EnvSpec) -> Result<Vec<Kind>> {
    Ok(match behaviour_of(spec)?.1 {
        Some(_) => Kind::ALL.into_iter().filter(|k| *k != Kind::Replay).collect(),
        None => Kind::ALL.to_vec(),
    })
}

pub fn collect(registry: &crate::envs::Registry, settings: &Settings, printer: &Printer) -> Result<Vec<Collected>> {
    let spec = registry.get(&settings.env)?;
    let steps = settings.steps.or(spec.collect.steps).unwrap_or(100_000);
    if steps < 10 {
        return Err(input_error!("--steps {steps} is too few: at least 10 transitions per kind"));
    }
    let (behaviour, fixed) = behaviour_of(spec)?;
    let kinds = if settings.kinds.is_empty() { kinds_made(spec)? } else { settings.kinds.clone() };
    if fixed.is_some() && kinds.contains(&Kind::Replay) {
        return Err(input_error!("{}: the {behaviour} behaviour learns nothing, so there is no `replay` kind (expected expert, noisy, random or mixed)", spec.id));
    }
    let mut env = Env::make(spec)?;
    let recipe = match fixed {
        None => Recipe::OnlineDqn {
            config: online_dqn::Config::new(steps, spec.collect.gamma.unwrap_or(0.99)),
            noisy_epsilon: NOISY_EPSILON,
            mixed_random_share: MIXED_RANDOM_SHARE,
        },
        Some(controller::Behaviour::BasalController) => Recipe::BasalController {
            basal_rate: env.attribute("basal_rate")? as f32,
            noise_sigma: controller::BasalController::NOISE_SIGMA,
            mixed_random_share: MIXED_RANDOM_SHARE,
        },
        Some(controller::Behaviour::Reactivation) => {
            Recipe::ReactivationHeuristic { noisy_share: controller::Reactivation::NOISY_SHARE, mixed_random_share: MIXED_RANDOM_SHARE }
        }
    };
    let packages = crate::python::package_versions(crate::provenance::SIMULATOR_PACKAGES)?;
    let recipe_json = serde_json::json!({ "recipe": recipe, "steps": steps, "seed": settings.seed, "env": EnvRecord::of(spec), "packages": packages, "format": FORMAT });
    let key = |kind: Kind| hex::encode(Sha256::new().chain_update(recipe_json.to_string()).chain_update(kind.name()).finalize());
    let dir = |kind: Kind| settings.out.join(kind.name());

    if let Some(cached) = cached(&kinds, &dir, &key) {
        return Ok(cached);
    }
    let generated = generate(&mut env, spec, &recipe, steps, settings.seed, printer)?;
    let all: Vec<&Transitions> = generated.iter().map(|(_, t)| t).collect();
    let grid = Grid::spanning(&all, Grid::DEFAULT_BINS);
    let find = |kind: Kind| generated.iter().find(|(k, _)| *k == kind).map(|(_, t)| t);
    // SACo's reference: the run's replay data (Schweighofer et al.); without one, the kind with
    // the most distinct state-action cells.
    let (reference_name, reference_count) = match find(Kind::Replay) {
        Some(replay) => ("replay", metrics::unique_state_actions(replay, &grid)),
        None => ("most-covering kind of the run", all.iter().map(|t| metrics::unique_state_actions(t, &grid)).max().unwrap_or(1)),
    };
    let random_return = find(Kind::Random).map(|t| metrics::returns(t).mean);
    let expert_return = find(Kind::Expert).map(|t| metrics::returns(t).mean);
    let provenance = serde_json::to_value(crate::provenance::Provenance::collect())?;

    let behaviour_record: data::BehaviourRecord = serde_json::from_value(serde_json::to_value(&recipe)?)?;
    let mut written = Vec::new();
    for &kind in &kinds {
        let transitions = find(kind).expect("every requested kind was generated");
        let mut metrics = describe(transitions, &grid, reference_count, reference_name);
        if let (Some(random), Some(expert)) = (random_return, expert_return) {
            metrics.tq = metrics::trajectory_quality(metrics.returns.mean, random, expert);
            metrics.tq_reference = Some(metrics::TqReference { expert, random });
        }
        let manifest = Manifest {
            format: FORMAT.to_string(),
            key: key(kind),
            env: EnvRecord::of(spec),
            origin: data::Origin::Collected(data::Collection { behaviour: behaviour_record.clone(), kind: kind.name().to_string(), seed: settings.seed, steps }),
            counts: data::Counts { transitions: 0, episodes: 0 },
            files: Default::default(),
            metrics,
            parent: None,
            provenance: provenance.clone(),
        };
        let manifest = data::write(&dir(kind), transitions, manifest)?;
        written.push(Collected { kind, dir: dir(kind), cached: false, manifest });
    }
    Ok(written)
}

/// Every requested kind already on disk with the same recipe key and intact files.
fn cached(kinds: &[Kind], dir: &dyn Fn(Kind) -> PathBuf, key: &dyn Fn(Kind) -> String) -> Option<Vec<Collected>> {
    kinds
        .iter()
        .map(|&kind| {
            let folder = dir(kind);
            let manifest = data::read_manifest(&folder).ok().filter(|m| m.key == key(kind))?;
            data::verify_files(&folder, &manifest).ok()?;
            Some(Collected { kind, dir: folder, cached: true, manifest })
        })
        .collect()
}

fn generate(env: &mut Env, spec: &EnvSpec, recipe: &Recipe, steps: usize, run_seed: u64, printer: &Printer) -> Result<Vec<(Kind, Transitions)>> {
    let reset_seed = |kind: Kind| seed::derive(run_seed, &format!("collect-{}-env", kind.name()));
    let run = |kind: Kind, policy: &mut dyn Policy, env: &mut Env| -> Result<Transitions> {
        let bar = printer.progress(steps as u64, &format!("{} {}", spec.id, kind.name()));
        let data = online_dqn::collect(env, policy, steps, reset_seed(kind), |_| bar.inc(1))?;
        bar.finish_and_clear();
        Ok(data)
    };
    let mut random = RandomPolicy { space: env.action_space().clone(), rng: seed::rng(run_seed, "collect-random-actions") };
    let mut kinds = Vec::new();
    match recipe {
        Recipe::OnlineDqn { config, noisy_epsilon, .. } => {
            let bar = printer.progress(steps as u64, &format!("{} training", spec.id));
            let (mut policy, replay) = online_dqn::train(env, config, run_seed, |_| bar.inc(1))?;
            bar.finish_and_clear();
            kinds.push((Kind::Replay, replay));
            kinds.push((Kind::Expert, run(Kind::Expert, &mut policy, env)?));
            policy.epsilon = *noisy_epsilon;
            policy.rng = seed::rng(run_seed, "collect-noisy-exploration");
            kinds.push((Kind::Noisy, run(Kind::Noisy, &mut policy, env)?));
        }
        Recipe::BasalController { .. } | Recipe::ReactivationHeuristic { .. } => {
            let make = |variant, purpose| match recipe {
                Recipe::BasalController { basal_rate, .. } => {
                    controller::Controller::Basal(controller::BasalController { basal: *basal_rate, variant, rng: seed::rng(run_seed, purpose) })
                }
                _ => controller::Controller::Reactivation(controller::Reactivation { variant, rng: seed::rng(run_seed, purpose) }),
            };
            kinds.push((Kind::Expert, run(Kind::Expert, &mut make(controller::Variant::Expert, "collect-expert"), env)?));
            kinds.push((Kind::Noisy, run(Kind::Noisy, &mut make(controller::Variant::Noisy, "collect-noisy"), env)?));
            let mut controller_random = make(controller::Variant::Random, "collect-random-actions");
            kinds.push((Kind::Random, run(Kind::Random, &mut controller_random, env)?));
        }
    }
    if !kinds.iter().any(|(k, _)| *k == Kind::Random) {
        kinds.push((Kind::Random, run(Kind::Random, &mut random, env)?));
    }
    let mixed = {
        let random = &kinds.iter().find(|(k, _)| *k == Kind::Random).expect("generated above").1;
        let expert = &kinds.iter().find(|(k, _)| *k == Kind::Expert).expect("generated above").1;
        let random_rows = (steps as f64 * MIXED_RANDOM_SHARE).round() as usize;
        Transitions::concat(&[&head(random, random_rows), &head(expert, steps - random_rows)])
    };
    kinds.push((Kind::Mixed, mixed));
    Ok(kinds)
}

/// The fixed controller variant that makes `kind` data, where the environment's behaviour is one
/// (simglucose's basal controller, Sales Promotion's reactivation heuristic); None for a learned
/// behaviour and for `replay` or `mixed` data, which no single controller makes.
pub fn controller_variant(spec: &EnvSpec, kind: Kind) -> Option<controller::Variant> {
    spec.collect.behaviour.as_deref().and_then(controller::Behaviour::named)?;
    match kind {
        Kind::Expert => Some(controller::Variant::Expert),
        Kind::Noisy => Some(controller::Variant::Noisy),
        Kind::Random => Some(controller::Variant::Random),
        Kind::Replay | Kind::Mixed => None,
    }
}

/// The behaviour controller that makes an environment's `expert`, `noisy` or `random` data, to
/// evaluate it on the same episodes as the learners (`exid eval --policy controller:KIND`).
pub fn behaviour_controller(spec: &EnvSpec, env: &mut Env, kind: &str, rng: rand_pcg::Pcg64) -> Result<controller::Controller> {
    let behaviour = spec.collect.behaviour.as_deref().unwrap_or("online-dqn");
    let Some(fixed) = controller::Behaviour::named(behaviour) else {
        return Err(input_error!(
            "{}: its behaviour is {behaviour}, not a fixed controller (controller:KIND evaluates simglucose's basal-controller and Sales Promotion's reactivation-heuristic)",
            spec.id
        ));
    };
    let variant = Kind::ALL
        .into_iter()
        .find(|k| k.name() == kind)
        .and_then(|k| controller_variant(spec, k))
        .ok_or_else(|| input_error!("unknown controller kind '{kind}' (expected expert, noisy or random)"))?;
    Ok(match fixed {
        controller::Behaviour::BasalController => {
            controller::Controller::Basal(controller::BasalController { basal: env.attribute("basal_rate")? as f32, variant, rng })
        }
        controller::Behaviour::Reactivation => controller::Controller::Reactivation(controller::Reactivation { variant, rng }),
    })
}

/// The first `rows` transitions; the cut episode's last row is marked truncated.
fn head(t: &Transitions, rows: usize) -> Transitions {
    let mut part = t.select(&(0..rows).collect::<Vec<_>>());
    part.parent_index = None;
    if let Some(last) = part.truncated.last_mut() {
        *last = *last || !part.terminated[rows - 1];
    }
    part
}

pub fn describe_collected(collected: &[Collected]) -> Vec<String> {
    collected
        .iter()
        .map(|c| {
            let m = &c.manifest.metrics;
            format!(
                "{:<7} {} {:>7} transitions {:>5} episodes  return {:>9.2}  SACo {:.3}  TQ {}{}",
                c.kind.name(),
                c.dir.display(),
                c.manifest.counts.transitions,
                c.manifest.counts.episodes,
                m.returns.mean,
                m.saco,
                m.tq.map_or("-".to_string(), |v| format!("{v:.3}")),
                if c.cached { "  (cached)" } else { "" }
            )
        })
        .collect()
}

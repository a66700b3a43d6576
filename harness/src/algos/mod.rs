//! Learners, one file per algorithm (config with sourced defaults, networks, losses as small pure
//! functions named after the paper's terms, update, action), and the ExID teacher.
//!
//! Every learner draws its randomness (initial weights, REM's mixtures, MC-dropout masks) from
//! seeded streams of its own, and exposes its whole state (networks, targets, optimizer moments,
//! streams) for checkpoints, so a resumed run continues bit for bit.

pub mod a2pr;
pub mod action_vae;
pub mod bc;
pub mod bcq;
pub mod bve;
pub mod cql;
pub mod cped;
pub mod cql_sac;
pub mod crr;
pub mod dqn;
pub mod dynamics;
pub mod exid;
pub mod exid_sac;
pub mod gate;
pub mod mce;
pub mod mopo;
pub mod pack;
pub mod qrdqn;
pub mod rem;
pub mod sac;
pub mod scq;
pub mod td3bc;
pub mod teacher;

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tch::{Tensor, nn};

use crate::data::batch::Batch;
use crate::input_error;

/// Where training stands, for schedules counted in units (ExID's warm start and teacher checks):
/// a unit is an evaluation episode in the authors' interleaved protocol and a fixed number of
/// gradient steps in the fair one.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
pub struct Progress {
    pub step: u64,
    pub unit: u64,
    pub step_in_unit: u64,
}

/// One gradient step's statistics, as scalar tensors (read at log intervals, not every step).
pub type Stats = Vec<(&'static str, Tensor)>;

/// A statistic a learner did not compute on this step (TD3's actor terms between its delayed
/// updates): an empty tensor, left out of the interval's mean.
pub fn unmeasured() -> Tensor {
    Tensor::zeros([0], (tch::Kind::Float, tch::Device::Cpu))
}

pub trait Learner {
    /// One gradient step on a minibatch.
    fn update(&mut self, batch: &Batch, progress: Progress) -> Stats;
    /// Scores whose argmax is the greedy action, [B, |A|] (Q-values, or logits for BC); for a
    /// continuous learner, its critic's value of its own action, [B, 1].
    fn action_scores(&self, states: &Tensor) -> Tensor;
    /// The action to take: i64 [B] (discrete: the greedy action) or f32 [B, dims] in the
    /// environment's units (continuous: the actor's deterministic action).
    fn act(&self, states: &Tensor) -> Tensor {
        crate::nets::greedy(&self.action_scores(states))
    }
    /// Networks, targets and optimizer moments, by name.
    fn state(&self) -> Vec<(String, Tensor)>;
    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()>;
    /// The learner's own random streams (serialisable). Learners without any keep the default;
    /// the shared tester catches one that forgets a stream (its restored copy diverges).
    fn streams(&self) -> serde_json::Value {
        serde_json::json!({})
    }
    fn load_streams(&mut self, _streams: &serde_json::Value) -> Result<()> {
        Ok(())
    }
    /// Events worth a log line (ExID's teacher updates) since the last call.
    fn take_events(&mut self) -> Vec<serde_json::Value> {
        Vec::new()
    }
    /// Counts a run reports in final.json (ExID: teacher updates, steps that applied its
    /// regulariser, MC-dropout checks); part of the learner's checkpointed state.
    fn counters(&self) -> Vec<(&'static str, u64)> {
        Vec::new()
    }
}

/// A network's variables under `prefix.` (for a checkpoint).
pub fn store_state(prefix: &str, store: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut variables: Vec<(String, Tensor)> = store.variables().into_iter().map(|(name, t)| (format!("{prefix}.{name}"), t)).collect();
    variables.sort_by(|a, b| a.0.cmp(&b.0));
    variables
}

/// Copy saved variables under `prefix.` back into `store`; every variable must be there.
pub fn load_store(prefix: &str, store: &mut nn::VarStore, state: &BTreeMap<String, Tensor>) -> Result<()> {
    let mut variables = store.variables();
    for (name, variable) in variables.iter_mut() {
        let key = format!("{prefix}.{name}");
        let saved = state.get(&key).with_context(|| format!("the checkpoint lacks {key}"))?;
        anyhow::ensure!(saved.size() == variable.size(), "checkpoint {key} has shape {:?}, expected {:?}", saved.size(), variable.size());
        tch::no_grad(|| variable.copy_(saved));
    }
    Ok(())
}

pub fn optimizer_state(prefix: &str, adam: &crate::nets::adam::Adam) -> Vec<(String, Tensor)> {
    adam.state().into_iter().map(|(name, t)| (format!("{prefix}.{name}"), t)).collect()
}

pub fn load_optimizer(prefix: &str, adam: &mut crate::nets::adam::Adam, state: &BTreeMap<String, Tensor>) -> Result<()> {
    let own: BTreeMap<String, Tensor> =
        state.iter().filter_map(|(k, t)| k.strip_prefix(&format!("{prefix}.")).map(|rest| (rest.to_string(), t.shallow_clone()))).collect();
    adam.load_state(&own).with_context(|| format!("restoring optimizer {prefix}"))
}

/// A trained network's checkpoint: its variables under `prefix.`, its Adam moments under
/// `prefix.adam.`.
pub fn trained_state(prefix: &str, store: &nn::VarStore, adam: &crate::nets::adam::Adam) -> Vec<(String, Tensor)> {
    let mut state = store_state(prefix, store);
    state.extend(optimizer_state(&format!("{prefix}.adam"), adam));
    state
}

/// Restore what [`trained_state`] saved.
pub fn load_trained(prefix: &str, store: &mut nn::VarStore, adam: &mut crate::nets::adam::Adam, state: &BTreeMap<String, Tensor>) -> Result<()> {
    load_store(prefix, store, state)?;
    load_optimizer(&format!("{prefix}.adam"), adam, state)
}

/// A counter as a checkpoint entry.
pub fn count_state(name: &str, count: u64) -> (String, Tensor) {
    (name.to_string(), Tensor::from(count as i64))
}

/// The counter saved under `name`.
pub fn load_count(name: &str, state: &BTreeMap<String, Tensor>) -> Result<u64> {
    let saved = state.get(name).with_context(|| format!("the checkpoint lacks {name}"))?;
    Ok(i64::try_from(saved)? as u64)
}

/// `Learner::state` and `load_state` of a learner whose whole checkpoint is the
/// [`dqn::QCritic`] in `self.critic`, saved under `critic.` (DQN, CQL, BVE, MCE, QR-DQN, REM);
/// with `scores`, also `action_scores`: the critic's Q-values (all of those but QR-DQN and REM).
macro_rules! checkpoint_is_the_critic {
    (scores) => {
        fn action_scores(&self, states: &tch::Tensor) -> tch::Tensor {
            self.critic.q(states)
        }

        $crate::algos::checkpoint_is_the_critic!();
    };
    () => {
        fn state(&self) -> Vec<(String, tch::Tensor)> {
            self.critic.state("critic")
        }

        fn load_state(&mut self, state: &std::collections::BTreeMap<String, tch::Tensor>) -> anyhow::Result<()> {
            self.critic.load_state("critic", state)
        }
    };
}
pub(crate) use checkpoint_is_the_critic;

/// `Learner::action_scores` and `act` of a continuous learner that acts as the actor-critic it is
/// built on, at `self.PATH` (TD3's for TD3+BC, A2PR and CPED; SAC's for CQL-SAC, SCQ and ExID-SAC).
macro_rules! acts_through {
    ($($part:ident).+) => {
        fn action_scores(&self, states: &tch::Tensor) -> tch::Tensor {
            self.$($part).+.action_scores(states)
        }

        fn act(&self, states: &tch::Tensor) -> tch::Tensor {
            self.$($part).+.act(states)
        }
    };
}
pub(crate) use acts_through;

/// `Learner::streams` and `load_streams` of a learner whose one random stream is the target
/// noise of the TD3 scaffold at `self.td3` (TD3+BC and CPED; A2PR adds its VAE's latent noise).
macro_rules! streams_are_td3s_noise {
    () => {
        fn streams(&self) -> serde_json::Value {
            self.td3.noise.json()
        }

        fn load_streams(&mut self, streams: &serde_json::Value) -> anyhow::Result<()> {
            self.td3.noise.load(streams)
        }
    };
}
pub(crate) use streams_are_td3s_noise;

/// The algorithms `exid train --algo` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    Dqn,
    Bc,
    Cql,
    Bcq,
    QrDqn,
    Rem,
    /// Critic-Regularized Regression (Wang et al. 2020).
    Crr,
    /// Behaviour value estimation with a ranking regulariser (Gulcehre et al. 2021).
    Bve,
    /// Monte-Carlo estimation of the behaviour's Q (Schweighofer et al. 2022).
    Mce,
    Exid,
    Sac,
    CqlSac,
    #[value(name = "td3-bc")]
    #[serde(rename = "td3-bc")]
    Td3Bc,
    /// Advantage-guided policy regularisation (Liu et al. 2024), on TD3+BC.
    A2pr,
    /// Strategically conservative Q-learning (Shimizu et al. 2024), on SAC.
    Scq,
    /// Policy optimisation under an explicit behaviour density (Zhang et al. 2023), on TD3.
    Cped,
    ExidSac,
    /// Model-based, for discrete (Double DQN inside the model) and continuous (SAC) actions.
    Mopo,
}

impl Algo {
    /// Whether the algorithm acts in a continuous action space.
    pub fn is_continuous(self) -> bool {
        matches!(self, Algo::Sac | Algo::CqlSac | Algo::Td3Bc | Algo::A2pr | Algo::Scq | Algo::Cped | Algo::ExidSac)
    }

    /// Whether the seeds of a cell can train as one stacked learner ([`build_pack`]); the others
    /// train their seeds one after another.
    pub fn stacks(self) -> bool {
        matches!(self, Algo::Dqn | Algo::Bc | Algo::Cql | Algo::Bcq | Algo::QrDqn | Algo::Rem | Algo::Crr | Algo::Bve | Algo::Mce | Algo::Exid | Algo::Sac | Algo::CqlSac | Algo::Td3Bc | Algo::A2pr | Algo::Scq | Algo::Cped | Algo::ExidSac | Algo::Mopo)
    }

    /// Whether the algorithm learns with a teacher distilled from rules (ExID and ExID-SAC).
    pub fn needs_teacher(self) -> bool {
        matches!(self, Algo::Exid | Algo::ExidSac)
    }

    /// Whether the algorithm learns from the behaviour's own next actions or returns-to-go, which
    /// a reduced dataset reads from its parent (BVE, MCE).
    pub fn needs_behaviour(self) -> bool {
        matches!(self, Algo::Bve | Algo::Mce)
    }

    /// Whether the algorithm can learn in an environment with continuous (or discrete) actions.
    pub fn fits(self, continuous: bool) -> bool {
        self == Algo::Mopo || self.is_continuous() == continuous
    }

    pub fn name(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::CqlSac => "cql-sac",
            Algo::Td3Bc => "td3-bc",
            Algo::A2pr => "a2pr",
            Algo::Scq => "scq",
            Algo::Cped => "cped",
            Algo::ExidSac => "exid-sac",
            Algo::Mopo => "mopo",
            Algo::Dqn => "dqn",
            Algo::Bc => "bc",
            Algo::Cql => "cql",
            Algo::Bcq => "bcq",
            Algo::QrDqn => "qr-dqn",
            Algo::Rem => "rem",
            Algo::Crr => "crr",
            Algo::Bve => "bve",
            Algo::Mce => "mce",
            Algo::Exid => "exid",
        }
    }
}

/// What a learner is built from: sizes, the seed, its config table and (ExID) its knowledge.
pub struct Spec {
    pub observation_dim: i64,
    pub actions: i64,
    pub seed: u64,
    /// The algorithm's settings (unknown fields are refused); empty means every default.
    pub config: toml::Table,
    pub knowledge: Option<exid::Knowledge>,
    /// Continuous actions: their bounds, and the dataset's observation statistics.
    pub continuous: Option<ContinuousSpace>,
    /// MOPO's trained dynamics ensemble (made by `exid dynamics`).
    pub dynamics: Option<dynamics::Ensemble>,
    /// The behaviour's episodes behind the training data (BVE's next actions, MCE's returns);
    /// None for the other learners and for a learner rebuilt only to act.
    pub behaviour: Option<crate::data::behaviour::BehaviourEpisodes>,
}

/// What the continuous learners need besides sizes: the action box their tanh outputs map onto,
/// and the dataset's per-feature mean and standard deviation (inputs are standardised, so that
/// raw readings such as glucose in mg/dL do not saturate the networks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContinuousSpace {
    pub low: Vec<f32>,
    pub high: Vec<f32>,
    pub observation_mean: Vec<f32>,
    pub observation_std: Vec<f32>,
}

/// Parse `table` as config `C`, naming the algorithm and the field on error; values out of their
/// range (see [`check_values`]) are refused too. The table is laid over `C::default()` written
/// out, so a base config nested flat (`#[serde(flatten)]`, CQL-SAC's SAC) takes the defaults of
/// the config that embeds it, not its own.
pub fn parse_config<C: serde::de::DeserializeOwned + Serialize + Default>(algo: Algo, table: &toml::Table) -> Result<C> {
    let at = format!("[algo.{}]", algo.name());
    check_values(table, &at)?;
    let mut full = toml::Table::try_from(C::default())?;
    lay_over(&mut full, table);
    let config = C::deserialize(toml::Value::Table(full)).map_err(|e| input_error!("{at}: {}", e.to_string().trim_end()))?;
    refuse_unknown(table, &serde_json::to_value(&config)?, &at)?;
    Ok(config)
}

/// `table`'s values in place of `base`'s, nested tables merged key by key.
fn lay_over(base: &mut toml::Table, table: &toml::Table) {
    for (key, value) in table {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(inner)), toml::Value::Table(nested)) => lay_over(inner, nested),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

/// Refuse a key of `table` that the parsed config does not write back: a config that embeds
/// another flat (`#[serde(flatten)]`, ExID's critic) cannot have serde deny unknown fields.
fn refuse_unknown(table: &toml::Table, written: &serde_json::Value, at: &str) -> Result<()> {
    let Some(fields) = written.as_object() else { return Ok(()) };
    for (key, value) in table {
        match (fields.get(key), value) {
            (None, _) => return Err(input_error!("{at}: {}", crate::error::unknown_name("field", key, fields.keys().map(String::as_str)))),
            (Some(inner), toml::Value::Table(nested)) => refuse_unknown(nested, inner, &format!("{at}.{key}"))?,
            _ => {}
        }
    }
    Ok(())
}

impl Algo {
    pub fn all() -> &'static [Algo] {
        <Algo as clap::ValueEnum>::value_variants()
    }

    /// The algorithm named `name` as settings files and specs write it (`cql-sac`).
    pub fn named(name: &str) -> Option<Algo> {
        Algo::all().iter().copied().find(|algo| algo.name() == name)
    }
}

/// Check `table` as `algo`'s settings without building a learner: unknown fields, wrong types
/// and values out of range are refused. Returns the whole config, defaults filled in.
pub fn check_config(algo: Algo, table: &toml::Table) -> Result<serde_json::Value> {
    fn typed<C: serde::de::DeserializeOwned + Serialize + Default>(algo: Algo, table: &toml::Table) -> Result<serde_json::Value> {
        Ok(serde_json::to_value(parse_config::<C>(algo, table)?)?)
    }
    match algo {
        Algo::Dqn => typed::<dqn::DqnConfig>(algo, table),
        Algo::Bc => typed::<bc::BcConfig>(algo, table),
        Algo::Cql => typed::<cql::CqlConfig>(algo, table),
        Algo::Bcq => typed::<bcq::BcqConfig>(algo, table),
        Algo::QrDqn => typed::<qrdqn::QrDqnConfig>(algo, table),
        Algo::Rem => typed::<rem::RemConfig>(algo, table),
        Algo::Crr => typed::<crr::CrrConfig>(algo, table),
        Algo::Bve => typed::<bve::BveConfig>(algo, table),
        Algo::Mce => typed::<mce::MceConfig>(algo, table),
        Algo::Exid => typed::<exid::ExidConfig>(algo, table),
        Algo::Sac => typed::<sac::SacConfig>(algo, table),
        Algo::CqlSac => typed::<cql_sac::CqlSacConfig>(algo, table),
        Algo::Td3Bc => typed::<td3bc::Td3BcConfig>(algo, table),
        Algo::A2pr => typed::<a2pr::A2prConfig>(algo, table),
        Algo::Scq => typed::<scq::ScqConfig>(algo, table),
        Algo::Cped => typed::<cped::CpedConfig>(algo, table),
        Algo::ExidSac => typed::<exid_sac::ExidSacConfig>(algo, table),
        Algo::Mopo => typed::<mopo::MopoConfig>(algo, table),
    }
}

/// The ranges that settings values must lie in, by field name (the same name means the same
/// thing in every learner): rates positive, discounts and probabilities in [0, 1], weights not
/// negative, counts at least 1, and every number finite. Nested tables (MOPO's learner) too.
pub fn check_values(table: &toml::Table, at: &str) -> Result<()> {
    for (key, value) in table {
        let field = format!("{at} {key}");
        match value {
            toml::Value::Table(inner) => check_values(inner, &format!("{at}.{key}"))?,
            toml::Value::Array(items) => {
                for item in items {
                    if let Some(v) = number(item) {
                        check_number(key, v, &field, true)?;
                    }
                }
            }
            other => {
                if let Some(v) = number(other) {
                    check_number(key, v, &field, false)?;
                }
            }
        }
    }
    Ok(())
}

fn number(value: &toml::Value) -> Option<f64> {
    match value {
        toml::Value::Float(v) => Some(*v),
        toml::Value::Integer(v) => Some(*v as f64),
        _ => None,
    }
}

fn check_number(key: &str, value: f64, field: &str, in_array: bool) -> Result<()> {
    let out_of = |range: &str| Err(input_error!("{field} = {value} is out of range: expected {range}"));
    if !value.is_finite() {
        return out_of("a finite number");
    }
    let count = in_array && (key == "hidden" || key == "vae_hidden" || key == "flow_hidden")
        || matches!(key, "batch" | "epochs" | "max_epochs" | "members" | "elites" | "heads" | "quantiles" | "mc_passes" | "target_every" | "policy_delay" | "update_every" | "cql_samples" | "patience" | "samples" | "flow_layers");
    match key {
        _ if key == "lr" || key.ends_with("_lr") || key == "kappa" || key == "initial_alpha" || key == "teacher_clip" || key == "beta" => {
            if value <= 0.0 {
                return out_of("a number above 0");
            }
        }
        "gamma" | "polyak" | "real_ratio" | "threshold" | "epsilon" => {
            if !(0.0..=1.0).contains(&value) {
                return out_of("a number in [0, 1]");
            }
        }
        "tau" => {
            if !(value > 0.0 && value <= 1.0) {
                return out_of("a number in (0, 1]");
            }
        }
        "dropout" => {
            if !(0.0..1.0).contains(&value) {
                return out_of("a number in [0, 1)");
            }
        }
        "alpha" | "cql_alpha" | "lambda" | "penalty" | "regularizer_factor" | "policy_noise" | "noise_clip" | "horizon" | "ranking" | "margin" | "mask" | "vae_weight" | "ood_penalty" | "density_weight" => {
            if value < 0.0 {
                return out_of("a number of at least 0");
            }
        }
        _ if count => {
            if value < 1.0 {
                return out_of("a count of at least 1");
            }
        }
        _ => {}
    }
    Ok(())
}

pub fn build(algo: Algo, spec: Spec) -> Result<(Box<dyn Learner>, serde_json::Value)> {
    fn boxed<L: Learner + 'static, C: Serialize>(learner: L, config: &C) -> Result<(Box<dyn Learner>, serde_json::Value)> {
        Ok((Box::new(learner), serde_json::to_value(config)?))
    }
    match algo {
        Algo::Dqn => {
            let config: dqn::DqnConfig = parse_config(algo, &spec.config)?;
            boxed(dqn::Dqn::new(&spec, &config), &config)
        }
        Algo::Bc => {
            let config: bc::BcConfig = parse_config(algo, &spec.config)?;
            boxed(bc::Bc::new(&spec, &config), &config)
        }
        Algo::Cql => {
            let config: cql::CqlConfig = parse_config(algo, &spec.config)?;
            boxed(cql::Cql::new(&spec, &config), &config)
        }
        Algo::Bcq => {
            let config: bcq::BcqConfig = parse_config(algo, &spec.config)?;
            boxed(bcq::Bcq::new(&spec, &config), &config)
        }
        Algo::QrDqn => {
            let config: qrdqn::QrDqnConfig = parse_config(algo, &spec.config)?;
            boxed(qrdqn::QrDqn::new(&spec, &config), &config)
        }
        Algo::Rem => {
            let config: rem::RemConfig = parse_config(algo, &spec.config)?;
            boxed(rem::Rem::new(&spec, &config), &config)
        }
        Algo::Crr => {
            let config: crr::CrrConfig = parse_config(algo, &spec.config)?;
            boxed(crr::Crr::new(&spec, &config), &config)
        }
        Algo::Bve => {
            let config: bve::BveConfig = parse_config(algo, &spec.config)?;
            boxed(bve::Bve::new(&spec, &config), &config)
        }
        Algo::Mce => {
            let config: mce::MceConfig = parse_config(algo, &spec.config)?;
            boxed(mce::Mce::new(&spec, &config), &config)
        }
        Algo::Exid => {
            let config: exid::ExidConfig = parse_config(algo, &spec.config)?;
            let learner = exid::Exid::new(spec, &config)?;
            boxed(learner, &config)
        }
        Algo::Sac => {
            let config: sac::SacConfig = parse_config(algo, &spec.config)?;
            boxed(sac::Sac::new(&spec, &config)?, &config)
        }
        Algo::CqlSac => {
            let config: cql_sac::CqlSacConfig = parse_config(algo, &spec.config)?;
            boxed(cql_sac::CqlSac::new(&spec, &config)?, &config)
        }
        Algo::Td3Bc => {
            let config: td3bc::Td3BcConfig = parse_config(algo, &spec.config)?;
            boxed(td3bc::Td3Bc::new(&spec, &config)?, &config)
        }
        Algo::A2pr => {
            let config: a2pr::A2prConfig = parse_config(algo, &spec.config)?;
            boxed(a2pr::A2pr::new(&spec, &config)?, &config)
        }
        Algo::Scq => {
            let config: scq::ScqConfig = parse_config(algo, &spec.config)?;
            boxed(scq::Scq::new(&spec, &config)?, &config)
        }
        Algo::Cped => {
            let config: cped::CpedConfig = parse_config(algo, &spec.config)?;
            boxed(cped::Cped::new(&spec, &config)?, &config)
        }
        Algo::ExidSac => {
            let config: exid_sac::ExidSacConfig = parse_config(algo, &spec.config)?;
            let learner = exid_sac::ExidSac::new(spec, &config)?;
            boxed(learner, &config)
        }
        Algo::Mopo => {
            let config: mopo::MopoConfig = parse_config(algo, &spec.config)?;
            let learner = mopo::Mopo::new(spec, &config)?;
            boxed(learner, &config)
        }
    }
}

/// The learners of `specs` (one per seed, alike but for the seed) as one stacked pack, when
/// `algo` stacks (see [`Algo::stacks`]); None otherwise: those seeds train one after another.
pub fn build_pack(algo: Algo, specs: Vec<Spec>) -> Result<Option<Box<dyn pack::Pack>>> {
    /// The pack of `new`'s learner for every seed, under the cell's one config.
    fn stacked<C, L>(algo: Algo, specs: &[Spec], new: impl Fn(&Spec, &C) -> Result<L>) -> Result<Option<Box<dyn pack::Pack>>>
    where
        C: serde::de::DeserializeOwned + Serialize + Default,
        L: pack::Stack + 'static,
        L::Stacked: 'static,
    {
        let config: C = parse_config(algo, &specs.first().context("a pack needs at least one seed")?.config)?;
        Ok(Some(Box::new(pack::Stacked::new(specs.iter().map(|spec| new(spec, &config)).collect::<Result<_>>()?)?)))
    }
    if algo == Algo::Exid {
        // Each seed's learner takes its own teacher out of its spec.
        let config: exid::ExidConfig = parse_config(algo, &specs.first().context("a pack needs at least one seed")?.config)?;
        let members = specs.into_iter().map(|spec| exid::Exid::new(spec, &config)).collect::<Result<Vec<_>>>()?;
        return Ok(Some(Box::new(exid::ExidPack::new(members)?)));
    }
    if algo == Algo::ExidSac {
        let config: exid_sac::ExidSacConfig = parse_config(algo, &specs.first().context("a pack needs at least one seed")?.config)?;
        let members = specs.into_iter().map(|spec| exid_sac::ExidSac::new(spec, &config)).collect::<Result<Vec<_>>>()?;
        return Ok(Some(Box::new(exid_sac::ExidSacPack::new(members)?)));
    }
    if algo == Algo::Mopo {
        // Each seed's learner takes the dynamics model out of its spec.
        let config: mopo::MopoConfig = parse_config(algo, &specs.first().context("a pack needs at least one seed")?.config)?;
        let members = specs.into_iter().map(|spec| mopo::Mopo::new(spec, &config)).collect::<Result<Vec<_>>>()?;
        return Ok(Some(Box::new(mopo::MopoPack::new(members)?)));
    }
    let specs = specs.as_slice();
    match algo {
        Algo::Dqn => stacked(algo, specs, |spec, config| Ok(dqn::Dqn::new(spec, config))),
        Algo::Bc => stacked(algo, specs, |spec, config| Ok(bc::Bc::new(spec, config))),
        Algo::Cql => stacked(algo, specs, |spec, config| Ok(cql::Cql::new(spec, config))),
        Algo::Bcq => stacked(algo, specs, |spec, config| Ok(bcq::Bcq::new(spec, config))),
        Algo::QrDqn => stacked(algo, specs, |spec, config| Ok(qrdqn::QrDqn::new(spec, config))),
        Algo::Rem => stacked(algo, specs, |spec, config| Ok(rem::Rem::new(spec, config))),
        Algo::Crr => stacked(algo, specs, |spec, config| Ok(crr::Crr::new(spec, config))),
        Algo::Bve => stacked(algo, specs, |spec, config| Ok(bve::Bve::new(spec, config))),
        Algo::Mce => stacked(algo, specs, |spec, config| Ok(mce::Mce::new(spec, config))),
        Algo::Sac => stacked(algo, specs, sac::Sac::new),
        Algo::CqlSac => stacked(algo, specs, cql_sac::CqlSac::new),
        Algo::Td3Bc => stacked(algo, specs, td3bc::Td3Bc::new),
        Algo::A2pr => stacked(algo, specs, a2pr::A2pr::new),
        Algo::Scq => stacked(algo, specs, scq::Scq::new),
        Algo::Cped => stacked(algo, specs, cped::Cped::new),
        _ => Ok(None),
    }
}

/// A pcg64 stream as a JSON string (its 128-bit state does not fit a JSON number), and back.
pub fn stream_json(rng: &rand_pcg::Pcg64) -> serde_json::Value {
    serde_json::Value::String(serde_json::to_string(rng).expect("a Pcg64 serialises"))
}

pub fn stream_from(value: &serde_json::Value, name: &str) -> Result<rand_pcg::Pcg64> {
    let text = value[name].as_str().with_context(|| format!("the checkpoint lacks the random stream '{name}'"))?;
    serde_json::from_str(text).with_context(|| format!("the checkpoint's random stream '{name}'"))
}

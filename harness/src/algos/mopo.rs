//! MOPO (Yu et al. 2020, "MOPO: Model-based Offline Policy Optimization"), for continuous actions
//! (SAC inside the model, as the paper) and for discrete ones (Double DQN inside the model; no
//! public library has a discrete MOPO).
//!
//! The dynamics ensemble (see `dynamics`, made by `exid dynamics` and shared by every policy seed)
//! generates branched rollouts: every `rollout_every` gradient steps, `rollout_starts` states
//! drawn from the dataset are rolled `horizon` steps under the current policy (SAC: a sample of
//! π; DQN: ε-greedy), each step by a random elite, the next state sampled from its Gaussian. Model
//! transitions carry the uncertainty-penalised reward
//!   r̃ = r̂ − λ·u(s, a),   u = max over elites of ‖σ(s, a)‖₂,
//! and enter a FIFO buffer of `buffer_rollouts` rollout phases. Each gradient step trains the base
//! learner on a minibatch of which `real_ratio` is real data and the rest model data.
//! With horizon 0 (or before any model data exists) the minibatch is the real one as given, so
//! MOPO with h = 0 is its base learner bit for bit (tested).
//!
//! Settings: h 5, λ 1.0, real ratio 0.05 (the paper's defaults for its benchmarks); the paper tunes
//! h ∈ {1, 5} and λ ∈ {0.5, 1, 5} per task, as the sweep's grid does.

use std::collections::BTreeMap;

use anyhow::Result;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use super::dqn::{Dqn, DqnConfig};
use super::dynamics::Ensemble;
use super::pack::{self, Pack, Stack};
use super::sac::{Sac, SacConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MopoConfig {
    /// Rollout horizon h. Default 5 (Yu et al.).
    pub horizon: i64,
    /// Uncertainty penalty λ. Default 1.0 (Yu et al.).
    pub penalty: f64,
    /// Share of real transitions in each minibatch. Default 0.05 (Yu et al.).
    pub real_ratio: f64,
    /// Gradient steps between rollout phases. Default 250 (MBPO's per-epoch rollouts, scaled).
    pub rollout_every: u64,
    /// Dataset states rolled out per phase. Default 5,000.
    pub rollout_starts: i64,
    /// Rollout phases the model buffer holds. Default 5.
    pub buffer_rollouts: i64,
    /// ε of the discrete base's rollout policy. Default 0.1.
    pub epsilon: f64,
    /// The discrete base (Double DQN) and the continuous base (SAC).
    pub dqn: DqnConfig,
    pub sac: SacConfig,
}

impl Default for MopoConfig {
    fn default() -> Self {
        MopoConfig {
            horizon: 5,
            penalty: 1.0,
            real_ratio: 0.05,
            rollout_every: 250,
            rollout_starts: 5000,
            buffer_rollouts: 5,
            epsilon: 0.1,
            dqn: DqnConfig::default(),
            sac: SacConfig::default(),
        }
    }
}

enum Base {
    Discrete { learner: Box<Dqn>, actions: i64 },
    Continuous(Box<Sac>),
}

/// Model transitions, as tensors (actions as the base stores them: i64, or environment units).
struct ModelBuffer {
    observations: Tensor,
    actions: Tensor,
    rewards: Tensor,
    next_observations: Tensor,
    terminated: Tensor,
}

impl ModelBuffer {
    fn len(&self) -> i64 {
        self.observations.size()[0]
    }
}

pub struct Mopo {
    base: Base,
    model: Ensemble,
    buffer: Option<ModelBuffer>,
    rollouts: rand_pcg::Pcg64,
    config: MopoConfig,
    /// Statistics of the last rollout phase, reported with every step's.
    last_penalty: f64,
    last_model_reward: f64,
}

impl Mopo {
    pub fn new(mut spec: Spec, config: &MopoConfig) -> Result<Mopo> {
        let model = spec.dynamics.take().ok_or_else(|| crate::input_error!("mopo needs a dynamics model (--dynamics DIR, made by `exid dynamics`)"))?;
        let base = match spec.continuous {
            Some(_) => Base::Continuous(Box::new(Sac::new(&spec, &config.sac)?)),
            None => Base::Discrete { learner: Box::new(Dqn::new(&spec, &config.dqn)), actions: spec.actions },
        };
        Ok(Mopo {
            base,
            model,
            buffer: None,
            rollouts: crate::seed::rng(spec.seed, "mopo-rollouts"),
            config: config.clone(),
            last_penalty: 0.0,
            last_model_reward: 0.0,
        })
    }

    fn base(&self) -> &dyn Learner {
        match &self.base {
            Base::Discrete { learner, .. } => learner.as_ref(),
            Base::Continuous(sac) => sac.as_ref(),
        }
    }

    fn base_mut(&mut self) -> &mut dyn Learner {
        match &mut self.base {
            Base::Discrete { learner, .. } => learner.as_mut(),
            Base::Continuous(sac) => sac.as_mut(),
        }
    }

    /// The rollout policy's actions for states, as stored (i64 [N] or environment units), and the
    /// model's encoding of them.
    fn rollout_actions(&mut self, states: &Tensor) -> (Tensor, Tensor) {
        tch::no_grad(|| match &mut self.base {
            Base::Discrete { learner, actions } => {
                let n = states.size()[0];
                let greedy = learner.act(states);
                let explore: Vec<i64> = (0..n).map(|_| if self.rollouts.random::<f64>() < self.config.epsilon { self.rollouts.random_range(0..*actions) } else { -1 }).collect();
                let explore = Tensor::from_slice(&explore);
                let chosen = explore.where_self(&explore.ge(0), &greedy);
                (chosen.shallow_clone(), chosen)
            }
            Base::Continuous(sac) => {
                let (unit, _) = sac.actor.sample(&sac.space.standardise(states), &mut self.rollouts);
                (sac.space.from_unit(&unit), unit)
            }
        })
    }

    /// One rollout phase into the model buffer.
    fn roll_out(&mut self, source: &Tensor) {
        let c = self.config.clone();
        let rows: Vec<i64> = (0..c.rollout_starts).map(|_| self.rollouts.random_range(0..source.size()[0])).collect();
        let mut states = source.index_select(0, &Tensor::from_slice(&rows));
        let mut parts: Vec<ModelBuffer> = Vec::new();
        let (mut penalties, mut rewards) = (Vec::new(), Vec::new());
        for _ in 0..c.horizon {
            let n = states.size()[0];
            if n == 0 {
                break;
            }
            let (stored, encoded) = self.rollout_actions(&states);
            let p = self.model.predict(&states, &encoded);
            let k = p.next_mean.size()[0];
            let pick: Vec<i64> = (0..n).map(|_| self.rollouts.random_range(0..k)).collect();
            let pick = Tensor::from_slice(&pick);
            let d = self.model.state_dim();
            // Row i of every prediction from elite pick[i].
            let rows = Tensor::arange(n, (Kind::Int64, tch::Device::Cpu));
            let chosen = |values: &Tensor| values.index(&[Some(&pick), Some(&rows)]);
            let noise = crate::nets::normal(&mut self.rollouts, &[n, d], 1.0);
            let next = chosen(&p.next_mean) + chosen(&p.std).narrow(1, 0, d) * noise;
            let reward = chosen(&p.reward_mean);
            let done_p = chosen(&p.terminated);
            let uncertainty = p.std.square().sum_dim_intlist([2].as_slice(), false, Kind::Float).sqrt().amax([0], false);
            let penalised = &reward - &uncertainty * c.penalty;
            let terminated = done_p.gt(0.5).to_kind(Kind::Float);
            penalties.push(uncertainty.mean(Kind::Float).double_value(&[]));
            rewards.push(penalised.mean(Kind::Float).double_value(&[]));
            parts.push(ModelBuffer { observations: states.shallow_clone(), actions: stored, rewards: penalised, next_observations: next.shallow_clone(), terminated: terminated.shallow_clone() });
            let alive = terminated.eq(0.0).nonzero().squeeze_dim(1);
            states = next.index_select(0, &alive);
        }
        if parts.is_empty() {
            return;
        }
        let capacity = c.rollout_starts * c.horizon * c.buffer_rollouts.max(1);
        let join = |pick: &dyn Fn(&ModelBuffer) -> &Tensor, old: Option<&Tensor>| {
            let mut all: Vec<Tensor> = old.map(|t| t.shallow_clone()).into_iter().collect();
            all.extend(parts.iter().map(|p| pick(p).shallow_clone()));
            let joined = Tensor::cat(&all, 0);
            let len = joined.size()[0];
            if len > capacity { joined.narrow(0, len - capacity, capacity) } else { joined }
        };
        let old = self.buffer.take();
        self.buffer = Some(ModelBuffer {
            observations: join(&|p| &p.observations, old.as_ref().map(|b| &b.observations)),
            actions: join(&|p| &p.actions, old.as_ref().map(|b| &b.actions)),
            rewards: join(&|p| &p.rewards, old.as_ref().map(|b| &b.rewards)),
            next_observations: join(&|p| &p.next_observations, old.as_ref().map(|b| &b.next_observations)),
            terminated: join(&|p| &p.terminated, old.as_ref().map(|b| &b.terminated)),
        });
        self.last_penalty = penalties.iter().sum::<f64>() / penalties.len() as f64;
        self.last_model_reward = rewards.iter().sum::<f64>() / rewards.len() as f64;
    }

    /// The real rows `[0, n_real)` of the batch and model rows after them.
    fn mixed(&mut self, batch: &Batch) -> Option<Batch> {
        let buffer = self.buffer.as_ref()?;
        let size = batch.observations.size()[0];
        let real = ((size as f64 * self.config.real_ratio).round() as i64).clamp(0, size);
        let rows: Vec<i64> = (0..size - real).map(|_| self.rollouts.random_range(0..buffer.len())).collect();
        let index = Tensor::from_slice(&rows);
        let take = |real_part: &Tensor, model: &Tensor| Tensor::cat(&[real_part.narrow(0, 0, real), model.index_select(0, &index).to_kind(real_part.kind())], 0);
        Some(Batch {
            observations: take(&batch.observations, &buffer.observations),
            actions: take(&batch.actions, &buffer.actions),
            rewards: take(&batch.rewards, &buffer.rewards),
            next_observations: take(&batch.next_observations, &buffer.next_observations),
            terminated: take(&batch.terminated, &buffer.terminated),
            index: batch.index.shallow_clone(),
            source: batch.source.shallow_clone(),
        })
    }
}

impl Mopo {
    /// The rollout phase, when one is due at this step, and the minibatch the base learns from.
    fn prepare(&mut self, batch: &Batch, progress: Progress) -> Option<Batch> {
        if self.rollout_due(progress) {
            self.roll_out(&batch.source);
        }
        if self.config.horizon > 0 { self.mixed(batch) } else { None }
    }

    /// Whether a rollout phase comes before this step's update.
    fn rollout_due(&self, progress: Progress) -> bool {
        self.config.horizon > 0 && progress.step.is_multiple_of(self.config.rollout_every.max(1))
    }

    /// MOPO's statistics of a step, after the base's.
    fn model_stats(&self) -> Stats {
        if self.config.horizon == 0 {
            return Vec::new();
        }
        vec![
            ("model_uncertainty", Tensor::from(self.last_penalty as f32)),
            ("model_penalised_reward", Tensor::from(self.last_model_reward as f32)),
            ("model_buffer", Tensor::from(self.buffer.as_ref().map_or(0, |b| b.len()) as f32)),
        ]
    }

    /// The base learner stacked for `seeds` seeds.
    fn stacked_base(&self, seeds: i64) -> Box<dyn Learner> {
        match &self.base {
            Base::Discrete { learner, .. } => Box::new(learner.stacked(seeds)),
            Base::Continuous(sac) => Box::new(sac.stacked(seeds)),
        }
    }
}

impl Learner for Mopo {
    fn update(&mut self, batch: &Batch, progress: Progress) -> Stats {
        let mixed = self.prepare(batch, progress);
        let mut stats = self.base_mut().update(mixed.as_ref().unwrap_or(batch), progress);
        stats.extend(self.model_stats());
        stats
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.base().action_scores(states)
    }

    fn act(&self, states: &Tensor) -> Tensor {
        self.base().act(states)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.base().state();
        if let Some(b) = &self.buffer {
            for (name, t) in [("observations", &b.observations), ("actions", &b.actions), ("rewards", &b.rewards), ("next_observations", &b.next_observations), ("terminated", &b.terminated)] {
                state.push((format!("mopo.buffer.{name}"), t.shallow_clone()));
            }
        }
        state.push(("mopo.last".into(), Tensor::from_slice(&[self.last_penalty, self.last_model_reward])));
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.base_mut().load_state(state)?;
        let part = |name: &str| state.get(&format!("mopo.buffer.{name}")).map(|t| t.shallow_clone());
        self.buffer = match (part("observations"), part("actions"), part("rewards"), part("next_observations"), part("terminated")) {
            (Some(observations), Some(actions), Some(rewards), Some(next_observations), Some(terminated)) => Some(ModelBuffer { observations, actions, rewards, next_observations, terminated }),
            _ => None,
        };
        if let Some(last) = state.get("mopo.last") {
            let values = Vec::<f64>::try_from(last)?;
            (self.last_penalty, self.last_model_reward) = (values[0], values[1]);
        }
        Ok(())
    }

    fn streams(&self) -> serde_json::Value {
        let mut streams = self.base().streams();
        streams["mopo_rollouts"] = super::stream_json(&self.rollouts);
        streams
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.base_mut().load_streams(streams)?;
        self.rollouts = super::stream_from(streams, "mopo_rollouts")?;
        Ok(())
    }
}

/// K seeds of MOPO as one pack: their base learners (Double DQN or SAC) stacked, and per seed its
/// own rollouts (under its policy, copied out of the stack when a phase is due), model buffer,
/// stream and minibatch mix, in the member learner of its seed; the dynamics model is the same
/// frozen one for every seed. Each seed's stacked base then learns from the minibatch it would
/// learn from alone, so every seed computes the bits it computes alone (`tests/pack.rs`).
pub struct MopoPack {
    /// The seeds' learners; the stack holds their base learners (the rest stays in them).
    seeds: pack::Members<Mopo>,
    stack: Box<dyn Learner>,
}

impl MopoPack {
    /// The pack of `members` (each built as its seed's single run builds it).
    pub fn new(members: Vec<Mopo>) -> Result<MopoPack> {
        let seeds = pack::Members::new(members)?;
        let stack = seeds.first().stacked_base(seeds.count() as i64);
        let mut pack = MopoPack { seeds, stack };
        pack.restack()?;
        Ok(pack)
    }
}

impl pack::Member for Mopo {
    fn stacked_part(&self) -> &dyn Learner {
        self.base()
    }

    fn stacked_part_mut(&mut self) -> &mut dyn Learner {
        self.base_mut()
    }
}

impl Pack for MopoPack {
    fn len(&self) -> usize {
        self.seeds.count()
    }

    fn update(&mut self, batches: &[Batch], progress: Progress) -> Vec<Stats> {
        let rolls = self.seeds.first().rollout_due(progress);
        let mut mixed = Vec::with_capacity(batches.len());
        for (k, batch) in batches.iter().enumerate() {
            if rolls {
                // The rollouts act with the seed's current policy. A failed copy is a broken
                // invariant of the pack (the same names and shapes it stacked).
                self.seeds.current(k, self.stack.as_ref()).expect("a seed's base learner copies out of its pack");
            }
            mixed.push(self.seeds.members[k].prepare(batch, progress).unwrap_or_else(|| batch.shallow_clone()));
        }
        let stats = self.stack.update(&pack::stack_batches(&mixed), progress);
        self.seeds.behind();
        (self.seeds.members.iter().enumerate())
            .map(|(k, member)| {
                let mut seed: Stats = stats.iter().map(|(name, value)| (*name, pack::seed_value(value, k))).collect();
                seed.extend(member.model_stats());
                seed
            })
            .collect()
    }

    fn member(&mut self, k: usize) -> Result<&mut dyn Learner> {
        Ok(self.seeds.current(k, self.stack.as_ref())?)
    }

    fn restack(&mut self) -> Result<()> {
        self.seeds.restack(self.stack.as_mut())
    }

    fn take_events(&mut self, _k: usize) -> Vec<serde_json::Value> {
        Vec::new()
    }
}

//! Offline (Double) DQN: Mnih et al. 2015, with the double-Q target of van Hasselt et al. 2016,
//! trained on a fixed dataset. Also the Q-critic that CQL and ExID build on.
//!
//! Loss: Huber(Q_θ(s,a), y), y = r + γ·(1 − terminated)·Q_θ'(s', argmax_a' Q_θ(s',a'))
//! (plain DQN: y = r + γ·(1 − terminated)·max_a' Q_θ'(s',a')). Target θ' hard-copied every
//! `target_every` gradient steps. Truncated transitions bootstrap (only `terminated` stops it).
//!
//! Deviations: 1. defaults follow the ExID code (batch 32, lr from the environment's settings,
//! target copy every 100 steps), not d3rlpy's (lr 6.25e-5, copy every 8,000), so that DQN, CQL
//! and ExID differ only in their losses.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Tensor};

use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

/// The Q-critic's settings, shared by every learner built on [`QCritic`] (DQN, CQL and ExID,
/// QR-DQN, REM, CRR, BVE), each writing them flat beside its own: one place for their defaults,
/// the ExID code's, so that those learners differ only in their losses (deviation 1).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct QCriticConfig {
    /// Adam learning rate. Default 1e-3 (ExID's CartPole setting; environments set their own).
    pub lr: f64,
    /// Discount γ. Default 0.99 (ExID).
    pub gamma: f64,
    /// Gradient steps between hard target copies. Default 100 (ExID).
    pub target_every: u64,
    /// Hidden widths of the Q-network. Default [256, 256, 256] (ExID: 3×256 SELU).
    pub hidden: Vec<i64>,
}

impl Default for QCriticConfig {
    fn default() -> Self {
        QCriticConfig { lr: 1e-3, gamma: 0.99, target_every: 100, hidden: vec![256, 256, 256] }
    }
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct DqnConfig {
    #[serde(flatten)]
    pub critic: QCriticConfig,
    /// Double-DQN target (argmax from the online network). Default true (ExID's critic).
    pub double: bool,
}

impl Default for DqnConfig {
    fn default() -> Self {
        DqnConfig { critic: QCriticConfig::default(), double: true }
    }
}

/// y = r + γ·(1 − terminated)·Q'(s', a*), a* = argmax of `next_online` (double) or of `next_target`.
pub fn td_target(rewards: &Tensor, terminated: &Tensor, next_online: Option<&Tensor>, next_target: &Tensor, gamma: f64) -> Tensor {
    let chosen = nets::greedy(next_online.unwrap_or(next_target));
    let bootstrap = nets::q_taken(next_target, &chosen);
    rewards + (1.0 - terminated) * bootstrap * gamma
}

/// An online Q-network, its target copy and their optimizer; `N` is one seed's [`Mlp`] or a
/// stack of seeds' ([`StackedMlp`], see [`QCritic::stacked`]).
pub struct QCritic<N: Module = Mlp> {
    pub store: nn::VarStore,
    pub net: N,
    target_store: nn::VarStore,
    pub target: N,
    pub optimizer: Adam,
    pub updates: u64,
    target_every: u64,
    pub gamma: f64,
    double: bool,
}

impl QCritic {
    /// Weights from the run seed's "critic-init" stream: DQN, CQL and ExID with the same seed start
    /// from the same network.
    pub fn new(spec: &Spec, config: &QCriticConfig, double: bool) -> QCritic {
        QCritic::with_outputs(spec, config, spec.actions, double)
    }

    /// A critic whose network has `outputs` values per state (QR-DQN's quantiles, REM's heads).
    pub fn with_outputs(spec: &Spec, config: &QCriticConfig, outputs: i64, double: bool) -> QCritic {
        let mut rng = crate::seed::rng(spec.seed, "critic-init");
        let store = nn::VarStore::new(Device::Cpu);
        let net = Mlp::new(&(store.root() / "q"), spec.observation_dim, &config.hidden, outputs, &mut rng);
        let mut target_store = nn::VarStore::new(Device::Cpu);
        let target = Mlp::new(&(target_store.root() / "q"), spec.observation_dim, &config.hidden, outputs, &mut rng);
        nets::hard_update(&mut target_store, &store);
        let optimizer = Adam::new(&store, config.lr);
        let target_every = config.target_every.max(1);
        QCritic { store, net, target_store, target, optimizer, updates: 0, target_every, gamma: config.gamma, double }
    }

    /// A critic of `seeds` stacked copies of this one's shape (its values are set from the
    /// members' states, `algos::pack`).
    pub fn stacked(&self, seeds: i64) -> QCritic<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let net = StackedMlp::like(&(store.root() / "q"), &self.net, seeds);
        let target_store = nn::VarStore::new(Device::Cpu);
        let target = StackedMlp::like(&(target_store.root() / "q"), &self.target, seeds);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        QCritic { store, net, target_store, target, optimizer, updates: 0, target_every: self.target_every, gamma: self.gamma, double: self.double }
    }
}

impl<N: Module> QCritic<N> {
    pub fn q(&self, states: &Tensor) -> Tensor {
        self.net.forward(states)
    }

    /// The TD target of a batch (no gradient).
    pub fn target_of(&self, batch: &Batch) -> Tensor {
        tch::no_grad(|| {
            let next_target = self.target.forward(&batch.next_observations);
            let next_online = self.double.then(|| self.net.forward(&batch.next_observations));
            td_target(&batch.rewards, &batch.terminated, next_online.as_ref(), &next_target, self.gamma)
        })
    }

    /// Backward, Adam step, and the target copy when due (a stack's loss holds one value per seed).
    pub fn step(&mut self, loss: &Tensor) {
        self.optimizer.seeds_step(loss);
        self.updates += 1;
        if self.updates.is_multiple_of(self.target_every) {
            nets::hard_update(&mut self.target_store, &self.store);
        }
    }

    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut state = super::store_state(&format!("{prefix}.online"), &self.store);
        state.extend(super::store_state(&format!("{prefix}.target"), &self.target_store));
        state.extend(super::optimizer_state(&format!("{prefix}.adam"), &self.optimizer));
        state.push(super::count_state(&format!("{prefix}.updates"), self.updates));
        state
    }

    pub fn load_state(&mut self, prefix: &str, state: &BTreeMap<String, Tensor>) -> Result<()> {
        super::load_store(&format!("{prefix}.online"), &mut self.store, state)?;
        super::load_store(&format!("{prefix}.target"), &mut self.target_store, state)?;
        super::load_optimizer(&format!("{prefix}.adam"), &mut self.optimizer, state)?;
        self.updates = super::load_count(&format!("{prefix}.updates"), state)?;
        Ok(())
    }
}

pub struct Dqn<N: Module = Mlp> {
    critic: QCritic<N>,
}

impl Dqn {
    pub fn new(spec: &Spec, config: &DqnConfig) -> Dqn {
        Dqn { critic: QCritic::new(spec, &config.critic, config.double) }
    }
}

impl super::pack::Stack for Dqn {
    type Stacked = Dqn<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Dqn<StackedMlp> {
        Dqn { critic: self.critic.stacked(seeds) }
    }
}

impl<N: Module> Learner for Dqn<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let q = self.critic.q(&batch.observations);
        let q_data = nets::q_taken(&q, &batch.actions);
        let td = nets::huber(&q_data, &self.critic.target_of(batch));
        self.critic.step(&td);
        vec![("td_loss", td.detach()), ("q_mean", nets::batch_mean(&q_data).detach())]
    }

    super::checkpoint_is_the_critic!(scores);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn double_and_plain_targets_by_hand() {
        let rewards = Tensor::from_slice(&[1.0f32, 0.5]);
        let terminated = Tensor::from_slice(&[0.0f32, 1.0]);
        let next_target = Tensor::from_slice2(&[[2.0f32, 3.0], [4.0, 5.0]]);
        let next_online = Tensor::from_slice2(&[[9.0f32, 1.0], [0.0, 1.0]]);
        // Double: online picks action 0 in row 0 → Q' = 2; row 1 is terminal → r only.
        let double = td_target(&rewards, &terminated, Some(&next_online), &next_target, 0.5);
        assert_eq!(Vec::<f32>::try_from(&double).unwrap(), [1.0 + 0.5 * 2.0, 0.5]);
        // Plain: max of the target → 3.
        let plain = td_target(&rewards, &terminated, None, &next_target, 0.5);
        assert_eq!(Vec::<f32>::try_from(&plain).unwrap(), [1.0 + 0.5 * 3.0, 0.5]);
    }
}

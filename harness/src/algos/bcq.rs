//! Discrete BCQ (Fujimoto, Conti, Ghavamzadeh & Pineau 2019, "Benchmarking Batch Deep RL
//! Algorithms"; reference: sfujim/BCQ, discrete_BCQ). A Q-network and an imitation network G(a|s);
//! only actions G finds likely enough, {a : G(a|s) / max_a' G(a'|s) > τ}, may be chosen, both
//! when acting and when picking the bootstrap action at s' (its value from the target network):
//!
//! y = r + γ·(1 − terminated)·Q'(s', argmax_{a' allowed at s'} Q(s', a'))
//! L = Huber(Q(s,a), y) + NLL(G(·|s), a) + 10⁻²·mean(logits²)
//!
//! Settings of the reference's non-Atari runs: Adam lr 3e-4, τ = 0.3, Polyak target τ 0.005
//! every step, batch 64 (the batch is a training setting). The ExID port bootstraps from
//! Q'(s, ·) instead of Q'(s', ·) and acts by the imitation argmax; both are bugs, not copied.
//! Deviation: 1. both networks are 3×256 SELU MLPs (the ExID networks) instead of 2×256 ReLU.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BcqConfig {
    /// Adam learning rate. Default 3e-4 (reference, non-Atari).
    pub lr: f64,
    /// Discount γ. Default 0.99.
    pub gamma: f64,
    /// Imitation threshold τ. Default 0.3 (reference).
    pub threshold: f64,
    /// Polyak rate of the target networks, every step. Default 0.005 (reference).
    pub polyak: f64,
    /// Hidden widths of both networks. Default [256, 256, 256] (deviation 1).
    pub hidden: Vec<i64>,
}

impl Default for BcqConfig {
    fn default() -> Self {
        BcqConfig { lr: 3e-4, gamma: 0.99, threshold: 0.3, polyak: 0.005, hidden: vec![256, 256, 256] }
    }
}

/// Mask the Q-values of actions G finds unlikely (ratio to the likeliest ≤ τ), then argmax.
pub fn allowed_argmax(q: &Tensor, imitation_logits: &Tensor, threshold: f64) -> Tensor {
    allowed_scores(q, imitation_logits, threshold).argmax(-1, false)
}

/// Q with the actions G finds unlikely pushed to −10⁸.
fn allowed_scores(q: &Tensor, imitation_logits: &Tensor, threshold: f64) -> Tensor {
    let probabilities = imitation_logits.softmax(-1, Kind::Float);
    let allowed = (&probabilities / probabilities.amax([-1i64], true)).gt(threshold);
    q.where_self(&allowed, &Tensor::from(-1e8f32))
}

/// y = r + γ(1 − terminated)·Q'(s', a'), a' = the allowed argmax of the online Q at s'.
pub fn bcq_target(rewards: &Tensor, terminated: &Tensor, next_q: &Tensor, next_imitation: &Tensor, next_target_q: &Tensor, gamma: f64, threshold: f64) -> Tensor {
    let chosen = allowed_argmax(next_q, next_imitation, threshold);
    rewards + (1.0 - terminated) * nets::q_taken(next_target_q, &chosen) * gamma
}

pub struct Bcq<N: Module = Mlp> {
    store: nn::VarStore,
    q: N,
    imitation: N,
    target_store: nn::VarStore,
    target_q: N,
    optimizer: Adam,
    config: BcqConfig,
}

impl Bcq {
    pub fn new(spec: &Spec, config: &BcqConfig) -> Bcq {
        let mut rng = crate::seed::rng(spec.seed, "critic-init");
        let store = nn::VarStore::new(Device::Cpu);
        let q = Mlp::new(&(store.root() / "q"), spec.observation_dim, &config.hidden, spec.actions, &mut rng);
        let imitation = Mlp::new(&(store.root() / "imitation"), spec.observation_dim, &config.hidden, spec.actions, &mut rng);
        let mut target_store = nn::VarStore::new(Device::Cpu);
        let target_q = Mlp::new(&(target_store.root() / "q"), spec.observation_dim, &config.hidden, spec.actions, &mut rng);
        nets::soft_update(&mut target_store, &store, 1.0);
        let optimizer = Adam::new(&store, config.lr);
        Bcq { store, q, imitation, target_store, target_q, optimizer, config: config.clone() }
    }
}

impl super::pack::Stack for Bcq {
    type Stacked = Bcq<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Bcq<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let q = StackedMlp::like(&(store.root() / "q"), &self.q, seeds);
        let imitation = StackedMlp::like(&(store.root() / "imitation"), &self.imitation, seeds);
        let target_store = nn::VarStore::new(Device::Cpu);
        let target_q = StackedMlp::like(&(target_store.root() / "q"), &self.target_q, seeds);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        Bcq { store, q, imitation, target_store, target_q, optimizer, config: self.config.clone() }
    }
}

impl<N: Module> Learner for Bcq<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let target = tch::no_grad(|| {
            let next = &batch.next_observations;
            bcq_target(&batch.rewards, &batch.terminated, &self.q.forward(next), &self.imitation.forward(next), &self.target_q.forward(next), self.config.gamma, self.config.threshold)
        });
        let q_data = nets::q_taken(&self.q.forward(&batch.observations), &batch.actions);
        let logits = self.imitation.forward(&batch.observations);
        let td = nets::huber(&q_data, &target);
        let imitation = super::bc::cross_entropy(&logits, &batch.actions);
        let logit_penalty = logits.square().mean_dim([-2i64, -1].as_slice(), false, Kind::Float);
        let loss = &td + &imitation + logit_penalty * 1e-2;
        self.optimizer.seeds_step(&loss);
        // The target follows only the Q-network (the imitation network has no target).
        nets::soft_update(&mut self.target_store, &self.store, self.config.polyak);
        vec![("td_loss", td.detach()), ("imitation_loss", imitation.detach()), ("q_mean", nets::batch_mean(&q_data).detach())]
    }

    /// Q-values with disallowed actions pushed to −10⁸, so argmax is BCQ's action.
    fn action_scores(&self, states: &Tensor) -> Tensor {
        allowed_scores(&self.q.forward(states), &self.imitation.forward(states), self.config.threshold)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = super::store_state("bcq.online", &self.store);
        state.extend(super::store_state("bcq.target", &self.target_store));
        state.extend(super::optimizer_state("bcq.adam", &self.optimizer));
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        super::load_store("bcq.online", &mut self.store, state)?;
        super::load_store("bcq.target", &mut self.target_store, state)?;
        super::load_optimizer("bcq.adam", &mut self.optimizer, state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_threshold_zero_the_target_is_double_dqn() {
        let rewards = Tensor::from_slice(&[1.0f32, 0.0, 2.0]);
        let terminated = Tensor::from_slice(&[0.0f32, 0.0, 1.0]);
        let next_q = Tensor::from_slice2(&[[1.0f32, 5.0, 2.0], [3.0, 0.0, 1.0], [0.0, 0.0, 9.0]]);
        let next_target = Tensor::from_slice2(&[[7.0f32, 8.0, 9.0], [4.0, 5.0, 6.0], [1.0, 2.0, 3.0]]);
        let logits = Tensor::from_slice2(&[[0.0f32, -3.0, 0.0], [5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]);
        let double = crate::algos::dqn::td_target(&rewards, &terminated, Some(&next_q), &next_target, 0.9);
        let bcq = bcq_target(&rewards, &terminated, &next_q, &logits, &next_target, 0.9, 0.0);
        assert!(bcq.equal(&double));
        // With τ = 0.3 the unlikely action 1 in row 0 (ratio e⁻³) is masked: a' = 2, Q' = 9.
        let masked = bcq_target(&rewards, &terminated, &next_q, &logits, &next_target, 0.9, 0.3);
        assert!((masked.double_value(&[0]) - (1.0 + 0.9 * 9.0)).abs() < 1e-5);
    }
}

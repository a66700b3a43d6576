//! Behaviour cloning: a policy network trained by cross-entropy on the dataset's (s, a) pairs;
//! it acts by the argmax of its logits.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Tensor};

use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::Mlp;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// Adam learning rate. Default 1e-3 (as the critics of ExID's CartPole setting).
    pub lr: f64,
    /// Hidden widths. Default [256, 256, 256] (the ExID networks' size).
    pub hidden: Vec<i64>,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig { lr: 1e-3, hidden: vec![256, 256, 256] }
    }
}

pub struct Bc<N: Module = Mlp> {
    store: nn::VarStore,
    policy: N,
    optimizer: Adam,
}

impl Bc {
    pub fn new(spec: &Spec, config: &BcConfig) -> Bc {
        let store = nn::VarStore::new(Device::Cpu);
        let policy = Mlp::new(&(store.root() / "policy"), spec.observation_dim, &config.hidden, spec.actions, &mut crate::seed::rng(spec.seed, "policy-init"));
        let optimizer = Adam::new(&store, config.lr);
        Bc { store, policy, optimizer }
    }
}

impl super::pack::Stack for Bc {
    type Stacked = Bc<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Bc<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let policy = StackedMlp::like(&(store.root() / "policy"), &self.policy, seeds);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        Bc { store, policy, optimizer }
    }
}

/// The cross-entropy of the data's actions under the logits [B, |A|]; for a stack's [K, B, |A|],
/// each seed's own (libtorch's loss per slice: a reduction across the seeds' rows would sum in
/// another order than a single run's).
pub fn cross_entropy(logits: &Tensor, actions: &Tensor) -> Tensor {
    if logits.dim() == 2 {
        return logits.cross_entropy_for_logits(actions);
    }
    let seeds: Vec<Tensor> = (0..logits.size()[0]).map(|k| logits.get(k).cross_entropy_for_logits(&actions.get(k))).collect();
    Tensor::stack(&seeds, 0)
}

impl<N: Module> Learner for Bc<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let loss = cross_entropy(&self.policy.forward(&batch.observations), &batch.actions);
        self.optimizer.seeds_step(&loss);
        vec![("bc_loss", loss.detach())]
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.policy.forward(states)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        super::trained_state("policy", &self.store, &self.optimizer)
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        super::load_trained("policy", &mut self.store, &mut self.optimizer, state)
    }
}

//! REM, Random Ensemble Mixture (Agarwal, Schuurmans & Norouzi 2020, "An Optimistic Perspective
//! on Offline RL"). K Q-heads on one torso; each minibatch draws a random convex combination
//! α ~ Uniform(0,1)^K / Σ, and both the estimate and the target use the mixture:
//! L = Huber(Σₖ αₖ Qₖ(s,a), r + γ(1 − terminated)·maxₐ' Σₖ αₖ Q'ₖ(s',a')).
//! K = 200 as in the ExID port. The greedy action maximises the mean over heads.

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::{Kind, Tensor};

use super::dqn::{QCritic, QCriticConfig};
use super::pack::SeedStreams;
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct RemConfig {
    /// The Q-critic's settings, written flat (`lr`, `gamma`, `target_every`, `hidden`).
    #[serde(flatten)]
    pub critic: QCriticConfig,
    /// Number of heads K. Default 200 (ExID port).
    pub heads: i64,
}

impl Default for RemConfig {
    fn default() -> Self {
        RemConfig { critic: QCriticConfig::default(), heads: 200 }
    }
}

pub struct Rem<N: Module = Mlp> {
    /// Online and target networks with K·|A| outputs, their optimizer and copy schedule.
    critic: QCritic<N>,
    mixtures: SeedStreams,
    config: RemConfig,
    actions: i64,
}

impl Rem {
    pub fn new(spec: &Spec, config: &RemConfig) -> Rem {
        let outputs = spec.actions * config.heads;
        let critic = QCritic::with_outputs(spec, &config.critic, outputs, false);
        let mixtures = SeedStreams::single("mixtures", crate::seed::rng(spec.seed, "rem-mixtures"));
        Rem { critic, mixtures, config: config.clone(), actions: spec.actions }
    }
}

impl super::pack::Stack for Rem {
    type Stacked = Rem<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Rem<StackedMlp> {
        Rem { critic: self.critic.stacked(seeds), mixtures: self.mixtures.stacked(seeds), config: self.config.clone(), actions: self.actions }
    }
}

impl<N: Module> Rem<N> {
    /// Q-values of every head: [B, K, |A|] (a stack's: [seeds, B, K, |A|]).
    fn heads(&self, net: &N, states: &Tensor) -> Tensor {
        net.forward(states).unflatten(-1, [self.config.heads, self.actions])
    }

    /// This step's mixture α of every seed: [K] (a stack's: [seeds, K]), each from its own stream.
    fn draw_mixtures(&mut self) -> Tensor {
        let heads = self.config.heads;
        let alpha = Tensor::from_slice(&self.mixtures.uniforms(heads as usize));
        let alpha = if self.mixtures.is_stacked() { alpha.view([-1, heads]) } else { alpha };
        &alpha / alpha.sum_dim_intlist([-1i64].as_slice(), true, Kind::Float)
    }
}

/// Σₖ αₖ Qₖ: [B, K, A] mixed by α [K] into [B, A] (a stack's: [seeds, B, K, A] by [seeds, K]).
pub fn mix(heads: &Tensor, alpha: &Tensor) -> Tensor {
    (heads * alpha.unsqueeze(-2).unsqueeze(-1)).sum_dim_intlist([-2i64].as_slice(), false, Kind::Float)
}

impl<N: Module> Learner for Rem<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let alpha = self.draw_mixtures();
        let target = tch::no_grad(|| {
            let next = mix(&self.heads(&self.critic.target, &batch.next_observations), &alpha);
            &batch.rewards + (1.0 - &batch.terminated) * next.amax([-1i64], false) * self.config.critic.gamma
        });
        let q_data = nets::q_taken(&mix(&self.heads(&self.critic.net, &batch.observations), &alpha), &batch.actions);
        let loss = nets::huber(&q_data, &target);
        self.critic.step(&loss);
        vec![("td_loss", loss.detach()), ("q_mean", nets::batch_mean(&q_data).detach())]
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.heads(&self.critic.net, states).mean_dim([-2i64].as_slice(), false, Kind::Float)
    }

    super::checkpoint_is_the_critic!();

    fn streams(&self) -> serde_json::Value {
        self.mixtures.json()
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.mixtures.load(streams)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn mixture_by_hand() {
        let heads = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).view([1, 2, 2]);
        let alpha = tch::Tensor::from_slice(&[0.25f32, 0.75]);
        // action 0: 0.25·1 + 0.75·3 = 2.5; action 1: 0.25·2 + 0.75·4 = 3.5
        assert_eq!(Vec::<f32>::try_from(super::mix(&heads, &alpha).view([-1])).unwrap(), [2.5, 3.5]);
    }
}

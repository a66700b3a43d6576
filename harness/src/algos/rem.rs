//! REM, Random Ensemble Mixture (Agarwal, Schuurmans & Norouzi 2020, "An Optimistic Perspective
//! on Offline RL"). K Q-heads on one torso; each minibatch draws a random convex combination
//! α ~ Uniform(0,1)^K / Σ, and both the estimate and the target use the mixture:
//! L = Huber(Σₖ αₖ Qₖ(s,a), r + γ(1 − terminated)·maxₐ' Σₖ αₖ Q'ₖ(s',a')).
//! K = 200 as in the ExID port. The greedy action maximises the mean over heads.

use anyhow::Result;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::{Kind, Tensor};

use super::dqn::{QCritic, QCriticConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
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

pub struct Rem {
    /// Online and target networks with K·|A| outputs, their optimizer and copy schedule.
    critic: QCritic,
    mixtures: rand_pcg::Pcg64,
    config: RemConfig,
    actions: i64,
}

impl Rem {
    pub fn new(spec: &Spec, config: &RemConfig) -> Rem {
        let outputs = spec.actions * config.heads;
        let critic = QCritic::with_outputs(spec, &config.critic, outputs, false);
        let mixtures = crate::seed::rng(spec.seed, "rem-mixtures");
        Rem { critic, mixtures, config: config.clone(), actions: spec.actions }
    }

    /// Q-values of every head: [B, K, |A|].
    fn heads(&self, net: &Mlp, states: &Tensor) -> Tensor {
        net.forward(states).view([-1, self.config.heads, self.actions])
    }
}

/// Σₖ αₖ Qₖ: [B, K, A] mixed by α [K] into [B, A].
pub fn mix(heads: &Tensor, alpha: &Tensor) -> Tensor {
    (heads * alpha.view([1, -1, 1])).sum_dim_intlist([1].as_slice(), false, Kind::Float)
}

impl Learner for Rem {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let weights: Vec<f32> = (0..self.config.heads).map(|_| self.mixtures.random::<f32>()).collect();
        let alpha = Tensor::from_slice(&weights);
        let alpha = &alpha / alpha.sum(Kind::Float);
        let target = tch::no_grad(|| {
            let next = mix(&self.heads(&self.critic.target, &batch.next_observations), &alpha);
            &batch.rewards + (1.0 - &batch.terminated) * next.amax([1], false) * self.config.critic.gamma
        });
        let q_data = nets::q_taken(&mix(&self.heads(&self.critic.net, &batch.observations), &alpha), &batch.actions);
        let loss = nets::huber(&q_data, &target);
        self.critic.step(&loss);
        vec![("td_loss", loss.detach()), ("q_mean", q_data.mean(Kind::Float).detach())]
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.heads(&self.critic.net, states).mean_dim([1].as_slice(), false, Kind::Float)
    }

    super::checkpoint_is_the_critic!();

    fn streams(&self) -> serde_json::Value {
        serde_json::json!({ "mixtures": super::stream_json(&self.mixtures) })
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.mixtures = super::stream_from(streams, "mixtures")?;
        Ok(())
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

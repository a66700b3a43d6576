//! Monte-Carlo estimation (MCE, as in Schweighofer et al. 2022's OfflineRL suite): Q regressed on
//! the discounted return the behaviour actually collected after each transition, then greedy
//! acting. No bootstrap at all: Q^β from the episodes' own returns-to-go.
//!
//! G_t = Σ_k γ^k r_{t+k} to the end of the recorded episode (data/behaviour.rs)
//! L = Huber(Q(s,a), G_t)
//!
//! G_t of a reduced dataset is summed over its parent's episodes, so a kept transition carries the
//! return its episode earned, including the omitted steps. An episode cut by a time limit (or by
//! the cut of `mixed` data) sums only what was recorded: its returns are low near the cut.
//!
//! Checked against kschweig/OfflineRL 05715d2, source/agents/mce.py (Huber loss on the
//! remaining reward, greedy acting). Deviation: 1. exid's 3×256 SELU critic (the ExID networks).

use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::Tensor;

use super::dqn::{QCritic, QCriticConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MceConfig {
    /// Adam learning rate. Default 1e-3 (as exid's other critics; environments set their own).
    pub lr: f64,
    /// Discount γ of the returns-to-go. Default 0.99.
    pub gamma: f64,
    /// Hidden widths of the Q-network. Default [256, 256, 256] (deviation 1).
    pub hidden: Vec<i64>,
}

impl Default for MceConfig {
    fn default() -> Self {
        MceConfig { lr: 1e-3, gamma: 0.99, hidden: vec![256, 256, 256] }
    }
}

/// Huber(Q(s, a_data), G): the regression on the behaviour's returns-to-go.
pub fn monte_carlo_loss(q: &Tensor, actions: &Tensor, returns: &Tensor) -> Tensor {
    nets::huber(&nets::q_taken(q, actions), returns)
}

pub struct Mce<N: Module = Mlp> {
    critic: QCritic<N>,
    /// G_t per dataset row; None only in a learner rebuilt to act (`exid eval --run`).
    returns: Option<Tensor>,
}

impl Mce {
    pub fn new(spec: &Spec, config: &MceConfig) -> Mce {
        let returns = spec.behaviour.as_ref().map(|episodes| Tensor::from_slice(&episodes.columns(config.gamma).return_to_go));
        // The critic's target network is never read: MCE does not bootstrap.
        let critic = QCriticConfig { lr: config.lr, gamma: config.gamma, target_every: u64::MAX, hidden: config.hidden.clone() };
        Mce { critic: QCritic::new(spec, &critic, false), returns }
    }
}

impl super::pack::Stack for Mce {
    type Stacked = Mce<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Mce<StackedMlp> {
        // Every seed of a pack trains on the same dataset: one column of returns serves them all.
        Mce { critic: self.critic.stacked(seeds), returns: self.returns.as_ref().map(Tensor::shallow_clone) }
    }
}

impl<N: Module> Learner for Mce<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let returns = self.returns.as_ref().expect("a training run builds MCE with the behaviour's episodes");
        let returns = nets::rows_of(returns, &batch.index);
        let q = self.critic.q(&batch.observations);
        let loss = monte_carlo_loss(&q, &batch.actions, &returns);
        self.critic.step(&loss);
        vec![
            ("mc_loss", loss.detach()),
            ("q_mean", nets::batch_mean(&nets::q_taken(&q, &batch.actions)).detach()),
            ("q_abs_max", nets::batch_max(&q.detach().abs())),
        ]
    }

    super::checkpoint_is_the_critic!(scores);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_monte_carlo_loss_by_hand() {
        let q = Tensor::from_slice2(&[[1.0f32, 5.0], [2.0, 0.0]]);
        let actions = Tensor::from_slice(&[1i64, 0]);
        let returns = Tensor::from_slice(&[5.5f32, 4.0]);
        // |5 − 5.5| = 0.5 → 0.125; |2 − 4| = 2 → 1.5; mean 0.8125.
        assert_eq!(monte_carlo_loss(&q, &actions, &returns).double_value(&[]), 0.8125);
    }
}

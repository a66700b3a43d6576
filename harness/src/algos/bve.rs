//! Behaviour value estimation with a ranking regulariser (R-BVE: Gulcehre et al. 2021,
//! "Regularized Behavior Value Estimation"). Instead of improving the policy while it learns, it
//! estimates Q^β, the value of the behaviour that made the data, by SARSA on the dataset's own
//! (s, a, r, s′, a′); the only policy improvement is acting greedily on Q^β at deployment. Without
//! a max over actions in the target, no value of an action the data never took is bootstrapped.
//!
//! y = r + γ·(1 − terminated)·Q_θ'(s′, a′),  a′ the behaviour's next action (data/behaviour.rs)
//! L = mean over rows with a known target of Huber(Q(s,a), y)
//!   + α · mean_s Σ_{a ≠ a_data} max(Q(s,a) − Q(s,a_data) + ν, 0)²
//!
//! The ranking term asks the data's action to lead every other by the margin ν.
//!
//! a′ of a reduced dataset is read from its parent's episodes; rows whose a′ the data never
//! recorded (the last step of a truncated episode) have no target and are left out of the TD
//! term; terminated rows need none.
//!
//! Checked against Schweighofer et al.'s OfflineRL (kschweig/OfflineRL 05715d2, source/agents/
//! bve.py: SARSA with the online network's Q(s′, a′), no target network, no ranking term).
//! Deviations: 1. the Huber TD loss and a hard target copy every `target_every` steps, as exid's
//! other critics (the reference bootstraps from the online network; the paper's target network);
//! 2. α = 0.05 and ν = 0.05 are this port's values (the paper's could not be checked here);
//! α = 0 is plain BVE; 3. the ranking term applies to every transition: the paper's wording
//! ("favours actions in the dataset that lead to successful outcomes") is left to the SARSA values.

use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::{Kind, Tensor};

use super::dqn::{QCritic, QCriticConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct BveConfig {
    /// The Q-critic's settings, written flat (`lr`, `gamma`, `target_every`, `hidden`).
    #[serde(flatten)]
    pub critic: QCriticConfig,
    /// Weight α of the ranking regulariser (0: plain BVE). Default 0.05 (deviation 2).
    pub ranking: f64,
    /// Margin ν the data's action must lead by. Default 0.05 (deviation 2).
    pub margin: f64,
}

impl Default for BveConfig {
    fn default() -> Self {
        BveConfig { critic: QCriticConfig::default(), ranking: 0.05, margin: 0.05 }
    }
}

/// y = r + γ(1 − terminated)·Q'(s′, a′): the SARSA target with the behaviour's next action.
pub fn sarsa_target(rewards: &Tensor, terminated: &Tensor, next_target_q: &Tensor, next_actions: &Tensor, gamma: f64) -> Tensor {
    rewards + (1.0 - terminated) * nets::q_taken(next_target_q, next_actions) * gamma
}

/// mean_s Σ_{a ≠ a_data} max(Q(s,a) − Q(s,a_data) + ν, 0)²
pub fn ranking_penalty(q: &Tensor, actions: &Tensor, margin: f64) -> Tensor {
    let others = 1.0 - actions.one_hot(*q.size().last().expect("Q has an action axis")).to_kind(Kind::Float);
    let gaps = (q - nets::q_taken(q, actions).unsqueeze(-1) + margin).relu();
    let per_state: Tensor = gaps.square() * others;
    nets::batch_mean(&per_state.sum_dim_intlist([-1i64].as_slice(), false, Kind::Float))
}

/// The mean of `values` over the rows where `weights` is 1 (0 when there are none), along the
/// batch (the last axis).
pub fn masked_mean(values: &Tensor, weights: &Tensor) -> Tensor {
    let sum = |t: &Tensor| t.sum_dim_intlist([-1i64].as_slice(), false, Kind::Float);
    sum(&(values * weights)) / sum(weights).clamp_min(1.0)
}

/// The behaviour's columns as tensors, gathered by a minibatch's rows.
pub struct NextActions {
    actions: Tensor,
    known: Tensor,
}

pub struct Bve<N: Module = Mlp> {
    critic: QCritic<N>,
    config: BveConfig,
    /// None only in a learner rebuilt to act (`exid eval --run`), which never updates.
    next: Option<NextActions>,
}

impl Bve {
    pub fn new(spec: &Spec, config: &BveConfig) -> Bve {
        let next = spec.behaviour.as_ref().map(|episodes| {
            let columns = episodes.columns(config.critic.gamma);
            let known: Vec<f32> = columns.has_next.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
            NextActions { actions: Tensor::from_slice(&columns.next_action), known: Tensor::from_slice(&known) }
        });
        Bve { critic: QCritic::new(spec, &config.critic, false), config: config.clone(), next }
    }
}

impl super::pack::Stack for Bve {
    type Stacked = Bve<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Bve<StackedMlp> {
        // Every seed of a pack trains on the same dataset: one set of columns serves them all.
        let next = self.next.as_ref().map(|next| NextActions { actions: next.actions.shallow_clone(), known: next.known.shallow_clone() });
        Bve { critic: self.critic.stacked(seeds), config: self.config.clone(), next }
    }
}

impl<N: Module> Learner for Bve<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let next = self.next.as_ref().expect("a training run builds BVE with the behaviour's episodes");
        let next_actions = nets::rows_of(&next.actions, &batch.index);
        // A target is known where the episode terminated (no bootstrap) or a′ was recorded.
        let has_target = nets::rows_of(&next.known, &batch.index).maximum(&batch.terminated);
        let y = tch::no_grad(|| sarsa_target(&batch.rewards, &batch.terminated, &self.critic.target.forward(&batch.next_observations), &next_actions, self.config.critic.gamma));
        let q = self.critic.q(&batch.observations);
        let q_data = nets::q_taken(&q, &batch.actions);
        let td = masked_mean(&q_data.smooth_l1_loss(&y, tch::Reduction::None, 1.0), &has_target);
        let ranking = ranking_penalty(&q, &batch.actions, self.config.margin);
        let loss = &td + &ranking * self.config.ranking;
        self.critic.step(&loss);
        vec![
            ("td_loss", td.detach()),
            ("ranking_penalty", ranking.detach()),
            ("q_mean", nets::batch_mean(&q_data).detach()),
            ("q_abs_max", nets::batch_max(&q.detach().abs())),
        ]
    }

    super::checkpoint_is_the_critic!(scores);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sarsa_target_and_the_ranking_penalty_by_hand() {
        let rewards = Tensor::from_slice(&[1.0f32, 0.5]);
        let terminated = Tensor::from_slice(&[0.0f32, 1.0]);
        let next_q = Tensor::from_slice2(&[[2.0f32, 3.0], [4.0, 5.0]]);
        // Row 0 bootstraps from the behaviour's a′ = 0 (not the max, 3): 1 + 0.5·2; row 1 ends.
        let y = sarsa_target(&rewards, &terminated, &next_q, &Tensor::from_slice(&[0i64, 1]), 0.5);
        assert_eq!(Vec::<f32>::try_from(&y).unwrap(), [2.0, 0.5]);

        let q = Tensor::from_slice2(&[[1.0f32, 0.9, 2.0], [0.0, 0.0, 0.0]]);
        let actions = Tensor::from_slice(&[0i64, 2]);
        // Row 0: a = 1: max(0.9 − 1 + 0.5, 0)² = 0.16; a = 2: (2 − 1 + 0.5)² = 2.25.
        // Row 1: every other action ties: 2 × 0.5² = 0.5. Mean (2.41 + 0.5) / 2.
        let penalty = ranking_penalty(&q, &actions, 0.5).double_value(&[]);
        assert!((penalty - 2.91 / 2.0).abs() < 1e-6, "{penalty}");

        let values = Tensor::from_slice(&[1.0f32, 3.0, 100.0]);
        let weights = Tensor::from_slice(&[1.0f32, 1.0, 0.0]);
        assert_eq!(masked_mean(&values, &weights).double_value(&[]), 2.0);
    }
}

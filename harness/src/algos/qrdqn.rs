//! QR-DQN (Dabney, Rowland, Bellemare & Munos 2018, "Distributional RL with Quantile
//! Regression"), offline. Each action's return distribution is N quantiles at τ̂ᵢ = (2i+1)/(2N);
//! the target distribution is r + γ(1 − terminated)·θ'(s', a*), a* = argmax_a mean_j θ'_j(s', a);
//! the loss is the quantile Huber loss (κ = 1), summed over i and averaged over j and the batch.
//! N = 50 as in the ExID port. The greedy action maximises the mean of the quantiles.

use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::{Device, Kind, Tensor};

use super::dqn::{QCritic, QCriticConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::Mlp;

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct QrDqnConfig {
    /// The Q-critic's settings, written flat (`lr`, `gamma`, `target_every`, `hidden`).
    #[serde(flatten)]
    pub critic: QCriticConfig,
    /// Number of quantiles N. Default 50 (ExID port).
    pub quantiles: i64,
    /// Huber threshold κ. Default 1 (Dabney et al.).
    pub kappa: f64,
}

impl Default for QrDqnConfig {
    fn default() -> Self {
        QrDqnConfig { critic: QCriticConfig::default(), quantiles: 50, kappa: 1.0 }
    }
}

/// Quantile Huber loss between current quantiles θ [B, N] and target samples T [B, N'] (a
/// stack's: [K, B, N] and [K, B, N'], one loss per seed).
pub fn quantile_huber_loss(current: &Tensor, target: &Tensor, kappa: f64) -> Tensor {
    let mut pairs = current.size();
    let (n, m) = (pairs[pairs.len() - 1], *target.size().last().expect("target samples"));
    let batch = pairs[pairs.len() - 2];
    pairs.push(m);
    let taus = (Tensor::arange(n, (Kind::Float, Device::Cpu)) * 2.0 + 1.0) / (2.0 * n as f64);
    // [B, N (i), N' (j)]: u = target_j − current_i. Few fused operations on purpose (the loss
    // runs on B·N·N' elements every step): Huber of the pair in one op, and the weight
    // |τ̂ᵢ − 1{u < 0}| as a choice between τ̂ᵢ and 1 − τ̂ᵢ.
    let current = current.unsqueeze(-1).expand(pairs.as_slice(), false);
    let target = target.unsqueeze(-2).expand(pairs.as_slice(), false);
    let huber = current.huber_loss(&target, tch::Reduction::None, kappa);
    let taus = taus.view([1, n, 1]);
    let complement: Tensor = 1.0 - &taus;
    let weight = complement.where_self(&target.lt_tensor(&current), &taus);
    // Mean over j, sum over i, mean over the batch: one sum over a seed's [B, N, N'].
    (weight * huber).sum_dim_intlist([-3i64, -2, -1].as_slice(), false, Kind::Float) / (batch * m) as f64 / kappa
}

pub struct QrDqn<N: Module = Mlp> {
    /// Online and target networks with |A|·N outputs, their optimizer and copy schedule.
    critic: QCritic<N>,
    config: QrDqnConfig,
    actions: i64,
}

impl QrDqn {
    pub fn new(spec: &Spec, config: &QrDqnConfig) -> QrDqn {
        let outputs = spec.actions * config.quantiles;
        let critic = QCritic::with_outputs(spec, &config.critic, outputs, false);
        QrDqn { critic, config: config.clone(), actions: spec.actions }
    }
}

impl super::pack::Stack for QrDqn {
    type Stacked = QrDqn<StackedMlp>;

    fn stacked(&self, seeds: i64) -> QrDqn<StackedMlp> {
        QrDqn { critic: self.critic.stacked(seeds), config: self.config.clone(), actions: self.actions }
    }
}

impl<N: Module> QrDqn<N> {
    /// Every action's quantiles: [B, |A|, N] (a stack's: [K, B, |A|, N]).
    fn quantiles(&self, net: &N, states: &Tensor) -> Tensor {
        net.forward(states).unflatten(-1, [self.actions, self.config.quantiles])
    }

    /// θ(s, a) for each row's action: [B, N] (a stack's: [K, B, N]).
    fn of_actions(quantiles: &Tensor, actions: &Tensor) -> Tensor {
        let mut shape = quantiles.size();
        let actions_axis = shape.len() - 2;
        shape[actions_axis] = 1;
        quantiles.gather(-2, &actions.unsqueeze(-1).unsqueeze(-1).expand(shape.as_slice(), false), false).squeeze_dim(-2)
    }
}

impl<N: Module> Learner for QrDqn<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let target = tch::no_grad(|| {
            let next = self.quantiles(&self.critic.target, &batch.next_observations);
            let best = next.mean_dim([-1i64].as_slice(), false, Kind::Float).argmax(-1, false);
            let not_done: Tensor = 1.0 - &batch.terminated;
            batch.rewards.unsqueeze(-1) + not_done.unsqueeze(-1) * Self::of_actions(&next, &best) * self.config.critic.gamma
        });
        let current = Self::of_actions(&self.quantiles(&self.critic.net, &batch.observations), &batch.actions);
        let loss = quantile_huber_loss(&current, &target, self.config.kappa);
        self.critic.step(&loss);
        vec![("quantile_loss", loss.detach()), ("q_mean", current.mean_dim([-2i64, -1].as_slice(), false, Kind::Float).detach())]
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.quantiles(&self.critic.net, states).mean_dim([-1i64].as_slice(), false, Kind::Float)
    }

    super::checkpoint_is_the_critic!();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_huber_loss_by_hand() {
        // N = 2 (τ̂ = 0.25, 0.75), one target sample at 1, quantiles at 0 and 2, κ = 1.
        let current = Tensor::from_slice2(&[[0.0f32, 2.0]]);
        let target = Tensor::from_slice2(&[[1.0f32]]);
        // i = 0: u = 1 ≥ 0 → |0.25 − 0|·0.5 = 0.125; i = 1: u = −1 < 0 → |0.75 − 1|·0.5 = 0.125.
        let loss = quantile_huber_loss(&current, &target, 1.0).double_value(&[]);
        assert!((loss - 0.25).abs() < 1e-7, "{loss}");
    }
}

//! Discrete CQL (Kumar et al. 2020, "Conservative Q-Learning for Offline RL", Eq. 4 with the
//! log-sum-exp regulariser, CQL(H)), on the double-DQN critic of `dqn`, as in the ExID code.
//!
//! L = Huber(Q(s,a), y) + α · mean_s [ logsumexp_a Q(s,a) − Q(s, a_data) ],  α = 0.1 (ExID).
//!
//! Deviations: 1. the Huber TD loss and double-DQN target of ExID's critic (Kumar et al.'s Atari
//! code uses QR-DQN); 2. α 0.1 (ExID) rather than the Atari 1.0–4.0.

use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::Tensor;

use super::dqn::{QCritic, QCriticConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct CqlConfig {
    /// The Q-critic's settings, written flat (`lr`, `gamma`, `target_every`, `hidden`).
    #[serde(flatten)]
    pub critic: QCriticConfig,
    /// Weight α of the conservative penalty. Default 0.1 (ExID).
    pub alpha: f64,
}

impl Default for CqlConfig {
    fn default() -> Self {
        CqlConfig { critic: QCriticConfig::default(), alpha: 0.1 }
    }
}

/// mean_s [ logsumexp_a Q(s,a) − Q(s, a_data) ]
pub fn conservative_penalty(q: &Tensor, actions: &Tensor) -> Tensor {
    nets::batch_mean(&(q.logsumexp([-1], false) - nets::q_taken(q, actions)))
}

/// The pieces of one CQL step, from a single forward of Q(s,·) (ExID adds its regulariser to them).
pub struct CqlTerms {
    /// Q(s,·) of the batch, [B, |A|] (a stack's: [K, B, |A|]), with gradient.
    pub q: Tensor,
    pub td: Tensor,
    pub penalty: Tensor,
}

pub struct Cql<N: Module = Mlp> {
    pub critic: QCritic<N>,
    pub alpha: f64,
}

impl Cql {
    pub fn new(spec: &Spec, config: &CqlConfig) -> Cql {
        Cql { critic: QCritic::new(spec, &config.critic, true), alpha: config.alpha }
    }
}

impl super::pack::Stack for Cql {
    type Stacked = Cql<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Cql<StackedMlp> {
        Cql { critic: self.critic.stacked(seeds), alpha: self.alpha }
    }
}

impl<N: Module> Cql<N> {
    pub fn terms(&self, batch: &Batch) -> CqlTerms {
        let q = self.critic.q(&batch.observations);
        let td = nets::huber(&nets::q_taken(&q, &batch.actions), &self.critic.target_of(batch));
        let penalty = conservative_penalty(&q, &batch.actions);
        CqlTerms { q, td, penalty }
    }

    pub fn loss(&self, terms: &CqlTerms) -> Tensor {
        &terms.td + &terms.penalty * self.alpha
    }
}

/// The statistics a CQL step logs (ExID's too).
pub fn stats(terms: &CqlTerms, batch: &Batch) -> Stats {
    vec![
        ("td_loss", terms.td.detach()),
        ("cql_penalty", terms.penalty.detach()),
        ("q_mean", nets::batch_mean(&nets::q_taken(&terms.q, &batch.actions)).detach()),
        // The batch's largest |Q(s,·)|: what the run's divergence check reads beside q_mean.
        ("q_abs_max", nets::batch_max(&terms.q.detach().abs())),
    ]
}

impl<N: Module> Learner for Cql<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let terms = self.terms(batch);
        let loss = self.loss(&terms);
        self.critic.step(&loss);
        stats(&terms, batch)
    }

    super::checkpoint_is_the_critic!(scores);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conservative_penalty_by_hand() {
        let q = Tensor::from_slice2(&[[0.0f32, 0.0], [1.0, 3.0]]);
        let actions = Tensor::from_slice(&[0i64, 1]);
        // Row 0: ln 2 − 0; row 1: ln(e + e³) − 3.
        let expected = (2f64.ln() + ((1f64.exp() + 3f64.exp()).ln() - 3.0)) / 2.0;
        let got = conservative_penalty(&q, &actions).double_value(&[]);
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
    }
}

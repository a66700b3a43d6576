//! CQL-SAC (Kumar, Zhou, Tucker & Levine 2020, "Conservative Q-Learning for Offline RL", CQL(H)
//! for continuous actions), on the SAC of `sac`. The conservative penalty is really added to the
//! critic loss (the ExID authors' Sales Promotion script configures it and never adds it).
//!
//! For each critic k, with N actions per state from each of: uniform on [−1, 1]^d, π(·|s) and
//! π(·|s') (importance-weighted by their densities):
//!   P_k = mean_s [ log Σ_j exp(Q_k(s, a_j) − log μ(a_j)) − Q_k(s, a_data) ],
//!   L_Q = L_SAC + α_cql · (P_1 + P_2).
//!
//! Settings: α_cql 5.0 and N 10 (Kumar et al.'s MuJoCo `min_q_weight` and `num_random`), actor
//! lr 3e-5, critic lr 3e-4 (ExID's continuous extension). Deviation: 1. a fixed α_cql (no
//! Lagrange variant).

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::Tensor;

use super::pack::{self, SeedStreams, Stack};
use super::sac::{CriticTerms, Sac, SacConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

/// One critic's P_k = mean_s [ log Σ_j exp(Q_k(s, a_j) − log μ(a_j)) − Q_k(s, a_data) ], from the
/// proposals' importance-weighted values Q_k(s, a_j) − log μ(a_j), [B, M], and Q_k(s, a_data), [B]
/// (a stack's with a leading seed axis).
pub fn conservative_penalty(weighted: &Tensor, data: &Tensor) -> Tensor {
    nets::batch_mean(&(weighted.logsumexp([-1], false) - data))
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct CqlSacConfig {
    /// SAC's settings, written flat beside CQL's; ExID's continuous extension sets the actor's
    /// learning rate to 3e-5 (critic and temperature 3e-4, the rest SAC's).
    #[serde(flatten)]
    pub sac: SacConfig,
    /// Weight α_cql of the conservative penalty. Default 5.0 (Kumar et al., MuJoCo).
    pub cql_alpha: f64,
    /// Actions sampled per state from each proposal. Default 10 (Kumar et al.).
    pub cql_samples: i64,
}

impl Default for CqlSacConfig {
    fn default() -> Self {
        CqlSacConfig { sac: SacConfig { actor_lr: 3e-5, ..SacConfig::default() }, cql_alpha: 5.0, cql_samples: 10 }
    }
}

pub struct CqlSac<N: Module = Mlp> {
    pub sac: Sac<N>,
    /// Uniform proposal actions.
    proposals: SeedStreams,
    alpha: f64,
    samples: i64,
}

impl CqlSac {
    pub fn new(spec: &Spec, config: &CqlSacConfig) -> Result<CqlSac> {
        Ok(CqlSac {
            sac: Sac::new(spec, &config.sac)?,
            proposals: SeedStreams::single("proposals", crate::seed::rng(spec.seed, "cql-uniform-actions")),
            alpha: config.cql_alpha,
            samples: config.cql_samples.max(1),
        })
    }
}

impl Stack for CqlSac {
    type Stacked = CqlSac<StackedMlp>;

    fn stacked(&self, seeds: i64) -> CqlSac<StackedMlp> {
        CqlSac { sac: self.sac.stacked(seeds), proposals: self.proposals.stacked(seeds), alpha: self.alpha, samples: self.samples }
    }
}

impl<N: Module> CqlSac<N> {
    /// P_1 + P_2 on the batch (with gradient into the critics).
    pub fn penalty(&mut self, terms: &CriticTerms, batch: &Batch) -> Tensor {
        // Shapes lead with a stack's seed axis, if any: `lead` is [] or [K].
        let size = terms.states.size();
        let (lead, b) = (&size[..size.len() - 2], size[size.len() - 2]);
        let (n, d) = (self.samples, self.sac.space.dims);
        let shape = |tail: &[i64]| [lead, tail].concat();
        let repeat = |x: &Tensor| {
            let width = *x.size().last().expect("rows of values");
            x.unsqueeze(-2).expand(shape(&[b, n, width]), false).reshape(shape(&[b * n, width]))
        };
        let states = repeat(&terms.states);
        let next = repeat(&self.sac.space.standardise(&batch.next_observations));
        let uniform = self.proposals.uniform_tensor(&shape(&[b * n, d]), |u| u * 2.0 - 1.0);
        let uniform_density = d as f64 * 0.5f64.ln();
        let ((here, here_log), (there, there_log)) = tch::no_grad(|| (self.sac.actor.sample(&states, &mut self.sac.noise), self.sac.actor.sample(&next, &mut self.sac.noise)));
        let (u1, u2) = self.sac.critic.q(&states, &uniform);
        let (h1, h2) = self.sac.critic.q(&states, &here);
        let (t1, t2) = self.sac.critic.q(&states, &there);
        let per_critic = |u: &Tensor, h: &Tensor, t: &Tensor, data: &Tensor| {
            let rows = shape(&[b, n]);
            let weighted = Tensor::cat(&[(u - uniform_density).view(rows.as_slice()), (h - &here_log).view(rows.as_slice()), (t - &there_log).view(rows.as_slice())], -1);
            conservative_penalty(&weighted, data)
        };
        per_critic(&u1, &h1, &t1, &terms.q1) + per_critic(&u2, &h2, &t2, &terms.q2)
    }

    pub fn critic_loss(&self, terms: &CriticTerms, penalty: &Tensor) -> Tensor {
        &terms.td + penalty * self.alpha
    }

    pub fn streams(&self) -> serde_json::Value {
        pack::streams_json(&[&self.sac.noise, &self.proposals])
    }

    pub fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.sac.noise.load(streams)?;
        self.proposals.load(streams)
    }
}

impl<N: Module> Learner for CqlSac<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let terms = self.sac.critic_terms(batch);
        let penalty = self.penalty(&terms, batch);
        self.sac.critic.step(&self.critic_loss(&terms, &penalty));
        self.sac.critic.update_targets();
        let (actor_loss, log_prob) = self.sac.actor_step(&terms.states);
        let mut stats = self.sac.stats(&terms, actor_loss, log_prob);
        stats.push(("cql_penalty", penalty.detach()));
        stats
    }

    super::acts_through!(sac);

    fn state(&self) -> Vec<(String, Tensor)> {
        self.sac.state()
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.sac.load_state(state)
    }

    fn streams(&self) -> serde_json::Value {
        CqlSac::streams(self)
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        CqlSac::load_streams(self, streams)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conservative_penalty_by_hand() {
        // Row 0: log(e⁰ + e⁰) − 0 = ln 2; row 1: log(e¹ + e³) − 2.
        let weighted = Tensor::from_slice2(&[[0.0f32, 0.0], [1.0, 3.0]]);
        let data = Tensor::from_slice(&[0.0f32, 2.0]);
        let expected = (2f64.ln() + ((1f64.exp() + 3f64.exp()).ln() - 2.0)) / 2.0;
        let got = conservative_penalty(&weighted, &data).double_value(&[]);
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
    }
}

//! Critic-Regularized Regression (CRR: Wang et al. 2020, "Critic Regularized Regression"), for
//! discrete actions as in Schweighofer et al.'s OfflineRL suite. A policy π is trained by
//! behaviour cloning weighted by the critic's judgement of each data action, and a critic by TD
//! with the policy's own expectation at s′:
//!
//! A(s,a) = Q(s,a) − (1/m)·Σ_{j=1..m} Q(s, a_j),  a_j ~ π(·|s)   (m = 4 sampled actions)
//! f = 1[A(s, a_data) > 0] (binary, the default)  or  min(exp(A(s, a_data)/β), 20) (exp)
//! L_π = −mean_s f · log π(a_data|s)
//! y = r + γ·(1 − terminated)·Σ_a π'(a|s′)·Q'(s′, a);  L_Q = Huber(Q(s, a_data), y)
//! π′ and Q′ are hard copies every `target_every` steps. It acts by argmax_a π(a|s).
//!
//! Checked against kschweig/OfflineRL 05715d2, source/agents/crr.py (binary filter, m = 4,
//! mean baseline, policy update before the critic's, targets copied every 100 steps).
//! Deviations: 1. the critic's target is the expectation under π′ (the paper's V(s′) =
//! E_{a′~π}Q(s′,a′), exact for a few discrete actions), where the reference bootstraps from one
//! sampled a′; 2. it acts greedily on π (evaluations here are deterministic), where the reference
//! samples from π; 3. exid's 3×256 SELU networks; 4. the exp variant's clip at 20 is Wang et al.'s.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::dqn::{QCritic, QCriticConfig};
use super::pack::SeedStreams;
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Filter {
    /// f = 1[A > 0] (Wang et al.'s binary CRR; the reference's choice).
    Binary,
    /// f = min(exp(A/β), 20).
    Exp,
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct CrrConfig {
    /// The Q-critic's settings, written flat (`lr`, `gamma`, `target_every`, `hidden`); the
    /// policy shares its learning rate (the reference: 1e-4), hidden widths (deviation 3) and
    /// target copies (reference).
    #[serde(flatten)]
    pub critic: QCriticConfig,
    /// The advantage filter. Default binary (reference).
    pub filter: Filter,
    /// Temperature β of the exp filter. Default 1 (reference).
    pub beta: f64,
    /// Actions sampled from π for the advantage's baseline. Default 4 (reference).
    pub samples: u64,
}

impl Default for CrrConfig {
    fn default() -> Self {
        CrrConfig { critic: QCriticConfig::default(), filter: Filter::Binary, beta: 1.0, samples: 4 }
    }
}

/// Actions drawn from the rows of `probabilities` [B, A] by inverse CDF, given uniforms [m, B]:
/// [m, B] indices (a stack's: [K, B, A] and [K, m, B] give [K, m, B]).
pub fn sample_actions(probabilities: &Tensor, uniforms: &Tensor) -> Tensor {
    let cumulative = probabilities.cumsum(-1, Kind::Float).unsqueeze(-3);
    let actions = *probabilities.size().last().expect("an action axis");
    uniforms.unsqueeze(-1).ge_tensor(&cumulative).sum_dim_intlist([-1i64].as_slice(), false, Kind::Int64).clamp_max(actions - 1)
}

/// A(s, a_data) = Q(s, a_data) − mean_j Q(s, a_j), with the sampled actions [m, B] (a stack's:
/// Q [K, B, A], sampled [K, m, B]).
pub fn advantage(q: &Tensor, actions: &Tensor, sampled: &Tensor) -> Tensor {
    let mut expanded = sampled.size();
    expanded.push(*q.size().last().expect("an action axis"));
    let baseline = q.unsqueeze(-3).expand(expanded.as_slice(), false).gather(-1, &sampled.unsqueeze(-1), false).squeeze_dim(-1).mean_dim([-2i64].as_slice(), false, Kind::Float);
    nets::q_taken(q, actions) - baseline
}

/// The filter f of the advantages.
pub fn filter_weights(advantage: &Tensor, filter: Filter, beta: f64) -> Tensor {
    match filter {
        Filter::Binary => advantage.gt(0.0).to_kind(Kind::Float),
        Filter::Exp => (advantage / beta).exp().clamp_max(20.0),
    }
}

/// −mean_s f · log π(a_data|s)
pub fn weighted_cloning_loss(logits: &Tensor, actions: &Tensor, weights: &Tensor) -> Tensor {
    -nets::batch_mean(&(nets::q_taken(&logits.log_softmax(-1, Kind::Float), actions) * weights))
}

/// y = r + γ(1 − terminated)·Σ_a π'(a|s′)Q'(s′, a)
pub fn expected_target(rewards: &Tensor, terminated: &Tensor, next_policy_logits: &Tensor, next_target_q: &Tensor, gamma: f64) -> Tensor {
    let value = (next_policy_logits.softmax(-1, Kind::Float) * next_target_q).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float);
    rewards + (1.0 - terminated) * value * gamma
}

pub struct Crr<N: Module = Mlp> {
    critic: QCritic<N>,
    store: nn::VarStore,
    policy: N,
    target_store: nn::VarStore,
    target_policy: N,
    optimizer: Adam,
    config: CrrConfig,
    /// The baseline's sampled actions.
    samples: SeedStreams,
}

impl Crr {
    pub fn new(spec: &Spec, config: &CrrConfig) -> Crr {
        let mut rng = crate::seed::rng(spec.seed, "policy-init");
        let store = nn::VarStore::new(Device::Cpu);
        let policy = Mlp::new(&(store.root() / "policy"), spec.observation_dim, &config.critic.hidden, spec.actions, &mut rng);
        let mut target_store = nn::VarStore::new(Device::Cpu);
        let target_policy = Mlp::new(&(target_store.root() / "policy"), spec.observation_dim, &config.critic.hidden, spec.actions, &mut rng);
        nets::hard_update(&mut target_store, &store);
        let optimizer = Adam::new(&store, config.critic.lr);
        Crr {
            critic: QCritic::new(spec, &config.critic, false),
            store,
            policy,
            target_store,
            target_policy,
            optimizer,
            config: config.clone(),
            samples: SeedStreams::single("baseline_actions", crate::seed::rng(spec.seed, "crr-baseline-actions")),
        }
    }
}

impl super::pack::Stack for Crr {
    type Stacked = Crr<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Crr<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let policy = StackedMlp::like(&(store.root() / "policy"), &self.policy, seeds);
        let target_store = nn::VarStore::new(Device::Cpu);
        let target_policy = StackedMlp::like(&(target_store.root() / "policy"), &self.target_policy, seeds);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        let samples = self.samples.stacked(seeds);
        Crr { critic: self.critic.stacked(seeds), store, policy, target_store, target_policy, optimizer, config: self.config.clone(), samples }
    }
}

impl<N: Module> Learner for Crr<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let rows = *batch.actions.size().last().expect("a batch axis");
        let m = self.config.samples as i64;
        let uniforms = Tensor::from_slice(&self.samples.uniforms((m * rows) as usize));
        let uniforms = if self.samples.is_stacked() { uniforms.view([-1, m, rows]) } else { uniforms.view([m, rows]) };
        let logits = self.policy.forward(&batch.observations);
        let weights = tch::no_grad(|| {
            let q = self.critic.q(&batch.observations);
            let sampled = sample_actions(&logits.softmax(-1, Kind::Float), &uniforms);
            filter_weights(&advantage(&q, &batch.actions, &sampled), self.config.filter, self.config.beta)
        });
        let policy_loss = weighted_cloning_loss(&logits, &batch.actions, &weights);
        self.optimizer.seeds_step(&policy_loss);

        let y = tch::no_grad(|| {
            let next_logits = self.target_policy.forward(&batch.next_observations);
            expected_target(&batch.rewards, &batch.terminated, &next_logits, &self.critic.target.forward(&batch.next_observations), self.config.critic.gamma)
        });
        let q = self.critic.q(&batch.observations);
        let q_data = nets::q_taken(&q, &batch.actions);
        let td = nets::huber(&q_data, &y);
        self.critic.step(&td);
        // The critic counts the steps; both targets are copied on the same ones.
        if self.critic.updates.is_multiple_of(self.config.critic.target_every.max(1)) {
            nets::hard_update(&mut self.target_store, &self.store);
        }
        vec![
            ("td_loss", td.detach()),
            ("policy_loss", policy_loss.detach()),
            ("filter_share", nets::batch_mean(&weights)),
            ("q_mean", nets::batch_mean(&q_data).detach()),
            ("q_abs_max", nets::batch_max(&q.detach().abs())),
        ]
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.policy.forward(states)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.critic.state("critic");
        state.extend(super::store_state("policy.online", &self.store));
        state.extend(super::store_state("policy.target", &self.target_store));
        state.extend(super::optimizer_state("policy.adam", &self.optimizer));
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.critic.load_state("critic", state)?;
        super::load_store("policy.online", &mut self.store, state)?;
        super::load_store("policy.target", &mut self.target_store, state)?;
        super::load_optimizer("policy.adam", &mut self.optimizer, state)
    }

    fn streams(&self) -> serde_json::Value {
        self.samples.json()
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.samples.load(streams)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_advantage_filters_and_targets_by_hand() {
        let probabilities = Tensor::from_slice2(&[[0.25f32, 0.75], [1.0, 0.0]]);
        // Row 0: u = 0.1 → action 0, u = 0.5 → action 1; row 1 always action 0.
        let sampled = sample_actions(&probabilities, &Tensor::from_slice2(&[[0.1f32, 0.9], [0.5, 0.3]]));
        assert_eq!(Vec::<i64>::try_from(&sampled.view([-1])).unwrap(), [0, 0, 1, 0]);

        let q = Tensor::from_slice2(&[[1.0f32, 3.0], [2.0, 5.0]]);
        let actions = Tensor::from_slice(&[1i64, 0]);
        // Row 0: 3 − (1 + 3)/2 = 1; row 1: 2 − (2 + 2)/2 = 0 (not above 0: filtered out).
        let a = advantage(&q, &actions, &sampled);
        assert_eq!(Vec::<f32>::try_from(&a).unwrap(), [1.0, 0.0]);
        assert_eq!(Vec::<f32>::try_from(&filter_weights(&a, Filter::Binary, 1.0)).unwrap(), [1.0, 0.0]);
        let exp = Vec::<f32>::try_from(&filter_weights(&Tensor::from_slice(&[1.0f32, 5.0]), Filter::Exp, 0.5)).unwrap();
        assert!((exp[0] - 2f32.exp()).abs() < 1e-5 && exp[1] == 20.0, "{exp:?}");

        // −(log 0.75·1 + log 1·0)/2 with logits [0, ln 3] and [0, −inf-ish].
        let logits = Tensor::from_slice2(&[[0.0f32, 3f32.ln()], [0.0, -100.0]]);
        let loss = weighted_cloning_loss(&logits, &actions, &Tensor::from_slice(&[1.0f32, 0.0])).double_value(&[]);
        assert!((loss - (-(0.75f64.ln()) / 2.0)).abs() < 1e-6, "{loss}");

        // y = 1 + 0.5·(0.25·2 + 0.75·4) = 2.75; a terminated row is r.
        let y = expected_target(&Tensor::from_slice(&[1.0f32, 7.0]), &Tensor::from_slice(&[0.0f32, 1.0]), &Tensor::from_slice2(&[[0.0f32, 3f32.ln()], [0.0, 0.0]]), &Tensor::from_slice2(&[[2.0f32, 4.0], [9.0, 9.0]]), 0.5);
        let y = Vec::<f32>::try_from(&y).unwrap();
        assert!((y[0] - 2.75).abs() < 1e-6 && y[1] == 7.0, "{y:?}");
    }
}

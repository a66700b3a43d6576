//! SAC (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications"), offline on a fixed
//! dataset, and the actor-critic pieces CQL-SAC, TD3+BC and continuous ExID share.
//!
//! Actions live in [−1, 1]^d inside the learner (the tanh-squashed Gaussian's range) and are mapped
//! linearly onto the environment's box [low, high] when acting; dataset actions are mapped the
//! other way. Observations are standardised with the dataset's mean and standard deviation.
//!
//! Critic:  y = r + γ(1 − terminated)·(min_k Q'_k(s', a') − α log π(a'|s')),  a' ~ π(·|s');
//!          L_Q = Σ_k mean (Q_k(s,a) − y)².
//! Actor:   L_π = mean (α log π(a|s) − min_k Q_k(s, a)),  a ~ π(·|s) (reparameterised).
//! Entropy: L_α = −mean log α · (log π(a|s) + H̄)  (automatic tuning, target H̄ = −d).
//! Targets: Polyak averaging with τ every step.
//!
//! Deviations: 1. three hidden layers of 256 (the ExID continuous extension's networks) rather
//! than SAC's two; 2. log σ clamped to [−5, 2].

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::pack::{SeedStreams, Stack};
use super::{ContinuousSpace, Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::input_error;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Activation, Mlp, Normal};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Actor Adam learning rate. Default 3e-4 (Haarnoja et al.).
    pub actor_lr: f64,
    /// Critic Adam learning rate. Default 3e-4 (Haarnoja et al.).
    pub critic_lr: f64,
    /// Entropy-temperature Adam learning rate. Default 3e-4 (Haarnoja et al.).
    pub alpha_lr: f64,
    /// Discount γ. Default 0.99.
    pub gamma: f64,
    /// Polyak rate τ of the target critics. Default 5e-3 (Haarnoja et al.; ExID's extension).
    pub tau: f64,
    /// Hidden widths of actor and critics. Default [256, 256, 256] (ExID's extension).
    pub hidden: Vec<i64>,
    /// Initial temperature α. Default 1.0.
    pub initial_alpha: f64,
}

impl Default for SacConfig {
    fn default() -> Self {
        SacConfig { actor_lr: 3e-4, critic_lr: 3e-4, alpha_lr: 3e-4, gamma: 0.99, tau: 5e-3, hidden: vec![256, 256, 256], initial_alpha: 1.0 }
    }
}

/// The space a continuous learner acts in, as tensors.
pub struct Space {
    low: Tensor,
    high: Tensor,
    mean: Tensor,
    std: Tensor,
    pub dims: i64,
}

impl Space {
    pub fn new(spec: &Spec) -> Result<Space> {
        let space = spec.continuous.as_ref().ok_or_else(|| input_error!("continuous learners need a continuous action space (its bounds) and the dataset's statistics"))?;
        Space::of(space, spec.actions)
    }

    /// The space of `dims` action dimensions described by `space`.
    pub fn of(space: &ContinuousSpace, dims: i64) -> Result<Space> {
        let ContinuousSpace { low, high, observation_mean, observation_std } = space;
        if low.len() as i64 != dims || high.len() != low.len() || low.iter().zip(high).any(|(l, h)| !(h > l)) {
            return Err(input_error!("the action bounds {low:?}..{high:?} do not describe {dims} action dimension(s) with low < high"));
        }
        let std = crate::data::usable_scale(observation_std);
        Ok(Space {
            low: Tensor::from_slice(low),
            high: Tensor::from_slice(high),
            mean: Tensor::from_slice(observation_mean),
            std: Tensor::from_slice(&std),
            dims,
        })
    }

    /// The same space (its tensors shared), for a stack of the learner that acts in it.
    pub fn shared(&self) -> Space {
        Space { low: self.low.shallow_clone(), high: self.high.shallow_clone(), mean: self.mean.shallow_clone(), std: self.std.shallow_clone(), dims: self.dims }
    }

    pub fn standardise(&self, observations: &Tensor) -> Tensor {
        (observations - &self.mean) / &self.std
    }

    /// A batch as the learners read it: standardised states and next states, actions in [−1, 1].
    pub fn inputs(&self, batch: &Batch) -> (Tensor, Tensor, Tensor) {
        (self.standardise(&batch.observations), self.standardise(&batch.next_observations), self.to_unit(&batch.actions))
    }

    /// Environment units → [−1, 1] (clamped just inside, where atanh stays finite).
    pub fn to_unit(&self, actions: &Tensor) -> Tensor {
        ((actions - &self.low) / (&self.high - &self.low) * 2.0 - 1.0).clamp(-0.999_999, 0.999_999)
    }

    pub fn from_unit(&self, unit: &Tensor) -> Tensor {
        &self.low + (unit + 1.0) * 0.5 * (&self.high - &self.low)
    }
}

/// A tanh-squashed Gaussian policy; `N` is one seed's [`Mlp`] or a stack's ([`StackedMlp`]).
pub struct Actor<N: Module = Mlp> {
    pub store: nn::VarStore,
    pub net: N,
    pub optimizer: Adam,
    dims: i64,
}

impl Actor {
    pub fn new(spec: &Spec, hidden: &[i64], lr: f64, outputs_per_dim: i64, rng: &mut impl rand::Rng) -> Actor {
        let store = nn::VarStore::new(Device::Cpu);
        let net = Mlp::with_activation(&(store.root() / "actor"), spec.observation_dim, hidden, spec.actions * outputs_per_dim, Activation::Relu, rng);
        let optimizer = Adam::new(&store, lr);
        Actor { store, net, optimizer, dims: spec.actions }
    }

    /// An actor of `seeds` stacked copies of this one's shape (values set from the members' states).
    pub fn stacked(&self, seeds: i64) -> Actor<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let net = StackedMlp::like(&(store.root() / "actor"), &self.net, seeds);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        Actor { store, net, optimizer, dims: self.dims }
    }
}

impl<N: Module> Actor<N> {
    fn mean_log_std(&self, states: &Tensor) -> (Tensor, Tensor) {
        let out = self.net.forward(states);
        let mean = out.narrow(-1, 0, self.dims);
        let log_std = out.narrow(-1, self.dims, self.dims).clamp(-5.0, 2.0);
        (mean, log_std)
    }

    /// A reparameterised sample in [−1, 1]^d and its log-density (with tanh's correction), noise
    /// from `noise`.
    pub fn sample(&self, states: &Tensor, noise: &mut impl Normal) -> (Tensor, Tensor) {
        let (mean, log_std) = self.mean_log_std(states);
        let noise = noise.normal(&mean.size(), 1.0);
        let pre = &mean + log_std.exp() * &noise;
        let action = pre.tanh();
        let log_prob = squashed_log_prob(&noise, &log_std, &action);
        (action, log_prob)
    }

    /// tanh of the mean: the action taken at evaluation.
    pub fn deterministic(&self, states: &Tensor) -> Tensor {
        self.mean_log_std(states).0.tanh()
    }

    /// A deterministic actor's output (TD3+BC): tanh of the network.
    pub fn squashed(&self, states: &Tensor) -> Tensor {
        self.net.forward(states).tanh()
    }

    /// A step on the actor's loss (one value per seed).
    pub fn step(&mut self, loss: &Tensor) {
        self.optimizer.seeds_step(loss);
    }
}

/// Two Q-networks over (s, a), their Polyak targets and one optimizer.
pub struct TwinCritic<N: Module = Mlp> {
    pub store: nn::VarStore,
    pub q1: N,
    pub q2: N,
    target_store: nn::VarStore,
    t1: N,
    t2: N,
    pub optimizer: Adam,
    tau: f64,
}

impl TwinCritic {
    pub fn new(spec: &Spec, hidden: &[i64], lr: f64, tau: f64, rng: &mut impl rand::Rng) -> TwinCritic {
        let inputs = spec.observation_dim + spec.actions;
        let store = nn::VarStore::new(Device::Cpu);
        let q1 = Mlp::with_activation(&(store.root() / "q1"), inputs, hidden, 1, Activation::Relu, rng);
        let q2 = Mlp::with_activation(&(store.root() / "q2"), inputs, hidden, 1, Activation::Relu, rng);
        let mut target_store = nn::VarStore::new(Device::Cpu);
        let t1 = Mlp::with_activation(&(target_store.root() / "q1"), inputs, hidden, 1, Activation::Relu, rng);
        let t2 = Mlp::with_activation(&(target_store.root() / "q2"), inputs, hidden, 1, Activation::Relu, rng);
        nets::hard_update(&mut target_store, &store);
        let optimizer = Adam::new(&store, lr);
        TwinCritic { store, q1, q2, target_store, t1, t2, optimizer, tau }
    }

    /// Critics of `seeds` stacked copies of these ones' shape (values set from the members' states).
    pub fn stacked(&self, seeds: i64) -> TwinCritic<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let q1 = StackedMlp::like(&(store.root() / "q1"), &self.q1, seeds);
        let q2 = StackedMlp::like(&(store.root() / "q2"), &self.q2, seeds);
        let target_store = nn::VarStore::new(Device::Cpu);
        let t1 = StackedMlp::like(&(target_store.root() / "q1"), &self.t1, seeds);
        let t2 = StackedMlp::like(&(target_store.root() / "q2"), &self.t2, seeds);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        TwinCritic { store, q1, q2, target_store, t1, t2, optimizer, tau: self.tau }
    }
}

impl<N: Module> TwinCritic<N> {
    /// Q₁(s, a), Q₂(s, a), each [B] (a stack's [K, B]).
    pub fn q(&self, states: &Tensor, actions: &Tensor) -> (Tensor, Tensor) {
        let input = Tensor::cat(&[states, actions], -1);
        (self.q1.forward(&input).squeeze_dim(-1), self.q2.forward(&input).squeeze_dim(-1))
    }

    /// min_k Q'_k(s, a) of the targets, [B].
    pub fn target_min(&self, states: &Tensor, actions: &Tensor) -> Tensor {
        let input = Tensor::cat(&[states, actions], -1);
        self.t1.forward(&input).minimum(&self.t2.forward(&input)).squeeze_dim(-1)
    }

    /// A step on the critics' loss (one value per seed).
    pub fn step(&mut self, loss: &Tensor) {
        self.optimizer.seeds_step(loss);
    }

    pub fn update_targets(&mut self) {
        nets::soft_update(&mut self.target_store, &self.store, self.tau);
    }

    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut state = super::store_state(&format!("{prefix}.online"), &self.store);
        state.extend(super::store_state(&format!("{prefix}.target"), &self.target_store));
        state.extend(super::optimizer_state(&format!("{prefix}.adam"), &self.optimizer));
        state
    }

    pub fn load_state(&mut self, prefix: &str, state: &BTreeMap<String, Tensor>) -> Result<()> {
        super::load_store(&format!("{prefix}.online"), &mut self.store, state)?;
        super::load_store(&format!("{prefix}.target"), &mut self.target_store, state)?;
        super::load_optimizer(&format!("{prefix}.adam"), &mut self.optimizer, state)
    }
}

/// The learned temperature α = exp(log α).
pub struct Temperature {
    pub store: nn::VarStore,
    log_alpha: Tensor,
    optimizer: Adam,
    target_entropy: f64,
}

impl Temperature {
    pub fn new(initial: f64, lr: f64, dims: i64) -> Temperature {
        let store = nn::VarStore::new(Device::Cpu);
        let log_alpha = store.root().var("log_alpha", &[1], nn::Init::Const(initial.ln()));
        let optimizer = Adam::new(&store, lr);
        Temperature { store, log_alpha, optimizer, target_entropy: -(dims as f64) }
    }

    /// The temperatures of `seeds` stacked seeds, log α of shape [K, 1] (values set from the
    /// members' states).
    pub fn stacked(&self, seeds: i64) -> Temperature {
        let store = nn::VarStore::new(Device::Cpu);
        let log_alpha = store.root().zeros("log_alpha", &[seeds, 1]);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        Temperature { store, log_alpha, optimizer, target_entropy: self.target_entropy }
    }

    pub fn alpha(&self) -> Tensor {
        self.log_alpha.exp().detach()
    }

    pub fn step(&mut self, log_prob: &Tensor) {
        let loss = temperature_loss(&self.log_alpha, log_prob, self.target_entropy);
        self.optimizer.seeds_step(&loss);
    }
}

/// y = r + γ(1 − terminated)·(min_k Q'_k(s', a') − α log π(a'|s')).
pub fn soft_target(rewards: &Tensor, terminated: &Tensor, next_min_q: &Tensor, next_log_prob: &Tensor, alpha: &Tensor, gamma: f64) -> Tensor {
    let soft = next_min_q - alpha * next_log_prob;
    rewards + (1.0 - terminated) * soft * gamma
}

// The losses below reduce over the batch (the last axis), so that they serve one learner ([B]
// rows) and a stack of seeds ([K, B]) alike, one value per seed.

/// L_Q = Σ_k mean (Q_k(s,a) − y)² (SAC's and TD3's twin critics).
pub fn twin_td_loss(q1: &Tensor, q2: &Tensor, target: &Tensor) -> Tensor {
    nets::batch_mean(&(q1 - target).square()) + nets::batch_mean(&(q2 - target).square())
}

/// L_π = mean (α log π(a|s) − min_k Q_k(s, a)).
pub fn actor_loss(alpha: &Tensor, log_prob: &Tensor, q1: &Tensor, q2: &Tensor) -> Tensor {
    nets::batch_mean(&(alpha * log_prob - q1.minimum(q2)))
}

/// L_α = −mean log α · (log π(a|s) + H̄), log π without gradient.
pub fn temperature_loss(log_alpha: &Tensor, log_prob: &Tensor, target_entropy: f64) -> Tensor {
    -nets::batch_mean(&(log_alpha * (log_prob.detach() + target_entropy)))
}

/// log π(a|s) of a tanh-squashed Gaussian sample a = tanh(μ + σ·ε): the Gaussian's log-density of
/// ε per dimension minus tanh's log-Jacobian log(1 − a² + 10⁻⁶), summed over dimensions.
pub fn squashed_log_prob(noise: &Tensor, log_std: &Tensor, action: &Tensor) -> Tensor {
    let gaussian = (noise.square() * -0.5 - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist([-1].as_slice(), false, Kind::Float);
    let squash = (action.square().neg() + (1.0 + 1e-6)).log().sum_dim_intlist([-1].as_slice(), false, Kind::Float);
    gaussian - squash
}

/// The pieces of one SAC critic step (CQL-SAC and ExID add their terms to them).
pub struct CriticTerms {
    pub states: Tensor,
    pub actions: Tensor,
    pub q1: Tensor,
    pub q2: Tensor,
    pub td: Tensor,
}

pub struct Sac<N: Module = Mlp> {
    pub space: Space,
    pub actor: Actor<N>,
    pub critic: TwinCritic<N>,
    pub temperature: Temperature,
    /// Policy noise (reparameterisation) stream.
    pub noise: SeedStreams,
    gamma: f64,
}

impl Sac {
    pub fn new(spec: &Spec, config: &SacConfig) -> Result<Sac> {
        let mut rng = crate::seed::rng(spec.seed, "actor-critic-init");
        Ok(Sac {
            space: Space::new(spec)?,
            actor: Actor::new(spec, &config.hidden, config.actor_lr, 2, &mut rng),
            critic: TwinCritic::new(spec, &config.hidden, config.critic_lr, config.tau, &mut rng),
            temperature: Temperature::new(config.initial_alpha, config.alpha_lr, spec.actions),
            noise: SeedStreams::single("policy_noise", crate::seed::rng(spec.seed, "sac-policy-noise")),
            gamma: config.gamma,
        })
    }
}

impl Stack for Sac {
    type Stacked = Sac<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Sac<StackedMlp> {
        Sac {
            space: self.space.shared(),
            actor: self.actor.stacked(seeds),
            critic: self.critic.stacked(seeds),
            temperature: self.temperature.stacked(seeds),
            noise: self.noise.stacked(seeds),
            gamma: self.gamma,
        }
    }
}

impl<N: Module> Sac<N> {
    pub fn critic_terms(&mut self, batch: &Batch) -> CriticTerms {
        let (states, next, actions) = self.space.inputs(batch);
        let target = tch::no_grad(|| {
            let (next_actions, next_log_prob) = self.actor.sample(&next, &mut self.noise);
            soft_target(&batch.rewards, &batch.terminated, &self.critic.target_min(&next, &next_actions), &next_log_prob, &self.temperature.alpha(), self.gamma)
        });
        let (q1, q2) = self.critic.q(&states, &actions);
        let td = twin_td_loss(&q1, &q2, &target);
        CriticTerms { states, actions, q1, q2, td }
    }

    /// The actor and temperature steps on the batch's (standardised) states.
    pub fn actor_step(&mut self, states: &Tensor) -> (Tensor, Tensor) {
        let (actions, log_prob) = self.actor.sample(states, &mut self.noise);
        let (q1, q2) = self.critic.q(states, &actions);
        let loss = actor_loss(&self.temperature.alpha(), &log_prob, &q1, &q2);
        self.actor.step(&loss);
        self.temperature.step(&log_prob);
        (loss.detach(), nets::batch_mean(&log_prob).detach())
    }

    pub fn stats(&self, terms: &CriticTerms, actor_loss: Tensor, log_prob: Tensor) -> Stats {
        vec![
            ("td_loss", terms.td.detach()),
            ("actor_loss", actor_loss),
            ("q_mean", nets::batch_mean(&terms.q1).detach()),
            ("alpha", self.temperature.alpha().squeeze_dim(-1)),
            ("log_prob", log_prob),
        ]
    }

    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.critic.state("critic");
        state.extend(super::trained_state("actor", &self.actor.store, &self.actor.optimizer));
        state.extend(super::trained_state("temperature", &self.temperature.store, &self.temperature.optimizer));
        state
    }

    pub fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.critic.load_state("critic", state)?;
        super::load_trained("actor", &mut self.actor.store, &mut self.actor.optimizer, state)?;
        super::load_trained("temperature", &mut self.temperature.store, &mut self.temperature.optimizer, state)
    }

    /// The deterministic action in environment units, [B, d].
    pub fn act(&self, states: &Tensor) -> Tensor {
        self.space.from_unit(&self.actor.deterministic(&self.space.standardise(states)))
    }

    /// min_k Q_k(s, π(s)), [B, 1].
    pub fn value(&self, states: &Tensor) -> Tensor {
        let states = self.space.standardise(states);
        let (q1, q2) = self.critic.q(&states, &self.actor.deterministic(&states));
        q1.minimum(&q2).unsqueeze(-1)
    }
}

impl<N: Module> Learner for Sac<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let terms = self.critic_terms(batch);
        self.critic.step(&terms.td);
        self.critic.update_targets();
        let (actor_loss, log_prob) = self.actor_step(&terms.states);
        self.stats(&terms, actor_loss, log_prob)
    }

    fn action_scores(&self, states: &Tensor) -> Tensor {
        self.value(states)
    }

    fn act(&self, states: &Tensor) -> Tensor {
        Sac::act(self, states)
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        Sac::state(self)
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        Sac::load_state(self, state)
    }

    fn streams(&self) -> serde_json::Value {
        self.noise.json()
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.noise.load(streams)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(t: &Tensor) -> f64 {
        t.double_value(&[])
    }

    #[test]
    fn soft_target_and_twin_loss_by_hand() {
        // y = r + γ(1 − done)(min Q' − α log π): row 0: 1 + 0.5·(2 − 0.1·(−1)) = 2.05; row 1 ends: 3.
        let alpha = Tensor::from_slice(&[0.1f32]);
        let y = soft_target(&Tensor::from_slice(&[1.0f32, 3.0]), &Tensor::from_slice(&[0.0f32, 1.0]), &Tensor::from_slice(&[2.0f32, 9.0]), &Tensor::from_slice(&[-1.0f32, 4.0]), &alpha, 0.5);
        let y = Vec::<f32>::try_from(&y).unwrap();
        assert!((y[0] - 2.05).abs() < 1e-6 && y[1] == 3.0, "{y:?}");
        // Σ_k mean (Q_k − y)²: Q1 off by (1, 0), Q2 by (0, 2): 0.5 + 2 = 2.5.
        let target = Tensor::from_slice(&[1.0f32, 1.0]);
        let loss = twin_td_loss(&Tensor::from_slice(&[2.0f32, 1.0]), &Tensor::from_slice(&[1.0f32, 3.0]), &target);
        assert!((scalar(&loss) - 2.5).abs() < 1e-7);
    }

    #[test]
    fn actor_and_temperature_losses_by_hand() {
        // mean(α log π − min(Q1, Q2)) with α 0.5: row 0: 0.5·(−2) − 1 = −2; row 1: 0.5·2 − (−1) = 2 → 0.
        let alpha = Tensor::from_slice(&[0.5f32]);
        let log_prob = Tensor::from_slice(&[-2.0f32, 2.0]);
        let loss = actor_loss(&alpha, &log_prob, &Tensor::from_slice(&[1.0f32, 4.0]), &Tensor::from_slice(&[3.0f32, -1.0]));
        assert!(scalar(&loss).abs() < 1e-7, "{}", scalar(&loss));
        // −mean log α·(log π + H̄), H̄ = −1: log α = 0.3: −0.3·((−2 − 1) + (2 − 1))/2 = 0.3.
        let log_alpha = Tensor::from_slice(&[0.3f32]);
        assert!((scalar(&temperature_loss(&log_alpha, &log_prob, -1.0)) - 0.3).abs() < 1e-6);
    }

    #[test]
    fn squashed_log_prob_by_hand() {
        // One dimension, ε = 0, log σ = 0, a = tanh(0) = 0: log N(0; 0, 1) − log(1 − 0 + 1e-6).
        let zero = Tensor::zeros([1, 1], (Kind::Float, Device::Cpu));
        let got = scalar(&squashed_log_prob(&zero, &zero, &zero));
        let expected = -0.5 * (2.0 * std::f64::consts::PI).ln() - (1.0f64 + 1e-6).ln();
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
        // a = 0.5 with ε = 1, log σ = 0.2: −0.5 − 0.2 − ½ln 2π − ln(1 − 0.25 + 1e-6).
        let got = scalar(&squashed_log_prob(&Tensor::from_slice2(&[[1.0f32]]), &Tensor::from_slice2(&[[0.2f32]]), &Tensor::from_slice2(&[[0.5f32]])));
        let expected = -0.5 - 0.2 - 0.5 * (2.0 * std::f64::consts::PI).ln() - (0.75f64 + 1e-6).ln();
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    }
}

//! TD3+BC (Fujimoto & Gu 2021, "A Minimalist Approach to Offline Reinforcement Learning"): TD3
//! (twin critics, target policy smoothing, delayed actor updates) with a behaviour-cloning term in
//! the actor's loss, on the actor-critic pieces of `sac`. [`Td3`], TD3's actor-critic itself, is
//! shared with A2PR and CPED.
//!
//! Critic: y = r + γ(1 − terminated)·min_k Q'_k(s', clip(π'(s') + clip(ε, −c, c), −1, 1)),
//!         ε ~ N(0, σ²);  L_Q = Σ_k mean (Q_k(s,a) − y)².
//! Actor (every `policy_delay` steps): λ = α / mean|Q_1(s, π(s))| (no gradient);
//!         L_π = −λ·mean Q_1(s, π(s)) + mean (π(s) − a)²; then Polyak updates of all targets.
//! Settings: α 2.5, σ 0.2, c 0.5, delay 2, lr 3e-4, τ 5e-3 (the paper's). Actions in [−1, 1];
//! states standardised with the dataset's statistics (as the paper does).
//! Deviation: 1. three hidden layers of 256 (ExID's extension) rather than two.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::pack::{SeedStreams, Stack};
use super::sac::{Actor, Space, TwinCritic};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Activation, Mlp, Normal};

/// λ = α / mean|Q| (no gradient, at least 10⁻⁶ in the denominator), one per seed ([] or a
/// stack's [K]): TD3+BC's weight of the Q term, which makes the actor's loss independent of the
/// scale of the returns (A2PR uses it too). The quotient is taken in f64 and rounded to f32, as
/// the f32 loss reads an f64 weight.
pub fn q_weight(q: &Tensor, alpha: f64) -> Tensor {
    let scale = nets::batch_mean(&q.abs()).detach().to_kind(Kind::Double);
    // max(scale, 1e-6), a NaN scale taking 1e-6 (as f64::max does).
    let scale = scale.where_self(&scale.ge(1e-6), &Tensor::from(1e-6f64));
    (Tensor::from(alpha) / scale).to_kind(Kind::Float)
}

/// L_π = −λ·mean Q_1(s, π(s)) + mean (π(s) − a)², λ = [`q_weight`]; returns (L_π, the BC term).
pub fn actor_loss(q: &Tensor, policy: &Tensor, actions: &Tensor, alpha: f64) -> (Tensor, Tensor) {
    let lambda = q_weight(q, alpha);
    let bc = nets::rows_mean(&(policy - actions).square());
    (-nets::batch_mean(q) * lambda + &bc, bc)
}

/// TD3's settings, shared by the learners built on [`Td3`]; each of them nests these flat (keys
/// `actor_lr`, `gamma`, … beside its own) with its own paper's defaults.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Td3Config {
    /// Actor Adam learning rate. Default 3e-4 (Fujimoto & Gu).
    pub actor_lr: f64,
    /// Critic Adam learning rate. Default 3e-4 (Fujimoto & Gu).
    pub critic_lr: f64,
    /// Discount γ. Default 0.99.
    pub gamma: f64,
    /// Polyak rate τ. Default 5e-3.
    pub tau: f64,
    /// Hidden widths of actor and critics. Default [256, 256, 256] (ExID's extension).
    pub hidden: Vec<i64>,
    /// Target policy noise σ (in [−1, 1] units). Default 0.2.
    pub policy_noise: f64,
    /// Target noise clip c. Default 0.5.
    pub noise_clip: f64,
    /// Critic steps per actor step. Default 2.
    pub policy_delay: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Td3Config { actor_lr: 3e-4, critic_lr: 3e-4, gamma: 0.99, tau: 5e-3, hidden: vec![256, 256, 256], policy_noise: 0.2, noise_clip: 0.5, policy_delay: 2 }
    }
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct Td3BcConfig {
    /// TD3's settings, with the paper's defaults.
    #[serde(flatten)]
    pub td3: Td3Config,
    /// BC trade-off α. Default 2.5 (Fujimoto & Gu).
    pub alpha: f64,
}

impl Default for Td3BcConfig {
    fn default() -> Self {
        Td3BcConfig { td3: Td3Config::default(), alpha: 2.5 }
    }
}

/// TD3's actor-critic (Fujimoto, van Hoof & Meger 2018), the part TD3+BC, A2PR and CPED share: a
/// deterministic tanh actor with its Polyak target, twin critics, and target policy smoothing.
/// It keeps TD3's settings; each learner adds its own, and its actor loss.
pub struct Td3<N: Module = Mlp> {
    pub space: Space,
    pub actor: Actor<N>,
    target_store: nn::VarStore,
    target_actor: N,
    pub critic: TwinCritic<N>,
    /// Target policy smoothing noise.
    pub noise: SeedStreams,
    pub settings: Td3Config,
    /// Critic steps taken (the actor's delay counts them).
    pub updates: u64,
}

impl Td3 {
    /// Actor, target actor and critics drawn from `rng` in that order (a learner may draw more
    /// networks from it after).
    pub fn new(spec: &Spec, settings: &Td3Config, rng: &mut impl rand::Rng) -> Result<Td3> {
        let hidden = &settings.hidden;
        let actor = Actor::new(spec, hidden, settings.actor_lr, 1, rng);
        let mut target_store = nn::VarStore::new(Device::Cpu);
        let target_actor = Mlp::with_activation(&(target_store.root() / "actor"), spec.observation_dim, hidden, spec.actions, Activation::Relu, rng);
        nets::hard_update(&mut target_store, &actor.store);
        Ok(Td3 {
            space: Space::new(spec)?,
            critic: TwinCritic::new(spec, hidden, settings.critic_lr, settings.tau, rng),
            actor,
            target_store,
            target_actor,
            noise: SeedStreams::single("target_noise", crate::seed::rng(spec.seed, "td3-target-noise")),
            settings: settings.clone(),
            updates: 0,
        })
    }

    /// The actor-critic of `seeds` stacked copies of this one (values set from the members' states).
    pub fn stacked(&self, seeds: i64) -> Td3<StackedMlp> {
        let target_store = nn::VarStore::new(Device::Cpu);
        let target_actor = StackedMlp::like(&(target_store.root() / "actor"), &self.target_actor, seeds);
        Td3 {
            space: self.space.shared(),
            actor: self.actor.stacked(seeds),
            target_store,
            target_actor,
            critic: self.critic.stacked(seeds),
            noise: self.noise.stacked(seeds),
            settings: self.settings.clone(),
            updates: 0,
        }
    }
}

impl<N: Module> Td3<N> {
    /// a′ = clip(π′(s′) + clip(ε, −c, c), −1, 1), ε ~ N(0, σ²) (no gradient).
    pub fn smoothed_next_actions(&mut self, next: &Tensor) -> Tensor {
        let (sigma, clip) = (self.settings.policy_noise, self.settings.noise_clip);
        tch::no_grad(|| {
            let policy = self.target_actor.forward(next).tanh();
            let smoothing = self.noise.normal(&policy.size(), sigma).clamp(-clip, clip);
            (policy + smoothing).clamp(-1.0, 1.0)
        })
    }

    /// y = r + γ(1 − terminated)·min_k Q′_k(s′, a′) (no gradient).
    pub fn target(&self, batch: &Batch, next: &Tensor, next_actions: &Tensor) -> Tensor {
        tch::no_grad(|| &batch.rewards + (1.0 - &batch.terminated) * self.critic.target_min(next, next_actions) * self.settings.gamma)
    }

    /// One critic step on `loss`.
    pub fn critic_step(&mut self, loss: &Tensor) {
        self.critic.step(loss);
        self.updates += 1;
    }

    /// Whether this critic step is followed by an actor step (every `policy_delay`-th).
    pub fn actor_due(&self) -> bool {
        self.updates.is_multiple_of(self.settings.policy_delay.max(1))
    }

    /// Polyak updates of the target critics and the target actor.
    pub fn update_targets(&mut self) {
        self.critic.update_targets();
        nets::soft_update(&mut self.target_store, &self.actor.store, self.settings.tau);
    }

    /// Q_1(s, π(s)) of raw states, [B, 1].
    pub fn action_scores(&self, states: &Tensor) -> Tensor {
        let states = self.space.standardise(states);
        self.critic.q(&states, &self.actor.squashed(&states)).0.unsqueeze(-1)
    }

    /// π(s) of raw states, in environment units.
    pub fn act(&self, states: &Tensor) -> Tensor {
        self.space.from_unit(&self.actor.squashed(&self.space.standardise(states)))
    }

    /// Critics, actor, target actor, the actor's optimizer and the step counter, saved under
    /// `counter` (a learner appends its own parts).
    pub fn state(&self, counter: &str) -> Vec<(String, Tensor)> {
        let mut state = self.critic.state("critic");
        state.extend(super::trained_state("actor", &self.actor.store, &self.actor.optimizer));
        state.extend(super::store_state("actor.target", &self.target_store));
        state.push(super::count_state(counter, self.updates));
        state
    }

    /// Restore [`Td3::state`]'s parts and the step counter saved under `counter`.
    pub fn load_state(&mut self, state: &BTreeMap<String, Tensor>, counter: &str) -> Result<()> {
        self.critic.load_state("critic", state)?;
        super::load_trained("actor", &mut self.actor.store, &mut self.actor.optimizer, state)?;
        super::load_store("actor.target", &mut self.target_store, state)?;
        self.updates = super::load_count(counter, state)?;
        Ok(())
    }
}

pub struct Td3Bc<N: Module = Mlp> {
    td3: Td3<N>,
    config: Td3BcConfig,
}

impl Td3Bc {
    pub fn new(spec: &Spec, config: &Td3BcConfig) -> Result<Td3Bc> {
        let mut rng = crate::seed::rng(spec.seed, "actor-critic-init");
        Ok(Td3Bc { td3: Td3::new(spec, &config.td3, &mut rng)?, config: config.clone() })
    }
}

impl Stack for Td3Bc {
    type Stacked = Td3Bc<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Td3Bc<StackedMlp> {
        Td3Bc { td3: self.td3.stacked(seeds), config: self.config.clone() }
    }
}

impl<N: Module> Learner for Td3Bc<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let c = &self.config;
        let td3 = &mut self.td3;
        let (states, next, actions) = td3.space.inputs(batch);
        let next_actions = td3.smoothed_next_actions(&next);
        let target = td3.target(batch, &next, &next_actions);
        let (q1, q2) = td3.critic.q(&states, &actions);
        let td = super::sac::twin_td_loss(&q1, &q2, &target);
        td3.critic_step(&td);
        let mut stats = vec![("td_loss", td.detach()), ("q_mean", nets::batch_mean(&q1).detach())];
        if td3.actor_due() {
            let policy = td3.actor.squashed(&states);
            let q = td3.critic.q(&states, &policy).0;
            let (loss, bc) = actor_loss(&q, &policy, &actions, c.alpha);
            td3.actor.step(&loss);
            td3.update_targets();
            stats.push(("actor_loss", loss.detach()));
            stats.push(("bc_loss", bc.detach()));
        } else {
            stats.extend([("actor_loss", super::unmeasured()), ("bc_loss", super::unmeasured())]);
        }
        stats
    }

    super::acts_through!(td3);

    fn state(&self) -> Vec<(String, Tensor)> {
        self.td3.state("td3.updates")
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.td3.load_state(state, "td3.updates")
    }

    super::streams_are_td3s_noise!();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actor_loss_by_hand() {
        // Q = [1, −3]: mean|Q| = 2, so λ = 2.5 / 2 = 1.25 and −λ·mean Q = −1.25·(−1) = 1.25;
        // BC: ((0.5 − 0)² + (−0.5 − 0.5)²) / 2 = (0.25 + 1) / 2 = 0.625.
        let q = Tensor::from_slice(&[1.0f32, -3.0]);
        let policy = Tensor::from_slice2(&[[0.5f32], [-0.5]]);
        let actions = Tensor::from_slice2(&[[0.0f32], [0.5]]);
        let (loss, bc) = actor_loss(&q, &policy, &actions, 2.5);
        assert!((bc.double_value(&[]) - 0.625).abs() < 1e-7);
        assert!((loss.double_value(&[]) - (1.25 + 0.625)).abs() < 1e-6, "{}", loss.double_value(&[]));
    }
}

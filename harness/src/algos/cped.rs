//! CPED (Zhang, Zhang, Shen, Zhang, Zhou & Xu 2023, "Constrained Policy Optimization with Explicit
//! Behavior Density for Offline Reinforcement Learning", NeurIPS): estimate the behaviour's
//! density explicitly with a normalizing flow, and let the policy go wherever that density is high
//! enough, instead of staying near the data's actions. On TD3's actor-critic. Read against the
//! authors' code (github.com/rl-study-group/rl_study_cped, commit c3dcaaf,
//! `rlkit/torch/sac/flow.py` and `rlkit/torch/FlowGAN.py`).
//!
//! Density: a RealNVP flow f over x = (s, a) (standardised state, action in [−1, 1]^d), K affine
//! coupling layers with alternating checkerboard masks m_k (m_k[i] = (i + k) mod 2):
//!   y = m⊙x + (1 − m)⊙(x⊙exp(tanh ŝ(m⊙x)) + t(m⊙x)),  log|det| = Σ (1 − m)⊙tanh ŝ;
//!   log p̂(s, a) = log N(f(x); 0, I) + Σ_k log|det_k|;  L_flow = −mean log p̂(s, a) on the data.
//! Because s is fixed, ∇_a log p̂(s, a) = ∇_a log p̂(a | s): the joint density constrains the
//! policy exactly as the conditional one would.
//!
//! Per update, on a batch (s, a, r, s′):
//! 1. Flow step on L_flow; ε = L_flow (no gradient), the data's mean negative log-density.
//! 2. Critic (TD3): a′ = clip(π′(s′) + clip(ξ, −c, c), −1, 1), ξ ~ N(0, σ²);
//!    y = r + γ(1 − terminated)·min_k Q′_k(s′, a′);  L_Q = Σ_k mean (Q_k(s, a) − y)².
//! 3. Actor, every `policy_delay` steps: the constrained problem max_π E Q(s, π(s)) subject to
//!    −log p̂(s, π(s)) ≤ ε, relaxed with the multiplier α:
//!    L_π = −mean min_k Q_k(s, π(s)) + α·mean (−log p̂(s, π(s)) − ε); then Polyak updates.
//!
//! Settings: actor lr 1e-4 (the authors' example), critic lr 3e-4, flow lr 1e-4, σ 0.2, c 0.5,
//! delay 2, τ 5e-3, γ 0.99, 4 coupling layers (the authors' RealNVP default), α 50 (the
//! authors' multiplier for the first 300,000 of their 1,000,000 steps, longer than any exid run).
//!
//! Deviations:
//! 1. The flow is trained by maximum likelihood alone. The authors' Flow-GAN adds an adversarial
//!    loss from a discriminator (the paper's hybrid objective); its role is sample quality,
//!    which the constraint never uses (it reads only log p̂), and the likelihood term is the one
//!    the paper's density guarantee rests on.
//! 2. All parts learn from the first step. The authors' code trains the flow alone for 20,000
//!    steps (actor) and 30,000 (critic) and anneals α 50 → 2 → 1 → 0.5 over a million steps;
//!    exid's budgets are 10,000 steps, so α stays at its first value and the warm-up is dropped.
//!    Measured consequence: where the data's actions are uniform (simglucose's random
//!    controller) the flow's density has a flat top, so the constraint keeps the policy off the
//!    edges of the data's range but leaves where on it to a critic still moving at step 10,000;
//!    see `results/continuous/simglucose-adult001-v0-random-doses/`.
//! 3. Coupling networks of [256, 256] (the authors' 750 wide) with tanh-bounded log-scales, and
//!    Adam with the default moments (the authors' flow uses β₂ = 0.01, ε = 1e-4).
//! 4. Three hidden layers of 256 for actor and critics (ExID's continuous extension).

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::pack::Stack;
use super::td3bc::{Td3, Td3Config};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Activation, Mlp};

/// One affine coupling layer: y = m⊙x + (1 − m)⊙(x⊙exp(log_scale) + shift), with log_scale and
/// shift already masked to the transformed features. Returns (y, log|det| per row). Rows lie
/// along the last axis (a stack's with a leading seed axis), as in the functions below.
pub fn coupling(x: &Tensor, mask: &Tensor, log_scale: &Tensor, shift: &Tensor) -> (Tensor, Tensor) {
    let kept = x * mask;
    let y = &kept + (1.0 - mask) * (x * log_scale.exp() + shift);
    (y, log_scale.sum_dim_intlist([-1].as_slice(), false, Kind::Float))
}

/// log N(z; 0, I) + log|det|, per row.
pub fn log_density(z: &Tensor, log_det: &Tensor) -> Tensor {
    let dims = *z.size().last().expect("rows of features") as f64;
    z.square().sum_dim_intlist([-1].as_slice(), false, Kind::Float) * -0.5 - 0.5 * dims * (2.0 * std::f64::consts::PI).ln() + log_det
}

/// L_π = −mean Q(s, π(s)) + α·mean (−log p̂(s, π(s)) − ε), ε the flow's loss on the data (one per
/// seed); returns (L_π, the density gap mean (−log p̂(s, π(s))) − ε, positive where the policy
/// leaves the data's density).
pub fn actor_loss(q: &Tensor, policy_log_density: &Tensor, threshold: &Tensor, weight: f64) -> (Tensor, Tensor) {
    let gap = nets::batch_mean(&-policy_log_density) - threshold;
    (-nets::batch_mean(q) + &gap * weight, gap)
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct CpedConfig {
    /// TD3's settings, written flat; the authors' example sets the actor's lr to 1e-4, the
    /// critic's 3e-4, the rest TD3's.
    #[serde(flatten)]
    pub td3: Td3Config,
    /// Flow Adam learning rate. Default 1e-4 (the authors' code).
    pub flow_lr: f64,
    /// Hidden widths of each coupling layer's network. Default [256, 256].
    pub flow_hidden: Vec<i64>,
    /// Coupling layers. Default 4 (the authors' RealNVP).
    pub flow_layers: i64,
    /// Multiplier α of the density constraint. Default 50 (the authors' first value).
    pub density_weight: f64,
}

impl Default for CpedConfig {
    fn default() -> Self {
        CpedConfig { td3: Td3Config { actor_lr: 1e-4, ..Td3Config::default() }, flow_lr: 1e-4, flow_hidden: vec![256, 256], flow_layers: 4, density_weight: 50.0 }
    }
}

/// A RealNVP density over (s, a); `N` is one seed's [`Mlp`] or a stack's.
pub struct Flow<N: Module = Mlp> {
    pub store: nn::VarStore,
    layers: Vec<(Tensor, N)>,
    pub optimizer: Adam,
    features: i64,
}

impl Flow {
    pub fn new(features: i64, hidden: &[i64], layers: i64, lr: f64, rng: &mut impl rand::Rng) -> Flow {
        let store = nn::VarStore::new(Device::Cpu);
        let layers = (0..layers)
            .map(|k| {
                let mask: Vec<f32> = (0..features).map(|i| ((i + k) % 2) as f32).collect();
                let net = Mlp::with_activation(&(store.root() / format!("coupling{k}")), features, hidden, 2 * features, Activation::Relu, rng);
                (Tensor::from_slice(&mask).view([1, features]), net)
            })
            .collect();
        let optimizer = Adam::new(&store, lr);
        Flow { store, layers, optimizer, features }
    }

    /// The flows of `seeds` stacked seeds (values set from the members' states).
    pub fn stacked(&self, seeds: i64) -> Flow<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let layers = self.layers.iter().enumerate().map(|(k, (mask, net))| (mask.shallow_clone(), StackedMlp::like(&(store.root() / format!("coupling{k}")), net, seeds))).collect();
        let optimizer = Adam::new(&store, self.optimizer.lr);
        Flow { store, layers, optimizer, features: self.features }
    }
}

impl<N: Module> Flow<N> {
    /// log p̂(s, a) per row.
    pub fn log_density(&self, states: &Tensor, actions: &Tensor) -> Tensor {
        let mut x = Tensor::cat(&[states, actions], -1);
        let rows = x.size();
        let mut log_det = Tensor::zeros(&rows[..rows.len() - 1], (Kind::Float, Device::Cpu));
        for (mask, net) in &self.layers {
            let out = net.forward(&(&x * mask));
            let free = 1.0 - mask;
            let log_scale = out.narrow(-1, 0, self.features).tanh() * &free;
            let shift = out.narrow(-1, self.features, self.features) * &free;
            let (y, layer_log_det) = coupling(&x, mask, &log_scale, &shift);
            x = y;
            log_det = log_det + layer_log_det;
        }
        log_density(&x, &log_det)
    }
}

pub struct Cped<N: Module = Mlp> {
    td3: Td3<N>,
    flow: Flow<N>,
    config: CpedConfig,
}

impl Cped {
    pub fn new(spec: &Spec, config: &CpedConfig) -> Result<Cped> {
        let mut rng = crate::seed::rng(spec.seed, "actor-critic-init");
        let td3 = Td3::new(spec, &config.td3, &mut rng)?;
        let flow = Flow::new(spec.observation_dim + spec.actions, &config.flow_hidden, config.flow_layers.max(1), config.flow_lr, &mut crate::seed::rng(spec.seed, "cped-flow-init"));
        Ok(Cped { td3, flow, config: config.clone() })
    }
}

impl Stack for Cped {
    type Stacked = Cped<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Cped<StackedMlp> {
        Cped { td3: self.td3.stacked(seeds), flow: self.flow.stacked(seeds), config: self.config.clone() }
    }
}

impl<N: Module> Learner for Cped<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let c = &self.config;
        let td3 = &mut self.td3;
        let (states, next, actions) = td3.space.inputs(batch);

        let flow_loss = -nets::batch_mean(&self.flow.log_density(&states, &actions));
        self.flow.optimizer.seeds_step(&flow_loss);
        let threshold = flow_loss.detach();

        let next_actions = td3.smoothed_next_actions(&next);
        let target = td3.target(batch, &next, &next_actions);
        let (q1, q2) = td3.critic.q(&states, &actions);
        let td = super::sac::twin_td_loss(&q1, &q2, &target);
        td3.critic_step(&td);

        let mut stats = vec![("td_loss", td.detach()), ("q_mean", nets::batch_mean(&q1).detach()), ("flow_nll", flow_loss.detach())];
        if td3.actor_due() {
            let policy = td3.actor.squashed(&states);
            let (p1, p2) = td3.critic.q(&states, &policy);
            let (loss, gap) = actor_loss(&p1.minimum(&p2), &self.flow.log_density(&states, &policy), &threshold, c.density_weight);
            // The actor's loss also leaves gradients in the flow's and critics' parameters; each of
            // their optimizers zeroes its own before its next backward, so none leaks into a step.
            td3.actor.step(&loss);
            td3.update_targets();
            stats.push(("actor_loss", loss.detach()));
            stats.push(("density_gap", gap.detach()));
        } else {
            stats.extend(["actor_loss", "density_gap"].map(|name| (name, super::unmeasured())));
        }
        stats
    }

    super::acts_through!(td3);

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.td3.state("cped.updates");
        state.extend(super::trained_state("flow", &self.flow.store, &self.flow.optimizer));
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.td3.load_state(state, "cped.updates")?;
        super::load_trained("flow", &mut self.flow.store, &mut self.flow.optimizer, state)
    }

    super::streams_are_td3s_noise!();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.reshape([-1])).unwrap()
    }

    #[test]
    fn coupling_by_hand() {
        // Mask [1, 0]: x₀ = 2 is kept; x₁ = 3 becomes 3·e^{0.5} + 1; log|det| = 0.5.
        let x = Tensor::from_slice2(&[[2.0f32, 3.0]]);
        let mask = Tensor::from_slice2(&[[1.0f32, 0.0]]);
        let (y, log_det) = coupling(&x, &mask, &Tensor::from_slice2(&[[0.0f32, 0.5]]), &Tensor::from_slice2(&[[0.0f32, 1.0]]));
        let y = values(&y);
        assert_eq!(y[0], 2.0);
        assert!((y[1] as f64 - (3.0 * 0.5f64.exp() + 1.0)).abs() < 1e-5, "{y:?}");
        assert_eq!(values(&log_det), [0.5]);
    }

    #[test]
    fn log_density_by_hand() {
        // z = (1, 0) under N(0, I₂): −½ − ln 2π; plus log|det| 0.25.
        let got = log_density(&Tensor::from_slice2(&[[1.0f32, 0.0]]), &Tensor::from_slice(&[0.25f32])).double_value(&[0]);
        let expected = -0.5 - (2.0 * std::f64::consts::PI).ln() + 0.25;
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
    }

    #[test]
    fn actor_loss_by_hand() {
        // Q = [1, 3] → −2; log p̂(π) = [−1, −3] → NLL 2, ε = 1.5: gap 0.5, α 10 → −2 + 5 = 3.
        let (loss, gap) = actor_loss(&Tensor::from_slice(&[1.0f32, 3.0]), &Tensor::from_slice(&[-1.0f32, -3.0]), &Tensor::from(1.5f32), 10.0);
        assert!((gap.double_value(&[]) - 0.5).abs() < 1e-7);
        assert!((loss.double_value(&[]) - 3.0).abs() < 1e-6);
    }

    #[test]
    fn the_flow_is_a_density() {
        // Untrained, over one feature pair: ∫∫ p̂ is 1 up to the grid's error (the grid is wide:
        // each layer may stretch a feature by up to e, so the mass spreads well past ±6).
        let flow = Flow::new(2, &[16], 4, 1e-3, &mut crate::seed::rng(3, "flow-test"));
        let (step, half) = (0.1f64, 40.0f64);
        let points: Vec<f32> = (0..((2.0 * half / step) as i64)).map(|i| (-half + (i as f64 + 0.5) * step) as f32).collect();
        let n = points.len() as i64;
        let grid_s = Tensor::from_slice(&points).view([n, 1]).repeat([n, 1]);
        let grid_a = Tensor::from_slice(&points).view([n, 1]).repeat_interleave_self_int(n, Some(0), None);
        let mass = flow.log_density(&grid_s, &grid_a).exp().sum(Kind::Double).double_value(&[]) * step * step;
        assert!((mass - 1.0).abs() < 0.02, "the flow's density integrates to {mass}");
    }
}

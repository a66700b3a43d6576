//! A2PR (Liu, Li, Lan, Gao, Pan & Xu 2024, "Adaptive Advantage-Guided Policy Regularization for
//! Offline Reinforcement Learning", ICML): TD3+BC whose behaviour-cloning term pulls the policy
//! towards a *high-advantage* action, the dataset's or one a VAE generates, and only where that
//! action's advantage is positive. Read against the authors' code (github.com/ltlhuuu/A2PR,
//! commit f92a2a4, `A2PR.py`).
//!
//! Per update, on a batch (s, a, r, s′), actions in [−1, 1]^d, states standardised:
//! 1. Critic (TD3): a′ = clip(π′(s′) + clip(ε, −c, c), −1, 1), ε ~ N(0, σ²);
//!    y = r + γ(1 − terminated)·min_k Q′_k(s′, a′);  L_Q = Σ_k mean (Q_k(s, a) − y)².
//! 2. State value, fitted to the smaller of the target and the (just updated) online estimate:
//!    y_V = min(y, r + γ(1 − terminated)·min_k Q_k(s′, a′));  L_V = mean (V(s) − y_V)².
//!    The advantage of an action is A(s, a) = Q_1(s, a) − V(s).
//! 3. Advantage-weighted VAE ("elevating positive behaviour learning"): encoder (s, a) → (μ, σ),
//!    z = μ + σ·ε, decoder (s, z) → ã = tanh(·);
//!    L_VAE = w·mean (1[A(s, a) > 0]·(ã − a)²) + ½·KL(N(μ, σ²) ‖ N(0, I)), w = `vae_weight`.
//! 4. Actor, every `policy_delay` critic steps: ã_π = VAE(s, π(s)) (encode π's action, decode);
//!    â = ã_π where A(s, ã_π) ≥ A(s, a), else a (the higher-advantage of the two);
//!    ε_A = m·(1[A(s, ã_π) ≥ 0] + 1[A(s, a) > 0]), m = `mask`;
//!    λ = α / mean|Q_1(s, π(s))| (no gradient);
//!    L_π = −λ·mean Q_1(s, π(s)) + mean ε_A·(π(s) − â)²; then Polyak updates of every target.
//!
//! Settings: α 2.5, σ 0.2, c 0.5, delay 2, lr 3e-4 (actor, critic, value), VAE lr 1e-3 (torch's
//! Adam default, as the authors' code), τ 5e-3, latent size 2d, VAE layers [750, 750], m 1.0 and
//! w 1.0 (the authors' hopper and walker defaults).
//!
//! Deviations:
//! 1. â is a regression target without gradient. The authors' code lets the BC term's gradient
//!    run back through the VAE's reconstruction of π(s) into π; the method's regulariser pulls π
//!    towards â, so only π(s) carries the gradient here.
//! 2. Three hidden layers of 256 for actor, critics and value (ExID's continuous extension);
//!    the authors' critics and value have four.
//! 3. The encoder's log σ is clamped to [−4, 15] (the authors' code, as BCQ; `action_vae`).

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::action_vae::{kl_to_standard_normal, ActionVae};
use super::pack::{self, SeedStreams, Stack};
use super::td3bc::{self, Td3, Td3Config};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Activation, Mlp};

/// y_V = min(y, y_online): the value's target is the more pessimistic of the two estimates.
pub fn value_target(target: &Tensor, online: &Tensor) -> Tensor {
    target.minimum(online)
}

/// L_VAE = w·mean (1[A > 0]·(ã − a)²) + ½·KL, with KL the mean of KL(N(μ, σ²) ‖ N(0, 1)) over the
/// latent values (A2PR's reference averages where SCQ's sums); `positive` is 1[A(s, a) > 0] as 0/1, [B]. Returns (L_VAE, reconstruction, KL).
pub fn vae_loss(reconstruction: &Tensor, actions: &Tensor, mean: &Tensor, log_std: &Tensor, positive: &Tensor, weight: f64) -> (Tensor, Tensor, Tensor) {
    let recon = nets::rows_mean(&(positive.unsqueeze(-1) * (reconstruction - actions).square())) * weight;
    let kl = nets::rows_mean(&kl_to_standard_normal(mean, log_std));
    (&recon + &kl * 0.5, recon, kl)
}

/// â: the VAE's action where its advantage is at least the dataset action's, else the dataset's
/// (A(s, ã) ≥ A(s, a) ⇔ Q_1(s, ã) ≥ Q_1(s, a): V(s) cancels). Returns â, [B, d], and the 0/1
/// choice of the VAE's action, [B].
pub fn guided_action(generated: &Tensor, actions: &Tensor, q_generated: &Tensor, q_data: &Tensor) -> (Tensor, Tensor) {
    let take_generated = q_generated.ge_tensor(q_data);
    (generated.where_self(&take_generated.unsqueeze(-1), actions), take_generated.to_kind(Kind::Float))
}

/// ε_A = m·(1[A(s, ã) ≥ 0] + 1[A(s, a) > 0]), [B].
pub fn guidance_weight(q_generated: &Tensor, q_data: &Tensor, value: &Tensor, mask: f64) -> Tensor {
    (q_generated.ge_tensor(value).to_kind(Kind::Float) + q_data.gt_tensor(value).to_kind(Kind::Float)) * mask
}

/// L_π = −λ·mean Q_1(s, π(s)) + mean ε_A·(π(s) − â)², λ = TD3+BC's [`td3bc::q_weight`];
/// returns (L_π, the guided BC term).
pub fn actor_loss(q: &Tensor, policy: &Tensor, guided: &Tensor, weight: &Tensor, alpha: f64) -> (Tensor, Tensor) {
    let lambda = td3bc::q_weight(q, alpha);
    let bc = nets::rows_mean(&(weight.unsqueeze(-1) * (policy - guided).square()));
    (-nets::batch_mean(q) * lambda + &bc, bc)
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct A2prConfig {
    /// TD3's settings (its actor-critic's), written flat; defaults Liu et al.'s, which are TD3's.
    #[serde(flatten)]
    pub td3: Td3Config,
    /// State-value Adam learning rate. Default 3e-4 (Liu et al.).
    pub value_lr: f64,
    /// VAE Adam learning rate. Default 1e-3 (the authors' code: torch's default).
    pub vae_lr: f64,
    /// Hidden widths of the VAE's encoder and decoder. Default [750, 750] (Liu et al., as BCQ).
    pub vae_hidden: Vec<i64>,
    /// Q trade-off α (λ = α / mean|Q|). Default 2.5 (Liu et al., as TD3+BC).
    pub alpha: f64,
    /// Weight m of the advantage-guided BC term. Default 1.0 (Liu et al., hopper and walker).
    pub mask: f64,
    /// Weight w of the VAE's advantage-filtered reconstruction. Default 1.0 (Liu et al.).
    pub vae_weight: f64,
}

impl Default for A2prConfig {
    fn default() -> Self {
        A2prConfig { td3: Td3Config::default(), value_lr: 3e-4, vae_lr: 1e-3, vae_hidden: vec![750, 750], alpha: 2.5, mask: 1.0, vae_weight: 1.0 }
    }
}

pub struct A2pr<N: Module = Mlp> {
    td3: Td3<N>,
    value_store: nn::VarStore,
    value: N,
    value_optimizer: Adam,
    vae: ActionVae<N>,
    /// The VAE's latent draws.
    latent_noise: SeedStreams,
    config: A2prConfig,
}

impl A2pr {
    pub fn new(spec: &Spec, config: &A2prConfig) -> Result<A2pr> {
        let mut rng = crate::seed::rng(spec.seed, "actor-critic-init");
        let td3 = Td3::new(spec, &config.td3, &mut rng)?;
        let value_store = nn::VarStore::new(Device::Cpu);
        let value = Mlp::with_activation(&(value_store.root() / "value"), spec.observation_dim, &config.td3.hidden, 1, Activation::Relu, &mut rng);
        let value_optimizer = Adam::new(&value_store, config.value_lr);
        let vae = ActionVae::new(spec, &config.vae_hidden, config.vae_lr, &mut rng);
        let latent_noise = SeedStreams::single("vae_latent", crate::seed::rng(spec.seed, "a2pr-vae-latent"));
        Ok(A2pr { td3, value_store, value, value_optimizer, vae, latent_noise, config: config.clone() })
    }
}

impl Stack for A2pr {
    type Stacked = A2pr<StackedMlp>;

    fn stacked(&self, seeds: i64) -> A2pr<StackedMlp> {
        let value_store = nn::VarStore::new(Device::Cpu);
        let value = StackedMlp::like(&(value_store.root() / "value"), &self.value, seeds);
        let value_optimizer = Adam::new(&value_store, self.value_optimizer.lr);
        A2pr {
            td3: self.td3.stacked(seeds),
            value_store,
            value,
            value_optimizer,
            vae: self.vae.stacked(seeds),
            latent_noise: self.latent_noise.stacked(seeds),
            config: self.config.clone(),
        }
    }
}

impl<N: Module> Learner for A2pr<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let c = &self.config;
        let td3 = &mut self.td3;
        let (states, next, actions) = td3.space.inputs(batch);
        let continues = (1.0 - &batch.terminated) * td3.settings.gamma;
        let next_actions = td3.smoothed_next_actions(&next);
        let target = tch::no_grad(|| &batch.rewards + &continues * td3.critic.target_min(&next, &next_actions));
        let (q1, q2) = td3.critic.q(&states, &actions);
        let td = super::sac::twin_td_loss(&q1, &q2, &target);
        td3.critic_step(&td);

        let value_goal = tch::no_grad(|| {
            let (n1, n2) = td3.critic.q(&next, &next_actions);
            value_target(&target, &(&batch.rewards + &continues * n1.minimum(&n2)))
        });
        let value = self.value.forward(&states).squeeze_dim(-1);
        let value_loss = nets::batch_mean(&(&value - value_goal).square());
        self.value_optimizer.seeds_step(&value_loss);
        let value = value.detach();

        let q_data = tch::no_grad(|| td3.critic.q(&states, &actions).0);
        let (reconstruction, mean, log_std) = self.vae.reconstruct(&states, &actions, &mut self.latent_noise);
        let positive = q_data.gt_tensor(&value).to_kind(Kind::Float);
        let (vae_loss, _, kl) = vae_loss(&reconstruction, &actions, &mean, &log_std, &positive, c.vae_weight);
        self.vae.step(&vae_loss);

        let mut stats = vec![
            ("td_loss", td.detach()),
            ("q_mean", nets::batch_mean(&q1).detach()),
            ("value_loss", value_loss.detach()),
            ("vae_loss", vae_loss.detach()),
            ("vae_kl", kl.detach()),
        ];
        if td3.actor_due() {
            let policy = td3.actor.squashed(&states);
            let q = td3.critic.q(&states, &policy).0;
            let (guided, took_generated, weight) = tch::no_grad(|| {
                let generated = self.vae.reconstruct(&states, &policy, &mut self.latent_noise).0;
                let q_generated = td3.critic.q(&states, &generated).0;
                let (guided, took) = guided_action(&generated, &actions, &q_generated, &q_data);
                (guided, took, guidance_weight(&q_generated, &q_data, &value, c.mask))
            });
            let (loss, bc) = actor_loss(&q, &policy, &guided, &weight, c.alpha);
            td3.actor.step(&loss);
            td3.update_targets();
            stats.push(("actor_loss", loss.detach()));
            stats.push(("bc_loss", bc.detach()));
            stats.push(("generated_fraction", nets::batch_mean(&took_generated)));
        } else {
            stats.extend(["actor_loss", "bc_loss", "generated_fraction"].map(|name| (name, super::unmeasured())));
        }
        stats
    }

    super::acts_through!(td3);

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.td3.state("a2pr.updates");
        state.extend(super::trained_state("value", &self.value_store, &self.value_optimizer));
        state.extend(super::trained_state("vae", &self.vae.store, &self.vae.optimizer));
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.td3.load_state(state, "a2pr.updates")?;
        super::load_trained("value", &mut self.value_store, &mut self.value_optimizer, state)?;
        super::load_trained("vae", &mut self.vae.store, &mut self.vae.optimizer, state)
    }

    fn streams(&self) -> serde_json::Value {
        pack::streams_json(&[&self.td3.noise, &self.latent_noise])
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.td3.noise.load(streams)?;
        self.latent_noise.load(streams)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.reshape([-1])).unwrap()
    }

    #[test]
    fn value_target_is_the_smaller_estimate() {
        let got = value_target(&Tensor::from_slice(&[1.0f32, 5.0]), &Tensor::from_slice(&[2.0f32, -1.0]));
        assert_eq!(values(&got), [1.0, -1.0]);
    }

    #[test]
    fn vae_loss_by_hand() {
        // Row 0 has A > 0, row 1 not: reconstruction w·((0.5 − 0)² + 0) / 2 = 2·0.125 = 0.25.
        // KL with μ = [0, 1], log σ = [0, ln 2] (one latent value each):
        //   −½·mean(1 + 0 − 0 − 1, 1 + 2 ln 2 − 1 − 4) = −½·(0 + (2 ln 2 − 4)) / 2.
        let reconstruction = Tensor::from_slice2(&[[0.5f32], [0.9]]);
        let actions = Tensor::from_slice2(&[[0.0f32], [0.0]]);
        let mean = Tensor::from_slice2(&[[0.0f32], [1.0]]);
        let log_std = Tensor::from_slice2(&[[0.0f32], [2f32.ln()]]);
        let positive = Tensor::from_slice(&[1.0f32, 0.0]);
        let (loss, recon, kl) = vae_loss(&reconstruction, &actions, &mean, &log_std, &positive, 2.0);
        let expected_kl = -0.5 * (2.0 * 2f64.ln() - 4.0) / 2.0;
        assert!((recon.double_value(&[]) - 0.25).abs() < 1e-7);
        assert!((kl.double_value(&[]) - expected_kl).abs() < 1e-6, "{}", kl.double_value(&[]));
        assert!((loss.double_value(&[]) - (0.25 + 0.5 * expected_kl)).abs() < 1e-6);
    }

    #[test]
    fn guided_action_and_weight_by_hand() {
        // Row 0: Q(ã) 3 ≥ Q(a) 1 → ã; row 1: Q(ã) 0 < Q(a) 2 → a; row 2: a tie → ã.
        let generated = Tensor::from_slice2(&[[0.1f32], [0.2], [0.3]]);
        let actions = Tensor::from_slice2(&[[-0.1f32], [-0.2], [-0.3]]);
        let (q_generated, q_data) = (Tensor::from_slice(&[3.0f32, 0.0, 1.0]), Tensor::from_slice(&[1.0f32, 2.0, 1.0]));
        let (guided, took) = guided_action(&generated, &actions, &q_generated, &q_data);
        assert_eq!(values(&guided), [0.1, -0.2, 0.3]);
        assert_eq!(values(&took), [1.0, 0.0, 1.0]);
        // V = [2, 2, 1]: row 0: 1[3 ≥ 2] + 1[1 > 2] = 1; row 1: 0 + 0; row 2: 1[1 ≥ 1] + 1[1 > 1] = 1.
        let weight = guidance_weight(&q_generated, &q_data, &Tensor::from_slice(&[2.0f32, 2.0, 1.0]), 0.5);
        assert_eq!(values(&weight), [0.5, 0.0, 0.5]);
    }

    #[test]
    fn actor_loss_by_hand() {
        // Q = [1, −3]: λ = 2.5 / 2 = 1.25, −λ·mean Q = 1.25; BC: (1·(0.5 − 0)² + 0·(…)) / 2 = 0.125.
        let q = Tensor::from_slice(&[1.0f32, -3.0]);
        let policy = Tensor::from_slice2(&[[0.5f32], [-0.5]]);
        let guided = Tensor::from_slice2(&[[0.0f32], [0.5]]);
        let weight = Tensor::from_slice(&[1.0f32, 0.0]);
        let (loss, bc) = actor_loss(&q, &policy, &guided, &weight, 2.5);
        assert!((bc.double_value(&[]) - 0.125).abs() < 1e-7);
        assert!((loss.double_value(&[]) - 1.375).abs() < 1e-6, "{}", loss.double_value(&[]));
    }
}

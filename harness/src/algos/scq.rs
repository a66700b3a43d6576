//! SCQ (Shimizu, Hong, Levine & Tomizuka 2024, "Strategically Conservative Q-Learning"): SAC whose
//! critics are pushed down only on the policy's actions that lie *far* from the data, where a
//! network cannot interpolate; actions near the data keep their (interpolated) values. "Far" is
//! judged by a VAE of the behaviour's actions: an action is out of distribution when the VAE's
//! reconstruction misses it by more than it misses the data's own actions on average. Read
//! against the authors' code (github.com/purewater0901/SCQ, commit 11b4a83, `offlinerl/algo/SCQ.py`).
//!
//! Per update, on a batch (s, a, r, s′), actions in [−1, 1]^d, states standardised:
//! 1. VAE on the data: L_VAE = mean_s [Σ_d (ã − a)² + Σ_latent KL(N(μ, σ²) ‖ N(0, 1))];
//!    then the threshold δ = mean_s ‖VAE(s, a) − a‖₂ (no gradient).
//! 2. Critics: a′ ~ π(·|s′), a_π ~ π(·|s) (no gradient);
//!    y = r + γ(1 − terminated)·min_k Q′_k(s′, a′) (no entropy term in the backup);
//!    c(s, ā) = 1[‖VAE(s, ā) − ā‖₂ > δ] on the 2B pairs (s, a_π) and (s′, a′);
//!    L_Q = Σ_k [ mean (Q_k(s, a) − y)² + λ·mean_{2B} c·Q_k(s̄, ā) ].
//! 3. Temperature, then actor (SAC, with the temperature just updated), a ~ π(·|s) reparameterised:
//!    L_α = −mean log α·(log π(a|s) + H̄), H̄ = −d;  L_π = mean (α log π(a|s) − min_k Q_k(s, a)).
//! 4. Polyak updates of the target critics with τ.
//!
//! Settings: lr 3e-4 (actor, critics, temperature), VAE lr 1e-3 and layers [750, 750], τ 5e-3,
//! γ 0.99 (the authors' defaults); λ 1.0 (their value for walker2d-expert, hopper-random and
//! hopper-medium-replay; their configs range from 0.05 to 15 by task).
//!
//! Deviations:
//! 1. A fixed λ (the authors' code also has a Lagrangian variant, off in all their configs).
//! 2. A constant actor learning rate: most of the authors' configs anneal it on a cosine over the
//!    whole run, which needs the run's length inside the learner.
//! 3. Three hidden layers of 256 for actor and critics (ExID's continuous extension) rather than
//!    three of 400; log σ of the policy clamped to [−5, 2] (SAC's, as `sac`) rather than [−3, 2].
//! 4. The one twin-critic optimizer of `sac` steps Σ_k L_k: Adam is per parameter and no gradient
//!    is clipped, so this equals the authors' two optimizers stepping L_1 and L_2.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tch::nn::Module;
use tch::{Kind, Tensor};

use super::action_vae::{kl_to_standard_normal, ActionVae};
use super::pack::{self, SeedStreams, Stack};
use super::sac::{Sac, SacConfig};
use super::{Learner, Progress, Spec, Stats};
use crate::data::batch::Batch;
use crate::nets::stack::StackedMlp;
use crate::nets::{self, Mlp};

/// L_VAE = mean_s [Σ_d (ã − a)² + Σ_latent KL(N(μ, σ²) ‖ N(0, 1))]. Returns (L_VAE, the KL term).
pub fn vae_loss(reconstruction: &Tensor, actions: &Tensor, mean: &Tensor, log_std: &Tensor) -> (Tensor, Tensor) {
    let rows = [-1].as_slice();
    let recon = nets::batch_mean(&(reconstruction - actions).square().sum_dim_intlist(rows, false, Kind::Float));
    let kl = nets::batch_mean(&kl_to_standard_normal(mean, log_std).sum_dim_intlist(rows, false, Kind::Float));
    (recon + &kl, kl)
}

/// c = 1[distance > δ] as 0/1: the actions the VAE reconstructs worse than the data on average.
pub fn out_of_distribution(distance: &Tensor, threshold: &Tensor) -> Tensor {
    distance.gt_tensor(threshold).to_kind(Kind::Float)
}

/// y = r + γ(1 − terminated)·min_k Q′_k(s′, a′).
pub fn td_target(rewards: &Tensor, terminated: &Tensor, next_min_q: &Tensor, gamma: f64) -> Tensor {
    rewards + (1.0 - terminated) * next_min_q * gamma
}

/// λ·Σ_k mean c·Q_k(s̄, ā): the penalty on the out-of-distribution policy actions' values.
pub fn ood_penalty(q1: &Tensor, q2: &Tensor, ood: &Tensor, weight: f64) -> Tensor {
    (nets::batch_mean(&(ood * q1)) + nets::batch_mean(&(ood * q2))) * weight
}

/// Unknown fields are refused by `algos::parse_config` (serde cannot deny them past `flatten`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default)]
pub struct ScqConfig {
    /// SAC's settings, written flat; Shimizu et al.'s are SAC's (lr 3e-4 for actor, critics and,
    /// in their code, the temperature; initial temperature 1, log α = 0).
    #[serde(flatten)]
    pub sac: SacConfig,
    /// VAE Adam learning rate. Default 1e-3 (Shimizu et al.).
    pub vae_lr: f64,
    /// Hidden widths of the VAE's encoder and decoder. Default [750, 750] (Shimizu et al.).
    pub vae_hidden: Vec<i64>,
    /// Weight λ of the penalty on out-of-distribution actions' values. Default 1.0 (see header).
    pub ood_penalty: f64,
}

impl Default for ScqConfig {
    fn default() -> Self {
        ScqConfig { sac: SacConfig::default(), vae_lr: 1e-3, vae_hidden: vec![750, 750], ood_penalty: 1.0 }
    }
}

pub struct Scq<N: Module = Mlp> {
    sac: Sac<N>,
    vae: ActionVae<N>,
    /// The VAE's latent draws.
    latent_noise: SeedStreams,
    config: ScqConfig,
}

impl Scq {
    pub fn new(spec: &Spec, config: &ScqConfig) -> Result<Scq> {
        let sac = Sac::new(spec, &config.sac)?;
        let vae = ActionVae::new(spec, &config.vae_hidden, config.vae_lr, &mut crate::seed::rng(spec.seed, "scq-vae-init"));
        Ok(Scq { sac, vae, latent_noise: SeedStreams::single("vae_latent", crate::seed::rng(spec.seed, "scq-vae-latent")), config: config.clone() })
    }
}

impl Stack for Scq {
    type Stacked = Scq<StackedMlp>;

    fn stacked(&self, seeds: i64) -> Scq<StackedMlp> {
        Scq { sac: self.sac.stacked(seeds), vae: self.vae.stacked(seeds), latent_noise: self.latent_noise.stacked(seeds), config: self.config.clone() }
    }
}

impl<N: Module> Learner for Scq<N> {
    fn update(&mut self, batch: &Batch, _progress: Progress) -> Stats {
        let c = &self.config;
        let (states, next, actions) = self.sac.space.inputs(batch);

        let (reconstruction, mean, log_std) = self.vae.reconstruct(&states, &actions, &mut self.latent_noise);
        let (vae_loss, _) = vae_loss(&reconstruction, &actions, &mean, &log_std);
        self.vae.step(&vae_loss);

        let (target, both_states, both_actions, ood) = tch::no_grad(|| {
            // δ per seed, against each of its 2B pairs' distances.
            let threshold = nets::batch_mean(&self.vae.reconstruction_distance(&states, &actions, &mut self.latent_noise)).unsqueeze(-1);
            let (next_actions, _) = self.sac.actor.sample(&next, &mut self.sac.noise);
            let (here_actions, _) = self.sac.actor.sample(&states, &mut self.sac.noise);
            let both_states = Tensor::cat(&[&states, &next], -2);
            let both_actions = Tensor::cat(&[&here_actions, &next_actions], -2);
            let ood = out_of_distribution(&self.vae.reconstruction_distance(&both_states, &both_actions, &mut self.latent_noise), &threshold);
            let target = td_target(&batch.rewards, &batch.terminated, &self.sac.critic.target_min(&next, &next_actions), c.sac.gamma);
            (target, both_states, both_actions, ood)
        });
        let (q1, q2) = self.sac.critic.q(&states, &actions);
        let td = super::sac::twin_td_loss(&q1, &q2, &target);
        let (ood_q1, ood_q2) = self.sac.critic.q(&both_states, &both_actions);
        let penalty = ood_penalty(&ood_q1, &ood_q2, &ood, c.ood_penalty);
        self.sac.critic.step(&(&td + &penalty));

        let (sampled, log_prob) = self.sac.actor.sample(&states, &mut self.sac.noise);
        self.sac.temperature.step(&log_prob);
        let (p1, p2) = self.sac.critic.q(&states, &sampled);
        let actor_loss = super::sac::actor_loss(&self.sac.temperature.alpha(), &log_prob, &p1, &p2);
        self.sac.actor.step(&actor_loss);
        self.sac.critic.update_targets();

        vec![
            ("td_loss", td.detach()),
            ("actor_loss", actor_loss.detach()),
            ("q_mean", nets::batch_mean(&q1).detach()),
            ("alpha", self.sac.temperature.alpha().squeeze_dim(-1)),
            ("log_prob", nets::batch_mean(&log_prob).detach()),
            ("ood_penalty", penalty.detach()),
            ("ood_share", nets::batch_mean(&ood)),
            ("vae_loss", vae_loss.detach()),
        ]
    }

    super::acts_through!(sac);

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = self.sac.state();
        state.extend(super::trained_state("vae", &self.vae.store, &self.vae.optimizer));
        state
    }

    fn load_state(&mut self, state: &BTreeMap<String, Tensor>) -> Result<()> {
        self.sac.load_state(state)?;
        super::load_trained("vae", &mut self.vae.store, &mut self.vae.optimizer, state)
    }

    fn streams(&self) -> serde_json::Value {
        pack::streams_json(&[&self.sac.noise, &self.latent_noise])
    }

    fn load_streams(&mut self, streams: &serde_json::Value) -> Result<()> {
        self.sac.noise.load(streams)?;
        self.latent_noise.load(streams)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vae_loss_by_hand() {
        // Reconstruction: row 0 misses by (0.5, 0) → 0.25, row 1 by (0, 0) → 0; mean 0.125.
        // KL: row 0 μ = 0, log σ = 0 → 0; row 1 μ = 1, log σ = ln 2 → −ln 2 + (4 + 1)/2 − ½.
        let reconstruction = Tensor::from_slice2(&[[0.5f32, 0.0], [0.2, 0.3]]);
        let actions = Tensor::from_slice2(&[[0.0f32, 0.0], [0.2, 0.3]]);
        let mean = Tensor::from_slice2(&[[0.0f32], [1.0]]);
        let log_std = Tensor::from_slice2(&[[0.0f32], [2f32.ln()]]);
        let (loss, kl) = vae_loss(&reconstruction, &actions, &mean, &log_std);
        let expected_kl = (-(2f64.ln()) + 2.5 - 0.5) / 2.0;
        assert!((kl.double_value(&[]) - expected_kl).abs() < 1e-6, "{}", kl.double_value(&[]));
        assert!((loss.double_value(&[]) - (0.125 + expected_kl)).abs() < 1e-6);
    }

    #[test]
    fn out_of_distribution_mask_and_penalty_by_hand() {
        // δ = 0.3: distances 0.1 and 0.3 are in distribution, 0.5 is not.
        let ood = out_of_distribution(&Tensor::from_slice(&[0.1f32, 0.5, 0.3]), &Tensor::from(0.3f32));
        assert_eq!(Vec::<f32>::try_from(&ood).unwrap(), [0.0, 1.0, 0.0]);
        // λ = 2: Q1 = [1, 4, 9] → mean c·Q1 = 4/3; Q2 = [0, −1, 5] → −1/3; 2·(4/3 − 1/3) = 2.
        let penalty = ood_penalty(&Tensor::from_slice(&[1.0f32, 4.0, 9.0]), &Tensor::from_slice(&[0.0f32, -1.0, 5.0]), &ood, 2.0);
        assert!((penalty.double_value(&[]) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn td_target_has_no_entropy_term() {
        // r + γ(1 − done)·min Q′: 1 + 0.5·2 = 2; an ended episode keeps its reward, 3.
        let y = td_target(&Tensor::from_slice(&[1.0f32, 3.0]), &Tensor::from_slice(&[0.0f32, 1.0]), &Tensor::from_slice(&[2.0f32, 9.0]), 0.5);
        assert_eq!(Vec::<f32>::try_from(&y).unwrap(), [2.0, 3.0]);
    }
}

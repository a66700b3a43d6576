//! A conditional VAE over actions (Fujimoto, Meger & Precup 2019, BCQ's generative model), as
//! A2PR and SCQ use it: encoder (s, a) → (μ, log σ) of a latent of size 2d, z = μ + σ·ε, decoder
//! (s, z) → tanh(·) in [−1, 1]^d. Its losses belong to the algorithms (they weight and reduce
//! them differently); this file holds the networks and the KL term both build on.

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use super::Spec;
use crate::nets::adam::Adam;
use crate::nets::stack::StackedMlp;
use crate::nets::{Activation, Mlp, Normal};

/// KL(N(μ, σ²) ‖ N(0, 1)) of each latent value, −log σ + (σ² + μ²)/2 − ½, shaped as `mean`.
pub fn kl_to_standard_normal(mean: &Tensor, log_std: &Tensor) -> Tensor {
    ((log_std * 2.0).exp() + mean.square() - 1.0) * 0.5 - log_std
}

/// The VAE's networks and their optimizer; `N` is one seed's [`Mlp`] or a stack's.
pub struct ActionVae<N: Module = Mlp> {
    pub store: nn::VarStore,
    encoder: N,
    decoder: N,
    pub optimizer: Adam,
    latent: i64,
}

impl ActionVae {
    pub fn new(spec: &Spec, hidden: &[i64], lr: f64, rng: &mut impl rand::Rng) -> ActionVae {
        let latent = 2 * spec.actions;
        let store = nn::VarStore::new(Device::Cpu);
        let encoder = Mlp::with_activation(&(store.root() / "encoder"), spec.observation_dim + spec.actions, hidden, 2 * latent, Activation::Relu, rng);
        let decoder = Mlp::with_activation(&(store.root() / "decoder"), spec.observation_dim + latent, hidden, spec.actions, Activation::Relu, rng);
        let optimizer = Adam::new(&store, lr);
        ActionVae { store, encoder, decoder, optimizer, latent }
    }

    /// The VAEs of `seeds` stacked seeds (values set from the members' states).
    pub fn stacked(&self, seeds: i64) -> ActionVae<StackedMlp> {
        let store = nn::VarStore::new(Device::Cpu);
        let encoder = StackedMlp::like(&(store.root() / "encoder"), &self.encoder, seeds);
        let decoder = StackedMlp::like(&(store.root() / "decoder"), &self.decoder, seeds);
        let optimizer = Adam::new(&store, self.optimizer.lr);
        ActionVae { store, encoder, decoder, optimizer, latent: self.latent }
    }
}

impl<N: Module> ActionVae<N> {
    /// (ã, μ, log σ) for actions `actions` in states `states`, the latent drawn from `noise`; log σ
    /// clamped to [−4, 15] (BCQ's, for numerical stability).
    pub fn reconstruct(&self, states: &Tensor, actions: &Tensor, noise: &mut impl Normal) -> (Tensor, Tensor, Tensor) {
        let out = self.encoder.forward(&Tensor::cat(&[states, actions], -1));
        let mean = out.narrow(-1, 0, self.latent);
        let log_std = out.narrow(-1, self.latent, self.latent).clamp(-4.0, 15.0);
        let z = &mean + log_std.exp() * noise.normal(&mean.size(), 1.0);
        (self.decoder.forward(&Tensor::cat(&[states, &z], -1)).tanh(), mean, log_std)
    }

    /// ‖VAE(s, a) − a‖₂ per row, [B]: how far the VAE's reconstruction of an action lands from
    /// it (small for actions like the data's).
    pub fn reconstruction_distance(&self, states: &Tensor, actions: &Tensor, noise: &mut impl Normal) -> Tensor {
        (self.reconstruct(states, actions, noise).0 - actions).square().sum_dim_intlist([-1].as_slice(), false, Kind::Float).sqrt()
    }

    /// A step on the VAE's loss (one value per seed).
    pub fn step(&mut self, loss: &Tensor) {
        self.optimizer.seeds_step(loss);
    }
}

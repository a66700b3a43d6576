//! `exid envs check`: does an environment reset and step from Rust, and is it deterministic?
//! Two fresh instances run the same seeded random policy; their trajectories must hash the same.

use std::time::Instant;

use sha2::{Digest, Sha256};

use super::bridge::{Env, EnvError, Step};
use super::registry::EnvSpec;
use crate::seed;

#[derive(Debug, Clone)]
pub struct Rollout {
    pub steps: usize,
    pub episodes: usize,
    /// SHA-256 over every observation, reward and end flag, in order.
    pub digest: String,
    pub seconds: f64,
}

impl Rollout {
    pub fn steps_per_second(&self) -> f64 {
        self.steps as f64 / self.seconds.max(1e-9)
    }
}

#[derive(Debug, Clone)]
pub struct CheckReport {
    pub first: Rollout,
    pub second: Rollout,
}

impl CheckReport {
    pub fn deterministic(&self) -> bool {
        self.first.digest == self.second.digest
    }
}

/// Step a seeded uniform random policy for `steps` steps after `reset(seed)`; later resets are
/// unseeded and continue the env's own stream, as data collection does. `observe` sees every
/// observation (the reset ones with `None`). Returns the number of finished episodes.
pub fn random_policy(
    env: &mut Env,
    seed: u64,
    steps: usize,
    mut observe: impl FnMut(&[f32], Option<&Step>),
) -> Result<usize, EnvError> {
    let mut rng = seed::rng(seed, "random-policy-actions");
    observe(&env.reset(Some(seed))?, None);
    let mut episodes = 0;
    for _ in 0..steps {
        let action = env.action_space().sample(&mut rng);
        let step = env.step(&action)?;
        observe(&step.observation, Some(&step));
        if step.terminated || step.truncated {
            episodes += 1;
            observe(&env.reset(None)?, None);
        }
    }
    Ok(episodes)
}

/// A fresh instance runs the random policy; the digest covers every observation, reward and flag.
pub fn random_rollout(spec: &EnvSpec, seed: u64, steps: usize) -> Result<Rollout, EnvError> {
    let mut env = Env::make(spec)?;
    let mut hasher = Sha256::new();
    let started = Instant::now();
    let episodes = random_policy(&mut env, seed, steps, |observation, step| {
        for value in observation {
            hasher.update(value.to_le_bytes());
        }
        if let Some(step) = step {
            hasher.update(step.reward.to_le_bytes());
            hasher.update([step.terminated as u8, step.truncated as u8]);
        }
    })?;
    let seconds = started.elapsed().as_secs_f64();
    Ok(Rollout { steps, episodes, digest: hex::encode(hasher.finalize()), seconds })
}

pub fn check(spec: &EnvSpec, seed: u64, steps: usize) -> Result<CheckReport, EnvError> {
    Ok(CheckReport { first: random_rollout(spec, seed, steps)?, second: random_rollout(spec, seed, steps)? })
}

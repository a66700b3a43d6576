//! The behaviour policy of Schweighofer et al., "A Dataset Perspective on Offline Reinforcement
//! Learning" (CoLLAs 2022), whose datasets ExID uses: an online DQN trained from scratch, whose
//! experience replay is the `replay` dataset and whose final policy makes the others.
//!
//! Recipe (their code's settings): critic 3×256 SELU; 100,000 environment steps; learning buffer
//! 50,000; batch 32; Adam lr 1e-4; one gradient step per environment step; ε decayed linearly
//! from 1.0 to 0.01 over the first 1,000 steps; γ 0.95 for CartPole and MiniGrid, 0.99 otherwise.
//! Deviation: the target network is hard-copied every 100 gradient steps (the recipe leaves the
//! interval unstated; 100 is ExID's value).

use rand::RngExt;
use serde::Serialize;
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::data::Transitions;
use crate::envs::{Action, Env, EnvError, Policy, Space};
use crate::nets::{self, Mlp};

#[derive(Debug, Clone, Serialize)]
pub struct Config {
    /// Environment steps of training. Default 100,000 (Schweighofer et al.).
    pub steps: usize,
    /// Learning (replay) buffer capacity. Default 50,000.
    pub buffer: usize,
    /// Minibatch size. Default 32.
    pub batch: i64,
    /// Adam learning rate. Default 1e-4.
    pub lr: f64,
    /// Discount. 0.95 for CartPole and MiniGrid, 0.99 otherwise (from the env registry).
    pub gamma: f64,
    /// ε at the start and after the decay; decay length in environment steps. 1.0, 0.01, 1,000.
    pub epsilon_start: f64,
    pub epsilon_end: f64,
    pub epsilon_decay_steps: usize,
    /// Gradient steps between hard target-network copies. Default 100 (ExID's value).
    pub target_every: usize,
    /// Hidden layer widths. Default [256, 256, 256].
    pub hidden: Vec<i64>,
}

impl Config {
    pub fn new(steps: usize, gamma: f64) -> Config {
        Config {
            steps,
            buffer: 50_000,
            batch: 32,
            lr: 1e-4,
            gamma,
            epsilon_start: 1.0,
            epsilon_end: 0.01,
            epsilon_decay_steps: 1_000,
            target_every: 100,
            hidden: vec![256, 256, 256],
        }
    }

    fn epsilon(&self, step: usize) -> f64 {
        let progress = (step as f64 / self.epsilon_decay_steps.max(1) as f64).min(1.0);
        self.epsilon_start + (self.epsilon_end - self.epsilon_start) * progress
    }
}

/// A trained Q-network acting ε-greedily (ε = 0 is the greedy `expert`, 0.2 the `noisy` one).
pub struct QPolicy {
    pub net: Mlp,
    pub _store: nn::VarStore,
    pub actions: usize,
    pub epsilon: f64,
    pub rng: rand_pcg::Pcg64,
}

impl QPolicy {
    fn greedy(&self, observation: &[f32]) -> i64 {
        tch::no_grad(|| {
            let state = Tensor::from_slice(observation).unsqueeze(0);
            nets::greedy(&self.net.forward(&state)).int64_value(&[0])
        })
    }
}

impl Policy for QPolicy {
    fn act(&mut self, observation: &[f32]) -> Action {
        if self.epsilon > 0.0 && self.rng.random::<f64>() < self.epsilon {
            Action::Discrete(self.rng.random_range(0..self.actions as i64))
        } else {
            Action::Discrete(self.greedy(observation))
        }
    }
}

/// A fixed-capacity ring of transitions, stored as tensors so a minibatch is one index_select.
struct Buffer {
    observations: Tensor,
    next_observations: Tensor,
    actions: Tensor,
    rewards: Tensor,
    not_done: Tensor,
    size: i64,
    next: i64,
}

impl Buffer {
    fn new(capacity: i64, dims: i64) -> Buffer {
        let f = (Kind::Float, Device::Cpu);
        Buffer {
            observations: Tensor::zeros([capacity, dims], f),
            next_observations: Tensor::zeros([capacity, dims], f),
            actions: Tensor::zeros([capacity], (Kind::Int64, Device::Cpu)),
            rewards: Tensor::zeros([capacity], f),
            not_done: Tensor::zeros([capacity], f),
            size: 0,
            next: 0,
        }
    }

    fn push(&mut self, observation: &[f32], action: i64, reward: f64, next: &[f32], terminated: bool) {
        let i = self.next;
        self.observations.get(i).copy_(&Tensor::from_slice(observation));
        self.next_observations.get(i).copy_(&Tensor::from_slice(next));
        let _ = self.actions.get(i).fill_(action);
        let _ = self.rewards.get(i).fill_(reward);
        let _ = self.not_done.get(i).fill_(if terminated { 0.0 } else { 1.0 });
        let capacity = self.rewards.size()[0];
        self.next = (self.next + 1) % capacity;
        self.size = (self.size + 1).min(capacity);
    }
}

/// Train online; return the final policy and every transition seen (the `replay` data).
pub fn train(
    env: &mut Env,
    config: &Config,
    seed: u64,
    mut progress: impl FnMut(usize),
) -> Result<(QPolicy, Transitions), EnvError> {
    let Space::Discrete { n } = env.action_space().clone() else {
        panic!("the online DQN behaviour policy needs discrete actions; the registry routes continuous envs elsewhere");
    };
    let dims = env.observation_dim() as i64;
    let mut init_rng = crate::seed::rng(seed, "online-dqn-init");
    let mut batch_rng = crate::seed::rng(seed, "online-dqn-minibatches");
    let store = nn::VarStore::new(Device::Cpu);
    let net = Mlp::new(&store.root(), dims, &config.hidden, n as i64, &mut init_rng);
    let mut target_store = nn::VarStore::new(Device::Cpu);
    let target = Mlp::new(&target_store.root(), dims, &config.hidden, n as i64, &mut init_rng);
    nets::hard_update(&mut target_store, &store);
    let mut optimizer = nn::Adam::default().build(&store, config.lr).expect("Adam over a fresh VarStore");
    let mut rng = crate::seed::rng(seed, "online-dqn-exploration");
    let mut buffer = Buffer::new(config.buffer as i64, dims);
    let mut replay = Transitions::empty(dims as usize, None);

    let mut observation = env.reset(Some(crate::seed::derive(seed, "online-dqn-env")))?;
    let mut start = true;
    let mut gradient_steps = 0;
    for step in 0..config.steps {
        let action = if rng.random::<f64>() < config.epsilon(step) {
            rng.random_range(0..n as i64)
        } else {
            tch::no_grad(|| nets::greedy(&net.forward(&Tensor::from_slice(&observation).unsqueeze(0))).int64_value(&[0]))
        };
        let outcome = env.step(&Action::Discrete(action))?;
        // The collection budget ends the last episode: mark it truncated (bootstrap from s').
        let truncated = outcome.truncated || step + 1 == config.steps;
        replay.push(&observation, &Action::Discrete(action), outcome.reward, &outcome.observation, outcome.terminated, truncated, start);
        buffer.push(&observation, action, outcome.reward, &outcome.observation, outcome.terminated);
        start = outcome.terminated || outcome.truncated;
        observation = if start { env.reset(None)? } else { outcome.observation };

        if buffer.size >= config.batch {
            let index = nets::sample_indices(&mut batch_rng, buffer.size, config.batch);
            let states = buffer.observations.index_select(0, &index);
            let q = nets::q_taken(&net.forward(&states), &buffer.actions.index_select(0, &index));
            let target_q = tch::no_grad(|| {
                let next_max = target.forward(&buffer.next_observations.index_select(0, &index)).amax(1, false);
                buffer.rewards.index_select(0, &index) + buffer.not_done.index_select(0, &index) * next_max * config.gamma
            });
            optimizer.backward_step(&nets::huber(&q, &target_q));
            gradient_steps += 1;
            if gradient_steps % config.target_every == 0 {
                nets::hard_update(&mut target_store, &store);
            }
        }
        progress(step);
    }
    let policy = QPolicy { net, _store: store, actions: n, epsilon: 0.0, rng: crate::seed::rng(seed, "unused") };
    Ok((policy, replay))
}

/// Run `policy` for exactly `steps` transitions (episodes reset unseeded after the first, seeded
/// reset); the last transition is marked truncated if its episode did not end.
pub fn collect(env: &mut Env, policy: &mut dyn Policy, steps: usize, reset_seed: u64, mut progress: impl FnMut(usize)) -> Result<Transitions, EnvError> {
    let continuous = match env.action_space() {
        Space::Discrete { .. } => None,
        Space::Box { low, .. } => Some(low.len()),
    };
    let mut data = Transitions::empty(env.observation_dim(), continuous);
    let mut observation = env.reset(Some(reset_seed))?;
    let mut start = true;
    for step in 0..steps {
        let action = policy.act(&observation);
        let outcome = env.step(&action)?;
        let truncated = outcome.truncated || step + 1 == steps;
        data.push(&observation, &action, outcome.reward, &outcome.observation, outcome.terminated, truncated, start);
        start = outcome.terminated || outcome.truncated;
        observation = if start { env.reset(None)? } else { outcome.observation };
        progress(step);
    }
    Ok(data)
}

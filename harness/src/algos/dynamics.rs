//! The probabilistic dynamics ensemble of MOPO (Yu et al. 2020, "MOPO: Model-based Offline Policy
//! Optimization", after Chua et al.'s PETS and Janner et al.'s MBPO): E Gaussian MLPs over
//! (s, a) predicting the state change Δs = s' − s and the reward (a mean and a log-variance each)
//! and a termination logit, trained on the dataset by Gaussian negative log-likelihood (plus a
//! logistic loss for termination), each member on its own minibatches. A seeded holdout (10% of the
//! rows, at most 5,000) stops training when no member's holdout error has improved by 1% for
//! `patience` epochs (error: squared error of the means plus the termination log-loss); the
//! `elites` members with the lowest holdout error are used for rollouts.
//!
//! All members run as one batched network (weights [E, in, out], one `baddbmm` per layer), so a
//! forward costs one operation per layer whatever the ensemble size.
//!
//! Inputs (states, and actions as one-hot vectors or in [−1, 1]) and targets are standardised with
//! the training rows' statistics; predictions are mapped back. Deviations: 1. three hidden layers
//! of 200 with ReLU (MOPO: four of 200 with swish); 2. log-variances clamped to [−10, 0.5] rather
//! than soft-bounded by learned limits.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::data::batch::TensorDataset;
use crate::nets::{self, adam::Adam};

/// The model's version, part of a sweep's dynamics identity: a change to how a model is fitted
/// (2: constant features keep scale 1) gives new model folders instead of reusing old ones.
pub const MODEL_VERSION: u32 = 2;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsConfig {
    /// Ensemble members E. Default 7 (MOPO).
    pub members: i64,
    /// Members kept for rollouts. Default 5 (MOPO).
    pub elites: i64,
    /// Hidden widths. Default [200, 200, 200].
    pub hidden: Vec<i64>,
    /// Adam learning rate. Default 1e-3 (MBPO).
    pub lr: f64,
    /// Minibatch size per member. Default 256 (MBPO).
    pub batch: i64,
    /// Most passes over the training rows. Default 200.
    pub max_epochs: usize,
    /// Epochs without a 1% holdout improvement before stopping. Default 5 (MBPO).
    pub patience: usize,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        DynamicsConfig { members: 7, elites: 5, hidden: vec![200, 200, 200], lr: 1e-3, batch: 256, max_epochs: 200, patience: 5 }
    }
}

/// How an action enters the model.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub enum ActionInput {
    /// One-hot over n actions.
    Discrete(i64),
    /// d values in [−1, 1] (the continuous learners' unit box, see `sac::Space`).
    Continuous(i64),
}

impl ActionInput {
    pub fn width(self) -> i64 {
        match self {
            ActionInput::Discrete(n) | ActionInput::Continuous(n) => n,
        }
    }

    /// The model's action input for actions as stored (i64 [N] or unit-box f32 [N, d]).
    pub fn encode(self, actions: &Tensor) -> Tensor {
        match self {
            ActionInput::Discrete(n) => actions.one_hot(n).to_kind(Kind::Float),
            ActionInput::Continuous(_) => actions.shallow_clone(),
        }
    }
}

/// What training found, for the record (dynamics.json).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Fit {
    pub epochs: usize,
    pub train_rows: i64,
    pub holdout_rows: i64,
    /// Holdout error of each member: mean squared error of its mean prediction (standardised
    /// targets) plus its termination log-loss.
    pub holdout_mse: Vec<f64>,
    pub elites: Vec<i64>,
}

/// One prediction of the elites: per elite, means and standard deviations in real units.
pub struct Prediction {
    /// [K, N, d]: predicted next states.
    pub next_mean: Tensor,
    /// [K, N, d + 1]: standard deviations of (Δs, r).
    pub std: Tensor,
    /// [K, N]
    pub reward_mean: Tensor,
    /// [K, N]: termination probability.
    pub terminated: Tensor,
}

pub struct Ensemble {
    pub store: nn::VarStore,
    weights: Vec<Tensor>,
    biases: Vec<Tensor>,
    pub config: DynamicsConfig,
    pub action: ActionInput,
    state_dim: i64,
    /// Standardisation of inputs and of (Δs, r) targets; set by `fit` (or a load).
    stats: BTreeMap<&'static str, Tensor>,
    pub elites: Tensor,
}

const STATS: [&str; 4] = ["input_mean", "input_std", "target_mean", "target_std"];

impl Ensemble {
    pub fn new(state_dim: i64, action: ActionInput, config: &DynamicsConfig, seed: u64) -> Ensemble {
        let store = nn::VarStore::new(Device::Cpu);
        let mut rng = crate::seed::rng(seed, "dynamics-init");
        let root = store.root();
        let mut widths = vec![state_dim + action.width()];
        widths.extend(&config.hidden);
        widths.push(2 * (state_dim + 1) + 1); // mean and log-variance of (Δs, r), a termination logit
        let (mut weights, mut biases) = (Vec::new(), Vec::new());
        for (layer, pair) in widths.windows(2).enumerate() {
            let (inputs, outputs) = (pair[0], pair[1]);
            let gain = if layer + 2 < widths.len() { 2f64.sqrt() } else { 1.0 };
            let init = nets::normal(&mut rng, &[config.members, inputs, outputs], gain / (inputs as f64).sqrt());
            let w = (&root / format!("layer{layer}")).var("weight", &[config.members, inputs, outputs], nn::Init::Const(0.0));
            tch::no_grad(|| w.shallow_clone().copy_(&init));
            weights.push(w);
            biases.push((&root / format!("layer{layer}")).var("bias", &[config.members, 1, outputs], nn::Init::Const(0.0)));
        }
        let inputs = state_dim + action.width();
        let stats = BTreeMap::from([
            ("input_mean", Tensor::zeros([inputs], (Kind::Float, Device::Cpu))),
            ("input_std", Tensor::ones([inputs], (Kind::Float, Device::Cpu))),
            ("target_mean", Tensor::zeros([state_dim + 1], (Kind::Float, Device::Cpu))),
            ("target_std", Tensor::ones([state_dim + 1], (Kind::Float, Device::Cpu))),
        ]);
        let elites = Tensor::arange(config.elites.min(config.members), (Kind::Int64, Device::Cpu));
        Ensemble { store, weights, biases, config: config.clone(), action, state_dim, stats, elites }
    }

    /// Raw outputs [E, N, out] for standardised inputs [E, N, in].
    fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.weights.len() - 1;
        let mut h = x.shallow_clone();
        for (layer, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            h = b.baddbmm(&h, w, 1.0, 1.0);
            if layer < last {
                h = h.relu();
            }
        }
        h
    }

    fn split(&self, out: &Tensor) -> (Tensor, Tensor, Tensor) {
        let d = self.state_dim + 1;
        (out.narrow(2, 0, d), out.narrow(2, d, d).clamp(-10.0, 0.5), out.narrow(2, 2 * d, 1).squeeze_dim(2))
    }

    fn inputs(&self, states: &Tensor, actions: &Tensor) -> Tensor {
        (Tensor::cat(&[states.shallow_clone(), self.action.encode(actions)], 1) - &self.stats["input_mean"]) / &self.stats["input_std"]
    }

    /// Train on `data` (actions already encoded as the learner stores them: i64 or unit box).
    pub fn fit(&mut self, data: &TensorDataset, actions: &Tensor, seed: u64) -> Result<Fit> {
        let mut rng = crate::seed::rng(seed, "dynamics-training");
        let rows = data.len;
        anyhow::ensure!(rows >= 10, "the dynamics model needs at least 10 transitions, the dataset has {rows}");
        let mut order: Vec<i64> = (0..rows).collect();
        order.shuffle(&mut rng);
        let holdout_rows = (rows / 10).clamp(1, 5000);
        let holdout = Tensor::from_slice(&order[..holdout_rows as usize]);
        let train = Tensor::from_slice(&order[holdout_rows as usize..]);
        let train_rows = rows - holdout_rows;
        let select = |index: &Tensor| {
            let states = data.observations.index_select(0, index);
            let next = data.next_observations.index_select(0, index);
            let target = Tensor::cat(&[&next - &states, data.rewards.index_select(0, index).unsqueeze(1)], 1);
            (states, actions.index_select(0, index), target, data.terminated.index_select(0, index))
        };
        let (train_states, train_actions, train_target, train_done) = select(&train);
        let raw_inputs = Tensor::cat(&[train_states.shallow_clone(), self.action.encode(&train_actions)], 1);
        // A feature (nearly) constant in the data keeps scale 1, as mbpo's scaler and `sac::Space`
        // do: dividing by its ~0 spread put any other value millions of units out (Sales
        // Promotion's expert always offers the same discount; the policy's other discounts made
        // the model's rewards run to 10⁵ and MOPO's critic to NaN).
        let std_of = |t: &Tensor| {
            let spread = t.std_dim([0].as_slice(), false, false);
            spread.where_self(&spread.gt(1e-6), &spread.ones_like())
        };
        self.stats.insert("input_mean", raw_inputs.mean_dim([0].as_slice(), false, Kind::Float));
        self.stats.insert("input_std", std_of(&raw_inputs));
        self.stats.insert("target_mean", train_target.mean_dim([0].as_slice(), false, Kind::Float));
        self.stats.insert("target_std", std_of(&train_target));
        let x_train = self.inputs(&train_states, &train_actions);
        let y_train = (&train_target - &self.stats["target_mean"]) / &self.stats["target_std"];
        let (h_states, h_actions, h_target, h_done) = select(&holdout);
        let x_hold = self.inputs(&h_states, &h_actions).unsqueeze(0).expand([self.config.members, -1, -1], false);
        let y_hold = (&h_target - &self.stats["target_mean"]) / &self.stats["target_std"];
        let done_hold = h_done.unsqueeze(0).expand([self.config.members, -1], false);

        let mut optimizer = Adam::new(&self.store, self.config.lr);
        let e = self.config.members;
        let batch = self.config.batch.min(train_rows).max(1);
        let steps_per_epoch = (train_rows + batch - 1) / batch;
        // Each member's holdout error: the squared error of its mean (standardised targets) plus
        // its termination log-loss, so that stopping waits for every head.
        let holdout_mse = |ensemble: &Ensemble| -> Vec<f64> {
            tch::no_grad(|| {
                let (mean, _, logit) = ensemble.split(&ensemble.forward(&x_hold));
                let squared = (mean - y_hold.unsqueeze(0)).square().mean_dim([1, 2].as_slice(), false, Kind::Float);
                let termination = logit.binary_cross_entropy_with_logits::<Tensor>(&done_hold, None, None, tch::Reduction::None).mean_dim([1].as_slice(), false, Kind::Float);
                Vec::<f64>::try_from((squared + termination).to_kind(Kind::Double)).expect("a vector")
            })
        };
        let mut best = holdout_mse(self);
        let mut best_state: Vec<Tensor> = self.store.trainable_variables().iter().map(|t| t.copy()).collect();
        let (mut stale, mut epochs) = (0, 0);
        for _ in 0..self.config.max_epochs {
            epochs += 1;
            for _ in 0..steps_per_epoch {
                let rows: Vec<i64> = (0..e * batch).map(|_| rand::RngExt::random_range(&mut rng, 0..train_rows)).collect();
                let index = Tensor::from_slice(&rows);
                let x = x_train.index_select(0, &index).view([e, batch, -1]);
                let y = y_train.index_select(0, &index).view([e, batch, -1]);
                let done = train_done.index_select(0, &index).view([e, batch]);
                let (mean, log_var, logit) = self.split(&self.forward(&x));
                let nll = ((mean - y).square() * (-&log_var).exp() + &log_var).mean(Kind::Float);
                let termination = logit.binary_cross_entropy_with_logits::<Tensor>(&done, None, None, tch::Reduction::Mean);
                optimizer.backward_step(&(nll + termination));
            }
            let now = holdout_mse(self);
            let improved = now.iter().zip(&best).any(|(n, b)| (b - n) / b.abs().max(1e-12) > 0.01);
            if improved {
                for (b, n) in best.iter_mut().zip(&now) {
                    *b = b.min(*n);
                }
                best_state = self.store.trainable_variables().iter().map(|t| t.copy()).collect();
                stale = 0;
            } else {
                stale += 1;
                if stale >= self.config.patience {
                    break;
                }
            }
        }
        tch::no_grad(|| {
            for (variable, saved) in self.store.trainable_variables().iter_mut().zip(&best_state) {
                variable.copy_(saved);
            }
        });
        let final_mse = holdout_mse(self);
        let mut ranked: Vec<i64> = (0..e).collect();
        ranked.sort_by(|a, b| final_mse[*a as usize].total_cmp(&final_mse[*b as usize]));
        ranked.truncate(self.config.elites.min(e) as usize);
        ranked.sort();
        self.elites = Tensor::from_slice(&ranked);
        if final_mse.iter().any(|v| !v.is_finite()) {
            anyhow::bail!("the dynamics model's holdout error is not finite ({final_mse:?})");
        }
        Ok(Fit { epochs, train_rows, holdout_rows, holdout_mse: final_mse, elites: ranked })
    }

    /// The elites' predictions for (s, a) (actions as the learner stores them), in real units.
    pub fn predict(&self, states: &Tensor, actions: &Tensor) -> Prediction {
        tch::no_grad(|| {
            let k = self.elites.size()[0];
            let x = self.inputs(states, actions).unsqueeze(0).expand([self.config.members, -1, -1], false);
            let out = self.forward(&x).index_select(0, &self.elites);
            let (mean, log_var, logit) = self.split(&out);
            let scale = &self.stats["target_std"];
            let mean = mean * scale + &self.stats["target_mean"];
            let std = (log_var * 0.5).exp() * scale;
            let d = self.state_dim;
            let next_mean = mean.narrow(2, 0, d) + states.unsqueeze(0).expand([k, -1, -1], false);
            Prediction { next_mean, reward_mean: mean.narrow(2, d, 1).squeeze_dim(2), std, terminated: logit.sigmoid() }
        })
    }

    pub fn state_dim(&self) -> i64 {
        self.state_dim
    }

    /// Weights, standardisation and elites, by name.
    pub fn tensors(&self) -> Vec<(String, Tensor)> {
        let mut named = crate::algos::store_state("dynamics", &self.store);
        for name in STATS {
            named.push((format!("stats.{name}"), self.stats[name].shallow_clone()));
        }
        named.push(("elites".into(), self.elites.shallow_clone()));
        named
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        Tensor::write_safetensors(&self.tensors(), path).with_context(|| format!("writing {}", path.display()))
    }

    pub fn load(&mut self, path: &Path) -> Result<()> {
        let saved: BTreeMap<String, Tensor> =
            Tensor::read_safetensors(path).with_context(|| format!("reading the dynamics model {}", path.display()))?.into_iter().collect();
        crate::algos::load_store("dynamics", &mut self.store, &saved)?;
        for name in STATS {
            let value = saved.get(&format!("stats.{name}")).with_context(|| format!("{}: no stats.{name}", path.display()))?;
            self.stats.insert(name, value.shallow_clone());
        }
        self.elites = saved.get("elites").with_context(|| format!("{}: no elites", path.display()))?.shallow_clone();
        Ok(())
    }
}

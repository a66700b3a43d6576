//! The teacher π_t of ExID (Gangopadhyay et al., §"teacher construction"): a network distilled
//! from the domain-knowledge rules D by behaviour cloning on the states of a dataset.
//!
//! Discrete actions: cross-entropy between the teacher's logits and the rule's action.
//! Continuous actions: mean squared error to the rule's prescribed values.
//! Reference implementation: the authors' code (sony/EXID) trains on all states of a
//! uniform-random-policy dataset (100k), Adam lr 1e-4, 100 epochs, batch 128, 3×256 SELU.
//!
//! Deviations (numbered):
//! 1. Default labels cover only the states where a rule fires (`Labels::Covered`); the authors'
//!    random labels for uncovered states (`Labels::RandomWhereUncovered`, faithful mode) were
//!    criticised in review for teaching noise.
//! 2. Each epoch visits the training states in a fresh seeded order drawn by exid's RNG.
//! 3. A teacher of continuous actions standardises its inputs with its training states' mean and
//!    standard deviation (saved with its weights), as exid's continuous learners standardise
//!    theirs: on raw Sales Promotion states (order counts in the hundreds) a teacher trained as
//!    the authors' agreed with its one-leaf rule within 5% of the action range on 3.7% of the
//!    covered states. A teacher of discrete actions reads raw states, as the discrete learners do.

use std::path::Path;

use anyhow::{Context, Result};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::envs::{Action, Policy};
use crate::knowledge::{ActionSpec, Program};
use crate::nets::{self, Mlp};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Labels {
    /// Train on covered states only (exid's default).
    Covered,
    /// Label uncovered states with uniformly random actions (the authors' code; faithful mode).
    RandomWhereUncovered,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TeacherConfig {
    /// Hidden layer widths. Default [256, 256, 256] (authors' code).
    pub hidden: Vec<i64>,
    /// Adam learning rate. Default 1e-4 (authors' code).
    pub lr: f64,
    /// Passes over the training states. Default 100 (authors' code).
    pub epochs: usize,
    /// Minibatch size. Default 128 (authors' code).
    pub batch: i64,
    /// Which states are labelled. Default `covered` (deviation 1).
    pub labels: Labels,
}

impl Default for TeacherConfig {
    fn default() -> Self {
        TeacherConfig { hidden: vec![256, 256, 256], lr: 1e-4, epochs: 100, batch: 128, labels: Labels::Covered }
    }
}

/// How well the teacher learned the rules.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Agreement {
    pub states: usize,
    pub covered_states: usize,
    /// Discrete: share of covered states where argmax π_t = the rule's action.
    /// Continuous: share of covered states within `tolerance` of the rule's value in every
    /// dimension.
    pub on_covered: f64,
    /// Continuous only: mean absolute difference to the rule's values on covered states.
    pub mean_abs_error: Option<f64>,
    /// Continuous only: the tolerance per action dimension, 5% of the range the training data's
    /// actions span (as `exid rules coverage` measures the data's own agreement), or of the
    /// environment's box in a dimension where the data's actions are constant. Absent in records
    /// made before it was stated, whose tolerance was 5% of the environment's box.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<Vec<f32>>,
}

impl Agreement {
    /// The tolerance as a reader wants it, `[0.02, 0.1]`: four significant digits, no float noise.
    pub fn shown_tolerance(&self) -> Option<String> {
        self.tolerance.as_deref().map(shown_tolerance)
    }
}

/// A tolerance per action dimension as a reader wants it, `[0.02, 0.1]`: four significant digits,
/// no float noise.
pub fn shown_tolerance(tolerance: &[f32]) -> String {
    let shown: Vec<String> = tolerance.iter().map(|v| format!("{}", format!("{v:.3e}").parse::<f32>().unwrap_or(*v))).collect();
    format!("[{}]", shown.join(", "))
}

/// The tolerance of a continuous teacher's agreement with its rules, per action dimension: 5%
/// of the range the dimension's values span in `values` (row-major, `dims` columns), or of
/// `low..high` (the environment's box) where the values are constant. Why not the box alone: an
/// insulin pump's box (simglucose) runs far beyond any dose given, so 5% of it passed every
/// state of a teacher whose doses were off by 0.059 U/min on average, 93% of the data's range.
pub fn agreement_tolerance(values: &[f32], dims: usize, (low, high): (&[f32], &[f32])) -> Vec<f32> {
    crate::data::column_ranges(values, dims).into_iter().enumerate().map(|(d, (min, max))| 0.05 * if max > min { max - min } else { high[d] - low[d] }).collect()
}

pub struct Teacher {
    pub store: nn::VarStore,
    pub net: Mlp,
    pub action: ActionSpec,
    /// Continuous: the action bounds the teacher's output is clamped to.
    pub bounds: Option<(Vec<f32>, Vec<f32>)>,
    /// Continuous: the mean and standard deviation its inputs are standardised with (deviation
    /// 3), untrained variables of `store`, so that they are saved and loaded with the weights.
    standardisation: Option<(Tensor, Tensor)>,
}

/// The version of how a teacher reads its inputs, part of a sweep's identity of a continuous
/// teacher: 2 standardises them (deviation 3), so older continuous teachers are made again.
pub const CONTINUOUS_INPUTS_VERSION: u32 = 2;

impl Teacher {
    pub fn new(inputs: usize, action: &ActionSpec, bounds: Option<(Vec<f32>, Vec<f32>)>, config: &TeacherConfig, rng: &mut impl rand::Rng) -> Teacher {
        let outputs = match action {
            ActionSpec::Discrete(names) | ActionSpec::Continuous(names) => names.len() as i64,
        };
        let store = nn::VarStore::new(Device::Cpu);
        let net = Mlp::new(&(store.root() / "teacher"), inputs as i64, &config.hidden, outputs, rng);
        let standardisation = matches!(action, ActionSpec::Continuous(_)).then(|| {
            let path = store.root() / "teacher_inputs";
            (path.zeros_no_train("mean", &[inputs as i64]), path.ones_no_train("std", &[inputs as i64]))
        });
        Teacher { store, net, action: action.clone(), bounds, standardisation }
    }

    /// Behaviour cloning of `rules` on `states` (f32 [N, d]).
    pub fn train(&mut self, rules: &Program, states: &Tensor, config: &TeacherConfig, seed: u64) -> Result<()> {
        let mut rng = crate::seed::rng(seed, "teacher-training");
        let prescription = rules.evaluate(states);
        let covered = Vec::<bool>::try_from(&prescription.covered)?;
        let n = covered.len();
        let (rows, targets) = match (&self.action, config.labels) {
            (ActionSpec::Discrete(names), labels) => {
                let mut labels_of = Vec::<i64>::try_from(&prescription.actions)?;
                let rows: Vec<i64> = match labels {
                    Labels::Covered => (0..n).filter(|&i| covered[i]).map(|i| i as i64).collect(),
                    Labels::RandomWhereUncovered => {
                        for (i, label) in labels_of.iter_mut().enumerate() {
                            if !covered[i] {
                                *label = rng.random_range(0..names.len() as i64);
                            }
                        }
                        (0..n as i64).collect()
                    }
                };
                (rows, Tensor::from_slice(&labels_of))
            }
            (ActionSpec::Continuous(_), labels) => {
                let mut values = prescription.actions.shallow_clone();
                let rows: Vec<i64> = match labels {
                    Labels::Covered => (0..n).filter(|&i| covered[i]).map(|i| i as i64).collect(),
                    Labels::RandomWhereUncovered => {
                        let (low, high) = self.bounds.clone().context("random labels for continuous actions need the action bounds")?;
                        let dims = low.len();
                        let random: Vec<f32> = (0..n * dims).map(|k| low[k % dims] + (high[k % dims] - low[k % dims]) * rng.random::<f32>()).collect();
                        let random = Tensor::from_slice(&random).view([n as i64, dims as i64]);
                        values = values.where_self(&prescription.covered.unsqueeze(1), &random);
                        (0..n as i64).collect()
                    }
                };
                (rows, values)
            }
        };
        anyhow::ensure!(!rows.is_empty(), "the rules cover none of the {n} training states: nothing to learn");
        if let Some((mean, std)) = &mut self.standardisation {
            // Over every training state, covered or not: the teacher is asked about all of them.
            let (state_mean, state_std) = crate::data::feature_statistics(&Vec::<f32>::try_from(states.flatten(0, -1))?, states.size()[1] as usize);
            tch::no_grad(|| {
                mean.copy_(&Tensor::from_slice(&state_mean));
                std.copy_(&Tensor::from_slice(&crate::data::usable_scale(&state_std)));
            });
        }
        let mut optimizer = nn::Adam::default().build(&self.store, config.lr)?;
        for _ in 0..config.epochs {
            let mut order = rows.clone();
            rand::seq::SliceRandom::shuffle(order.as_mut_slice(), &mut rng);
            for chunk in order.chunks(config.batch as usize) {
                let index = Tensor::from_slice(chunk);
                let output = self.forward(&states.index_select(0, &index));
                let target = targets.index_select(0, &index);
                let loss = match self.action {
                    ActionSpec::Discrete(_) => output.cross_entropy_for_logits(&target),
                    ActionSpec::Continuous(_) => output.mse_loss(&target, tch::Reduction::Mean),
                };
                optimizer.backward_step(&loss);
            }
        }
        Ok(())
    }

    /// Teacher outputs: logits (discrete) or actions (continuous), [B, |A|].
    pub fn forward(&self, states: &Tensor) -> Tensor {
        match &self.standardisation {
            Some((mean, std)) => self.net.forward(&((states - mean) / std)),
            None => self.net.forward(states),
        }
    }

    /// How well the teacher follows `rules` on `states`; `tolerance` (continuous actions only,
    /// per dimension) as [`agreement_tolerance`] makes it.
    pub fn agreement(&self, rules: &Program, states: &Tensor, tolerance: Option<&[f32]>) -> Result<Agreement> {
        let prescription = rules.evaluate(states);
        let covered_count = i64::try_from(prescription.covered.sum(Kind::Int64))? as usize;
        let output = tch::no_grad(|| self.forward(states));
        let (on_covered, mean_abs_error) = match &self.action {
            ActionSpec::Discrete(_) => {
                let same = nets::greedy(&output).eq_tensor(&prescription.actions).logical_and(&prescription.covered);
                (i64::try_from(same.sum(Kind::Int64))? as f64 / covered_count.max(1) as f64, None)
            }
            ActionSpec::Continuous(names) => {
                let tolerance = tolerance.context("a continuous teacher's agreement needs its tolerance per action dimension")?;
                anyhow::ensure!(tolerance.len() == names.len(), "{} tolerances for {} action dimensions", tolerance.len(), names.len());
                let error = (output - &prescription.actions).abs();
                let close = error.le_tensor(&Tensor::from_slice(tolerance)).all_dim(1, false).logical_and(&prescription.covered);
                let mask = prescription.covered.unsqueeze(1).to_kind(Kind::Float);
                let mae = f64::try_from((error * &mask).sum(Kind::Double))? / (covered_count.max(1) * names.len()) as f64;
                (i64::try_from(close.sum(Kind::Int64))? as f64 / covered_count.max(1) as f64, Some(mae))
            }
        };
        let tolerance = matches!(self.action, ActionSpec::Continuous(_)).then(|| tolerance.map(<[f32]>::to_vec)).flatten();
        Ok(Agreement { states: states.size()[0] as usize, covered_states: covered_count, on_covered, mean_abs_error, tolerance })
    }

    /// The first parameter holding a NaN or an infinity, if any.
    pub fn non_finite_parameter(&self) -> Option<String> {
        let mut variables: Vec<(String, Tensor)> = self.store.variables().into_iter().collect();
        variables.sort_by(|a, b| a.0.cmp(&b.0));
        variables.into_iter().find(|(_, t)| !bool::try_from(t.isfinite().all()).unwrap_or(false)).map(|(name, _)| name)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        self.store.save(path).with_context(|| format!("saving the teacher to {}", path.display()))
    }

    pub fn load(&mut self, path: &Path) -> Result<()> {
        let loaded = self.store.load(path).with_context(|| format!("loading the teacher from {}", path.display()));
        if loaded.is_err() && self.standardisation.is_some() {
            let names = Tensor::read_safetensors(path).map(|tensors| tensors.into_iter().map(|(name, _)| name).collect::<Vec<_>>());
            if names.is_ok_and(|names| names.iter().any(|n| n.starts_with("teacher.")) && !names.iter().any(|n| n.starts_with("teacher_inputs."))) {
                anyhow::bail!("{}: a teacher of continuous actions made before exid's standardised their inputs (it lacks teacher_inputs.mean and .std); make it again with `exid teacher`", path.display());
            }
        }
        loaded
    }
}

impl Policy for Teacher {
    fn act(&mut self, observation: &[f32]) -> Action {
        let output = tch::no_grad(|| self.forward(&Tensor::from_slice(observation).unsqueeze(0)));
        match (&self.action, &self.bounds) {
            (ActionSpec::Discrete(_), _) => Action::Discrete(nets::greedy(&output).int64_value(&[0])),
            (ActionSpec::Continuous(_), bounds) => {
                let mut values = Vec::<f32>::try_from(output.squeeze_dim(0)).expect("one action row");
                if let Some((low, high)) = bounds {
                    for (v, (l, h)) in values.iter_mut().zip(low.iter().zip(high)) {
                        *v = v.clamp(*l, *h);
                    }
                }
                Action::Continuous(values)
            }
        }
    }
}

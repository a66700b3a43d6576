//! What a trained agent does on a dataset's states, beside what the data did there: the first
//! thing to look at when a policy's return surprises (does it follow the state at all, or has it
//! settled on one action?).

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use tch::Tensor;

use crate::data::{Actions, Dataset};
use crate::input_error;
use crate::report::stats::quantile;

/// States per forward pass: bounds the activations' memory on large datasets.
const CHUNK: i64 = 8192;

#[derive(Debug, Clone, Serialize)]
pub struct ActionsProbe {
    pub env: String,
    pub states: usize,
    pub actions: ActionsOnStates,
}

#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionsOnStates {
    /// Per action: the share of states where the agent takes it and where the data took it, and
    /// the share of states where the agent takes the data's action.
    Discrete { names: Vec<String>, agent_share: Vec<f64>, data_share: Vec<f64>, agrees_with_data: f64 },
    /// Per action dimension, in the environment's units.
    Continuous { dimensions: Vec<Dimension>, feature: Option<String> },
}

#[derive(Debug, Clone, Serialize)]
pub struct Dimension {
    pub name: String,
    /// 25th, 50th and 75th percentiles over the states.
    pub agent_quartiles: [f64; 3],
    pub data_quartiles: [f64; 3],
    /// With a feature: the least-squares slope of the action on it, and their correlation.
    pub agent_on_feature: Option<Fit>,
    pub data_on_feature: Option<Fit>,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Fit {
    pub slope: f64,
    pub correlation: f64,
}

/// The agent of `run` (greedy, frozen) on every state of `dataset`; `feature` names a state
/// feature to regress continuous actions on.
pub fn actions(run: &Path, dataset: &Path, feature: Option<&str>) -> Result<ActionsProbe> {
    let (learner, spec) = super::train::restore(run)?;
    let data = Dataset::load(dataset)?;
    if data.manifest.env.id != spec.id {
        return Err(input_error!("{}: the dataset is of {}, the run {} of {}", dataset.display(), data.manifest.env.id, run.display(), spec.id));
    }
    let t = &data.transitions;
    if t.is_empty() {
        return Err(input_error!("{}: the dataset holds no transitions", dataset.display()));
    }
    let states = crate::nets::states_tensor(&t.observations, t.observation_dim);
    let chunks: Vec<Tensor> = tch::no_grad(|| states.split(CHUNK, 0).iter().map(|chunk| learner.act(chunk)).collect());
    let acted = Tensor::cat(&chunks, 0);
    let actions = match &t.actions {
        Actions::Discrete(taken) => {
            if feature.is_some() {
                return Err(input_error!("--feature regresses continuous actions; {} has discrete ones", spec.id));
            }
            let agent = Vec::<i64>::try_from(&acted).context("the agent's discrete actions")?;
            let share = |actions: &[i64], a: usize| actions.iter().filter(|&&x| x == a as i64).count() as f64 / actions.len() as f64;
            ActionsOnStates::Discrete {
                names: spec.actions.clone(),
                agent_share: (0..spec.actions.len()).map(|a| share(&agent, a)).collect(),
                data_share: (0..spec.actions.len()).map(|a| share(taken, a)).collect(),
                agrees_with_data: agent.iter().zip(taken).filter(|(a, b)| a == b).count() as f64 / taken.len() as f64,
            }
        }
        Actions::Continuous { values, dims } => {
            let agent = Vec::<f32>::try_from(acted.to_kind(tch::Kind::Float).view([-1])).context("the agent's continuous actions")?;
            let on = match feature {
                Some(name) => Some(column(&t.observations, t.observation_dim, crate::envs::feature_index(&spec.features, name)?)),
                None => None,
            };
            let dimensions = (0..*dims)
                .map(|d| {
                    let (agent, data) = (column(&agent, *dims, d), column(values, *dims, d));
                    Dimension {
                        name: spec.actions.get(d).cloned().unwrap_or_else(|| format!("action {d}")),
                        agent_quartiles: quartiles(&agent),
                        data_quartiles: quartiles(&data),
                        agent_on_feature: on.as_ref().map(|x| fit(x, &agent)),
                        data_on_feature: on.as_ref().map(|x| fit(x, &data)),
                    }
                })
                .collect();
            ActionsOnStates::Continuous { dimensions, feature: feature.map(str::to_string) }
        }
    };
    Ok(ActionsProbe { env: spec.id.clone(), states: t.len(), actions })
}

/// Column `d` of row-major `rows` with `columns` columns.
fn column(rows: &[f32], columns: usize, d: usize) -> Vec<f64> {
    rows.iter().skip(d).step_by(columns).map(|&v| v as f64).collect()
}

fn quartiles(values: &[f64]) -> [f64; 3] {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    [0.25, 0.5, 0.75].map(|q| quantile(&sorted, q))
}

/// Least squares y ≈ a + slope·x and Pearson's correlation (0 where either side is constant).
fn fit(x: &[f64], y: &[f64]) -> Fit {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let correlation = if sxx > 0.0 && syy > 0.0 { sxy / (sxx * syy).sqrt() } else { 0.0 };
    Fit { slope, correlation }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_and_quartiles_by_hand() {
        // x̄ = 2, ȳ = 12.5/3; Sxy = 4.5, Sxx = 2, Syy = 61/6: slope 2.25, r = 4.5/√(61/3) (numpy:
        // polyfit 2.25, corrcoef 0.997949).
        let f = fit(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.5]);
        assert!((f.slope - 2.25).abs() < 1e-12, "{f:?}");
        assert!((f.correlation - 4.5 / (61.0f64 / 3.0).sqrt()).abs() < 1e-12 && (f.correlation - 0.997_949).abs() < 1e-6, "{f:?}");
        let constant = fit(&[1.0, 2.0, 3.0], &[0.5, 0.5, 0.5]);
        assert_eq!((constant.slope, constant.correlation), (0.0, 0.0));
        // numpy.percentile([4, 1, 3, 2], [25, 50, 75]) = [1.75, 2.5, 3.25]
        assert_eq!(quartiles(&[4.0, 1.0, 3.0, 2.0]), [1.75, 2.5, 3.25]);
    }
}

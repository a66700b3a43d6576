//! Evaluation of a frozen policy: N episodes, each reset with its own fixed seed. The seeds depend
//! only on (evaluation seed, episode index), so every algorithm meets the same starting states.

use serde::Serialize;

use crate::envs::{Env, EnvError, Policy};
use crate::seed;

#[derive(Debug, Clone, Copy)]
pub struct EvalSettings {
    pub episodes: usize,
    pub seed: u64,
}

#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Episode {
    pub seed: u64,
    pub return_: f64,
    pub steps: usize,
    /// Ended inside the MDP (not by the time limit).
    pub terminated: bool,
    /// The environment's in-range measure (simglucose: time in range) over the episode's steps; an
    /// episode that ended by termination before the time limit counts the steps it did not live
    /// as out of range (simglucose ends an episode when glucose leaves 10–600 mg/dL: an early end
    /// is the worst outcome, not a shorter day).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub in_range: Option<f64>,
}

#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct EvalReport {
    pub episodes: Vec<Episode>,
    pub mean_return: f64,
    /// Sample standard deviation over episodes (0 for one episode).
    pub std_return: f64,
    /// Mean of the episodes' in-range shares, where the environment defines the measure.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_in_range: Option<f64>,
}

/// The reset seed of evaluation episode `index`.
pub fn episode_seed(settings: &EvalSettings, index: usize) -> u64 {
    seed::derive(settings.seed, &format!("eval-episode-{index}"))
}

pub fn evaluate(env: &mut Env, policy: &mut dyn Policy, settings: &EvalSettings) -> Result<EvalReport, EnvError> {
    let measure = env.spec().in_range.clone().map(|m| {
        let column = crate::envs::feature_index(&env.spec().features, &m.feature).expect("checked when the registry loaded");
        (column, m)
    });
    let time_limit = env.spec().config.get("max_episode_steps").and_then(serde_json::Value::as_u64).map(|l| l as usize);
    let mut episodes = Vec::with_capacity(settings.episodes);
    for index in 0..settings.episodes {
        let seed = episode_seed(settings, index);
        let mut observation = env.reset(Some(seed))?;
        let (mut return_, mut steps, mut inside) = (0.0, 0, 0usize);
        let terminated = loop {
            let step = env.step(&policy.act(&observation))?;
            return_ += step.reward;
            steps += 1;
            if let Some((column, m)) = &measure {
                inside += usize::from(m.contains(step.observation[*column]));
            }
            if step.terminated || step.truncated {
                break step.terminated;
            }
            observation = step.observation;
        };
        let lived_or_limit = if terminated { time_limit.map_or(steps, |limit| limit.max(steps)) } else { steps };
        let in_range = measure.as_ref().map(|_| inside as f64 / lived_or_limit.max(1) as f64);
        episodes.push(Episode { seed, return_, steps, terminated, in_range });
    }
    let returns: Vec<f64> = episodes.iter().map(|e| e.return_).collect();
    let (mean_return, std_return) = mean_std(&returns);
    let mean_in_range = measure.as_ref().map(|_| mean_std(&episodes.iter().filter_map(|e| e.in_range).collect::<Vec<_>>()).0);
    Ok(EvalReport { episodes, mean_return, std_return, mean_in_range })
}

pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    #[test]
    fn sample_standard_deviation() {
        let (mean, std) = super::mean_std(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(mean, 2.5);
        assert!((std - 1.2909944487358056).abs() < 1e-12);
    }
}

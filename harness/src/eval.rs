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

#[derive(Debug, Clone, Serialize)]
pub struct Episode {
    pub seed: u64,
    pub return_: f64,
    pub steps: usize,
    /// Ended inside the MDP (not by the time limit).
    pub terminated: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub episodes: Vec<Episode>,
    pub mean_return: f64,
    /// Sample standard deviation over episodes (0 for one episode).
    pub std_return: f64,
}

/// The reset seed of evaluation episode `index`.
pub fn episode_seed(settings: &EvalSettings, index: usize) -> u64 {
    seed::derive(settings.seed, &format!("eval-episode-{index}"))
}

pub fn evaluate(env: &mut Env, policy: &mut dyn Policy, settings: &EvalSettings) -> Result<EvalReport, EnvError> {
    let mut episodes = Vec::with_capacity(settings.episodes);
    for index in 0..settings.episodes {
        let seed = episode_seed(settings, index);
        let mut observation = env.reset(Some(seed))?;
        let (mut return_, mut steps) = (0.0, 0);
        let terminated = loop {
            let step = env.step(&policy.act(&observation))?;
            return_ += step.reward;
            steps += 1;
            if step.terminated || step.truncated {
                break step.terminated;
            }
            observation = step.observation;
        };
        episodes.push(Episode { seed, return_, steps, terminated });
    }
    let returns: Vec<f64> = episodes.iter().map(|e| e.return_).collect();
    let (mean_return, std_return) = mean_std(&returns);
    Ok(EvalReport { episodes, mean_return, std_return })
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

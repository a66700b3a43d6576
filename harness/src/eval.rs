//! Evaluation of a frozen policy: N episodes, each reset with its own fixed seed. The seeds depend
//! only on (evaluation seed, episode index), so every algorithm meets the same starting states.

use serde::Serialize;

use crate::envs::{Action, Env, EnvError, Policy};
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
    let scoring = Scoring::of(env);
    let mut episodes = Vec::with_capacity(settings.episodes);
    for index in 0..settings.episodes {
        let seed = episode_seed(settings, index);
        let mut observation = env.reset(Some(seed))?;
        let mut tally = Tally::new(seed);
        loop {
            let step = env.step(&policy.act(&observation))?;
            if let Some(episode) = tally.add(&step, &scoring) {
                episodes.push(episode);
                break;
            }
            observation = step.observation;
        }
    }
    Ok(report(episodes, &scoring))
}

/// A policy acting in several environments at once, one per seed of a pack: `observations[k]`
/// is environment k's current observation where `live[k]` (its action is then `Some`), a stale
/// one elsewhere (acted on or not, its action is ignored).
pub trait SideBySide {
    fn act(&mut self, observations: &[Vec<f32>], live: &[bool]) -> anyhow::Result<Vec<Option<Action>>>;
}

/// The evaluation of [`evaluate`] in every environment of `envs` whose `wanted` is set, stepped
/// side by side: each environment runs the same episodes (seeds) as alone, one after another,
/// and every tick asks `policy` once for all the environments still running. Each environment
/// sees exactly the resets and actions it would see alone, so each report is what [`evaluate`]
/// gives for that environment's policy.
pub fn evaluate_side_by_side(envs: &mut [&mut Env], wanted: &[bool], policy: &mut dyn SideBySide, settings: &EvalSettings) -> anyhow::Result<Vec<Option<EvalReport>>> {
    anyhow::ensure!(envs.len() == wanted.len(), "{} environments for {} seeds", envs.len(), wanted.len());
    let scorings: Vec<Scoring> = envs.iter().map(|env| Scoring::of(env)).collect();
    let mut episodes: Vec<Vec<Episode>> = envs.iter().map(|_| Vec::with_capacity(settings.episodes)).collect();
    let mut tallies: Vec<Option<Tally>> = envs.iter().map(|_| None).collect();
    let mut observations: Vec<Vec<f32>> = envs.iter().map(|env| vec![0.0; env.observation_dim()]).collect();
    // Start (or go on to) environment k's next episode, if it has one left.
    let next_episode = |env: &mut Env, episodes: &[Episode], tally: &mut Option<Tally>, observation: &mut Vec<f32>| -> Result<(), EnvError> {
        *tally = None;
        if episodes.len() < settings.episodes {
            let seed = episode_seed(settings, episodes.len());
            *observation = env.reset(Some(seed))?;
            *tally = Some(Tally::new(seed));
        }
        Ok(())
    };
    for k in (0..envs.len()).filter(|&k| wanted[k]) {
        next_episode(envs[k], &episodes[k], &mut tallies[k], &mut observations[k])?;
    }
    loop {
        let live: Vec<bool> = tallies.iter().map(Option::is_some).collect();
        if !live.contains(&true) {
            break;
        }
        let actions = policy.act(&observations, &live)?;
        for k in (0..envs.len()).filter(|&k| live[k]) {
            let action = actions[k].as_ref().ok_or_else(|| anyhow::anyhow!("no action for the running environment {k}"))?;
            let step = envs[k].step(action)?;
            let tally = tallies[k].as_mut().expect("live");
            if let Some(episode) = tally.add(&step, &scorings[k]) {
                episodes[k].push(episode);
                next_episode(envs[k], &episodes[k], &mut tallies[k], &mut observations[k])?;
            } else {
                observations[k] = step.observation;
            }
        }
    }
    Ok(episodes.into_iter().zip(wanted).zip(&scorings).map(|((episodes, &wanted), scoring)| wanted.then(|| report(episodes, scoring))).collect())
}

/// How an environment's episodes are scored beyond their return: its in-range measure (the
/// observation column it reads) and its time limit.
struct Scoring {
    measure: Option<(usize, crate::envs::InRange)>,
    time_limit: Option<usize>,
}

impl Scoring {
    fn of(env: &Env) -> Scoring {
        let measure = env.spec().in_range.clone().map(|m| {
            let column = crate::envs::feature_index(&env.spec().features, &m.feature).expect("checked when the registry loaded");
            (column, m)
        });
        let time_limit = env.spec().config.get("max_episode_steps").and_then(serde_json::Value::as_u64).map(|l| l as usize);
        Scoring { measure, time_limit }
    }
}

/// One episode's return, length and in-range steps so far.
struct Tally {
    seed: u64,
    return_: f64,
    steps: usize,
    inside: usize,
}

impl Tally {
    fn new(seed: u64) -> Tally {
        Tally { seed, return_: 0.0, steps: 0, inside: 0 }
    }

    /// Count one step; the finished episode when the step ended it.
    fn add(&mut self, step: &crate::envs::Step, scoring: &Scoring) -> Option<Episode> {
        self.return_ += step.reward;
        self.steps += 1;
        if let Some((column, m)) = &scoring.measure {
            self.inside += usize::from(m.contains(step.observation[*column]));
        }
        if !(step.terminated || step.truncated) {
            return None;
        }
        let terminated = step.terminated;
        let lived_or_limit = if terminated { scoring.time_limit.map_or(self.steps, |limit| limit.max(self.steps)) } else { self.steps };
        let in_range = scoring.measure.as_ref().map(|_| self.inside as f64 / lived_or_limit.max(1) as f64);
        Some(Episode { seed: self.seed, return_: self.return_, steps: self.steps, terminated, in_range })
    }
}

fn report(episodes: Vec<Episode>, scoring: &Scoring) -> EvalReport {
    let returns: Vec<f64> = episodes.iter().map(|e| e.return_).collect();
    let (mean_return, std_return) = mean_std(&returns);
    let mean_in_range = scoring.measure.as_ref().map(|_| mean_std(&episodes.iter().filter_map(|e| e.in_range).collect::<Vec<_>>()).0);
    EvalReport { episodes, mean_return, std_return, mean_in_range }
}

/// The decimals a return needs: one from 1 up (CartPole's 236.2), two significant digits below
/// (MiniGrid's returns lie in [0, 1]: 0.18, 0.031), so a small-scale task does not read
/// "0.1 ± 0.1" and an interval "[-0.0, +0.3]".
fn decimals(value: f64) -> usize {
    let size = value.abs();
    if size >= 1.0 || size == 0.0 || !size.is_finite() { 1 } else { (1 - size.log10().floor() as i64).clamp(1, 6) as usize }
}

/// A return (or a difference of returns) to [`decimals`]'s digits.
pub fn figure(value: f64) -> String {
    format!("{value:.*}", decimals(value))
}

/// As [`figure`], with its sign.
pub fn signed_figure(value: f64) -> String {
    format!("{value:+.*}", decimals(value))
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
    use super::{figure, signed_figure};

    #[test]
    fn sample_standard_deviation() {
        let (mean, std) = super::mean_std(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(mean, 2.5);
        assert!((std - 1.2909944487358056).abs() < 1e-12);
    }

    #[test]
    fn returns_keep_the_digits_their_size_needs() {
        assert_eq!(figure(236.17), "236.2");
        assert_eq!(figure(1.0), "1.0");
        assert_eq!(figure(0.0), "0.0");
        assert_eq!(figure(0.1834), "0.18");
        assert_eq!(figure(0.0312), "0.031");
        assert_eq!(figure(-0.036), "-0.036");
        assert_eq!(signed_figure(-0.0049), "-0.0049");
        assert_eq!(signed_figure(0.134), "+0.13");
        assert_eq!(signed_figure(155.04), "+155.0");
    }
}

//! Training settings: `[train]` of a settings file (the per-environment files under
//! `envs/*/settings/` hold the authors' protocol and the fair one), plus `[algo.NAME]` tables.

use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::input_error;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// A fixed budget of gradient steps; frozen-policy evaluations every `eval_every` steps.
    Fair,
    /// The authors' loop: `episodes` greedy evaluation episodes with one gradient step before every
    /// environment step. Leaks online interaction into offline training; reports say so.
    Interleaved,
}

impl Protocol {
    /// The name settings and records use.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Fair => "fair",
            Protocol::Interleaved => "interleaved",
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSettings {
    pub protocol: Protocol,
    /// Gradient steps (fair protocol). Default 20,000.
    pub steps: u64,
    /// Minibatch size. Default 32 (ExID's code).
    pub batch: i64,
    /// Gradient steps per metrics row (fair protocol; the interleaved one logs per episode).
    pub log_every: u64,
    /// Gradient steps between evaluations (fair protocol). Default 2,000.
    pub eval_every: u64,
    /// Episodes per evaluation. Default 10.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes' resets: the same for every algorithm and run seed.
    pub eval_seed: u64,
    /// Gradient steps (fair) or episodes (interleaved) between checkpoints.
    pub checkpoint_every: u64,
    /// Gradient steps per schedule unit in the fair protocol (ExID's warm start and checks).
    pub unit_steps: u64,
    /// Interleaved protocol: evaluation episodes. Default 200 (authors, CartPole).
    pub episodes: u64,
    /// Interleaved protocol: pause training while the last-10 average return exceeds this.
    pub pause_above: Option<f64>,
    /// Interleaved protocol: which learners pause above `pause_above`. Default `teacher-learners`
    /// (the authors': ExID alone); `all` and `none` make the pause a switch of the protocol.
    pub pause: Pause,
    /// Interleaved protocol: count ExID's schedule units (warm start, checks) in `unit_steps`
    /// gradient steps, as the fair protocol does, instead of in episodes (the authors'). With it
    /// the warm start is the same number of gradient steps under both protocols.
    pub units_in_steps: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pause {
    /// ExID and continuous ExID pause; the baselines train on (the authors' code).
    TeacherLearners,
    /// Every learner pauses: the pause as part of the protocol, not of ExID.
    All,
    /// No learner pauses.
    None,
}

impl Default for TrainSettings {
    fn default() -> Self {
        TrainSettings {
            protocol: Protocol::Fair,
            steps: 20_000,
            batch: 32,
            log_every: 500,
            eval_every: 2_000,
            eval_episodes: 10,
            eval_seed: 0,
            checkpoint_every: 5_000,
            unit_steps: 100,
            episodes: 200,
            pause_above: None,
            pause: Pause::TeacherLearners,
            units_in_steps: false,
        }
    }
}

impl TrainSettings {
    pub fn validate(&self) -> Result<()> {
        let positive = [("steps", self.steps), ("log_every", self.log_every), ("eval_every", self.eval_every), ("checkpoint_every", self.checkpoint_every), ("unit_steps", self.unit_steps), ("episodes", self.episodes)];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(input_error!("[train] {name} must be at least 1"));
        }
        if self.batch < 1 || self.eval_episodes == 0 {
            return Err(input_error!("[train] batch and eval_episodes must be at least 1"));
        }
        if let Some(pause) = self.pause_above.filter(|p| !p.is_finite()) {
            return Err(input_error!("[train] pause_above = {pause} must be a finite return"));
        }
        if self.protocol == Protocol::Fair && !self.checkpoint_every.is_multiple_of(self.log_every) {
            return Err(input_error!(
                "[train] checkpoint_every ({}) must be a multiple of log_every ({}): checkpoints fall on logged steps",
                self.checkpoint_every,
                self.log_every
            ));
        }
        Ok(())
    }
}

/// A settings file: `[train]` and `[algo.NAME]` tables, nothing else.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SettingsFile {
    #[serde(default)]
    pub train: toml::Table,
    #[serde(default)]
    pub algo: toml::Table,
}

impl SettingsFile {
    /// Read and check a settings file: `[train]` values and every `[algo.NAME]` table against
    /// its algorithm (an unknown name is refused with the closest known ones, not ignored).
    pub fn load(path: &Path) -> Result<SettingsFile> {
        let text = crate::fsio::read_text(path, "settings file")?;
        let file: SettingsFile = toml::from_str(&text).map_err(|e| input_error!("{}: {}", path.display(), e.to_string().trim_end()))?;
        crate::algos::check_values(&file.train, "[train]").map_err(|e| input_error!("{}: {e}", path.display()))?;
        for (name, table) in &file.algo {
            let algo = crate::algos::Algo::named(name).ok_or_else(|| {
                let known: Vec<&str> = crate::algos::Algo::all().iter().map(|a| a.name()).collect();
                input_error!("{}: [algo.{name}]: {}", path.display(), crate::error::unknown_name("algorithm", name, known))
            })?;
            let toml::Value::Table(table) = table else {
                return Err(input_error!("{}: [algo.{name}] must be a table", path.display()));
            };
            crate::algos::check_config(algo, table).map_err(|e| input_error!("{}: {e}", path.display()))?;
        }
        Ok(file)
    }

    pub fn train(&self, path: &Path) -> Result<TrainSettings> {
        TrainSettings::deserialize(toml::Value::Table(self.train.clone())).map_err(|e| input_error!("{}: [train]: {}", path.display(), e.to_string().trim_end()))
    }

    pub fn algo(&self, name: &str, path: &Path) -> Result<toml::Table> {
        match self.algo.get(name) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(table)) => Ok(table.clone()),
            Some(_) => Err(input_error!("{}: [algo.{name}] must be a table", path.display())),
        }
    }
}

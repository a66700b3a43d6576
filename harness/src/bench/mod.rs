//! Benchmarks: exid side by side with a reference on the same machine, in one run, as ratios.

pub mod bridge;
pub mod learners;
pub mod numerics;
pub mod pack;
pub mod reduce;
pub mod rules;
pub mod suite;

use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::algos;
use crate::data::Dataset;
use crate::data::batch::TensorDataset;
use crate::envs::Registry;

/// Median, minimum and maximum of a sample.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Summary {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Summary {
    pub fn of(values: &[f64]) -> Summary {
        assert!(!values.is_empty(), "a summary needs at least one value");
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 { sorted[n / 2] } else { (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0 };
        Summary { median, min: sorted[0], max: sorted[n - 1] }
    }

    /// "1.23 [1.10, 1.40]": the median, then the range.
    pub fn show(&self, decimals: usize) -> String {
        format!("{:.*} [{:.*}, {:.*}]", decimals, self.median, decimals, self.min, decimals, self.max)
    }

    /// A rate to about three significant digits of its median: "341 [215, 347]", "13.4 [12.1,
    /// 13.9]", "1.62 [1.55, 1.70]" (a slow learner's updates per second are not "2 [1, 2]").
    pub fn show_rate(&self) -> String {
        let median = self.median.abs();
        self.show(if median >= 100.0 { 0 } else if median >= 10.0 { 1 } else { 2 })
    }
}

/// One dataset a benchmark's learners train on, as the benchmarks read it.
pub(crate) struct BenchData {
    pub path: PathBuf,
    pub tensors: TensorDataset,
    pub env: String,
    pub observation_dim: i64,
    /// Discrete actions, or continuous action dimensions.
    pub actions: i64,
    pub continuous: Option<algos::ContinuousSpace>,
}

impl BenchData {
    /// The loaded dataset at `path`; a continuous one with its action box and state statistics
    /// (from the environment's action space, as `exid train` computes them).
    pub fn of(path: &Path, data: &Dataset, registry: &Registry) -> Result<BenchData> {
        let spec = registry.get(&data.manifest.env.id)?;
        let continuous = match data.transitions.actions {
            crate::data::Actions::Continuous { .. } => {
                let env = crate::envs::Env::make(spec)?;
                Some(crate::jobs::train::continuous_space(&data.transitions, spec, env.action_space())?)
            }
            crate::data::Actions::Discrete(_) => None,
        };
        Ok(BenchData {
            path: path.to_path_buf(),
            tensors: TensorDataset::new(&data.transitions),
            env: spec.id.clone(),
            observation_dim: spec.features.len() as i64,
            actions: spec.actions.len() as i64,
            continuous,
        })
    }

    /// This data, if its actions are of the kind `continuous` says (`flag` names its option in
    /// the error).
    pub fn expecting(self, flag: &str, continuous: bool) -> Result<BenchData> {
        match (self.continuous.is_some(), continuous) {
            (false, true) => Err(crate::input_error!("{flag} {}: holds discrete actions; expected continuous ones", self.path.display())),
            (true, false) => Err(crate::input_error!("{flag} {}: holds continuous actions; expected discrete ones (continuous data goes to --continuous-dataset)", self.path.display())),
            _ => Ok(self),
        }
    }

    /// "folder (N transitions of env)", for a report.
    pub fn shown(&self) -> String {
        format!("{} ({} transitions of {})", crate::paths::shown(&self.path), self.tensors.len, self.env)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn median_of_odd_and_even_samples() {
        let s = super::Summary::of(&[3.0, 1.0, 2.0]);
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        assert_eq!(super::Summary::of(&[4.0, 1.0, 2.0, 3.0]).median, 2.5);
    }

    #[test]
    fn rates_keep_about_three_significant_digits() {
        assert_eq!(super::Summary::of(&[341.2, 215.0, 347.9]).show_rate(), "341 [215, 348]");
        assert_eq!(super::Summary::of(&[13.44, 12.1, 13.9]).show_rate(), "13.4 [12.1, 13.9]");
        assert_eq!(super::Summary::of(&[1.623, 1.55, 1.7]).show_rate(), "1.62 [1.55, 1.70]");
    }
}

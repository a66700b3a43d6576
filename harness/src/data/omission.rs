//! State omission and data limitation, declared in a file (an omission spec):
//!
//! ```toml
//! env = "CartPole-v1"                  # the environment whose features `keep` names
//! keep = "theta_dot > -0.1"            # transitions whose state s satisfies this are kept
//! fraction = 0.1                       # then this share of the kept rows survives
//! mode = "random"                      # "random" (seeded uniform subset) or "head" (first rows)
//! seed = 0                             # the subset's seed (random mode)
//! ```
//! Only the state s is tested: s' may lie in the omitted region. `keep` may be left out (no
//! omission, only the fraction). Selected rows keep their file order.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::format::Transitions;
use crate::input_error;
use crate::knowledge::{Pos, Predicate, parse_predicate};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// A seeded uniform random subset (the fair default).
    Random,
    /// The first rows in file order (what the ExID authors' `head()` does).
    Head,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    env: String,
    keep: Option<toml::Spanned<String>>,
    #[serde(default = "default_fraction")]
    fraction: f64,
    #[serde(default = "default_mode")]
    mode: Mode,
    #[serde(default)]
    seed: u64,
}

fn default_fraction() -> f64 {
    0.1
}

fn default_mode() -> Mode {
    Mode::Random
}

/// A checked omission spec.
#[derive(Debug, Clone)]
pub struct OmissionSpec {
    pub path: PathBuf,
    pub text: String,
    pub env: String,
    pub keep: Option<(String, Predicate)>,
    pub fraction: f64,
    pub mode: Mode,
    pub seed: u64,
}

/// The canonical description recorded in a reduced dataset's manifest (fields in alphabetical
/// order, as manifests have always listed them).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ReductionRecord {
    pub fraction: f64,
    pub keep: Option<String>,
    /// Rows of the parent whose state the predicate keeps, before the fraction.
    pub kept_by_predicate: usize,
    pub mode: Mode,
    pub seed: u64,
    pub spec_file: PathBuf,
    pub spec_sha256: String,
}

impl OmissionSpec {
    pub fn load(path: &Path, features_of: impl FnOnce(&str) -> Result<Vec<String>>) -> Result<OmissionSpec> {
        let text = crate::fsio::read_text(path, "omission spec")?;
        let file: SpecFile = toml::from_str(&text).map_err(|e| input_error!("{}: {}", path.display(), e.to_string().trim_end()))?;
        if !(file.fraction > 0.0 && file.fraction <= 1.0) {
            return Err(input_error!("{}: fraction = {} must be in (0, 1]", path.display(), file.fraction));
        }
        let features = features_of(&file.env).with_context(|| format!("{}: field `env`", path.display()))?;
        let keep = match &file.keep {
            Some(spanned) => {
                // Errors point into the file: the predicate starts one past the opening quote.
                let start = spanned.span().start + 1;
                let (line, col) = crate::fsio::line_col(&text, start);
                let predicate = parse_predicate(spanned.get_ref(), &features, path, &text, Pos { line, col })?;
                Some((spanned.get_ref().clone(), predicate))
            }
            None => None,
        };
        Ok(OmissionSpec { path: path.to_path_buf(), text, env: file.env, keep, fraction: file.fraction, mode: file.mode, seed: file.seed })
    }

    /// The parent rows that survive: kept by the predicate (batched, on tensors), then the fraction.
    pub fn select(&self, transitions: &Transitions) -> (Vec<usize>, usize) {
        let kept: Vec<usize> = match &self.keep {
            None => (0..transitions.len()).collect(),
            Some((_, predicate)) => {
                let states = crate::nets::states_tensor(&transitions.observations, transitions.observation_dim);
                let mask = Vec::<bool>::try_from(&predicate.evaluate(&states)).expect("a predicate gives one bool per state");
                mask.iter().enumerate().filter(|(_, keep)| **keep).map(|(row, _)| row).collect()
            }
        };
        let count = (self.fraction * kept.len() as f64).floor() as usize;
        let rows = match self.mode {
            Mode::Head => kept[..count].to_vec(),
            Mode::Random => {
                let mut rng = rand_pcg::Pcg64::seed_from_u64(crate::seed::derive(self.seed, "omission-subset"));
                let mut chosen: Vec<usize> = rand::seq::index::sample(&mut rng, kept.len(), count).into_iter().map(|i| kept[i]).collect();
                chosen.sort_unstable();
                chosen
            }
        };
        (rows, kept.len())
    }

    pub fn record(&self, kept_by_predicate: usize) -> ReductionRecord {
        use sha2::{Digest, Sha256};
        ReductionRecord {
            spec_file: self.path.clone(),
            spec_sha256: hex::encode(Sha256::digest(self.text.as_bytes())),
            keep: self.keep.as_ref().map(|(text, _)| text.clone()),
            fraction: self.fraction,
            mode: self.mode,
            seed: self.seed,
            kept_by_predicate,
        }
    }
}

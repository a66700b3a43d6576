//! A dataset is a folder: `manifest.json` (what it is, how it was made, checksums, metrics) and
//! `transitions.npz`, arrays numpy reads directly:
//!
//! | array | dtype | shape |
//! |---|---|---|
//! | observations, next_observations | float32 | [N, features] |
//! | actions | int64 [N] (discrete) or float32 [N, dims] (continuous) | |
//! | rewards | float32 | [N] |
//! | terminated, truncated, episode_starts | bool | [N] |
//! | parent_index (reduced datasets only) | int64 | [N] |
//!
//! `terminated` (the MDP ended: no bootstrap) and `truncated` (a time limit or the collection
//! budget cut the episode: bootstrap) stay separate. Folders are written under a temporary name
//! and renamed; every load verifies the SHA-256 of every array file.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ndarray::{Array1, Array2};
use ndarray_npy::{NpzReader, NpzWriter};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::input_error;

pub const FORMAT: &str = "exid-dataset/1";
pub const ARRAYS_FILE: &str = "transitions.npz";
pub const MANIFEST_FILE: &str = "manifest.json";

#[derive(Debug, Clone, PartialEq)]
pub enum Actions {
    Discrete(Vec<i64>),
    Continuous { values: Vec<f32>, dims: usize },
}

impl Actions {
    pub fn len(&self) -> usize {
        match self {
            Actions::Discrete(a) => a.len(),
            Actions::Continuous { values, dims } => values.len() / dims,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn select(&self, rows: &[usize]) -> Actions {
        match self {
            Actions::Discrete(a) => Actions::Discrete(rows.iter().map(|&r| a[r]).collect()),
            Actions::Continuous { values, dims } => Actions::Continuous {
                values: rows.iter().flat_map(|&r| values[r * dims..(r + 1) * dims].iter().copied()).collect(),
                dims: *dims,
            },
        }
    }
}

/// The per-feature mean and (population) standard deviation of `rows`, row-major with `features`
/// columns, summed in f64 in row order (the same bits on every CPU).
pub fn feature_statistics(rows: &[f32], features: usize) -> (Vec<f32>, Vec<f32>) {
    let count = (rows.len() / features.max(1)).max(1) as f64;
    let mut sum = vec![0f64; features];
    let mut square = vec![0f64; features];
    for row in rows.chunks(features.max(1)) {
        for (i, &v) in row.iter().enumerate() {
            sum[i] += v as f64;
            square[i] += (v as f64) * (v as f64);
        }
    }
    let mean: Vec<f32> = sum.iter().map(|m| (m / count) as f32).collect();
    let std: Vec<f32> = sum.iter().zip(&square).map(|(m, s)| ((s / count - (m / count).powi(2)).max(0.0).sqrt()) as f32).collect();
    (mean, std)
}

/// `std` as a divisor: a feature (nearly) constant in the data, std ≤ 1e-6, keeps scale 1.
pub fn usable_scale(std: &[f32]) -> Vec<f32> {
    std.iter().map(|&s| if s > 1e-6 { s } else { 1.0 }).collect()
}

/// The (min, max) of each column of `values`, row-major with `columns` columns.
pub fn column_ranges(values: &[f32], columns: usize) -> Vec<(f32, f32)> {
    (0..columns).map(|c| values.iter().skip(c).step_by(columns).fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)))).collect()
}

/// The columns of a dataset, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Transitions {
    pub observation_dim: usize,
    pub observations: Vec<f32>,
    pub actions: Actions,
    pub rewards: Vec<f32>,
    pub next_observations: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub episode_starts: Vec<bool>,
    /// Row of each transition in the parent dataset (reduced datasets).
    pub parent_index: Option<Vec<i64>>,
}

impl Transitions {
    pub fn empty(observation_dim: usize, continuous_dims: Option<usize>) -> Transitions {
        Transitions {
            observation_dim,
            observations: Vec::new(),
            actions: match continuous_dims {
                None => Actions::Discrete(Vec::new()),
                Some(dims) => Actions::Continuous { values: Vec::new(), dims },
            },
            rewards: Vec::new(),
            next_observations: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            episode_starts: Vec::new(),
            parent_index: None,
        }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// The per-feature mean and (population) standard deviation of the observations.
    pub fn observation_statistics(&self) -> (Vec<f32>, Vec<f32>) {
        feature_statistics(&self.observations, self.observation_dim)
    }

    pub fn observation(&self, row: usize) -> &[f32] {
        &self.observations[row * self.observation_dim..(row + 1) * self.observation_dim]
    }

    pub fn next_observation(&self, row: usize) -> &[f32] {
        &self.next_observations[row * self.observation_dim..(row + 1) * self.observation_dim]
    }

    /// Append one transition; `start` marks the first transition of an episode.
    #[allow(clippy::too_many_arguments)]
    pub fn push(&mut self, observation: &[f32], action: &crate::envs::Action, reward: f64, next: &[f32], terminated: bool, truncated: bool, start: bool) {
        self.observations.extend_from_slice(observation);
        match (&mut self.actions, action) {
            (Actions::Discrete(all), crate::envs::Action::Discrete(a)) => all.push(*a),
            (Actions::Continuous { values, .. }, crate::envs::Action::Continuous(v)) => values.extend_from_slice(v),
            _ => panic!("a discrete dataset takes discrete actions and a continuous one continuous actions"),
        }
        self.rewards.push(reward as f32);
        self.next_observations.extend_from_slice(next);
        self.terminated.push(terminated);
        self.truncated.push(truncated);
        self.episode_starts.push(start);
    }

    /// The rows `rows` (in the given order), as a new dataset whose `parent_index` points back.
    /// A row starts an episode if it did in the parent or its predecessor in the parent was dropped.
    pub fn select(&self, rows: &[usize]) -> Transitions {
        let d = self.observation_dim;
        let gather = |v: &[f32]| rows.iter().flat_map(|&r| v[r * d..(r + 1) * d].iter().copied()).collect::<Vec<f32>>();
        let episode_starts = rows
            .iter()
            .enumerate()
            .map(|(i, &r)| self.episode_starts[r] || i == 0 || rows[i - 1] + 1 != r)
            .collect();
        Transitions {
            observation_dim: d,
            observations: gather(&self.observations),
            actions: self.actions.select(rows),
            rewards: rows.iter().map(|&r| self.rewards[r]).collect(),
            next_observations: gather(&self.next_observations),
            terminated: rows.iter().map(|&r| self.terminated[r]).collect(),
            truncated: rows.iter().map(|&r| self.truncated[r]).collect(),
            episode_starts,
            parent_index: Some(rows.iter().map(|&r| r as i64).collect()),
        }
    }

    /// Concatenate datasets (the mixed kind). Each part's first row starts an episode.
    pub fn concat(parts: &[&Transitions]) -> Transitions {
        let mut out = Transitions { parent_index: None, ..parts[0].select(&[]) };
        for part in parts {
            let rows: Vec<usize> = (0..part.len()).collect();
            let piece = part.select(&rows);
            out.observations.extend(piece.observations);
            match (&mut out.actions, piece.actions) {
                (Actions::Discrete(a), Actions::Discrete(b)) => a.extend(b),
                (Actions::Continuous { values: a, .. }, Actions::Continuous { values: b, .. }) => a.extend(b),
                _ => panic!("parts of one dataset share an action type"),
            }
            out.rewards.extend(piece.rewards);
            out.next_observations.extend(piece.next_observations);
            out.terminated.extend(piece.terminated);
            out.truncated.extend(piece.truncated);
            out.episode_starts.extend(piece.episode_starts);
        }
        out
    }

    /// The episodes as row ranges: from a start to the next start (or the end).
    pub fn episodes(&self) -> Vec<std::ops::Range<usize>> {
        let mut ranges = Vec::new();
        let mut begin = 0;
        for row in 1..self.len() {
            if self.episode_starts[row] {
                ranges.push(begin..row);
                begin = row;
            }
        }
        if !self.is_empty() {
            ranges.push(begin..self.len());
        }
        ranges
    }
}

/// How a dataset came to be (a manifest's `origin`): collected by a behaviour policy, reduced
/// from a parent by an omission spec, or imported. Written without a tag, as manifests always
/// were; read by the key that tells them apart (`reduction`, `imported`, else a collection), so a
/// malformed one is refused with the field that is wrong.
#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(untagged)]
pub enum Origin {
    Collected(Collection),
    Reduced(Reduction),
    Imported(Import),
}

/// Data a behaviour policy generated. (Fields of these records in alphabetical order, as
/// manifests have always listed them.)
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Collection {
    pub behaviour: BehaviourRecord,
    /// The dataset kind: replay, expert, noisy, random or mixed.
    pub kind: String,
    pub seed: u64,
    /// Environment steps per kind.
    pub steps: usize,
}

/// The behaviour policy's name and its settings as collect recorded them (shown, never computed on).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct BehaviourRecord {
    pub policy: String,
    #[serde(flatten)]
    pub settings: serde_json::Map<String, serde_json::Value>,
}

/// A reduction of a parent dataset.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Reduction {
    pub parent_origin: Box<Origin>,
    pub reduction: super::omission::ReductionRecord,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Import {
    pub imported: ImportRecord,
}

/// Where imported data came from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ImportRecord {
    pub format: String,
    pub id: String,
    pub root: std::path::PathBuf,
}

impl<'de> Deserialize<'de> for Origin {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Origin, D::Error> {
        let value = serde_json::Value::deserialize(deserializer)?;
        let origin = if value.get("reduction").is_some() {
            serde_json::from_value(value).map(Origin::Reduced)
        } else if value.get("imported").is_some() {
            serde_json::from_value(value).map(Origin::Imported)
        } else {
            serde_json::from_value(value).map(Origin::Collected)
        };
        origin.map_err(|e| serde::de::Error::custom(format!("origin: {e}")))
    }
}

/// Everything a dataset says about itself.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    /// Content key of the recipe that made it: same recipe and seed, same key (the cache key).
    pub key: String,
    pub env: EnvRecord,
    /// How the data was generated (behaviour policy and its settings), or how it was reduced.
    pub origin: Origin,
    pub counts: Counts,
    /// SHA-256 of every array file.
    pub files: std::collections::BTreeMap<String, String>,
    pub metrics: super::metrics::DatasetMetrics,
    pub parent: Option<ParentRecord>,
    pub provenance: serde_json::Value,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EnvRecord {
    pub id: String,
    pub family: String,
    pub config: serde_json::Value,
    pub features: Vec<String>,
    pub actions: Vec<String>,
    pub action_type: crate::envs::ActionType,
}

impl EnvRecord {
    pub fn of(spec: &crate::envs::EnvSpec) -> EnvRecord {
        EnvRecord {
            id: spec.id.clone(),
            family: spec.family.clone(),
            config: spec.config.clone(),
            features: spec.features.clone(),
            actions: spec.actions.clone(),
            action_type: spec.action_type,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    pub transitions: usize,
    pub episodes: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ParentRecord {
    pub path: PathBuf,
    pub key: String,
    pub sha256: std::collections::BTreeMap<String, String>,
}

/// A loaded, verified dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub transitions: Transitions,
}

pub fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(hex::encode(Sha256::digest(&bytes)))
}

/// Write `transitions` and `manifest` (its `files` and `counts` are filled in here) as folder
/// `dir`, whole or not at all. Returns the manifest as written.
pub fn write(dir: &Path, transitions: &Transitions, mut manifest: Manifest) -> Result<Manifest> {
    manifest.counts = Counts { transitions: transitions.len(), episodes: transitions.episodes().len() };
    check_env(dir, &manifest.env)?;
    check_content(&dir.join(ARRAYS_FILE), &manifest, transitions).context("refusing to write a dataset that no load would accept")?;
    crate::fsio::publish_dir(dir, crate::fsio::DATASET, |staging| {
        let arrays = staging.join(ARRAYS_FILE);
        write_arrays(&arrays, transitions).with_context(|| format!("writing {}", dir.join(ARRAYS_FILE).display()))?;
        manifest.files = [(ARRAYS_FILE.to_string(), sha256_file(&arrays)?)].into();
        std::fs::write(staging.join(MANIFEST_FILE), serde_json::to_string_pretty(&manifest)?).context("writing the manifest")?;
        Ok(manifest)
    })
}

fn write_arrays(path: &Path, t: &Transitions) -> Result<()> {
    let n = t.len();
    let d = t.observation_dim;
    // A fixed timestamp: the same arrays give the same bytes (and the same SHA-256).
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .last_modified_time(zip::DateTime::default());
    let mut npz = NpzWriter::new_with_options(BufWriter::new(File::create(path)?), options);
    let added = (|| -> Result<()> {
        npz.add_array("observations", &Array2::from_shape_vec((n, d), t.observations.clone())?)?;
        match &t.actions {
            Actions::Discrete(a) => npz.add_array("actions", &Array1::from_vec(a.clone()))?,
            Actions::Continuous { values, dims } => npz.add_array("actions", &Array2::from_shape_vec((n, *dims), values.clone())?)?,
        }
        npz.add_array("rewards", &Array1::from_vec(t.rewards.clone()))?;
        npz.add_array("next_observations", &Array2::from_shape_vec((n, d), t.next_observations.clone())?)?;
        npz.add_array("terminated", &Array1::from_vec(t.terminated.clone()))?;
        npz.add_array("truncated", &Array1::from_vec(t.truncated.clone()))?;
        npz.add_array("episode_starts", &Array1::from_vec(t.episode_starts.clone()))?;
        if let Some(index) = &t.parent_index {
            npz.add_array("parent_index", &Array1::from_vec(index.clone()))?;
        }
        Ok(())
    })();
    if let Err(error) = added {
        // A writer dropped unfinished prints its own error line to stderr (zip's Drop); the
        // error is reported once, here, and the staging folder is removed by its owner.
        std::mem::forget(npz);
        return Err(error);
    }
    npz.finish()?.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok(())
}

impl Dataset {
    /// Load and verify a dataset folder: manifest, checksums, arrays, shapes.
    pub fn load(dir: &Path) -> Result<Dataset> {
        let manifest = read_manifest(dir)?;
        verify_files(dir, &manifest)?;
        check_env(dir, &manifest.env)?;
        let transitions = read_arrays(&dir.join(ARRAYS_FILE), &manifest)?;
        check_content(&dir.join(ARRAYS_FILE), &manifest, &transitions)?;
        Ok(Dataset { dir: dir.to_path_buf(), manifest, transitions })
    }
}

/// The manifest's environment is a registered one, with the same features, actions and action
/// type: an edited id would otherwise feed CartPole states to a MountainCar network.
fn check_env(dir: &Path, env: &EnvRecord) -> Result<()> {
    let registry = crate::envs::Registry::load_default()?;
    let manifest = dir.join(MANIFEST_FILE);
    let spec = registry.get(&env.id).map_err(|e| input_error!("{}: field env.id: {e}", manifest.display()))?;
    let differs = |field: &str, recorded: String, registered: String| {
        input_error!("{}: field env.{field} is {recorded}, but {} has {registered}: the manifest does not describe {}", manifest.display(), env.id, env.id)
    };
    if env.features != spec.features {
        return Err(differs("features", format!("[{}]", env.features.join(", ")), format!("[{}]", spec.features.join(", "))));
    }
    if env.actions != spec.actions {
        return Err(differs("actions", format!("[{}]", env.actions.join(", ")), format!("[{}]", spec.actions.join(", "))));
    }
    if env.action_type != spec.action_type {
        return Err(differs("action_type", format!("{:?}", env.action_type), format!("{:?}", spec.action_type)));
    }
    Ok(())
}

/// What the arrays hold, beyond their shapes: at least one transition, finite values, actions
/// inside the action space, episode bookkeeping that agrees with the manifest.
pub fn check_content(path: &Path, manifest: &Manifest, t: &Transitions) -> Result<()> {
    let bad = |what: String| input_error!("{}: {what}", path.display());
    if t.is_empty() {
        return Err(bad("the dataset holds no transitions".into()));
    }
    let d = t.observation_dim.max(1);
    for (name, values) in [("observations", &t.observations), ("next_observations", &t.next_observations)] {
        if let Some(at) = values.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("array '{name}' row {}, column {} ({}) is {}: every value must be finite", at / d, at % d, manifest.env.features.get(at % d).map_or("?", |s| s), values[at])));
        }
    }
    if let Some(row) = t.rewards.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!("array 'rewards' row {row} is {}: every reward must be finite", t.rewards[row])));
    }
    match &t.actions {
        Actions::Discrete(actions) => {
            let count = manifest.env.actions.len() as i64;
            if let Some(row) = actions.iter().position(|a| !(0..count).contains(a)) {
                return Err(bad(format!("array 'actions' row {row} is {}, outside {}'s actions 0..{} ({})", actions[row], manifest.env.id, count - 1, manifest.env.actions.join(", "))));
            }
        }
        Actions::Continuous { values, dims } => {
            if let Some(at) = values.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("array 'actions' row {}, column {} is {}: every action must be finite", at / dims, at % dims, values[at])));
            }
        }
    }
    if !t.episode_starts[0] {
        return Err(bad("array 'episode_starts' row 0 is false: the first transition starts an episode".into()));
    }
    let episodes = t.episodes().len();
    if episodes != manifest.counts.episodes {
        return Err(bad(format!("the arrays hold {episodes} episodes, but the manifest's counts.episodes says {}", manifest.counts.episodes)));
    }
    if let Some(index) = &t.parent_index
        && let Some(row) = index.iter().position(|i| *i < 0)
    {
        return Err(bad(format!("array 'parent_index' row {row} is {}: parent rows are not negative", index[row])));
    }
    Ok(())
}

pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST_FILE);
    if !dir.is_dir() {
        return Err(input_error!("{} is not a dataset folder (it does not exist)", dir.display()));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| input_error!("{}: cannot read the manifest: {e}", path.display()))?;
    let manifest: Manifest = serde_json::from_str(&text).map_err(|e| input_error!("{}: not a valid exid manifest: {e}", path.display()))?;
    if manifest.format != FORMAT {
        return Err(input_error!("{}: format '{}' is not {FORMAT}", path.display(), manifest.format));
    }
    Ok(manifest)
}

/// Every file named in the manifest exists and has the recorded SHA-256.
pub fn verify_files(dir: &Path, manifest: &Manifest) -> Result<()> {
    for (name, expected) in &manifest.files {
        let path = dir.join(name);
        if !path.is_file() {
            return Err(input_error!("{}: array file is missing (the manifest lists it)", path.display()));
        }
        let actual = sha256_file(&path)?;
        if &actual != expected {
            return Err(input_error!(
                "{}: SHA-256 mismatch (file {}…, manifest {}…): the file was changed or truncated",
                path.display(),
                &actual[..12],
                &expected[..12.min(expected.len())]
            ));
        }
    }
    if !manifest.files.contains_key(ARRAYS_FILE) {
        return Err(input_error!("{}: the manifest lists no {ARRAYS_FILE}", dir.join(MANIFEST_FILE).display()));
    }
    Ok(())
}

fn read_arrays(path: &Path, manifest: &Manifest) -> Result<Transitions> {
    let bad = |what: String| input_error!("{}: {what}", path.display());
    let file = File::open(path).map_err(|e| bad(format!("cannot open: {e}")))?;
    let mut npz = NpzReader::new(BufReader::new(file)).map_err(|e| bad(format!("not a readable npz archive ({e})")))?;
    let names = npz.names().map_err(|e| bad(format!("unreadable archive index ({e})")))?;
    let need = |name: &str| -> Result<String> {
        let entry = format!("{name}.npy");
        if names.iter().any(|n| n == &entry || n == name) { Ok(if names.contains(&entry) { entry } else { name.to_string() }) } else { Err(bad(format!("array '{name}' is missing"))) }
    };
    let d = manifest.env.features.len();
    let n = manifest.counts.transitions;
    let matrix = |npz: &mut NpzReader<_>, name: &str, cols: usize| -> Result<Vec<f32>> {
        let array: Array2<f32> = npz.by_name(&need(name)?).map_err(|e| bad(format!("array '{name}' is not float32 [N, {cols}] ({e})")))?;
        if array.dim() != (n, cols) {
            return Err(bad(format!("array '{name}' has shape {:?}, expected [{n}, {cols}]", array.dim())));
        }
        Ok(array.into_raw_vec_and_offset().0)
    };
    fn vector<T: ndarray_npy::ReadableElement + Clone, R: std::io::Read + std::io::Seek>(
        npz: &mut NpzReader<R>,
        entry: &str,
        name: &str,
        n: usize,
        kind: &str,
        bad: &dyn Fn(String) -> anyhow::Error,
    ) -> Result<Vec<T>> {
        let array: Array1<T> = npz.by_name(entry).map_err(|e| bad(format!("array '{name}' is not {kind} [N] ({e})")))?;
        if array.len() != n {
            return Err(bad(format!("array '{name}' has {} rows, expected {n}", array.len())));
        }
        Ok(array.to_vec())
    }
    let observations = matrix(&mut npz, "observations", d)?;
    let next_observations = matrix(&mut npz, "next_observations", d)?;
    let actions = match manifest.env.action_type {
        crate::envs::ActionType::Discrete => Actions::Discrete(vector(&mut npz, &need("actions")?, "actions", n, "int64", &bad)?),
        crate::envs::ActionType::Continuous => {
            let dims = manifest.env.actions.len();
            Actions::Continuous { values: matrix(&mut npz, "actions", dims)?, dims }
        }
    };
    let parent_index = match need("parent_index") {
        Ok(entry) => Some(vector(&mut npz, &entry, "parent_index", n, "int64", &bad)?),
        Err(_) => None,
    };
    Ok(Transitions {
        observation_dim: d,
        observations,
        actions,
        rewards: vector(&mut npz, &need("rewards")?, "rewards", n, "float32", &bad)?,
        next_observations,
        terminated: vector(&mut npz, &need("terminated")?, "terminated", n, "bool", &bad)?,
        truncated: vector(&mut npz, &need("truncated")?, "truncated", n, "bool", &bad)?,
        episode_starts: vector(&mut npz, &need("episode_starts")?, "episode_starts", n, "bool", &bad)?,
        parent_index,
    })
}

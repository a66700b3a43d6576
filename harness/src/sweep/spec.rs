//! Sweep specs: a TOML grid of environments × datasets × algorithms × protocols × seeds, expanded
//! into cells. Each cell's key is a hash of everything that decides its result (file contents,
//! not paths or labels), so editing a setting gives new cells and touching nothing keeps them.
//!
//! ```toml
//! description = "what the sweep is for"
//! seeds = [1, 42, 76]
//! [data]      seed = 242, steps = 30000 (behaviour run; default: the registry's steps)
//! [teacher]   epochs, lr, batch (defaults `TeacherConfig`'s), seed, kind = "random" (whose states it learns on)
//! [protocol.fair]     labels = "covered", train = { steps = 5000 }     (overrides of [train])
//! [[env]]     id, coverage (rules), teacher (rules), settings = { fair = "…-fair.toml", … },
//!             datasets = [{ kind = "replay", omission = "…toml", fraction = 0.1, label = "…",
//!                           seed = 142 (this dataset's behaviour run, over [data] seed) }]
//! [[algo]]    name, learner (default: name), protocols (default ["fair"]), with_rules (also
//!             evaluate "+DK" in its fair-protocol cells), config (over the settings' [algo.NAME]), envs,
//!             datasets (labels); an algorithm runs only on the environments whose action type it can learn
//! [dynamics]  seed, and `exid dynamics` settings (members, elites, hidden, …) for MOPO's models
//! ```
//! Relative paths are relative to the spec file's folder.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use toml::Spanned;

use crate::algos::Algo;
use crate::algos::teacher::Labels;
use crate::collect::Kind;
use crate::data::sha256_file;
use crate::envs::Registry;
use crate::input_error;
use crate::run::settings::{SettingsFile, TrainSettings};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    #[serde(default)]
    description: String,
    seeds: Spanned<Vec<u64>>,
    #[serde(default)]
    data: RawData,
    #[serde(default)]
    teacher: RawTeacher,
    /// MOPO's dynamics ensemble (one per dataset, shared by every MOPO cell on it).
    #[serde(default)]
    dynamics: RawDynamics,
    protocol: Spanned<BTreeMap<String, RawProtocol>>,
    env: Spanned<Vec<RawEnv>>,
    algo: Spanned<Vec<RawAlgo>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawData {
    #[serde(default = "default_data_seed")]
    seed: u64,
    steps: Option<usize>,
}

fn default_data_seed() -> u64 {
    242
}

impl Default for RawData {
    fn default() -> Self {
        RawData { seed: default_data_seed(), steps: None }
    }
}

/// MOPO's dynamics training, as `exid dynamics` takes it (unknown fields are refused when the
/// rest is read as a `DynamicsConfig`; serde's flatten cannot deny them here).
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
pub struct RawDynamics {
    #[serde(default)]
    pub seed: u64,
    #[serde(flatten)]
    pub config: toml::Table,
}

/// The teacher's training, as `exid teacher` takes it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RawTeacher {
    pub epochs: usize,
    pub lr: f64,
    pub batch: i64,
    pub seed: u64,
    /// The collected kind whose states the teacher learns on (the authors: random-policy data).
    pub kind: Kind,
}

impl Default for RawTeacher {
    fn default() -> Self {
        // The training itself defaults as `exid teacher` does: from the teacher's own config.
        let teacher = crate::algos::teacher::TeacherConfig::default();
        RawTeacher { epochs: teacher.epochs, lr: teacher.lr, batch: teacher.batch, seed: 0, kind: Kind::Random }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProtocol {
    /// Which states the teacher is trained on: `covered` (corrected) or `random-where-uncovered` (authors).
    #[serde(default = "default_labels")]
    labels: Labels,
    /// Overrides of the settings files' `[train]` for cells of this protocol.
    #[serde(default)]
    train: toml::Table,
}

fn default_labels() -> Labels {
    Labels::Covered
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEnv {
    id: Spanned<String>,
    coverage: Option<Spanned<String>>,
    teacher: Option<Spanned<String>>,
    /// Settings files per protocol (a dataset may override them).
    #[serde(default)]
    settings: BTreeMap<String, Spanned<String>>,
    datasets: Spanned<Vec<RawDataset>>,
    /// Two features for the report's coverage maps of this env's datasets.
    map: Option<Spanned<[String; 2]>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDataset {
    kind: Kind,
    /// Settings files per protocol for this dataset, over the env's (CartPole's differ by kind).
    #[serde(default)]
    settings: BTreeMap<String, Spanned<String>>,
    omission: Option<Spanned<String>>,
    fraction: Option<f64>,
    label: Option<String>,
    /// The seed of the behaviour run this dataset comes from (default: `[data] seed`): several
    /// runs of one recipe differ in what their data holds.
    seed: Option<u64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAlgo {
    name: Spanned<String>,
    learner: Option<Spanned<String>>,
    protocols: Option<Vec<Spanned<String>>>,
    #[serde(default)]
    with_rules: bool,
    #[serde(default)]
    config: toml::Table,
    /// Only these environments (default: all).
    envs: Option<Vec<Spanned<String>>>,
    /// Only the datasets with these labels (default: all).
    datasets: Option<Vec<Spanned<String>>>,
}

/// One dataset a cell learns from: a collected kind, optionally reduced by an omission spec.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetPlan {
    pub env: String,
    pub label: String,
    pub kind: Kind,
    pub behaviour_seed: u64,
    pub behaviour_steps: usize,
    pub omission: Option<PathBuf>,
    pub fraction: Option<f64>,
    /// Settings files per protocol that override the env's for cells of this dataset.
    #[serde(skip)]
    pub settings: BTreeMap<String, PathBuf>,
    /// What decides its content (hashed into keys).
    pub identity: serde_json::Value,
}

/// An ExID teacher: rules distilled on a collected kind's states.
#[derive(Debug, Clone, Serialize)]
pub struct TeacherPlan {
    pub env: String,
    pub rules: PathBuf,
    pub labels: Labels,
    pub config: RawTeacher,
    pub behaviour_seed: u64,
    pub behaviour_steps: usize,
    pub identity: serde_json::Value,
}

/// MOPO's dynamics ensemble for one dataset.
#[derive(Debug, Clone, Serialize)]
pub struct DynamicsPlan {
    pub env: String,
    pub dataset: DatasetPlan,
    pub config: crate::algos::dynamics::DynamicsConfig,
    pub seed: u64,
    pub identity: serde_json::Value,
}

/// One run of the grid.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    pub key: String,
    pub env: String,
    pub dataset: DatasetPlan,
    /// The algorithm's label in the spec (a learner may appear under several labels).
    pub algo: String,
    pub learner: Algo,
    pub protocol: String,
    pub seed: u64,
    pub settings: TrainSettings,
    pub algo_table: toml::Table,
    pub settings_file: PathBuf,
    pub teacher: Option<TeacherPlan>,
    pub dynamics: Option<DynamicsPlan>,
    pub coverage: Option<PathBuf>,
    pub with_rules: Option<PathBuf>,
    /// Features of the report's coverage map (not part of the key: it changes no result).
    pub map: Option<[String; 2]>,
}

impl Cell {
    pub fn label(&self) -> String {
        format!("{} {} {} {} seed {}", self.env, self.dataset.label, self.algo, self.protocol, self.seed)
    }
}

#[derive(Debug, Clone)]
pub struct Sweep {
    pub path: PathBuf,
    pub description: String,
    pub cells: Vec<Cell>,
}

/// The line of a byte offset, 1-based.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

fn merge(base: &mut toml::Table, overrides: &toml::Table) {
    for (name, value) in overrides {
        base.insert(name.clone(), value.clone());
    }
}

impl Sweep {
    pub fn load(path: &Path, registry: &Registry) -> Result<Sweep> {
        let text = crate::fsio::read_text(path, "sweep spec")?;
        Self::parse(&text, path, registry)
    }

    pub fn parse(text: &str, path: &Path, registry: &Registry) -> Result<Sweep> {
        let raw: RawSpec = toml::from_str(text).map_err(|e| input_error!("{}: {}", path.display(), e.to_string().trim_end()))?;
        let resolver = Resolver::new(&raw, text, path, registry)?;
        let at = |offset: usize| resolver.at(offset);
        if raw.seeds.get_ref().is_empty() {
            return Err(input_error!("{}: `seeds` must list at least one seed", at(raw.seeds.span().start)));
        }
        if raw.env.get_ref().is_empty() || raw.algo.get_ref().is_empty() || raw.protocol.get_ref().is_empty() {
            return Err(input_error!("{}: a sweep needs at least one [[env]], one [[algo]] and one [protocol.NAME]", path.display()));
        }
        // Every label an [[algo]]'s `datasets` names must be some env's dataset (checked after the loop).
        let mut dataset_labels: std::collections::BTreeSet<String> = std::collections::BTreeSet::new();
        let mut cells = Vec::new();
        for env in raw.env.get_ref() {
            let plan = resolver.env(env)?;
            dataset_labels.extend(plan.datasets.iter().map(|d| d.label.clone()));
            for algo in raw.algo.get_ref() {
                let Some(learner) = resolver.learner_on(algo, &plan)? else { continue };
                for (protocol_name, offset) in protocol_names(algo) {
                    cells.extend(resolver.cells(&plan, algo, learner, protocol_name, offset)?);
                }
            }
        }
        for algo in raw.algo.get_ref() {
            if let Some(unknown) = algo.datasets.iter().flatten().find(|l| !dataset_labels.contains(l.get_ref())) {
                let known: Vec<&str> = dataset_labels.iter().map(String::as_str).collect();
                return Err(input_error!("{}: `datasets` names '{}', which labels no dataset of this sweep (labels: {})", at(unknown.span().start), unknown.get_ref(), known.join(", ")));
            }
        }
        let mut seen: BTreeMap<&str, &Cell> = BTreeMap::new();
        for cell in &cells {
            if let Some(other) = seen.insert(&cell.key, cell) {
                return Err(input_error!("{}: cells '{}' and '{}' have identical settings (key {}); remove one", path.display(), other.label(), cell.label(), cell.key));
            }
        }
        Ok(Sweep { path: path.to_path_buf(), description: raw.description, cells })
    }

    pub fn cell(&self, key: &str) -> Result<&Cell> {
        self.cells.iter().find(|c| c.key == key).ok_or_else(|| input_error!("{} has no cell with key '{key}' (the spec may have changed; `exid sweep {} --list` shows the keys)", self.path.display(), self.path.display()))
    }
}

/// The protocols an [[algo]] runs under, with where each is named (`fair` unless it lists some).
fn protocol_names(algo: &RawAlgo) -> Vec<(&str, usize)> {
    match &algo.protocols {
        Some(list) if !list.is_empty() => list.iter().map(|p| (p.get_ref().as_str(), p.span().start)).collect(),
        _ => vec![("fair", algo.name.span().start)],
    }
}

/// Spec resolution: a spec's names and files checked and turned into plans, each error naming
/// the spec's file and line.
struct Resolver<'a> {
    raw: &'a RawSpec,
    text: &'a str,
    path: &'a Path,
    /// The spec's folder, which its file names are relative to.
    base: &'a Path,
    registry: &'a Registry,
    dynamics_config: crate::algos::dynamics::DynamicsConfig,
}

/// One [[env]] resolved: its registry entry, datasets, rules, settings files and map.
struct EnvPlan<'a> {
    raw: &'a RawEnv,
    spec: &'a crate::envs::EnvSpec,
    behaviour: serde_json::Value,
    behaviour_steps: usize,
    settings: BTreeMap<String, PathBuf>,
    datasets: Vec<DatasetPlan>,
    coverage: Option<PathBuf>,
    teacher_rules: Option<PathBuf>,
    map: Option<[String; 2]>,
}

impl<'a> Resolver<'a> {
    fn new(raw: &'a RawSpec, text: &'a str, path: &'a Path, registry: &'a Registry) -> Result<Resolver<'a>> {
        let dynamics_config = crate::algos::dynamics::DynamicsConfig::deserialize(toml::Value::Table(raw.dynamics.config.clone()))
            .map_err(|e| input_error!("{}: [dynamics]: {}", path.display(), e.to_string().trim_end()))?;
        let base = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        Ok(Resolver { raw, text, path, base, registry, dynamics_config })
    }

    /// "FILE:LINE" of a byte offset in the spec.
    fn at(&self, offset: usize) -> String {
        format!("{}:{}", self.path.display(), line_of(self.text, offset))
    }

    /// A file the spec names, relative to the spec's folder; it must exist.
    fn file(&self, value: &Spanned<String>, field: &str) -> Result<PathBuf> {
        let resolved = self.base.join(value.get_ref());
        if resolved.is_file() {
            Ok(resolved)
        } else {
            Err(input_error!("{}: `{field}` = \"{}\": no such file ({})", self.at(value.span().start), value.get_ref(), resolved.display()))
        }
    }

    /// Settings files by protocol; each protocol must be declared.
    fn protocol_files(&self, settings: &BTreeMap<String, Spanned<String>>) -> Result<BTreeMap<String, PathBuf>> {
        let mut resolved = BTreeMap::new();
        for (name, value) in settings {
            if !self.raw.protocol.get_ref().contains_key(name) {
                return Err(input_error!("{}: settings for protocol '{name}', which no [protocol.{name}] declares", self.at(value.span().start)));
            }
            resolved.insert(name.clone(), self.file(value, "settings")?);
        }
        Ok(resolved)
    }

    fn env(&self, env: &'a RawEnv) -> Result<EnvPlan<'a>> {
        let raw = self.raw;
        let at = |offset: usize| self.at(offset);
        let spec = self.registry.get(env.id.get_ref()).map_err(|e| input_error!("{}: `id`: {e:#}", at(env.id.span().start)))?;
        let behaviour_steps = raw.data.steps.or(spec.collect.steps).unwrap_or(100_000);
        let behaviour = serde_json::json!({ "env": spec.id, "seed": raw.data.seed, "steps": behaviour_steps });
        let settings = self.protocol_files(&env.settings)?;
        let mut datasets = Vec::new();
        for dataset in env.datasets.get_ref() {
            let omission = dataset.omission.as_ref().map(|o| self.file(o, "omission")).transpose()?;
            if let Some(omission) = &omission {
                let loaded = crate::data::omission::OmissionSpec::load(omission, |id| Ok(self.registry.get(id)?.features.clone()))?;
                if loaded.env != spec.id {
                    return Err(input_error!("{}: omission spec {} is for {}, not {}", at(env.datasets.span().start), omission.display(), loaded.env, spec.id));
                }
            }
            if let Some(fraction) = dataset.fraction
                && (omission.is_none() || !(fraction > 0.0 && fraction <= 1.0))
            {
                return Err(input_error!("{}: a dataset's `fraction` ({fraction}) must be in (0, 1] and come with an `omission` spec", at(env.datasets.span().start)));
            }
            let label = dataset.label.clone().unwrap_or_else(|| match &omission {
                Some(_) => format!("reduced-{}", dataset.kind.name()),
                None => dataset.kind.name().to_string(),
            });
            // For the sweep's own run this is `behaviour` itself, so such datasets keep their keys.
            let behaviour_seed = dataset.seed.unwrap_or(raw.data.seed);
            let behaviour = serde_json::json!({ "env": spec.id, "seed": behaviour_seed, "steps": behaviour_steps });
            let identity = serde_json::json!({
                "behaviour": behaviour, "kind": dataset.kind,
                "omission_sha256": omission.as_deref().map(sha256_file).transpose()?, "fraction": dataset.fraction,
            });
            if datasets.iter().any(|d: &DatasetPlan| d.label == label) {
                return Err(input_error!("{}: two datasets of {} are labelled '{label}'; give one a `label`", at(env.datasets.span().start), spec.id));
            }
            let settings = self.protocol_files(&dataset.settings)?;
            datasets.push(DatasetPlan { env: spec.id.clone(), label, kind: dataset.kind, behaviour_seed, behaviour_steps, omission, fraction: dataset.fraction, settings, identity });
        }
        let coverage = env.coverage.as_ref().map(|c| self.file(c, "coverage")).transpose()?;
        let teacher_rules = env.teacher.as_ref().map(|t| self.file(t, "teacher")).transpose()?;
        for rules in coverage.iter().chain(teacher_rules.iter()) {
            crate::knowledge::RuleSet::load(rules, spec)?;
        }
        if let Some(map) = &env.map {
            for feature in map.get_ref() {
                crate::envs::feature_index(&spec.features, feature).map_err(|e| input_error!("{}: `map`: {e:#}", at(map.span().start)))?;
            }
        }
        let map = env.map.as_ref().map(|m| m.get_ref().clone());
        Ok(EnvPlan { raw: env, spec, behaviour, behaviour_steps, settings, datasets, coverage, teacher_rules, map })
    }

    /// The learner of `algo`, or None where it does not run on `env` (its `envs` leave the env
    /// out, or it cannot learn the env's kind of actions).
    fn learner_on(&self, algo: &RawAlgo, env: &EnvPlan) -> Result<Option<Algo>> {
        let learner_name = algo.learner.as_ref().unwrap_or(&algo.name);
        let learner: Algo = <Algo as clap::ValueEnum>::from_str(learner_name.get_ref(), false).map_err(|_| {
            let known: Vec<&str> = <Algo as clap::ValueEnum>::value_variants().iter().map(|a| a.name()).collect();
            input_error!("{}: {}", self.at(learner_name.span().start), crate::error::unknown_name("learner", learner_name.get_ref(), known))
        })?;
        if let Some(only) = &algo.envs {
            if let Some(unknown) = only.iter().find(|e| !self.raw.env.get_ref().iter().any(|known| known.id.get_ref() == e.get_ref())) {
                return Err(input_error!("{}: `envs` names '{}', which is not an [[env]] of this sweep", self.at(unknown.span().start), unknown.get_ref()));
            }
            if !only.iter().any(|e| e.get_ref() == env.spec.id.as_str()) {
                return Ok(None);
            }
        }
        Ok(learner.fits(env.spec.action_type == crate::envs::ActionType::Continuous).then_some(learner))
    }

    /// Cell enumeration: `algo`'s cells under protocol `protocol_name` (named at `offset`) on
    /// each of `env`'s datasets it runs on, one per seed.
    fn cells(&self, env: &EnvPlan, algo: &RawAlgo, learner: Algo, protocol_name: &str, offset: usize) -> Result<Vec<Cell>> {
        let (raw, spec, name) = (self.raw, env.spec, algo.name.get_ref());
        let at = |offset: usize| self.at(offset);
        let protocols = raw.protocol.get_ref();
        let Some(protocol) = protocols.get(protocol_name) else {
            let known: Vec<&str> = protocols.keys().map(String::as_str).collect();
            return Err(input_error!("{}: algorithm '{name}': {}", at(offset), crate::error::unknown_name("protocol", protocol_name, known)));
        };
        let teacher = match learner.needs_teacher() {
            true => {
                let Some(rules) = env.teacher_rules.clone().or_else(|| env.coverage.clone()) else {
                    return Err(input_error!("{}: {} needs `teacher` (or `coverage`) rules for algorithm '{name}' (ExID)", at(env.raw.id.span().start), spec.id));
                };
                let mut identity = serde_json::json!({
                    "behaviour": env.behaviour, "rules_sha256": sha256_file(&rules)?, "labels": protocol.labels, "config": raw.teacher,
                });
                // Only continuous teachers changed how they read states; discrete keys stay as they were.
                if spec.action_type == crate::envs::ActionType::Continuous {
                    identity["inputs"] = crate::algos::teacher::CONTINUOUS_INPUTS_VERSION.into();
                }
                Some(TeacherPlan { env: spec.id.clone(), rules, labels: protocol.labels, config: raw.teacher.clone(), behaviour_seed: raw.data.seed, behaviour_steps: env.behaviour_steps, identity })
            }
            false => None,
        };
        let coverage_for_cell = learner.needs_teacher().then(|| env.coverage.clone().or_else(|| env.teacher_rules.clone())).flatten();
        let with_rules = match (algo.with_rules, env.coverage.clone().or_else(|| env.teacher_rules.clone())) {
            (false, _) => None,
            (true, Some(rules)) => Some(rules),
            (true, None) => return Err(input_error!("{}: algorithm '{name}' asks for `with_rules`, but {} declares no `coverage` rules", at(algo.name.span().start), spec.id)),
        };
        let mut cells = Vec::new();
        for dataset in &env.datasets {
            if algo.datasets.as_ref().is_some_and(|only| !only.iter().any(|l| l.get_ref() == &dataset.label)) {
                continue;
            }
            let Some(settings_file) = dataset.settings.get(protocol_name).or_else(|| env.settings.get(protocol_name)).cloned() else {
                return Err(input_error!("{}: {} has no `settings` for protocol '{protocol_name}' (algorithm '{name}' runs under it, on dataset '{}')", at(env.raw.id.span().start), spec.id, dataset.label));
            };
            let loaded = SettingsFile::load(&settings_file)?;
            let mut train_table = loaded.train.clone();
            merge(&mut train_table, &protocol.train);
            let settings = TrainSettings::deserialize(toml::Value::Table(train_table))
                .map_err(|e| input_error!("{} with [protocol.{protocol_name}] train: {}", settings_file.display(), e.to_string().trim_end()))?;
            settings.validate().map_err(|e| input_error!("{} with [protocol.{protocol_name}] train: {e}", settings_file.display()))?;
            let mut algo_table = loaded.algo(learner.name(), &settings_file)?;
            merge(&mut algo_table, &algo.config);
            // The whole config, defaults filled in: a changed default is a changed cell.
            let resolved_config = crate::algos::check_config(learner, &algo_table)
                .map_err(|e| input_error!("{}: algorithm '{name}' (its config over {}): {e}", at(algo.name.span().start), settings_file.display()))?;
            // "+DK" rows come from frozen-policy evaluations, which the interleaved protocol does not make.
            let with_rules = if settings.protocol == crate::run::settings::Protocol::Interleaved { None } else { with_rules.clone() };
            let dynamics = (learner == Algo::Mopo).then(|| DynamicsPlan {
                env: spec.id.clone(),
                dataset: dataset.clone(),
                config: self.dynamics_config.clone(),
                seed: raw.dynamics.seed,
                identity: serde_json::json!({ "dataset": dataset.identity, "config": self.dynamics_config, "seed": raw.dynamics.seed, "model": crate::algos::dynamics::MODEL_VERSION }),
            });
            for &seed in raw.seeds.get_ref() {
                let mut key_material = serde_json::json!({
                    "env": spec.id, "dataset": dataset.identity, "learner": learner, "config": resolved_config,
                    "settings": settings, "seed": seed,
                    "teacher": teacher.as_ref().map(|t| &t.identity),
                    "coverage_sha256": coverage_for_cell.as_deref().map(sha256_file).transpose()?,
                    "with_rules_sha256": with_rules.as_deref().map(sha256_file).transpose()?,
                });
                if let Some(plan) = &dynamics {
                    key_material["dynamics"] = plan.identity.clone(); // only MOPO cells: other keys stay as they were
                }
                if crate::numerics::requested_mode().is_ok_and(|mode| mode == crate::numerics::Mode::Native) {
                    // Bits of the libraries' own kernels are another result: never reused as portable ones.
                    key_material["numerics"] = serde_json::json!("native");
                }
                let key = hex::encode(&Sha256::digest(key_material.to_string().as_bytes())[..8]);
                cells.push(Cell {
                    key,
                    env: spec.id.clone(),
                    dataset: dataset.clone(),
                    algo: name.clone(),
                    learner,
                    protocol: protocol_name.to_string(),
                    seed,
                    settings: settings.clone(),
                    algo_table: algo_table.clone(),
                    settings_file: settings_file.clone(),
                    teacher: teacher.clone(),
                    dynamics: dynamics.clone(),
                    coverage: coverage_for_cell.clone(),
                    with_rules: with_rules.clone(),
                    map: env.map.clone(),
                });
            }
        }
        Ok(cells)
    }
}

/// `--only FIELD=VALUE`: keep the cells whose env, dataset, algo, protocol or seed matches.
pub fn filter(cells: Vec<Cell>, only: &[String]) -> Result<Vec<Cell>> {
    let mut wanted: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for item in only {
        let Some((field, value)) = item.split_once('=') else {
            return Err(input_error!("--only '{item}': expected FIELD=VALUE (fields: env, dataset, algo, protocol, seed)"));
        };
        if !["env", "dataset", "algo", "protocol", "seed"].contains(&field) {
            return Err(input_error!("{}", crate::error::unknown_name("--only field", field, ["env", "dataset", "algo", "protocol", "seed"])));
        }
        wanted.entry(field).or_default().push(value);
    }
    Ok(cells
        .into_iter()
        .filter(|cell| {
            wanted.iter().all(|(field, values)| {
                let actual = match *field {
                    "env" => cell.env.clone(),
                    "dataset" => cell.dataset.label.clone(),
                    "algo" => cell.algo.clone(),
                    "protocol" => cell.protocol.clone(),
                    _ => cell.seed.to_string(),
                };
                values.contains(&actual.as_str())
            })
        })
        .collect())
}

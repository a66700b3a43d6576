//! The environment registry: data under `envs/`, one folder per family, each with a
//! `family.toml` (its Python adapter, defaults, and one `[[env]]` table per environment).
//! Adding an environment to an existing family is an edit of that file, not of Rust code.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Deserialize;

use crate::error::{InputError, suggestions};
use crate::input_error;

/// One environment, resolved: its family defaults merged with its own entry.
#[derive(Debug, Clone)]
pub struct EnvSpec {
    pub id: String,
    pub family: String,
    /// The family folder (`envs/<family>`), where its adapter, rules and omission specs live.
    pub family_dir: PathBuf,
    /// The Python file that builds the environment.
    pub adapter: PathBuf,
    /// The function in the adapter called as `factory(id, config)`; it returns a gymnasium env.
    pub factory: String,
    /// One name per observation value, used by omission specs and rule files.
    pub features: Vec<String>,
    /// Names of the discrete actions, or of the dimensions of a continuous action.
    pub actions: Vec<String>,
    pub action_type: ActionType,
    /// Settings passed to the factory and recorded with every dataset made from this env.
    pub config: serde_json::Value,
    /// The rule files shipped for this environment (paths inside the family folder).
    pub rules: Vec<PathBuf>,
    /// The omission specs shipped for this environment, each reducing the kind its file name
    /// ends with (`…-replay.toml` reduces replay data); `exid datasets` makes them.
    pub omission: Vec<PathBuf>,
    /// Two features on which plots of this environment's datasets show its states.
    pub map: Option<[String; 2]>,
    /// Steps of a seeded random policy that `exid envs check` runs by default.
    pub check_steps: usize,
    /// How `exid collect` makes datasets for this environment.
    pub collect: CollectDefaults,
    pub description: String,
    /// A clinical or task measure every evaluation reports beside the return: the share of
    /// steps whose observed `feature` lies in [low, high] (simglucose: time in range, 70–180 mg/dL).
    pub in_range: Option<InRange>,
    /// A published normalisation of the return that reports show beside it (Sales Promotion:
    /// NeoRL-2's normalised score).
    pub score: Option<Score>,
}

/// score = 100 · (R − low) / (high − low) of an episode's undiscounted return R.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Score {
    /// What reports call it, with its source ("NeoRL-2 normalised score").
    pub name: String,
    /// The returns that score 0 and 100.
    pub low: f64,
    pub high: f64,
}

impl Score {
    pub fn of(&self, episode_return: f64) -> f64 {
        100.0 * (episode_return - self.low) / (self.high - self.low)
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct InRange {
    /// What the share is called in reports ("time in range").
    pub name: String,
    pub feature: String,
    pub low: f64,
    pub high: f64,
}

impl InRange {
    /// Whether an observed value of the feature counts as in range (bounds included).
    pub fn contains(&self, value: f32) -> bool {
        (self.low..=self.high).contains(&(value as f64))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionType {
    Discrete,
    Continuous,
}

/// Per-environment data-collection settings (`[defaults.collect]` or `collect = {…}` in family.toml).
#[derive(Debug, Clone, Default, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CollectDefaults {
    /// "online-dqn" (discrete), "basal-controller" (simglucose) or "reactivation-heuristic" (Sales Promotion).
    pub behaviour: Option<String>,
    /// Environment steps of behaviour training and transitions per dataset kind.
    pub steps: Option<usize>,
    /// Discount of the behaviour DQN (Schweighofer et al.: 0.95 for CartPole and MiniGrid, else 0.99).
    pub gamma: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FamilyFile {
    /// What this family is, shown by `exid envs list`.
    description: String,
    /// The adapter file, relative to the family folder.
    adapter: String,
    /// Default number of random-policy steps for `exid envs check`.
    check_steps: usize,
    #[serde(default)]
    defaults: EnvEntry,
    #[serde(default)]
    env: Vec<EnvEntry>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct EnvEntry {
    id: Option<String>,
    factory: Option<String>,
    features: Option<Vec<String>>,
    actions: Option<Vec<String>>,
    /// "discrete" (the default) or "continuous".
    action_type: Option<ActionType>,
    /// Rule files shipped for the environment, relative to the family folder.
    rules: Option<Vec<String>>,
    /// Omission specs shipped for the environment, relative to the family folder.
    omission: Option<Vec<String>>,
    /// Two features for plots of the environment's datasets.
    map: Option<[String; 2]>,
    collect: Option<CollectDefaults>,
    config: Option<toml::Table>,
    description: Option<String>,
    in_range: Option<InRange>,
    score: Option<Score>,
}

/// The column of feature `name`, or an error listing the features.
pub fn feature_index(features: &[String], name: &str) -> Result<usize, InputError> {
    features.iter().position(|f| f == name).ok_or_else(|| crate::error::unknown_name("feature", name, features.iter().map(String::as_str)))
}

#[derive(Debug, Clone)]
pub struct Registry {
    specs: BTreeMap<String, EnvSpec>,
}

impl Registry {
    /// Read every `*/family.toml` under `dir`.
    pub fn load(dir: &Path) -> Result<Registry> {
        let entries = std::fs::read_dir(dir)
            .with_context(|| format!("reading the environment registry {}", dir.display()))?;
        let mut family_files: Vec<PathBuf> =
            entries.filter_map(|e| e.ok()).map(|e| e.path().join("family.toml")).filter(|p| p.is_file()).collect();
        family_files.sort();
        let mut specs = BTreeMap::new();
        for file in family_files {
            for spec in load_family(&file)? {
                if let Some(previous) = specs.get(&spec.id) {
                    let previous: &EnvSpec = previous;
                    return Err(input_error!(
                        "{}: environment '{}' is already declared by family '{}'",
                        file.display(),
                        spec.id,
                        previous.family
                    ));
                }
                specs.insert(spec.id.clone(), spec);
            }
        }
        if specs.is_empty() {
            return Err(input_error!("no environments found under {} (expected */family.toml)", dir.display()));
        }
        Ok(Registry { specs })
    }

    /// The registry of this checkout (or of `EXID_ENVS`).
    pub fn load_default() -> Result<Registry> {
        Registry::load(&crate::paths::envs_dir())
    }

    pub fn get(&self, id: &str) -> Result<&EnvSpec, InputError> {
        self.specs.get(id).ok_or_else(|| {
            let close = suggestions(id, self.ids());
            let hint = match close.as_slice() {
                [] => String::new(),
                names => format!("; did you mean {}?", names.iter().map(|n| format!("'{n}'")).collect::<Vec<_>>().join(" or ")),
            };
            InputError(format!("unknown environment '{id}'{hint}\nknown environments (`exid envs list`):\n{}", self.listing()))
        })
    }

    /// Known ids grouped by family; a long family shows its first and last ids only.
    fn listing(&self) -> String {
        let mut families: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
        for spec in self.specs.values() {
            families.entry(spec.family.as_str()).or_default().push(spec.id.as_str());
        }
        let line = |(family, ids): (&str, Vec<&str>)| match ids.len() {
            n if n > 6 => format!("  {family}: {} … {} ({n} environments)", ids[0], ids[n - 1]),
            _ => format!("  {family}: {}", ids.join(", ")),
        };
        families.into_iter().map(line).collect::<Vec<_>>().join("\n")
    }

    pub fn ids(&self) -> impl Iterator<Item = &str> + Clone {
        self.specs.keys().map(String::as_str)
    }

    pub fn specs(&self) -> impl Iterator<Item = &EnvSpec> {
        self.specs.values()
    }
}

fn load_family(file: &Path) -> Result<Vec<EnvSpec>> {
    let text = crate::fsio::read_text(file, "environment family file")?;
    let family: FamilyFile =
        toml::from_str(&text).map_err(|error| input_error!("{}: {}", file.display(), error.to_string().trim_end()))?;
    let dir = file.parent().expect("a family file lies in a folder");
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let adapter = dir.join(&family.adapter);
    if !adapter.is_file() {
        return Err(input_error!("{}: adapter '{}' not found in {}", file.display(), family.adapter, dir.display()));
    }
    let at = |id: &str| format!("{}: environment '{id}'", file.display());
    let mut specs = Vec::new();
    for (index, entry) in family.env.into_iter().enumerate() {
        let id = entry.id.clone().ok_or_else(|| input_error!("{}: [[env]] number {} has no `id`", file.display(), index + 1))?;
        let defaults = &family.defaults;
        let features = entry.features.or_else(|| defaults.features.clone()).ok_or_else(|| input_error!("{}: no `features`", at(&id)))?;
        let actions = entry.actions.or_else(|| defaults.actions.clone()).ok_or_else(|| input_error!("{}: no `actions`", at(&id)))?;
        let factory = entry.factory.or_else(|| defaults.factory.clone()).unwrap_or_else(|| "make".to_string());
        let mut config = defaults.config.clone().unwrap_or_default();
        config.extend(entry.config.unwrap_or_default());
        let rules: Vec<PathBuf> = entry.rules.or_else(|| defaults.rules.clone()).unwrap_or_default().iter().map(|r| dir.join(r)).collect();
        if let Some(missing) = rules.iter().find(|r| !r.is_file()) {
            return Err(input_error!("{}: rule file {} not found", at(&id), missing.display()));
        }
        let omission: Vec<PathBuf> = entry.omission.unwrap_or_default().iter().map(|o| dir.join(o)).collect();
        if let Some(missing) = omission.iter().find(|o| !o.is_file()) {
            return Err(input_error!("{}: omission spec {} not found", at(&id), missing.display()));
        }
        check_names(&features, "feature").map_err(|e| input_error!("{}: {e}", at(&id)))?;
        let map = entry.map.or_else(|| defaults.map.clone());
        for feature in map.iter().flatten() {
            feature_index(&features, feature).map_err(|e| input_error!("{}: map: {e}", at(&id)))?;
        }
        let in_range = entry.in_range.or_else(|| defaults.in_range.clone());
        if let Some(measure) = &in_range {
            feature_index(&features, &measure.feature).map_err(|e| input_error!("{}: in_range: {e}", at(&id)))?;
        }
        check_names(&actions, "action").map_err(|e| input_error!("{}: {e}", at(&id)))?;
        let score = entry.score.or_else(|| defaults.score.clone());
        if let Some(score) = &score
            && !(score.low.is_finite() && score.high.is_finite() && score.high > score.low)
        {
            return Err(input_error!("{}: score: expected finite low < high, found low {} and high {}", at(&id), score.low, score.high));
        }
        specs.push(EnvSpec {
            score,
            config: serde_json::to_value(&config).context("converting an env config to JSON")?,
            description: entry.description.unwrap_or_else(|| family.description.clone()),
            in_range,
            id,
            family: name.clone(),
            family_dir: dir.to_path_buf(),
            adapter: adapter.clone(),
            factory,
            features,
            actions,
            rules,
            omission,
            map,
            action_type: entry.action_type.or(defaults.action_type).unwrap_or(ActionType::Discrete),
            check_steps: family.check_steps,
            collect: {
                let base = defaults.collect.clone().unwrap_or_default();
                let own = entry.collect.unwrap_or_default();
                CollectDefaults {
                    behaviour: own.behaviour.or(base.behaviour),
                    steps: own.steps.or(base.steps),
                    gamma: own.gamma.or(base.gamma),
                }
            },
        });
    }
    Ok(specs)
}

/// Names are identifiers (so rule files and omission specs can use them bare) and unique.
fn check_names(names: &[String], what: &str) -> Result<(), String> {
    if names.is_empty() {
        return Err(format!("the list of {what} names is empty"));
    }
    let mut seen = std::collections::HashSet::new();
    for name in names {
        let mut chars = name.chars();
        let valid = chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !valid {
            return Err(format!("{what} name '{name}' is not an identifier (letters, digits, _; not starting with a digit)"));
        }
        if !seen.insert(name) {
            return Err(format!("{what} name '{name}' appears twice"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn family(dir: &Path, text: &str) -> PathBuf {
        let family_dir = dir.join("fam");
        std::fs::create_dir_all(&family_dir).unwrap();
        std::fs::write(family_dir.join("adapter.py"), "").unwrap();
        std::fs::write(family_dir.join("family.toml"), text).unwrap();
        dir.to_path_buf()
    }

    const HEADER: &str = "description = \"test\"\nadapter = \"adapter.py\"\ncheck_steps = 10\n";

    #[test]
    fn defaults_merge_into_entries() {
        let tmp = tempfile::tempdir().unwrap();
        let text = format!(
            "{HEADER}[defaults]\nfeatures = [\"a\", \"b\"]\nactions = [\"x\"]\nconfig = {{ k = 1, j = 2 }}\n\
             [[env]]\nid = \"One-v0\"\nconfig = {{ j = 3 }}\n"
        );
        let registry = Registry::load(&family(tmp.path(), &text)).unwrap();
        let spec = registry.get("One-v0").unwrap();
        assert_eq!(spec.features, ["a", "b"]);
        assert_eq!(spec.config, serde_json::json!({"k": 1, "j": 3}));
        assert_eq!(spec.factory, "make");
    }

    #[test]
    fn malformed_files_name_the_file_line_and_field() {
        let tmp = tempfile::tempdir().unwrap();
        let text = format!("{HEADER}[[env]]\nid = \"One-v0\"\nfeatures = [\"a\"]\nactions = [\"x\"]\ncolour = 3\n");
        let error = Registry::load(&family(tmp.path(), &text)).unwrap_err().to_string();
        assert!(error.contains("family.toml") && error.contains("line 8") && error.contains("colour"), "{error}");

        let text = format!("{HEADER}[[env]]\nid = \"One-v0\"\nfeatures = [\"2a\"]\nactions = [\"x\"]\n");
        let error = Registry::load(&family(tmp.path(), &text)).unwrap_err().to_string();
        assert!(error.contains("'2a' is not an identifier"), "{error}");
    }
}

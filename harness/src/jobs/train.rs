//! Training one run folder: what `exid train` and a sweep cell both execute, resuming when the
//! folder holds a checkpoint of the same run, and restoring a finished run's learner.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::records::{self, DatasetRef, DynamicsRecord, DynamicsRef, FileRef, KnowledgeRef, RunIdentity, RunRecord, TeacherRecord};
use crate::algos::teacher::Teacher;
use crate::algos::{self, Algo, Learner, Spec};
use crate::data::{Dataset, sha256_file};
use crate::data::batch::TensorDataset;
use crate::envs::{Env, EnvSpec, Registry};
use crate::input_error;
use crate::knowledge::RuleSet;
use crate::printer::Printer;
use crate::run::settings::{Pause, Protocol, TrainSettings};

/// One training run, resolved: what `exid train` and a sweep cell both execute.
#[derive(Debug, Clone)]
pub struct TrainJob {
    pub algo: Algo,
    pub dataset: PathBuf,
    pub teacher: Option<PathBuf>,
    /// MOPO's dynamics model folder.
    pub dynamics: Option<PathBuf>,
    /// Coverage rules for ExID (default: the teacher's own).
    pub rules: Option<PathBuf>,
    /// Rules for the "+DK" evaluation beside the agent's.
    pub with_rules: Option<PathBuf>,
    pub settings: TrainSettings,
    /// `[algo.NAME]` of the settings, and where it came from (for error messages).
    pub algo_table: toml::Table,
    pub config_source: String,
    pub seed: u64,
    pub out: PathBuf,
}

/// ExID's knowledge from a teacher folder: its rules (or `rules`) and its weights.
pub fn load_knowledge(teacher_dir: &Path, rules: Option<&Path>, spec: &EnvSpec) -> Result<(algos::exid::Knowledge, KnowledgeRef)> {
    let record_path = teacher_dir.join("teacher.json");
    let record: TeacherRecord = records::read(&record_path, "teacher record")?;
    if record.env != spec.id {
        return Err(input_error!("{}: the teacher is for {}, the dataset for {}", record_path.display(), record.env, spec.id));
    }
    let rules_file = rules.map_or(record.rules.file, Path::to_path_buf);
    let rule_set = RuleSet::load(&rules_file, spec)?;
    let mut teacher = Teacher::new(spec.features.len(), &rule_set.program.action, None, &record.config, &mut crate::seed::rng(0, "unused"));
    teacher.load(&teacher_dir.join("teacher.safetensors")).map_err(|e| input_error!("{}: not a usable teacher folder: {}", teacher_dir.display(), crate::error::render(&e)))?;
    if let Some(name) = teacher.non_finite_parameter() {
        return Err(input_error!("{}: the teacher's weights hold non-finite values ({name}); train it again with `exid teacher`", teacher_dir.display()));
    }
    let weights_sha = sha256_file(&teacher_dir.join("teacher.safetensors"))?;
    let rules_sha256 = sha256_file(&rules_file)?;
    let identity = KnowledgeRef { teacher: teacher_dir.to_path_buf(), teacher_sha256: weights_sha, rules: rules_file, rules_sha256 };
    Ok((algos::exid::Knowledge { rules: rule_set.program, teacher }, identity))
}

/// Train (or resume) one run folder.
pub fn execute(job: &TrainJob, printer: &Printer) -> Result<crate::run::Summary> {
    check_run_folder(&job.out)?;
    crate::fsio::ensure_distinct(&job.out, &[&job.dataset])?;
    let registry = Registry::load_default()?;
    let data = Dataset::load(&job.dataset)?;
    if job.settings.batch as usize > data.transitions.len() {
        return Err(input_error!(
            "[train] batch = {} is more than the {} transitions of {}: a minibatch samples the dataset, so it can be at most that large",
            job.settings.batch,
            data.transitions.len(),
            job.dataset.display()
        ));
    }
    let spec = registry.get(&data.manifest.env.id)?;
    let continuous_env = spec.action_type == crate::envs::ActionType::Continuous;
    if !job.algo.fits(continuous_env) {
        return Err(input_error!(
            "{} has {} actions and --algo {} is for {} ones (continuous: {})",
            spec.id,
            if continuous_env { "continuous" } else { "discrete" },
            job.algo.name(),
            if continuous_env { "discrete" } else { "continuous" },
            Algo::all().iter().filter(|algo| algo.is_continuous()).map(|algo| algo.name()).collect::<Vec<_>>().join(", ")
        ));
    }
    let mut env = Env::make(spec)?;
    let continuous = if continuous_env { Some(continuous_space(&data.transitions, spec, env.action_space())?) } else { None };
    let mut settings = job.settings.clone();
    let uses_teacher = job.algo.needs_teacher();
    if !uses_teacher && job.teacher.is_some() {
        return Err(input_error!("--teacher is for --algo exid and exid-sac only (for rules at evaluation, use --with-rules FILE)"));
    }
    let pauses = match settings.pause {
        Pause::TeacherLearners => uses_teacher,
        Pause::All => true,
        Pause::None => false,
    };
    if !pauses {
        settings.pause_above = None; // recorded as it acts: this learner does not pause
    }
    settings.validate()?;
    let (knowledge, knowledge_identity) = match (uses_teacher, &job.teacher) {
        (true, Some(dir)) => {
            let (knowledge, identity) = load_knowledge(dir, job.rules.as_deref(), spec)?;
            (Some(knowledge), Some(identity))
        }
        (true, None) => return Err(input_error!("--algo {} needs --teacher DIR (made by `exid teacher`)", job.algo.name())),
        _ => (None, None),
    };
    let dk_rules = job.with_rules.as_deref().map(|file| RuleSet::load(file, spec)).transpose()?;
    let dk_identity = match &job.with_rules {
        Some(file) => Some(FileRef { file: file.clone(), sha256: sha256_file(file)? }),
        None => None,
    };
    let (dynamics, dynamics_identity) = match (job.algo, &job.dynamics) {
        (Algo::Mopo, Some(dir)) => {
            let (model, identity) = load_dynamics(dir, &data.manifest.key, spec)?;
            (Some(model), Some(identity))
        }
        (Algo::Mopo, None) => return Err(input_error!("--algo mopo needs --dynamics DIR (made by `exid dynamics --dataset {}`)", job.dataset.display())),
        (_, Some(_)) => return Err(input_error!("--dynamics is for --algo mopo only")),
        _ => (None, None),
    };
    let continuous_identity = continuous.clone();
    let behaviour = job.algo.needs_behaviour().then(|| crate::data::behaviour::BehaviourEpisodes::of(&data)).transpose()?;
    let spec_for_learner =
        Spec { observation_dim: spec.features.len() as i64, actions: spec.actions.len() as i64, seed: job.seed, config: job.algo_table.clone(), knowledge, continuous, dynamics, behaviour };
    let (mut learner, config) = algos::build(job.algo, spec_for_learner).with_context(|| job.config_source.clone())?;

    let identity = RunIdentity {
        algo: job.algo,
        config: config.clone(),
        settings: settings.clone(),
        seed: job.seed,
        dataset: DatasetRef { dir: job.dataset.clone(), key: data.manifest.key.clone() },
        env: spec.id.clone(),
        knowledge: knowledge_identity,
        protocol_note: match settings.protocol {
            Protocol::Fair => "fair: fixed gradient budget, frozen-policy evaluations",
            Protocol::Interleaved => "interleaved (authors' code): one gradient step per evaluation step; online information leaks into training",
        }
        .to_string(),
        with_rules: dk_identity,
        continuous: continuous_identity,
        dynamics: dynamics_identity,
    };
    std::fs::create_dir_all(&job.out).with_context(|| format!("creating {}", job.out.display()))?;
    // Two trainings in one folder would write every metrics row twice: a second one is refused at once.
    let _lock = crate::fsio::lock_folder(&job.out.join(RUN_LOCK), "run folder")?;
    let run_file = job.out.join("run.json");
    if run_file.is_file() {
        let existing: RunRecord = records::read(&run_file, "run record")?;
        if existing.identity != identity {
            return Err(input_error!("{} holds a different run (algorithm, settings, dataset, seed or knowledge differ); choose another --out", job.out.display()));
        }
    } else {
        let record = RunRecord { identity, provenance: records::provenance() };
        crate::fsio::write_atomic(&run_file, serde_json::to_string_pretty(&record)?.as_bytes())?;
    }
    let tensors = TensorDataset::new(&data.transitions);
    let max_abs_reward = data.transitions.rewards.iter().fold(0f64, |m, r| m.max(r.abs() as f64));
    let watch = crate::run::Watch {
        rules: dk_rules.as_ref().map(|r| &r.program),
        value_bound: config["gamma"].as_f64().and_then(|gamma| crate::run::ValueBound::of(max_abs_reward, gamma)),
        pauses,
    };
    let training = crate::run::Training { dir: &job.out, learner: learner.as_mut() as &mut dyn Learner, data: &tensors, env: &mut env, printer };
    crate::run::train(training, &settings, job.seed, &watch)
}

/// `--out` of a run is a new or empty folder, or a run folder (its run.json) to resume: never a
/// file, nor a folder of someone else's files.
fn check_run_folder(out: &Path) -> Result<()> {
    match std::fs::symlink_metadata(out) {
        Err(_) => Ok(()),
        Ok(meta) if !meta.is_dir() => Err(input_error!("--out {} is a file, not a run folder", out.display())),
        Ok(_) if out.join("run.json").is_file() => Ok(()),
        Ok(_) => {
            let entries = std::fs::read_dir(out).map_err(|error| input_error!("--out {}: {}", out.display(), crate::fsio::io_reason(&error)))?;
            // Empty, or holding only the lock of a run that stopped before writing its run.json.
            if entries.filter_map(|e| e.ok()).all(|e| e.file_name() == RUN_LOCK) {
                Ok(())
            } else {
                Err(input_error!("--out {} holds files but no run.json: it is not a run folder of exid's (choose another --out)", out.display()))
            }
        }
    }
}

const RUN_LOCK: &str = "run.lock";

/// The action box and observation statistics of a continuous learner: the range the dataset's
/// actions span, widened by a tenth of it on each side and kept inside the environment's box
/// (a policy learned offline has no evidence beyond its data, and an actor squashed onto a box
/// far wider than the data, such as an insulin pump's 0–30 U/min for basal rates near 0.02,
/// could hardly express them), and the per-feature mean and standard deviation of the states.
pub fn continuous_space(data: &crate::data::Transitions, spec: &EnvSpec, action_space: &crate::envs::Space) -> Result<algos::ContinuousSpace> {
    let crate::data::Actions::Continuous { values, dims } = &data.actions else {
        return Err(input_error!("{}: the dataset holds discrete actions", spec.id));
    };
    let (low_env, high_env) = match action_space {
        crate::envs::Space::Box { low, high } => (low.clone(), high.clone()),
        crate::envs::Space::Discrete { .. } => return Err(input_error!("{} has a discrete action space", spec.id)),
    };
    let (mut low, mut high) = (Vec::new(), Vec::new());
    for d in 0..*dims {
        let column = values.iter().skip(d).step_by(*dims);
        let (min, max) = column.fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        let margin = ((max - min) * 0.1).max(1e-6);
        low.push((min - margin).max(low_env[d]));
        high.push((max + margin).min(high_env[d]));
    }
    let features = data.observation_dim;
    let rows = data.len().max(1) as f64;
    let mut mean = vec![0f64; features];
    let mut square = vec![0f64; features];
    for row in data.observations.chunks(features) {
        for (i, &v) in row.iter().enumerate() {
            mean[i] += v as f64;
            square[i] += (v as f64) * (v as f64);
        }
    }
    let observation_mean: Vec<f32> = mean.iter().map(|m| (m / rows) as f32).collect();
    let observation_std: Vec<f32> = mean.iter().zip(&square).map(|(m, s)| ((s / rows - (m / rows).powi(2)).max(0.0).sqrt()) as f32).collect();
    Ok(algos::ContinuousSpace { low, high, observation_mean, observation_std })
}

/// A dynamics model folder (dynamics.json, dynamics.safetensors) made from the dataset whose key is `dataset_key`.
pub fn load_dynamics(dir: &Path, dataset_key: &str, spec: &EnvSpec) -> Result<(algos::dynamics::Ensemble, DynamicsRef)> {
    let record: DynamicsRecord = records::read(&dir.join("dynamics.json"), "dynamics record")?;
    if record.dataset_key != dataset_key {
        return Err(input_error!("{}: the model was trained on another dataset (key {}), not this one (key {dataset_key})", dir.display(), record.dataset_key));
    }
    let mut model = algos::dynamics::Ensemble::new(spec.features.len() as i64, record.action, &record.config, 0);
    let weights = dir.join("dynamics.safetensors");
    model.load(&weights)?;
    let sha256 = sha256_file(&weights)?;
    Ok((model, DynamicsRef { dir: dir.to_path_buf(), sha256 }))
}

/// Rebuild a run's learner from its run.json and checkpoint (for `exid eval --run`).
pub fn restore(run: &Path) -> Result<(Box<dyn Learner>, EnvSpec)> {
    let record: RunRecord = records::read(&run.join("run.json"), "run record")?;
    let summary = run.join("final.json");
    if summary.is_file()
        && let Some(breakdown) = records::read::<crate::run::Summary>(&summary, "run summary")?.broke_down
    {
        return Err(input_error!(
            "{}: the run broke down at step {} ({} = {}); its checkpoint is an earlier step's, not the run's result, so there is no policy to evaluate",
            run.display(), breakdown.step, breakdown.what, breakdown.value
        ));
    }
    let identity = record.identity;
    let registry = Registry::load_default()?;
    let spec = registry.get(&identity.env)?.clone();
    let algo = identity.algo;
    let config: toml::Table = toml::Table::try_from(&identity.config).context("run.json's config")?;
    let knowledge = match &identity.knowledge {
        Some(knowledge) => Some(load_knowledge(&knowledge.teacher, Some(&knowledge.rules), &spec)?.0),
        None => None,
    };
    let seed = identity.seed;
    let continuous = identity.continuous;
    let dynamics = match &identity.dynamics {
        Some(dynamics) => Some(load_dynamics(&dynamics.dir, &identity.dataset.key, &spec)?.0),
        None => None,
    };
    // Acting needs no behaviour columns (BVE's and MCE's are for their updates only).
    let (mut learner, _) =
        algos::build(algo, Spec { observation_dim: spec.features.len() as i64, actions: spec.actions.len() as i64, seed, config, knowledge, continuous, dynamics, behaviour: None })?;
    let checkpoint = run.join("checkpoint/state.safetensors");
    let state: std::collections::BTreeMap<String, tch::Tensor> =
        tch::Tensor::read_safetensors(&checkpoint).map_err(|e| input_error!("{}: no readable checkpoint ({e})", checkpoint.display()))?.into_iter().collect();
    learner.load_state(&state)?;
    Ok((learner, spec))
}

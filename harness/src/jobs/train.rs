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

/// What every seed of a job shares, checked and loaded once: the dataset, the environment, the
/// settings as the learner acts on them, and the knowledge, rules and models the job names.
struct Prepared {
    data: Dataset,
    spec: EnvSpec,
    settings: TrainSettings,
    pauses: bool,
    /// Moved into the first learner built ([`Prepared::learner_spec`]); their records stay.
    knowledge: Option<algos::exid::Knowledge>,
    knowledge_identity: Option<KnowledgeRef>,
    dynamics: Option<algos::dynamics::Ensemble>,
    dynamics_identity: Option<DynamicsRef>,
    dk_rules: Option<RuleSet>,
    dk_identity: Option<FileRef>,
    continuous: Option<algos::ContinuousSpace>,
}

impl Prepared {
    /// Check `job` (the run folder aside) and load what it trains on, and the environment that
    /// evaluates it.
    fn of(job: &TrainJob) -> Result<(Prepared, Env)> {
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
        let spec = registry.get(&data.manifest.env.id)?.clone();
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
        let env = Env::make(&spec)?;
        let continuous = if continuous_env { Some(continuous_space(&data.transitions, &spec, env.action_space())?) } else { None };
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
                let (knowledge, identity) = load_knowledge(dir, job.rules.as_deref(), &spec)?;
                (Some(knowledge), Some(identity))
            }
            (true, None) => return Err(input_error!("--algo {} needs --teacher DIR (made by `exid teacher`)", job.algo.name())),
            _ => (None, None),
        };
        let dk_rules = job.with_rules.as_deref().map(|file| RuleSet::load(file, &spec)).transpose()?;
        let dk_identity = match &job.with_rules {
            Some(file) => Some(FileRef { file: file.clone(), sha256: sha256_file(file)? }),
            None => None,
        };
        let (dynamics, dynamics_identity) = match (job.algo, &job.dynamics) {
            (Algo::Mopo, Some(dir)) => {
                let (model, identity) = load_dynamics(dir, &data.manifest.key, &spec)?;
                (Some(model), Some(identity))
            }
            (Algo::Mopo, None) => return Err(input_error!("--algo mopo needs --dynamics DIR (made by `exid dynamics --dataset {}`)", job.dataset.display())),
            (_, Some(_)) => return Err(input_error!("--dynamics is for --algo mopo only")),
            _ => (None, None),
        };
        Ok((Prepared { data, spec, settings, pauses, knowledge, knowledge_identity, dynamics, dynamics_identity, dk_rules, dk_identity, continuous }, env))
    }

    /// The learner's spec for `seed`; the knowledge and the dynamics model move into it (the
    /// seeds of a pack after the first load the teacher again: each refines a teacher of its own).
    fn learner_spec(&mut self, job: &TrainJob, seed: u64) -> Result<Spec> {
        let behaviour = job.algo.needs_behaviour().then(|| crate::data::behaviour::BehaviourEpisodes::of(&self.data)).transpose()?;
        if self.knowledge.is_none()
            && let Some(teacher) = job.teacher.as_deref().filter(|_| job.algo.needs_teacher())
        {
            self.knowledge = Some(load_knowledge(teacher, job.rules.as_deref(), &self.spec)?.0);
        }
        // The seeds of a pack each take a model of their own (the same frozen one, loaded again).
        if self.dynamics.is_none()
            && let Some(dir) = job.dynamics.as_deref().filter(|_| job.algo == Algo::Mopo)
        {
            self.dynamics = Some(load_dynamics(dir, &self.data.manifest.key, &self.spec)?.0);
        }
        Ok(Spec {
            observation_dim: self.spec.features.len() as i64,
            actions: self.spec.actions.len() as i64,
            seed,
            config: job.algo_table.clone(),
            knowledge: self.knowledge.take(),
            continuous: self.continuous.clone(),
            dynamics: self.dynamics.take(),
            behaviour,
        })
    }

    /// What `job`'s run.json records as the run, for `config` (the learner's resolved settings).
    fn identity(&self, job: &TrainJob, config: &serde_json::Value) -> RunIdentity {
        RunIdentity {
            algo: job.algo,
            config: config.clone(),
            settings: self.settings.clone(),
            seed: job.seed,
            dataset: DatasetRef { dir: job.dataset.clone(), key: self.data.manifest.key.clone() },
            env: self.spec.id.clone(),
            knowledge: self.knowledge_identity.clone(),
            protocol_note: match self.settings.protocol {
                Protocol::Fair => "fair: fixed gradient budget, frozen-policy evaluations",
                Protocol::Interleaved => "interleaved (authors' code): one gradient step per evaluation step; online information leaks into training",
            }
            .to_string(),
            with_rules: self.dk_identity.clone(),
            continuous: self.continuous.clone(),
            dynamics: self.dynamics_identity.clone(),
        }
    }

    /// Open `job`'s run folder for `config`: lock it, and write its run.json, or check that the
    /// one there is this run's.
    fn open_run(&self, job: &TrainJob, config: &serde_json::Value) -> Result<std::fs::File> {
        let identity = self.identity(job, config);
        std::fs::create_dir_all(&job.out).with_context(|| format!("creating {}", job.out.display()))?;
        // Two trainings in one folder would write every metrics row twice: a second one is refused at once.
        let lock = crate::fsio::lock_folder(&job.out.join(RUN_LOCK), "run folder")?;
        check_same_run(&job.out, &identity)?;
        if !job.out.join("run.json").is_file() {
            let record = RunRecord { identity, provenance: records::provenance() };
            crate::fsio::write_atomic(&job.out.join("run.json"), serde_json::to_string_pretty(&record)?.as_bytes())?;
        }
        Ok(lock)
    }

    /// What the runs watch: the "+DK" rules, the data's value bound for the learner's discount,
    /// whether the learner pauses.
    fn watch(&self, config: &serde_json::Value) -> crate::run::Watch<'_> {
        let max_abs_reward = self.data.transitions.rewards.iter().fold(0f64, |m, r| m.max(r.abs() as f64));
        crate::run::Watch {
            rules: self.dk_rules.as_ref().map(|r| &r.program),
            value_bound: config["gamma"].as_f64().and_then(|gamma| crate::run::ValueBound::of(max_abs_reward, gamma)),
            pauses: self.pauses,
        }
    }
}

/// Train (or resume) one run folder.
pub fn execute(job: &TrainJob, printer: &Printer) -> Result<crate::run::Summary> {
    check_run_folder(&job.out)?;
    crate::fsio::ensure_distinct(&job.out, &[&job.dataset])?;
    let (mut prepared, mut env) = Prepared::of(job)?;
    let (mut learner, config) = algos::build(job.algo, prepared.learner_spec(job, job.seed)?).with_context(|| job.config_source.clone())?;
    let _lock = prepared.open_run(job, &config)?;
    let tensors = TensorDataset::new(&prepared.data.transitions);
    let watch = prepared.watch(&config);
    let training = crate::run::Training { dir: &job.out, learner: learner.as_mut() as &mut dyn Learner, data: &tensors, env: &mut env, printer };
    crate::run::train(training, &prepared.settings, job.seed, &watch)
}
/// Train (or resume) the runs of `jobs`, alike but for their seeds and folders: as one stacked
/// pack when the algorithm stacks and the protocol is the fair one (every run then ends bit for
/// bit as it would alone, `algos::pack`), otherwise one after another. Runs whose checkpoints
/// stand at different steps (a pack stopped while it wrote them) train as separate packs.
/// Summaries in the order of `jobs`.
pub fn execute_pack(jobs: &[TrainJob], printer: &Printer) -> Result<Vec<crate::run::Summary>> {
    let Some(first) = jobs.first() else { return Ok(Vec::new()) };
    let alike = |job: &TrainJob| {
        (job.algo, &job.dataset, &job.teacher, &job.dynamics, &job.rules, &job.with_rules, &job.settings, &job.algo_table)
            == (first.algo, &first.dataset, &first.teacher, &first.dynamics, &first.rules, &first.with_rules, &first.settings, &first.algo_table)
    };
    anyhow::ensure!(jobs.iter().all(alike), "the runs of a pack differ only in their seeds and folders");
    if jobs.len() == 1 {
        return jobs.iter().map(|job| execute(job, printer)).collect();
    }
    // Every seed's folder is checked before any is written or trained.
    for (index, job) in jobs.iter().enumerate() {
        check_run_folder(&job.out)?;
        crate::fsio::ensure_distinct(&job.out, &[&job.dataset])?;
        if jobs[..index].iter().any(|other| other.out == job.out) {
            return Err(input_error!("two seeds of one pack would train in {}", job.out.display()));
        }
    }
    let (mut prepared, mut env) = Prepared::of(first)?;
    let config = algos::check_config(first.algo, &first.algo_table).with_context(|| first.config_source.clone())?;
    for job in jobs {
        check_same_run(&job.out, &prepared.identity(job, &config))?;
    }
    if !first.algo.stacks() || first.settings.protocol != Protocol::Fair {
        drop((prepared, env));
        return jobs.iter().map(|job| execute(job, printer)).collect();
    }
    let _locks = jobs.iter().map(|job| prepared.open_run(job, &config)).collect::<Result<Vec<_>>>()?;
    let tensors = TensorDataset::new(&prepared.data.transitions);
    let mut groups: std::collections::BTreeMap<Option<u64>, Vec<usize>> = std::collections::BTreeMap::new();
    for (index, job) in jobs.iter().enumerate() {
        groups.entry(crate::run::checkpointed_step(&job.out)).or_default().push(index);
    }
    let mut summaries: Vec<Option<crate::run::Summary>> = jobs.iter().map(|_| None).collect();
    for members in groups.into_values() {
        let specs = members.iter().map(|&index| prepared.learner_spec(&jobs[index], jobs[index].seed)).collect::<Result<Vec<_>>>()?;
        let mut pack = algos::build_pack(first.algo, specs)?.context("an algorithm that stacks builds a pack")?;
        let runs: Vec<(&Path, u64)> = members.iter().map(|&index| (jobs[index].out.as_path(), jobs[index].seed)).collect();
        let watch = prepared.watch(&config);
        let training = crate::run::PackTraining { runs: &runs, pack: pack.as_mut(), data: &tensors, env: &mut env, printer };
        for (index, summary) in members.iter().zip(crate::run::train_pack(training, &prepared.settings, &watch)?) {
            summaries[*index] = Some(summary);
        }
    }
    summaries.into_iter().map(|summary| summary.context("every run of a pack is trained")).collect()
}

/// Refuse a run folder whose run.json records another run than `identity`.
fn check_same_run(out: &Path, identity: &RunIdentity) -> Result<()> {
    let run_file = out.join("run.json");
    if run_file.is_file() {
        let existing: RunRecord = records::read(&run_file, "run record")?;
        if existing.identity != *identity {
            return Err(input_error!("{} holds a different run (algorithm, settings, dataset, seed or knowledge differ); choose another --out", out.display()));
        }
    }
    Ok(())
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
    for (d, (min, max)) in crate::data::column_ranges(values, *dims).into_iter().enumerate() {
        let margin = ((max - min) * 0.1).max(1e-6);
        low.push((min - margin).max(low_env[d]));
        high.push((max + margin).min(high_env[d]));
    }
    let (observation_mean, observation_std) = data.observation_statistics();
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

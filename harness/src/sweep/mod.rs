//! Sweeps: a grid of cells (env × dataset × algorithm × protocol × seed), each one training run
//! in its own process, sharing datasets, teachers and dynamics models that are built once.
//!
//! DIR/datasets/ENV/sSEED-nSTEPS/KIND      collected data (content-keyed by `exid collect`)
//! DIR/datasets/ENV/sSEED-nSTEPS/LABEL-H   reduced data (reused while parent and spec match)
//! DIR/datasets/ENV/sSEED-nSTEPS/behaviour-KIND-eNxS.json
//!                                         a fixed behaviour controller (simglucose's) evaluated
//!                                         on the fair cells' N evaluation episodes of seed S
//! DIR/teachers/ENV/LABELS-H               ExID teachers
//! DIR/dynamics/ENV/DATASET-H              MOPO's dynamics ensembles
//! DIR/cells/KEY/cell.json                 what the cell is (labels, settings, reference returns)
//! DIR/cells/KEY/run/                      the run folder of `exid train`
//! DIR/cells/KEY/log.txt, failed.json      its output, and why it failed if it did
//! DIR/locks/                              exclusive locks: one builder per env's data and per
//!                                         model, one runner per cell
//!
//! A cell is done when `run/final.json` exists. Running a cell again resumes its checkpoint, so a
//! sweep killed at any point and restarted ends with the same results as one run straight.

pub mod pool;
pub mod slurm;
pub mod spec;

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use sha2::{Digest, Sha256};

use crate::algos::teacher::TeacherConfig;
use crate::jobs::records::{self, BehaviourEvaluationRecord, BehaviourReturn, CellRecord, TeacherRecord};
use crate::jobs::train::{TrainJob, execute_pack};
use crate::collect;
use crate::data;
use crate::envs::Registry;
use crate::printer::Printer;
pub use spec::{Cell, DatasetPlan, Sweep, TeacherPlan};

/// The folder layout of a sweep (see the module docs).
#[derive(Debug, Clone)]
pub struct Layout {
    pub root: PathBuf,
}

fn short_hash(value: &serde_json::Value) -> String {
    hex::encode(&Sha256::digest(value.to_string().as_bytes())[..4])
}

impl Layout {
    /// The layout under `root`, created if missing; paths are absolute so that records made by
    /// different invocations (relative or absolute `--out`) agree.
    pub fn create(root: &Path) -> Result<Layout> {
        std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
        Ok(Layout { root: root.canonicalize()? })
    }

    /// The layout under `root` as it is, creating nothing: for queries (`--list`, `--status`),
    /// which must not leave a folder behind where there was none.
    pub fn existing(root: &Path) -> Result<Layout> {
        let root = if root.exists() { root.canonicalize()? } else { std::path::absolute(root)? };
        Ok(Layout { root })
    }

    pub fn collect_dir(&self, env: &str, seed: u64, steps: usize) -> PathBuf {
        self.root.join("datasets").join(env).join(format!("s{seed}-n{steps}"))
    }

    /// Where the behaviour controller of a fair cell's data is evaluated on the cell's evaluation
    /// episodes; None where the behaviour is not a fixed controller (a learned online DQN is not
    /// kept) or the data is no single controller's (`mixed`).
    pub fn behaviour_evaluation(&self, cell: &Cell, registry: &Registry) -> Result<Option<PathBuf>> {
        let spec = registry.get(&cell.env)?;
        if collect::controller_variant(spec, cell.dataset.kind).is_none() || cell.settings.protocol != crate::run::settings::Protocol::Fair {
            return Ok(None);
        }
        let name = format!("behaviour-{}-e{}x{}.json", cell.dataset.kind.name(), cell.settings.eval_episodes, cell.settings.eval_seed);
        Ok(Some(self.collect_dir(&cell.env, cell.dataset.behaviour_seed, cell.dataset.behaviour_steps).join(name)))
    }

    /// The collected (unreduced) data a dataset plan starts from.
    pub fn collected_dir(&self, plan: &DatasetPlan) -> PathBuf {
        self.collect_dir(&plan.env, plan.behaviour_seed, plan.behaviour_steps).join(plan.kind.name())
    }

    pub fn dataset_dir(&self, plan: &DatasetPlan) -> PathBuf {
        match plan.omission {
            None => self.collected_dir(plan),
            Some(_) => self.collect_dir(&plan.env, plan.behaviour_seed, plan.behaviour_steps).join(format!("{}-{}", plan.label, short_hash(&plan.identity))),
        }
    }

    pub fn teacher_dir(&self, plan: &TeacherPlan) -> PathBuf {
        let labels = serde_json::to_value(plan.labels).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
        self.root.join("teachers").join(&plan.env).join(format!("{labels}-{}", short_hash(&plan.identity)))
    }

    pub fn dynamics_dir(&self, plan: &spec::DynamicsPlan) -> PathBuf {
        self.root.join("dynamics").join(&plan.env).join(format!("{}-{}", plan.dataset.label, short_hash(&plan.identity)))
    }

    pub fn cell_dir(&self, key: &str) -> PathBuf {
        self.root.join("cells").join(key)
    }

    fn lock(&self, name: &str) -> Result<File> {
        let dir = self.root.join("locks");
        std::fs::create_dir_all(&dir)?;
        let path = dir.join(format!("{name}.lock"));
        File::options().create(true).truncate(false).write(true).open(&path).with_context(|| format!("opening {}", path.display()))
    }
}

/// A model that cells share, built once after its environment's data: an ExID teacher or a
/// MOPO dynamics ensemble. Models of one environment train independently of each other, so the
/// pool builds them side by side and runs the cells that need none meanwhile.
enum Model<'a> {
    Teacher(&'a TeacherPlan),
    Dynamics(&'a spec::DynamicsPlan),
}

impl Layout {
    /// The models `cell` needs, each named by its folder under the sweep (`teachers/ENV/…`).
    fn models<'a>(&self, cell: &'a Cell) -> Vec<(String, Model<'a>)> {
        let teacher = cell.teacher.as_ref().map(|plan| (self.teacher_dir(plan), Model::Teacher(plan)));
        let dynamics = cell.dynamics.as_ref().map(|plan| (self.dynamics_dir(plan), Model::Dynamics(plan)));
        teacher.into_iter().chain(dynamics).map(|(dir, model)| (dir.strip_prefix(&self.root).unwrap_or(&dir).display().to_string(), model)).collect()
    }

    /// The names of the models `cell` needs (see [`prepare_model`]).
    pub fn model_names(&self, cell: &Cell) -> Vec<String> {
        self.models(cell).into_iter().map(|(name, _)| name).collect()
    }
}

/// Collect, reduce and distil what `cells` need: each environment's data under its own lock, then
/// each model under its own (two processes never build the same files; the second finds them done).
pub fn prepare(layout: &Layout, cells: &[&Cell], registry: &Registry, printer: &Printer) -> Result<()> {
    let mut by_env: BTreeMap<&str, Vec<&Cell>> = BTreeMap::new();
    for cell in cells {
        by_env.entry(cell.env.as_str()).or_default().push(cell);
    }
    for (env, cells) in by_env {
        prepare_data(layout, env, &cells, registry, printer)?;
        let mut done: Vec<String> = Vec::new();
        for cell in &cells {
            for (name, model) in layout.models(cell) {
                if !done.contains(&name) {
                    build_model(layout, &name, &model, printer)?;
                    done.push(name);
                }
            }
        }
    }
    Ok(())
}

/// Collect and reduce the datasets of `cells` (all of environment `env`) and evaluate their fixed
/// behaviour controllers, under the environment's lock: everything its models and cells read.
pub fn prepare_data(layout: &Layout, env: &str, cells: &[&Cell], registry: &Registry, printer: &Printer) -> Result<()> {
    let lock = layout.lock(&format!("prepare-{env}"))?;
    lock.lock().with_context(|| format!("locking the data of {env}"))?;
    let mut runs: BTreeSet<(u64, usize)> = BTreeSet::new();
    for cell in cells {
        runs.insert((cell.dataset.behaviour_seed, cell.dataset.behaviour_steps));
        if let Some(teacher) = &cell.teacher {
            // The teacher learns on the sweep's own run, which a dataset's `seed` may not be.
            runs.insert((teacher.behaviour_seed, teacher.behaviour_steps));
        }
    }
    // A behaviour run makes every kind at once, so all are kept: a later sweep over another of
    // the environment's datasets (`--only dataset=…`) then finds its kind collected instead of
    // running the behaviour again (MiniGrid: 16 minutes) to keep one more kind.
    let every_kind = collect::kinds_made(registry.get(env)?)?;
    for (seed, steps) in runs {
        let settings = collect::Settings { env: env.to_string(), out: layout.collect_dir(env, seed, steps), steps: Some(steps), seed, kinds: every_kind.clone() };
        for line in collect::describe_collected(&collect::collect(registry, &settings, printer)?) {
            printer.note(line);
        }
    }
    let mut done: Vec<PathBuf> = Vec::new();
    for cell in cells {
        let dir = layout.dataset_dir(&cell.dataset);
        if cell.dataset.omission.is_some() && !done.contains(&dir) {
            ensure_reduced(layout, &cell.dataset, &dir, registry, printer)?;
            done.push(dir);
        }
    }
    for cell in cells {
        if let Some(file) = layout.behaviour_evaluation(cell, registry)?
            && !done.contains(&file)
        {
            ensure_behaviour_evaluation(layout, cell, &file, registry, printer)?;
            done.push(file);
        }
    }
    drop(lock);
    Ok(())
}

/// Build the model named `name` (one of [`Layout::model_names`] of some cell of `cells`), its
/// environment's data being prepared already.
pub fn prepare_model(layout: &Layout, cells: &[&Cell], name: &str, printer: &Printer) -> Result<()> {
    let found = cells.iter().find_map(|cell| layout.models(cell).into_iter().find(|(n, _)| n == name));
    let Some((name, model)) = found else {
        return Err(crate::input_error!("no cell of the sweep needs a model named '{name}'"));
    };
    build_model(layout, &name, &model, printer)
}

fn build_model(layout: &Layout, name: &str, model: &Model, printer: &Printer) -> Result<()> {
    let lock = layout.lock(&format!("model-{}", name.replace('/', "-")))?;
    lock.lock().with_context(|| format!("locking {name}"))?;
    let dir = layout.root.join(name);
    match model {
        Model::Teacher(plan) => ensure_teacher(layout, plan, &dir, printer),
        Model::Dynamics(plan) => ensure_dynamics(layout, plan, &dir, printer),
    }
}

fn ensure_reduced(layout: &Layout, plan: &DatasetPlan, dir: &Path, registry: &Registry, printer: &Printer) -> Result<()> {
    let omission = plan.omission.as_ref().expect("only reduced datasets are reduced");
    let mut spec = data::omission::OmissionSpec::load(omission, |id| Ok(registry.get(id)?.features.clone()))?;
    if let Some(fraction) = plan.fraction {
        spec.fraction = fraction;
    }
    let parent_dir = layout.collected_dir(plan);
    if let Some(reduced) = data::reduce::reduce_unless_current(&parent_dir, &spec, dir)? {
        printer.note(format!("reduced {} to {} transitions in {}", parent_dir.display(), reduced.manifest.counts.transitions, dir.display()));
    }
    Ok(())
}

fn teacher_config(plan: &TeacherPlan) -> TeacherConfig {
    TeacherConfig { epochs: plan.config.epochs, lr: plan.config.lr, batch: plan.config.batch, labels: plan.labels, ..TeacherConfig::default() }
}

fn ensure_teacher(layout: &Layout, plan: &TeacherPlan, dir: &Path, printer: &Printer) -> Result<()> {
    let data_dir = layout.collect_dir(&plan.env, plan.behaviour_seed, plan.behaviour_steps).join(plan.config.kind.name());
    let data_key = data::read_manifest(&data_dir)?.key;
    let rules_sha = data::sha256_file(&plan.rules)?;
    let config = teacher_config(plan);
    // A teacher folder that no longer parses is made again (publish_dir replaces only exid's own).
    if let Ok(record) = crate::jobs::records::read::<crate::jobs::records::TeacherRecord>(&dir.join("teacher.json"), "teacher record") {
        let same = record.dataset.key == data_key && record.rules.sha256 == rules_sha && record.config == config && record.seed == plan.config.seed;
        if same && dir.join("teacher.safetensors").is_file() {
            return Ok(());
        }
    }
    let made = crate::jobs::teacher::train(&plan.rules, &data_dir, &config, plan.config.seed, 10, dir, printer)?;
    printer.note(format!("teacher for {} in {}: agreement {:.3} on covered states", plan.env, dir.display(), made.agreement.on_covered));
    Ok(())
}

fn ensure_dynamics(layout: &Layout, plan: &spec::DynamicsPlan, dir: &Path, printer: &Printer) -> Result<()> {
    let data_dir = layout.dataset_dir(&plan.dataset);
    let data_key = data::read_manifest(&data_dir)?.key;
    if let Ok(record) = crate::jobs::records::read::<crate::jobs::records::DynamicsRecord>(&dir.join("dynamics.json"), "dynamics record")
        && record.dataset_key == data_key
        && record.config == plan.config
        && record.seed == plan.seed
        && dir.join("dynamics.safetensors").is_file()
    {
        return Ok(());
    }
    let fit = crate::jobs::dynamics::train(&data_dir, &plan.config, plan.seed, dir, printer)?;
    printer.note(format!("dynamics for {} in {}: {} epochs, elites {:?}", plan.env, dir.display(), fit.epochs, fit.elites));
    Ok(())
}

fn ensure_behaviour_evaluation(layout: &Layout, cell: &Cell, file: &Path, registry: &Registry, printer: &Printer) -> Result<()> {
    // Valid while the collected data it stands beside is the same (the environment's config, its
    // reward included, and the simulator versions are in that key).
    let collected = layout.collected_dir(&cell.dataset);
    let data_key = data::read_manifest(&collected)?.key;
    // An unreadable or stale record (another collection's) is made again.
    if file.is_file() && records::read::<BehaviourEvaluationRecord>(file, "behaviour evaluation").is_ok_and(|record| record.dataset_key == data_key) {
        return Ok(());
    }
    let spec = registry.get(&cell.env)?;
    let mut env = crate::envs::Env::make(spec)?;
    let settings = crate::eval::EvalSettings { episodes: cell.settings.eval_episodes, seed: cell.settings.eval_seed };
    let kind = cell.dataset.kind.name();
    // The same stream `exid eval --policy controller:KIND --seed S` uses.
    let mut controller = collect::behaviour_controller(spec, &mut env, kind, crate::seed::rng(settings.seed, "eval-controller"))?;
    let report = crate::eval::evaluate(&mut env, &mut controller, &settings)?;
    printer.note(format!("behaviour controller ({kind}) of {} on the cells' {} evaluation episodes: return {:.2}", cell.env, settings.episodes, report.mean_return));
    let record = BehaviourEvaluationRecord { policy: format!("controller:{kind}"), env: cell.env.clone(), seed: settings.seed, dataset_key: data_key, report, provenance: records::provenance() };
    crate::fsio::write_atomic(file, serde_json::to_string_pretty(&record)?.as_bytes())?;
    Ok(())
}

/// Where a cell stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    Done,
    /// Another process holds the cell's lock.
    Running,
    /// The last attempt failed; its log.
    Failed(PathBuf),
    /// Not started, or interrupted (resumes from the checkpoint at this step).
    Pending(Option<u64>),
}

impl Status {
    pub fn name(&self) -> &'static str {
        match self {
            Status::Done => "done",
            Status::Running => "running",
            Status::Failed(_) => "failed",
            Status::Pending(None) => "pending",
            Status::Pending(Some(_)) => "interrupted",
        }
    }
}

pub fn status(layout: &Layout, cell: &Cell) -> Result<Status> {
    let dir = layout.cell_dir(&cell.key);
    if dir.join("run/final.json").is_file() {
        return Ok(Status::Done);
    }
    if dir.exists() {
        let lock = layout.lock(&format!("cell-{}", cell.key))?;
        match lock.try_lock_shared() {
            Ok(()) => drop(lock),
            Err(std::fs::TryLockError::WouldBlock) => return Ok(Status::Running),
            Err(std::fs::TryLockError::Error(e)) => return Err(e.into()),
        }
    }
    if dir.join("failed.json").is_file() {
        return Ok(Status::Failed(dir.join("log.txt")));
    }
    Ok(Status::Pending(crate::run::checkpointed_step(&dir.join("run"))))
}

/// Cells sorted by what is left to do: how many are done, which run in another process (indices),
/// which still need running (indices: not started, interrupted or failed).
pub struct Partition {
    pub done: usize,
    pub running: Vec<usize>,
    pub to_run: Vec<usize>,
}

pub fn partition(layout: &Layout, cells: &[Cell]) -> Result<Partition> {
    let mut split = Partition { done: 0, running: Vec::new(), to_run: Vec::new() };
    for (index, cell) in cells.iter().enumerate() {
        match status(layout, cell)? {
            Status::Done => split.done += 1,
            Status::Running => split.running.push(index),
            _ => split.to_run.push(index),
        }
    }
    Ok(split)
}

/// How many cells one process trains (`exid sweep --pack`): cells that differ only in their seed,
/// of a learner that stacks under the fair protocol, train as one pack (`algos::pack`; each seed
/// ends bit for bit as alone, so packing changes no result).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PackSize {
    /// Every pending seed of a group in one pack.
    Auto,
    /// At most this many seeds per pack (1: every cell alone).
    AtMost(usize),
}

impl std::str::FromStr for PackSize {
    type Err = String;

    fn from_str(text: &str) -> Result<PackSize, String> {
        match text {
            "auto" => Ok(PackSize::Auto),
            "off" => Ok(PackSize::AtMost(1)),
            _ => match text.parse::<usize>() {
                Ok(size) if size >= 1 => Ok(PackSize::AtMost(size)),
                _ => Err(format!("expected 'auto', 'off' or a number of seeds of at least 1, not '{text}'")),
            },
        }
    }
}

/// The cells of `indices` (into `cells`) in packs: those that differ only in their seed together,
/// where their learner stacks and the protocol is the fair one, in the order of `indices`.
pub fn packs(cells: &[Cell], indices: &[usize], size: PackSize) -> Vec<Vec<usize>> {
    let limit = match size {
        PackSize::Auto => usize::MAX,
        PackSize::AtMost(size) => size.max(1),
    };
    let group_of = |cell: &Cell| -> Option<String> {
        if !cell.learner.stacks() || cell.settings.protocol != crate::run::settings::Protocol::Fair {
            return None;
        }
        let mut value = serde_json::to_value(cell).ok()?;
        let fields = value.as_object_mut()?;
        for not_the_run in ["key", "seed", "map"] {
            fields.remove(not_the_run);
        }
        Some(value.to_string())
    };
    let mut packs: Vec<(Option<String>, Vec<usize>)> = Vec::new();
    for &index in indices {
        let group = group_of(&cells[index]);
        match packs.iter_mut().find(|(other, members)| group.is_some() && *other == group && members.len() < limit) {
            Some((_, members)) => members.push(index),
            None => packs.push((group, vec![index])),
        }
    }
    packs.into_iter().map(|(_, members)| members).collect()
}

/// Lock a cell for running in this process (its folder made if missing); None when another
/// process runs it.
fn lock_cell(layout: &Layout, cell: &Cell) -> Result<Option<File>> {
    std::fs::create_dir_all(layout.cell_dir(&cell.key))?;
    let lock = layout.lock(&format!("cell-{}", cell.key))?;
    let mut tries = 0;
    loop {
        match lock.try_lock() {
            Ok(()) => return Ok(Some(lock)),
            // A status check holds the shared lock for an instant; another runner holds it for good.
            Err(std::fs::TryLockError::WouldBlock) if tries < 20 => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            Err(std::fs::TryLockError::WouldBlock) => return Ok(None),
            Err(std::fs::TryLockError::Error(e)) => return Err(e.into()),
        }
    }
}

/// Run (or resume, or find done) cells in this process as one pack when they stack
/// (`exid sweep SPEC --cells KEY,KEY`, or `--cell KEY` for one): each keeps its folder, lock, cell.json, run and status.
/// A cell that another process is running is left to it (two sweeps of one folder can pick the
/// same pending cell at once; the one that locks it first runs it). Summaries in the order of
/// `cells`, None for a cell left to another process.
pub fn run_cells(layout: &Layout, cells: &[&Cell], registry: &Registry, printer: &Printer) -> Result<Vec<Option<crate::run::Summary>>> {
    let locks = cells.iter().map(|cell| lock_cell(layout, cell)).collect::<Result<Vec<_>>>()?;
    for (cell, _) in cells.iter().zip(&locks).filter(|(_, lock)| lock.is_none()) {
        printer.note(format!("cell {} ({}) is running in another process: left to it", cell.key, cell.label()));
    }
    let mine: Vec<&Cell> = cells.iter().zip(&locks).filter(|(_, lock)| lock.is_some()).map(|(cell, _)| *cell).collect();
    let mut summaries = run_locked_cells(layout, &mine, registry, printer)?.into_iter();
    Ok(locks.iter().map(|lock| lock.as_ref().and_then(|_| summaries.next())).collect())
}

/// [`run_cells`] for the cells this process holds the locks of.
fn run_locked_cells(layout: &Layout, cells: &[&Cell], registry: &Registry, printer: &Printer) -> Result<Vec<crate::run::Summary>> {
    let summary_file = |cell: &Cell| layout.cell_dir(&cell.key).join("run/final.json");
    let read_summary = |cell: &Cell| -> Result<crate::run::Summary> {
        let file = summary_file(cell);
        serde_json::from_str(&std::fs::read_to_string(&file)?).with_context(|| format!("reading {}", file.display()))
    };
    let pending: Vec<&Cell> = cells.iter().copied().filter(|cell| !summary_file(cell).is_file()).collect();
    for cell in &pending {
        let _ = std::fs::remove_file(layout.cell_dir(&cell.key).join("failed.json"));
    }
    let outcome = prepare(layout, &pending, registry, printer).and_then(|()| {
        let jobs = pending
            .iter()
            .map(|cell| {
                let record = cell_record(layout, cell, registry)?;
                crate::fsio::write_atomic(&layout.cell_dir(&cell.key).join("cell.json"), serde_json::to_string_pretty(&record)?.as_bytes())?;
                Ok(train_job(layout, cell))
            })
            .collect::<Result<Vec<_>>>()?;
        execute_pack(&jobs, printer)
    });
    if let Err(error) = outcome {
        if !error.chain().any(|c| c.is::<crate::interrupt::Interrupted>()) {
            let record = serde_json::json!({ "error": format!("{error:#}"), "exit_code": crate::error::exit_code(&error) });
            for cell in pending.iter().filter(|cell| !summary_file(cell).is_file()) {
                crate::fsio::write_atomic(&layout.cell_dir(&cell.key).join("failed.json"), serde_json::to_string_pretty(&record)?.as_bytes())?;
            }
        }
        return Err(error);
    }
    cells.iter().map(|cell| read_summary(cell)).collect()
}

/// The training run a cell is.
fn train_job(layout: &Layout, cell: &Cell) -> TrainJob {
    TrainJob {
        algo: cell.learner,
        dataset: layout.dataset_dir(&cell.dataset),
        teacher: cell.teacher.as_ref().map(|t| layout.teacher_dir(t)),
        dynamics: cell.dynamics.as_ref().map(|d| layout.dynamics_dir(d)),
        rules: cell.coverage.clone(),
        with_rules: cell.with_rules.clone(),
        settings: cell.settings.clone(),
        algo_table: cell.algo_table.clone(),
        config_source: cell.settings_file.display().to_string(),
        seed: cell.seed,
        out: layout.cell_dir(&cell.key).join("run"),
    }
}

/// cell.json: the cell's labels and settings, the data's reference returns (for normalised
/// scores), the teacher's, and the behaviour controller's on the same episodes, for `exid report`.
fn cell_record<'a>(layout: &Layout, cell: &'a Cell, registry: &Registry) -> Result<CellRecord<&'a Cell>> {
    let reference = data::read_manifest(&layout.collected_dir(&cell.dataset))?.metrics.tq_reference;
    let dataset = data::read_manifest(&layout.dataset_dir(&cell.dataset))?;
    let teacher_dir = cell.teacher.as_ref().map(|t| layout.teacher_dir(t));
    let teacher = teacher_dir.as_ref().map(|dir| records::read::<TeacherRecord>(&dir.join("teacher.json"), "teacher record")).transpose()?;
    let teacher_return = teacher.as_ref().and_then(|t| t.evaluation.as_ref()).map(|e| e.mean_return);
    let behaviour_evaluation = match layout.behaviour_evaluation(cell, registry)? {
        Some(file) => {
            let report = records::read::<BehaviourEvaluationRecord>(&file, "behaviour evaluation")?.report;
            Some(BehaviourReturn { mean_return: report.mean_return, mean_in_range: report.mean_in_range })
        }
        None => None,
    };
    Ok(CellRecord {
        cell,
        behaviour_evaluation,
        dataset_dir: layout.dataset_dir(&cell.dataset),
        dataset_transitions: dataset.counts.transitions,
        dataset_return: dataset.metrics.returns.mean,
        reference,
        teacher_agreement: teacher.map(|t| t.agreement),
        teacher_dir,
        teacher_return,
    })
}

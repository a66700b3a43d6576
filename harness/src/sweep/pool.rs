//! The local pool: every pack of cells (cells that differ only in their seed, of a learner that
//! stacks: `super::packs`; any other cell alone) runs as its own `exid sweep SPEC --cells KEYS`
//! process (one interpreter and one libtorch thread each), at most `jobs` at a time, once what it
//! reads is built: a process per environment builds its datasets, then a process per shared model
//! (each ExID teacher, each MOPO dynamics ensemble) trains it, side by side with the others and
//! with the cells that need no model. A pack's output goes to its first cell's log; the other
//! cells' logs name it.
//!
//! Stopping: SIGINT or SIGTERM makes the pool stop launching and forward SIGTERM once to its
//! children, which checkpoint at their next safe point and exit; a second signal ends everything
//! at once. Children run in their own process group (a terminal's Ctrl-C reaches only the pool)
//! and die with it (PR_SET_PDEATHSIG), so a pool killed with SIGKILL leaves no orphan writing
//! into the sweep; rerunning it resumes every cell from its checkpoint.

use std::collections::{BTreeMap, VecDeque};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::{Cell, Layout};
use crate::printer::{Printer, Verbosity};
use crate::run::settings::Protocol;

#[derive(Debug, Clone)]
enum Task {
    /// An environment's datasets and behaviour evaluations.
    Data(String),
    /// One of an environment's models, by name (its folder under the sweep), after the data.
    Model { env: String, name: String },
    /// A pack of cells (indices), one process.
    Cells(Vec<usize>),
}

/// What the preparation processes have built: each environment's data and each model, `None`
/// while pending, `Some(ok)` once its process ended.
#[derive(Debug, Default)]
struct Built {
    data: BTreeMap<String, Option<bool>>,
    models: BTreeMap<String, Option<bool>>,
}

/// Whether a task that reads an environment's data and some models can start.
#[derive(Debug, PartialEq)]
enum Readiness {
    Wait,
    Go,
    /// Something it reads could not be built: the name of that step's log (see [`step_log`]).
    Failed(String),
}

impl Built {
    fn readiness(&self, env: &str, models: &[String]) -> Readiness {
        let steps = std::iter::once((env, self.data.get(env))).chain(models.iter().map(|name| (name.as_str(), self.models.get(name))));
        for (step, state) in steps {
            match state.copied().flatten() {
                None => return Readiness::Wait,
                Some(false) => return Readiness::Failed(step.to_string()),
                Some(true) => {}
            }
        }
        Readiness::Go
    }
}

/// The log of a preparation step: an environment's data, or a model by name.
fn step_log(layout: &Layout, step: &str) -> PathBuf {
    layout.root.join("logs").join(format!("prepare-{}.log", step.replace('/', "-")))
}

struct Running {
    task: Task,
    child: Child,
    bar: ProgressBar,
    log: PathBuf,
}

#[derive(Debug, Default)]
pub struct Outcome {
    pub done: usize,
    pub already_done: usize,
    pub failed: Vec<(String, PathBuf)>,
    pub interrupted: usize,
    /// Cells another process (another pool, a cluster task) was running: left to it.
    pub elsewhere: usize,
}

/// The arguments a child gets besides `--cell` / `--prepare`: the same spec, folder and filter.
pub struct ChildArgs<'a> {
    pub spec: &'a Path,
    pub only: &'a [String],
}

fn spawn(args: &ChildArgs, layout: &Layout, extra: &[&str], log: &Path) -> Result<Child> {
    let exe = std::env::current_exe().context("finding the exid executable")?;
    if let Some(dir) = log.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| format!("opening {}", log.display()))?;
    use std::io::Write;
    writeln!(file, "== exid sweep {} {} ==", extra.join(" "), crate::provenance::now_utc())?;
    let mut command = Command::new(exe);
    command.args(["--quiet", "--threads", "1", "sweep"]).arg(args.spec).arg("--out").arg(&layout.root);
    for only in args.only {
        command.arg("--only").arg(only);
    }
    command.args(extra).stdin(Stdio::null()).stdout(file.try_clone()?).stderr(file).process_group(0);
    let parent = std::process::id() as libc::pid_t;
    // SAFETY: prctl and getppid are async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 || libc::getppid() != parent {
                return Err(std::io::Error::other("the sweep process ended before its child started"));
            }
            Ok(())
        });
    }
    command.spawn().context("starting a sweep child process")
}

/// A line in a packed cell's own log naming the log its pack writes.
fn note_pack(cell_log: &Path, pack_log: &Path) -> Result<()> {
    if let Some(dir) = cell_log.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(cell_log).with_context(|| format!("opening {}", cell_log.display()))?;
    use std::io::Write;
    writeln!(file, "== {}: trained in a pack of seeds; its output is in {} ==", crate::provenance::now_utc(), pack_log.display())?;
    Ok(())
}

/// Progress of a running cell from its run folder: (done, total) in steps or episodes.
fn cell_progress(layout: &Layout, cell: &Cell) -> (u64, u64) {
    let run = layout.cell_dir(&cell.key).join("run");
    match cell.settings.protocol {
        Protocol::Fair => {
            let step = std::fs::read_to_string(run.join("metrics.csv"))
                .ok()
                .and_then(|text| text.lines().last().and_then(|l| l.split(',').next()).and_then(|v| v.parse().ok()))
                .unwrap_or(0);
            (step, cell.settings.steps)
        }
        Protocol::Interleaved => {
            let episodes = std::fs::read_to_string(run.join("evaluations.csv")).map_or(0, |text| text.lines().count().saturating_sub(1) as u64);
            (episodes, cell.settings.episodes)
        }
    }
}

/// `--jobs`, or one cell per core.
pub fn jobs_or_cores(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

pub fn run(layout: &Layout, cells: &[Cell], jobs: usize, pack: super::PackSize, args: &ChildArgs, printer: &Printer) -> Result<Outcome> {
    crate::interrupt::install();
    let split = super::partition(layout, cells)?;
    let mut outcome = Outcome { already_done: split.done, elsewhere: split.running.len(), ..Outcome::default() };
    let pending = split.to_run;
    let mut envs: Vec<String> = pending.iter().map(|&i| cells[i].env.clone()).collect();
    envs.sort();
    envs.dedup();
    let packs = super::packs(cells, &pending, pack);
    // The models each pack reads (its seeds share them; the union is safe all the same).
    let needs: Vec<Vec<String>> = packs
        .iter()
        .map(|members| {
            let mut names: Vec<String> = members.iter().flat_map(|&i| layout.model_names(&cells[i])).collect();
            names.sort();
            names.dedup();
            names
        })
        .collect();
    let mut models: Vec<(String, String)> = Vec::new();
    for (members, names) in packs.iter().zip(&needs) {
        for name in names {
            if !models.iter().any(|(_, n)| n == name) {
                models.push((cells[members[0]].env.clone(), name.clone()));
            }
        }
    }
    let mut built = Built { data: envs.iter().map(|e| (e.clone(), None)).collect(), models: models.iter().map(|(_, n)| (n.clone(), None)).collect() };
    let mut queue: VecDeque<(Task, Vec<String>)> = envs
        .iter()
        .map(|env| (Task::Data(env.clone()), Vec::new()))
        .chain(models.into_iter().map(|(env, name)| (Task::Model { env, name }, Vec::new())))
        .chain(packs.into_iter().map(Task::Cells).zip(needs))
        .collect();

    let multi = MultiProgress::with_draw_target(if printer.verbosity == Verbosity::Quiet { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr() });
    let total = multi.add(ProgressBar::new(cells.len() as u64));
    total.set_style(ProgressStyle::with_template("{prefix:>16} [{bar:30}] {pos}/{len} cells, {elapsed} elapsed, eta {eta}").expect("a valid template").progress_chars("=> "));
    total.set_prefix("sweep");
    total.set_position(outcome.already_done as u64);
    total.reset_eta();
    let cell_style = ProgressStyle::with_template("{prefix:>16} [{bar:30}] {pos}/{len} {msg}").expect("a valid template").progress_chars("=> ");
    let prepare_style = ProgressStyle::with_template("{prefix:>16} {spinner} {msg}, {elapsed}").expect("a valid template");
    let say = |line: String| multi.suspend(|| printer.note(line));
    if outcome.already_done > 0 || outcome.elsewhere > 0 {
        say(format!("{} of {} cells already done, {} running in another process (left to it); {} to run", outcome.already_done, cells.len(), outcome.elsewhere, pending.len()));
    }

    let mut running: Vec<Running> = Vec::new();
    let mut stopping = false;
    let started = Instant::now();
    loop {
        if crate::interrupt::requested() && !stopping {
            stopping = true;
            say(format!("stopping: {} running task(s) checkpoint and exit; rerun the same command to resume", running.len()));
            for task in &running {
                // SAFETY: kill on a child's pid we still own (not yet reaped).
                unsafe { libc::kill(task.child.id() as libc::pid_t, libc::SIGTERM) };
            }
        }
        let mut index = 0;
        while index < running.len() {
            let Some(exit) = running[index].child.try_wait()? else {
                index += 1;
                continue;
            };
            let task = running.swap_remove(index);
            task.bar.finish_and_clear();
            multi.remove(&task.bar);
            let code = exit.code();
            match &task.task {
                Task::Data(step) | Task::Model { name: step, .. } => {
                    let ok = exit.success();
                    let states = if matches!(task.task, Task::Data(_)) { &mut built.data } else { &mut built.models };
                    states.insert(step.clone(), Some(ok));
                    if !ok && code != Some(crate::interrupt::EXIT_INTERRUPTED) && !stopping {
                        say(format!("preparing {step} failed (log: {})", task.log.display()));
                    }
                }
                Task::Cells(members) => {
                    for &i in members {
                        let cell = &cells[i];
                        // A pack that failed may have finished some of its cells.
                        let finished = layout.cell_dir(&cell.key).join("run/final.json").is_file();
                        if finished {
                            outcome.done += 1;
                            total.inc(1);
                            // The cell's own process wrote and checked it; this only shows it.
                            let summary = crate::jobs::records::read::<crate::run::Summary>(&layout.cell_dir(&cell.key).join("run/final.json"), "run summary")
                                .map(|s| match s.final_return {
                                    Some(mean) => format!(": final return {mean:.2}"),
                                    None => format!(": {}", s.outcome()),
                                })
                                .unwrap_or_default();
                            say(format!("done {} ({}){summary}", cell.label(), cell.key));
                        } else if code == Some(crate::interrupt::EXIT_INTERRUPTED) || (stopping && code.is_none()) {
                            outcome.interrupted += 1;
                        } else if exit.success() {
                            // Unfinished after a clean exit: another process had locked it first.
                            outcome.elsewhere += 1;
                            say(format!("left {} ({}) to the process running it", cell.label(), cell.key));
                        } else {
                            say(format!("FAILED {} ({}), exit {}: log {}", cell.label(), cell.key, code.map_or("by signal".to_string(), |c| c.to_string()), task.log.display()));
                            outcome.failed.push((cell.label(), task.log.clone()));
                        }
                    }
                }
            }
        }
        if !stopping {
            while running.len() < jobs.max(1) {
                // The first task whose inputs are built (or could not be: it fails at once).
                let readiness = |(task, needs): &(Task, Vec<String>)| match task {
                    Task::Data(_) => Readiness::Go,
                    Task::Model { env, .. } => built.readiness(env, &[]),
                    Task::Cells(members) => built.readiness(&cells[members[0]].env, needs),
                };
                let Some(position) = queue.iter().position(|entry| readiness(entry) != Readiness::Wait) else { break };
                let entry = queue.remove(position).expect("a found position");
                if let Readiness::Failed(step) = readiness(&entry) {
                    let log = step_log(layout, &step);
                    let what = if built.data.contains_key(&step) { format!("the data of {step}") } else { step };
                    match &entry.0 {
                        Task::Model { name, .. } => {
                            built.models.insert(name.clone(), Some(false));
                        }
                        Task::Cells(members) => {
                            for &i in members {
                                say(format!("FAILED {} ({}): {what} could not be prepared (log {})", cells[i].label(), cells[i].key, log.display()));
                                outcome.failed.push((cells[i].label(), log.clone()));
                            }
                        }
                        Task::Data(_) => unreachable!("data reads nothing built"),
                    }
                    continue;
                }
                let task = entry.0;
                let (extra, log, label) = match &task {
                    Task::Data(env) => (vec!["--prepare".to_string(), env.clone(), "--data-only".to_string()], step_log(layout, env), format!("datasets of {env}")),
                    Task::Model { env, name } => (vec!["--prepare".to_string(), env.clone(), "--model".to_string(), name.clone()], step_log(layout, name), name.clone()),
                    Task::Cells(members) => {
                        let first = &cells[members[0]];
                        let log = layout.cell_dir(&first.key).join("log.txt");
                        for &i in &members[1..] {
                            note_pack(&layout.cell_dir(&cells[i].key).join("log.txt"), &log)?;
                        }
                        let keys = members.iter().map(|&i| cells[i].key.as_str()).collect::<Vec<_>>().join(",");
                        let label = match members.len() {
                            1 => first.label(),
                            n => format!("{} ({n} seeds)", first.label()),
                        };
                        (vec!["--cells".to_string(), keys], log, label)
                    }
                };
                let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
                let child = spawn(args, layout, &extra, &log)?;
                let bar = multi.insert_before(&total, ProgressBar::new(1));
                bar.set_style(if matches!(task, Task::Cells(_)) { cell_style.clone() } else { prepare_style.clone() });
                bar.set_prefix(match &task {
                    Task::Cells(members) => cells[members[0]].key.clone(),
                    _ => "preparing".to_string(),
                });
                bar.set_message(label);
                running.push(Running { task, child, bar, log });
            }
        }
        if running.is_empty() && (stopping || queue.is_empty()) {
            break;
        }
        for task in &running {
            if let Task::Cells(members) = &task.task {
                // A pack's seeds step together: its first cell's progress is the pack's.
                let (position, length) = cell_progress(layout, &cells[members[0]]);
                task.bar.set_length(length.max(1));
                task.bar.set_position(position);
            } else {
                task.bar.tick();
            }
        }
        total.tick();
        std::thread::sleep(Duration::from_millis(200));
    }
    total.finish_and_clear();
    if stopping {
        outcome.interrupted += queue.iter().map(|(task, _)| if let Task::Cells(members) = task { members.len() } else { 0 }).sum::<usize>();
    }
    printer.detail(format!("sweep pool ran for {:.0} s", started.elapsed().as_secs_f64()));
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_waits_for_exactly_what_it_reads() {
        let teacher = "teachers/CartPole-v1/covered-0a1b2c3d".to_string();
        let dynamics = "dynamics/CartPole-v1/reduced-replay-4e5f6a7b".to_string();
        let mut built = Built {
            data: [("CartPole-v1".to_string(), None)].into(),
            models: [(teacher.clone(), None), (dynamics.clone(), None)].into(),
        };
        assert_eq!(built.readiness("CartPole-v1", &[]), Readiness::Wait, "nothing runs before its data");
        built.data.insert("CartPole-v1".to_string(), Some(true));
        // CQL's cells run while the teacher trains; ExID's wait for it.
        assert_eq!(built.readiness("CartPole-v1", &[]), Readiness::Go);
        assert_eq!(built.readiness("CartPole-v1", std::slice::from_ref(&teacher)), Readiness::Wait);
        built.models.insert(teacher.clone(), Some(true));
        assert_eq!(built.readiness("CartPole-v1", std::slice::from_ref(&teacher)), Readiness::Go);
        assert_eq!(built.readiness("CartPole-v1", &[teacher.clone(), dynamics.clone()]), Readiness::Wait);
        built.models.insert(dynamics.clone(), Some(false));
        assert_eq!(built.readiness("CartPole-v1", &[teacher, dynamics.clone()]), Readiness::Failed(dynamics));
        built.data.insert("CartPole-v1".to_string(), Some(false));
        assert_eq!(built.readiness("CartPole-v1", &[]), Readiness::Failed("CartPole-v1".to_string()), "failed data fails everything of the environment");
    }
}

//! The local pool: every pack of cells (cells that differ only in their seed, of a learner that
//! stacks: `super::packs`; any other cell alone) runs as its own `exid sweep SPEC --cells KEYS`
//! process (one interpreter and one libtorch thread each), at most `jobs` at a time, after a
//! preparation process per environment has built the shared datasets and teachers. A pack's
//! output goes to its first cell's log; the other cells' logs name it.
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
    Prepare(String),
    /// A pack of cells (indices), one process.
    Cells(Vec<usize>),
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
    let mut prepared: BTreeMap<String, Option<bool>> = envs.iter().map(|e| (e.clone(), None)).collect();
    let mut queue: VecDeque<Task> = envs.iter().cloned().map(Task::Prepare).chain(super::packs(cells, &pending, pack).into_iter().map(Task::Cells)).collect();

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
                Task::Prepare(env) => {
                    let ok = exit.success();
                    prepared.insert(env.clone(), Some(ok));
                    if !ok && code != Some(crate::interrupt::EXIT_INTERRUPTED) && !stopping {
                        say(format!("preparing {env} failed (log: {})", task.log.display()));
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
                // The first task that can start: a preparation, or a cell whose environment is ready.
                let ready = queue.iter().position(|task| match task {
                    Task::Prepare(_) => true,
                    Task::Cells(members) => prepared.get(&cells[members[0]].env).copied().flatten().is_some(),
                });
                let Some(position) = ready else { break };
                let task = queue.remove(position).expect("a found position");
                let (extra, log, label) = match &task {
                    Task::Prepare(env) => (vec!["--prepare".to_string(), env.clone()], layout.root.join("logs").join(format!("prepare-{env}.log")), format!("datasets and teachers of {env}")),
                    Task::Cells(members) => {
                        let first = &cells[members[0]];
                        if prepared.get(&first.env).copied().flatten() == Some(false) {
                            let log = layout.root.join("logs").join(format!("prepare-{}.log", first.env));
                            for &i in members {
                                say(format!("FAILED {} ({}): its data could not be prepared (log {})", cells[i].label(), cells[i].key, log.display()));
                                outcome.failed.push((cells[i].label(), log.clone()));
                            }
                            continue;
                        }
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
                bar.set_style(if matches!(task, Task::Prepare(_)) { prepare_style.clone() } else { cell_style.clone() });
                bar.set_prefix(match &task {
                    Task::Prepare(_) => "preparing".to_string(),
                    Task::Cells(members) => cells[members[0]].key.clone(),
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
        outcome.interrupted += queue.iter().map(|task| if let Task::Cells(members) = task { members.len() } else { 0 }).sum::<usize>();
    }
    printer.detail(format!("sweep pool ran for {:.0} s", started.elapsed().as_secs_f64()));
    Ok(outcome)
}

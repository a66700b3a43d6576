//! `exid sweep`: run a sweep spec's cells on a local process pool, list them, show where they
//! stand, or run exactly one (for any job scheduler).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::envs::Registry;
use crate::printer::Printer;
use crate::sweep::{self, Layout, Status, Sweep};

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// The sweep spec (TOML; see suites/ for examples).
    pub spec: PathBuf,
    /// The sweep folder: shared datasets, teachers and dynamics models, one folder per cell.
    #[arg(long)]
    pub out: PathBuf,
    /// Cells running at once, each its own process with one libtorch thread (default: the cores).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub jobs: Option<u64>,
    /// Only cells whose FIELD is VALUE (fields: env, dataset, algo, protocol, seed); repeat a
    /// field for several values, combine fields to narrow.
    #[arg(long, value_name = "FIELD=VALUE")]
    pub only: Vec<String>,
    /// Print the cells (key, status, labels) and run nothing.
    #[arg(long, conflicts_with_all = ["status", "cell"])]
    pub list: bool,
    /// Print how many cells are done, running, failed and pending (with failed cells' logs).
    #[arg(long, conflicts_with = "cell")]
    pub status: bool,
    /// Run exactly this cell in this process (as a scheduler's task would), into the same layout.
    #[arg(long, value_name = "KEY", conflicts_with = "cells")]
    pub cell: Option<String>,
    /// Run exactly these cells in this process, as one pack where they stack (what the pool and
    /// a Slurm task run for a pack).
    #[arg(long, value_name = "KEY,KEY", value_delimiter = ',', conflicts_with_all = ["list", "status"])]
    pub cells: Vec<String>,
    /// Seeds per process: cells that differ only in their seed, of a learner that stacks (every
    /// discrete one, sac, cql-sac, td3-bc, a2pr, scq, cped, exid-sac, mopo) under the fair protocol, train as one stacked pack, each cell ending bit for bit as
    /// alone: `auto` (every seed of such a group at once), `off`, or at most N seeds.
    #[arg(long, default_value = "auto", value_name = "auto|off|N")]
    pub pack: sweep::PackSize,
    /// Where the cells run: `local` (a process pool on this machine) or `slurm` (write a job-array
    /// script into DIR/slurm/, one task per pack of unfinished cells; with --submit, submit it).
    #[arg(long, value_enum, default_value = "local")]
    pub launcher: Launcher,
    /// Slurm: the partition (default: the cluster's default partition).
    #[arg(long, help_heading = "Slurm (--launcher slurm)")]
    pub partition: Option<String>,
    /// Slurm: the time limit of each task (`MM`, `HH:MM:SS`, `D-HH:MM`); cells that run past it
    /// checkpoint shortly before and requeue themselves.
    #[arg(long, help_heading = "Slurm (--launcher slurm)")]
    pub time: Option<String>,
    /// Slurm: CPUs per task (also exid's libtorch threads in the task).
    #[arg(long, default_value_t = 1, help_heading = "Slurm (--launcher slurm)")]
    pub cpus_per_task: u32,
    /// Slurm: memory per task (`4G`; default: the partition's).
    #[arg(long, help_heading = "Slurm (--launcher slurm)")]
    pub mem: Option<String>,
    /// Slurm: at most this many tasks running at once.
    #[arg(long, help_heading = "Slurm (--launcher slurm)")]
    pub max_parallel: Option<usize>,
    /// Slurm: seconds before the time limit at which a task is told (SIGUSR1) to checkpoint.
    #[arg(long, default_value_t = 120, help_heading = "Slurm (--launcher slurm)")]
    pub signal_before: u32,
    /// Slurm: submit the scripts (preparation first, then the cells after it) and print the job ids.
    #[arg(long, help_heading = "Slurm (--launcher slurm)")]
    pub submit: bool,
    /// Build the datasets, teachers and dynamics models of this environment's cells, then exit
    /// (a Slurm preparation task); with --model, only that model (the pool's steps after the data).
    #[arg(long, value_name = "ENV", hide = true)]
    pub prepare: Option<String>,
    /// With --prepare: build only this model of the environment (its folder under the sweep).
    #[arg(long, value_name = "NAME", hide = true, requires = "prepare")]
    pub model: Option<String>,
    /// With --prepare: build only the environment's data (datasets, behaviour evaluations).
    #[arg(long, hide = true, requires = "prepare", conflicts_with = "model")]
    pub data_only: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Launcher {
    Local,
    Slurm,
}

pub fn run(args: SweepArgs, printer: &Printer) -> Result<()> {
    let slurm_only = args.partition.is_some() || args.time.is_some() || args.mem.is_some() || args.max_parallel.is_some() || args.submit || args.cpus_per_task != 1 || args.signal_before != 120;
    if slurm_only && args.launcher != Launcher::Slurm {
        return Err(crate::input_error!("--partition, --time, --cpus-per-task, --mem, --max-parallel, --signal-before and --submit are options of --launcher slurm"));
    }
    let registry = Registry::load_default()?;
    let spec_path = args.spec.canonicalize().map_err(|e| crate::input_error!("{}: cannot read the sweep spec: {e}", args.spec.display()))?;
    let sweep = Sweep::load(&spec_path, &registry)?;
    let cells = sweep::spec::filter(sweep.cells.clone(), &args.only)?;
    if cells.is_empty() {
        return Err(crate::input_error!("no cell of {} matches --only {}", args.spec.display(), args.only.join(" --only ")));
    }
    let layout = if args.list || args.status { Layout::existing(&args.out)? } else { Layout::create(&args.out)? };

    // `--cell KEY` is a pack of one.
    let keys: Vec<&String> = args.cell.iter().chain(&args.cells).collect();
    if !keys.is_empty() {
        // From the start: a stop signal that arrives while the data loads is honoured at the
        // first safe point of training instead of killing the process.
        crate::interrupt::install();
        let members = keys.iter().map(|key| sweep.cell(key)).collect::<Result<Vec<_>>>()?;
        for (cell, summary) in members.iter().zip(sweep::run_cells(&layout, &members, &registry, printer)?) {
            // A cell left to another process was noted as such.
            if let Some(summary) = summary {
                printer.result(format!("{} ({}): {}", cell.label(), cell.key, summary.outcome()));
            }
        }
        return Ok(());
    }
    if let Some(env) = &args.prepare {
        let of_env: Vec<&sweep::Cell> = cells.iter().filter(|c| &c.env == env).collect();
        if of_env.is_empty() {
            return Err(crate::input_error!("no cell of {} is for environment '{env}'", args.spec.display()));
        }
        return match (&args.model, args.data_only) {
            (Some(name), _) => sweep::prepare_model(&layout, &of_env, name, printer),
            (None, true) => sweep::prepare_data(&layout, env, &of_env, &registry, printer),
            (None, false) => sweep::prepare(&layout, &of_env, &registry, printer),
        };
    }
    if args.list || args.status {
        let mut counts = std::collections::BTreeMap::new();
        let mut failed = Vec::new();
        for cell in &cells {
            let status = sweep::status(&layout, cell)?;
            *counts.entry(status.name()).or_insert(0usize) += 1;
            if args.list {
                let extra = match &status {
                    Status::Pending(Some(step)) => format!(" (checkpoint at {step})"),
                    _ => String::new(),
                };
                printer.result(format!("{}  {:<11}  {}{extra}", cell.key, status.name(), cell.label()));
            }
            if let Status::Failed(log) = status {
                failed.push((cell.label(), log));
            }
        }
        if args.status {
            let order = ["done", "running", "failed", "interrupted", "pending"];
            let line: Vec<String> = order.iter().map(|name| format!("{} {name}", counts.get(name).copied().unwrap_or(0))).collect();
            printer.result(format!("{} cells: {}", cells.len(), line.join(", ")));
            for (label, log) in failed {
                printer.result(format!("failed: {label}: {}", log.display()));
            }
        }
        return Ok(());
    }

    if args.launcher == Launcher::Slurm {
        return slurm(&args, &spec_path, &layout, &cells, printer);
    }
    let outcome = pool(&spec_path, &layout, &cells, args.jobs.map(|j| j as usize), args.pack, &args.only, printer)?;
    conclude(&outcome, cells.len(), printer)
}

fn slurm(args: &SweepArgs, spec_path: &std::path::Path, layout: &Layout, cells: &[sweep::Cell], printer: &Printer) -> Result<()> {
    let split = sweep::partition(layout, cells)?;
    for &index in &split.running {
        printer.note(format!("left out {} ({}): running now", cells[index].label(), cells[index].key));
    }
    let done = split.done;
    let options = sweep::slurm::Options {
        partition: args.partition.clone(),
        time: args.time.clone(),
        cpus_per_task: args.cpus_per_task,
        mem: args.mem.clone(),
        max_parallel: args.max_parallel,
        signal_before: args.signal_before,
    };
    let scripts = sweep::slurm::write(layout, spec_path, &args.only, cells, &split.to_run, args.pack, &options)?;
    let arrays = match scripts.arrays.len() {
        1 => String::new(),
        n => format!(" in {n} job arrays of at most MaxArraySize = {}", scripts.arrays[0].1),
    };
    printer.result(format!(
        "{} of {} cells to run ({done} done): wrote {} ({} tasks{arrays}) and {} ({} environments)",
        scripts.cell_count,
        cells.len(),
        scripts.cells.display(),
        scripts.tasks,
        scripts.prepare.display(),
        scripts.envs
    ));
    if args.submit {
        let (prepare, arrays) = sweep::slurm::submit(&scripts)?;
        let noun = if arrays.len() == 1 { "array" } else { "arrays" };
        let order = if scripts.chained() { ", one after another" } else { "" };
        printer.result(format!(
            "submitted: preparation job {prepare}, cells job {noun} {} (after {prepare}{order}); `exid sweep {} --out {} --status` follows it",
            arrays.join(", "),
            crate::paths::shown(spec_path),
            layout.root.display()
        ));
    } else {
        printer.result(format!("submit with: {}", scripts.submit_commands()));
    }
    Ok(())
}

/// Run `cells` of the spec at `spec_path` on the local pool.
pub fn pool(spec_path: &std::path::Path, layout: &Layout, cells: &[sweep::Cell], jobs: Option<usize>, pack: sweep::PackSize, only: &[String], printer: &Printer) -> Result<sweep::pool::Outcome> {
    let jobs = sweep::pool::jobs_or_cores(jobs);
    printer.note(format!("{}: {} cells, {} at a time, in {}", crate::paths::shown(spec_path), cells.len(), jobs, layout.root.display()));
    sweep::pool::run(layout, cells, jobs, pack, &sweep::pool::ChildArgs { spec: spec_path, only }, printer)
}

/// Print the outcome; an error (exit 75 or 1) when cells are unfinished or failed.
pub fn conclude(outcome: &sweep::pool::Outcome, total: usize, printer: &Printer) -> Result<()> {
    let finished = outcome.already_done + outcome.done;
    printer.result(format!(
        "{finished} of {total} cells done ({} now, {} before){}{}",
        outcome.done,
        outcome.already_done,
        if outcome.failed.is_empty() { String::new() } else { format!(", {} failed", outcome.failed.len()) },
        if outcome.interrupted > 0 { format!(", {} not finished (rerun the same command to resume)", outcome.interrupted) } else { String::new() },
    ));
    if outcome.elsewhere > 0 {
        printer.result(format!("{} cells were running in another process and were left to it (`--status` follows them)", outcome.elsewhere));
    }
    for (label, log) in &outcome.failed {
        printer.result(format!("failed: {label}: {}", log.display()));
    }
    if outcome.interrupted > 0 {
        return Err(anyhow::Error::new(crate::interrupt::Interrupted(format!("the sweep stopped; {} cells resume when the same command runs again", outcome.interrupted))));
    }
    if !outcome.failed.is_empty() {
        anyhow::bail!("{} of {total} cells failed (their logs are listed above)", outcome.failed.len());
    }
    Ok(())
}

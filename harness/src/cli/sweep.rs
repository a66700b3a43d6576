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
    /// The sweep folder: shared datasets and teachers, one folder per cell.
    #[arg(long)]
    pub out: PathBuf,
    /// Cells running at once, each its own process with one libtorch thread (default: the cores).
    #[arg(long)]
    pub jobs: Option<usize>,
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
    #[arg(long, value_name = "KEY")]
    pub cell: Option<String>,
    /// Build the datasets and teachers of this environment's cells, then exit (the pool's first step).
    #[arg(long, value_name = "ENV", hide = true)]
    pub prepare: Option<String>,
}

pub fn run(args: SweepArgs, printer: &Printer) -> Result<()> {
    let registry = Registry::load_default()?;
    let spec_path = args.spec.canonicalize().map_err(|e| crate::input_error!("{}: cannot read the sweep spec: {e}", args.spec.display()))?;
    let sweep = Sweep::load(&spec_path, &registry)?;
    let cells = sweep::spec::filter(sweep.cells.clone(), &args.only)?;
    if cells.is_empty() {
        return Err(crate::input_error!("no cell of {} matches --only {}", args.spec.display(), args.only.join(" --only ")));
    }
    let layout = Layout::create(&args.out)?;

    if let Some(key) = &args.cell {
        let cell = sweep.cell(key)?;
        let summary = sweep::run_cell(&layout, cell, &registry, printer)?;
        printer.result(format!("{} ({}): final return {:.2} ± {:.2}", cell.label(), cell.key, summary.final_return, summary.final_std));
        return Ok(());
    }
    if let Some(env) = &args.prepare {
        let of_env: Vec<&sweep::Cell> = cells.iter().filter(|c| &c.env == env).collect();
        if of_env.is_empty() {
            return Err(crate::input_error!("no cell of {} is for environment '{env}'", args.spec.display()));
        }
        return sweep::prepare(&layout, &of_env, &registry, printer);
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

    let outcome = pool(&spec_path, &layout, &cells, args.jobs, &args.only, printer)?;
    conclude(&outcome, cells.len(), printer)
}

/// Run `cells` of the spec at `spec_path` on the local pool.
pub fn pool(spec_path: &std::path::Path, layout: &Layout, cells: &[sweep::Cell], jobs: Option<usize>, only: &[String], printer: &Printer) -> Result<sweep::pool::Outcome> {
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    printer.note(format!("{}: {} cells, {} at a time, in {}", crate::paths::shown(spec_path), cells.len(), jobs, layout.root.display()));
    sweep::pool::run(layout, cells, jobs, &sweep::pool::ChildArgs { spec: spec_path, only }, printer)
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

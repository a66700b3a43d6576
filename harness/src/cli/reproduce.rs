//! `exid reproduce`: the whole comparison in one command. Runs a shipped suite (suites/*.toml)
//! as a sweep — datasets, reductions, teachers, training, evaluation — and reports it into
//! results/SUITE/. Rerunning reuses every finished cell and resumes interrupted ones.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::{Args, ValueEnum};

use crate::envs::Registry;
use crate::printer::Printer;
use crate::sweep::{self, Layout, Sweep};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Suite {
    /// CartPole, MountainCar, LunarLander; one reduced dataset each; ExID (default and paper
    /// form), CQL, BCQ, BC, CQL+DK; 3 seeds; reduced budgets (45 cells: 25 minutes on 2 fast
    /// cores, about an hour on slow ones).
    Quick,
    /// Every discrete environment × expert/replay/noisy (reduced) × every discrete algorithm ×
    /// 5 seeds under the fair protocol, plus the authors' protocol for ExID and CQL (many hours
    /// on 2 cores: use --only to run a part, or a cluster).
    Paper,
    /// simglucose and Sales Promotion (SAC, CQL-SAC, TD3+BC, A2PR, SCQ, CPED, continuous ExID,
    /// MOPO's tuning grid) and discrete MOPO on CartPole; 3 seeds, 168 cells (more than a day
    /// on 2 cores: use --only, e.g. --only env=simglucose-adult001-v0).
    Continuous,
    /// ExID's loss forms × protocols × pause with CQL on every discrete environment, λ × warm
    /// start on CartPole and LunarLander, and the gate kept on (L_r after the warm start too) on
    /// every discrete environment; 5 seeds, 565 cells (days on 2 cores: use --only).
    Ablation,
    /// Do the discrete learners learn? DQN, BC, BCQ, CQL (α 0.1 and 1), CRR, BVE and MCE on
    /// full CartPole data of two behaviour runs, replay and expert; 3 seeds (96 cells).
    Learners,
}

impl Suite {
    fn name(self) -> &'static str {
        match self {
            Suite::Quick => "quick",
            Suite::Paper => "paper",
            Suite::Continuous => "continuous",
            Suite::Ablation => "ablation",
            Suite::Learners => "learners",
        }
    }
}

#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// The suite to run.
    #[arg(long, value_enum, default_value = "quick")]
    pub suite: Suite,
    /// Cells running at once (default: the cores).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub jobs: Option<u64>,
    /// Seeds per process, as `exid sweep --pack` (auto, off or N); changes no result.
    #[arg(long, default_value = "auto", value_name = "auto|off|N")]
    pub pack: sweep::PackSize,
    /// Only cells whose FIELD is VALUE (env, dataset, algo, protocol, seed), as `exid sweep --only`.
    #[arg(long, value_name = "FIELD=VALUE")]
    pub only: Vec<String>,
    /// The sweep folder (default: work/suites/SUITE).
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// The report folder (default: results/SUITE).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: ReproduceArgs, printer: &Printer) -> Result<()> {
    let started = Instant::now();
    let root = crate::paths::project_root();
    let spec_path = root.join("suites").join(format!("{}.toml", args.suite.name()));
    let registry = Registry::load_default()?;
    let suite = Sweep::load(&spec_path, &registry)?;
    let cells = sweep::spec::filter(suite.cells.clone(), &args.only)?;
    if cells.is_empty() {
        return Err(crate::input_error!("no cell of {} matches --only {}", spec_path.display(), args.only.join(" --only ")));
    }
    let layout = Layout::create(&args.work.unwrap_or_else(|| root.join("work/suites").join(args.suite.name())))?;
    let out = args.out.unwrap_or_else(|| root.join("results").join(args.suite.name()));
    let outcome = super::sweep::pool(&spec_path, &layout, &cells, args.jobs.map(|j| j as usize), args.pack, &args.only, printer)?;
    let seconds = started.elapsed().as_secs_f64();
    // Report what finished even when some cells failed or were stopped; then say so.
    let jobs = sweep::pool::jobs_or_cores(args.jobs.map(|j| j as usize));
    let scope = if args.only.is_empty() { format!("all {} cells", cells.len()) } else { format!("{} cells selected by --only {}", cells.len(), args.only.join(" --only ")) };
    let extra = format!(
        "## This reproduction\n\n- suite `{}` (`{}`): {}\n- scope: {scope}; {} run by this invocation, {} reused from earlier ones{}\n- wall time of this invocation: {:.0} s ({:.1} min) with {jobs} parallel cells: the training and evaluation of the cells it ran, and the datasets and teachers it built (those already on disk are reused)\n\n",
        args.suite.name(),
        crate::paths::shown(&spec_path),
        suite.description,
        outcome.done,
        outcome.already_done,
        if outcome.failed.is_empty() && outcome.interrupted == 0 { String::new() } else { format!("; {} failed, {} unfinished (left out of the tables)", outcome.failed.len(), outcome.interrupted) },
        seconds,
        seconds / 60.0,
    );
    if outcome.done + outcome.already_done > 0 {
        let keys: std::collections::BTreeSet<String> = cells.iter().map(|c| c.key.clone()).collect();
        crate::report::write(std::slice::from_ref(&layout.root), &out, Some(&keys), "", &extra, printer)?;
        printer.result(format!("wrote {} ({:.1} min)", out.join("report.md").display(), seconds / 60.0));
    }
    super::sweep::conclude(&outcome, cells.len(), printer)
}

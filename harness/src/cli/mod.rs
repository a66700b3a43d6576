//! The `exid` command line: clap types whose doc comments are the help, one module per verb.

mod bench;
pub mod data;
mod datasets;
pub mod dynamics;
mod envs;
mod eval;
mod rules;
mod report;
mod reproduce;
mod runs;
mod sweep;
pub mod teacher;
pub mod train;

use clap::{Parser, Subcommand};

use crate::printer::Printer;

/// exid: offline reinforcement learning with domain knowledge.
///
/// Exit codes: 0 success; 1 the run failed (an environment raised, a check found a difference);
/// 2 invalid input (usage, an unknown name, a malformed file, a value out of range); 70 an
/// internal error (a bug in exid); 75 stopped by a signal after checkpointing (the same command
/// resumes). EXID_NUMERICS=native lets libtorch, MKL and numpy pick this CPU's fastest kernels
/// (results then reproduce on this CPU only; the default pins them for the same bits on other
/// x86-64 CPUs with AVX2).
#[derive(Debug, Parser)]
#[command(name = "exid", bin_name = "exid", version, propagate_version = true, max_term_width = 100)]
pub struct Cli {
    /// libtorch intra-op threads for this process (one by default: parallelism comes from
    /// running several processes, which is faster on small networks and shared cores).
    #[arg(long, global = true, default_value_t = 1, env = "EXID_THREADS", value_parser = clap::value_parser!(i32).range(1..=256))]
    pub threads: i32,
    /// Print only results and errors.
    #[arg(long, short, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
    /// Print details (and Python tracebacks of environment errors).
    #[arg(long, short, global = true)]
    pub verbose: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// List, inspect and check the registered environments.
    #[command(subcommand)]
    Envs(envs::EnvsCommand),
    /// Make offline datasets from behaviour policies (replay, expert, noisy, random, mixed).
    Collect(data::CollectArgs),
    /// Omit states and limit data by an omission spec file, writing a new dataset.
    Reduce(data::ReduceArgs),
    /// Make (or check) every shipped dataset: all kinds of one behaviour run, then the registry's
    /// omission specs; manifests, kept-vs-omitted plots and summaries into results/datasets/.
    Datasets(datasets::DatasetsArgs),
    /// Inspect, verify, plot, export and import datasets.
    #[command(subcommand)]
    Data(data::DataCommand),
    /// Check rule files (domain knowledge) against an environment.
    #[command(subcommand)]
    Rules(rules::RulesCommand),
    /// Train the ExID teacher: behaviour cloning of a rule file on a dataset's states.
    Teacher(teacher::TeacherArgs),
    /// Train MOPO's dynamics ensemble on a dataset (shared by every MOPO seed on it).
    Dynamics(dynamics::DynamicsArgs),
    /// Train a learner (dqn, bc, cql, bcq, qr-dqn, rem, crr, bve, mce, exid; sac, cql-sac, td3-bc,
    /// a2pr, scq, cped, exid-sac; mopo) on a dataset, in a run folder;
    /// running it again on the same folder resumes from the checkpoint.
    Train(train::TrainArgs),
    /// Run a sweep spec's grid of cells (env × dataset × algorithm × protocol × seed) on a local
    /// process pool; finished cells are skipped, interrupted ones resume.
    Sweep(sweep::SweepArgs),
    /// Tables (Markdown, CSV, JSON) and figures (PNG, SVG) of a sweep folder: returns per
    /// environment × dataset × algorithm, IQM with bootstrap CIs, ExID's improvement, profiles.
    Report(report::ReportArgs),
    /// Regenerate the whole comparison: a shipped suite (quick or paper) run as a sweep and
    /// reported into results/SUITE/ (the README's main command).
    Reproduce(reproduce::ReproduceArgs),
    /// Summarise finished runs.
    #[command(subcommand)]
    Runs(runs::RunsCommand),
    /// Evaluate a policy in an environment: a rule file (`--policy rules:FILE`) or a trained run
    /// (`--run RUN`, optionally `--with-rules FILE` for the "+DK" ensemble).
    Eval(eval::EvalArgs),
    /// Benchmarks, side by side with a reference on the same machine; reports go to results/.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// The two features and the output file of a state plot.
#[derive(Debug, clap::Args)]
pub struct Axes {
    /// Feature on the horizontal axis.
    #[arg(long)]
    pub x: String,
    /// Feature on the vertical axis.
    #[arg(long)]
    pub y: String,
    /// The PNG to write.
    #[arg(long)]
    pub out: std::path::PathBuf,
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    let printer = Printer::new(cli.quiet, cli.verbose);
    tch::set_num_threads(cli.threads);
    tch::set_num_interop_threads(1);
    match cli.command {
        Command::Envs(command) => envs::run(command, &printer),
        Command::Collect(args) => data::collect(args, &printer),
        Command::Reduce(args) => data::reduce(args, &printer),
        Command::Datasets(args) => datasets::run(args, &printer),
        Command::Data(command) => data::run(command, &printer),
        Command::Rules(command) => rules::run(command, &printer),
        Command::Eval(args) => eval::run(args, &printer),
        Command::Teacher(args) => teacher::run(args, &printer),
        Command::Dynamics(args) => dynamics::run(args, &printer),
        Command::Train(args) => train::run(args, &printer),
        Command::Runs(command) => runs::run(command, &printer),
        Command::Sweep(args) => sweep::run(args, &printer),
        Command::Report(args) => report::run(args, &printer),
        Command::Reproduce(args) => reproduce::run(args, &printer),
        Command::Bench(command) => bench::run(command, cli.threads, &printer),
    }
}

//! `exid bench`: benchmarks that run exid and a reference side by side and write `results/`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use crate::algos::Algo;
use crate::bench::{bridge, learners};
use crate::envs::Registry;
use crate::fsio::write_atomic;
use crate::printer::Printer;
use crate::provenance::Provenance;

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Time and memory of `exid reduce` on a dataset, beside numpy doing the same selection;
    /// writes reduce.md and reduce.json.
    Reduce {
        /// The dataset to reduce (100k transitions for the goal's figure).
        #[arg(long)]
        dataset: PathBuf,
        /// The omission spec (its predicate a single comparison, for the numpy reference).
        #[arg(long)]
        spec: PathBuf,
        /// Runs per side.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Folder for the report.
        #[arg(long, default_value = "results")]
        out: PathBuf,
    },
    /// Rule evaluation speed: batched tensor ops versus the per-state interpreter, on the same
    /// random states; writes rules-bench.md and rules-bench.json.
    Rules {
        /// The rule file (default: the CartPole teacher tree).
        #[arg(long)]
        rules: Option<PathBuf>,
        /// Its environment.
        #[arg(long, default_value = "CartPole-v1")]
        env: String,
        /// States per run.
        #[arg(long, default_value_t = 1_000_000)]
        states: usize,
        /// Runs per side.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Folder for the report.
        #[arg(long, default_value = "results")]
        out: PathBuf,
    },
    /// Gradient updates per second of exid's learners beside the same updates written in PyTorch
    /// from Python (checked to compute the same statistics), the authors' per-sample CQL and ExID,
    /// and d3rlpy's DiscreteCQL and DiscreteBCQ; with the environment bridge and, with --suite, a
    /// reproduction suite's wall time and memory. Writes bench.md and bench.json. `scripts/bench`
    /// prepares the data, the teacher and the benchmark's Python, then runs this.
    Learners {
        /// Reduced CartPole-v1 data (the reference writes the CartPole coverage rule).
        #[arg(long)]
        dataset: PathBuf,
        /// ExID's teacher folder (made by `exid teacher`).
        #[arg(long)]
        teacher: PathBuf,
        /// ExID's coverage rules (default: the teacher's own).
        #[arg(long)]
        rules: Option<PathBuf>,
        /// Continuous-action data for the continuous learners (sac, cql-sac, td3-bc, scq, a2pr, cped).
        #[arg(long)]
        continuous_dataset: Option<PathBuf>,
        /// Algorithms to time (the continuous ones need --continuous-dataset).
        #[arg(long, value_enum, value_delimiter = ',', default_value = "dqn,cql,bcq,qr-dqn,rem,exid,crr,bve,mce,sac,cql-sac,td3-bc,scq,a2pr,cped")]
        algos: Vec<Algo>,
        #[command(flatten)]
        timing: Timing,
        /// Seed of the first repeat (repeat r uses seed + r).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The benchmark's Python, with torch 2.13.0 and d3rlpy 2.8.1 (default: .bench-venv).
        #[arg(long)]
        python: Option<PathBuf>,
        /// Steps per bridge run (0 leaves the bridge out).
        #[arg(long, default_value_t = 50_000)]
        bridge_steps: usize,
        /// Also time packs of these sizes (`exid bench pack`'s tables: K seeds of each algorithm
        /// timed here as one stacked learner beside K single learners, and their evaluations).
        #[arg(long, value_delimiter = ',')]
        packs: Vec<usize>,
        /// Also time this reproduction suite from an empty folder (`quick`), with `--pack off`
        /// and packed, one after the other.
        #[arg(long)]
        suite: Option<String>,
        /// Cells at once for --suite (default: the cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Folder for the report.
        #[arg(long, default_value = "results")]
        out: PathBuf,
    },
    /// Per-seed updates per second of K seeds trained as one stacked pack beside the same seeds
    /// as single learners, alternated, and their evaluations side by side beside in turn; writes
    /// pack-bench.md and pack-bench.json.
    Pack {
        /// Discrete-action data for the discrete learners (CartPole-v1's reduced replay data for
        /// the published figures).
        #[arg(long)]
        dataset: Option<PathBuf>,
        /// Continuous-action data for the continuous learners (Sales Promotion's expert data in
        /// `scripts/bench`).
        #[arg(long)]
        continuous_dataset: Option<PathBuf>,
        /// Algorithms that stack (by default every discrete one but ExID, which needs --teacher;
        /// sac, cql-sac, td3-bc, a2pr, scq, cped and exid-sac need --continuous-dataset).
        #[arg(long, value_enum, value_delimiter = ',', default_value = "dqn,bc,cql,bcq,qr-dqn,rem,crr,bve,mce")]
        algos: Vec<Algo>,
        /// ExID's teacher folder (made by `exid teacher` from --dataset's environment), to bench `exid`.
        #[arg(long)]
        teacher: Option<PathBuf>,
        /// ExID-SAC's teacher folder (from --continuous-dataset's environment), to bench `exid-sac`.
        #[arg(long)]
        continuous_teacher: Option<PathBuf>,
        /// Seeds per pack (K).
        #[arg(long, value_delimiter = ',', default_value = "1,2,5,10")]
        packs: Vec<usize>,
        /// Episodes per seed of the evaluation benchmark (the first algorithm's greedy policies,
        /// in turn and side by side); 0 leaves it out.
        #[arg(long, default_value_t = 20)]
        eval_episodes: usize,
        #[command(flatten)]
        timing: Timing,
        /// Folder for the report.
        #[arg(long, default_value = "results")]
        out: PathBuf,
    },
    /// What the portable numerical path (kernels pinned for the same bits on other CPUs) costs
    /// beside the libraries' own kernels (EXID_NUMERICS=native): a collection and a CQL training
    /// run under each, alternated; writes numerics.md and numerics.json.
    Numerics {
        /// Transitions collected (online DQN on CartPole).
        #[arg(long, default_value_t = 5_000)]
        collect_steps: u64,
        /// CQL gradient steps on them.
        #[arg(long, default_value_t = 5_000)]
        train_steps: u64,
        /// Runs per path (medians are reported).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Folder for the report.
        #[arg(long, default_value = "results")]
        out: PathBuf,
    },
    /// Cost of the pyo3 bridge per environment step: the same random-policy loop from Rust and in
    /// plain Python, alternated; writes bridge.md and bridge.json.
    Bridge {
        /// Environments to measure (uniform random actions, discrete or continuous).
        #[arg(long, value_delimiter = ',', default_value = "CartPole-v1,LunarLander-v3,salespromotion-v0")]
        envs: Vec<String>,
        /// Steps per run.
        #[arg(long, default_value_t = 50_000)]
        steps: usize,
        /// Runs per side (medians are reported).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Seed of the first run (run r uses seed + r).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Folder for the report.
        #[arg(long, default_value = "results")]
        out: PathBuf,
    },
}

/// How the learner benchmarks time each setting.
#[derive(Debug, clap::Args)]
pub struct Timing {
    /// Batch sizes.
    #[arg(long, value_delimiter = ',', default_value = "32,256")]
    batches: Vec<i64>,
    /// Measurements per side and setting (medians are reported).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Seconds each measurement runs at least.
    #[arg(long, default_value_t = 1.5)]
    seconds: f64,
}

impl Timing {
    fn checked(self) -> Result<Timing> {
        if !(self.seconds > 0.0) || self.repeats == 0 || self.batches.iter().any(|&b| b < 1) {
            return Err(crate::input_error!("--seconds must be positive, and --repeats and every --batches size at least 1"));
        }
        Ok(self)
    }
}

/// `--packs`: every pack size at least 1, checked before anything is timed.
fn packs_checked(packs: &[usize]) -> Result<()> {
    if packs.iter().any(|&k| k < 1) {
        return Err(crate::input_error!("every --packs size must be at least 1"));
    }
    Ok(())
}

pub fn run(command: BenchCommand, threads: i32, printer: &Printer) -> Result<()> {
    match command {
        BenchCommand::Reduce { dataset, spec, repeats, out } => {
            if repeats == 0 {
                return Err(crate::input_error!("--repeats must be at least 1"));
            }
            let registry = Registry::load_default()?;
            let spec = crate::data::omission::OmissionSpec::load(&spec, |env| Ok(registry.get(env)?.features.clone()))?;
            let scratch = tempfile::tempdir()?;
            let bench = crate::bench::reduce::run(&dataset, &spec, repeats, scratch.path())?;
            let provenance = Provenance::collect();
            let report = crate::bench::reduce::markdown(&bench, &provenance);
            write_atomic(&out.join("reduce.md"), report.as_bytes())?;
            let json = serde_json::json!({ "result": bench, "provenance": provenance });
            write_atomic(&out.join("reduce.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
            printer.result(report.trim_end());
            Ok(())
        }
        BenchCommand::Rules { rules, env, states, repeats, out } => {
            let registry = Registry::load_default()?;
            let spec = registry.get(&env)?;
            let file = rules.unwrap_or_else(|| spec.family_dir.join("rules/cartpole-teacher.rules"));
            let rule_set = crate::knowledge::RuleSet::load(&file, spec)?;
            if states == 0 || repeats == 0 {
                return Err(crate::input_error!("--states and --repeats must be at least 1"));
            }
            let bench = crate::bench::rules::run(&rule_set, states, repeats, 0)?;
            let provenance = Provenance::collect();
            let report = crate::bench::rules::markdown(&bench, threads, &provenance);
            write_atomic(&out.join("rules-bench.md"), report.as_bytes())?;
            let json = serde_json::json!({ "result": bench, "threads": threads, "provenance": provenance });
            write_atomic(&out.join("rules-bench.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
            printer.result(report.trim_end());
            Ok(())
        }
        BenchCommand::Learners { dataset, teacher, rules, continuous_dataset, algos, timing, seed, python, bridge_steps, packs, suite, jobs, out } => {
            let Timing { batches, repeats, seconds } = timing.checked()?;
            packs_checked(&packs)?;
            // The packs' data, before the learners' inputs take it.
            let pack_data = (dataset.clone(), continuous_dataset.clone(), teacher.clone(), rules.clone());
            let pack_settings = crate::bench::pack::Settings { algos: algos.clone(), packs, batches: batches.clone(), repeats, min_seconds: seconds, warmup: 20, eval_episodes: 20 };
            let inputs = learners::Inputs {
                dataset,
                teacher,
                rules,
                continuous: continuous_dataset,
                python: python.unwrap_or_else(|| crate::paths::project_root().join(".bench-venv/bin/python")),
            };
            let settings = learners::Settings { algos, batches, repeats, min_seconds: seconds, warmup: 50, seed, check_steps: 5 };
            let bench = learners::run(&inputs, &settings, printer)?;
            let mut report = String::from("# Performance: exid beside PyTorch from Python, the authors' code structure and d3rlpy\n\n");
            report.push_str(&learners::markdown(&bench, &settings));
            let bridge = if bridge_steps > 0 {
                let bridge_settings = bridge::Settings { envs: vec!["CartPole-v1".into(), "LunarLander-v3".into()], steps: bridge_steps, repeats, seed: 0 };
                let results = bridge::run(&Registry::load_default()?, &bridge_settings, printer)?;
                report.push_str("\n## Environment bridge\n\n");
                report.push_str(&bridge::table(&results, &bridge_settings));
                Some(results)
            } else {
                None
            };
            let packed = if pack_settings.packs.is_empty() {
                None
            } else {
                let (dataset, continuous_dataset, teacher, rules) = &pack_data;
                let data = crate::bench::pack::Data { dataset: Some(dataset), rules: rules.as_deref(), continuous_dataset: continuous_dataset.as_deref(), teacher: Some(teacher), continuous_teacher: None };
                let measured = crate::bench::pack::run(&data, &pack_settings, printer)?;
                report.push_str("\n## Packs\n\n");
                report.push_str(&crate::bench::pack::table(&measured, &pack_settings, threads));
                if !measured.evaluations.is_empty() {
                    report.push_str("\n### Evaluations of packs\n\n");
                    report.push_str(&crate::bench::pack::eval_table(&measured.evaluations, &pack_settings));
                }
                Some(measured)
            };
            let suite_timing = match suite {
                Some(name) => {
                    let scratch = tempfile::tempdir()?;
                    let jobs = crate::sweep::pool::jobs_or_cores(jobs);
                    printer.note(format!("timing `exid reproduce --suite {name}` from an empty folder, with --pack off and packed"));
                    let comparison = crate::bench::suite::compare(&name, jobs, scratch.path())?;
                    report.push_str("\n## Reproduction suite\n\n");
                    report.push_str(&crate::bench::suite::markdown(&comparison));
                    Some(comparison)
                }
                None => None,
            };
            let provenance = Provenance::collect();
            report.push_str("\n## Made by\n\n");
            report.push_str(&provenance.markdown());
            let json = serde_json::json!({ "learners": bench, "settings": settings, "bridge": bridge, "packs": packed, "pack_settings": pack_settings, "suite": suite_timing, "provenance": provenance });
            write_atomic(&out.join("bench.md"), report.as_bytes())?;
            write_atomic(&out.join("bench.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
            printer.result(report.trim_end());
            printer.note(format!("wrote {} and {}", out.join("bench.md").display(), out.join("bench.json").display()));
            Ok(())
        }
        BenchCommand::Pack { dataset, continuous_dataset, algos, teacher, continuous_teacher, packs, eval_episodes, timing, out } => {
            let Timing { batches, repeats, seconds } = timing.checked()?;
            packs_checked(&packs)?;
            let settings = crate::bench::pack::Settings { algos, packs, batches, repeats, min_seconds: seconds, warmup: 20, eval_episodes };
            let data = crate::bench::pack::Data { dataset: dataset.as_deref(), rules: None, continuous_dataset: continuous_dataset.as_deref(), teacher: teacher.as_deref(), continuous_teacher: continuous_teacher.as_deref() };
            let measured = crate::bench::pack::run(&data, &settings, printer)?;
            let provenance = Provenance::collect();
            let mut report = String::from("# Packs: K seeds as one stacked learner beside K single learners\n\n");
            report.push_str(&crate::bench::pack::table(&measured, &settings, threads));
            let crate::bench::pack::Measured { rows, evaluations, data } = measured;
            if !evaluations.is_empty() {
                report.push_str("\n## Evaluations\n\n");
                report.push_str(&crate::bench::pack::eval_table(&evaluations, &settings));
            }
            report.push_str("\n## Made by\n\n");
            report.push_str(&provenance.markdown());
            let json = serde_json::json!({ "rows": rows, "evaluations": evaluations, "data": data, "settings": settings, "threads": threads, "provenance": provenance });
            write_atomic(&out.join("pack-bench.md"), report.as_bytes())?;
            write_atomic(&out.join("pack-bench.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
            printer.result(report.trim_end());
            printer.note(format!("wrote {} and {}", out.join("pack-bench.md").display(), out.join("pack-bench.json").display()));
            Ok(())
        }
        BenchCommand::Numerics { collect_steps, train_steps, repeats, out } => {
            let settings = crate::bench::numerics::Settings { collect_steps, train_steps, repeats };
            let scratch = tempfile::tempdir()?;
            let workloads = crate::bench::numerics::run(&settings, scratch.path(), printer)?;
            let provenance = Provenance::collect();
            let report = crate::bench::numerics::markdown(&workloads, &settings, &provenance);
            let json = serde_json::json!({ "workloads": workloads, "settings": settings, "provenance": provenance });
            write_atomic(&out.join("numerics.md"), report.as_bytes())?;
            write_atomic(&out.join("numerics.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
            printer.result(report.trim_end());
            Ok(())
        }
        BenchCommand::Bridge { envs, steps, repeats, seed, out } => {
            let settings = bridge::Settings { envs, steps, repeats, seed };
            let registry = Registry::load_default()?;
            let results = bridge::run(&registry, &settings, printer)?;
            let provenance = Provenance::collect();
            let report = bridge::markdown(&results, &settings, &provenance);
            let json = serde_json::json!({ "results": results, "provenance": provenance });
            write_atomic(&out.join("bridge.md"), report.as_bytes())?;
            write_atomic(&out.join("bridge.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
            printer.result(report.trim_end());
            printer.note(format!("wrote {} and {}", out.join("bridge.md").display(), out.join("bridge.json").display()));
            Ok(())
        }
    }
}

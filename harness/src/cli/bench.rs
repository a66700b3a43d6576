//! `exid bench`: benchmarks that run exid and a reference side by side and write `results/`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

use crate::bench::bridge;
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
    /// Cost of the pyo3 bridge per environment step: the same random-policy loop from Rust and in
    /// plain Python, alternated; writes bridge.md and bridge.json.
    Bridge {
        /// Environments to measure (discrete actions).
        #[arg(long, value_delimiter = ',', default_value = "CartPole-v1,LunarLander-v3")]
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

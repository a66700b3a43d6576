//! `exid collect`, `exid reduce` and `exid data info|verify`.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};

use crate::collect::{self, Kind};
use crate::data::omission::OmissionSpec;
use crate::data::{Dataset, read_manifest, verify_files};
use crate::envs::Registry;
use crate::printer::Printer;

/// Make offline datasets from behaviour policies (Schweighofer et al.'s recipe).
#[derive(Debug, Args)]
pub struct CollectArgs {
    /// The environment.
    #[arg(long)]
    pub env: String,
    /// Output folder: one dataset folder per kind (OUT/replay, OUT/expert, …).
    #[arg(long)]
    pub out: PathBuf,
    /// Transitions per kind and behaviour training steps (default: the environment's, e.g.
    /// 100,000 for classic control, 5,000 for highway-env).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Seed of the run (Schweighofer et al.'s run r used 42 + (r − 1)·100; ExID used run 3).
    #[arg(long, default_value_t = 242)]
    pub seed: u64,
    /// Kinds to write.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = Kind::ALL.to_vec())]
    pub kinds: Vec<Kind>,
}

/// Apply an omission spec (predicate + fraction) to a dataset, writing a new one.
#[derive(Debug, Args)]
pub struct ReduceArgs {
    /// The parent dataset folder.
    #[arg(long)]
    pub dataset: PathBuf,
    /// The omission spec file (TOML: env, keep, fraction, mode, seed).
    #[arg(long)]
    pub spec: PathBuf,
    /// The reduced dataset's folder.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Show a dataset's manifest summary and coverage metrics.
    Info {
        dataset: PathBuf,
        /// Print the whole manifest as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Verify a dataset's checksums and arrays (exit 2 on any mismatch).
    Verify { datasets: Vec<PathBuf> },
}

pub fn collect(args: CollectArgs, printer: &Printer) -> Result<()> {
    let registry = Registry::load_default()?;
    let mut kinds = args.kinds.clone();
    kinds.sort();
    kinds.dedup();
    let settings = collect::Settings { env: args.env, out: args.out, steps: args.steps, seed: args.seed, kinds };
    let collected = collect::collect(&registry, &settings, printer)?;
    for line in collect::describe_collected(&collected) {
        printer.result(line);
    }
    Ok(())
}

pub fn reduce(args: ReduceArgs, printer: &Printer) -> Result<()> {
    let registry = Registry::load_default()?;
    let parent = Dataset::load(&args.dataset)?;
    let spec = OmissionSpec::load(&args.spec, |env| Ok(registry.get(env)?.features.clone()))?;
    let (manifest, _) = crate::data::reduce::reduce(&parent, &spec, &args.out)?;
    let origin = &manifest.origin["reduction"];
    printer.result(format!(
        "{}: {} of {} transitions ({} kept by the predicate, fraction {}, {:?} mode), {} episodes",
        args.out.display(),
        manifest.counts.transitions,
        parent.transitions.len(),
        origin["kept_by_predicate"],
        spec.fraction,
        spec.mode,
        manifest.counts.episodes
    ));
    Ok(())
}

pub fn run(command: DataCommand, printer: &Printer) -> Result<()> {
    match command {
        DataCommand::Info { dataset, json } => {
            let manifest = read_manifest(&dataset)?;
            if json {
                printer.result(serde_json::to_string_pretty(&manifest)?);
                return Ok(());
            }
            let m = &manifest.metrics;
            let r = &m["returns"];
            printer.result(format!("dataset      {}", dataset.display()));
            printer.result(format!("env          {}", manifest.env.id));
            let origin = if let Some(reduction) = manifest.origin.get("reduction") {
                format!("reduced from {} by {} (keep {}, fraction {}, mode {})",
                    manifest.parent.as_ref().map(|p| p.path.display().to_string()).unwrap_or_default(),
                    reduction["spec_file"].as_str().unwrap_or("?"), reduction["keep"], reduction["fraction"], reduction["mode"])
            } else {
                format!("{} data of behaviour {}, seed {}", manifest.origin["kind"].as_str().unwrap_or("?"), manifest.origin["behaviour"]["policy"].as_str().unwrap_or("?"), manifest.origin["seed"])
            };
            printer.result(format!("origin       {origin}"));
            printer.result(format!("transitions  {} in {} episodes", manifest.counts.transitions, manifest.counts.episodes));
            let of = m["returns_of"].as_str().map(|s| format!(", of {s}")).unwrap_or_default();
            printer.result(format!("returns      mean {:.2} ± {:.2} (min {:.2}, max {:.2}) over {} episodes{of}", num(&r["mean"]), num(&r["std"]), num(&r["min"]), num(&r["max"]), r["episodes"]));
            printer.result(format!("coverage     {} unique states, {} unique state-action pairs on a {}-bin grid; SACo {:.3} (vs {})",
                m["unique_states"], m["unique_state_actions"], m["grid"]["bins"], num(&m["saco"]), m["saco_reference"].as_str().unwrap_or("?")));
            printer.result(format!("quality      TQ {}", m["tq"].as_f64().map_or("-".into(), |v| format!("{v:.3}"))));
            if let Some(omitted) = m.get("omitted") {
                printer.result(format!("omitted      {} parent states; next states inside the omitted region {:.1}%; states in boundary cells {:.1}%",
                    omitted["parent_states_omitted"], 100.0 * num(&omitted["next_states_in_omitted_region"]), 100.0 * num(&omitted["states_in_boundary_cells"])));
            }
            Ok(())
        }
        DataCommand::Verify { datasets } => {
            if datasets.is_empty() {
                return Err(crate::input_error!("name at least one dataset folder"));
            }
            for dataset in datasets {
                let loaded = Dataset::load(&dataset)?;
                verify_files(&dataset, &loaded.manifest)?;
                printer.result(format!("ok  {} ({} transitions, checksums and arrays verified)", dataset.display(), loaded.transitions.len()));
            }
            Ok(())
        }
    }
}

fn num(value: &serde_json::Value) -> f64 {
    value.as_f64().unwrap_or(f64::NAN)
}

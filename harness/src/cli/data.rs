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
    /// Kinds to write (default: every kind the environment's behaviour provides; the simglucose
    /// controller has no `replay`).
    #[arg(long, value_enum, value_delimiter = ',')]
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

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ExportFormat {
    Minari,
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
    /// Verify a dataset: checksums, array shapes and contents (finite values, actions in the
    /// action space, episode counts) against its environment (exit 2 on any problem).
    Verify { datasets: Vec<PathBuf> },
    /// Export a dataset in another format (Minari: a dataset `minari.load_dataset` reads).
    Export {
        dataset: PathBuf,
        /// The format to write.
        #[arg(long, value_enum, default_value = "minari")]
        format: ExportFormat,
        /// The Minari datasets root (MINARI_DATASETS_PATH) to write into.
        #[arg(long)]
        out: PathBuf,
        /// The Minari dataset id (default: exid/<env>/<dataset folder name>-v0).
        #[arg(long)]
        id: Option<String>,
    },
    /// Import a Minari dataset as an exid dataset.
    Import {
        /// The Minari dataset id.
        #[arg(long)]
        id: String,
        /// The Minari datasets root it lives in (MINARI_DATASETS_PATH).
        #[arg(long)]
        root: PathBuf,
        /// The registered environment the data comes from (its features name the columns).
        #[arg(long)]
        env: String,
        /// The exid dataset folder to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Draw states over two features as a PNG. For a reduced dataset: the parent's states,
    /// omitted by the predicate, kept but not drawn by the fraction, and kept.
    Plot {
        dataset: PathBuf,
        #[command(flatten)]
        axes: super::Axes,
    },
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
    crate::fsio::ensure_distinct(&args.out, &[&args.dataset])?;
    crate::fsio::ensure_replaceable(&args.out, crate::fsio::DATASET)?;
    let registry = Registry::load_default()?;
    let parent = Dataset::load(&args.dataset)?;
    let dataset_env = parent.manifest.env.id.clone();
    let spec = OmissionSpec::load(&args.spec, |env| {
        if env != dataset_env {
            return Err(crate::input_error!("the spec is for {env}, but dataset {} is from {dataset_env}", args.dataset.display()));
        }
        Ok(registry.get(env)?.features.clone())
    })?;
    let reduced = crate::data::reduce::reduce(&parent, &spec, &args.out)?;
    let manifest = &reduced.manifest;
    printer.result(format!(
        "{}: {} of {} transitions ({} kept by the predicate, fraction {}, {:?} mode), {} episodes",
        args.out.display(),
        manifest.counts.transitions,
        parent.transitions.len(),
        reduced.kept_by_predicate,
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
            for line in crate::jobs::datasets::describe(&manifest, &dataset, Registry::load_default().ok().as_ref())? {
                printer.result(line);
            }
            Ok(())
        }
        DataCommand::Export { dataset, format: ExportFormat::Minari, out, id } => {
            let data = Dataset::load(&dataset)?;
            let env = &data.manifest.env;
            let name = dataset.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "data".into());
            let id = id.unwrap_or_else(|| format!("exid/{}/{}-v0", env.id.replace(|c: char| !c.is_ascii_alphanumeric(), "-"), name.replace(|c: char| !c.is_ascii_alphanumeric(), "-")));
            let bounds = match env.action_type {
                crate::envs::ActionType::Continuous => crate::envs::Env::make(Registry::load_default()?.get(&env.id)?)?.action_box(),
                crate::envs::ActionType::Discrete => None,
            };
            crate::data::minari::export(&data.transitions, env.action_type, bounds, env.actions.len(), &id, &out)?;
            printer.result(format!("wrote Minari dataset {id} under {} ({} episodes)", out.display(), data.manifest.counts.episodes));
            Ok(())
        }
        DataCommand::Import { id, root, env, out } => {
            crate::fsio::ensure_distinct(&out, &[&root])?;
            crate::fsio::ensure_replaceable(&out, crate::fsio::DATASET)?;
            let registry = Registry::load_default()?;
            let spec = registry.get(&env)?;
            let transitions = crate::data::minari::import(&id, &root, spec.features.len(), spec.action_type, spec.actions.len())?;
            let grid = crate::data::metrics::Grid::spanning(&[&transitions], crate::data::metrics::Grid::DEFAULT_BINS);
            let reference = crate::data::metrics::unique_state_actions(&transitions, &grid);
            use sha2::Digest;
            let manifest = crate::data::Manifest {
                format: crate::data::FORMAT.to_string(),
                key: hex::encode(sha2::Sha256::new().chain_update(&id).chain_update(root.to_string_lossy().as_bytes()).finalize()),
                env: crate::data::EnvRecord::of(spec),
                origin: crate::data::Origin::Imported(crate::data::Import { imported: crate::data::ImportRecord { format: "minari".into(), id: id.clone(), root: root.clone() } }),
                counts: crate::data::Counts { transitions: 0, episodes: 0 },
                files: Default::default(),
                metrics: crate::data::reduce::describe(&transitions, &grid, reference, "itself"),
                parent: None,
                provenance: serde_json::to_value(crate::provenance::Provenance::collect())?,
            };
            let manifest = crate::data::write(&out, &transitions, manifest)?;
            printer.result(format!("imported {id}: {} transitions in {} episodes into {}", manifest.counts.transitions, manifest.counts.episodes, out.display()));
            Ok(())
        }
        DataCommand::Plot { dataset, axes } => {
            crate::jobs::plots::plot_states(&dataset, &axes.x, &axes.y, &axes.out)?;
            printer.result(format!("wrote {}", axes.out.display()));
            Ok(())
        }
        DataCommand::Verify { datasets } => {
            if datasets.is_empty() {
                return Err(crate::input_error!("name at least one dataset folder"));
            }
            for dataset in datasets {
                let loaded = Dataset::load(&dataset)?;
                verify_files(&dataset, &loaded.manifest)?;
                printer.result(format!("ok  {} ({} transitions: checksums, arrays and contents verified)", dataset.display(), loaded.transitions.len()));
            }
            Ok(())
        }
    }
}

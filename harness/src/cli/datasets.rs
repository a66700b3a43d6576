//! `exid datasets`: the shipped datasets of every environment that has omission specs (or of
//! those named), made or checked, with their manifests, plots and summaries in a results folder.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::envs::Registry;
use crate::jobs::datasets;
use crate::printer::Printer;

#[derive(Debug, Args)]
pub struct DatasetsArgs {
    /// Environment ids (default: every environment whose registry entry lists omission specs).
    pub envs: Vec<String>,
    /// Where the arrays go, as ENV/full/KIND and ENV/reduced-KIND (default: work/datasets/).
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// Where manifests, plots and summaries go, as ENV/… and README.md (default: results/datasets/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Transitions per kind (and the behaviour's training steps); default: the registry's.
    #[arg(long, value_parser = clap::value_parser!(u64).range(10..))]
    pub steps: Option<u64>,
}

pub fn run(args: DatasetsArgs, printer: &Printer) -> Result<()> {
    let registry = Registry::load_default()?;
    let root = crate::paths::project_root();
    let work = args.work.unwrap_or_else(|| root.join("work/datasets"));
    let out = args.out.unwrap_or_else(|| root.join("results/datasets"));
    let specs = match args.envs.is_empty() {
        true => registry.specs().filter(|s| !s.omission.is_empty()).collect(),
        false => args.envs.iter().map(|id| registry.get(id)).collect::<Result<Vec<_>, _>>()?,
    };
    for (folder, what) in [(&work, "--work"), (&out, "--out")] {
        if folder.exists() && !folder.is_dir() {
            return Err(crate::input_error!("{what} {}: exists and is not a folder", folder.display()));
        }
    }
    // Every environment checked before the first is made: bad input writes nothing.
    let shipped: Vec<datasets::Shipped> = specs.into_iter().map(|spec| datasets::shipped(&registry, spec)).collect::<Result<_>>()?;
    std::fs::create_dir_all(&work).map_err(|e| crate::input_error!("{}: cannot create the work folder: {}", work.display(), crate::fsio::io_reason(&e)))?;
    for env in &shipped {
        let id = &env.spec.id;
        let _lock = crate::fsio::lock_folder(&work.join(format!("{id}.lock")), "datasets folder")?;
        let made = datasets::make(&registry, env, args.steps.map(|s| s as usize), &work, &out, printer)?;
        let timing = made.seconds.map_or("data reused".to_string(), |s| format!("made in {s:.0} s"));
        printer.result(format!("{id}: {} datasets in {} ({timing}); manifests, plots and summary in {}", made.datasets.len(), work.join(id).display(), out.join(id).display()));
        // After each environment, so an interrupted invocation still indexes what it finished.
        datasets::write_index(&registry, &out)?;
    }
    Ok(())
}

//! An environment's datasets as exid ships them (`exid datasets`): every kind of one behaviour
//! run, then the reductions of the environment's shipped omission specs (the registry's
//! `omission`), into a work folder; and into a results folder each dataset's manifest, a
//! kept-versus-omitted plot of every reduction on the registry's `map` features, and a summary of
//! the coverage metrics. Data already made (same key, files matching their checksums) is reused,
//! so a rerun costs seconds and the arrays regenerate byte for byte.
//!
//! ```text
//! WORK/ENV/full/KIND/                the collected datasets (not committed: MiniGrid's are ~800 MB)
//! WORK/ENV/reduced-KIND/             one per omission spec
//! RESULTS/ENV/full/KIND/manifest.json
//! RESULTS/ENV/reduced-KIND/{manifest.json, states.png}
//! RESULTS/ENV/summary.txt            what `exid data info` says of each, in that order
//! RESULTS/ENV/collect-seconds.txt    seconds of the invocation that made the data (not a reuse)
//! RESULTS/README.md                  every environment made so far, with its seconds
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};

use super::plots;
use crate::collect::{self, Kind};
use crate::data::omission::OmissionSpec;
use crate::data::{self, Dataset, Manifest};
use crate::envs::{EnvSpec, Registry};
use crate::input_error;
use crate::printer::Printer;

/// The behaviour run every shipped dataset comes from (Schweighofer et al.'s run 3, ExID's).
pub const BEHAVIOUR_SEED: u64 = 242;

/// What `make` did for one environment.
pub struct Made {
    /// The datasets, full kinds first, as (name, work folder).
    pub datasets: Vec<(String, PathBuf)>,
    /// Seconds of the whole job when it collected new data; None when the data was reused.
    pub seconds: Option<f64>,
}

/// An omission spec of `spec`'s and the collected kind it reduces, which its file name ends with
/// (`cartpole-replay.toml` reduces replay data).
fn reduced_kind(spec: &EnvSpec, omission: &Path) -> Result<Kind> {
    let stem = omission.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let suffix = stem.rsplit('-').next().unwrap_or_default();
    Kind::ALL.into_iter().find(|kind| kind.name() == suffix).ok_or_else(|| {
        let kinds: Vec<&str> = Kind::ALL.iter().map(|k| k.name()).collect();
        input_error!("{}: omission spec {} of {} names no kind (its name must end with -{})", spec.family_dir.join("family.toml").display(), omission.display(), spec.id, kinds.join(", -"))
    })
}

/// `spec`'s shipped omission specs, loaded and checked, each with the kind it reduces.
pub struct Shipped<'a> {
    pub spec: &'a EnvSpec,
    omissions: Vec<(Kind, OmissionSpec)>,
}

/// Check what `make` would make of `spec` before anything is written: that it ships omission
/// specs, that each is for it, and that each names a kind its behaviour makes.
pub fn shipped<'a>(registry: &Registry, spec: &'a EnvSpec) -> Result<Shipped<'a>> {
    if spec.omission.is_empty() {
        let shipping: Vec<&str> = registry.specs().filter(|s| !s.omission.is_empty()).map(|s| s.id.as_str()).collect();
        return Err(input_error!("{} ships no omission specs, so exid has no datasets of it to make (environments that do: {})", spec.id, shipping.join(", ")));
    }
    let made = collect::kinds_made(spec)?;
    let omissions = spec
        .omission
        .iter()
        .map(|file| {
            let loaded = OmissionSpec::load(file, |id| Ok(registry.get(id)?.features.clone()))?;
            if loaded.env != spec.id {
                return Err(input_error!("{}: the registry lists it for {}, but it is for {}", file.display(), spec.id, loaded.env));
            }
            let kind = reduced_kind(spec, file)?;
            if !made.contains(&kind) {
                return Err(input_error!("{}: reduces {} data, which {}'s behaviour does not make", file.display(), kind.name(), spec.id));
            }
            Ok((kind, loaded))
        })
        .collect::<Result<_>>()?;
    Ok(Shipped { spec, omissions })
}

/// Collect, reduce, copy the manifests, plot and summarise an environment's shipped datasets.
pub fn make(registry: &Registry, shipped: &Shipped, steps: Option<usize>, work: &Path, results: &Path, printer: &Printer) -> Result<Made> {
    let started = Instant::now();
    let (spec, omissions) = (shipped.spec, &shipped.omissions);
    let (work, results) = (work.join(&spec.id), results.join(&spec.id));
    let settings = collect::Settings { env: spec.id.clone(), out: work.join("full"), steps, seed: BEHAVIOUR_SEED, kinds: Vec::new() };
    let collected = collect::collect(registry, &settings, printer)?;
    for line in collect::describe_collected(&collected) {
        printer.note(line);
    }
    // Each dataset as (name, work folder, results folder, reduced?), in summary.txt's order:
    // full kinds by name, then the reductions by name.
    let mut full: Vec<(String, PathBuf)> = collected.iter().map(|c| (c.kind.name().to_string(), c.dir.clone())).collect();
    full.sort();
    let mut reduced = Vec::new();
    for (kind, omission) in omissions {
        let parent = collected.iter().find(|c| c.kind == *kind).expect("shipped() checked that the behaviour makes this kind");
        let out = work.join(format!("reduced-{}", kind.name()));
        if let Some(made) = data::reduce::reduce_unless_current(&parent.dir, omission, &out)? {
            printer.note(format!("reduced {} to {} transitions in {}", parent.dir.display(), made.manifest.counts.transitions, out.display()));
        }
        reduced.push((format!("reduced-{}", kind.name()), out));
    }
    reduced.sort();
    let shown: Vec<(String, PathBuf, PathBuf, bool)> = full
        .into_iter()
        .map(|(name, dir)| (name.clone(), dir, results.join("full").join(&name), false))
        .chain(reduced.into_iter().map(|(name, dir)| (name.clone(), dir, results.join(&name), true)))
        .collect();

    let mut summary = String::new();
    for (name, dir, shown_dir, is_reduced) in &shown {
        std::fs::create_dir_all(shown_dir).with_context(|| format!("creating {}", shown_dir.display()))?;
        let manifest = std::fs::read(dir.join("manifest.json")).with_context(|| format!("reading {}", dir.join("manifest.json").display()))?;
        crate::fsio::write_atomic(&shown_dir.join("manifest.json"), &manifest)?;
        if let (true, Some([x, y])) = (is_reduced, &spec.map) {
            plots::plot_states(dir, x, y, &shown_dir.join("states.png"))?;
        }
        summary.push_str(&format!("== {name}\n"));
        for line in describe(&data::read_manifest(dir)?, dir, Some(registry))?.into_iter().skip(2) {
            summary.push_str(&line);
            summary.push('\n');
        }
    }
    crate::fsio::write_atomic(&results.join("summary.txt"), summary.as_bytes())?;
    let seconds = collected.iter().any(|c| !c.cached).then(|| started.elapsed().as_secs_f64());
    if let Some(seconds) = seconds {
        crate::fsio::write_atomic(&results.join("collect-seconds.txt"), format!("{seconds:.0}\n").as_bytes())?;
    }
    Ok(Made { datasets: shown.into_iter().map(|(name, dir, _, _)| (name, dir)).collect(), seconds })
}

/// `RESULTS/README.md`: every environment whose datasets are in `results` (made now or earlier),
/// with the seconds that made them, and what made this version of the file.
pub fn write_index(registry: &Registry, results: &Path) -> Result<()> {
    let mut md = String::from(
        "# Datasets\n\nMade by `exid datasets`. Each folder holds the manifests of the full datasets (every kind of one \
         behaviour run, seed 242) and of the reduced ones (the registry's shipped omission specs), a plot of kept versus \
         omitted states for each reduction, and summary.txt with the coverage metrics (`exid data info`). The arrays \
         themselves are in the work folder (default work/datasets/) and regenerate byte for byte by the same command.\n\n\
         | environment | seconds to make (behaviour training, every kind, reductions, plots) |\n|---|---|\n",
    );
    for spec in registry.specs() {
        if let Ok(text) = std::fs::read_to_string(results.join(&spec.id).join("collect-seconds.txt")) {
            md.push_str(&format!("| {} | {} |\n", spec.id, text.trim()));
        }
    }
    md.push_str("\n## Made by\n\nThe last invocation (each environment's manifests name the command that made them):\n\n");
    md.push_str(&crate::provenance::Provenance::collect().markdown());
    crate::fsio::write_atomic(&results.join("README.md"), md.as_bytes())
}

/// What `exid data info` prints of a dataset, one line each (`dataset`, `env`, `origin`, …).
pub fn describe(manifest: &Manifest, dir: &Path, registry: Option<&Registry>) -> Result<Vec<String>> {
    let m = &manifest.metrics;
    let r = &m.returns;
    let mut lines = vec![format!("dataset      {}", dir.display()), format!("env          {}", manifest.env.id)];
    let origin = match &manifest.origin {
        data::Origin::Reduced(reduced) => {
            let r = &reduced.reduction;
            // As JSON values, so a string shows its quotes and an absent predicate `null`.
            let (keep, fraction, mode) = (serde_json::to_value(&r.keep)?, serde_json::to_value(r.fraction)?, serde_json::to_value(r.mode)?);
            format!(
                "reduced from {} by {} (keep {keep}, fraction {fraction}, mode {mode})",
                manifest.parent.as_ref().map(|p| crate::paths::shown(&p.path)).unwrap_or_default(),
                crate::paths::shown(&r.spec_file),
            )
        }
        data::Origin::Collected(c) => format!("{} data of behaviour {}, seed {}", c.kind, c.behaviour.policy, c.seed),
        data::Origin::Imported(i) => format!("imported from {} dataset {} (root {})", i.imported.format, i.imported.id, i.imported.root.display()),
    };
    lines.push(format!("origin       {origin}"));
    lines.push(format!("transitions  {} in {} episodes", manifest.counts.transitions, manifest.counts.episodes));
    let of = m.returns_of.as_ref().map(|s| format!(", of {s}")).unwrap_or_default();
    lines.push(format!("returns      mean {:.2} ± {:.2} (min {:.2}, max {:.2}) over {} episodes{of}", r.mean, r.std, r.min, r.max, r.episodes));
    lines.push(format!(
        "coverage     {} unique states, {} unique state-action pairs on a {}-bin grid; SACo {:.3} (vs {})",
        m.unique_states, m.unique_state_actions, m.grid.bins, m.saco, m.saco_reference
    ));
    lines.push(format!("quality      TQ {}", m.tq.map_or("-".into(), |v| format!("{v:.3}"))));
    if let Some(measure) = registry.and_then(|r| r.get(&manifest.env.id).ok()).and_then(|spec| spec.in_range.clone()) {
        let data = Dataset::load(dir)?;
        let column = crate::envs::feature_index(&data.manifest.env.features, &measure.feature)?;
        let t = &data.transitions;
        let inside = (0..t.len()).filter(|&row| measure.contains(t.next_observation(row)[column])).count();
        lines.push(format!("in range     {:.1}% of next states with {} in [{}, {}] ({})", 100.0 * inside as f64 / t.len().max(1) as f64, measure.feature, measure.low, measure.high, measure.name));
    }
    if let Some(omitted) = &m.omitted {
        lines.push(format!(
            "omitted      {} parent states; next states inside the omitted region {:.1}%; states in boundary cells {:.1}%",
            omitted.parent_states_omitted,
            100.0 * omitted.next_states_in_omitted_region,
            100.0 * omitted.states_in_boundary_cells
        ));
    }
    Ok(lines)
}

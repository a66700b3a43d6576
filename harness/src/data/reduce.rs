//! `exid reduce`: a parent dataset and an omission spec make a new dataset whose manifest records
//! both (the parent by path, key and checksums; the spec by file, content hash and settings).

use std::path::Path;

use anyhow::Result;
use sha2::{Digest, Sha256};

use super::format::{Dataset, FORMAT, Manifest, ParentRecord, Transitions, write};
use super::metrics::{self, Grid};
use super::omission::OmissionSpec;
use crate::input_error;

/// The reduced dataset's content key: its parent's key and the reduction's settings.
pub fn key(parent_key: &str, spec: &OmissionSpec) -> String {
    let settings = (spec.keep.as_ref().map(|(text, _)| text), spec.fraction, spec.mode, spec.seed);
    hex::encode(Sha256::new().chain_update(parent_key).chain_update(serde_json::to_vec(&settings).expect("plain values serialise")).finalize())
}

/// What a reduction wrote: its manifest and transitions, and how many of the parent's rows the
/// spec's predicate kept (before its fraction).
pub struct Reduced {
    pub manifest: Manifest,
    pub transitions: Transitions,
    pub kept_by_predicate: usize,
}

/// Reduce the dataset in `parent_dir` by `spec` into `out`, unless `out` already holds that very
/// reduction whole (its key, files matching their checksums): then None, and nothing is read.
pub fn reduce_unless_current(parent_dir: &Path, spec: &OmissionSpec, out: &Path) -> Result<Option<Reduced>> {
    let expected = key(&super::read_manifest(parent_dir)?.key, spec);
    if let Ok(manifest) = super::read_manifest(out)
        && manifest.key == expected
        && super::verify_files(out, &manifest).is_ok()
    {
        return Ok(None);
    }
    reduce(&Dataset::load(parent_dir)?, spec, out).map(Some)
}

/// Reduce `parent` by `spec` into a new dataset folder `out`.
pub fn reduce(parent: &Dataset, spec: &OmissionSpec, out: &Path) -> Result<Reduced> {
    if spec.env != parent.manifest.env.id {
        return Err(input_error!(
            "{}: the spec is for {}, but dataset {} is from {}",
            spec.path.display(),
            spec.env,
            parent.dir.display(),
            parent.manifest.env.id
        ));
    }
    let (rows, kept_by_predicate) = spec.select(&parent.transitions);
    if rows.is_empty() {
        return Err(input_error!("{}: no transition of {} survives (kept by the predicate: {kept_by_predicate})", spec.path.display(), parent.dir.display()));
    }
    let reduced = parent.transitions.select(&rows);
    let record = spec.record(kept_by_predicate);
    let key = key(&parent.manifest.key, spec);

    let grid = parent.manifest.metrics.grid.clone();
    let mut metrics = describe(&reduced, &grid, metrics::unique_state_actions(&parent.transitions, &grid), "parent");
    metrics.returns = source_episode_returns(&parent.transitions, &rows);
    metrics.returns_of = Some("the parent episodes that kept transitions come from".to_string());
    if let Some(reference) = parent.manifest.metrics.tq_reference {
        metrics.tq = metrics::trajectory_quality(metrics.returns.mean, reference.random, reference.expert);
        metrics.tq_reference = Some(reference);
    }
    if let Some((_, predicate)) = &spec.keep {
        metrics.omitted = Some(omitted_region(parent, &reduced, predicate, &grid));
    }
    let manifest = Manifest {
        format: FORMAT.to_string(),
        key,
        env: parent.manifest.env.clone(),
        origin: super::Origin::Reduced(super::format::Reduction { parent_origin: Box::new(parent.manifest.origin.clone()), reduction: record }),
        counts: super::format::Counts { transitions: 0, episodes: 0 },
        files: Default::default(),
        metrics,
        parent: Some(ParentRecord { path: parent.dir.clone(), key: parent.manifest.key.clone(), sha256: parent.manifest.files.clone() }),
        provenance: serde_json::to_value(crate::provenance::Provenance::collect())?,
    };
    Ok(Reduced { manifest: write(out, &reduced, manifest)?, transitions: reduced, kept_by_predicate })
}

/// Returns of the parent episodes that contain at least one of `rows`.
fn source_episode_returns(parent: &Transitions, rows: &[usize]) -> metrics::Returns {
    let episodes = parent.episodes();
    let mut episode_of_row = vec![0; parent.len()];
    for (index, range) in episodes.iter().enumerate() {
        episode_of_row[range.clone()].fill(index);
    }
    let touched: std::collections::BTreeSet<usize> = rows.iter().map(|&row| episode_of_row[row]).collect();
    let ranges: Vec<_> = touched.into_iter().map(|index| episodes[index].clone()).collect();
    metrics::returns_of(parent, &ranges)
}

/// Counts, returns, uniqueness and SACo of `t` on `grid`, against a reference count.
pub fn describe(t: &Transitions, grid: &Grid, reference_unique_state_actions: usize, reference: &str) -> metrics::DatasetMetrics {
    let unique_state_actions = metrics::unique_state_actions(t, grid);
    metrics::DatasetMetrics {
        grid: grid.clone(),
        omitted: None,
        returns: metrics::returns(t),
        returns_of: None,
        saco: unique_state_actions as f64 / reference_unique_state_actions.max(1) as f64,
        saco_reference: reference.to_string(),
        tq: None,
        tq_reference: None,
        unique_state_actions,
        unique_states: metrics::unique_states(t, grid),
    }
}

fn omitted_region(parent: &Dataset, reduced: &Transitions, predicate: &crate::knowledge::Predicate, grid: &Grid) -> metrics::OmittedRegion {
    let next = crate::nets::states_tensor(&reduced.next_observations, reduced.observation_dim);
    let next_kept = Vec::<bool>::try_from(&predicate.evaluate(&next)).expect("one bool per state");
    let next_omitted = next_kept.iter().filter(|kept| !**kept).count();
    let parent_states = crate::nets::states_tensor(&parent.transitions.observations, parent.transitions.observation_dim);
    let parent_kept = Vec::<bool>::try_from(&predicate.evaluate(&parent_states)).expect("one bool per state");
    let omitted_cells: std::collections::HashSet<Vec<u16>> = parent_kept
        .iter()
        .enumerate()
        .filter(|(_, kept)| !**kept)
        .map(|(row, _)| grid.cell(parent.transitions.observation(row)))
        .collect();
    let boundary = (0..reduced.len()).filter(|&row| omitted_cells.contains(&grid.cell(reduced.observation(row)))).count();
    metrics::OmittedRegion {
        next_states_in_omitted_region: next_omitted as f64 / reduced.len().max(1) as f64,
        parent_states_omitted: parent_kept.iter().filter(|kept| !**kept).count(),
        states_in_boundary_cells: boundary as f64 / reduced.len().max(1) as f64,
    }
}

//! Runs into numbers: groups of seeds summarised (mean, std, IQM with bootstrap CIs), normalised
//! scores across tasks and their aggregates, and ExID's average improvement as the paper
//! computes it.

use std::collections::BTreeMap;

use super::stats::{REPLICATES, bootstrap_ci, iqm, mean};
use super::{Aggregate, Group, GroupKey, Improvement, Run, seed_of};

pub(super) fn group(runs: &[Run]) -> BTreeMap<GroupKey, Vec<&Run>> {
    let mut groups: BTreeMap<GroupKey, Vec<&Run>> = BTreeMap::new();
    for run in runs {
        groups.entry((run.protocol.clone(), run.env.clone(), run.dataset.clone(), run.algo.clone())).or_default().push(run);
    }
    for runs in groups.values_mut() {
        runs.sort_by_key(|r| r.seed);
    }
    groups
}
pub(super) fn summarise(key: &GroupKey, runs: &[&Run]) -> Group {
    let finals: Vec<f64> = runs.iter().map(|r| r.final_return).collect();
    let (final_mean, final_std) = crate::eval::mean_std(&finals);
    let bests: Vec<f64> = runs.iter().filter_map(|r| r.best).collect();
    let (best_mean, best_std) = if bests.len() == runs.len() { let (m, s) = crate::eval::mean_std(&bests); (Some(m), Some(s)) } else { (None, None) };
    let label = format!("{key:?}");
    Group {
        protocol: key.0.clone(),
        mode: runs[0].mode,
        env: key.1.clone(),
        dataset: key.2.clone(),
        algo: key.3.clone(),
        seeds: runs.iter().map(|r| r.seed).collect(),
        final_mean,
        final_std,
        final_iqm: iqm(&finals),
        final_iqm_ci: bootstrap_ci(std::slice::from_ref(&finals), iqm, REPLICATES, seed_of(&label)),
        final_returns: finals,
        best_mean,
        best_std,
        teacher_updates: runs[0].exid.then(|| runs.iter().filter_map(|r| r.teacher_updates).collect()),
        diverged: runs.iter().filter(|r| r.diverged).count(),
        broke_down: 0,
        regularized_share: runs.iter().map(|r| r.regularized_share).collect::<Option<Vec<f64>>>(),
        mc_checks: runs.iter().map(|r| r.mc_checks).collect::<Option<Vec<u64>>>(),
        frozen_final: runs.iter().map(|r| r.frozen_final).collect::<Option<Vec<f64>>>().map(|v| crate::eval::mean_std(&v)),
        in_range: {
            let shares: Vec<f64> = runs.iter().filter_map(|r| r.in_range.map(|v| 100.0 * v)).collect();
            (!shares.is_empty() && shares.len() == runs.len()).then(|| crate::eval::mean_std(&shares))
        },
        score: None,
    }
}

/// Whether a behaviour run's (random, expert) returns make a scale: not where the expert return is
/// not above the random one (simglucose's basal controller: uniform doses up to 3× basal give more
/// insulin on average and a better return), where the scale would invert or explode.
fn scales(reference: &(f64, f64)) -> bool {
    reference.1 > reference.0
}

fn normalised(run: &Run) -> Option<f64> {
    run.reference.filter(scales).map(|(random, expert)| (run.final_return - random) / (expert - random))
}

/// Tasks (protocol, env, dataset) left out of the normalised aggregates, with their references.
pub(super) fn unnormalised_tasks(runs: &[Run]) -> Vec<(String, String, String, f64, f64)> {
    let tasks: BTreeMap<(String, String, String), (f64, f64)> = runs
        .iter()
        .filter_map(|r| r.reference.filter(|reference| !scales(reference)).map(|reference| ((r.protocol.clone(), r.env.clone(), r.dataset.clone()), reference)))
        .collect();
    tasks.into_iter().map(|((protocol, env, dataset), (random, expert))| (protocol, env, dataset, random, expert)).collect()
}

/// Per protocol and algorithm: each task's normalised final returns (tasks: env × dataset).
pub(super) type NormalisedTasks = BTreeMap<(String, String), BTreeMap<(String, String), Vec<f64>>>;

pub(super) fn normalised_tasks(runs: &[Run]) -> NormalisedTasks {
    let mut by: NormalisedTasks = BTreeMap::new();
    for run in runs {
        if let Some(score) = normalised(run) {
            by.entry((run.protocol.clone(), run.algo.clone())).or_default().entry((run.env.clone(), run.dataset.clone())).or_default().push(score);
        }
    }
    by
}

/// Per protocol and algorithm: the diverged runs among those the aggregates normalise.
pub(super) fn diverged_normalised(runs: &[Run]) -> BTreeMap<(String, String), usize> {
    let mut counts = BTreeMap::new();
    for run in runs.iter().filter(|r| r.diverged && normalised(r).is_some()) {
        *counts.entry((run.protocol.clone(), run.algo.clone())).or_insert(0) += 1;
    }
    counts
}

pub(super) fn aggregate(tasks: &NormalisedTasks, diverged: &BTreeMap<(String, String), usize>) -> Vec<Aggregate> {
    tasks
        .iter()
        .map(|((protocol, algo), tasks)| {
            let tasks: Vec<Vec<f64>> = tasks.values().cloned().collect();
            let pooled: Vec<f64> = tasks.concat();
            Aggregate {
                normalised_iqm: iqm(&pooled),
                normalised_iqm_ci: bootstrap_ci(&tasks, iqm, REPLICATES, seed_of(&format!("{protocol}/{algo}"))),
                normalised_mean: mean(&pooled),
                tasks: tasks.len(),
                runs: pooled.len(),
                diverged_runs: diverged.get(&(protocol.clone(), algo.clone())).copied().unwrap_or(0),
                protocol: protocol.clone(),
                algo: algo.clone(),
            }
        })
        .collect()
}

pub(super) fn improvements(groups: &[Group]) -> Vec<Improvement> {
    let mut out = Vec::new();
    let protocols: Vec<&String> = groups.iter().map(|g| &g.protocol).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    for protocol in protocols {
        let of_protocol: Vec<&Group> = groups.iter().filter(|g| &g.protocol == protocol).collect();
        let exid_algos: std::collections::BTreeSet<&str> = of_protocol.iter().filter(|g| g.teacher_updates.is_some()).map(|g| g.algo.as_str()).collect();
        let baselines: std::collections::BTreeSet<&str> = of_protocol.iter().filter(|g| !exid_algos.contains(g.algo.as_str())).map(|g| g.algo.as_str()).collect();
        for exid in &exid_algos {
            for baseline in &baselines {
                let mut per_task = Vec::new();
                let (mut exid_diverged, mut baseline_diverged) = (0, 0);
                for group in of_protocol.iter().filter(|g| g.algo == *exid) {
                    if let Some(other) = of_protocol.iter().find(|g| g.algo == *baseline && g.env == group.env && g.dataset == group.dataset) {
                        // A baseline mean of exactly 0 (every seed failed, as on sparse-reward tasks) leaves the ratio without a value.
                        let percent = (other.final_mean != 0.0).then(|| 100.0 * (group.final_mean - other.final_mean) / other.final_mean.abs());
                        per_task.push((group.env.clone(), group.dataset.clone(), percent));
                        exid_diverged += group.diverged;
                        baseline_diverged += other.diverged;
                    }
                }
                if !per_task.is_empty() {
                    let defined: Vec<f64> = per_task.iter().filter_map(|t| t.2).collect();
                    let average_percent = (!defined.is_empty()).then(|| mean(&defined));
                    out.push(Improvement { protocol: protocol.clone(), exid: exid.to_string(), baseline: baseline.to_string(), per_task, average_percent, exid_diverged, baseline_diverged });
                }
            }
        }
    }
    out
}

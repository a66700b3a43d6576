//! `exid report`: a sweep folder's finished cells as tables (Markdown, CSV, JSON) and figures
//! (PNG and SVG), per environment × dataset × algorithm and protocol.
//!
//! Per group of seeds: final and best return (mean ± std), the IQM of the final returns with a
//! bootstrap 95% CI, teacher-update counts. Across tasks (env × dataset): the IQM of normalised
//! final returns, (R − R_random) / (R_expert − R_random) with the behaviour run's own random and
//! expert returns, with stratified-bootstrap CIs; ExID's average improvement over each baseline
//! as the paper computes it; performance profiles. Nothing here depends on wall time or on the
//! order cells finished in, so two sweeps with the same results give identical reports.

pub mod contrast;
pub mod stats;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::plot::{self, Bars, Curve, PALETTE};
use crate::printer::Printer;
use crate::run::settings::Protocol;
use stats::{REPLICATES, bootstrap_ci, iqm, mean};

/// The label of a fixed behaviour controller evaluated on the learners' episodes (simglucose).
pub const BEHAVIOUR: &str = "behaviour";

/// One finished cell (or its "+DK" evaluation, or its data's behaviour controller) as the report sees it.
#[derive(Debug, Clone)]
struct Run {
    env: String,
    dataset: String,
    protocol: String,
    mode: Protocol,
    algo: String,
    exid: bool,
    seed: u64,
    final_return: f64,
    best: Option<f64>,
    teacher_updates: Option<u64>,
    /// The environment's in-range measure at the final evaluation (simglucose: time in range).
    in_range: Option<f64>,
    /// (step or episode, return): frozen-policy evaluations (fair) or the last-10 average (interleaved).
    curve: Vec<(f64, f64)>,
    reference: Option<(f64, f64)>,
    dataset_dir: PathBuf,
    map: Option<[String; 2]>,
    /// The run's value estimates left the data's bound (final.json's `diverged`).
    diverged: bool,
    /// ExID: the share of gradient steps that applied its regulariser, and its MC-dropout checks.
    regularized_share: Option<f64>,
    mc_checks: Option<u64>,
    /// Interleaved protocol: the final policy's frozen evaluation on the fair protocol's episodes.
    frozen_final: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Group {
    pub protocol: String,
    pub mode: Protocol,
    pub env: String,
    pub dataset: String,
    pub algo: String,
    pub seeds: Vec<u64>,
    pub final_returns: Vec<f64>,
    pub final_mean: f64,
    pub final_std: f64,
    pub final_iqm: f64,
    pub final_iqm_ci: (f64, f64),
    pub best_mean: Option<f64>,
    pub best_std: Option<f64>,
    pub teacher_updates: Option<Vec<u64>>,
    /// Seeds whose run diverged (value estimates beyond 10·max|r|/(1−γ)); their returns are in
    /// the figures above, counted here and marked wherever the group appears.
    pub diverged: usize,
    /// ExID, per seed: the share of gradient steps that applied L_r, and the MC-dropout checks.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub regularized_share: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mc_checks: Option<Vec<u64>>,
    /// Interleaved protocol: mean and std over seeds of the frozen evaluation of the final
    /// policy on the fair protocol's episodes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frozen_final: Option<(f64, f64)>,
    /// Mean and standard deviation over seeds of the final in-range share, in % (environments
    /// that define the measure: simglucose's time in range).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub in_range: Option<(f64, f64)>,
    /// Mean and standard deviation over seeds of the final return's published normalisation,
    /// where the environment defines one (Sales Promotion: NeoRL-2's normalised score).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub score: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Aggregate {
    pub protocol: String,
    pub algo: String,
    pub tasks: usize,
    pub runs: usize,
    /// Of `runs`, those that diverged.
    pub diverged_runs: usize,
    pub normalised_iqm: f64,
    pub normalised_iqm_ci: (f64, f64),
    pub normalised_mean: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Improvement {
    pub protocol: String,
    pub exid: String,
    pub baseline: String,
    /// Per task (env, dataset): 100 · (ExID − baseline) / |baseline| of the mean final returns.
    pub per_task: Vec<(String, String, f64)>,
    pub average_percent: f64,
    /// Diverged runs among the ExID groups and the baseline groups compared.
    pub exid_diverged: usize,
    pub baseline_diverged: usize,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub cells_found: usize,
    pub cells_finished: usize,
    pub groups: Vec<Group>,
    pub aggregate: Vec<Aggregate>,
    pub improvement: Vec<Improvement>,
    /// ExID's variants minus CQL, per protocol, task and measure (`contrast`).
    pub contrasts: Vec<contrast::Contrast>,
    /// Tasks (protocol, env, dataset, R_random, R_expert) whose expert return is not above the
    /// random one: left out of the normalised aggregates and profiles.
    pub unnormalised: Vec<(String, String, String, f64, f64)>,
    pub figures: Vec<String>,
}

/// cell.json as the report reads it: the sweep's record with the part of its cell the report uses.
type CellView = crate::jobs::records::CellRecord<CellLabels>;

#[derive(Debug, serde::Deserialize)]
struct CellLabels {
    env: String,
    dataset: DatasetLabel,
    protocol: String,
    algo: String,
    learner: crate::algos::Algo,
    seed: u64,
    settings: CellProtocol,
    map: Option<[String; 2]>,
}

#[derive(Debug, serde::Deserialize)]
struct DatasetLabel {
    label: String,
}

#[derive(Debug, serde::Deserialize)]
struct CellProtocol {
    protocol: Protocol,
}

/// Rows of a CSV as (first column, column `name`).
fn csv_column(path: &Path, name: &str) -> Result<Vec<(f64, f64)>> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(Vec::new()) };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let column = header.iter().position(|h| *h == name).with_context(|| format!("{}: no column `{name}`", path.display()))?;
    lines
        .map(|line| {
            let fields: Vec<&str> = line.split(',').collect();
            let x = fields.first().and_then(|v| v.parse().ok());
            let y = fields.get(column).and_then(|v| v.parse().ok());
            x.zip(y).with_context(|| format!("{}: malformed row '{line}'", path.display()))
        })
        .collect()
}

fn load_runs(dir: &Path, keys: Option<&std::collections::BTreeSet<String>>) -> Result<(usize, usize, Vec<Run>)> {
    let cells_dir = dir.join("cells");
    let entries = std::fs::read_dir(&cells_dir).map_err(|e| crate::input_error!("{}: not a sweep folder ({e}); `exid sweep SPEC --out DIR` makes one", dir.display()))?;
    let mut cell_dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.join("cell.json").is_file())
        .filter(|p| keys.is_none_or(|keys| p.file_name().is_some_and(|name| keys.contains(&*name.to_string_lossy()))))
        .collect();
    cell_dirs.sort();
    let mut runs = Vec::new();
    let mut behaviour: BTreeMap<(String, String, String), Run> = BTreeMap::new();
    let found = cell_dirs.len();
    let mut finished = 0;
    for cell_dir in cell_dirs {
        let final_file = cell_dir.join("run/final.json");
        if !final_file.is_file() {
            continue;
        }
        finished += 1;
        let record: CellView = crate::jobs::records::read(&cell_dir.join("cell.json"), "sweep cell record")?;
        let summary: crate::run::Summary = crate::jobs::records::read(&final_file, "run summary")?;
        let cell = &record.cell;
        let mode = cell.settings.protocol;
        let reference = record.reference.map(|r| (r.random, r.expert)).filter(|(random, expert)| expert != random);
        let exid = cell.learner.needs_teacher();
        let run = cell_dir.join("run");
        let curve = match mode {
            Protocol::Fair => csv_column(&run.join("evaluations.csv"), "mean_return")?,
            Protocol::Interleaved => csv_column(&run.join("evaluations.csv"), "average10")?,
        };
        let counter = |name: &str| summary.counters.get(name).copied();
        let base = Run {
            env: cell.env.clone(),
            dataset: cell.dataset.label.clone(),
            protocol: cell.protocol.clone(),
            mode,
            algo: cell.algo.clone(),
            exid,
            seed: cell.seed,
            final_return: summary.final_return,
            best: summary.best.map(|(_, best)| best),
            teacher_updates: exid.then_some(summary.teacher_updates),
            in_range: summary.final_in_range,
            curve,
            reference,
            dataset_dir: record.dataset_dir.clone(),
            map: cell.map.clone(),
            diverged: summary.diverged.is_some(),
            regularized_share: exid.then(|| counter("regularized_steps").map(|n| n as f64 / (summary.steps as f64).max(1.0))).flatten(),
            mc_checks: exid.then(|| counter("mc_checks")).flatten(),
            frozen_final: summary.frozen_final.map(|(mean, _)| mean),
        };
        if let Some(with_rules) = &summary.with_rules {
            runs.push(Run {
                algo: format!("{}+DK", base.algo),
                exid: false,
                final_return: with_rules.final_return,
                best: with_rules.best.map(|(_, best)| best),
                teacher_updates: None,
                in_range: None,
                curve: csv_column(&run.join("evaluations-with-rules.csv"), "mean_return")?,
                regularized_share: None,
                mc_checks: None,
                ..base.clone()
            });
        }
        // The behaviour controller on the same evaluation episodes (one entry per dataset, drawn
        // as a flat line at the cells' evaluation steps).
        if let Some(behaviour_evaluation) = &record.behaviour_evaluation {
            let return_ = behaviour_evaluation.mean_return;
            behaviour.entry((base.protocol.clone(), base.env.clone(), base.dataset.clone())).or_insert_with(|| Run {
                algo: BEHAVIOUR.to_string(),
                exid: false,
                seed: 0,
                final_return: return_,
                best: None,
                teacher_updates: None,
                in_range: behaviour_evaluation.mean_in_range,
                curve: base.curve.iter().map(|&(x, _)| (x, return_)).collect(),
                map: None,
                diverged: false,
                regularized_share: None,
                mc_checks: None,
                frozen_final: None,
                ..base.clone()
            });
        }
        runs.push(base);
    }
    runs.extend(behaviour.into_values());
    // Cells of different settings under the same labels (an edited spec run into the same folder)
    // would be averaged together: refuse, and say how to choose.
    let mut seen: BTreeMap<(String, String, String, String, u64), &Run> = BTreeMap::new();
    for run in &runs {
        if let Some(other) = seen.insert((run.protocol.clone(), run.env.clone(), run.dataset.clone(), run.algo.clone(), run.seed), run) {
            if keys.is_none() {
                return Err(crate::input_error!(
                    "{}: two finished cells are both {} {} {} {} seed {} (their settings differ: an edited or another spec ran into this folder); report one spec's cells with --spec SPEC",
                    dir.display(), other.env, other.dataset, other.algo, other.protocol, other.seed
                ));
            }
        }
    }
    Ok((found, finished, runs))
}

type GroupKey = (String, String, String, String); // protocol, env, dataset, algo

fn group(runs: &[Run]) -> BTreeMap<GroupKey, Vec<&Run>> {
    let mut groups: BTreeMap<GroupKey, Vec<&Run>> = BTreeMap::new();
    for run in runs {
        groups.entry((run.protocol.clone(), run.env.clone(), run.dataset.clone(), run.algo.clone())).or_default().push(run);
    }
    for runs in groups.values_mut() {
        runs.sort_by_key(|r| r.seed);
    }
    groups
}

fn seed_of(label: &str) -> u64 {
    crate::seed::derive(0, label)
}

fn summarise(key: &GroupKey, runs: &[&Run]) -> Group {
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
        final_iqm_ci: bootstrap_ci(&[finals.clone()], iqm, REPLICATES, seed_of(&label)),
        final_returns: finals,
        best_mean,
        best_std,
        teacher_updates: runs[0].exid.then(|| runs.iter().filter_map(|r| r.teacher_updates).collect()),
        diverged: runs.iter().filter(|r| r.diverged).count(),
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
fn unnormalised_tasks(runs: &[Run]) -> Vec<(String, String, String, f64, f64)> {
    let tasks: BTreeMap<(String, String, String), (f64, f64)> = runs
        .iter()
        .filter_map(|r| r.reference.filter(|reference| !scales(reference)).map(|reference| ((r.protocol.clone(), r.env.clone(), r.dataset.clone()), reference)))
        .collect();
    tasks.into_iter().map(|((protocol, env, dataset), (random, expert))| (protocol, env, dataset, random, expert)).collect()
}

/// Per protocol and algorithm: each task's normalised final returns (tasks: env × dataset).
type NormalisedTasks = BTreeMap<(String, String), BTreeMap<(String, String), Vec<f64>>>;

fn normalised_tasks(runs: &[Run]) -> NormalisedTasks {
    let mut by: BTreeMap<(String, String), BTreeMap<(String, String), Vec<f64>>> = BTreeMap::new();
    for run in runs {
        if let Some(score) = normalised(run) {
            by.entry((run.protocol.clone(), run.algo.clone())).or_default().entry((run.env.clone(), run.dataset.clone())).or_default().push(score);
        }
    }
    by
}

/// Per protocol and algorithm: the diverged runs among those the aggregates normalise.
fn diverged_normalised(runs: &[Run]) -> BTreeMap<(String, String), usize> {
    let mut counts = BTreeMap::new();
    for run in runs.iter().filter(|r| r.diverged && normalised(r).is_some()) {
        *counts.entry((run.protocol.clone(), run.algo.clone())).or_insert(0) += 1;
    }
    counts
}

fn aggregate(tasks: &NormalisedTasks, diverged: &BTreeMap<(String, String), usize>) -> Vec<Aggregate> {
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

fn improvements(groups: &[Group]) -> Vec<Improvement> {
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
                        per_task.push((group.env.clone(), group.dataset.clone(), 100.0 * (group.final_mean - other.final_mean) / other.final_mean.abs()));
                        exid_diverged += group.diverged;
                        baseline_diverged += other.diverged;
                    }
                }
                if !per_task.is_empty() {
                    let average_percent = mean(&per_task.iter().map(|t| t.2).collect::<Vec<_>>());
                    out.push(Improvement { protocol: protocol.clone(), exid: exid.to_string(), baseline: baseline.to_string(), per_task, average_percent, exid_diverged, baseline_diverged });
                }
            }
        }
    }
    out
}

fn slug(parts: &[&str]) -> String {
    parts.iter().map(|p| p.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' }).collect::<String>()).collect::<Vec<_>>().join("-")
}

fn protocol_short(mode: Protocol) -> &'static str {
    match mode {
        Protocol::Fair => "fixed budget, frozen-policy evaluations",
        Protocol::Interleaved => "interleaved, authors': online returns leak into training",
    }
}

fn protocol_caption(mode: Protocol) -> &'static str {
    match mode {
        Protocol::Fair => "fair protocol: fixed gradient budget, frozen-policy evaluations",
        Protocol::Interleaved => "interleaved (authors') protocol: online evaluation leaks into training",
    }
}

/// One series per algorithm, one point per dataset: `value_of(algo, dataset)` gives the point and
/// the per-seed values whose bootstrap 95% CI of the mean is its interval (seeded by
/// `seed_label/dataset/algo`).
fn interval_bars(algos: &[String], datasets: &[String], color_of: &dyn Fn(&str) -> plotters::style::RGBColor, seed_label: &str, value_of: impl Fn(&str, &str) -> Option<(f64, Vec<f64>)>) -> Vec<Bars> {
    algos
        .iter()
        .map(|algo| Bars {
            label: algo.clone(),
            color: color_of(algo),
            values: datasets
                .iter()
                .map(|d| {
                    value_of(algo, d).map(|(value, seeds)| {
                        let (lo, hi) = bootstrap_ci(&[seeds], mean, 2000, seed_of(&format!("{seed_label}/{d}/{algo}")));
                        (value, lo, hi)
                    })
                })
                .collect(),
        })
        .collect()
}

fn figures(runs: &[Run], groups: &[Group], tasks: &NormalisedTasks, out: &Path) -> Result<Vec<String>> {
    let dir = out.join("figures");
    let mut made = Vec::new();
    let color_of = {
        let algos: std::collections::BTreeSet<&str> = runs.iter().map(|r| r.algo.as_str()).collect();
        let algos: Vec<String> = algos.into_iter().map(str::to_string).collect();
        move |algo: &str| PALETTE[algos.iter().position(|a| a == algo).unwrap_or(0) % PALETTE.len()]
    };
    // Learning curves: mean over seeds at each evaluation, bootstrap 95% CI of the mean.
    let mut curve_sets: BTreeMap<(String, String, String), BTreeMap<String, Vec<&Run>>> = BTreeMap::new();
    for run in runs {
        curve_sets.entry((run.protocol.clone(), run.env.clone(), run.dataset.clone())).or_default().entry(run.algo.clone()).or_default().push(run);
    }
    for ((protocol, env, dataset), algos) in &curve_sets {
        let mode = algos.values().next().expect("a group has runs")[0].mode;
        let mut curves = Vec::new();
        for (algo, runs) in algos {
            let mut at: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
            for run in runs {
                for &(x, y) in &run.curve {
                    at.entry(x as i64).or_default().push(y);
                }
            }
            let points = at
                .iter()
                .map(|(&x, ys)| {
                    let (lo, hi) = bootstrap_ci(&[ys.clone()], mean, 2000, seed_of(&format!("{protocol}/{env}/{dataset}/{algo}/{x}")));
                    (x as f64, mean(ys), lo, hi)
                })
                .collect();
            let diverged = runs.iter().filter(|r| r.diverged).count();
            let label = match (algo == BEHAVIOUR, diverged) {
                (true, _) => format!("{algo} (the same episodes)"),
                (false, 0) => format!("{algo} ({} seeds)", runs.len()),
                (false, d) => format!("{algo} † ({} seeds, {d} diverged)", runs.len()),
            };
            curves.push(Curve { label, color: color_of(algo), points });
        }
        let stem = dir.join(slug(&["curves", env, dataset, protocol]));
        let x_label = match mode {
            Protocol::Fair => "gradient steps",
            Protocol::Interleaved => "episodes (one gradient step per environment step)",
        };
        let y_label = match mode {
            Protocol::Fair => "return (frozen policy, mean over seeds, 95% CI)",
            Protocol::Interleaved => "last-10 average return (mean over seeds, 95% CI)",
        };
        plot::curves(&stem, &format!("{env}, {dataset} — protocol {protocol} ({})", protocol_short(mode)), x_label, y_label, &curves)?;
        made.push(format!("figures/{}.png", stem.file_name().unwrap_or_default().to_string_lossy()));
    }
    // Final returns per dataset, one chart per env and protocol.
    let mut bar_sets: BTreeMap<(String, String), Vec<&Group>> = BTreeMap::new();
    for group in groups {
        bar_sets.entry((group.protocol.clone(), group.env.clone())).or_default().push(group);
    }
    for ((protocol, env), groups_here) in &bar_sets {
        let datasets: Vec<String> = groups_here.iter().map(|g| g.dataset.clone()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
        let algos: Vec<String> = groups_here.iter().map(|g| g.algo.clone()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
        let mut bars = interval_bars(&algos, &datasets, &color_of, &format!("bars/{protocol}/{env}"), |algo, d| {
            groups_here.iter().find(|g| g.algo == algo && g.dataset == d).map(|g| (g.final_mean, g.final_returns.clone()))
        });
        for bar in &mut bars {
            let diverged: usize = groups_here.iter().filter(|g| g.algo == bar.label).map(|g| g.diverged).sum();
            if diverged > 0 {
                bar.label = format!("{} † ({diverged} diverged)", bar.label);
            }
        }
        let stem = dir.join(slug(&["final", env, protocol]));
        let mode = groups_here[0].mode;
        plot::intervals(&stem, &format!("{env}: final return — protocol {protocol} ({})", protocol_short(mode)), "final return (mean over seeds, bootstrap 95% CI)", &datasets, &bars)?;
        made.push(format!("figures/{}.png", stem.file_name().unwrap_or_default().to_string_lossy()));
    }
    // Final in-range shares (simglucose: time in range), where the environment defines the measure:
    // the clinical figure its users read first, beside the return.
    let mut share_sets: BTreeMap<(String, String), BTreeMap<(String, String), Vec<f64>>> = BTreeMap::new();
    for run in runs {
        if let Some(share) = run.in_range {
            share_sets.entry((run.protocol.clone(), run.env.clone())).or_default().entry((run.algo.clone(), run.dataset.clone())).or_default().push(100.0 * share);
        }
    }
    for ((protocol, env), shares) in &share_sets {
        let datasets: Vec<String> = shares.keys().map(|(_, d)| d.clone()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
        let algos: Vec<String> = shares.keys().map(|(a, _)| a.clone()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
        let bars = interval_bars(&algos, &datasets, &color_of, &format!("in-range/{protocol}/{env}"), |algo, d| {
            shares.get(&(algo.to_string(), d.to_string())).map(|values| (mean(values), values.clone()))
        });
        let stem = dir.join(slug(&["in-range", env, protocol]));
        let mode = runs.iter().find(|r| &r.protocol == protocol && &r.env == env).map_or(Protocol::Fair, |r| r.mode);
        plot::intervals(&stem, &format!("{env}: final share in range — protocol {protocol} ({})", protocol_short(mode)), "in range at the final evaluation, % (mean over seeds, 95% CI)", &datasets, &bars)?;
        made.push(format!("figures/{}.png", stem.file_name().unwrap_or_default().to_string_lossy()));
    }
    // Performance profiles over normalised scores, one per protocol.
    let protocols: std::collections::BTreeSet<&String> = tasks.keys().map(|(p, _)| p).collect();
    for protocol in protocols {
        let of_protocol: Vec<(&String, Vec<Vec<f64>>)> = tasks.iter().filter(|((p, _), _)| p == protocol).map(|((_, algo), t)| (algo, t.values().cloned().collect())).collect();
        let all: Vec<f64> = of_protocol.iter().flat_map(|(_, t)| t.iter().flatten().copied()).collect();
        let (lo, hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        let (lo, hi) = (lo.min(0.0), hi.max(1.0));
        let thresholds: Vec<f64> = (0..=100).map(|i| lo + (hi - lo) * i as f64 / 100.0).collect();
        let curves: Vec<Curve> = of_protocol
            .iter()
            .map(|(algo, t)| Curve {
                label: format!("{algo} ({} tasks)", t.len()),
                color: color_of(algo),
                points: thresholds.iter().zip(stats::profile(t, &thresholds)).map(|(&x, y)| (x, y, y, y)).collect(),
            })
            .collect();
        let stem = dir.join(slug(&["profile", protocol]));
        let mode = runs.iter().find(|r| &r.protocol == protocol).map_or(Protocol::Fair, |r| r.mode);
        plot::curves(&stem, &format!("Performance profile — protocol {protocol} ({})", protocol_short(mode)), "normalised final return τ (0 random, 1 behaviour's expert)", "fraction of runs above τ", &curves)?;
        made.push(format!("figures/{}.png", stem.file_name().unwrap_or_default().to_string_lossy()));
    }
    // Coverage maps of the datasets (kept versus omitted states).
    let mut mapped: BTreeMap<(String, String), (&PathBuf, &[String; 2])> = BTreeMap::new();
    for run in runs {
        if let Some(map) = &run.map {
            mapped.entry((run.env.clone(), run.dataset.clone())).or_insert((&run.dataset_dir, map));
        }
    }
    for ((env, dataset), (data_dir, [x, y])) in mapped {
        let file = dir.join(format!("{}.png", slug(&["coverage", &env, &dataset])));
        crate::jobs::plots::plot_states(data_dir, x, y, &file)?;
        made.push(format!("figures/{}", file.file_name().unwrap_or_default().to_string_lossy()));
    }
    Ok(made)
}

/// The environments whose registry entry defines a published score, by id (none if the registry
/// cannot be read: the report then shows returns only).
fn published_scores() -> BTreeMap<String, crate::envs::Score> {
    let Ok(registry) = crate::envs::Registry::load_default() else { return BTreeMap::new() };
    registry.specs().filter_map(|s| s.score.clone().map(|score| (s.id.clone(), score))).collect()
}

fn fmt(value: f64) -> String {
    if value.is_finite() { format!("{value:.1}") } else { "–".to_string() }
}

fn markdown(report: &Report, dir: &Path, contrast_section: &str, scores: &BTreeMap<String, crate::envs::Score>) -> String {
    let mut md = String::new();
    md.push_str(&format!("# Sweep report: `{}`\n\n", crate::paths::shown(dir)));
    md.push_str(&format!("{} of {} cells finished and reported.\n\n", report.cells_finished, report.cells_found));
    md.push_str(
        "Per group: *final* is the last frozen-policy evaluation (fair protocol) or the average of the last 10 episodes \
         (interleaved); *best* the best such figure during training (reported, never used to stop); mean ± std over seeds; \
         IQM with a bootstrap 95% CI over seeds (5,000 resamples; with 3 seeds the IQM is the mean and the CI is wide). \
         \"+DK\": the agent acting by the coverage rules wherever they fire. Teacher updates are listed per seed.\n\n",
    );
    if report.groups.iter().any(|g| g.algo == BEHAVIOUR) {
        md.push_str(
            "*behaviour*: the fixed controller that made the data (its `expert`, `noisy` or `random` kind), evaluated on \
             the same evaluation episodes as the learners (`exid eval --policy controller:KIND`); one evaluation, not seeds.\n\n",
        );
    }
    let protocols: Vec<(&String, Protocol)> = {
        let mut seen: Vec<(&String, Protocol)> = Vec::new();
        for g in &report.groups {
            if !seen.iter().any(|(p, _)| *p == &g.protocol) {
                seen.push((&g.protocol, g.mode));
            }
        }
        seen
    };
    for (protocol, mode) in protocols {
        md.push_str(&format!("## Protocol `{protocol}` — {}\n\n", protocol_caption(mode)));
        let of_protocol: Vec<&Group> = report.groups.iter().filter(|g| &g.protocol == protocol).collect();
        let with_in_range = of_protocol.iter().any(|g| g.in_range.is_some());
        let with_frozen = of_protocol.iter().any(|g| g.frozen_final.is_some());
        let with_gate = of_protocol.iter().any(|g| g.regularized_share.is_some());
        let with_score = of_protocol.iter().any(|g| g.score.is_some());
        if with_score {
            let mut named: Vec<String> = of_protocol
                .iter()
                .filter(|g| g.score.is_some())
                .filter_map(|g| scores.get(&g.env).map(|s| format!("{}: {}, 100·(R − {}) / ({} − {})", g.env, s.name, s.low, s.high, s.low)))
                .collect();
            named.dedup();
            md.push_str(&format!("*score*: the final return on the environment's published scale (mean ± std over seeds); {}.\n\n", named.join("; ")));
        }
        if with_in_range {
            md.push_str("*in range*: the share of evaluation steps inside the environment's in-range measure (simglucose: time in range, CGM 70–180 mg/dL), final evaluation, % (mean ± std over seeds).\n\n");
        }
        if with_frozen {
            md.push_str("*frozen final*: the final policy of each interleaved run evaluated frozen on the fair protocol's episode seeds (mean ± std over seeds): the measure both protocols share.\n\n");
        }
        if with_gate {
            md.push_str("*L_r applied*: the share of gradient steps on which ExID's regulariser was applied, per seed; *checks*: its MC-dropout checks per seed (after the warm start the authors' mean-Q test cannot pass, so L_r applies only at check steps).\n\n");
        }
        if of_protocol.iter().any(|g| g.diverged > 0) {
            md.push_str("*diverged*: seeds whose value estimates left the data's bound, 10·max|r|/(1−γ) (final.json's `diverged`); their returns are included in every figure of the group, which is marked †. A diverged run's return is not the skill of a working learner.\n\n");
        }
        let mut header = vec!["env", "dataset", "algorithm", "seeds", "diverged", "final return", "final IQM [95% CI]", "best"];
        if with_frozen {
            header.push("frozen final");
        }
        if with_score {
            header.push("score");
        }
        if with_in_range {
            header.push("in range");
        }
        header.push("teacher updates");
        if with_gate {
            header.extend(["L_r applied", "checks"]);
        }
        md.push_str(&format!("| {} |\n|{}\n", header.join(" | "), "---|".repeat(header.len())));
        for g in &of_protocol {
            let pm = |v: Option<(f64, f64)>| v.map_or("–".to_string(), |(m, s)| format!("{} ± {}", fmt(m), fmt(s)));
            let per_seed = |values: Option<String>| values.unwrap_or_else(|| "–".to_string());
            let mut row = vec![
                g.env.clone(),
                g.dataset.clone(),
                if g.diverged > 0 { format!("{} †", g.algo) } else { g.algo.clone() },
                g.seeds.len().to_string(),
                if g.diverged > 0 { format!("**{} of {}**", g.diverged, g.seeds.len()) } else { "0".to_string() },
                format!("{} ± {}", fmt(g.final_mean), fmt(g.final_std)),
                format!("{} [{}, {}]", fmt(g.final_iqm), fmt(g.final_iqm_ci.0), fmt(g.final_iqm_ci.1)),
                pm(g.best_mean.zip(g.best_std)),
            ];
            if with_frozen {
                row.push(pm(g.frozen_final));
            }
            if with_score {
                row.push(pm(g.score));
            }
            if with_in_range {
                row.push(g.in_range.map_or("–".to_string(), |(m, s)| format!("{m:.1} ± {s:.1}")));
            }
            row.push(per_seed(g.teacher_updates.as_ref().map(|u| u.iter().map(u64::to_string).collect::<Vec<_>>().join(", "))));
            if with_gate {
                row.push(per_seed(g.regularized_share.as_ref().map(|v| v.iter().map(|x| format!("{:.1}%", 100.0 * x)).collect::<Vec<_>>().join(", "))));
                row.push(per_seed(g.mc_checks.as_ref().map(|v| v.iter().map(u64::to_string).collect::<Vec<_>>().join(", "))));
            }
            md.push_str(&format!("| {} |\n", row.join(" | ")));
        }
        let aggregate: Vec<&Aggregate> = report.aggregate.iter().filter(|a| &a.protocol == protocol).collect();
        if !aggregate.is_empty() {
            md.push_str(&format!(
                "\n### Across tasks, protocol `{protocol}`\n\nNormalised final return (R − R_random) / (R_expert − R_random), with the random and expert returns of each \
                 environment's behaviour run; IQM over all runs with a stratified-bootstrap 95% CI (runs resampled within each task).\n\n\
                 | algorithm | tasks | runs | of which diverged | IQM [95% CI] | mean |\n|---|---|---|---|---|---|\n"
            ));
            for a in aggregate {
                md.push_str(&format!("| {} | {} | {} | {} | {:.3} [{:.3}, {:.3}] | {:.3} |\n", a.algo, a.tasks, a.runs, a.diverged_runs, a.normalised_iqm, a.normalised_iqm_ci.0, a.normalised_iqm_ci.1, a.normalised_mean));
            }
        }
        let left_out: Vec<String> = report
            .unnormalised
            .iter()
            .filter(|t| &t.0 == protocol)
            .map(|(_, env, dataset, random, expert)| format!("{env} {dataset} (expert {expert:.1}, random {random:.1})"))
            .collect();
        if !left_out.is_empty() {
            md.push_str(&format!(
                "\nNot normalised, because the behaviour run's expert return is not above its random one (the scale would invert): {}.\n",
                left_out.join("; ")
            ));
        }
        let improvement: Vec<&Improvement> = report.improvement.iter().filter(|i| &i.protocol == protocol).collect();
        if !improvement.is_empty() {
            md.push_str(&format!(
                "\n### ExID's average improvement, protocol `{protocol}`\n\nThe paper's measure: per task 100 · (ExID − baseline) / |baseline| of the mean final returns, \
                 averaged over tasks. It is unstable where a baseline's return is near zero and changes meaning with the sign of the returns \
                 (MountainCar's are negative); read it beside the tables above. *diverged*: the diverged runs it includes (ExID, baseline).\n\n| ExID | baseline | tasks | average improvement | diverged | per task |\n|---|---|---|---|---|---|\n"
            ));
            for i in improvement {
                let tasks: Vec<String> = i.per_task.iter().map(|(env, dataset, v)| format!("{env} {dataset}: {v:+.1}%")).collect();
                md.push_str(&format!("| {} | {} | {} | {:+.1}% | {}, {} | {} |\n", i.exid, i.baseline, i.per_task.len(), i.average_percent, i.exid_diverged, i.baseline_diverged, tasks.join("; ")));
            }
        }
        md.push('\n');
    }
    md.push_str(contrast_section);
    if !report.figures.is_empty() {
        md.push_str("## Figures\n\nEach figure is also written as SVG beside the PNG (coverage maps: PNG only).\n\n");
        for figure in &report.figures {
            md.push_str(&format!("- [{figure}]({figure})\n"));
        }
        md.push('\n');
    }
    md
}

fn csv(report: &Report) -> String {
    let mut out = String::from("protocol,mode,env,dataset,algo,seeds,diverged,final_mean,final_std,final_iqm,final_iqm_low,final_iqm_high,best_mean,best_std,frozen_final_mean,frozen_final_std,teacher_updates,regularized_share,mc_checks,score_mean,score_std\n");
    for g in &report.groups {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            g.protocol,
            serde_json::to_value(g.mode).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default(),
            g.env,
            g.dataset,
            g.algo,
            g.seeds.len(),
            g.diverged,
            g.final_mean,
            g.final_std,
            g.final_iqm,
            g.final_iqm_ci.0,
            g.final_iqm_ci.1,
            opt(g.best_mean),
            opt(g.best_std),
            opt(g.frozen_final.map(|f| f.0)),
            opt(g.frozen_final.map(|f| f.1)),
            g.teacher_updates.as_ref().map_or(String::new(), |u| u.iter().map(u64::to_string).collect::<Vec<_>>().join(";")),
            g.regularized_share.as_ref().map_or(String::new(), |u| u.iter().map(f64::to_string).collect::<Vec<_>>().join(";")),
            g.mc_checks.as_ref().map_or(String::new(), |u| u.iter().map(u64::to_string).collect::<Vec<_>>().join(";")),
            opt(g.score.map(|s| s.0)),
            opt(g.score.map(|s| s.1)),
        ));
    }
    out
}

/// Report the sweep folder `dir` into `out` (report.md, report.csv, report.json, figures/);
/// with `keys`, only those cells (one spec's, when the folder holds several).
pub fn write(dir: &Path, out: &Path, keys: Option<&std::collections::BTreeSet<String>>, extra_markdown: &str, printer: &Printer) -> Result<Report> {
    let (found, finished, runs) = load_runs(dir, keys)?;
    if runs.is_empty() {
        return Err(crate::input_error!("{}: no finished cell to report ({found} cells found)", dir.display()));
    }
    let grouped = group(&runs);
    let mut groups: Vec<Group> = grouped.iter().map(|(key, runs)| summarise(key, runs)).collect();
    let scores = published_scores();
    for g in &mut groups {
        if let Some(score) = scores.get(&g.env) {
            g.score = Some(crate::eval::mean_std(&g.final_returns.iter().map(|r| score.of(*r)).collect::<Vec<_>>()));
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let tasks = normalised_tasks(&runs);
    let figures = figures(&runs, &groups, &tasks, out)?;
    let contrasts = contrast::contrasts(&grouped);
    let contrast_section = contrast::markdown(&contrasts, &grouped);
    let report = Report { cells_found: found, cells_finished: finished, aggregate: aggregate(&tasks, &diverged_normalised(&runs)), improvement: improvements(&groups), contrasts, unnormalised: unnormalised_tasks(&runs), groups, figures };
    let provenance = crate::provenance::Provenance::collect();
    let md = format!("{}{extra_markdown}## Made by\n\n{}", markdown(&report, dir, &contrast_section, &scores), provenance.markdown());
    crate::fsio::write_atomic(&out.join("report.md"), md.as_bytes())?;
    crate::fsio::write_atomic(&out.join("report.csv"), csv(&report).as_bytes())?;
    let json = serde_json::json!({ "report": report, "provenance": provenance });
    crate::fsio::write_atomic(&out.join("report.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
    printer.note(format!("{} groups from {} finished cells; {} figures", report.groups.len(), finished, report.figures.len()));
    Ok(report)
}

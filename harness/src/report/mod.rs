//! `exid report`: a sweep folder's finished cells as tables (Markdown, CSV, JSON) and figures
//! (PNG and SVG), per environment × dataset × algorithm and protocol.
//!
//! Per group of seeds: final and best return (mean ± std), the IQM of the final returns with a
//! bootstrap 95% CI, teacher-update counts. Across tasks (env × dataset): the IQM of normalised
//! final returns, (R − R_random) / (R_expert − R_random) with the behaviour run's own random and
//! expert returns, with stratified-bootstrap CIs; ExID's average improvement over each baseline
//! as the paper computes it; performance profiles. Nothing here depends on wall time or on the
//! order cells finished in, so two sweeps with the same results give identical reports.

mod aggregate;
pub mod contrast;
mod figures;
mod load;
mod markdown;
pub mod stats;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::printer::Printer;
use crate::run::settings::Protocol;
use aggregate::{aggregate, diverged_normalised, group, improvements, normalised_tasks, summarise, unnormalised_tasks};
use figures::figures;
use load::load;
use markdown::{csv, markdown, published_scores};

/// The label of a fixed behaviour controller evaluated on the learners' episodes (simglucose).
pub const BEHAVIOUR: &str = "behaviour";

/// The suffix of a learner's "+DK" evaluation: its agent acting by the coverage rules wherever
/// they fire.
const WITH_RULES: &str = "+DK";

fn acts_by_rules(algo: &str) -> bool {
    algo.ends_with(WITH_RULES)
}

/// One finished cell (or its "+DK" evaluation, or its data's behaviour controller) as the report
/// sees it; a report keeps every one in its runs.json, from which reports of several parts merge.
#[derive(Debug, Clone, Serialize, Deserialize)]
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
    map: Option<[String; 2]>,
    /// Where the run was read from: its dataset (for the coverage map) in a sweep folder, or the
    /// report folder whose runs.json holds it (and whose figures hold that map).
    #[serde(skip, default)]
    source: Source,
    /// The run's value estimates left the data's bound (final.json's `diverged`).
    diverged: bool,
    /// ExID: the share of gradient steps that applied its regulariser, and its MC-dropout checks.
    regularized_share: Option<f64>,
    mc_checks: Option<u64>,
    /// Interleaved protocol: the final policy's frozen evaluation on the fair protocol's episodes.
    frozen_final: Option<f64>,
    /// ExID: how well its teacher learned the rules (absent in runs whose cell predates the record).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    teacher: Option<crate::algos::teacher::Agreement>,
}

/// Where a run was read from (not in runs.json: a merged report names its own sources).
#[derive(Debug, Clone, Default)]
struct Source {
    /// The sweep folder or report folder given to `exid report`.
    folder: PathBuf,
    /// A sweep cell's dataset folder, to draw its coverage map from; none for a report folder's
    /// runs, whose map is that report's figure.
    dataset_dir: Option<PathBuf>,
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
    /// Seeds whose learner broke down (non-finite values, [`BrokenRun`]): not in `seeds` or any
    /// figure of the group, which has none of their returns.
    #[serde(skip_serializing_if = "is_zero")]
    pub broke_down: usize,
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

fn is_zero(count: &usize) -> bool {
    *count == 0
}

/// One teacher of the ExID runs of a protocol and environment, and how well it learned its rules.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TeacherRow {
    pub protocol: String,
    pub env: String,
    /// The ExID algorithms (labels) whose runs it taught.
    pub algos: Vec<String>,
    pub runs: usize,
    pub agreement: crate::algos::teacher::Agreement,
}

/// The distinct teachers of the ExID runs, in the runs' order; and how many ExID runs name none
/// (their cells predate the record).
fn teachers(runs: &[Run]) -> (Vec<TeacherRow>, usize) {
    let mut rows: Vec<TeacherRow> = Vec::new();
    let mut unrecorded = 0;
    for run in runs.iter().filter(|r| r.exid) {
        let Some(agreement) = &run.teacher else {
            unrecorded += 1;
            continue;
        };
        match rows.iter_mut().find(|t| t.protocol == run.protocol && t.env == run.env && &t.agreement == agreement) {
            Some(row) => {
                row.runs += 1;
                if !row.algos.contains(&run.algo) {
                    row.algos.push(run.algo.clone());
                }
            }
            None => rows.push(TeacherRow { protocol: run.protocol.clone(), env: run.env.clone(), algos: vec![run.algo.clone()], runs: 1, agreement: agreement.clone() }),
        }
    }
    (rows, unrecorded)
}

/// A finished cell whose learner broke down (final.json's `broke_down`): training stopped where
/// its values became non-finite, and it has no return to average.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BrokenRun {
    pub protocol: String,
    pub env: String,
    pub dataset: String,
    pub algo: String,
    pub seed: u64,
    pub breakdown: crate::run::Breakdown,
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
    /// Per task (env, dataset): 100 · (ExID − baseline) / |baseline| of the mean final returns;
    /// `None` (null in JSON) where the baseline's mean is 0 and the ratio has no value.
    pub per_task: Vec<(String, String, Option<f64>)>,
    /// The mean over the tasks that have a value; `None` where none has.
    pub average_percent: Option<f64>,
    /// Diverged runs among the ExID groups and the baseline groups compared.
    pub exid_diverged: usize,
    pub baseline_diverged: usize,
}

/// Finished cells made by one maker (their run.json); no maker for cells without a run.json
/// (made by hand, or by other tools).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MadeBy {
    #[serde(flatten)]
    pub maker: Option<Maker>,
    pub cells: usize,
}

/// The commit, CPU and numerical path that made a run (its run.json's provenance).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq, PartialOrd, Ord)]
pub struct Maker {
    pub commit: String,
    pub cpu: String,
    /// None in records older than the portable numerical path.
    pub numerics: Option<String>,
}

#[derive(Debug, Serialize)]
pub struct Report {
    /// The cells in scope: those the spec plans (with --spec), else the cell folders found.
    pub cells_found: usize,
    pub cells_finished: usize,
    /// Who made the finished cells' bits: one entry unless a sweep was resumed by another commit,
    /// on another machine or numerical path (a cluster's mixed nodes, a later session).
    pub made_by: Vec<MadeBy>,
    pub groups: Vec<Group>,
    /// Finished cells that broke down, apart from every group's figures.
    pub broke_down: Vec<BrokenRun>,
    pub aggregate: Vec<Aggregate>,
    pub improvement: Vec<Improvement>,
    /// ExID's variants minus CQL, per protocol, task and measure (`contrast`).
    pub contrasts: Vec<contrast::Contrast>,
    /// The fair protocol's contrasts at every evaluation step (`contrast::by_step`).
    pub contrasts_by_step: Vec<contrast::StepContrast>,
    /// ExID's teachers and how well they learned their rules, with the count of ExID runs whose
    /// cells predate that record.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub teachers: Vec<TeacherRow>,
    #[serde(skip_serializing_if = "is_zero")]
    pub teachers_unrecorded: usize,
    /// Tasks (protocol, env, dataset, R_random, R_expert) whose expert return is not above the
    /// random one: left out of the normalised aggregates and profiles.
    pub unnormalised: Vec<(String, String, String, f64, f64)>,
    pub figures: Vec<String>,
}
type GroupKey = (String, String, String, String); // protocol, env, dataset, algo
fn seed_of(label: &str) -> u64 {
    crate::seed::derive(0, label)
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
/// Report the folders `sources` into `out` (report.md, report.csv, report.json, runs.json,
/// figures/): each a sweep folder, whose finished cells are read (those of `keys`, if given: one
/// spec's, when the folder holds several, which `scope` says in words under the title), or a
/// report folder, whose runs.json holds the runs its report read. The report of several folders
/// is the report one folder holding all their cells would give.
pub fn write(sources: &[PathBuf], out: &Path, keys: Option<&std::collections::BTreeSet<String>>, scope: &str, extra_markdown: &str, printer: &Printer) -> Result<Report> {
    let loaded = load(sources, keys, scope)?;
    if loaded.runs.is_empty() && loaded.broke_down.is_empty() {
        return Err(crate::input_error!("{}: no finished cell to report (of {} cells)", shown_sources(sources), loaded.found));
    }
    let runs_file = serde_json::to_string(&load::RunsFile::of(&loaded))?;
    let load::Loaded { found, finished, runs, broke_down, made_by, parts } = loaded;
    let grouped = group(&runs);
    let mut groups: Vec<Group> = grouped.iter().map(|(key, runs)| summarise(key, runs)).collect();
    for broken in &broke_down {
        if let Some(g) = groups.iter_mut().find(|g| (&g.protocol, &g.env, &g.dataset, &g.algo) == (&broken.protocol, &broken.env, &broken.dataset, &broken.algo)) {
            g.broke_down += 1;
        }
    }
    let scores = published_scores();
    for g in &mut groups {
        if let Some(score) = scores.get(&g.env) {
            g.score = Some(crate::eval::mean_std(&g.final_returns.iter().map(|r| score.of(*r)).collect::<Vec<_>>()));
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let tasks = normalised_tasks(&runs);
    let diverged = diverged_normalised(&runs);
    let figures = figures(&runs, &groups, &tasks, &diverged, out)?;
    let contrasts = contrast::contrasts(&grouped);
    let contrasts_by_step = contrast::by_step(&grouped);
    let contrast_section = contrast::markdown(&contrasts, &contrasts_by_step, &grouped);
    let (teachers, teachers_unrecorded) = teachers(&runs);
    let report = Report {
        cells_found: found,
        cells_finished: finished,
        made_by,
        broke_down,
        aggregate: aggregate(&tasks, &diverged),
        improvement: improvements(&groups),
        contrasts,
        contrasts_by_step,
        teachers,
        teachers_unrecorded,
        unnormalised: unnormalised_tasks(&runs),
        groups,
        figures,
    };
    let provenance = crate::provenance::Provenance::collect();
    let md = format!("{}{extra_markdown}## Made by\n\n{}", markdown(&report, &shown_sources(sources), scope, &parts, &contrast_section, &scores), provenance.markdown());
    crate::fsio::write_atomic(&out.join("report.md"), md.as_bytes())?;
    crate::fsio::write_atomic(&out.join("report.csv"), csv(&report).as_bytes())?;
    let json = serde_json::json!({ "report": report, "provenance": provenance });
    crate::fsio::write_atomic(&out.join("report.json"), serde_json::to_string_pretty(&json)?.as_bytes())?;
    crate::fsio::write_atomic(&out.join(load::RUNS_FILE), runs_file.as_bytes())?;
    printer.note(format!("{} groups from {} finished cells; {} figures", report.groups.len(), finished, report.figures.len()));
    Ok(report)
}

/// The folders a report reads, as its title names them.
fn shown_sources(sources: &[PathBuf]) -> String {
    sources.iter().map(|s| format!("`{}`", crate::paths::shown(s))).collect::<Vec<_>>().join(", ")
}

//! The report's input: a sweep folder's finished cells (cell.json, final.json, the evaluation
//! CSVs) read into [`Run`]s, with their "+DK" evaluations and behaviour controllers, and who
//! made each cell's bits (run.json's commit, CPU and numerical path); or the same, as an earlier
//! report kept it in its runs.json. Several folders' runs merge into one report (a suite run in
//! parts, on several days or machines, whose work folders need not survive).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::{BEHAVIOUR, BrokenRun, MadeBy, Maker, Run, Source};
use crate::run::settings::Protocol;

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

/// run.json as the report reads it: what made the run's bits.
#[derive(Debug, serde::Deserialize)]
struct RunMadeBy {
    provenance: ProvenanceView,
}

#[derive(Debug, serde::Deserialize)]
struct ProvenanceView {
    git_commit: String,
    machine: crate::provenance::Machine,
    /// Absent from records older than the portable numerical path.
    numerics: Option<crate::numerics::Numerics>,
}

impl ProvenanceView {
    fn maker(&self) -> Maker {
        let numerics = self.numerics.as_ref().map(|n| format!("{:?}", n.mode).to_lowercase());
        Maker { commit: self.git_commit.clone(), cpu: self.machine.cpu.clone(), numerics }
    }
}

/// What a sweep folder holds for the report.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(super) struct Loaded {
    /// The cells in scope: those the spec plans (with --spec), else the cell folders found.
    pub found: usize,
    pub finished: usize,
    pub runs: Vec<Run>,
    pub broke_down: Vec<BrokenRun>,
    /// Finished cells per (commit, CPU, numerical path), most first.
    pub made_by: Vec<MadeBy>,
    /// The sweep folders the cells were read from, each with its scope and counts (a report
    /// merged from others lists theirs).
    #[serde(default)]
    pub parts: Vec<Part>,
}

/// One sweep folder's share of a report.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub(super) struct Part {
    /// The sweep folder, as the report that read its cells named it.
    pub cells: String,
    /// The report folder these runs were merged from (none where the cells were read directly).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub report: Option<String>,
    /// Which of the folder's cells, in words (`exid report --spec … --only …`); empty for all.
    pub scope: String,
    pub found: usize,
    pub finished: usize,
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

/// The finished cells under `dir` (of `keys`, if given, which `scope` says in words): how many
/// cells are in scope (the keys planned, else the cell folders found), how many finished, their
/// runs, and those of them whose learner broke down (no return to report).
fn load_runs(dir: &Path, keys: Option<&std::collections::BTreeSet<String>>, scope: &str) -> Result<Loaded> {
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
    let mut broke_down = Vec::new();
    let mut behaviour: BTreeMap<(String, String, String), Run> = BTreeMap::new();
    // With a spec the report counts the cells it plans, begun or not, so that a report of a sweep
    // still running (or of cells lost with a work folder) says how much of it is missing.
    let found = keys.map_or(cell_dirs.len(), |keys| keys.len());
    let mut finished = 0;
    let mut made_by: BTreeMap<Option<Maker>, usize> = BTreeMap::new();
    for cell_dir in cell_dirs {
        let final_file = cell_dir.join("run/final.json");
        if !final_file.is_file() {
            continue;
        }
        finished += 1;
        // A cell folder without run.json (made by hand, or by other tools) has no maker to name.
        let run_record = cell_dir.join("run/run.json");
        let maker = match run_record.is_file() {
            true => Some(crate::jobs::records::read::<RunMadeBy>(&run_record, "run record")?.provenance.maker()),
            false => None,
        };
        *made_by.entry(maker).or_default() += 1;
        let record: CellView = crate::jobs::records::read(&cell_dir.join("cell.json"), "sweep cell record")?;
        let summary: crate::run::Summary = crate::jobs::records::read(&final_file, "run summary")?;
        let cell = &record.cell;
        let mode = cell.settings.protocol;
        let final_return = match (&summary.broke_down, summary.final_return) {
            (Some(breakdown), _) => {
                broke_down.push(BrokenRun { protocol: cell.protocol.clone(), env: cell.env.clone(), dataset: cell.dataset.label.clone(), algo: cell.algo.clone(), seed: cell.seed, breakdown: breakdown.clone() });
                continue;
            }
            (None, Some(final_return)) => final_return,
            (None, None) => return Err(crate::input_error!("{}: a run summary without a final return must say where it broke down (`broke_down`)", final_file.display())),
        };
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
            final_return,
            best: summary.best.map(|(_, best)| best),
            teacher_updates: exid.then_some(summary.teacher_updates),
            in_range: summary.final_in_range,
            curve,
            reference,
            source: Source { folder: dir.to_path_buf(), dataset_dir: Some(record.dataset_dir.clone()) },
            map: cell.map.clone(),
            diverged: summary.diverged.is_some(),
            regularized_share: exid.then(|| counter("regularized_steps").map(|n| n as f64 / (summary.steps as f64).max(1.0))).flatten(),
            mc_checks: exid.then(|| counter("mc_checks")).flatten(),
            frozen_final: summary.frozen_final.map(|(mean, _)| mean),
            teacher: exid.then(|| record.teacher_agreement.clone()).flatten(),
        };
        if let Some(with_rules) = &summary.with_rules {
            runs.push(Run {
                algo: format!("{}{}", base.algo, super::WITH_RULES),
                exid: false,
                final_return: with_rules.final_return,
                best: with_rules.best.map(|(_, best)| best),
                teacher_updates: None,
                in_range: None,
                curve: csv_column(&run.join("evaluations-with-rules.csv"), "mean_return")?,
                regularized_share: None,
                mc_checks: None,
                teacher: None,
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
                teacher: None,
                ..base.clone()
            });
        }
        runs.push(base);
    }
    runs.extend(behaviour.into_values());
    let parts = vec![Part { cells: crate::paths::shown(dir), report: None, scope: scope.to_string(), found, finished }];
    Ok(Loaded { found, finished, runs, broke_down, made_by: most_first(made_by), parts })
}

/// Makers with their cell counts, most cells first (ties in the makers' order).
fn most_first(made_by: BTreeMap<Option<Maker>, usize>) -> Vec<MadeBy> {
    let mut made_by: Vec<MadeBy> = made_by.into_iter().map(|(maker, cells)| MadeBy { maker, cells }).collect();
    made_by.sort_by_key(|m| std::cmp::Reverse(m.cells));
    made_by
}

/// The file in a report folder that keeps the runs the report read.
pub(super) const RUNS_FILE: &str = "runs.json";

/// runs.json: what a report read, to merge with other reports' runs later.
#[derive(serde::Serialize, serde::Deserialize)]
pub(super) struct RunsFile {
    /// Bumped when the runs' fields change meaning; a report refuses a format it does not know.
    format: u32,
    #[serde(flatten)]
    loaded: Loaded,
}

const RUNS_FORMAT: u32 = 1;

impl RunsFile {
    pub(super) fn of(loaded: &Loaded) -> RunsFile {
        RunsFile { format: RUNS_FORMAT, loaded: loaded.clone() }
    }
}

/// A report folder's runs, as its report read them.
fn load_report(dir: &Path) -> Result<Loaded> {
    let file = dir.join(RUNS_FILE);
    let text = std::fs::read_to_string(&file).map_err(|e| crate::input_error!("{}: cannot read ({e})", file.display()))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| crate::input_error!("{}: malformed runs file: {e}", file.display()))?;
    let format = value.get("format").and_then(|f| f.as_u64());
    if format != Some(RUNS_FORMAT as u64) {
        return Err(crate::input_error!("{}: not a runs file of format {RUNS_FORMAT} (found {}); report its sweep folder again with this exid", file.display(), format.map_or("none".to_string(), |f| f.to_string())));
    }
    let RunsFile { mut loaded, .. } = serde_json::from_value(value).map_err(|e| crate::input_error!("{}: malformed runs file: {e}", file.display()))?;
    for run in &mut loaded.runs {
        run.source = Source { folder: dir.to_path_buf(), dataset_dir: None };
    }
    for part in loaded.parts.iter_mut().filter(|part| part.report.is_none()) {
        part.report = Some(crate::paths::shown(dir));
    }
    Ok(loaded)
}

/// Every folder's runs, merged: a sweep folder (`cells/`) is read cell by cell (those of `keys`,
/// if given), a report folder from its runs.json. A run (protocol, env, dataset, algorithm, seed)
/// may come from one place only; a dataset's behaviour controller is the same in every folder
/// that evaluated it, and counted once.
pub(super) fn load(sources: &[PathBuf], keys: Option<&std::collections::BTreeSet<String>>, scope: &str) -> Result<Loaded> {
    let mut merged = Loaded { found: 0, finished: 0, runs: Vec::new(), broke_down: Vec::new(), made_by: Vec::new(), parts: Vec::new() };
    let mut made_by: BTreeMap<Option<Maker>, usize> = BTreeMap::new();
    let mut behaviour_seen = std::collections::BTreeSet::new();
    let mut given = std::collections::BTreeSet::new();
    for dir in sources {
        if !given.insert(dir.canonicalize().unwrap_or_else(|_| dir.clone())) {
            return Err(crate::input_error!("{}: given twice; name each folder once", dir.display()));
        }
        let loaded = if dir.join("cells").is_dir() {
            load_runs(dir, keys, scope)?
        } else if dir.join(RUNS_FILE).is_file() {
            if keys.is_some() {
                return Err(crate::input_error!("{}: a report folder's runs were chosen when it was made; --spec and --only choose cells of sweep folders only", dir.display()));
            }
            load_report(dir)?
        } else if dir.join("report.json").is_file() {
            return Err(crate::input_error!("{}: a report made before reports kept their runs ({RUNS_FILE}); report its sweep folder again to merge it", dir.display()));
        } else {
            return Err(crate::input_error!("{}: neither a sweep folder (no cells/; `exid sweep SPEC --out DIR` makes one) nor a report folder (no {RUNS_FILE}; `exid report` writes one)", dir.display()));
        };
        merged.found += loaded.found;
        merged.finished += loaded.finished;
        merged.broke_down.extend(loaded.broke_down);
        merged.parts.extend(loaded.parts);
        for m in loaded.made_by {
            *made_by.entry(m.maker).or_default() += m.cells;
        }
        for run in loaded.runs {
            if run.algo != BEHAVIOUR || behaviour_seen.insert((run.protocol.clone(), run.env.clone(), run.dataset.clone())) {
                merged.runs.push(run);
            }
        }
    }
    merged.made_by = most_first(made_by);
    // Every sweep folder of a spec counts the spec's cells; together they plan them once.
    if let Some(keys) = keys {
        merged.found = keys.len();
    }
    // Cells of different settings under the same labels (an edited spec run into the same folder,
    // or two folders holding the same run) would be averaged together: refuse, and say how to choose.
    let mut seen: BTreeMap<(String, String, String, String, u64), &Run> = BTreeMap::new();
    for run in &merged.runs {
        if let Some(other) = seen.insert((run.protocol.clone(), run.env.clone(), run.dataset.clone(), run.algo.clone(), run.seed), run) {
            let what = format!("{} {} {} {} seed {}", other.env, other.dataset, other.algo, other.protocol, other.seed);
            return Err(match other.source.folder == run.source.folder {
                true => crate::input_error!(
                    "{}: two finished cells are both {what} (their settings differ: an edited or another spec ran into this folder); report one spec's cells with --spec SPEC",
                    run.source.folder.display()
                ),
                false => crate::input_error!("{} and {} both hold {what}: report each run from one folder only", other.source.folder.display(), run.source.folder.display()),
            });
        }
    }
    Ok(merged)
}

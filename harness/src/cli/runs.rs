//! `exid runs table`: the finished runs under a folder, grouped by protocol, environment,
//! dataset and algorithm, as a Markdown table (mean ± std over seeds). Runs of one algorithm
//! whose settings differ (ExID's forms, the interleaved protocol with and without the pause)
//! are never pooled: each variant is its own row, labelled by the settings that tell it apart.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Subcommand;

use crate::jobs::records;
use crate::printer::Printer;

#[derive(Debug, Subcommand)]
pub enum RunsCommand {
    /// Summarise every finished run under a folder (and any `with-rules.json` evaluations beside
    /// them, as "+DK" rows) into a Markdown table.
    Table {
        /// The folder holding run folders (searched recursively for run.json).
        runs: PathBuf,
        /// The Markdown file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// What a trained agent does on a dataset's states, beside what the data did there: action
    /// shares (discrete) or quartiles per action dimension (continuous), optionally regressed on a
    /// state feature (does the policy follow it, or has it settled on one action?).
    Actions {
        /// The run folder (its final checkpoint's agent, greedy and frozen).
        run: PathBuf,
        /// The dataset whose states the agent acts on.
        #[arg(long)]
        dataset: PathBuf,
        /// Continuous: also the slope and correlation of each action dimension on this feature.
        #[arg(long)]
        feature: Option<String>,
        /// Also write the numbers as JSON here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Default)]
struct Group {
    /// The learner (None for a "+DK" row, which evaluates the rules beside it).
    algo: Option<crate::algos::Algo>,
    seeds: Vec<u64>,
    finals: Vec<f64>,
    bests: Vec<f64>,
    teacher_updates: Vec<u64>,
    diverged: usize,
    /// Seeds whose learner broke down (non-finite values): no return, in `seeds` but not `finals`.
    broke_down: usize,
    steps: Vec<u64>,
    /// The environment's in-range measure at the final evaluation (simglucose: time in range).
    in_range: Vec<f64>,
}

fn find_runs(dir: &Path, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut entries: Vec<PathBuf> = entries.filter_map(|e| e.ok()).map(|e| e.path()).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            if path.join("run.json").is_file() {
                found.push(path.clone());
            }
            find_runs(&path, found);
        }
    }
}

pub fn run(command: RunsCommand, printer: &Printer) -> Result<()> {
    match command {
        RunsCommand::Table { runs, out } => table(&runs, &out, printer),
        RunsCommand::Actions { run, dataset, feature, out } => {
            let probe = crate::jobs::actions::actions(&run, &dataset, feature.as_deref())?;
            printer.result(actions_text(&run, &dataset, &probe));
            if let Some(out) = out {
                let record = serde_json::json!({ "run": run, "dataset": dataset, "probe": probe, "provenance": crate::provenance::Provenance::collect() });
                crate::fsio::write_atomic(&out, serde_json::to_string_pretty(&record)?.as_bytes())?;
            }
            Ok(())
        }
    }
}

fn actions_text(run: &Path, dataset: &Path, probe: &crate::jobs::actions::ActionsProbe) -> String {
    use crate::jobs::actions::ActionsOnStates;
    let head = format!("{} on the {} states of {}:", run.display(), probe.states, dataset.display());
    match &probe.actions {
        ActionsOnStates::Discrete { names, agent_share, data_share, agrees_with_data } => {
            let shares = |s: &[f64]| names.iter().zip(s).map(|(n, v)| format!("{n} {:.1}%", 100.0 * v)).collect::<Vec<_>>().join(", ");
            format!("{head}\n  agent: {}\n  data:  {}\n  the agent takes the data's action on {:.1}% of them", shares(agent_share), shares(data_share), 100.0 * agrees_with_data)
        }
        ActionsOnStates::Continuous { dimensions, feature } => {
            let q = |q: &[f64; 3]| format!("{:.4} / {:.4} / {:.4}", q[0], q[1], q[2]);
            let mut text = format!("{head} quartiles (25% / median / 75%) per action dimension");
            for d in dimensions {
                text += &format!("\n  {}: agent {}, data {}", d.name, q(&d.agent_quartiles), q(&d.data_quartiles));
                if let (Some(feature), Some(agent), Some(data)) = (feature, d.agent_on_feature, d.data_on_feature) {
                    text += &format!("; on {feature}: agent slope {:.3e} (correlation {:.2}), data slope {:.3e} (correlation {:.2})", agent.slope, agent.correlation, data.slope, data.correlation);
                }
            }
            text
        }
    }
}

fn table(runs: &Path, out: &Path, printer: &Printer) -> Result<()> {
    let runs = runs.to_path_buf();
    let mut dirs = Vec::new();
    if runs.join("run.json").is_file() {
        dirs.push(runs.clone()); // one run folder, given itself
    }
    find_runs(&runs, &mut dirs);
    if !runs.is_dir() {
        return Err(crate::input_error!("{} is not a folder (name a run folder or a folder of runs)", runs.display()));
    }
    if dirs.is_empty() {
        return Err(crate::input_error!("no run folders (run.json) under {}", runs.display()));
    }
    let mut finished = Vec::new();
    let mut unfinished = Vec::new();
    for dir in &dirs {
        if !dir.join("final.json").is_file() {
            unfinished.push(crate::paths::shown(dir));
            continue;
        }
        let summary: crate::run::Summary = records::read(&dir.join("final.json"), "run summary")?;
        let identity = records::read::<records::RunRecord>(&dir.join("run.json"), "run record")?.identity;
        finished.push((dir, summary, identity));
    }
    let labels = variant_labels(&runs, &finished);
    let mut groups: BTreeMap<(String, String, String, String, String), Group> = BTreeMap::new();
    for ((dir, summary, identity), label) in finished.iter().zip(labels) {
        let protocol = identity.settings.protocol.name().to_string();
        let env = identity.env.clone();
        let dataset = crate::paths::shown(&identity.dataset.dir);
        let seed = identity.seed;
        let suite = suite_of(&runs, dir);
        let mut add = |algo_is_dk: bool, final_return: Option<f64>, best: Option<f64>, updates: u64| {
            let dk = if algo_is_dk { "+DK" } else { "" };
            let row = format!("{}{dk}{label}", identity.algo.name());
            let group = groups.entry((suite.clone(), protocol.clone(), env.clone(), dataset.clone(), row)).or_default();
            group.algo = (!algo_is_dk).then_some(identity.algo);
            group.seeds.push(seed);
            group.finals.extend(final_return);
            group.broke_down += (!algo_is_dk && summary.broke_down.is_some()) as usize;
            if let Some(best) = best {
                group.bests.push(best);
            }
            group.teacher_updates.push(updates);
            group.diverged += (!algo_is_dk && (summary.diverged.is_some() || summary.broke_down.is_some())) as usize;
            group.steps.push(summary.steps);
            if let Some(share) = summary.final_in_range.filter(|_| !algo_is_dk) {
                group.in_range.push(100.0 * share);
            }
        };
        add(false, summary.final_return, summary.best.map(|(_, best)| best), summary.teacher_updates);
        let with_rules = dir.join("with-rules.json");
        if with_rules.is_file() {
            let evaluation: EvalFile = records::read(&with_rules, "evaluation file (exid eval --out)")?;
            add(true, Some(evaluation.report.mean_return), None, 0);
        }
    }
    // Returns to the report's digits (two significant below 1: MiniGrid's lie in [0, 1]); shares in range, in %, to one.
    let ms = |values: &[f64]| {
        let (mean, std) = crate::eval::mean_std(values);
        if values.is_empty() { "–".to_string() } else { format!("{} ± {}", crate::eval::figure(mean), crate::eval::figure(std)) }
    };
    let percent = |values: &[f64]| {
        let (mean, std) = crate::eval::mean_std(values);
        if values.is_empty() { "–".to_string() } else { format!("{mean:.1} ± {std:.1}") }
    };
    let with_in_range = groups.values().any(|g| !g.in_range.is_empty());
    let mut text = String::from(if with_in_range { "# Learners\n\n" } else { "# Discrete learners\n\n" });
    text.push_str(
        "Mean ± standard deviation over run seeds. **fair**: the same fixed budget of gradient steps for every \
         algorithm; *final* is the last frozen-policy evaluation (10 episodes with the same fixed reset seeds for \
         every algorithm), *best* the best of the evaluations made every `eval_every` steps (reported, never used \
         to stop). **interleaved**: the ExID authors' protocol, one gradient step before every step of a greedy \
         evaluation episode (online information leaks into training; ExID alone pauses above a return \
         threshold); *final* is the average of the last 10 episodes, *best* the best such average. \"+DK\": the \
         agent acting by the rules wherever they fire. Teacher updates are per seed. *suite*: the first folder \
         below the table's root that holds the run (`.` for runs directly under it). *diverged*: runs whose value estimates left the \
         data's bound, 10·max|r|/(1−γ) (final.json's `diverged`), marked †: their returns are not a working \
         learner's; *broke down*: of those, runs whose values became non-finite (NaN or ±inf; final.json's \
         `broke_down`): they stopped there and have no return, so the group's returns are over its other seeds. \
         *algorithm* `[field=value, …]`: runs of one algorithm whose settings differ, one row per variant, \
         named by the fields that differ.\n\n",
    );
    if with_in_range {
        text.push_str("*in range*: the environment's in-range measure at the final evaluation, in % of steps (simglucose: time in range, CGM 70–180 mg/dL).\n\n");
        text.push_str("| suite | protocol | env | dataset | algorithm | seeds | diverged | final return | best | in range | gradient steps | teacher updates |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    } else {
        text.push_str("| suite | protocol | env | dataset | algorithm | seeds | diverged | final return | best | gradient steps | teacher updates |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    }
    for ((suite, protocol, env, dataset, algo), g) in &groups {
        let updates = if g.algo.is_some_and(crate::algos::Algo::needs_teacher) { g.teacher_updates.iter().map(|u| u.to_string()).collect::<Vec<_>>().join(", ") } else { "–".into() };
        let steps = if g.algo.is_none() { "–".into() } else { format!("{:.0}", g.steps.iter().sum::<u64>() as f64 / g.steps.len().max(1) as f64) };
        let in_range = if with_in_range { format!(" {} |", percent(&g.in_range)) } else { String::new() };
        let broke_down = if g.broke_down > 0 { format!(" ({} broke down)", g.broke_down) } else { String::new() };
        let (mark, diverged) = if g.diverged > 0 { (" †", format!("**{} of {}**{broke_down}", g.diverged, g.seeds.len())) } else { ("", "0".to_string()) };
        text.push_str(&format!("| {suite} | {protocol} | {env} | `{dataset}` | {algo}{mark} | {} | {diverged} | {} | {} |{in_range} {steps} | {updates} |\n", g.seeds.len(), ms(&g.finals), ms(&g.bests)));
    }
    if !unfinished.is_empty() {
        text.push_str(&format!("\nUnfinished runs left out: {}.\n", unfinished.join(", ")));
    }
    text.push_str("\n## Made by\n\n");
    text.push_str(&crate::provenance::Provenance::collect().markdown());
    crate::fsio::write_atomic(out, text.as_bytes())?;
    printer.result(text.trim_end());
    Ok(())
}

/// The suite of a run: the first folder under the runs root that holds it (e.g. fair,
/// interleaved, or `--seeds`' OUT); "." for a run directly under the root, so that the seed
/// folders of `exid train --seeds … --out OUT` table as one group under `runs table OUT`.
fn suite_of(root: &Path, dir: &Path) -> String {
    let within = dir.strip_prefix(root).map(|p| p.components().collect::<Vec<_>>()).unwrap_or_default();
    match within.as_slice() {
        [first, _, ..] => first.as_os_str().to_string_lossy().into_owned(),
        _ => ".".to_string(),
    }
}

/// What makes a run this run beyond its row's key and its seed: the learner's settings, the
/// training settings, the knowledge and the dynamics model, as dotted paths and their values.
fn variant_fields(identity: &records::RunIdentity) -> BTreeMap<String, String> {
    fn flatten(path: String, value: &serde_json::Value, out: &mut BTreeMap<String, String>) {
        match value {
            serde_json::Value::Object(map) => map.iter().for_each(|(key, value)| flatten(if path.is_empty() { key.clone() } else { format!("{path}.{key}") }, value, out)),
            other => {
                out.insert(path, other.to_string().trim_matches('"').to_string());
            }
        }
    }
    let whole = serde_json::json!({ "config": identity.config, "settings": identity.settings, "knowledge": identity.knowledge, "dynamics": identity.dynamics });
    let mut fields = BTreeMap::new();
    flatten(String::new(), &whole, &mut fields);
    fields
}

/// Each run's label within its row: empty where every run of the row's key (suite, protocol,
/// environment, dataset, algorithm) is alike but for its seed, else ` [field=value, …]` over the
/// fields in which the key's runs differ (a field by its last name where that is unambiguous).
fn variant_labels(root: &Path, runs: &[(&PathBuf, crate::run::Summary, records::RunIdentity)]) -> Vec<String> {
    let key = |(dir, _, identity): &(&PathBuf, crate::run::Summary, records::RunIdentity)| {
        (suite_of(root, dir), identity.settings.protocol.name(), identity.env.clone(), identity.dataset.dir.clone(), identity.algo)
    };
    let fields: Vec<BTreeMap<String, String>> = runs.iter().map(|(_, _, identity)| variant_fields(identity)).collect();
    // A field differs within a key when some run's value (or its absence) is not the first run's.
    let mut first: BTreeMap<_, &BTreeMap<String, String>> = BTreeMap::new();
    let mut differing: BTreeMap<_, std::collections::BTreeSet<String>> = BTreeMap::new();
    for (run, own) in runs.iter().zip(&fields) {
        let reference = *first.entry(key(run)).or_insert(own);
        let names = own.keys().chain(reference.keys()).filter(|name| own.get(*name) != reference.get(*name)).cloned();
        differing.entry(key(run)).or_default().extend(names);
    }
    runs.iter()
        .zip(&fields)
        .map(|(run, own)| {
            let names = &differing[&key(run)];
            if names.is_empty() {
                return String::new();
            }
            let short = |name: &String| {
                let last = name.rsplit('.').next().unwrap_or(name);
                if names.iter().filter(|other| other.rsplit('.').next() == Some(last)).count() == 1 { last.to_string() } else { name.clone() }
            };
            let parts: Vec<String> = names.iter().map(|name| format!("{}={}", short(name), own.get(name).map_or("–", String::as_str))).collect();
            format!(" [{}]", parts.join(", "))
        })
        .collect()
}

/// What `exid eval --out FILE` writes, as far as the table reads it.
#[derive(serde::Deserialize)]
struct EvalFile {
    report: crate::eval::EvalReport,
}

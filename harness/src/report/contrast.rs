//! ExID's variants against the baseline they extend (CQL), task by task and protocol by protocol:
//! the difference of mean final returns with a bootstrap 95% CI (each group's seeds redrawn on
//! their own, as two independent samples), on the protocol's own measure and, for interleaved
//! runs, on the frozen evaluation of the final policy on the fair protocol's episodes, the one
//! measure on which protocols compare; and, for the fair protocol, the same difference at every
//! frozen-policy evaluation, which shows where in training a lead appears or is lost (ExID's
//! warm start keeps L_r on every step; its gate then turns it off). The section ends in plain
//! answers that count the tasks whose interval lies above or below zero, and the diverged runs of
//! each variant.

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

use super::stats::{REPLICATES, difference_ci, mean};
use super::{GroupKey, Run, seed_of};
use crate::eval::signed_figure;
use crate::run::settings::Protocol;

/// The baseline ExID adds its regulariser to.
pub const BASELINE: &str = "cql";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Measure {
    /// The protocol's own final figure (fair: the last frozen evaluation; interleaved: the
    /// average of the last 10 training episodes).
    Final,
    /// Interleaved runs: the final policy evaluated frozen on the fair protocol's episodes.
    Frozen,
}

#[derive(Debug, Clone, Serialize)]
pub struct Contrast {
    pub protocol: String,
    pub env: String,
    pub dataset: String,
    pub exid: String,
    pub measure: Measure,
    /// mean(ExID) − mean(CQL) over seeds, and its bootstrap 95% CI.
    pub difference: f64,
    pub ci: (f64, f64),
    pub exid_seeds: usize,
    pub baseline_seeds: usize,
    pub exid_diverged: usize,
    pub baseline_diverged: usize,
}

impl Contrast {
    fn verdict(&self) -> Verdict {
        verdict(self.difference, self.ci)
    }
}

/// ExID − CQL at one frozen-policy evaluation of the fair protocol (the last is the final one).
#[derive(Debug, Clone, Serialize)]
pub struct StepContrast {
    pub protocol: String,
    pub env: String,
    pub dataset: String,
    pub exid: String,
    /// Gradient steps trained before the evaluation.
    pub step: u64,
    pub difference: f64,
    pub ci: (f64, f64),
    pub exid_seeds: usize,
    pub baseline_seeds: usize,
}

fn verdict(difference: f64, ci: (f64, f64)) -> Verdict {
    if ci.0 > 0.0 {
        Verdict::Above
    } else if ci.1 < 0.0 {
        Verdict::Below
    } else if difference == 0.0 && ci == (0.0, 0.0) {
        // Every resample's difference is 0: both groups' seeds all returned the same figure,
        // so more seeds of the same kind would not resolve it either way.
        Verdict::Tie
    } else {
        Verdict::Unresolved
    }
}

#[derive(PartialEq)]
enum Verdict {
    Above,
    Below,
    Tie,
    Unresolved,
}

/// Every ExID group with the CQL group of the same protocol and task, where there is one.
fn beside_baseline<'a, 'r>(grouped: &'a BTreeMap<GroupKey, Vec<&'r Run>>) -> impl Iterator<Item = (&'a GroupKey, &'a [&'r Run], &'a [&'r Run])> {
    grouped.iter().filter(|(_, runs)| runs[0].exid).filter_map(|(key, runs)| {
        let (protocol, env, dataset, _) = key;
        let baseline = grouped.get(&(protocol.clone(), env.clone(), dataset.clone(), BASELINE.to_string()))?;
        Some((key, runs.as_slice(), baseline.as_slice()))
    })
}

/// Every ExID group against the CQL group of the same protocol and task.
pub(super) fn contrasts(grouped: &BTreeMap<GroupKey, Vec<&Run>>) -> Vec<Contrast> {
    let mut out = Vec::new();
    for ((protocol, env, dataset, algo), runs, baseline) in beside_baseline(grouped) {
        let mut measures = vec![(Measure::Final, runs.iter().map(|r| Some(r.final_return)).collect::<Option<Vec<f64>>>(), baseline.iter().map(|r| Some(r.final_return)).collect::<Option<Vec<f64>>>())];
        if runs[0].mode == Protocol::Interleaved {
            measures.push((Measure::Frozen, runs.iter().map(|r| r.frozen_final).collect(), baseline.iter().map(|r| r.frozen_final).collect()));
        }
        for (measure, exid, base) in measures {
            let (Some(exid), Some(base)) = (exid, base) else { continue };
            let label = if measure == Measure::Final { final_label(protocol, env, dataset, algo) } else { format!("{protocol}/{env}/{dataset}/{algo}/{measure:?}") };
            out.push(Contrast {
                protocol: protocol.clone(),
                env: env.clone(),
                dataset: dataset.clone(),
                exid: algo.clone(),
                measure,
                difference: mean(&exid) - mean(&base),
                ci: difference_ci(&exid, &base, REPLICATES, seed_of(&label)),
                exid_seeds: exid.len(),
                baseline_seeds: base.len(),
                exid_diverged: runs.iter().filter(|r| r.diverged).count(),
                baseline_diverged: baseline.iter().filter(|r| r.diverged).count(),
            });
        }
    }
    out
}

/// The bootstrap stream's label of a final contrast.
fn final_label(protocol: &str, env: &str, dataset: &str, algo: &str) -> String {
    format!("{protocol}/{env}/{dataset}/{algo}/{:?}", Measure::Final)
}

/// Every ExID group of the fair protocol against its CQL group at each evaluation step that every
/// run of both groups made, where there are at least two such steps (with one, it is the final
/// contrast).
pub(super) fn by_step(grouped: &BTreeMap<GroupKey, Vec<&Run>>) -> Vec<StepContrast> {
    let mut out = Vec::new();
    for ((protocol, env, dataset, algo), runs, baseline) in beside_baseline(grouped) {
        if runs[0].mode != Protocol::Fair {
            continue;
        }
        let at = |run: &Run, step: f64| run.curve.iter().find(|(s, _)| *s == step).map(|(_, value)| *value);
        let both = || runs.iter().chain(baseline.iter());
        let steps: Vec<f64> = runs[0].curve.iter().map(|(step, _)| *step).filter(|&step| both().all(|run| at(run, step).is_some())).collect();
        if steps.len() < 2 {
            continue;
        }
        let last = steps[steps.len() - 1];
        for step in steps {
            let exid: Vec<f64> = runs.iter().filter_map(|run| at(run, step)).collect();
            let base: Vec<f64> = baseline.iter().filter_map(|run| at(run, step)).collect();
            // The last evaluation is the final one: the same resamples as its contrast's, so the
            // two tables print the same interval there.
            let label = if step == last { final_label(protocol, env, dataset, algo) } else { format!("{protocol}/{env}/{dataset}/{algo}/step-{step}") };
            out.push(StepContrast {
                protocol: protocol.clone(),
                env: env.clone(),
                dataset: dataset.clone(),
                exid: algo.clone(),
                step: step as u64,
                difference: mean(&exid) - mean(&base),
                ci: difference_ci(&exid, &base, REPLICATES, seed_of(&label)),
                exid_seeds: exid.len(),
                baseline_seeds: base.len(),
            });
        }
    }
    out
}

/// The by-step table of one protocol: a row per task and variant, a column per evaluation step,
/// an interval wholly above or below 0 in bold.
fn by_step_markdown(protocol: &str, rows: &[&StepContrast]) -> String {
    let steps: BTreeSet<u64> = rows.iter().map(|c| c.step).collect();
    let mut md = format!(
        "### `{protocol}`, by evaluation step\n\nThe same difference at every frozen-policy evaluation that all seeds of both groups made \
         (the last is the table above): where in training a lead appears or is lost. ExID's warm start, with L_r on every step, \
         spans its first warm_start × unit_steps gradient steps (3,000 at the shipped settings; a variant's name may set \
         another); after it the authors' gate applies L_r only at its check steps. **Bold**: the interval lies wholly above or \
         below 0.\n\n| env | dataset | ExID variant |"
    );
    for step in &steps {
        md.push_str(&format!(" step {step} |"));
    }
    md.push_str(&format!("\n|---|---|---|{}\n", "---|".repeat(steps.len())));
    let mut tasks: Vec<(&str, &str, &str)> = rows.iter().map(|c| (c.env.as_str(), c.dataset.as_str(), c.exid.as_str())).collect();
    tasks.dedup();
    for (env, dataset, exid) in tasks {
        md.push_str(&format!("| {env} | {dataset} | {exid} |"));
        for step in &steps {
            let cell = rows.iter().find(|c| (c.env.as_str(), c.dataset.as_str(), c.exid.as_str(), c.step) == (env, dataset, exid, *step));
            let text = match cell {
                None => "–".to_string(),
                Some(c) => {
                    let figure = format!("{} [{}, {}]", signed_figure(c.difference), signed_figure(c.ci.0), signed_figure(c.ci.1));
                    if matches!(verdict(c.difference, c.ci), Verdict::Above | Verdict::Below) { format!("**{figure}**") } else { figure }
                }
            };
            md.push_str(&format!(" {text} |"));
        }
        md.push('\n');
    }
    md.push('\n');
    md
}

/// Runs and diverged runs per (algorithm, protocol), for every algorithm in the report.
fn divergence(grouped: &BTreeMap<GroupKey, Vec<&Run>>) -> BTreeMap<(String, String), (usize, usize, usize)> {
    let mut out: BTreeMap<(String, String), (usize, usize, usize)> = BTreeMap::new();
    for ((protocol, _, _, algo), runs) in grouped {
        if super::acts_by_rules(algo) || algo == super::BEHAVIOUR {
            continue;
        }
        let entry = out.entry((algo.clone(), protocol.clone())).or_default();
        entry.0 += 1;
        entry.1 += runs.len();
        entry.2 += runs.iter().filter(|r| r.diverged).count();
    }
    out
}

fn tasks_listed(contrasts: &[&Contrast], all: &[Contrast]) -> String {
    contrasts.iter().map(|c| format!("{} ({})", task_name(c, all), signed_figure(c.difference))).collect::<Vec<_>>().join(", ")
}

/// A task's name in the answers: its environment, and its dataset where the report holds
/// several datasets of that environment (else three CartPole tasks read as one).
fn task_name(c: &Contrast, all: &[Contrast]) -> String {
    match all.iter().any(|other| other.env == c.env && other.dataset != c.dataset) {
        true => format!("{} {}", c.env, c.dataset),
        false => c.env.clone(),
    }
}

/// The section's Markdown: one table per protocol and measure, the divergence table, and the
/// plain answers. Empty when the report holds no ExID group with a CQL group beside it.
pub(super) fn markdown(contrasts: &[Contrast], steps: &[StepContrast], grouped: &BTreeMap<GroupKey, Vec<&Run>>) -> String {
    if contrasts.is_empty() {
        return String::new();
    }
    let mut md = String::from("## ExID against CQL\n\n");
    md.push_str(
        "Per task: mean final return of each ExID variant minus CQL's under the same protocol, with a bootstrap 95% CI \
         (5,000 resamples, each group's seeds redrawn on their own). *frozen*: interleaved runs measured by their final \
         policy's frozen evaluation on the fair protocol's episodes, the measure the protocols share. A variant *beats* CQL \
         on a task when the whole interval lies above 0; † marks a group with diverged seeds (ExID, CQL).\n\n",
    );
    let mut keys: Vec<(String, Measure)> = Vec::new();
    for c in contrasts {
        if !keys.contains(&(c.protocol.clone(), c.measure)) {
            keys.push((c.protocol.clone(), c.measure));
        }
    }
    for (protocol, measure) in &keys {
        let rows: Vec<&Contrast> = contrasts.iter().filter(|c| &c.protocol == protocol && c.measure == *measure).collect();
        md.push_str(&format!("### `{protocol}`, {}\n\n", if *measure == Measure::Final { "its own measure" } else { "frozen evaluation" }));
        md.push_str("| env | dataset | ExID variant | seeds (ExID, CQL) | diverged (ExID, CQL) | ExID − CQL [95% CI] |\n|---|---|---|---|---|---|\n");
        for c in rows {
            let mark = if c.exid_diverged + c.baseline_diverged > 0 { " †" } else { "" };
            md.push_str(&format!(
                "| {} | {} | {}{mark} | {}, {} | {}, {} | {} [{}, {}] |\n",
                c.env,
                c.dataset,
                c.exid,
                c.exid_seeds,
                c.baseline_seeds,
                c.exid_diverged,
                c.baseline_diverged,
                signed_figure(c.difference),
                signed_figure(c.ci.0),
                signed_figure(c.ci.1)
            ));
        }
        md.push('\n');
        let by_step: Vec<&StepContrast> = steps.iter().filter(|c| &c.protocol == protocol).collect();
        if *measure == Measure::Final && !by_step.is_empty() {
            md.push_str(&by_step_markdown(protocol, &by_step));
        }
    }
    let diverged = divergence(grouped);
    md.push_str("### Diverged runs\n\n| algorithm | protocol | tasks | runs | diverged |\n|---|---|---|---|---|\n");
    for ((algo, protocol), (tasks, runs, count)) in &diverged {
        md.push_str(&format!("| {algo} | {protocol} | {tasks} | {runs} | {count} |\n"));
    }
    md.push_str("\n### Answers\n\n");
    for (protocol, measure) in &keys {
        let variants: BTreeSet<&String> = contrasts.iter().filter(|c| &c.protocol == protocol && c.measure == *measure).map(|c| &c.exid).collect();
        for variant in variants {
            let rows: Vec<&Contrast> = contrasts.iter().filter(|c| &c.protocol == protocol && c.measure == *measure && &c.exid == variant).collect();
            let above: Vec<&Contrast> = rows.iter().copied().filter(|c| c.verdict() == Verdict::Above).collect();
            let below: Vec<&Contrast> = rows.iter().copied().filter(|c| c.verdict() == Verdict::Below).collect();
            let measure_words = if *measure == Measure::Final { "" } else { ", frozen evaluation" };
            let mut sentence = format!("- `{protocol}`{measure_words}: **{variant}** beats CQL on {} of {} tasks", above.len(), rows.len());
            if !above.is_empty() {
                sentence.push_str(&format!(" ({})", tasks_listed(&above, contrasts)));
            }
            sentence.push_str(&format!("; falls below it on {}", below.len()));
            if !below.is_empty() {
                sentence.push_str(&format!(" ({})", tasks_listed(&below, contrasts)));
            }
            let ties: Vec<&Contrast> = rows.iter().copied().filter(|c| c.verdict() == Verdict::Tie).collect();
            if !ties.is_empty() {
                let listed = ties.iter().map(|c| task_name(c, contrasts)).collect::<Vec<_>>().join(", ");
                sentence.push_str(&format!("; ties it exactly on {} ({listed}: every seed of both the same return)", ties.len()));
            }
            sentence.push_str(&format!("; unresolved at these seeds on {}.", rows.len() - above.len() - below.len() - ties.len()));
            let (_, runs, count) = diverged.get(&(variant.clone(), protocol.clone())).copied().unwrap_or_default();
            if *measure == Measure::Final && count > 0 {
                sentence.push_str(&format!(" {count} of its {runs} runs diverged."));
            }
            md.push_str(&sentence);
            md.push('\n');
        }
    }
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn contrast(env: &str, dataset: &str, difference: f64) -> Contrast {
        Contrast {
            protocol: "fair".into(),
            env: env.into(),
            dataset: dataset.into(),
            exid: "exid".into(),
            measure: Measure::Final,
            difference,
            ci: (difference - 1.0, difference + 1.0),
            exid_seeds: 5,
            baseline_seeds: 5,
            exid_diverged: 0,
            baseline_diverged: 0,
        }
    }

    #[test]
    fn answers_name_the_dataset_only_where_an_environment_has_several() {
        let all = [contrast("CartPole-v1", "reduced-expert", 3.0), contrast("CartPole-v1", "reduced-replay", -2.0), contrast("Acrobot-v1", "reduced-replay", 5.0)];
        let listed = tasks_listed(&all.iter().collect::<Vec<_>>(), &all);
        assert_eq!(listed, "CartPole-v1 reduced-expert (+3.0), CartPole-v1 reduced-replay (-2.0), Acrobot-v1 (+5.0)");
    }
}

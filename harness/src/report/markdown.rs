//! The report's text: report.md's tables and report.csv.

use std::collections::BTreeMap;

use super::{Aggregate, BEHAVIOUR, Group, Improvement, Report, protocol_caption};
use crate::eval::figure;
use crate::run::settings::Protocol;

/// The environments whose registry entry defines a published score, by id (none if the registry
/// cannot be read: the report then shows returns only).
pub(super) fn published_scores() -> BTreeMap<String, crate::envs::Score> {
    let Ok(registry) = crate::envs::Registry::load_default() else { return BTreeMap::new() };
    registry.specs().filter_map(|s| s.score.clone().map(|score| (s.id.clone(), score))).collect()
}

/// Who made the cells' bits, in a sentence; a warning where CPUs or numerical paths differ, whose
/// bits differ (the README's Numerics), or where commits differ.
fn made_by(made_by: &[super::MadeBy]) -> String {
    let short = |commit: &str| commit.chars().take(12).collect::<String>();
    let numerics = |maker: &super::Maker| maker.numerics.clone().unwrap_or_else(|| "unrecorded".to_string());
    match made_by {
        [] => String::new(),
        [super::MadeBy { maker: None, .. }] => " No cell has a run record (run.json): who made their bits is not known.".to_string(),
        [super::MadeBy { maker: Some(one), .. }] => format!(" Every cell made by exid `{}` on {} ({} numerics).", short(&one.commit), one.cpu, numerics(one)),
        several => {
            let parts: Vec<String> = several
                .iter()
                .map(|m| match &m.maker {
                    None => format!("no run record: {}", m.cells),
                    Some(maker) => format!("`{}` on {} ({}): {}", short(&maker.commit), maker.cpu, numerics(maker), m.cells),
                })
                .collect();
            let mut text = format!(" Cells made by exid {}.", parts.join("; "));
            let recorded: Vec<&super::Maker> = several.iter().filter_map(|m| m.maker.as_ref()).collect();
            let machines: std::collections::BTreeSet<(&str, Option<&str>)> = recorded.iter().map(|m| (m.cpu.as_str(), m.numerics.as_deref())).collect();
            let commits: std::collections::BTreeSet<&str> = recorded.iter().map(|m| m.commit.as_str()).collect();
            if machines.len() > 1 {
                text.push_str(" **Its cells come from different CPUs or numerical paths, which compute different bits: a rerun on one machine would not reproduce every figure.**");
            } else if commits.len() > 1 {
                text.push_str(" Its cells come from different commits: where one changed what a learner computes, the groups mix the two.");
            }
            if recorded.len() < several.len() {
                text.push_str(" Cells without a run record may have been made anywhere.");
            }
            text
        }
    }
}

/// How well ExID's teachers learned their rules, one row per teacher; empty where no ExID run
/// names its teacher.
fn teachers(rows: &[super::TeacherRow], unrecorded: usize) -> String {
    if rows.is_empty() {
        return match unrecorded {
            0 => String::new(),
            n => format!("## ExID's teachers\n\nThe {n} ExID runs' cells predate the record of their teacher's agreement with its rules: see each teacher's teacher.json.\n\n"),
        };
    }
    let mut md = String::from(
        "## ExID's teachers\n\nHow well each teacher learned its rules on the states it was trained on (`exid teacher`'s agreement): for discrete actions \
         the share of covered states where its greedy action is the rule's; for continuous ones the share within the tolerance of the rule's action in \
         every dimension (5% of the range the training data's actions span, or of the environment's box where they are constant), and the mean \
         absolute error. A teacher that does not follow its rules \
         cannot carry them into the critic: read ExID's rows beside these.\n\n\
         | protocol | env | ExID runs | states | covered | agreement on covered | tolerance | mean abs. error |\n|---|---|---|---|---|---|---|---|\n",
    );
    for row in rows {
        let a = &row.agreement;
        let tolerance = a.shown_tolerance().unwrap_or_else(|| "–".to_string());
        let error = a.mean_abs_error.map_or("–".to_string(), |e| format!("{e:.4}"));
        md.push_str(&format!(
            "| {} | {} | {} ({}) | {} | {} | {:.1}% | {tolerance} | {error} |\n",
            row.protocol,
            row.env,
            row.runs,
            row.algos.join(", "),
            a.states,
            a.covered_states,
            100.0 * a.on_covered
        ));
    }
    if unrecorded > 0 {
        md.push_str(&format!("\n{unrecorded} more ExID runs' cells predate the record of their teacher's agreement: see each teacher's teacher.json.\n"));
    }
    md.push('\n');
    md
}

fn fmt(value: f64) -> String {
    if value.is_finite() { figure(value) } else { "–".to_string() }
}

pub(super) fn markdown(report: &Report, sources: &str, scope: &str, parts: &[super::load::Part], contrast_section: &str, scores: &BTreeMap<String, crate::envs::Score>) -> String {
    let mut md = String::new();
    md.push_str(&format!("# Sweep report: {sources}\n\n"));
    if !scope.is_empty() {
        md.push_str(&format!("{scope} "));
    }
    md.push_str(&format!("{} of {} cells finished and reported.", report.cells_finished, report.cells_found));
    if !report.broke_down.is_empty() {
        md.push_str(&format!(
            " **{} of them broke down** (their values became non-finite; [listed below](#runs-that-broke-down)): they have no return, and no figure includes them.",
            report.broke_down.len()
        ));
    }
    md.push_str(&made_by(&report.made_by));
    md.push_str("\n\n");
    // A report of several parts (sweep folders, or reports of them) says what each held.
    if parts.len() > 1 || parts.iter().any(|part| part.report.is_some()) {
        md.push_str("Its parts:\n\n");
        for part in parts {
            let report = part.report.as_ref().map(|r| format!("`{r}`, reporting ")).unwrap_or_default();
            let scope = if part.scope.is_empty() { String::new() } else { format!(" {}", part.scope) };
            md.push_str(&format!("- {report}the cells of `{}`:{scope} {} of {} cells finished.\n", part.cells, part.finished, part.found));
        }
        md.push('\n');
    }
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
        // Each column or mark that the table shows is explained above it, once.
        let captions = [
            (with_in_range, "*in range*: the share of evaluation steps inside the environment's in-range measure (simglucose: time in range, CGM 70–180 mg/dL), final evaluation, % (mean ± std over seeds)."),
            (with_frozen, "*frozen final*: the final policy of each interleaved run evaluated frozen on the fair protocol's episode seeds (mean ± std over seeds): the measure both protocols share."),
            (with_gate, "*L_r applied*: the share of gradient steps on which ExID's regulariser was applied, per seed; *checks*: its MC-dropout checks per seed (after the warm start the authors' mean-Q test cannot pass, so with the authors' gate, the default, L_r applies only at check steps; with `regularize_when_critic_prefers_own` it stays on at nearly every step)."),
            (of_protocol.iter().any(|g| g.diverged > 0), "*diverged*: seeds whose value estimates left the data's bound, 10·max|r|/(1−γ) (final.json's `diverged`); their returns are included in every figure of the group, which is marked †. A diverged run's return is not the skill of a working learner."),
            (of_protocol.iter().any(|g| g.broke_down > 0), "*broke down*: seeds whose values became non-finite (NaN or ±inf); training stopped there and they have no return, so the group's *seeds* and every figure of its row leave them out. They are counted among its diverged seeds."),
        ];
        for (shown, caption) in captions {
            if shown {
                md.push_str(caption);
                md.push_str("\n\n");
            }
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
                if g.diverged + g.broke_down > 0 { format!("{} †", g.algo) } else { g.algo.clone() },
                g.seeds.len().to_string(),
                match (g.diverged + g.broke_down, g.broke_down) {
                    (0, _) => "0".to_string(),
                    (diverged, 0) => format!("**{diverged} of {}**", g.seeds.len()),
                    (diverged, broke_down) => format!("**{diverged} of {}** ({broke_down} broke down)", g.seeds.len() + broke_down),
                },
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
            .map(|(_, env, dataset, random, expert)| format!("{env} {dataset} (expert {}, random {})", figure(*expert), figure(*random)))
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
                let tasks: Vec<String> = i
                    .per_task
                    .iter()
                    .map(|(env, dataset, v)| match v {
                        Some(v) => format!("{env} {dataset}: {v:+.1}%"),
                        None => format!("{env} {dataset}: undefined (baseline's mean return is 0)"),
                    })
                    .collect();
                let with_value = i.per_task.iter().filter(|t| t.2.is_some()).count();
                let average = match i.average_percent {
                    None => "undefined".to_string(),
                    Some(v) if with_value < i.per_task.len() => format!("{v:+.1}% (over {with_value} of {} tasks)", i.per_task.len()),
                    Some(v) => format!("{v:+.1}%"),
                };
                md.push_str(&format!("| {} | {} | {} | {average} | {}, {} | {} |\n", i.exid, i.baseline, i.per_task.len(), i.exid_diverged, i.baseline_diverged, tasks.join("; ")));
            }
        }
        md.push('\n');
    }
    md.push_str(&teachers(&report.teachers, report.teachers_unrecorded));
    md.push_str(contrast_section);
    if !report.broke_down.is_empty() {
        md.push_str(
            "## Runs that broke down\n\nFinished cells whose learner's values became non-finite: training stopped at the step named (a logged \
             statistic, the mean over its interval, or a tensor of the learner's state), so they have no return. No figure above includes \
             them, and a group whose every seed broke down has no row.\n\n| protocol | env | dataset | algorithm | seed | step | non-finite | value |\n|---|---|---|---|---|---|---|---|\n",
        );
        for b in &report.broke_down {
            md.push_str(&format!("| {} | {} | {} | {} | {} | {} | `{}` | {} |\n", b.protocol, b.env, b.dataset, b.algo, b.seed, b.breakdown.step, b.breakdown.what, b.breakdown.value));
        }
        md.push('\n');
    }
    if !report.figures.is_empty() {
        md.push_str("## Figures\n\nEach figure is also written as SVG beside the PNG (coverage maps: PNG only).\n\n");
        for figure in &report.figures {
            md.push_str(&format!("- [{figure}]({figure})\n"));
        }
        md.push('\n');
    }
    md
}

pub(super) fn csv(report: &Report) -> String {
    let mut out = String::from("protocol,mode,env,dataset,algo,seeds,diverged,broke_down,final_mean,final_std,final_iqm,final_iqm_low,final_iqm_high,best_mean,best_std,frozen_final_mean,frozen_final_std,teacher_updates,regularized_share,mc_checks,score_mean,score_std\n");
    for g in &report.groups {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            g.protocol,
            serde_json::to_value(g.mode).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default(),
            g.env,
            g.dataset,
            g.algo,
            g.seeds.len(),
            g.diverged,
            g.broke_down,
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

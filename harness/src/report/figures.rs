//! The report's figures (PNG and SVG): learning curves, final returns and in-range shares with
//! bootstrap intervals, performance profiles, coverage maps.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;

use super::aggregate::NormalisedTasks;
use super::stats::{bootstrap_ci, mean};
use super::{BEHAVIOUR, Group, Run, protocol_short, seed_of, slug, stats};
use crate::plot::{self, Bars, Curve, PALETTE};
use crate::run::settings::Protocol;

/// One task's in-range shares (percent), per (algorithm, dataset).
type SharesByGroup = BTreeMap<(String, String), Vec<f64>>;

/// A group's legend entry: the algorithm, what it counts (seeds, tasks), and, where any of its
/// runs diverged, the tables' mark † with their number, so no figure shows a diverged run unmarked.
fn legend(algo: &str, counted: Option<&str>, diverged: usize) -> String {
    match (counted, diverged) {
        (Some(counted), 0) => format!("{algo} ({counted})"),
        (None, 0) => algo.to_string(),
        (Some(counted), d) => format!("{algo} † ({counted}, {d} diverged)"),
        (None, d) => format!("{algo} † ({d} diverged)"),
    }
}

/// "1 task", "7 tasks".
fn counted(n: usize, what: &str) -> String {
    format!("{n} {what}{}", if n == 1 { "" } else { "s" })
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

/// Curves one chart holds legibly: a suite with MOPO's grid and every baseline has sixteen, whose
/// bands hide each other; those are split into charts by family.
const CURVES_PER_CHART: usize = 8;

/// A chart of a split set of learning curves: ExID's and CQL's variants; the other model-free
/// learners; MOPO's grid. Every chart shows `exid` and `cql` (and the behaviour controller, where
/// there is one) as references, in the same colours.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Family {
    ExidCql,
    Others,
    Mopo,
}

impl Family {
    fn of(algo: &str) -> Family {
        if algo.starts_with("mopo") {
            Family::Mopo
        } else if algo.starts_with("exid") || algo.starts_with("cql") || algo == BEHAVIOUR {
            Family::ExidCql
        } else {
            Family::Others
        }
    }

    fn shows(self, algo: &str) -> bool {
        Family::of(algo) == self || matches!(algo, "exid" | "cql" | BEHAVIOUR)
    }

    fn name(self) -> &'static str {
        match self {
            Family::ExidCql => "exid-cql",
            Family::Others => "others",
            Family::Mopo => "mopo",
        }
    }

    fn title(self) -> &'static str {
        match self {
            Family::ExidCql => " — ExID and CQL",
            Family::Others => " — the other learners, with exid and cql",
            Family::Mopo => " — MOPO's grid, with exid and cql",
        }
    }
}

/// The charts of one set of curves: all in one (`None`: no family in its name or title) where
/// they fit or are of one family (the ablation's grid of ExID forms), else one per family present.
fn curve_panels(algos: &[&str]) -> Vec<Option<Family>> {
    let families: Vec<Family> = [Family::ExidCql, Family::Others, Family::Mopo].into_iter().filter(|f| algos.iter().any(|a| Family::of(a) == *f)).collect();
    if algos.len() <= CURVES_PER_CHART || families.len() < 2 {
        return vec![None];
    }
    families.into_iter().map(Some).collect()
}

/// `diverged`: per protocol and algorithm, the diverged runs among the normalised ones (the
/// profiles mark them as the tables do).
pub(super) fn figures(runs: &[Run], groups: &[Group], tasks: &NormalisedTasks, diverged: &BTreeMap<(String, String), usize>, out: &Path) -> Result<Vec<String>> {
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
                    let (lo, hi) = bootstrap_ci(std::slice::from_ref(ys), mean, 2000, seed_of(&format!("{protocol}/{env}/{dataset}/{algo}/{x}")));
                    (x as f64, mean(ys), lo, hi)
                })
                .collect();
            let label = if algo == BEHAVIOUR {
                format!("{algo} (the same episodes)")
            } else {
                legend(algo, Some(&counted(runs.len(), "seed")), runs.iter().filter(|r| r.diverged).count())
            };
            curves.push((algo.as_str(), Curve { label, color: color_of(algo), dashed: super::acts_by_rules(algo), points }));
        }
        let x_label = match mode {
            Protocol::Fair => "gradient steps",
            Protocol::Interleaved => "episodes (one gradient step per environment step)",
        };
        let y_label = match mode {
            Protocol::Fair => "return (frozen policy, mean over seeds, 95% CI)",
            Protocol::Interleaved => "last-10 average return (mean over seeds, 95% CI)",
        };
        let algos: Vec<&str> = curves.iter().map(|(algo, _)| *algo).collect();
        for family in curve_panels(&algos) {
            let shown: Vec<Curve> = curves.iter().filter(|(algo, _)| family.is_none_or(|f| f.shows(algo))).map(|(_, curve)| curve.clone()).collect();
            let (name, title) = (family.map(Family::name), family.map_or("", Family::title));
            let stem = dir.join(slug(&["curves", env, dataset, protocol].into_iter().chain(name).collect::<Vec<_>>()));
            plot::curves(&stem, &format!("{env}, {dataset} — protocol {protocol} ({}){title}", protocol_short(mode)), x_label, y_label, &shown)?;
            made.push(format!("figures/{}.png", stem.file_name().unwrap_or_default().to_string_lossy()));
        }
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
            bar.label = legend(&bar.label, None, diverged);
        }
        let stem = dir.join(slug(&["final", env, protocol]));
        let mode = groups_here[0].mode;
        plot::intervals(&stem, &format!("{env}: final return — protocol {protocol} ({})", protocol_short(mode)), "final return (mean over seeds, bootstrap 95% CI)", &datasets, &bars)?;
        made.push(format!("figures/{}.png", stem.file_name().unwrap_or_default().to_string_lossy()));
    }
    // Final in-range shares (simglucose: time in range), where the environment defines the measure:
    // the clinical figure its users read first, beside the return.
    let mut share_sets: BTreeMap<(String, String), SharesByGroup> = BTreeMap::new();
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
        let thresholds = profile_thresholds(&all);
        let curves: Vec<Curve> = of_protocol
            .iter()
            .map(|(algo, t)| Curve {
                label: legend(algo, Some(&counted(t.len(), "task")), diverged.get(&(protocol.clone(), algo.to_string())).copied().unwrap_or(0)),
                color: color_of(algo),
                dashed: super::acts_by_rules(algo),
                points: thresholds.iter().zip(stats::profile(t, &thresholds)).map(|(&x, y)| (x, y, y, y)).collect(),
            })
            .collect();
        let stem = dir.join(slug(&["profile", protocol]));
        let mode = runs.iter().find(|r| &r.protocol == protocol).map_or(Protocol::Fair, |r| r.mode);
        plot::fractions(&stem, &format!("Performance profile — protocol {protocol} ({})", protocol_short(mode)), "normalised final return τ (0 random, 1 behaviour's expert)", "fraction of runs above τ", &curves)?;
        made.push(format!("figures/{}.png", stem.file_name().unwrap_or_default().to_string_lossy()));
    }
    // Coverage maps of the datasets (kept versus omitted states): drawn from a sweep cell's
    // dataset, or the map a report folder drew from it when that report was made.
    let mut mapped: BTreeMap<(String, String), (&super::Source, &[String; 2])> = BTreeMap::new();
    for run in runs {
        if let Some(map) = &run.map {
            mapped.entry((run.env.clone(), run.dataset.clone())).or_insert((&run.source, map));
        }
    }
    for ((env, dataset), (source, [x, y])) in mapped {
        let name = format!("{}.png", slug(&["coverage", &env, &dataset]));
        let file = dir.join(&name);
        match &source.dataset_dir {
            Some(data_dir) => crate::jobs::plots::plot_states(data_dir, x, y, &file)?,
            None => {
                let drawn = source.folder.join("figures").join(&name);
                // A report folder reported into itself keeps its map (a copy onto itself would empty it).
                let same = drawn.canonicalize().ok().is_some_and(|d| file.canonicalize().ok() == Some(d));
                if !same {
                    std::fs::copy(&drawn, &file).map_err(|e| crate::input_error!("{}: the coverage map of {env} {dataset} is missing from this report folder ({e}); report its sweep folder again", drawn.display()))?;
                }
            }
        }
        made.push(format!("figures/{name}"));
    }
    Ok(made)
}

/// The τ of a performance profile: from just below every score (where every run is above τ, so
/// each curve starts at 1 and its drop shows) to the largest score, at least over [0, 1].
fn profile_thresholds(scores: &[f64]) -> Vec<f64> {
    let (lo, hi) = scores.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let (lo, hi) = (lo.min(0.0), hi.max(1.0));
    let lo = lo - 0.02 * (hi - lo);
    (0..=100).map(|i| lo + (hi - lo) * i as f64 / 100.0).collect()
}

#[cfg(test)]
mod tests {
    use super::{Family, counted, curve_panels, legend, profile_thresholds};

    /// LavaGap's runs all score the same below 0; a profile over τ starting at that score showed
    /// a flat 0 ("no run above τ"), hiding that every run lies there.
    #[test]
    fn a_profile_starts_where_every_run_is_above_tau() {
        let scores = [-0.036; 5];
        let tau = profile_thresholds(&scores);
        assert!(tau[0] < -0.036 && *tau.last().unwrap() >= 1.0, "{tau:?}");
        let fractions = super::stats::profile(&[scores.to_vec()], &tau);
        assert_eq!(fractions[0], 1.0);
        assert_eq!(*fractions.last().unwrap(), 0.0);
        assert_eq!(profile_thresholds(&[0.2, 3.5]).last(), Some(&3.5));
    }

    #[test]
    fn legends_mark_diverged_runs() {
        assert_eq!(legend("cql", Some("5 seeds"), 0), "cql (5 seeds)");
        assert_eq!(legend("exid-paper", Some("5 seeds"), 5), "exid-paper † (5 seeds, 5 diverged)");
        assert_eq!(legend("exid-paper", Some("7 tasks"), 2), "exid-paper † (7 tasks, 2 diverged)");
        assert_eq!(legend("bc", None, 0), "bc");
        assert_eq!(legend("exid", None, 1), "exid † (1 diverged)");
        assert_eq!(legend("cql", Some(&counted(1, "task")), 0), "cql (1 task)");
    }

    #[test]
    fn a_crowded_set_of_curves_is_split_by_family_with_exid_and_cql_in_every_chart() {
        let few = ["exid", "exid-on", "cql", "bc", "dqn"];
        assert_eq!(curve_panels(&few), vec![None], "a set that fits stays one chart, named as before");
        let forms = ["cql", "exid-code", "exid-paper", "exid-target", "exid-code-l0-w10", "exid-code-l0-w30", "exid-code-l0-w100", "exid-code-l0.05-w10", "exid-code-l0.05-w30"];
        assert_eq!(curve_panels(&forms), vec![None], "a grid of one family has nothing to split by");
        let paper = ["bc", "bcq", "bve", "cql", "cql+DK", "crr", "dqn", "exid", "exid-on", "mce", "mopo-h1-l1", "mopo-h1-l5", "mopo-h5-l1", "mopo-h5-l5", "qr-dqn", "rem"];
        let panels = curve_panels(&paper);
        assert_eq!(panels.iter().map(|f| f.map(Family::name)).collect::<Vec<_>>(), [Some("exid-cql"), Some("others"), Some("mopo")]);
        let shown = |family: Family| paper.iter().filter(|a| family.shows(a)).copied().collect::<Vec<_>>();
        assert_eq!(shown(Family::ExidCql), ["cql", "cql+DK", "exid", "exid-on"]);
        assert_eq!(shown(Family::Others), ["bc", "bcq", "bve", "cql", "crr", "dqn", "exid", "mce", "qr-dqn", "rem"]);
        assert_eq!(shown(Family::Mopo), ["cql", "exid", "mopo-h1-l1", "mopo-h1-l5", "mopo-h5-l1", "mopo-h5-l5"]);
        // Every curve is in some chart.
        assert!(paper.iter().all(|a| panels.iter().any(|f| f.unwrap().shows(a))));
    }
}

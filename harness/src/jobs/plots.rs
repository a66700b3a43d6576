//! Figures and measures of datasets and rule files: a dataset's states (beside its parent's
//! omitted ones), and what a rule set covers.

use anyhow::{Context, Result};

use crate::data::Dataset;
use crate::envs::EnvSpec;
use crate::knowledge::RuleSet;

/// A dataset's states on two features; for a reduced dataset, beside the parent's omitted states.
pub fn plot_states(dataset: &std::path::Path, x: &str, y: &str, out: &std::path::Path) -> Result<()> {
    use crate::plot::{GREY, PALETTE, Series, scatter_png};
    let data = Dataset::load(dataset)?;
    let features = &data.manifest.env.features;
    let (cx, cy) = (crate::envs::feature_index(features, x)?, crate::envs::feature_index(features, y)?);
    let point = |t: &crate::data::Transitions, row: usize| (t.observation(row)[cx], t.observation(row)[cy]);
    let env = &data.manifest.env.id;
    let reduction = match &data.manifest.origin {
        crate::data::Origin::Reduced(reduced) => Some(reduced.reduction.clone()),
        _ => None,
    };
    let (title, series) = match (reduction, &data.manifest.parent) {
        (Some(reduction), Some(parent)) => {
            let parent_data = Dataset::load(&parent.path).map_err(|e| e.context(format!("loading the parent dataset of {}", dataset.display())))?;
            let t = &parent_data.transitions;
            let selected: std::collections::HashSet<usize> = data.transitions.parent_index.iter().flatten().map(|&i| i as usize).collect();
            let keep = reduction.keep.clone();
            let kept_mask: Vec<bool> = match &keep {
                Some(text) => {
                    let expr = crate::knowledge::parse_predicate(text, features, &parent.path, text, crate::knowledge::Pos { line: 1, col: 1 })?;
                    Vec::<bool>::try_from(&expr.evaluate(&crate::nets::states_tensor(&t.observations, t.observation_dim)))?
                }
                None => vec![true; t.len()],
            };
            let mut groups = [Vec::new(), Vec::new(), Vec::new()];
            for (row, &kept) in kept_mask.iter().enumerate() {
                let group = if !kept { 0 } else if selected.contains(&row) { 2 } else { 1 };
                groups[group].push(point(t, row));
            }
            let [omitted, unsampled, kept] = groups;
            let title = format!("{env}: {} (fraction {})", keep.as_deref().map_or("no omission".to_string(), |k| format!("keep {k}")), reduction.fraction);
            let series = vec![
                Series { label: "kept by the predicate, not drawn by the fraction".into(), color: GREY, points: unsampled },
                Series { label: "omitted (predicate false)".into(), color: PALETTE[1], points: omitted },
                Series { label: "in this dataset".into(), color: PALETTE[0], points: kept },
            ];
            (title, series)
        }
        _ => {
            let t = &data.transitions;
            let kind = match &data.manifest.origin {
                crate::data::Origin::Collected(c) => c.kind.as_str(),
                _ => "dataset",
            };
            let title = format!("{env}: {kind} data");
            (title, vec![Series { label: "states".into(), color: PALETTE[0], points: (0..t.len()).map(|r| point(t, r)).collect() }])
        }
    };
    let mut series = series;
    let title = if crate::plot::jitter_discrete(&mut series) { format!("{title} (discrete values jittered)") } else { title };
    scatter_png(out, &title, x, y, &series)
}

/// How much of a dataset a rule set covers.
pub struct Coverage {
    pub states: usize,
    pub covered: usize,
    /// Discrete: share of covered states where the dataset's action is the rule's.
    /// Continuous: share where every dimension is within `tolerance` of the rule's.
    pub agreement: Option<f64>,
    /// Continuous: per action dimension, the tolerance a teacher's agreement is measured with
    /// ([`agreement_tolerance`](crate::algos::teacher::agreement_tolerance)), so that the data's
    /// agreement with its rules and a teacher's read on one scale.
    pub tolerance: Option<Vec<f32>>,
}

/// The covered share and the data's agreement with the rules; `bounds` is the environment's
/// action box (continuous actions), the scale of a dimension whose data never varies.
pub fn coverage(rules: &RuleSet, t: &crate::data::Transitions, bounds: Option<(&[f32], &[f32])>) -> Result<Coverage> {
    use crate::data::Actions;
    let states = crate::nets::states_tensor(&t.observations, t.observation_dim);
    let prescription = rules.program.evaluate(&states);
    let covered = Vec::<bool>::try_from(&prescription.covered)?;
    let count = covered.iter().filter(|c| **c).count();
    let (agreeing, tolerance) = match &t.actions {
        Actions::Discrete(actions) => {
            let prescribed = Vec::<i64>::try_from(&prescription.actions)?;
            ((0..t.len()).filter(|&i| covered[i] && prescribed[i] == actions[i]).count(), None)
        }
        Actions::Continuous { values, dims } => {
            let bounds = bounds.context("continuous actions need the environment's action box for their agreement's tolerance")?;
            let tolerance = crate::algos::teacher::agreement_tolerance(values, *dims, bounds);
            let prescribed = Vec::<f32>::try_from(prescription.actions.view([-1]))?;
            let close = |i: usize| (0..*dims).all(|k| (prescribed[i * dims + k] - values[i * dims + k]).abs() <= tolerance[k]);
            ((0..t.len()).filter(|&i| covered[i] && close(i)).count(), Some(tolerance))
        }
    };
    Ok(Coverage { states: t.len(), covered: count, agreement: (count > 0).then(|| agreeing as f64 / count as f64), tolerance })
}

/// A dataset's states on two features, coloured by the action the rules prescribe (grey where none fires).
pub fn rules_map(rules: &RuleSet, spec: &EnvSpec, t: &crate::data::Transitions, x: &str, y: &str, out: &std::path::Path) -> Result<()> {
    use crate::plot::{GREY, PALETTE, Series, scatter_png};
    let (cx, cy) = (crate::envs::feature_index(&spec.features, x)?, crate::envs::feature_index(&spec.features, y)?);
    let states = crate::nets::states_tensor(&t.observations, t.observation_dim);
    let prescription = rules.program.evaluate(&states);
    let covered = Vec::<bool>::try_from(&prescription.covered)?;
    let mut uncovered = Series { label: "no rule fires".into(), color: GREY, points: Vec::new() };
    let mut by_action: Vec<Series> = match spec.action_type {
        crate::envs::ActionType::Discrete => spec.actions.iter().enumerate().map(|(i, a)| Series { label: format!("rule: {a}"), color: PALETTE[i % PALETTE.len()], points: Vec::new() }).collect(),
        crate::envs::ActionType::Continuous => vec![Series { label: "a rule prescribes a dose".into(), color: PALETTE[0], points: Vec::new() }],
    };
    let prescribed = match spec.action_type {
        crate::envs::ActionType::Discrete => Vec::<i64>::try_from(&prescription.actions)?,
        crate::envs::ActionType::Continuous => vec![0; t.len()],
    };
    for row in 0..t.len() {
        let point = (t.observation(row)[cx], t.observation(row)[cy]);
        if covered[row] { by_action[prescribed[row] as usize].points.push(point) } else { uncovered.points.push(point) }
    }
    let mut series = vec![uncovered];
    series.extend(by_action.into_iter().filter(|s| !s.points.is_empty()));
    let name = rules.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let jittered = if crate::plot::jitter_discrete(&mut series) { " (discrete values jittered)" } else { "" };
    scatter_png(out, &format!("{}: coverage of {name}{jittered}", spec.id), x, y, &series)
}


//! Coverage and quality of a dataset, on a documented grid.
//!
//! - The grid: each feature's range [low, high] (taken from the reference data: all datasets of
//!   one collection run share it, reduced datasets inherit their parent's) is cut into `bins`
//!   equal bins; a state's cell is its bin index per feature. Discrete-valued features (MiniGrid's
//!   image codes, step 0.1) fall one value per bin at the default 20 bins. Continuous actions are
//!   binned the same way over their observed range.
//! - unique_states, unique_state_actions: distinct cells (and cell–action pairs).
//! - SACo (Schweighofer et al. 2022): unique_state_actions / those of the reference dataset
//!   (the run's `replay` data for collected datasets, the parent for reduced ones).
//! - TQ, trajectory quality: (mean episode return − random's) / (expert's − random's), with the
//!   random and expert datasets of the same collection run.
//! - Returns of a reduced dataset are those of the parent's episodes that it keeps transitions
//!   from (a random subset breaks episodes into fragments whose sums mean nothing).
//! - For reduced datasets: the share of next states s' that fall inside the omitted region, and
//!   the share of kept states whose grid cell also holds omitted parent states (the boundary).

use std::collections::HashSet;

use serde::{Deserialize, Serialize};

use super::format::{Actions, Transitions};

/// The discretisation that SACo and the coverage counts use. (Fields in alphabetical order, as
/// manifests have always written them.)
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    pub bins: usize,
    pub high: Vec<f32>,
    pub low: Vec<f32>,
}

impl Grid {
    pub const DEFAULT_BINS: usize = 20;

    /// The range of states and next states over all `datasets`.
    pub fn spanning(datasets: &[&Transitions], bins: usize) -> Grid {
        let d = datasets[0].observation_dim;
        let mut low = vec![f32::INFINITY; d];
        let mut high = vec![f32::NEG_INFINITY; d];
        for t in datasets {
            for row in t.observations.chunks(d).chain(t.next_observations.chunks(d)) {
                for (i, v) in row.iter().enumerate() {
                    low[i] = low[i].min(*v);
                    high[i] = high[i].max(*v);
                }
            }
        }
        Grid { bins, low, high }
    }

    pub fn cell(&self, state: &[f32]) -> Vec<u16> {
        state
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(v, (lo, hi))| {
                if hi <= lo {
                    return 0;
                }
                let position = ((v - lo) / (hi - lo) * self.bins as f32).floor();
                position.clamp(0.0, (self.bins - 1) as f32) as u16
            })
            .collect()
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Returns {
    pub episodes: usize,
    pub max: f64,
    pub mean: f64,
    pub min: f64,
    pub std: f64,
}

/// A manifest's `metrics`: what a dataset's content measures (Schweighofer et al.'s TQ and SACo,
/// coverage counts), and for a reduction how much of the omitted region it still touches.
/// Fields in alphabetical order, the order manifests have always been written in.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DatasetMetrics {
    pub grid: Grid,
    /// A reduction's view of the region its predicate omits (absent when it keeps by fraction only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub omitted: Option<OmittedRegion>,
    pub returns: Returns,
    /// What `returns` is over, when not this dataset's own episodes (a reduction: its parent's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub returns_of: Option<String>,
    pub saco: f64,
    /// The data SACo is relative to.
    pub saco_reference: String,
    /// Null when the collection had no random and expert returns to scale by.
    pub tq: Option<f64>,
    pub tq_reference: Option<TqReference>,
    pub unique_state_actions: usize,
    pub unique_states: usize,
}

/// The returns TQ scales between: the random policy's (0) and the expert's (1).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TqReference {
    pub expert: f64,
    pub random: f64,
}

/// A reduction's measures of the omitted region.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OmittedRegion {
    /// Share of the reduction's next states that lie in the omitted region.
    pub next_states_in_omitted_region: f64,
    /// Parent states the predicate removed.
    pub parent_states_omitted: usize,
    /// Share of the reduction's states in grid cells that also hold omitted parent states.
    pub states_in_boundary_cells: f64,
}

/// Returns of the dataset's episodes (row ranges from one start to the next; the last episode of
/// a collection may be cut by the budget and is counted as it is).
pub fn returns(t: &Transitions) -> Returns {
    returns_of(t, &t.episodes())
}

/// Returns of the given episodes (row ranges) of `t`.
pub fn returns_of(t: &Transitions, episodes: &[std::ops::Range<usize>]) -> Returns {
    let values: Vec<f64> = episodes.iter().map(|range| t.rewards[range.clone()].iter().map(|r| *r as f64).sum()).collect();
    let (mean, std) = crate::eval::mean_std(&values);
    Returns {
        episodes: values.len(),
        mean,
        std,
        min: values.iter().copied().fold(f64::INFINITY, f64::min),
        max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    }
}

/// A cell (and optionally an action cell) as one 64-bit key: counting distinct keys needs no
/// allocation per row. (std's SipHash with its fixed keys: the same on every run.)
fn key(cell: &[u16], action: &[u16]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    cell.hash(&mut hasher);
    action.hash(&mut hasher);
    hasher.finish()
}

pub fn unique_states(t: &Transitions, grid: &Grid) -> usize {
    (0..t.len()).map(|row| key(&grid.cell(t.observation(row)), &[])).collect::<HashSet<_>>().len()
}

pub fn unique_state_actions(t: &Transitions, grid: &Grid) -> usize {
    match &t.actions {
        Actions::Discrete(actions) => (0..t.len()).map(|row| key(&grid.cell(t.observation(row)), &[actions[row] as u16])).collect::<HashSet<_>>().len(),
        Actions::Continuous { values, dims } => {
            let action_grid = Grid::spanning_actions(values, *dims, grid.bins);
            (0..t.len()).map(|row| key(&grid.cell(t.observation(row)), &action_grid.cell(&values[row * dims..(row + 1) * dims]))).collect::<HashSet<_>>().len()
        }
    }
}

impl Grid {
    fn spanning_actions(values: &[f32], dims: usize, bins: usize) -> Grid {
        let mut low = vec![f32::INFINITY; dims];
        let mut high = vec![f32::NEG_INFINITY; dims];
        for row in values.chunks(dims) {
            for (i, v) in row.iter().enumerate() {
                low[i] = low[i].min(*v);
                high[i] = high[i].max(*v);
            }
        }
        Grid { bins, low, high }
    }
}

/// Trajectory quality given the random and expert mean returns of the same run.
pub fn trajectory_quality(mean_return: f64, random_return: f64, expert_return: f64) -> Option<f64> {
    let span = expert_return - random_return;
    (span.abs() > 1e-9).then(|| (mean_return - random_return) / span)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::Action;

    fn tiny() -> Transitions {
        let mut t = Transitions::empty(1, None);
        // Two episodes: returns 3 and 1; states 0.0, 0.5, 1.0 and 0.0.
        t.push(&[0.0], &Action::Discrete(0), 1.0, &[0.5], false, false, true);
        t.push(&[0.5], &Action::Discrete(1), 1.0, &[1.0], false, false, false);
        t.push(&[1.0], &Action::Discrete(1), 1.0, &[1.0], true, false, false);
        t.push(&[0.0], &Action::Discrete(1), 1.0, &[0.5], false, true, true);
        t
    }

    #[test]
    fn grid_cells_unique_counts_and_returns() {
        let t = tiny();
        let grid = Grid { bins: 2, low: vec![0.0], high: vec![1.0] };
        assert_eq!(grid.cell(&[0.0]), [0]);
        assert_eq!(grid.cell(&[0.5]), [1]);
        assert_eq!(grid.cell(&[1.0]), [1], "the top edge falls in the last bin");
        assert_eq!(unique_states(&t, &grid), 2);
        // (cell 0, a 0), (cell 1, a 1), (cell 0, a 1)
        assert_eq!(unique_state_actions(&t, &grid), 3);
        let r = returns(&t);
        assert_eq!((r.episodes, r.mean, r.min, r.max), (2, 2.0, 1.0, 3.0));
        assert_eq!(trajectory_quality(2.0, 1.0, 3.0), Some(0.5));
    }
}

//! What the behaviour did after each transition, for the learners that evaluate the behaviour
//! policy instead of improving on it (BVE's SARSA target needs the next action a′, MCE regresses
//! on the Monte-Carlo return-to-go).
//!
//! Both come from the episodes in the order the behaviour played them. A collected dataset holds
//! its episodes whole and in order. A reduced one does not (omission and the fraction drop rows),
//! so its columns are read from its parent through `parent_index`: a kept transition's next action
//! and return are those of the episode the behaviour actually played, not of the rows that were
//! kept. A parent that is itself reduced is followed up to the collected data.
//!
//! At an episode's end: a terminated transition has no next action and needs none (its target
//! does not bootstrap); the last transition of a truncated episode (a time limit, or the cut of a
//! `mixed` dataset) has a successor the data never recorded, so its next action is missing
//! (`has_next` false: BVE leaves such rows out of its loss) and its return-to-go is the truncated
//! sum (MCE's estimate is biased low there, as Monte-Carlo returns of cut episodes always are).

use std::path::Path;

use anyhow::{Context, Result};

use super::format::{Actions, Dataset, Transitions};

use crate::input_error;

/// The behaviour's episodes as it played them (the collected dataset at the root of a reduced
/// dataset's parents), and where each row of the training dataset lies in them.
#[derive(Debug, Clone, PartialEq)]
pub struct BehaviourEpisodes {
    actions: Vec<i64>,
    rewards: Vec<f32>,
    /// Whether the row is the last of its episode (terminated, truncated, or followed by a start).
    ends: Vec<bool>,
    /// Row of the training dataset → row of the episodes.
    rows: Vec<usize>,
}

/// One value per row of the training dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct BehaviourColumns {
    /// The action the behaviour took at the next state of the same episode; 0 where `has_next` is
    /// false.
    pub next_action: Vec<i64>,
    /// Whether the next action is known: false at every episode end.
    pub has_next: Vec<bool>,
    /// Σ_k γ^k r_{t+k} to the end of the recorded episode.
    pub return_to_go: Vec<f32>,
}

impl BehaviourEpisodes {
    /// The episodes behind `dataset`: its own when it was collected, its parents' (followed
    /// through `parent_index`) when it was reduced.
    pub fn of(dataset: &Dataset) -> Result<BehaviourEpisodes> {
        match (&dataset.transitions.parent_index, &dataset.manifest.parent) {
            (None, _) => Self::of_episodes(&dataset.transitions).with_context(|| format!("{}", dataset.dir.display())),
            (Some(rows), Some(parent)) => {
                // As the manifest records it (relative paths are the reducer's working directory's,
                // as `data plot` reads them too).
                let path = parent.path.clone();
                let loaded = load_parent(&path, &dataset.dir)?;
                if loaded.manifest.key != parent.key {
                    return Err(input_error!(
                        "{}: the parent dataset {} has key {}, but this dataset was reduced from key {} (the parent was replaced)",
                        dataset.dir.display(),
                        path.display(),
                        loaded.manifest.key,
                        parent.key
                    ));
                }
                let mut whole = Self::of(&loaded)?;
                let count = whole.rows.len();
                let pick = |row: i64| {
                    usize::try_from(row).ok().filter(|&r| r < count).ok_or_else(|| {
                        input_error!("{}: parent_index {row} is outside the parent's {count} rows", dataset.dir.display())
                    })
                };
                whole.rows = rows.iter().map(|&r| pick(r).map(|r| whole.rows[r])).collect::<Result<_>>()?;
                Ok(whole)
            }
            (Some(_), None) => Err(input_error!(
                "{}: the dataset has a parent_index but its manifest names no parent, so the behaviour's next actions and returns are unknown",
                dataset.dir.display()
            )),
        }
    }

    /// The episodes of a dataset that holds them whole and in order.
    pub fn of_episodes(t: &Transitions) -> Result<BehaviourEpisodes> {
        let Actions::Discrete(actions) = &t.actions else {
            return Err(input_error!("the behaviour's next actions are defined here for discrete actions only"));
        };
        let n = actions.len();
        let ends = (0..n).map(|i| t.terminated[i] || t.truncated[i] || i + 1 == n || t.episode_starts[i + 1]).collect();
        Ok(BehaviourEpisodes { actions: actions.clone(), rewards: t.rewards.clone(), ends, rows: (0..n).collect() })
    }

    /// Each training row's next action and return-to-go, returns discounted by γ.
    pub fn columns(&self, gamma: f64) -> BehaviourColumns {
        let n = self.actions.len();
        let mut next_action = vec![0; n];
        let mut has_next = vec![false; n];
        let mut return_to_go = vec![0f32; n];
        let mut running = 0f64;
        for i in (0..n).rev() {
            if self.ends[i] {
                running = 0.0;
            } else {
                next_action[i] = self.actions[i + 1];
                has_next[i] = true;
            }
            running = self.rewards[i] as f64 + gamma * running;
            return_to_go[i] = running as f32;
        }
        BehaviourColumns {
            next_action: self.rows.iter().map(|&r| next_action[r]).collect(),
            has_next: self.rows.iter().map(|&r| has_next[r]).collect(),
            return_to_go: self.rows.iter().map(|&r| return_to_go[r]).collect(),
        }
    }
}

fn load_parent(path: &Path, child: &Path) -> Result<Dataset> {
    if !path.is_dir() {
        return Err(input_error!(
            "{}: its parent dataset {} is not there; the behaviour's next actions and returns are read from it (regenerate it, or train on the parent)",
            child.display(),
            path.display()
        ));
    }
    Dataset::load(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two episodes: one terminated after 3 steps, one truncated after 2.
    fn episodes() -> Transitions {
        let mut t = Transitions::empty(1, None);
        t.observations = vec![0.0; 5];
        t.next_observations = vec![0.0; 5];
        t.actions = Actions::Discrete(vec![1, 0, 1, 0, 0]);
        t.rewards = vec![1.0, 2.0, 4.0, 1.0, 3.0];
        t.terminated = vec![false, false, true, false, false];
        t.truncated = vec![false, false, false, false, true];
        t.episode_starts = vec![true, false, false, true, false];
        t
    }

    #[test]
    fn next_actions_and_returns_follow_each_episode_to_its_end() {
        let columns = BehaviourEpisodes::of_episodes(&episodes()).unwrap().columns(0.5);
        assert_eq!(columns.next_action, [0, 1, 0, 0, 0]);
        assert_eq!(columns.has_next, [true, true, false, true, false]);
        // 1 + 0.5·(2 + 0.5·4) = 3; 2 + 0.5·4 = 4; 4; 1 + 0.5·3 = 2.5; 3.
        assert_eq!(columns.return_to_go, [3.0, 4.0, 4.0, 2.5, 3.0]);
    }
}

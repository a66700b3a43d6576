//! Dataset columns as tensors (made once, at load) and seeded minibatches: a Rust-RNG draw of
//! row indices and one `index_select` per column.

use tch::Tensor;

use super::format::{Actions, Transitions};

/// The columns a learner trains on.
pub struct TensorDataset {
    pub observations: Tensor,
    /// i64 [N] (discrete) or f32 [N, dims] (continuous).
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_observations: Tensor,
    /// 1.0 where the episode ended inside the MDP (no bootstrap), else 0.0; f32 [N].
    pub terminated: Tensor,
    pub len: i64,
}

/// One minibatch (named fields, never a tuple).
pub struct Batch {
    pub observations: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_observations: Tensor,
    pub terminated: Tensor,
    /// The rows drawn, i64 [B], and the observations of the dataset they index (a handle, not a
    /// copy), so a learner can keep per-row values of a dataset and gather them.
    pub index: Tensor,
    pub source: Tensor,
}

impl Batch {
    /// The same minibatch (handles to the same tensors, no copy).
    pub fn shallow_clone(&self) -> Batch {
        Batch {
            observations: self.observations.shallow_clone(),
            actions: self.actions.shallow_clone(),
            rewards: self.rewards.shallow_clone(),
            next_observations: self.next_observations.shallow_clone(),
            terminated: self.terminated.shallow_clone(),
            index: self.index.shallow_clone(),
            source: self.source.shallow_clone(),
        }
    }
}

impl TensorDataset {
    pub fn new(t: &Transitions) -> TensorDataset {
        let rows = t.len() as i64;
        let d = t.observation_dim as i64;
        let actions = match &t.actions {
            Actions::Discrete(a) => Tensor::from_slice(a),
            Actions::Continuous { values, dims } => Tensor::from_slice(values).view([rows, *dims as i64]),
        };
        let terminated: Vec<f32> = t.terminated.iter().map(|&x| if x { 1.0 } else { 0.0 }).collect();
        TensorDataset {
            observations: Tensor::from_slice(&t.observations).view([rows, d]),
            actions,
            rewards: Tensor::from_slice(&t.rewards),
            next_observations: Tensor::from_slice(&t.next_observations).view([rows, d]),
            terminated: Tensor::from_slice(&terminated),
            len: rows,
        }
    }

    /// A uniform minibatch of `size` rows (with replacement), indices from `rng`.
    pub fn sample(&self, rng: &mut impl rand::Rng, size: i64) -> Batch {
        self.rows(&crate::nets::sample_indices(rng, self.len, size))
    }

    pub fn rows(&self, index: &Tensor) -> Batch {
        Batch {
            observations: self.observations.index_select(0, index),
            actions: self.actions.index_select(0, index),
            rewards: self.rewards.index_select(0, index),
            next_observations: self.next_observations.index_select(0, index),
            terminated: self.terminated.index_select(0, index),
            index: index.shallow_clone(),
            source: self.observations.shallow_clone(),
        }
    }
}

//! Environments: the registry declared under `envs/`, and the pyo3 bridge that steps them.

mod bridge;
pub mod check;
mod registry;

pub use bridge::{Action, Cause, Env, EnvError, Policy, RandomPolicy, Space, Step};
pub use registry::{ActionType, CollectDefaults, EnvSpec, InRange, Registry, Score, feature_index};

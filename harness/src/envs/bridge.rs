//! The narrow door to Python: one environment instance, reset and step from Rust.
//!
//! Each call does its Python work inside one `Python::attach` closure and turns any exception into
//! an [`EnvError`] that names the environment, the call, and the Python exception. Observations
//! cross as float32 buffers (no per-value conversion); terminated and truncated stay separate.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;

use pyo3::buffer::PyBuffer;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use rand::{Rng, RngExt};

use super::registry::{ActionType, EnvSpec};
use crate::python::{self, PyFailure};

#[derive(Debug, Clone, PartialEq)]
pub enum Space {
    Discrete { n: usize },
    Box { low: Vec<f32>, high: Vec<f32> },
}

impl Space {
    pub fn dim(&self) -> usize {
        match self {
            Space::Discrete { .. } => 1,
            Space::Box { low, .. } => low.len(),
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Space::Discrete { n } => format!("Discrete({n})"),
            Space::Box { low, high } => {
                let range = |v: &[f32]| match v.iter().all(|x| *x == v[0]) {
                    true => format!("{}", v[0]),
                    false => "…".to_string(),
                };
                format!("Box({}, [{}, {}])", low.len(), range(low), range(high))
            }
        }
    }

    /// A uniformly random action from the harness's own RNG (never the simulator's: highway-env
    /// rebuilds its spaces on every reset, so their seeds would not carry over).
    pub fn sample(&self, rng: &mut impl Rng) -> Action {
        match self {
            Space::Discrete { n } => Action::Discrete(rng.random_range(0..*n as i64)),
            Space::Box { low, high } => {
                Action::Continuous(low.iter().zip(high).map(|(l, h)| l + (h - l) * rng.random::<f32>()).collect())
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    Discrete(i64),
    Continuous(Vec<f32>),
}

/// Anything that picks an action for an observation: a rule set, a trained network, random play.
pub trait Policy {
    fn act(&mut self, observation: &[f32]) -> Action;
}

/// Uniform random actions from a seeded stream of exid's own.
pub struct RandomPolicy {
    pub space: Space,
    pub rng: rand_pcg::Pcg64,
}

impl Policy for RandomPolicy {
    fn act(&mut self, _observation: &[f32]) -> Action {
        self.space.sample(&mut self.rng)
    }
}

/// One transition's outcome as the environment reported it.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub observation: Vec<f32>,
    pub reward: f64,
    /// The episode ended inside the MDP (the TD target must not bootstrap).
    pub terminated: bool,
    /// The episode was cut by a time limit (the TD target still bootstraps).
    pub truncated: bool,
}

/// A failure inside an environment: which one, which call, and what Python said.
#[derive(Debug, thiserror::Error)]
#[error("environment {env}: {call} failed: {cause}")]
pub struct EnvError {
    pub env: String,
    pub call: &'static str,
    pub cause: Cause,
}

#[derive(Debug, thiserror::Error)]
pub enum Cause {
    #[error("Python raised {0}")]
    Python(PyFailure),
    #[error("{0}")]
    Contract(String),
}

pub struct Env {
    spec: EnvSpec,
    observation_dim: usize,
    action_space: Space,
    /// Bound methods and helpers, looked up once so a step is one call.
    env: Py<PyAny>,
    step_method: Py<PyAny>,
    reset_method: Py<PyAny>,
    as_float32: Py<PyAny>,
}

impl Env {
    /// Import the family's adapter and build the environment with `factory(id, config)`.
    pub fn make(spec: &EnvSpec) -> Result<Env, EnvError> {
        let fail = |call, cause| EnvError { env: spec.id.clone(), call, cause };
        python::start().map_err(|e| fail("start Python", Cause::Contract(format!("{e:#}"))))?;
        Python::attach(|py| {
            let py_fail = |call, e: PyErr| fail(call, Cause::Python(python::describe(py, &e)));
            let module = import_adapter(py, spec).map_err(|e| py_fail("import adapter", e))?;
            let json = py.import("json").and_then(|j| j.getattr("loads")).map_err(|e| py_fail("import json", e))?;
            let config = json.call1((spec.config.to_string(),)).map_err(|e| py_fail("decode config", e))?;
            let env = module
                .getattr(spec.factory.as_str())
                .and_then(|factory| factory.call1((spec.id.as_str(), config)))
                .map_err(|e| py_fail("make", e))?;
            let numpy = py.import("numpy").map_err(|e| py_fail("import numpy", e))?;
            let as_float32 = numpy.getattr("ascontiguousarray").map_err(|e| py_fail("import numpy", e))?;
            let spaces = (|| -> PyResult<(Space, Space)> {
                Ok((read_space(&env.getattr("observation_space")?)?, read_space(&env.getattr("action_space")?)?))
            })()
            .map_err(|e| py_fail("read spaces", e))?;
            let (observation_space, action_space) = spaces;
            let observation_dim = match &observation_space {
                Space::Box { low, .. } => low.len(),
                Space::Discrete { .. } => {
                    return Err(fail("read spaces", Cause::Contract("a discrete observation space is not supported; the adapter must return a flat Box".into())));
                }
            };
            let declared = |what: &str, names: usize, actual: usize| {
                fail("read spaces", Cause::Contract(format!(
                    "the registry declares {names} {what} names but the environment has {actual} (fix {})",
                    spec.family_dir.join("family.toml").display()
                )))
            };
            if observation_dim != spec.features.len() {
                return Err(declared("feature", spec.features.len(), observation_dim));
            }
            let (action_count, action_type) = match &action_space {
                Space::Discrete { n } => (*n, ActionType::Discrete),
                Space::Box { low, .. } => (low.len(), ActionType::Continuous),
            };
            if action_type != spec.action_type {
                return Err(fail("read spaces", Cause::Contract(format!(
                    "the registry declares {:?} actions but the environment's are {action_type:?} (fix {})",
                    spec.action_type,
                    spec.family_dir.join("family.toml").display()
                ))));
            }
            if action_count != spec.actions.len() {
                return Err(declared("action", spec.actions.len(), action_count));
            }
            Ok(Env {
                step_method: env.getattr("step").map_err(|e| py_fail("make", e))?.unbind(),
                reset_method: env.getattr("reset").map_err(|e| py_fail("make", e))?.unbind(),
                env: env.unbind(),
                as_float32: as_float32.unbind(),
                spec: spec.clone(),
                observation_dim,
                action_space,
            })
        })
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    pub fn observation_dim(&self) -> usize {
        self.observation_dim
    }

    pub fn action_space(&self) -> &Space {
        &self.action_space
    }

    /// The (low, high) of a continuous action space; `None` for discrete actions.
    pub fn action_box(&self) -> Option<(Vec<f32>, Vec<f32>)> {
        match &self.action_space {
            Space::Box { low, high } => Some((low.clone(), high.clone())),
            Space::Discrete { .. } => None,
        }
    }

    /// `reset(seed=seed)`; with `None`, the environment continues its own seeded RNG stream.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>, EnvError> {
        Python::attach(|py| {
            let result = match seed {
                Some(seed) => {
                    let kwargs = PyDict::new(py);
                    kwargs.set_item("seed", seed).map_err(|e| self.python_error(py, "reset", e))?;
                    self.reset_method.bind(py).call((), Some(&kwargs))
                }
                None => self.reset_method.bind(py).call0(),
            }
            .map_err(|e| self.python_error(py, "reset", e))?;
            let tuple = result.cast::<PyTuple>().map_err(|_| self.contract("reset", "did not return (observation, info)"))?;
            let observation = tuple.get_item(0).map_err(|e| self.python_error(py, "reset", e))?;
            self.read_observation(py, "reset", &observation)
        })
    }

    pub fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        Python::attach(|py| {
            let result = match (action, &self.action_space) {
                (Action::Discrete(a), Space::Discrete { n }) if (0..*n as i64).contains(a) => {
                    self.step_method.bind(py).call1((*a,))
                }
                (Action::Continuous(values), Space::Box { low, .. }) if values.len() == low.len() => {
                    let array = self.as_float32.bind(py).call1((values.clone(), "float32"));
                    array.and_then(|array| self.step_method.bind(py).call1((array,)))
                }
                _ => {
                    let message = format!("action {action:?} is outside the action space {}", self.action_space.describe());
                    return Err(self.contract("step", &message));
                }
            }
            .map_err(|e| self.python_error(py, "step", e))?;
            let tuple = result.cast::<PyTuple>().map_err(|_| self.contract("step", "did not return a tuple"))?;
            if tuple.len() != 5 {
                return Err(self.contract("step", "did not return (observation, reward, terminated, truncated, info)"));
            }
            let item = |i| tuple.get_item(i).map_err(|e| self.python_error(py, "step", e));
            let observation = self.read_observation(py, "step", &item(0)?)?;
            let reward: f64 = item(1)?.extract().map_err(|e| self.python_error(py, "step (reward)", e))?;
            let terminated = item(2)?.is_truthy().map_err(|e| self.python_error(py, "step (terminated)", e))?;
            let truncated = item(3)?.is_truthy().map_err(|e| self.python_error(py, "step (truncated)", e))?;
            Ok(Step { observation, reward, terminated, truncated })
        })
    }

    /// Observations must be float32 buffers of the declared length; anything else is converted
    /// once through numpy (cheap for the rare env that is not float32 already).
    fn read_observation(&self, py: Python<'_>, call: &'static str, observation: &Bound<'_, PyAny>) -> Result<Vec<f32>, EnvError> {
        let values = match PyBuffer::<f32>::get(observation) {
            Ok(buffer) => buffer.to_vec(py),
            Err(_) => self
                .as_float32
                .bind(py)
                .call1((observation, "float32"))
                .and_then(|array| PyBuffer::<f32>::get(&array)?.to_vec(py)),
        }
        .map_err(|e| self.python_error(py, call, e))?;
        if values.len() != self.observation_dim {
            let message = format!("returned an observation of {} values, expected {}", values.len(), self.observation_dim);
            return Err(self.contract(call, &message));
        }
        Ok(values)
    }

    fn python_error(&self, py: Python<'_>, call: &'static str, error: PyErr) -> EnvError {
        EnvError { env: self.spec.id.clone(), call, cause: Cause::Python(python::describe(py, &error)) }
    }

    fn contract(&self, call: &'static str, message: &str) -> EnvError {
        EnvError { env: self.spec.id.clone(), call, cause: Cause::Contract(message.to_string()) }
    }

    /// A number the adapter exposes on the unwrapped environment (e.g. a patient's `basal_rate`).
    pub fn attribute(&self, name: &str) -> Result<f64, EnvError> {
        Python::attach(|py| {
            self.env
                .bind(py)
                .getattr("unwrapped")
                .and_then(|env| env.getattr(name))
                .and_then(|value| value.extract::<f64>())
                .map_err(|e| self.python_error(py, "read attribute", e))
        })
    }
}

impl Drop for Env {
    fn drop(&mut self) {
        // Release simulator resources (renderers, files); errors on close are not actionable.
        Python::attach(|py| {
            let _ = self.env.bind(py).call_method0("close");
        });
    }
}

/// Adapters executed so far, by file. A module is published only once fully executed: two threads
/// may both execute it (exec releases the GIL while importing), and the first to finish wins.
/// The lock is held only for the map lookup and insert, never across Python work.
static ADAPTERS: Mutex<BTreeMap<PathBuf, Py<PyAny>>> = Mutex::new(BTreeMap::new());

fn import_adapter<'py>(py: Python<'py>, spec: &EnvSpec) -> PyResult<Bound<'py, PyAny>> {
    let cached = |py| ADAPTERS.lock().unwrap_or_else(|e| e.into_inner()).get(&spec.adapter).map(|m| m.clone_ref(py));
    if let Some(module) = cached(py) {
        return Ok(module.into_bound(py));
    }
    let name = format!("exid_envs_{}", spec.family.replace(|c: char| !c.is_ascii_alphanumeric(), "_"));
    let util = py.import("importlib.util")?;
    let path = spec.adapter.to_string_lossy().into_owned();
    let module_spec = util.call_method1("spec_from_file_location", (&name, path))?;
    let module = util.call_method1("module_from_spec", (&module_spec,))?;
    module_spec.getattr("loader")?.call_method1("exec_module", (&module,))?;
    let mut adapters = ADAPTERS.lock().unwrap_or_else(|e| e.into_inner());
    let module = adapters.entry(spec.adapter.clone()).or_insert_with(|| module.unbind()).clone_ref(py);
    drop(adapters);
    let module = module.into_bound(py);
    py.import("sys")?.getattr("modules")?.set_item(&name, &module)?;
    Ok(module)
}

fn read_space(space: &Bound<'_, PyAny>) -> PyResult<Space> {
    let kind: String = space.get_type().name()?.extract()?;
    match kind.as_str() {
        "Discrete" => {
            let start: i64 = space.getattr("start")?.extract()?;
            if start != 0 {
                return Err(pyo3::exceptions::PyValueError::new_err("Discrete spaces must start at 0"));
            }
            Ok(Space::Discrete { n: space.getattr("n")?.extract()? })
        }
        "Box" => {
            let flat = |name| -> PyResult<Vec<f32>> {
                let array = space.getattr(name)?.call_method1("astype", ("float32",))?.call_method0("ravel")?;
                PyBuffer::<f32>::get(&array)?.to_vec(space.py())
            };
            Ok(Space::Box { low: flat("low")?, high: flat("high")? })
        }
        other => Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "space {other} is not supported (expected Discrete or a flat Box)"
        ))),
    }
}

//! Minari interop through the embedded Python `minari` package (HDF5 storage): an exid dataset
//! becomes a Minari dataset that `minari.load_dataset` reads, and back.
//!
//! Episodes map one to one (Minari stores T+1 observations per episode: the states and the last
//! next state). Minari needs each episode's last step to say how it ended; an exid fragment that
//! ends mid-episode (a reduced dataset's) is exported as truncated there.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use pyo3::buffer::PyBuffer;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

use super::format::{Actions, Transitions};
use crate::envs::ActionType;
use crate::python;

fn py_error<'py>(py: Python<'py>, call: &str) -> impl Fn(PyErr) -> anyhow::Error + 'py {
    let call = call.to_string();
    move |error| anyhow!("minari {call} failed: Python raised {}", python::describe(py, &error))
}

fn array<'py, T: bytemuck::Pod>(py: Python<'py>, numpy: &Bound<'py, PyAny>, values: &[T], dtype: &str, shape: (usize, usize)) -> PyResult<Bound<'py, PyAny>> {
    let bytes = PyBytes::new(py, bytemuck::cast_slice(values));
    let flat = numpy.call_method1("frombuffer", (bytes, dtype))?;
    if shape.1 == 0 { flat.call_method1("copy", ()) } else { flat.call_method1("reshape", ((shape.0, shape.1),))?.call_method0("copy") }
}

/// Point Minari at `root` (its MINARI_DATASETS_PATH) for the calls that follow.
fn use_root(py: Python<'_>, root: &Path) -> PyResult<()> {
    py.import("os")?.getattr("environ")?.set_item("MINARI_DATASETS_PATH", root.to_string_lossy().as_ref())
}

/// Write `t` as Minari dataset `id` under `root` (MINARI_DATASETS_PATH for this call).
pub fn export(t: &Transitions, action_type: ActionType, action_bounds: Option<(Vec<f32>, Vec<f32>)>, actions: usize, id: &str, root: &Path) -> Result<()> {
    python::start()?;
    std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
    Python::attach(|py| {
        let fail = |call| py_error(py, call);
        use_root(py, root).map_err(fail("setup"))?;
        let numpy = py.import("numpy").map_err(fail("import numpy"))?;
        let minari = py.import("minari").map_err(fail("import"))?;
        let gym = py.import("gymnasium.spaces").map_err(fail("import gymnasium"))?;
        let buffer_class = py.import("minari.data_collector").and_then(|m| m.getattr("EpisodeBuffer")).map_err(fail("import"))?;
        let d = t.observation_dim;
        let episodes = PyList::empty(py);
        for (index, range) in t.episodes().into_iter().enumerate() {
            let rows = range.len();
            let mut observations = t.observations[range.start * d..range.end * d].to_vec();
            observations.extend_from_slice(t.next_observation(range.end - 1));
            let mut truncated = t.truncated[range.clone()].to_vec();
            let last = rows - 1;
            truncated[last] = truncated[last] || !t.terminated[range.end - 1];
            let actions_array = match &t.actions {
                Actions::Discrete(a) => array(py, &numpy, &a[range.clone()], "int64", (rows, 0)),
                Actions::Continuous { values, dims } => array(py, &numpy, &values[range.start * dims..range.end * dims], "float32", (rows, *dims)),
            }
            .map_err(fail("build an episode"))?;
            let bools = |v: &[bool]| v.iter().map(|b| *b as u8).collect::<Vec<u8>>();
            let kwargs = PyDict::new(py);
            (|| -> PyResult<()> {
                kwargs.set_item("id", index)?;
                kwargs.set_item("observations", array(py, &numpy, &observations, "float32", (rows + 1, d))?)?;
                kwargs.set_item("actions", actions_array)?;
                kwargs.set_item("rewards", array(py, &numpy, &t.rewards[range.clone()], "float32", (rows, 0))?)?;
                kwargs.set_item("terminations", array(py, &numpy, &bools(&t.terminated[range.clone()]), "bool", (rows, 0))?)?;
                kwargs.set_item("truncations", array(py, &numpy, &bools(&truncated), "bool", (rows, 0))?)?;
                episodes.append(buffer_class.call((), Some(&kwargs))?)
            })()
            .map_err(fail("build an episode"))?;
        }
        let observation_space = gym
            .getattr("Box")
            .and_then(|b| b.call1((f32::NEG_INFINITY, f32::INFINITY, (d,), "float32")))
            .map_err(fail("build spaces"))?;
        let action_space = match (action_type, action_bounds) {
            (ActionType::Discrete, _) => gym.getattr("Discrete").and_then(|c| c.call1((actions,))),
            (ActionType::Continuous, Some((low, high))) => {
                let low = array(py, &numpy, &low, "float32", (low.len(), 0)).map_err(fail("build spaces"))?;
                let high = array(py, &numpy, &high, "float32", (high.len(), 0)).map_err(fail("build spaces"))?;
                gym.getattr("Box").and_then(|c| c.call1((low, high)))
            }
            (ActionType::Continuous, None) => return Err(anyhow!("a continuous dataset needs its action bounds to export")),
        }
        .map_err(fail("build spaces"))?;
        let kwargs = PyDict::new(py);
        (|| -> PyResult<()> {
            kwargs.set_item("observation_space", observation_space)?;
            kwargs.set_item("action_space", action_space)?;
            kwargs.set_item("algorithm_name", "exid")?;
            kwargs.set_item("author", "exid")?;
            kwargs.set_item("description", "Exported by exid (exid data export --format minari).")?;
            kwargs.set_item("data_format", "hdf5")?;
            kwargs.set_item("jpeg_encoding", false)?;
            Ok(())
        })()
        .map_err(fail("configure"))?;
        minari.getattr("create_dataset_from_buffers").and_then(|f| f.call((id, episodes), Some(&kwargs))).map_err(fail("create_dataset_from_buffers"))?;
        Ok(())
    })
}

/// Read Minari dataset `id` under `root` into exid columns.
pub fn import(id: &str, root: &Path, observation_dim: usize, action_type: ActionType, action_dims: usize) -> Result<Transitions> {
    python::start()?;
    Python::attach(|py| {
        let fail = |call| py_error(py, call);
        use_root(py, root).map_err(fail("setup"))?;
        let numpy = py.import("numpy").map_err(fail("import numpy"))?;
        let dataset = py.import("minari").and_then(|m| m.call_method1("load_dataset", (id,))).map_err(fail("load_dataset"))?;
        let as_vec_f32 = |value: Bound<'_, PyAny>| -> PyResult<Vec<f32>> {
            let array = numpy.call_method1("ascontiguousarray", (value, "float32"))?;
            PyBuffer::<f32>::get(&array)?.to_vec(py)
        };
        let as_vec_i64 = |value: Bound<'_, PyAny>| -> PyResult<Vec<i64>> {
            let array = numpy.call_method1("ascontiguousarray", (value, "int64"))?;
            PyBuffer::<i64>::get(&array)?.to_vec(py)
        };
        let as_bools = |value: Bound<'_, PyAny>| -> PyResult<Vec<bool>> { Ok(as_vec_i64(value)?.into_iter().map(|v| v != 0).collect()) };
        let mut t = Transitions::empty(observation_dim, (action_type == ActionType::Continuous).then_some(action_dims));
        let d = observation_dim;
        for episode in dataset.call_method0("iterate_episodes").and_then(|e| e.try_iter()).map_err(fail("iterate_episodes"))? {
            let episode = episode.map_err(fail("read an episode"))?;
            let read = |name: &str| episode.getattr(name);
            let observations = read("observations").and_then(as_vec_f32).map_err(fail("read observations"))?;
            let rewards = read("rewards").and_then(as_vec_f32).map_err(fail("read rewards"))?;
            let rows = rewards.len();
            if observations.len() != (rows + 1) * d {
                return Err(anyhow!("minari dataset {id}: an episode has {} observation values, expected ({rows} + 1) × {d}", observations.len()));
            }
            t.observations.extend_from_slice(&observations[..rows * d]);
            t.next_observations.extend_from_slice(&observations[d..]);
            match &mut t.actions {
                Actions::Discrete(all) => all.extend(read("actions").and_then(as_vec_i64).map_err(fail("read actions"))?),
                Actions::Continuous { values, .. } => values.extend(read("actions").and_then(as_vec_f32).map_err(fail("read actions"))?),
            }
            t.rewards.extend(rewards);
            t.terminated.extend(read("terminations").and_then(as_bools).map_err(fail("read terminations"))?);
            t.truncated.extend(read("truncations").and_then(as_bools).map_err(fail("read truncations"))?);
            t.episode_starts.extend((0..rows).map(|row| row == 0));
        }
        if t.actions.len() != t.len() || t.terminated.len() != t.len() {
            return Err(anyhow!("minari dataset {id}: actions or flags do not match the number of steps"));
        }
        Ok(t)
    })
}

//! The environment bridge from Rust: every family resets and steps, seeds fix trajectories,
//! and Python failures arrive as typed errors.

use exid::envs::check::{check, random_rollout};
use exid::envs::{Action, Cause, Env, Registry, Space};

fn registry() -> Registry {
    Registry::load_default().expect("the shipped registry loads")
}

/// Reset with a seed and step a few random actions; return the observations seen.
fn trajectory(id: &str, seed: u64, steps: usize) -> Vec<Vec<f32>> {
    let registry = registry();
    let spec = registry.get(id).unwrap();
    let mut env = Env::make(spec).unwrap();
    let mut rng = exid::seed::rng(seed, "test-actions");
    let mut seen = vec![env.reset(Some(seed)).unwrap()];
    for _ in 0..steps {
        let step = env.step(&env.action_space().sample(&mut rng)).unwrap();
        assert_eq!(step.observation.len(), spec.features.len(), "{id}");
        assert!(step.reward.is_finite(), "{id}");
        seen.push(step.observation);
        if step.terminated || step.truncated {
            seen.push(env.reset(None).unwrap());
        }
    }
    seen
}

#[test]
fn every_family_resets_and_steps_with_the_declared_spaces() {
    let registry = registry();
    let families: std::collections::BTreeSet<_> = registry.specs().map(|s| s.family.clone()).collect();
    assert_eq!(families.into_iter().collect::<Vec<_>>(), ["classic", "highway", "minigrid", "salespromotion", "simglucose"]);
    for (id, steps, space) in [
        ("CartPole-v1", 50, Space::Discrete { n: 2 }),
        ("LunarLander-v3", 50, Space::Discrete { n: 4 }),
        ("MiniGrid-LavaGapS7-v0", 50, Space::Discrete { n: 3 }),
        ("highway-fast-v0", 5, Space::Discrete { n: 5 }),
    ] {
        let env = Env::make(registry.get(id).unwrap()).unwrap();
        assert_eq!(env.action_space(), &space, "{id}");
        assert!(trajectory(id, 3, steps).len() > steps, "{id}");
    }
    let glucose = Env::make(registry.get("simglucose-adult001-v0").unwrap()).unwrap();
    assert!(matches!(glucose.action_space(), Space::Box { low, .. } if low == &[0.0]));
    assert_eq!(glucose.observation_dim(), 4);
}

#[test]
fn minigrid_observations_are_the_flat_image_divided_by_ten() {
    let observation = &trajectory("MiniGrid-LavaGapS7-v0", 0, 0)[0];
    assert_eq!(observation.len(), 98);
    // The agent's own cell (3, 6) holds no object in its view encoding: the view shows the
    // cells around it; every value is an object or colour index / 10.
    for value in observation {
        let scaled = value * 10.0;
        assert!((scaled - scaled.round()).abs() < 1e-4 && (0.0..=10.0).contains(&scaled), "{value}");
    }
    // LavaGap is walled: some cell in view is a wall (object index 2 -> 0.2).
    assert!(observation.iter().step_by(2).any(|v| (v - 0.2).abs() < 1e-6));
}

#[test]
fn the_same_seed_gives_identical_trajectories_and_another_seed_does_not() {
    for id in ["CartPole-v1", "MountainCar-v0", "Acrobot-v1", "MiniGrid-Dynamic-Obstacles-Random-6x6-v0"] {
        let spec = registry().get(id).unwrap().clone();
        let report = check(&spec, 11, 400).unwrap();
        assert!(report.deterministic(), "{id}");
        assert_ne!(random_rollout(&spec, 12, 400).unwrap().digest, report.first.digest, "{id}");
    }
    assert_eq!(trajectory("highway-fast-v0", 5, 8), trajectory("highway-fast-v0", 5, 8));
}

#[test]
fn simglucose_seeded_resets_start_new_reproducible_days() {
    let registry = registry();
    let spec = registry.get("simglucose-adolescent003-v0").unwrap();
    let day = |seed: u64, resets: usize| {
        let mut env = Env::make(spec).unwrap();
        let mut starts = vec![env.reset(Some(seed)).unwrap()];
        for _ in 1..resets {
            starts.push(env.reset(None).unwrap());
        }
        // A fixed, modest basal rate: the glucose trace is the patient's, not an overdose.
        let steps: Vec<_> = (0..20).map(|_| env.step(&Action::Continuous(vec![0.02])).unwrap().observation).collect();
        (starts, steps)
    };
    let (starts, steps) = day(7, 3);
    assert_eq!((starts.clone(), steps.clone()), day(7, 3), "same seed, same days");
    assert_ne!(starts[0], starts[1], "an unseeded reset starts a new day");
    assert_ne!(starts[1], starts[2]);
    assert_ne!(day(8, 1).0[0], starts[0], "another seed, another day");
    assert!(steps.iter().all(|cgm| cgm.iter().all(|v| (39.0..=600.0).contains(v))), "{steps:?}");
}

#[test]
fn simglucose_fast_parameters_are_bit_identical_to_pandas_ones() {
    exid::python::start().unwrap();
    let adapter = exid::paths::envs_dir().join("simglucose/adapter.py");
    let code = format!(
        r#"
import importlib.util, numpy as np
spec = importlib.util.spec_from_file_location("glucose_adapter_test", {adapter:?})
adapter = importlib.util.module_from_spec(spec); spec.loader.exec_module(adapter)
from simglucose.patient.t1dpatient import T1DPatient, Action, PATIENT_PARA_FILE
series = adapter._row(PATIENT_PARA_FILE, "adult#004")
def run(params):
    patient = T1DPatient(params, random_init_bg=True, seed=5)
    trace = []
    for t in range(300):
        patient.step(Action(CHO=40.0 if 60 <= t < 68 else 0.0, insulin=0.02))
        trace.append(patient.state.copy())
    return np.array(trace)
slow, fast = run(series), run(adapter.FastParams(series))
assert np.array_equal(slow, fast), "FastParams changed the trajectory"
"#
    );
    pyo3::Python::attach(|py| {
        let code = std::ffi::CString::new(code).unwrap();
        py.run(&code, None, None).map_err(|e| exid::python::describe(py, &e)).unwrap();
    });
}

/// Runs Python `code` in the embedded interpreter; a Python exception fails the test with its text.
fn run_python(code: &str) -> String {
    exid::python::start().unwrap();
    pyo3::Python::attach(|py| {
        let code = std::ffi::CString::new(code).unwrap();
        let locals = pyo3::types::PyDict::new(py);
        py.run(&code, None, Some(&locals)).map_err(|e| exid::python::describe(py, &e)).unwrap();
        use pyo3::types::PyAnyMethods;
        locals.get_item("result").and_then(|r| r.extract::<String>()).unwrap_or_default()
    })
}

#[test]
fn salespromotion_replays_neorl2s_seven_recorded_episodes_bit_for_bit_and_matches_its_val_statistics() {
    let root = exid::paths::project_root();
    let helper = root.join("tests/salespromotion/replay.py");
    let adapter = root.join("envs/salespromotion/adapter.py");
    let reference = root.join("tests/data/salespromotion/reference-rollouts.npz");
    // Every hidden state, observation, reward and rule draw of the 350 recorded days exactly (the
    // port fed with the recorded draws), the user model's test vectors to 1e-6 (2e-6 for the fee's
    // standard deviation), the user order and seed -> user table, and the port's own seeded draws
    // against NeoRL-2's val-mode means for the same users.
    let summary = run_python(&format!(
        "import importlib.util\nspec = importlib.util.spec_from_file_location('salespromotion_replay', {helper:?})\n\
         helper = importlib.util.module_from_spec(spec); spec.loader.exec_module(helper)\n\
         result = helper.main({adapter:?}, {reference:?})\n"
    ));
    assert!(summary.starts_with("7 episodes, 350 days replayed"), "{summary}");
    println!("{summary}");
}

#[test]
fn salespromotion_refuses_unknown_users_misshaped_actions_and_damaged_weights_naming_the_env_and_call() {
    let registry = registry();
    let mut spec = registry.get("salespromotion-v0").unwrap().clone();
    spec.config["user"] = serde_json::json!(10_000);
    let error = Env::make(&spec).err().expect("user 10000 does not exist");
    assert_eq!(
        error.to_string(),
        "environment salespromotion-v0: make failed: Python raised ValueError: salespromotion: unknown user index 10000 (expected an integer from 0 to 9999)"
    );

    let mut env = Env::make(registry.get("salespromotion-v0").unwrap()).unwrap();
    env.reset(Some(1)).unwrap();
    let error = env.step(&Action::Continuous(vec![0.5])).unwrap_err();
    assert_eq!(error.to_string(), "environment salespromotion-v0: step failed: action Continuous([0.5]) is outside the action space Box(2, [-1, 1])");
    let error = env.step(&Action::Continuous(vec![f32::NAN, 0.0])).unwrap_err();
    assert!(error.to_string().starts_with("environment salespromotion-v0: step failed: Python raised ValueError: salespromotion: step: action [nan, 0.0] is not finite"), "{error}");

    // A copy of the family whose weight file has one byte changed.
    let tmp = tempfile::tempdir().unwrap();
    let source = exid::paths::envs_dir().join("salespromotion");
    let copy = tmp.path().join("salespromotion");
    for dir in ["", "data", "rules", "omission"] {
        std::fs::create_dir_all(copy.join(dir)).unwrap();
        for entry in std::fs::read_dir(source.join(dir)).unwrap() {
            let path = entry.unwrap().path();
            if path.is_file() {
                std::fs::copy(&path, copy.join(dir).join(path.file_name().unwrap())).unwrap();
            }
        }
    }
    let weights = copy.join("data/user_model.npz");
    let mut bytes = std::fs::read(&weights).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 1;
    std::fs::write(&weights, bytes).unwrap();
    let damaged = Registry::load(tmp.path()).unwrap();
    let error = Env::make(damaged.get("salespromotion-v0").unwrap()).err().expect("a damaged weight file is refused");
    let message = error.to_string();
    assert!(message.starts_with("environment salespromotion-v0: make failed: Python raised DataError: salespromotion: "), "{message}");
    assert!(message.contains("user_model.npz has sha256") && message.contains("expected d17152ecaef2"), "{message}");
}

#[test]
fn python_exceptions_and_contract_breaks_become_typed_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let family = tmp.path().join("broken");
    std::fs::create_dir_all(&family).unwrap();
    std::fs::write(
        family.join("adapter.py"),
        r#"
import gymnasium as gym, numpy as np
class Broken(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)
    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}
    def step(self, action):
        if action == 1:
            raise RuntimeError("the simulator diverged")
        return np.zeros(3, dtype=np.float32), 0.0, False, False, {}
def make(env_id, config):
    if config.get("fail_at_make"):
        raise ValueError("bad config")
    return Broken()
"#,
    )
    .unwrap();
    std::fs::write(
        family.join("family.toml"),
        "description = \"broken on purpose\"\nadapter = \"adapter.py\"\ncheck_steps = 5\n\
         [defaults]\nfeatures = [\"a\", \"b\"]\nactions = [\"zero\", \"one\"]\n\
         [[env]]\nid = \"Broken-v0\"\n[[env]]\nid = \"BrokenAtMake-v0\"\nconfig = { fail_at_make = true }\n",
    )
    .unwrap();
    let registry = Registry::load(tmp.path()).unwrap();

    let error = Env::make(registry.get("BrokenAtMake-v0").unwrap()).err().expect("make must fail");
    assert_eq!((error.env.as_str(), error.call), ("BrokenAtMake-v0", "make"));
    assert!(matches!(&error.cause, Cause::Python(f) if f.kind == "ValueError" && f.message == "bad config"));

    let mut env = Env::make(registry.get("Broken-v0").unwrap()).unwrap();
    env.reset(Some(0)).unwrap();
    let error = env.step(&Action::Discrete(1)).unwrap_err();
    assert_eq!(error.call, "step");
    match &error.cause {
        Cause::Python(failure) => {
            assert_eq!((failure.kind.as_str(), failure.message.as_str()), ("RuntimeError", "the simulator diverged"));
            assert!(failure.traceback.contains("adapter.py"), "{}", failure.traceback);
        }
        other => panic!("expected a Python failure, got {other:?}"),
    }
    assert_eq!(error.to_string(), "environment Broken-v0: step failed: Python raised RuntimeError: the simulator diverged");

    let error = env.step(&Action::Discrete(0)).unwrap_err();
    assert!(error.to_string().contains("observation of 3 values, expected 2"), "{error}");
    let error = env.step(&Action::Discrete(2)).unwrap_err();
    assert!(error.to_string().contains("outside the action space Discrete(2)"), "{error}");
}

/// Kovatchev et al.'s risk index of one glucose reading (mg/dL), as simglucose computes it.
fn risk_index(glucose: f64) -> f64 {
    10.0 * (1.509 * (glucose.ln().powf(1.084) - 5.381)).powi(2)
}

#[test]
fn simglucose_rewards_are_the_level_risk_by_default_and_upstream_risk_diff_on_request() {
    let registry = registry();
    let spec = registry.get("simglucose-adult001-v0").unwrap();
    assert_eq!(spec.config["reward"], "risk", "the shipped default");
    let day = |reward: &str| {
        let mut spec = spec.clone();
        spec.config["reward"] = reward.into();
        let mut env = Env::make(&spec).unwrap();
        let first = env.reset(Some(3)).unwrap();
        let steps: Vec<_> = (0..30).map(|_| env.step(&Action::Continuous(vec![0.01])).unwrap()).collect();
        (first, steps)
    };
    // Each step pays minus the risk of its own newest reading (cgm_0 of the next observation).
    let (first, level) = day("risk");
    for step in &level {
        let expected = -risk_index(step.observation[0] as f64);
        assert!((step.reward - expected).abs() < 1e-3 * (1.0 + expected.abs()), "{} vs {expected}", step.reward);
    }
    // Upstream's risk_diff telescopes: the rewards after the first step sum to the risk of the
    // first step's reading minus the last one's. (The first step's reward starts from a reading
    // the reset does not show: upstream measures the sensor again for the first observation.)
    let (same_first, diff) = day("risk_diff");
    assert_eq!(same_first, first, "the reward does not change the simulation");
    let total: f64 = diff[1..].iter().map(|s| s.reward).sum();
    let expected = risk_index(diff[0].observation[0] as f64) - risk_index(diff.last().unwrap().observation[0] as f64);
    assert!((total - expected).abs() < 1e-3 * (1.0 + expected.abs()), "{total} vs {expected}");

    let mut unknown = spec.clone();
    unknown.config["reward"] = "tir".into();
    let message = format!("{:#}", Env::make(&unknown).err().expect("an unknown reward is refused"));
    assert!(message.contains("unknown simglucose reward 'tir' (known: risk, risk_diff)"), "{message}");
}

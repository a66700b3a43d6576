//! MOPO: the dynamics ensemble fits a known linear system; MOPO with h = 0 is its base learner
//! (Double DQN, SAC) bit for bit; with rollouts, a saved state (model buffer included) and the
//! random streams continue exactly.

use std::collections::BTreeMap;

use exid::algos::dynamics::{ActionInput, DynamicsConfig, Ensemble};
use exid::algos::{self, Algo, ContinuousSpace, Learner, Progress, Spec};
use exid::data::Transitions;
use exid::data::batch::TensorDataset;
use exid::envs::Action;
use rand::RngExt;
use tch::Tensor;

mod common;
use common::tester::{self, Subject};

/// s' = A s + B a, r = c·s, never terminating; s ∈ [−1, 1]², a ∈ [−1, 1].
fn linear_system(rows: usize, seed: u64) -> Transitions {
    let mut rng = exid::seed::rng(seed, "linear-system");
    let mut t = Transitions::empty(2, Some(1));
    for _ in 0..rows {
        let s = [rng.random::<f32>() * 2.0 - 1.0, rng.random::<f32>() * 2.0 - 1.0];
        let a = rng.random::<f32>() * 2.0 - 1.0;
        let next = [0.9 * s[0] + 0.2 * s[1], -0.1 * s[0] + 0.8 * s[1] + 0.5 * a];
        t.push(&s, &Action::Continuous(vec![a]), (s[0] - 2.0 * s[1]) as f64, &next, false, false, true);
    }
    t
}

fn small_model() -> DynamicsConfig {
    DynamicsConfig { members: 3, elites: 2, hidden: vec![64, 64], max_epochs: 60, ..DynamicsConfig::default() }
}

#[test]
fn the_dynamics_ensemble_fits_a_known_linear_system() {
    let data = TensorDataset::new(&linear_system(3000, 1));
    let mut model = Ensemble::new(2, ActionInput::Continuous(1), &small_model(), 0);
    let fit = model.fit(&data, &data.actions, 0).unwrap();
    assert_eq!(fit.elites.len(), 2);
    let fresh = TensorDataset::new(&linear_system(500, 2));
    let p = model.predict(&fresh.observations, &fresh.actions);
    for k in 0..2 {
        let state_error = f64::try_from((p.next_mean.get(k) - &fresh.next_observations).abs().mean(tch::Kind::Float)).unwrap();
        let reward_error = f64::try_from((p.reward_mean.get(k) - &fresh.rewards).abs().mean(tch::Kind::Float)).unwrap();
        let done_max = f64::try_from(p.terminated.get(k).max()).unwrap();
        let done_mean = f64::try_from(p.terminated.get(k).mean(tch::Kind::Float)).unwrap();
        assert!(state_error < 0.03, "elite {k}: mean |s' error| {state_error}");
        assert!(reward_error < 0.05, "elite {k}: mean |r error| {reward_error}");
        // Rollouts end a branch where the probability exceeds 0.5.
        assert!(done_max < 0.5 && done_mean < 0.05, "elite {k}: termination probability up to {done_max} (mean {done_mean}) on data that never ends");
    }
}

/// Sales Promotion's expert always offers the same discount: an action input constant in the
/// data. Other values of it (which a policy will try) must stay inputs the model can read, not
/// values a million spreads out whose predicted rewards run away (they reached 10⁵ and MOPO NaN).
#[test]
fn an_input_constant_in_the_data_keeps_the_model_bounded_elsewhere() {
    let mut rng = exid::seed::rng(5, "constant-action");
    let mut t = Transitions::empty(2, Some(2));
    for _ in 0..2000 {
        let s = [rng.random::<f32>() * 2.0 - 1.0, rng.random::<f32>() * 2.0 - 1.0];
        let a = rng.random::<f32>() * 2.0 - 1.0;
        t.push(&s, &Action::Continuous(vec![a, -1.0]), (s[0] + a) as f64, &[0.9 * s[0], 0.8 * s[1] + 0.5 * a], false, false, true);
    }
    let data = TensorDataset::new(&t);
    let mut model = Ensemble::new(2, ActionInput::Continuous(2), &small_model(), 0);
    model.fit(&data, &data.actions, 0).unwrap();
    for other in [0.0f32, 1.0] {
        let actions = data.actions.narrow(0, 0, 200).shallow_clone();
        let actions = Tensor::cat(&[actions.narrow(1, 0, 1), Tensor::full([200, 1], other as f64, (tch::Kind::Float, tch::Device::Cpu))], 1);
        let p = model.predict(&data.observations.narrow(0, 0, 200), &actions);
        let largest = f64::try_from(p.reward_mean.abs().max()).unwrap();
        // Rewards in the data lie in [−2, 2]; a model that reads the input ±1 spread off stays near.
        assert!(largest < 20.0, "discount {other}: predicted |r| up to {largest}");
    }
}

/// One-step discrete data: state x, two actions, reward 1 for action (x > 0).
fn discrete_data(rows: usize) -> Transitions {
    let mut rng = exid::seed::rng(3, "discrete");
    let mut t = Transitions::empty(2, None);
    for _ in 0..rows {
        let s = [rng.random::<f32>() * 2.0 - 1.0, rng.random::<f32>() * 2.0 - 1.0];
        let a = rng.random_range(0..2i64);
        let good = (s[0] > 0.0) == (a == 1);
        t.push(&s, &Action::Discrete(a), if good { 1.0 } else { 0.0 }, &[s[1], s[0]], rng.random::<f32>() < 0.1, false, true);
    }
    t
}

fn space() -> ContinuousSpace {
    ContinuousSpace { low: vec![-1.0], high: vec![1.0], observation_mean: vec![0.0, 0.0], observation_std: vec![0.58, 0.58] }
}

fn build(algo: Algo, config: &str, continuous: bool, seed: u64, data: &TensorDataset) -> Box<dyn Learner> {
    build_with(algo, toml::from_str(config).unwrap(), continuous, seed, data).0
}

/// The learner and its whole config (defaults filled in).
fn build_with(algo: Algo, config: toml::Table, continuous: bool, seed: u64, data: &TensorDataset) -> (Box<dyn Learner>, serde_json::Value) {
    // One libtorch thread, as every exid learner process runs: a second one spins against any other
    // process on a 2-core machine (here 15x slower with a sweep beside it).
    tch::set_num_threads(1);
    let dynamics = (algo == Algo::Mopo).then(|| {
        let action = if continuous { ActionInput::Continuous(1) } else { ActionInput::Discrete(2) };
        let mut model = Ensemble::new(2, action, &DynamicsConfig { max_epochs: 3, ..small_model() }, 0);
        let actions = data.actions.shallow_clone();
        model.fit(data, &actions, 0).unwrap();
        model
    });
    let spec = Spec {
        observation_dim: 2,
        actions: if continuous { 1 } else { 2 },
        seed,
        config,
        knowledge: None,
        continuous: continuous.then(space),
        dynamics,
        behaviour: None,
    };
    algos::build(algo, spec).unwrap()
}

fn train(learner: &mut dyn Learner, data: &TensorDataset, steps: u64, seed: u64) -> Vec<f64> {
    let mut sampler = exid::seed::rng(seed, "batches");
    (0..steps)
        .map(|step| learner.update(&data.sample(&mut sampler, 32), Progress { step, unit: 0, step_in_unit: step }).iter().map(|(_, t)| t.double_value(&[])).sum())
        .collect()
}

fn state(learner: &dyn Learner) -> BTreeMap<String, Tensor> {
    learner.state().into_iter().filter(|(name, _)| !name.starts_with("mopo.")).collect()
}

#[test]
fn mopo_with_horizon_zero_is_its_base_learner_bit_for_bit() {
    for continuous in [false, true] {
        let data = TensorDataset::new(&if continuous { linear_system(400, 4) } else { discrete_data(400) });
        let (base_algo, base, table) = if continuous { (Algo::Sac, "hidden = [32, 32]\n", "sac") } else { (Algo::Dqn, "hidden = [32, 32]\n", "dqn") };
        let mut plain = build(base_algo, base, continuous, 7, &data);
        let mut mopo = build(Algo::Mopo, &format!("horizon = 0\npenalty = 0.0\n[{table}]\n{base}"), continuous, 7, &data);
        assert_eq!(train(plain.as_mut(), &data, 150, 1), train(mopo.as_mut(), &data, 150, 1), "continuous {continuous}: same statistics");
        let (a, b) = (state(plain.as_ref()), state(mopo.as_ref()));
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
        for (name, tensor) in &a {
            assert!(tensor.equal(&b[name]), "continuous {continuous}: {name} differs from the base learner");
        }
        let mut rolling = build(Algo::Mopo, &format!("horizon = 2\nrollout_every = 50\nrollout_starts = 64\n[{table}]\n{base}"), continuous, 7, &data);
        assert_ne!(train(plain.as_mut(), &data, 60, 2), train(rolling.as_mut(), &data, 60, 2), "continuous {continuous}: model data must change the run");
    }
}

/// MOPO, with each base learner, through the shared tester (`tests/common/tester.rs`): its
/// model buffer and rollout streams are part of what continues exactly.
#[test]
fn mopo_with_rollouts_resumes_exactly() {
    for continuous in [false, true] {
        let data = TensorDataset::new(&if continuous { linear_system(400, 5) } else { discrete_data(400) });
        let table = if continuous { "sac" } else { "dqn" };
        let config = format!("horizon = 3\nrollout_every = 20\nrollout_starts = 50\n[{table}]\nhidden = [32, 32]\n");
        let subject = Subject { algo: Algo::Mopo, build: &|config, seed| build_with(Algo::Mopo, config, continuous, seed, &data), train: &|learner, steps, seed| train(learner, &data, steps, seed) };
        tester::resumes_exactly_and_seeds_matter(&subject, &config);
        let mut rolled = build(Algo::Mopo, &config, continuous, 9, &data);
        train(rolled.as_mut(), &data, 50, 1);
        assert!(rolled.state().iter().any(|(name, _)| name == "mopo.buffer.observations"), "the model buffer is part of the state");
    }
}

#[test]
fn every_config_field_changes_behaviour() {
    // Rollouts every 10 steps, so the model buffer fills past `buffer_rollouts` within the run.
    let base = "horizon = 2\nrollout_every = 10\nrollout_starts = 64\n";
    for continuous in [false, true] {
        let data = TensorDataset::new(&if continuous { linear_system(400, 6) } else { discrete_data(400) });
        let (own, other) = if continuous { ("sac", "dqn") } else { ("dqn", "sac") };
        let config = format!("{base}[{own}]\nhidden = [16, 16]\n");
        let subject = Subject { algo: Algo::Mopo, build: &|config, seed| build_with(Algo::Mopo, config, continuous, seed, &data), train: &|learner, steps, seed| train(learner, &data, steps, seed) };
        // The other kind's base learner, and the discrete rollout policy's ε with continuous
        // actions, are not used: their fields cannot matter here.
        let unused = |pointer: &str| pointer.starts_with(&format!("/{other}/")) || (continuous && pointer == "/epsilon");
        let checked = tester::every_config_field_matters(&subject, &config, 80, &unused);
        // MOPO's own 6 or 7 fields and its base learner's.
        assert!(checked >= 12, "mopo ({own}): only {checked} fields checked");
    }
}

//! The one learner tester: the checks every learner passes (discrete, continuous, MOPO with its
//! inner learners), written once. A test file describes its toy problem as a [`Subject`] (how to
//! build the learner, how to train it on the problem's data); these functions do the checking.

use std::collections::BTreeMap;

use exid::algos::{Algo, Learner};
use tch::Tensor;

use super::perturb;

/// A learner on a test's problem.
pub struct Subject<'a> {
    pub algo: Algo,
    /// The learner built from a settings table and a seed, with its whole resolved config
    /// (defaults filled in), as `algos::build` returns it.
    pub build: &'a dyn Fn(toml::Table, u64) -> (Box<dyn Learner>, serde_json::Value),
    /// `steps` updates on the problem's data, minibatches drawn from `seed`; one number a step
    /// (the test's summary of the step's statistics).
    pub train: &'a dyn Fn(&mut dyn Learner, u64, u64) -> Vec<f64>,
}

impl Subject<'_> {
    fn learner(&self, config: &str, seed: u64) -> Box<dyn Learner> {
        (self.build)(toml::from_str(config).unwrap(), seed).0
    }
}

fn snapshot(learner: &dyn Learner) -> BTreeMap<String, Tensor> {
    learner.state().into_iter().map(|(name, t)| (name, t.copy())).collect()
}

/// Finite statistics and parameters that move; a saved state and random streams loaded into a
/// learner built from another seed continue bit for bit (statistics and every state tensor); the
/// same seed repeats the run, another seed changes it.
pub fn resumes_exactly_and_seeds_matter(subject: &Subject, config: &str) {
    let name = subject.algo.name();
    let mut learner = subject.learner(config, 5);
    let before = snapshot(learner.as_ref());
    let first = (subject.train)(learner.as_mut(), 40, 1);
    assert!(first.iter().all(|v| v.is_finite()), "{name}: non-finite statistics");
    let saved = snapshot(learner.as_ref());
    assert!(saved.iter().any(|(n, t)| t.is_floating_point() && !t.equal(&before[n])), "{name}: parameters did not change");
    let streams = learner.streams();
    let straight = (subject.train)(learner.as_mut(), 40, 2);

    let mut restored = subject.learner(config, 99);
    restored.load_state(&saved).unwrap();
    restored.load_streams(&streams).unwrap();
    let resumed = (subject.train)(restored.as_mut(), 40, 2);
    assert_eq!(straight, resumed, "{name}: a restored learner continues bit for bit");
    let restored_state = snapshot(restored.as_ref());
    for (tensor_name, tensor) in learner.state() {
        assert!(tensor.equal(&restored_state[&tensor_name]), "{name}: {tensor_name} differs after the resumed steps");
    }

    let again = (subject.train)(subject.learner(config, 5).as_mut(), 40, 1);
    assert_eq!(again, first, "{name}: same seed, different result");
    let other = (subject.train)(subject.learner(config, 6).as_mut(), 40, 1);
    assert_ne!(other, first, "{name}: another seed, same result");
}

/// Every leaf of the resolved config, changed alone, changes the state after `steps` updates;
/// `unused` says which leaves (JSON pointers) cannot matter on this problem, and the caller says
/// why. Returns how many leaves were checked.
pub fn every_config_field_matters(subject: &Subject, base: &str, steps: u64, unused: &dyn Fn(&str) -> bool) -> usize {
    let run = |config: toml::Table| {
        let mut learner = (subject.build)(config, 5).0;
        (subject.train)(learner.as_mut(), steps, 4);
        learner.state().into_iter().map(|(_, t)| t).collect::<Vec<Tensor>>()
    };
    let (_, resolved) = (subject.build)(toml::from_str(base).unwrap(), 5);
    let reference = run(toml::from_str(base).unwrap());
    let mut checked = 0;
    for (pointer, value) in super::leaves(&resolved, "") {
        if unused(&pointer) {
            continue;
        }
        let field = pointer.rsplit('/').next().unwrap();
        let mut changed = resolved.clone();
        *changed.pointer_mut(&pointer).unwrap() = perturb(field, &value);
        let result = run(toml::Table::try_from(&changed).unwrap());
        let same = result.len() == reference.len() && result.iter().zip(&reference).all(|(a, b)| a.size() == b.size() && a.equal(b));
        assert!(!same, "{}: changing `{pointer}` from {value} to {} changed nothing", subject.algo.name(), changed.pointer(&pointer).unwrap());
        checked += 1;
    }
    checked
}

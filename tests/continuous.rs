//! The continuous learners (SAC, CQL-SAC, TD3+BC, A2PR, SCQ, CPED, continuous ExID) on a one-step task whose best
//! action is known: they learn it; continuous ExID with λ = 0 is CQL-SAC bit for bit; a saved
//! state and random streams continue exactly; the same seed repeats, another one differs.

use std::collections::BTreeMap;
use std::path::Path;

use exid::algos::exid::Knowledge;
use exid::algos::teacher::{Teacher, TeacherConfig};
use exid::algos::{self, Algo, ContinuousSpace, Learner, Progress, Spec};
use exid::data::Transitions;
use exid::data::batch::TensorDataset;
use exid::envs::{Action, ActionType, EnvSpec};
use exid::knowledge::RuleSet;
use tch::Tensor;

mod common;
use common::tester::{self, Subject};

const CONTINUOUS: [Algo; 7] = [Algo::Sac, Algo::CqlSac, Algo::Td3Bc, Algo::A2pr, Algo::Scq, Algo::Cped, Algo::ExidSac];

/// One-step episodes: state x ∈ [−1, 1], action a ∈ [−2, 2] (environment units), reward −(a − x)²;
/// the best action is a = x. Actions in the data are uniform over the box.
fn bandit(rows: usize, seed: u64) -> Transitions {
    bandit_chain(rows, seed, false)
}

/// The bandit's rows; `chained`: each row leads on to the next one's state instead of ending the
/// episode (every tenth ends it), so that the discount and the targets matter too.
fn bandit_chain(rows: usize, seed: u64, chained: bool) -> Transitions {
    use rand::RngExt;
    let mut rng = exid::seed::rng(seed, "bandit");
    let draws: Vec<(f32, f32)> = (0..rows).map(|_| (rng.random::<f32>() * 2.0 - 1.0, rng.random::<f32>() * 4.0 - 2.0)).collect();
    let mut t = Transitions::empty(1, Some(1));
    for (i, &(x, a)) in draws.iter().enumerate() {
        let ends = !chained || i % 10 == 9 || i + 1 == rows;
        let next = if ends { 0.0 } else { draws[i + 1].0 };
        t.push(&[x], &Action::Continuous(vec![a]), -((a - x) as f64).powi(2), &[next], ends, false, !chained || i % 10 == 0);
    }
    t
}

fn bandit_spec() -> EnvSpec {
    common::test_env("Bandit-v0", vec!["x".into()], vec!["a".into()], ActionType::Continuous)
}

fn space() -> ContinuousSpace {
    ContinuousSpace { low: vec![-2.0], high: vec![2.0], observation_mean: vec![0.0], observation_std: vec![0.58] }
}

/// "For large x, act 1.5" (a poor rule on purpose: a teacher to disagree with).
fn knowledge(seed: u64) -> Knowledge {
    let rules = RuleSet::parse("if x > 0.3 { [1.5] }", Path::new("bandit.rules"), &bandit_spec()).unwrap();
    let config = TeacherConfig { hidden: vec![32, 32], ..TeacherConfig::default() };
    let teacher = Teacher::new(1, &rules.program.action, Some((vec![-2.0], vec![2.0])), &config, &mut exid::seed::rng(seed, "teacher"));
    Knowledge { rules: rules.program, teacher }
}

fn build(algo: Algo, config: &str, seed: u64) -> Box<dyn Learner> {
    build_with(algo, toml::from_str(config).unwrap(), seed).0
}

/// The learner and its whole config (defaults filled in).
fn build_with(algo: Algo, config: toml::Table, seed: u64) -> (Box<dyn Learner>, serde_json::Value) {
    // One libtorch thread, as every exid learner process runs: a second one spins against any other
    // process on a 2-core machine (here 15x slower with a sweep beside it).
    tch::set_num_threads(1);
    let knowledge = (algo == Algo::ExidSac).then(|| knowledge(seed));
    let spec = Spec { observation_dim: 1, actions: 1, seed, config, knowledge, continuous: Some(space()), dynamics: None, behaviour: None };
    algos::build(algo, spec).unwrap()
}

/// Small networks and the learning rates of a quick test.
fn config(algo: Algo) -> String {
    let sizes = "hidden = [64, 64]\n";
    match algo {
        Algo::Sac => format!("{sizes}actor_lr = 1e-3\ncritic_lr = 1e-3\ngamma = 0.0\n"),
        Algo::CqlSac => format!("{sizes}actor_lr = 1e-3\ncritic_lr = 1e-3\ngamma = 0.0\ncql_alpha = 0.1\n"),
        Algo::Td3Bc => format!("{sizes}actor_lr = 1e-3\ncritic_lr = 1e-3\ngamma = 0.0\n"),
        Algo::Cped => format!("{sizes}flow_hidden = [32, 32]\nactor_lr = 1e-3\ncritic_lr = 1e-3\nflow_lr = 1e-3\ngamma = 0.0\ndensity_weight = 0.1\n"),
        Algo::Scq => format!("{sizes}vae_hidden = [64, 64]\nactor_lr = 1e-3\ncritic_lr = 1e-3\ngamma = 0.0\n"),
        Algo::A2pr => format!("{sizes}vae_hidden = [64, 64]\nactor_lr = 1e-3\ncritic_lr = 1e-3\nvalue_lr = 1e-3\ngamma = 0.0\n"),
        _ => format!("lambda = 0.5\nwarm_start = 2\nupdate_every = 1\nchecks_per_unit = 10\n[base]\n{sizes}actor_lr = 1e-3\ncritic_lr = 1e-3\ngamma = 0.0\ncql_alpha = 0.1\n"),
    }
}

/// `steps` updates; per step, the sum of the statistics it measured. Every step reports the same
/// statistics by name (a term skipped on a step is reported unmeasured), which metrics.csv's
/// columns rely on.
fn train(learner: &mut dyn Learner, data: &TensorDataset, steps: u64, seed: u64) -> Vec<f64> {
    let mut sampler = exid::seed::rng(seed, "batches");
    let mut names: Option<Vec<&'static str>> = None;
    (0..steps)
        .map(|step| {
            let stats = learner.update(&data.sample(&mut sampler, 64), Progress { step, unit: step / 10, step_in_unit: step % 10 });
            let these: Vec<&'static str> = stats.iter().map(|(name, _)| *name).collect();
            assert_eq!(names.get_or_insert_with(|| these.clone()), &these, "step {step} reports other statistics than the first step");
            stats.iter().filter(|(_, t)| t.numel() > 0).map(|(_, t)| t.double_value(&[])).sum::<f64>()
        })
        .collect()
}

fn probe() -> Tensor {
    Tensor::from_slice(&[-0.8f32, -0.4, 0.0, 0.4, 0.8]).view([5, 1])
}

#[test]
fn sac_cql_sac_td3_bc_a2pr_scq_and_cped_learn_the_best_action() {
    let data = TensorDataset::new(&bandit(4000, 1));
    for algo in [Algo::Sac, Algo::CqlSac, Algo::Td3Bc, Algo::A2pr, Algo::Scq, Algo::Cped] {
        let mut learner = build(algo, &config(algo), 3);
        train(learner.as_mut(), &data, 3000, 1);
        let actions = Vec::<f32>::try_from(learner.act(&probe()).view([-1])).unwrap();
        let worst = actions.iter().zip([-0.8f32, -0.4, 0.0, 0.4, 0.8]).map(|(a, x)| (a - x).abs()).fold(0.0f32, f32::max);
        assert!(worst < 0.25, "{}: actions {actions:?} for states −0.8 … 0.8 (best a = x), worst error {worst}", algo.name());
    }
}

fn state_of(learner: &dyn Learner, prefix: &str) -> BTreeMap<String, Tensor> {
    learner.state().into_iter().filter(|(name, _)| name.starts_with(prefix)).collect()
}

#[test]
fn continuous_exid_with_lambda_zero_is_cql_sac_bit_for_bit() {
    let data = TensorDataset::new(&bandit(500, 2));
    let base = "hidden = [32, 32]\ncql_alpha = 1.0\n";
    let gates = "warm_start = 2\nupdate_every = 1\nchecks_per_unit = 10\n";
    let mut cql = build(Algo::CqlSac, base, 7);
    let mut exid0 = build(Algo::ExidSac, &format!("lambda = 0.0\n{gates}[base]\n{base}"), 7);
    let mut exid = build(Algo::ExidSac, &format!("lambda = 0.5\n{gates}[base]\n{base}"), 7);
    train(cql.as_mut(), &data, 200, 1);
    train(exid0.as_mut(), &data, 200, 1);
    train(exid.as_mut(), &data, 200, 1);
    for prefix in ["critic.", "actor.", "temperature."] {
        let (a, b, c) = (state_of(cql.as_ref(), prefix), state_of(exid0.as_ref(), prefix), state_of(exid.as_ref(), prefix));
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
        for (name, tensor) in &a {
            assert!(tensor.equal(&b[name]), "λ = 0: {name} differs from CQL-SAC");
        }
        if prefix == "critic." {
            assert!(a.iter().any(|(name, t)| !t.equal(&c[name])), "λ = 0.5 must change the critic");
        }
    }
    let updates = exid.state().into_iter().find(|(n, _)| n == "exid.teacher_updates").unwrap().1.int64_value(&[]);
    assert_eq!(exid.take_events().len() as i64, updates, "every teacher update is an event");
    // With a check due at every step after the warm start, every step either applies L_r or
    // refines the teacher instead, and every refinement follows a check.
    let counters: BTreeMap<&str, u64> = exid.counters().into_iter().collect();
    assert_eq!(counters["teacher_updates"], updates as u64);
    assert_eq!(counters["regularized_steps"] + counters["teacher_updates"], 200, "{counters:?}");
    assert!(counters["regularized_steps"] >= 20, "the warm start's 20 steps apply L_r: {counters:?}");
    assert!(counters["mc_checks"] >= counters["teacher_updates"], "{counters:?}");
}

/// Every continuous learner through the shared tester (`tests/common/tester.rs`), on the chained
/// bandit with γ = 0.9: with γ = 0 the targets ignore the next actions, and a learner that forgot
/// to save its target-noise stream would pass.
#[test]
fn saved_state_and_streams_continue_exactly_and_seeds_matter() {
    let data = TensorDataset::new(&bandit_chain(500, 3, true));
    for algo in CONTINUOUS {
        let subject = Subject { algo, build: &|config, seed| build_with(algo, config, seed), train: &|learner, steps, seed| train(learner, &data, steps, seed) };
        tester::resumes_exactly_and_seeds_matter(&subject, &config(algo).replace("gamma = 0.0", "gamma = 0.9"));
    }
}

#[test]
fn every_config_field_changes_behaviour() {
    let small = "hidden = [16, 16]\n";
    let bases = [
        (Algo::Sac, small.to_string()),
        (Algo::CqlSac, format!("{small}cql_samples = 2\n")),
        (Algo::Td3Bc, small.to_string()),
        (Algo::A2pr, format!("{small}vae_hidden = [16, 16]\n")),
        (Algo::Scq, format!("{small}vae_hidden = [16, 16]\n")),
        (Algo::Cped, format!("{small}flow_hidden = [16, 16]\nflow_layers = 2\n")),
        // Checks in every third unit of 10 steps, 4 of them, and a critic and actor quick enough
        // that the critic comes to prefer its own actions: every branch of the gate is reached
        // (checks deciding both ways) within the run, as in the discrete tester's ExID.
        (Algo::ExidSac, format!("lambda = 0.05\nwarm_start = 1\nupdate_every = 3\nchecks_per_unit = 4\nmc_passes = 4\nteacher_lr = 1e-6\n[base]\n{small}cql_samples = 2\nactor_lr = 1e-3\ncritic_lr = 1e-3\n")),
    ];
    let data = TensorDataset::new(&bandit_chain(500, 4, true));
    for (algo, base) in bases {
        let subject = Subject { algo, build: &|config, seed| build_with(algo, config, seed), train: &|learner, steps, seed| train(learner, &data, steps, seed) };
        tester::every_config_field_matters(&subject, &base, 150, &|_| false);
    }
}

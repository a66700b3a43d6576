//! The discrete learners: correctness on an MDP whose optimal Q is known, ExID's relation to
//! CQL, one shared tester every algorithm passes, and exact resume after a SIGKILL.

use std::collections::BTreeMap;
use std::path::Path;

use exid::algos::dqn::QCriticConfig;
use exid::algos::exid::Knowledge;
use exid::algos::teacher::{Teacher, TeacherConfig};
use exid::algos::{self, Algo, Learner, Progress, Spec};
use exid::data::Transitions;
use exid::data::batch::TensorDataset;
use exid::envs::{Action, ActionType, EnvSpec};
use exid::knowledge::RuleSet;

mod common;
use common::tester::{self, Subject};
use common::{exid, read};
use tch::Tensor;

const STATES: usize = 5;
const GAMMA: f64 = 0.9;

/// A chain: one-hot states 0..4, actions left (0) and right (1); reaching state 4 pays 1 and ends
/// the episode. Every (state, action) pair of states 0..3 appears `copies` times.
fn chain(copies: usize) -> Transitions {
    let one_hot = |s: usize| (0..STATES).map(|i| if i == s { 1.0 } else { 0.0 }).collect::<Vec<f32>>();
    let mut t = Transitions::empty(STATES, None);
    for _ in 0..copies {
        for s in 0..STATES - 1 {
            for a in 0..2 {
                let next = if a == 1 { s + 1 } else { s.saturating_sub(1) };
                let end = next == STATES - 1;
                t.push(&one_hot(s), &Action::Discrete(a as i64), if end { 1.0 } else { 0.0 }, &one_hot(next), end, false, true);
            }
        }
    }
    t
}

/// Episodes of a uniform random walk on the chain from state 0, each until the goal (terminated)
/// or 12 steps (truncated): data with whole episodes, for the learners that read the behaviour's
/// next actions and returns (BVE, MCE).
fn chain_walks(episodes: usize) -> Transitions {
    use rand::RngExt;
    let one_hot = |s: usize| (0..STATES).map(|i| if i == s { 1.0 } else { 0.0 }).collect::<Vec<f32>>();
    let mut rng = exid::seed::rng(0, "test-walks");
    let mut t = Transitions::empty(STATES, None);
    for _ in 0..episodes {
        let mut s = 0usize;
        for step in 0..12 {
            let a: usize = rng.random_range(0..2);
            let next = if a == 1 { s + 1 } else { s.saturating_sub(1) };
            let end = next == STATES - 1;
            t.push(&one_hot(s), &Action::Discrete(a as i64), if end { 1.0 } else { 0.0 }, &one_hot(next), end, !end && step == 11, step == 0);
            if end {
                break;
            }
            s = next;
        }
    }
    t
}

/// The data each learner trains on in these tests: random walks for those that need whole
/// episodes, the enumerated chain for the others.
fn data_for(algo: Algo) -> Transitions {
    if algo.needs_behaviour() { chain_walks(40) } else { chain(10) }
}

/// Q* of the chain (γ = 0.9): right is optimal everywhere.
fn optimal_q(s: usize, a: usize) -> f64 {
    let v = |s: usize| GAMMA.powi(3 - s as i32); // V*(s) for s ≤ 3
    match a {
        1 if s == 3 => 1.0,
        1 => GAMMA * v(s + 1),
        _ => GAMMA * v(s.saturating_sub(1)),
    }
}

fn table(text: &str) -> toml::Table {
    toml::from_str(text).unwrap()
}

fn chain_spec() -> EnvSpec {
    common::test_env("Chain-v0", (0..STATES).map(|i| format!("s{i}")).collect(), vec!["left".into(), "right".into()], ActionType::Discrete)
}

/// Knowledge for the chain: "in state 1 or 2, go left" (wrong on purpose: a teacher to disagree with).
fn chain_knowledge(seed: u64) -> Knowledge {
    let rules = RuleSet::parse("if s1 > 0.5 or s2 > 0.5 { left }", Path::new("chain.rules"), &chain_spec()).unwrap();
    let config = TeacherConfig { hidden: vec![32, 32], ..TeacherConfig::default() };
    let teacher = Teacher::new(STATES, &rules.program.action, None, &config, &mut exid::seed::rng(seed, "teacher"));
    Knowledge { rules: rules.program, teacher }
}

fn build(algo: Algo, config: &str, seed: u64) -> Box<dyn Learner> {
    build_with(algo, table(config), seed).0
}

/// The learner and its whole config (defaults filled in).
fn build_with(algo: Algo, config: toml::Table, seed: u64) -> (Box<dyn Learner>, serde_json::Value) {
    // One libtorch thread, as every exid learner process runs: a second one spins against any other
    // process on a 2-core machine (here 15x slower with a sweep beside it).
    tch::set_num_threads(1);
    let knowledge = (algo == Algo::Exid).then(|| chain_knowledge(seed));
    let behaviour = algo.needs_behaviour().then(|| exid::data::behaviour::BehaviourEpisodes::of_episodes(&data_for(algo)).unwrap());
    let spec = Spec { observation_dim: STATES as i64, actions: 2, seed, config, knowledge, continuous: None, dynamics: None, behaviour };
    algos::build(algo, spec).unwrap()
}

/// `steps` updates; per step, its first statistic. Every step reports the same statistics by
/// name, which metrics.csv's columns rely on.
fn train(learner: &mut dyn Learner, data: &TensorDataset, steps: u64, seed: u64) -> Vec<f64> {
    let mut sampler = exid::seed::rng(seed, "test-minibatches");
    let mut first_stat = Vec::new();
    let mut names: Option<Vec<&'static str>> = None;
    for step in 0..steps {
        let stats = learner.update(&data.sample(&mut sampler, 32), Progress { step, unit: step / 10, step_in_unit: step % 10 });
        let these: Vec<&'static str> = stats.iter().map(|(name, _)| *name).collect();
        assert_eq!(names.get_or_insert_with(|| these.clone()), &these, "step {step} reports other statistics than the first step");
        first_stat.push(stats[0].1.double_value(&[]));
    }
    first_stat
}

fn states() -> Tensor {
    Tensor::eye(STATES as i64, (tch::Kind::Float, tch::Device::Cpu))
}

#[test]
fn dqn_and_cql_recover_the_optimal_policy_and_dqn_the_optimal_values() {
    let data = TensorDataset::new(&chain(50));
    let small = "hidden = [64, 64]\nlr = 1e-3\ngamma = 0.9\ntarget_every = 50\n";
    for (algo, config) in [(Algo::Dqn, small.to_string()), (Algo::Cql, format!("{small}alpha = 0.01\n"))] {
        let mut learner = build(algo, &config, 3);
        train(learner.as_mut(), &data, 3000, 3);
        let q = tch::no_grad(|| learner.action_scores(&states()));
        for s in 0..STATES - 1 {
            let (left, right) = (q.double_value(&[s as i64, 0]), q.double_value(&[s as i64, 1]));
            assert!(right > left, "{algo:?}: state {s} prefers left ({left:.3} vs {right:.3})");
            if algo == Algo::Dqn {
                for (a, value) in [(0, left), (1, right)] {
                    assert!((value - optimal_q(s, a)).abs() < 0.05, "DQN Q({s},{a}) = {value:.3}, Q* = {:.3}", optimal_q(s, a));
                }
            }
        }
    }
}

/// The behaviour-value learners and CRR on random walks: a random walk's values still rise toward
/// the goal (Q^β(0, left) = 0.247 < Q^β(0, right) = 0.302 at γ 0.9), so acting greedily on Q^β
/// (BVE, MCE) or by CRR's filtered cloning goes right; MCE's values are the walk's own
/// discounted returns, below Q*.
#[test]
fn crr_bve_and_mce_go_right_on_random_walk_data() {
    let walks = chain_walks(400);
    let data = TensorDataset::new(&walks);
    let config = "hidden = [64, 64]\nlr = 1e-3\ngamma = 0.9\ntarget_every = 50\n";
    for algo in [Algo::Crr, Algo::Bve, Algo::Mce] {
        // BVE without its ranking term: on uniformly random data the term pulls the two actions'
        // values together (each is the data's action half the time), so only plain BVE
        // evaluates Q^β here.
        let config = match algo {
            Algo::Mce => "hidden = [64, 64]\nlr = 1e-3\ngamma = 0.9\n".to_string(),
            Algo::Bve => format!("{config}ranking = 0.0\n"),
            _ => config.to_string(),
        };
        let config = config.as_str();
        let mut learner = build_on(algo, config, 3, &walks);
        train(learner.as_mut(), &data, 2000, 3);
        let scores = tch::no_grad(|| learner.action_scores(&states()));
        for s in 0..STATES - 1 {
            let (left, right) = (scores.double_value(&[s as i64, 0]), scores.double_value(&[s as i64, 1]));
            assert!(right > left, "{algo:?}: state {s} prefers left ({left:.3} vs {right:.3})");
            if algo == Algo::Mce {
                assert!(right < optimal_q(s, 1) + 0.05, "MCE Q({s}, right) = {right:.3} is above Q* {:.3}", optimal_q(s, 1));
            }
        }
    }
}

/// As `build`, with the behaviour's episodes taken from `data`.
fn build_on(algo: Algo, config: &str, seed: u64, data: &Transitions) -> Box<dyn Learner> {
    tch::set_num_threads(1);
    let behaviour = algo.needs_behaviour().then(|| exid::data::behaviour::BehaviourEpisodes::of_episodes(data).unwrap());
    let spec = Spec { observation_dim: STATES as i64, actions: 2, seed, config: table(config), knowledge: None, continuous: None, dynamics: None, behaviour };
    algos::build(algo, spec).unwrap().0
}

fn critic_state(learner: &dyn Learner) -> BTreeMap<String, Tensor> {
    learner.state().into_iter().filter(|(name, _)| name.starts_with("critic.")).collect()
}

#[test]
fn exid_with_lambda_zero_is_cql_bit_for_bit_and_with_lambda_not() {
    let data = TensorDataset::new(&chain(20));
    // warm start 2 units and checks every unit: the gates, MC dropout and teacher updates all run.
    let common = "hidden = [32, 32]\nlr = 1e-3\ngamma = 0.9\n";
    let gates = "warm_start = 2\nupdate_every = 1\nchecks_per_unit = 10\n";
    let mut cql = build(Algo::Cql, common, 7);
    let mut exid0 = build(Algo::Exid, &format!("{common}{gates}lambda = 0.0\n"), 7);
    let mut exid = build(Algo::Exid, &format!("{common}{gates}lambda = 0.5\n"), 7);
    let cql_loss = train(cql.as_mut(), &data, 300, 1);
    let exid0_loss = train(exid0.as_mut(), &data, 300, 1);
    train(exid.as_mut(), &data, 300, 1);
    assert_eq!(cql_loss, exid0_loss, "identical TD losses at every step");
    let (a, b, c) = (critic_state(cql.as_ref()), critic_state(exid0.as_ref()), critic_state(exid.as_ref()));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, tensor) in &a {
        assert!(tensor.equal(&b[name]), "λ = 0: {name} differs from CQL");
    }
    assert!(a.iter().any(|(name, t)| !t.equal(&c[name])), "λ = 0.5 must change the critic");
    let updates = exid.state().into_iter().find(|(n, _)| n == "exid.teacher_updates").unwrap().1.int64_value(&[]);
    let events = exid.take_events();
    assert_eq!(events.len() as i64, updates, "every teacher update is an event");
}

/// ExID keeps coverage and the teacher's action per dataset row: what it gathers equals evaluating
/// the rules and the teacher on the batch, for one dataset, for batches of another, and after the
/// teacher's weights are replaced (as a restore does).
#[test]
fn exid_per_row_knowledge_equals_evaluating_the_batch() {
    use exid::algos::cql::CqlConfig;
    use exid::algos::exid::{Exid, ExidConfig};
    let config = ExidConfig { critic: CqlConfig { critic: QCriticConfig { hidden: vec![32, 32], ..QCriticConfig::default() }, ..CqlConfig::default() }, ..ExidConfig::default() };
    let spec = Spec { observation_dim: STATES as i64, actions: 2, seed: 3, config: toml::Table::new(), knowledge: Some(chain_knowledge(3)), continuous: None, dynamics: None, behaviour: None };
    let mut learner = Exid::new(spec, &config).unwrap();
    let (first, second) = (chain_knowledge(3), chain_knowledge(5));
    let direct = |k: &Knowledge, observations: &Tensor| (k.rules.evaluate(observations).covered, k.teacher.forward(observations).argmax(1, false));
    let (data, other) = (TensorDataset::new(&chain(3)), TensorDataset::new(&chain(2)));
    let mut rng = exid::seed::rng(0, "test-batches");
    let (batch, other_batch) = (data.sample(&mut rng, 64), other.sample(&mut rng, 64));
    let check = |learner: &mut Exid, batch: &exid::data::batch::Batch, knowledge: &Knowledge| {
        let (covered, actions) = learner.knowledge_of(batch);
        let (want_covered, want_actions) = direct(knowledge, &batch.observations);
        assert!(covered.equal(&want_covered) && actions.equal(&want_actions));
        actions
    };
    let _ = check(&mut learner, &batch, &first);
    let before = check(&mut learner, &other_batch, &first);
    let mut state: BTreeMap<String, Tensor> = learner.state().into_iter().collect();
    for (name, tensor) in second.teacher.store.variables() {
        state.insert(format!("teacher.{name}"), tensor.copy());
    }
    learner.load_state(&state).unwrap();
    let after = check(&mut learner, &other_batch, &second);
    assert!(!before.equal(&after), "the two teachers must disagree somewhere for this test to mean anything");
}

#[test]
fn each_regularizer_form_matches_a_hand_computation() {
    use exid::algos::exid::{Form, regularizer};
    // Two covered states, one uncovered; critic prefers action 1 in rows 0 and 2, action 0 in row 1.
    let q = Tensor::from_slice2(&[[1.0f32, 3.0], [2.0, 0.5], [0.0, 4.0]]).set_requires_grad(true);
    // The target network's values: Q_target(0, a_t = 0) = 1.5.
    let q_target = Tensor::from_slice2(&[[1.5f32, 2.0], [2.0, 1.0], [0.0, 0.0]]);
    let covered = Tensor::from_slice(&[true, true, false]);
    let teacher = Tensor::from_slice(&[0i64, 0, 0]);
    // M = {row 0} (row 1 agrees, row 2 uncovered). With Q(0,a_s) = 3:
    // paper  c = 1, target Q(0,a_t) = 1 detached:  L = (3 − 1)² = 4,     dL/dQ(0,a_s) = 4,  dL/dQ(0,a_t) = 0;
    // code   c = 2, target Q(0,a_t) = 1 with grad: L = 2·(3 − 1)² = 8,   dL/dQ(0,a_s) = 8,  dL/dQ(0,a_t) = −8;
    // target c = 1, Q_target(0,a_t) = 1.5:         L = (3 − 1.5)² = 2.25, dL/dQ(0,a_s) = 3,  dL/dQ(0,a_t) = 0.
    for (form, value, grad_critic, grad_teacher) in [(Form::Paper, 4.0, 4.0, 0.0), (Form::Code, 8.0, 8.0, -8.0), (Form::Target, 2.25, 3.0, 0.0)] {
        let q = q.detach().set_requires_grad(true);
        let reg = regularizer(&q, &q_target, &covered, &teacher, form);
        assert!((reg.value.double_value(&[]) - value).abs() < 1e-6, "{form:?}: {}", reg.value.double_value(&[]));
        reg.value.backward();
        let grad = Vec::<f32>::try_from(q.grad().view([-1])).unwrap();
        assert_eq!(grad, [grad_teacher, grad_critic, 0.0, 0.0, 0.0, 0.0], "{form:?}");
    }
    let empty = regularizer(&q, &q_target, &Tensor::from_slice(&[false, false, false]), &teacher, Form::Paper);
    assert_eq!(empty.value.double_value(&[]), 0.0, "an empty mismatch set gives 0");
}

/// Every algorithm through the shared tester (`tests/common/tester.rs`): finite statistics,
/// parameters that move, an exact save/load round trip, the same seed giving the same result,
/// another seed another one.
#[test]
fn every_algorithm_passes_the_shared_tester() {
    let base = "hidden = [16, 16]\n";
    for algo in [Algo::Dqn, Algo::Bc, Algo::Cql, Algo::Bcq, Algo::QrDqn, Algo::Rem, Algo::Crr, Algo::Bve, Algo::Mce, Algo::Exid] {
        let data = TensorDataset::new(&data_for(algo));
        let config = match algo {
            Algo::QrDqn => format!("{base}quantiles = 8\n"),
            Algo::Rem => format!("{base}heads = 4\n"),
            Algo::Exid => format!("{base}warm_start = 1\nupdate_every = 1\nchecks_per_unit = 10\n"),
            _ => base.to_string(),
        };
        let subject = Subject { algo, build: &|config, seed| build_with(algo, config, seed), train: &|learner, steps, seed| train(learner, &data, steps, seed) };
        tester::resumes_exactly_and_seeds_matter(&subject, &config);
    }
}

#[test]
fn every_config_field_changes_behaviour() {
    // ExID with sparse checks, so that both branches of every gate are reached.
    let bases = [
        (Algo::Dqn, "hidden = [16, 16]\ntarget_every = 10\n"),
        (Algo::Bc, "hidden = [16, 16]\n"),
        (Algo::Cql, "hidden = [16, 16]\ntarget_every = 10\n"),
        (Algo::Bcq, "hidden = [16, 16]\n"),
        (Algo::QrDqn, "hidden = [16, 16]\nquantiles = 8\ntarget_every = 10\n"),
        (Algo::Rem, "hidden = [16, 16]\nheads = 4\ntarget_every = 10\n"),
        // The exp filter, so that its temperature β matters.
        (Algo::Crr, "hidden = [16, 16]\ntarget_every = 10\nfilter = \"exp\"\n"),
        (Algo::Bve, "hidden = [16, 16]\ntarget_every = 10\n"),
        (Algo::Mce, "hidden = [16, 16]\n"),
        // A nearly fixed teacher keeps the mismatch set non-empty, so the gates stay in play.
        // The paper's form: its gaps stay wide enough here that the MC-dropout check goes both ways.
        // The authors' gate, stated: under it a check's outcome decides L_r (kept on, L_r applies anyway).
        (Algo::Exid, "hidden = [16, 16]\ntarget_every = 10\nwarm_start = 1\nupdate_every = 3\nchecks_per_unit = 4\nmc_passes = 4\nteacher_lr = 1e-6\nform = \"paper\"\nregularize_when_critic_prefers_own = false\n"),
    ];
    for (algo, base) in bases {
        let data = TensorDataset::new(&data_for(algo));
        let subject = Subject { algo, build: &|config, seed| build_with(algo, config, seed), train: &|learner, steps, seed| train(learner, &data, steps, seed) };
        tester::every_config_field_matters(&subject, base, 150, &|_| false);
    }
}

#[test]
fn a_run_killed_and_resumed_equals_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let path = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    let ok = |output: std::process::Output| assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    ok(exid(&["-q", "collect", "--env", "CartPole-v1", "--out", &path("data"), "--steps", "600", "--kinds", "random,replay"]));
    let rules = exid::paths::envs_dir().join("classic/rules/cartpole-teacher.rules");
    ok(exid(&["-q", "teacher", "--rules", rules.to_str().unwrap(), "--dataset", &path("data/random"), "--out", &path("teacher"), "--epochs", "2", "--episodes", "1"]));
    std::fs::write(
        tmp.path().join("settings.toml"),
        "[train]\nsteps = 3000\nlog_every = 50\neval_every = 1000\neval_episodes = 2\ncheckpoint_every = 250\nunit_steps = 20\n\
         [algo.exid]\nhidden = [64, 64]\nwarm_start = 5\nupdate_every = 3\n",
    )
    .unwrap();
    let coverage = exid::paths::envs_dir().join("classic/rules/cartpole-coverage.rules");
    let train = |out: &str, seed: &str| {
        let args: Vec<String> = ["train", "--algo", "exid", "--dataset", &path("data/replay"), "--teacher", &path("teacher"), "--rules", coverage.to_str().unwrap(), "--config", &path("settings.toml"), "--seed", seed, "--out", &path(out)]
            .iter()
            .map(|s| s.to_string())
            .collect();
        args
    };
    ok(common::command().arg("-q").args(train("straight", "1")).output().unwrap());

    let child = common::command().arg("-q").args(train("killed", "1")).spawn().unwrap();
    assert!(common::kill_once_written(child, &tmp.path().join("killed/checkpoint/position.json")), "no checkpoint appeared");
    assert!(!tmp.path().join("killed/final.json").exists(), "the run finished before it could be killed");
    ok(common::command().arg("-q").args(train("killed", "1")).output().unwrap());

    for file in ["metrics.csv", "evaluations.csv", "events.jsonl", "final.json"] {
        let (a, b) = (tmp.path().join("straight").join(file), tmp.path().join("killed").join(file));
        if file == "events.jsonl" && !a.exists() {
            assert!(!b.exists());
            continue;
        }
        assert_eq!(read(&a), read(&b), "{file} differs after the resume");
    }
    let straight: BTreeMap<String, Tensor> = Tensor::read_safetensors(tmp.path().join("straight/checkpoint/state.safetensors")).unwrap().into_iter().collect();
    let resumed: BTreeMap<String, Tensor> = Tensor::read_safetensors(tmp.path().join("killed/checkpoint/state.safetensors")).unwrap().into_iter().collect();
    assert_eq!(straight.keys().collect::<Vec<_>>(), resumed.keys().collect::<Vec<_>>());
    assert!(straight.iter().all(|(k, t)| t.equal(&resumed[k])), "final weights differ after the resume");

    // Same seed, same metrics; another seed, other metrics.
    ok(common::command().arg("-q").args(train("seed2", "2")).output().unwrap());
    assert_ne!(read(&tmp.path().join("straight/metrics.csv")), read(&tmp.path().join("seed2/metrics.csv")));
    // The same folder with other settings is refused, not overwritten.
    let output = common::command().args(train("straight", "3")).output().unwrap();
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("holds a different run"));
}

#[test]
fn a_misspelt_config_field_is_refused_even_past_a_flattened_base() {
    use exid::algos::exid::ExidConfig;
    // ExID writes its critic's (CQL's) settings flat beside its own: both kinds are accepted…
    let config: ExidConfig = algos::parse_config(Algo::Exid, &table("alpha = 0.3\nlambda = 0.2\n")).unwrap();
    assert_eq!((config.critic.alpha, config.lambda), (0.3, 0.2));
    // …and a name that is neither is refused, with the closest known name.
    let error = algos::parse_config::<ExidConfig>(Algo::Exid, &table("lamda = 0.2\n")).unwrap_err().to_string();
    assert!(error.contains("[algo.exid]") && error.contains("unknown field 'lamda'") && error.contains("did you mean 'lambda'"), "{error}");
    // In a nested base learner's table too.
    let error = algos::check_config(Algo::Mopo, &table("[dqn]\nlrr = 0.1\n")).unwrap_err().to_string();
    assert!(error.contains("lrr"), "{error}");
}

//! The rule language: shipped files check, broken files are refused at the right place, and the
//! batched tensor evaluation equals the per-state interpreter.

mod common;

use std::path::Path;

use exid::envs::{EnvSpec, Registry};
use exid::knowledge::{Prescribed, RuleSet};
use tch::{Kind, Tensor};

fn registry() -> Registry {
    Registry::load_default().unwrap()
}

#[test]
fn every_environment_ships_rules_and_every_rule_file_checks() {
    let registry = registry();
    for spec in registry.specs() {
        assert!(!spec.rules.is_empty(), "{} ships no rule file", spec.id);
        for file in &spec.rules {
            let rules = RuleSet::load(file, spec).unwrap_or_else(|e| panic!("{}: {e:#}", file.display()));
            assert!(rules.summary.len() > 40, "{} needs a comment saying what it encodes", file.display());
            assert!(rules.program.leaves > rules.program.abstaining_leaves, "{} prescribes nothing", file.display());
        }
    }
}

/// (rule text, environment, line, column, words the message must contain)
const BROKEN: &[(&str, &str, usize, usize, &str)] = &[
    ("if theta_dot > 0.44 {\n  if thetta > 0 { right } else { left }\n}", "CartPole-v1", 2, 6, "unknown feature or binding 'thetta'; did you mean 'theta'?"),
    ("if x > 0 { rigth } else { left }", "CartPole-v1", 1, 12, "unknown action 'rigth'; did you mean 'right'? (actions: 0 left, 1 right)"),
    ("if x > 0 { 2 } else { left }", "CartPole-v1", 1, 12, "action 2 is outside the action space: 2 actions (0 left, 1 right)"),
    ("if x > 0 { 0.5 }", "CartPole-v1", 1, 12, "outside the action space"),
    ("if x > 0 { [1] }", "CartPole-v1", 1, 12, "this environment's actions are discrete"),
    ("if cgm_0 > 180 { insulin }", "simglucose-adult001-v0", 1, 18, "action is continuous: write one value per dimension, e.g. [insulin]"),
    ("if cgm_0 > 180 { [0.1, 0.2] }", "simglucose-adult001-v0", 1, 18, "expected 1 value(s), one per action dimension (insulin), found 2"),
    ("if cgm_0 > 180 { [cgm_0 > 3] }", "simglucose-adult001-v0", 1, 19, "expected a number, found a condition"),
    ("if x { left }", "CartPole-v1", 1, 4, "expected a condition"),
    ("let tilted = theta > 0\nif tilted + 1 > 0 { left }", "CartPole-v1", 2, 4, "expected a number, found a condition"),
    ("if sqr(x) > 0 { left }", "CartPole-v1", 1, 4, "unknown function 'sqr'; did you mean 'sqrt'?"),
    ("if clip(x, 0) > 0 { left }", "CartPole-v1", 1, 4, "clip takes 3 argument(s), found 2"),
    ("let theta = 1\nleft", "CartPole-v1", 1, 1, "'theta' is a feature name"),
    ("let a = 1\nlet a = 2\nleft", "CartPole-v1", 2, 1, "'a' is already bound"),
    ("if x > 0 {\n  left\n", "CartPole-v1", 2, 7, "expected '}', found end of input"),
    ("if x > 0 { left } else { }", "CartPole-v1", 1, 26, "expected a rule or a leaf inside the block"),
    ("if x > 0 left", "CartPole-v1", 1, 10, "expected '{'"),
    ("if x => 0 { left }", "CartPole-v1", 1, 6, "'==' compares"),
    ("if -1 < x < 1 { left }", "CartPole-v1", 1, 11, "comparisons do not chain"),
    ("if x > 0 { left } else { right } left", "CartPole-v1", 1, 34, "expected the end of the rules"),
    ("if x > 1e { left }", "CartPole-v1", 1, 8, "'1e' is not a number"),
    ("# only a comment\n", "CartPole-v1", 1, 17, "expected a rule ('if …' or a leaf)"),
    ("if x > 0 { left } @", "CartPole-v1", 1, 19, "unexpected character '@'"),
];

#[test]
fn broken_rule_files_are_refused_with_file_line_column_and_what_was_expected() {
    let registry = registry();
    for (text, env, line, col, expected) in BROKEN {
        let error = RuleSet::parse(text, Path::new("broken.rules"), registry.get(env).unwrap())
            .err()
            .unwrap_or_else(|| panic!("accepted: {text:?}"));
        let message = format!("{error:#}");
        let head = format!("broken.rules:{line}:{col}: ");
        assert!(message.starts_with(&head), "{text:?}: expected {head}…, got:\n{message}");
        assert!(message.contains(expected), "{text:?}: expected «{expected}» in:\n{message}");
        assert_eq!(exid::error::exit_code(&error), 2, "{text:?}");
    }
}

/// States that exercise every branch: wide Gaussians, values snapped to a 0.01 grid (so a
/// threshold is hit exactly), and the discrete image codes of MiniGrid.
fn probe_states(spec: &EnvSpec, count: i64) -> Tensor {
    tch::manual_seed(17);
    let dims = spec.features.len() as i64;
    match spec.family.as_str() {
        "minigrid" => Tensor::randint(11, [count, dims], (Kind::Float, tch::Device::Cpu)) / 10.0,
        "simglucose" => Tensor::rand([count, dims], (Kind::Float, tch::Device::Cpu)) * 400.0 + 20.0,
        "salespromotion" => {
            // The counters' ranges (orders 0-150, orders and fee per day, weekday, cost, gmv,
            // coupons given, reactivations), half of them snapped to a 0.1 grid.
            let range = Tensor::from_slice(&[150f32, 2.0, 60.0, 6.0, 50.0, 80.0, 100.0, 8.0]);
            let wide = Tensor::rand([count / 2, dims], (Kind::Float, tch::Device::Cpu)) * &range;
            let snapped = (Tensor::rand([count - count / 2, dims], (Kind::Float, tch::Device::Cpu)) * &range * 10.0).round() / 10.0;
            Tensor::cat(&[wide, snapped], 0)
        }
        _ => {
            let wide = Tensor::randn([count / 2, dims], (Kind::Float, tch::Device::Cpu));
            let snapped = (Tensor::randn([count - count / 2, dims], (Kind::Float, tch::Device::Cpu)) * 100.0).round() / 100.0;
            Tensor::cat(&[wide, snapped], 0)
        }
    }
}

#[test]
fn batched_evaluation_equals_the_per_state_interpreter_on_every_shipped_file() {
    let registry = registry();
    let mut seen_files = std::collections::BTreeSet::new();
    for spec in registry.specs() {
        for file in spec.rules.iter().filter(|f| seen_files.insert((*f).clone())) {
            let rules = RuleSet::load(file, spec).unwrap();
            let states = probe_states(spec, 4000);
            let batch = rules.program.evaluate(&states);
            let covered: Vec<bool> = Vec::<bool>::try_from(&batch.covered).unwrap();
            let rows: Vec<Vec<f32>> = Vec::<Vec<f32>>::try_from(&states).unwrap();
            let (mut fired, mut abstained) = (0, 0);
            for (i, row) in rows.iter().enumerate() {
                let single = rules.program.interpret(row);
                assert_eq!(covered[i], single.is_some(), "{}: state {row:?}", file.display());
                match single {
                    Some(Prescribed::Discrete(action)) => {
                        assert_eq!(batch.actions.int64_value(&[i as i64]), action, "{}: {row:?}", file.display());
                        fired += 1;
                    }
                    Some(Prescribed::Continuous(values)) => {
                        let batched = Vec::<f32>::try_from(batch.actions.get(i as i64)).unwrap();
                        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(&batched), bits(&values), "{}: {row:?}", file.display());
                        fired += 1;
                    }
                    None => {
                        assert_eq!(batch.actions.dim(), if spec.action_type == exid::envs::ActionType::Discrete { 1 } else { 2 });
                        abstained += 1;
                    }
                }
            }
            // The probe must reach both covered and uncovered states, or the comparison is empty.
            assert!(fired > 0 && abstained > 0, "{}: fired {fired}, abstained {abstained}", file.display());
        }
    }
}

#[test]
fn the_cartpole_coverage_rule_means_what_the_paper_says() {
    let registry = registry();
    let spec = registry.get("CartPole-v1").unwrap();
    let rules = RuleSet::load(&spec.family_dir.join("rules/cartpole-coverage.rules"), spec).unwrap();
    let states = Tensor::from_slice2(&[
        [0.0f32, 0.0, 0.0, 0.5],   // fast right swing, upright: push right
        [0.0, 0.0, -0.5, 0.5],     // fast right swing, leaning far left: push left
        [0.0, 0.0, 0.0, 0.44],     // exactly at the threshold: not covered (strict >)
        [0.0, 0.0, 0.0, -1.0],     // swinging left: no rule
    ]);
    let batch = rules.program.evaluate(&states);
    assert_eq!(Vec::<bool>::try_from(&batch.covered).unwrap(), [true, true, false, false]);
    assert_eq!(Vec::<i64>::try_from(&batch.actions).unwrap(), [1, 0, -1, -1]);
}

#[test]
fn the_teacher_learns_the_rules_and_saves_and_loads() {
    use exid::algos::teacher::{Labels, Teacher, TeacherConfig};
    let registry = registry();
    let spec = registry.get("CartPole-v1").unwrap();
    let rules = RuleSet::load(&spec.family_dir.join("rules/cartpole-teacher.rules"), spec).unwrap();
    // States like a random policy's: CartPole's own scales.
    let mut rng = exid::seed::rng(3, "teacher-test-states");
    let states = exid::nets::normal(&mut rng, &[4000, 4], 1.0) * Tensor::from_slice(&[0.8f32, 0.6, 0.1, 0.6]);
    let config = TeacherConfig { epochs: 15, lr: 1e-3, ..TeacherConfig::default() };
    let mut teacher = Teacher::new(4, &rules.program.action, None, &config, &mut exid::seed::rng(1, "init"));
    teacher.train(&rules.program, &states, &config, 1).unwrap();
    let agreement = teacher.agreement(&rules.program, &states, None).unwrap();
    assert!(agreement.on_covered > 0.95, "{agreement:?}");
    assert!(agreement.covered_states > 3000 && agreement.covered_states < 4000);

    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("teacher.safetensors");
    teacher.save(&path).unwrap();
    let mut loaded = Teacher::new(4, &rules.program.action, None, &config, &mut exid::seed::rng(99, "other"));
    assert!(!loaded.forward(&states).equal(&teacher.forward(&states)), "another init differs before loading");
    loaded.load(&path).unwrap();
    assert!(loaded.forward(&states).equal(&teacher.forward(&states)), "load restores the weights exactly");

    // Faithful labels train on every state; with the same seed the result repeats exactly.
    let faithful = TeacherConfig { labels: Labels::RandomWhereUncovered, epochs: 2, ..config.clone() };
    let run = || {
        let mut t = Teacher::new(4, &rules.program.action, None, &faithful, &mut exid::seed::rng(5, "init"));
        t.train(&rules.program, &states, &faithful, 5).unwrap();
        t.forward(&states)
    };
    assert!(run().equal(&run()));
}

#[test]
fn a_continuous_teacher_learns_its_rule_on_states_of_large_scale() {
    use exid::algos::teacher::{Teacher, TeacherConfig};
    let registry = registry();
    let spec = registry.get("salespromotion-v0").unwrap();
    let rules = RuleSet::load(&spec.family_dir.join("rules/promotion.rules"), spec).unwrap();
    // States at Sales Promotion's scales (order counts in the tens to hundreds), |N(0, 1)| times
    // a feature's spread plus its level: the rule (total_orders > 60, orders_per_day > 0.8)
    // covers a part of them and prescribes one constant action, [1, 2/3].
    let mut rng = exid::seed::rng(4, "teacher-test-states");
    let level = Tensor::from_slice(&[20.0f32, 0.3, 4.0, 0.0, 0.0, 0.0, 2.0, 0.0]);
    let spread = Tensor::from_slice(&[60.0f32, 0.8, 12.0, 3.0, 40.0, 60.0, 8.0, 1.0]);
    let states = exid::nets::normal(&mut rng, &[4000, 8], 1.0).abs() * spread + level;
    let config = TeacherConfig { epochs: 30, lr: 1e-3, ..TeacherConfig::default() };
    let bounds = Some((vec![-1.0f32; 2], vec![1.0f32; 2]));
    let mut teacher = Teacher::new(8, &rules.program.action, bounds.clone(), &config, &mut exid::seed::rng(1, "init"));
    teacher.train(&rules.program, &states, &config, 1).unwrap();
    // Within 0.1 in each dimension (5% of Sales Promotion's box [-1, 1]).
    let agreement = teacher.agreement(&rules.program, &states, Some(&[0.1, 0.1])).unwrap();
    // Read raw (no standardisation), the same teacher agreed on 18% of the covered states.
    assert!(agreement.covered_states > 400 && agreement.on_covered > 0.9, "{agreement:?}");

    // The tolerance `exid teacher` states: 5% of the data's range per dimension, or of the box
    // where the data's action is constant (the reactivation heuristic's discount).
    let data_actions = [0.0f32, 0.95, 0.4, 0.95, 0.2, 0.95];
    let tolerance = exid::algos::teacher::agreement_tolerance(&data_actions, 2, (&[-1.0, -1.0], &[1.0, 1.0]));
    assert!((tolerance[0] - 0.02).abs() < 1e-7 && (tolerance[1] - 0.1).abs() < 1e-7, "{tolerance:?}");

    // The standardisation is saved with the weights: a loaded teacher answers the same.
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("teacher.safetensors");
    teacher.save(&path).unwrap();
    let mut loaded = Teacher::new(8, &rules.program.action, bounds, &config, &mut exid::seed::rng(99, "other"));
    loaded.load(&path).unwrap();
    assert!(loaded.forward(&states).equal(&teacher.forward(&states)), "load restores weights and standardisation exactly");
}

#[test]
fn the_datas_agreement_with_continuous_rules_is_judged_per_action_dimension() {
    let registry = registry();
    let spec = registry.get("salespromotion-v0").unwrap();
    let rules = RuleSet::load(&spec.family_dir.join("rules/promotion.rules"), spec).unwrap();
    // Four covered states (the rule prescribes [1, 2/3]) and one it abstains on. The coupons span
    // [0, 1] (tolerance 0.05), the discount [0.62, 2/3] (tolerance 0.0023): the second row's
    // discount, 0.027 off, disagrees, although a tolerance pooled over both dimensions (0.05)
    // would pass it.
    let covered = [100.0f32, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let abstained = [10.0f32, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let rows: [(&[f32; 8], [f32; 2]); 5] =
        [(&covered, [0.97, 2.0 / 3.0]), (&covered, [1.0, 0.64]), (&covered, [0.0, 2.0 / 3.0]), (&covered, [1.0, 0.62]), (&abstained, [1.0, 2.0 / 3.0])];
    let mut t = exid::data::Transitions::empty(8, Some(2));
    for (state, action) in rows {
        t.observations.extend_from_slice(state);
        t.next_observations.extend_from_slice(state);
        if let exid::data::Actions::Continuous { values, .. } = &mut t.actions {
            values.extend_from_slice(&action);
        }
        t.rewards.push(0.0);
        t.terminated.push(false);
        t.truncated.push(false);
        t.episode_starts.push(false);
    }
    let boxed = ([-1.0f32; 2], [1.0f32; 2]);
    let coverage = exid::jobs::plots::coverage(&rules, &t, Some((&boxed.0, &boxed.1))).unwrap();
    assert_eq!((coverage.states, coverage.covered), (5, 4));
    assert_eq!(coverage.agreement, Some(0.25), "only the first covered row is within both tolerances");
    let tolerance = coverage.tolerance.unwrap();
    assert!((tolerance[0] - 0.05).abs() < 1e-7 && (tolerance[1] - 0.05 * (2.0 / 3.0 - 0.62)).abs() < 1e-7, "{tolerance:?}");
}

#[test]
fn rules_coverage_and_plot_from_the_cli() {
    let tmp = tempfile::tempdir().unwrap();
    let exid = |args: &[&str]| common::command().args(args).output().unwrap();
    let data = tmp.path().join("data");
    let output = exid(&["-q", "collect", "--env", "MountainCar-v0", "--out", data.to_str().unwrap(), "--steps", "400", "--kinds", "random"]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let random = data.join("random");
    let rules = exid::paths::envs_dir().join("classic/rules/mountaincar.rules");
    let output = exid(&["rules", "coverage", rules.to_str().unwrap(), "--dataset", random.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success() && stdout.contains("covers") && stdout.contains("of 400 states"), "{stdout}");
    let png = tmp.path().join("coverage.png");
    let output = exid(&["rules", "plot", rules.to_str().unwrap(), "--dataset", random.to_str().unwrap(), "--x", "pos", "--y", "vel", "--out", png.to_str().unwrap()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    let output = exid(&["rules", "plot", rules.to_str().unwrap(), "--dataset", random.to_str().unwrap(), "--x", "position", "--y", "vel", "--out", png.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("unknown feature 'position'"));
}

// Property tests: whatever text arrives, the parser answers (a rule set or a positioned error),
// never panics and never overflows its stack. Texts are built from the language's own tokens, so
// most of them get deep into the grammar instead of failing at the first character.
mod properties {
    use proptest::prelude::*;

    const TOKENS: &[&str] = &[
        "if ", "else ", "let ", "and ", "or ", "not ", "abstain ", "left ", "right ", "0 ", "1 ", "2.5e-3 ", "theta ", "x ", "b ", "= ", "== ", "< ",
        ">= ", "+ ", "- ", "* ", "/ ", "( ", ") ", "{ ", "} ", "[ ", "] ", ", ", "abs(", "clip(", "\n", "# c\n", "$", "é", "1e",
    ];

    fn text() -> impl Strategy<Value = String> {
        proptest::collection::vec(proptest::sample::select(TOKENS), 0..400).prop_map(|tokens| tokens.concat())
    }

    /// Nesting far past the limit, of every kind the grammar has.
    fn deep() -> impl Strategy<Value = String> {
        (proptest::sample::select(&["(", "not ", "-", "if x > 0 { ", "abs(", "[", "if x > 0 { left } else "][..]), 300..3_000usize)
            .prop_map(|(opener, depth)| format!("if {}theta > 0 {{ left }}", opener.repeat(depth)))
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

        #[test]
        fn any_token_soup_parses_or_fails_with_a_position(text in text()) {
            let registry = exid::envs::Registry::load_default().unwrap();
            let spec = registry.get("CartPole-v1").unwrap();
            match exid::knowledge::RuleSet::parse(&text, std::path::Path::new("soup.rules"), spec) {
                Ok(rules) => prop_assert!(rules.program.leaves >= 1),
                Err(error) => prop_assert!(error.to_string().starts_with("soup.rules:"), "{error}"),
            }
            let predicate = exid::knowledge::parse_predicate(&text, &spec.features, std::path::Path::new("spec.toml"), &text, exid::knowledge::Pos { line: 1, col: 1 });
            if let Err(error) = predicate {
                prop_assert!(error.to_string().starts_with("spec.toml:"), "{error}");
            }
        }

        #[test]
        fn nesting_past_the_limit_is_refused_not_overflowed(text in deep()) {
            let registry = exid::envs::Registry::load_default().unwrap();
            let spec = registry.get("CartPole-v1").unwrap();
            // On a spawned thread's default 2 MiB stack, not only the main thread's 8 MiB.
            let result = std::thread::scope(|scope| {
                std::thread::Builder::new()
                    .stack_size(2 << 20)
                    .spawn_scoped(scope, || exid::knowledge::RuleSet::parse(&text, std::path::Path::new("deep.rules"), spec).err().map(|e| e.to_string()))
                    .unwrap()
                    .join()
                    .expect("the parser did not overflow")
            });
            prop_assert!(result.is_some());
        }
    }
}

//! End-to-end: the `exid` binary as a user runs it.

use std::path::Path;
use std::process::Command;

mod common;
use common::{exid, exid_ok, text};

#[test]
fn envs_list_shows_every_environment_of_the_mission() {
    let output = exid(&["envs", "list"]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let stdout = text(&output.stdout);
    let mut ids = vec![
        "CartPole-v1", "MountainCar-v0", "Acrobot-v1", "LunarLander-v3", "MiniGrid-LavaGapS7-v0",
        "MiniGrid-Dynamic-Obstacles-Random-6x6-v0", "highway-fast-v0", "salespromotion-v0",
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    for group in ["adolescent", "adult", "child"] {
        ids.extend((1..=10).map(|i| format!("simglucose-{group}{i:03}-v0")));
    }
    for id in &ids {
        assert!(stdout.lines().any(|line| line.starts_with(&format!("{id} "))), "{id} missing from:\n{stdout}");
    }
    assert!(stdout.contains("features: x, x_dot, theta, theta_dot"));
}

#[test]
fn envs_check_reports_determinism_and_speed() {
    let output = exid(&["envs", "check", "CartPole-v1", "MiniGrid-LavaGapS7-v0", "salespromotion-v0", "--steps", "300", "--seed", "4"]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let stdout = text(&output.stdout);
    for id in ["CartPole-v1", "MiniGrid-LavaGapS7-v0", "salespromotion-v0"] {
        let line = stdout.lines().find(|l| l.starts_with(id)).unwrap_or_else(|| panic!("{stdout}"));
        assert!(line.trim_end().ends_with("yes"), "{line}");
    }
}

#[test]
fn an_unknown_environment_is_refused_with_the_known_ids_and_no_panic() {
    let output = exid(&["envs", "check", "NoSuch-v0"]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = text(&output.stderr);
    assert!(stderr.starts_with("exid: unknown environment 'NoSuch-v0'"), "{stderr}");
    assert!(stderr.contains("CartPole-v1") && stderr.contains("highway-fast-v0"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let close = text(&exid(&["envs", "check", "MountainCar-v1"]).stderr);
    assert!(close.contains("did you mean 'MountainCar-v0'?"), "{close}");
}

#[test]
fn a_missing_venv_asks_for_scripts_setup() {
    let output = Command::new(env!("CARGO_BIN_EXE_exid"))
        .args(["envs", "list"])
        .env("EXID_VENV", "/nonexistent/venv")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = text(&output.stderr);
    assert!(stderr.contains("run scripts/setup") && stderr.contains("/nonexistent/venv"), "{stderr}");
}

#[test]
fn a_malformed_registry_names_the_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(tmp.path().join("fam")).unwrap();
    std::fs::write(tmp.path().join("fam/adapter.py"), "").unwrap();
    std::fs::write(tmp.path().join("fam/family.toml"), "description = \"x\"\nadapter = \"adapter.py\"\ncheck_steps = \"many\"\n").unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_exid")).args(["envs", "list"]).env("EXID_ENVS", tmp.path()).output().unwrap();
    assert_eq!(output.status.code(), Some(2));
    let stderr = text(&output.stderr);
    assert!(stderr.contains("fam/family.toml") && stderr.contains("line 3") && stderr.contains("check_steps"), "{stderr}");
}

#[test]
fn the_binaries_resolve_their_shared_libraries_without_ld_library_path() {
    let core = Path::new(env!("CARGO_BIN_EXE_exid")).with_file_name("exid-core");
    let output = Command::new("ldd").arg(&core).env_remove("LD_LIBRARY_PATH").output().unwrap();
    let listing = text(&output.stdout);
    assert!(output.status.success(), "{listing}");
    assert!(!listing.contains("not found"), "{listing}");
    let venv = std::fs::canonicalize(exid::paths::venv()).unwrap();
    for library in ["libtorch_cpu.so", "libc10.so"] {
        let line = listing.lines().find(|l| l.contains(library)).unwrap_or_else(|| panic!("{library}:\n{listing}"));
        assert!(line.contains(venv.to_str().unwrap()), "{library} resolves outside the venv: {line}");
    }
    assert!(listing.contains("libpython3.11.so"), "{listing}");
    // The launcher links no libtorch: it must start to say "run scripts/setup" when it is gone.
    let launcher = text(&Command::new("ldd").arg(env!("CARGO_BIN_EXE_exid")).output().unwrap().stdout);
    assert!(!launcher.contains("libtorch"), "{launcher}");
}

#[test]
fn help_and_version_work() {
    let help = exid(&["--help"]);
    assert!(help.status.success());
    assert!(text(&help.stdout).contains("Exit codes"));
    assert!(text(&exid(&["envs", "check", "--help"]).stdout).contains("--seed"));
    assert!(text(&exid(&["--version"]).stdout).starts_with("exid "));
}

#[test]
fn the_behaviour_controller_is_evaluated_on_the_learners_episodes_with_its_time_in_range() {
    let dir = tempfile::tempdir().unwrap();
    let report = |kind: &str, name: &str| {
        let out = dir.path().join(name);
        let output = exid(&["eval", "--policy", &format!("controller:{kind}"), "--env", "simglucose-adult001-v0", "--episodes", "1", "--seed", "3", "--out", out.to_str().unwrap()]);
        assert!(output.status.success(), "{}", text(&output.stderr));
        let stdout = text(&output.stdout);
        assert!(stdout.contains("time in range") && stdout.contains('%'), "{stdout}");
        let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
        let episode = record["report"]["episodes"][0].clone();
        assert_eq!(episode["steps"], 480, "a whole simulated day: {episode}");
        assert!((0.0..=1.0).contains(&episode["in_range"].as_f64().unwrap()), "{episode}");
        record["report"].clone()
    };
    let expert = report("expert", "a.json");
    assert_eq!(expert, report("expert", "b.json"), "the same seed gives the same episodes");
    assert_ne!(expert, report("noisy", "c.json"), "the noisy controller doses otherwise");

    // Uniform doses over the pump's 0–30 U/min end the day early (glucose below 10 mg/dL): the
    // steps not lived count as out of range, so the share is over the whole day's 480 steps.
    let out = dir.path().join("random.json");
    let output = exid(&["eval", "--policy", "random", "--env", "simglucose-adult001-v0", "--episodes", "1", "--seed", "3", "--out", out.to_str().unwrap()]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
    let episode = &record["report"]["episodes"][0];
    let (steps, share) = (episode["steps"].as_u64().unwrap() as f64, episode["in_range"].as_f64().unwrap());
    assert!(episode["terminated"].as_bool().unwrap() && steps < 480.0, "{episode}");
    assert!(share <= steps / 480.0 && ((share * 480.0) - (share * 480.0).round()).abs() < 1e-9, "{episode}");

    let refused = exid(&["eval", "--policy", "controller:expert", "--env", "CartPole-v1", "--episodes", "1"]);
    assert_eq!(refused.status.code(), Some(2));
    assert!(text(&refused.stderr).contains("its behaviour is online-dqn, not a fixed controller"), "{}", text(&refused.stderr));
}

#[test]
fn salespromotion_collects_its_four_behaviour_kinds_and_evaluates_its_heuristic() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sp");
    let output = exid(&["-q", "collect", "--env", "salespromotion-v0", "--steps", "500", "--seed", "3", "--out", out.to_str().unwrap()]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let mean_return = |kind: &str| {
        let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(kind).join("manifest.json")).unwrap()).unwrap();
        assert_eq!(manifest["counts"]["episodes"], 10, "{kind}: 500 transitions are 10 users' 50 days");
        manifest["metrics"]["returns"]["mean"].as_f64().unwrap()
    };
    let (expert, noisy, random) = (mean_return("expert"), mean_return("noisy"), mean_return("random"));
    mean_return("mixed");
    assert!(!out.join("replay").exists(), "a fixed controller has no replay data");
    // The heuristic earns about NeoRL-2's normalisation maximum (602), uniform coupons about its
    // minimum (358); 10 users each, standard errors about 45.
    assert!(expert > random + 100.0 && noisy > random, "expert {expert}, noisy {noisy}, random {random}");

    let refused = exid(&["collect", "--env", "salespromotion-v0", "--kinds", "replay", "--steps", "500", "--out", dir.path().join("r").to_str().unwrap()]);
    assert_eq!(refused.status.code(), Some(2));
    assert!(text(&refused.stderr).contains("the reactivation-heuristic behaviour learns nothing, so there is no `replay` kind"), "{}", text(&refused.stderr));

    let record = dir.path().join("eval.json");
    let output = exid(&["-q", "eval", "--policy", "controller:expert", "--env", "salespromotion-v0", "--episodes", "2", "--seed", "1", "--out", record.to_str().unwrap()]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(record).unwrap()).unwrap();
    assert_eq!(record["report"]["episodes"][0]["steps"], 50, "{record}");
}

/// BVE and MCE read a reduced dataset's parent episodes at the path `exid reduce` recorded, here
/// a relative one: run from the same working directory, they train.
#[test]
fn bve_and_mce_train_on_a_reduction_made_with_relative_paths() {
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path();
    common::exid_ok(&["-q", "collect", "--env", "CartPole-v1", "--steps", "600", "--kinds", "replay", "--seed", "2", "--out", "full"], cwd);
    let spec = exid::paths::envs_dir().join("classic/omission/cartpole-replay.toml");
    common::exid_ok(&["-q", "reduce", "--dataset", "full/replay", "--spec", spec.to_str().unwrap(), "--out", "reduced"], cwd);
    std::fs::write(cwd.join("s.toml"), "[train]\nsteps = 100\nlog_every = 50\neval_every = 100\neval_episodes = 1\ncheckpoint_every = 100\n").unwrap();
    for algo in ["bve", "mce"] {
        let stdout = common::exid_ok(&["train", "--algo", algo, "--dataset", "reduced", "--config", "s.toml", "--out", algo], cwd);
        assert!(stdout.contains("after 100 gradient steps"), "{algo}: {stdout}");
    }
}

/// `exid bench pack` times every learner that stacks (BVE and MCE with their behaviour columns,
/// ExID with its teacher) and tables each; ExID without a teacher is refused before any timing.
#[test]
fn bench_pack_times_every_learner_that_stacks() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path();
    exid_ok(&["-q", "collect", "--env", "CartPole-v1", "--steps", "600", "--kinds", "replay", "--seed", "2", "--out", "full"], base);
    let omission = exid::paths::envs_dir().join("classic/omission/cartpole-replay.toml");
    exid_ok(&["-q", "reduce", "--dataset", "full/replay", "--spec", omission.to_str().unwrap(), "--out", "reduced"], base);
    let rules = exid::paths::envs_dir().join("classic/rules/cartpole-teacher.rules");
    exid_ok(&["-q", "teacher", "--rules", rules.to_str().unwrap(), "--dataset", "reduced", "--out", "teacher", "--epochs", "1", "--episodes", "0"], base);
    let algos = "dqn,bc,cql,bcq,qr-dqn,rem,crr,bve,mce,exid";
    let timing = ["--packs", "1,2", "--batches", "8", "--repeats", "1", "--seconds", "0.01"];
    let refused = common::command().args(["bench", "pack", "--dataset", "reduced", "--algos", "exid", "--out", "none"]).args(timing).current_dir(base).output().unwrap();
    assert_eq!(refused.status.code(), Some(2), "{}", text(&refused.stderr));
    assert!(text(&refused.stderr).contains("--algos exid: it needs --teacher DIR"), "{}", text(&refused.stderr));
    assert!(!base.join("none").exists(), "nothing written");
    let mut args = vec!["-q", "bench", "pack", "--dataset", "reduced", "--algos", algos, "--teacher", "teacher", "--out", "report"];
    args.extend(timing);
    exid_ok(&args, base);
    let table = std::fs::read_to_string(base.join("report/pack-bench.md")).unwrap();
    for algo in algos.split(',') {
        for seeds in [1, 2] {
            assert!(table.lines().any(|line| line.starts_with(&format!("| {algo} | 8 | {seeds} |"))), "no {algo} K {seeds} row: {table}");
        }
    }
}

/// `exid bench pack` times the continuous learners that stack on continuous data (ExID-SAC with
/// its teacher) and sets them apart in its table; each kind of data is refused where the other
/// is expected.
#[test]
fn bench_pack_times_the_continuous_learners_on_continuous_data() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path();
    exid_ok(&["-q", "collect", "--env", "salespromotion-v0", "--steps", "500", "--kinds", "expert", "--seed", "3", "--out", "sp"], base);
    let rules = exid::paths::envs_dir().join("salespromotion/rules/promotion.rules");
    exid_ok(&["-q", "teacher", "--rules", rules.to_str().unwrap(), "--dataset", "sp/expert", "--out", "teacher", "--epochs", "1", "--episodes", "0"], base);
    let timing = ["--packs", "1,2", "--batches", "8", "--repeats", "1", "--seconds", "0.01", "--eval-episodes", "1"];
    let refused = common::command().args(["bench", "pack", "--dataset", "sp/expert", "--algos", "cql", "--out", "none"]).args(timing).current_dir(base).output().unwrap();
    assert_eq!(refused.status.code(), Some(2), "{}", text(&refused.stderr));
    assert!(text(&refused.stderr).contains("--dataset sp/expert: holds continuous actions; expected discrete ones"), "{}", text(&refused.stderr));
    let missing = common::command().args(["bench", "pack", "--algos", "sac", "--out", "none"]).args(timing).current_dir(base).output().unwrap();
    assert_eq!(missing.status.code(), Some(2), "{}", text(&missing.stderr));
    assert!(text(&missing.stderr).contains("--algos sac: it needs --continuous-dataset"), "{}", text(&missing.stderr));
    assert!(!base.join("none").exists(), "nothing written");
    let algos = "sac,cql-sac,td3-bc,a2pr,scq,cped,exid-sac";
    let mut args = vec!["-q", "bench", "pack", "--continuous-dataset", "sp/expert", "--algos", algos, "--continuous-teacher", "teacher", "--out", "report"];
    args.extend(timing);
    exid_ok(&args, base);
    let table = std::fs::read_to_string(base.join("report/pack-bench.md")).unwrap();
    assert!(table.contains("| *continuous* |"), "{table}");
    for algo in algos.split(',') {
        for seeds in [1, 2] {
            assert!(table.lines().any(|line| line.starts_with(&format!("| {algo} | 8 | {seeds} |"))), "no {algo} K {seeds} row: {table}");
        }
    }
    assert!(table.contains("## Evaluations"), "{table}");
}

#[test]
fn bench_learners_refuses_continuous_learners_without_continuous_data_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path();
    exid_ok(&["collect", "--env", "CartPole-v1", "--steps", "200", "--kinds", "random", "--out", "cartpole", "-q"], base);
    let bench = |extra: &[&str]| {
        let mut args = vec!["bench", "learners", "--dataset", "cartpole/random", "--teacher", "no-teacher", "--algos", "cql,sac", "--bridge-steps", "0", "--out", "report"];
        args.extend_from_slice(extra);
        common::command().args(&args).current_dir(base).output().unwrap()
    };
    let missing = bench(&[]);
    assert_eq!(missing.status.code(), Some(2), "{}", text(&missing.stderr));
    assert!(text(&missing.stderr).contains("--algos sac: continuous learners need --continuous-dataset"), "{}", text(&missing.stderr));
    let discrete = bench(&["--continuous-dataset", "cartpole/random"]);
    assert_eq!(discrete.status.code(), Some(2), "{}", text(&discrete.stderr));
    assert!(text(&discrete.stderr).contains("--continuous-dataset cartpole/random: holds discrete actions; expected continuous ones"), "{}", text(&discrete.stderr));
    assert!(!base.join("report").exists(), "nothing written");
}

/// `exid runs actions`: what an agent does on a dataset's states beside what the data did. The
/// data's side is checked against what made it: CartPole's action counts (read by numpy), and
/// simglucose's basal controller, whose dose rises by basal/80 U/min per mg/dL of glucose.
#[test]
fn runs_actions_sets_an_agents_actions_beside_the_datas() {
    let dir = tempfile::tempdir().unwrap();
    let cwd = dir.path();
    std::fs::write(cwd.join("s.toml"), "[train]\nsteps = 200\nlog_every = 100\neval_every = 200\neval_episodes = 1\ncheckpoint_every = 200\nbatch = 64\n").unwrap();

    exid_ok(&["-q", "collect", "--env", "CartPole-v1", "--steps", "1000", "--kinds", "random", "--seed", "2", "--out", "cartpole"], cwd);
    exid_ok(&["-q", "train", "--algo", "bc", "--dataset", "cartpole/random", "--config", "s.toml", "--out", "bc"], cwd);
    let stdout = exid_ok(&["runs", "actions", "bc", "--dataset", "cartpole/random", "--out", "bc.json"], cwd);
    assert!(stdout.contains("on the 1000 states") && stdout.contains("the agent takes the data's action on"), "{stdout}");
    let probe = common::json(&cwd.join("bc.json"))["probe"]["actions"]["discrete"].clone();
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().join(".venv/bin/python");
    let counted = Command::new(python)
        .args(["-c", "import numpy as np; a = np.load('cartpole/random/transitions.npz')['actions']; print((a == 0).mean(), (a == 1).mean())"])
        .current_dir(cwd)
        .output()
        .unwrap();
    let counted: Vec<f64> = text(&counted.stdout).split_whitespace().map(|v| v.parse().unwrap()).collect();
    let shares = |key: &str| probe[key].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<f64>>();
    assert!(shares("data_share").iter().zip(&counted).all(|(a, b)| (a - b).abs() < 1e-12), "{probe} against {counted:?}");
    let (agent, data) = (shares("agent_share"), shares("data_share"));
    assert!((agent.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{probe}");
    let agrees = probe["agrees_with_data"].as_f64().unwrap();
    assert!(agrees <= agent.iter().zip(&data).map(|(a, b)| a.min(*b)).sum::<f64>() + 1e-12, "agreement beyond what the shares allow: {probe}");
    let refused = common::command().args(["runs", "actions", "bc", "--dataset", "cartpole/random", "--feature", "theta"]).current_dir(cwd).output().unwrap();
    assert_eq!(refused.status.code(), Some(2));
    assert!(text(&refused.stderr).contains("--feature regresses continuous actions"), "{}", text(&refused.stderr));

    exid_ok(&["-q", "collect", "--env", "simglucose-adult001-v0", "--steps", "960", "--kinds", "expert", "--seed", "2", "--out", "sg"], cwd);
    exid_ok(&["-q", "train", "--algo", "td3-bc", "--dataset", "sg/expert", "--config", "s.toml", "--out", "td3bc"], cwd);
    exid_ok(&["-q", "runs", "actions", "td3bc", "--dataset", "sg/expert", "--feature", "cgm_0", "--out", "td3bc.json"], cwd);
    let probe = common::json(&cwd.join("td3bc.json"))["probe"]["actions"]["continuous"].clone();
    let insulin = &probe["dimensions"][0];
    assert_eq!(insulin["name"], "insulin", "{probe}");
    let data_fit = &insulin["data_on_feature"];
    let basal = 0.021_122_675_f64; // adult#001's steady-state basal rate, U/min
    let slope = data_fit["slope"].as_f64().unwrap();
    assert!((slope - basal / 80.0).abs() < 0.25 * basal / 80.0 && data_fit["correlation"].as_f64().unwrap() > 0.8, "{probe}");
    let quartiles = |key: &str| insulin[key].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<f64>>();
    let (agent, data) = (quartiles("agent_quartiles"), quartiles("data_quartiles"));
    assert!(agent.windows(2).all(|w| w[0] <= w[1]) && data.windows(2).all(|w| w[0] <= w[1]), "{probe}");
    assert!(agent.iter().all(|&dose| (0.0..0.5).contains(&dose)), "doses in the data's box, U/min: {probe}");
    let unknown = common::command().args(["runs", "actions", "td3bc", "--dataset", "sg/expert", "--feature", "glucose"]).current_dir(cwd).output().unwrap();
    assert_eq!(unknown.status.code(), Some(2));
    assert!(text(&unknown.stderr).contains("unknown feature 'glucose'"), "{}", text(&unknown.stderr));
    let elsewhere = common::command().args(["runs", "actions", "td3bc", "--dataset", "cartpole/random"]).current_dir(cwd).output().unwrap();
    assert_eq!(elsewhere.status.code(), Some(2));
    assert!(text(&elsewhere.stderr).contains("the dataset is of CartPole-v1"), "{}", text(&elsewhere.stderr));
}

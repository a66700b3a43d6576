//! Packs: the seeds of a cell trained as one stacked learner end bit for bit as each seed trained
//! alone (metrics, evaluations, checkpoints, summaries), also when the pack is killed and resumed
//! and when one of its seeds had already finished; a pack with a folder of another run is refused
//! before any folder is written. ExID's seeds stack with a teacher, a gate and refinements each.
//! The continuous learners stack too where they can (SAC, CQL-SAC, TD3+BC, A2PR, SCQ, CPED); the others train
//! `--seeds` one after another; either way each seed writes what it writes alone.

use std::path::Path;

mod common;
use common::{exid_ok as exid, json, read};

const SEEDS: [&str; 3] = ["1", "2", "3"];

/// Every file a run folder holds that a seed fixes (run.json's provenance names the command and
/// the time; its identity is compared apart).
const RUN_FILES: [&str; 7] = ["metrics.csv", "evaluations.csv", "evaluations-with-rules.csv", "events.jsonl", "final.json", "checkpoint/position.json", "checkpoint/state.safetensors"];

fn assert_same_run(alone: &Path, packed: &Path) {
    for file in RUN_FILES {
        let (a, b) = (alone.join(file), packed.join(file));
        assert_eq!(a.exists(), b.exists(), "{file}: in one of {} and {} only", alone.display(), packed.display());
        if a.exists() {
            assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(), "{} differs from {}", b.display(), a.display());
        }
    }
    assert_eq!(json(&alone.join("run.json"))["identity"], json(&packed.join("run.json"))["identity"]);
}

#[test]
fn seeds_trained_as_a_pack_equal_each_seed_trained_alone_also_after_a_kill() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    exid(&["-q", "collect", "--env", "CartPole-v1", "--steps", "1500", "--kinds", "replay", "--seed", "3", "--out", "data"], base);
    std::fs::write(base.join("settings.toml"), "[train]\nsteps = 300\nlog_every = 50\neval_every = 150\neval_episodes = 2\ncheckpoint_every = 100\n").unwrap();
    let rules = exid::paths::envs_dir().join("classic/rules/cartpole-teacher.rules");
    let rules = rules.to_str().unwrap();
    let train = |algo: &str, seeds: (&str, &str), out: &str| -> Vec<String> {
        ["-q", "train", "--algo", algo, "--dataset", "data/replay", "--config", "settings.toml", "--with-rules", rules, seeds.0, seeds.1, "--out", out].iter().map(|s| s.to_string()).collect()
    };
    let run = |args: Vec<String>| exid(&args.iter().map(String::as_str).collect::<Vec<_>>(), base);
    for algo in ["dqn", "bc", "cql", "bcq", "qr-dqn", "rem", "crr", "bve", "mce"] {
        run(train(algo, ("--seeds", "1,2,3"), &format!("{algo}/pack")));
        for seed in SEEDS {
            run(train(algo, ("--seed", seed), &format!("{algo}/alone-{seed}")));
            assert_same_run(&base.join(format!("{algo}/alone-{seed}")), &base.join(format!("{algo}/pack/seed-{seed}")));
        }
        assert!(read(&base.join(format!("{algo}/pack/seed-1/metrics.csv"))) != read(&base.join(format!("{algo}/pack/seed-2/metrics.csv"))), "the seeds of a pack differ");
        // The pack's folder tables as one group of three seeds.
        let table = exid(&["runs", "table", &format!("{algo}/pack"), "--out", &format!("{algo}/table.md")], base);
        let row = table.lines().find(|line| line.contains(&format!("| {algo} |"))).unwrap_or_else(|| panic!("{table}"));
        assert!(row.starts_with("| . |") && row.contains(&format!("| {algo} | 3 |")), "{row}");
    }

    // A pack whose second folder holds another run is refused before anything is written.
    std::fs::create_dir_all(base.join("mixed/seed-2")).unwrap();
    std::fs::copy(base.join("cql/alone-3/run.json"), base.join("mixed/seed-2/run.json")).unwrap();
    let refused = common::command().args(train("cql", ("--seeds", "1,2"), "mixed")).current_dir(base).output().unwrap();
    assert_eq!(refused.status.code(), Some(2), "{}", common::text(&refused.stderr));
    assert!(common::text(&refused.stderr).contains("holds a different run"), "{}", common::text(&refused.stderr));
    assert!(!base.join("mixed/seed-1").exists(), "the first seed's folder was written before the second was refused");

    // Killed at its first checkpoint, then seed 2 finished alone in its pack folder, then the
    // pack run again: seeds 1 and 3 resume, seed 2 is left as it is; all three as alone. CRR
    // also resumes each seed's random stream (its baseline's sampled actions).
    for algo in ["cql", "crr"] {
        let killed = format!("{algo}/killed");
        let child = common::command().args(train(algo, ("--seeds", "1,2,3"), &killed)).current_dir(base).spawn().unwrap();
        assert!(common::kill_once_written(child, &base.join(format!("{killed}/seed-3/checkpoint/position.json"))), "no checkpoint appeared");
        assert!(!base.join(format!("{killed}/seed-3/final.json")).exists(), "the pack finished before it could be killed");
        run(train(algo, ("--seed", "2"), &format!("{killed}/seed-2")));
        run(train(algo, ("--seeds", "1,2,3"), &killed));
        for seed in SEEDS {
            assert_same_run(&base.join(format!("{algo}/alone-{seed}")), &base.join(format!("{killed}/seed-{seed}")));
        }
    }
}

/// ExID's seeds in a pack: one stacked critic, a teacher, gate, MC-dropout stream and counters per
/// seed. With a warm start of 2 units of 20 steps and checks every 2nd unit, the seeds' gates
/// decide differently within 300 steps (L_r applied or not, teachers refined at different steps),
/// and each seed still ends as alone, in every form of the regulariser and after a kill.
#[test]
fn exids_seeds_pack_each_with_its_own_teacher_and_gate_and_end_as_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    let rules = exid::paths::envs_dir().join("classic/rules/cartpole-teacher.rules");
    let rules = rules.to_str().unwrap();
    exid(&["-q", "collect", "--env", "CartPole-v1", "--steps", "1500", "--kinds", "replay", "--seed", "3", "--out", "data"], base);
    exid(&["-q", "teacher", "--rules", rules, "--dataset", "data/replay", "--out", "teacher", "--epochs", "3", "--episodes", "0"], base);
    let run = |form: &str, seeds: (&str, &str), out: &str| {
        let settings = format!("{form}.toml");
        std::fs::write(
            base.join(&settings),
            format!("[train]\nsteps = 300\nlog_every = 50\neval_every = 150\neval_episodes = 2\ncheckpoint_every = 100\nunit_steps = 20\n\n[algo.exid]\nwarm_start = 2\nupdate_every = 2\nform = \"{form}\"\n"),
        )
        .unwrap();
        ["-q", "train", "--algo", "exid", "--dataset", "data/replay", "--teacher", "teacher", "--config", &settings, "--with-rules", rules, seeds.0, seeds.1, "--out", out].iter().map(|s| s.to_string()).collect::<Vec<_>>()
    };
    let train = |args: Vec<String>| exid(&args.iter().map(String::as_str).collect::<Vec<_>>(), base);
    for form in ["code", "paper", "target"] {
        train(run(form, ("--seeds", "1,2,3"), &format!("{form}/pack")));
        let mut decisions = Vec::new();
        for seed in SEEDS {
            train(run(form, ("--seed", seed), &format!("{form}/alone-{seed}")));
            assert_same_run(&base.join(format!("{form}/alone-{seed}")), &base.join(format!("{form}/pack/seed-{seed}")));
            let counters = json(&base.join(format!("{form}/alone-{seed}/final.json")))["counters"].clone();
            assert!(counters["teacher_updates"].as_u64().unwrap() > 0 && counters["mc_checks"].as_u64().unwrap() > 0, "{form} seed {seed}: {counters}");
            decisions.push(counters);
        }
        assert!(decisions.iter().any(|d| d != &decisions[0]), "{form}: the seeds' gates decided alike ({decisions:?}); the test needs them apart");
    }
    // Killed at its first checkpoint, seed 2 finished alone in its pack folder, the pack run again.
    let killed = "code/killed";
    let child = common::command().args(run("code", ("--seeds", "1,2,3"), killed)).current_dir(base).spawn().unwrap();
    assert!(common::kill_once_written(child, &base.join(format!("{killed}/seed-3/checkpoint/position.json"))), "no checkpoint appeared");
    assert!(!base.join(format!("{killed}/seed-3/final.json")).exists(), "the pack finished before it could be killed");
    train(run("code", ("--seed", "2"), &format!("{killed}/seed-2")));
    train(run("code", ("--seeds", "1,2,3"), killed));
    for seed in SEEDS {
        assert_same_run(&base.join(format!("code/alone-{seed}")), &base.join(format!("{killed}/seed-{seed}")));
    }
}

/// The continuous learners: those that stack (SAC, CQL-SAC, TD3+BC, A2PR, SCQ, CPED, ExID-SAC, MOPO) train `--seeds` as
/// one stacked learner (their one-output heads, which MKL computes otherwise when batched, per
/// seed), the others one after another in one process; each seed's folder is what `--seed S`
/// alone writes (no state leaks from one seed to the next), also after a kill.
#[test]
fn the_continuous_learners_seeds_stacked_or_in_turn_end_as_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    let envs = exid::paths::envs_dir();
    let path = |relative: &str| envs.join(relative).to_str().unwrap().to_string();
    exid(&["-q", "collect", "--env", "salespromotion-v0", "--steps", "500", "--kinds", "expert", "--seed", "3", "--out", "promotion"], base);
    exid(&["-q", "teacher", "--rules", &path("salespromotion/rules/promotion.rules"), "--dataset", "promotion/expert", "--out", "promotion-teacher", "--epochs", "3", "--episodes", "0"], base);
    std::fs::write(base.join("dynamics.toml"), "members = 3\nelites = 2\nhidden = [32, 32]\nmax_epochs = 3\n").unwrap();
    exid(&["-q", "dynamics", "--dataset", "promotion/expert", "--out", "promotion-dynamics", "--config", "dynamics.toml"], base);
    // Few steps, but past a checkpoint and an evaluation (CQL-SAC's and ExID-SAC's steps cost
    // about 0.1 s each here).
    // ExID-SAC's gate is past its warm start within the run and checks at every step, its actor
    // quick enough that the critic comes to prefer its actions: MC-dropout checks and teacher
    // updates happen in the pack (asserted below).
    let exid_sac = "[algo.exid-sac]\nwarm_start = 2\nupdate_every = 1\nchecks_per_unit = 10\nteacher_lr = 1e-3\ntolerance = 0.01\n[algo.exid-sac.base]\nactor_lr = 3e-3\ncritic_lr = 1e-3\n";
    // MOPO rolls out twice before the first checkpoint and twice after it, into a buffer of two phases.
    let mopo = "[algo.mopo]\nhorizon = 2\nrollout_every = 15\nrollout_starts = 100\nbuffer_rollouts = 2\n";
    std::fs::write(base.join("settings.toml"), format!("[train]\nsteps = 60\nlog_every = 30\neval_every = 30\neval_episodes = 1\ncheckpoint_every = 30\nunit_steps = 10\n{exid_sac}{mopo}")).unwrap();
    let continuous = ["sac", "cql-sac", "td3-bc", "a2pr", "scq", "cped", "exid-sac", "mopo"].map(|algo| {
        let extra = match algo {
            "exid-sac" => vec!["--teacher", "promotion-teacher"],
            "mopo" => vec!["--dynamics", "promotion-dynamics"],
            _ => vec![],
        };
        (algo, "promotion/expert", extra)
    });
    for (algo, dataset, extra) in continuous {
        let train = |seeds: (&str, &str), out: &str| {
            let mut args = vec!["-q", "train", "--algo", algo, "--dataset", dataset, "--config", "settings.toml", seeds.0, seeds.1, "--out", out];
            args.extend(&extra);
            exid(&args, base);
        };
        train(("--seeds", "1,2"), &format!("{algo}/seeds"));
        for seed in ["1", "2"] {
            train(("--seed", seed), &format!("{algo}/alone-{seed}"));
            assert_same_run(&base.join(format!("{algo}/alone-{seed}")), &base.join(format!("{algo}/seeds/seed-{seed}")));
        }
        assert!(read(&base.join(format!("{algo}/seeds/seed-1/metrics.csv"))) != read(&base.join(format!("{algo}/seeds/seed-2/metrics.csv"))), "{algo}: the seeds differ");
    }
    let teacher_updates = |seed: &str| {
        let summary: serde_json::Value = serde_json::from_str(&read(&base.join(format!("exid-sac/seeds/seed-{seed}/final.json")))).unwrap();
        summary["counters"]["teacher_updates"].as_u64().unwrap()
    };
    assert!(teacher_updates("1") + teacher_updates("2") > 0, "the ExID-SAC pack's gates never refined a teacher: the test does not reach them");

    // A stacked pack killed at its first checkpoint resumes each seed's state and its streams
    // (CQL-SAC's policy noise and uniform proposals; MOPO's rollouts, its model buffer), and ends
    // as each seed alone.
    for (algo, extra) in [("cql-sac", vec![]), ("mopo", vec!["--dynamics", "promotion-dynamics"])] {
        let out = format!("{algo}/killed");
        let mut killed = vec!["-q", "train", "--algo", algo, "--dataset", "promotion/expert", "--config", "settings.toml", "--seeds", "1,2", "--out", &out];
        killed.extend(extra);
        let child = common::command().args(&killed).current_dir(base).spawn().unwrap();
        assert!(common::kill_once_written(child, &base.join(format!("{out}/seed-2/checkpoint/position.json"))), "{algo}: no checkpoint appeared");
        assert!(!base.join(format!("{out}/seed-2/final.json")).exists(), "{algo}: the pack finished before it could be killed");
        exid(&killed, base);
        for seed in ["1", "2"] {
            assert_same_run(&base.join(format!("{algo}/alone-{seed}")), &base.join(format!("{out}/seed-{seed}")));
        }
    }
}

/// Discrete MOPO (Double DQN inside the model) packs its seeds too: each seed's rollouts under its
/// own policy, its own buffer and minibatch mix, the stacked critics; each ends as alone.
#[test]
fn discrete_mopo_packs_its_seeds_and_each_ends_as_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    exid(&["-q", "collect", "--env", "CartPole-v1", "--steps", "1500", "--kinds", "replay", "--seed", "3", "--out", "data"], base);
    std::fs::write(base.join("dynamics.toml"), "members = 3\nelites = 2\nhidden = [32, 32]\nmax_epochs = 3\n").unwrap();
    exid(&["-q", "dynamics", "--dataset", "data/replay", "--out", "dynamics", "--config", "dynamics.toml"], base);
    std::fs::write(base.join("settings.toml"), "[train]\nsteps = 100\nlog_every = 25\neval_every = 50\neval_episodes = 2\ncheckpoint_every = 50\n[algo.mopo]\nhorizon = 2\nrollout_every = 20\nrollout_starts = 100\nbuffer_rollouts = 2\n").unwrap();
    let train = |seeds: (&str, &str), out: &str| exid(&["-q", "train", "--algo", "mopo", "--dataset", "data/replay", "--config", "settings.toml", "--dynamics", "dynamics", seeds.0, seeds.1, "--out", out], base);
    train(("--seeds", "1,2"), "pack");
    for seed in ["1", "2"] {
        train(("--seed", seed), &format!("alone-{seed}"));
        assert_same_run(&base.join(format!("alone-{seed}")), &base.join(format!("pack/seed-{seed}")));
    }
    assert!(read(&base.join("pack/seed-1/metrics.csv")) != read(&base.join("pack/seed-2/metrics.csv")), "the seeds differ");
}

/// On the native numerical path MKL sums some batched products otherwise than one seed's (a first
/// layer's weight gradient at batch 32 and 256 here); the stack finds those layers and runs each
/// seed's own product there, so packs equal single runs on that path too.
#[test]
fn packs_equal_single_runs_on_the_native_numerical_path_too() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    exid(&["-q", "collect", "--env", "CartPole-v1", "--steps", "1500", "--kinds", "replay", "--seed", "3", "--out", "data"], base);
    for batch in [32, 256] {
        std::fs::write(base.join("settings.toml"), format!("[train]\nsteps = 200\nbatch = {batch}\nlog_every = 50\neval_every = 100\neval_episodes = 1\ncheckpoint_every = 100\n")).unwrap();
        let train = |seeds: (&str, &str), out: &str| {
            let args = ["-q", "train", "--algo", "cql", "--dataset", "data/replay", "--config", "settings.toml", seeds.0, seeds.1, "--out", out];
            let output = common::command().args(args).env("EXID_NUMERICS", "native").current_dir(base).output().unwrap();
            assert!(output.status.success(), "{}", common::text(&output.stderr));
        };
        train(("--seeds", "1,2"), &format!("{batch}/pack"));
        for seed in ["1", "2"] {
            train(("--seed", seed), &format!("{batch}/alone-{seed}"));
            assert_same_run(&base.join(format!("{batch}/alone-{seed}")), &base.join(format!("{batch}/pack/seed-{seed}")));
        }
    }
}

#[test]
fn a_seed_named_twice_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let output = common::command().args(["train", "--algo", "cql", "--dataset", "nowhere", "--seeds", "1,2,1", "--out", "out"]).current_dir(tmp.path()).output().unwrap();
    assert_eq!(output.status.code(), Some(2));
    assert!(common::text(&output.stderr).contains("--seeds names seed 1 twice"), "{}", common::text(&output.stderr));
    assert!(!tmp.path().join("out").exists());
}

//! The science switches: a diverged run is flagged and reported as such, the interleaved pause is
//! a switch of the protocol for every learner, and an interleaved run ends with a frozen
//! evaluation on the fair protocol's episodes.

use std::path::Path;
use std::process::Command;

mod common;
use common::{exid_ok as exid, json, read};

fn collect(base: &Path) {
    exid(&["collect", "--env", "CartPole-v1", "--steps", "1000", "--kinds", "replay", "--seed", "3", "--out", "collected"], base);
}

/// A copy of `source` with every reward scaled by `factor` (checksum and metrics of the copy
/// made by numpy, not by exid), so that the data's value bound shrinks with it.
fn scaled_rewards(source: &Path, out: &Path, factor: f64) {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().join(".venv/bin/python");
    let script = format!(
        "import hashlib, json, shutil, numpy as np\n\
         shutil.copytree('{src}', '{out}')\n\
         a = dict(np.load('{out}/transitions.npz'))\n\
         a['rewards'] = (a['rewards'] * {factor}).astype(np.float32)\n\
         np.savez('{out}/transitions.npz', **a)\n\
         m = json.load(open('{out}/manifest.json'))\n\
         m['files']['transitions.npz'] = hashlib.sha256(open('{out}/transitions.npz', 'rb').read()).hexdigest()\n\
         json.dump(m, open('{out}/manifest.json', 'w'))\n",
        src = source.display(),
        out = out.display()
    );
    let status = Command::new(python).args(["-c", &script]).status().unwrap();
    assert!(status.success());
}

#[test]
fn a_run_whose_values_leave_the_data_bound_is_flagged_and_marked_in_the_runs_table() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    collect(base);
    // Rewards of 1e-6: no discounted return exceeds 1e-4, so the bound is 1e-3 and a freshly
    // initialised critic's values already lie beyond it: a divergence by construction.
    scaled_rewards(&base.join("collected/replay"), &base.join("tiny-rewards"), 1e-6);
    std::fs::write(base.join("s.toml"), "[train]\nsteps = 300\nlog_every = 100\neval_every = 300\neval_episodes = 2\ncheckpoint_every = 300\n").unwrap();
    exid(&["train", "--algo", "cql", "--dataset", "tiny-rewards", "--config", "s.toml", "--seed", "1", "--out", "runs/diverged"], base);
    exid(&["train", "--algo", "cql", "--dataset", "collected/replay", "--config", "s.toml", "--seed", "1", "--out", "runs/sound"], base);
    let diverged = json(&base.join("runs/diverged/final.json"));
    assert_eq!(diverged["diverged"]["step"], 100, "flagged at the first logged step: {diverged}");
    let limit = diverged["diverged"]["limit"].as_f64().unwrap();
    assert!((limit - 10.0 * 1e-6 / (1.0 - 0.99)).abs() < 1e-9, "{limit}");
    assert!(diverged["diverged"]["value"].as_f64().unwrap().abs() > limit);
    assert!(diverged["final_return"].as_f64().is_some(), "it kept running and was evaluated");
    assert!(json(&base.join("runs/sound/final.json"))["diverged"].is_null(), "CQL on CartPole's own rewards stays inside its bound");
    let table = exid(&["runs", "table", "runs", "--out", "table.md"], base);
    let row = |name: &str| table.lines().find(|l| l.contains(&format!("`{name}`"))).unwrap_or_else(|| panic!("{table}")).to_string();
    assert!(row("tiny-rewards").contains("cql † |") && row("tiny-rewards").contains("**1 of 1**"), "{table}");
    assert!(!row("collected/replay").contains('†'), "{table}");
}

#[test]
fn a_run_whose_values_become_non_finite_stops_there_without_a_return_and_is_marked() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    collect(base);
    // A learning rate this large is valid but overflows CQL's weights at once: the first logged
    // statistics or the first checkpoint find them non-finite.
    std::fs::write(base.join("s.toml"), "[train]\nsteps = 300\nlog_every = 50\neval_every = 100\neval_episodes = 2\ncheckpoint_every = 100\n[algo.cql]\nlr = 1e30\n").unwrap();
    let printed = exid(&["train", "--algo", "cql", "--dataset", "collected/replay", "--config", "s.toml", "--seed", "1", "--out", "runs/broken"], base);
    assert!(printed.contains("broke down at step 50"), "{printed}");
    let summary = json(&base.join("runs/broken/final.json"));
    assert_eq!(summary["broke_down"]["step"], 50, "{summary}");
    assert_eq!(summary["steps"], 50, "training stopped at the breakdown: {summary}");
    assert!(summary["final_return"].is_null() && summary["final_std"].is_null(), "no return: {summary}");
    assert!(!base.join("runs/broken/evaluations.csv").exists(), "a policy of non-finite weights is never evaluated");
    assert!(!base.join("runs/broken/checkpoint").exists(), "a checkpoint holds finite state only");
    // Run again, it trains again from scratch to the same breakdown.
    let metrics = std::fs::read_to_string(base.join("runs/broken/metrics.csv")).ok();
    exid(&["train", "--algo", "cql", "--dataset", "collected/replay", "--config", "s.toml", "--seed", "1", "--out", "runs/broken"], base);
    assert_eq!(json(&base.join("runs/broken/final.json")), summary);
    assert_eq!(std::fs::read_to_string(base.join("runs/broken/metrics.csv")).ok(), metrics);
    // There is no policy to evaluate, and the runs table counts the run apart.
    let refused = common::command().args(["eval", "--run", "runs/broken", "--episodes", "2", "--out", "eval.json"]).current_dir(base).output().unwrap();
    assert_eq!(refused.status.code(), Some(2));
    assert!(common::text(&refused.stderr).contains("broke down at step 50"), "{}", common::text(&refused.stderr));
    let table = exid(&["runs", "table", "runs", "--out", "table.md"], base);
    assert!(table.contains("cql † | 1 | **1 of 1** (1 broke down) | – |"), "{table}");
}

/// Runs of one algorithm that differ in a setting are never pooled into one row: each variant
/// is its own row, named by the field that differs; runs alike but for their seed share one.
#[test]
fn the_runs_table_keeps_variants_of_an_algorithm_apart() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    collect(base);
    std::fs::write(base.join("small.toml"), "[train]\nsteps = 100\nlog_every = 50\neval_every = 100\neval_episodes = 1\ncheckpoint_every = 100\n").unwrap();
    std::fs::write(base.join("large.toml"), "[train]\nsteps = 100\nlog_every = 50\neval_every = 100\neval_episodes = 1\ncheckpoint_every = 100\n[algo.cql]\nalpha = 4.0\n").unwrap();
    for (config, seed, out) in [("small.toml", "1", "runs/a"), ("large.toml", "1", "runs/b"), ("large.toml", "2", "runs/c")] {
        exid(&["-q", "train", "--algo", "cql", "--dataset", "collected/replay", "--config", config, "--seed", seed, "--out", out], base);
    }
    let table = exid(&["runs", "table", "runs", "--out", "table.md"], base);
    let rows: Vec<&str> = table.lines().filter(|line| line.contains("| cql")).collect();
    assert_eq!(rows.len(), 2, "{table}");
    assert!(rows.iter().any(|row| row.contains("| cql [alpha=0.1] | 1 |")), "{table}");
    assert!(rows.iter().any(|row| row.contains("| cql [alpha=4.0] | 2 |")), "{table}");
}

/// A sweep folder of three ExID seeds, one diverged and one broken down, as `exid sweep` leaves
/// it (the files the report reads): the report counts and marks the diverged seed, and lists the
/// broken-down one apart from every figure.
#[test]
fn the_report_counts_diverged_seeds_in_groups_and_aggregates() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    for (seed, diverged) in [(1u64, true), (2, false), (3, false)] {
        let cell = dir.join(format!("cells/cell{seed}"));
        std::fs::create_dir_all(cell.join("run")).unwrap();
        let record = serde_json::json!({
            "cell": { "env": "CartPole-v1", "dataset": { "label": "reduced-replay" }, "protocol": "fair", "algo": "exid", "learner": "exid", "seed": seed, "settings": { "protocol": "fair" }, "map": null },
            "reference": { "random": 20.0, "expert": 200.0 },
            "dataset_dir": "", "dataset_return": 50.0, "dataset_transitions": 1000,
            "behaviour_evaluation": null, "teacher_dir": null, "teacher_return": null,
        });
        std::fs::write(cell.join("cell.json"), record.to_string()).unwrap();
        let summary = serde_json::json!({
            "protocol": "fair", "steps": 1000, "final_return": if diverged { 9.0 } else { 180.0 }, "final_std": 0.0, "best": [1000, 180.0],
            "teacher_updates": 2, "counters": { "teacher_updates": 2, "regularized_steps": 350, "mc_checks": 4 },
            "diverged": if diverged { serde_json::json!({ "step": 500, "statistic": "q_mean", "value": -5e8, "limit": 1000.0 }) } else { serde_json::Value::Null },
            "seconds": null,
        });
        if seed == 3 {
            let broken = serde_json::json!({
                "protocol": "fair", "steps": 700, "final_return": null, "final_std": null, "best": [500, 150.0],
                "teacher_updates": 2, "counters": {}, "diverged": null,
                "broke_down": { "step": 700, "what": "q_mean", "value": "NaN" }, "seconds": null,
            });
            std::fs::write(cell.join("run/final.json"), broken.to_string()).unwrap();
            continue;
        }
        std::fs::write(cell.join("run/final.json"), summary.to_string()).unwrap();
        std::fs::write(cell.join("run/evaluations.csv"), format!("step,mean_return,std_return,returns\n1000,{},0,x\n", summary["final_return"])).unwrap();
    }
    let out = tmp.path().join("report");
    exid(&["report", dir.to_str().unwrap(), "--out", out.to_str().unwrap()], tmp.path());
    let report = json(&out.join("report.json"))["report"].clone();
    assert_eq!(report["groups"][0]["diverged"], 1);
    assert_eq!(report["groups"][0]["broke_down"], 1);
    assert_eq!(report["groups"][0]["final_returns"], serde_json::json!([9.0, 180.0]), "the broken-down seed has no return to average");
    assert_eq!(report["broke_down"][0]["seed"], 3);
    assert_eq!(report["groups"][0]["regularized_share"], serde_json::json!([0.35, 0.35]));
    assert_eq!(report["aggregate"][0]["diverged_runs"], 1);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("3 of 3 cells finished and reported. **1 of them broke down**"), "{md}");
    assert!(md.contains("| exid † | 2 | **2 of 3** (1 broke down) |"), "{md}");
    assert!(md.contains("## Runs that broke down") && md.contains("| fair | CartPole-v1 | reduced-replay | exid | 3 | 700 | `q_mean` | NaN |"), "{md}");
    assert!(read(&out.join("report.csv")).lines().nth(1).unwrap().starts_with("fair,fair,CartPole-v1,reduced-replay,exid,2,1,1,"), "{}", read(&out.join("report.csv")));
    assert!(md.contains("35.0%, 35.0%") && md.contains("| 4, 4 |"), "the gate's share and checks per seed: {md}");
    assert!(md.contains("| exid | 1 | 2 | 1 |"), "the aggregate says it includes one diverged run: {md}");
}

fn interleaved(base: &Path, name: &str, pause: &str) -> Vec<u64> {
    // A threshold every return exceeds: a learner that pauses stops after its first 10 episodes.
    std::fs::write(
        base.join(format!("{name}.toml")),
        format!("[train]\nprotocol = \"interleaved\"\nepisodes = 14\nbatch = 32\neval_episodes = 3\neval_seed = 11\ncheckpoint_every = 7\npause_above = -1.0\npause = \"{pause}\"\n"),
    )
    .unwrap();
    exid(&["train", "--algo", "cql", "--dataset", "collected/replay", "--config", &format!("{name}.toml"), "--seed", "1", "--out", name], base);
    let rows = std::fs::read_to_string(base.join(name).join("evaluations.csv")).unwrap();
    rows.lines().skip(1).map(|l| l.split(',').nth(4).unwrap().parse().unwrap()).collect()
}

#[test]
fn the_pause_is_a_protocol_switch_and_interleaved_runs_end_with_a_frozen_evaluation() {
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    collect(base);
    let paused = interleaved(base, "all", "all");
    assert!(paused[..10].iter().all(|&t| t > 0) && paused[10..].iter().all(|&t| t == 0), "CQL pauses when the protocol pauses every learner: {paused:?}");
    let authors = interleaved(base, "authors", "teacher-learners");
    assert!(authors.iter().all(|&t| t > 0), "in the authors' protocol only ExID pauses: {authors:?}");
    let never = interleaved(base, "never", "none");
    assert_eq!(never, authors);
    let run = json(&base.join("all/run.json"));
    assert_eq!(run["identity"]["settings"]["pause"], "all");

    // The frozen evaluation is the final policy on the fair protocol's episodes: the same as
    // `exid eval --run` on the settings' evaluation seed and episode count.
    let summary = json(&base.join("all/final.json"));
    let (frozen_mean, frozen_std) = (summary["frozen_final"][0].as_f64().unwrap(), summary["frozen_final"][1].as_f64().unwrap());
    exid(&["eval", "--run", "all", "--episodes", "3", "--seed", "11", "--out", "eval.json"], base);
    let evaluation = json(&base.join("eval.json"));
    assert_eq!(evaluation["report"]["mean_return"].as_f64().unwrap(), frozen_mean);
    assert_eq!(evaluation["report"]["std_return"].as_f64().unwrap(), frozen_std);
    let fair = "[train]\nsteps = 100\nlog_every = 50\neval_every = 100\neval_episodes = 3\neval_seed = 11\ncheckpoint_every = 100\n";
    std::fs::write(base.join("fair.toml"), fair).unwrap();
    exid(&["train", "--algo", "cql", "--dataset", "collected/replay", "--config", "fair.toml", "--seed", "1", "--out", "fair"], base);
    exid(&["eval", "--run", "fair", "--episodes", "3", "--seed", "11", "--out", "eval-fair.json"], base);
    let fair_summary = json(&base.join("fair/final.json"));
    assert_eq!(json(&base.join("eval-fair.json"))["report"]["mean_return"].as_f64().unwrap(), fair_summary["final_return"].as_f64().unwrap(), "the fair protocol's evaluations are those episodes");
    assert!(fair_summary.get("frozen_final").is_none(), "only interleaved runs add a frozen evaluation");
}

/// A fake finished cell, with the files the report reads.
fn fake_cell(dir: &Path, algo: &str, protocol: &str, seed: u64, final_return: f64, frozen: Option<f64>) {
    let cell = dir.join(format!("cells/{algo}-{protocol}-{seed}"));
    std::fs::create_dir_all(cell.join("run")).unwrap();
    let mode = if protocol == "fair" { "fair" } else { "interleaved" };
    let learner = if algo.starts_with("exid") { "exid" } else { algo };
    let record = serde_json::json!({
        "cell": { "env": "CartPole-v1", "dataset": { "label": "reduced-replay" }, "protocol": protocol, "algo": algo, "learner": learner, "seed": seed, "settings": { "protocol": mode }, "map": null },
        "reference": { "random": 20.0, "expert": 200.0 },
        "dataset_dir": "", "dataset_return": 50.0, "dataset_transitions": 1000,
        "behaviour_evaluation": null, "teacher_dir": null, "teacher_return": null,
    });
    std::fs::write(cell.join("cell.json"), record.to_string()).unwrap();
    let mut summary = serde_json::json!({
        "protocol": mode, "steps": 1000, "final_return": final_return, "final_std": 0.0, "best": [1000, final_return],
        "teacher_updates": 1, "counters": { "teacher_updates": 1, "regularized_steps": 300, "mc_checks": 4 }, "diverged": null, "seconds": null,
    });
    if let Some(frozen) = frozen {
        summary["frozen_final"] = serde_json::json!([frozen, 0.0]);
    }
    std::fs::write(cell.join("run/final.json"), summary.to_string()).unwrap();
    let column = if mode == "fair" { "mean_return" } else { "average10" };
    std::fs::write(cell.join("run/evaluations.csv"), format!("step,{column}\n1000,{final_return}\n")).unwrap();
}

/// ExID against CQL: a lead on the interleaved protocol's own measure that the frozen evaluation
/// does not confirm is reported as such, with a CI per task, and the fair tie as unresolved.
#[test]
fn the_report_contrasts_exid_with_cql_on_each_protocol_and_on_the_frozen_measure() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    for (index, seed) in [1u64, 2, 3, 4, 5].into_iter().enumerate() {
        let jitter = index as f64;
        // Fair: equal means, spread seeds.
        fake_cell(&dir, "exid", "fair", seed, 100.0 + [0.0, 4.0, -2.0, 2.0, -4.0][index], None);
        fake_cell(&dir, "cql", "fair", seed, 100.0 + [1.0, -3.0, 3.0, -1.0, 0.0][index], None);
        // Interleaved: ExID's training-episode average leads by ~100, its frozen policy does not.
        fake_cell(&dir, "exid", "interleaved", seed, 300.0 + jitter, Some(50.0 + jitter));
        fake_cell(&dir, "cql", "interleaved", seed, 200.0 + jitter, Some(150.0 + jitter));
    }
    let out = tmp.path().join("report");
    exid(&["report", dir.to_str().unwrap(), "--out", out.to_str().unwrap()], tmp.path());
    let report = json(&out.join("report.json"))["report"].clone();
    let contrasts = report["contrasts"].as_array().unwrap();
    assert_eq!(contrasts.len(), 3, "fair, interleaved and interleaved frozen: {contrasts:?}");
    let find = |protocol: &str, measure: &str| contrasts.iter().find(|c| c["protocol"] == protocol && c["measure"] == measure).unwrap().clone();
    assert_eq!(find("interleaved", "final")["difference"], 100.0);
    assert_eq!(find("interleaved", "frozen")["difference"], -100.0);
    let fair = find("fair", "final");
    assert!(fair["ci"][0].as_f64().unwrap() < 0.0 && fair["ci"][1].as_f64().unwrap() > 0.0, "{fair}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## ExID against CQL"), "{md}");
    assert!(md.contains("- `interleaved`: **exid** beats CQL on 1 of 1 tasks (CartPole-v1 (+100.0))"), "{md}");
    assert!(md.contains("- `interleaved`, frozen evaluation: **exid** beats CQL on 0 of 1 tasks; falls below it on 1 (CartPole-v1 (-100.0))"), "{md}");
    assert!(md.contains("- `fair`: **exid** beats CQL on 0 of 1 tasks; falls below it on 0; unresolved at these seeds on 1."), "{md}");
    assert!(md.contains("| exid | fair | 1 | 5 | 0 |"), "the divergence table: {md}");
}

/// The fair protocol's contrast at every evaluation: a lead at the first evaluation that is gone
/// by the last is shown where it is (bold, its interval above 0), and the last step's figure is
/// the final contrast's, interval and all.
#[test]
fn the_report_contrasts_exid_with_cql_at_every_evaluation_step() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    for (index, seed) in [1u64, 2, 3, 4, 5].into_iter().enumerate() {
        let spread = [0.0, 4.0, -2.0, 2.0, -4.0][index];
        for (algo, early, last) in [("exid", 150.0 + spread, 100.0 + spread), ("cql", 100.0 - spread, 100.0 - spread)] {
            fake_cell(&dir, algo, "fair", seed, last, None);
            let evaluations = format!("step,mean_return\n500,{early}\n1000,{last}\n");
            std::fs::write(dir.join(format!("cells/{algo}-fair-{seed}/run/evaluations.csv")), evaluations).unwrap();
        }
    }
    let out = tmp.path().join("report");
    exid(&["report", dir.to_str().unwrap(), "--out", out.to_str().unwrap()], tmp.path());
    let report = json(&out.join("report.json"))["report"].clone();
    let steps = report["contrasts_by_step"].as_array().unwrap();
    assert_eq!(steps.iter().map(|c| c["step"].as_u64().unwrap()).collect::<Vec<_>>(), [500, 1000], "{steps:?}");
    assert_eq!(steps[0]["difference"], 50.0);
    assert!(steps[0]["ci"][0].as_f64().unwrap() > 0.0, "{:?}", steps[0]);
    let last = &report["contrasts"].as_array().unwrap().iter().find(|c| c["measure"] == "final").unwrap().clone();
    assert_eq!((&steps[1]["difference"], &steps[1]["ci"]), (&last["difference"], &last["ci"]), "the last step is the final contrast");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("### `fair`, by evaluation step"), "{md}");
    assert!(md.contains("| env | dataset | ExID variant | step 500 | step 1000 |"), "{md}");
    assert!(md.contains("| CartPole-v1 | reduced-replay | exid | **+50.0 ["), "{md}");
}

/// A task where every seed of ExID and of CQL returns 0 (a sparse-reward task no learner solves):
/// the paper's percentage has no value there and says so instead of printing NaN, and the
/// contrast is an exact tie, not a difference that more seeds might resolve.
#[test]
fn a_zero_baseline_leaves_the_improvement_undefined_and_equal_groups_tie() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    for seed in [1u64, 2, 3] {
        fake_cell(&dir, "exid", "fair", seed, 0.0, None);
        fake_cell(&dir, "cql", "fair", seed, 0.0, None);
    }
    let out = tmp.path().join("report");
    exid(&["report", dir.to_str().unwrap(), "--out", out.to_str().unwrap()], tmp.path());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(!md.contains("NaN"), "{md}");
    assert!(md.contains("| exid | cql | 1 | undefined | 0, 0 | CartPole-v1 reduced-replay: undefined (baseline's mean return is 0) |"), "{md}");
    assert!(md.contains("- `fair`: **exid** beats CQL on 0 of 1 tasks; falls below it on 0; ties it exactly on 1 (CartPole-v1: every seed of both the same return); unresolved at these seeds on 0."), "{md}");
    let report = json(&out.join("report.json"))["report"].clone();
    let improvement = report["improvement"].as_array().unwrap().iter().find(|i| i["baseline"] == "cql").unwrap().clone();
    assert!(improvement["average_percent"].is_null() && improvement["per_task"][0][2].is_null(), "{improvement}");
}

/// An environment with a published scale (Sales Promotion: NeoRL-2's normalised score) gets its
/// score beside the return, per group; others get none.
#[test]
fn the_report_shows_neorl2s_normalised_score_for_sales_promotion_only() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("sweep");
    // NeoRL-2's random and expert returns: scores 0 and 100.
    for (seed, final_return) in [(1u64, 357.62), (2, 602.21)] {
        fake_cell(&dir, "sac", "fair", seed, final_return, None);
        let path = dir.join(format!("cells/sac-fair-{seed}/cell.json"));
        let mut record = json(&path);
        record["cell"]["env"] = serde_json::json!("salespromotion-v0");
        std::fs::write(&path, record.to_string()).unwrap();
    }
    fake_cell(&dir, "cql", "fair", 1, 100.0, None);
    let out = tmp.path().join("report");
    exid(&["report", dir.to_str().unwrap(), "--out", out.to_str().unwrap()], tmp.path());
    let groups = json(&out.join("report.json"))["report"]["groups"].clone();
    let group = |env: &str| groups.as_array().unwrap().iter().find(|g| g["env"] == env).unwrap().clone();
    let score = group("salespromotion-v0")["score"].clone();
    let (mean, std) = (score[0].as_f64().unwrap(), score[1].as_f64().unwrap());
    assert!((mean - 50.0).abs() < 1e-9 && (std - 50.0 * 2f64.sqrt()).abs() < 1e-9, "{score}");
    assert!(group("CartPole-v1").get("score").is_none());
    let markdown = read(&out.join("report.md"));
    assert!(markdown.contains("salespromotion-v0: NeoRL-2 normalised score, 100·(R − 357.62) / (602.21 − 357.62)"), "{markdown}");
    assert!(markdown.contains("| 50.0 ± 70.7 |"), "{markdown}");
    assert!(read(&out.join("report.csv")).lines().next().unwrap().ends_with(",score_mean,score_std"));
}

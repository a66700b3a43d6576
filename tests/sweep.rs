//! Sweeps: cell keys, spec errors, and a sweep stopped and killed at arbitrary points (its
//! stacking cells in packs) that ends with the same results as one run straight without packs.

use std::path::{Path, PathBuf};
use std::time::Duration;

use exid::envs::Registry;
use exid::sweep::Sweep;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

mod common;
use common::{exid, text};

/// A folder holding a spec and copies of the files it names, so that tests can edit them.
struct Scratch {
    dir: tempfile::TempDir,
}

const SPEC: &str = r#"
description = "keys"
seeds = [1, 2]
[data]
seed = 7
steps = 3000
[teacher]
epochs = 3
[protocol.fair]
labels = "covered"
train = { steps = 600, log_every = 100, eval_every = 300, checkpoint_every = 200 }

[[env]]
id = "CartPole-v1"
coverage = "coverage.rules"
teacher = "teacher.rules"
settings = { fair = "settings.toml" }
map = ["theta", "theta_dot"]
datasets = [{ kind = "replay", omission = "omission.toml" }]

[[algo]]
name = "exid"
config = { warm_start = 5 }

[[algo]]
name = "cql"
with_rules = true

[[algo]]
name = "bc"
"#;

impl Scratch {
    fn new() -> Scratch {
        let dir = tempfile::tempdir().unwrap();
        let copy = |from: &str, to: &str| std::fs::copy(root().join(from), dir.path().join(to)).unwrap();
        copy("envs/classic/rules/cartpole-coverage.rules", "coverage.rules");
        copy("envs/classic/rules/cartpole-teacher.rules", "teacher.rules");
        copy("envs/classic/settings/cartpole-replay-fair.toml", "settings.toml");
        copy("envs/classic/omission/cartpole-replay.toml", "omission.toml");
        Scratch { dir }
    }

    fn edit(&self, file: &str, from: &str, to: &str) {
        let path = self.dir.path().join(file);
        let before = std::fs::read_to_string(&path).unwrap();
        assert!(before.contains(from), "{file} lacks '{from}'");
        std::fs::write(&path, before.replacen(from, to, 1)).unwrap();
    }

    /// Cell keys by label, for a spec text.
    fn keys(&self, spec: &str) -> std::collections::BTreeMap<String, String> {
        let path = self.dir.path().join("sweep.toml");
        std::fs::write(&path, spec).unwrap();
        let sweep = Sweep::load(&path, &Registry::load_default().unwrap()).unwrap();
        sweep.cells.iter().map(|c| (format!("{} {}", c.algo, c.seed), c.key.clone())).collect()
    }
}

/// The labels whose keys differ between two key sets (over the labels both have).
fn changed(a: &std::collections::BTreeMap<String, String>, b: &std::collections::BTreeMap<String, String>) -> Vec<String> {
    a.iter().filter(|(label, key)| b.get(*label).is_some_and(|other| other != *key)).map(|(label, _)| label.clone()).collect()
}

#[test]
fn cell_keys_change_with_every_setting_and_with_nothing_else() {
    let scratch = Scratch::new();
    let base = scratch.keys(SPEC);
    assert_eq!(base.len(), 6);
    let all: Vec<String> = base.keys().cloned().collect();
    let exid_only = vec!["exid 1".to_string(), "exid 2".to_string()];
    let with_rules = vec!["cql 1".to_string(), "cql 2".to_string(), "exid 1".to_string(), "exid 2".to_string()];

    // Not settings: comments, whitespace, table order, labels, the coverage map.
    let cosmetic = SPEC.replace("description = \"keys\"", "# a comment\ndescription = \"another description\"").replace("seeds = [1, 2]", "seeds = [ 1,2 ]");
    assert_eq!(scratch.keys(&cosmetic), base);
    let reordered = SPEC.replace("[[algo]]\nname = \"bc\"\n", "").replace("[[algo]]\nname = \"exid\"", "[[algo]]\nname = \"bc\"\n\n[[algo]]\nname = \"exid\"");
    assert_eq!(scratch.keys(&reordered), base);
    let map = SPEC.replace("map = [\"theta\", \"theta_dot\"]", "map = [\"x\", \"x_dot\"]");
    assert_eq!(scratch.keys(&map), base);
    let renamed = scratch.keys(&SPEC.replace("name = \"bc\"", "name = \"behaviour-cloning\"\nlearner = \"bc\""));
    assert_eq!(renamed.get("behaviour-cloning 1"), base.get("bc 1"));
    scratch.edit("settings.toml", "# CartPole-v1 replay data", "# Edited comment: CartPole-v1 replay data");
    assert_eq!(scratch.keys(SPEC), base, "a comment in a settings file changes no result");

    // Settings, each changing exactly the cells it reaches.
    assert_eq!(changed(&base, &scratch.keys(&SPEC.replace("steps = 600", "steps = 800"))), all);
    assert_eq!(changed(&base, &scratch.keys(&SPEC.replace("steps = 3000", "steps = 3500"))), all);
    assert_eq!(changed(&base, &scratch.keys(&SPEC.replace("seed = 7", "seed = 8"))), all);
    assert_eq!(changed(&base, &scratch.keys(&SPEC.replace("warm_start = 5", "warm_start = 6"))), exid_only);
    assert_eq!(changed(&base, &scratch.keys(&SPEC.replace("epochs = 3", "epochs = 4"))), exid_only);
    assert_eq!(changed(&base, &scratch.keys(&SPEC.replace("with_rules = true", "with_rules = false"))), vec!["cql 1".to_string(), "cql 2".to_string()]);
    // Keys follow the resolved config, defaults filled in: stating a default changes nothing,
    // and so a changed default would change the cells it reaches.
    assert_eq!(scratch.keys(&SPEC.replace("with_rules = true", "with_rules = true\nconfig = { alpha = 0.1 }")), base);
    assert_eq!(changed(&base, &scratch.keys(&SPEC.replace("with_rules = true", "with_rules = true\nconfig = { alpha = 0.2 }"))), vec!["cql 1".to_string(), "cql 2".to_string()]);
    // The libraries' own kernels (EXID_NUMERICS=native) give other bits: other cells, every one.
    assert_eq!(scratch.keys(SPEC), base);
    let never_made = scratch.dir.path().join("never-made/sweep");
    let native = common::command().args(["sweep", scratch.dir.path().join("sweep.toml").to_str().unwrap(), "--out", never_made.to_str().unwrap(), "--list"]).env("EXID_NUMERICS", "native").output().unwrap();
    let listed = String::from_utf8_lossy(&native.stdout);
    assert!(native.status.success() && listed.lines().count() == base.len(), "{listed}");
    let status = common::command().args(["sweep", scratch.dir.path().join("sweep.toml").to_str().unwrap(), "--out", never_made.to_str().unwrap(), "--status"]).output().unwrap();
    assert!(status.status.success() && String::from_utf8_lossy(&status.stdout).contains("0 done"), "{}", String::from_utf8_lossy(&status.stderr));
    assert!(!scratch.dir.path().join("never-made").exists(), "a query (--list, --status) creates no folder");
    assert!(base.values().all(|key| !listed.contains(key.as_str())), "{listed}");
    let seeds = scratch.keys(&SPEC.replace("seeds = [1, 2]", "seeds = [1, 3]"));
    assert_eq!(seeds.get("bc 1"), base.get("bc 1"));
    assert!(seeds.contains_key("bc 3") && !base.values().any(|k| Some(k) == seeds.get("bc 3")));

    // A dataset's own behaviour run: naming the sweep's own changes nothing, another run every cell.
    let own_run = "datasets = [{ kind = \"replay\", omission = \"omission.toml\", seed = 7 }]";
    let spec_of = |dataset: &str| SPEC.replace("datasets = [{ kind = \"replay\", omission = \"omission.toml\" }]", dataset);
    assert_eq!(scratch.keys(&spec_of(own_run)), base);
    assert_eq!(changed(&base, &scratch.keys(&spec_of(&own_run.replace("seed = 7", "seed = 9")))), all);
    let path = scratch.dir.path().join("sweep.toml");
    std::fs::write(&path, spec_of(&own_run.replace("seed = 7", "seed = 9"))).unwrap();
    let sweep = Sweep::load(&path, &Registry::load_default().unwrap()).unwrap();
    let exid_cell = sweep.cells.iter().find(|c| c.algo == "exid").unwrap();
    assert_eq!(exid_cell.dataset.behaviour_seed, 9);
    assert_eq!(exid_cell.teacher.as_ref().unwrap().behaviour_seed, 7, "the teacher learns on the sweep's own run");

    scratch.edit("settings.toml", "[algo.bc]\nlr = 1e-3", "[algo.bc]\nlr = 2e-3");
    assert_eq!(changed(&base, &scratch.keys(SPEC)), vec!["bc 1".to_string(), "bc 2".to_string()]);
    scratch.edit("settings.toml", "[algo.bc]\nlr = 2e-3", "[algo.bc]\nlr = 1e-3");
    scratch.edit("omission.toml", "fraction = 0.1", "fraction = 0.2");
    assert_eq!(changed(&base, &scratch.keys(SPEC)), all);
    scratch.edit("omission.toml", "fraction = 0.2", "fraction = 0.1");
    assert_eq!(scratch.keys(SPEC), base);
    scratch.edit("coverage.rules", "\n", "\n# an edit\n");
    assert_eq!(changed(&base, &scratch.keys(SPEC)), with_rules, "the coverage rules reach ExID and CQL's +DK, not BC");
}

/// Algorithms run where their action type fits; MOPO cells carry a dynamics plan whose settings
/// reach their keys and no others.
#[test]
fn continuous_and_model_based_cells_go_where_they_fit_and_dynamics_reach_only_mopo() {
    let scratch = Scratch::new();
    let spec = format!(
        "{}\n[[env]]\nid = \"simglucose-adult001-v0\"\nsettings = {{ fair = \"{}\" }}\ndatasets = [{{ kind = \"expert\" }}, {{ kind = \"random\" }}]\n\n[[algo]]\nname = \"sac\"\n\n[[algo]]\nname = \"td3-bc\"\ndatasets = [\"random\"]\n\n[[algo]]\nname = \"mopo\"\ndatasets = [\"expert\", \"reduced-replay\"]\n",
        SPEC,
        root().join("envs/simglucose/settings/simglucose-fair.toml").display()
    );
    let path = scratch.dir.path().join("sweep.toml");
    std::fs::write(&path, &spec).unwrap();
    let sweep = Sweep::load(&path, &Registry::load_default().unwrap()).unwrap();
    let on = |algo: &str| -> Vec<String> {
        let mut envs: Vec<String> = sweep.cells.iter().filter(|c| c.algo == algo).map(|c| c.env.clone()).collect();
        envs.dedup();
        envs
    };
    assert_eq!(on("sac"), ["simglucose-adult001-v0"]);
    assert_eq!(on("cql"), ["CartPole-v1"]);
    assert_eq!(on("mopo"), ["CartPole-v1", "simglucose-adult001-v0"]);
    let datasets_of = |algo: &str| -> std::collections::BTreeSet<String> { sweep.cells.iter().filter(|c| c.algo == algo).map(|c| c.dataset.label.clone()).collect() };
    assert_eq!(datasets_of("sac"), ["expert".to_string(), "random".to_string()].into(), "no `datasets`: every dataset it fits");
    assert_eq!(datasets_of("td3-bc"), ["random".to_string()].into(), "`datasets` keeps the labels it names");
    assert_eq!(datasets_of("mopo"), ["expert".to_string(), "reduced-replay".to_string()].into());
    assert!(sweep.cells.iter().all(|c| (c.algo == "mopo") == c.dynamics.is_some()), "dynamics plans exactly for MOPO cells");
    let keys = |text: &str| -> std::collections::BTreeMap<String, String> {
        std::fs::write(&path, text).unwrap();
        Sweep::load(&path, &Registry::load_default().unwrap()).unwrap().cells.iter().map(|c| (format!("{} {} {}", c.env, c.algo, c.seed), c.key.clone())).collect()
    };
    let base = keys(&spec);
    let edited = keys(&spec.replace("[teacher]", "[dynamics]\nmembers = 5\nelites = 3\n\n[teacher]"));
    let mut moved = changed(&base, &edited);
    moved.sort();
    let mut mopo: Vec<String> = base.keys().filter(|k| k.contains(" mopo ")).cloned().collect();
    mopo.sort();
    assert_eq!(moved, mopo, "the dynamics settings reach the MOPO cells and only them");
}

#[test]
fn a_malformed_sweep_spec_is_refused_with_the_field_and_line() {
    let scratch = Scratch::new();
    let cases: Vec<(String, Vec<&str>)> = vec![
        (SPEC.replace("seeds = [1, 2]", "seedz = [1, 2]"), vec!["line 3", "seedz"]),
        (SPEC.replace("id = \"CartPole-v1\"", "id = \"CartPol-v1\""), vec!["sweep.toml:14", "CartPol-v1", "did you mean 'CartPole-v1'"]),
        (SPEC.replace("coverage = \"coverage.rules\"", "coverage = \"missing.rules\""), vec!["sweep.toml:15", "`coverage`", "no such file"]),
        (SPEC.replace("name = \"bc\"", "name = \"bcc\""), vec!["sweep.toml:30", "unknown learner 'bcc'", "'bc'"]),
        (SPEC.replace("name = \"cql\"", "name = \"cql\"\nprotocols = [\"faithful\"]"), vec!["sweep.toml:27", "unknown protocol 'faithful'", "fair"]),
        (SPEC.replace("steps = 600,", "steps = -1,"), vec!["settings.toml", "[protocol.fair] train", "steps"]),
        (SPEC.replace("omission = \"omission.toml\" }", "omission = \"omission.toml\" }, { kind = \"replay\", omission = \"omission.toml\", fraction = 0.5 }"), vec!["sweep.toml:19", "labelled 'reduced-replay'"]),
        (SPEC.replace("map = [\"theta\", \"theta_dot\"]", "map = [\"theta\", \"omega\"]"), vec!["sweep.toml:18", "`map`", "omega"]),
        (SPEC.replace("seeds = [1, 2]", "seeds = []"), vec!["sweep.toml:3", "at least one seed"]),
        (SPEC.replace("name = \"bc\"", "name = \"bc\"\ndatasets = [\"reduced-expert\"]"), vec!["sweep.toml:31", "'reduced-expert', which labels no dataset", "reduced-replay"]),
    ];
    for (spec, expected) in cases {
        let path = scratch.dir.path().join("sweep.toml");
        std::fs::write(&path, &spec).unwrap();
        let output = exid(&["sweep", path.to_str().unwrap(), "--out", scratch.dir.path().join("out").to_str().unwrap(), "--list"]);
        let error = text(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "expected exit 2 for {expected:?}; stderr: {error}");
        for part in expected {
            assert!(error.contains(part), "'{part}' missing from: {error}");
        }
        assert!(!error.contains("panicked") && !error.contains("Traceback"), "{error}");
    }
}

/// Every file a cell's results consist of (wall time is not recorded in any of them).
fn results_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut found = Vec::new();
    let cells = dir.join("cells");
    let mut keys: Vec<PathBuf> = std::fs::read_dir(&cells).unwrap().map(|e| e.unwrap().path()).collect();
    keys.sort();
    for cell in keys {
        for file in ["metrics.csv", "evaluations.csv", "evaluations-with-rules.csv", "events.jsonl", "final.json", "checkpoint/state.safetensors"] {
            let path = cell.join("run").join(file);
            if path.exists() {
                found.push((format!("{}/{file}", cell.file_name().unwrap().to_string_lossy()), std::fs::read(&path).unwrap()));
            }
        }
    }
    found
}

fn report_tables(sweep_dir: &Path) -> serde_json::Value {
    let out = sweep_dir.with_extension("report");
    let output = exid(&["report", sweep_dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    json["report"].clone()
}

#[test]
fn a_sweep_stopped_and_killed_at_arbitrary_points_ends_as_one_run_straight() {
    let spec = root().join("tests/sweeps/tiny.toml");
    let scratch = tempfile::tempdir().unwrap();
    let straight = scratch.path().join("straight");
    // Straight without packs; the broken sweep packs CQL's seeds (the default): the same bits.
    let output = exid(&["sweep", spec.to_str().unwrap(), "--out", straight.to_str().unwrap(), "--jobs", "2", "--pack", "off"]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    // The teacher trained in a process of its own (beside the cells that read no model), with its log.
    let logs: Vec<String> = std::fs::read_dir(straight.join("logs")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(logs.iter().any(|name| name.starts_with("prepare-teachers-CartPole-v1-covered-")), "{logs:?}");

    let broken = scratch.path().join("broken");
    let start = || {
        common::command()
            .args(["-q", "sweep", spec.to_str().unwrap(), "--out", broken.to_str().unwrap(), "--jobs", "2"])
            .env_remove("LD_LIBRARY_PATH")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    // First a graceful stop (SIGTERM: running cells checkpoint, exit 75), then hard kills of the
    // pool (its children die with it), at points spread over collection, teachers and training.
    let mut sigterm_seen = false;
    for (round, delay_ms) in [3500u64, 1200, 2600, 1900, 3100].into_iter().enumerate() {
        let mut child = start();
        std::thread::sleep(Duration::from_millis(delay_ms));
        let signal = if round == 0 { libc::SIGTERM } else { libc::SIGKILL };
        unsafe { libc::kill(child.id() as i32, signal) };
        let status = child.wait().unwrap();
        if round == 0 {
            let mut stderr = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
            // It may also have finished everything before the signal on a fast machine.
            assert!(status.code() == Some(75) || status.success(), "SIGTERM: {status:?} {stderr}");
            sigterm_seen = status.code() == Some(75);
        }
        // The killed pool's children receive SIGKILL from the kernel; let them go.
        std::thread::sleep(Duration::from_millis(300));
    }
    let output = exid(&["sweep", spec.to_str().unwrap(), "--out", broken.to_str().unwrap(), "--jobs", "2"]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let status = exid(&["sweep", spec.to_str().unwrap(), "--out", broken.to_str().unwrap(), "--status"]);
    assert!(text(&status.stdout).contains("6 cells: 6 done"), "{}", text(&status.stdout));

    let (a, b) = (results_of(&straight), results_of(&broken));
    assert_eq!(a.iter().map(|f| &f.0).collect::<Vec<_>>(), b.iter().map(|f| &f.0).collect::<Vec<_>>());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs between the straight and the interrupted sweep");
    }
    assert_eq!(report_tables(&straight), report_tables(&broken));
    assert!(sigterm_seen, "the first round should have stopped the sweep gracefully (exit 75)");
}

/// A cell that fails is reported with its log and the others finish; a cell whose learner breaks
/// down (non-finite values) is not a failure: it is done, without a return, and the report lists it.
#[test]
fn a_failing_cell_is_reported_with_its_log_and_the_others_finish() {
    let scratch = Scratch::new();
    let spec = SPEC.replace("seeds = [1, 2]", "seeds = [1]").replace("steps = 600", "steps = 200").replace("eval_every = 300", "eval_every = 200");
    let path = scratch.dir.path().join("sweep.toml");
    let out = scratch.dir.path().join("out");
    // A setting CQL does not have is refused when the spec is read, before any cell runs.
    std::fs::write(&path, spec.replace("with_rules = true", "config = { alpah = 0.5 }")).unwrap();
    let refused = exid(&["sweep", path.to_str().unwrap(), "--out", out.to_str().unwrap(), "--list"]);
    assert_eq!(refused.status.code(), Some(2), "{}", text(&refused.stderr));
    assert!(text(&refused.stderr).contains("sweep.toml:") && text(&refused.stderr).contains("alpah"), "{}", text(&refused.stderr));
    // A learning rate this large is valid but makes CQL's values overflow: its learner breaks down.
    std::fs::write(&path, spec.replace("with_rules = true", "config = { lr = 1e30 }")).unwrap();
    // A teacher damaged after the sweep prepared it (a full disk, say) fails ExID's cell while it loads.
    let prepared = exid(&["sweep", path.to_str().unwrap(), "--out", out.to_str().unwrap(), "--prepare", "CartPole-v1"]);
    assert!(prepared.status.success(), "{}", text(&prepared.stderr));
    let teachers: Vec<PathBuf> = std::fs::read_dir(out.join("teachers/CartPole-v1")).unwrap().map(|e| e.unwrap().path().join("teacher.safetensors")).collect();
    assert_eq!(teachers.len(), 1);
    std::fs::write(&teachers[0], b"not a safetensors file").unwrap();
    let output = exid(&["sweep", path.to_str().unwrap(), "--out", out.to_str().unwrap(), "--jobs", "2"]);
    let stdout = text(&output.stdout);
    assert_eq!(output.status.code(), Some(1), "{stdout}{}", text(&output.stderr));
    assert!(stdout.contains("2 of 3 cells done") && stdout.contains("1 failed"), "{stdout}");
    let progress = text(&output.stderr);
    assert!(progress.lines().any(|l| l.starts_with("done ") && l.contains("cql fair seed 1") && l.contains("broke down at step")), "the broken-down cell is done and says so: {progress}");
    let log = stdout.lines().find_map(|l| l.strip_prefix("failed: ")).and_then(|l| l.rsplit(": ").next()).unwrap().to_string();
    let logged = std::fs::read_to_string(&log).unwrap();
    assert!(logged.contains("teacher"), "the log says why: {logged}");
    let report = out.join("report");
    let reported = exid(&["report", out.to_str().unwrap(), "--spec", path.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    assert!(reported.status.success(), "{}", text(&reported.stderr));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("## Runs that broke down") && md.contains("| cql | 1 |"), "{md}");
    assert!(md.contains("2 of 3 cells finished and reported."), "{md}");
    // A second seed in the spec plans three cells not begun: the report counts them as missing.
    let grown = scratch.dir.path().join("grown.toml");
    std::fs::write(&grown, std::fs::read_to_string(&path).unwrap().replace("seeds = [1]", "seeds = [1, 2]")).unwrap();
    let reported = exid(&["report", out.to_str().unwrap(), "--spec", grown.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    assert!(reported.status.success(), "{}", text(&reported.stderr));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("2 of 6 cells finished and reported."), "{md}");
    let status = text(&exid(&["sweep", path.to_str().unwrap(), "--out", out.to_str().unwrap(), "--status"]).stdout);
    assert!(status.contains("3 cells: 2 done, 0 running, 1 failed") && status.contains(&log), "{status}");
}

/// A suite reported in parts (each part's report keeps its runs in runs.json) merges into the
/// report of the whole, table for table and figure for figure, without the sweep folder; a run
/// held by two of the folders merged is refused.
#[test]
fn reports_of_parts_merge_into_the_report_of_the_whole() {
    let scratch = Scratch::new();
    let spec = SPEC.replace("seeds = [1, 2]", "seeds = [1]").replace("steps = 600", "steps = 200").replace("eval_every = 300", "eval_every = 200");
    let path = scratch.dir.path().join("sweep.toml");
    std::fs::write(&path, spec).unwrap();
    let (path, sweep) = (path.to_str().unwrap(), scratch.dir.path().join("out"));
    let sweep = sweep.to_str().unwrap();
    let output = exid(&["sweep", path, "--out", sweep, "--jobs", "2"]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let report = |name: &str, args: &[&str]| {
        let out = scratch.dir.path().join(name);
        let mut all = vec!["report"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--out", out.to_str().unwrap()]);
        let output = exid(&all);
        (output, out)
    };
    let (whole_output, whole) = report("whole", &[sweep, "--spec", path]);
    assert!(whole_output.status.success(), "{}", text(&whole_output.stderr));
    let (a_output, a) = report("part-a", &[sweep, "--spec", path, "--only", "algo=exid"]);
    let (b_output, b) = report("part-b", &[sweep, "--spec", path, "--only", "algo=cql", "--only", "algo=bc"]);
    assert!(a_output.status.success() && b_output.status.success(), "{}{}", text(&a_output.stderr), text(&b_output.stderr));
    // The teacher the ExID cell learned from, as `exid teacher` recorded it.
    let teachers: Vec<PathBuf> = std::fs::read_dir(Path::new(sweep).join("teachers/CartPole-v1")).unwrap().map(|e| e.unwrap().path().join("teacher.json")).collect();
    assert_eq!(teachers.len(), 1, "{teachers:?}");
    let teacher: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&teachers[0]).unwrap()).unwrap();
    // The sweep folder may be gone by the time the parts are merged.
    std::fs::rename(sweep, scratch.dir.path().join("gone")).unwrap();
    let (merged_output, merged) = report("merged", &[b.to_str().unwrap(), a.to_str().unwrap()]);
    assert!(merged_output.status.success(), "{}", text(&merged_output.stderr));

    let tables = |dir: &Path| serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()["report"].clone();
    let (whole_tables, merged_tables) = (tables(&whole), tables(&merged));
    assert_eq!(whole_tables, merged_tables);
    assert_eq!(whole_tables["cells_finished"], 3);
    assert!(whole_tables["groups"].as_array().unwrap().iter().any(|g| g["algo"] == "cql+DK"), "{whole_tables}");
    assert_eq!(std::fs::read(whole.join("report.csv")).unwrap(), std::fs::read(merged.join("report.csv")).unwrap());
    let figures = whole_tables["figures"].as_array().unwrap();
    assert!(figures.iter().any(|f| f.as_str().unwrap().starts_with("figures/coverage-")), "{figures:?}");
    for figure in figures {
        let figure = figure.as_str().unwrap();
        assert!(std::fs::read(whole.join(figure)).unwrap() == std::fs::read(merged.join(figure)).unwrap(), "{figure} differs");
    }
    let markdown = std::fs::read_to_string(merged.join("report.md")).unwrap();
    assert!(markdown.starts_with(&format!("# Sweep report: `{}`, `{}`", b.display(), a.display())), "{markdown}");
    // Its teacher's agreement with the rules travels with the runs into the merged report.
    let listed = &merged_tables["teachers"];
    assert_eq!(listed.as_array().map(Vec::len), Some(1), "{listed}");
    assert_eq!(listed[0]["agreement"], teacher["agreement"]);
    assert_eq!((listed[0]["env"].as_str(), listed[0]["runs"].as_u64()), (Some("CartPole-v1"), Some(1)));
    let on_covered = format!("{:.1}%", 100.0 * teacher["agreement"]["on_covered"].as_f64().unwrap());
    assert!(markdown.contains("## ExID's teachers") && markdown.contains(&on_covered), "{markdown}");
    // It lists its parts: each report folder, the sweep folder it read and which of its cells.
    let part = |report: &Path, algos: &str, cells: usize| format!("- `{}`, reporting the cells of `{sweep}`: The cells of `{path}` with algo = {algos}. {cells} of {cells} cells finished.", report.display());
    assert!(markdown.contains(&part(&b, "cql or bc", 2)) && markdown.contains(&part(&a, "exid", 1)), "{markdown}");

    // A run in two of the folders would count twice: refused, naming both.
    let (twice, _) = report("twice", &[whole.to_str().unwrap(), a.to_str().unwrap()]);
    assert_eq!(twice.status.code(), Some(2), "{}", text(&twice.stderr));
    assert!(text(&twice.stderr).contains("both hold") && text(&twice.stderr).contains("exid"), "{}", text(&twice.stderr));
}

/// Two sweeps of one folder can pick the same pending cell at once: the process that locks it
/// first runs it, the other leaves it to that one (a note, not a failure) and runs the rest.
#[test]
fn a_cell_locked_by_another_process_is_left_to_it_and_the_rest_run() {
    let scratch = Scratch::new();
    let spec = SPEC.replace("steps = 600", "steps = 200").replace("eval_every = 300", "eval_every = 200");
    let path = scratch.dir.path().join("sweep.toml");
    std::fs::write(&path, spec).unwrap();
    let out = scratch.dir.path().join("out");
    let sweep = |extra: &[&str]| {
        let mut args = vec!["sweep", path.to_str().unwrap(), "--out", out.to_str().unwrap()];
        args.extend(extra);
        exid(&args)
    };
    let listed = text(&sweep(&["--list"]).stdout);
    let bc: Vec<String> = listed.lines().filter(|l| l.contains(" bc fair seed ")).map(|l| l.split_whitespace().next().unwrap().to_string()).collect();
    assert_eq!(bc.len(), 2, "{listed}");
    assert!(sweep(&["--prepare", "CartPole-v1"]).status.success());
    // This test process plays the other runner of the first cell: it holds that cell's lock.
    std::fs::create_dir_all(out.join("locks")).unwrap();
    let held = std::fs::File::options().create(true).truncate(false).write(true).open(out.join(format!("locks/cell-{}.lock", bc[0]))).unwrap();
    held.try_lock().unwrap();
    let output = sweep(&["--cells", &bc.join(",")]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    assert!(text(&output.stderr).contains(&format!("cell {} (CartPole-v1 reduced-replay bc fair seed 1) is running in another process: left to it", bc[0])), "{}", text(&output.stderr));
    assert!(!out.join(format!("cells/{}/run/final.json", bc[0])).exists(), "the held cell was run anyway");
    assert!(out.join(format!("cells/{}/run/final.json", bc[1])).is_file(), "the other cell of the pack did not run");
    drop(held);
    assert!(sweep(&["--cells", &bc.join(",")]).status.success());
    assert!(out.join(format!("cells/{}/run/final.json", bc[0])).is_file(), "the cell runs once its lock is free");
}

/// A fixed behaviour controller (simglucose's) is evaluated once on the fair cells' evaluation
/// episodes and reported beside the learners; data of no single controller (`mixed`) gets none.
#[test]
fn the_behaviour_controller_is_reported_on_the_learners_evaluation_episodes() {
    let scratch = tempfile::tempdir().unwrap();
    let spec = scratch.path().join("glucose.toml");
    std::fs::write(
        &spec,
        r#"
description = "behaviour beside the learners"
seeds = [1, 2]
[data]
seed = 5
steps = 600
[protocol.fair]
train = { steps = 40, batch = 32, log_every = 20, eval_every = 40, eval_episodes = 2, checkpoint_every = 40 }

[[env]]
id = "simglucose-adult001-v0"
settings = { fair = "SETTINGS" }
datasets = [{ kind = "expert" }, { kind = "mixed" }]

[[algo]]
name = "td3-bc"
"#
        .replace("SETTINGS", &root().join("envs/simglucose/settings/simglucose-fair.toml").display().to_string()),
    )
    .unwrap();
    let sweep_dir = scratch.path().join("sweep");
    let output = exid(&["-q", "sweep", spec.to_str().unwrap(), "--out", sweep_dir.to_str().unwrap(), "--jobs", "2"]);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let report = report_tables(&sweep_dir);
    let groups = report["groups"].as_array().unwrap();
    let of = |algo: &str, dataset: &str| groups.iter().find(|g| g["algo"] == algo && g["dataset"] == dataset).cloned();
    let behaviour = of("behaviour", "expert").expect("a behaviour row for the controller's expert data");
    assert!(of("behaviour", "mixed").is_none(), "mixed data is no single controller's");
    assert_eq!(of("td3-bc", "expert").unwrap()["seeds"], serde_json::json!([1, 2]));
    assert_eq!(behaviour["seeds"], serde_json::json!([0]), "one evaluation, not seeds");

    // The same episodes as `exid eval --policy controller:expert` with the cells' evaluation settings.
    let eval_out = scratch.path().join("eval.json");
    let eval = exid(&["-q", "eval", "--policy", "controller:expert", "--env", "simglucose-adult001-v0", "--episodes", "2", "--seed", "0", "--out", eval_out.to_str().unwrap()]);
    assert!(eval.status.success(), "{}", text(&eval.stderr));
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&eval_out).unwrap()).unwrap();
    assert_eq!(behaviour["final_returns"][0], record["report"]["mean_return"]);
    let in_range = behaviour["in_range"][0].as_f64().unwrap();
    assert!((in_range - 100.0 * record["report"]["mean_in_range"].as_f64().unwrap()).abs() < 1e-9, "{in_range}");
    // Both datasets come from one behaviour run: both are normalised by its references or neither
    // is (where its expert return is not above its random one).
    let unnormalised = report["unnormalised"].as_array().unwrap().len();
    let normalised = report["aggregate"].as_array().unwrap().iter().any(|a| a["algo"] == "td3-bc");
    assert!((unnormalised, normalised) == (0, true) || (unnormalised, normalised) == (2, false), "{unnormalised} {normalised}");
    let markdown = std::fs::read_to_string(sweep_dir.with_extension("report").join("report.md")).unwrap();
    assert!(markdown.contains("| simglucose-adult001-v0 | expert | behaviour | 1 |"), "{markdown}");
    // Time in range gets its own chart beside the final returns.
    let chart = "figures/in-range-simglucose-adult001-v0-fair.png";
    assert!(markdown.contains(chart), "{markdown}");
    assert!(std::fs::metadata(sweep_dir.with_extension("report").join(chart)).unwrap().len() > 1000);

    // The report says who made its cells' bits, and warns when they come from different CPUs.
    let made_by = report["made_by"].as_array().unwrap();
    assert_eq!(made_by.len(), 1, "{made_by:?}");
    assert_eq!(made_by[0]["cells"], 4);
    assert_eq!(made_by[0]["numerics"], "portable");
    assert!(markdown.contains(&format!("Every cell made by exid `{}` on {}", &made_by[0]["commit"].as_str().unwrap()[..12], made_by[0]["cpu"].as_str().unwrap())), "{markdown}");
    let cell = std::fs::read_dir(sweep_dir.join("cells")).unwrap().next().unwrap().unwrap().path();
    let run_json = cell.join("run/run.json");
    let mut record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&run_json).unwrap()).unwrap();
    record["provenance"]["machine"]["cpu"] = serde_json::json!("Another CPU");
    std::fs::write(&run_json, serde_json::to_string(&record).unwrap()).unwrap();
    let mixed = report_tables(&sweep_dir);
    assert_eq!(mixed["made_by"].as_array().unwrap().iter().map(|m| m["cells"].as_u64().unwrap()).collect::<Vec<_>>(), [3, 1]);
    let markdown = std::fs::read_to_string(sweep_dir.with_extension("report").join("report.md")).unwrap();
    assert!(markdown.contains("on Another CPU (portable): 1") && markdown.contains("**Its cells come from different CPUs or numerical paths"), "{markdown}");
}

#[test]
fn the_seeds_of_a_stacking_cell_share_a_pack_unless_packing_is_off() {
    let sweep = Sweep::load(&root().join("tests/sweeps/tiny.toml"), &Registry::load_default().unwrap()).unwrap();
    let all: Vec<usize> = (0..sweep.cells.len()).collect();
    let algos = |packs: Vec<Vec<usize>>| -> Vec<Vec<(String, u64)>> { packs.into_iter().map(|p| p.into_iter().map(|i| (sweep.cells[i].algo.clone(), sweep.cells[i].seed)).collect()).collect() };
    let mut auto = algos(exid::sweep::packs(&sweep.cells, &all, exid::sweep::PackSize::Auto));
    auto.sort();
    let seeds = |algo: &str, seeds: &[u64]| seeds.iter().map(|&s| (algo.to_string(), s)).collect::<Vec<_>>();
    assert_eq!(auto, vec![seeds("bc", &[1, 2]), seeds("cql", &[1, 2]), seeds("exid", &[1, 2])]);
    assert!(exid::sweep::packs(&sweep.cells, &all, exid::sweep::PackSize::AtMost(1)).iter().all(|p| p.len() == 1));
    assert_eq!("off".parse::<exid::sweep::PackSize>(), Ok(exid::sweep::PackSize::AtMost(1)));
    assert!("0".parse::<exid::sweep::PackSize>().is_err());
}

#[test]
fn a_sweep_over_one_dataset_keeps_every_kind_its_behaviour_run_made() {
    let scratch = Scratch::new();
    std::fs::copy(root().join("envs/classic/omission/cartpole-expert.toml"), scratch.dir.path().join("omission-expert.toml")).unwrap();
    let spec = SPEC.replace(
        r#"datasets = [{ kind = "replay", omission = "omission.toml" }]"#,
        r#"datasets = [{ kind = "replay", omission = "omission.toml" }, { kind = "expert", omission = "omission-expert.toml" }]"#,
    );
    let path = scratch.dir.path().join("sweep.toml");
    std::fs::write(&path, spec).unwrap();
    let out = scratch.dir.path().join("out");
    let prepare = |dataset: &str| {
        let output = exid(&["sweep", path.to_str().unwrap(), "--out", out.to_str().unwrap(), "--only", &format!("dataset={dataset}"), "--prepare", "CartPole-v1", "--data-only"]);
        assert!(output.status.success(), "{}", text(&output.stderr));
    };
    let run = out.join("datasets/CartPole-v1/s7-n3000");
    prepare("reduced-replay");
    for kind in ["replay", "expert", "noisy", "random", "mixed"] {
        assert!(run.join(kind).join("manifest.json").is_file(), "the behaviour run's {kind} data are kept");
    }
    let expert = run.join("expert/manifest.json");
    let written = std::fs::metadata(&expert).unwrap().modified().unwrap();
    // The expert part finds its kind collected: the behaviour run is not made again.
    prepare("reduced-expert");
    assert_eq!(std::fs::metadata(&expert).unwrap().modified().unwrap(), written, "the expert data were collected again");
    assert!(std::fs::read_dir(&run).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().starts_with("reduced-expert")));
}

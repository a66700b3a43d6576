//! The hostile-input corpus (`tests/corpus/cases.toml`): every case runs the `exid` binary on a
//! bad input and must answer with its documented exit code and an `exid: …` message that names
//! the problem, with no panic, no Python traceback, nothing left behind and every input unchanged.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde::Deserialize;
use sha2::{Digest, Sha256};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    name: String,
    args: Vec<String>,
    exit: i32,
    message: String,
    #[serde(default)]
    files: BTreeMap<String, String>,
    #[serde(default)]
    env: BTreeMap<String, String>,
}

#[derive(Debug, Deserialize)]
struct Corpus {
    case: Vec<Case>,
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn exid(args: &[String], env: &BTreeMap<String, String>, cwd: &Path) -> Output {
    common::command().args(args).envs(env).current_dir(cwd).output().unwrap()
}

fn ok(args: &[&str], cwd: &Path) {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let output = exid(&args, &BTreeMap::new(), cwd);
    assert!(output.status.success(), "exid {}: {}", args.join(" "), String::from_utf8_lossy(&output.stderr));
}

/// Every file and folder under `dir` with the SHA-256 of its bytes: what "unchanged" compares.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, String> {
    let mut all = BTreeMap::new();
    fn walk(dir: &Path, base: &Path, all: &mut BTreeMap<PathBuf, String>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for entry in entries.map(Result::unwrap) {
            let path = entry.path();
            let relative = path.strip_prefix(base).unwrap().to_path_buf();
            if path.is_dir() {
                all.insert(relative, "folder".into());
                walk(&path, base, all);
            } else {
                all.insert(relative, hex::encode(Sha256::digest(std::fs::read(&path).unwrap())));
            }
        }
    }
    walk(dir, dir, &mut all);
    all
}

/// Large hostile inputs, written by the test rather than committed.
fn generated(dir: &Path) -> BTreeMap<String, PathBuf> {
    let rule = |condition: String| format!("if {condition} {{ right }} else {{ left }}\n");
    let mut files = BTreeMap::new();
    let mut put = |name: &str, text: String| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        files.insert(name.to_string(), path);
    };
    put("parens-10k.rules", rule(format!("{}theta{} > 0", "(".repeat(10_000), ")".repeat(10_000))));
    put("parens-100k.rules", rule(format!("{}theta{} > 0", "(".repeat(100_000), ")".repeat(100_000))));
    put("ifs-10k.rules", "if theta > 0 { ".repeat(10_000) + "right" + &" }".repeat(10_000) + "\n");
    put("else-ifs-10k.rules", "if theta > 0 { right } else ".repeat(10_000) + "{ left }\n");
    put("sum-20k.rules", rule((0..20_000).map(|_| "theta").collect::<Vec<_>>().join(" +\n    ") + " > 0"));
    put("nots-10k.rules", rule(format!("{}theta > 0", "not ".repeat(10_000))));
    put("signs-10k.rules", rule(format!("{}theta > 0", "-".repeat(10_000))));
    // 40,000 tokens on one line without nesting: bindings, then a rule that uses the last.
    let bindings: String = (0..5_000).map(|k| format!("let b{k} = theta ")).collect();
    put("tokens-40k.rules", format!("{bindings}\nif b4999 > 0 {{ right }} else {{ left }}\n"));
    put("huge.rules", "# a comment line that pads the file to more than a mebibyte of text\n".repeat(20_000) + &rule("theta > 0".into()));
    put("deep-predicate.toml", format!("env = \"CartPole-v1\"\nkeep = \"{}theta_dot{} > 0\"\n", "(".repeat(10_000), ")".repeat(10_000)));
    files
}

/// The shared inputs: a small CartPole replay dataset, damaged copies of it, a teacher (and one
/// with NaN weights) and a finished run.
struct Fixture {
    dir: tempfile::TempDir,
    placeholders: Vec<(String, String)>,
}

fn fixture(cases: &[Case]) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path();
    let root = root();
    ok(&["collect", "--env", "CartPole-v1", "--steps", "600", "--kinds", "replay", "--seed", "3", "--out", "collected"], base);
    let data = base.join("collected/replay");
    let python = root.join(".venv/bin/python");
    let mut placeholders = vec![
        ("{data}".to_string(), data.display().to_string()),
        ("{files}".into(), root.join("tests/corpus/files").display().to_string()),
        ("{envs}".into(), root.join("envs").display().to_string()),
    ];
    let mutations: std::collections::BTreeSet<String> = cases
        .iter()
        .flat_map(|c| c.args.iter())
        .filter_map(|a| a.split("{bad:").nth(1).map(|rest| rest.split('}').next().unwrap().to_string()))
        .collect();
    std::fs::create_dir(base.join("bad")).unwrap();
    for mutation in mutations {
        let out = base.join("bad").join(&mutation);
        let status = Command::new(&python).arg(root.join("tests/corpus/mutate.py")).arg(&data).arg(&out).arg(&mutation).status().unwrap();
        assert!(status.success(), "mutate.py {mutation}");
        placeholders.push((format!("{{bad:{mutation}}}"), out.display().to_string()));
    }
    let rules = root.join("envs/classic/rules/cartpole-teacher.rules");
    ok(&["teacher", "--rules", rules.to_str().unwrap(), "--dataset", data.to_str().unwrap(), "--out", "teacher", "--epochs", "2", "--episodes", "0"], base);
    let status = Command::new(&python).arg(root.join("tests/corpus/mutate.py")).arg(base.join("teacher")).arg(base.join("teacher-nan")).arg("teacher-nan").status().unwrap();
    assert!(status.success());
    placeholders.push(("{teacher}".into(), base.join("teacher").display().to_string()));
    placeholders.push(("{teacher-nan}".into(), base.join("teacher-nan").display().to_string()));
    let settings = root.join("tests/corpus/files/ok.toml");
    ok(&["train", "--algo", "bc", "--dataset", data.to_str().unwrap(), "--config", settings.to_str().unwrap(), "--out", "run"], base);
    placeholders.push(("{run}".into(), base.join("run").display().to_string()));
    std::fs::create_dir(base.join("generated")).unwrap();
    for (name, path) in generated(&base.join("generated")) {
        placeholders.push((format!("{{gen:{name}}}"), path.display().to_string()));
    }
    Fixture { dir, placeholders }
}

fn run_case(case: &Case, fixture: &Fixture) -> Result<(), String> {
    let scratch = tempfile::tempdir().unwrap();
    let tmp = scratch.path();
    for (name, content) in &case.files {
        let path = tmp.join(name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, content).unwrap();
    }
    let substitute = |arg: &String| {
        let mut arg = arg.replace("{out}", &tmp.join("out").display().to_string()).replace("{tmp}", &tmp.display().to_string());
        for (from, to) in &fixture.placeholders {
            arg = arg.replace(from, to);
        }
        assert!(!arg.contains("{") || arg == "{}", "{}: unresolved placeholder in {arg}", case.name);
        arg
    };
    let args: Vec<String> = case.args.iter().map(substitute).collect();
    let before = snapshot(tmp);
    let output = exid(&args, &case.env, tmp);
    let (stdout, stderr) = (String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    let fail = |why: &str| Err(format!("{}: {why}\n  exid {}\n  exit {:?}\n  stderr: {stderr}  stdout: {stdout}", case.name, args.join(" "), output.status.code()));
    if output.status.code() != Some(case.exit) {
        return fail(&format!("expected exit {}", case.exit));
    }
    for forbidden in ["panicked", "RUST_BACKTRACE", "Traceback (most recent call last)", "internal error"] {
        if stderr.contains(forbidden) {
            return fail(&format!("stderr holds '{forbidden}'"));
        }
    }
    if case.exit == 0 {
        if !stdout.contains(&case.message) {
            return fail(&format!("stdout lacks '{}'", case.message));
        }
    } else {
        if !stderr.lines().any(|line| line.starts_with("exid: ") && !line.starts_with("exid: note:")) {
            return fail("no stderr line starts with 'exid: '");
        }
        if !stderr.contains(&case.message) {
            return fail(&format!("stderr lacks '{}'", case.message));
        }
        let after = snapshot(tmp);
        if after != before {
            let changed: Vec<_> = after.keys().chain(before.keys()).filter(|k| after.get(*k) != before.get(*k)).collect();
            return fail(&format!("the scratch folder changed: {changed:?}"));
        }
    }
    Ok(())
}

#[test]
fn every_hostile_input_gets_its_exit_code_and_message_and_changes_nothing() {
    let text = std::fs::read_to_string(root().join("tests/corpus/cases.toml")).unwrap();
    let corpus: Corpus = toml::from_str(&text).unwrap();
    assert!(corpus.case.len() >= 60, "the corpus holds {} cases", corpus.case.len());
    let fixture = fixture(&corpus.case);
    let inputs = snapshot(fixture.dir.path());
    // Two at a time: the machine has two cores and most cases wait on Python starting.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failures = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| {
                loop {
                    let index = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    let Some(case) = corpus.case.get(index) else { break };
                    if let Err(failure) = run_case(case, &fixture) {
                        failures.lock().unwrap().push(failure);
                    }
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    assert!(failures.is_empty(), "{} of {} cases failed:\n\n{}", failures.len(), corpus.case.len(), failures.join("\n\n"));
    assert_eq!(snapshot(fixture.dir.path()), inputs, "a case changed the shared inputs");
}

#[test]
fn two_trainings_in_one_run_folder_do_not_both_run() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path();
    ok(&["collect", "--env", "CartPole-v1", "--steps", "600", "--kinds", "replay", "--seed", "3", "--out", "collected"], base);
    let settings = base.join("long.toml");
    std::fs::write(&settings, "[train]\nsteps = 4000\nlog_every = 100\neval_every = 4000\neval_episodes = 1\ncheckpoint_every = 4000\n").unwrap();
    let args = ["train", "--algo", "cql", "--dataset", "collected/replay", "--config", settings.to_str().unwrap(), "--out", "run"];
    let first = common::command().args(args).current_dir(base).spawn().unwrap();
    // Wait for the first to take the lock (its run.json appears after it).
    let started = std::time::Instant::now();
    while !base.join("run/run.json").is_file() {
        assert!(started.elapsed().as_secs() < 120, "the first training never started");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let second = common::command().args(args).current_dir(base).output().unwrap();
    let first = first.wait_with_output().unwrap();
    assert!(first.status.success());
    assert_eq!(second.status.code(), Some(1), "{}", String::from_utf8_lossy(&second.stderr));
    assert!(String::from_utf8_lossy(&second.stderr).contains("another exid process is working in this run folder"));
    let metrics = std::fs::read_to_string(base.join("run/metrics.csv")).unwrap();
    let steps: Vec<&str> = metrics.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    let unique: std::collections::BTreeSet<&&str> = steps.iter().collect();
    assert_eq!(steps.len(), unique.len(), "every metrics row once: {metrics}");
}

#[test]
fn a_panic_is_one_line_with_its_place_and_exit_70() {
    // `exid-core` has a hidden trigger for this test only: EXID_TEST_PANIC makes it panic at once.
    let core = Path::new(env!("CARGO_BIN_EXE_exid")).with_file_name("exid-core");
    let output = Command::new(core).args(["envs", "list"]).env("EXID_TEST_PANIC", "1").output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(70), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("exid: internal error: EXID_TEST_PANIC is set at ") && stderr.contains("main.rs:"), "{stderr}");
}

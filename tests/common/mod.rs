//! Helpers the tests share: running the `exid` binary and reading what it writes, and the
//! learner tester's config perturbations.
#![allow(dead_code)] // each test file uses its own share of them

pub mod tester;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use exid::envs::{ActionType, CollectDefaults, EnvSpec};

/// The `exid` binary as a user starts it (no LD_LIBRARY_PATH: the binary finds its libraries
/// itself), for a test to add arguments, environment and a working directory to.
pub fn command() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_exid"));
    command.env_remove("LD_LIBRARY_PATH");
    command
}

/// Wait (at most two minutes) until `file` exists, then SIGKILL `child`; whether it appeared.
pub fn kill_once_written(mut child: std::process::Child, file: &Path) -> bool {
    let started = std::time::Instant::now();
    while !file.exists() && started.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    file.exists()
}

/// `exid ARGS` as a user runs it.
pub fn exid(args: &[&str]) -> Output {
    command().args(args).output().unwrap()
}

/// `exid ARGS` in `cwd`, which must succeed; its stdout.
pub fn exid_ok(args: &[&str], cwd: &Path) -> String {
    let output = command().args(args).current_dir(cwd).output().unwrap();
    assert!(output.status.success(), "exid {}: {}", args.join(" "), text(&output.stderr));
    text(&output.stdout)
}

pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&read(path)).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A learner's config value changed so that it must matter within a short run (the learner
/// testers' "every config field changes something").
pub fn perturb(name: &str, value: &serde_json::Value) -> serde_json::Value {
    use serde_json::json;
    match (name, value) {
        ("hidden" | "vae_hidden" | "flow_hidden", _) => json!([16, 8]),
        ("target_every", _) => json!(1),
        ("dropout", _) => json!(0.1),
        ("threshold", _) => json!(0.9),
        ("form", v) => json!(if v == "paper" { "target" } else { "paper" }),
        ("filter", v) => json!(if v == "binary" { "exp" } else { "binary" }),
        // Discounts and probabilities stay in [0, 1], where settings must keep them.
        ("gamma", _) => json!(0.9),
        ("epsilon" | "tau" | "polyak" | "real_ratio", v) if v.is_f64() => json!(v.as_f64().unwrap() / 2.0),
        ("checks_per_unit", _) => json!(10),
        (_, serde_json::Value::Bool(b)) => json!(!b),
        (_, v) if v.as_u64() == Some(1) => json!(3),
        (_, v) if v.as_u64() == Some(2) => json!(1),
        (_, v) if v.is_u64() => json!(v.as_u64().unwrap() / 2 + 1),
        (_, v) if v.is_f64() => json!(v.as_f64().unwrap() * 4.0 + 0.05),
        (_, v) => panic!("no perturbation for {name} = {v}"),
    }
}

/// Every leaf of a config (nested tables too: continuous ExID's `base`, MOPO's base learners), as
/// (JSON pointer, value).
pub fn leaves(config: &serde_json::Value, at: &str) -> Vec<(String, serde_json::Value)> {
    match config {
        serde_json::Value::Object(fields) => fields.iter().flat_map(|(name, value)| leaves(value, &format!("{at}/{name}"))).collect(),
        leaf => vec![(at.to_string(), leaf.clone())],
    }
}

/// An environment that exists only inside a test (no adapter, rules or omission specs): the
/// names of its features and actions and its action type, for learners and rule files.
pub fn test_env(id: &str, features: Vec<String>, actions: Vec<String>, action_type: ActionType) -> EnvSpec {
    EnvSpec {
        id: id.into(),
        family: "test".into(),
        family_dir: PathBuf::new(),
        adapter: PathBuf::new(),
        factory: "make".into(),
        features,
        actions,
        action_type,
        config: serde_json::json!({}),
        rules: Vec::new(),
        omission: Vec::new(),
        map: None,
        check_steps: 0,
        collect: CollectDefaults::default(),
        description: String::new(),
        in_range: None,
        score: None,
    }
}

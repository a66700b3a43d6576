//! Helpers the end-to-end tests share: running the `exid` binary and reading what it writes.
#![allow(dead_code)] // each test file uses its own share of them

use std::path::Path;
use std::process::{Command, Output};

/// The `exid` binary as a user starts it (no LD_LIBRARY_PATH: the binary finds its libraries
/// itself), for a test to add arguments, environment and a working directory to.
pub fn command() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_exid"));
    command.env_remove("LD_LIBRARY_PATH");
    command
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

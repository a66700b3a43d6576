//! Helpers the end-to-end tests share: running the `exid` binary and reading what it writes.
#![allow(dead_code)] // each test file uses its own share of them

use std::path::Path;
use std::process::{Command, Output};

/// `exid ARGS` as a user runs it (no LD_LIBRARY_PATH: the binary finds its libraries itself).
pub fn exid(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_exid")).args(args).env_remove("LD_LIBRARY_PATH").output().unwrap()
}

/// `exid ARGS` in `cwd`, which must succeed; its stdout.
pub fn exid_ok(args: &[&str], cwd: &Path) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_exid")).args(args).current_dir(cwd).env_remove("LD_LIBRARY_PATH").output().unwrap();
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

//! Link wiring: the binary finds libtorch and libpython through its rpath, so it runs with no
//! LD_LIBRARY_PATH, and it knows the venv it was built against.
fn main() {
    let libtorch = std::env::var("DEP_TCH_LIBTORCH_LIB")
        .expect("torch-sys exports DEP_TCH_LIBTORCH_LIB to its direct dependents");
    println!("cargo:rustc-link-arg=-Wl,-rpath,{libtorch}");
    let python = pyo3_build_config::get();
    if let Some(lib_dir) = python.lib_dir() {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
    }
    println!("cargo:rerun-if-env-changed=EXID_VENV");
    println!("cargo:rustc-env=EXID_BUILD_COMMIT={}", build_commit());
    let venv = std::env::var("EXID_VENV").unwrap_or_default();
    println!("cargo:rustc-env=EXID_BUILD_VENV={venv}");
}

/// The commit this binary is built from, `+changes` when tracked files outside results/ differ
/// from it: what provenance records, whatever the checkout holds when the binary later runs (a
/// long sweep runs from a copy while the tree moves on). Rebuilt when HEAD, the index or a
/// source file changes.
fn build_commit() -> String {
    use std::process::Command;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the crate sits in the project folder").to_path_buf();
    let git = |args: &[&str]| Command::new("git").args(args).current_dir(&root).output().ok().filter(|o| o.status.success()).map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let reference = git(&["symbolic-ref", "-q", "HEAD"]);
        // Only files that exist: cargo reruns a script whose watched path is missing on every
        // build (a branch ref may live in packed-refs only).
        for watched in ["HEAD", "index", "packed-refs"].into_iter().map(str::to_string).chain(reference) {
            let path = format!("{dir}/{watched}");
            if std::path::Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
    println!("cargo:rerun-if-changed=src");
    println!("cargo:rerun-if-changed=build.rs");
    let Some(commit) = git(&["rev-parse", "--short=12", "HEAD"]) else { return "unknown".to_string() };
    // Outputs under results/ are what the commands write, not changes to what made them.
    match git(&["status", "--porcelain", "--untracked-files=no", "--", ".", ":!results"]) {
        Some(changes) if changes.is_empty() => commit,
        _ => format!("{commit}+changes"),
    }
}

//! Where exid finds its project files at run time: the virtual environment that holds the
//! simulators (and libtorch), and the `envs/` folder of environment families.
//! Both default to the checkout the binary was built from; `EXID_VENV` and `EXID_ENVS` override.

use std::path::PathBuf;

/// The project root the binary was built in (the workspace above `harness/`).
pub fn project_root() -> PathBuf {
    let harness = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    harness.parent().unwrap_or(harness).to_path_buf()
}

pub fn venv() -> PathBuf {
    match std::env::var_os("EXID_VENV") {
        Some(path) if !path.is_empty() => PathBuf::from(path),
        _ => PathBuf::from(env!("EXID_BUILD_VENV")),
    }
}

pub fn venv_site_packages() -> PathBuf {
    venv().join("lib/python3.11/site-packages")
}

pub fn envs_dir() -> PathBuf {
    match std::env::var_os("EXID_ENVS") {
        Some(path) if !path.is_empty() => PathBuf::from(path),
        _ => project_root().join("envs"),
    }
}

/// A path as a reader of this checkout wants it: relative to the project root when inside it.
pub fn shown(path: &std::path::Path) -> String {
    let root = project_root();
    path.strip_prefix(&root).unwrap_or(path).display().to_string()
}

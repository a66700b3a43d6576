//! `exid`: checks that the project's virtual environment (libtorch and the simulators) is there,
//! then runs `exid-core` beside it. `exid-core` links libtorch, so without this check a missing
//! venv would end in the dynamic loader's error instead of a hint to run scripts/setup.
//! Only the standard library here: this binary must start when libtorch is absent.

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::Command;

fn main() {
    let venv = match std::env::var_os("EXID_VENV") {
        Some(path) if !path.is_empty() => PathBuf::from(path),
        _ => PathBuf::from(env!("EXID_BUILD_VENV")),
    };
    let required = ["lib/python3.11/site-packages/torch/lib/libtorch_cpu.so", "bin/python"];
    if let Some(missing) = required.iter().map(|p| venv.join(p)).find(|p| !p.exists()) {
        eprintln!(
            "exid: the Python environment {} is missing or incomplete ({} not found); run scripts/setup",
            venv.display(),
            missing.display()
        );
        std::process::exit(2);
    }
    let core = match std::env::current_exe() {
        Ok(path) => path.with_file_name("exid-core"),
        Err(error) => {
            eprintln!("exid: cannot locate this executable: {error}");
            std::process::exit(1);
        }
    };
    let mut command = Command::new(&core);
    command.args(std::env::args_os().skip(1));
    // The rpath points at the venv of the build; a relocated venv is found through the loader path.
    if std::env::var_os("EXID_VENV").is_some() {
        let lib = venv.join("lib/python3.11/site-packages/torch/lib");
        let mut path = std::ffi::OsString::from(lib);
        if let Some(existing) = std::env::var_os("LD_LIBRARY_PATH") {
            path.push(":");
            path.push(existing);
        }
        command.env("LD_LIBRARY_PATH", path);
    }
    let error = command.exec();
    eprintln!("exid: cannot run {}: {error} (build it with `cargo build --release`)", core.display());
    std::process::exit(1);
}

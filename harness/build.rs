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
    let venv = std::env::var("EXID_VENV").unwrap_or_default();
    println!("cargo:rustc-env=EXID_BUILD_VENV={venv}");
}

//! The embedded CPython: started once per process, as if it were the project's venv interpreter,
//! and the one place where a Python exception becomes a Rust error.
//!
//! Why a hand-made initialisation: the interpreter must see the venv's site-packages and not the
//! base installation's (a stray numpy there would shadow the pinned one). CPython applies a venv
//! when its executable sits next to a `pyvenv.cfg`, so we start it with `program_name` set to the
//! venv's `bin/python`. Python installs no signal handlers: the Rust side owns SIGINT/SIGTERM.

use std::ffi::CString;
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow};
use pyo3::ffi;
use pyo3::prelude::*;
use pyo3::types::PyTracebackMethods;

use crate::paths;

const QUIET_KNOWN_WARNINGS: &std::ffi::CStr = c"
import warnings
warnings.filterwarnings('ignore', category=DeprecationWarning)
warnings.filterwarnings('ignore', message='pkg_resources is deprecated')
warnings.filterwarnings('ignore', category=UserWarning, module='minari')
";

static STARTED: OnceLock<Result<(), String>> = OnceLock::new();

/// Start the interpreter (once) and check that it runs inside the project venv.
pub fn start() -> Result<()> {
    STARTED.get_or_init(|| initialize().map_err(|error| format!("{error:#}"))).clone().map_err(|message| anyhow!(message))
}

fn initialize() -> Result<()> {
    let venv = paths::venv();
    let python = venv.join("bin/python");
    if !python.exists() || !paths::venv_site_packages().is_dir() {
        return Err(crate::input_error!(
            "the Python environment {} is missing or incomplete; run scripts/setup",
            venv.display()
        ));
    }
    // SAFETY: PyConfig is plain data initialised by CPython itself; this runs once, on one thread,
    // before anything else touches the interpreter.
    unsafe {
        if ffi::Py_IsInitialized() == 0 {
            let mut config = std::mem::MaybeUninit::<ffi::PyConfig>::uninit();
            ffi::PyConfig_InitPythonConfig(config.as_mut_ptr());
            let mut config = config.assume_init();
            config.install_signal_handlers = 0;
            config.user_site_directory = 0;
            let program = CString::new(python.to_string_lossy().as_bytes())?;
            let status = ffi::PyConfig_SetBytesString(&mut config, &mut config.program_name, program.as_ptr());
            if ffi::PyStatus_Exception(status) != 0 {
                ffi::PyConfig_Clear(&mut config);
                return Err(anyhow!("could not configure the embedded Python"));
            }
            let status = ffi::Py_InitializeFromConfig(&config);
            ffi::PyConfig_Clear(&mut config);
            if ffi::PyStatus_Exception(status) != 0 {
                return Err(anyhow!("the embedded Python failed to start (venv {})", venv.display()));
            }
            // Release the GIL taken by initialisation; every use goes through Python::attach.
            ffi::PyEval_SaveThread();
        }
    }
    Python::attach(|py| -> Result<()> {
        // Known, harmless warnings of pinned packages (Box2D and gym 0.9.4 at import, Minari's
        // requests for author metadata) would otherwise print on every run.
        py.run(QUIET_KNOWN_WARNINGS, None, None).map_err(|e| describe(py, &e)).context("configuring warnings")?;
        let sys = py.import("sys").map_err(|e| describe(py, &e)).context("importing sys")?;
        let prefix: String = sys.getattr("prefix")?.extract()?;
        let expected = std::fs::canonicalize(&venv).unwrap_or(venv.clone());
        let actual = std::fs::canonicalize(&prefix).unwrap_or_else(|_| prefix.clone().into());
        if actual != expected {
            return Err(anyhow!(
                "the embedded Python runs from {prefix}, not from the venv {}; rerun scripts/setup",
                venv.display()
            ));
        }
        Ok(())
    })
}

/// A Python exception, carried into Rust: its type name, message and formatted traceback.
#[derive(Debug, Clone)]
pub struct PyFailure {
    pub kind: String,
    pub message: String,
    pub traceback: String,
}

impl std::fmt::Display for PyFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.kind, self.message)
    }
}

impl std::error::Error for PyFailure {}

/// Turn a `PyErr` into a [`PyFailure`] (the traceback is kept for the debug log, not shown).
pub fn describe(py: Python<'_>, error: &PyErr) -> PyFailure {
    let kind = error.get_type(py).name().map(|n| n.to_string()).unwrap_or_else(|_| "Exception".into());
    let message = error.value(py).str().map(|s| s.to_string()).unwrap_or_default();
    let traceback = error.traceback(py).and_then(|tb| tb.format().ok()).unwrap_or_default();
    PyFailure { kind, message, traceback }
}

/// Versions of the Python packages a result depends on, for provenance records.
pub fn package_versions(packages: &[&str]) -> Result<Vec<(String, String)>> {
    start()?;
    Python::attach(|py| {
        let metadata = py.import("importlib.metadata").map_err(|e| describe(py, &e))?;
        let mut versions = vec![("python".to_string(), Python::version_str().split_whitespace().next().unwrap_or("").to_string())];
        for package in packages {
            let version = match metadata.call_method1("version", (*package,)) {
                Ok(v) => v.extract::<String>().unwrap_or_default(),
                Err(_) => "not installed".to_string(),
            };
            versions.push((package.to_string(), version));
        }
        Ok(versions)
    })
}

//! One numerical path on every x86-64 CPU with AVX2 and FMA (x86-64-v3: every server CPU since
//! about 2015), so that a seed fixes the bits and not only the distribution. Not yet achieved: a
//! real AMD EPYC (AVX2) and a real AVX-512 Xeon give different bits on this path, and even on the
//! scalar one, for a reason not yet found (qemu's emulated CPUs agree with neither; see the
//! README's Numerics section; `tests/golden.rs` watches it and runs the experiment). libtorch, MKL, oneDNN
//! and numpy each pick kernels by the instruction sets the CPU has, and kernels of different
//! vector widths sum in different orders: the same seed gave three different datasets on one
//! AVX-512 Xeon under three kernel choices. Before any of them starts, exid-core pins each:
//!
//! | library | control | pinned to |
//! |---|---|---|
//! | ATen (libtorch's elementwise and reduction kernels) | `ATEN_CPU_CAPABILITY` | `avx2` (never the AVX-512 kernels) |
//! | MKL (matrix products) | `MKL_CBWR` | `COMPATIBLE`, the only branch MKL promises to give the same results on Intel and other CPUs |
//! | oneDNN | `ONEDNN_MAX_CPU_ISA` | `AVX2` |
//! | numpy (the simulators) | `NPY_DISABLE_CPU_FEATURES` | its x86-64-v4 and AVX-512 kernels off |
//! | numpy's OpenBLAS (Sales Promotion's user model) | `OPENBLAS_CORETYPE` | `Haswell` (its AVX2 kernels) |
//!
//! Why AVX2 and not the baseline: ATen's baseline kernels are scalar and cost another 1.6× on a
//! training run (`results/bench.md`), and glibc's libm picks its FMA variants of exp, log, sin and
//! cos on every CPU that has FMA, so a CPU without it would differ in Python's own math anyway.
//! On such a CPU exid says so and runs natively. `EXID_NUMERICS=native` lets every library choose
//! (faster, reproducible on the same CPU only); every manifest and `run.json` records the path
//! that made it (`provenance.numerics`).

use serde::{Deserialize, Serialize};

/// The variable that chooses the path: `portable` (the default) or `native`.
pub const MODE_VARIABLE: &str = "EXID_NUMERICS";

/// The controls set on the portable path, in the order of the table above.
pub const PORTABLE: &[(&str, &str)] = &[
    ("ATEN_CPU_CAPABILITY", "avx2"),
    ("MKL_CBWR", "COMPATIBLE"),
    ("ONEDNN_MAX_CPU_ISA", "AVX2"),
    ("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR"),
    ("OPENBLAS_CORETYPE", "Haswell"),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    Portable,
    Native,
}

/// What a record says about the numerical path that made it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Numerics {
    pub mode: Mode,
    /// The controls as this process saw them (unset ones left out).
    pub controls: Vec<(String, String)>,
}

/// The mode `EXID_NUMERICS` asks for; anything but `portable` or `native` is an input error.
pub fn requested_mode() -> anyhow::Result<Mode> {
    match std::env::var(MODE_VARIABLE).ok().as_deref() {
        None | Some("") | Some("portable") => Ok(Mode::Portable),
        Some("native") => Ok(Mode::Native),
        Some(other) => Err(crate::input_error!("{MODE_VARIABLE}={other}: expected 'portable' (the default) or 'native'")),
    }
}

/// Sets the portable controls in this process's environment (they also reach every child: sweep
/// cells, Slurm tasks started from here). Call it first thing in `main`, before any thread starts
/// and before libtorch, MKL or Python computes anything: each reads its control once.
pub fn pin(mode: Mode) {
    if mode == Mode::Portable && !cpu_has_avx2_and_fma() {
        eprintln!("exid: note: this CPU lacks AVX2 or FMA, which the portable numerical path needs; running natively (results reproduce on this CPU only)");
        return;
    }
    if mode == Mode::Portable {
        for (name, value) in PORTABLE {
            // SAFETY: called at the top of main, while the process has one thread.
            unsafe { std::env::set_var(name, value) };
        }
    }
}

fn cpu_has_avx2_and_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The path this process runs on: portable only if every control holds its pinned value (a
/// library test that never called [`pin`] runs natively, and says so).
pub fn current() -> Numerics {
    let pinned = PORTABLE.iter().all(|(name, value)| std::env::var(name).is_ok_and(|v| v == *value));
    let mode = if pinned { Mode::Portable } else { Mode::Native };
    let controls = PORTABLE.iter().filter_map(|(name, _)| std::env::var(name).ok().map(|value| (name.to_string(), value))).collect();
    Numerics { mode, controls }
}

impl Numerics {
    /// One line for the head of a results file.
    pub fn describe(&self) -> String {
        match self.mode {
            Mode::Portable => "portable (kernels pinned: ATen avx2, MKL_CBWR=COMPATIBLE, oneDNN AVX2, numpy without AVX-512, OpenBLAS Haswell; on the AMD EPYC checked the golden test's reference bits, on the AVX-512 Xeon checked other bits: see the README's Numerics)".into(),
            Mode::Native => "native (kernels chosen by this CPU: reproducible on the same CPU only)".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn cargo_runs_the_tests_on_the_portable_path() {
        let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../.cargo/config.toml");
        let config: toml::Table = toml::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        let env = config["env"].as_table().expect("an [env] table");
        for (name, value) in super::PORTABLE {
            assert_eq!(env.get(*name).and_then(|v| v.as_str()), Some(*value), "{file}: [env] {name}");
        }
    }
}

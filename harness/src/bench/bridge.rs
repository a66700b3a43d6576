//! `exid bench bridge`: what the pyo3 bridge costs per environment step.
//!
//! The same seeded random-policy loop (reset with a seed, uniform random actions, reset at episode
//! end) runs from Rust through exid's bridge and in plain Python in the venv's interpreter (a child
//! process running `scripts/reference/bridge_reference.py` over the same adapter). The two alternate,
//! repeat by repeat, so drift on a shared machine hits both; overhead is paired per repeat.

use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use super::Summary;
use crate::envs::check::random_policy;
use crate::envs::{Env, EnvSpec, Registry};
use crate::printer::Printer;

#[derive(Debug, Clone)]
pub struct Settings {
    pub envs: Vec<String>,
    pub steps: usize,
    pub repeats: usize,
    pub seed: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct EnvResult {
    pub env: String,
    pub steps: usize,
    /// Microseconds per step, one value per repeat.
    pub rust_us_per_step: Vec<f64>,
    pub python_us_per_step: Vec<f64>,
    pub rust: Summary,
    pub python: Summary,
    /// Rust minus Python, paired by repeat (what the bridge adds to a step).
    pub overhead_us: Summary,
    /// Python steps/s over Rust steps/s, paired by repeat (1 = no cost).
    pub rust_over_python_speed: Summary,
}

pub fn run(registry: &Registry, settings: &Settings, printer: &Printer) -> Result<Vec<EnvResult>> {
    if settings.repeats == 0 || settings.steps == 0 {
        bail!(crate::error::InputError("--steps and --repeats must be at least 1".into()));
    }
    let mut results = Vec::new();
    for id in &settings.envs {
        let spec = registry.get(id)?;
        let (mut rust, mut python) = (Vec::new(), Vec::new());
        for repeat in 0..settings.repeats {
            let seed = settings.seed + repeat as u64;
            rust.push(rust_loop(spec, seed, settings.steps)?);
            python.push(python_loop(spec, seed, settings.steps)?);
            printer.note(format!(
                "{id} repeat {}/{}: rust {:.2} µs/step, python {:.2} µs/step",
                repeat + 1,
                settings.repeats,
                rust[repeat],
                python[repeat]
            ));
        }
        let overhead: Vec<f64> = rust.iter().zip(&python).map(|(r, p)| r - p).collect();
        let speed: Vec<f64> = rust.iter().zip(&python).map(|(r, p)| p / r).collect();
        results.push(EnvResult {
            env: id.clone(),
            steps: settings.steps,
            rust: Summary::of(&rust),
            python: Summary::of(&python),
            overhead_us: Summary::of(&overhead),
            rust_over_python_speed: Summary::of(&speed),
            rust_us_per_step: rust,
            python_us_per_step: python,
        });
    }
    Ok(results)
}

fn rust_loop(spec: &EnvSpec, seed: u64, steps: usize) -> Result<f64> {
    let mut env = Env::make(spec)?;
    let started = Instant::now();
    random_policy(&mut env, seed, steps, |_, _| {})?;
    Ok(started.elapsed().as_secs_f64() * 1e6 / steps as f64)
}

fn python_loop(spec: &EnvSpec, seed: u64, steps: usize) -> Result<f64> {
    let script = crate::paths::project_root().join("scripts/reference/bridge_reference.py");
    let python = crate::paths::venv().join("bin/python");
    let output = Command::new(&python)
        .args(["-W", "ignore"])
        .arg(&script)
        .arg("--adapter")
        .arg(&spec.adapter)
        .args(["--factory", &spec.factory, "--env", &spec.id, "--config", &spec.config.to_string()])
        .args(["--steps", &steps.to_string(), "--seed", &seed.to_string()])
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    if !output.status.success() {
        bail!("the Python reference loop failed for {}:\n{}", spec.id, String::from_utf8_lossy(&output.stderr));
    }
    let record: serde_json::Value = serde_json::from_slice(&output.stdout).context("reading the Python loop's result")?;
    let seconds = record["seconds"].as_f64().context("the Python loop printed no `seconds`")?;
    Ok(seconds * 1e6 / steps as f64)
}

/// The Markdown report: one row per environment, medians with min–max over repeats.
pub fn markdown(results: &[EnvResult], settings: &Settings, provenance: &crate::provenance::Provenance) -> String {
    let mut text = String::from("# Environment bridge: Rust (pyo3) versus plain Python\n\n");
    text.push_str(&table(results, settings));
    text.push_str("\n## Made by\n\n");
    text.push_str(&provenance.markdown());
    text
}

/// The explanation and the table, without heading or provenance (also a section of bench.md).
pub fn table(results: &[EnvResult], settings: &Settings) -> String {
    let mut text = format!(
        "The same seeded random-policy loop, {} steps per run, {} runs alternating Rust and Python; \
         medians with [min, max]. Overhead = Rust µs/step − Python µs/step, paired by run; \
         goal: at most 3 µs per step. The Python loop is the venv's interpreter running the same \
         adapter (`scripts/reference/bridge_reference.py`). A negative overhead means the Rust loop's \
         own work (drawing the action, branching on the episode end) costs less than Python's, \
         by more than the bridge adds.\n\n",
        settings.steps, settings.repeats
    );
    text.push_str("| env | Python µs/step | Rust µs/step | Rust steps/s | bridge overhead µs/step | Python time / Rust time | goal ≤ 3 µs |\n");
    text.push_str("|---|---|---|---|---|---|---|\n");
    for r in results {
        let verdict = if r.overhead_us.median <= 3.0 { "met" } else { "missed" };
        text.push_str(&format!(
            "| {} | {} | {} | {:.0} | {} | {} | {verdict} |\n",
            r.env,
            r.python.show(2),
            r.rust.show(2),
            1e6 / r.rust.median,
            r.overhead_us.show(2),
            r.rust_over_python_speed.show(3)
        ));
    }
    text
}

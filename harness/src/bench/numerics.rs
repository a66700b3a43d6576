//! `exid bench numerics`: what the portable numerical path (see `numerics`) costs beside the
//! libraries' own kernel choice, on the two workloads every suite is made of: a collection
//! (online DQN beside the simulator), a training run (CQL's updates and its evaluations) and a
//! teacher's distillation (larger batches, where the matrix products weigh more).
//!
//! Each repeat runs both workloads as child processes of this binary, once with
//! `EXID_NUMERICS=native` and once portable, alternating which goes first, so that drift on a
//! shared machine hits both; ratios are paired per repeat. The outputs' SHA-256 are compared too:
//! each path repeats its own bits, and the two paths' bits differ on this CPU when its native
//! kernels are not the pinned ones.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use super::Summary;
use crate::numerics::Mode;

#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    pub collect_steps: u64,
    pub train_steps: u64,
    pub repeats: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Workload {
    pub name: String,
    pub native_seconds: Vec<f64>,
    pub portable_seconds: Vec<f64>,
    pub native: Summary,
    pub portable: Summary,
    /// Portable seconds over native seconds, paired by repeat (1 = pinning costs nothing).
    pub portable_over_native: Summary,
    /// The output's SHA-256 under each path (the same in every repeat, or the run fails).
    pub native_sha256: String,
    pub portable_sha256: String,
}

fn timed(mode: Mode, args: &[&str], cwd: &Path) -> Result<f64> {
    let exe = std::env::current_exe().context("locating exid-core")?;
    let started = Instant::now();
    let mut command = Command::new(exe);
    command.args(args).arg("--quiet").current_dir(cwd).env(
        crate::numerics::MODE_VARIABLE,
        match mode {
            Mode::Native => "native",
            Mode::Portable => "portable",
        },
    );
    // The child pins its own controls; inherited ones would override its choice.
    for (name, _) in crate::numerics::PORTABLE {
        command.env_remove(name);
    }
    let output = command.output().context("starting a benchmark child")?;
    let seconds = started.elapsed().as_secs_f64();
    if !output.status.success() {
        bail!("exid {} ({mode:?}) failed: {}", args.join(" "), String::from_utf8_lossy(&output.stderr));
    }
    Ok(seconds)
}

pub fn run(settings: &Settings, scratch: &Path, printer: &crate::printer::Printer) -> Result<Vec<Workload>> {
    if settings.repeats == 0 || settings.collect_steps == 0 || settings.train_steps == 0 {
        bail!(crate::error::InputError("--repeats, --collect-steps and --train-steps must be at least 1".into()));
    }
    let config = scratch.join("train.toml");
    let every = settings.train_steps;
    std::fs::write(&config, format!("[train]\nsteps = {every}\nlog_every = {every}\neval_every = {every}\neval_episodes = 5\ncheckpoint_every = {every}\n"))?;
    let collect_steps = settings.collect_steps.to_string();
    let rules = crate::paths::envs_dir().join("classic/rules/cartpole-teacher.rules");
    let rules = rules.to_str().context("the rules path is not UTF-8")?;
    let mut workloads: Vec<Workload> = ["collect (online DQN + CartPole)", "train (CQL on its replay data, batch 32)", "teacher (20 epochs, batch 128)"]
        .iter()
        .map(|name| Workload {
            name: name.to_string(),
            native_seconds: Vec::new(),
            portable_seconds: Vec::new(),
            native: Summary { median: 0.0, min: 0.0, max: 0.0 },
            portable: Summary { median: 0.0, min: 0.0, max: 0.0 },
            portable_over_native: Summary { median: 0.0, min: 0.0, max: 0.0 },
            native_sha256: String::new(),
            portable_sha256: String::new(),
        })
        .collect();
    for repeat in 0..settings.repeats {
        let order = if repeat % 2 == 0 { [Mode::Native, Mode::Portable] } else { [Mode::Portable, Mode::Native] };
        for mode in order {
            let dir = scratch.join(format!("{mode:?}-{repeat}"));
            std::fs::create_dir_all(&dir)?;
            let collect = timed(mode, &["collect", "--env", "CartPole-v1", "--steps", &collect_steps, "--kinds", "replay", "--seed", "7", "--out", "data"], &dir)?;
            let train = timed(mode, &["train", "--algo", "cql", "--dataset", "data/replay", "--config", config.to_str().unwrap(), "--seed", "1", "--out", "run"], &dir)?;
            let teacher = timed(mode, &["teacher", "--rules", rules, "--dataset", "data/replay", "--epochs", "20", "--episodes", "0", "--out", "teacher"], &dir)?;
            let hashes = [
                crate::data::sha256_file(&dir.join("data/replay/transitions.npz"))?,
                crate::data::sha256_file(&dir.join("run/checkpoint/state.safetensors"))?,
                crate::data::sha256_file(&dir.join("teacher/teacher.safetensors"))?,
            ];
            for ((workload, seconds), hash) in workloads.iter_mut().zip([collect, train, teacher]).zip(hashes) {
                let (times, known) = match mode {
                    Mode::Native => (&mut workload.native_seconds, &mut workload.native_sha256),
                    Mode::Portable => (&mut workload.portable_seconds, &mut workload.portable_sha256),
                };
                times.push(seconds);
                if known.is_empty() {
                    *known = hash;
                } else if *known != hash {
                    bail!("{} under the {mode:?} path gave other bits in repeat {}: the path is not deterministic", workload.name, repeat + 1);
                }
            }
            std::fs::remove_dir_all(&dir)?; // the benchmark's own scratch copy
            printer.note(format!("repeat {}/{} {mode:?}: collect {collect:.2} s, train {train:.2} s, teacher {teacher:.2} s", repeat + 1, settings.repeats));
        }
    }
    for workload in &mut workloads {
        workload.native = Summary::of(&workload.native_seconds);
        workload.portable = Summary::of(&workload.portable_seconds);
        let ratios: Vec<f64> = workload.portable_seconds.iter().zip(&workload.native_seconds).map(|(p, n)| p / n).collect();
        workload.portable_over_native = Summary::of(&ratios);
    }
    Ok(workloads)
}

pub fn markdown(workloads: &[Workload], settings: &Settings, provenance: &crate::provenance::Provenance) -> String {
    let mut text = format!(
        "# Numerics: what the portable kernels cost\n\n\
         Wall seconds of three workloads as separate processes of exid, under the libraries' own kernel choice \
         (`EXID_NUMERICS=native`) and under the portable path that is exid's default (ATen's AVX2 kernels, \
         `MKL_CBWR=COMPATIBLE`, oneDNN up to AVX2, numpy without AVX-512): `exid collect --env CartPole-v1 \
         --steps {}` (a DQN trained online beside the simulator, one gradient step per environment step), \
         `exid train --algo cql` for {} steps on that data (3×256 networks, batch 32, one evaluation \
         of 5 episodes) and `exid teacher` on the same states (20 epochs of batch 128, a 3×256 network). Medians over {} repeats with [min, max]; the ratio is paired per repeat, the order \
         alternating. Each path gave the same output bits in every repeat.\n\n\
         | workload | native (s) | portable (s) | portable / native | native output | portable output |\n|---|---|---|---|---|---|\n",
        settings.collect_steps, settings.train_steps, settings.repeats
    );
    for w in workloads {
        text.push_str(&format!(
            "| {} | {} | {} | {} | `{}…` | `{}…` |\n",
            w.name,
            w.native.show(2),
            w.portable.show(2),
            w.portable_over_native.show(2),
            &w.native_sha256[..12],
            &w.portable_sha256[..12]
        ));
    }
    text.push_str("\nSeconds include starting the process (libtorch and Python, about a second). The cost is mostly MKL's \
        compatible branch for the matrix products (SSE2-level kernels instead of AVX2/AVX-512 ones); `EXID_NUMERICS=native` \
        buys the speed back where results need to reproduce on this CPU only.\n\n## Made by\n\n");
    text.push_str(&provenance.markdown());
    text
}

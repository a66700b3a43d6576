//! `exid bench reduce`: the time and memory of reducing a dataset (load with checksum
//! verification, predicate and fraction, write with checksums), side by side with numpy doing
//! the same work on the same file (`scripts/reference/reduce_reference.py`; it skips checksums and
//! manifests, and takes the spec's predicate as a single comparison).

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;

use super::Summary;
use crate::data::omission::OmissionSpec;
use crate::data::{Dataset, reduce};

#[derive(Debug, Clone, Serialize)]
pub struct ReduceBench {
    pub dataset: String,
    pub spec: String,
    pub transitions: usize,
    pub repeats: usize,
    pub array_bytes: u64,
    pub exid_seconds: Summary,
    pub exid_load_seconds: Summary,
    pub numpy_seconds: Summary,
    pub numpy_load_seconds: Summary,
    pub numpy_over_exid: Summary,
    /// Resident memory of this process before the first load and at its peak (VmHWM), bytes.
    pub rss_before: u64,
    pub rss_peak: u64,
}

fn memory(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find_map(|l| l.strip_prefix(field).map(|v| v.trim().trim_end_matches(" kB").trim().parse::<u64>().ok())).flatten())
        .map_or(0, |kib| kib * 1024)
}

pub fn run(dataset: &Path, spec: &OmissionSpec, repeats: usize, scratch: &Path) -> Result<ReduceBench> {
    let Some((text, _)) = &spec.keep else { bail!("the benchmark needs a spec with a `keep` predicate") };
    let words: Vec<&str> = text.split_whitespace().collect();
    let [feature, op, value] = words.as_slice() else { bail!("the numpy reference takes a single comparison (FEATURE OP VALUE), not '{text}'") };
    // Start what every reduction needs once per process (the interpreter, for provenance), so the
    // memory figure is the reduction's own.
    let _ = crate::provenance::Provenance::collect();
    let rss_before = memory("VmRSS:");
    let probe = Dataset::load(dataset)?;
    let column = probe.manifest.env.features.iter().position(|f| f == feature).context("the predicate's feature")?;
    let array_bytes = std::fs::metadata(dataset.join(crate::data::ARRAYS_FILE))?.len();
    drop(probe);
    let python = crate::paths::venv().join("bin/python");
    let script = crate::paths::project_root().join("scripts/reference/reduce_reference.py");
    let (mut exid, mut exid_load, mut numpy, mut numpy_load) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut transitions = 0;
    for repeat in 0..repeats {
        let started = Instant::now();
        let parent = Dataset::load(dataset)?;
        exid_load.push(started.elapsed().as_secs_f64());
        transitions = parent.transitions.len();
        reduce::reduce(&parent, spec, &scratch.join(format!("exid-{repeat}")))?;
        exid.push(started.elapsed().as_secs_f64());

        let output = Command::new(&python)
            .arg(&script)
            .arg("--npz")
            .arg(dataset.join(crate::data::ARRAYS_FILE))
            .args(["--column", &column.to_string(), "--op", op, "--value", value, "--fraction", &spec.fraction.to_string()])
            .arg("--out")
            .arg(scratch.join(format!("numpy-{repeat}.npz")))
            .output()?;
        if !output.status.success() {
            bail!("the numpy reference failed:\n{}", String::from_utf8_lossy(&output.stderr));
        }
        let record: serde_json::Value = serde_json::from_slice(&output.stdout)?;
        let phase = |name: &str| record[name].as_f64().unwrap_or(f64::NAN);
        numpy.push(phase("load") + phase("select") + phase("write"));
        numpy_load.push(phase("load"));
    }
    let ratio: Vec<f64> = numpy.iter().zip(&exid).map(|(n, e)| n / e).collect();
    Ok(ReduceBench {
        dataset: crate::paths::shown(dataset),
        spec: crate::paths::shown(&spec.path),
        transitions,
        repeats,
        array_bytes,
        exid_seconds: Summary::of(&exid),
        exid_load_seconds: Summary::of(&exid_load),
        numpy_seconds: Summary::of(&numpy),
        numpy_load_seconds: Summary::of(&numpy_load),
        numpy_over_exid: Summary::of(&ratio),
        rss_before,
        rss_peak: memory("VmHWM:"),
    })
}

pub fn markdown(b: &ReduceBench, provenance: &crate::provenance::Provenance) -> String {
    let mib = |bytes: u64| bytes as f64 / (1024.0 * 1024.0);
    format!(
        "# Reducing a dataset: time and memory\n\n\
         `exid reduce` on `{}` ({} transitions, {:.1} MiB of arrays) with `{}`: load and verify SHA-256, \
         evaluate the predicate on a tensor, draw the fraction, compute the metrics, write with checksums. \
         Beside it, numpy does the load, selection and save alone on the same file (no checksums, manifest \
         or metrics). Medians over {} runs with [min, max]. Goal: well under a second, memory about the size \
         of the arrays.\n\n\
         | | exid (all) | of which load + verify | numpy (load, select, save) | of which load |\n|---|---|---|---|---|\n\
         | seconds | {} | {} | {} | {} |\n\n\
         numpy time / exid time: {}. Resident memory: {:.0} MiB before the first load, {:.0} MiB at the peak \
         (the peak includes libtorch and the Python interpreter; the growth, {:.0} MiB, is what reduction used).\n\n## Made by\n\n{}",
        b.dataset,
        b.transitions,
        mib(b.array_bytes),
        b.spec,
        b.repeats,
        b.exid_seconds.show(3),
        b.exid_load_seconds.show(3),
        b.numpy_seconds.show(3),
        b.numpy_load_seconds.show(3),
        b.numpy_over_exid.show(2),
        mib(b.rss_before),
        mib(b.rss_peak),
        mib(b.rss_peak.saturating_sub(b.rss_before)),
        provenance.markdown()
    )
}

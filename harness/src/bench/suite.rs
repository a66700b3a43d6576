//! The wall time and peak memory of a reproduction suite from an empty folder, with its seeds
//! packed (`--pack auto`, the default) and one cell per process (`--pack off`): `exid reproduce
//! --suite NAME` run as a child of this process into a scratch folder per side, one after the
//! other. Packing changes no result, so the two reports' tables must be identical; the benchmark
//! says whether they are.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct SuiteTiming {
    pub suite: String,
    /// `auto` or `off`, as `exid reproduce --pack`.
    pub pack: String,
    pub jobs: usize,
    pub seconds: f64,
    /// The largest resident set of any one process of the suite (the pool or a cell), MiB.
    pub peak_process_mib: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SuiteComparison {
    pub off: SuiteTiming,
    pub packed: SuiteTiming,
    /// Whether the two runs' report.csv (every group's statistics) are byte-identical.
    pub same_tables: bool,
}

/// One run of `exid reproduce --suite SUITE --pack PACK` into `scratch` (empty).
pub fn run(suite: &str, pack: &str, jobs: usize, scratch: &Path) -> Result<SuiteTiming> {
    let exe = std::env::current_exe().context("locating the exid binary")?;
    let started = Instant::now();
    let child = Command::new(&exe)
        .args(["-q", "reproduce", "--suite", suite, "--pack", pack, "--jobs", &jobs.to_string()])
        .arg("--work")
        .arg(scratch.join("work"))
        .arg("--out")
        .arg(scratch.join("results"))
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    // wait4 rather than Child::wait: its resource usage carries the largest resident set among
    // the child and every descendant it waited for (Linux's ru_maxrss of a reaped child).
    let mut status = 0;
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = child.id() as libc::pid_t;
    let reaped = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let seconds = started.elapsed().as_secs_f64();
    if reaped != pid {
        bail!("waiting for the suite: {}", std::io::Error::last_os_error());
    }
    if !libc::WIFEXITED(status) || libc::WEXITSTATUS(status) != 0 {
        bail!("`exid reproduce --suite {suite} --pack {pack}` failed (status {status}); its output is above");
    }
    Ok(SuiteTiming { suite: suite.to_string(), pack: pack.to_string(), jobs, seconds, peak_process_mib: usage.ru_maxrss as f64 / 1024.0 })
}

/// The suite with `--pack off`, then packed, each from an empty folder of its own under `scratch`.
pub fn compare(suite: &str, jobs: usize, scratch: &Path) -> Result<SuiteComparison> {
    let sides = [("off", scratch.join("off")), ("auto", scratch.join("packed"))];
    let mut timings = Vec::new();
    for (pack, folder) in &sides {
        std::fs::create_dir_all(folder).with_context(|| format!("creating {}", folder.display()))?;
        timings.push(run(suite, pack, jobs, folder)?);
    }
    let table = |folder: &Path| {
        let path = folder.join("results/report.csv");
        std::fs::read(&path).with_context(|| format!("reading {}", path.display()))
    };
    let same_tables = table(&sides[0].1)? == table(&sides[1].1)?;
    let packed = timings.pop().expect("two sides");
    let off = timings.pop().expect("two sides");
    Ok(SuiteComparison { off, packed, same_tables })
}

pub fn markdown(comparison: &SuiteComparison) -> String {
    let SuiteComparison { off, packed, same_tables } = comparison;
    let line = |timing: &SuiteTiming, what: &str| {
        format!(
            "| {what} | {:.1} | {:.0} |\n",
            timing.seconds / 60.0,
            timing.peak_process_mib
        )
    };
    format!(
        "`exid reproduce --suite {}` from an empty folder (collection, reduction, teachers, every cell and \
         the report), {} cells or packs at a time, first with one cell per process, then packed, in \
         the same run:\n\n| packing | minutes | largest process, MiB resident |\n|---|---|---|\n{}{}\n\
         Speed-up packed, the wall time with `--pack off` ÷ packed: **{:.2}×** (goal ≥ 2: {}). The two reports' tables \
         (report.csv) are {}.\n",
        off.suite,
        off.jobs,
        line(off, "`--pack off` (one seed per process)"),
        line(packed, "`--pack auto` (the seeds of a group in one process)"),
        off.seconds / packed.seconds,
        if off.seconds / packed.seconds >= 2.0 { "met" } else { "missed" },
        if *same_tables { "byte-identical" } else { "**different** (packing should change no result: a bug)" },
    )
}

//! The wall time and peak memory of a reproduction suite from an empty folder: `exid reproduce
//! --suite NAME` run as a child of this process into a scratch folder.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct SuiteTiming {
    pub suite: String,
    pub jobs: usize,
    pub seconds: f64,
    /// The largest resident set of any one process of the suite (the pool or a cell), MiB.
    pub peak_process_mib: f64,
}

pub fn run(suite: &str, jobs: usize, scratch: &Path) -> Result<SuiteTiming> {
    let exe = std::env::current_exe().context("locating the exid binary")?;
    let started = Instant::now();
    let child = Command::new(&exe)
        .args(["-q", "reproduce", "--suite", suite, "--jobs", &jobs.to_string()])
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
        bail!("`exid reproduce --suite {suite}` failed (status {status}); its output is above");
    }
    Ok(SuiteTiming { suite: suite.to_string(), jobs, seconds, peak_process_mib: usage.ru_maxrss as f64 / 1024.0 })
}

pub fn markdown(timing: &SuiteTiming) -> String {
    format!(
        "`exid reproduce --suite {}` from an empty folder (collection, reduction, teachers, every cell \
         and the report), {} cells at a time: **{:.1} min**; the largest process peaked at {:.0} MiB \
         resident.\n",
        timing.suite,
        timing.jobs,
        timing.seconds / 60.0,
        timing.peak_process_mib
    )
}

//! Slurm job arrays: a sweep's unfinished cells as one array task per pack (the seeds of a cell
//! whose learner stacks, `super::packs`; any other cell alone), every task running
//! `exid sweep SPEC --out DIR --cells KEYS` into the shared folder exactly as the local pool does,
//! so `exid report DIR` works unchanged and local and cluster runs mix freely.
//!
//! Two scripts go to DIR/slurm/STAMP/: `prepare.sbatch` (one task per environment: datasets and
//! teachers, built under the same locks as locally) and `cells.sbatch` (the cells; submitted to
//! start after the preparation succeeds). Near its time limit a task receives SIGUSR1 (asked for
//! with `--signal`), passes it to exid, which checkpoints at its next safe point and exits 75; the
//! task then requeues itself and resumes from the checkpoint. A later resubmission of the sweep
//! leaves finished cells out, so it also finishes only what is left.
//!
//! A job array's task indices stay below the cluster's `MaxArraySize` (1001 by default; the paper
//! suite has 1,485 cells), so the cells go in as consecutive arrays of at most that many tasks,
//! each reading its keys from its own offset into `cells.txt`. With `--max-parallel` each array
//! starts after the previous one ended, so the limit holds for the whole sweep.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

use super::{Cell, Layout};

/// `exid sweep --launcher slurm` options, each written as an `#SBATCH` line.
#[derive(Debug, Clone, Default)]
pub struct Options {
    pub partition: Option<String>,
    /// Per task, in Slurm's format (`MM`, `HH:MM:SS`, `D-HH`).
    pub time: Option<String>,
    pub cpus_per_task: u32,
    /// Per task, in Slurm's format (`4G`).
    pub mem: Option<String>,
    /// At most this many tasks at once (`--array=…%K`).
    pub max_parallel: Option<usize>,
    /// Seconds before the time limit at which a task is asked to checkpoint.
    pub signal_before: u32,
}

pub struct Scripts {
    pub folder: PathBuf,
    pub prepare: PathBuf,
    pub cells: PathBuf,
    /// Array tasks (packs), and the cells they run.
    pub tasks: usize,
    pub cell_count: usize,
    pub envs: usize,
    /// The job arrays the cells go in as: (first line of `cells.txt`, counting from 0; tasks).
    pub arrays: Vec<(usize, usize)>,
    max_parallel: Option<usize>,
}

/// Slurm's default `MaxArraySize`.
pub const DEFAULT_MAX_ARRAY_SIZE: usize = 1001;

/// The cluster's `MaxArraySize` (`scontrol show config`); Slurm's default where it cannot be read.
pub fn max_array_size() -> usize {
    let Ok(output) = Command::new("scontrol").args(["show", "config"]).output() else {
        return DEFAULT_MAX_ARRAY_SIZE;
    };
    String::from_utf8_lossy(&output.stdout)
        .lines()
        .find_map(|line| {
            let (name, value) = line.split_once('=')?;
            (name.trim() == "MaxArraySize").then(|| value.trim().parse().ok()).flatten()
        })
        .filter(|&size: &usize| size > 0)
        .unwrap_or(DEFAULT_MAX_ARRAY_SIZE)
}

/// Consecutive arrays of at most `max_array_size` tasks covering `tasks` cells.
pub fn split_arrays(tasks: usize, max_array_size: usize) -> Vec<(usize, usize)> {
    let size = max_array_size.max(1);
    (0..tasks).step_by(size).map(|start| (start, size.min(tasks - start))).collect()
}

impl Scripts {
    /// `--array` for the array of `tasks` tasks.
    fn array_spec(&self, tasks: usize) -> String {
        match self.max_parallel {
            Some(k) => format!("0-{}%{}", tasks - 1, k.max(1)),
            None => format!("0-{}", tasks - 1),
        }
    }

    /// Whether each array waits for the one before it (with `--max-parallel`, so that the throttle
    /// holds for the whole sweep).
    pub fn chained(&self) -> bool {
        self.max_parallel.is_some() && self.arrays.len() > 1
    }

    /// sbatch's arguments for array `index` (after `first`, the job it waits for, and when
    /// chained after `previous`, the array before it).
    fn array_args(&self, index: usize, first: &str, previous: Option<&str>) -> Vec<String> {
        let (offset, tasks) = self.arrays[index];
        let mut after = format!("afterok:{first}");
        if let Some(previous) = previous.filter(|_| self.chained()) {
            after.push_str(&format!(",afterany:{previous}"));
        }
        vec![format!("--array={}", self.array_spec(tasks)), format!("--export=ALL,EXID_CELL_OFFSET={offset}"), format!("--dependency={after}"), "--kill-on-invalid-dep=yes".to_string()]
    }

    /// The shell commands that submit both scripts by hand.
    pub fn submit_commands(&self) -> String {
        let mut lines = vec![format!("prepare=$(sbatch --parsable {})", self.prepare.display())];
        for index in 0..self.arrays.len() {
            let previous = index.checked_sub(1).map(|p| format!("$cells{p}"));
            let args = self.array_args(index, "$prepare", previous.as_deref());
            lines.push(format!("cells{index}=$(sbatch --parsable {} {})", args.join(" "), self.cells.display()));
        }
        lines.join(" && ")
    }
}

fn quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

fn exid_binary() -> Result<PathBuf> {
    let core = std::env::current_exe().context("finding the exid executable")?;
    // The launcher beside exid-core checks the virtual environment first; prefer it.
    let launcher = core.with_file_name("exid");
    Ok(if launcher.is_file() { launcher } else { core })
}

fn header(name: &str, array: &str, options: &Options, output: &Path) -> String {
    let mut lines = vec![
        "#!/bin/bash".to_string(),
        format!("#SBATCH --job-name={name}"),
        format!("#SBATCH --array={array}"),
        format!("#SBATCH --cpus-per-task={}", options.cpus_per_task.max(1)),
        format!("#SBATCH --output={}", output.display()),
        "#SBATCH --open-mode=append".to_string(),
    ];
    if let Some(partition) = &options.partition {
        lines.push(format!("#SBATCH --partition={partition}"));
    }
    if let Some(time) = &options.time {
        lines.push(format!("#SBATCH --time={time}"));
    }
    if let Some(mem) = &options.mem {
        lines.push(format!("#SBATCH --mem={mem}"));
    }
    lines.join("\n") + "\n"
}

/// Write the two scripts for the cells of `to_run` (indices into `cells`; one task per pack of
/// them, see `super::packs`) and the environments they need under DIR/slurm/.
pub fn write(layout: &Layout, spec: &Path, only: &[String], cells: &[Cell], to_run: &[usize], pack: super::PackSize, options: &Options) -> Result<Scripts> {
    if to_run.is_empty() {
        bail!("every selected cell is done; nothing to submit");
    }
    let pending: Vec<&Cell> = to_run.iter().map(|&index| &cells[index]).collect();
    let packs = super::packs(cells, to_run, pack);
    let stamp = crate::provenance::now_utc().replace([':', '-'], "");
    let folder = layout.root.join("slurm").join(&stamp);
    std::fs::create_dir_all(&folder).with_context(|| format!("creating {}", folder.display()))?;
    let mut envs: Vec<&str> = pending.iter().map(|c| c.env.as_str()).collect();
    envs.sort();
    envs.dedup();
    // One line per task: the keys of its pack.
    let keys: String = packs.iter().map(|members| members.iter().map(|&index| cells[index].key.as_str()).collect::<Vec<_>>().join(",") + "\n").collect();
    crate::fsio::write_atomic(&folder.join("cells.txt"), keys.as_bytes())?;
    crate::fsio::write_atomic(&folder.join("envs.txt"), envs.iter().map(|e| format!("{e}\n")).collect::<String>().as_bytes())?;
    let exid = quote(&exid_binary()?.display().to_string());
    let (spec, dir, list) = (quote(&spec.display().to_string()), quote(&layout.root.display().to_string()), quote(&folder.display().to_string()));
    let only_args: String = only.iter().map(|o| format!(" --only {}", quote(o))).collect();
    let intro = |what: &str| {
        format!(
            "# {what}\n# Written by `{}`.\n# Submit with `sbatch` (see README, \"Clusters\"); every #SBATCH line can be overridden on sbatch's command line.\n",
            crate::provenance::Provenance::command()
        )
    };

    let prepare = folder.join("prepare.sbatch");
    let prepare_text = format!(
        "{}{}set -euo pipefail\nENV=$(sed -n \"$((SLURM_ARRAY_TASK_ID + 1))p\" {list}/envs.txt)\necho \"== exid: preparing $ENV (task ${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}} on $(hostname)) ==\"\nexec {exid} --threads \"${{SLURM_CPUS_PER_TASK:-1}}\" sweep {spec} --out {dir}{only_args} --prepare \"$ENV\"\n",
        header("exid-prepare", &format!("0-{}", envs.len() - 1), options, &folder.join("prepare-%A_%a.out")),
        intro("exid: datasets, teachers and dynamics models of the sweep's environments, one task each (built once, under locks)."),
    );
    crate::fsio::write_atomic(&prepare, prepare_text.as_bytes())?;

    let arrays = split_arrays(packs.len(), max_array_size());
    let scripts = Scripts { folder: folder.clone(), prepare, cells: folder.join("cells.sbatch"), tasks: packs.len(), cell_count: pending.len(), envs: envs.len(), arrays, max_parallel: options.max_parallel };
    // The script's own --array covers the first array; `submit` names each array's range and offset.
    let array = scripts.array_spec(scripts.arrays[0].1);
    let cells_text = format!(
        "{}#SBATCH --signal=B:USR1@{}\n#SBATCH --requeue\n{}set -uo pipefail\nKEYS=$(sed -n \"$((${{EXID_CELL_OFFSET:-0}} + SLURM_ARRAY_TASK_ID + 1))p\" {list}/cells.txt)\nKEY=${{KEYS%%,*}}\n\
# A pack's output goes to its first cell's log, as the local pool puts it; the others name it.\n\
for OTHER in $(echo \"$KEYS\" | tr ',' ' '); do\n    mkdir -p {dir}/cells/\"$OTHER\"\n    [ \"$OTHER\" = \"$KEY\" ] || echo \"== exid: trained in a pack of seeds (task ${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}); its output is in {dir}/cells/$KEY/log.txt ==\" >> {dir}/cells/\"$OTHER\"/log.txt\ndone\n\
echo \"== exid: cells $KEYS (task ${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}, job $SLURM_JOB_ID, on $(hostname)) ==\"\n\
{exid} --quiet --threads \"${{SLURM_CPUS_PER_TASK:-1}}\" sweep {spec} --out {dir} --cells \"$KEYS\" >> {dir}/cells/\"$KEY\"/log.txt 2>&1 &\nchild=$!\n\
# Slurm's pre-timeout SIGUSR1 reaches this shell only (B:); pass it on so that exid checkpoints.\n\
asked=0\ntrap 'asked=1; kill -USR1 \"$child\" 2>/dev/null' USR1\nstatus=0\nwait \"$child\" || status=$?\n\
# A trapped signal ends `wait` early: wait for exid itself to finish its checkpoint.\n\
while kill -0 \"$child\" 2>/dev/null; do status=0; wait \"$child\" || status=$?; done\n\
# Requeue after the pre-timeout signal only: a cancelled task (SIGTERM) stays cancelled, and a\n# later resubmission resumes it.\nif [ \"$status\" -eq 75 ] && [ \"$asked\" -eq 1 ]; then\n    echo \"exid checkpointed on a signal; requeueing $SLURM_JOB_ID to resume\"\n    scontrol requeue \"$SLURM_JOB_ID\"\n    exit 0\nfi\nexit \"$status\"\n",
        header("exid-cells", &array, options, &folder.join("cells-%A_%a.out")),
        options.signal_before,
        intro("exid: one task per pack of unfinished cells of the sweep (the seeds of a cell that stack, or one cell); each runs `exid sweep SPEC --out DIR --cells KEYS`."),
    );
    crate::fsio::write_atomic(&scripts.cells, cells_text.as_bytes())?;
    Ok(scripts)
}

fn sbatch(args: &[&str], script: &Path) -> Result<String> {
    let output = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .map_err(|e| crate::input_error!("cannot run sbatch ({e}); is Slurm installed and on PATH?"))?;
    if !output.status.success() {
        bail!("sbatch {} failed: {}", script.display(), String::from_utf8_lossy(&output.stderr).trim());
    }
    // --parsable prints "jobid" or "jobid;cluster".
    let text = String::from_utf8_lossy(&output.stdout);
    Ok(text.trim().split(';').next().unwrap_or_default().to_string())
}

/// Submit the preparation, then the cells' arrays to start once it succeeded; the preparation's
/// job id and the arrays'.
pub fn submit(scripts: &Scripts) -> Result<(String, Vec<String>)> {
    let prepare = sbatch(&[], &scripts.prepare)?;
    let mut arrays: Vec<String> = Vec::new();
    for index in 0..scripts.arrays.len() {
        let args = scripts.array_args(index, &prepare, arrays.last().map(String::as_str));
        arrays.push(sbatch(&args.iter().map(String::as_str).collect::<Vec<_>>(), &scripts.cells)?);
    }
    Ok((prepare, arrays))
}

#[cfg(test)]
mod tests {
    use super::split_arrays;

    #[test]
    fn cells_split_into_arrays_below_the_max_array_size() {
        assert_eq!(split_arrays(1485, 1001), vec![(0, 1001), (1001, 484)]);
        assert_eq!(split_arrays(1001, 1001), vec![(0, 1001)]);
        assert_eq!(split_arrays(6, 4), vec![(0, 4), (4, 2)]);
        assert_eq!(split_arrays(3, 0), vec![(0, 1), (1, 1), (2, 1)], "a size of 0 is read as 1");
    }
}

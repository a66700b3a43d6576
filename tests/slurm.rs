//! A real single-node Slurm (Debian's slurm-wlm and munge, installed by scripts/test): the tiny
//! sweep as a job array reports exactly as the same sweep run locally; a task told to stop
//! before its time limit checkpoints and requeues itself; a resubmission runs only what is left.
//! The cluster's MaxArraySize is 4, so the six cells go in as two job arrays.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn run(program: &str, args: &[&str], conf: &Path) -> Output {
    Command::new(program).args(args).env("SLURM_CONF", conf).env_remove("LD_LIBRARY_PATH").output().unwrap_or_else(|e| panic!("{program}: {e}"))
}

fn exid(args: &[&str], conf: &Path) -> Output {
    run(env!("CARGO_BIN_EXE_exid"), args, conf)
}

/// slurmctld and slurmd (and munged, unless one runs already) for one test; stopped on drop.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
    munged_started: bool,
}

impl Cluster {
    fn start() -> Cluster {
        for tool in ["slurmctld", "slurmd", "munged", "sbatch"] {
            assert!(
                Command::new("sh").args(["-c", &format!("command -v {tool}")]).output().unwrap().status.success(),
                "{tool} is missing: scripts/test installs Debian's slurm-wlm and munge (apt-get install -y slurm-wlm munge)"
            );
        }
        let dir = tempfile::tempdir().unwrap();
        let munge_works = || Command::new("sh").args(["-c", "munge -n | unmunge"]).output().is_ok_and(|o| o.status.success());
        let munged_started = !munge_works();
        if munged_started {
            // Its socket folder (systemd's tmpfiles makes it on a booted system).
            std::fs::create_dir_all("/run/munge").unwrap();
            let status = Command::new("munged").arg("--force").stderr(std::process::Stdio::null()).status().unwrap();
            assert!(status.success(), "munged did not start");
            let started = Instant::now();
            while !munge_works() {
                assert!(started.elapsed() < Duration::from_secs(10), "munge does not answer");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        let host = text(&Command::new("hostname").arg("-s").output().unwrap().stdout).trim().to_string();
        let cpus = std::thread::available_parallelism().unwrap().get();
        let mem_kib: u64 = std::fs::read_to_string("/proc/meminfo").unwrap().lines().find_map(|l| l.strip_prefix("MemTotal:")).unwrap().split_whitespace().next().unwrap().parse().unwrap();
        let d = dir.path().display();
        let conf = dir.path().join("slurm.conf");
        std::fs::create_dir_all(dir.path().join("state")).unwrap();
        std::fs::create_dir_all(dir.path().join("spool")).unwrap();
        std::fs::write(
            &conf,
            format!(
                "ClusterName=exidtest\nSlurmctldHost={host}\nAuthType=auth/munge\nSlurmUser=root\nSlurmdUser=root\nSlurmctldPort=6817\nSlurmdPort=6818\n\
                 StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\nSlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
                 SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\nProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
                 SelectType=select/cons_tres\nSelectTypeParameters=CR_Core\nSchedulerType=sched/backfill\nReturnToService=2\nMaxArraySize=4\n\
                 NodeName={host} CPUs={cpus} RealMemory={}\nPartitionName=local Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
                mem_kib * 9 / 10 / 1024
            ),
        )
        .unwrap();
        let cluster = Cluster { dir, conf, munged_started };
        for daemon in ["slurmctld", "slurmd"] {
            let output = run(daemon, &["-f", cluster.conf.to_str().unwrap()], &cluster.conf);
            assert!(output.status.success(), "{daemon}: {}", text(&output.stderr));
        }
        let started = Instant::now();
        loop {
            let state = text(&run("sinfo", &["-h", "-o", "%t"], &cluster.conf).stdout);
            if state.trim() == "idle" {
                break;
            }
            assert!(started.elapsed() < Duration::from_secs(60), "the node did not become idle: '{state}'\n{}", cluster.logs());
            std::thread::sleep(Duration::from_millis(500));
        }
        cluster
    }

    fn logs(&self) -> String {
        ["slurmctld.log", "slurmd.log"].iter().map(|f| std::fs::read_to_string(self.dir.path().join(f)).unwrap_or_default()).collect::<Vec<_>>().join("\n")
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for pid_file in ["slurmd.pid", "slurmctld.pid"] {
            if let Ok(pid) = std::fs::read_to_string(self.dir.path().join(pid_file)) {
                let _ = Command::new("kill").arg(pid.trim()).status();
            }
        }
        if self.munged_started {
            let _ = Command::new("sh").args(["-c", "kill $(cat /run/munge/munged.pid 2>/dev/null) 2>/dev/null"]).status();
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

const CELLS: usize = 6;

fn spec() -> String {
    root().join("tests/sweeps/tiny.toml").display().to_string()
}

fn status(dir: &Path, conf: &Path) -> String {
    text(&exid(&["sweep", &spec(), "--out", dir.to_str().unwrap(), "--status"], conf).stdout)
}

fn done_count(dir: &Path, conf: &Path) -> usize {
    let line = status(dir, conf);
    line.split("cells: ").nth(1).and_then(|rest| rest.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0)
}

/// Submit the sweep's unfinished cells; the job ids of the cells' arrays and how many cells they
/// hold (in fewer tasks: the seeds of a cell whose learner stacks share one).
fn submit(dir: &Path, conf: &Path) -> (Vec<String>, usize) {
    let output = exid(&["sweep", &spec(), "--out", dir.to_str().unwrap(), "--launcher", "slurm", "--time", "10", "--max-parallel", "2", "--submit"], conf);
    let stdout = text(&output.stdout);
    assert!(output.status.success(), "{stdout}{}", text(&output.stderr));
    let ids = stdout.split("cells job array").nth(1).and_then(|rest| rest.split(" (after").next()).unwrap();
    let jobs: Vec<String> = ids.trim_start_matches('s').split(',').map(|id| id.trim().to_string()).collect();
    let cells: usize = stdout.split_whitespace().next().unwrap().parse().unwrap();
    let tasks: usize = stdout.split(" tasks").next().and_then(|head| head.rsplit('(').next()).and_then(|n| n.parse().ok()).unwrap();
    assert!(tasks <= cells, "{stdout}");
    assert_eq!(jobs.len(), tasks.div_ceil(4), "arrays of at most MaxArraySize = 4 tasks: {stdout}");
    (jobs, cells)
}

fn wait_until(what: &str, cluster: &Cluster, limit: Duration, mut done: impl FnMut() -> bool) {
    let started = Instant::now();
    while !done() {
        assert!(started.elapsed() < limit, "timed out waiting for {what}\nqueue:\n{}\n{}", text(&run("squeue", &[], &cluster.conf).stdout), cluster.logs());
        std::thread::sleep(Duration::from_millis(500));
    }
}

fn queue_empty(conf: &Path) -> bool {
    text(&run("squeue", &["-h"], conf).stdout).trim().is_empty()
}

fn report(dir: &Path, conf: &Path) -> serde_json::Value {
    let out = dir.with_extension("report");
    let output = exid(&["report", dir.to_str().unwrap(), "--out", out.to_str().unwrap()], conf);
    assert!(output.status.success(), "{}", text(&output.stderr));
    serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()["report"].clone()
}

fn slurm_outputs(dir: &Path) -> String {
    let mut all = String::new();
    for stamp in std::fs::read_dir(dir.join("slurm")).unwrap() {
        for file in std::fs::read_dir(stamp.unwrap().path()).unwrap() {
            let path = file.unwrap().path();
            if path.extension().is_some_and(|e| e == "out") {
                all.push_str(&std::fs::read_to_string(&path).unwrap());
            }
        }
    }
    all
}

#[test]
fn a_sweep_runs_as_a_slurm_job_array_checkpoints_on_the_pre_timeout_signal_and_resumes() {
    let cluster = Cluster::start();
    let conf = cluster.conf.clone();
    let work = tempfile::tempdir().unwrap();
    let local = work.path().join("local");
    // Unpacked locally; the cluster's tasks pack CQL's two seeds and BC's: the same report.
    let output = exid(&["sweep", &spec(), "--out", local.to_str().unwrap(), "--jobs", "2", "--pack", "off"], &conf);
    assert!(output.status.success(), "{}", text(&output.stderr));
    let expected = report(&local, &conf);

    // 1. The whole sweep as a job array equals the local run.
    let cluster_dir = work.path().join("cluster");
    let (_, cells) = submit(&cluster_dir, &conf);
    assert_eq!(cells, CELLS);
    wait_until("the job array", &cluster, Duration::from_secs(300), || done_count(&cluster_dir, &conf) == CELLS && queue_empty(&conf));
    assert_eq!(report(&cluster_dir, &conf), expected, "the cluster's report differs from the local one");
    let resubmit = exid(&["sweep", &spec(), "--out", cluster_dir.to_str().unwrap(), "--launcher", "slurm"], &conf);
    assert!(!resubmit.status.success() && text(&resubmit.stderr).contains("nothing to submit"), "{}", text(&resubmit.stderr));

    // 2. The pre-timeout signal (what `--signal=B:USR1@…` delivers) makes running tasks
    //    checkpoint and requeue; then the array is cancelled and the sweep resubmitted.
    let dir = work.path().join("interrupted");
    let (jobs, _) = submit(&dir, &conf);
    wait_until("a cell in training", &cluster, Duration::from_secs(180), || {
        std::fs::read_dir(dir.join("cells")).map(|cells| cells.filter_map(|c| c.ok()).any(|c| c.path().join("run/checkpoint").is_dir() && !c.path().join("run/final.json").exists())).unwrap_or(false)
    });
    // Tasks in a state transition refuse signals for a moment ("try again later"): repeat the
    // warning (exid takes a repeated SIGUSR1 as the same request) until one task has acted on it.
    wait_until("a task to checkpoint and requeue", &cluster, Duration::from_secs(120), || {
        // The first array holds the running tasks (the next waits for it to end).
        run("scancel", &["--signal=USR1", "--batch", &jobs[0]], &conf);
        std::thread::sleep(Duration::from_secs(2));
        slurm_outputs(&dir).contains("requeueing")
    });
    // Requeueing tasks refuse changes for a moment ("try again later").
    wait_until("scancel to be accepted", &cluster, Duration::from_secs(60), || {
        // The later arrays first: each waits for the one before it to end.
        let cancel = run("scancel", &jobs.iter().rev().map(String::as_str).collect::<Vec<_>>(), &conf);
        cancel.status.success() && !text(&cancel.stderr).contains("error")
    });
    wait_until("the queue to empty", &cluster, Duration::from_secs(60), || queue_empty(&conf));
    let finished = done_count(&dir, &conf);
    assert!(finished < CELLS, "the sweep finished before it could be interrupted: {}\n{}", status(&dir, &conf), slurm_outputs(&dir));
    let (_, cells) = submit(&dir, &conf);
    assert_eq!(cells, CELLS - finished, "the resubmission must hold only the unfinished cells");
    wait_until("the resubmitted array", &cluster, Duration::from_secs(300), || done_count(&dir, &conf) == CELLS && queue_empty(&conf));
    assert_eq!(report(&dir, &conf), expected, "the interrupted and resubmitted sweep's report differs from the local one");
}

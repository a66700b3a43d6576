//! What made a result: the command line, exid's version and commit, package versions, the machine.
//! Every file under `results/` and every dataset or run folder carries one of these.

use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct Provenance {
    pub command: String,
    pub exid_version: String,
    /// The commit the binary was built from (`+changes`: with uncommitted changes outside results/).
    pub git_commit: String,
    pub machine: Machine,
    pub packages: Vec<(String, String)>,
    /// The numerical path (see `numerics`): which kernels the libraries were pinned to.
    pub numerics: crate::numerics::Numerics,
}

#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    pub memory_gib: f64,
    pub os: String,
}

/// The Python packages whose versions every record lists (`torch` is the wheel that carries the
/// libtorch exid links).
pub const SIMULATOR_PACKAGES: &[&str] =
    &["numpy", "gymnasium", "Box2D", "minigrid", "highway-env", "simglucose", "torch"];

impl Provenance {
    pub fn collect() -> Provenance {
        let packages = crate::python::package_versions(SIMULATOR_PACKAGES).unwrap_or_default();
        Provenance {
            command: command_line(),
            exid_version: env!("CARGO_PKG_VERSION").to_string(),
            git_commit: env!("EXID_BUILD_COMMIT").to_string(),
            machine: Machine::describe(),
            packages,
            numerics: crate::numerics::current(),
        }
    }

    /// The command line of this process, as `exid …`.
    pub fn command() -> String {
        command_line()
    }

    /// A Markdown block for the head of a results file.
    pub fn markdown(&self) -> String {
        let packages: Vec<String> = self.packages.iter().map(|(name, version)| format!("{name} {version}")).collect();
        format!(
            "- command: `{}`\n- exid {} (commit {})\n- machine: {}, {} cores, {:.0} GiB, {}\n- packages: {}\n- numerics: {}\n",
            self.command,
            self.exid_version,
            self.git_commit,
            self.machine.cpu,
            self.machine.cores,
            self.machine.memory_gib,
            self.machine.os,
            packages.join(", "),
            self.numerics.describe()
        )
    }
}

impl Machine {
    pub fn describe() -> Machine {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu = cpuinfo
            .lines()
            .find_map(|line| line.strip_prefix("model name").and_then(|rest| rest.split(':').nth(1)))
            .map(|name| name.trim().to_string())
            .unwrap_or_else(|| "unknown CPU".to_string());
        let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
        let memory_kib: f64 = meminfo
            .lines()
            .find_map(|line| line.strip_prefix("MemTotal:"))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|kib| kib.parse().ok())
            .unwrap_or(0.0);
        let os = std::fs::read_to_string("/etc/os-release")
            .ok()
            .and_then(|text| text.lines().find_map(|l| l.strip_prefix("PRETTY_NAME=").map(|v| v.trim_matches('"').to_string())))
            .unwrap_or_else(|| std::env::consts::OS.to_string());
        Machine {
            cpu,
            cores: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            memory_gib: memory_kib / (1024.0 * 1024.0),
            os,
        }
    }
}

fn command_line() -> String {
    let mut words: Vec<String> = std::env::args().collect();
    if let Some(first) = words.first_mut() {
        *first = "exid".to_string();
    }
    words.join(" ")
}

/// The current time in UTC, RFC 3339 to the second (for log headers).
pub fn now_utc() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()
}

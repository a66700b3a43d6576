//! The one owner of terminal output: results on stdout, progress and notes on stderr,
//! filtered by `--quiet` / `--verbose`.

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Verbosity {
    Quiet,
    Normal,
    Verbose,
}

#[derive(Debug, Clone, Copy)]
pub struct Printer {
    pub verbosity: Verbosity,
}

impl Printer {
    pub fn new(quiet: bool, verbose: bool) -> Printer {
        let verbosity = match (quiet, verbose) {
            (true, _) => Verbosity::Quiet,
            (false, true) => Verbosity::Verbose,
            (false, false) => Verbosity::Normal,
        };
        Printer { verbosity }
    }

    /// A result line: always printed (on stdout, so it can be piped).
    pub fn result(&self, line: impl std::fmt::Display) {
        use std::io::Write;
        if let Err(error) = writeln!(std::io::stdout().lock(), "{line}") {
            // A closed pipe (`exid envs list | head`) is the reader's choice, not a failure.
            if error.kind() == std::io::ErrorKind::BrokenPipe {
                std::process::exit(0);
            }
            eprintln!("exid: writing to stdout failed: {error}");
            std::process::exit(crate::error::EXIT_FAILURE);
        }
    }

    /// A progress or status note (stderr), hidden by --quiet.
    pub fn note(&self, line: impl std::fmt::Display) {
        if self.verbosity >= Verbosity::Normal {
            eprintln!("{line}");
        }
    }

    /// A progress bar with ETA on stderr (hidden by --quiet and when stderr is not a terminal).
    pub fn progress(&self, total: u64, label: &str) -> indicatif::ProgressBar {
        if self.verbosity == Verbosity::Quiet {
            return indicatif::ProgressBar::hidden();
        }
        let bar = indicatif::ProgressBar::new(total);
        let style = indicatif::ProgressStyle::with_template("{prefix:>24} [{bar:30}] {pos}/{len} {per_sec} eta {eta}")
            .expect("a valid template")
            .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(label.to_string());
        bar
    }

    /// Detail for --verbose only (stderr).
    pub fn detail(&self, line: impl std::fmt::Display) {
        if self.verbosity >= Verbosity::Verbose {
            eprintln!("{line}");
        }
    }
}

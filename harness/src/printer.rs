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

    /// Detail for --verbose only (stderr).
    pub fn detail(&self, line: impl std::fmt::Display) {
        if self.verbosity >= Verbosity::Verbose {
            eprintln!("{line}");
        }
    }
}

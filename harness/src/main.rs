//! `exid-core`: the exid program itself, started by the `exid` launcher (which first checks
//! that the virtual environment holding libtorch and the simulators exists).

use clap::Parser;

fn main() {
    exid::nets::keep_freed_memory();
    let cli = exid::cli::Cli::parse();
    if let Err(error) = exid::cli::run(cli) {
        eprintln!("exid: {error:#}");
        std::process::exit(exid::error::exit_code(&error));
    }
}

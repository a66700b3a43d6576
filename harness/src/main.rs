//! `exid-core`: the exid program itself, started by the `exid` launcher (which first checks
//! that the virtual environment holding libtorch and the simulators exists).

use clap::Parser;

/// A panic is a bug in exid, not the user's mistake: one line with its place, and this code.
const EXIT_INTERNAL: i32 = 70;

fn main() {
    // First, while this is the only thread and before libtorch, MKL or Python computes anything.
    let mode = exid::numerics::requested_mode();
    exid::numerics::pin(*mode.as_ref().unwrap_or(&exid::numerics::Mode::Portable));
    std::panic::set_hook(Box::new(|info| {
        let message = info.payload().downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| info.payload().downcast_ref::<String>().cloned()).unwrap_or_default();
        let place = info.location().map(|l| format!(" at {}:{}", l.file(), l.line())).unwrap_or_default();
        let first_line = message.lines().find(|l| !l.trim().is_empty()).unwrap_or("a panic").trim();
        eprintln!("exid: internal error: {first_line}{place} (a bug in exid; please report it with the command)");
    }));
    exid::nets::keep_freed_memory();
    let cli = match exid::cli::Cli::try_parse() {
        Ok(cli) => cli,
        Err(error) => {
            use clap::error::ErrorKind;
            if matches!(error.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand) {
                error.exit();
            }
            let rendered = error.render().to_string();
            let text = rendered.strip_prefix("error: ").unwrap_or(&rendered);
            eprint!("exid: {text}");
            std::process::exit(exid::error::EXIT_INPUT);
        }
    };
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        // tests/corpus.rs checks the panic hook through this; nothing else sets it.
        if std::env::var_os("EXID_TEST_PANIC").is_some() {
            panic!("EXID_TEST_PANIC is set");
        }
        mode.and_then(|_| exid::cli::run(cli))
    }));
    match outcome {
        Ok(Ok(())) => {}
        Ok(Err(error)) => {
            eprintln!("exid: {}", exid::error::render(&error));
            std::process::exit(exid::error::exit_code(&error));
        }
        Err(_) => std::process::exit(EXIT_INTERNAL),
    }
}

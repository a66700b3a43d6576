//! Error kinds that decide the exit code. Everything else travels as `anyhow::Error` with context.
//!
//! Exit codes (documented in the README and in `exid --help`):
//! - 0: success;
//! - 1: the run failed (an environment raised, a check found a difference, I/O failed);
//! - 2: the input is invalid (usage, an unknown name, a malformed file); nothing was written;
//! - 70: an internal error, a bug (`main`'s panic hook);
//! - 75: stopped by a signal after writing a checkpoint; the same command resumes.

/// Invalid user input: an unknown name, a malformed file, a value out of range.
/// The message names what was given, where, and what was expected.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

/// Shorthand for returning an [`InputError`] from a function that returns `anyhow::Result`.
#[macro_export]
macro_rules! input_error {
    ($($arg:tt)*) => {
        anyhow::Error::new($crate::error::InputError(format!($($arg)*)))
    };
}

pub const EXIT_FAILURE: i32 = 1;
pub const EXIT_INPUT: i32 = 2;

/// The exit code for an error chain: 2 when any link is an [`InputError`], 75 for a checkpointed
/// stop, else 1.
pub fn exit_code(error: &anyhow::Error) -> i32 {
    if error.chain().any(|cause| cause.is::<InputError>()) {
        EXIT_INPUT
    } else if error.chain().any(|cause| cause.is::<crate::interrupt::Interrupted>()) {
        crate::interrupt::EXIT_INTERRUPTED
    } else {
        EXIT_FAILURE
    }
}

/// An error chain as one line for the user: each cause once (libraries repeat their inner
/// error in their own message), OS errors in words without "(os error N)", and a Rust debug
/// rendering of an I/O error (`Os { code: 28, kind: StorageFull, message: "…" }`) as its message.
pub fn render(error: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in error.chain() {
        let text = plain(&cause.to_string());
        if text.is_empty() || parts.iter().any(|part| part.contains(&text)) {
            continue;
        }
        parts.push(text);
    }
    parts.join(": ")
}

fn plain(text: &str) -> String {
    let mut text = text.to_string();
    if let (Some(start), Some(at)) = (text.find("IoError(Os {").or_else(|| text.find("Os {")), text.find("message: \"")) {
        let message_start = at + "message: \"".len();
        let message = text[message_start..].split('"').next().unwrap_or("").to_string();
        text = format!("{}{message}", &text[..start]);
    }
    while let Some(at) = text.find(" (os error ") {
        let end = text[at..].find(')').map_or(text.len(), |e| at + e + 1);
        text.replace_range(at..end, "");
    }
    text.trim().to_string()
}

/// "did you mean" for an unknown name: the closest known names by Jaro-Winkler similarity.
pub fn suggestions<'a>(given: &str, known: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
    let given = given.to_lowercase();
    let mut scored: Vec<(f64, &str)> = known
        .into_iter()
        .map(|name| (strsim::jaro_winkler(&given, &name.to_lowercase()), name))
        .filter(|(score, _)| *score > 0.8)
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    scored.into_iter().take(3).map(|(_, name)| name).collect()
}

/// "unknown X 'y'; did you mean 'z'? known: a, b, c"
pub fn unknown_name<'a>(what: &str, given: &str, known: impl IntoIterator<Item = &'a str> + Clone) -> InputError {
    let close = suggestions(given, known.clone());
    let hint = match close.as_slice() {
        [] => String::new(),
        names => format!("; did you mean {}?", names.iter().map(|n| format!("'{n}'")).collect::<Vec<_>>().join(" or ")),
    };
    let all: Vec<&str> = known.into_iter().collect();
    InputError(format!("unknown {what} '{given}'{hint} (known: {})", all.join(", ")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_name_suggests_the_closest_and_lists_all() {
        let error = unknown_name("environment", "CartPol-v1", ["CartPole-v1", "MountainCar-v0"]);
        let text = error.to_string();
        assert!(text.contains("did you mean 'CartPole-v1'?"), "{text}");
        assert!(text.contains("known: CartPole-v1, MountainCar-v0"), "{text}");
        let far = unknown_name("environment", "NoSuch-v0", ["CartPole-v1"]).to_string();
        assert!(!far.contains("did you mean"), "{far}");
    }

    #[test]
    fn rendered_chains_say_each_cause_once_and_in_words() {
        let io = std::io::Error::from_raw_os_error(28);
        let error = anyhow::Error::new(io).context(format!("error writing npy file: I/O error: {}", std::io::Error::from_raw_os_error(28))).context("writing data/transitions.npz");
        assert_eq!(render(&error), "writing data/transitions.npz: error writing npy file: I/O error: No space left on device");
        let debug = anyhow::anyhow!("safetensors error a/state.safetensors: IoError(Os {{ code: 28, kind: StorageFull, message: \"No space left on device\" }})");
        assert_eq!(render(&debug), "safetensors error a/state.safetensors: No space left on device");
    }

    #[test]
    fn input_errors_anywhere_in_the_chain_exit_with_2() {
        let error = input_error!("bad field").context("reading settings.toml");
        assert_eq!(exit_code(&error), EXIT_INPUT);
        assert_eq!(exit_code(&anyhow::anyhow!("io failed")), EXIT_FAILURE);
    }
}

//! Graceful stops: SIGINT and SIGTERM (Ctrl-C, `kill`, a scheduler's pre-timeout signal) set a
//! flag that long loops poll at their next safe point (a logged step or an episode's end), where
//! they checkpoint and return [`Interrupted`]. A second SIGINT or SIGTERM while the first is
//! pending ends the process at once, as users expect from a second Ctrl-C; SIGUSR1 (a
//! scheduler's warning, which may come more than once) only ever asks.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// A run stopped on request after writing its checkpoint; rerunning it resumes.
#[derive(Debug, thiserror::Error)]
#[error("interrupted: {0}")]
pub struct Interrupted(pub String);

/// Exit code of a process that stopped on a signal after checkpointing (EX_TEMPFAIL: try again).
pub const EXIT_INTERRUPTED: i32 = 75;

/// Signals that request a graceful stop; Slurm's `--signal` sends SIGUSR1 unless told otherwise.
pub const SIGNALS: [i32; 3] = [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGUSR1];

fn flag() -> &'static Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        for signal in SIGNALS {
            // Order matters: the conditional shutdown sees the flag as it was before this signal.
            if signal != signal_hook::consts::SIGUSR1 {
                let _ = signal_hook::flag::register_conditional_shutdown(signal, 130, Arc::clone(&flag));
            }
            let _ = signal_hook::flag::register(signal, Arc::clone(&flag));
        }
        flag
    })
}

/// Start listening for stop signals (idempotent).
pub fn install() {
    flag();
}

/// Whether a stop was requested since `install`.
pub fn requested() -> bool {
    flag().load(Ordering::Relaxed)
}

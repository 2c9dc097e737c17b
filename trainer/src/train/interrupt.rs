//! Ctrl-C (SIGINT) and SIGTERM during training: the first one asks the
//! loop to stop at its next safe point (between batches, or after an
//! epoch's files are written), which discards the unfinished epoch and
//! leaves the run as its last complete epoch wrote it, resumable with
//! `--resume`; a second one ends the process at once (exit 130), since
//! every file of a run is replaced atomically.
//!
//! Only a binary installs the handler ([`install`]); a library caller that
//! does not is never interrupted this way.

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

fn flag() -> &'static Arc<AtomicBool> {
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Routes SIGINT and SIGTERM to the stop request (once per process;
/// later calls do nothing). A signal that arrives while a stop is already
/// requested terminates the process with status 130.
pub fn install() -> std::io::Result<()> {
    static DONE: OnceLock<()> = OnceLock::new();
    if DONE.get().is_some() {
        return Ok(());
    }
    #[cfg(unix)]
    {
        use signal_hook::consts::{SIGINT, SIGTERM};
        for sig in [SIGINT, SIGTERM] {
            // Registered first, so that it sees the flag as it was before
            // this signal set it.
            signal_hook::flag::register_conditional_shutdown(sig, 130, Arc::clone(flag()))?;
            signal_hook::flag::register(sig, Arc::clone(flag()))?;
        }
    }
    let _ = DONE.set(());
    Ok(())
}

/// Whether a stop was requested.
pub fn requested() -> bool {
    flag().load(Ordering::SeqCst)
}

/// Asks the loop to stop, as a signal would (tests, embedding callers).
pub fn request() {
    flag().store(true, Ordering::SeqCst);
}

/// Withdraws a request (before starting another run in the same process).
pub fn clear() {
    flag().store(false, Ordering::SeqCst);
}

//! SIGINT/SIGTERM observation, latched.
//!
//! iceoryx2's signal handler (`iceoryx2_bb_posix::signal::SignalHandler`) is
//! installed lazily, on the first query, and `termination_requested()`
//! *consumes* the recorded signal: whoever asks first sees it, everyone after
//! sees `false`. This module asks on behalf of the whole process and latches
//! the answer, so every part of the process agrees that shutdown was requested.

use iceoryx2_bb_posix::signal::SignalHandler;
use std::sync::atomic::{AtomicBool, Ordering};

static SHUTDOWN: AtomicBool = AtomicBool::new(false);

/// True once SIGINT or SIGTERM was received by this process.
///
/// The first call installs iceoryx2's signal handlers ([`crate::Transport::new`]
/// does that), after which SIGINT/SIGTERM no longer kill the process but are
/// recorded; the answer stays `true` from then on.
pub fn shutdown_requested() -> bool {
    if SignalHandler::termination_requested() {
        latch();
    }
    latched()
}

/// Records that a termination request was seen (e.g. reported by a WaitSet).
pub(crate) fn latch() {
    SHUTDOWN.store(true, Ordering::SeqCst);
}

/// The latched state, without querying (and consuming) the signal handler.
pub(crate) fn latched() -> bool {
    SHUTDOWN.load(Ordering::SeqCst)
}

//! SIGINT/SIGTERM/SIGHUP observation, latched.
//!
//! iceoryx2's signal handler (`iceoryx2_bb_posix::signal::SignalHandler`) is
//! installed lazily, on the first query, and `termination_requested()`
//! *consumes* the recorded signal: whoever asks first sees it, everyone after
//! sees `false`. This module asks on behalf of the whole process and latches
//! the answer, so every part of the process agrees that shutdown was requested.
//!
//! iceoryx2 treats only SIGINT and SIGTERM as termination requests; a SIGHUP
//! (the terminal closed) would kill the process by default, without its
//! `Drop`s: no closed recording, no released shared memory. [`install`] puts
//! a thin handler in front of iceoryx2's: it records which signal came first
//! ([`termination_signal`], for the exit code 128 + n) and hands SIGINT and
//! SIGTERM on unchanged, SIGHUP as a SIGTERM. So a hang-up stops every
//! process exactly as a SIGTERM does.

use iceoryx2_bb_posix::signal::SignalHandler;
use nix::sys::signal::{sigaction, SaFlags, SigAction, SigHandler, SigSet, Signal};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Once, OnceLock};

static SHUTDOWN: AtomicBool = AtomicBool::new(false);
/// The first termination signal received (0: none).
static FIRST_SIGNAL: AtomicI32 = AtomicI32::new(0);
/// iceoryx2's handlers of SIGINT and SIGTERM (`OnceLock::get` is one atomic
/// load: usable in a signal handler).
static NEXT_INT: OnceLock<extern "C" fn(libc::c_int)> = OnceLock::new();
static NEXT_TERM: OnceLock<extern "C" fn(libc::c_int)> = OnceLock::new();

/// True once SIGINT, SIGTERM or SIGHUP was received by this process.
///
/// The first call installs iceoryx2's signal handlers and this module's in
/// front of them ([`crate::Transport::new`] does that), after which those
/// signals no longer kill the process but are recorded; the answer stays
/// `true` from then on.
pub fn shutdown_requested() -> bool {
    if SignalHandler::termination_requested() {
        latch();
    }
    install();
    latched()
}

/// The first of SIGINT (2), SIGTERM (15) and SIGHUP (1) this process
/// received, once [`shutdown_requested`] has installed the handlers; a
/// process stopped by it exits with 128 + that number.
pub fn termination_signal() -> Option<i32> {
    match FIRST_SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        n => Some(n),
    }
}

/// The exit code of a process stopped by a termination signal: 128 + its
/// number (130 SIGINT, 143 SIGTERM, 129 SIGHUP), as a shell reports it; 130
/// when the stop was asked for otherwise.
pub fn signal_exit_code() -> u8 {
    u8::try_from(128 + termination_signal().unwrap_or(libc::SIGINT)).unwrap_or(130)
}

/// Records that a termination request was seen (e.g. reported by a WaitSet).
pub(crate) fn latch() {
    SHUTDOWN.store(true, Ordering::SeqCst);
}

/// The latched state, without querying (and consuming) the signal handler.
pub(crate) fn latched() -> bool {
    SHUTDOWN.load(Ordering::SeqCst)
}

/// Puts [`on_signal`] in front of iceoryx2's SIGINT and SIGTERM handlers and
/// on SIGHUP, once (after iceoryx2 installed its own: `termination_requested`
/// above does).
fn install() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let ours = SigAction::new(
            SigHandler::Handler(on_signal),
            SaFlags::empty(),
            SigSet::empty(),
        );
        for (signal, next) in [
            (Signal::SIGINT, Some(&NEXT_INT)),
            (Signal::SIGTERM, Some(&NEXT_TERM)),
            (Signal::SIGHUP, None),
        ] {
            // SAFETY: `on_signal` only touches atomics and calls
            // async-signal-safe code (iceoryx2's handler).
            #[allow(unsafe_code)]
            let previous = unsafe { sigaction(signal, &ours) };
            match (previous, next) {
                (Ok(previous), Some(next)) => {
                    if let SigHandler::Handler(f) = previous.handler() {
                        let _ = next.set(f);
                    }
                }
                (Ok(_), None) => {}
                (Err(e), _) => {
                    tracing::warn!(%signal, error = %e, "cannot install the termination handler")
                }
            }
        }
    });
}

/// Records the first termination signal and hands it to iceoryx2's handler
/// (SIGHUP as SIGTERM).
extern "C" fn on_signal(signal: libc::c_int) {
    let _ = FIRST_SIGNAL.compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst);
    let (next, as_signal) = match signal {
        libc::SIGINT => (NEXT_INT.get(), libc::SIGINT),
        _ => (NEXT_TERM.get(), libc::SIGTERM),
    };
    match next {
        Some(next) => next(as_signal),
        // Not reached (installed after iceoryx2's handlers): still latched.
        None => latch(),
    }
}

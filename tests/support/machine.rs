//! Who has the machine's cores while a test runs.
//!
//! A lockstep run takes every cycle it can get; a real-time run needs its
//! processes to wake within their control period. On 2 cores a real-time run
//! beside a lockstep run of the same test binary misses its deadlines (seen
//! in CI: a 1 kHz run beside lockstep launches lost ~75 % of every period's
//! set points and never finished an iteration). So a real-time test takes the
//! machine alone and lockstep tests share it among themselves.

use std::sync::{RwLock, RwLockReadGuard, RwLockWriteGuard};

static MACHINE: RwLock<()> = RwLock::new(());

/// Held by a test that runs processes in real time: no other test of this
/// binary that holds [`lockstep`] or [`real_time`] runs meanwhile.
pub fn real_time() -> RwLockWriteGuard<'static, ()> {
    MACHINE.write().unwrap_or_else(|e| e.into_inner())
}

/// Held by a test that runs processes in lockstep (as fast as the machine
/// allows): it runs beside other lockstep tests, never beside a real-time one.
pub fn lockstep() -> RwLockReadGuard<'static, ()> {
    MACHINE.read().unwrap_or_else(|e| e.into_inner())
}

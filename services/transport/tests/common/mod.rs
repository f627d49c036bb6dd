//! Helpers shared by the integration tests.

use std::sync::atomic::{AtomicUsize, Ordering};

/// A service prefix no other test (in this or another test process) uses.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    format!("qilc-test-{}-{n}/{test}", std::process::id())
}

//! Processes seen through /proc, signals, and bounded polling.

use nix::sys::signal::Signal;
use nix::unistd::Pid;
use std::time::{Duration, Instant};

/// Calls `f` every `every` until it returns `Some`, at most `limit`; `None` on timeout.
pub fn poll_until<T>(
    limit: Duration,
    every: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> Option<T> {
    let end = Instant::now() + limit;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(every);
    }
}

/// Sends `sig` to process `pid`.
pub fn signal(pid: u32, sig: Signal) {
    nix::sys::signal::kill(Pid::from_raw(pid as i32), sig)
        .unwrap_or_else(|e| panic!("{sig} to {pid}: {e}"));
}

/// Pids of the processes, other than this test, whose command line mentions
/// `needle` (the run's prefix). A zombie has an empty command line: it is gone.
pub fn pids_with(needle: &str) -> Vec<u32> {
    let mut out = Vec::new();
    for pid in all_pids() {
        if let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                out.push(pid);
            }
        }
    }
    out
}

/// The processes of the run `prefix` other than its launcher `launcher`.
pub fn children_of_run(prefix: &str, launcher: u32) -> Vec<u32> {
    pids_with(prefix)
        .into_iter()
        .filter(|&p| p != launcher)
        .collect()
}

/// The process whose command line mentions `needle` and whose name (`comm`) is `name`.
pub fn pid_named(needle: &str, name: &str) -> Option<u32> {
    pids_with(needle).into_iter().find(|p| {
        std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == name)
    })
}

/// Waits until no process mentions `needle`, at most `limit`; returns those left.
pub fn wait_no_processes(needle: &str, limit: Duration) -> Vec<u32> {
    poll_until(limit, Duration::from_millis(20), || {
        pids_with(needle).is_empty().then_some(())
    })
    .map_or_else(|| pids_with(needle), |()| Vec::new())
}

/// Whether `pid` is a live process (a zombie, dead but not reaped, is not).
pub fn alive(pid: u32) -> bool {
    stat(pid).is_some_and(|(state, _)| state != 'Z')
}

/// Live (non-zombie) members of process group `pgid`.
pub fn group_members(pgid: u32) -> Vec<u32> {
    all_pids()
        .filter(|&p| stat(p).is_some_and(|(state, pgrp)| state != 'Z' && pgrp == pgid))
        .collect()
}

/// Every live descendant of `pid` (children, their children, …), found by
/// their parent pids: processes that left `pid`'s group (the launcher starts
/// each service in a group of its own) are still its descendants.
pub fn descendants(pid: u32) -> Vec<u32> {
    let parents: Vec<(u32, u32)> = all_pids()
        .filter_map(|p| parent(p).map(|pp| (p, pp)))
        .collect();
    let mut found = vec![pid];
    let mut i = 0;
    while i < found.len() {
        let of = found[i];
        found.extend(parents.iter().filter(|(_, pp)| *pp == of).map(|(p, _)| *p));
        i += 1;
    }
    found.remove(0);
    found.retain(|&p| alive(p));
    found
}

/// The parent pid of `pid` (`pid (comm) state ppid …`).
fn parent(pid: u32) -> Option<u32> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    text[text.rfind(')')? + 1..]
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Every pid in /proc except this test's own.
fn all_pids() -> impl Iterator<Item = u32> {
    let me = std::process::id();
    std::fs::read_dir("/proc")
        .expect("/proc")
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse::<u32>().ok())
        .filter(move |&p| p != me)
}

/// State and process group of `pid` from /proc/PID/stat
/// (`pid (comm) state ppid pgrp …`; comm may hold spaces and parentheses).
fn stat(pid: u32) -> Option<(char, u32)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let mut fields = text[text.rfind(')')? + 1..].split_whitespace();
    let state = fields.next()?.chars().next()?;
    let pgrp = fields.nth(1)?.parse().ok()?;
    Some((state, pgrp))
}

//! The child processes of one benchmark phase: started through the
//! launcher's [`Supervisor`], watched while the phase runs, their CPU time
//! read from /proc by pid, pinned to cores, and taken down at the end.

use crate::machine::cpu_time_s;
use anyhow::bail;
use quad_ilc_launcher::Supervisor;
use std::time::{Duration, Instant};

/// CPU time of one process.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuUse {
    /// Process name.
    pub name: String,
    /// User + system time from its start to the end of the measurement window, s.
    pub total_s: f64,
    /// User + system time within the measurement window, s.
    pub window_s: f64,
}

/// Fails if a child of `supervisor` has exited, naming it.
pub fn check(supervisor: &mut Supervisor) -> anyhow::Result<()> {
    match supervisor.poll() {
        Some(exit) => bail!("{exit}"),
        None => Ok(()),
    }
}

/// CPU time so far of every child, by name (`None`: already exited).
pub fn cpu_times(supervisor: &mut Supervisor) -> Vec<(String, Option<f64>)> {
    supervisor
        .names()
        .into_iter()
        .map(|name| {
            let cpu = supervisor.pid(&name).and_then(cpu_time_s);
            (name, cpu)
        })
        .collect()
}

/// Pins the child `name` to core `cpu` (affinity is inherited across its exec).
pub fn pin_child(supervisor: &mut Supervisor, name: &str, cpu: usize) -> anyhow::Result<()> {
    match supervisor.pid(name) {
        Some(pid) => pin(pid, cpu),
        None => bail!("cannot pin {name}: it is not running"),
    }
}

/// Runs the child `name` under SCHED_FIFO at `priority` (inherited by the
/// threads it starts later).
pub fn fifo_child(supervisor: &mut Supervisor, name: &str, priority: u8) -> anyhow::Result<()> {
    match supervisor.pid(name) {
        Some(pid) => {
            quad_ilc_kit::sched::set_fifo(pid, priority).map_err(|e| anyhow::anyhow!("{name}: {e}"))
        }
        None => bail!("cannot set the priority of {name}: it is not running"),
    }
}

/// Pins process (or thread) `pid` to core `cpu` (0: the calling thread).
pub fn pin(pid: u32, cpu: usize) -> anyhow::Result<()> {
    use nix::sched::{sched_setaffinity, CpuSet};
    let mut set = CpuSet::new();
    set.set(cpu)
        .map_err(|e| anyhow::anyhow!("cannot pin to core {cpu}: {e}"))?;
    let pid = i32::try_from(pid).map_err(|_| anyhow::anyhow!("pid {pid} out of range"))?;
    sched_setaffinity(nix::unistd::Pid::from_raw(pid), &set)
        .map_err(|e| anyhow::anyhow!("cannot pin pid {pid} to core {cpu}: {e}"))
}

/// Pins the calling thread to core `cpu` until dropped (then restores its
/// former affinity, so children started later are not pinned by inheritance).
#[derive(Debug)]
pub struct PinnedThread {
    saved: nix::sched::CpuSet,
}

impl PinnedThread {
    /// Pins the calling thread.
    pub fn new(cpu: usize) -> anyhow::Result<Self> {
        let saved = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))
            .map_err(|e| anyhow::anyhow!("cannot read the CPU affinity: {e}"))?;
        pin(0, cpu)?;
        Ok(Self { saved })
    }
}

impl Drop for PinnedThread {
    fn drop(&mut self) {
        let _ = nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &self.saved);
    }
}

/// CPU use over a window from the readings at its start and end.
pub fn cpu_use(start: &[(String, Option<f64>)], end: &[(String, Option<f64>)]) -> Vec<CpuUse> {
    start
        .iter()
        .zip(end)
        .filter_map(|((name, a), (_, b))| {
            let b = (*b)?;
            Some(CpuUse {
                name: name.clone(),
                total_s: b,
                window_s: (b - a.unwrap_or(0.0)).max(0.0),
            })
        })
        .collect()
}

/// Sleeps `d` in short steps, failing if a child of `supervisor` exits or Ctrl-C
/// (SIGINT/SIGTERM) arrives.
pub fn sleep_watching(supervisor: &mut Supervisor, d: Duration) -> anyhow::Result<()> {
    let end = Instant::now() + d;
    loop {
        if quad_ilc_transport::shutdown_requested() {
            bail!("interrupted");
        }
        check(supervisor)?;
        let left = end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(());
        }
        std::thread::sleep(left.min(Duration::from_millis(20)));
    }
}

//! The child processes of one benchmark phase: started through the
//! [`Supervisor`], watched while the phase runs, found in /proc for their CPU
//! time, and taken down at the end.

use super::machine::{cpu_time_s, find_pid};
use crate::supervisor::{ChildSpec, Supervisor};
use anyhow::bail;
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

/// Running children, started together or one by one.
#[derive(Debug, Default)]
pub struct Group {
    specs: Vec<ChildSpec>,
    pids: Vec<Option<u32>>,
    supervisors: Vec<Supervisor>,
    exited: usize,
    /// Set once a child exited on its own.
    pub first_exit: Option<String>,
}

impl Group {
    /// Starts `specs` in order (one supervisor: a failed start stops the others).
    pub fn spawn(&mut self, specs: Vec<ChildSpec>) -> anyhow::Result<()> {
        let supervisor = Supervisor::spawn_all(specs.clone())?;
        self.pids.extend(specs.iter().map(|_| None));
        self.specs.extend(specs);
        self.supervisors.push(supervisor);
        Ok(())
    }

    /// Fails if a child has exited, naming it.
    pub fn check(&mut self) -> anyhow::Result<()> {
        self.reap();
        match &self.first_exit {
            Some(what) => bail!("{what}"),
            None => Ok(()),
        }
    }

    fn reap(&mut self) {
        for supervisor in &mut self.supervisors {
            while let Some(exit) = supervisor.poll() {
                self.exited += 1;
                self.first_exit.get_or_insert_with(|| exit.to_string());
            }
        }
    }

    /// Waits up to `limit` for every child to exit by itself; true if they did.
    pub fn wait_all_exited(&mut self, limit: Duration) -> bool {
        let start = Instant::now();
        loop {
            self.reap();
            if self.exited >= self.specs.len() {
                return true;
            }
            if start.elapsed() >= limit {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// SIGTERM to all, SIGKILL after `grace`; every child reaped.
    pub fn shutdown(&mut self, grace: Duration) {
        for supervisor in &mut self.supervisors {
            supervisor.shutdown(grace);
        }
    }

    /// CPU time so far of every child, by name (`None`: not found in /proc).
    pub fn cpu_times(&mut self) -> Vec<(String, Option<f64>)> {
        let mut out = Vec::with_capacity(self.specs.len());
        for (spec, pid) in self.specs.iter().zip(self.pids.iter_mut()) {
            if pid.is_none() {
                let mut argv = vec![spec.program.display().to_string()];
                argv.extend(spec.args.iter().cloned());
                *pid = find_pid(&argv);
            }
            out.push((spec.name.clone(), pid.and_then(cpu_time_s)));
        }
        out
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

impl Group {
    /// Pins the child named `name` to core `cpu`, waiting up to 5 s for it
    /// to appear in /proc (right after the spawn it may not have exec'ed yet).
    pub fn pin(&mut self, name: &str, cpu: usize) -> anyhow::Result<()> {
        let start = Instant::now();
        loop {
            self.cpu_times();
            let pid = self
                .specs
                .iter()
                .zip(&self.pids)
                .find(|(s, _)| s.name == name)
                .and_then(|(_, p)| *p);
            if let Some(pid) = pid {
                return pin(pid, cpu);
            }
            self.check()?;
            if start.elapsed() > Duration::from_secs(5) {
                bail!("cannot find the process {name} to pin it");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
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

/// Sleeps `d` in short steps, failing if a child of `group` exits or Ctrl-C
/// (SIGINT/SIGTERM) arrives.
pub fn sleep_watching(group: &mut Group, d: Duration) -> anyhow::Result<()> {
    let end = Instant::now() + d;
    loop {
        if quad_ilc_transport::shutdown_requested() {
            bail!("interrupted");
        }
        group.check()?;
        let left = end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(());
        }
        std::thread::sleep(left.min(Duration::from_millis(20)));
    }
}

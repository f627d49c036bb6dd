//! Where and how a process runs: CPU affinity and SCHED_FIFO priority, for
//! the services (from `[scheduling]`) and for the bench (of its children).
//!
//! Both are requests to the kernel that it may refuse (a priority needs
//! CAP_SYS_NICE or an RLIMIT_RTPRIO that allows it; a core must exist and be
//! in the process's cpuset); the errors say so in one line.

use anyhow::Context;
use quad_ilc_core::config::SchedulingConfig;
use std::fmt::Write as _;

/// Pins process (or thread) `pid` (0: the calling thread) to `cores`.
pub fn set_affinity(pid: u32, cores: &[usize]) -> anyhow::Result<()> {
    use nix::sched::{sched_setaffinity, CpuSet};
    let mut set = CpuSet::new();
    for &core in cores {
        set.set(core)
            .map_err(|e| anyhow::anyhow!("core {core} cannot be named: {e}"))?;
    }
    let pid = i32::try_from(pid).context("pid out of range")?;
    sched_setaffinity(nix::unistd::Pid::from_raw(pid), &set).map_err(|e| {
        anyhow::anyhow!(
            "cannot pin to cores {cores:?}: {e} (cores this machine has: {})",
            std::thread::available_parallelism().map_or(1, |n| n.get())
        )
    })
}

/// Runs process (or thread) `pid` (0: the calling thread) under SCHED_FIFO at
/// `priority` (1–99).
pub fn set_fifo(pid: u32, priority: u8) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=99).contains(&priority),
        "SCHED_FIFO priority must be within 1..=99 (got {priority})"
    );
    let pid = i32::try_from(pid).context("pid out of range")?;
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: sched_setscheduler only reads `param`, a valid, initialised
    // struct that outlives the call; a bad pid is reported through errno.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::sched_setscheduler(pid, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        let e = std::io::Error::last_os_error();
        let hint = if e.raw_os_error() == Some(libc::EPERM) {
            " (needs CAP_SYS_NICE, or an RLIMIT_RTPRIO of at least this: `ulimit -r`, limits.conf rtprio)"
        } else {
            ""
        };
        anyhow::bail!("cannot run with SCHED_FIFO priority {priority}: {e}{hint}");
    }
    Ok(())
}

/// Applies the `[scheduling]` entries of `process` to the calling process.
/// A refusal is a warning (the process runs on without it) unless
/// `scheduling.required`, when it is an error.
pub fn apply(process: &str, cfg: &SchedulingConfig) -> anyhow::Result<()> {
    let mut applied = String::new();
    let mut refusals = Vec::new();
    if let Some(cores) = cfg.cpus.get(process) {
        match set_affinity(0, cores) {
            Ok(()) => {
                let _ = write!(applied, "cores {cores:?}");
            }
            Err(e) => refusals.push(e),
        }
    }
    if let Some(&priority) = cfg.fifo_priority.get(process) {
        match set_fifo(0, priority) {
            Ok(()) => {
                let _ = write!(applied, " SCHED_FIFO {priority}");
            }
            Err(e) => refusals.push(e),
        }
    }
    if !applied.is_empty() {
        tracing::info!(scheduling = applied.trim(), "scheduling applied");
    }
    for e in refusals {
        if cfg.required {
            return Err(e.context(format!(
                "{process}: [scheduling] could not be applied (scheduling.required = true)"
            )));
        }
        tracing::warn!("{e:#}; running without it");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_priority_out_of_range_is_refused_before_the_kernel_is_asked() {
        let e = set_fifo(0, 0).unwrap_err();
        assert!(e.to_string().contains("1..=99"), "{e}");
    }

    #[test]
    fn a_core_the_machine_lacks_is_refused_with_the_count() {
        let e = set_affinity(0, &[1000]).unwrap_err();
        assert!(e.to_string().contains("cores this machine has"), "{e}");
    }

    #[test]
    fn a_refusal_is_an_error_only_when_required() {
        let mut cfg = SchedulingConfig::default();
        cfg.cpus.insert("observer".into(), vec![1000]);
        assert!(apply("observer", &cfg).is_ok());
        cfg.required = true;
        let e = apply("observer", &cfg).unwrap_err();
        assert!(format!("{e:#}").contains("scheduling.required"), "{e:#}");
        // Another process's entries do not apply here.
        assert!(apply("controller", &cfg).is_ok());
    }
}

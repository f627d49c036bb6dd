//! What the benchmark ran on, and the CPU time of its processes (Linux `/proc`).

use serde::Serialize;

/// 1, 5 and 15 minute load averages (`/proc/loadavg`).
pub type LoadAverages = [f64; 3];

/// The machine, as far as it affects latency.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    /// `model name` of the first processor in /proc/cpuinfo.
    pub cpu_model: String,
    /// Logical cores.
    pub cores: usize,
    /// Kernel release.
    pub kernel: String,
    /// Clock source of the kernel's time keeping (`tsc`, `kvm-clock`, …).
    pub clocksource: String,
    /// 1, 5 and 15 minute load averages when the benchmark started: other
    /// work on the machine competes for the same cores.
    pub loadavg_at_start: LoadAverages,
    /// The same when it ended.
    pub loadavg_at_end: LoadAverages,
}

impl Machine {
    /// Reads the description of this machine.
    pub fn detect() -> Self {
        let cpuinfo = read("/proc/cpuinfo");
        let cpu_model = cpuinfo
            .lines()
            .find_map(|l| {
                let (key, value) = l.split_once(':')?;
                (key.trim() == "model name").then(|| value.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let loadavg_at_start = loadavg();
        Self {
            cpu_model,
            cores,
            kernel: read("/proc/sys/kernel/osrelease").trim().to_string(),
            clocksource: read("/sys/devices/system/clocksource/clocksource0/current_clocksource")
                .trim()
                .to_string(),
            loadavg_at_start,
            loadavg_at_end: loadavg_at_start,
        }
    }
}

/// The load averages now.
pub fn loadavg() -> LoadAverages {
    let mut out = [0.0; 3];
    for (slot, value) in out.iter_mut().zip(read("/proc/loadavg").split_whitespace()) {
        *slot = value.parse().unwrap_or(0.0);
    }
    out
}

fn read(path: &str) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// Clock ticks per second of the utime/stime fields of /proc/PID/stat.
fn clock_ticks_per_s() -> f64 {
    match nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK) {
        Ok(Some(t)) if t > 0 => t as f64,
        _ => 100.0,
    }
}

/// User + system CPU time of process `pid` so far, s (`/proc/PID/stat`).
pub fn cpu_time_s(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) may contain spaces; fields restart after ')'.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // Fields 14 (utime) and 15 (stime) of proc(5); `rest` starts at field 3.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / clock_ticks_per_s())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_a_cpu_time_and_the_machine_a_model() {
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        let t = cpu_time_s(std::process::id()).expect("own /proc/PID/stat");
        assert!(t >= 0.0);
        let m = Machine::detect();
        assert!(m.cores >= 1);
        assert!(!m.cpu_model.is_empty());
    }
}

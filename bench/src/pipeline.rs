//! The real five-process pipeline in real time, each process keeping its
//! latency log (`--latency-log`) and, for the spin strategy, spinning before
//! it blocks (`--spin-us`).
//!
//! Start-up is the launcher's (consumers first, the usual handshake). The
//! bench subscribes to the vehicle's state only until the first sample shows
//! the pipeline is flying, then lets it warm up, measures for the duration,
//! and stops everything with SIGTERM: each service writes its log as it exits.

use crate::analysis::ChainLogs;
use crate::procs::{check, cpu_times, cpu_use, fifo_child, pin_child, sleep_watching, CpuUse};
use crate::Phase;
use anyhow::{bail, Context};
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::VehicleState;
use quad_ilc_kit::latency::{LatencyLog, LatencyRecord};
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_launcher::pipeline::service_args;
use quad_ilc_launcher::{find_binary, ChildSpec, Supervisor};
use quad_ilc_transport::{cleanup_stale, mono_ns, Transport};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The processes, in start order (consumers first), and the stage each plays.
pub const PROCESSES: [&str; 5] = [
    "learner",
    "controller",
    "observer",
    "mocap-feed",
    "plant-sim",
];

/// Longest wait for the first vehicle state.
const START_TIMEOUT: Duration = Duration::from_secs(30);

/// What one pipeline run produced.
#[derive(Debug)]
pub struct PipelineRun {
    /// The four stages of the control chain.
    pub logs: ChainLogs,
    /// The learner: input = period boundary, output = its status.
    pub learner: Vec<LatencyRecord>,
    /// Measurement window, mono ns.
    pub window: (u64, u64),
    /// CPU time per process.
    pub cpu: Vec<CpuUse>,
}

/// Runs the pipeline once for `phase`.
pub fn run(phase: &Phase) -> anyhow::Result<PipelineRun> {
    let prefix = format!("{}-{}", phase.plan.prefix, phase.strategy.name());
    let logs_dir = phase.dir("logs");
    let latency_dir = phase.dir("latency");
    for dir in [&logs_dir, &latency_dir] {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    cleanup_stale(&prefix).context("cleaning up stale iceoryx2 resources")?;
    let log_of = |name: &str| latency_dir.join(format!("{name}.csv"));
    let mut specs = Vec::new();
    for name in PROCESSES {
        let _ = std::fs::remove_file(log_of(name));
        let mut argv = service_args(&phase.plan.config_path, &prefix, ClockMode::RealTime);
        argv.extend(["--latency-log".into(), log_of(name).display().to_string()]);
        let spin = phase.spin_us_for(name);
        if spin > 0 {
            argv.extend(["--spin-us".to_string(), spin.to_string()]);
        }
        if name == "mocap-feed" {
            argv.extend(["--source".to_string(), "sim".to_string()]);
        }
        if name == "plant-sim" && !phase.plan.pacer_lead.is_zero() {
            argv.extend([
                "--pacer-lead-us".to_string(),
                phase.plan.pacer_lead.as_micros().to_string(),
            ]);
        }
        let log = logs_dir.join(format!("{name}.log"));
        specs.push(ChildSpec::new(name, find_binary(name)?, argv, log));
    }

    let mut group = Supervisor::spawn_all(specs)?;
    for name in PROCESSES {
        if let Some(cpu) = phase.core_for(name) {
            pin_child(&mut group, name, cpu)?;
        }
        if let Some(priority) = phase.fifo_for(name) {
            fifo_child(&mut group, name, priority)?;
        }
    }
    wait_until_flying(&mut group, &prefix)
        .with_context(|| format!("pipeline did not start (logs in {})", logs_dir.display()))?;
    sleep_watching(&mut group, phase.plan.warmup)?;
    let t0 = mono_ns();
    let cpu0 = cpu_times(&mut group);
    sleep_watching(&mut group, phase.plan.duration)?;
    let t1 = mono_ns();
    let cpu1 = cpu_times(&mut group);
    // Let the samples that originated before t1 reach the vehicle.
    sleep_watching(&mut group, Duration::from_millis(100))?;
    group.shutdown(Duration::from_secs(5));
    let _ = cleanup_stale(&prefix);

    let read = |name: &str| -> anyhow::Result<Vec<LatencyRecord>> {
        let path: PathBuf = log_of(name);
        LatencyLog::read(&path).with_context(|| {
            format!(
                "{name} wrote no latency log (see {})",
                logs_dir.join(format!("{name}.log")).display()
            )
        })
    };
    Ok(PipelineRun {
        logs: ChainLogs {
            mocap: read("mocap-feed")?,
            observer: read("observer")?,
            controller: read("controller")?,
            vehicle: read("plant-sim")?,
        },
        learner: read("learner")?,
        window: (t0, t1),
        cpu: cpu_use(&cpu0, &cpu1),
    })
}

/// Waits for the first vehicle state, then drops the bench's subscriber so
/// it costs the pipeline nothing while it is measured.
fn wait_until_flying(group: &mut Supervisor, prefix: &str) -> anyhow::Result<()> {
    let transport = Transport::new("bench", prefix)?;
    let states = transport.subscriber::<VehicleState>(
        topics::VEHICLE_STATE,
        topic_options(topics::VEHICLE_STATE, ClockMode::RealTime),
    )?;
    let reactor = transport.reactor()?;
    let mut waiter = reactor.waiter();
    waiter.attach(&states)?;
    let start = Instant::now();
    loop {
        check(group)?;
        let wake = waiter.wait(Duration::from_millis(20))?;
        if wake.shutdown() {
            bail!("interrupted");
        }
        if states.try_recv()?.is_some() {
            return Ok(());
        }
        if start.elapsed() > START_TIMEOUT {
            bail!("no vehicle state within {} s", START_TIMEOUT.as_secs());
        }
    }
}

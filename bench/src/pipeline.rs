//! The real five-process pipeline in real time, each process keeping its
//! latency log (`--latency-log`) and, for the spin strategy, spinning before
//! it blocks (`--spin-us`).
//!
//! Start-up is the launcher's (consumers first, the usual handshake). The
//! bench subscribes to the vehicle's state and the controller's commands only
//! until they show the loop is closed (the controller's first command),
//! then lets it warm up, measures for the duration, and stops
//! everything with SIGTERM: each service writes its log as it exits.

use crate::analysis::ChainLogs;
use crate::procs::{check, cpu_times, cpu_use, fifo_child, pin_child, sleep_watching, CpuUse};
use crate::Phase;
use anyhow::{bail, Context};
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::{Command, VehicleState};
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

/// Longest wait for the loop to close (the controller's first command).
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

/// Waits until the loop is closed — the controller's first command: it sends
/// one per state estimate it receives, so every stage of the chain runs —
/// then drops the bench's subscribers so they cost the pipeline nothing while
/// it is measured (the vehicle's state is watched only to say which end is
/// missing on a timeout). The vehicle's first state alone is not enough: a stage that starts late (measured once on a fresh clone: the
/// observer and the controller 2.4 s after the vehicle) would count the ticks
/// it never saw as lost in the measurement window.
fn wait_until_flying(group: &mut Supervisor, prefix: &str) -> anyhow::Result<()> {
    let transport = Transport::new("bench", prefix)?;
    let states = transport.subscriber::<VehicleState>(
        topics::VEHICLE_STATE,
        topic_options(topics::VEHICLE_STATE, ClockMode::RealTime),
    )?;
    let commands = transport.subscriber::<Command>(
        topics::COMMAND,
        topic_options(topics::COMMAND, ClockMode::RealTime),
    )?;
    let reactor = transport.reactor()?;
    let mut waiter = reactor.waiter();
    waiter.attach(&states)?;
    waiter.attach(&commands)?;
    let start = Instant::now();
    let (mut flying, mut closed) = (false, false);
    loop {
        check(group)?;
        let wake = waiter.wait(Duration::from_millis(20))?;
        if wake.shutdown() {
            bail!("interrupted");
        }
        while states.try_recv()?.is_some() {
            flying = true;
        }
        while commands.try_recv()?.is_some() {
            closed = true;
        }
        if closed {
            return Ok(());
        }
        if start.elapsed() > START_TIMEOUT {
            bail!(
                "{} within {} s",
                if flying {
                    "no command from the controller"
                } else {
                    "no vehicle state"
                },
                START_TIMEOUT.as_secs()
            );
        }
    }
}

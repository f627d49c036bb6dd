//! `quad-ilc launch`: the five processes of the pipeline, started from one config.
//!
//! The launcher subscribes to the learner's status before it starts anything,
//! starts `learner`, `controller`, `observer`, `mocap-feed` and the vehicle
//! process (`launch.vehicle`, plant-sim by default) with a run-specific
//! iceoryx2 prefix, follows the learner's progress, writes `summary.json` (the
//! same as `simulate`'s), and stops everything — when the schedule is done, on
//! Ctrl-C, or as soon as any process dies.

use crate::cmd_simulate::{load_config, write_summary};
use crate::supervisor::{find_binary, ChildSpec, Supervisor};
use anyhow::{bail, Context};
use quad_ilc::config::ClockMode;
use quad_ilc::learning::IterationRecord;
use quad_ilc::msg::LearnerStatus;
use quad_ilc_service::{topic_options, topics};
use quad_ilc_transport::{cleanup_stale, Transport};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `quad-ilc launch`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment configuration (TOML, e.g. launch/fixed.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Output folder: summary.json and logs/ (one log per process).
    #[arg(long)]
    pub out: PathBuf,
    /// iceoryx2 prefix of this run (default: `launch.prefix`, else unique per run).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Override `launch.clock` (lockstep or real-time).
    #[arg(long)]
    pub clock: Option<String>,
}

/// The processes of the pipeline, in start order (consumers first).
pub const ROLES: [&str; 5] = ["learner", "controller", "observer", "mocap-feed", "vehicle"];

/// A prefix no other run on this machine uses.
pub fn unique_prefix() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("quad-ilc-{}-{:08x}", std::process::id(), nanos)
}

/// Runs the subcommand.
pub fn run(args: Args) -> ExitCode {
    let mut cfg = match load_config(&args.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e:#}");
            return ExitCode::from(2);
        }
    };
    match args.clock.as_deref() {
        None => {}
        Some("lockstep") => cfg.launch.clock = ClockMode::Lockstep,
        Some("real-time") | Some("realtime") => cfg.launch.clock = ClockMode::RealTime,
        Some(other) => {
            eprintln!("error: --clock must be lockstep or real-time (got {other})");
            return ExitCode::from(2);
        }
    }
    let prefix = args
        .prefix
        .clone()
        .or_else(|| (!cfg.launch.prefix.is_empty()).then(|| cfg.launch.prefix.clone()))
        .unwrap_or_else(unique_prefix);
    match launch(&args, &cfg, &prefix) {
        Ok(Outcome::Finished) => ExitCode::SUCCESS,
        Ok(Outcome::Interrupted) => {
            eprintln!("interrupted: all processes stopped");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

enum Outcome {
    Finished,
    Interrupted,
}

fn child_specs(
    args: &Args,
    cfg: &quad_ilc::config::Config,
    prefix: &str,
    logs: &Path,
) -> anyhow::Result<Vec<ChildSpec>> {
    let config = std::fs::canonicalize(&args.config)
        .with_context(|| format!("cannot resolve {}", args.config.display()))?;
    let clock = match cfg.launch.clock {
        ClockMode::Lockstep => "lockstep",
        ClockMode::RealTime => "real-time",
    };
    let mut specs = Vec::new();
    for role in ROLES {
        let binary = if role == "vehicle" {
            cfg.launch.vehicle.as_str()
        } else {
            role
        };
        let mut argv = vec![
            "--config".to_string(),
            config.display().to_string(),
            "--prefix".to_string(),
            prefix.to_string(),
            "--clock".to_string(),
            clock.to_string(),
        ];
        if role == "mocap-feed" {
            argv.push("--source".into());
            argv.push(cfg.launch.mocap_source.clone());
        }
        specs.push(ChildSpec {
            name: binary.to_string(),
            program: find_binary(binary)?,
            args: argv,
            env: Vec::new(),
            log_path: logs.join(format!("{binary}.log")),
        });
    }
    Ok(specs)
}

/// Every process has its iceoryx2 node up and the learner publishes its status.
fn all_connected(prefix: &str, roles: &[String], statuses: &quad_ilc_transport::Subscriber<LearnerStatus>) -> anyhow::Result<bool> {
    let alive = quad_ilc_transport::alive_nodes(prefix)?;
    Ok(statuses.publisher_count() >= 1 && roles.iter().all(|r| alive.iter().any(|a| a == r)))
}

fn launch(args: &Args, cfg: &quad_ilc::config::Config, prefix: &str) -> anyhow::Result<Outcome> {
    let logs = args.out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    // Whatever a killed earlier run left behind under this prefix goes first.
    cleanup_stale(prefix).context("cleaning up stale iceoryx2 resources")?;
    let transport = Transport::new("launcher", prefix).context("opening iceoryx2")?;
    let statuses = transport.subscriber::<LearnerStatus>(
        topics::LEARNER_STATUS,
        topic_options(topics::LEARNER_STATUS, cfg.launch.clock),
    )?;
    let reactor = transport.reactor()?;
    let mut waiter = reactor.waiter();
    waiter.attach(&statuses)?;

    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let specs = child_specs(args, cfg, prefix, &logs)?;
    let roles: Vec<String> = specs.iter().map(|s| s.name.clone()).collect();
    eprintln!(
        "launching {} processes (prefix {prefix}, clock {:?}); logs in {}",
        specs.len(),
        cfg.launch.clock,
        logs.display()
    );
    let mut supervisor = Supervisor::spawn_all(specs)?;
    let mut records: Vec<IterationRecord> = Vec::new();
    let started = Instant::now();
    let mut connected = false;
    let result = loop {
        if interrupted.load(Ordering::SeqCst) {
            break Ok(Outcome::Interrupted);
        }
        if let Some(exit) = supervisor.poll() {
            break Err(anyhow::anyhow!(
                "{exit}; stopped the other processes (see {})",
                logs.display()
            ));
        }
        // Wakes on a status at once; the timeout bounds how late a Ctrl-C or a
        // dead process is noticed.
        let wake = waiter.wait(Duration::from_millis(50))?;
        let mut finished = false;
        while let Some(s) = statuses.try_recv()? {
            if !connected {
                connected = true;
                eprintln!(
                    "all processes connected after {:.2} s",
                    started.elapsed().as_secs_f64()
                );
            }
            if s.events & LearnerStatus::EVENT_MEASURED != 0 {
                let r = IterationRecord::from_status(&s);
                let max = r.coefficient_norms_m.iter().cloned().fold(0.0, f64::max);
                eprintln!(
                    "iteration {:3}  λ {:.2}  max|E| {:8.4} m  peak {:8.4} m",
                    r.index, r.lambda, max, r.peak_error_m
                );
                records.push(r);
            }
            if s.events & LearnerStatus::EVENT_DISCARDED != 0 {
                eprintln!(
                    "period {}: measurement discarded ({} samples missing)",
                    s.period_index, s.samples_missing
                );
            }
            if s.events & LearnerStatus::EVENT_FINISHED != 0 {
                finished = true;
            }
        }
        if finished {
            break Ok(Outcome::Finished);
        }
        if wake.shutdown() {
            break Ok(Outcome::Interrupted);
        }
        if cfg.launch.max_duration_s > 0.0
            && cfg.launch.clock == ClockMode::RealTime
            && started.elapsed().as_secs_f64() > cfg.launch.max_duration_s + 20.0
        {
            break Err(anyhow::anyhow!(
                "the run exceeded launch.max_duration_s = {} s",
                cfg.launch.max_duration_s
            ));
        }
    };
    supervisor.shutdown(Duration::from_millis(500));
    // Data already produced is never lost: the summary is written in every case.
    write_summary(&args.out, &records)?;
    drop(waiter);
    drop(statuses);
    drop(reactor);
    drop(transport);
    if let Err(e) = cleanup_stale(prefix) {
        eprintln!("warning: cleanup of {prefix}: {e}");
    }
    match result {
        Ok(Outcome::Finished) => {
            eprintln!(
                "done: {} iterations, summary in {}",
                records.len(),
                args.out.join("summary.json").display()
            );
            Ok(Outcome::Finished)
        }
        Ok(Outcome::Interrupted) => Ok(Outcome::Interrupted),
        Err(e) => bail!(e),
    }
}

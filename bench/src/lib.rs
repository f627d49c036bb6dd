//! The latency bench behind `quad-ilc bench`: where the time goes in the real five-process pipeline,
//! in real time, read against two references (issue 7).
//!
//! For each wake-up strategy asked for (`--strategy event,spin`) it runs, one
//! after the other, on the same machine:
//!
//! 1. the pipeline ([`pipeline`]): the five services with their latency
//!    logs; per hop (vehicle → mocap-feed → observer → controller → vehicle)
//!    and end to end (mocap publish → command received by the vehicle), the
//!    jitter of the control period, the samples lost and each process's CPU time;
//! 2. the same chain over loopback UDP ([`udp`]): three relay processes
//!    (the `bench-udp-relay` binary)
//!    moving samples of the same sizes over the same hops;
//! 3. an iceoryx2 ping-pong through the same transport ([`pingpong`], the
//!    echo in the `bench-pong` binary),
//!    paced at the control rate and back to back: the transport floor.
//!
//! Every process is started through the launcher's supervisor. It prints a
//! table, writes `bench.json` (schema in [`report`]) and plots the latency
//! distributions (`latency.svg/png`, `hops.svg/png`) with the outputs' chart
//! kit. It measures and reports; it never asserts a time.
#![warn(missing_docs)]

pub mod analysis;
pub mod machine;
pub mod pingpong;
pub mod pipeline;
pub mod procs;
pub mod report;
pub mod stats;
pub mod udp;

use anyhow::Context;
use quad_ilc_core::config::{ClockMode, Config};
use quad_ilc_launcher::config::{self as run_config, unique_prefix, RESOLVED_FILE};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

/// Arguments of `quad-ilc bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Measured time of each series, s (after the warm-up; 0 < s ≤ 3600).
    #[arg(long, default_value_t = 10.0, value_parser = |s: &str| quad_ilc_kit::parse_number(s, 0.0, 3600.0, false, "s"))]
    pub duration: f64,
    /// Control rate, Hz (10–10000); mocap frames come at the same rate.
    #[arg(long, default_value_t = 200.0, value_parser = |s: &str| quad_ilc_kit::parse_number(s, 10.0, 10_000.0, true, "Hz"))]
    pub rate: f64,
    /// Output folder: bench.json, latency.svg/png, hops.svg/png, logs/, latency/, udp/.
    #[arg(long)]
    pub out: PathBuf,
    /// Wake-up strategies, run one after the other: `event` (block until
    /// notified) and/or `spin` (poll for up to --spin-us before blocking).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "event")]
    pub strategy: Vec<Strategy>,
    /// Spin budget of the spin strategy, µs.
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
    /// Processes that spin in the spin strategy (the ping-pong always does);
    /// the UDP relays follow the same choice by role.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "plant-sim,mocap-feed,observer,controller"
    )]
    pub spin_processes: Vec<String>,
    /// Same as `--placement spread` (kept for scripts): pin every process to
    /// one core, alternating along the chain (vehicle 0, mocap-feed 1,
    /// observer 0, controller 1, learner 0 on 2 cores; the same for the UDP
    /// chain), so every hop crosses cores.
    #[arg(long)]
    pub pin: bool,
    /// Where the processes run, the same for the pipeline, the UDP chain and
    /// the ping-pong. `free`: wherever the scheduler puts them; `spread`:
    /// alternating cores along the chain (as `--pin`); `chain`: the whole
    /// critical chain (vehicle, mocap-feed, observer, controller; the UDP
    /// relays; ping and pong) on core 0 and the learner on core 1, so each hop
    /// wakes a process on the core its sender is about to leave idle. The
    /// spin ping-pong is always pinned, ping and pong on different cores.
    #[arg(long, value_enum, default_value = "free")]
    pub placement: Placement,
    /// Run the critical chain (and the UDP relays, and the pong) under
    /// SCHED_FIFO at this priority (1–99); 0: the normal scheduler. Needs
    /// CAP_SYS_NICE or an RLIMIT_RTPRIO that allows it.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
    pub fifo: u8,
    /// The vehicle's tick source wakes this long before each tick and spins
    /// to it, µs (plant-sim's `--pacer-lead-us`; the UDP chain's sender does
    /// the same): a busy wait of lead ÷ period of a core, which takes the
    /// kernel's late timer wake-up out of the tick. 0: none (must be below
    /// the period).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=1_000_000))]
    pub pacer_lead_us: u64,
    /// Warm-up before each measured series, s (0–60).
    #[arg(long, default_value_t = 1.0, value_parser = |s: &str| quad_ilc_kit::parse_number(s, 0.0, 60.0, true, "s"))]
    pub warmup: f64,
    /// Duration of the back-to-back ping-pong, s (0–600).
    #[arg(long, default_value_t = 2.0, value_parser = |s: &str| quad_ilc_kit::parse_number(s, 0.0, 600.0, true, "s"))]
    pub hot_duration: f64,
    /// Experiment configuration the pipeline flies (default: the built-in
    /// defaults); its rates and clock are overridden.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// iceoryx2 prefix of this run (default: unique).
    #[arg(long, value_parser = quad_ilc_kit::parse_prefix)]
    pub prefix: Option<String>,
}

/// Where the bench's processes run (`--placement`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Placement {
    /// Not pinned: wherever the scheduler puts them.
    Free,
    /// Alternating cores along the chain: every hop crosses cores.
    Spread,
    /// The critical chain on core 0, the learner on core 1.
    Chain,
}

impl Placement {
    /// `"free"`, `"spread"` or `"chain"`.
    pub fn name(self) -> &'static str {
        match self {
            Placement::Free => "free",
            Placement::Spread => "spread",
            Placement::Chain => "chain",
        }
    }
}

/// How a process waits for its next input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Strategy {
    /// Block until notified.
    Event,
    /// Poll for up to `--spin-us`, then block.
    Spin,
}

impl Strategy {
    /// `"event"` or `"spin"`.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Event => "event",
            Strategy::Spin => "spin",
        }
    }
}

/// What every phase of the benchmark shares.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Measured time of each series.
    pub duration: Duration,
    /// Warm-up before each series.
    pub warmup: Duration,
    /// Back-to-back ping-pong time.
    pub hot_duration: Duration,
    /// Output folder.
    pub out: PathBuf,
    /// Base iceoryx2 prefix and run marker.
    pub prefix: String,
    /// The configuration file the services read.
    pub config_path: PathBuf,
    /// Spin budget of the spin strategy, µs.
    pub spin_us: u64,
    /// Processes that spin in the spin strategy.
    pub spin_processes: Vec<String>,
    /// Where the processes run (`--placement`, `--pin`).
    pub placement: Placement,
    /// SCHED_FIFO priority of the critical chain (0: normal scheduling).
    pub fifo: u8,
    /// Lead of the vehicle's tick source, spun (`--pacer-lead-us`).
    pub pacer_lead: Duration,
    /// Cores of the machine.
    pub cores: usize,
}

/// One strategy's turn.
#[derive(Debug, Clone, Copy)]
pub struct Phase<'a> {
    /// The shared plan.
    pub plan: &'a Plan,
    /// The strategy of this turn.
    pub strategy: Strategy,
}

impl Phase<'_> {
    /// `out/{what}/{strategy}`.
    pub fn dir(&self, what: &str) -> PathBuf {
        self.plan.out.join(what).join(self.strategy.name())
    }

    /// The core `process` is pinned to (`None`: not pinned). `spread`: the
    /// stages alternate along the chain vehicle → mocap-feed → observer →
    /// controller, so each hop crosses cores, and the learner goes last;
    /// `chain`: the chain on core 0, the learner on the last core.
    pub fn core_for(&self, process: &str) -> Option<usize> {
        let order = [
            "plant-sim",
            "mocap-feed",
            "observer",
            "controller",
            "learner",
        ];
        let i = order.iter().position(|p| *p == process)?;
        let cores = self.plan.cores.max(1);
        match self.plan.placement {
            Placement::Free => None,
            Placement::Spread => Some(i % cores),
            Placement::Chain if process == "learner" => Some(cores - 1),
            Placement::Chain => Some(0),
        }
    }

    /// The SCHED_FIFO priority of `process` (`None`: normal scheduling): the
    /// critical chain's stages only, never the learner.
    pub fn fifo_for(&self, process: &str) -> Option<u8> {
        let chain = ["plant-sim", "mocap-feed", "observer", "controller"];
        (self.plan.fifo > 0 && chain.contains(&process)).then_some(self.plan.fifo)
    }

    /// The spin of `process` in this phase, µs (0: event driven).
    pub fn spin_us_for(&self, process: &str) -> u64 {
        let spins = process == "ping-pong" || self.plan.spin_processes.iter().any(|p| p == process);
        if self.strategy == Strategy::Spin && spins {
            self.plan.spin_us
        } else {
            0
        }
    }
}

/// Everything measured for one strategy.
#[derive(Debug)]
pub struct StrategyResult {
    /// The strategy.
    pub strategy: Strategy,
    /// The iceoryx2 pipeline.
    pub pipeline: analysis::ChainResult,
    /// CPU time of its processes.
    pub pipeline_cpu: Vec<procs::CpuUse>,
    /// Learner: period boundary received → status published.
    pub learner_update: stats::Dist,
    /// The UDP chain.
    pub udp: analysis::ChainResult,
    /// CPU time of the UDP relays.
    pub udp_cpu: Vec<procs::CpuUse>,
    /// The ping-pong.
    pub ipc: pingpong::PingPongRun,
}

/// Runs the bench (`quad-ilc bench`).
pub fn run(args: Args) -> ExitCode {
    exit(bench(&args))
}

/// What every helper process of the bench accepts.
#[derive(Debug, Clone, clap::Args)]
pub struct HelperArgs {
    /// The bench's prefix: the iceoryx2 prefix of the ping-pong, and the run
    /// marker by which the bench finds the process in /proc.
    #[arg(long, value_parser = quad_ilc_kit::parse_prefix)]
    pub prefix: String,
    /// Before blocking, poll for up to this long, µs.
    #[arg(long, default_value_t = 0)]
    pub spin_us: u64,
    /// Exit after this long whatever happens, s.
    #[arg(long)]
    pub lifetime_s: f64,
}

impl HelperArgs {
    /// How long to poll before blocking (`--spin-us`).
    pub fn spin(&self) -> Duration {
        Duration::from_micros(self.spin_us)
    }

    /// When to exit whatever happens (`--lifetime-s` from now).
    pub fn deadline(&self) -> std::time::Instant {
        std::time::Instant::now() + Duration::from_secs_f64(self.lifetime_s.max(0.0))
    }
}

/// The command line of a bench helper process: only its own arguments `A`.
#[derive(Debug, clap::Parser)]
#[command(version, about)]
struct HelperCli<A: clap::Args> {
    #[command(flatten)]
    args: A,
}

/// The `main` of a helper process of the bench (`bench-pong`,
/// `bench-udp-relay`): parses `A`, ends with the parent process, runs `body`
/// and exits as [`exit`] says.
pub fn helper_main<A: clap::Args>(body: fn(A) -> anyhow::Result<()>) -> ExitCode {
    let args = <HelperCli<A> as clap::Parser>::parse().args;
    exit(quad_ilc_kit::exit_with_parent().and_then(|()| body(args)))
}

/// The exit of a bench process: 0, 128 + n after signal n (130 for Ctrl-C), 2
/// for a bad argument, 1 otherwise (with one `error:` line).
pub fn exit(result: anyhow::Result<()>) -> ExitCode {
    // Installs the SIGINT/SIGTERM handlers on first use.
    quad_ilc_transport::shutdown_requested();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if quad_ilc_transport::shutdown_requested() {
                ExitCode::from(quad_ilc_transport::signal_exit_code())
            } else {
                ExitCode::from(quad_ilc_kit::exit_code(&e))
            }
        }
    }
}

const PROCESS_NAMES: [&str; 5] = pipeline::PROCESSES;

fn plan(args: &Args) -> anyhow::Result<Plan> {
    let out = args.out.clone();
    // --rate, --duration, --warmup, --hot-duration and --fifo are checked by
    // their parsers (exit 2); what is left is checked here, also exit 2.
    let usage = |m: String| anyhow::Error::new(quad_ilc_kit::UsageError(m));
    // The phases run under `{prefix}-pp-spin` and the like: room for the suffix.
    if let Some(p) = args
        .prefix
        .as_ref()
        .filter(|p| p.len() + 8 > quad_ilc_core::config::MAX_PREFIX_LEN)
    {
        return Err(usage(format!(
            "--prefix {p}: the bench's prefix has at most {} characters (its phases add a suffix)",
            quad_ilc_core::config::MAX_PREFIX_LEN - 8
        )));
    }
    if out.exists() && !out.is_dir() {
        return Err(usage(format!(
            "--out {} is a file, not a folder",
            out.display()
        )));
    }
    if args.pacer_lead_us as f64 >= 1e6 / args.rate {
        return Err(usage(format!(
            "--pacer-lead-us {} is not below the period at --rate {} Hz ({:.0} µs)",
            args.pacer_lead_us,
            args.rate,
            1e6 / args.rate
        )));
    }
    if let Some(p) = args
        .spin_processes
        .iter()
        .find(|p| !PROCESS_NAMES.contains(&p.as_str()))
    {
        return Err(usage(format!(
            "--spin-processes: unknown process '{p}' (known: {})",
            PROCESS_NAMES.join(", ")
        )));
    }
    if args.pin && args.placement != Placement::Free && args.placement != Placement::Spread {
        return Err(usage(format!(
            "--pin is --placement spread; it contradicts --placement {}",
            args.placement.name()
        )));
    }
    let placement = if args.pin {
        Placement::Spread
    } else {
        args.placement
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let out = std::fs::canonicalize(&out)?;
    let config_path = write_config(args.config.as_deref(), args.rate, &out.join(RESOLVED_FILE))?;
    Ok(Plan {
        rate_hz: args.rate,
        duration: Duration::from_secs_f64(args.duration),
        warmup: Duration::from_secs_f64(args.warmup),
        hot_duration: Duration::from_secs_f64(args.hot_duration),
        out,
        prefix: args.prefix.clone().unwrap_or_else(unique_prefix),
        config_path,
        spin_us: args.spin_us,
        spin_processes: args.spin_processes.clone(),
        placement,
        fifo: args.fifo,
        pacer_lead: Duration::from_micros(args.pacer_lead_us),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}

/// The services' configuration: `base` (or the defaults) in real time at
/// `rate`, one mocap frame per tick, the vehicle integrated at ≥ 1 kHz;
/// written to `path`, which every process of the bench reads.
fn write_config(base: Option<&Path>, rate: f64, path: &Path) -> anyhow::Result<PathBuf> {
    let mut cfg = match base {
        Some(p) => run_config::load(p)?,
        None => Config::default(),
    };
    cfg.experiment.control_rate_hz = rate;
    cfg.mocap.rate_hz = rate;
    cfg.plant.rate_hz = rate * (1000.0 / rate).round().max(1.0);
    cfg.launch.clock = ClockMode::RealTime;
    cfg.launch.max_duration_s = 0.0;
    run_config::write_resolved(&cfg, path, "Written by quad-ilc bench.")
        .context("benchmark configuration")
}

fn bench(args: &Args) -> anyhow::Result<()> {
    let plan = plan(args)?;
    if args.strategy.contains(&Strategy::Spin) {
        let spare = plan.cores.saturating_sub(1);
        let spinners = plan.spin_processes.len();
        if spinners > spare {
            eprintln!(
                "warning: the spin strategy spins {spinners} processes ({}) but this machine has {} cores, {spare} to spare beside the rest of the pipeline: spinners will take turns on a core, and each hop can cost up to the whole spin budget ({} µs) instead of saving a wake-up; pass --spin-processes with at most {spare}",
                plan.spin_processes.join(","),
                plan.cores,
                plan.spin_us,
            );
        }
    }
    let mut machine = machine::Machine::detect();
    eprintln!(
        "quad-ilc bench: {} Hz, {} s per series, strategies {}; {} ({} cores, load {:.2}); output in {}",
        plan.rate_hz,
        plan.duration.as_secs_f64(),
        args.strategy.iter().map(|s| s.name()).collect::<Vec<_>>().join(","),
        machine.cpu_model,
        machine.cores,
        machine.loadavg_at_start[0],
        plan.out.display()
    );
    let period_ns = (1e9 / plan.rate_hz).round() as u64;
    let mut results = Vec::new();
    for &strategy in &args.strategy {
        let phase = Phase {
            plan: &plan,
            strategy,
        };
        eprintln!("[{}] pipeline: five processes, iceoryx2", strategy.name());
        let p = pipeline::run(&phase).context("pipeline run")?;
        let pipeline_result = analysis::analyse(&p.logs, p.window, period_ns);
        let mut learner_update = stats::Dist::new();
        for r in p
            .learner
            .iter()
            .filter(|r| r.origin_ns >= p.window.0 && r.origin_ns <= p.window.1)
        {
            learner_update.record_between(r.receive_ns, r.output_publish_ns);
        }
        eprintln!(
            "[{}] reference: the same chain over loopback UDP",
            strategy.name()
        );
        let u = udp::run(&phase).context("UDP reference run")?;
        let udp_result = analysis::analyse(&u.logs, u.window, period_ns);
        eprintln!("[{}] floor: iceoryx2 ping-pong", strategy.name());
        let ipc = pingpong::run(&phase).context("ping-pong run")?;
        results.push(StrategyResult {
            strategy,
            pipeline: pipeline_result,
            pipeline_cpu: p.cpu,
            learner_update,
            udp: udp_result,
            udp_cpu: u.cpu,
            ipc,
        });
    }
    machine.loadavg_at_end = machine::loadavg();
    report::print_table(&plan, &machine, &results);
    let json = report::write_json(&plan, &machine, &results)?;
    let plots = report::write_plots(&plan, &machine, &results)?;
    eprintln!("wrote {}", json.display());
    for p in plots {
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

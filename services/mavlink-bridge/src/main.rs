//! `mavlink-bridge`: the vehicle process for real hardware — a PX4 autopilot
//! in offboard mode over MAVLink (common dialect).
//!
//! It takes the controller's commands (`command`) and streams them as
//! `SET_ATTITUDE_TARGET` body rates and normalised thrust (see [`frames`] for
//! the conversions), sends its own `HEARTBEAT` at 1 Hz, publishes what the
//! vehicle reports as [`VehicleState`] (`vehicle/state`) and [`VehicleLink`]
//! (`vehicle/link`), and optionally forwards the mocap pose (`mocap`) to
//! PX4's estimator. Only the configured system and component ids are heard.
//!
//! Safety (see [`bridge`]): arming and OFFBOARD only on the operator's start
//! (`operator/command`: the launcher's `s` key, `quad-ilc ctl start`) or, for
//! bench tests, `--arm`/`--offboard`, and only after setpoints have streamed
//! for `mavlink.offboard_warmup_s`; a disarm request once the mission has
//! landed (`mission/status`), which PX4 accepts only on the ground; stale
//! commands stop the stream and command `mavlink.safe_mode`; a lost vehicle
//! heartbeat stops the bridge with exit status 3 (so `quad-ilc launch` stops
//! the whole run, learning included).
//!
//! Bench test without the pipeline: `--test-pattern hover|rates --duration S`
//! streams a fixed command for S seconds after the vehicle's first heartbeat,
//! then behaves exactly as when commands go stale, and exits once the safe
//! mode is acknowledged (or given up on). `hover`: zero rates, thrust g
//! (= `hover_thrust`); `rates`: ω = (0.1, 0.2, 0.3) rad/s FLU, thrust 1.2 g.

mod bridge;
mod frames;
mod link;

use anyhow::Context;
use bridge::{Bridge, Phase, Request};
use clap::ValueEnum;
use link::{Link, Received};
use quad_ilc_core::config::{ClockMode, Config, ConfigError};
use quad_ilc_core::hardware::MocapForward;
use quad_ilc_core::math::GRAVITY;
use quad_ilc_core::mission::{OperatorCommand, Phase as MissionPhase};
use quad_ilc_core::msg::{Command, VehicleLink};
use quad_ilc_kit::{service_args, topic_options, topics, CommonArgs};
use quad_ilc_transport::{mono_ns, Pacer, Publisher};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Period of the bridge's timers (staleness, minimum rate, test pattern), s.
const TICK_S: f64 = 0.002;
/// Period of the `vehicle/link` status samples, s.
const STATUS_PERIOD_S: f64 = 0.1;
/// Period of the progress log line, s.
const LOG_PERIOD_S: f64 = 5.0;
/// Exit status when the vehicle's heartbeat is lost (or never came).
const EXIT_LINK_LOST: u8 = 3;

/// Fixed commands for bench tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Pattern {
    /// Zero body rates, thrust g (PX4 thrust = `mavlink.hover_thrust`).
    Hover,
    /// Body rates (0.1, 0.2, 0.3) rad/s FLU — (0.1, −0.2, −0.3) FRD — and thrust 1.2 g.
    Rates,
}

impl Pattern {
    fn command(self) -> Command {
        let (rates, thrust) = match self {
            Pattern::Hover => ([0.0; 3], GRAVITY),
            Pattern::Rates => ([0.1, 0.2, 0.3], 1.2 * GRAVITY),
        };
        Command {
            thrust_mps2: thrust,
            body_rates: rates,
            ..Command::default()
        }
    }
}

/// The PX4 offboard bridge's own arguments.
#[derive(Debug, clap::Args)]
struct Args {
    /// MAVLink connection (overrides `mavlink.connection`), e.g. udpin:0.0.0.0:14540.
    #[arg(long)]
    connection: Option<String>,
    /// Operator request: arm once setpoints have streamed for `mavlink.offboard_warmup_s`.
    #[arg(long)]
    arm: bool,
    /// Operator request: switch to OFFBOARD once setpoints have streamed for the warm-up.
    #[arg(long)]
    offboard: bool,
    /// Bench test without the pipeline: stream this fixed command instead of the controller's.
    #[arg(long, value_enum)]
    test_pattern: Option<Pattern>,
    /// Length of the test pattern after the vehicle's first heartbeat, s.
    #[arg(long, default_value_t = 5.0)]
    duration: f64,
    /// Rate of the test pattern's commands, Hz.
    #[arg(long, default_value_t = 100.0)]
    test_rate_hz: f64,
}

/// The vehicle's heartbeat was lost or never came.
#[derive(Debug, thiserror::Error)]
#[error("vehicle link lost (see the log above)")]
struct LinkLost;

fn main() -> ExitCode {
    let args = service_args!(Args);
    quad_ilc_kit::init_tracing();
    match run_main(&args.common, &args.own) {
        Ok(()) => {
            tracing::info!("mavlink-bridge stopped");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("mavlink-bridge: error: {e:#}");
            if e.is::<LinkLost>() {
                ExitCode::from(EXIT_LINK_LOST)
            } else {
                ExitCode::from(quad_ilc_kit::exit_code(&e))
            }
        }
    }
}

fn run_main(common: &CommonArgs, args: &Args) -> anyhow::Result<()> {
    quad_ilc_kit::exit_with_parent()?;
    let mut cfg = quad_ilc_kit::load_config(common)?;
    quad_ilc_kit::sched::apply("mavlink-bridge", &cfg.scheduling)?;
    if let Some(c) = &args.connection {
        cfg.mavlink.connection = c.clone();
        cfg.mavlink.validate()?;
    }
    if args.test_pattern.is_none() && cfg.launch.clock == ClockMode::Lockstep {
        return Err(ConfigError::Invalid {
            key: "launch.clock".into(),
            reason: "must be \"real-time\" with vehicle = \"mavlink-bridge\" (a real vehicle cannot run in lockstep)".into(),
        }
        .into());
    }
    if !(args.duration.is_finite() && args.duration >= 0.0) {
        anyhow::bail!("--duration must be a non-negative number of seconds");
    }
    if !(args.test_rate_hz.is_finite() && (1.0..=1000.0).contains(&args.test_rate_hz)) {
        anyhow::bail!("--test-rate-hz must lie in 1..=1000");
    }
    if args.test_pattern.is_some() && 1.0 / args.test_rate_hz >= cfg.mavlink.command_timeout_s {
        anyhow::bail!(
            "--test-rate-hz {} is too slow for mavlink.command_timeout_s = {} s",
            args.test_rate_hz,
            cfg.mavlink.command_timeout_s
        );
    }
    if args.test_pattern.is_some()
        && (args.arm || args.offboard)
        && args.duration < cfg.mavlink.offboard_warmup_s
    {
        tracing::warn!(
            "--duration {} s is shorter than the warm-up of {} s: --arm/--offboard will never be sent",
            args.duration,
            cfg.mavlink.offboard_warmup_s
        );
    }
    run(&cfg, common, args)
}

/// Where commands come from.
enum Source {
    /// The controller, over iceoryx2.
    Pipeline,
    /// A fixed pattern for `duration` seconds after the link came up.
    Pattern {
        pattern: Pattern,
        started: Option<f64>,
        next: f64,
    },
}

fn run(cfg: &Config, common: &CommonArgs, args: &Args) -> anyhow::Result<()> {
    let clock = ClockMode::RealTime;
    let start = Instant::now();
    let start_mono = mono_ns();
    let now = || start.elapsed().as_secs_f64();
    let mut link = Link::open(&cfg.mavlink.connection)?;
    let mut bridge = Bridge::new(
        cfg.mavlink.clone(),
        cfg.experiment.control_rate_hz,
        start_mono,
    );
    if args.arm {
        bridge.request(Request::Arm);
    }
    if args.offboard {
        bridge.request(Request::Offboard);
    }

    let transport = quad_ilc_kit::open_transport("mavlink-bridge", common)?;
    let state_pub = transport.publisher(
        topics::VEHICLE_STATE,
        topic_options(topics::VEHICLE_STATE, clock),
    )?;
    let link_pub = transport.publisher(topics::LINK, topic_options(topics::LINK, clock))?;
    let pipeline = args.test_pattern.is_none();
    let commands = if pipeline {
        Some(transport.subscriber(topics::COMMAND, topic_options(topics::COMMAND, clock))?)
    } else {
        None
    };
    // The operator's start arms and engages OFFBOARD (after the warm-up); the
    // mission's touchdown disarms. Neither ever happens on its own.
    let operator = if pipeline {
        Some(transport.subscriber(topics::OPERATOR, topic_options(topics::OPERATOR, clock))?)
    } else {
        None
    };
    let mission = if pipeline {
        Some(transport.subscriber(
            topics::MISSION_STATUS,
            topic_options(topics::MISSION_STATUS, clock),
        )?)
    } else {
        None
    };
    let mocap = if pipeline && cfg.mavlink.forward_mocap != MocapForward::Off {
        Some(transport.subscriber(topics::MOCAP, topic_options(topics::MOCAP, clock))?)
    } else {
        None
    };
    let reactor = transport.reactor()?;
    // The housekeeping tick (MAVLink socket, heartbeats, setpoint stream) on
    // an absolute grid, not rounded to whole milliseconds.
    let tick = Pacer::new(Duration::from_secs_f64(TICK_S))?;
    let mut waiter = reactor.waiter();
    if let Some(c) = &commands {
        waiter.attach(c)?;
    }
    if let Some(m) = &mocap {
        waiter.attach(m)?;
    }
    if let Some(o) = &operator {
        waiter.attach(o)?;
    }
    if let Some(m) = &mission {
        waiter.attach(m)?;
    }
    waiter.attach_pacer(&tick)?;

    let mut source = match args.test_pattern {
        None => Source::Pipeline,
        Some(pattern) => Source::Pattern {
            pattern,
            started: None,
            next: 0.0,
        },
    };
    tracing::info!(
        connection = %cfg.mavlink.connection,
        target_system = cfg.mavlink.target_system_id,
        target_component = cfg.mavlink.target_component_id,
        hover_thrust = cfg.mavlink.hover_thrust,
        safe_mode = ?cfg.mavlink.safe_mode,
        test_pattern = ?args.test_pattern,
        arm = args.arm,
        offboard = args.offboard,
        "mavlink-bridge running"
    );
    let mut last_status = f64::NEG_INFINITY;
    let mut last_phase = bridge.phase();
    let mut last_log = (0.0, 0u64);
    loop {
        let wake = waiter.wait(Duration::from_secs(1))?;
        let t = now();
        if wake.shutdown() {
            bridge.shutdown(t);
            flush(&mut bridge, &mut link);
            final_status(&link_pub, &mut bridge, t)?;
            return Ok(());
        }
        while let Some(r) = link.try_recv() {
            match r {
                Received::Message(header, message) => {
                    if let Some(mut state) = bridge.on_vehicle(&header, &message, t) {
                        state.header.publish_mono_ns = mono_ns();
                        state_pub.send(&state)?;
                    }
                }
                Received::Closed(why) => {
                    tracing::error!("the MAVLink connection closed: {why}");
                    bridge.shutdown(t);
                    flush(&mut bridge, &mut link);
                    final_status(&link_pub, &mut bridge, t)?;
                    return Err(LinkLost.into());
                }
            }
        }
        if let Some(c) = &commands {
            while let Some(cmd) = c.try_recv()? {
                bridge.on_command(&cmd, t);
            }
        }
        if let Some(m) = &mocap {
            while let Some(sample) = m.try_recv()? {
                bridge.on_mocap(&sample, t);
            }
        }
        if let Some(o) = &operator {
            while let Some(r) = o.try_recv()? {
                if OperatorCommand::of(&r) == OperatorCommand::Start {
                    tracing::warn!(
                        "operator start: arming and OFFBOARD once the setpoints have warmed up"
                    );
                    bridge.request(Request::Arm);
                    bridge.request(Request::Offboard);
                }
            }
        }
        if let Some(m) = &mission {
            while let Some(status) = m.try_recv()? {
                if status.phase() == MissionPhase::Landed {
                    tracing::warn!(outcome = ?status.outcome(), "the mission landed: disarming");
                    bridge.request(Request::Disarm);
                }
            }
        }
        let mut pattern_done = false;
        if let Source::Pattern {
            pattern,
            started,
            next,
        } = &mut source
        {
            if started.is_none() && bridge.phase() != Phase::Waiting {
                *started = Some(t);
                *next = t;
                tracing::info!(
                    "test pattern {pattern:?} for {} s at {} Hz",
                    args.duration,
                    args.test_rate_hz
                );
            }
            if let Some(s) = *started {
                if t - s < args.duration {
                    if t >= *next {
                        bridge.on_command(&pattern.command(), t);
                        let period = 1.0 / args.test_rate_hz;
                        *next = s + ((t - s) / period).floor() * period + period;
                    }
                } else {
                    pattern_done = true;
                }
            }
        }
        bridge.tick(t);
        flush(&mut bridge, &mut link);
        let phase = bridge.phase();
        if phase != last_phase || t - last_status >= STATUS_PERIOD_S {
            publish_status(&link_pub, bridge.link_status(t))?;
            last_status = t;
            last_phase = phase;
        }
        if t - last_log.0 >= LOG_PERIOD_S {
            let rate = (bridge.setpoints_sent - last_log.1) as f64 / (t - last_log.0);
            tracing::info!(
                phase = ?phase,
                setpoints = bridge.setpoints_sent,
                setpoint_rate_hz = format!("{rate:.1}"),
                heartbeats = bridge.heartbeats,
                ignored = bridge.ignored_messages,
                failsafes = bridge.failsafe_count,
                "link"
            );
            last_log = (t, bridge.setpoints_sent);
        }
        if phase == Phase::LinkLost {
            flush(&mut bridge, &mut link);
            final_status(&link_pub, &mut bridge, t)?;
            return Err(LinkLost.into());
        }
        if pattern_done && (bridge.failsafe_settled() || phase == Phase::Idle) {
            pattern_final_status(&link_pub, &mut bridge, t)?;
            tracing::info!(
                setpoints = bridge.setpoints_sent,
                "test pattern finished and the safe mode was commanded"
            );
            return Ok(());
        }
    }
}

fn flush(bridge: &mut Bridge, link: &mut Link) {
    let header = bridge.header();
    for message in bridge.take_outbox() {
        link.send(&header, &message);
    }
}

/// The last status sample; then a pause, because a sample whose publisher is
/// gone before the subscriber reads it is lost with its segment (a loaded
/// machine may take a while to schedule the reader).
fn final_status(out: &Publisher<VehicleLink>, bridge: &mut Bridge, t: f64) -> anyhow::Result<()> {
    publish_status(out, bridge.link_status(t))?;
    std::thread::sleep(Duration::from_millis(300));
    Ok(())
}

/// The end of a test pattern (nobody waits on the bridge to stop): the last
/// status, repeated every 100 ms for a second, so that a reader the machine
/// schedules late still finds it before the segment goes.
fn pattern_final_status(
    out: &Publisher<VehicleLink>,
    bridge: &mut Bridge,
    t: f64,
) -> anyhow::Result<()> {
    for _ in 0..10 {
        publish_status(out, bridge.link_status(t))?;
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

fn publish_status(out: &Publisher<VehicleLink>, mut status: VehicleLink) -> anyhow::Result<()> {
    status.header.publish_mono_ns = mono_ns();
    out.send(&status).context("publishing the link status")?;
    Ok(())
}

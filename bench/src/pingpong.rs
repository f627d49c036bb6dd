//! The transport floor: an iceoryx2 ping-pong between the bench process and a
//! child (the `bench-pong` binary), through the
//! same quad-ilc transport as the pipeline (publish-subscribe plus event
//! notification, the `Waiter`, the pipeline's real-time topic settings), with
//! `Command` samples and the same wake-up strategy.
//!
//! Two series: *paced* (one ping per control period, so both sides sleep
//! between samples as the pipeline's processes do) and *back to back* (the
//! next ping as soon as the pong is in, the classic floor). Each round trip
//! gives two one-way latencies, ping → pong and pong → ping, from the
//! monotonic timestamps the samples carry (the clock is shared by the
//! processes), and the round trip itself.

use crate::procs::{check, cpu_times, cpu_use, fifo_child, pin_child, CpuUse, PinnedThread};
use crate::stats::Dist;
use crate::Placement;
use crate::{HelperArgs, Phase};
use anyhow::{bail, Context};
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::msg::{Command, Header};
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_launcher::{find_binary, ChildSpec, Supervisor};
use quad_ilc_transport::{cleanup_stale, mono_ns, Publisher, Subscriber, Topic, Transport, Waiter};
use std::time::{Duration, Instant};

/// The binary of the pong process.
pub const PONG_BINARY: &str = "bench-pong";

const PING: Topic<Command> = Topic::new("bench/ping");
const PONG: Topic<Command> = Topic::new("bench/pong");
/// `seq` of the ping that stops the pong.
const STOP: u64 = u64::MAX;
/// Longest wait for one pong before it counts as lost.
const PONG_TIMEOUT: Duration = Duration::from_millis(100);

/// Options of both topics: the pipeline's command topic in real time.
fn options() -> quad_ilc_transport::TopicOptions {
    topic_options(topics::COMMAND, ClockMode::RealTime)
}

/// The pong process: echoes every ping, stamped, until the stop ping.
pub fn pong(args: HelperArgs) -> anyhow::Result<()> {
    let transport = Transport::new("bench-pong", &args.prefix)?;
    let pings = transport.subscriber::<Command>(PING, options())?;
    let pongs = transport.publisher::<Command>(PONG, options())?;
    let reactor = transport.reactor()?;
    let mut waiter = reactor.waiter();
    waiter.set_spin(args.spin());
    waiter.attach(&pings)?;
    let end = args.deadline();
    while Instant::now() < end {
        if waiter.wait(Duration::from_millis(200))?.shutdown() {
            break;
        }
        while let Some(mut ping) = pings.try_recv()? {
            let now = mono_ns();
            if ping.header.seq == STOP {
                return Ok(());
            }
            ping.header.origin_mono_ns = ping.header.publish_mono_ns;
            ping.header.publish_mono_ns = now;
            pongs.send(&ping)?;
        }
    }
    Ok(())
}

/// What one ping-pong run measured.
#[derive(Debug, Default)]
pub struct PingPongRun {
    /// One-way latencies back to back (both directions).
    pub hot_one_way: Dist,
    /// Round trips back to back.
    pub hot_rtt: Dist,
    /// One-way latencies, one ping per control period.
    pub paced_one_way: Dist,
    /// Round trips, one ping per control period.
    pub paced_rtt: Dist,
    /// Pings sent (both series).
    pub sent: u64,
    /// Pings without their pong.
    pub lost: u64,
    /// CPU time of the pong process over the paced series.
    pub cpu: Vec<CpuUse>,
    /// True if ping and pong ran pinned to different cores.
    pub pinned: bool,
}

struct Ping<'a> {
    pings: &'a Publisher<Command>,
    pongs: &'a Subscriber<Command>,
    waiter: Waiter<'a, 'a>,
    seq: u64,
}

impl Ping<'_> {
    /// One round trip; records into `one_way`/`rtt`, false if the pong was lost.
    fn round_trip(&mut self, one_way: &mut Dist, rtt: &mut Dist) -> anyhow::Result<bool> {
        self.seq += 1;
        let mut ping = Command {
            header: Header::new(self.seq, self.seq, 0.0, 0.0),
            ..Command::default()
        };
        let sent = mono_ns();
        ping.header.publish_mono_ns = sent;
        self.pings.send(&ping)?;
        let deadline = Instant::now() + PONG_TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let wake = self.waiter.wait(left)?;
            if wake.shutdown() {
                bail!("interrupted");
            }
            while let Some(pong) = self.pongs.try_recv()? {
                let received = mono_ns();
                if pong.header.seq != self.seq {
                    continue; // a late pong of a ping already counted as lost
                }
                one_way.record_between(pong.header.origin_mono_ns, pong.header.publish_mono_ns);
                one_way.record_between(pong.header.publish_mono_ns, received);
                rtt.record_between(sent, received);
                return Ok(true);
            }
            if wake.timed_out() || left.is_zero() {
                return Ok(false);
            }
        }
    }
}

/// Runs both series for `phase`.
pub fn run(phase: &Phase) -> anyhow::Result<PingPongRun> {
    let plan = phase.plan;
    let prefix = format!("{}-pp-{}", plan.prefix, phase.strategy.name());
    cleanup_stale(&prefix).context("cleaning up stale iceoryx2 resources")?;
    let dir = phase.dir("logs");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let spin = phase.spin_us_for("ping-pong");
    let transport = Transport::new("bench-ping", &prefix)?;
    let pings = transport.publisher::<Command>(PING, options())?;
    let pongs = transport.subscriber::<Command>(PONG, options())?;
    let lifetime = 2 * plan.warmup + plan.duration + plan.hot_duration + Duration::from_secs(60);
    let mut group = Supervisor::spawn_all(vec![ChildSpec::new(
        "pong",
        find_binary(PONG_BINARY)?,
        vec![
            "--prefix".into(),
            prefix.clone(),
            "--spin-us".into(),
            spin.to_string(),
            "--lifetime-s".into(),
            lifetime.as_secs_f64().to_string(),
        ],
        dir.join("pong.log"),
    )])?;
    // Spinning peers must not share a core (a spinner holds its core until
    // its spin ends), so the spin ping-pong runs pinned, as iceoryx2's own
    // benchmarks do: ping on core 0, pong on core 1. Event driven, it is
    // placed as the pipeline's hops are: cores 0/1 for `spread`, both on
    // core 0 for `chain`.
    let cores = if spin > 0 || plan.placement == Placement::Spread {
        (plan.cores >= 2).then_some((0, 1))
    } else if plan.placement == Placement::Chain {
        Some((0, 0))
    } else {
        None
    };
    let pinned = cores.is_some();
    let _pin = match cores {
        Some((ping_core, pong_core)) => {
            pin_child(&mut group, "pong", pong_core)?;
            Some(PinnedThread::new(ping_core)?)
        }
        None => None,
    };
    if plan.fifo > 0 {
        fifo_child(&mut group, "pong", plan.fifo)?;
    }
    let reactor = transport.reactor()?;
    let mut waiter = reactor.waiter();
    waiter.set_spin(Duration::from_micros(spin));
    waiter.attach(&pongs)?;
    let mut ping = Ping {
        pings: &pings,
        pongs: &pongs,
        waiter,
        seq: 0,
    };
    let mut out = PingPongRun {
        pinned,
        ..PingPongRun::default()
    };

    // Connected both ways once a round trip succeeds.
    let start = Instant::now();
    let mut scratch = (Dist::new(), Dist::new());
    loop {
        check(&mut group)?;
        if pings.subscriber_count() > 0
            && pongs.publisher_count() > 0
            && ping.round_trip(&mut scratch.0, &mut scratch.1)?
        {
            break;
        }
        if start.elapsed() > Duration::from_secs(20) {
            bail!(
                "the pong process did not answer (see {})",
                dir.join("pong.log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // Warm up, then the paced series, then back to back.
    let period = Duration::from_secs_f64(1.0 / plan.rate_hz);
    series(
        &mut ping,
        plan.warmup,
        Some(period),
        &mut scratch.0,
        &mut scratch.1,
    )?;
    let cpu0 = cpu_times(&mut group);
    let (sent, lost) = series(
        &mut ping,
        plan.duration,
        Some(period),
        &mut out.paced_one_way,
        &mut out.paced_rtt,
    )?;
    let cpu1 = cpu_times(&mut group);
    out.cpu = cpu_use(&cpu0, &cpu1);
    let (hot_sent, hot_lost) = series(
        &mut ping,
        plan.hot_duration,
        None,
        &mut out.hot_one_way,
        &mut out.hot_rtt,
    )?;
    out.sent = sent + hot_sent;
    out.lost = lost + hot_lost;

    pings.send(&Command {
        header: Header::new(STOP, 0, 0.0, 0.0),
        ..Command::default()
    })?;
    if !group.wait_all_exited(Duration::from_secs(5)) {
        group.shutdown(Duration::from_secs(1));
    }
    drop(ping);
    drop(reactor);
    drop(pongs);
    drop(pings);
    drop(transport);
    let _ = cleanup_stale(&prefix);
    Ok(out)
}

/// Round trips for `duration`, one per `period` (`None`: back to back);
/// returns the pings sent and lost.
fn series(
    ping: &mut Ping<'_>,
    duration: Duration,
    period: Option<Duration>,
    one_way: &mut Dist,
    rtt: &mut Dist,
) -> anyhow::Result<(u64, u64)> {
    let begin = Instant::now();
    let (mut sent, mut lost) = (0u64, 0u64);
    let mut k = 0u32;
    while begin.elapsed() < duration {
        if let Some(period) = period {
            let due = begin + period * k;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            k = k.saturating_add(1);
        }
        sent += 1;
        lost += u64::from(!ping.round_trip(one_way, rtt)?);
    }
    Ok((sent, lost))
}

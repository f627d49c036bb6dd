//! `recorder`: records a running pipeline into `recording.mcap` (and `csv/` with `--csv`).
//!
//! It subscribes to every sample stream (vehicle/state, mocap, estimate,
//! command, setpoint, learner/status, correction, learner/identification) with buffers of its own,
//! larger than the services' where it creates the topic, restores the
//! canonical order ([`quad_ilc_recorder::order`]) and hands the samples to a
//! writer thread, so file I/O never holds up the draining of the topics.
//!
//! - Lockstep: the topics block (no sample is ever lost); a recorder that
//!   falls behind slows the pipeline, which is harmless there.
//! - Real time: the control streams overwrite; a sample the recorder missed is
//!   counted as lost, never waited for.
//!
//! Start it before the pipeline: it prints `ready` on stdout once subscribed.
//! When the controller reports the touchdown (the first set point of the
//! landed phase) and every sample up to it is written, it closes the files and prints `complete messages=N lost=M`;
//! it then keeps draining (and discarding) until SIGINT/SIGTERM. Stopped
//! before that, it writes what it has and prints `stopped messages=N lost=M`.

use anyhow::Context;
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_kit::{service_args, service_main, side_pacer, topic_options, topics};
use quad_ilc_recorder::live::{LiveMeta, LiveView};
use quad_ilc_recorder::order::Assembler;
use quad_ilc_recorder::{Recorded, Recording, RecordingMeta, RecordingSummary, Stream};
use quad_ilc_transport::{Message, Subscriber, Topic, Transport, TransportError};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

/// The recorder's own arguments (MCAP for Foxglove, CSV for PlotJuggler).
#[derive(Debug, clap::Args)]
struct Args {
    /// Output folder: recording.mcap and csv/ (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Real time: a tick still incomplete when another stream is this many
    /// ticks ahead is written without its missing samples (counted as lost).
    #[arg(long, default_value_t = 100)]
    give_up_ticks: u64,
    /// Write csv/ (one CSV per stream) beside recording.mcap.
    #[arg(long)]
    csv: bool,
}

/// Queue depth of the recorder's subscriptions on the per-tick topics, where
/// it creates them (it starts before the pipeline).
const TICK_BUFFER: usize = 1024;

fn main() -> ExitCode {
    let args = service_args!(Args);
    service_main("recorder", &args.common, |kit| {
        run(&kit.cfg, &kit.transport, &args.own)
    })
}

/// Subscribes with a larger buffer than the services where the recorder
/// creates the topic; a topic that already exists keeps its own limit.
fn subscribe<T: Message>(
    transport: &Transport,
    topic: Topic<T>,
    clock: ClockMode,
    buffer: usize,
) -> anyhow::Result<Subscriber<T>> {
    let base = topic_options(topic, clock);
    // Real time: polled, read every SIDE_CADENCE (see `run`).
    let open = |opts| match clock {
        ClockMode::RealTime => transport.polled_subscriber(topic, opts),
        ClockMode::Lockstep => transport.subscriber(topic, opts),
    };
    if buffer > base.buffer_size {
        match open(base.with_buffer_size(buffer)) {
            Ok(s) => return Ok(s),
            Err(TransportError::IncompatibleSettings { .. }) => {
                tracing::info!(
                    topic = topic.name(),
                    "topic exists with a smaller buffer; using the services'"
                );
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(open(base)?)
}

/// Hands every sample waiting on `subscriber` to the assembler.
fn drain<T: Message>(
    subscriber: &Subscriber<T>,
    wrap: fn(T) -> Recorded,
    assembler: &mut Assembler,
) -> Result<(), TransportError> {
    while let Some(s) = subscriber.try_recv()? {
        assembler.push(wrap(s));
    }
    Ok(())
}

enum ToWriter {
    Samples(Vec<Recorded>),
    Lost([u64; Stream::COUNT]),
}

fn spawn_writer(
    mut recording: Recording,
) -> (
    mpsc::Sender<ToWriter>,
    JoinHandle<anyhow::Result<RecordingSummary>>,
) {
    let (tx, rx) = mpsc::channel::<ToWriter>();
    let handle = std::thread::spawn(move || -> anyhow::Result<RecordingSummary> {
        for msg in rx {
            match msg {
                ToWriter::Samples(batch) => {
                    for r in &batch {
                        recording.record(r)?;
                    }
                }
                ToWriter::Lost(lost) => {
                    for s in Stream::ALL {
                        recording.note_lost(s, lost[s as usize]);
                    }
                }
            }
        }
        Ok(recording.finish()?)
    });
    (tx, handle)
}

fn report(word: &str, summary: &RecordingSummary) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(
        out,
        "{word} messages={} lost={}",
        summary.total(),
        summary.total_lost()
    );
    let _ = out.flush();
}

fn run(
    cfg: &quad_ilc_core::config::Config,
    transport: &Transport,
    args: &Args,
) -> anyhow::Result<()> {
    let clock = cfg.launch.clock;
    let meta = RecordingMeta::for_config(cfg)?;
    let recording = Recording::create(&args.out, &meta, args.csv)
        .with_context(|| format!("cannot create the recording in {}", args.out.display()))?;
    // The live view, if asked for: refused at once if its address is taken.
    let live = match cfg.launch.live.as_str() {
        "" => None,
        addr => {
            let view = LiveView::start(
                addr,
                &LiveMeta {
                    control_rate_hz: meta.control_rate_hz,
                    nominal_period_s: Maneuver::design(&cfg.maneuver)?.period(),
                    nominal_path: meta.nominal_path.clone(),
                    wall_clock: meta.wall_clock,
                    pose_every: meta.pose_every,
                },
            )?;
            tracing::info!(
                port = view.port(),
                "live view on ws://{}",
                addr_with_port(addr, view.port())
            );
            Some(view)
        }
    };
    let state = subscribe(transport, topics::VEHICLE_STATE, clock, TICK_BUFFER)?;
    let mocap = subscribe(transport, topics::MOCAP, clock, TICK_BUFFER)?;
    let estimate = subscribe(transport, topics::ESTIMATE, clock, TICK_BUFFER)?;
    let command = subscribe(transport, topics::COMMAND, clock, TICK_BUFFER)?;
    let setpoint = subscribe(transport, topics::SETPOINT, clock, 0)?;
    let status = subscribe(transport, topics::LEARNER_STATUS, clock, 0)?;
    let correction = subscribe(transport, topics::CORRECTION, clock, 0)?;
    let identification = subscribe(transport, topics::IDENTIFICATION, clock, 0)?;
    let reactor = transport.reactor()?;
    // Real time: a side consumer, read every SIDE_CADENCE (its subscribers are
    // polled, so no publish wakes it); lockstep: woken by every sample.
    let cadence = side_pacer(clock)?;
    let mut waiter = reactor.waiter();
    match &cadence {
        Some(pacer) => {
            waiter.attach_pacer(pacer)?;
        }
        None => {
            waiter.attach(&state)?;
            waiter.attach(&mocap)?;
            waiter.attach(&estimate)?;
            waiter.attach(&command)?;
            waiter.attach(&setpoint)?;
            waiter.attach(&status)?;
            waiter.attach(&correction)?;
            waiter.attach(&identification)?;
        }
    }
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "ready")?;
        out.flush()?;
    }
    tracing::info!(?clock, out = %args.out.display(), "recorder running");

    let mut assembler = Assembler::new(match clock {
        ClockMode::Lockstep => None,
        ClockMode::RealTime => Some(args.give_up_ticks),
    });
    let (tx, handle) = spawn_writer(recording);
    let mut writer = Some((tx, handle));
    // Set once the files are closed after the run's end.
    let mut closing: Option<JoinHandle<anyhow::Result<RecordingSummary>>> = None;
    let mut ended = false;
    let mut batch = Vec::new();
    loop {
        let wake = waiter.wait(Duration::from_millis(100))?;
        // Tick streams before the learner's: a status of tick k is published
        // before the command of tick k (see `order`).
        drain(&state, Recorded::State, &mut assembler)?;
        drain(&mocap, Recorded::Mocap, &mut assembler)?;
        drain(&estimate, Recorded::Estimate, &mut assembler)?;
        drain(&command, Recorded::Command, &mut assembler)?;
        drain(&setpoint, Recorded::Setpoint, &mut assembler)?;
        drain(&correction, Recorded::Correction, &mut assembler)?;
        drain(&identification, Recorded::Identification, &mut assembler)?;
        drain(&status, Recorded::Status, &mut assembler)?;
        if let Some((tx, _)) = &writer {
            assembler.pop_ready(&mut batch);
            if let Some(live) = &live {
                for r in &batch {
                    live.offer(r);
                }
            }
            if !batch.is_empty()
                && tx
                    .send(ToWriter::Samples(std::mem::take(&mut batch)))
                    .is_err()
            {
                // The writer failed: its error (the cause, what was kept) is the report.
                let (_, handle) = writer.take().expect("writer present");
                return Err(match handle.join() {
                    Ok(Err(e)) => e.context("recording stopped"),
                    Ok(Ok(_)) => anyhow::anyhow!("the writer thread ended early"),
                    Err(_) => anyhow::anyhow!("the writer thread panicked"),
                });
            }
            if assembler.complete() {
                let (tx, handle) = writer.take().expect("writer present");
                let _ = tx.send(ToWriter::Lost(assembler.lost()));
                drop(tx);
                tracing::info!(
                    end_tick = assembler.end(),
                    "run finished; closing the files"
                );
                closing = Some(handle);
                ended = true;
            }
        }
        if let Some(handle) = closing.take_if(|h| h.is_finished()) {
            let summary = handle
                .join()
                .map_err(|_| anyhow::anyhow!("the writer thread panicked"))??;
            report("complete", &summary);
        }
        if wake.shutdown() {
            break;
        }
    }
    if let Some((tx, handle)) = writer.take() {
        assembler.flush(&mut batch);
        let _ = tx.send(ToWriter::Samples(std::mem::take(&mut batch)));
        let _ = tx.send(ToWriter::Lost(assembler.lost()));
        drop(tx);
        closing = Some(handle);
    }
    if let Some(handle) = closing {
        let summary = handle
            .join()
            .map_err(|_| anyhow::anyhow!("the writer thread panicked"))??;
        report(if ended { "complete" } else { "stopped" }, &summary);
    }
    if let Some(live) = live {
        let dropped = live.stop();
        tracing::info!(dropped, "live view stopped");
    }
    Ok(())
}

/// `addr` with its port replaced by `port` (the one bound, for port 0).
fn addr_with_port(addr: &str, port: u16) -> String {
    match addr.rsplit_once(':') {
        Some((host, _)) => format!("{host}:{port}"),
        None => format!("{addr}:{port}"),
    }
}

//! The reference a user would otherwise build: the same chain over loopback
//! UDP. Three relay processes (`mocap-feed`, `observer`, `controller`: the
//! `bench-udp-relay` binary) each receive a
//! datagram, stamp it and send the next sample on; the bench process plays the
//! vehicle, sending a state every control period and receiving the commands.
//!
//! Every datagram has the size of the pipeline's `#[repr(C)]` sample on that
//! hop (`VehicleState`, `MocapSample`, `StateEstimate`, `Command`) and starts
//! with the same 48-byte [`Header`] in its in-memory layout (little-endian);
//! the rest is zero: the relays move bytes, they do not compute. Each stage
//! keeps the same latency log as the services, so [`crate::analysis`] treats
//! both chains alike.

use crate::analysis::ChainLogs;
use crate::procs::{
    check, cpu_times, cpu_use, fifo_child, pin_child, sleep_watching, CpuUse, PinnedThread,
};
use crate::{HelperArgs, Phase};
use anyhow::{bail, Context};
use quad_ilc_core::msg::{Command, Header, MocapSample, StateEstimate, VehicleState};
use quad_ilc_kit::latency::{LatencyLog, LatencyRecord};
use quad_ilc_launcher::{find_binary, ChildSpec, Supervisor};
use quad_ilc_transport::mono_ns;
use std::io::ErrorKind;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The binary of a relay.
pub const RELAY_BINARY: &str = "bench-udp-relay";

/// Bytes of the header at the start of every sample.
pub const HEADER_BYTES: usize = 48;

/// `tick` of the datagram that stops the chain.
const STOP: u64 = u64::MAX;

/// How long a blocking receive waits before looking at the clock again.
const RECV_TIMEOUT: Duration = Duration::from_millis(200);

/// Arguments of `bench-udp-relay`, one relay of the chain (started by the bench).
#[derive(Debug, Clone, clap::Args)]
pub struct RelayArgs {
    /// Stage played: mocap-feed, observer or controller.
    #[arg(long)]
    pub role: String,
    /// Port on 127.0.0.1 of the next stage.
    #[arg(long)]
    pub to_port: u16,
    /// Where to write the port this relay listens on.
    #[arg(long)]
    pub port_file: PathBuf,
    /// Latency log (CSV) written at exit.
    #[arg(long)]
    pub latency_log: PathBuf,
    /// Size of the datagrams sent on, bytes.
    #[arg(long)]
    pub out_bytes: usize,
    /// The bench's prefix, polling and lifetime.
    #[command(flatten)]
    pub helper: HelperArgs,
}

/// Writes `h` into the first [`HEADER_BYTES`] of `buf` as `Header`'s `#[repr(C)]` layout.
pub fn put_header(buf: &mut [u8], h: &Header) {
    let words = [
        h.seq,
        h.tick,
        h.time_s.to_bits(),
        h.capture_time_s.to_bits(),
        h.origin_mono_ns,
        h.publish_mono_ns,
    ];
    for (chunk, w) in buf[..HEADER_BYTES].chunks_exact_mut(8).zip(words) {
        chunk.copy_from_slice(&w.to_le_bytes());
    }
}

/// Reads the header written by [`put_header`]; `None` for a short datagram.
pub fn get_header(buf: &[u8]) -> Option<Header> {
    let word = |i: usize| -> Option<u64> {
        Some(u64::from_le_bytes(
            buf.get(8 * i..8 * i + 8)?.try_into().ok()?,
        ))
    };
    Some(Header {
        seq: word(0)?,
        tick: word(1)?,
        time_s: f64::from_bits(word(2)?),
        capture_time_s: f64::from_bits(word(3)?),
        origin_mono_ns: word(4)?,
        publish_mono_ns: word(5)?,
    })
}

/// A socket received from with the bench's wake-up strategy: poll for up to
/// `spin`, then block. Mode switches happen before the wait, never between a
/// receive and the send that follows it.
#[derive(Debug)]
struct Receiver {
    socket: UdpSocket,
    spin: Duration,
    nonblocking: bool,
}

impl Receiver {
    fn new(socket: UdpSocket, spin: Duration) -> std::io::Result<Self> {
        socket.set_read_timeout(Some(RECV_TIMEOUT))?;
        Ok(Self {
            socket,
            spin,
            nonblocking: false,
        })
    }

    /// The next datagram's length, or `None` after a timeout.
    fn recv(&mut self, buf: &mut [u8]) -> std::io::Result<Option<usize>> {
        if !self.spin.is_zero() {
            if !self.nonblocking {
                self.socket.set_nonblocking(true)?;
                self.nonblocking = true;
            }
            let end = Instant::now() + self.spin;
            loop {
                match self.socket.recv(buf) {
                    Ok(n) => return Ok(Some(n)),
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                    Err(e) => return Err(e),
                }
                if Instant::now() >= end {
                    break;
                }
                std::hint::spin_loop();
            }
            self.socket.set_nonblocking(false)?;
            self.nonblocking = false;
        }
        match self.socket.recv(buf) {
            Ok(n) => Ok(Some(n)),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(None),
            Err(e) => Err(e),
        }
    }
}

fn loopback(port: u16) -> SocketAddr {
    SocketAddr::from((Ipv4Addr::LOCALHOST, port))
}

/// The relay process: receive, stamp, send on; until the stop datagram.
pub fn relay(args: RelayArgs) -> anyhow::Result<()> {
    let socket = UdpSocket::bind(loopback(0)).context("cannot bind a UDP socket")?;
    let port = socket.local_addr()?.port();
    let tmp = args.port_file.with_extension("tmp");
    std::fs::write(&tmp, port.to_string())?;
    std::fs::rename(&tmp, &args.port_file)?;
    let to = loopback(args.to_port);
    let stamp_origin = args.role == "mocap-feed";
    let mut log = LatencyLog::new(Some(args.latency_log.clone()));
    let mut rx = Receiver::new(socket, args.helper.spin())?;
    let mut buf = [0u8; 4096];
    let mut out = vec![0u8; args.out_bytes.max(HEADER_BYTES)];
    let end = args.helper.deadline();
    while Instant::now() < end {
        let Some(n) = rx.recv(&mut buf)? else {
            continue;
        };
        let received = mono_ns();
        let Some(mut header) = get_header(&buf[..n]) else {
            continue;
        };
        let input = header;
        if header.tick == STOP {
            rx.socket.send_to(&buf[..n], to)?;
            break;
        }
        let now = mono_ns();
        if stamp_origin {
            header.origin_mono_ns = now;
        }
        header.publish_mono_ns = now;
        put_header(&mut out, &header);
        rx.socket.send_to(&out, to)?;
        log.record(&input, received, now);
    }
    log.save().context("cannot write the latency log")?;
    Ok(())
}

/// What one UDP chain run produced.
#[derive(Debug)]
pub struct UdpRun {
    /// The four stages.
    pub logs: ChainLogs,
    /// Measurement window, mono ns.
    pub window: (u64, u64),
    /// CPU time per relay process.
    pub cpu: Vec<CpuUse>,
}

/// Runs the UDP chain once for `phase`.
pub fn run(phase: &Phase) -> anyhow::Result<UdpRun> {
    let dir = phase.dir("udp");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let plan = phase.plan;
    let vehicle = UdpSocket::bind(loopback(0)).context("cannot bind a UDP socket")?;
    let vehicle_port = vehicle.local_addr()?.port();
    let lifetime = plan.warmup + plan.duration + Duration::from_secs(30);
    let exe = find_binary(RELAY_BINARY)?;

    // From the end of the chain back, so each relay knows where to send.
    let mut group = Supervisor::new();
    let mut to_port = vehicle_port;
    let stages = [
        ("controller", std::mem::size_of::<Command>()),
        ("observer", std::mem::size_of::<StateEstimate>()),
        ("mocap-feed", std::mem::size_of::<MocapSample>()),
    ];
    for (role, out_bytes) in stages {
        let port_file = dir.join(format!("{role}.port"));
        let log = dir.join(format!("{role}.csv"));
        let _ = std::fs::remove_file(&port_file);
        let _ = std::fs::remove_file(&log);
        let args = vec![
            "--role".to_string(),
            role.into(),
            "--prefix".into(),
            plan.prefix.clone(),
            "--to-port".into(),
            to_port.to_string(),
            "--port-file".into(),
            port_file.display().to_string(),
            "--latency-log".into(),
            log.display().to_string(),
            "--out-bytes".into(),
            out_bytes.to_string(),
            "--spin-us".into(),
            phase.spin_us_for(role).to_string(),
            "--lifetime-s".into(),
            lifetime.as_secs_f64().to_string(),
        ];
        let name = format!("udp-{role}");
        let log = dir.join(format!("{role}.log"));
        group.spawn(ChildSpec::new(&name, exe.clone(), args, log))?;
        if let Some(cpu) = phase.core_for(role) {
            pin_child(&mut group, &name, cpu)?;
        }
        if let Some(priority) = phase.fifo_for(role) {
            fifo_child(&mut group, &name, priority)?;
        }
        to_port = wait_for_port(&mut group, &port_file)?;
    }
    let mocap_port = to_port;

    let stop = Arc::new(AtomicBool::new(false));
    let period = Duration::from_secs_f64(1.0 / plan.rate_hz);
    let vehicle_core = phase.core_for("plant-sim");
    let vehicle_fifo = phase.fifo_for("plant-sim");
    // The vehicle's threads are placed (and prioritised) as plant-sim is.
    let pinned = move || {
        if let Some(priority) = vehicle_fifo {
            quad_ilc_kit::sched::set_fifo(0, priority)?;
        }
        vehicle_core.map(PinnedThread::new).transpose()
    };
    let lead = phase.plan.pacer_lead;
    let sender = {
        let socket = vehicle.try_clone()?;
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("udp-vehicle-send".into())
            .spawn(move || {
                let _pin = pinned()?;
                send_states(socket, loopback(mocap_port), period, lead, &stop)
            })?
    };
    let receiver = {
        let rx = Receiver::new(
            vehicle,
            Duration::from_micros(phase.spin_us_for("plant-sim")),
        )?;
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("udp-vehicle-recv".into())
            .spawn(move || {
                let _pin = pinned()?;
                receive_commands(rx, lifetime, &stop)
            })?
    };

    let measured = (|| -> anyhow::Result<((u64, u64), Vec<CpuUse>)> {
        sleep_watching(&mut group, plan.warmup)?;
        let t0 = mono_ns();
        let cpu0 = cpu_times(&mut group);
        sleep_watching(&mut group, plan.duration)?;
        let t1 = mono_ns();
        let cpu1 = cpu_times(&mut group);
        sleep_watching(&mut group, Duration::from_millis(100))?;
        Ok(((t0, t1), cpu_use(&cpu0, &cpu1)))
    })();
    stop.store(true, Ordering::SeqCst);
    let sent = sender
        .join()
        .map_err(|_| anyhow::anyhow!("UDP sender panicked"))?;
    let vehicle_log = receiver
        .join()
        .map_err(|_| anyhow::anyhow!("UDP receiver panicked"))?;
    let (window, cpu) = measured?;
    sent.context("UDP sender")?;
    let vehicle_log = vehicle_log.context("UDP receiver")?;
    if !group.wait_all_exited(Duration::from_secs(5)) {
        group.shutdown(Duration::from_secs(1));
        bail!("the UDP relays did not stop (logs in {})", dir.display());
    }
    let read = |role: &str| LatencyLog::read(&dir.join(format!("{role}.csv")));
    Ok(UdpRun {
        logs: ChainLogs {
            mocap: read("mocap-feed")?,
            observer: read("observer")?,
            controller: read("controller")?,
            vehicle: vehicle_log,
        },
        window,
        cpu,
    })
}

fn wait_for_port(group: &mut Supervisor, port_file: &Path) -> anyhow::Result<u16> {
    let start = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(port_file) {
            return text
                .trim()
                .parse()
                .with_context(|| format!("bad port in {}", port_file.display()));
        }
        check(group)?;
        if start.elapsed() > Duration::from_secs(10) {
            bail!("no UDP relay came up ({} missing)", port_file.display());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The vehicle's pacing: one `VehicleState`-sized datagram per period, then the stop datagram.
fn send_states(
    socket: UdpSocket,
    to: SocketAddr,
    period: Duration,
    lead: Duration,
    stop: &AtomicBool,
) -> anyhow::Result<()> {
    let mut buf = vec![0u8; std::mem::size_of::<VehicleState>()];
    let start = Instant::now();
    let mut tick = 0u64;
    while !stop.load(Ordering::SeqCst) {
        let due = start + period * u32::try_from(tick).unwrap_or(u32::MAX);
        let now = Instant::now();
        // As plant-sim's pacer: sleep to `lead` before the tick, spin the rest.
        if due > now + lead {
            std::thread::sleep(due - now - lead);
        }
        while Instant::now() < due && !lead.is_zero() {
            std::hint::spin_loop();
        }
        if lead.is_zero() && due > Instant::now() {
            std::thread::sleep(due - Instant::now());
        }
        let mut header = Header::new(tick, tick, tick as f64 * period.as_secs_f64(), f64::NAN);
        header.publish_mono_ns = mono_ns();
        put_header(&mut buf, &header);
        socket.send_to(&buf, to)?;
        tick += 1;
    }
    put_header(&mut buf, &Header::new(STOP, STOP, 0.0, 0.0));
    socket.send_to(&buf, to)?;
    Ok(())
}

/// The vehicle's receiving side: records every command until the stop
/// datagram (or, once stopping, until the chain has been silent for a second).
fn receive_commands(
    mut rx: Receiver,
    lifetime: Duration,
    stop: &AtomicBool,
) -> anyhow::Result<Vec<LatencyRecord>> {
    let mut records = Vec::with_capacity(LatencyLog::CAPACITY);
    let mut buf = [0u8; 4096];
    let end = Instant::now() + lifetime;
    let mut last = Instant::now();
    while Instant::now() < end {
        let Some(n) = rx.recv(&mut buf)? else {
            if stop.load(Ordering::SeqCst) && last.elapsed() > Duration::from_secs(1) {
                break;
            }
            continue;
        };
        last = Instant::now();
        let received = mono_ns();
        let Some(header) = get_header(&buf[..n]) else {
            continue;
        };
        if header.tick == STOP {
            break;
        }
        if records.len() < records.capacity() {
            records.push(LatencyRecord {
                tick: header.tick,
                origin_ns: header.origin_mono_ns,
                input_publish_ns: header.publish_mono_ns,
                receive_ns: received,
                output_publish_ns: 0,
            });
        }
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_layout_is_the_repr_c_one() {
        use std::mem::{offset_of, size_of};
        assert_eq!(size_of::<Header>(), HEADER_BYTES);
        assert_eq!(offset_of!(Header, tick), 8);
        assert_eq!(offset_of!(Header, origin_mono_ns), 32);
        assert_eq!(offset_of!(Header, publish_mono_ns), 40);
        assert_eq!(offset_of!(Command, header), 0);
        assert_eq!(offset_of!(VehicleState, header), 0);
        assert_eq!(offset_of!(MocapSample, header), 0);
        assert_eq!(offset_of!(StateEstimate, header), 0);
    }

    #[test]
    fn headers_round_trip() {
        let mut h = Header::new(1, 2, 0.25, f64::NAN);
        h.origin_mono_ns = 7;
        h.publish_mono_ns = u64::MAX - 1;
        let mut buf = [0u8; 64];
        put_header(&mut buf, &h);
        let back = get_header(&buf).unwrap();
        assert_eq!((back.seq, back.tick, back.time_s), (1, 2, 0.25));
        assert!(back.capture_time_s.is_nan());
        assert_eq!(
            (back.origin_mono_ns, back.publish_mono_ns),
            (7, u64::MAX - 1)
        );
        assert!(get_header(&buf[..40]).is_none());
    }
}

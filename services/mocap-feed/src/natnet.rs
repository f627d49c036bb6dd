//! Source `natnet`: OptiTrack Motive's NatNet data stream (bitstream 3.x/4.x).
//!
//! [`decode_packet`] parses one `NAT_FRAMEOFDATA` (message 7) packet, section
//! by section as NaturalPoint's own depacketizer does (counts, not the 4.1
//! per-section byte counts): frame number, marker sets, legacy markers, rigid
//! bodies (id, position, quaternion `qx qy qz qw`, mean error, params with the
//! tracking-valid bit 0x01), skeletons, assets (4.1+), labeled markers, force
//! plates, devices, and the suffix (timecode, timestamp, hi-res stamps, 4.x
//! precision timestamp, params). All little-endian.
//!
//! [`Tracker`] turns the configured rigid body of each frame into the same
//! [`MocapSample`] as the simulated source: pose in the project's world frame
//! (Y-up: world = (x, −z, y); Z-up: unchanged), `tracked` from the valid bit,
//! capture time from the frame timestamp (or the arrival) minus the configured
//! latency. It counts dropped frames (gaps in the frame numbers), late and
//! out-of-order frames, and reports tracking loss.
//!
//! [`run`] is the UDP receiver: multicast (group joined on the configured
//! interface) or unicast, on the data port (1511 by default).

use anyhow::Context;
use quad_ilc_core::config::ClockMode;
use quad_ilc_core::hardware::{CaptureTime, NatNetConfig, UpAxis};
use quad_ilc_core::msg::{Header, MocapSample};
use quad_ilc_kit::{topics, ServiceKit};
use quad_ilc_transport::{mono_ns, shutdown_requested};
use std::io::ErrorKind;
use std::net::{SocketAddrV4, UdpSocket};
use std::time::{Duration, Instant};

/// Message id of a frame of mocap data.
pub const NAT_FRAMEOFDATA: u16 = 7;

/// Largest count of anything in a frame accepted as plausible.
const MAX_COUNT: i32 = 100_000;

/// One rigid body of a frame, as streamed (server frame, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBody {
    /// Streaming id.
    pub id: i32,
    /// Position x, y, z, m.
    pub position: [f32; 3],
    /// Orientation `qx, qy, qz, qw`.
    pub orientation: [f32; 4],
    /// Mean marker error, m.
    pub mean_error: f32,
    /// Params bit 0x01: tracked in this frame.
    pub tracking_valid: bool,
}

/// The parts of a frame the feed uses.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// Frame number of the server.
    pub frame_number: i32,
    /// Top-level rigid bodies (not skeleton bones or asset bodies).
    pub rigid_bodies: Vec<RigidBody>,
    /// SMPTE timecode and subframe.
    pub timecode: (u32, u32),
    /// Timestamp, s since the server started.
    pub timestamp: f64,
    /// Hi-res camera mid-exposure, data-received and transmit stamps (3.0+), server clock ticks.
    pub stamps: [u64; 3],
    /// Frame params (0x01 recording, 0x02 tracked models changed).
    pub params: i16,
}

/// Why a packet could not be decoded.
#[derive(Debug, Clone, PartialEq)]
pub enum DecodeError {
    /// Fewer bytes than the layout needs.
    Truncated {
        /// Section being read.
        section: &'static str,
        /// Offset in the packet.
        offset: usize,
        /// Packet length.
        len: usize,
    },
    /// A count that cannot be right.
    BadCount {
        /// Section being read.
        section: &'static str,
        /// The count.
        count: i32,
    },
    /// The header's byte count exceeds the datagram.
    Length {
        /// Bytes announced.
        announced: usize,
        /// Bytes present.
        available: usize,
    },
}

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecodeError::Truncated {
                section,
                offset,
                len,
            } => write!(
                f,
                "truncated {section} at byte {offset} (packet of {len} bytes)"
            ),
            DecodeError::BadCount { section, count } => {
                write!(f, "implausible {section} count {count}")
            }
            DecodeError::Length {
                announced,
                available,
            } => write!(
                f,
                "header announces {announced} payload bytes, datagram has {available}"
            ),
        }
    }
}

impl std::error::Error for DecodeError {}

/// A little-endian reader over one packet.
struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
    section: &'static str,
    /// Every section's count is followed by its byte count (4.1+).
    sizes: bool,
}

/// `fn i32(&mut self) -> Result<i32, DecodeError>` and so on: the next value
/// of each type, little endian.
macro_rules! le_readers {
    ($($t:ident),*) => {
        $(fn $t(&mut self) -> Result<$t, DecodeError> {
            self.bytes().map($t::from_le_bytes)
        })*
    };
}

impl<'a> Reader<'a> {
    fn truncated(&self) -> DecodeError {
        DecodeError::Truncated {
            section: self.section,
            offset: self.at,
            len: self.buf.len(),
        }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let s = self
            .buf
            .get(self.at..self.at + n)
            .ok_or_else(|| self.truncated())?;
        self.at += n;
        Ok(s)
    }
    fn skip(&mut self, n: usize) -> Result<(), DecodeError> {
        self.take(n).map(|_| ())
    }
    /// The next `N` bytes.
    fn bytes<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        Ok(self.take(N)?.try_into().unwrap_or([0; N]))
    }
    le_readers!(i16, u16, i32, u32, u64, f32, f64);
    /// A count, checked for plausibility against the bytes left (`min_size` per item).
    fn count(&mut self, min_size: usize) -> Result<usize, DecodeError> {
        let n = self.i32()?;
        let left = self.buf.len().saturating_sub(self.at);
        if !(0..=MAX_COUNT).contains(&n) || (n as usize) * min_size > left {
            return Err(DecodeError::BadCount {
                section: self.section,
                count: n,
            });
        }
        Ok(n as usize)
    }
    /// The start of the section `name`: its count (see [`Reader::count`]),
    /// then its byte count where the version has one (skipped).
    fn section(&mut self, name: &'static str, min_size: usize) -> Result<usize, DecodeError> {
        self.section = name;
        let n = self.count(min_size)?;
        if self.sizes {
            self.skip(4)?;
        }
        Ok(n)
    }
    /// A count, then that many items of `size` bytes (skipped).
    fn skip_items(&mut self, size: usize) -> Result<(), DecodeError> {
        let n = self.count(size)?;
        self.skip(size * n)
    }
    /// A null-terminated string (skipped).
    fn skip_cstr(&mut self) -> Result<(), DecodeError> {
        let rest = self.buf.get(self.at..).unwrap_or(&[]);
        match rest.iter().position(|&b| b == 0) {
            Some(n) => self.skip(n + 1),
            None => Err(self.truncated()),
        }
    }
    fn rigid_body(&mut self) -> Result<RigidBody, DecodeError> {
        let id = self.i32()?;
        let position = [self.f32()?, self.f32()?, self.f32()?];
        let orientation = [self.f32()?, self.f32()?, self.f32()?, self.f32()?];
        let mean_error = self.f32()?;
        let params = self.i16()?;
        Ok(RigidBody {
            id,
            position,
            orientation,
            mean_error,
            tracking_valid: params & 0x01 != 0,
        })
    }
}

/// Size of a rigid body in a 3.x/4.x frame: id, position, quaternion, error, params.
const RIGID_BODY_BYTES: usize = 4 + 12 + 16 + 4 + 2;

/// Decodes one NatNet packet of bitstream `version` (major, minor, 3.0–4.x).
/// Returns `Ok(None)` for messages other than a frame of data.
pub fn decode_packet(packet: &[u8], version: (u8, u8)) -> Result<Option<Frame>, DecodeError> {
    let (major, minor) = version;
    // 4.1 added a byte count after every section's count (unused, as by NaturalPoint's client).
    let sizes = major > 4 || (major == 4 && minor >= 1);
    let mut r = Reader {
        buf: packet,
        at: 0,
        section: "header",
        sizes,
    };
    let id = r.u16()?;
    let announced = usize::from(r.u16()?);
    if id != NAT_FRAMEOFDATA {
        return Ok(None);
    }
    if announced > packet.len() - 4 {
        return Err(DecodeError::Length {
            announced,
            available: packet.len() - 4,
        });
    }
    let mut r = Reader {
        buf: &packet[..4 + announced],
        at: 4,
        section: "frame number",
        sizes,
    };
    let mut frame = Frame {
        frame_number: r.i32()?,
        ..Frame::default()
    };

    for _ in 0..r.section("marker sets", 5)? {
        r.skip_cstr()?;
        r.skip_items(12)?;
    }

    let n = r.section("legacy markers", 12)?;
    r.skip(12 * n)?;

    for _ in 0..r.section("rigid bodies", RIGID_BODY_BYTES)? {
        frame.rigid_bodies.push(r.rigid_body()?);
    }

    // Skeletons: id, bones.
    for _ in 0..r.section("skeletons", 8)? {
        r.skip(4)?;
        r.skip_items(RIGID_BODY_BYTES)?;
    }

    if sizes {
        for _ in 0..r.section("assets", 12)? {
            r.skip(4)?;
            r.skip_items(RIGID_BODY_BYTES)?;
            // Asset markers: id, position, size, params, residual.
            r.skip_items(26)?;
        }
    }

    // id, position, size, params, residual (3.0+).
    let n = r.section("labeled markers", 26)?;
    r.skip(26 * n)?;

    for section in ["force plates", "devices"] {
        for _ in 0..r.section(section, 8)? {
            r.skip(4)?;
            for _ in 0..r.count(4)? {
                r.skip_items(4)?;
            }
        }
    }

    r.section = "suffix";
    frame.timecode = (r.u32()?, r.u32()?);
    frame.timestamp = r.f64()?;
    frame.stamps = [r.u64()?, r.u64()?, r.u64()?];
    if major >= 4 {
        // Precision timestamp (seconds, fraction); 0 when the server has none.
        r.skip(8)?;
    }
    frame.params = r.i16()?;
    Ok(Some(frame))
}

/// A rigid body's pose converted to the project's world frame: position (m) and
/// attitude `[w, x, y, z]`, body to world.
///
/// Y-up: the map (x, y, z) ↦ (x, −z, y) is a rotation (+90° about x), applied to
/// the position and by conjugation to the attitude, whose vector part maps the
/// same way: (qx, qy, qz) ↦ (qx, −qz, qy).
pub fn to_world(body: &RigidBody, up: UpAxis) -> ([f64; 3], [f64; 4]) {
    let [x, y, z] = body.position.map(f64::from);
    let [qx, qy, qz, qw] = body.orientation.map(f64::from);
    let (p, v) = match up {
        UpAxis::Y => ([x, -z, y], [qx, -qz, qy]),
        UpAxis::Z => ([x, y, z], [qx, qy, qz]),
    };
    let norm = (qw * qw + v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let q = if norm > 1e-6 && norm.is_finite() {
        let s = if qw < 0.0 { -1.0 / norm } else { 1.0 / norm };
        [qw * s, v[0] * s, v[1] * s, v[2] * s]
    } else {
        [f64::NAN; 4]
    };
    (p, q)
}

/// Counters of the NatNet source.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Datagrams received.
    pub datagrams: u64,
    /// Frames decoded.
    pub frames: u64,
    /// Samples published.
    pub published: u64,
    /// Frames missing from the sequence (frame-number gaps).
    pub dropped: u64,
    /// Frames delivered later than `late_after_s` after capture, or out of order.
    pub late: u64,
    /// Frames older than one already published (discarded).
    pub out_of_order: u64,
    /// Published samples without tracking.
    pub untracked: u64,
    /// Frames without the configured rigid body.
    pub missing_body: u64,
    /// Packets that failed to decode.
    pub malformed: u64,
}

impl std::fmt::Display for Counters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "frames={} published={} dropped={} late={} out_of_order={} untracked={} missing_body={} malformed={}",
            self.frames,
            self.published,
            self.dropped,
            self.late,
            self.out_of_order,
            self.untracked,
            self.missing_body,
            self.malformed
        )
    }
}

/// How fast the timestamp-to-local offset may grow, s/s: absorbs a server clock
/// up to 100 ppm slower than ours (the offset otherwise only ever decreases).
const OFFSET_DRIFT: f64 = 1e-4;

/// Frames of the configured rigid body → [`MocapSample`]s, with the counters.
#[derive(Debug)]
pub struct Tracker {
    cfg: NatNetConfig,
    version: (u8, u8),
    control_rate_hz: f64,
    /// Arrival time (local, s) of the first frame: experiment time 0.
    epoch: Option<f64>,
    last_frame: Option<i64>,
    /// Added to server frame numbers so published ones never go back (server restarts).
    frame_offset: i64,
    offset: Option<(f64, f64)>,
    tracked: Option<bool>,
    lost_since: u64,
    warned_missing: bool,
    seq: u64,
    /// The counters.
    pub counters: Counters,
}

impl Tracker {
    /// A tracker for `cfg` (validated) in a pipeline at `control_rate_hz`.
    pub fn new(cfg: NatNetConfig, control_rate_hz: f64) -> anyhow::Result<Self> {
        let version = cfg.version()?;
        Ok(Self {
            cfg,
            version,
            control_rate_hz,
            epoch: None,
            last_frame: None,
            frame_offset: 0,
            offset: None,
            tracked: None,
            lost_since: 0,
            warned_missing: false,
            seq: 0,
            counters: Counters::default(),
        })
    }

    /// Processes one datagram that arrived at local time `arrival` (s, monotonic).
    /// Returns the sample to publish, if any.
    pub fn on_datagram(&mut self, packet: &[u8], arrival: f64) -> Option<MocapSample> {
        self.counters.datagrams += 1;
        let frame = match decode_packet(packet, self.version) {
            Ok(Some(f)) => f,
            Ok(None) => return None,
            Err(e) => {
                self.counters.malformed += 1;
                if self.counters.malformed == 1 || self.counters.malformed.is_multiple_of(1000) {
                    tracing::warn!(
                        malformed = self.counters.malformed,
                        "undecodable NatNet packet (is natnet.stream_version = {:?} right?): {e}",
                        self.cfg.stream_version
                    );
                }
                return None;
            }
        };
        self.counters.frames += 1;
        let number = i64::from(frame.frame_number);
        if let Some(last) = self.last_frame {
            if number <= last {
                if last - number > 1000 {
                    // A new take or a restarted server: continue the numbering.
                    tracing::warn!(from = last, to = number, "NatNet frame numbers restarted");
                    self.frame_offset += last + 1 - number;
                    self.offset = None;
                } else {
                    self.counters.out_of_order += 1;
                    self.counters.late += 1;
                    return None;
                }
            } else if number > last + 1 {
                self.counters.dropped += (number - last - 1) as u64;
            }
        }
        self.last_frame = Some(number);
        let epoch = *self.epoch.get_or_insert(arrival);
        let t = arrival - epoch;

        // Capture time, experiment clock.
        let capture_local = match self.cfg.capture_time {
            CaptureTime::Arrival => arrival,
            CaptureTime::Timestamp => {
                let sample = arrival - frame.timestamp;
                let est = match self.offset {
                    Some((off, at)) => (off + OFFSET_DRIFT * (arrival - at)).min(sample),
                    None => sample,
                };
                self.offset = Some((est, arrival));
                frame.timestamp + est
            }
        };
        let capture = (capture_local - self.cfg.latency_s - epoch).min(t);
        if t - capture > self.cfg.late_after_s {
            self.counters.late += 1;
        }

        let body = frame
            .rigid_bodies
            .iter()
            .find(|b| b.id == self.cfg.rigid_body_id);
        if body.is_none() {
            self.counters.missing_body += 1;
            if !self.warned_missing {
                let ids: Vec<i32> = frame.rigid_bodies.iter().map(|b| b.id).collect();
                tracing::warn!(
                    "rigid body {} is not in the NatNet stream (ids in this frame: {ids:?})",
                    self.cfg.rigid_body_id
                );
                self.warned_missing = true;
            }
        }
        let pose = body.map(|b| (b.tracking_valid, to_world(b, self.cfg.up_axis)));
        let (tracked, position, attitude) = match pose {
            Some((true, (p, q))) if p.iter().chain(q.iter()).all(|v| v.is_finite()) => (true, p, q),
            _ => (false, [0.0; 3], [1.0, 0.0, 0.0, 0.0]),
        };
        self.report_tracking(tracked, number);
        if !tracked {
            self.counters.untracked += 1;
        }
        let tick = (t * self.control_rate_hz).round().max(0.0) as u64;
        let sample = MocapSample {
            header: Header::new(self.seq, tick, t, capture),
            frame: (number + self.frame_offset).max(0) as u64,
            position,
            attitude,
            tracked: u32::from(tracked),
            reserved: 0,
        };
        self.seq += 1;
        self.counters.published += 1;
        Some(sample)
    }

    fn report_tracking(&mut self, tracked: bool, frame: i64) {
        match (self.tracked, tracked) {
            (Some(true) | None, false) => {
                tracing::warn!(frame, "rigid body {} not tracked", self.cfg.rigid_body_id);
                self.lost_since = self.counters.frames;
            }
            (Some(false), true) => tracing::info!(
                frame,
                frames_lost = self.counters.frames - self.lost_since,
                "rigid body {} tracked again",
                self.cfg.rigid_body_id
            ),
            (None, true) => tracing::info!(frame, "rigid body {} tracked", self.cfg.rigid_body_id),
            _ => {}
        }
        self.tracked = Some(tracked);
    }
}

/// Opens the data socket: bound to the data port, the multicast group joined
/// on `local_address` (or unicast on `local_address`).
fn open_socket(cfg: &NatNetConfig) -> anyhow::Result<UdpSocket> {
    let local = cfg.local();
    let socket = match cfg.group() {
        Some(group) => {
            let s = UdpSocket::bind(SocketAddrV4::new(
                std::net::Ipv4Addr::UNSPECIFIED,
                cfg.data_port,
            ))
            .with_context(|| format!("cannot bind the NatNet data port {}", cfg.data_port))?;
            s.join_multicast_v4(&group, &local)
                .with_context(|| format!("cannot join the multicast group {group} on {local}"))?;
            s
        }
        None => UdpSocket::bind(SocketAddrV4::new(local, cfg.data_port))
            .with_context(|| format!("cannot bind {local}:{}", cfg.data_port))?,
    };
    Ok(socket)
}

/// Runs the NatNet source until SIGINT/SIGTERM.
pub fn run(kit: &ServiceKit) -> anyhow::Result<()> {
    let cfg = &kit.cfg;
    if cfg.launch.clock != ClockMode::RealTime {
        anyhow::bail!("the natnet source needs launch.clock = \"real-time\"");
    }
    let nn = &cfg.natnet;
    let mut tracker = Tracker::new(nn.clone(), cfg.experiment.control_rate_hz)?;
    let socket = open_socket(nn)?;
    // Wakes the loop for shutdown, silence and counter reports.
    socket.set_read_timeout(Some(Duration::from_millis(20)))?;
    let out = kit.publisher(topics::MOCAP)?;
    kit.wait_for_subscribers(&[(&out, 1)])?;
    // Frames queued while the pipeline connected are old: start from the next one.
    let mut buf = vec![0u8; 65536];
    socket.set_nonblocking(true)?;
    let mut stale = 0u64;
    while socket.recv_from(&mut buf).is_ok() {
        stale += 1;
    }
    socket.set_nonblocking(false)?;
    if stale > 0 {
        tracing::info!(stale, "discarded the datagrams queued before the start");
    }
    tracing::info!(
        group = %nn.multicast_group,
        local = %nn.local_address,
        port = nn.data_port,
        version = %nn.stream_version,
        rigid_body = nn.rigid_body_id,
        up_axis = ?nn.up_axis,
        "mocap-feed running (source natnet)"
    );
    let start = Instant::now();
    let mut last_frame_at: Option<f64> = None;
    let mut silent = false;
    let mut last_report = 0.0;
    loop {
        if shutdown_requested() {
            tracing::info!("natnet: {}", tracker.counters);
            return Ok(());
        }
        let received = socket.recv_from(&mut buf);
        let now = start.elapsed().as_secs_f64();
        match received {
            Ok((n, _from)) => {
                if let Some(mut sample) = tracker.on_datagram(&buf[..n], now) {
                    if silent {
                        tracing::info!("NatNet frames are back");
                        silent = false;
                    }
                    last_frame_at = Some(now);
                    let mono = mono_ns();
                    sample.header.origin_mono_ns = mono;
                    sample.header.publish_mono_ns = mono;
                    out.send(&sample)?;
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) => {}
            Err(e) => return Err(e).context("receiving NatNet data"),
        }
        if let Some(at) = last_frame_at {
            if !silent && now - at > nn.silence_timeout_s {
                tracing::warn!("no NatNet frame for {:.2} s", now - at);
                silent = true;
            }
        }
        if now - last_report >= nn.report_interval_s {
            tracing::info!("natnet: {}", tracker.counters);
            last_report = now;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames written by `tests/peers/natnet_encoder.py fixture` (see
    /// `tests/fixtures/natnet-frames.json` for what they hold).
    const FRAME_3_1: &[u8] = include_bytes!("../../../tests/fixtures/natnet-3.1-frame.bin");
    const FRAME_4_0: &[u8] = include_bytes!("../../../tests/fixtures/natnet-4.0-frame.bin");
    const FRAME_4_1: &[u8] = include_bytes!("../../../tests/fixtures/natnet-4.1-frame.bin");

    fn check_fixture(frame: &Frame) {
        assert_eq!(frame.frame_number, 4242);
        assert_eq!(frame.timecode, (0x0102_0304, 5));
        assert_eq!(frame.timestamp, 12.5);
        assert_eq!(frame.stamps, [1_000_000, 1_000_500, 1_001_000]);
        assert_eq!(frame.params, 1);
        assert_eq!(frame.rigid_bodies.len(), 3);
        let b = frame.rigid_bodies.iter().find(|b| b.id == 7).unwrap();
        assert_eq!(b.position, [0.5, 1.25, -0.75]);
        assert_eq!(b.orientation, [0.5, -0.5, 0.5, 0.5]);
        assert_eq!(b.mean_error, 0.000_5);
        assert!(b.tracking_valid);
        let lost = frame.rigid_bodies.iter().find(|b| b.id == 3).unwrap();
        assert!(!lost.tracking_valid);
        assert_eq!(frame.rigid_bodies[2].id, 11);
    }

    #[test]
    fn decodes_the_encoders_frames_of_every_version() {
        for (bytes, version) in [
            (FRAME_3_1, (3, 1)),
            (FRAME_4_0, (4, 0)),
            (FRAME_4_1, (4, 1)),
        ] {
            let frame = decode_packet(bytes, version)
                .unwrap_or_else(|e| panic!("{version:?}: {e}"))
                .unwrap();
            check_fixture(&frame);
        }
    }

    #[test]
    fn the_wrong_version_is_an_error_not_garbage() {
        // A 4.1 frame (with section sizes) read as 3.1 runs off its layout.
        let r = decode_packet(FRAME_4_1, (3, 1));
        assert!(r.is_err() || r.unwrap().unwrap().rigid_bodies.iter().all(|b| b.id != 7));
    }

    #[test]
    fn truncated_and_foreign_packets() {
        for cut in [3, 8, 40, 300, FRAME_4_1.len() - 5] {
            let mut p = FRAME_4_1[..cut].to_vec();
            if p.len() >= 4 {
                let n = (p.len() - 4) as u16;
                p[2..4].copy_from_slice(&n.to_le_bytes());
            }
            assert!(decode_packet(&p, (4, 1)).is_err(), "cut at {cut}");
        }
        // (The end-of-data tag after the params is not needed.)
        // A header announcing more than the datagram holds.
        let mut p = FRAME_4_1.to_vec();
        p.truncate(p.len() - 10);
        assert!(matches!(
            decode_packet(&p, (4, 1)),
            Err(DecodeError::Length { .. })
        ));
        // NAT_MODELDEF (5) is not a frame.
        let mut p = FRAME_4_1.to_vec();
        p[0] = 5;
        assert_eq!(decode_packet(&p, (4, 1)), Ok(None));
    }

    #[test]
    fn y_up_becomes_z_up() {
        let b = RigidBody {
            id: 1,
            position: [0.5, 1.25, -0.75],
            // 90° about Motive's y (up): a yaw.
            orientation: [
                0.0,
                std::f32::consts::FRAC_1_SQRT_2,
                0.0,
                std::f32::consts::FRAC_1_SQRT_2,
            ],
            mean_error: 0.0,
            tracking_valid: true,
        };
        let (p, q) = to_world(&b, UpAxis::Y);
        assert_eq!(p, [0.5, 0.75, 1.25]);
        // The same yaw about the world's z.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        for (a, e) in q.iter().zip([s, 0.0, 0.0, s]) {
            assert!((a - e).abs() < 1e-7, "{q:?}");
        }
        let (p, _) = to_world(&b, UpAxis::Z);
        assert_eq!(p, [0.5, 1.25, -0.75]);
    }

    fn with_frame_number(n: i32) -> Vec<u8> {
        let mut p = FRAME_4_1.to_vec();
        p[4..8].copy_from_slice(&n.to_le_bytes());
        p
    }

    fn tracker() -> Tracker {
        let cfg = NatNetConfig {
            rigid_body_id: 7,
            ..NatNetConfig::default()
        };
        Tracker::new(cfg, 200.0).unwrap()
    }

    #[test]
    fn gaps_are_dropped_frames_and_old_frames_are_discarded() {
        let mut t = tracker();
        for (i, n) in [10, 11, 14, 13, 15].into_iter().enumerate() {
            t.on_datagram(&with_frame_number(n), 1.0 + i as f64 * 0.005);
        }
        assert_eq!(t.counters.frames, 5);
        assert_eq!(t.counters.published, 4);
        assert_eq!(t.counters.dropped, 2);
        assert_eq!(t.counters.out_of_order, 1);
    }

    #[test]
    fn samples_carry_the_converted_pose_and_times() {
        let mut t = tracker();
        let s = t.on_datagram(&with_frame_number(100), 3.0).unwrap();
        assert_eq!(s.tracked, 1);
        assert_eq!(s.frame, 100);
        assert_eq!(s.position, [0.5, 0.75, 1.25]);
        assert_eq!(s.header.time_s, 0.0);
        assert_eq!(s.header.capture_time_s, 0.0);
        // The same timestamp arriving 30 ms later: late by the offset estimate.
        let s = t.on_datagram(&with_frame_number(101), 3.03).unwrap();
        assert!((s.header.time_s - 0.03).abs() < 1e-12);
        assert!(s.header.capture_time_s <= 1e-5);
        assert_eq!(t.counters.late, 1);
    }

    #[test]
    fn a_missing_or_untracked_body_is_an_untracked_sample() {
        let cfg = NatNetConfig {
            rigid_body_id: 3,
            ..NatNetConfig::default()
        };
        let mut t = Tracker::new(cfg, 200.0).unwrap();
        let s = t.on_datagram(FRAME_4_1, 0.0).unwrap();
        assert_eq!((s.tracked, s.attitude), (0, [1.0, 0.0, 0.0, 0.0]));
        let cfg = NatNetConfig {
            rigid_body_id: 99,
            ..NatNetConfig::default()
        };
        let mut t = Tracker::new(cfg, 200.0).unwrap();
        assert_eq!(t.on_datagram(FRAME_4_1, 0.0).unwrap().tracked, 0);
        assert_eq!(t.counters.missing_body, 1);
    }
}

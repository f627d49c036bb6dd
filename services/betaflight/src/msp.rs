//! A minimal MSP (MultiWii Serial Protocol) v1 client: `$M<` requests and
//! `$M>` / `$M!` replies, over any byte stream: [`Link`] opens SITL's TCP
//! port or a flight controller's serial port (USB or a UART).

use anyhow::Context;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Longest a single read of a [`Link`] blocks (bounds every wait).
pub const READ_SLICE: Duration = Duration::from_millis(20);

/// `MSP_MODE_RANGES`: the mode activation ranges.
pub const MODE_RANGES: u8 = 34;
/// `MSP_MODE_RANGES_EXTRA`: the count, then each mode activation
/// condition's mode, logic and linked mode.
pub const MODE_RANGES_EXTRA: u8 = 238;
/// `MSP_SET_MODE_RANGE`: one mode activation range.
pub const SET_MODE_RANGE: u8 = 35;
/// `MSP_FAILSAFE_CONFIG`.
pub const FAILSAFE_CONFIG: u8 = 75;
/// `MSP_SET_FAILSAFE_CONFIG`.
pub const SET_FAILSAFE_CONFIG: u8 = 76;
/// `MSP_RXFAIL_CONFIG`: each channel's behaviour in failsafe stage 1 (mode,
/// then the value in µs).
pub const RXFAIL_CONFIG: u8 = 77;
/// `MSP_SET_RXFAIL_CONFIG`: a channel's behaviour in failsafe stage 1.
pub const SET_RXFAIL_CONFIG: u8 = 78;
/// `MSP_RAW_IMU`: accelerometer, gyro (in the sensor's units: 1/16.4 °/s for
/// SITL and 2000 °/s-range sensors) and magnetometer.
pub const RAW_IMU: u8 = 102;
/// `MSP_ATTITUDE`: roll, pitch (0.1°) and heading (°).
pub const ATTITUDE: u8 = 108;
/// `MSP_RC_TUNING`: the rate profile.
pub const RC_TUNING: u8 = 111;
/// `MSP_PID`: P, I, D of each PID item (roll, pitch, yaw first).
pub const PID: u8 = 112;
/// `MSP_SET_PID`.
pub const SET_PID: u8 = 202;
/// `MSP_BOXIDS`: the permanent ids of the boxes, in the order of the mode flags.
pub const BOXIDS: u8 = 119;
/// `MSP_STATUS_EX`: mode flags and arming-disable flags.
pub const STATUS_EX: u8 = 150;
/// `MSP_SET_RAW_RC`: RC channels from MSP (an MSP receiver).
pub const SET_RAW_RC: u8 = 200;
/// `MSP_EEPROM_WRITE`: saves the settings and applies them (Betaflight
/// re-reads its configuration: the failsafe's stage 1 length, for one, only
/// takes effect then). Refused while armed.
pub const EEPROM_WRITE: u8 = 250;
/// `MSP_MULTIPLE_MSP`: several replies in one (the payload lists the
/// commands; each reply comes as its size byte and its bytes).
pub const MULTIPLE_MSP: u8 = 230;
/// `MSP_RX_MAP`: the channel map (`rcmap`, 8 bytes).
pub const RX_MAP: u8 = 64;
/// `MSP_FEATURE_CONFIG`: the enabled features (a `u32` mask).
pub const FEATURE_CONFIG: u8 = 36;
/// `FEATURE_RX_MSP`: Betaflight's receiver is MSP (`MSP_SET_RAW_RC`).
pub const FEATURE_RX_MSP: u32 = 1 << 14;
/// `FEATURE_RX_SERIAL`: Betaflight's receiver is a serial protocol (CRSF, SBUS …).
pub const FEATURE_RX_SERIAL: u32 = 1 << 3;
/// `MSP_RX_CONFIG`: the receiver's settings (`serialrx_provider` first).
pub const RX_CONFIG: u8 = 44;
/// `serialrx_provider` of CRSF.
pub const SERIALRX_CRSF: u8 = 9;

/// A byte stream to the flight controller whose writes are whole frames:
/// the writing half is shared ([`Link::writer`]), so RC frames from one
/// thread and requests from another never interleave.
pub struct Link {
    reader: Box<dyn Read + Send>,
    writer: FrameWriter,
    /// What was opened, for messages.
    pub address: String,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("address", &self.address)
            .finish()
    }
}

/// The shared writing half of a [`Link`]: each call writes one whole frame.
#[derive(Clone)]
pub struct FrameWriter(Arc<Mutex<Box<dyn Write + Send>>>);

impl std::fmt::Debug for FrameWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FrameWriter")
    }
}

impl FrameWriter {
    /// Writes `bytes` in one piece.
    pub fn write_frame(&self, bytes: &[u8]) -> std::io::Result<()> {
        // Written to the kernel's buffer; no drain (`tcdrain` would wait
        // for the UART, and pseudo-terminals refuse it).
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .write_all(bytes)
    }

    /// Sends an MSP command without waiting for its reply.
    pub fn send(&self, cmd: u8, payload: &[u8]) -> std::io::Result<()> {
        self.write_frame(&frame(cmd, payload))
    }
}

/// Opens a serial port `DEVICE[:BAUD]` raw (8N1, no flow control), its reads
/// bounded by [`READ_SLICE`].
pub fn open_serial(address: &str, default_baud: u32) -> anyhow::Result<serialport::TTYPort> {
    let (device, baud) =
        quad_ilc_core::hardware::serial_address(address).map_err(anyhow::Error::msg)?;
    let baud = baud.unwrap_or(default_baud);
    serialport::new(&device, baud)
        .timeout(READ_SLICE)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .open_native()
        .with_context(|| format!("serial port {device} at {baud} baud"))
}

impl Link {
    /// Opens `tcp:HOST:PORT` (retried until `timeout`: SITL may still be
    /// starting) or `serial:DEVICE[:BAUD]` (default 115 200 baud).
    pub fn open(address: &str, timeout: Duration) -> anyhow::Result<Self> {
        let (reader, writer): (Box<dyn Read + Send>, Box<dyn Write + Send>) = if let Some(target) =
            address.strip_prefix("tcp:")
        {
            let deadline = Instant::now() + timeout;
            let s = loop {
                match TcpStream::connect(target) {
                    Ok(s) => break s,
                    Err(e) if Instant::now() < deadline => {
                        tracing::debug!("MSP {target}: {e}; retrying");
                        std::thread::sleep(Duration::from_millis(100));
                    }
                    Err(e) => return Err(e).with_context(|| format!("MSP link {address}")),
                }
            };
            s.set_read_timeout(Some(READ_SLICE))?;
            s.set_nodelay(true)?;
            (Box::new(s.try_clone()?), Box::new(s))
        } else if let Some(port) = address.strip_prefix("serial:") {
            let p = open_serial(port, quad_ilc_core::hardware::MSP_DEFAULT_BAUD)
                .with_context(|| format!("MSP link {address}"))?;
            (Box::new(p.try_clone_native()?), Box::new(p))
        } else {
            anyhow::bail!("MSP link {address:?}: must be tcp:HOST:PORT or serial:DEVICE[:BAUD]");
        };
        Ok(Self {
            reader,
            writer: FrameWriter(Arc::new(Mutex::new(writer))),
            address: address.to_string(),
        })
    }

    /// The writing half, for another thread.
    pub fn writer(&self) -> FrameWriter {
        self.writer.clone()
    }
}

impl Read for Link {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.reader.read(buf)
    }
}

impl Write for Link {
    /// Writes the whole buffer under the writer's lock (one frame per call).
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.writer.write_frame(buf)?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Errors of the MSP link.
#[derive(Debug, thiserror::Error)]
pub enum MspError {
    /// The stream failed.
    #[error("MSP link: {0}")]
    Io(#[from] std::io::Error),
    /// No reply in time.
    #[error("MSP: no reply to command {0} within {1:?}")]
    Timeout(u8, Duration),
    /// The firmware refused the command (`$M!`).
    #[error("MSP: the flight controller refused command {0}")]
    Refused(u8),
    /// A reply too short for what it should hold.
    #[error("MSP: reply to command {0} has {1} bytes, expected at least {2}")]
    Short(u8, usize, usize),
}

/// One MSP v1 frame's bytes: `$M<`, size, command, payload, XOR checksum.
pub fn frame(cmd: u8, payload: &[u8]) -> Vec<u8> {
    let size = u8::try_from(payload.len()).expect("MSP v1 payloads hold at most 255 bytes");
    let mut out = Vec::with_capacity(payload.len() + 6);
    out.extend_from_slice(b"$M<");
    out.push(size);
    out.push(cmd);
    out.extend_from_slice(payload);
    let ck = out[3..].iter().fold(0u8, |a, b| a ^ b);
    out.push(ck);
    out
}

/// A reply parsed out of the front of `buf`: (direction byte, command,
/// payload, bytes used); `None` while incomplete. Garbage before a frame and
/// frames with a bad checksum are skipped.
pub fn parse(buf: &[u8]) -> Option<(u8, u8, Vec<u8>, usize)> {
    let mut start = 0;
    loop {
        let at = buf[start..].windows(2).position(|w| w == b"$M")? + start;
        if buf.len() < at + 5 {
            return None;
        }
        let (dir, size, cmd) = (buf[at + 2], buf[at + 3] as usize, buf[at + 4]);
        let end = at + 5 + size;
        if buf.len() < end + 1 {
            return None;
        }
        let ck = buf[at + 3..end].iter().fold(0u8, |a, b| a ^ b);
        if ck == buf[end] && matches!(dir, b'>' | b'!') {
            return Some((dir, cmd, buf[at + 5..end].to_vec(), end + 1));
        }
        start = at + 1;
    }
}

/// The client over a stream whose reads time out (so waits are bounded).
#[derive(Debug)]
pub struct Msp<S> {
    stream: S,
    buf: Vec<u8>,
    timeout: Duration,
}

impl<S: Read + Write> Msp<S> {
    /// A client on `stream`, waiting at most `timeout` for each reply. The
    /// stream's own read timeout must be shorter (it bounds each read).
    pub fn new(stream: S, timeout: Duration) -> Self {
        Self {
            stream,
            buf: Vec::new(),
            timeout,
        }
    }

    /// Sends a command without waiting for its reply (replies of such
    /// commands are skipped by later requests).
    pub fn send(&mut self, cmd: u8, payload: &[u8]) -> Result<(), MspError> {
        self.stream.write_all(&frame(cmd, payload))?;
        Ok(())
    }

    /// Reads what the stream has (at most one read-timeout slice) into the
    /// buffer; the end of the stream is an error.
    fn fill(&mut self) -> Result<(), MspError> {
        let mut chunk = [0u8; 512];
        match self.stream.read(&mut chunk) {
            Ok(0) => Err(MspError::Io(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                "the flight controller closed the link",
            ))),
            Ok(n) => {
                self.buf.extend_from_slice(&chunk[..n]);
                Ok(())
            }
            // A read cut short by a signal is tried again by the caller.
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(())
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Sends a command and returns its reply's payload.
    pub fn request(&mut self, cmd: u8, payload: &[u8]) -> Result<Vec<u8>, MspError> {
        self.request_within(cmd, payload, self.timeout)
    }

    /// [`request`](Self::request) waiting at most `timeout` for the reply.
    pub fn request_within(
        &mut self,
        cmd: u8,
        payload: &[u8],
        timeout: Duration,
    ) -> Result<Vec<u8>, MspError> {
        self.send(cmd, payload)?;
        let deadline = Instant::now() + timeout;
        loop {
            while let Some((dir, got, body, used)) = parse(&self.buf) {
                self.buf.drain(..used);
                if got == cmd {
                    return match dir {
                        b'!' => Err(MspError::Refused(cmd)),
                        _ => Ok(body),
                    };
                }
            }
            if Instant::now() >= deadline {
                return Err(MspError::Timeout(cmd, timeout));
            }
            self.fill()?;
        }
    }
}

impl<S: Read + Write> Msp<S> {
    /// The firmware's MSP capacity, packets/s: `n` requests of `cmd` sent at
    /// once, answered one per run of its serial task; the rate is counted
    /// from the first reply to the last (the link's latency left out).
    pub fn capacity(&mut self, cmd: u8, n: usize) -> Result<f64, MspError> {
        let burst: Vec<u8> = (0..n).flat_map(|_| frame(cmd, &[])).collect();
        self.stream.write_all(&burst)?;
        let deadline = Instant::now() + self.timeout * n as u32;
        let (mut first, mut got) = (None::<Instant>, 0usize);
        loop {
            while let Some((_, c, _, used)) = parse(&self.buf) {
                self.buf.drain(..used);
                if c == cmd {
                    got += 1;
                    let now = Instant::now();
                    let t0 = *first.get_or_insert(now);
                    if got == n {
                        let span = now.duration_since(t0).as_secs_f64();
                        return Ok((n - 1) as f64 / span.max(1e-6));
                    }
                }
            }
            if Instant::now() >= deadline {
                return Err(MspError::Timeout(cmd, self.timeout * n as u32));
            }
            self.fill()?;
        }
    }
}

/// Little-endian readers of reply payloads.
pub fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

/// Little-endian `i16` at `at`.
pub fn i16_at(b: &[u8], at: usize) -> i16 {
    i16::from_le_bytes([b[at], b[at + 1]])
}

/// Little-endian `u32` at `at`.
pub fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// What `MSP_STATUS_EX` says: the active boxes (bit i: the i-th box of
/// `MSP_BOXIDS`) and why arming is refused (`armingDisableFlags`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Status {
    /// Active-box bits (the first 32 boxes).
    pub modes: u32,
    /// `ARMING_DISABLED_*` bits.
    pub arming_disabled: u32,
}

impl Status {
    /// Parses an `MSP_STATUS_EX` payload.
    pub fn parse(b: &[u8]) -> Result<Self, MspError> {
        // cycle time u16, i2c errors u16, sensors u16, modes u32, PID profile
        // u8, CPU load u16, profile count u8, rate profile u8, then n extra
        // mode bytes, the arming-disable flag count u8 and the flags u32.
        if b.len() < 16 {
            return Err(MspError::Short(STATUS_EX, b.len(), 16));
        }
        let extra = b[15] as usize;
        let at = 16 + extra + 1;
        if b.len() < at + 4 {
            return Err(MspError::Short(STATUS_EX, b.len(), at + 4));
        }
        Ok(Self {
            modes: u32_at(b, 6),
            arming_disabled: u32_at(b, at),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_carry_an_xor_checksum_and_replies_are_found_after_garbage() {
        assert_eq!(frame(150, &[]), b"$M<\x00\x96\x96".to_vec());
        let mut reply = vec![0x00, b'x'];
        reply.extend_from_slice(b"$M>\x02\x6c\x01\x02");
        reply.push(0x02 ^ 0x6c ^ 0x01 ^ 0x02);
        reply.extend_from_slice(b"$M");
        let (dir, cmd, body, used) = parse(&reply).unwrap();
        assert_eq!((dir, cmd, body), (b'>', 108, vec![1, 2]));
        assert_eq!(used, 10);
        assert_eq!(parse(&reply[used..]), None);
        // A bad checksum is skipped, not returned.
        let mut bad = reply[2..10].to_vec();
        bad[7] ^= 0xff;
        assert_eq!(parse(&bad), None);
    }

    /// The requests in the front of `buf` (`$M<` frames): (command,
    /// payload) each, the bytes used. A frame cut by another must fail.
    fn requests(buf: &[u8]) -> (Vec<(u8, Vec<u8>)>, usize) {
        let (mut out, mut at) = (Vec::new(), 0);
        while buf.len() >= at + 6 {
            assert_eq!(&buf[at..at + 3], b"$M<", "a frame cut by another: {buf:?}");
            let size = buf[at + 3] as usize;
            let end = at + 5 + size;
            if buf.len() < end + 1 {
                break;
            }
            let ck = buf[at + 3..end].iter().fold(0u8, |a, b| a ^ b);
            assert_eq!(ck, buf[end], "checksum");
            out.push((buf[at + 4], buf[at + 5..end].to_vec()));
            at = end + 1;
        }
        (out, at)
    }

    /// A pseudo-terminal plays the flight controller's serial port: the
    /// link opens it raw; requests from one thread get their replies while
    /// another thread writes RC frames through the shared writer, and every
    /// frame arrives whole.
    #[test]
    fn a_serial_link_carries_requests_and_whole_frames_from_another_thread() {
        use serialport::SerialPort;
        const RC_FRAMES: usize = 200;
        const REQUESTS: usize = 20;
        let (mut fc, device) = serialport::TTYPort::pair().expect("a pty pair");
        let path = device.name().expect("the pty's name");
        fc.set_timeout(Duration::from_millis(20)).unwrap();
        let link = Link::open(&format!("serial:{path}:115200"), Duration::from_secs(1)).unwrap();
        let rc = link.writer();
        let mut m = Msp::new(link, Duration::from_secs(2));
        let server = std::thread::spawn(move || {
            let (mut buf, mut rc_frames, mut answered) = (Vec::new(), 0, 0);
            let end = Instant::now() + Duration::from_secs(10);
            while (rc_frames < RC_FRAMES || answered < REQUESTS) && Instant::now() < end {
                let mut chunk = [0u8; 256];
                if let Ok(n) = fc.read(&mut chunk) {
                    buf.extend_from_slice(&chunk[..n]);
                }
                let (got, used) = requests(&buf);
                buf.drain(..used);
                for (cmd, body) in got {
                    if cmd == SET_RAW_RC {
                        assert_eq!(body, vec![0xdc; 32], "a whole RC frame");
                        rc_frames += 1;
                    } else {
                        assert_eq!(cmd, ATTITUDE);
                        let mut reply = frame(ATTITUDE, &[1, 0, 2, 0, 3, 0]);
                        reply[2] = b'>';
                        fc.write_all(&reply).unwrap();
                        answered += 1;
                    }
                }
            }
            // Kept open until here: a closed pty's other end hangs up.
            (rc_frames, answered, fc)
        });
        let writer = std::thread::spawn(move || {
            for _ in 0..RC_FRAMES {
                rc.send(SET_RAW_RC, &[0xdc; 32]).unwrap();
                std::thread::sleep(Duration::from_micros(300));
            }
        });
        for _ in 0..REQUESTS {
            assert_eq!(m.request(ATTITUDE, &[]).unwrap(), vec![1, 0, 2, 0, 3, 0]);
        }
        writer.join().unwrap();
        let (rc_frames, answered, _fc) = server.join().unwrap();
        assert_eq!((rc_frames, answered), (RC_FRAMES, REQUESTS));
    }

    #[test]
    fn status_ex_as_betaflight_4_6_sends_it() {
        // Captured from the SITL: armed (box 0), no arming-disable flags; and
        // before its calibration ended (bits 9 and 12).
        let armed = [
            0x7c, 0, 0, 0, 0x23, 0, 1, 0, 0, 0, 0, 0, 0, 4, 0, 0, 0x1d, 0, 0, 0, 0, 0, 0, 0, 4,
        ];
        let s = Status::parse(&armed).unwrap();
        assert_eq!(
            s,
            Status {
                modes: 1,
                arming_disabled: 0
            }
        );
        let mut early = armed;
        early[6] = 0;
        early[17..21].copy_from_slice(&0x1200u32.to_le_bytes());
        assert_eq!(Status::parse(&early).unwrap().arming_disabled, 0x1200);
        assert!(Status::parse(&armed[..10]).is_err());
    }
}

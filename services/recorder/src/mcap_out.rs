//! The MCAP file of a recording: protobuf messages with their schemas
//! ([`crate::proto`]), zstd chunks.
//!
//! Channels (topic → schema):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/vehicle/pose` | `foxglove.PoseInFrame` | true pose of the vehicle |
//! | `/mocap/pose` | `foxglove.PoseInFrame` | motion-capture pose (tracked frames) |
//! | `/estimate/pose` | `foxglove.PoseInFrame` | observer pose |
//! | `/setpoint/pose` | `foxglove.PoseInFrame` | set point p̂ = p* + p̄ |
//! | `/nominal/pose` | `foxglove.PoseInFrame` | nominal trajectory p* |
//! | `/maneuver/nominal_path` | `foxglove.PosesInFrame` | one period of p*, once at t = 0 |
//! | `/vehicle/state` … `/correction` | `quad_ilc.*` | every sample, at its full rate |
//!
//! The samples are all there, every tick; the pose channels, which repeat
//! positions of the samples for Foxglove's 3D panel, are written every
//! `pose_every`-th tick (`[recording] pose_rate_hz`). All poses are in frame
//! `world` (z up, m). Log and publish times are the experiment time of the
//! control tick a message belongs to, so a lockstep recording is the same
//! file, byte for byte, as the in-process one.
//!
//! A write that fails (no space left on the disk, …) never leaves an
//! unreadable file: the recording is cut back to its last complete chunk
//! (chunks are closed by this module every 4 MiB of messages, so it knows
//! where each ends) and closed with a data-end record, a footer without a
//! summary section and the closing magic — a valid MCAP that every reader
//! streams from the start. The error then names the cause and what was kept.

use crate::proto::{self, DESCRIPTORS, POSES_IN_FRAME, POSE_IN_FRAME, SAMPLE_SCHEMAS};
use crate::{RecordError, Recorded};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use prost::Message;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Uncompressed bytes of messages after which a chunk is closed (zstd gains
/// little beyond; the chunk is also what a failed write can lose).
const CHUNK_BYTES: u64 = 4 << 20;

/// Bytes of a message record besides its data: opcode, length, channel id,
/// sequence, log and publish time.
const MESSAGE_OVERHEAD: u64 = 1 + 8 + 2 + 4 + 8 + 8;

/// What closes a cut recording: DataEnd (no CRC), a Footer with no summary
/// section, and the closing magic (MCAP spec: records are opcode, u64 length,
/// content).
const CUT_END: [u8; 50] = {
    let mut b = [0u8; 50];
    b[0] = 0x0F; // DataEnd
    b[1] = 4; // length 4: data_section_crc = 0
    b[13] = 0x02; // Footer
    b[14] = 20; // length 20: summary_start, summary_offset_start, summary_crc = 0
    let magic = *b"\x89MCAP0\r\n";
    let mut i = 0;
    while i < 8 {
        b[42 + i] = magic[i];
        i += 1;
    }
    b
};

/// The file under the MCAP writer: remembers where the data stood at the last
/// flush, which this module only asks for at a chunk boundary.
struct Tracked {
    inner: BufWriter<File>,
    committed: Arc<AtomicU64>,
}

impl Write for Tracked {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.inner.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()?;
        let at = self.inner.stream_position()?;
        self.committed.store(at, Ordering::SeqCst);
        Ok(())
    }
}

impl Seek for Tracked {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

/// Frame of every pose.
pub const FRAME: &str = "world";

/// Topics of the full samples, in the order of [`crate::Stream`].
pub const SAMPLE_TOPICS: [&str; crate::Stream::COUNT] = [
    "/vehicle/state",
    "/mocap",
    "/estimate",
    "/command",
    "/setpoint",
    "/learner/status",
    "/correction",
    "/learner/identification",
];

/// The pose topics.
pub const POSE_TOPICS: [&str; 5] = [
    "/vehicle/pose",
    "/mocap/pose",
    "/estimate/pose",
    "/setpoint/pose",
    "/nominal/pose",
];

/// Topic of the nominal path.
pub const NOMINAL_PATH_TOPIC: &str = "/maneuver/nominal_path";

const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

struct Channel {
    id: u16,
    sequence: u32,
}

/// An MCAP file being written.
pub struct McapOut {
    path: PathBuf,
    /// `None` once closed or cut after a failure.
    writer: Option<Writer<Tracked>>,
    /// File offset of the end of the last complete chunk.
    committed: Arc<AtomicU64>,
    /// Uncompressed message bytes in the open chunk.
    chunk_bytes: u64,
    /// Log time of the last message in a complete chunk, ns.
    committed_log_time: u64,
    last_log_time: u64,
    samples: Vec<Channel>,
    poses: Vec<Channel>,
    control_rate_hz: f64,
    pose_every: u64,
    buf: Vec<u8>,
}

impl std::fmt::Debug for McapOut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapOut").field("path", &self.path).finish()
    }
}

impl McapOut {
    /// Creates `path` with every channel, the `metadata` records, and the
    /// nominal path (positions of one period of p*, m). The pose channels get
    /// a message every `pose_every`-th tick (0: none).
    pub fn create(
        path: &Path,
        control_rate_hz: f64,
        pose_every: u64,
        metadata: &[(String, BTreeMap<String, String>)],
        nominal_path: &[[f64; 3]],
    ) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|e| RecordError::io(path, e))?;
        let committed = Arc::new(AtomicU64::new(0));
        // One compression thread: the same bytes on every machine, and the
        // control loop keeps the other core. Level 3 (zstd's default) and
        // 4 MiB chunks (closed here, see CHUNK_BYTES): higher levels gain
        // < 3 % on these samples at several times the time.
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(3)
            .compression_threads(0)
            .chunk_size(None)
            .profile("")
            .create(Tracked {
                inner: BufWriter::with_capacity(1 << 20, file),
                committed: committed.clone(),
            })?;
        let mut schema_id = |name: &str| -> Result<u16, RecordError> {
            Ok(writer.add_schema(name, "protobuf", DESCRIPTORS)?)
        };
        let mut sample_ids = Vec::new();
        for name in SAMPLE_SCHEMAS {
            sample_ids.push(schema_id(name)?);
        }
        let pose_id = schema_id(POSE_IN_FRAME)?;
        let path_id = schema_id(POSES_IN_FRAME)?;
        let none = BTreeMap::new();
        let mut samples = Vec::new();
        for (topic, id) in SAMPLE_TOPICS.iter().zip(sample_ids) {
            samples.push(Channel {
                id: writer.add_channel(id, topic, "protobuf", &none)?,
                sequence: 0,
            });
        }
        let mut poses = Vec::new();
        if pose_every > 0 {
            for topic in POSE_TOPICS {
                poses.push(Channel {
                    id: writer.add_channel(pose_id, topic, "protobuf", &none)?,
                    sequence: 0,
                });
            }
        }
        let path_channel = writer.add_channel(path_id, NOMINAL_PATH_TOPIC, "protobuf", &none)?;
        for (name, map) in metadata {
            writer.write_metadata(&Metadata {
                name: name.clone(),
                metadata: map.clone(),
            })?;
        }
        let mut out = Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            committed,
            chunk_bytes: 0,
            committed_log_time: 0,
            last_log_time: 0,
            samples,
            poses,
            control_rate_hz,
            pose_every,
            buf: Vec::with_capacity(1024),
        };
        let nominal = proto::foxglove::PosesInFrame {
            timestamp: Some(proto::timestamp(0)),
            frame_id: FRAME.to_string(),
            poses: nominal_path
                .iter()
                .map(|p| proto::pose(*p, IDENTITY))
                .collect(),
        };
        out.buf.clear();
        nominal.encode(&mut out.buf).expect("a Vec grows");
        let buf = std::mem::take(&mut out.buf);
        out.guarded(|w| {
            w.write_to_known_channel(
                &MessageHeader {
                    channel_id: path_channel,
                    sequence: 0,
                    log_time: 0,
                    publish_time: 0,
                },
                &buf,
            )?;
            // The schemas, channels, metadata and the path: a first complete chunk.
            w.flush()
        })?;
        out.buf = buf;
        Ok(out)
    }

    /// Runs `f` on the writer; if it fails, cuts the file back to its last
    /// complete chunk and closes it ([`McapOut::cut`]), and returns the error
    /// with the cause and what was kept.
    fn guarded<R>(
        &mut self,
        f: impl FnOnce(&mut Writer<Tracked>) -> mcap::McapResult<R>,
    ) -> Result<R, RecordError> {
        let Some(writer) = self.writer.as_mut() else {
            return Err(RecordError::Format(format!(
                "{}: the recording was already closed",
                self.path.display()
            )));
        };
        match f(writer) {
            Ok(r) => Ok(r),
            Err(e) => {
                let kept = self.cut();
                Err(RecordError::Format(format!(
                    "{}: {}; {kept}",
                    self.path.display(),
                    cause(&e)
                )))
            }
        }
    }

    /// After a failed write: drops what the writer holds, truncates the file
    /// to the end of the last complete chunk and writes [`CUT_END`]. Returns
    /// what was kept, for the error message.
    fn cut(&mut self) -> String {
        let Some(writer) = self.writer.take() else {
            return "the recording was already closed".into();
        };
        // `into_inner`, not drop: dropping would try to finish the file.
        let tracked = writer.into_inner();
        let (mut file, _unwritten) = tracked.inner.into_parts();
        let at = self.committed.load(Ordering::SeqCst);
        let kept_s = self.committed_log_time as f64 * 1e-9;
        let closed = file
            .set_len(at)
            .and_then(|()| file.seek(SeekFrom::Start(at)).map(|_| ()))
            .and_then(|()| file.write_all(&CUT_END))
            .and_then(|()| file.sync_all());
        match closed {
            Ok(()) => format!(
                "the recording was cut to its first {kept_s:.2} s ({at} bytes), a readable MCAP without a summary section"
            ),
            Err(e) => format!(
                "the recording was cut to its first {kept_s:.2} s ({at} bytes) but could not be closed ({e}): a reader must recover it"
            ),
        }
    }

    fn log_time(&self, tick: u64) -> u64 {
        ns_of(tick as f64 / self.control_rate_hz)
    }

    /// Writes `self.buf` on a sample channel (`pose` false) or a pose channel.
    fn put(&mut self, pose: bool, index: usize, tick: u64, time_s: f64) -> Result<(), RecordError> {
        let log_time = self.log_time(tick);
        let channel = if pose {
            &mut self.poses[index]
        } else {
            &mut self.samples[index]
        };
        let header = MessageHeader {
            channel_id: channel.id,
            sequence: channel.sequence,
            log_time,
            publish_time: ns_of(time_s),
        };
        channel.sequence = channel.sequence.wrapping_add(1);
        let buf = std::mem::take(&mut self.buf);
        let written = self.guarded(|w| w.write_to_known_channel(&header, &buf));
        self.buf = buf;
        written?;
        self.last_log_time = log_time;
        self.chunk_bytes += MESSAGE_OVERHEAD + self.buf.len() as u64;
        if self.chunk_bytes >= CHUNK_BYTES {
            self.guarded(|w| w.flush())?;
            self.chunk_bytes = 0;
            self.committed_log_time = self.last_log_time;
        }
        Ok(())
    }

    fn pose(
        &mut self,
        index: usize,
        tick: u64,
        time_s: f64,
        position: [f64; 3],
        attitude: [f64; 4],
    ) -> Result<(), RecordError> {
        let value = proto::pose_in_frame(ns_of(time_s), FRAME, position, attitude);
        self.buf.clear();
        value.encode(&mut self.buf).expect("a Vec grows");
        self.put(true, index, tick, time_s)
    }

    /// Writes one sample (and, on the pose ticks, its pose messages).
    pub fn write(&mut self, r: &Recorded) -> Result<(), RecordError> {
        let h = *r.header();
        let (index, tick, t) = (r.stream() as usize, h.tick, h.time_s);
        self.buf.clear();
        proto::encode(r, &mut self.buf);
        self.put(false, index, tick, t)?;
        if self.pose_every == 0 || tick % self.pose_every != 0 {
            return Ok(());
        }
        match r {
            Recorded::State(s) => self.pose(0, tick, t, s.position, s.attitude),
            Recorded::Mocap(s) if s.tracked == 1 => self.pose(1, tick, t, s.position, s.attitude),
            Recorded::Estimate(s) => self.pose(2, tick, t, s.position, s.attitude),
            Recorded::Setpoint(s) => {
                self.pose(3, tick, t, s.setpoint_position, IDENTITY)?;
                self.pose(4, tick, t, s.nominal_position, IDENTITY)
            }
            _ => Ok(()),
        }
    }

    /// Writes the closing metadata records, the summary and the footer.
    pub fn finish(
        mut self,
        metadata: &[(String, BTreeMap<String, String>)],
    ) -> Result<(), RecordError> {
        // The last messages in a chunk of their own first, so a failure below
        // loses only the closing records.
        self.guarded(|w| w.flush())?;
        self.committed_log_time = self.last_log_time;
        self.guarded(|w| {
            for (name, map) in metadata {
                w.write_metadata(&Metadata {
                    name: name.clone(),
                    metadata: map.clone(),
                })?;
            }
            w.finish()?;
            Ok(())
        })?;
        if let Some(writer) = self.writer.take() {
            let mut file = writer.into_inner().inner;
            file.flush().map_err(|e| RecordError::io(&self.path, e))?;
        }
        Ok(())
    }
}

/// The root cause of an MCAP write error, in words ("No space left on device
/// (os error 28)").
fn cause(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => io.to_string(),
        other => other.to_string(),
    }
}

/// Nanoseconds of an experiment time in seconds (0 for negative or non-finite).
pub fn ns_of(time_s: f64) -> u64 {
    if time_s.is_finite() && time_s > 0.0 {
        (time_s * 1e9).round() as u64
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quad_ilc_core::msg::VehicleState;

    fn state(tick: u64) -> Recorded {
        let mut s = VehicleState::default();
        s.header.tick = tick;
        s.header.time_s = tick as f64 / 200.0;
        s.position = [tick as f64 * 1e-3, 0.5, 1.0];
        Recorded::State(s)
    }

    /// What a failed write leaves: the complete chunks, closed as a valid MCAP.
    #[test]
    fn a_cut_recording_keeps_its_complete_chunks_readable() {
        let dir = std::env::temp_dir().join(format!("quad-ilc-mcap-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cut.mcap");
        let mut out = McapOut::create(&path, 200.0, 0, &[], &[[0.0; 3]; 4]).unwrap();
        // Enough samples for a few complete chunks and an open one.
        let mut tick = 0;
        while out.committed_log_time == 0 || tick < 3 * 60_000 {
            out.write(&state(tick)).unwrap();
            tick += 1;
        }
        let kept_ns = out.committed_log_time;
        let committed = out.committed.load(Ordering::SeqCst);
        let note = out.cut();
        assert!(note.contains("readable MCAP"), "{note}");
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len() as u64, committed + CUT_END.len() as u64);
        let mut states = 0u64;
        let mut last = 0;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == "/vehicle/state" {
                assert_eq!(m.sequence as u64, states, "in order, none missing");
                states += 1;
                last = m.log_time;
            }
        }
        assert!(states > 0 && states < tick, "{states} of {tick}");
        assert_eq!(last, kept_ns);
        // Further writes are refused, not appended to the closed file.
        assert!(out.write(&state(tick)).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

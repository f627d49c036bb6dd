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

use crate::proto::{self, DESCRIPTORS, POSES_IN_FRAME, POSE_IN_FRAME, SAMPLE_SCHEMAS};
use crate::{RecordError, Recorded};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use prost::Message;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Frame of every pose.
pub const FRAME: &str = "world";

/// Topics of the full samples, in the order of [`crate::Stream`].
pub const SAMPLE_TOPICS: [&str; 7] = [
    "/vehicle/state",
    "/mocap",
    "/estimate",
    "/command",
    "/setpoint",
    "/learner/status",
    "/correction",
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
    writer: Writer<BufWriter<File>>,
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
        // One compression thread: the same bytes on every machine, and the
        // control loop keeps the other core. Level 3 (zstd's default) and
        // 4 MiB chunks: higher levels gain < 3 % on these samples at several
        // times the time.
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(3)
            .compression_threads(0)
            .chunk_size(Some(4 << 20))
            .profile("")
            .create(BufWriter::with_capacity(1 << 20, file))?;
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
            writer,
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
        out.writer.write_to_known_channel(
            &MessageHeader {
                channel_id: path_channel,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            &out.buf,
        )?;
        Ok(out)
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
        self.writer.write_to_known_channel(&header, &self.buf)?;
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
        for (name, map) in metadata {
            self.writer.write_metadata(&Metadata {
                name: name.clone(),
                metadata: map.clone(),
            })?;
        }
        self.writer.finish()?;
        Ok(())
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

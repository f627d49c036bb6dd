//! The MCAP file of a recording: JSON messages with JSON Schemas, zstd chunks.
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
//! | `/vehicle/state` … `/correction` | `quad_ilc.*` | every sample in full ([`crate::json`]) |
//!
//! All poses are in frame `world` (z up, m). Log and publish times are the
//! experiment time of the control tick a message belongs to, so a lockstep
//! recording is the same file, byte for byte, as the in-process one.

use crate::json::{
    ns_of, CommandJson, CorrectionJson, EstimateJson, MocapJson, Pose, PoseInFrame, PosesInFrame,
    SetpointJson, StatusJson, Time, VehicleStateJson,
};
use crate::schema;
use crate::{RecordError, Recorded};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde::Serialize;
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
    buf: Vec<u8>,
}

impl std::fmt::Debug for McapOut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapOut").field("path", &self.path).finish()
    }
}

impl McapOut {
    /// Creates `path` with every channel, the `metadata` records, and the
    /// nominal path (positions of one period of p*, m).
    pub fn create(
        path: &Path,
        control_rate_hz: f64,
        metadata: &[(String, BTreeMap<String, String>)],
        nominal_path: &[[f64; 3]],
    ) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|e| RecordError::io(path, e))?;
        // One compression thread: the same bytes on every machine, and the
        // control loop keeps the other core. Level 1: JSON compresses ~4× at
        // the fastest level already.
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(1)
            .compression_threads(0)
            .profile("")
            .create(BufWriter::with_capacity(1 << 20, file))?;
        let mut schema_id = |name: &str, value: serde_json::Value| -> Result<u16, RecordError> {
            Ok(writer.add_schema(name, "jsonschema", &serde_json::to_vec(&value)?)?)
        };
        let sample_schemas = [
            ("quad_ilc.VehicleState", schema::vehicle_state()),
            ("quad_ilc.MocapSample", schema::mocap()),
            ("quad_ilc.StateEstimate", schema::estimate()),
            ("quad_ilc.Command", schema::command()),
            ("quad_ilc.SetpointSample", schema::setpoint()),
            ("quad_ilc.LearnerStatus", schema::learner_status()),
            ("quad_ilc.Correction", schema::correction()),
        ];
        let mut sample_ids = Vec::new();
        for (name, value) in sample_schemas {
            sample_ids.push(schema_id(name, value)?);
        }
        let pose_id = schema_id(schema::POSE_IN_FRAME, schema::pose_in_frame())?;
        let path_id = schema_id(schema::POSES_IN_FRAME, schema::poses_in_frame())?;
        let none = BTreeMap::new();
        let mut samples = Vec::new();
        for (topic, id) in SAMPLE_TOPICS.iter().zip(sample_ids) {
            samples.push(Channel {
                id: writer.add_channel(id, topic, "json", &none)?,
                sequence: 0,
            });
        }
        let mut poses = Vec::new();
        for topic in POSE_TOPICS {
            poses.push(Channel {
                id: writer.add_channel(pose_id, topic, "json", &none)?,
                sequence: 0,
            });
        }
        let path_channel = writer.add_channel(path_id, NOMINAL_PATH_TOPIC, "json", &none)?;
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
            buf: Vec::with_capacity(1024),
        };
        let nominal = PosesInFrame {
            timestamp: Time::from_ns(0),
            frame_id: FRAME,
            poses: nominal_path
                .iter()
                .map(|p| Pose::new(*p, IDENTITY))
                .collect(),
        };
        out.buf.clear();
        serde_json::to_writer(&mut out.buf, &nominal)?;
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

    fn put<T: Serialize>(
        &mut self,
        pose: bool,
        index: usize,
        tick: u64,
        time_s: f64,
        value: &T,
    ) -> Result<(), RecordError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, value)?;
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
        let value = PoseInFrame {
            timestamp: Time::from_ns(ns_of(time_s)),
            frame_id: FRAME,
            pose: Pose::new(position, attitude),
        };
        self.put(true, index, tick, time_s, &value)
    }

    /// Writes one sample (and its pose messages).
    pub fn write(&mut self, r: &Recorded) -> Result<(), RecordError> {
        let h = *r.header();
        let (index, tick, t) = (r.stream() as usize, h.tick, h.time_s);
        match r {
            Recorded::State(s) => self.put(false, index, tick, t, &VehicleStateJson::from(s))?,
            Recorded::Mocap(s) => self.put(false, index, tick, t, &MocapJson::from(s))?,
            Recorded::Estimate(s) => self.put(false, index, tick, t, &EstimateJson::from(s))?,
            Recorded::Command(c) => self.put(false, index, tick, t, &CommandJson::from(c))?,
            Recorded::Setpoint(s) => self.put(false, index, tick, t, &SetpointJson::from(s))?,
            Recorded::Status(s) => self.put(false, index, tick, t, &StatusJson::from(s))?,
            Recorded::Correction(c) => self.put(false, index, tick, t, &CorrectionJson::from(c))?,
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

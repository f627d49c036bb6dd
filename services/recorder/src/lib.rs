//! Recordings of quad-ilc runs and their replay.
//!
//! A [`Recording`] takes the samples of a run in their canonical order (per
//! control tick k: the corrections, identification chunks and the learner
//! status published at k, then
//! vehicle state, mocap, estimate, command and set point of k — the order in
//! which [`quad_ilc_core::experiment::run_in_process`] produces them) and writes
//!
//! - `recording.mcap`: protobuf messages with their schemas, the project's
//!   own for the samples and Foxglove's for the poses ([`proto`],
//!   [`mcap_out`]);
//! - `csv/*.csv` (only if asked for): one file per stream, a header row with
//!   units ([`csv_out`]).
//!
//! `quad-ilc simulate` feeds it through the [`Monitor`] trait; the `recorder`
//! process of `quad-ilc launch` subscribes to the pipeline's topics and
//! restores the canonical order with an [`order::Assembler`], so a lockstep
//! launch records the same bytes as `simulate`. [`replay`] reads a recording
//! back.
#![warn(missing_docs)]

pub mod csv_out;
pub mod live;
pub mod mcap_out;
pub mod order;
pub mod proto;
pub mod replay;

pub use proto::{stored, tracking_error};
pub use quad_ilc_core::learning::max_norm;

use quad_ilc_core::config::Config;
use quad_ilc_core::experiment::{Monitor, TickRecord};
use quad_ilc_core::maneuver::Maneuver;
use quad_ilc_core::msg::{
    Command, Correction, Header, IdentificationChunk, LearnerStatus, MocapSample, SetpointSample,
    StateEstimate, VehicleState,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// File name of the MCAP recording in a run's folder.
pub const MCAP_FILE: &str = "recording.mcap";
/// Folder of the CSV files in a run's folder.
pub const CSV_DIR: &str = "csv";

/// Why a recording could not be written or read.
#[derive(Debug, Error)]
pub enum RecordError {
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP library failed.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message could not be decoded.
    #[error("protobuf: {0}")]
    Decode(#[from] prost::DecodeError),
    /// A recording does not have the expected content.
    #[error("{0}")]
    Format(String),
}

impl RecordError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        RecordError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// The streams of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stream {
    /// `vehicle/state`.
    VehicleState = 0,
    /// `mocap`.
    Mocap = 1,
    /// `estimate`.
    Estimate = 2,
    /// `command`.
    Command = 3,
    /// `setpoint`.
    Setpoint = 4,
    /// `learner/status`.
    Status = 5,
    /// `correction`.
    Correction = 6,
    /// `learner/identification` (identified learner only).
    Identification = 7,
}

impl Stream {
    /// How many streams there are.
    pub const COUNT: usize = 8;

    /// Every stream, in index order.
    pub const ALL: [Stream; Stream::COUNT] = [
        Stream::VehicleState,
        Stream::Mocap,
        Stream::Estimate,
        Stream::Command,
        Stream::Setpoint,
        Stream::Status,
        Stream::Correction,
        Stream::Identification,
    ];

    /// The MCAP topic of the full samples.
    pub fn topic(self) -> &'static str {
        mcap_out::SAMPLE_TOPICS[self as usize]
    }
}

/// One recorded sample.
// The samples are plain fixed-size messages, copied once into a batch; a
// correction (1.7 kB) is as rare as one per period.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recorded {
    /// True vehicle state.
    State(VehicleState),
    /// Mocap frame.
    Mocap(MocapSample),
    /// Observer estimate.
    Estimate(StateEstimate),
    /// Controller command.
    Command(Command),
    /// Controller set-point record.
    Setpoint(SetpointSample),
    /// Learner verdict.
    Status(LearnerStatus),
    /// Learnt correction.
    Correction(Correction),
    /// Part of the identification state.
    Identification(IdentificationChunk),
}

impl Recorded {
    /// Its stream.
    pub fn stream(&self) -> Stream {
        match self {
            Recorded::State(_) => Stream::VehicleState,
            Recorded::Mocap(_) => Stream::Mocap,
            Recorded::Estimate(_) => Stream::Estimate,
            Recorded::Command(_) => Stream::Command,
            Recorded::Setpoint(_) => Stream::Setpoint,
            Recorded::Status(_) => Stream::Status,
            Recorded::Correction(_) => Stream::Correction,
            Recorded::Identification(_) => Stream::Identification,
        }
    }

    /// Its header.
    pub fn header(&self) -> &Header {
        match self {
            Recorded::State(s) => &s.header,
            Recorded::Mocap(s) => &s.header,
            Recorded::Estimate(s) => &s.header,
            Recorded::Command(s) => &s.header,
            Recorded::Setpoint(s) => &s.header,
            Recorded::Status(s) => &s.header,
            Recorded::Correction(s) => &s.header,
            Recorded::Identification(s) => &s.header,
        }
    }

    /// The control tick it belongs to.
    pub fn tick(&self) -> u64 {
        self.header().tick
    }

    /// The same sample without its monotonic-clock stamps (lockstep runs:
    /// they are the only thing that differs from one run to the next).
    pub fn without_wall_clock(mut self) -> Self {
        let h = match &mut self {
            Recorded::State(s) => &mut s.header,
            Recorded::Mocap(s) => &mut s.header,
            Recorded::Estimate(s) => &mut s.header,
            Recorded::Command(s) => &mut s.header,
            Recorded::Setpoint(s) => &mut s.header,
            Recorded::Status(s) => &mut s.header,
            Recorded::Correction(s) => &mut s.header,
            Recorded::Identification(s) => &mut s.header,
        };
        h.origin_mono_ns = 0;
        h.publish_mono_ns = 0;
        self
    }
}

/// What a recording says about its run, besides the samples.
#[derive(Debug, Clone)]
pub struct RecordingMeta {
    /// Control rate, Hz (log times are tick / rate).
    pub control_rate_hz: f64,
    /// Fourier order N (width of the status and correction CSVs).
    pub harmonics: usize,
    /// True for real-time runs: the monotonic-clock stamps are kept.
    pub wall_clock: bool,
    /// The effective configuration, TOML.
    pub config_toml: String,
    /// One period of the nominal trajectory p*, m.
    pub nominal_path: Vec<[f64; 3]>,
    /// The pose channels get a message every this many ticks (0: none).
    pub pose_every: u64,
}

impl RecordingMeta {
    /// The metadata of a run of `cfg`.
    pub fn for_config(cfg: &Config) -> Result<Self, RecordError> {
        let maneuver = Maneuver::design(&cfg.maneuver)
            .map_err(|e| RecordError::Format(format!("maneuver: {e}")))?;
        let period = maneuver.period();
        const POINTS: usize = 400;
        let nominal_path = (0..=POINTS)
            .map(|i| {
                let p = maneuver.sample(period * i as f64 / POINTS as f64).position;
                [p.x, p.y, p.z]
            })
            .collect();
        Ok(Self {
            control_rate_hz: cfg.experiment.control_rate_hz,
            harmonics: cfg.learning.harmonics,
            wall_clock: cfg.launch.clock == quad_ilc_core::config::ClockMode::RealTime,
            config_toml: toml::to_string(cfg)
                .map_err(|e| RecordError::Format(format!("config: {e}")))?,
            nominal_path,
            pose_every: cfg.recording.pose_every(cfg.experiment.control_rate_hz),
        })
    }
}

/// Messages per stream and samples known lost.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordingSummary {
    /// Samples written, per stream topic.
    pub messages: BTreeMap<String, u64>,
    /// Samples known to be missing (gaps in ticks), per stream topic.
    pub lost: BTreeMap<String, u64>,
}

impl RecordingSummary {
    /// All samples written.
    pub fn total(&self) -> u64 {
        self.messages.values().sum()
    }

    /// All samples lost.
    pub fn total_lost(&self) -> u64 {
        self.lost.values().sum()
    }
}

/// A recording being written: `recording.mcap` (and `csv/`) in one folder.
#[derive(Debug)]
pub struct Recording {
    mcap: mcap_out::McapOut,
    csv: Option<csv_out::CsvOut>,
    wall_clock: bool,
    counts: [u64; Stream::COUNT],
    lost: [u64; Stream::COUNT],
    failed: Option<RecordError>,
}

impl Recording {
    /// Creates the files in `dir`: `recording.mcap`, and `csv/` if `csv`.
    pub fn create(dir: &Path, meta: &RecordingMeta, csv: bool) -> Result<Self, RecordError> {
        std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
        let mut run = BTreeMap::new();
        run.insert("generator".to_string(), "quad-ilc".to_string());
        run.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
        run.insert("frame".to_string(), mcap_out::FRAME.to_string());
        run.insert(
            "control_rate_hz".to_string(),
            format!("{:?}", meta.control_rate_hz),
        );
        let mut config = BTreeMap::new();
        config.insert("toml".to_string(), meta.config_toml.clone());
        let metadata = vec![
            ("quad-ilc.run".to_string(), run),
            ("quad-ilc.config".to_string(), config),
        ];
        let mcap = mcap_out::McapOut::create(
            &dir.join(MCAP_FILE),
            meta.control_rate_hz,
            meta.pose_every,
            &metadata,
            &meta.nominal_path,
        )?;
        let csv = csv
            .then(|| csv_out::CsvOut::create(&dir.join(CSV_DIR), meta.harmonics, meta.wall_clock))
            .transpose()?;
        Ok(Self {
            mcap,
            csv,
            wall_clock: meta.wall_clock,
            counts: [0; Stream::COUNT],
            lost: [0; Stream::COUNT],
            failed: None,
        })
    }

    /// Writes one sample.
    pub fn record(&mut self, r: &Recorded) -> Result<(), RecordError> {
        let r = if self.wall_clock {
            *r
        } else {
            r.without_wall_clock()
        };
        self.mcap.write(&r)?;
        if let Some(csv) = &mut self.csv {
            match &r {
                Recorded::State(s) => csv.vehicle_state(s)?,
                Recorded::Mocap(s) => csv.mocap(s)?,
                Recorded::Estimate(s) => csv.estimate(s)?,
                Recorded::Command(c) => csv.command(c)?,
                Recorded::Setpoint(s) => csv.setpoint(s)?,
                Recorded::Status(s) => csv.status(s)?,
                Recorded::Correction(c) => csv.correction(c)?,
                Recorded::Identification(c) => csv.identification(c)?,
            }
        }
        self.counts[r.stream() as usize] += 1;
        Ok(())
    }

    /// Notes `n` samples of `stream` known to be lost.
    pub fn note_lost(&mut self, stream: Stream, n: u64) {
        self.lost[stream as usize] += n;
    }

    /// Closes the files; the first error met while recording as a [`Monitor`]
    /// is returned here.
    pub fn finish(self) -> Result<RecordingSummary, RecordError> {
        if let Some(e) = self.failed {
            return Err(e);
        }
        let mut summary = RecordingSummary::default();
        let mut closing = BTreeMap::new();
        for s in Stream::ALL {
            let (n, lost) = (self.counts[s as usize], self.lost[s as usize]);
            summary.messages.insert(s.topic().to_string(), n);
            summary.lost.insert(s.topic().to_string(), lost);
            closing.insert(format!("{} messages", s.topic()), n.to_string());
            closing.insert(format!("{} lost", s.topic()), lost.to_string());
        }
        if let Some(csv) = self.csv {
            csv.finish()?;
        }
        self.mcap
            .finish(&[("quad-ilc.recording".to_string(), closing)])?;
        Ok(summary)
    }

    fn monitor_record(&mut self, r: Recorded) {
        if self.failed.is_none() {
            if let Err(e) = self.record(&r) {
                self.failed = Some(e);
            }
        }
    }
}

impl Monitor for Recording {
    fn on_tick(&mut self, t: &TickRecord<'_>) {
        self.monitor_record(Recorded::State(*t.truth));
        self.monitor_record(Recorded::Mocap(*t.mocap));
        self.monitor_record(Recorded::Estimate(*t.estimate));
        self.monitor_record(Recorded::Command(*t.command));
        self.monitor_record(Recorded::Setpoint(*t.setpoint));
    }

    fn on_status(&mut self, s: &LearnerStatus) {
        self.monitor_record(Recorded::Status(*s));
    }

    fn on_correction(&mut self, c: &Correction) {
        self.monitor_record(Recorded::Correction(*c));
    }

    fn on_identification(&mut self, c: &IdentificationChunk) {
        self.monitor_record(Recorded::Identification(*c));
    }
}

//! CSV files of a recording, one per stream, for PlotJuggler-style tools.
//!
//! Each file has one header row naming every column with its unit in
//! brackets (`position.x [m]`) and one row per sample; the first column,
//! `time [s]`, is the experiment time. Numbers are written in the shortest
//! form that reads back to the same `f64`; a non-finite number is an empty
//! field. Monotonic-clock columns appear only in real-time recordings.

use crate::RecordError;
use crate::{max_norm, tracking_error};
use quad_ilc_core::msg::Event;
use quad_ilc_core::msg::{
    Command, Correction, Header, IdentificationChunk, LearnerStatus, MocapSample, SetpointSample,
    StateEstimate, VehicleState, IDENTIFICATION_CHUNK, MAX_HARMONICS,
};
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// File names of the streams, in the order of [`crate::Stream`].
pub const FILES: [&str; crate::Stream::COUNT] = [
    "vehicle_state.csv",
    "mocap.csv",
    "estimate.csv",
    "command.csv",
    "setpoint.csv",
    "learner_status.csv",
    "corrections.csv",
    "identification.csv",
];

struct Row {
    text: String,
    first: bool,
}

impl Row {
    fn new() -> Self {
        Self {
            text: String::with_capacity(512),
            first: true,
        }
    }

    fn sep(&mut self) {
        if !self.first {
            self.text.push(',');
        }
        self.first = false;
    }

    fn num(&mut self, v: f64) -> &mut Self {
        self.sep();
        if v.is_finite() {
            let _ = write!(self.text, "{v:?}");
        }
        self
    }

    fn int(&mut self, v: u64) -> &mut Self {
        self.sep();
        let _ = write!(self.text, "{v}");
        self
    }

    fn nums(&mut self, vs: &[f64]) -> &mut Self {
        for v in vs {
            self.num(*v);
        }
        self
    }

    fn header(&mut self, h: &Header, capture: bool, mono: bool) -> &mut Self {
        self.num(h.time_s).int(h.tick).int(h.seq);
        if capture {
            self.num(h.capture_time_s);
        }
        if mono {
            self.int(h.origin_mono_ns).int(h.publish_mono_ns);
        }
        self
    }

    fn end(&mut self) -> &str {
        self.text.push('\n');
        &self.text
    }
}

fn axes(name: &str, unit: &str) -> Vec<String> {
    ["x", "y", "z"]
        .iter()
        .map(|a| format!("{name}.{a} [{unit}]"))
        .collect()
}

fn quat(name: &str) -> Vec<String> {
    ["w", "x", "y", "z"]
        .iter()
        .map(|a| format!("{name}.{a}"))
        .collect()
}

fn header_columns(capture: bool, mono: bool) -> Vec<String> {
    let mut c = vec!["time [s]".to_string(), "tick".into(), "seq".into()];
    if capture {
        c.push("capture_time [s]".into());
    }
    if mono {
        c.push("origin_mono [ns]".into());
        c.push("publish_mono [ns]".into());
    }
    c
}

/// The column names of each stream, in the order of [`FILES`].
pub fn columns(harmonics: usize, mono: bool) -> [Vec<String>; crate::Stream::COUNT] {
    let n = harmonics.min(MAX_HARMONICS);
    let cat = |parts: Vec<Vec<String>>| parts.concat();
    let one = |s: &str| vec![s.to_string()];
    [
        cat(vec![
            header_columns(false, mono),
            axes("position", "m"),
            axes("velocity", "m/s"),
            quat("attitude"),
            axes("body_rates", "rad/s"),
            one("thrust [m/s^2]"),
            one("failsafe"),
        ]),
        cat(vec![
            header_columns(true, mono),
            one("frame"),
            axes("position", "m"),
            quat("attitude"),
            one("tracked"),
        ]),
        cat(vec![
            header_columns(true, mono),
            axes("position", "m"),
            axes("velocity", "m/s"),
            quat("attitude"),
            one("measurement_age [s]"),
            one("stale"),
            one("initialised"),
        ]),
        cat(vec![
            header_columns(true, mono),
            one("thrust [m/s^2]"),
            axes("body_rates", "rad/s"),
            axes("setpoint_position", "m"),
            axes("setpoint_velocity", "m/s"),
            one("fallback"),
        ]),
        cat(vec![
            header_columns(true, mono),
            one("period_index"),
            one("correction_iteration"),
            one("period_start [s]"),
            one("time_in_period [s]"),
            one("lambda"),
            axes("nominal_position", "m"),
            axes("setpoint_position", "m"),
            axes("measured_position", "m"),
            one("measured_valid"),
            axes("error", "m"),
            one("error_norm [m]"),
            one("phase"),
            one("correction_weight"),
        ]),
        cat(vec![
            header_columns(false, mono),
            one("period_index"),
            one("iteration"),
            one("events"),
            one("measured"),
            one("updated"),
            one("discarded"),
            one("speed_changed"),
            one("finished"),
            one("harmonics"),
            one("lambda"),
            one("period [s]"),
            one("step_size"),
            one("peak_error [m]"),
            one("rms_error [m]"),
            one("samples_used"),
            one("samples_missing"),
            one("max_coefficient_norm [m]"),
            (0..=n).map(|k| format!("E_{k} [m]")).collect(),
        ]),
        cat(vec![
            header_columns(false, mono),
            one("iteration"),
            one("apply_from_period"),
            one("lambda"),
            one("period [s]"),
            one("harmonics"),
            (0..=n)
                .flat_map(|k| {
                    ["x", "y", "z"].into_iter().flat_map(move |a| {
                        [format!("P_{k}.{a}.re [m]"), format!("P_{k}.{a}.im [m]")]
                    })
                })
                .collect(),
        ]),
        // One row per estimate Ĝ(ω) of an identification chunk.
        cat(vec![
            header_columns(false, mono),
            one("iteration"),
            one("axis"),
            one("index"),
            one("total"),
            one("omega [rad/s]"),
            one("G.re"),
            one("G.im"),
            one("G.gain"),
            one("G.phase [rad]"),
            one("precision"),
            one("prior_precision"),
            one("observations"),
        ]),
    ]
}

/// The eight CSV files of a recording.
pub struct CsvOut {
    files: Vec<BufWriter<File>>,
    harmonics: usize,
    mono: bool,
}

impl std::fmt::Debug for CsvOut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CsvOut")
            .field("harmonics", &self.harmonics)
            .field("mono", &self.mono)
            .finish()
    }
}

impl CsvOut {
    /// Creates the files in `dir` (created if missing) and writes their header rows.
    pub fn create(dir: &Path, harmonics: usize, mono: bool) -> Result<Self, RecordError> {
        std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
        let mut files = Vec::new();
        for (name, cols) in FILES.iter().zip(columns(harmonics, mono)) {
            let path = dir.join(name);
            let file = File::create(&path).map_err(|e| RecordError::io(&path, e))?;
            let mut w = BufWriter::with_capacity(1 << 16, file);
            writeln!(w, "{}", cols.join(",")).map_err(|e| RecordError::io(&path, e))?;
            files.push(w);
        }
        Ok(Self {
            files,
            harmonics: harmonics.min(MAX_HARMONICS),
            mono,
        })
    }

    /// Writes one row of `stream`: the header columns of `header` (with the
    /// capture time if `capture`), then what `fill` adds.
    fn put(
        &mut self,
        stream: usize,
        header: &Header,
        capture: bool,
        fill: impl FnOnce(&mut Row),
    ) -> Result<(), RecordError> {
        let mut row = Row::new();
        row.header(header, capture, self.mono);
        fill(&mut row);
        self.files[stream]
            .write_all(row.end().as_bytes())
            .map_err(|e| RecordError::Io {
                path: FILES[stream].into(),
                source: e,
            })
    }

    /// One row of `vehicle_state.csv`.
    pub fn vehicle_state(&mut self, s: &VehicleState) -> Result<(), RecordError> {
        self.put(0, &s.header, false, |r| {
            r.nums(&s.position)
                .nums(&s.velocity)
                .nums(&s.attitude)
                .nums(&s.body_rates)
                .num(s.thrust_mps2)
                .int(s.failsafe.into());
        })
    }

    /// One row of `mocap.csv`.
    pub fn mocap(&mut self, s: &MocapSample) -> Result<(), RecordError> {
        self.put(1, &s.header, true, |r| {
            r.int(s.frame)
                .nums(&s.position)
                .nums(&s.attitude)
                .int(s.tracked.into());
        })
    }

    /// One row of `estimate.csv`.
    pub fn estimate(&mut self, s: &StateEstimate) -> Result<(), RecordError> {
        self.put(2, &s.header, true, |r| {
            r.nums(&s.position)
                .nums(&s.velocity)
                .nums(&s.attitude)
                .num(s.measurement_age_s)
                .int(s.stale.into())
                .int(s.initialised.into());
        })
    }

    /// One row of `command.csv`.
    pub fn command(&mut self, c: &Command) -> Result<(), RecordError> {
        self.put(3, &c.header, true, |r| {
            r.num(c.thrust_mps2)
                .nums(&c.body_rates)
                .nums(&c.setpoint_position)
                .nums(&c.setpoint_velocity)
                .int(c.fallback.into());
        })
    }

    /// One row of `setpoint.csv`.
    pub fn setpoint(&mut self, s: &SetpointSample) -> Result<(), RecordError> {
        let e = tracking_error(s);
        self.put(4, &s.header, true, |r| {
            r.int(s.period_index)
                .int(s.correction_iteration)
                .num(s.period_start_s)
                .num(s.time_in_period_s)
                .num(s.lambda)
                .nums(&s.nominal_position)
                .nums(&s.setpoint_position)
                .nums(&s.measured_position)
                .int(s.measured_valid.into())
                .nums(&e)
                .num((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt())
                .int(s.phase.into())
                .num(s.correction_weight.into());
        })
    }

    /// One row of `learner_status.csv`.
    pub fn status(&mut self, s: &LearnerStatus) -> Result<(), RecordError> {
        let norms = &s.coefficient_norms[..=self.harmonics];
        let bit = |e: Event| u64::from(s.has(e));
        self.put(5, &s.header, false, |r| {
            r.int(s.period_index)
                .int(s.iteration)
                .int(s.events.into())
                .int(bit(Event::Measured))
                .int(bit(Event::Updated))
                .int(bit(Event::Discarded))
                .int(bit(Event::SpeedChanged))
                .int(bit(Event::Finished))
                .int(s.harmonics.into())
                .num(s.lambda)
                .num(s.period_s)
                .num(s.step_size)
                .num(s.peak_error_m)
                .num(s.rms_error_m)
                .int(s.samples_used.into())
                .int(s.samples_missing.into())
                .num(max_norm(norms))
                .nums(norms);
        })
    }

    /// One row of `corrections.csv`.
    pub fn correction(&mut self, c: &Correction) -> Result<(), RecordError> {
        let harmonics = self.harmonics;
        self.put(6, &c.header, false, |r| {
            r.int(c.iteration)
                .int(c.apply_from_period)
                .num(c.lambda)
                .num(c.period_s)
                .int(c.harmonics.into());
            for k in 0..=harmonics {
                for axis in 0..3 {
                    r.num(c.coefficients_re[k][axis])
                        .num(c.coefficients_im[k][axis]);
                }
            }
        })
    }

    /// The rows of `identification.csv`: one per estimate of the chunk.
    pub fn identification(&mut self, c: &IdentificationChunk) -> Result<(), RecordError> {
        for i in 0..(c.count as usize).min(IDENTIFICATION_CHUNK) {
            let (re, im) = (c.g_re[i], c.g_im[i]);
            self.put(7, &c.header, false, |r| {
                r.int(c.iteration)
                    .int(c.axis.into())
                    .int(u64::from(c.first) + i as u64)
                    .int(c.total.into())
                    .num(c.omega_radps[i])
                    .num(re)
                    .num(im)
                    .num(re.hypot(im))
                    .num(im.atan2(re))
                    .num(c.precision[i])
                    .num(c.prior_precision[i])
                    .int(c.observations[i].into());
            })?;
        }
        Ok(())
    }

    /// Flushes every file.
    pub fn finish(mut self) -> Result<(), RecordError> {
        for (name, f) in FILES.iter().zip(self.files.iter_mut()) {
            f.flush().map_err(|e| RecordError::Io {
                path: (*name).into(),
                source: e,
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_read_back_exactly_and_nan_is_empty() {
        let mut r = Row::new();
        r.num(0.1 + 0.2).num(f64::NAN).num(1e-9 / 3.0).int(7);
        let line = r.end().trim_end().to_string();
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 4);
        assert_eq!(fields[0].parse::<f64>().unwrap(), 0.1 + 0.2);
        assert_eq!(fields[1], "");
        assert_eq!(fields[2].parse::<f64>().unwrap(), 1e-9 / 3.0);
    }

    #[test]
    fn every_row_matches_its_header() {
        let cols = columns(10, false);
        assert_eq!(cols[5].last().unwrap(), "E_10 [m]");
        assert_eq!(cols[6].len(), 3 + 5 + 11 * 6);
        let mut r = Row::new();
        let s = LearnerStatus {
            harmonics: 10,
            ..LearnerStatus::default()
        };
        let norms = &s.coefficient_norms[..=10];
        r.header(&s.header, false, false)
            .nums(&[0.0; 17])
            .nums(norms);
        assert_eq!(r.end().trim_end().split(',').count(), cols[5].len());
    }
}

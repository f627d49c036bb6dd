//! What a run leaves in its output folder, and the one chart kit.
//!
//! ```text
//! OUT/
//!   summary.json          the iterations, the maneuver, the phases and the outcome ([`write_summary`])
//!   report.md             the run's numbers beside the paper's ([`markdown`])
//!   corrections.toml      the learnt correction (start another run with --corrections)
//!   recording.mcap        every sample, Foxglove schemas (quad_ilc_recorder::mcap_out)
//!   csv/*.csv             with --csv: one CSV per stream (quad_ilc_recorder::csv_out)
//!   figures/*.svg|png     Fig. 3, Fig. 4/5 and the tracking error ([`figures`])
//!   config.toml, logs/    (launch) the resolved configuration, one log per process
//! ```
//!
//! A [`Collector`] keeps what the figures and the report need while the run
//! goes (`simulate`, as a [`Monitor`]) or while its recording is replayed
//! (`launch`); [`write_outputs`] then writes figures, report and corrections.
//! Every chart of the project (these figures, the bench's latency plots) is
//! drawn with [`chart`].
#![warn(missing_docs)]

pub mod chart;
pub mod compare;
pub mod figures;
pub mod markdown;
pub mod mission;
pub mod progress;
pub mod run_folder;

use anyhow::Context;
pub use mission::{MissionLog, PhaseSpan};
use quad_ilc_core::config::Config;
use quad_ilc_core::corrections::{self, CorrectionsFile};
use quad_ilc_core::experiment::{Monitor, TickRecord};
use quad_ilc_core::fourier::Spectrum;
use quad_ilc_core::identification::{ChunkAssembler, IdentificationState};
use quad_ilc_core::learning::{correction_sample, IterationRecord, LearningModel};
use quad_ilc_core::maneuver::{Maneuver, ManeuverParams};
use quad_ilc_core::mission::Phase;
use quad_ilc_core::msg::{Correction, Event, IdentificationChunk, LearnerStatus, SetpointSample};
use quad_ilc_recorder::{Recorded, RecordingSummary};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File name of the summary in a run's folder.
pub const SUMMARY_FILE: &str = "summary.json";

/// The contents of `summary.json`.
#[derive(Debug, Serialize)]
pub struct Summary<'a> {
    /// Measured iterations.
    pub iterations: &'a [IterationRecord],
    /// The maneuver flown: its design parameters and nominal period (what
    /// `quad-ilc compare` checks). Summaries written before it existed lack it.
    pub maneuver: ManeuverIdentity,
    /// The flight phases, in order.
    pub phases: Vec<PhaseSpan>,
    /// `"completed"` or `"aborted: <reason>"` once landed; `null` if the run
    /// stopped in the air (interrupted, time limit, a process failed).
    pub outcome: Option<String>,
}

/// What identifies the maneuver of a run: the keys of `[maneuver]`, its
/// identity ([`ManeuverParams::identity`]) and its nominal period T.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct ManeuverIdentity {
    /// The keys of `[maneuver]` (its `period_s`, if given, is the one below).
    #[serde(flatten)]
    pub params: ManeuverParams,
    /// Nominal period T at λ = 1, s (absent if the design failed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period_s: Option<f64>,
    /// [`ManeuverParams::identity`] (absent in summaries of earlier versions).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub id: String,
}

impl ManeuverIdentity {
    /// The identity of the maneuver designed from `params`.
    pub fn of(params: &ManeuverParams) -> Self {
        let period_s = Maneuver::design(params)
            .ok()
            .map(|m| m.period())
            .or(params.period_s);
        Self {
            params: ManeuverParams {
                period_s: None,
                ..params.clone()
            },
            period_s,
            id: params.identity(),
        }
    }

    /// True if both are the same maneuver (the same identity, or for older
    /// summaries the same keys).
    pub fn same_as(&self, other: &Self) -> bool {
        if !self.id.is_empty() && !other.id.is_empty() {
            self.id == other.id
        } else {
            self.params == other.params
        }
    }
}

impl std::fmt::Display for ManeuverIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.params.describe())?;
        if let Some(t) = self.period_s {
            write!(f, " (T {t:.3} s)")?;
        }
        Ok(())
    }
}

/// Writes `summary.json` into `out` (created if missing): the measured
/// `records`, the maneuver of `cfg` and the flight phases of `mission`.
pub fn write_summary(
    out: &Path,
    cfg: &Config,
    records: &[IterationRecord],
    mission: &MissionLog,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let path = out.join(SUMMARY_FILE);
    let text = serde_json::to_string_pretty(&Summary {
        iterations: records,
        maneuver: ManeuverIdentity::of(&cfg.maneuver),
        phases: mission.spans(),
        outcome: mission.outcome_text(),
    })?;
    run_folder::write_atomic(&path, (text + "\n").as_bytes())
}

/// The summary so far, rewritten (atomically) after every measured
/// iteration, so a run that dies — a full disk, a killed process — keeps every
/// iteration it had. Also a [`Monitor`] (`simulate`); the launcher calls
/// [`IncrementalSummary::update`] itself. A failed write is warned about once
/// and the run goes on; the final [`write_summary`] decides.
#[derive(Debug)]
pub struct IncrementalSummary {
    out: PathBuf,
    cfg: Config,
    records: Vec<IterationRecord>,
    warned: bool,
}

impl IncrementalSummary {
    /// Writes `out/summary.json` for `cfg` as the run goes.
    pub fn new(out: &Path, cfg: &Config) -> Self {
        Self {
            out: out.to_path_buf(),
            cfg: cfg.clone(),
            records: Vec::new(),
            warned: false,
        }
    }

    /// Rewrites the summary with `records` and the phases of `mission` so far.
    pub fn update(&mut self, records: &[IterationRecord], mission: &MissionLog) {
        let written = write_summary(&self.out, &self.cfg, records, mission);
        self.warn_once(written);
    }

    fn warn_once(&mut self, written: anyhow::Result<()>) {
        if let Err(e) = written {
            if !std::mem::replace(&mut self.warned, true) {
                say!("warning: the summary could not be updated: {e:#}");
            }
        }
    }
}

impl Monitor for IncrementalSummary {
    /// Keeps the iterations itself (`simulate`); the phases come at the end.
    fn on_status(&mut self, status: &LearnerStatus) {
        if status.has(Event::Measured) {
            self.records.push(IterationRecord::from_status(status));
            let written =
                write_summary(&self.out, &self.cfg, &self.records, &MissionLog::default());
            self.warn_once(written);
        }
    }
}

/// The set-point samples of one measured period.
#[derive(Debug, Clone)]
pub struct MeasuredPeriod {
    /// Iteration measured.
    pub iteration: u64,
    /// Speed factor λ.
    pub lambda: f64,
    /// Period T/λ, s.
    pub period_s: f64,
    /// Peak error reported by the learner, m.
    pub peak_error_m: f64,
    /// The controller's record of every tick of the period.
    pub samples: Vec<SetpointSample>,
}

/// What the figures and the report need from a run.
#[derive(Debug, Default)]
pub struct Collector {
    /// Measured iterations, as in `summary.json`.
    pub records: Vec<IterationRecord>,
    /// The first measured period (iteration 0).
    pub first: Option<MeasuredPeriod>,
    /// The last measured period.
    pub last: Option<MeasuredPeriod>,
    /// The last correction published.
    pub last_correction: Option<Correction>,
    /// Periods whose verdict has not arrived yet.
    open: BTreeMap<u64, Vec<SetpointSample>>,
    /// True once the learner reported the schedule complete.
    pub finished: bool,
    /// The whole flight at about 20 Hz, for the flight figure.
    pub flight: Vec<FlightSample>,
    /// The identification state (identified learner), put together from its chunks.
    pub identification: ChunkAssembler,
}

/// One sample of [`Collector::flight`]: (time s, set point m, vehicle m).
pub type FlightSample = (f64, [f64; 3], [f64; 3]);

/// Spacing of the samples kept in [`Collector::flight`], s.
const FLIGHT_SPACING_S: f64 = 0.05;

impl Collector {
    /// Takes one set-point sample.
    pub fn on_setpoint(&mut self, s: &SetpointSample) {
        let t = s.header.time_s;
        if self
            .flight
            .last()
            .is_none_or(|l| t >= l.0 + FLIGHT_SPACING_S - 1e-9)
        {
            self.flight
                .push((t, s.setpoint_position, s.measured_position));
        }
        if !self.finished && s.phase == Phase::Learning.code() {
            self.open.entry(s.period_index).or_default().push(*s);
        }
    }

    /// Takes one learner verdict.
    pub fn on_status(&mut self, s: &LearnerStatus) {
        if self.finished {
            return;
        }
        let samples = self.open.remove(&s.period_index).unwrap_or_default();
        self.open.retain(|&p, _| p > s.period_index);
        if s.has(Event::Measured) {
            let record = IterationRecord::from_status(s);
            let period = MeasuredPeriod {
                iteration: s.iteration,
                lambda: s.lambda,
                period_s: s.period_s,
                peak_error_m: s.peak_error_m,
                samples,
            };
            if self.first.is_none() {
                self.first = Some(period.clone());
            }
            self.last = Some(period);
            self.records.push(record);
        }
        if s.has(Event::Finished) {
            self.finished = true;
            self.open.clear();
        }
    }

    /// Takes one correction.
    pub fn on_correction(&mut self, c: &Correction) {
        if !self.finished {
            self.last_correction = Some(*c);
        }
    }

    /// Takes one chunk of the identification state.
    pub fn on_identification(&mut self, c: &IdentificationChunk) {
        if !self.finished {
            self.identification.push(c);
        }
    }

    /// The identification state at the end: the last complete one published,
    /// else the fit of the last measured iteration (a recording without the
    /// `learner/identification` stream); None for the nominal learner.
    pub fn final_identification(&self) -> Option<IdentificationState> {
        if let Some((_, s)) = self.identification.latest() {
            return Some(s.clone());
        }
        let model = self.records.iter().rev().find_map(|r| r.model)?;
        Some(IdentificationState::of_models(model))
    }

    /// Takes one replayed sample.
    pub fn on_recorded(&mut self, r: &Recorded) {
        match r {
            Recorded::Setpoint(s) => self.on_setpoint(s),
            Recorded::Status(s) => self.on_status(s),
            Recorded::Correction(c) => self.on_correction(c),
            Recorded::Identification(c) => self.on_identification(c),
            _ => {}
        }
    }
}

/// In process (`simulate`) the collector takes the set points as the
/// recording holds them ([`quad_ilc_recorder::stored`]: single-precision
/// positions), so its figures and report are the bytes `launch` makes from the
/// file.
impl Monitor for Collector {
    fn on_tick(&mut self, t: &TickRecord<'_>) {
        if let Recorded::Setpoint(s) = quad_ilc_recorder::stored(&Recorded::Setpoint(*t.setpoint)) {
            self.on_setpoint(&s);
        }
    }
    fn on_status(&mut self, s: &LearnerStatus) {
        Collector::on_status(self, s);
    }
    fn on_correction(&mut self, c: &Correction) {
        Collector::on_correction(self, c);
    }
    fn on_identification(&mut self, c: &IdentificationChunk) {
        // As the recording holds it (protobuf writes no −0.0), as `launch` reads it.
        if let Recorded::Identification(c) =
            quad_ilc_recorder::stored(&Recorded::Identification(*c))
        {
            Collector::on_identification(self, &c);
        }
    }
}

/// Several monitors in one.
pub struct Tee<'a>(pub Vec<&'a mut dyn Monitor>);

impl std::fmt::Debug for Tee<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Tee({} monitors)", self.0.len())
    }
}

impl Monitor for Tee<'_> {
    fn on_tick(&mut self, t: &TickRecord<'_>) {
        for m in &mut self.0 {
            m.on_tick(t);
        }
    }
    fn on_status(&mut self, s: &LearnerStatus) {
        for m in &mut self.0 {
            m.on_status(s);
        }
    }
    fn on_correction(&mut self, c: &Correction) {
        for m in &mut self.0 {
            m.on_correction(c);
        }
    }
    fn on_identification(&mut self, c: &IdentificationChunk) {
        for m in &mut self.0 {
            m.on_identification(c);
        }
    }
    fn on_transition(&mut self, t: &quad_ilc_core::mission::Transition) {
        for m in &mut self.0 {
            m.on_transition(t);
        }
    }
    fn stop_requested(&mut self) -> bool {
        self.0.iter_mut().any(|m| m.stop_requested())
    }
}

/// How the run was made, for the report.
#[derive(Debug, Clone)]
pub struct RunInfo<'a> {
    /// The configuration.
    pub cfg: &'a Config,
    /// Its file.
    pub config_path: &'a Path,
    /// `simulate`, or `launch` and its clock.
    pub mode: String,
    /// The corrections file the run started from.
    pub start_file: Option<&'a Path>,
    /// The recording's counts, if one was made.
    pub recording: Option<RecordingSummary>,
    /// Whether the schedule completed.
    pub finished: bool,
    /// The flight phases and the outcome.
    pub mission: MissionLog,
}

/// The correction in force at the end: the last one published, else the
/// start (moved to the first λ), else none at the first λ.
pub fn final_correction(
    collector: &Collector,
    start: Option<&Correction>,
    cfg: &Config,
    maneuver: &Maneuver,
) -> Correction {
    if let Some(c) = collector.last_correction.or(start.copied()) {
        return c;
    }
    let lambda0 = cfg.experiment.schedule().levels[0].lambda;
    correction_sample(
        &Spectrum::zeros(cfg.learning.harmonics),
        0,
        0,
        lambda0,
        maneuver.period(),
    )
}

/// Writes `figures/`, `corrections.toml` and `report.md` into `out`; returns
/// the files written.
pub fn write_outputs(
    out: &Path,
    info: &RunInfo<'_>,
    collector: &Collector,
    start: Option<&Correction>,
) -> anyhow::Result<Vec<PathBuf>> {
    let maneuver = Maneuver::design(&info.cfg.maneuver).context("maneuver")?;
    let mut written = Vec::new();
    let correction = final_correction(collector, start, info.cfg, &maneuver);
    let path = out.join(corrections::FILE);
    // A run that measured nothing keeps the state it started from.
    let identified = info.cfg.learning.model == LearningModel::Identified;
    let state = collector.final_identification().or_else(|| {
        let file = info.start_file.filter(|_| identified)?;
        quad_ilc_kit::corrections::load_identification(file)
            .ok()
            .flatten()
    });
    let file = CorrectionsFile::new(&correction, &maneuver).with_identification(state.as_ref());
    run_folder::write_atomic(&path, file.to_toml().as_bytes())?;
    written.push(path);
    let figs = figures::write_all(&out.join("figures"), info, collector, &maneuver)
        .context("drawing the figures")?;
    let report = markdown::report(info, collector, &maneuver, &correction, &figs, out);
    let path = out.join("report.md");
    run_folder::write_atomic(&path, report.as_bytes())?;
    written.extend(figs);
    written.push(path);
    Ok(written)
}

//! One `quad-ilc launch`: the resolved config written to `OUT/config.toml`,
//! the recorder started and ready, the pipeline started in stages
//! ([`crate::pipeline::start`]), the learner's progress and the flight phases
//! followed, everything stopped — when the vehicle has landed and the run is
//! recorded, on Ctrl-C, or as soon as any process dies — and the outputs
//! written as `simulate` writes them.

use crate::config::{self, clock_name, RESOLVED_FILE};
use crate::operator::{self, Key, Operator};
use crate::pipeline::{self, PipelineSpec, StartStop, RECORDER, ROLES};
use crate::supervisor::{Line, Supervisor};
use anyhow::{bail, Context};
use quad_ilc_core::config::{ClockMode, Config};
use quad_ilc_core::learning::IterationRecord;
use quad_ilc_core::mission::OperatorCommand;
use quad_ilc_core::msg::{Correction, Event, LearnerStatus, MissionStatus};
use quad_ilc_kit::{topic_options, topics};
use quad_ilc_outputs::progress::{total_iterations, Progress};
use quad_ilc_outputs::{
    write_outputs, write_summary, Collector, IncrementalSummary, MissionLog, RunInfo, SUMMARY_FILE,
};
use quad_ilc_recorder::{RecordingSummary, Stream, MCAP_FILE};
use quad_ilc_transport::{cleanup_stale, Subscriber, Transport, Waiter};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// Longest wait for the recorder to subscribe to every stream.
const RECORDER_READY: Duration = Duration::from_secs(20);
/// Longest wait for the recorder to write the end of a finished run.
const RECORDER_FINISH: Duration = Duration::from_secs(300);
/// Grace of each pipeline process at the end of a run.
const PIPELINE_GRACE: Duration = Duration::from_millis(500);
/// Grace of the recorder to close its files.
const RECORDER_GRACE: Duration = Duration::from_secs(30);

/// What to launch.
#[derive(Debug, Clone)]
pub struct Launch {
    /// The resolved configuration (command-line overrides applied).
    pub cfg: Config,
    /// The user's configuration file (named in the report).
    pub config_path: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// iceoryx2 prefix of the run.
    pub prefix: String,
    /// Corrections file to start from, and its correction moved to the first λ.
    pub start: Option<(PathBuf, Correction)>,
    /// Start the recorder (and write figures, report and corrections).
    pub record: bool,
    /// Let the recorder write the CSV files too.
    pub csv: bool,
}

/// How a launch ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The vehicle landed (after the whole mission or an abort: see the summary's outcome).
    Finished,
    /// Ctrl-C (or SIGTERM) stopped it.
    Interrupted,
}

/// Runs the pipeline once; data already produced is never lost (the summary
/// is written in every case).
pub fn launch(l: &Launch) -> anyhow::Result<Outcome> {
    let logs = l.out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let out = absolute(&l.out)?;
    let config_file = config::write_resolved(
        &l.cfg,
        &out.join(RESOLVED_FILE),
        "The resolved configuration of this run (quad-ilc launch); every process read it.",
    )?;
    let spec = PipelineSpec {
        cfg: &l.cfg,
        config_file,
        prefix: l.prefix.clone(),
        corrections: l.start.as_ref().map(|s| absolute(&s.0)).transpose()?,
        logs: logs.clone(),
    };
    // Whatever a killed earlier run left behind under this prefix goes first.
    cleanup_stale(&l.prefix).context("cleaning up stale iceoryx2 resources")?;
    let interrupted = ctrl_c_flag()?;
    let outcome = {
        let transport = Transport::new("launcher", &l.prefix).context("opening iceoryx2")?;
        let statuses = transport.subscriber::<LearnerStatus>(
            topics::LEARNER_STATUS,
            topic_options(topics::LEARNER_STATUS, l.cfg.launch.clock),
        )?;
        let mission = transport.subscriber::<MissionStatus>(
            topics::MISSION_STATUS,
            topic_options(topics::MISSION_STATUS, l.cfg.launch.clock),
        )?;
        let reactor = transport.reactor()?;
        let mut waiter = reactor.waiter();
        waiter.attach(&statuses)?;
        waiter.attach(&mission)?;
        // Real time: the operator's keys in this terminal go to the mission.
        let operator = match l.cfg.launch.clock {
            ClockMode::RealTime => Some((
                Operator::open(&transport, l.cfg.launch.clock)?,
                operator::keys_from_stdin(),
            )),
            ClockMode::Lockstep => None,
        };
        let mut follow = Follow {
            statuses: &statuses,
            mission: &mission,
            log: MissionLog::default(),
            operator,
            waiter: &mut waiter,
            interrupted: &interrupted,
            progress: Progress::new(total_iterations(&l.cfg)),
            records: Vec::new(),
            summary: IncrementalSummary::new(&l.out, &l.cfg),
        };
        run_pipeline(l, &spec, &transport, &out, &mut follow)
    };
    if let Err(e) = cleanup_stale(&l.prefix) {
        quad_ilc_outputs::say!("warning: cleanup of {}: {e}", l.prefix);
    }
    outcome
}

/// The run between the opened transport and its cleanup.
fn run_pipeline(
    l: &Launch,
    spec: &PipelineSpec<'_>,
    transport: &Transport,
    out: &Path,
    follow: &mut Follow<'_, '_, '_>,
) -> anyhow::Result<Outcome> {
    follow.progress.println(&format!(
        "launching {} processes (prefix {}, clock {:?}{}); logs in {}",
        ROLES.len() + spec.vehicle_extra_count(),
        l.prefix,
        l.cfg.launch.clock,
        if l.record { ", with the recorder" } else { "" },
        spec.logs.display()
    ));
    if l.record && !l.cfg.launch.live.is_empty() {
        follow.progress.println(&format!(
            "live view: ws://{} (Foxglove or Lichtblick: Open connection, Foxglove WebSocket; layout docs/foxglove-live-layout.json)",
            l.cfg.launch.live
        ));
    }
    if follow.operator.is_some() {
        follow.progress.println(
            "operator keys (then Enter): s start, a abort, l land, q quit; \
             or `quad-ilc ctl start|abort|land --prefix PREFIX` from another shell",
        );
    }
    let mut supervisor = Supervisor::new();
    let mut recorder = RecorderWatch::default();
    // The recorder first: subscribed to every stream before anything publishes.
    if l.record {
        supervisor.spawn(spec.recorder(out, l.csv)?)?;
        if !recorder.wait_for(&mut supervisor, "ready", RECORDER_READY, &mut || {
            follow.interrupted()
        }) {
            supervisor.stop(&[RECORDER], DEFAULT_STOP);
            if follow.interrupted() {
                write_summary(&l.out, &l.cfg, &[], &MissionLog::default())?;
                return Ok(Outcome::Interrupted);
            }
            bail!(
                "the recorder did not start (see {})",
                spec.logs.join("recorder.log").display()
            );
        }
    }
    let started = Instant::now();
    let started_up = pipeline::start(
        spec,
        &mut supervisor,
        transport,
        usize::from(l.record),
        &l.out,
        &|| follow.interrupted(),
    );
    let result = match started_up {
        Err(StartStop::Interrupted) => Ok(Outcome::Interrupted),
        Err(StartStop::Failed(e)) => Err(e),
        Ok(()) => follow.run(&mut supervisor, &l.cfg, started, &spec.logs),
    };
    follow.progress.finish();
    // A finished run is stopped once the recorder has written all of it (the
    // pipeline keeps flying meanwhile; the launcher keeps draining statuses).
    let mut recording_complete = false;
    if l.record && matches!(result, Ok(Outcome::Finished)) {
        recording_complete =
            recorder.wait_for(&mut supervisor, "complete", RECORDER_FINISH, &mut || {
                follow.drain();
                follow.interrupted()
            });
        if !recording_complete {
            quad_ilc_outputs::say!(
                "warning: the recorder did not complete the recording (see {})",
                spec.logs.join("recorder.log").display()
            );
        }
    }
    // Sources first, then the recorder, which closes its files.
    for role in ROLES.iter().rev() {
        supervisor.stop(&[spec.binary(role).as_str()], PIPELINE_GRACE);
        if *role == "vehicle" {
            supervisor.stop(
                &[pipeline::SITL_SIM, pipeline::SITL_FIRMWARE],
                PIPELINE_GRACE,
            );
        }
    }
    supervisor.stop(&[RECORDER], RECORDER_GRACE);
    recorder.drain(&mut supervisor);
    write_summary(&l.out, &l.cfg, &follow.records, &follow.log)?;
    let finished = matches!(result, Ok(Outcome::Finished));
    if l.record {
        let written = outputs(l, finished, recorder.last_report.as_deref(), &follow.log);
        match (written, finished && recording_complete) {
            (Ok(()), _) => {}
            (Err(e), true) => return Err(e.context("writing the run's outputs")),
            (Err(e), false) => quad_ilc_outputs::say!("warning: outputs of the stopped run: {e:#}"),
        }
    }
    if finished {
        quad_ilc_outputs::say!(
            "done: {} iterations, {}; summary in {}",
            follow.records.len(),
            follow.log.outcome_text().unwrap_or_default(),
            l.out.join(SUMMARY_FILE).display()
        );
    }
    result
}

/// Grace of a recorder that never became ready.
const DEFAULT_STOP: Duration = Duration::from_secs(2);

/// Following the learner's statuses and the flight phases while the pipeline runs.
struct Follow<'a, 'r, 'w> {
    statuses: &'a Subscriber<LearnerStatus>,
    mission: &'a Subscriber<MissionStatus>,
    log: MissionLog,
    /// Real time: the operator's publisher and keys.
    operator: Option<(Operator, mpsc::Receiver<Key>)>,
    waiter: &'a mut Waiter<'r, 'w>,
    interrupted: &'a AtomicBool,
    progress: Progress,
    records: Vec<IterationRecord>,
    /// summary.json after every iteration.
    summary: IncrementalSummary,
}

impl Follow<'_, '_, '_> {
    fn interrupted(&self) -> bool {
        self.interrupted.load(Ordering::SeqCst) || quad_ilc_transport::shutdown_requested()
    }

    fn drain(&self) {
        while let Ok(Some(_)) = self.statuses.try_recv() {}
        while let Ok(Some(_)) = self.mission.try_recv() {}
    }

    /// Passes the operator's keys on; true for `q` on the ground (an airborne
    /// `q` lands first: the run ends at the touchdown).
    fn keys(&mut self) -> anyhow::Result<bool> {
        let Some((operator, keys)) = &mut self.operator else {
            return Ok(false);
        };
        // Connects late subscribers (they get the latest request).
        operator.listeners()?;
        while let Ok(key) = keys.try_recv() {
            let command = match key {
                Key::Mission(c) => c,
                Key::Quit if !self.log.phase().airborne() => return Ok(true),
                Key::Quit => OperatorCommand::Land,
            };
            operator.send(command)?;
            self.progress.println(&format!(
                "operator: {command:?} sent (phase {})",
                self.log.phase()
            ));
        }
        Ok(false)
    }

    /// Takes the phase changes; true once the vehicle has landed.
    fn phases(&mut self) -> anyhow::Result<bool> {
        while let Some(m) = self.mission.try_recv()? {
            self.log.on_status(&m);
            let reason = m
                .reason()
                .map_or_else(|| format!("reason code {}", m.reason), |r| r.to_string());
            self.progress.println(&format!(
                "{:8.2} s  phase {} ({reason})",
                m.header.time_s,
                m.phase()
            ));
            if self.log.outcome.is_some() {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Until the vehicle has landed, a process dies,
    /// Ctrl-C arrives or a real-time run overruns its time limit.
    fn run(
        &mut self,
        supervisor: &mut Supervisor,
        cfg: &Config,
        started: Instant,
        logs: &Path,
    ) -> anyhow::Result<Outcome> {
        let mut connected = false;
        loop {
            // Before the children's exits: a signal to the whole run (a
            // hang-up) ends them too, and that is an interruption, not a failure.
            if self.interrupted() {
                return Ok(Outcome::Interrupted);
            }
            if let Some(exit) = supervisor.poll() {
                let why = last_error(logs, &exit.name)
                    .map(|e| format!(" ({e})"))
                    .unwrap_or_default();
                bail!(
                    "{exit}{why}; stopped the other processes (see {})",
                    logs.display()
                );
            }
            // Wakes on a status at once; the timeout bounds how late a Ctrl-C or a
            // dead process is noticed.
            let wake = self.waiter.wait(Duration::from_millis(50))?;
            while let Some(s) = self.statuses.try_recv()? {
                if !connected {
                    connected = true;
                    self.progress.println(&format!(
                        "all processes connected after {:.2} s",
                        started.elapsed().as_secs_f64()
                    ));
                }
                self.log.seen(s.header.time_s);
                self.progress.status(&s);
                if s.has(Event::Measured) {
                    self.records.push(IterationRecord::from_status(&s));
                    self.summary.update(&self.records, &self.log);
                }
            }
            if self.phases()? {
                return Ok(Outcome::Finished);
            }
            if self.keys()? {
                return Ok(Outcome::Interrupted);
            }
            if wake.shutdown() {
                return Ok(Outcome::Interrupted);
            }
            // The mission ends the run at launch.max_duration_s (exit, land:
            // a clean end, rc 0); this watchdog only catches a mission that
            // does not land after it.
            let allowance = quad_ilc_core::experiment::LANDING_ALLOWANCE_S;
            if cfg.launch.max_duration_s > 0.0
                && cfg.launch.clock == ClockMode::RealTime
                && started.elapsed().as_secs_f64() > cfg.launch.max_duration_s + allowance
            {
                bail!(
                    "the mission did not land within {allowance} s of launch.max_duration_s = {} s",
                    cfg.launch.max_duration_s
                );
            }
        }
    }
}

/// The recorder's stdout: `ready`, then `complete …` or `stopped …`.
#[derive(Debug, Default)]
struct RecorderWatch {
    /// The last `complete …`/`stopped …` line.
    last_report: Option<String>,
}

impl RecorderWatch {
    /// Waits up to `timeout` for a line starting with `word`; false if it did
    /// not come (or the recorder exited) or `give_up` turned true.
    fn wait_for(
        &mut self,
        supervisor: &mut Supervisor,
        word: &str,
        timeout: Duration,
        give_up: &mut dyn FnMut() -> bool,
    ) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            match supervisor.next_line(RECORDER, Duration::from_millis(20)) {
                Line::Text(line) => {
                    let hit = line.starts_with(word);
                    self.note(line);
                    if hit {
                        return true;
                    }
                }
                Line::Closed => return false,
                Line::Timeout => {}
            }
            if Instant::now() >= deadline || give_up() {
                return false;
            }
        }
    }

    /// Takes the lines left once the recorder has stopped.
    fn drain(&mut self, supervisor: &mut Supervisor) {
        while let Line::Text(line) = supervisor.next_line(RECORDER, Duration::from_millis(50)) {
            self.note(line);
        }
    }

    fn note(&mut self, line: String) {
        if line.starts_with("complete") || line.starts_with("stopped") {
            self.last_report = Some(line);
        }
    }
}

/// Set by Ctrl-C.
fn ctrl_c_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let interrupted = Arc::new(AtomicBool::new(false));
    let flag = interrupted.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    Ok(interrupted)
}

/// The last `NAME: error: …` line of `logs/NAME.log` (a service's one-line
/// report of why it failed), without the prefix.
fn last_error(logs: &Path, name: &str) -> Option<String> {
    let text = std::fs::read_to_string(logs.join(format!("{name}.log"))).ok()?;
    let marker = format!("{name}: error: ");
    text.lines()
        .rev()
        .find_map(|l| l.strip_prefix(&marker))
        .map(str::to_owned)
}

fn absolute(path: &Path) -> anyhow::Result<PathBuf> {
    std::fs::canonicalize(path).with_context(|| format!("cannot resolve {}", path.display()))
}

/// Parses `messages=N lost=M` of the recorder's closing line.
fn recorder_counts(line: &str) -> Option<(u64, u64)> {
    let value = |key: &str| {
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(key))
            .and_then(|v| v.parse::<u64>().ok())
    };
    Some((value("messages=")?, value("lost=")?))
}

/// Figures, report and corrections from the recording, as `simulate` makes them.
fn outputs(
    l: &Launch,
    finished: bool,
    recorder_report: Option<&str>,
    mission: &MissionLog,
) -> anyhow::Result<()> {
    let mut collector = Collector::default();
    let mut summary = RecordingSummary::default();
    quad_ilc_recorder::replay::replay(
        &l.out.join(MCAP_FILE),
        &[
            Stream::Setpoint,
            Stream::Status,
            Stream::Correction,
            Stream::Identification,
        ],
        |r| collector.on_recorded(&r),
    )?;
    if let Some((n, lost)) = recorder_report.and_then(recorder_counts) {
        summary.messages.insert("all".into(), n);
        summary.lost.insert("all".into(), lost);
    }
    let info = RunInfo {
        cfg: &l.cfg,
        config_path: &l.config_path,
        mode: format!(
            "`quad-ilc launch` ({} clock, five processes and the recorder)",
            clock_name(l.cfg.launch.clock)
        ),
        start_file: l.start.as_ref().map(|s| s.0.as_path()),
        recording: Some(summary),
        finished,
        mission: mission.clone(),
    };
    write_outputs(&l.out, &info, &collector, l.start.as_ref().map(|s| &s.1))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_recorder_counts_are_read_from_its_closing_line() {
        assert_eq!(
            recorder_counts("complete messages=120 lost=3"),
            Some((120, 3))
        );
        assert_eq!(recorder_counts("stopped messages=7"), None);
    }
}

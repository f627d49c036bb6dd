//! `quad-ilc simulate`: the whole learning experiment in one process.
//!
//! Besides `summary.json` it leaves the run's recording (`recording.mcap`,
//! and `csv/` with `--csv`), its figures, `report.md` and `corrections.toml`
//! in the output folder (see `quad_ilc_outputs`); with `--no-record` only
//! `summary.json`. Progress goes to stderr while it runs.

use super::fail;
use quad_ilc_core::experiment::{run_in_process_with, Monitor};
use quad_ilc_launcher::config;
use quad_ilc_outputs::progress::{total_iterations, Progress};
use quad_ilc_outputs::{write_outputs, write_summary, Collector, MissionLog, RunInfo, Tee};
use quad_ilc_recorder::{Recording, RecordingMeta};
use std::io::Write;
use std::process::ExitCode;

/// Arguments of `quad-ilc simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub run: super::RunArgs,
}

/// Runs the subcommand.
pub fn run(args: Args) -> ExitCode {
    let cfg = match config::load(&args.run.config) {
        Ok(c) => c,
        Err(e) => return fail(e, 2),
    };
    let start = match args
        .run
        .corrections
        .as_deref()
        .map(|p| config::load_start(p, &cfg))
    {
        None => None,
        Some(Ok(c)) => Some(c),
        Some(Err(e)) => return fail(e, 2),
    };
    if let Err(code) = args.run.prepare_out() {
        return code;
    }
    let mut recording = None;
    if !args.run.no_record {
        match RecordingMeta::for_config(&cfg)
            .and_then(|meta| Recording::create(&args.run.out, &meta, args.run.csv))
        {
            Ok(r) => recording = Some(r),
            Err(e) => {
                let at = args.run.out.display();
                return fail(
                    anyhow::anyhow!("cannot create the recording in {at}: {e}"),
                    1,
                );
            }
        }
    }
    let mut collector = Collector::default();
    let mut progress = Progress::new(total_iterations(&cfg));
    let mut incremental = quad_ilc_outputs::IncrementalSummary::new(&args.run.out, &cfg);
    // SIGINT, SIGTERM and SIGHUP end the run at the next tick, with its results.
    quad_ilc_kit::shutdown_requested();
    let mut signals = SignalStop::default();
    let mut monitors: Vec<&mut dyn Monitor> = vec![
        &mut collector,
        &mut progress,
        &mut incremental,
        &mut signals,
    ];
    if let Some(r) = recording.as_mut() {
        monitors.insert(0, r);
    }
    // The identified learner resumes the identification state (fit and
    // estimates) saved with the correction.
    let model = match args
        .run
        .corrections
        .as_deref()
        .map(config::load_identification)
        .transpose()
    {
        Ok(m) => m.flatten(),
        Err(e) => return fail(e, 2),
    };
    let result = run_in_process_with(
        &cfg,
        start.as_ref().map(|s| &s.0),
        model.as_ref(),
        &mut Tee(monitors),
    );
    progress.finish();
    let out = match result {
        Ok(out) => out,
        Err(e) => return fail(e.into(), 2),
    };
    // The last tick flown ends the last phase (the touchdown tick, once landed).
    let last_tick = quad_ilc_core::experiment::tick_time(
        out.ticks.saturating_sub(1),
        cfg.experiment.control_rate_hz,
    );
    let mission = MissionLog::of(&out.transitions, out.outcome, last_tick);
    if let Err(e) = write_summary(&args.run.out, &cfg, &out.records, &mission) {
        return fail(e, 1);
    }
    if out.transitions.is_empty() {
        quad_ilc_outputs::say!(
            "warning: the mission never left preflight; missing: {}",
            out.preflight.missing().join(", ")
        );
    }
    if signals.stopped {
        quad_ilc_outputs::say!(
            "interrupted after {:.1} s simulated: writing what the run has",
            out.sim_time_s
        );
    } else if !out.finished {
        quad_ilc_outputs::say!(
            "warning: the schedule did not complete ({:.1} s simulated, {})",
            out.sim_time_s,
            mission
                .outcome_text()
                .unwrap_or_else(|| "time limit reached in the air".into())
        );
    } else if let Some(outcome) = mission.outcome_text() {
        quad_ilc_outputs::say!("mission {outcome} after {:.1} s simulated", out.sim_time_s);
    }
    if let Some(recording) = recording {
        let recorded = match recording.finish() {
            Ok(s) => s,
            Err(e) => return fail(anyhow::anyhow!("recording: {e}"), 1),
        };
        let info = RunInfo {
            cfg: &cfg,
            config_path: &args.run.config,
            mode: "`quad-ilc simulate` (in one process)".into(),
            start_file: args.run.corrections.as_deref(),
            recording: Some(recorded),
            finished: out.finished,
            mission,
        };
        if let Err(e) = write_outputs(
            &args.run.out,
            &info,
            &collector,
            start.as_ref().map(|s| &s.1),
        ) {
            return fail(e, 1);
        }
    }
    // A closed stdout (e.g. piped into `head`) ends the listing, not the run:
    // every file is already written.
    let mut stdout = std::io::stdout().lock();
    for r in &out.records {
        let max = r.coefficient_norms_m.iter().cloned().fold(0.0, f64::max);
        if writeln!(
            stdout,
            "iteration {:3}  λ {:.2}  T {:.3} s  γ {:.3}  max|E| {:8.4} m  peak {:8.4} m  rms {:8.4} m",
            r.index, r.lambda, r.period_s, r.step_size, max, r.peak_error_m, r.rms_error_m
        )
        .is_err()
        {
            break;
        }
    }
    let files = match (args.run.no_record, args.run.csv) {
        (true, _) => "summary.json",
        (false, true) => {
            "summary.json, report.md, corrections.toml, recording.mcap, csv/, figures/"
        }
        (false, false) => "summary.json, report.md, corrections.toml, recording.mcap, figures/",
    };
    quad_ilc_outputs::say!("outputs in {}: {files}", args.run.out.display());
    if signals.stopped {
        return ExitCode::from(quad_ilc_kit::signal_exit_code());
    }
    ExitCode::SUCCESS
}

/// Ends the in-process run when a termination signal came (checked every
/// 200 ticks: the signal handler's state sits behind a lock).
#[derive(Debug, Default)]
struct SignalStop {
    ticks: u64,
    stopped: bool,
}

impl Monitor for SignalStop {
    fn stop_requested(&mut self) -> bool {
        self.ticks += 1;
        if self.ticks.is_multiple_of(200) && quad_ilc_kit::shutdown_requested() {
            self.stopped = true;
        }
        self.stopped
    }
}
